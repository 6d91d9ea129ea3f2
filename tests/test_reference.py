"""The float reference kernel: stage-by-stage hand values, an independent slow implementation,
the phi_hat recursion in closed form, saturation, passive, reset, and no allocation per step."""

import math

import numpy as np
import pytest
from numba import njit
from numba.core.runtime import _nrt_python, rtsys

from firmware_model import config as cfgmod
from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from afsmc_common import ConfigError
from firmware_model.gains import CORNER_NAMES, GainSet, default_gains, paper_table_iv

H = 1e-3
MSJ = 290.0
FREF = 3.35e-4 * 10342500.0
GAINS = {"Kp": 12.0, "Ki": 5.0, "Kd": 2.0, "lambda": 0.6, "eta": 0.4, "c": 4.0, "gamma": 0.8, "mu": 3.0}


def _afsmc(**over):
    d = dict(GAINS)
    d.update(over)
    return GainSet.uniform("afsmc", d)


def _brute_xi2(z, zd, w, wd, scales=(0.05, 0.5, 0.05, 1.0), clip=1.5):
    """625 products with math.exp, from the physical signals (independent of fuzzy.py)."""
    x = [min(max(v / s, -clip), clip) for v, s in zip((z, zd, w, wd), scales)]
    mu = [[math.exp(-(((xi - c) / 0.25) ** 2)) for c in (-1.0, -0.5, 0.0, 0.5, 1.0)] for xi in x]
    p = np.array([a * b * c * d for a in mu[0] for b in mu[1] for c in mu[2] for d in mu[3]])
    xi = p / p.sum()
    return float(xi @ xi)


class SlowController:
    """The equations of docs/controller.md, one corner, plain Python, unbounded lists."""

    def __init__(self, g, kind, memory_len, u_max=10.0, i_clamp=10.0):
        self.g, self.kind, self.mem, self.u_max, self.i_clamp = g, kind, memory_len, u_max, i_clamp
        self.phi = 0.0
        self.errors = []

    @staticmethod
    def _w(a, n):
        w = [1.0]
        for j in range(1, n):
            w.append(w[-1] * (1.0 - (1.0 + a) / j))
        return [v * H ** (-a) for v in w]

    def step(self, z, zd, w, wd, f):
        g = self.g
        s = zd + g["c"] * z
        if self.kind == "afsmc":
            xi2 = _brute_xi2(z, zd, w, wd)
            phi = self.phi
            fd = MSJ * (-0.5 * s * phi * xi2 - g["c"] * zd - g["mu"] * s)
            self.phi = phi + H * (g["gamma"] / 2 * s * s * xi2 - 2 * g["mu"] * phi)
        else:
            xi2 = phi = 0.0
            fd = MSJ * (-g["c"] * zd - g["K"] * max(-1.0, min(1.0, s / g["Phi"])))
        e = (fd - f) / FREF
        self.errors.append(e)
        past = self.errors[::-1][: self.mem]
        d_int = sum(wj * ej for wj, ej in zip(self._w(-g["lambda"], self.mem), past))
        d_der = sum(wj * ej for wj, ej in zip(self._w(g["eta"], self.mem), past))
        ui = max(-self.i_clamp, min(self.i_clamp, g["Ki"] * d_int))
        uu = g["Kp"] * e + ui + g["Kd"] * d_der
        return max(-self.u_max, min(self.u_max, uu)), dict(fd=fd, s=s, phi=phi, xi2=xi2, e=e, uu=uu, ui=ui)


def _random_sensors(rng, n):
    s = np.zeros((n, 4, 5))
    s[..., 0] = rng.normal(0, 0.02, (n, 4))
    s[..., 1] = rng.normal(0, 0.2, (n, 4))
    s[..., 2] = rng.normal(0, 0.03, (n, 4))
    s[..., 3] = rng.normal(0, 0.6, (n, 4))
    s[..., 4] = rng.normal(0, 300.0, (n, 4))
    return s


def test_fref_is_the_plants_peak_actuator_force():
    from plant.params import VehicleParams

    assert cfgmod.FREF_N == pytest.approx(VehicleParams().peak_actuator_force_n, rel=1e-15)
    assert ControllerConfig().msj_kg == 290.0


def test_first_two_steps_by_hand():
    g = GAINS
    ctrl = ref.ReferenceController(_afsmc(), kind="afsmc")
    sens = np.array([[0.01, 0.1, -0.02, 0.3, 150.0]] * 4)
    u1 = ctrl.step(sens)
    d = ctrl.diag
    s1 = 0.1 + 4.0 * 0.01
    xi2 = _brute_xi2(0.01, 0.1, -0.02, 0.3)
    fd1 = MSJ * (-4.0 * 0.1 - 3.0 * s1)  # phi_hat(0) = 0: Fd uses phi_hat before the update
    e1 = (fd1 - 150.0) / FREF
    # one sample of history: D^a e = h^-a e
    uu1 = g["Kp"] * e1 + g["Ki"] * H**0.6 * e1 + g["Kd"] * H**-0.4 * e1
    expect = {ref.D_S: s1, ref.D_XI2: xi2, ref.D_PHI: 0.0, ref.D_FD: fd1, ref.D_E: e1,
              ref.D_UP: g["Kp"] * e1, ref.D_UI: g["Ki"] * H**0.6 * e1, ref.D_UD: g["Kd"] * H**-0.4 * e1,
              ref.D_U_UNSAT: uu1, ref.D_U: max(-10, min(10, uu1))}
    for col, v in expect.items():
        np.testing.assert_allclose(d[:, col], v, rtol=1e-12, atol=1e-300, err_msg=f"diag column {col}")
    np.testing.assert_allclose(u1, expect[ref.D_U], rtol=1e-12)
    phi2 = H * (0.8 / 2 * s1 * s1 * xi2)
    np.testing.assert_allclose(ctrl.phi_hat, phi2, rtol=1e-12)

    sens2 = np.array([[0.012, 0.08, -0.01, 0.1, 100.0]] * 4)
    ctrl.step(sens2)
    d = ctrl.diag
    s2 = 0.08 + 4.0 * 0.012
    xi2b = _brute_xi2(0.012, 0.08, -0.01, 0.1)
    fd2 = MSJ * (-0.5 * s2 * phi2 * xi2b - 4.0 * 0.08 - 3.0 * s2)
    e2 = (fd2 - 100.0) / FREF
    # w_1 of D^-lambda is lambda, w_1 of D^eta is -eta
    d_int = H**0.6 * (e2 + 0.6 * e1)
    d_der = H**-0.4 * (e2 - 0.4 * e1)
    np.testing.assert_allclose(d[:, ref.D_PHI], phi2, rtol=1e-12)
    np.testing.assert_allclose(d[:, ref.D_FD], fd2, rtol=1e-12)
    np.testing.assert_allclose(d[:, ref.D_UI], g["Ki"] * d_int, rtol=1e-12)
    np.testing.assert_allclose(d[:, ref.D_UD], g["Kd"] * d_der, rtol=1e-12)


def test_smc_stage_by_hand_inside_and_outside_the_boundary_layer():
    gs = GainSet.uniform("smc", {"Kp": 10, "Ki": 1, "Kd": 1, "lambda": 0.5, "eta": 0.5, "c": 3, "K": 4, "Phi": 0.1})
    ctrl = ref.ReferenceController(gs)
    assert ctrl.name == "smc"
    sens = np.zeros((4, 5))
    sens[:, 0] = [0.001, 0.01, -0.05, 0.0]
    sens[:, 1] = [0.02, 0.3, 0.0, -0.05]
    ctrl.step(sens)
    d = ctrl.diag
    s = sens[:, 1] + 3 * sens[:, 0]
    fd = MSJ * (-3 * sens[:, 1] - 4 * np.clip(s / 0.1, -1, 1))
    np.testing.assert_allclose(d[:, ref.D_S], s, rtol=1e-15)
    np.testing.assert_allclose(d[:, ref.D_FD], fd, rtol=1e-13)
    assert np.all(d[:, ref.D_PHI] == 0) and np.all(d[:, ref.D_XI2] == 0)
    assert abs(s[0] / 0.1) < 1 and abs(s[1] / 0.1) > 1 and abs(s[2] / 0.1) > 1  # both regimes seen


@pytest.mark.parametrize("kind", ["afsmc", "smc"])
def test_matches_an_independent_slow_implementation_over_many_steps(kind):
    rng = np.random.default_rng(7)
    if kind == "afsmc":
        gains = paper_table_iv()
    else:
        gains = default_gains("smc")
    mem = 50  # the ring wraps four times
    ctrl = ref.ReferenceController(gains, kind=kind, config=ControllerConfig(memory_len=mem))
    keys = gains.corners[0].keys()
    slow = [SlowController(dict(zip(keys, c.to_tuple())), kind, mem) for c in gains.corners]
    seq = _random_sensors(rng, 200)
    for k in range(seq.shape[0]):
        u = ctrl.step(seq[k])
        d = ctrl.diag
        for c in range(4):
            us, ds = slow[c].step(*seq[k, c])
            for col, key in ((ref.D_FD, "fd"), (ref.D_PHI, "phi"), (ref.D_XI2, "xi2"), (ref.D_E, "e"),
                             (ref.D_UI, "ui"), (ref.D_U_UNSAT, "uu"), (ref.D_S, "s")):
                assert d[c, col] == pytest.approx(ds[key], rel=1e-9, abs=1e-12), (k, c, key)
            assert u[c] == pytest.approx(us, rel=1e-9, abs=1e-12)


def test_brute_force_kind_agrees_with_the_firmware_path():
    rng = np.random.default_rng(11)
    seq = _random_sensors(rng, 300)
    seq[::7, :, :4] *= 40  # far out of the membership range now and then
    a = ref.ReferenceController(paper_table_iv(), kind="afsmc")
    b = ref.ReferenceController(paper_table_iv(), kind="afsmc-brute")
    for k in range(seq.shape[0]):
        ua, ub = a.step(seq[k]), b.step(seq[k])
        np.testing.assert_allclose(a.diag[:, ref.D_XI2], b.diag[:, ref.D_XI2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ua, ub, rtol=1e-10, atol=1e-12)


def test_phi_hat_recursion_matches_its_closed_form():
    # Constant sensors: s and xi2 constant, phi(k+1) = (1 - 2 mu h) phi(k) + h gamma/2 s^2 xi2, phi(0) = 0
    # so phi(k) = gamma s^2 xi2 / (4 mu) (1 - (1 - 2 mu h)^k).
    gamma, mu, c = 0.9, 7.0, 2.0
    ctrl = ref.ReferenceController(_afsmc(gamma=gamma, mu=mu, c=c), kind="afsmc")
    sens = np.array([[0.02, -0.3, 0.01, 0.2, 0.0]] * 4)
    s = -0.3 + c * 0.02
    xi2 = _brute_xi2(0.02, -0.3, 0.01, 0.2)
    phis = []
    for _ in range(2000):
        ctrl.step(sens)
        phis.append(ctrl.diag[0, ref.D_PHI])
    k = np.arange(2000)
    closed = gamma * s * s * xi2 / (4 * mu) * (1 - (1 - 2 * mu * H) ** k)
    np.testing.assert_allclose(phis, closed, rtol=1e-11, atol=1e-18)
    assert phis[-1] == pytest.approx(gamma * s * s * xi2 / (4 * mu), rel=1e-10)  # converged: (1-0.014)^2000


def test_saturation_and_integral_clamp():
    ctrl = ref.ReferenceController(_afsmc(Kp=500, Ki=500, **{"lambda": 1.0}), kind="afsmc")
    big = np.array([[0.0, 0.0, 0.0, 0.0, -3000.0]] * 4)  # e = +3000/Fref = 0.87: Kp e = 433 V
    for _ in range(100):
        u = ctrl.step(big)
    d = ctrl.diag
    assert np.all(u == 10.0) and np.all(d[:, ref.D_U] == 10.0)
    assert np.all(d[:, ref.D_U_UNSAT] > 10.0)
    # lambda = 1: the integral is h * sum of 100 samples of e = 0.087, Ki * 0.087 = 43 V, clamped to 10 V
    assert np.all(d[:, ref.D_UI] == 10.0)
    u = ctrl.step(-big)
    assert np.all(u == -10.0)
    loose = ref.ReferenceController(_afsmc(Kp=500, Ki=500, **{"lambda": 1.0}), kind="afsmc",
                                    config=ControllerConfig(integral_clamp_v=math.inf, u_max_v=5.0))
    for _ in range(100):
        u = loose.step(big)
    assert loose.diag[0, ref.D_UI] == pytest.approx(500 * 100 * H * 3000 / FREF, rel=1e-12)
    assert np.all(u == 5.0)


def test_passive_gives_zero_and_touches_nothing():
    ctrl = ref.ReferenceController(None, kind=ref.KIND_PASSIVE)
    assert ctrl.name == "passive"
    rng = np.random.default_rng(0)
    for sens in _random_sensors(rng, 20):
        assert np.all(ctrl.step(sens) == 0.0)
    assert np.all(ctrl.diag == 0.0)
    _, _, _, state, hist, pos = ctrl.kernel_args()
    assert np.all(state == 0) and np.all(hist == 0) and pos[0] == 0


def test_reset_restores_the_power_on_state():
    rng = np.random.default_rng(5)
    seq = _random_sensors(rng, 150)
    ctrl = ref.ReferenceController(paper_table_iv(), config=ControllerConfig(memory_len=64))
    first = np.array([ctrl.step(s) for s in seq])
    assert np.any(ctrl.phi_hat != 0)
    ctrl.reset()
    fresh = ref.ReferenceController(paper_table_iv(), config=ControllerConfig(memory_len=64))
    for a, b in zip(ctrl.kernel_args(), fresh.kernel_args()):
        np.testing.assert_array_equal(a, b)
    again = np.array([ctrl.step(s) for s in seq])
    np.testing.assert_array_equal(first, again)


def test_corners_are_independent():
    rng = np.random.default_rng(9)
    seq = _random_sensors(rng, 120)
    perm = [2, 0, 3, 1]
    gs = paper_table_iv()
    permuted = GainSet("afsmc", tuple(gs.corners[i] for i in perm))
    a = ref.ReferenceController(gs, config=ControllerConfig(memory_len=40))
    b = ref.ReferenceController(permuted, config=ControllerConfig(memory_len=40))
    for s in seq:
        ua = a.step(s)
        ub = b.step(s[perm])
        np.testing.assert_array_equal(ua[perm], ub)


def test_kernel_args_are_the_controllers_own_arrays():
    rng = np.random.default_rng(4)
    seq = _random_sensors(rng, 80)
    a = ref.ReferenceController(paper_table_iv(), config=ControllerConfig(memory_len=30))
    b = ref.ReferenceController(paper_table_iv(), config=ControllerConfig(memory_len=30))
    u = np.zeros(4)
    diag = np.zeros((4, ref.N_DIAG))
    for s in seq:
        ua = a.step(s)
        ref.step_kernel(b.kind_code, s, *b.kernel_args(), u, diag)
        np.testing.assert_array_equal(ua, u)
    np.testing.assert_array_equal(a.phi_hat, b.phi_hat)
    np.testing.assert_array_equal(a.diag, diag)


@njit(cache=True)
def drive(kind, seq, n, gains, cfg, gl_w, state, hist, pos, u, diag):
    acc = 0.0
    for k in range(n):
        ref.step_kernel(kind, seq[k % seq.shape[0]], gains, cfg, gl_w, state, hist, pos, u, diag)
        acc += u[0]
    return acc


@njit(cache=True)
def _allocating(n):
    acc = 0.0
    for k in range(n):
        acc += np.zeros(3)[0]
    return acc


def test_kernel_does_not_allocate():
    seq = _random_sensors(np.random.default_rng(1), 256)
    was = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    try:
        # The probe can see an allocation ...
        _allocating(1)
        before = rtsys.get_allocation_stats()
        _allocating(10)
        assert rtsys.get_allocation_stats().alloc - before.alloc == 10
        # ... and steps make none: a call costs the same (the boundary's array wrappers, one per
        # array argument) whether it runs 10 steps or 1e5.
        for kind in ("afsmc", "smc"):
            ctrl = ref.ReferenceController(default_gains(kind))
            u = np.zeros(4)
            diag = np.zeros((4, ref.N_DIAG))
            deltas = []
            for n in (10, 100_000):
                before = rtsys.get_allocation_stats()
                drive(ctrl.kind_code, seq, n, *ctrl.kernel_args(), u, diag)
                after = rtsys.get_allocation_stats()
                deltas.append((after.alloc - before.alloc, after.mi_alloc - before.mi_alloc))
                assert after.alloc - after.free == before.alloc - before.free  # nothing leaked
            assert deltas[0] == deltas[1], (kind, deltas)
            assert deltas[0][0] <= 9  # at most one per array argument
    finally:
        if not was:
            _nrt_python.memsys_disable_stats()


def test_wrapper_validation():
    ctrl = ref.ReferenceController(paper_table_iv())
    with pytest.raises(ConfigError, match=r"shape \(4, 5\)"):
        ctrl.step(np.zeros((4, 4)))
    bad = np.zeros((4, 5))
    bad[2, 1] = np.nan
    with pytest.raises(ConfigError, match="sensor Zd of corner RR"):
        ctrl.step(bad)
    with pytest.raises(ConfigError, match="gains are for controller 'afsmc'"):
        ref.ReferenceController(paper_table_iv(), kind="smc")
    with pytest.raises(ConfigError, match="kind 'lqr'"):
        ref.ReferenceController(paper_table_iv(), kind="lqr")
    with pytest.raises(ConfigError, match="kind 7"):
        ref.ReferenceController(paper_table_iv(), kind=7)
    # None gains: the kind's defaults
    assert ref.ReferenceController(None, kind=ref.KIND_SMC).gains == default_gains("smc")
    assert ref.ReferenceController(None, kind="afsmc").gains == default_gains("afsmc")
    assert CORNER_NAMES[2] == "RR"


def test_config_packing_and_validation():
    c = ControllerConfig(memory_len=16, zd_scale_mps=0.25, u_max_v=8.0)
    a = c.to_array()
    assert a.shape == (cfgmod.N_CFG,)
    assert a[cfgmod.C_H] == 1e-3 and a[cfgmod.C_MSJ] == 290.0 and a[cfgmod.C_UMAX] == 8.0
    assert a[cfgmod.C_ICLAMP] == 8.0  # None -> u_max
    assert a[cfgmod.C_INV_FREF] == 1.0 / FREF
    assert a[cfgmod.C_INV_SCALE + ref.S_ZD] == 4.0 and a[cfgmod.C_INV_SCALE + ref.S_Z] == 20.0
    assert a[cfgmod.C_CLIP] == 1.5
    ctrl = ref.ReferenceController(paper_table_iv(), config=c)
    assert ctrl.kernel_args()[2].shape == (4, 2, 16) and ctrl.kernel_args()[4].shape == (4, 16)
    for field, value, text in (("h_s", 0.5, r"'h_s' = 0.5 is out of range \[1e-05, 0.01\]"),
                               ("memory_len", 0, r"'memory_len' = 0 is out of range \[1, 100000\]"),
                               ("memory_len", 2.5, "must be an integer"),
                               ("fuzzy_clip", 3.0, r"'fuzzy_clip' = 3.0 is out of range \[1, 2\]"),
                               ("u_max_v", "10", "must be a number"),
                               ("z_scale_m", math.nan, "'z_scale_m' = nan")):
        with pytest.raises(ConfigError, match=text):
            ControllerConfig(**{field: value})
