"""afsmc-eq-fixed: stage E (the AFSMC's nominal-model equivalent control) in the integer force
model. Bit for bit against the quantised float twin (a closed-loop trace and frames swept through
both fades), the stage against the float outer_laws.equivalent_force within the bound its formats
give (docs/fixed_point.md 8.7), a zero block equal to afsmc-force-fixed bit for bit, and the
closed loop against the float afsmc-eq (the issue-13 targets: metrics within 1 %, u within 0.5 V).
The stage's constants against the spec (Fraction) are in tests/test_table_spec.py (case "eq").
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from afsmc_common import ConfigError
from firmware_model.fixed import ops
from firmware_model.fixed.force_loop import FixedForceController
from firmware_model.fixed.force_tables import (FF_EQ_C_GND, FF_EQ_C_REL, FF_EQ_K_END, FF_EQ_K_REL, FF_EQ_KFD, FF_EQ_KFV,
                                               FK_EQ_D_END, FK_EQ_K_END,
                                               FI_EQ_ACC, FI_EQ_FADE_D, FI_EQ_FADE_V, FI_EQ_FD, FI_NAMES, FK_EQ_KFD,
                                               FK_EQ_KFV, FORCE_STAGES, FP_EQ_ON, FSC_EQ_FADE, FSAT_POINTS, FULL_LSB, build_force_tables)
from firmware_model.fixed.formats import load_table
from firmware_model.fixed.tables import I_FD
from firmware_model.fixed.twin import QuantisedForceReference
from firmware_model.gains import GAINS_DIR, EquivalentGains, load_gains
from firmware_model.outer_laws import (EQ_D_END, EQ_D_OFF, EQ_D_ON, EQ_K_END, EQ_V_OFF, EQ_V_ON, N_EQ_CORNER,
                                       equivalent_force)

GAINS = load_gains(GAINS_DIR / "afsmc_eq.json")  # the registry's default for afsmc-eq(-fixed)
LSB = np.array(FULL_LSB)
EQ_COLS = [i for i, n in enumerate(FI_NAMES) if n.startswith("eq_")]


def _same(fx, q, k):
    assert np.array_equal(fx.internals.astype(np.float64), q.internals), k
    assert np.array_equal(fx.inner_internals.astype(np.float64), q.inner_internals), (k, [
        FI_NAMES[j] for j in np.flatnonzero((fx.inner_internals != q.inner_internals).any(axis=0))])
    assert np.array_equal(fx.status[1:].astype(np.float64), q.qstat[1:]), k


def _sweep_frames(gains, n=400, seed=7):
    """Raw (n + 6, 4, 7) frames: the HDL vectors' sweep (d and dd of each corner across
    [0, 1.3 x_off] with both signs, so every branch of both fades runs, the slope's clamp at 1
    included; other columns random: hdl_ref.tb.force_vectors.sweep_frames, one builder for both
    suites), then the exact ends of the fades on the grid."""
    from hdl_ref.tb.force_vectors import sweep_frames

    raw = sweep_frames(gains, n, seed)
    # the exact ends of the fades on the grid (x = x_on, x_off and one raw either side)
    ft = build_force_tables(gains)
    from firmware_model.fixed.force_tables import FK_EQ_D_END, FK_EQ_D_OFF, FK_EQ_D_ON, FK_EQ_V_OFF, FK_EQ_V_ON

    ends = []
    for kd in (FK_EQ_D_ON, FK_EQ_D_OFF):
        for off in (-1, 0, 1):
            f = np.zeros((4, 7), dtype=np.int64)
            f[:, 0] = ft.fkc[:, kd] + off
            f[:, 1] = ft.fkc[:, (FK_EQ_V_ON if kd == FK_EQ_D_ON else FK_EQ_V_OFF)] + off
            ends.append(f)
    for off in (-1, 0, 1):  # the end stop's d_end, both signs of d
        for sgn in (1, -1):
            f = np.zeros((4, 7), dtype=np.int64)
            f[:, 0] = sgn * (ft.fkc[:, FK_EQ_D_END] + off)
            ends.append(f)
    return np.concatenate([raw, np.array(ends)])


def eq_error_bound(ft, raw):
    """Bound on |fd_eq(fixed) - equivalent_force(float)| (N) at one frame of raws (4, 7), the float
    law evaluated on the same sensor values (raw x LSB), from the formats (docs/fixed_point.md 8.7):
    each fade is off by at most (1 + half the remainder grid) / span raw (limits rounded by half a
    raw each, the remainder onto its port) + 2^-17 (its rounding) + the slope's rounding times the
    remainder; their product by 2^-17 more; the cancellation by half an LSB of k_rel and c_rel times
    |d|, |dd| plus half its port's LSB; the groundhook by half an LSB of c_gnd times |wd_in|; the end
    stop by half an LSB of k_end times |d| - d_end plus k_end times half a raw of d_end (its limit
    rounded onto the um grid; the stop is k_end-Lipschitz in d_end); the sum by half an LSB of fd."""
    t = ft.table
    fk = ft.values()["fkc"]
    eq = GAINS.equivalent_array()
    out = np.zeros(4)
    for c in range(4):
        b = c * N_EQ_CORNER
        d, dd, wd = raw[c, 0] - raw[c, 2], raw[c, 1] - raw[c, 3], raw[c, 3]
        e_fd = []
        for span, half, kq, fmt in ((eq[b + EQ_D_OFF] - eq[b + EQ_D_ON]) / LSB[0], 2.0, fk[c, FK_EQ_KFD], FF_EQ_KFD), \
                                   ((eq[b + EQ_V_OFF] - eq[b + EQ_V_ON]) / LSB[1], 4.0, fk[c, FK_EQ_KFV], FF_EQ_KFV):
            e_fd.append((1.0 + half) / span + 2.0 ** -17 + 0.5 * ft.fmt(fmt).resolution * (span + half + 1))
        e_fade = e_fd[0] + e_fd[1] + 2.0 ** -17
        cancel = abs(eq[b] * d * LSB[0] + eq[b + 1] * dd * LSB[1])
        e_cancel = (0.5 * ft.fmt(FF_EQ_K_REL).resolution * abs(d) + 0.5 * ft.fmt(FF_EQ_C_REL).resolution * abs(dd)
                    + 0.5 * t["eq_cancel"].resolution)
        x = max(abs(d) - eq[b + EQ_D_END] / LSB[0], 0.0) + 0.5
        e_stop = 0.5 * ft.fmt(FF_EQ_K_END).resolution * x + eq[b + EQ_K_END] * LSB[0] * 0.5
        out[c] = (e_fade * (cancel + e_cancel) + e_cancel + 0.5 * ft.fmt(FF_EQ_C_GND).resolution * abs(wd)
                  + e_stop + 0.5 * t["fd"].resolution)
    return out


# ---------------------------------------------------------------------------------------- formats
def test_stage_e_is_declared():
    t = load_table()
    named = " ".join(s[4] for s in FORCE_STAGES)
    for p in ("eq_fade", "eq_fd_guard"):
        assert p in FSAT_POINTS and p.replace("_guard", "") in named.replace("GUARD ", "").replace("SAT ", "")
    for n in ("eq_d", "eq_kfd", "eq_kfv", "eq_fade", "eq_cancel", "eq_acc", "eq_fd_acc"):
        assert t[n].range is not None, n
    ft = build_force_tables(GAINS)
    assert ft.fpc[FP_EQ_ON] == 1 and ft.fkc[:, FK_EQ_KFD].min() > 0


def test_stage_e_refuses_a_fade_too_narrow_for_its_slope():
    eq = [dataclasses.replace(e, d_on=0.05, d_off=0.0504) for e in GAINS.equivalent]
    with pytest.raises(ConfigError, match="d_off_m - d_on_m = .* must be >= 0.000513"):
        build_force_tables(dataclasses.replace(GAINS, equivalent=tuple(eq)))


# ------------------------------------------------------------------------------ bit exact, bound
def test_stage_e_bit_exact_and_within_its_bound_on_swept_frames():
    fx, q = FixedForceController(GAINS), QuantisedForceReference(GAINS)
    assert fx.name == "afsmc-eq-fixed"
    frames = _sweep_frames(GAINS)
    eq = GAINS.equivalent_array()
    sens = np.zeros((4, 5))
    worst, partial, stopped = 0.0, [0, 0], 0
    for k, raw in enumerate(frames):
        s = raw * LSB
        uf, uq = fx.step(s), q.step(s)
        _same(fx, q, k)
        assert np.array_equal(uf, uq)
        # the stage against the float law on the same sensor values
        fi = fx.inner_internals
        sens[...] = s[:, :5]
        bound = eq_error_bound(fx.tables, raw)
        for c in range(4):
            # the term before it joins Fd (Fd saturates on some random frames: then the guard binds):
            # eq_acc, and the end stop the stage adds with it (k_end x on the raws, exact, by hand)
            got = fi[c, FI_EQ_ACC] * 2.0 ** -fx.tables.table["eq_acc"].frac_bits
            dr = int(raw[c, 0] - raw[c, 2])
            x = max(abs(dr) - int(fx.tables.fkc[c, FK_EQ_D_END]), 0)
            stop = x * int(fx.tables.fkc[c, FK_EQ_K_END]) * 2.0 ** -fx.tables.table["eq_k_end"].frac_bits
            got -= stop if dr > 0 else -stop
            stopped += x > 0
            err = abs(got - equivalent_force(c, sens, eq))
            assert err <= bound[c], (k, c, err, bound[c])
            worst = max(worst, err / bound[c])
            partial[0] += 0 < fi[c, FI_EQ_FADE_D] < 1 << 16
            partial[1] += 0 < fi[c, FI_EQ_FADE_V] < 1 << 16
    assert min(partial) > 100, partial  # both fades ran between their ends
    assert stopped > 100, stopped  # and the end stop beyond d_end
    assert fx.status[0] & ops.FLAGS_ERROR == 0 and q.qstat[0] == 0, fx.flags
    assert fx.saturations["eq_fd_guard"] > 0  # the guard ran too (random frames saturate the AFSMC's Fd)


def _trace(controller, duration_s=0.6, road="iso8608:D", speed=25.0, seed=5):
    from closedloop.loop import run_closed_loop
    from plant.model import X_PL, X_XV
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation(road, "braking", duration_s=duration_s, speed_mps=speed, seed=seed, vehicle=v)
    run = run_closed_loop(v, ex, controller)
    full = np.concatenate([run.sensors, run.x[:, None, X_PL:X_PL + 4].transpose(0, 2, 1),
                           run.x[:, None, X_XV:X_XV + 4].transpose(0, 2, 1)], axis=2)
    return run, full


def test_bit_exact_on_a_closed_loop_trace_and_a_zero_block_is_afsmc_force_fixed():
    """The registry's afsmc-eq-fixed on a road (run_closed_loop): the stepwise model reproduces the
    fused run, the twin it bit for bit; the same gains with a zero equivalent block give the
    afsmc-force-fixed model (no block: stage E skipped) bit for bit on every output and internal."""
    run, full = _trace("afsmc-eq-fixed")
    assert run.controller == "afsmc-eq-fixed"
    fx, q = FixedForceController(GAINS), QuantisedForceReference(GAINS)
    zero = dataclasses.replace(GAINS, equivalent=tuple(
        dataclasses.replace(e, k_rel=0.0, c_rel=0.0, c_gnd=0.0, k_end=0.0) for e in GAINS.equivalent))
    fz, fn = FixedForceController(zero), FixedForceController(dataclasses.replace(GAINS, equivalent=None))
    assert fz.name == "afsmc-eq-fixed" and fn.name == "afsmc-force-fixed"
    other = [i for i in range(len(FI_NAMES)) if i not in EQ_COLS]
    moved = 0
    for k in range(full.shape[0]):
        uf = fx.step(full[k])
        q.step(full[k])
        _same(fx, q, k)
        assert np.array_equal(uf, run.u[k]) and np.array_equal(fx.diag, run.diag[k]), k
        uz, un = fz.step(full[k]), fn.step(full[k])
        assert np.array_equal(uz, un), k
        # the status alike but for the fade clamp's count (the fades run on a zero block too)
        assert np.array_equal(fz.internals, fn.internals), k
        assert np.array_equal(np.delete(fz.status, FSC_EQ_FADE), np.delete(fn.status, FSC_EQ_FADE)), k
        assert np.array_equal(fz.inner_internals[:, other], fn.inner_internals[:, other]), k
        assert np.array_equal(fz.inner_internals[:, FI_EQ_FD], fn.internals[:, I_FD]), k
        moved += int(np.count_nonzero(fx.inner_internals[:, FI_EQ_FD] != fx.internals[:, I_FD]))
    assert moved > full.shape[0]  # the stage did act on this road
    assert fx.status[0] & ops.FLAGS_ERROR == 0 and q.qstat[0] == 0


# ------------------------------------------------------------------------- fixed vs float closed loop
COMFORT = ("heave_wk_rms", "pitch_w_rms", "roll_w_rms", "tyre_load_rms_n", "travel_max_m")


def compare_eq_fixed_float(road, torque, speed, duration_s, seed, vehicle=None, runs=False):
    """(max relative metric difference incl. cost1, max |u_fixed - u_float| V, the fixed controller
    [, the float run, the fixed run if `runs`]) of afsmc-eq-fixed against afsmc-eq, same road,
    default gains, on `vehicle` (None: the nominal car; the controllers keep their nominal model)."""
    from closedloop.loop import run_closed_loop, run_controller
    from closedloop.registry import make_controller
    from plant.comfort import comfort_metrics
    from plant.metrics import costs
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams() if vehicle is None else vehicle
    ex = make_excitation(road, torque, duration_s=duration_s, speed_mps=speed, seed=seed, vehicle=v)
    a = run_closed_loop(v, ex, "afsmc-eq")
    ctrl = make_controller("afsmc-eq-fixed")
    b = run_controller(v, ex, ctrl, "afsmc-eq-fixed")
    ma, mb = comfort_metrics(a, v), comfort_metrics(b, v)
    rel = {k: abs(mb[k] / ma[k] - 1.0) for k in COMFORT}
    rel["cost1"] = abs(costs(b.Z, b.Z_dd, b.W)["cost1"] / costs(a.Z, a.Z_dd, a.W)["cost1"] - 1.0)
    du = float(np.max(np.abs(a.u - b.u)))
    return (rel, du, ctrl, a, b) if runs else (rel, du, ctrl)


def test_eq_fixed_matches_float_on_a_short_run():
    rel, du, ctrl = compare_eq_fixed_float("iso8608:D", "braking", 25.0, 1.5, 5)
    assert max(rel.values()) <= 0.01, rel
    assert du <= 0.5, du
    assert ctrl.status[0] & ops.FLAGS_ERROR == 0, ctrl.flags
    assert ctrl.saturations["eq_fd_guard"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("road", ["iso8608:B", "iso8608:C", "iso8608:D"])
@pytest.mark.parametrize("speed", [10.0, 20.0, 30.0])
@pytest.mark.parametrize("torque", [None, "braking+cornering"])
def test_eq_fixed_matches_float_iso8608_grid(road, speed, torque):
    seed = 500 + int(speed) + {"iso8608:B": 0, "iso8608:C": 1, "iso8608:D": 2}[road] * 100
    rel, du, ctrl = compare_eq_fixed_float(road, torque, speed, 5.0, seed)
    assert max(rel.values()) <= 0.01, rel
    assert du <= 0.5, du
    assert ctrl.status[0] & ops.FLAGS_ERROR == 0, ctrl.flags


def float_clamp_counts(a) -> dict:
    """Corner-samples on which the float afsmc-eq run `a` sits on its own clamps (its nominal
    InnerLoopConfig: u_max, fd_max = 0.9 Ap Psup, Kc u_max, [kff_min, kff_max])."""
    from firmware_model.force_loop import FD_FD, FD_KFF, FD_XVREF, InnerLoopConfig

    ic, eps = InnerLoopConfig(), 1e-9
    fd_max, xv_max = ic.fd_max_frac * ic.piston_area_m2 * ic.supply_pressure_pa, ic.valve_gain_m_per_v * ic.u_max_v
    kff = a.diag[:, :, FD_KFF]
    return {"u": int(np.sum(np.abs(a.u) >= ic.u_max_v * (1 - eps))),
            "fd_max": int(np.sum(np.abs(a.diag[:, :, FD_FD]) >= fd_max * (1 - eps))),
            "xv": int(np.sum(np.abs(a.diag[:, :, FD_XVREF]) >= xv_max * (1 - eps))),
            "kff": int(np.sum((kff <= ic.kff_min + eps) | (kff >= ic.kff_max - eps)))}


#: the integer model's counters that are guards or clamps of its own (no float counterpart): 0 always
FIXED_ONLY = ("dv", "qv_guard", "inc_guard", "eq_fd_guard")
#: The travel and speed fades' clamp at 1 (`eq_fade`) is a rounding guard: a few um above d_on
#: (or 1e-5 m/s above v_on) the float fade is 1 - 3e-5 per um while the quantised slope times the
#: remainder rounded onto its port can land one LSB above 1; the clamp returns 1, within the
#: stage's stated error (docs/fixed_point.md 8.7). It fires when a trajectory sits on that edge
#: (measured with the fifth session's gains: 1-2 times in 16000 corner-samples at 5 of the 19 plants,
#: 0 at the others), so it is bounded, not forbidden.
ROUNDING_GUARD_MAX = {"eq_fade": 4}


def check_corner(vehicle, duration_s=4.0):
    """afsmc-eq-fixed vs afsmc-eq on a robustness-corner plant (iso8608:D 30 m/s, braking +
    cornering, the range analysis' road, scripts/fixed_force_campaign.py eq-corners): metrics and
    cost1 within 1 %, no flag, the integer model's own guards and clamps silent, and each clamp the
    float design has fires in the fixed model only where the float one does: none if the float
    design has none, else the same count up to the samples at the saturation edges (the two runs
    differ by ~1e-4, which can move an edge by a sample: 2 % + 4). Returns the counters and du."""
    rel, du, ctrl, a, b = compare_eq_fixed_float("iso8608:D", "braking:0.5:2.0:0.2:2.0+cornering:0.4:6.0:0.2:2.0",
                                                 30.0, duration_s, 77, vehicle=vehicle, runs=True)
    assert max(rel.values()) <= 0.01, rel
    assert ctrl.status[0] & ops.FLAGS_ERROR == 0, ctrl.flags
    sat, flo = ctrl.saturations, float_clamp_counts(a)
    assert all(sat[k] == 0 for k in FIXED_ONLY), sat
    assert all(sat[k] <= n for k, n in ROUNDING_GUARD_MAX.items()), sat
    assert [int(ctrl.status[18]), int(ctrl.status[19])] == [sat["eq_fade"], sat["eq_fd_guard"]]
    for k, n in flo.items():
        assert (sat[k] == 0) if n == 0 else abs(sat[k] - n) <= 0.02 * n + 4, (k, sat[k], n)
    return sat, flo, du


def test_eq_fixed_at_a_robustness_corner_saturates_only_where_the_float_design_does():
    """The corner where the float design's clamps fire most (the plant needs more feedforward flow,
    body +15 %: u and kff at its bound); measured with the installed gains (ks 20): u 3422 / 3425,
    kff 15 / 15 corner-samples (fixed / float), metrics within 5.1e-4, du 0.30 V (fifth session's
    file, ks 15: u 3290 / 3295, kff 18 / 18, du 0.67 V). The outer Fd
    clamp (fd_max) fires in neither with these gains (c rear 2.1, mu front 6.0; the fourth
    session's c, mu ~10 reached it 53 times here): check_corner asserts it stays silent in the
    fixed model too; the clamp itself is exercised by tests/test_fixed_force.py (afsmc-force gains)."""
    from closedloop.force import robustness_corners
    from plant.params import VehicleParams

    v = dict(robustness_corners(VehicleParams()))["flow-need+ body+15%"]
    sat, flo, du = check_corner(v)
    assert flo["kff"] > 0 and flo["u"] > 0  # the case exercises the clamps
    assert sat["rad_floor"] == 0  # the float design's floor; where it fires the script compares it per sample


@pytest.mark.slow
@pytest.mark.parametrize("corner", range(19))
def test_eq_fixed_at_every_robustness_corner(corner):
    from closedloop.force import robustness_corners
    from plant.params import VehicleParams

    plants = [("nominal", VehicleParams())] + robustness_corners(VehicleParams())
    check_corner(plants[corner][1])


@pytest.mark.slow
def test_stage_e_bit_exact_and_bounded_on_long_sweeps():
    for seed in (11, 12, 13):
        fx, q = FixedForceController(GAINS), QuantisedForceReference(GAINS)
        for k, raw in enumerate(_sweep_frames(GAINS, n=3000, seed=seed)):
            fx.step(raw * LSB)
            q.step(raw * LSB)
            _same(fx, q, k)
        assert fx.status[0] & ops.FLAGS_ERROR == 0 and q.qstat[0] == 0


# ------------------------------------------------------------------------------------ registry
def test_registry_row():
    from closedloop import registry
    from firmware_model.force_loop import KIND_AFSMC_EQ
    from hil.nodes import FIXED_MODELS

    spec = registry.get("afsmc-eq-fixed")
    assert spec.family == registry.FAMILY_FORCE_FIXED and spec.kind == KIND_AFSMC_EQ and spec.inner_loop
    assert spec.frame_kind == "afsmc_eq" and spec.default_gains == "afsmc_eq.json" and not spec.batchable
    assert registry.resolve_gains("afsmc-eq-fixed") == registry.resolve_gains("afsmc-eq")
    assert "afsmc-eq-fixed" in FIXED_MODELS
    with pytest.raises(ConfigError, match="needs a gain set with an 'equivalent' block"):
        registry.make_controller("afsmc-eq-fixed", load_gains(GAINS_DIR / "afsmc_force.json"))
    assert isinstance(GAINS.equivalent[0], EquivalentGains)
