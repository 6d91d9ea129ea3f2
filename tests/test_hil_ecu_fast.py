"""The ECU's fused per-frame call (hil/nodes/ecu_fast.py) against the Python path it replaced:
E2EReceiver.check, SensorFrame / ActSensorFrame.decode, the controller object's step and
CommandFrame.encode, frame by frame on the same stream (good, corrupted and repeated frames, a
reset in the middle). Bit-identical commands, diagnostics and receiver counters."""

from __future__ import annotations

import numpy as np
import pytest

from canframes import ActSensorFrame, CommandFrame, E2EStatus, SensorFrame
from hil.nodes import make_node_controller
from hil.nodes.ecu_fast import R_SAMPLE, R_SAT, R_STEPPED, WANT_ANY, WANT_NONE, FastPath


def _stream(n, rng, act):
    """(sample, sensor frame, act frame or None) with a few corrupted and repeated frames."""
    sens, asens = SensorFrame(), ActSensorFrame()
    scale = np.array([0.02, 0.3, 0.02, 0.5, 800.0])
    out = []
    for k in range(n):
        v = rng.normal(size=(4, 5)) * scale
        s = bytearray(sens.encode(k, v, k))
        a = asens.encode(k, np.column_stack([rng.normal(size=4) * 2e6, rng.normal(size=4) * 2e-4]), k) if act else None
        if k % 17 == 5:
            s[10] ^= 0x08  # BAD_CRC
        out.append((k, bytes(s), a))
        if k % 23 == 7:
            out.append((k, bytes(s), a))  # REPEATED
    return out


@pytest.mark.parametrize("name", ["afsmc", "afsmc-eq-fixed"])
def test_fused_call_equals_the_python_path(name):
    act = name == "afsmc-eq-fixed"
    py, fu = make_node_controller(name), make_node_controller(name)
    sens, asens, cmd = SensorFrame(), ActSensorFrame(), CommandFrame()
    rx_py, rx_fu = sens.receiver(), sens.receiver()
    arx_py, arx_fu = asens.receiver(), asens.receiver()
    fast = FastPath(fu, name, rx_fu, arx_fu)
    steps = 0
    for i, (k, s, a) in enumerate(_stream(120, np.random.default_rng(3), act)):
        if i == 60:
            py.reset()
            fu.reset()
        st_py = rx_py.check(sens.frame_id, s)
        if act:
            assert fast.sensor(sens.frame_id, s, WANT_NONE, 0) == st_py  # sensor first: it waits
            if not st_py.usable:
                continue
            assert np.array_equal(fast.pend_s, sens.decode(s)[1])
            st_a = arx_py.check(asens.frame_id, a)
            status = fast.act(asens.frame_id, a, k, i)
            assert status == st_a
            if not st_a.usable:
                continue
            row = np.hstack([sens.decode(s)[1], asens.decode(a)[1]])
        else:
            status = fast.sensor(sens.frame_id, s, WANT_ANY, i)
            assert status == st_py
            if not st_py.usable:
                assert fast.res[R_STEPPED] == 0
                continue
            row = sens.decode(s)[1]
        assert fast.res[R_STEPPED] == 1 and fast.res[R_SAMPLE] == k
        u = py.step(row)
        want = cmd.encode(k, u, i)
        assert fast.command.tobytes() == want
        assert fast.res[R_SAT] == 0
        assert np.array_equal(fu.diag, py.diag)
        steps += 1
    assert steps > 90
    assert np.array_equal(rx_fu.state, rx_py.state) and np.array_equal(arx_fu.state, arx_py.state)
    assert rx_fu.counts[E2EStatus.BAD_CRC] > 0 and rx_fu.counts[E2EStatus.REPEATED] > 0


def test_fused_encode_counts_saturation_as_the_codec():
    """Volts beyond the DBC range saturate and are counted as CommandFrame.encode counts them
    (the passive controller's output is 0 V: set the row so the step's u is what we test)."""
    cmd = CommandFrame()
    ctrl = make_node_controller("afsmc")
    sens = SensorFrame()
    fast = FastPath(ctrl, "afsmc", sens.receiver())
    v = np.zeros((4, 5))
    v[:, 0] = 0.05  # a large body displacement: the AFSMC's command saturates
    v[:, 4] = 1e4
    frame = sens.encode(0, v, 0)
    fast.sensor(sens.frame_id, frame, WANT_ANY, 0)
    py = make_node_controller("afsmc")
    u = py.step(sens.decode(frame)[1])
    assert fast.command.tobytes() == cmd.encode(0, u, 0)
    assert fast.res[R_SAT] == cmd.saturated
