"""CAN transports of the HIL: bus specs, opening python-can buses, logging taps, namespaces.

A bus spec is one string (`--bus`):

- `socketcan:vcan0` (any interface name): Linux SocketCAN, CAN FD (mtu 72 on a vcan);
- `virtual[:channel]`: python-can's in-process virtual bus (both nodes in one process);
- `udp:239.74.163.2[:port]`: python-can's `udp_multicast` interface, IPv4 group, default port
  43113; every process on the host that joins the group sees the frames;
- `auto` (the default): `socketcan:vcan0` where vcan0 exists, else `virtual`.

Every bus is opened with `fd=True`. The UDP transport refuses to open unless the kernel routes the
group to the loopback device (a private network namespace, see `netns_command`): multicast through
the default route would leave the host, and an HIL's 1 kHz traffic has no business on a LAN.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import queue
import re
import shutil
import subprocess
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import can
import numpy as np
from can.interfaces.virtual import VirtualBus

from afsmc_common import ConfigError
from afsmc_common.outputs import LOG_FLUSH_MS_DEFAULT, log_flush_period_s

DEFAULT_UDP_GROUP = "239.74.163.2"
DEFAULT_UDP_PORT = 43113
DEFAULT_VIRTUAL_CHANNEL = "afsmc"
DEFAULT_VCAN = "vcan0"
LOG_FORMATS = ("asc", "blf", "log")

_IFNAME = re.compile(r"^[A-Za-z0-9_.-]{1,15}$")  # Linux IFNAMSIZ - 1

BUS_SYNTAX = "auto, socketcan:IFACE, virtual[:CHANNEL] or udp:GROUP[:PORT]"


@dataclasses.dataclass(frozen=True)
class BusSpec:
    interface: str  # "socketcan" | "virtual" | "udp_multicast"
    channel: str
    port: int | None = None

    @property
    def in_process(self) -> bool:
        """True when both nodes must share one process (python-can's virtual bus)."""
        return self.interface == "virtual"

    @property
    def kind(self) -> str:
        return {"udp_multicast": "udp"}.get(self.interface, self.interface)

    def __str__(self) -> str:
        if self.interface == "udp_multicast":
            return f"udp:{self.channel}:{self.port}"
        return f"{self.kind}:{self.channel}"


def vcan_exists(name: str = DEFAULT_VCAN) -> bool:
    return Path("/sys/class/net", name).exists()


def parse_bus_spec(text: str | BusSpec) -> BusSpec:
    """Validate a `--bus` string; `auto` is resolved here (vcan0 if present, else virtual)."""
    if isinstance(text, BusSpec):
        return text
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"--bus must be one of {BUS_SYNTAX}; got {text!r}")
    text = text.strip()
    head, _, rest = text.partition(":")
    head = head.lower()
    if head == "auto":
        if rest:
            raise ConfigError(f"--bus auto takes no argument; got '{text}'")
        if vcan_exists(DEFAULT_VCAN):
            return BusSpec("socketcan", DEFAULT_VCAN)
        return BusSpec("virtual", DEFAULT_VIRTUAL_CHANNEL)
    if head == "virtual":
        return BusSpec("virtual", rest or DEFAULT_VIRTUAL_CHANNEL)
    if head == "socketcan":
        if not _IFNAME.match(rest):
            raise ConfigError(f"--bus socketcan needs an interface name of 1..15 characters [A-Za-z0-9_.-], e.g. socketcan:vcan0; got '{text}'")
        return BusSpec("socketcan", rest)
    if head in ("udp", "udp_multicast"):
        group, _, port_text = rest.partition(":")
        group = group or DEFAULT_UDP_GROUP
        try:
            addr = ipaddress.ip_address(group)
        except ValueError:
            raise ConfigError(f"--bus udp group '{group}' is not an IP address; use an IPv4 multicast group 224.0.0.0..239.255.255.255, e.g. udp:{DEFAULT_UDP_GROUP}") from None
        if addr.version != 4 or not addr.is_multicast:
            # python-can's IPv6 default group never delivers on loopback, the only place we send.
            raise ConfigError(f"--bus udp group '{group}' must be an IPv4 multicast address in 224.0.0.0..239.255.255.255")
        port = DEFAULT_UDP_PORT
        if port_text:
            if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
                raise ConfigError(f"--bus udp port '{port_text}' must be an integer in 1..65535")
            port = int(port_text)
        return BusSpec("udp_multicast", str(addr), port)
    raise ConfigError(f"--bus must be one of {BUS_SYNTAX}; got '{text}'")


def multicast_route_device(group: str) -> str | None:
    """The device the kernel would send `group` through (None if there is no route or no `ip`)."""
    ip = shutil.which("ip")
    if ip is None:
        return None
    try:
        out = subprocess.run([ip, "route", "get", group], capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    m = re.search(r"\bdev\s+(\S+)", out)
    return m.group(1) if m else None


def check_udp_stays_local(spec: BusSpec) -> None:
    dev = multicast_route_device(spec.channel)
    if dev != "lo":
        where = f"through '{dev}'" if dev else "(no route found)"
        raise ConfigError(
            f"--bus {spec}: multicast to {spec.channel} would leave this host {where}; run inside a private "
            "network namespace (--netns) or route 224.0.0.0/4 to lo"
        )


#: The python-can series this module's restatements of python-can internals were checked against
#: (tests/test_hil_bus.py): `InProcessBus.send` (VirtualBus.send's fields and queues) and the
#: Store*Writers (python-can's line formats and BLF structs, byte for byte). With any other series
#: the virtual bus is python-can's own and NodeLog uses python-can's writers through
#: `on_message_received` (the same traffic and files, ~27 us a frame more each).
PYTHON_CAN_TESTED_SERIES = "4.6."


def tested_python_can(can_version: str) -> bool:
    return can_version.startswith(PYTHON_CAN_TESTED_SERIES)


#: The python-can interface name of `InProcessBus` (the package's "can.interface" entry point,
#: pyproject.toml; `open_bus` also registers it at run time, below).
IN_PROCESS_INTERFACE = "afsmc_virtual"


class InProcessBus(VirtualBus):
    """python-can's virtual bus (`can.interfaces.virtual.VirtualBus`: the same channels, queues
    and semantics; a VirtualBus on the same channel name in this process shares the traffic)
    with a cheaper copy per receiver. VirtualBus.send hands each receiver `copy.deepcopy(msg)`,
    27 us a frame on this machine (deepcopy's memo and dispatch around Message.__deepcopy__), a
    tenth of a lockstep sample; here each receiver gets a new Message with its own bytearray of
    the data, which is what the deep copy amounts to for a Message (its fields are numbers,
    booleans and the data; the channel is overwritten with this bus's, as VirtualBus does). ~4 us.

    `send` is VirtualBus.send with that copy; everything else is inherited."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        own = self.queue
        for bus_queue in self.channel:
            if bus_queue is own and not self.receive_own_messages:
                continue
            copy = can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id,
                               is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                               is_error_frame=msg.is_error_frame, channel=self.channel_id, dlc=msg.dlc,
                               data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=bus_queue is not own,
                               bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator)
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


def register_in_process_interface() -> None:
    """`can.Bus(interface="afsmc_virtual")` in this process, as the installed entry point does
    for a fresh interpreter (python-can reads entry points once, at its import)."""
    import can.interfaces
    import can.util

    if IN_PROCESS_INTERFACE not in can.interfaces.BACKENDS:
        can.interfaces.BACKENDS[IN_PROCESS_INTERFACE] = (__name__, InProcessBus.__name__)
        valid = frozenset(can.interfaces.BACKENDS)
        can.interfaces.VALID_INTERFACES = valid
        can.util.VALID_INTERFACES = valid  # what can.Bus checks the name against


def virtual_interface(can_version: str) -> str:
    """The python-can interface `virtual` opens: InProcessBus (registered here) on the series its
    send was checked against, else python-can's own "virtual"."""
    if not tested_python_can(can_version):
        return "virtual"
    register_in_process_interface()
    return IN_PROCESS_INTERFACE


def open_bus(spec: BusSpec | str) -> can.BusABC:
    """A python-can bus for `spec`, CAN FD; one-line ConfigError when it cannot be opened.
    `virtual`: `InProcessBus`, python-can's virtual bus with a cheaper per-receiver copy
    (`virtual_interface`)."""
    spec = parse_bus_spec(spec)
    try:
        if spec.interface == "virtual":
            return can.Bus(interface=virtual_interface(can.__version__), channel=spec.channel,
                           receive_own_messages=False, protocol=can.CanProtocol.CAN_FD)
        if spec.interface == "udp_multicast":
            check_udp_stays_local(spec)
            return can.Bus(interface="udp_multicast", channel=spec.channel, port=spec.port, fd=True)
        if not vcan_exists(spec.channel):
            raise ConfigError(f"--bus {spec}: no network interface '{spec.channel}' (create a vcan with "
                              f"'ip link add dev {spec.channel} type vcan; ip link set up {spec.channel} mtu 72')")
        return can.Bus(interface="socketcan", channel=spec.channel, fd=True, receive_own_messages=False)
    except (can.CanError, OSError) as exc:
        raise ConfigError(f"--bus {spec}: cannot open: {exc}") from None


# ------------------------------------------------------------------------------- namespaces

NETNS_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"


def netns_available() -> tuple[bool, str]:
    """(usable, reason) for running a command in a private network namespace via `unshare -n`."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False, "needs the 'unshare' and 'ip' commands"
    try:
        r = subprocess.run(["unshare", "-n", "sh", "-c", NETNS_SETUP], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError) as exc:
        return False, f"unshare -n failed: {exc}"
    if r.returncode != 0:
        return False, f"unshare -n not permitted: {(r.stderr or r.stdout).strip().splitlines()[-1:] or ['?']}"
    return True, ""


def netns_command(argv: Sequence[str]) -> list[str]:
    """`argv` wrapped to run in a fresh network namespace with loopback up and multicast routed to
    it, so UDP multicast frames stay inside (and one run never hears another's)."""
    return ["unshare", "-n", "sh", "-c", NETNS_SETUP + ' && exec "$@"', "sh", *argv]


# ---------------------------------------------------------------------------------- logging


_STORE_FIELDS = ("t_s", "frame_id", "flags", "dlc", "data")


_F_RX, _F_FD, _F_BRS, _F_EXT = 1, 2, 4, 8  # FrameStore.flags bits


class FrameStore:
    """Frames kept in preallocated arrays (time, ID, flags, length, 64 data bytes): recording one
    costs a few array writes and allocates nothing (the arrays double when full, which a session
    sized with `capacity` never needs)."""

    def __init__(self, capacity: int = 4096):
        capacity = max(16, int(capacity))
        self.n = 0
        self.t_s = np.zeros(capacity)
        self.frame_id = np.zeros(capacity, dtype=np.int64)
        self.flags = np.zeros(capacity, dtype=np.uint8)  # _F_RX | _F_FD | _F_BRS | _F_EXT
        self.dlc = np.zeros(capacity, dtype=np.uint8)
        self.data = np.zeros((capacity, 64), dtype=np.uint8)

    def _grow(self) -> None:
        for name in _STORE_FIELDS:
            a = getattr(self, name)
            b = np.zeros((2 * a.shape[0], *a.shape[1:]), dtype=a.dtype)
            b[: a.shape[0]] = a
            setattr(self, name, b)

    def append(self, msg: can.Message) -> None:
        i = self.n
        if i == self.t_s.shape[0]:
            self._grow()
        self.t_s[i] = msg.timestamp
        self.frame_id[i] = msg.arbitration_id
        self.flags[i] = ((_F_RX if msg.is_rx else 0) | (_F_FD if msg.is_fd else 0) | (_F_BRS if msg.bitrate_switch else 0)
                         | (_F_EXT if msg.is_extended_id else 0))
        n = len(msg.data)
        self.dlc[i] = n
        self.data[i, :n] = msg.data
        self.n = i + 1

    def take(self) -> FrameStore | None:
        """The frames recorded so far as a new store (copies), this one emptied for reuse; None
        when there are none. The caller holds the writer's lock: a copy of a period's rows, ~10 us."""
        n = self.n
        if n == 0:
            return None
        out = FrameStore.__new__(FrameStore)
        out.n = n
        for name in _STORE_FIELDS:
            setattr(out, name, getattr(self, name)[:n].copy())
        self.n = 0
        return out

    def message(self, i: int) -> can.Message:
        f = int(self.flags[i])
        n = int(self.dlc[i])
        return can.Message(timestamp=float(self.t_s[i]), arbitration_id=int(self.frame_id[i]),
                           is_extended_id=bool(f & _F_EXT), is_rx=bool(f & _F_RX), is_fd=bool(f & _F_FD),
                           bitrate_switch=bool(f & _F_BRS), dlc=n, data=self.data[i, :n].tobytes())

    def messages(self):
        for i in range(self.n):
            yield self.message(i)


# ------------------------------------------------------------------- writers from a store
#
# NodeLog's log thread writes the frames a node recorded (a FrameStore) to python-can's ASC, BLF
# and candump writers. Through `on_message_received` that costs ~35 us a frame (a can.Message
# built from the row, then each writer's generic path: ASC 19 us, candump 5, BLF 5), which at
# 2-3 frames a sample was a third of a lockstep session's CPU. The writers below are python-can's
# own classes (file headers, containers, `stop()` unchanged) with one more method, `write_row`:
# what `on_message_received(store.message(i))` writes, byte for byte
# (tests/test_hil_bus.py compares the files), taken from the store's arrays for the frames a
# FrameStore holds (data or remote-less frames, no error frames, no channel: Link clears it).

from can.io.blf import BRS as _BLF_BRS  # noqa: E402
from can.io.blf import CAN_FD_MESSAGE as _BLF_CAN_FD_MESSAGE  # noqa: E402
from can.io.blf import CAN_FD_MSG_STRUCT as _BLF_CAN_FD_MSG_STRUCT  # noqa: E402
from can.io.blf import CAN_MESSAGE as _BLF_CAN_MESSAGE  # noqa: E402
from can.io.blf import CAN_MSG_EXT as _BLF_CAN_MSG_EXT  # noqa: E402
from can.io.blf import CAN_MSG_STRUCT as _BLF_CAN_MSG_STRUCT  # noqa: E402
from can.io.blf import DIR as _BLF_DIR  # noqa: E402
from can.io.blf import EDL as _BLF_EDL  # noqa: E402
from can.io.canutils import CANFD_BRS as _CANUTILS_BRS  # noqa: E402
from can.util import len2dlc as _len2dlc  # noqa: E402


@dataclasses.dataclass(frozen=True)
class StoreRows:
    """A FrameStore's frames as Python lists (what the writers read per frame: list indexing
    instead of numpy scalars): time s, frame ID, flags, length, data bytes."""

    t_s: list
    frame_id: list
    flags: list
    dlc: list
    data: list

    @classmethod
    def of(cls, st: FrameStore) -> StoreRows:
        n = st.n
        dlc = st.dlc[:n].tolist()
        raw = st.data[:n].tobytes()
        width = st.data.shape[1]
        return cls(st.t_s[:n].tolist(), st.frame_id[:n].tolist(), st.flags[:n].tolist(), dlc,
                   [raw[width * i: width * i + d] for i, d in enumerate(dlc)])


class StoreASCWriter(can.ASCWriter):
    """python-can's ASCWriter with `write_row(rows, i)` (see above): FORMAT_EVENT around
    FORMAT_MESSAGE_FD / FORMAT_MESSAGE with this writer's channel, the fields that are the same
    for every frame of one direction and bit-rate switch formatted once."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        ch = self.channel
        # FORMAT_MESSAGE_FD's fields before the ID and after the data, per (rx, brs)
        self._fd_head = {rx: f"CANFD {ch:>3} {'Rx' if rx else 'Tx':<4} " for rx in (0, 1)}
        self._fd_mid = {brs: f"  {'':>32} {brs} 0 " for brs in (0, 1)}
        self._fd_tail = {brs: f" {0:>8} {0:>4} {(1 << 12) | (brs << 13):>8X} {0:>8} {0:>8} {0:>8} {0:>8} {0:>8}"
                         for brs in (0, 1)}

    def write_row(self, rows: StoreRows, i: int) -> None:
        f = rows.flags[i]
        n = rows.dlc[i]
        ts = rows.t_s[i]
        data = rows.data[i].hex(" ").upper()
        arb_id = f"{rows.frame_id[i]:X}x" if f & _F_EXT else f"{rows.frame_id[i]:X}"
        if f & _F_FD:
            brs = 1 if f & _F_BRS else 0
            message = (f"{self._fd_head[f & _F_RX]}{arb_id:>8}{self._fd_mid[brs]}{_len2dlc(n):x} {n:>2} {data}"
                       f"{self._fd_tail[brs]}")
        else:
            message = f"{self.channel}  {arb_id:<15} {'Rx' if f & _F_RX else 'Tx':<4} d {n:x} {data}"
        if not self.header_written:  # the first frame: python-can's own path writes the header
            self.log_event(message, ts)
            return
        if ts >= self.started:
            ts -= self.started
        self.file.write(f"{ts: 9.6f} {message}\n")


class StoreBLFWriter(can.BLFWriter):
    """python-can's BLFWriter with `write_row(rows, i)` (see above)."""

    def write_row(self, rows: StoreRows, i: int) -> None:
        f = rows.flags[i]
        n = rows.dlc[i]
        arb_id = rows.frame_id[i] | (_BLF_CAN_MSG_EXT if f & _F_EXT else 0)
        flags = 0 if f & _F_RX else _BLF_DIR
        if f & _F_FD:
            data = _BLF_CAN_FD_MSG_STRUCT.pack(self.channel, flags, _len2dlc(n), arb_id, 0, 0,
                                               _BLF_EDL | (_BLF_BRS if f & _F_BRS else 0), n, rows.data[i])
            self._add_object(_BLF_CAN_FD_MESSAGE, data, rows.t_s[i])
        else:
            data = _BLF_CAN_MSG_STRUCT.pack(self.channel, flags, n, arb_id, rows.data[i])
            self._add_object(_BLF_CAN_MESSAGE, data, rows.t_s[i])


class StoreCanutilsLogWriter(can.CanutilsLogWriter):
    """python-can's CanutilsLogWriter (candump -L) with `write_row(rows, i)` (see above)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        channel = self.channel
        if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
            channel = f"can{channel}"
        self._channel_text = channel

    def write_row(self, rows: StoreRows, i: int) -> None:
        ts = rows.t_s[i]
        if self.last_timestamp is None:  # as python-can: set by the first frame only
            self.last_timestamp = ts or 0.0
        if ts < self.last_timestamp:
            ts = self.last_timestamp
        f = rows.flags[i]
        fid = rows.frame_id[i]
        ident = f"{fid:08X}" if f & _F_EXT else f"{fid:03X}"
        fd = (f"#{_CANUTILS_BRS:X}" if f & _F_BRS else "#0") if f & _F_FD else ""
        eol = " R" if f & _F_RX else " T"
        self.file.write(f"({ts:f}) {self._channel_text} {ident}#{fd}{rows.data[i].hex().upper()}{eol}\n")


def row_message(rows: StoreRows, i: int) -> can.Message:
    """Frame i of `rows` as the can.Message FrameStore.message(i) builds."""
    f = rows.flags[i]
    return can.Message(timestamp=rows.t_s[i], arbitration_id=rows.frame_id[i], is_extended_id=bool(f & _F_EXT),
                       is_rx=bool(f & _F_RX), is_fd=bool(f & _F_FD), bitrate_switch=bool(f & _F_BRS),
                       dlc=rows.dlc[i], data=rows.data[i])


def _generic_row_writer(base):
    """python-can's writer `base` with `write_row` through its own `on_message_received`."""

    def write_row(self, rows: StoreRows, i: int) -> None:
        self.on_message_received(row_message(rows, i))

    return type(f"Row{base.__name__}", (base,), {"write_row": write_row, "__doc__": _generic_row_writer.__doc__})


#: NodeLog's writer tables: the fast ones on PYTHON_CAN_TESTED_SERIES only.
STORE_WRITERS_FAST = {"asc": StoreASCWriter, "blf": StoreBLFWriter, "log": StoreCanutilsLogWriter}
STORE_WRITERS_GENERIC = {"asc": _generic_row_writer(can.ASCWriter), "blf": _generic_row_writer(can.BLFWriter),
                         "log": _generic_row_writer(can.CanutilsLogWriter)}
def store_writers(can_version: str) -> dict:
    """NodeLog's writer table for an installed python-can version."""
    return STORE_WRITERS_FAST if tested_python_can(can_version) else STORE_WRITERS_GENERIC


#: NodeLog's writer per format (what can.Logger would open for the suffix, with `write_row`).
STORE_WRITERS = store_writers(can.__version__)


def flush_writer(w) -> None:
    """Hand everything a python-can writer holds to the kernel (what a SIGKILL of this process can
    no longer lose). BLFWriter keeps the objects of its current container in memory until 128 kB
    are collected and has no public flush in python-can 4.6: its `_flush()` writes one container
    of at most `max_container_size`, so it is called until the buffer is empty; then the file
    header is rewritten (file size, object count, last timestamp: what `stop()` would write) so a
    file cut here is a consistent BLF up to this point. Text writers: the file object's flush."""
    if isinstance(w, can.BLFWriter):
        while w._buffer_size > 0:
            w._flush()
        f = w.file
        f.flush()
        end = f.tell()
        f.seek(0)
        w._write_header(end)
        f.seek(end)
    w.file.flush()


def _log_thread_priority() -> None:
    """The calling (log) thread one real-time priority below the node it inherited SCHED_FIFO from:
    the node preempts it at once, and ordinary processes cannot preempt it while it holds the GIL
    (which the node then waits for). Measured (bench.hil, virtual bus, FIFO 20, load 4): a log
    thread dropped to normal scheduling was descheduled holding the interpreter, 56-64 % misses
    against 2 % with the logs written at exit. At priority 1 it stays at 1 (nothing lower)."""
    try:
        policy = os.sched_getscheduler(0)
        if policy in (os.SCHED_FIFO, os.SCHED_RR):
            prio = os.sched_getparam(0).sched_priority
            if prio > 1:
                os.sched_setscheduler(0, policy, os.sched_param(prio - 1))
    except (AttributeError, OSError):
        pass


class NodeLog:
    """The CAN traffic one node sees, written through python-can's writers to several formats
    (`.asc` and `.blf` open in Vector tools, `.log` is candump's).

    Periodic (`flush_period_s` > 0, default `--log-flush-ms` 100): a frame is only recorded in a
    preallocated `FrameStore` on the node's path (a few array writes, no allocation, no I/O);
    a log thread (`afsmc-log-<stem>`; under SCHED_FIFO one priority below the node) writes the
    frames recorded so far to every format's writer in the node's idle time (`idle(until)`, which a
    real-time node calls after each sample; without it, once a period) and once a period hands
    each file to the kernel (`flush_writer`: a BLF container, the header updated). A node killed with
    SIGKILL therefore loses at most the frames of the last period plus the write in flight: every
    file is a valid log up to its last flush (python-can's readers read a BLF whose `stop()`
    never ran; `hil.replay` drops a torn last object or line). Formatting was ~30 us a frame
    through python-can's `on_message_received` (ASC 19, BLF 5, candump 5; 9 ms for a period of
    300 frames) and is ~8 us through the writers' `write_row` (STORE_WRITERS), so it has no place on the
    per-frame path nor in one burst on the node's thread (9 deadline misses a period), and a log
    thread on a timer competes with the node for the GIL (27-67 % misses measured, docs/hil.md);
    in the node's slack it costs nothing measurable. A node with no slack lags its log (the
    bound grows by the lag) instead of missing deadlines for it.

    At exit only (`flush_period_s` = 0, the behaviour before): `buffered=True` keeps every frame in
    the store and writes all formats at `close()` (a SIGKILL loses the whole log);
    `buffered=False` writes the BLF frame by frame (its containers are compressed in the node's
    thread as they fill, 3-7 ms every ~0.5 s at 1 kHz) and the other formats from it at `close()`.

    `close()` is idempotent and runs on every exit path of the nodes (errors, SIGINT, SIGTERM):
    the rest is written, the BLF header finalised."""

    def __init__(self, folder: Path | str, stem: str, formats: Iterable[str] = LOG_FORMATS, *,
                 channel_name: str = "can0", live: Iterable[str] = ("blf",), buffered: bool = False,
                 capacity: int = 4096, flush_period_s: float = LOG_FLUSH_MS_DEFAULT * 1e-3):
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        formats = tuple(formats)
        for fmt in formats:
            if fmt not in LOG_FORMATS:
                raise ConfigError(f"log format '{fmt}' must be one of {', '.join(LOG_FORMATS)}")
        self.flush_period_s = log_flush_period_s(float(flush_period_s) * 1e3, "log flush period")
        live = tuple(f for f in formats if f in tuple(live))
        if len(live) != 1 or live[0] != "blf":
            live = formats  # derived files are made from the BLF; without it, write them all live
        self.paths: dict[str, Path] = {fmt: folder / f"{stem}.{fmt}" for fmt in formats}
        self._derived = tuple(f for f in formats if f not in live)
        self._channel_name = channel_name
        self._writers: list = []
        self._lock = threading.Lock()
        self._closed = False
        self.n_frames = 0
        self.n_flushes = 0
        self._flusher: threading.Thread | None = None
        self._flush_error: BaseException | None = None
        self._stop_flusher = threading.Event()
        self._wake = threading.Event()
        self._idle_until = 0.0
        self._batch: StoreRows | None = None  # the log thread's frames being written, and the next one
        self._batch_i = 0
        periodic = self.flush_period_s > 0
        self.store = FrameStore(capacity) if buffered or periodic else None
        if self.store is not None and not periodic:
            self._derived = formats
            return
        try:
            for fmt in formats if periodic else live:
                self._writers.append(self._open(fmt))
        except BaseException:
            self.close()
            raise
        if periodic:
            for w in self._writers:
                flush_writer(w)  # the BLF file header on disk: an empty but valid log from the start
            self._derived = ()
            self._flusher = threading.Thread(target=self._flush_loop, name=f"afsmc-log-{stem}", daemon=True)
            self._flusher.start()

    def _open(self, fmt: str):
        kwargs = {"channel": self._channel_name} if fmt == "log" else {}
        return STORE_WRITERS[fmt](self.paths[fmt], **kwargs)

    def write(self, msg: can.Message) -> None:
        with self._lock:
            if self.store is not None:
                if not self._closed:
                    self.store.append(msg)
                    self.n_frames += 1
                return
            if not self._writers:
                return
            for w in self._writers:
                w.on_message_received(msg)
            self.n_frames += 1

    # ------------------------------------------------------------------ periodic writing

    def idle(self, until_perf_s: float) -> None:
        """The node has nothing to do until `until_perf_s` (time.perf_counter): the log thread may
        hold the interpreter until then. A real-time node calls it after each sample's work; the
        log thread then formats the frames recorded so far in that slack (a few a sample, ~30 us
        each), so it never competes with the node for the GIL on the deadline path."""
        if self._flusher is not None:
            self._idle_until = until_perf_s
            self._wake.set()

    def _flush_loop(self) -> None:
        _log_thread_priority()
        period = self.flush_period_s
        due = time.monotonic() + period
        slack_mode = False  # a node has been signalling its idle time: write only in it
        try:
            while not self._stop_flusher.is_set():
                woke = self._wake.wait(period if slack_mode else max(0.0, due - time.monotonic()))
                if self._stop_flusher.is_set():
                    break
                if woke:  # the node's slack: write what fits, hand the files over once a period
                    self._wake.clear()
                    slack_mode = True
                    self._write_some(self._idle_until)
                    if time.monotonic() < due:
                        continue
                    # Due: what is written goes to the kernel now (mostly zlib and write(), which
                    # release the GIL); frames the slack had no room for follow in the next ones.
                    # Never a burst on the node's time: a node without slack lags its log instead.
                else:  # no slack signal for a period (lockstep, between sessions): write it all
                    slack_mode = False
                    self._write_some(None)
                for w in self._writers:
                    flush_writer(w)
                self.n_flushes += 1
                due = max(due + period, time.monotonic())  # a late flush does not bunch the next ones
        except BaseException as exc:  # reported by close(); what is not written stays in memory
            self._flush_error = exc

    def _write_some(self, until_perf_s: float | None) -> bool:
        """Frames recorded so far to every writer, until `until_perf_s` (None: all of them);
        True when none is left."""
        writers = self._writers
        while True:
            rows, i = self._batch, self._batch_i
            if rows is None or i >= len(rows.t_s):
                with self._lock:
                    batch = self.store.take()
                rows = None if batch is None else StoreRows.of(batch)
                self._batch, self._batch_i = rows, 0
                if rows is None:
                    return True
                i = 0
            n = len(rows.t_s)
            while i < n:
                if until_perf_s is not None and time.perf_counter() >= until_perf_s:
                    self._batch_i = i
                    return False
                for w in writers:
                    w.write_row(rows, i)  # what w.on_message_received(batch.message(i)) writes
                i += 1
            self._batch_i = i

    def _write_recorded(self) -> None:
        """Every frame recorded so far to every writer, then to the kernel."""
        self._write_some(None)
        for w in self._writers:
            flush_writer(w)
        self.n_flushes += 1

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        first_error = None
        if self._flusher is not None:
            self._stop_flusher.set()
            self._flusher.join()
            first_error = self._flush_error
            if first_error is None:
                try:
                    self._write_recorded()
                except Exception as exc:
                    first_error = exc
        writers, self._writers = self._writers, []
        for w in writers:
            try:
                w.stop()
            except Exception as exc:  # one broken writer must not leave the others unflushed
                first_error = first_error or exc
        if self._derived and first_error is None:
            out = []
            try:
                for fmt in self._derived:
                    out.append(self._open(fmt))
                source = self.store.messages() if self.store is not None else can.LogReader(self.paths["blf"])
                for msg in source:
                    for w in out:
                        w.on_message_received(msg)
            finally:
                for w in out:
                    w.stop()
        if first_error is not None:
            raise first_error

    def __enter__(self) -> NodeLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Link:
    """A node's view of the bus: `send` puts a frame on the wire and logs it as Tx, `recv` logs
    what arrives as Rx. Frames carrying this node's own IDs that come back (UDP multicast echoes
    every frame to its sender) are dropped before anything sees them.

    Received frames are logged after the node's next send (or `flush()`), not inside `recv`:
    writing three formats costs ~30 us a frame, which belongs after the reply is on the wire,
    not between a sensor frame and the controller step."""

    #: True once the peer node can send nothing more (hil.session's inline ECU after its session).
    peer_finished = False

    def __init__(self, bus: can.BusABC, log: NodeLog | None = None, own_ids: Iterable[int] = ()):
        self.bus = bus
        self.log = log
        self.own_ids = frozenset(own_ids)
        # python-can's virtual bus lives in one interpreter: its peer is a thread of this process.
        self.in_process = isinstance(bus, VirtualBus)
        self.n_tx = 0
        self.n_rx = 0
        self._pending: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        msg.timestamp = time.time()
        self.bus.send(msg)
        self.n_tx += 1
        if self.log is not None:
            msg.is_rx = False
            msg.channel = None
            self._pending.append(msg)
            self.flush()

    def flush(self) -> None:
        if self._pending:
            pending, self._pending = self._pending, []
            for m in pending:
                self.log.write(m)

    def idle(self, until_perf_s: float) -> None:
        """Nothing for this node to do until `until_perf_s` (perf_counter): its log may write."""
        if self.log is not None:
            self.log.idle(until_perf_s)

    def poll(self, until_perf_s: float) -> can.Message | None:
        """Busy-poll the bus (non-blocking reads) until a frame for this node arrives or
        `until_perf_s` (perf_counter) passes. For a SCHED_FIFO node on a process transport: a
        blocking wait's wake-up costs 50-150 us on this VM (the idle vCPU halts and the hypervisor
        must wake it), which is most of a command's round trip."""
        while True:
            msg = self.recv(0.0)
            if msg is not None or time.perf_counter() >= until_perf_s:
                return msg

    def recv(self, timeout: float | None) -> can.Message | None:
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            msg = self.bus.recv(timeout)
            if msg is None:
                return None
            if msg.arbitration_id not in self.own_ids:
                self.n_rx += 1
                # The receive time on this node's clock: the virtual bus stamps the sender's send
                # time, and a log must be in the order this node saw the frames.
                msg.timestamp = time.time()
                if self.log is not None:
                    msg.is_rx = True
                    msg.channel = None
                    self._pending.append(msg)
                    if len(self._pending) >= 64:  # a node that only listens still logs
                        self.flush()
                return msg
            if deadline is not None:
                timeout = max(0.0, deadline - time.perf_counter())

    def close(self) -> None:
        try:
            if self.log is not None:
                self.flush()
        finally:
            try:
                self.bus.shutdown()
            finally:
                if self.log is not None:
                    self.log.close()
