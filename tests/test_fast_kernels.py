"""The float kernels' fast forms (tenth session, issue 15) against the formulas they replaced.

The GL sums became one vectorised pass over a shift register (`fractional.gl_step`, LLVM free
to reassociate and fuse), and the fuzzy basis one `exp` per input on the uniform grid of
centres (`fuzzy.xi2_grid`). Both change the last bits. The old formulas are kept here, written
out in full (`old_step`, `old_xi2`, `old_gl_pair`: the step kernel as it was at 6fd55eb), and
every difference is held to a bound derived from a rounding-error analysis (u = 2^-53, first
order; gamma_n = n u / (1 - n u)):

- a dot product of n products in any order, with or without FMA, is within gamma_n sum |w_j e_j|
  of the exact one (Higham, Accuracy and Stability, 3.1), so the two GL forms differ by at most
  twice that on the same history;
- `xi2_grid` is within XI2_GRID_REL of the exact xi^T xi (derivation at XI2_GRID_REL), the stage
  form within `old_xi2_rel_bound(x)` (per membership: the argument (4 (x - c))^2 carries 3u of
  relative error, so exp's result carries 3u d^2 + 2u; the normalised sum of squares weighs each
  membership's error by its share);
- through the step, each stage's bound is propagated to the next (`propagated_bounds`): the
  adaptive law (contractive, positive terms), Fd, the force error, the GL history (the bound of
  every past e, weighted by |w_j|), the clamps (1-Lipschitz), each stage's own rounding of both
  kernels added.

The exact references are numpy longdouble (64-bit mantissa, 2^11 times finer than u).
"""

import math

import numpy as np
import pytest
from numba import njit

from firmware_model import force_loop as fl
from firmware_model import fractional as fr
from firmware_model import fuzzy
from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from firmware_model.gains import default_gains, paper_table_iv

U = 2.0**-53


def gamma(n):
    return n * U / (1.0 - n * U)


# ---- the old formulas (6fd55eb), written out ------------------------------------------------


@njit(cache=True)
def _old_q(x):
    """sum_k nu_k^2 of one input: memberships, normalise, sum_sq in the stage order."""
    m0 = math.exp(-(((x - -1.0) * 4.0) * ((x - -1.0) * 4.0)))
    m1 = math.exp(-(((x - -0.5) * 4.0) * ((x - -0.5) * 4.0)))
    m2 = math.exp(-(((x - 0.0) * 4.0) * ((x - 0.0) * 4.0)))
    m3 = math.exp(-(((x - 0.5) * 4.0) * ((x - 0.5) * 4.0)))
    m4 = math.exp(-(((x - 1.0) * 4.0) * ((x - 1.0) * 4.0)))
    inv = 1.0 / ((((m0 + m1) + m2) + m3) + m4)
    n0, n1, n2, n3, n4 = m0 * inv, m1 * inv, m2 * inv, m3 * inv, m4 * inv
    return (((n0 * n0 + n1 * n1) + n2 * n2) + n3 * n3) + n4 * n4


@njit(cache=True)
def old_xi2(x0, x1, x2, x3):
    return ((_old_q(x0) * _old_q(x1)) * _old_q(x2)) * _old_q(x3)


@njit(cache=True)
def old_gl_pair(gl_w, c, hist, pos):
    """The sequential newest-first sums over a (4, L) ring, newest at hist[c, pos]."""
    n = hist.shape[1]
    acc_i = 0.0
    acc_d = 0.0
    for j in range(pos + 1):
        e = hist[c, pos - j]
        acc_i += gl_w[c, 0, j] * e
        acc_d += gl_w[c, 1, j] * e
    for j in range(pos + 1, n):
        e = hist[c, pos - j + n]
        acc_i += gl_w[c, 0, j] * e
        acc_d += gl_w[c, 1, j] * e
    return acc_i, acc_d


def _clamp(v, lim):
    return min(max(v, -lim), lim)


@njit(cache=True)
def old_step(kind, sensors, gains, cfg, gl_w, state, hist, pos, u_out, diag):
    """reference.step_kernel at 6fd55eb for KIND_SMC / KIND_AFSMC (the same expressions)."""
    p = pos[0]
    n_mem = hist.shape[1]
    h, msj, inv_fref, u_max, i_clamp, clip = cfg[0], cfg[1], cfg[2], cfg[3], cfg[4], cfg[9]
    for c in range(4):
        z = sensors[c, 0]
        zd = sensors[c, 1]
        slope = gains[c, ref.G_C]
        s = zd + slope * z
        if kind == ref.KIND_SMC:
            phi = 0.0
            xi2 = 0.0
            v = s / gains[c, ref.G_PHI]
            sat = 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
            fd = msj * ((-(slope * zd)) - gains[c, ref.G_K] * sat)
        else:
            xs = np.empty(4)  # (test code: allocation allowed)
            for i in range(4):
                v = sensors[c, i] * cfg[5 + i]
                xs[i] = clip if v > clip else (-clip if v < -clip else v)
            xi2 = old_xi2(xs[0], xs[1], xs[2], xs[3])
            mu = gains[c, ref.G_MU]
            phi = state[c, 0]
            adapt = ((0.5 * s) * phi) * xi2
            fd = msj * (((-adapt) - slope * zd) - mu * s)
            rate = ((0.5 * gains[c, ref.G_GAMMA]) * (s * s)) * xi2 - (2.0 * mu) * phi
            state[c, 0] = phi + h * rate
        e = (fd - sensors[c, 4]) * inv_fref
        hist[c, p] = e
        d_int, d_der = old_gl_pair(gl_w, c, hist, p)
        up = gains[c, ref.G_KP] * e
        v = gains[c, ref.G_KI] * d_int
        ui = i_clamp if v > i_clamp else (-i_clamp if v < -i_clamp else v)
        ud = gains[c, ref.G_KD] * d_der
        u_unsat = (up + ui) + ud
        u = u_max if u_unsat > u_max else (-u_max if u_unsat < -u_max else u_unsat)
        u_out[c] = u
        diag[c, ref.D_FD] = fd
        diag[c, ref.D_S] = s
        diag[c, ref.D_PHI] = phi
        diag[c, ref.D_XI2] = xi2
        diag[c, ref.D_E] = e
        diag[c, ref.D_U] = u
        diag[c, ref.D_U_UNSAT] = u_unsat
        diag[c, ref.D_UP] = up
        diag[c, ref.D_UI] = ui
        diag[c, ref.D_UD] = ud
    pos[0] = p + 1 if p + 1 < n_mem else 0


# ---- exact references and the bounds --------------------------------------------------------

CENTRES = np.array([-1.0, -0.5, 0.0, 0.5, 1.0], dtype=np.longdouble)


def exact_memberships(x):
    """(..., 5) memberships in longdouble from double inputs (x - c is exact in 64 bits)."""
    d = (np.asarray(x, dtype=np.longdouble)[..., None] - CENTRES) * 4
    return np.exp(-(d * d)), d


def exact_q(x):
    m, _ = exact_memberships(x)
    return (m * m).sum(-1) / m.sum(-1) ** 2


def exact_xi2(xs):
    """xs (..., 4) -> exact xi^T xi (longdouble)."""
    return np.prod(exact_q(xs), axis=-1)


#: |xi2_grid - xi2| / xi2, first order. Per input, with exp within 1 ulp (2u relative) and every
#: product and sum rounded once: t 2u; t^2 5u; v1 = t K1 4u (K1 rounded: u); v3 = t^2 v1 10u;
#: v4 = (t^2)^2 K2 13u; their sum S (positive terms, 4 additions) 17u; the squares' sum Q 27u + 4u
#: = 31u. Per corner: ((S0 S1)(S2 S3))^2 2 (4 x 17u + 3u) + u = 143u; (Q0 Q1)(Q2 Q3) 4 x 31u + 3u
#: = 127u; the quotient 127u + 143u + u.
XI2_GRID_REL = 271 * U


def old_xi2_rel_bound(xs):
    """|old_xi2 - xi2| / xi2 bound for xs (..., 4), first order (module docstring).

    q = Q / S^2 with Q = sum m^2, S = sum m: d(ln q) = sum_k 2 (m_k^2 / Q - m_k / S) delta_k,
    delta_k = 3u d_k^2 + 2u the membership's relative error; then the evaluation's own rounding
    of S (4u), 1/S (u), the five nu (u each, and the error of 1/S in each), the squares (u) and
    their sum (4u): with exact memberships at most 16u. Four inputs and 3 products."""
    m, d = exact_memberships(xs)
    m, d = m.astype(float), d.astype(float)
    q_sum, s_sum = (m * m).sum(-1, keepdims=True), m.sum(-1, keepdims=True)
    weight = 2.0 * np.abs(m * m / q_sum - m / s_sum)
    per_input = (weight * (3.0 * U * d * d + 2.0 * U)).sum(-1) + 16.0 * U
    return per_input.sum(-1) + 3.0 * U


def fuzzy_inputs(sensors, cfg):
    """(N, 4 corners, 4 inputs) scaled and clipped, as stage 1 computes them."""
    x = sensors[..., :4] * cfg[ref.C_INV_SCALE : ref.C_INV_SCALE + 4]
    return np.clip(x, -cfg[ref.C_CLIP], cfg[ref.C_CLIP])


def propagated_bounds(seq, gains, cfg, gl_w, diag_old, kind):
    """Per step and corner, bounds on |new - old| of phi, xi2, fd, e, u_I, u_D, u (module
    docstring), from the old kernel's values (first order) and the inputs."""
    n, L = seq.shape[0], gl_w.shape[2]
    h, msj, inv_fref = cfg[ref.C_H], cfg[ref.C_MSJ], cfg[ref.C_INV_FREF]
    g = gains
    afsmc = kind == ref.KIND_AFSMC
    b_xi = np.zeros((n, 4))
    if afsmc:
        x = fuzzy_inputs(seq, cfg)
        b_xi = (XI2_GRID_REL + old_xi2_rel_bound(x)) * diag_old[:, :, ref.D_XI2]
    out = {k: np.zeros((n, 4)) for k in ("phi", "xi2", "fd", "e", "ui", "ud", "u")}
    out["xi2"] = b_xi
    abs_w = np.abs(gl_w)
    b_e_hist = np.zeros((4, L))  # newest first
    e_hist = np.zeros((4, L))
    b_phi = np.zeros(4)
    gl_round = 2.0 * gamma(L + 1)
    for k in range(n):
        d = diag_old[k]
        s, phi, xi2, fd, e = d[:, ref.D_S], d[:, ref.D_PHI], d[:, ref.D_XI2], d[:, ref.D_FD], d[:, ref.D_E]
        zd, f = seq[k, :, 1], seq[k, :, 4]
        if afsmc:
            out["phi"][k] = b_phi
            a = 0.5 * s * phi * xi2
            b_a = np.abs(0.5 * s) * (b_phi * xi2 + phi * b_xi[k]) + 2 * 3 * U * np.abs(a)
            out["fd"][k] = msj * b_a + 2 * 5 * U * msj * (np.abs(a) + np.abs(g[:, ref.G_C] * zd) + np.abs(g[:, ref.G_MU] * s))
            # next phi: phi + h ((0.5 gamma) s^2 xi2 - (2 mu) phi), 1 - 2 mu h in (0, 1)
            adapt = 0.5 * g[:, ref.G_GAMMA] * s * s
            b_phi = (np.abs(1.0 - 2.0 * g[:, ref.G_MU] * h) * b_phi + h * adapt * b_xi[k]
                     + 2 * 6 * U * (np.abs(phi) + h * adapt * xi2 + h * 2.0 * g[:, ref.G_MU] * np.abs(phi)))
        b_e = inv_fref * out["fd"][k] + 2 * 2 * U * inv_fref * (np.abs(fd) + np.abs(f))
        out["e"][k] = b_e
        b_e_hist = np.roll(b_e_hist, 1, axis=1)
        e_hist = np.roll(e_hist, 1, axis=1)
        b_e_hist[:, 0], e_hist[:, 0] = b_e, e
        b_d = (abs_w * b_e_hist[:, None, :]).sum(-1) + gl_round * (abs_w * np.abs(e_hist)[:, None, :]).sum(-1)
        b_d = b_d * (1.0 + 1e-9)  # the bound's own float evaluation
        b_up = np.abs(g[:, ref.G_KP]) * b_e + 2 * U * np.abs(d[:, ref.D_UP])
        out["ui"][k] = np.abs(g[:, ref.G_KI]) * b_d[:, 0] + 2 * U * np.abs(d[:, ref.D_UI])
        out["ud"][k] = np.abs(g[:, ref.G_KD]) * b_d[:, 1] + 2 * U * np.abs(d[:, ref.D_UD])
        terms = np.abs(d[:, ref.D_UP]) + np.abs(d[:, ref.D_UI]) + np.abs(d[:, ref.D_UD])
        out["u"][k] = b_up + out["ui"][k] + out["ud"][k] + 2 * 2 * U * terms
    return out


# ---- sequences ------------------------------------------------------------------------------


def random_sensors(n, seed):
    rng = np.random.default_rng(seed)
    s = np.zeros((n, 4, 5))
    s[..., 0] = rng.normal(0, 0.03, (n, 4))
    s[..., 1] = rng.normal(0, 0.3, (n, 4))
    s[..., 2] = rng.normal(0, 0.04, (n, 4))
    s[..., 3] = rng.normal(0, 0.8, (n, 4))
    s[..., 4] = rng.normal(0, 600.0, (n, 4))
    s[::11, :, :4] *= 30  # beyond the clip now and then
    return s


_CLOSED = {}


def closed_loop_sensors(n=2500):
    """What the float AFSMC's sensors read on iso8608:C at 20 m/s (the shipped gains), n samples."""
    if "s" not in _CLOSED:
        from closedloop.loop import run_closed_loop
        from plant.params import VehicleParams
        from plant.sim import make_excitation

        v = VehicleParams()
        ex = make_excitation("iso8608:C", None, duration_s=n * 1e-3, speed_mps=20.0, seed=3, vehicle=v)
        _CLOSED["s"] = np.ascontiguousarray(run_closed_loop(v, ex, "afsmc").sensors[:n])
    return _CLOSED["s"]


def run_both(kind_name, gains, seq, memory_len):
    """New ReferenceController and old_step on the same sensor sequence: (u, diag) of each."""
    cfg_obj = ControllerConfig(memory_len=memory_len)
    new = ref.ReferenceController(gains, kind=kind_name, config=cfg_obj)
    g, cfg, gl_w, *_ = new.kernel_args()
    state, hist, pos = np.zeros((4, ref.N_STATE)), np.zeros((4, memory_len)), np.zeros(1, np.int64)
    n = seq.shape[0]
    u_new, u_old = np.zeros((n, 4)), np.zeros((n, 4))
    d_new, d_old = np.zeros((n, 4, ref.N_DIAG)), np.zeros((n, 4, ref.N_DIAG))
    u, dg = np.zeros(4), np.zeros((4, ref.N_DIAG))
    for k in range(n):
        u_new[k] = new.step(seq[k])
        d_new[k] = new.diag
        old_step(new.kind_code, np.ascontiguousarray(seq[k]), g, cfg, gl_w, state, hist, pos, u, dg)
        u_old[k], d_old[k] = u, dg
    return new, u_new, d_new, u_old, d_old


# ---- tests ----------------------------------------------------------------------------------


def test_old_step_is_the_old_kernel_on_hand_values():
    # the copy's own check: the first step by hand (one sample of history: D^a e = h^-a e)
    gains = paper_table_iv()
    seq = np.array([[[0.01, 0.1, -0.02, 0.3, 150.0]] * 4])
    new, u_new, d_new, u_old, d_old = run_both("afsmc", gains, seq, 16)
    g = gains.to_array()
    x = fuzzy_inputs(seq, ControllerConfig().to_array())[0]
    s = 0.1 + g[:, ref.G_C] * 0.01
    fd = 290.0 * (-g[:, ref.G_C] * 0.1 - g[:, ref.G_MU] * s)
    e = (fd - 150.0) / (3.35e-4 * 10342500.0)
    np.testing.assert_allclose(d_old[0, :, ref.D_XI2], exact_xi2(x).astype(float), rtol=1e-13)
    np.testing.assert_allclose(d_old[0, :, ref.D_E], e, rtol=1e-13)
    np.testing.assert_allclose(d_old[0, :, ref.D_UI], g[:, ref.G_KI] * 1e-3 ** g[:, ref.G_LAMBDA] * e, rtol=1e-13)


def test_xi2_grid_and_the_stage_form_are_within_their_bounds_of_the_exact_value(record_property):
    rng = np.random.default_rng(5)
    special = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 1e-300, 0.125, 1.0 - 2**-52])
    xs = np.concatenate([rng.uniform(-2.0, 2.0, (20000, 4)), rng.choice(np.concatenate([special, -special]), (2000, 4)),
                         fuzzy_inputs(closed_loop_sensors(), ControllerConfig().to_array()).reshape(-1, 4)])
    exact = exact_xi2(xs)
    new = np.array([fuzzy.xi2_grid(*x) for x in xs])
    old = np.array([old_xi2(*x) for x in xs])
    assert np.array_equal(old, np.array([fuzzy.xi2_factorised(*x) for x in xs]))  # the stage form is unchanged
    err_new = np.abs((new - exact) / exact).astype(float)
    err_old = np.abs((old - exact) / exact).astype(float)
    b_old = old_xi2_rel_bound(xs)
    assert np.all(err_new <= XI2_GRID_REL), err_new.max() / U
    assert np.all(err_old <= b_old), (err_old / b_old).max()
    assert np.all(np.abs(new - old) <= (XI2_GRID_REL + b_old) * old)
    record_property("grid_max_err_over_bound", float(err_new.max() / XI2_GRID_REL))
    record_property("stage_max_err_over_bound", float((err_old / b_old).max()))
    # symmetric by construction
    assert all(fuzzy.xi2_grid(*x) == fuzzy.xi2_grid(*(-x)) for x in xs[:500])


@pytest.mark.parametrize("memory_len", [256, 64, 37, 5, 1])
def test_gl_step_is_within_the_summation_bound_of_the_sequential_sum(memory_len, record_property):
    rng = np.random.default_rng(memory_len)
    L = memory_len
    gl_w = np.zeros((4, 2, L))
    for c, (lam, eta) in enumerate(((0.5, 0.5), (0.9, 0.1), (0.1, 0.9), (0.37, 0.77))):
        gl_w[c, 0] = fr.gl_weights(-lam, L, 1e-3)
        gl_w[c, 1] = fr.gl_weights(eta, L, 1e-3)
    hist_new, hist_old = np.zeros((4, L)), np.zeros((4, L))
    p_old = 0
    worst = 0.0
    for k in range(3 * L + 50):
        e = rng.normal(0, 1, 4) * 10.0 ** rng.integers(-6, 2, 4)
        for c in range(4):
            hist_old[c, p_old] = e[c]
            a_new = fr.gl_step(gl_w, c, hist_new, e[c])
            a_old = old_gl_pair(gl_w, c, hist_old, p_old)
            window = hist_new[c].astype(np.longdouble)  # newest first
            # the shift register holds the ring's samples, newest first
            np.testing.assert_array_equal(hist_new[c], hist_old[c, (p_old - np.arange(L)) % L])
            for op in range(2):
                w = gl_w[c, op].astype(np.longdouble)
                exact = float((w * window).sum())
                scale = float(np.abs(w * window).sum())
                bound = gamma(L + 1) * scale + L * 2.0**-63 * scale  # + the longdouble sum's own error
                assert abs(a_new[op] - exact) <= bound, (k, c, op)
                assert abs(a_old[op] - exact) <= bound, (k, c, op)
                assert abs(a_new[op] - a_old[op]) <= 2 * gamma(L + 1) * scale
                if scale > 0:
                    worst = max(worst, abs(a_new[op] - a_old[op]) / (2 * gamma(L + 1) * scale))
        p_old = (p_old + 1) % L
    assert worst < 1.0
    record_property("gl_max_diff_over_bound", worst)


def test_gl_result_does_not_depend_on_the_sample_number():
    # the same window contents give the same bits whenever they occur (one loop, fixed order)
    rng = np.random.default_rng(9)
    x = rng.normal(size=900)
    for shift in (1, 3, 7, 16, 101):
        a = fr.gl_series(x, 0.47, 0.77, 64, 1e-3)
        b = fr.gl_series(np.concatenate([rng.normal(size=shift), x]), 0.47, 0.77, 64, 1e-3)[shift:]
        np.testing.assert_array_equal(a[64:], b[64:])


def _check_step(kind_name, gains, seq, memory_len, record_property, label):
    new, u_new, d_new, u_old, d_old = run_both(kind_name, gains, seq, memory_len)
    g, cfg, gl_w, *_ = new.kernel_args()
    b = propagated_bounds(seq, g, cfg, gl_w, d_old, new.kind_code)
    cols = {"phi": ref.D_PHI, "xi2": ref.D_XI2, "fd": ref.D_FD, "e": ref.D_E, "ui": ref.D_UI, "ud": ref.D_UD}
    for name, col in cols.items():
        diff = np.abs(d_new[:, :, col] - d_old[:, :, col])
        assert np.all(diff <= b[name]), (name, np.argwhere(diff > b[name])[:3])
        if b[name].max() > 0:
            record_property(f"{label}_{name}_max_diff_over_bound", float(np.max(diff / np.where(b[name] > 0, b[name], 1))))
    diff_u = np.abs(u_new - u_old)
    assert np.all(diff_u <= b["u"]), np.argwhere(diff_u > b["u"])[:3]
    rel = np.max(diff_u / np.maximum(np.abs(u_old), 1e-300))
    record_property(f"{label}_u_max_rel_diff", float(rel))
    return d_new, d_old


@pytest.mark.parametrize("source", ["random", "closed_loop"])
@pytest.mark.parametrize("kind_name", ["afsmc", "smc"])
def test_step_agrees_with_the_old_kernel_within_the_propagated_bound(kind_name, source, record_property):
    seq = random_sensors(2400, 13) if source == "random" else closed_loop_sensors()
    gains = default_gains(kind_name)
    d_new, d_old = _check_step(kind_name, gains, seq, 256, record_property, f"{kind_name}_{source}")
    if kind_name == "smc":  # nothing before the GL changed: Fd, e bit for bit
        np.testing.assert_array_equal(d_new[:, :, ref.D_FD], d_old[:, :, ref.D_FD])
        np.testing.assert_array_equal(d_new[:, :, ref.D_E], d_old[:, :, ref.D_E])


def test_step_agrees_with_the_paper_gains_and_a_wrapping_short_memory(record_property):
    _check_step("afsmc", paper_table_iv(), random_sensors(2000, 17), 37, record_property, "paper_L37")


def test_afsmc_eq_outer_law_agrees_with_the_old_formula_within_its_bound():
    # afsmc-eq's outer law: the AFSMC's Fd by the grid basis plus the (unchanged) equivalent
    # control; against the old formula through old_step's AFSMC stages with the same gains.
    from closedloop.registry import make_controller

    ctrl = make_controller("afsmc-eq")
    seq5 = closed_loop_sensors()
    n = seq5.shape[0]
    seq7 = np.zeros((n, 4, fl.N_INNER_SENSORS))
    seq7[:, :, :5] = seq5
    gains = ctrl.gains
    _, _, _, _, d_old = run_both("afsmc", gains, seq5, 64)
    g, cfg = gains.to_array(), ctrl.kernel_args()[3]
    law = ctrl.kernel_args()[6]
    fd_new, eq, xi_new, phi_new = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
    for k in range(n):
        ctrl.step(seq7[k])
        fd_new[k], xi_new[k], phi_new[k] = ctrl.diag[:, fl.FD_FD], ctrl.diag[:, fl.FD_XI2], ctrl.diag[:, fl.FD_PHI]
        for c in range(4):
            eq[k, c] = fl._ol.equivalent_force(c, np.ascontiguousarray(seq7[k]), law)
    b = propagated_bounds(seq5, g, cfg, np.zeros((4, 2, 1)), d_old, ref.KIND_AFSMC)
    fd_old = d_old[:, :, ref.D_FD] + eq
    bound = b["fd"] + 2 * U * (np.abs(d_old[:, :, ref.D_FD]) + np.abs(eq))
    assert np.all(np.abs(fd_new - fd_old) <= bound)
    assert np.all(np.abs(xi_new - d_old[:, :, ref.D_XI2]) <= b["xi2"])
    assert np.all(np.abs(phi_new - d_old[:, :, ref.D_PHI]) <= b["phi"])
    assert np.any(xi_new != d_old[:, :, ref.D_XI2])  # the bits did move: not a copy compared with itself
