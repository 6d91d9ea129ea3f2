"""Grunwald-Letnikov fractional operators with bounded memory (MODEL.md section 2, eq. 28).

    D^a e(t_k) ~ h^-a sum_{j<L} w_j e_{k-j},   w_0 = 1,  w_j = (1 - (1 + a) / j) w_{j-1}

a > 0 is a derivative, a < 0 an integral of order -a, a = 0 the identity. Samples before the
first one are zero (lower terminal at the first sample). The weights are computed once, with
h^-a folded in (`gl_weights`), so the per-step work is one dot product with the error history.

History layout (shared by the integral and the derivative of a corner): a shift register,
`hist (4, L)`, newest first: hist[c, j] = e_{k-j}. `gl_step` shifts corner c's row by one sample,
stores the new one at hist[c, 0] and, in the same pass, forms both dot products with the new
window. (Until the tenth session this was a ring with a moving position; the kernels keep the
`pos` argument, which now stays 0: the newest sample is at hist[c, pos] as before.)

The pass is one loop with a fixed trip count L, so its summation order does not depend on the
sample number. That order is left to LLVM (`fastmath` with only the `reassoc` and `contract`
flags: vector partial sums and fused multiply-adds, no `nnan`/`ninf`/`arcp`), which vectorises
it. Against the sequential newest-first sum (what the kernels did until the tenth session, kept
in tests/test_fast_kernels.py as the reference) the result moves in its last bits: both are
within gamma_L sum_j |w_j e_{k-j}| of the exact dot product (gamma_L = L u / (1 - L u),
u = 2^-53: any summation order of L products, FMA or not), so they differ by at most twice that.
The fixed-point twin's integer MAC is exact and has no order to match.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from afsmc_common import ConfigError

OP_INTEGRAL = 0  # gl_w[c, OP_INTEGRAL]: weights of D^-lambda
OP_DERIVATIVE = 1  # gl_w[c, OP_DERIVATIVE]: weights of D^eta


def binomial_weights(order: float, memory_len: int) -> np.ndarray:
    """w_0 .. w_{L-1} of D^order, without the h^-order factor (the recursion, left to right)."""
    order = float(order)
    if not math.isfinite(order):
        raise ConfigError(f"fractional order must be finite, got {order!r}")
    if isinstance(memory_len, bool) or int(memory_len) != memory_len or memory_len < 1:
        raise ConfigError(f"memory_len must be an integer >= 1, got {memory_len!r}")
    j = np.arange(1, int(memory_len), dtype=np.float64)
    # cumprod multiplies sequentially, so this is exactly the recursion w_j = r_j w_{j-1}.
    return np.concatenate(([1.0], np.cumprod(1.0 - (1.0 + order) / j)))


def gl_weights(order: float, memory_len: int, h_s: float) -> np.ndarray:
    """Weights with h^-order folded in: D^order e_k = sum_j out[j] e_{k-j}."""
    if not (h_s > 0.0 and math.isfinite(h_s)):
        raise ConfigError(f"sample period h_s must be > 0, got {h_s!r}")
    return binomial_weights(order, memory_len) * (float(h_s) ** (-float(order)))


def podlubny_bound(order: float, max_abs: float, memory_s: float, t_s: float | None = None) -> float:
    """Bound on |full-memory - truncated| for |e| <= max_abs (Podlubny 1999, short memory).

    Derivative (order > 0): max_abs L^-a / |Gamma(1 - a)|, L the memory in seconds.
    Integral (order < 0) the same argument needs the elapsed time t_s: the discarded part of
    the Riemann-Liouville integral is at most max_abs (t^-a - L^-a) / Gamma(1 - a).
    """
    a = float(order)
    if a > 0.0:
        return max_abs * memory_s ** (-a) / abs(math.gamma(1.0 - a))
    if a < 0.0:
        if t_s is None:
            raise ConfigError("podlubny_bound for an integral (order < 0) needs t_s")
        return max_abs * max(t_s ** (-a) - memory_s ** (-a), 0.0) / math.gamma(1.0 - a)
    return 0.0


#: The flags of the GL dot product (module docstring): reassociation and FMA contraction only.
GL_FASTMATH = {"reassoc", "contract"}


@njit(cache=True, fastmath=GL_FASTMATH, _nrt=False)
def gl_step(gl_w, c, hist, e):
    """Push e as corner c's newest sample (hist[c, 0], the older ones one place on) and return
    (D^-lambda e, D^eta e) over the new window: one pass, vectorised (module docstring)."""
    wi = gl_w[c, OP_INTEGRAL]
    wd = gl_w[c, OP_DERIVATIVE]
    row = hist[c]
    acc_i = 0.0
    acc_d = 0.0
    cur = e
    for j in range(wi.shape[0]):
        older = row[j]
        row[j] = cur
        acc_i += wi[j] * cur
        acc_d += wd[j] * cur
        cur = older
    return acc_i, acc_d


@njit(cache=True)
def _gl_series(signal, gl_w, hist, out):
    """Both operators of corner 0 over a whole signal, through the kernel's history."""
    for k in range(signal.shape[0]):
        a, b = gl_step(gl_w, 0, hist, signal[k])
        out[k, 0] = a
        out[k, 1] = b


def gl_series(signal, integral_order: float, derivative_order: float, memory_len: int, h_s: float) -> np.ndarray:
    """(N, 2): D^-integral_order and D^derivative_order of `signal`, as the kernel computes them.

    `integral_order` is lambda >= 0 (the operator applied is D^-lambda)."""
    signal = np.ascontiguousarray(signal, dtype=np.float64)
    if signal.ndim != 1:
        raise ConfigError(f"signal must be one-dimensional, got shape {signal.shape}")
    gl_w = np.zeros((4, 2, int(memory_len)))
    gl_w[0, OP_INTEGRAL] = gl_weights(-integral_order, memory_len, h_s)
    gl_w[0, OP_DERIVATIVE] = gl_weights(derivative_order, memory_len, h_s)
    hist = np.zeros((4, int(memory_len)))
    out = np.zeros((signal.shape[0], 2))
    _gl_series(signal, gl_w, hist, out)
    return out
