"""Read a session's CAN log back (`.blf`, `.asc` or candump `.log`) and decode it with cantools.

The decoding path is independent of the nodes' fast codec: python-can's `LogReader` parses the
file and cantools decodes every frame from `afsmc_common/afsmc.dbc`. Frames are first checked with
the E2E receiver (Profile 5), per frame type, so the log's rejection counts can be compared with
what the nodes reported; only usable frames enter the decoded arrays.
"""

from __future__ import annotations

import dataclasses
import io
import struct
import zlib
from pathlib import Path

import can
import cantools
from can.io.blf import BLFParseError
import numpy as np

from canframes import (DBC_PATH, ActSensorFrame, CommandFrame, DiagFrame, E2EStatus, SensorFrame, SessionCommand,
                       SessionFrame)
from canframes.codec import ACT_SENSOR_QUANTITIES, RX_COUNTER_FIELDS, SENSOR_QUANTITIES
from afsmc_common import CORNERS, SAMPLE_PERIOD_S, ConfigError

_CODECS = {c.MESSAGE: c for c in (SessionFrame, SensorFrame, ActSensorFrame, CommandFrame, DiagFrame)}
#: The 1 ms frames, checked with the DBC's counter gap; the host-facing ones allow gaps by design.
_CYCLIC = ("AFSMC_Sensor", "AFSMC_ActSensor", "AFSMC_Command")
_RX_SIGNALS = ("RxBadCrc", "RxRepeated", "RxJumped", "RxLost", "RxBadLength", "RxWrongId")
LOG_SUFFIXES = (".blf", ".asc", ".log")


@dataclasses.dataclass
class DecodedLog:
    path: Path
    n_frames: int
    frames: dict[str, dict[str, int]]  # frame name -> {"tx": n, "rx": n}
    e2e: dict[str, dict[str, int]]  # frame name -> E2E status name -> count
    unknown_ids: dict[int, int]
    sensor_sample: np.ndarray  # (n,) int64
    sensor_t_s: np.ndarray
    sensors: np.ndarray  # (n, 4, 5) [Z, Z', W, W', F] per corner
    act_sample: np.ndarray  # (a,) int64: the actuator-sensor frames' sample indices
    act_t_s: np.ndarray
    act_sensors: np.ndarray  # (a, 4, 2) [PL Pa, xv m] per corner
    command_sample: np.ndarray
    command_alive: np.ndarray  # E2E alive counter of each command frame
    command_t_s: np.ndarray
    volts: np.ndarray  # (m, 4)
    command_status: np.ndarray  # (m, 3) ok, sensor_stale, failsafe
    diag_sample: np.ndarray
    diag_t_s: np.ndarray
    diag_fd_n: np.ndarray  # (d, 4)
    diag_s: np.ndarray
    diag_phi_hat: np.ndarray
    diag_status: np.ndarray  # (d, 3)
    diag_rx: np.ndarray  # (d, 6) RX_COUNTER_FIELDS
    diag_exec_time_us: np.ndarray
    sessions: list[dict]
    #: bytes at the end that were being written when the writer died (`_intact_reader`)
    torn_tail_bytes: int = 0

    def summary(self) -> dict:
        def rng(a):
            return [int(a.min()), int(a.max())] if a.size else None

        def gaps(a):
            return int(np.sum(np.diff(np.unique(a)) > 1)) if a.size > 1 else 0

        st = self.command_status
        return {
            "path": str(self.path),
            "frames": self.n_frames,
            "by_frame": self.frames,
            "e2e": self.e2e,
            "unknown_ids": {f"{k:#x}": v for k, v in self.unknown_ids.items()},
            "sensor_samples": rng(self.sensor_sample),
            "sensor_sample_gaps": gaps(self.sensor_sample),
            "act_sensor_samples": rng(self.act_sample),
            "command_samples": rng(self.command_sample),
            "commands_ok": int(st[:, 0].sum()) if st.size else 0,
            "commands_sensor_stale": int(st[:, 1].sum()) if st.size else 0,
            "commands_failsafe": int(st[:, 2].sum()) if st.size else 0,
            "diag_frames": int(self.diag_sample.size),
            "ecu_rx_counters_last": dict(zip(RX_COUNTER_FIELDS, map(int, self.diag_rx[-1]))) if self.diag_rx.size else None,
            "sessions": self.sessions,
            "completeness": self.completeness(),
        }

    def completeness(self) -> dict:
        """Is this log one whole session: a START (which announces the sample count) and a STOP
        after it? A log cut short (a crash, a full disk, a partial copy) has no STOP. The sensor
        samples found are reported against the announced count, not required to match it: frames
        dropped by a fault never reached the wire, so a whole log may hold fewer."""
        starts = [s for s in self.sessions if s["command"] == int(SessionCommand.START)]
        stops = [s for s in self.sessions if s["command"] == int(SessionCommand.STOP)]
        announced = starts[-1]["samples"] if starts else None
        found = int(np.unique(self.sensor_sample).size)
        problem = None
        if len(starts) > 1:
            problem = f"{len(starts)} START frames: more than one session in one log"
        elif not starts:
            problem = f"no START frame (found {found} sensor samples)"
        elif not [s for s in stops if s["t_s"] >= starts[-1]["t_s"]]:
            problem = (f"no STOP frame after the START: the log is truncated; found {found} of the "
                       f"{announced} sensor samples the START announced")
        if problem and self.torn_tail_bytes:
            problem += (f" (its last {self.torn_tail_bytes} bytes were being written when the writer died: "
                        f"read as far as they go)")
        return {"starts": len(starts), "stops": len(stops), "announced_samples": announced,
                "sensor_samples_found": found, "complete": problem is None, "problem": problem,
                "torn_tail_bytes": self.torn_tail_bytes}


def _intact_reader(path: Path):
    """(python-can reader, torn bytes): a log whose writer was killed (SIGKILL, power) can end in
    the middle of a frame. Its readable part is read and the torn end left out. A BLF (whose
    header's counts, written only by `stop()` or a flush, python-can's BLFReader does not need: it
    reads objects to the end of the file): a last container cut inside its compressed data is read
    as far as it goes (zlib decodes a stream's prefix; the reader skips an object the container
    does not hold whole), one cut inside its 32 bytes of headers, on which BLFReader would raise
    `struct.error`, is left out. A text log up to its last whole line (a cut ASC / candump line
    would otherwise parse as a shorter frame). A file damaged elsewhere is left to the reader,
    which refuses it."""
    data = path.read_bytes()
    suffix = path.suffix.lower()
    if suffix == ".blf":
        from can.io.blf import FILE_HEADER_STRUCT, LOG_CONTAINER_STRUCT, OBJ_HEADER_BASE_STRUCT

        if len(data) < FILE_HEADER_STRUCT.size:
            return can.LogReader(str(path)), 0
        pos = FILE_HEADER_STRUCT.unpack_from(data)[1]
        while pos + OBJ_HEADER_BASE_STRUCT.size <= len(data):
            signature, _, _, obj_size, _ = OBJ_HEADER_BASE_STRUCT.unpack_from(data, pos)
            if signature != b"LOBJ" or obj_size < OBJ_HEADER_BASE_STRUCT.size:
                return can.LogReader(str(path)), 0  # damaged, not torn: the reader says so
            end = pos + obj_size + obj_size % 4  # python-can's padding rule (BLFReader, BLFWriter)
            if end > len(data):
                break
            pos = end
        torn = len(data) - pos
        if torn <= 0:
            return can.LogReader(str(path)), 0
        if torn >= OBJ_HEADER_BASE_STRUCT.size + LOG_CONTAINER_STRUCT.size:
            return can.LogReader(str(path)), torn  # its headers whole: read as far as it goes
        return can.BLFReader(io.BytesIO(data[:pos])), torn
    if not data or data.endswith(b"\n"):
        return can.LogReader(str(path)), 0
    cut = data.rfind(b"\n") + 1
    text = io.StringIO(data[:cut].decode("utf-8"))  # a binary file: UnicodeDecodeError, "damaged"
    reader = can.ASCReader(text) if suffix == ".asc" else can.CanutilsLogReader(text)
    return reader, len(data) - cut


def _database():
    return cantools.database.load_file(str(DBC_PATH))


def read_log(path: str | Path) -> DecodedLog:
    """Decode a CAN log of a session; ConfigError for a missing or unreadable file."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"log '{path}' does not exist")
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise ConfigError(f"log '{path}' must be one of {', '.join(LOG_SUFFIXES)} (python-can's LogReader formats)")
    db = _database()
    by_id = {m.frame_id: m for m in db.messages}
    rx = {}
    for m in db.messages:
        codec = _CODECS[m.name]()
        # Session and Diag are host-facing with gaps by design (RESET repeats, deferred Diag).
        rx[m.frame_id] = codec.receiver(None if m.name in _CYCLIC else 254)
    frames = {m.name: {"tx": 0, "rx": 0} for m in db.messages}
    unknown: dict[int, int] = {}
    sens, acts, cmds, diags, sessions = [], [], [], [], []
    t_first = None
    n = 0
    torn = 0
    try:
        reader, torn = _intact_reader(path)
        for msg in reader:
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            n += 1
            t_first = msg.timestamp if t_first is None else t_first
            t = msg.timestamp - t_first
            m = by_id.get(msg.arbitration_id)
            if m is None:
                unknown[msg.arbitration_id] = unknown.get(msg.arbitration_id, 0) + 1
                continue
            frames[m.name]["rx" if msg.is_rx else "tx"] += 1
            data = bytes(msg.data)
            if not rx[m.frame_id].check(msg.arbitration_id, data).usable:
                continue
            d = db.decode_message(m.frame_id, data, decode_choices=False)
            if m.name == "AFSMC_Sensor":
                sens.append((d["Sensor_Sample"], t, [[d[f"{q}_{c}"] for q in SENSOR_QUANTITIES] for c in CORNERS]))
            elif m.name == "AFSMC_ActSensor":
                acts.append((d["ActSensor_Sample"], t,
                             [[d[f"{q}_{c}"] for q in ACT_SENSOR_QUANTITIES] for c in CORNERS]))
            elif m.name == "AFSMC_Command":
                cmds.append((d["Command_Sample"], t, [d[f"U_{c}"] for c in CORNERS],
                             (d["Command_Ok"], d["Command_SensorStale"], d["Command_Failsafe"]), d["Command_Alive"]))
            elif m.name == "AFSMC_Diag":
                diags.append((d["Diag_Sample"], t, [d[f"FD_{c}"] for c in CORNERS], [d[f"S_{c}"] for c in CORNERS],
                              [d[f"PHI_{c}"] for c in CORNERS], (d["Diag_Ok"], d["Diag_SensorStale"], d["Diag_Failsafe"]),
                              [d[f"Diag_{s}"] for s in _RX_SIGNALS], d["Diag_ExecTime"]))
            else:
                sessions.append({"t_s": t, "command": int(d["Session_Cmd"]), "mode": int(d["Session_Mode"]),
                                 "kind": int(d["Session_Kind"]), "seed": int(d["Session_Seed"]),
                                 "samples": int(d["Session_Samples"])})
        stop = getattr(reader, "stop", None)
        if stop:
            stop()
    except (OSError, ValueError, EOFError, struct.error, zlib.error, BLFParseError) as exc:
        # A damaged file: zlib.error (a BLF container's compressed data), BLFParseError (its
        # object headers), ValueError / struct.error (ASC and candump lines).
        raise ConfigError(f"log '{path}' is damaged and cannot be read past frame {n}: "
                          f"{type(exc).__name__}: {exc}") from None

    def col(rows, i, dtype=np.float64, shape=()):
        return np.array([r[i] for r in rows], dtype=dtype).reshape((len(rows), *shape))

    e2e = {m.name: {s.name.lower(): int(rx[m.frame_id].counts[s]) for s in E2EStatus} for m in db.messages}
    for m in db.messages:
        e2e[m.name]["lost"] = int(rx[m.frame_id].lost)
    return DecodedLog(
        path=path, n_frames=n, frames=frames, e2e=e2e, unknown_ids=unknown,
        sensor_sample=col(sens, 0, np.int64), sensor_t_s=col(sens, 1), sensors=col(sens, 2, shape=(4, 5)),
        act_sample=col(acts, 0, np.int64), act_t_s=col(acts, 1), act_sensors=col(acts, 2, shape=(4, 2)),
        command_sample=col(cmds, 0, np.int64), command_t_s=col(cmds, 1), volts=col(cmds, 2, shape=(4,)),
        command_status=col(cmds, 3, bool, (3,)), command_alive=col(cmds, 4, np.int64),
        diag_sample=col(diags, 0, np.int64), diag_t_s=col(diags, 1), diag_fd_n=col(diags, 2, shape=(4,)),
        diag_s=col(diags, 3, shape=(4,)), diag_phi_hat=col(diags, 4, shape=(4,)),
        diag_status=col(diags, 5, bool, (3,)), diag_rx=col(diags, 6, np.int64, (6,)),
        diag_exec_time_us=col(diags, 7, np.int64), sessions=sessions, torn_tail_bytes=torn,
    )


def plot_log(dec: DecodedLog, path: str | Path, title: str | None = None) -> Path:
    """Sensors, commands and diagnostics of a decoded log against the sample index."""
    from matplotlib.figure import Figure

    path = Path(path)
    act = dec.act_sample.size > 0  # a force-family session: the actuator frames' PL too
    fig = Figure(figsize=(11.0, 12.0 if act else 10.0), layout="constrained")
    ax = fig.subplots(6 if act else 5, 1, sharex=True)
    t_s = dec.sensor_sample * SAMPLE_PERIOD_S
    for j, c in enumerate(CORNERS):
        ax[0].plot(t_s, 1e3 * dec.sensors[:, j, 0], lw=0.8, label=c)
        ax[1].plot(t_s, dec.sensors[:, j, 4], lw=0.8, label=c)
        if act:
            ax[5].plot(dec.act_sample * SAMPLE_PERIOD_S, 1e-6 * dec.act_sensors[:, j, 0], lw=0.8, label=c)
        ax[2].plot(dec.command_sample * SAMPLE_PERIOD_S, dec.volts[:, j], lw=0.8, label=c)
        ax[3].plot(dec.diag_sample * SAMPLE_PERIOD_S, dec.diag_fd_n[:, j], lw=0.8, marker=".", ms=2, label=c)
        ax[4].plot(dec.diag_sample * SAMPLE_PERIOD_S, dec.diag_phi_hat[:, j], lw=0.8, marker=".", ms=2, label=c)
    if dec.command_status.size:
        cs = dec.command_sample * SAMPLE_PERIOD_S
        for i, (name, color) in enumerate((("sensor stale", "tab:orange"), ("failsafe", "tab:red"))):
            mask = dec.command_status[:, 1 + i]
            if mask.any():
                ax[2].scatter(cs[mask], np.zeros(mask.sum()) + (i + 1) * 0.1 * max(1e-3, np.abs(dec.volts).max()),
                              s=4, color=color, label=name)
    for a, label in zip(ax, ("sensor Z [mm]", "sensor F [N]", "command U [V]", "diag Fd [N]", "diag phi_hat",
                             "actuator PL [MPa]")):
        a.set_ylabel(label)
        a.grid(True, alpha=0.3)
    ax[0].legend(loc="upper right", fontsize="small", ncol=4)
    ax[2].legend(loc="upper right", fontsize="small", ncol=3)
    ax[-1].set_xlabel("sample time [s]")
    fig.suptitle(title or f"{dec.path.name}: {dec.n_frames} frames")
    from plant.plots import save_figure

    return save_figure(fig, path, dpi=110)


def print_log_summary(dec: DecodedLog, console=None) -> None:
    from rich.console import Console
    from rich.table import Table

    s = dec.summary()
    table = Table(title=f"CAN log {dec.path.name}: {dec.n_frames} frames")
    table.add_column("frame")
    table.add_column("tx", justify="right")
    table.add_column("rx", justify="right")
    table.add_column("E2E (not ok)")
    for name, c in dec.frames.items():
        bad = {k: v for k, v in dec.e2e[name].items() if v and k != "ok"}
        table.add_row(name, str(c["tx"]), str(c["rx"]), ", ".join(f"{k} {v}" for k, v in bad.items()) or "-")
    console = console or Console()
    console.print(table)
    console.print(f"sensor samples {s['sensor_samples']} (gaps {s['sensor_sample_gaps']}), command samples "
                  f"{s['command_samples']}: ok {s['commands_ok']}, sensor stale {s['commands_sensor_stale']}, "
                  f"failsafe {s['commands_failsafe']}; diag frames {s['diag_frames']}")
    if s["ecu_rx_counters_last"]:
        console.print("ECU receive counters (last Diag): " + ", ".join(f"{k} {v}" for k, v in s["ecu_rx_counters_last"].items()))
