"""Fuzzy estimator basis xi(x) and its squared norm xi^T xi (MODEL.md section 2, paper eq. 14-16).

Stages, in the order the kernel runs them (each one a function here so the fixed-point twin can
mirror it):

1. input scaling: `scale_clip(x, inv_scale, clip)`: x_i = clip(signal_i * (1/scale_i), +-clip);
2. memberships: `memberships(x)`: five Gaussians exp(-((x - c_k) / w)^2), c_k = -1 .. 1 step
   0.5, w = 0.25;
3. normalisation: `normalise(m)`: nu_k = m_k * (1 / sum_k m_k);
4. xi^T xi: `xi2_factorised(x0..x3) = prod_i sum_k nu_ik^2`, because for a full-grid rule base
   the 625 normalised firing strengths factorise.

The guard: clipping the scaled input to [-clip, clip] (clip <= 2, default 1.5) keeps at least
one membership >= exp(-((clip - 1) / w)^2) (exp(-4) at 1.5), so the normaliser never divides by
zero or by an underflowed sum, and for |x| beyond the clip xi is that of the grid edge. Inputs
must be finite (the wrapper checks; the firmware sees integers).

The kernels' form, `xi2_grid`: the centres are a uniform grid symmetric about 0 (spacing
D = 0.5 = 2 w; the paper's +-pi/3, +-pi/6, 0 with width pi/12 on the axis scaled by 3/pi, the same
grid), so for a = |x| the five grades are, up to one common factor that the normalisation
cancels, t^i K_i with t = exp(-(2 D / w^2) a) = exp(-16 a) and K = (e^-16, e^-4, 1, e^-4, e^-16)
(centre 2D first): one `exp` per input instead of five, q(x) = q(-x) exactly, and one division
for the four inputs instead of four reciprocals. It rounds
differently from the stage form: both are within a few hundred u (u = 2^-53) of the exact
xi^T xi (tests/test_fast_kernels.py derives the bounds and checks them).

`xi2_brute` is the literal 625-rule form (eq. 16 then xi^T xi), kept as the check and the
benchmark baseline; `xi_vector` is the same in numpy for tests and plots.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Membership centres (paper Fig. 4) and width (the equations' width : spacing = 1 : 2).
MF_CENTRES = (-1.0, -0.5, 0.0, 0.5, 1.0)
MF_WIDTH = 0.25
N_MF = 5
N_INPUTS = 4
N_RULES = N_MF**N_INPUTS

# 1/w is exactly 4, so (x - c) * _INV_W rounds exactly like (x - c) / w.
_INV_W = 1.0 / MF_WIDTH
_C0, _C1, _C2, _C3, _C4 = MF_CENTRES

#: Grid spacing of the centres; `xi2_grid` needs them uniform and symmetric about 0.
MF_SPACING = _C1 - _C0
if any(c != (k - 2) * MF_SPACING for k, c in enumerate(MF_CENTRES)):
    raise ImportError("fuzzy.xi2_grid needs centres -2D, -D, 0, D, 2D")
#: t = exp(-GRID_RATE |x|) (16 for D = 0.5, w = 0.25: exact), and the grades' constant factors.
GRID_RATE = 2.0 * MF_SPACING / (MF_WIDTH * MF_WIDTH)
GRID_K1 = math.exp(-((MF_SPACING / MF_WIDTH) ** 2))  # e^-4: the centres one step from the nearest side
GRID_K2 = math.exp(-((2.0 * MF_SPACING / MF_WIDTH) ** 2))  # e^-16: the outer centres


@njit(cache=True, inline="always")
def scale_clip(x, inv_scale, clip):
    """Stage 1: a sensor value on the membership axis, clipped to [-clip, clip]."""
    v = x * inv_scale
    if v > clip:
        return clip
    if v < -clip:
        return -clip
    return v


@njit(cache=True, inline="always")
def _gauss(x, centre):
    d = (x - centre) * _INV_W
    return math.exp(-(d * d))


@njit(cache=True)
def memberships(x):
    """Stage 2: the five membership grades of one scaled input, centres in ascending order."""
    return (_gauss(x, _C0), _gauss(x, _C1), _gauss(x, _C2), _gauss(x, _C3), _gauss(x, _C4))


@njit(cache=True)
def normalise(m):
    """Stage 3: nu_k = m_k / sum_k m_k (sum left to right, one reciprocal)."""
    inv = 1.0 / ((((m[0] + m[1]) + m[2]) + m[3]) + m[4])
    return (m[0] * inv, m[1] * inv, m[2] * inv, m[3] * inv, m[4] * inv)


@njit(cache=True)
def sum_sq(nu):
    """sum_k nu_k^2 (left to right): one input's factor of xi^T xi."""
    return (((nu[0] * nu[0] + nu[1] * nu[1]) + nu[2] * nu[2]) + nu[3] * nu[3]) + nu[4] * nu[4]


@njit(cache=True)
def xi2_factorised(x0, x1, x2, x3):
    """Stage 4 (firmware path): xi^T xi from 20 memberships; inputs already scaled and clipped."""
    q0 = sum_sq(normalise(memberships(x0)))
    q1 = sum_sq(normalise(memberships(x1)))
    q2 = sum_sq(normalise(memberships(x2)))
    q3 = sum_sq(normalise(memberships(x3)))
    return ((q0 * q1) * q2) * q3


@njit(cache=True, inline="always")
def grid_sums(x):
    """(sum_k v_k, sum_k v_k^2) of one scaled, clipped input's grades v_k = t^i K_i (module
    docstring): q(x) = sum_k nu_k^2 is their second over the square of the first."""
    t = math.exp(-GRID_RATE * abs(x))
    t2 = t * t
    v1 = t * GRID_K1
    v3 = t2 * v1
    v4 = (t2 * t2) * GRID_K2
    total = (((GRID_K2 + v1) + t2) + v3) + v4
    squares = (((GRID_K2 * GRID_K2 + v1 * v1) + t2 * t2) + v3 * v3) + v4 * v4
    return total, squares


@njit(cache=True)
def xi2_grid(x0, x1, x2, x3):
    """xi^T xi as the kernels compute it: prod_i q(x_i) with one division for the four inputs,
    ((Q0 Q1)(Q2 Q3)) / ((S0 S1)(S2 S3))^2 (each S_i >= e^-16, the grade of the nearest centre at
    the clip: no underflow)."""
    s0, q0 = grid_sums(x0)
    s1, q1 = grid_sums(x1)
    s2, q2 = grid_sums(x2)
    s3, q3 = grid_sums(x3)
    den = (s0 * s1) * (s2 * s3)
    return ((q0 * q1) * (q2 * q3)) / (den * den)


@njit(cache=True)
def xi2_brute(x0, x1, x2, x3):
    """xi^T xi over the 625 rules as the paper writes it: products, their sum, xi_l, squares."""
    m0 = memberships(x0)
    m1 = memberships(x1)
    m2 = memberships(x2)
    m3 = memberships(x3)
    total = 0.0
    for a in range(N_MF):
        for b in range(N_MF):
            for c in range(N_MF):
                for d in range(N_MF):
                    total += m0[a] * m1[b] * m2[c] * m3[d]
    inv = 1.0 / total
    acc = 0.0
    for a in range(N_MF):
        for b in range(N_MF):
            for c in range(N_MF):
                for d in range(N_MF):
                    xi = m0[a] * m1[b] * m2[c] * m3[d] * inv
                    acc += xi * xi
    return acc


# ---- numpy helpers (tests, docs, plots); not on the per-step path ----------------------------


def scaled_inputs(signals, scales, clip: float = 1.5) -> np.ndarray:
    """[Z, Z', W, W'] in physical units -> the clipped membership-axis inputs, shape (4,)."""
    x = np.asarray(signals, dtype=np.float64) * (1.0 / np.asarray(scales, dtype=np.float64))
    return np.clip(x, -clip, clip)


def membership_matrix(x) -> np.ndarray:
    """(4, 5) membership grades of scaled inputs x (4,)."""
    x = np.asarray(x, dtype=np.float64).reshape(N_INPUTS, 1)
    d = (x - np.asarray(MF_CENTRES)) * _INV_W
    return np.exp(-(d * d))


def xi_vector(x) -> np.ndarray:
    """The 625 normalised firing strengths xi_l (rule index l = ((l1*5 + l2)*5 + l3)*5 + l4)."""
    mu = membership_matrix(x)
    prod = np.einsum("a,b,c,d->abcd", mu[0], mu[1], mu[2], mu[3]).ravel()
    return prod / prod.sum()
