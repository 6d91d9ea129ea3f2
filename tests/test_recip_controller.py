"""Controller-level vectors for the reciprocal of the membership sum (the fuzzy normalisation).

recip(mu_sum) keeps y ~ 1/m at 30 fraction bits through two Newton steps and rounds the result into
`recip` (u6.18): it drops d = L - 4 bits, L the bit length of the u3.16 sum. Near the large end of
the sum (x at a centre, sum ~1.037, L = 17) d = 13 and a one-LSB slip of y reaches the output once
in ~8000 evaluations; near the small end (x towards the clip, sum down to exp(-4) = 0.0183, L = 11)
d = 7, once in ~128. Closed-loop traces and the old random frames mostly sit at the large end or at
the clip (a single sum), so a change of the Newton rounding in lut.py went unseen there. These
sequences drive every fuzzy input through both ends of the sum, for longer than the ring (L = 256
samples), and compare the integer firmware with the independent quantised float twin
(firmware_model/fixed/twin.py, its own Newton code) on all 84 internals of every sample.
"""

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from firmware_model.fixed.controller import INPUT_LSB, FixedController
from firmware_model.fixed.tables import I_MSUM, INTERNAL_NAMES, build_tables
from firmware_model.fixed.twin import QuantisedReference
from firmware_model.gains import default_gains, paper_table_iv

N_SAMPLES = 320  # > the 256-sample ring: the GL history wraps
GAINS = {"default": lambda: default_gains("afsmc"), "table_iv": paper_table_iv}
CENTRE, EDGE, ANY = 0, 1, 2


@functools.lru_cache(maxsize=None)
def _kx():
    """Value of one raw on the membership axis per fuzzy column (DBC LSB / scale)."""
    t = build_tables()
    return np.array([t.values()["pc"][i] for i in range(4)])


def frames_from_segments(segments, seed, n=N_SAMPLES):
    """(n, 4, 5) raw frames. Each segment (length, 16 modes) sets, per corner and fuzzy column, where
    x goes for that many samples: CENTRE (within 0.03 of a centre: sum near its maximum), EDGE
    (|x| in [1.2, 1.6], past the 1.5 clip too: sum down to its minimum) or ANY; F is random."""
    rng = np.random.default_rng(seed)
    kx = _kx()
    out = np.zeros((n, 4, 5), dtype=np.int64)
    k = 0
    while k < n:
        for length, modes in segments:
            m = min(length, n - k)
            if m <= 0:
                break
            for c in range(4):
                for i in range(4):
                    mode = modes[4 * c + i]
                    if mode == CENTRE:
                        x = rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0], m) + rng.uniform(-0.03, 0.03, m)
                    elif mode == EDGE:
                        x = rng.choice([-1.0, 1.0], m) * rng.uniform(1.2, 1.6, m)
                    else:
                        x = rng.uniform(-1.6, 1.6, m)
                    out[k:k + m, c, i] = np.round(x / kx[i])
            out[k:k + m, :, 4] = rng.integers(-524287, 524288, (m, 4))
            k += m
    return out


@functools.lru_cache(maxsize=None)
def _pair(name):
    return FixedController(GAINS[name]()), QuantisedReference(GAINS[name]())


def _models(name):
    """A firmware and a twin for the named gains, in their power-on state (built once, reset)."""
    fx, q = _pair(name)
    fx.reset()
    q.reset()
    return fx, q


def run_both(gains, frames):
    """Step the firmware and the twin on the decoded frames; fail at the first differing signal.
    Returns every sample's (4, 4) membership sums (raw) for the coverage checks."""
    fx, q = _models(gains)
    sums = np.zeros((frames.shape[0], 4, 4), dtype=np.int64)
    for k, raw in enumerate(frames):
        s = raw * INPUT_LSB  # what the CAN frame decodes
        uf, uq = fx.step(s), q.step(s)
        a, b = fx.internals, q.internals
        if not np.array_equal(a.astype(np.float64), b):
            c, j = np.argwhere(a.astype(np.float64) != b)[0]
            pytest.fail(f"sample {k}: corner {c} {INTERNAL_NAMES[j]}: fixed {a[c, j]} twin {b[c, j]!r}")
        assert np.array_equal(uf, uq) and np.array_equal(fx.status[1:], q.qstat[1:].astype(np.int64))
        sums[k] = a[:, I_MSUM:I_MSUM + 4]
    assert fx.status[0] == 0 and q.qstat[0] == 0  # no checked point overflowed in either
    assert fx.ring_position == frames.shape[0] % 256
    return sums


def _coverage(sums):
    """(distinct sums below 0.1, distinct sums above 1.03): both ends of the normalisation."""
    v = np.unique(sums) / 65536.0
    return int(np.sum(v < 0.1)), int(np.sum(v > 1.03))


_segment = st.tuples(st.integers(1, 64), st.lists(st.sampled_from([CENTRE, EDGE, ANY]), min_size=16, max_size=16))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_segment, min_size=1, max_size=8), st.integers(0, 2 ** 32 - 1), st.sampled_from(list(GAINS)))
def test_twin_bit_exact_with_the_sum_near_its_extremes(segments, seed, gains):
    frames = frames_from_segments(segments, seed)
    sums = run_both(gains, frames)
    assert sums.min() >= 1199 and sums.max() <= 67942  # exp(-4) .. 1 + 2 e^-4 + 2 e^-16 (u3.16)


def sweep_frames(kx, seed=5):
    """Every x on the membership grid (s1.14) with 1.2 <= |x| <= 1.5 (sum from 0.48 down to its
    minimum at the clip), every x within 0.03 of each centre (sum near its maximum) and a few past
    the clip, each once, shuffled over the 16 fuzzy inputs of the samples."""
    one = 1 << 14
    edge = np.arange(round(1.2 * one), round(1.5 * one) + 1)
    near = np.concatenate([np.arange(round((c - 0.03) * one), round((c + 0.03) * one) + 1)
                           for c in (-1.0, -0.5, 0.0, 0.5, 1.0)])
    xs = np.concatenate([edge, -edge, near, np.array([1.55, -1.55, 1.6, -1.6]) * one])
    xs = np.random.default_rng(seed).permutation(xs)
    n = -(-xs.size // 16)
    xs = np.concatenate([xs, np.zeros(16 * n - xs.size)]).reshape(n, 4, 4)
    frames = np.zeros((n, 4, 5), dtype=np.int64)
    frames[:, :, :4] = np.round(xs / one / kx)  # |error| < 0.17 x-LSB: lands on the target x
    t = np.arange(n)
    frames[:, :, 4] = np.round(np.sin(t / 17.0)[:, None] * 524287 * np.array([1.0, -0.7, 0.4, -0.1]))
    return frames


@pytest.mark.parametrize("gains", list(GAINS))
def test_twin_bit_exact_sweeping_both_ends_of_the_sum(gains):
    """Deterministic: both ends of the normalisation swept on the whole input grid (~920 samples,
    the ring wraps three times), firmware against twin on every internal signal."""
    frames = sweep_frames(_kx())
    assert frames.shape[0] > 3 * 256
    sums = run_both(gains, frames)
    low, high = _coverage(sums)
    assert low > 1500 and high > 250, (low, high)  # measured 1977 and 280 distinct sums
    assert sums.min() <= 1210  # the clip (x = 1.5: the sum is exp(-4) + exp(-9) + ...)
