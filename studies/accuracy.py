"""Accuracy of the fixed-point firmware model against the float reference (docs/accuracy.md).

Four analyses, each a function returning plain data (the CLI `afsmc accuracy` renders them):

1. `range_analysis`: every integer signal of the firmware (`FixedController.internals`) and every
   float diagnostic of the reference, observed max |value| against its format's maximum (margin
   in bits, headroom), over a set of roads with body torques and two gain sets.
2. `error_budget`: the per-stage bound on |fixed - float| when both see the same sensors,
   propagated stage by stage from the documented block errors (DBC input LSB/2, coefficient
   quantisation, rounding LSB/2 at each narrowing, the Gaussian LUT and reciprocal bounds that
   `FirmwareTables` carries, the quantised Grunwald-Letnikov weights), evaluated per sample on the
   float reference's values, and the measured difference at the same stage.
3. `closed_loop`: fixed-point and float loops on the same excitation: ride metrics and trajectories.
4. `wordlength_sweep`: closed-loop cost against the fraction bits of the main-chain signals.

The memory truncation (L = 256 GL terms) is common to both models (the float reference uses the
same L), so it is not part of the fixed-vs-float budget; bench/controller.py measures it against
the infinite-memory operator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from firmware_model import fuzzy
from firmware_model import reference as ref
from firmware_model.config import ControllerConfig
from afsmc_common import ConfigError
from firmware_model.fixed import tables as T
from firmware_model.fixed.controller import FixedController
from firmware_model.fixed.formats import FormatTable, load_table
from firmware_model.fixed.ops import FLAGS_ERROR, flag_names
from firmware_model.fractional import gl_weights
from firmware_model.gains import G_C, G_ETA, G_GAMMA, G_KD, G_KI, G_KP, G_LAMBDA, G_MU, GainSet, paper_table_iv

#: Road / body-torque scenarios (each with a seed).
SCENARIOS = (("iso8608:C", "braking"), ("bump:0.05", "cornering"), ("random:0.03", "braking"))
MODERATE = GainSet.uniform("afsmc", {"Kp": 10, "Ki": 1, "Kd": 1, "lambda": 0.5, "eta": 0.5, "c": 3,
                                     "gamma": 0.5, "mu": 2}, provenance={"source": "accuracy: moderate gains"})


def gain_sets() -> dict[str, GainSet]:
    return {"moderate": MODERATE, "table_iv": paper_table_iv()}


# ------------------------------------------------------------------------------------------------
# runs


@dataclass
class Trace:
    """Float and fixed controllers driven by the same sensor sequence (open loop)."""

    sensors: np.ndarray      # (N, 4, 5)
    diag: np.ndarray         # (N, 4, N_DIAG) float reference
    internals: np.ndarray    # (N, 4, N_INT) int64 fixed model
    fixed_diag: np.ndarray   # (N, 4, N_DIAG) fixed model (converted)
    status: np.ndarray       # fixed model status after the run
    tables: T.FirmwareTables


def sensor_trace(road: str, torque: str, gains: GainSet, duration_s: float, seed: int = 1, vehicle=None):
    """The sensors of a float closed-loop run through the CAN frames (values on the DBC grid)."""
    from closedloop.loop import run_closed_loop
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    vehicle = vehicle or VehicleParams()
    ex = make_excitation(road, torque, duration_s=duration_s, seed=seed, vehicle=vehicle)
    return run_closed_loop(vehicle, ex, "afsmc", gains=gains, can_quantization=True).sensors


def drive(sensors: np.ndarray, gains: GainSet, config: ControllerConfig | None = None,
          table: FormatTable | None = None) -> Trace:
    """Step the float reference and the fixed model on the same sensors; record both."""
    fr = ref.ReferenceController(gains, kind="afsmc", config=config)
    fx = FixedController(gains, config, table)
    n = sensors.shape[0]
    diag = np.zeros((n, 4, ref.N_DIAG))
    fdiag = np.zeros((n, 4, ref.N_DIAG))
    ints = np.zeros((n, 4, T.N_INT), dtype=np.int64)
    for k in range(n):
        fr.step(sensors[k])
        fx.step(sensors[k])
        diag[k] = fr.diag
        fdiag[k] = fx.diag
        ints[k] = fx.internals
    return Trace(sensors, diag, ints, fdiag, fx.status, fx.tables)


def _to_value(raw, fmt) -> np.ndarray:
    return np.ldexp(np.asarray(raw, dtype=np.float64), -fmt.frac_bits)


def internal_values(trace: Trace) -> np.ndarray:
    """(N, 4, N_INT) float values of the fixed model's internals."""
    fmts = T.internal_formats()
    out = np.empty(trace.internals.shape)
    for j, fi in enumerate(fmts):
        out[..., j] = _to_value(trace.internals[..., j], trace.tables.fmt(fi))
    return out


# ------------------------------------------------------------------------------------------------
# 1. range analysis

SAT_SIGNALS = {"x": "x_clip", "s": "s", "fd": "fd", "e": "e", "u_i": "u_i", "u": "u"}
#: float diagnostics and the fixed format each one is held in
DIAG_FORMATS = (("fd_n", ref.D_FD, "fd"), ("s_mps", ref.D_S, "s"), ("phi_hat", ref.D_PHI, "phi_b"),
                ("xi2", ref.D_XI2, "xi2"), ("force_error", ref.D_E, "e"), ("u_v", ref.D_U, "u"),
                ("u_unsat_v", ref.D_U_UNSAT, "u_unsat"), ("u_p_v", ref.D_UP, "u_p"),
                ("u_i_v", ref.D_UI, "u_i"), ("u_d_v", ref.D_UD, "u_d"))


def _group(name: str) -> str:
    """Internals column name -> its signal (x0..x3 -> x, mu12 -> mu, ...)."""
    for p in ("mu_sum", "recip", "mu", "nu", "q", "x"):
        if name.startswith(p) and name[len(p):].isdigit():
            return p
    return {"xi2p0": "xi2p", "xi2p1": "xi2p", "phi_next": "phi"}.get(name, name)


def range_rows(traces: list[Trace]) -> list[dict]:
    """One row per signal: observed max |value| over all traces against its format."""
    table = traces[0].tables.table
    fmts = T.internal_formats()
    obs: dict[str, list] = {}
    for tr in traces:
        a = np.abs(trace_raw := tr.internals).max(axis=(0, 1))
        for j, name in enumerate(T.INTERNAL_NAMES):
            g = _group(name)
            f = tr.tables.fmt(fmts[j])
            cur = obs.setdefault(g, [f, 0.0, "fixed"])
            cur[1] = max(cur[1], float(a[j]) * 2.0 ** -f.frac_bits)
        del trace_raw
        for dname, col, fname in DIAG_FORMATS:
            cur = obs.setdefault("float:" + dname, [table[fname], 0.0, "float"])
            cur[1] = max(cur[1], float(np.abs(tr.diag[:, :, col]).max()))
    rows = []
    for name, (f, m, src) in obs.items():
        fmax = max(abs(f.min_value), abs(f.max_value))
        margin = math.log2(fmax / m) if m > 0 else math.inf
        sig = name.split(":")[-1]
        sat = SAT_SIGNALS.get(sig) if src == "fixed" else None
        rows.append({"signal": name, "source": src, "format": f.short, "observed_max": m, "format_max": fmax,
                     "margin_bits": margin, "headroom": 1.0 - m / fmax, "saturating": sat or ""})
    return rows


def range_analysis(gains_sets: dict[str, GainSet] | None = None, scenarios=SCENARIOS, duration_s: float = 2.0,
                   seed: int = 1) -> dict:
    """Drive both models on each scenario's sensors; ranges, saturation counts and error flags."""
    gains_sets = gain_sets() if gains_sets is None else gains_sets
    out = {"runs": [], "rows": {}}
    all_traces = []
    for gname, g in gains_sets.items():
        traces = []
        for road, torque in scenarios:
            tr = drive(sensor_trace(road, torque, g, duration_s, seed), g)
            traces.append(tr)
            out["runs"].append({"gains": gname, "road": road, "torque": torque,
                                "flags": flag_names(int(tr.status[0] & FLAGS_ERROR)),
                                "saturations": {n: int(tr.status[1 + k]) for k, n in enumerate(T.SAT_POINTS)},
                                "samples": int(tr.sensors.shape[0])})
        out["rows"][gname] = range_rows(traces)
        all_traces += traces
    out["traces"] = all_traces
    return out


# ------------------------------------------------------------------------------------------------
# 2. error budget


def _mb(a, da, b, db):
    """Bound on |a' b' - a b| given |a' - a| <= da, |b' - b| <= db (a, b the reference values)."""
    return np.abs(a) * db + np.abs(b) * da + da * db


def _fuzzy_q(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """q(x) = sum_k nu_k^2 and S(x) = sum_k mu_k in float64 (numpy, like fuzzy.py)."""
    c = np.asarray(fuzzy.MF_CENTRES)
    mu = np.exp(-(((x[..., None] - c) / fuzzy.MF_WIDTH) ** 2))
    s = mu.sum(axis=-1)
    nu = mu / s[..., None]
    return (nu * nu).sum(axis=-1), s


def fuzzy_lipschitz(clip: float = 1.5, n: int = 300_001) -> dict:
    """max |q'(x)| and max |S'(x)| over [-clip, clip] from the analytic derivatives on a grid of n
    points, plus the grid's own error (spacing/2 times a bound on the second derivative, taken as
    the max finite difference of the first derivative over one spacing)."""
    x = np.linspace(-clip, clip, n)
    c = np.asarray(fuzzy.MF_CENTRES)
    d = (x[:, None] - c) / fuzzy.MF_WIDTH
    mu = np.exp(-d * d)
    dmu = -2.0 * d / fuzzy.MF_WIDTH * mu
    s = mu.sum(axis=1)
    ds = dmu.sum(axis=1)
    nu = mu / s[:, None]
    dnu = (dmu - nu * ds[:, None]) / s[:, None]
    dq = (2.0 * nu * dnu).sum(axis=1)
    h = x[1] - x[0]
    out = {}
    for name, der in (("q", dq), ("S", ds)):
        second = np.abs(np.diff(der)).max()  # |f''| h over one spacing
        out[name] = float(np.abs(der).max() + second / 2.0)
    out["S_min"] = float(s.min())
    out["grid"] = n
    out["spacing"] = float(h)
    return out


def _true_constants(gains: GainSet, config: ControllerConfig) -> dict:
    g = gains.to_array()
    h, msj = config.h_s, config.msj_kg
    kc = np.stack([g[:, G_C] * T.IN_LSB[0], msj * g[:, G_C] * T.IN_LSB[1], msj * g[:, G_MU],
                   np.full(4, 0.5 * msj), h * 0.5 * g[:, G_GAMMA], 2.0 * g[:, G_MU] * h,
                   g[:, G_KP], g[:, G_KI], g[:, G_KD]], axis=1)
    kx = np.array([T.IN_LSB[i] / sc for i, sc in enumerate(config.fuzzy_scales)])
    return {"kc": kc, "kx": kx, "kv": T.IN_LSB[1], "kinvf": 1.0 / config.fref_n,
            "kf": T.IN_LSB[4] / config.fref_n}


STAGES_CHECKED = ("x", "q", "xi2", "s", "phi", "fd", "e", "u_p", "u_i", "u_d", "u")


def budget(trace: Trace) -> dict:
    """Per-sample bounds on |fixed - float| at each checked stage, and the measured differences.

    Returns {stage: (bound (N, 4[, 4]), measured (N, 4[, 4]))} plus "terms" (the documented
    block errors used) and "lipschitz".
    """
    tb = trace.tables
    t = tb.table
    cfg = tb.config
    g = tb.gains.to_array()
    tv = tb.values()
    tru = _true_constants(tb.gains, cfg)
    kc_q, pc_q = tv["kc"], tv["pc"]
    dkc = np.abs(kc_q - tru["kc"])
    lsb = lambda name: t[name].resolution  # noqa: E731

    def rq(out_name, *in_names):
        """LSB/2 of a half-up narrowing from the exact result of in_names (frac bits summed) into out."""
        return 0.5 * lsb(out_name) if sum(t[n].frac_bits for n in in_names) > t[out_name].frac_bits else 0.0

    def ra(out_name, *in_names):
        """LSB/2 of a sum of in_names (exact at their finest frac) rounded into out."""
        return 0.5 * lsb(out_name) if max(t[n].frac_bits for n in in_names) > t[out_name].frac_bits else 0.0
    S = trace.sensors
    D = trace.diag
    V = internal_values(trace)
    n = S.shape[0]
    d_in = 0.5 * np.asarray(T.IN_LSB)  # DBC boundary: round half even
    raw = np.abs(trace.internals[:, :, T.I_IN:T.I_IN + 5]).astype(np.float64)
    lip = fuzzy_lipschitz(cfg.fuzzy_clip)
    G = tb.gauss_lut.bound
    rel = tb.recip_lut.rel_bound
    out = {}

    # stage 1: x_i = clip(signal / scale); fixed: round(raw * Q(kx)) at x_wide, clip, x (same frac)
    scales = np.asarray(cfg.fuzzy_scales)
    dkx = np.abs(pc_q[T.P_KX:T.P_KX + 4] - tru["kx"])
    bx = raw[:, :, :4] * dkx + d_in[:4] / scales + rq("x_wide", "z_in", "kx") + rq("x", "x_wide")
    x_f = np.clip(S[:, :, :4] / scales, -cfg.fuzzy_clip, cfg.fuzzy_clip)
    out["x"] = (bx, np.abs(V[:, :, T.I_X:T.I_X + 4] - x_f))

    # stages 2-4: q_i. Local error of the fixed chain at its own input x_hat, plus L_q |dx|.
    x_hat = V[:, :, T.I_X:T.I_X + 4]
    q_hat_f, s_hat_f = _fuzzy_q(x_hat)
    s_lo = np.maximum(s_hat_f - 5 * G, 1e-300)          # sum of the LUT memberships >= S - 5 G
    d_r = rel / s_lo + 0.5 * lsb("recip")             # |r_hat - 1/S_hat|
    # nu_hat = round(mu_hat r_hat): |nu_hat - mu/S| <= mu_hat d_r + (G + nu 5G)/S_hat + LSB/2, mu_hat <= 1
    c = np.asarray(fuzzy.MF_CENTRES)
    mu_f = np.exp(-(((x_hat[..., None] - c) / fuzzy.MF_WIDTH) ** 2))
    nu_f = mu_f / mu_f.sum(axis=-1, keepdims=True)
    d_nu = np.minimum(mu_f + G, 1.0) * d_r[..., None] + (G + nu_f * 5 * G) / s_lo[..., None] + rq("nu", "mu", "recip")
    q_loc = (2 * nu_f * d_nu + d_nu * d_nu).sum(axis=-1) + rq("nu_sq", "nu", "nu") + ra("q_acc", "nu_sq") + rq("q", "q_acc")
    bq = q_loc + lip["q"] * bx
    q_f, _ = _fuzzy_q(x_f)
    out["q"] = (bq, np.abs(V[:, :, T.I_Q:T.I_Q + 4] - q_f))

    # xi2 = ((q0 q1) q2) q3, each product rounded
    p, dp = q_f[..., 0], bq[..., 0]
    for i in (1, 2, 3):
        dp = _mb(p, dp, q_f[..., i], bq[..., i]) + (rq("xi2p", "q", "q") if i < 3 else rq("xi2", "xi2p", "q"))
        p = p * q_f[..., i]
    bxi = dp
    out["xi2"] = (bxi, np.abs(V[:, :, T.I_XI2] - D[:, :, ref.D_XI2]))

    # stage 5: s = zd + c z; fixed: Q(kv) zd_raw + Q(cz) z_raw exact, round to s_wide, s (same frac)
    dcz = dkc[:, T.K_CZ]
    bs = (d_in[1] + g[:, G_C] * d_in[0] + raw[:, :, 1] * abs(pc_q[T.P_KV] - tru["kv"]) + raw[:, :, 0] * dcz
          + rq("s_wide", "s_acc") + rq("s", "s_wide"))
    s_f = D[:, :, ref.D_S]
    out["s"] = (bs, np.abs(V[:, :, T.I_S] - s_f))
    bsb = bs + rq("s_b", "s")

    # stage 6: phi_{k+1} = phi + Q(g2h) round(round(s s_b) xi2) - Q(m2h) round(phi)
    phi_f = D[:, :, ref.D_PHI]
    xi_f = D[:, :, ref.D_XI2]
    g2h_q, m2h_q = kc_q[:, T.K_G2H], kc_q[:, T.K_M2H]
    bphi = np.zeros((n, 4))
    s2 = s_f * s_f
    bs2 = _mb(s_f, bs, s_f, bsb) + rq("s2", "s", "s_b")
    bsx = _mb(s2, bs2, xi_f, bxi) + rq("sx", "s2", "xi2")
    sx = s2 * xi_f
    dphi_b = rq("phi_b", "phi")
    d_add = ra("phi", "phi", "phi_inc") + ra("phi", "phi", "phi_leak")  # the two adds into phi
    acc = np.zeros(4)
    for k in range(n - 1):
        # |(1 - m2h') dphi| + m2h' (phib rounding) + |dm2h| phi + g2h' dsx + |dg2h| sx
        acc = (abs(1.0 - m2h_q) * acc + m2h_q * dphi_b + dkc[:, T.K_M2H] * np.abs(phi_f[k])
               + g2h_q * bsx[k] + dkc[:, T.K_G2H] * sx[k] + d_add)
        bphi[k + 1] = acc
    out["phi"] = (bphi, np.abs(V[:, :, T.I_PHI] - phi_f))

    # stage 7: Fd = -Q(khm) round(round(s_b phi_b) xi2) - Q(kcz) zd_raw - Q(kmu) s, round to fd
    bt1 = _mb(s_f, bsb, phi_f, bphi + dphi_b) + rq("t1", "s_b", "phi_b")
    t1 = s_f * phi_f
    bt2 = _mb(t1, bt1, xi_f, bxi) + rq("t2", "t1", "xi2")
    t2 = t1 * xi_f
    msj = cfg.msj_kg
    bfd = (kc_q[:, T.K_KHM] * bt2 + dkc[:, T.K_KHM] * np.abs(t2)
           + raw[:, :, 1] * dkc[:, T.K_KCZ] + msj * g[:, G_C] * d_in[1]
           + kc_q[:, T.K_KMU] * bs + dkc[:, T.K_KMU] * np.abs(s_f) + rq("fd_wide", "fd_acc") + rq("fd", "fd_wide"))
    fd_f = D[:, :, ref.D_FD]
    out["fd"] = (bfd, np.abs(V[:, :, T.I_FD] - fd_f))

    # stage 8: e = Q(kinvf) fd - Q(kf) f_raw, round to e_wide / e
    be = (pc_q[T.P_KINVF] * bfd + abs(pc_q[T.P_KINVF] - tru["kinvf"]) * np.abs(fd_f)
          + raw[:, :, 4] * abs(pc_q[T.P_KF] - tru["kf"]) + d_in[4] * tru["kinvf"] + rq("e_wide", "e_acc")
          + rq("e", "e_wide"))
    e_f = D[:, :, ref.D_E]
    out["e"] = (be, np.abs(V[:, :, T.I_E] - e_f))

    # stage 9: d = sum Q(w_j) e_hat_{k-j}: |d_hat - d| <= sum |w_j| be_{k-j} + sum |dw_j| |e_hat_{k-j}| + LSB/2
    e_hat = np.abs(V[:, :, T.I_E])
    L = cfg.memory_len
    bd = {}
    dabs = {}
    for name, order, wq, wfmt, ofmt in (("int", -g[:, G_LAMBDA], tb.w_int, "w_int", "d_int"),
                                         ("der", g[:, G_ETA], tb.w_der, "w_der", "d_der")):
        b = np.zeros((n, 4))
        mag = np.zeros((n, 4))
        for cc in range(4):
            w = gl_weights(float(order[cc]), L, cfg.h_s)
            dw = np.abs(_to_value(wq[cc], t[wfmt]) - w)
            b[:, cc] = (np.convolve(be[:, cc], np.abs(w))[:n] + np.convolve(e_hat[:, cc], dw)[:n]
                        + rq(ofmt, wfmt, "e"))
            mag[:, cc] = np.convolve(np.abs(e_f[:, cc]), np.abs(w))[:n]
        bd[name] = b
        dabs[name] = mag
    # stages 10-11
    kp_q, ki_q, kd_q = kc_q[:, T.K_KP], kc_q[:, T.K_KI], kc_q[:, T.K_KD]
    bup = kp_q * be + dkc[:, T.K_KP] * np.abs(e_f) + rq("u_p", "kp", "e")
    bui = ki_q * bd["int"] + dkc[:, T.K_KI] * dabs["int"] + rq("u_i_wide", "ki", "d_int") + rq("u_i", "u_i_wide")
    bud = kd_q * bd["der"] + dkc[:, T.K_KD] * dabs["der"] + rq("u_d", "kd", "d_der")
    out["u_p"] = (bup, np.abs(V[:, :, T.I_U_P] - D[:, :, ref.D_UP]))
    out["u_i"] = (bui, np.abs(V[:, :, T.I_U_I] - D[:, :, ref.D_UI]))
    out["u_d"] = (bud, np.abs(V[:, :, T.I_U_D] - D[:, :, ref.D_UD]))
    bu = bup + bui + bud + ra("u_unsat", "u_p", "u_i") + ra("u_unsat", "u_unsat", "u_d") + rq("u", "u_unsat")
    out["u"] = (bu, np.abs(V[:, :, T.I_U] - D[:, :, ref.D_U]))
    out["terms"] = {
        "input LSB/2 (Z, Z', W, W', F)": tuple(float(v) for v in d_in),
        "gauss LUT bound": G, "reciprocal relative bound": rel,
        "GL D^-lambda block bound (max|e| = 2)": max(m.bound for m in tb.gl_int),
        "GL D^eta block bound (max|e| = 2)": max(m.bound for m in tb.gl_der),
        "L_q = max|q'|": lip["q"], "L_S = max|S'|": lip["S"],
    }
    out["lipschitz"] = lip
    return out


def budget_rows(b: dict) -> list[dict]:
    """Max bound, max measured and the max per-sample ratio measured / bound of each stage."""
    rows = []
    for st in STAGES_CHECKED:
        bound, meas = b[st]
        pos = bound > 0
        ratio = float(np.max(meas[pos] / bound[pos])) if pos.any() else 0.0
        rows.append({"stage": st, "bound_max": float(bound.max()), "bound_median": float(np.median(bound)),
                     "measured_max": float(meas.max()), "ratio_max": ratio, "ok": bool(np.all(meas <= bound))})
    return rows


# ------------------------------------------------------------------------------------------------
# 3. closed loop

CL_METRICS = ("cost1", "cost_tableV", "heave_acc_wk_rms")


def closed_loop(gains: GainSet, scenarios=SCENARIOS, duration_s: float = 2.0, seed: int = 1, table=None) -> list[dict]:
    """Fixed-point vs float loops (both through the CAN frames) on each scenario."""
    from closedloop.loop import run_closed_loop, run_controller
    from plant.metrics import ride_metrics
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    rows = []
    for road, torque in scenarios:
        ex = make_excitation(road, torque, duration_s=duration_s, seed=seed, vehicle=v)
        rf = run_closed_loop(v, ex, "afsmc", gains=gains, can_quantization=True)
        if table is None:
            rx = run_closed_loop(v, ex, "afsmc-fixed", gains=gains, can_quantization=True)
        else:
            rx = run_controller(v, ex, FixedController(gains, None, table), "afsmc-fixed", can_quantization=True)
        mf, mx = ride_metrics(rf, v), ride_metrics(rx, v)
        row = {"road": road, "torque": torque}
        for k in CL_METRICS:
            row[k + "_float"] = mf[k]
            row[k + "_fixed"] = mx[k]
            row[k + "_rel"] = mx[k] / mf[k] - 1.0
        row["du_max"] = float(np.abs(rx.u - rf.u).max())
        row["dZ_max"] = float(np.abs(rx.Z - rf.Z).max())
        row["Z_max"] = float(np.abs(rf.Z).max())
        row["u_sat_frac"] = float(np.mean(np.abs(rf.u) >= 10.0 - 1e-9))
        row["_runs"] = (rf, rx)
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------------------
# 4. word-length sweep

#: main data-path signals whose fraction bits the sweep removes (inputs, coefficients, LUT inputs
#: and the accumulators' exact intermediates keep theirs; x keeps 14 bits because the Gaussian LUT
#: indexes its distance at 2^-8 and needs x.frac + inv_w.frac >= 8 plus interpolation bits)
SWEEP_SIGNALS = ("mu", "gauss_table", "recip", "nu", "q", "xi2p", "xi2", "s_wide", "s", "s_b", "s2", "sx",
                 "phi", "phi_b", "t1", "t2", "fd_wide", "fd", "e_wide", "e", "d_int", "d_der", "u_p",
                 "u_i_wide", "u_i", "u_d", "u_unsat", "u")


def reduced_table(k: int, signals=SWEEP_SIGNALS, base: FormatTable | None = None) -> FormatTable:
    """The format table with `k` fraction bits removed from each of `signals` (same integer bits)."""
    base = load_table() if base is None else base
    if k < 0:
        raise ConfigError(f"bits removed k = {k} must be >= 0")
    sig = dict(base.signals)
    for name in signals:
        if name not in sig:
            raise ConfigError(f"sweep signal {name!r} is not in the format table")
        f = sig[name]
        sig[name] = replace(f, frac_bits=f.frac_bits - k)
    return FormatTable(sig, dict(base.products), dict(base.accumulators))


def wordlength_sweep(gains: GainSet, ks=range(0, 9), scenarios=SCENARIOS, duration_s: float = 2.0,
                     seed: int = 1, signals=SWEEP_SIGNALS) -> list[dict]:
    """Closed-loop metric change (fixed vs float, worst scenario) for each k bits removed."""
    rows = []
    for k in ks:
        tab = reduced_table(k, signals)
        cl = closed_loop(gains, scenarios, duration_s, seed, table=tab)
        row = {"k": int(k), "e_fmt": tab["e"].short, "fd_fmt": tab["fd"].short, "u_fmt": tab["u"].short}
        for m in CL_METRICS:
            rels = [r[m + "_rel"] for r in cl]
            row[m + "_worst_rel"] = float(max(rels, key=abs))
        row["du_max"] = max(r["du_max"] for r in cl)
        rows.append(row)
    return rows
