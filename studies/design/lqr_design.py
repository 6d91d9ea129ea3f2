"""LQR design of the linearised full car (issue 12): plant parameters -> gain file.

Lives outside firmware_model because it needs the plant (the runtime law u = -K x_hat is
firmware_model.outer_laws.lqr_force, which reads only the gain file and the sensor frame).

Linear model (the 7-DOF car's passive suspension linearised at rest, theta-terms and friction
dropped; the actuator an ideal force f_j between body and wheel j, in parallel):

    state  z = [d (4) travel Zj - Wj, eta (3) tyre deflection without its warp component,
                q' (3) body heave/roll/pitch rates, W' (4) wheel rates]            (14)
    d'   = T q' - W'
    eta' = E3^T (W' - r')                          (road rate r' is the disturbance)
    q''  = M^-1 T^T (f - Ks d - Cs (T q' - W'))
    W''  = Mu^-1 (Ks d + Cs (T q' - W') - Kt e - Ct (W' - r') - f),  e = E3 eta - n n^T d

Why eta and not e: with 7 DOF there are only 7 independent relative positions. Travel (4) and
tyre deflection (4) are 8: their warp n^T (d + e) = -n^T r (n = (1, -1, 1, -1)/2) is set by
the road alone, an uncontrollable integrator that makes the Riccati equation unsolvable. The
design model assumes a warp-free road (n^T r = 0), so e's warp follows from d.

Cost (each term scaled to ~1 at a typical value, so the rho are relative weights):

    J = int  a_heave^2 + (0.63 a_roll)^2 + (0.40 a_pitch)^2          (m/s^2: ISO 2631-1 factors;
                                               with iso_weighting each through Wk / We first)
           + rho_travel sum (d_j / 0.08 m)^2 + rho_tyre sum (Kt e_j / static load_j)^2
           + rho_force sum (f_j / Ap Psup)^2  dt

The body accelerations depend on f directly, so the cost has a cross term N; `control.lqr(A, B,
Q, R, N)` handles it. The runtime law uses the 15 measured/estimated coordinates
x = [d, e, q', W']: K15 = Kz R with R the reduction eta = E3^T e, d's warp = -e's warp.

Usage: PYTHONPATH=. python design/lqr_design.py [--out gains/lqr_ideal.json] [--rho-travel ..]
"""

from __future__ import annotations

import argparse
import datetime
import json
from dataclasses import dataclass
from pathlib import Path

import control
import numpy as np
import scipy.linalg

import scipy.signal

from firmware_model.outer_laws import LQR_SCHEMA, N_LQR_F, corner_transform
from plant.comfort import PITCH_FACTOR_M_PER_RAD, ROLL_FACTOR_M_PER_RAD, analog_sections
from plant.metrics import static_tyre_loads_n
from plant.params import VehicleParams

N_Z = 14
N_MEAS = 15  # [d, e, q', W']: the measured/estimated coordinates before the filter states
TRAVEL_SCALE_M = 0.08


@dataclass(frozen=True)
class LqrWeights:
    rho_travel: float = 1.0
    rho_tyre: float = 1.0
    rho_force: float = 0.1
    heave: float = 1.0
    roll: float = 1.0  # on (0.63 m/rad x roll'')^2
    pitch: float = 1.0  # on (0.40 m/rad x pitch'')^2
    iso_weighting: bool = True  # weight the accelerations through Wk / We (without band limits)


@dataclass
class FullCarModel:
    A: np.ndarray  # (14, 14)
    B: np.ndarray  # (14, 4) force inputs
    E: np.ndarray  # (14, 4) road-rate inputs
    Cacc: np.ndarray  # (3, 14) body accelerations (heave, roll, pitch) = Cacc z + Dacc f
    Dacc: np.ndarray  # (3, 4)
    Ce: np.ndarray  # (4, 14) tyre deflection e = Ce z
    R15: np.ndarray  # (14, 15) z = R15 x15, x15 = [d, e, q', W']
    S15: np.ndarray  # (15, 14) x15 = S15 z (on warp-free roads)


def warp_basis() -> tuple[np.ndarray, np.ndarray]:
    """(n (4,), E3 (4, 3)): the unit warp vector and an orthonormal basis of its complement."""
    n = np.array([1.0, -1.0, 1.0, -1.0]) / 2.0
    e3 = scipy.linalg.null_space(n[None, :])
    return n, e3


def corner_params(v: VehicleParams) -> dict[str, np.ndarray]:
    return {
        "ks": v.corner_values(v.spring_front_n_per_m, v.spring_rear_n_per_m),
        "cs": v.corner_values(v.damper_front_ns_per_m, v.damper_rear_ns_per_m),
        "mu": v.corner_values(v.unsprung_front_kg, v.unsprung_rear_kg),
        "kt": np.full(4, v.tyre_stiffness_n_per_m),
        "ct": np.full(4, v.tyre_damping_ns_per_m),
    }


def linear_model(v: VehicleParams) -> FullCarModel:
    t = corner_transform(0.5 * v.track_width_m, v.cg_to_front_m, v.cg_to_rear_m)
    c = corner_params(v)
    ks, cs, mu, kt, ct = (np.diag(c[k]) for k in ("ks", "cs", "mu", "kt", "ct"))
    m_inv = np.diag([1.0 / v.sprung_mass_kg, 1.0 / v.roll_inertia_kgm2, 1.0 / v.pitch_inertia_kgm2])
    mu_inv = np.linalg.inv(mu)
    n, e3 = warp_basis()
    # index blocks of z
    D, H, Q, W = slice(0, 4), slice(4, 7), slice(7, 10), slice(10, 14)
    ce = np.zeros((4, N_Z))
    ce[:, H] = e3
    ce[:, D] = -np.outer(n, n)
    # suspension force f_pass = Ks d + Cs (T q' - W') as a row block on z
    fp = np.zeros((4, N_Z))
    fp[:, D] = ks
    fp[:, Q] = cs @ t
    fp[:, W] = -cs
    A = np.zeros((N_Z, N_Z))
    A[D, Q] = t
    A[D, W] = -np.eye(4)
    A[H, W] = e3.T
    A[Q] = -m_inv @ t.T @ fp
    A[W] = mu_inv @ (fp - kt @ ce)
    A[W, W] -= mu_inv @ ct
    B = np.zeros((N_Z, 4))
    B[Q] = m_inv @ t.T
    B[W] = -mu_inv
    E = np.zeros((N_Z, 4))
    E[H] = -e3.T
    E[W] = mu_inv @ ct
    # x15 -> z: on a warp-free road n^T d = -n^T e; the runtime takes d's warp from the (estimated)
    # tyre deflection, so the warp feedback acts on the tyre's warp deflection it was designed
    # for, not on the wheels' absolute warp (which on a real road follows the road's warp).
    r15 = np.zeros((N_Z, N_MEAS))
    r15[D, 0:4] = np.eye(4) - np.outer(n, n)
    r15[D, 4:8] = -np.outer(n, n)
    r15[H, 4:8] = e3.T
    r15[Q, 8:11] = np.eye(3)
    r15[W, 11:15] = np.eye(4)
    s15 = np.zeros((N_MEAS, N_Z))
    s15[0:4, D] = np.eye(4)
    s15[4:8] = ce
    s15[8:11, Q] = np.eye(3)
    s15[11:15, W] = np.eye(4)
    return FullCarModel(A, B, E, A[Q].copy(), B[Q].copy(), ce, r15, s15)


def plant_jacobian(v: VehicleParams, eps: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of the nonlinear plant (actuator removed) in its own 14
    mechanical states (q, W, q', W') at rest on a flat road: the independent check of A."""
    from plant import model

    p = v.to_array()
    zero4 = np.zeros(4)
    jac = np.zeros((14, 14))
    idx = list(range(model.X_Q, model.X_Q + 7)) + list(range(model.X_QD, model.X_QD + 7))
    dxp, dxm = np.zeros(model.N_X), np.zeros(model.N_X)
    for col, i in enumerate(idx):
        xp, xm = np.zeros(model.N_X), np.zeros(model.N_X)
        xp[i], xm[i] = eps, -eps
        model.rhs(xp, zero4, zero4, zero4, np.zeros(2), p, False, dxp)
        model.rhs(xm, zero4, zero4, zero4, np.zeros(2), p, False, dxm)
        jac[:, col] = (dxp[idx] - dxm[idx]) / (2 * eps)
    return jac


def comfort_filters() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Af (8, 8), Bf (8, 3), Cf (3, 8)): Wk on heave'' and We on roll'', pitch'' without the
    band-limiting sections (the 0.4 Hz high pass and 100 Hz low pass hardly matter between them
    and would add 4 states per channel); strictly proper, so there is no feed-through."""
    blocks = []
    for name in ("Wk", "We", "We"):
        num, den = np.array([1.0]), np.array([1.0])
        for b, a, _ in analog_sections(name)[2:]:
            num, den = np.polymul(num, b), np.polymul(den, a)
        a_, b_, c_, d_ = scipy.signal.tf2ss(np.trim_zeros(num, "f"), den)
        assert np.allclose(d_, 0.0)
        blocks.append((a_, b_, c_))
    af = scipy.linalg.block_diag(*(b[0] for b in blocks))
    bf = scipy.linalg.block_diag(*(b[1] for b in blocks))
    cf = scipy.linalg.block_diag(*(b[2] for b in blocks))
    assert af.shape == (N_LQR_F, N_LQR_F)
    return af, bf, cf


def augmented(lm: FullCarModel):
    """(A, B, Cw): the car with the comfort filters driven by its body accelerations; Cw maps the
    augmented state to the weighted accelerations."""
    af, bf, cf = comfort_filters()
    a = np.block([[lm.A, np.zeros((N_Z, N_LQR_F))], [bf @ lm.Cacc, af]])
    b = np.vstack([lm.B, bf @ lm.Dacc])
    cw = np.hstack([np.zeros((3, N_Z)), cf])
    return a, b, cw


def cost_matrices(v: VehicleParams, lm: FullCarModel, w: LqrWeights):
    """(A, B, Q, R, N) of J = int z'Qz + f'Rf + 2 z'N f dt on the design state (the augmented
    one with iso_weighting; module docstring)."""
    wa = np.diag([w.heave, w.roll * ROLL_FACTOR_M_PER_RAD**2, w.pitch * PITCH_FACTOR_M_PER_RAD**2])
    nz = N_Z + N_LQR_F
    if w.iso_weighting:
        a, b, cw = augmented(lm)
        q = cw.T @ wa @ cw
        r = np.zeros((4, 4))
        nn = np.zeros((nz, 4))
    else:
        a = np.block([[lm.A, np.zeros((N_Z, N_LQR_F))], [np.zeros((N_LQR_F, N_Z)), -np.eye(N_LQR_F)]])
        b = np.vstack([lm.B, np.zeros((N_LQR_F, 4))])
        cacc = np.hstack([lm.Cacc, np.zeros((3, N_LQR_F))])
        q = cacc.T @ wa @ cacc
        r = lm.Dacc.T @ wa @ lm.Dacc
        nn = cacc.T @ wa @ lm.Dacc
    q[0:4, 0:4] += w.rho_travel / TRAVEL_SCALE_M**2 * np.eye(4)
    tyre_scale = v.tyre_stiffness_n_per_m / static_tyre_loads_n(v)
    ce = np.hstack([lm.Ce, np.zeros((4, N_LQR_F))])
    q += w.rho_tyre * ce.T @ np.diag(tyre_scale**2) @ ce
    r += w.rho_force / v.peak_actuator_force_n**2 * np.eye(4)
    # exact symmetry (rounding in the products leaves ~1e-16 asymmetry; python-control checks it)
    return a, b, 0.5 * (q + q.T), 0.5 * (r + r.T), nn


def measured_maps(lm: FullCarModel) -> tuple[np.ndarray, np.ndarray]:
    """(R, S): design state = R x_hat, x_hat = S design state (warp-free road), x_hat in the
    runtime's N_LQR_X coordinates [d, e, q', W', xf]."""
    r = scipy.linalg.block_diag(lm.R15, np.eye(N_LQR_F))
    s = scipy.linalg.block_diag(lm.S15, np.eye(N_LQR_F))
    return r, s


def design(v: VehicleParams, w: LqrWeights, tyre_lowpass_hz: float = 0.0) -> dict:
    lm = linear_model(v)
    a, b, q, r, nn = cost_matrices(v, lm, w)
    kz, _, cl_eigs = control.lqr(a, b, q, r, nn)
    kz = np.asarray(kz)
    if not w.iso_weighting:
        kz[:, N_Z:] = 0.0  # the placeholder filter states are uncoupled: their gains are 0 anyway
    k_meas = kz @ measured_maps(lm)[0]
    af, bf, _ = comfort_filters()
    c = corner_params(v)
    return {
        "schema": LQR_SCHEMA,
        "K": k_meas.tolist(),
        "K_reduced": kz.tolist(),
        "state": ["d1", "d2", "d3", "d4", "e1", "e2", "e3", "e4", "heave_dot", "roll_dot", "pitch_dot",
                  "W1_dot", "W2_dot", "W3_dot", "W4_dot"] + [f"xf{i + 1}" for i in range(N_LQR_F)],  # fmt: skip
        "filter": {"A": af.tolist(), "B": bf.tolist(), "inputs": ["heave_dd", "roll_dd", "pitch_dd"],
                   "what": "Wk (heave) and We (roll, pitch) without band limits, continuous"},  # fmt: skip
        "tyre_estimate_lowpass_hz": float(tyre_lowpass_hz),
        "weights": w.__dict__.copy(),
        "model": {
            "half_track_m": 0.5 * v.track_width_m,
            "cg_to_front_m": v.cg_to_front_m,
            "cg_to_rear_m": v.cg_to_rear_m,
            "ks_n_per_m": c["ks"].tolist(),
            "cs_ns_per_m": c["cs"].tolist(),
            "mu_kg": c["mu"].tolist(),
            "kt_n_per_m": c["kt"].tolist(),
        },
        "f_max_n": v.peak_actuator_force_n,
        "closed_loop_max_real_per_s": float(np.max(np.real(cl_eigs))),
        "provenance": {
            "script": "design/lqr_design.py",
            "python_control": control.__version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        },
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="gains/lqr_ideal.json")
    for f in ("rho_travel", "rho_tyre", "rho_force", "heave", "roll", "pitch"):
        ap.add_argument("--" + f.replace("_", "-"), type=float, default=getattr(LqrWeights(), f))
    ap.add_argument("--no-iso-weighting", action="store_true")
    ap.add_argument("--tyre-lowpass-hz", type=float, default=0.0)
    a = ap.parse_args(argv)
    w = LqrWeights(a.rho_travel, a.rho_tyre, a.rho_force, a.heave, a.roll, a.pitch, not a.no_iso_weighting)
    doc = design(VehicleParams(), w, a.tyre_lowpass_hz)
    Path(a.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {a.out}: closed-loop max Re(eig) {doc['closed_loop_max_real_per_s']:.3f} 1/s")


if __name__ == "__main__":
    main()
