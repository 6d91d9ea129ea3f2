"""The ECU's per-frame work as one compiled call (issue 14).

For a sensor frame (and, for the force family, the actuator-sensor frame completing a sample)
`frame_cycle` does in one call what the ECU did in four Python-level calls: the E2E Profile 5
check (`canframes.kernels.e2e_check`, the same kernel and the same state array as the stream's
`E2EReceiver`), the decode into a preallocated row (`decode_scaled_into`, SensorFrame's
kernel), the controller step (`closedloop.control.controller_step`, the one sample step's
controller half, on the node controller's own arrays: `ctrl.reset()` and `ctrl.diag` see the
same state), and the command
frame's encode into a preallocated buffer (`encode_sealed_into`: the packing, rounding,
saturation and CRC of `CommandFrame.encode`, status bits Ok). The ECU's Python loop keeps the
rest: stale cycles, the failsafe monitor (a failsafe cycle re-encodes in Python), diag, faults,
sends.

Why the entry point: numba's dispatcher types every argument on each call, and typing the
controller's named tuple (20-60 arrays) costs 5-17 us a call, more than the work. The compiled
entry point of the one signature (resolved once per session, `FastPath._bind`) skips that and
only unboxes (~1-2 us); the arguments of each call are fixed in type (int, bytes, int, int and
the session's arrays), which `_bind` checks against the dispatcher's own typing.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from afsmc_common.jit import compiled_entry_point
from canframes import kernels as _k
from canframes.codec import ActSensorFrame, CommandFrame, SensorFrame
from closedloop import control, registry
from closedloop.control import controller_struct
from firmware_model.force_loop import N_INNER_SENSORS

#: `want_k` of frame_cycle: step on any usable frame (the sensor frame of a controller without
#: the inner loop); -1 (or any sample index the frame does not carry): decode into `hold` only.
WANT_ANY = -2
WANT_NONE = -1
#: res[] of a call: the frame's sample index, 1 when the controller stepped and the command is
#: in the buffer, the command's saturated count (or -1 - index at a NaN volt).
R_SAMPLE, R_STEPPED, R_SAT = 0, 1, 2


@njit(cache=True)
def step_encode(ctrl, io, diag, k, counter, c_layout, c_q, c_header, c_out, c_data_id, res):
    """Controller step on io's row, then the command frame of sample k (Ok set) into c_out."""
    control.controller_step(ctrl, io, diag)
    c_header[0] = 0
    c_header[1] = counter & 0xFF
    c_header[2] = k
    c_header[3] = 1  # Ok
    c_header[4] = 0  # SensorStale
    c_header[5] = 0  # Failsafe
    res[R_SAT] = _k.encode_sealed_into(c_out, c_header, io.u, c_q, c_layout, c_data_id)
    res[R_STEPPED] = 1


@njit(cache=True)
def frame_cycle(arbitration_id, data, want_k, counter, rx_state, rx_cfg, layout, n_header, qtab, raws, vals,
                vals2d, hold, row, col0, partner, pcol0, ctrl, io, diag, c_layout, c_q, c_header, c_out, c_data_id,
                res):
    """One received frame: E2E check (counted in rx_state); when usable its decode; when it
    completes a sample (want_k WANT_ANY or its sample index) its values into row[:, col0:] and
    the partner frame's into row[:, pcol0:], the controller step and the command encode; else
    its values into `hold`. Returns the E2E status."""
    res[R_STEPPED] = 0
    status = _k.e2e_check(rx_state, rx_cfg, arbitration_id, data)
    if status > _k.E2E_OK_SOME_LOST:
        return status
    _k.decode_scaled_into(data, layout, n_header, qtab, raws, vals)
    k = raws[2]  # the sample index, after CRC and alive counter
    res[R_SAMPLE] = k
    m = vals2d.shape[1]
    if want_k == WANT_ANY or k == want_k:
        pm = partner.shape[1]
        for c in range(4):
            for j in range(m):
                row[c, col0 + j] = vals2d[c, j]
            for j in range(pm):
                row[c, pcol0 + j] = partner[c, j]
        step_encode(ctrl, io, diag, k, counter, c_layout, c_q, c_header, c_out, c_data_id, res)
    else:
        for c in range(4):
            for j in range(m):
                hold[c, j] = vals2d[c, j]
    return status


class FastPath:
    """One session's compiled per-frame calls for an ECU controller: `sensor(...)`, `act(...)`,
    `step(...)`, with the arrays they share (`io.sensors` / `io.full`: the sample row; `pend_s`,
    `pend_a`: a force-family frame waiting for its partner; `command`: the encoded command)."""

    def __init__(self, ctrl, controller: str, sensor_rx, act_rx=None) -> None:
        spec = registry.get(controller)
        self.reads_act = spec.reads_actuator_sensors
        self.ctrl_struct = controller_struct(ctrl, spec)
        u, self.diag = ctrl.kernel_outputs()
        flat = np.zeros(20)
        self.io = control.Io(flat, flat.reshape(4, 5), np.zeros((4, N_INNER_SENSORS)), np.zeros((4, 2)),
                             np.zeros((4, N_INNER_SENSORS)), u)
        self.pend_s = np.zeros((4, 5))
        self.pend_a = np.zeros((4, 2))
        self.res = np.zeros(3, dtype=np.int64)
        cmd = CommandFrame()
        self.command = np.zeros(cmd.length, dtype=np.uint8)
        self._c_header = np.zeros(len(cmd.HEADER), dtype=np.int64)
        self._cmd_args = (cmd.layout.table, cmd.layout.qtable(cmd.NAMES), self._c_header, self.command, np.int64(cmd.data_id), self.res)
        tail = (self.ctrl_struct, self.io, self.diag, *self._cmd_args)
        sens = SensorFrame()
        s_vals = np.zeros(20)
        if self.reads_act:
            row, partner, pcol0, hold = self.io.full, self.pend_a, 5, self.pend_s
        else:
            row, partner, pcol0, hold = self.io.sensors, np.zeros((4, 0)), 5, np.zeros((4, 5))
        self._sensor_args = (sensor_rx.state, sensor_rx.config, sens.layout.table, np.int64(len(sens.HEADER)),
                             sens.layout.qtable(sens.NAMES), np.zeros(len(sens.layout.signals), dtype=np.int64), s_vals,
                             s_vals.reshape(4, 5), hold, row, np.int64(0), partner, np.int64(pcol0), *tail)
        self._act_args = None
        if self.reads_act:
            act = ActSensorFrame()
            a_vals = np.zeros(8)
            self._act_args = (act_rx.state, act_rx.config, act.layout.table, np.int64(len(act.HEADER)), act.layout.qtable(act.NAMES),
                              np.zeros(len(act.layout.signals), dtype=np.int64), a_vals, a_vals.reshape(4, 2),
                              self.pend_a, self.io.full, np.int64(5), self.pend_s, np.int64(0), *tail)
        self._bind()

    def _bind(self) -> None:
        probe = (0, b"\0" * 3, WANT_NONE, 0)  # a wrong-length frame: classified, nothing else (uncounted below)
        self._sensor_call = self._bound(frame_cycle, probe, self._sensor_args)
        self._act_call = self._bound(frame_cycle, probe, self._act_args) if self._act_args else None

    @staticmethod
    def _bound(dispatcher, probe, args):
        rx_state = args[0]
        saved = rx_state.copy()
        dispatcher(*probe, *args)  # compile or load; the probe's classification is undone
        rx_state[:] = saved
        return compiled_entry_point(dispatcher, probe + args)

    def sensor(self, arbitration_id: int, data: bytes, want_k: int, counter: int) -> int:
        """frame_cycle on a sensor frame (data: bytes). Returns the E2E status code."""
        return self._sensor_call(arbitration_id, data, want_k, counter, *self._sensor_args)

    def act(self, arbitration_id: int, data: bytes, want_k: int, counter: int) -> int:
        """frame_cycle on an actuator-sensor frame (force family)."""
        return self._act_call(arbitration_id, data, want_k, counter, *self._act_args)

    def step(self, k: int, counter: int) -> None:
        """step_encode on the row as the caller filled it (a sample completed outside frame_cycle:
        rare, through the dispatcher)."""
        step_encode(self.ctrl_struct, self.io, self.diag, k, counter, *self._cmd_args)
