"""bench.rt_probe: the machine's own 1 kHz floor that bench.hil reports beside each real-time cell."""

import numpy as np

from bench import rt_probe


def test_stalls_are_counted_as_events_and_ticks():
    late = np.array([0.0, 0.9e-3, 0.6e-3, 0.9e-3, 0.0, 0.6e-3, 0.0]) + 1e-7
    s = rt_probe.summary(late)
    assert s["ticks_over_0.5ms"] == 4 and s["stalls_over_0.5ms"] == 2  # ticks 1-3 are one stall
    assert s["ticks_over_0.8ms"] == 2 and s["stalls_over_0.8ms"] == 2
    assert abs(s["max_us"] - 900.1) < 1e-6 and s["ticks"] == 7
    first = rt_probe.summary(np.array([1e-3, 0.0]))  # a stall at the first tick counts
    assert first["stalls_over_0.8ms"] == 1


def test_probe_ticks_at_the_sample_period():
    late = rt_probe.probe(0.05)
    assert late.size == 50 and (late >= 0.0).all()
