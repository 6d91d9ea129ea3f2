"""The float reference's quantised mode equals the integer firmware bit for bit."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from firmware_model.fixed.controller import INPUT_LSB, INPUT_RAW_MAX, FixedController
from firmware_model.fixed.formats import check_float64_exact, load_table
from firmware_model.fixed.tables import INTERNAL_NAMES
from firmware_model.gains import GainSet, paper_table_iv
from firmware_model.fixed.twin import QuantisedReference

MODERATE = GainSet.uniform("afsmc", {"Kp": 10, "Ki": 1, "Kd": 1, "lambda": 0.5, "eta": 0.5, "c": 3,
                                     "gamma": 0.5, "mu": 2})
LSB = INPUT_LSB  # the DBC's (tests/test_dbc_contract.py)
RAW_MAX = INPUT_RAW_MAX


def test_float64_model_is_exact_by_the_table():
    assert check_float64_exact(load_table()) == []


def _same(fx, q, k):
    a = fx.internals.astype(np.float64)
    b = q.internals
    if not np.array_equal(a, b):
        c, j = np.argwhere(a != b)[0]
        pytest.fail(f"sample {k}: corner {c} signal {INTERNAL_NAMES[j]}: fixed {a[c, j]!r} quantised {b[c, j]!r}")
    assert np.array_equal(fx.diag, q.diag)
    assert np.array_equal(fx.status[1:], q.qstat[1:].astype(np.int64))


# raw frame values, from small to past the frame's range (the boundary saturates), in sequences so
# the state (phi_hat, history) is exercised too
_raw = st.one_of(st.integers(-300, 300), st.integers(-40000, 40000), st.integers(-3_000_000, 3_000_000))
_frames = arrays(np.int64, (6, 4, 5), elements=_raw)


# One pair per gain set, reset per example: building the tables costs ~0.6 s per controller, which
# made this test take 80-190 s for 60 examples; reset() restores the power-on state (phi, history,
# ring position, status), so each example still starts from it.
_PAIRS: dict = {}


def _pair(table_iv: bool):
    if table_iv not in _PAIRS:
        g = paper_table_iv() if table_iv else MODERATE
        _PAIRS[table_iv] = (FixedController(g), QuantisedReference(g))
    fx, q = _PAIRS[table_iv]
    fx.reset()
    q.reset()
    return fx, q


@settings(max_examples=60, deadline=None)
@given(_frames, st.booleans())
def test_bit_exact_on_random_sequences(frames, table_iv):
    fx, q = _pair(table_iv)
    for k, raw in enumerate(frames):
        s = raw * LSB  # what the CAN frame decodes (values past the range saturate at the boundary)
        uf, uq = fx.step(s), q.step(s)
        _same(fx, q, k)
        assert np.array_equal(uf, uq)
    assert q.qstat[0] == 0  # no checked point clamped in the float twin either
    assert fx.status[0] & 0b111100 == 0


def test_bit_exact_at_extremes():
    fx, q = FixedController(paper_table_iv()), QuantisedReference(paper_table_iv())
    rng = np.random.default_rng(7)
    for k in range(300):
        sign = rng.choice([-1, 1], (4, 5))
        raw = sign * RAW_MAX * rng.choice([1.0, 0.5, 1e-3, 0.0], (4, 5))
        s = np.round(raw) * LSB * rng.choice([1.0, 3.0], (4, 5))
        fx.step(s)
        q.step(s)
        _same(fx, q, k)
    assert fx.status[1:].sum() > 0  # the saturating points were exercised


@pytest.mark.slow
@pytest.mark.parametrize("road,torque", [("iso8608:C", "braking"), ("bump:0.05", "cornering"),
                                         ("random:0.03", "braking")])
def test_bit_exact_over_closed_loop_runs(road, torque):
    from closedloop.loop import run_closed_loop
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation(road, torque, duration_s=1.5, seed=2, vehicle=v)
    run = run_closed_loop(v, ex, "afsmc-fixed", gains=MODERATE, can_quantization=True)
    fx, q = FixedController(MODERATE), QuantisedReference(MODERATE)
    for k in range(run.sensors.shape[0]):  # drive both from the fixed run's sensor trace
        fx.step(run.sensors[k])
        q.step(run.sensors[k])
        _same(fx, q, k)
        assert np.array_equal(run.diag[k], q.diag)
    assert fx.status[0] == 0 and q.qstat[0] == 0
