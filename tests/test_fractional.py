"""Grunwald-Letnikov operators, through the kernel's ring buffer, against closed forms."""

import math

import numpy as np
import pytest
from scipy.special import factorial, gammaln, poch
from scipy.special import gamma as G

from firmware_model import fractional as fr
from afsmc_common import ConfigError

ORDERS = (-0.9, -0.5, 0.3, 0.8)


def _gl_at_one(order, k, h, memory_len=None):
    """D^order t^k at t = 1 from samples t_0 = 0 .. t_N = 1, via the kernel path."""
    n = int(round(1.0 / h))
    t = np.arange(n + 1) * h
    mem = n + 1 if memory_len is None else memory_len
    # gl_series takes the integral order as lambda >= 0 and the derivative order eta.
    lam, eta = (-order, 0.0) if order < 0 else (0.0, order)
    out = fr.gl_series(t**k, lam, eta, mem, h)
    return out[-1, 0 if order < 0 else 1]


def _exact(order, k, t=1.0):
    return G(k + 1) / G(k + 1 - order) * t ** (k - order)


def test_weights_are_signed_binomials():
    for a in ORDERS + (0.0, 1.0, -1.0, 0.97):
        j = np.arange(40)
        # (-1)^j binom(a, j) = (-a)_j / j!  (rising factorial; scipy's binom is nan at a = -1)
        np.testing.assert_allclose(fr.binomial_weights(a, 40), poch(-a, j) / factorial(j), rtol=1e-12, atol=1e-15)


def test_reference_values_of_half_derivatives():
    # REFERENCES.md: D^0.5 t = 1.128379, D^0.5 t^2 = 1.504506 at t = 1.
    for k, expect in ((1, 1.128379), (2, 1.504506)):
        assert _exact(0.5, k) == pytest.approx(expect, abs=5e-7)
        d1, d2 = _gl_at_one(0.5, k, 1e-3), _gl_at_one(0.5, k, 5e-4)
        assert abs(d1 - expect) < 1e-3
        assert abs((2 * d2 - d1) - expect) < 2e-6  # Richardson removes the O(h) term


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("k", (1, 2))
def test_closed_form_and_first_order_error(order, k):
    exact = _exact(order, k)
    h = 1e-3
    err = _gl_at_one(order, k, h) - exact
    # Leading GL error: ((1 - e^-hs)/h)^a = s^a (1 - a h s / 2 + ...), so err ~ -(a h / 2) D^(a+1) t^k.
    lead = -(order * h / 2) * G(k + 1) / G(k - order)
    assert err == pytest.approx(lead, rel=0.02)
    assert abs(err) < 1e-3
    err2 = _gl_at_one(order, k, h / 2) - exact
    assert err / err2 == pytest.approx(2.0, abs=0.02)


@pytest.mark.parametrize("order", (0.3, 0.8, 0.5))
@pytest.mark.parametrize("k", (1, 2))
def test_short_memory_error_is_below_podlubny_bound(order, k, record_property):
    h, t_end = 1e-3, 1.0
    full = _gl_at_one(order, k, h)
    ratios = []
    for mem in (50, 100, 200, 500):
        measured = abs(_gl_at_one(order, k, h, memory_len=mem) - full)
        bound = fr.podlubny_bound(order, max_abs=t_end**k, memory_s=mem * h)
        assert bound == pytest.approx((mem * h) ** (-order) / abs(G(1 - order)), rel=1e-12)
        assert 0.0 < measured <= bound
        ratios.append(float(measured / bound))  # builtin floats: a report crosses to xdist's controller
    record_property(f"podlubny_ratio_a{order}_k{k}", ratios)
    # The bound is pessimistic and gets more so with L (the old samples of t^k are small).
    assert ratios[-1] < ratios[0] < 1.0


@pytest.mark.parametrize("lam", (0.5, 0.9))
@pytest.mark.parametrize("k", (1, 2))
def test_truncated_integral_is_below_its_bound(lam, k, record_property):
    h = 1e-3
    full = _gl_at_one(-lam, k, h)
    for mem in (50, 200, 500):
        measured = abs(_gl_at_one(-lam, k, h, memory_len=mem) - full)
        bound = fr.podlubny_bound(-lam, max_abs=1.0, memory_s=mem * h, t_s=1.0)
        assert 0.0 < measured <= bound
        record_property(f"integral_ratio_l{lam}_k{k}_L{mem}", float(measured / bound))


def test_special_orders():
    rng = np.random.default_rng(1)
    x = rng.normal(size=300)
    h = 1e-3
    out = fr.gl_series(x, 0.0, 1.0, 16, h)
    np.testing.assert_array_equal(out[:, 0], x)  # D^0 is the identity
    np.testing.assert_allclose(out[:, 1], np.diff(np.concatenate(([0.0], x))) / h, rtol=1e-12)  # backward difference
    out = fr.gl_series(x, 1.0, 0.0, 16, h)  # D^-1: rectangle rule over the last 16 samples
    window = np.convolve(x, np.ones(16))[: len(x)] * h
    np.testing.assert_allclose(out[:, 0], window, rtol=1e-12, atol=1e-15)


def test_ring_buffer_matches_a_truncated_convolution_across_wraps():
    rng = np.random.default_rng(2)
    x = rng.normal(size=1000)
    h, mem = 1e-3, 37  # 27 wraps, and the length does not divide 1000
    out = fr.gl_series(x, 0.47, 0.77, mem, h)
    wi = fr.gl_weights(-0.47, mem, h)
    wd = fr.gl_weights(0.77, mem, h)
    np.testing.assert_allclose(out[:, 0], np.convolve(x, wi)[: len(x)], rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(out[:, 1], np.convolve(x, wd)[: len(x)], rtol=1e-11, atol=1e-10)


@pytest.mark.parametrize("lam", (0.0, 0.3, 0.88, 1.0))
def test_bounded_memory_bounds_the_integral(lam):
    # Constant error e = 1 forever: the integral stops growing after L samples at
    # h^lam sum_{j<L} w_j = h^lam Gamma(L + lam) / (Gamma(lam + 1) Gamma(L)) (the anti-windup bound).
    h, mem = 1e-3, 200
    out = fr.gl_series(np.ones(3 * mem), lam, 0.5, mem, h)[:, 0]
    plateau = h**lam * math.exp(gammaln(mem + lam) - gammaln(lam + 1) - gammaln(mem))
    assert out[-1] == pytest.approx(plateau, rel=1e-12)
    assert np.all(np.abs(out) <= plateau * (1 + 1e-12))
    np.testing.assert_array_equal(out[mem:], out[-1])


def test_bad_arguments_are_config_errors():
    with pytest.raises(ConfigError, match="memory_len"):
        fr.binomial_weights(0.5, 0)
    with pytest.raises(ConfigError, match="h_s"):
        fr.gl_weights(0.5, 8, 0.0)
    with pytest.raises(ConfigError, match="t_s"):
        fr.podlubny_bound(-0.5, 1.0, 0.1)
