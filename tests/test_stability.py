"""The RK4 sub-step check (plant.stability, plant.sim.check_sub_step): the stability polynomial
against its textbook limits, the fastest modes against closed forms of the quarter car and the
bypass valve, and the refusal end to end (simulate, the batch evaluator; the CLI's one line is in
tests/test_cli_errors.py, test_unstable_step_is_one_line)."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from plant import model, stability
from plant.params import VehicleParams
from plant.sim import SimulationDiverged, StepUnstable, check_sub_step, make_excitation, simulate

H = 1e-4
#: The real root of R(z) = 1 other than 0 (RK4's stability interval on the negative real axis):
#: z^3 + 4 z^2 + 12 z + 24 = 0, from R(z) - 1 = z (24 + 12 z + 4 z^2 + z^3) / 24.
REAL_LIMIT = -2.785293563405282


def test_stability_polynomial_limits():
    # the real-axis limit solves a cubic: compare with numpy's roots, not a value typed from the code
    roots = np.roots([1.0, 4.0, 12.0, 24.0])
    real = roots[np.abs(roots.imag) < 1e-12].real
    assert real.size == 1 and math.isclose(real[0], REAL_LIMIT, rel_tol=1e-12)
    assert stability.rk4_amplification(REAL_LIMIT) == pytest.approx(1.0, abs=1e-12)
    assert stability.rk4_amplification(REAL_LIMIT * 1.001) > 1.0 > stability.rk4_amplification(REAL_LIMIT * 0.999)
    # on the imaginary axis |R(iy)|^2 = 1 - y^6/72 + y^8/576: 1 exactly at y = 2 sqrt 2
    y = 2.0 * math.sqrt(2.0)
    assert stability.rk4_amplification(1j * y) == pytest.approx(1.0, abs=1e-12)
    assert stability.rk4_amplification(1j * y * 1.001) > 1.0 > stability.rk4_amplification(1j * y * 0.999)
    # R(z) is exp(z)'s Taylor polynomial to 4th order: off |exp(z)| by at most ~|z|^5 / 120
    z = -0.01 + 0.02j
    assert stability.rk4_amplification(z) == pytest.approx(abs(np.exp(z)), abs=abs(z) ** 5 / 100)


def test_default_vehicle_is_stable_in_every_mode():
    p = VehicleParams().to_array()
    for mode in (model.ACT_NONE, model.ACT_HYDRAULIC, model.ACT_FORCE, model.ACT_BYPASS):
        assert stability.unstable_mode(p, mode, H) is None, mode
        check_sub_step(p, H, mode)


def test_bypass_limit_is_the_closed_form():
    """With the bypass open PL' = -BYPASS_RATE PL exactly: the step limit is REAL_LIMIT / -rate."""
    p = VehicleParams().to_array()
    bad = stability.unstable_mode(p, model.ACT_BYPASS, 3e-4)
    assert bad is not None
    mag, h_max, state = bad
    assert mag == pytest.approx(model.BYPASS_RATE_PER_S, rel=1e-9)
    assert h_max == pytest.approx(REAL_LIMIT / -model.BYPASS_RATE_PER_S, rel=1e-9)
    assert state.startswith("PL")
    # a run that may open the failsafe's bypass (a HIL session, a faulted run) is checked with it;
    # with a slower relief valve (its linear part has the same limit, 2.785 / g) the hydraulic
    # actuator alone is fine at 0.3 ms
    slow_relief = dataclasses.replace(VehicleParams(), relief_rate_per_s=1e3).to_array()
    check_sub_step(slow_relief, 3e-4, model.ACT_HYDRAULIC)
    with pytest.raises(StepUnstable, match="PL"):
        check_sub_step(slow_relief, 3e-4, model.ACT_HYDRAULIC, bypass=True)
    # and the relief's own limit: lambda ~ -(g + beta) once |PL| is past Psup + band
    bad = stability.unstable_mode(p, model.ACT_HYDRAULIC, 3e-4)
    assert bad is not None and bad[1] == pytest.approx(REAL_LIMIT / -(1e4 + VehicleParams().leak_beta_per_s), rel=2e-3)


def test_stiff_tyre_limit_matches_the_wheel_hop_closed_form():
    """A 1e11 N/m tyre (omega h = 5.3): the wheel hops against the tyre and the suspension, the body stays put
    (kt / ks ~ 5e6), so lambda is a root of mu s^2 + (cs + ct) s + (ks + kt)."""
    v = dataclasses.replace(VehicleParams(), tyre_stiffness_n_per_m=1e11)
    bad = stability.unstable_mode(v.to_array(), model.ACT_NONE, H)
    assert bad is not None
    mag, h_max, state = bad
    mu = v.unsprung_rear_kg  # the lighter wheel is the fastest
    lam = np.roots([mu, v.damper_rear_ns_per_m + v.tyre_damping_ns_per_m, v.spring_rear_n_per_m + v.tyre_stiffness_n_per_m])
    lam = lam[np.argmax(lam.imag)]
    assert mag == pytest.approx(abs(lam), rel=1e-4)
    # the step where lam h leaves the region, solved independently on the closed-form lambda
    from scipy.optimize import brentq

    h_ref = brentq(lambda h: stability.rk4_amplification(lam * h) - 1.0, 1e-7, 2.0 * math.sqrt(2.0) / abs(lam) * 1.5)
    assert h_max == pytest.approx(h_ref, rel=1e-4)
    assert state in ("W3", "W4")


def test_paired_step_is_checked_at_twice_the_sub_step():
    """plant.model pairs two sub-steps into one RK4 step of 2 dt_sub where the run is smooth, so a
    vehicle whose fastest mode is stable at dt_sub but not at 2 dt_sub is refused too, with the
    limit on dt_sub it implies. A 1.6e10 N/m tyre: the wheel hop's step limit (closed form, as
    above) lies between 0.1 and 0.2 ms."""
    v = dataclasses.replace(VehicleParams(), tyre_stiffness_n_per_m=1.6e10)
    mu = v.unsprung_rear_kg
    lam = np.roots([mu, v.damper_rear_ns_per_m + v.tyre_damping_ns_per_m, v.spring_rear_n_per_m + v.tyre_stiffness_n_per_m])
    lam = lam[np.argmax(lam.imag)]
    from scipy.optimize import brentq

    h_ref = brentq(lambda h: stability.rk4_amplification(lam * h) - 1.0, 1e-7, 2.0 * math.sqrt(2.0) / abs(lam) * 1.5)
    assert H < h_ref < 2 * H
    p = v.to_array()
    assert stability.unstable_mode(p, model.ACT_NONE, H) is None  # the sub-step alone is fine
    with pytest.raises(StepUnstable, match="paired step") as err:
        check_sub_step(p, H, model.ACT_NONE)
    limit = float(re.search(r"stable up to dt_sub_s = ([0-9.e+-]+) s", str(err.value)).group(1))
    assert limit == pytest.approx(h_ref / 2, rel=1e-2)
    check_sub_step(p, 0.45 * h_ref, model.ACT_NONE)  # pairs of 0.9 h_ref: accepted


def test_an_unstable_vehicle_is_not_the_integrators_business():
    """A negative spring is the car's own instability: no refusal; it diverges at run time."""
    from plant.params import P_KS

    p = VehicleParams().to_array()
    p[P_KS:P_KS + 2] = -5e5  # past VehicleParams' validation: the kernels' parameter array
    lam = np.linalg.eigvals(stability.jacobian(p, model.ACT_NONE))
    assert lam.real.max() > 1.0  # the car really is unstable ...
    assert stability.unstable_mode(p, model.ACT_NONE, H) is None  # ... and that is not the step's fault


def test_simulate_and_batch_refuse_a_step_the_plant_cannot_take():
    stiff = dataclasses.replace(VehicleParams(), tyre_stiffness_n_per_m=1e12)
    exc = make_excitation("iso8608:C", duration_s=0.05, speed_mps=20.0, seed=1)
    with pytest.raises(StepUnstable, match=r"W\d .*stable up to .*tyre_stiffness_n_per_m"):
        simulate(stiff, exc)
    assert issubclass(StepUnstable, SimulationDiverged)  # recorded as diverged by campaigns / the tuner
    from closedloop.evaluate import evaluate_batch

    res = evaluate_batch([VehicleParams(), stiff], [exc, exc], "passive", np.zeros((1, 4, 8)))
    assert res.diverged.tolist() == [[False, True]]
    assert np.isfinite(res.cost1[0, 0]) and np.isinf(res.cost1[0, 1])
