"""Bus specs, the UDP loopback guard, node logs that survive their reader, busy-polling."""

import threading
import time

import can
import pytest

from hil import bus as hb
from canframes import SensorFrame
from afsmc_common import ConfigError


@pytest.mark.parametrize("text, want", [
    ("virtual", ("virtual", "afsmc", None)),
    ("virtual:x1", ("virtual", "x1", None)),
    ("udp:239.74.163.2", ("udp_multicast", "239.74.163.2", 43113)),
    ("udp:239.1.2.3:5000", ("udp_multicast", "239.1.2.3", 5000)),
    ("udp", ("udp_multicast", "239.74.163.2", 43113)),
    ("socketcan:vcan0", ("socketcan", "vcan0", None)),
])
def test_bus_specs(text, want):
    s = hb.parse_bus_spec(text)
    assert (s.interface, s.channel, s.port) == want
    assert hb.parse_bus_spec(str(s)) == s  # the canonical text round-trips


@pytest.mark.parametrize("text, field", [
    ("can0", "--bus must be one of"), ("udp:10.0.0.1", "multicast"), ("udp:ff02::1", "IPv4"),
    ("udp:239.1.2.3:70000", "port"), ("udp:nohost", "not an IP"), ("socketcan:", "interface name"),
    ("socketcan:waytoolonginterfacename", "interface name"), ("auto:x", "no argument"),
])
def test_bad_bus_specs(text, field):
    with pytest.raises(ConfigError, match=field):
        hb.parse_bus_spec(text)


def test_auto_is_vcan0_if_present_else_virtual(monkeypatch):
    monkeypatch.setattr(hb, "vcan_exists", lambda name="vcan0": False)
    assert hb.parse_bus_spec("auto").interface == "virtual"
    monkeypatch.setattr(hb, "vcan_exists", lambda name="vcan0": True)
    assert hb.parse_bus_spec("auto") == hb.BusSpec("socketcan", "vcan0")


def test_udp_refuses_a_route_that_leaves_the_host(monkeypatch):
    spec = hb.parse_bus_spec("udp:239.74.163.2")
    monkeypatch.setattr(hb, "multicast_route_device", lambda group: "eth0")
    with pytest.raises(ConfigError, match="leave this host through 'eth0'"):
        hb.open_bus(spec)
    monkeypatch.setattr(hb, "multicast_route_device", lambda group: None)
    with pytest.raises(ConfigError, match="no route"):
        hb.check_udp_stays_local(spec)
    monkeypatch.setattr(hb, "multicast_route_device", lambda group: "lo")
    hb.check_udp_stays_local(spec)


def test_missing_socketcan_interface_is_a_config_error(monkeypatch):
    monkeypatch.setattr(hb, "vcan_exists", lambda name="vcan0": False)
    with pytest.raises(ConfigError, match="ip link add dev vcan7 type vcan"):
        hb.open_bus("socketcan:vcan7")


def test_link_logs_tx_and_rx_in_every_format(tmp_path):
    tx = SensorFrame()
    log_a = hb.NodeLog(tmp_path, "a")
    a = hb.Link(hb.open_bus("virtual:logtest"), log_a)
    b = hb.Link(hb.open_bus("virtual:logtest"), hb.NodeLog(tmp_path, "b"))
    try:
        for k in range(5):
            a.send(tx.message(tx.encode(k, [[0.001 * k] * 5] * 4, k)))
        got = [b.recv(1.0) for _ in range(5)]
    finally:
        a.close()
        b.close()
    assert all(m is not None for m in got)
    for fmt in hb.LOG_FORMATS:
        for stem, is_rx in (("a", False), ("b", True)):
            msgs = list(can.LogReader(str(tmp_path / f"{stem}.{fmt}")))
            assert [tx.decode(bytes(m.data))[0] for m in msgs] == [0, 1, 2, 3, 4]
            assert all(m.is_fd and m.dlc == 64 for m in msgs)
            if fmt != "log":  # candump's format has no direction
                assert all(m.is_rx == is_rx for m in msgs)


def test_link_drops_its_own_echoes(tmp_path):
    # UDP multicast hands every frame back to its sender; a node must never see its own.
    class Echo:
        def __init__(self):
            self.q = []

        def send(self, msg):
            self.q.append(msg)

        def recv(self, timeout):
            return self.q.pop(0) if self.q else None

        def shutdown(self):
            pass

    link = hb.Link(Echo(), own_ids=(0x100,))
    tx = SensorFrame()
    link.send(tx.message(tx.encode(0, [[0.0] * 5] * 4, 0)))
    link.bus.q.append(can.Message(arbitration_id=0x101, data=bytes(16), is_fd=True))
    assert link.recv(0).arbitration_id == 0x101
    assert link.recv(0) is None


class _ScriptedBus:
    """A bus whose non-blocking reads find nothing `empty_reads` times, then `frames` in turn;
    it records every timeout it is read with."""

    def __init__(self, frames=(), empty_reads=0):
        self.frames = list(frames)
        self.empty_reads = empty_reads
        self.timeouts = []

    def send(self, msg):
        pass

    def recv(self, timeout):
        self.timeouts.append(timeout)
        if timeout:
            time.sleep(timeout)
        if self.empty_reads > 0:
            self.empty_reads -= 1
            return None
        return self.frames.pop(0) if self.frames else None

    def shutdown(self):
        pass


def test_link_poll_reads_without_blocking_until_a_frame_for_it_comes():
    echo = can.Message(arbitration_id=0x100, data=bytes(8), is_fd=True)
    cmd = can.Message(arbitration_id=0x101, data=bytes(8), is_fd=True)
    bus = _ScriptedBus([echo, cmd], empty_reads=50)
    link = hb.Link(bus, own_ids=(0x100,))
    got = link.poll(time.perf_counter() + 5.0)
    assert got is cmd  # its own echo skipped, the poll went on
    assert len(bus.timeouts) == 52 and set(bus.timeouts) == {0.0}  # never a blocking wait


def test_link_poll_gives_up_at_its_deadline():
    bus = _ScriptedBus()
    link = hb.Link(bus)
    t0 = time.perf_counter()
    assert link.poll(t0 + 0.02) is None
    took = time.perf_counter() - t0
    assert 0.02 <= took < 0.5 and set(bus.timeouts) == {0.0} and len(bus.timeouts) > 10


def test_only_a_fifo_node_between_processes_spins():
    from hil.nodes import RealtimeThread, may_spin

    assert not may_spin(True) and not may_spin(False)  # normal scheduling: never
    seen = {}

    def probe():
        try:
            with RealtimeThread(1):
                seen["fifo"] = (may_spin(False), may_spin(True))
        except ConfigError as exc:  # no permission for SCHED_FIFO here
            seen["error"] = str(exc)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    if "error" in seen:
        pytest.skip(f"SCHED_FIFO not permitted: {seen['error']}")
    assert seen["fifo"] == (True, False)  # on the in-process bus the peer needs the GIL: no spin
    assert hb.Link(hb.open_bus("virtual:spin")).in_process


def test_ecu_polls_only_inside_its_window_around_the_due_frame():
    from hil.nodes import ECU_SPIN_EARLY_S, ECU_SPIN_LATE_S
    from hil.nodes.ecu_node import EcuNode

    class FakeLink:
        def __init__(self):
            self.calls = []

        def recv(self, timeout):
            self.calls.append(("recv", timeout))

        def poll(self, until):
            self.calls.append(("poll", until))

    node = EcuNode.__new__(EcuNode)  # only _recv_realtime's link is used
    node.link = FakeLink()
    now = time.perf_counter()
    due = now + 0.010  # the window opens at due - early: wait blocking until then, not longer
    node._recv_realtime(0.05, due)
    kind, timeout = node.link.calls[-1]
    assert kind == "recv" and abs(timeout - (due - ECU_SPIN_EARLY_S - now)) < 1e-3
    due = time.perf_counter() + ECU_SPIN_EARLY_S / 2  # inside the window: poll to its end
    node._recv_realtime(0.05, due)
    kind, until = node.link.calls[-1]
    assert kind == "poll" and abs(until - (due + ECU_SPIN_LATE_S)) < 1e-9
    due = time.perf_counter() - 2 * ECU_SPIN_LATE_S  # past the window (the frame is late): wait
    node._recv_realtime(0.0004, due)
    assert node.link.calls[-1] == ("recv", 0.0004)


def _random_store(seed=1, n=3000):
    """Frames of every kind a FrameStore holds: CAN FD (with and without bit-rate switch) and
    classic, standard and extended IDs, 0..64 data bytes, Rx and Tx, and timestamps that now and
    then step back (the candump writer holds the first one then)."""
    import random

    rng = random.Random(seed)
    st = hb.FrameStore(16)  # grows on the way
    t = 1.7e9
    for _ in range(n):
        fd = rng.random() < 0.8
        length = rng.choice([0, 1, 8, 12, 16, 20, 24, 32, 48, 64]) if fd else rng.randint(0, 8)
        ext = rng.random() < 0.3
        t += rng.random() * 1e-3 if rng.random() < 0.95 else -0.01
        st.append(can.Message(timestamp=t, arbitration_id=rng.randrange(1 << (29 if ext else 11)), is_extended_id=ext,
                              is_fd=fd, bitrate_switch=fd and rng.random() < 0.7, is_rx=rng.random() < 0.5,
                              data=bytes(rng.randrange(256) for _ in range(length))))
    return st


@pytest.mark.parametrize("table", ["fast", "generic"])
@pytest.mark.parametrize("fmt", ["asc", "blf", "log"])
def test_store_writers_write_what_python_can_writes(tmp_path, fmt, table):
    """The log thread's writers (`write_row` from the store's arrays) against python-can's own
    writer of the format fed the same frames as can.Message objects (`on_message_received`):
    the same file, byte for byte (the ASC file's first line is the writer's creation time).
    The fast table restates python-can's formats: checked on the series it was written for."""
    if table == "fast" and not can.__version__.startswith(hb.PYTHON_CAN_TESTED_SERIES):
        pytest.skip(f"python-can {can.__version__}: NodeLog uses the generic writers (the fast ones are for "
                    f"{hb.PYTHON_CAN_TESTED_SERIES}x)")
    st = _random_store()
    rows = hb.StoreRows.of(st)
    kw = {"channel": "afsmc"} if fmt == "log" else {}
    ref = can.Logger(tmp_path / f"ref.{fmt}", **kw)
    writers = hb.STORE_WRITERS_FAST if table == "fast" else hb.STORE_WRITERS_GENERIC
    ours = writers[fmt](tmp_path / f"ours.{fmt}", **kw)
    assert type(ref) in type(ours).__mro__  # python-can's writer for the suffix, subclassed
    for i in range(st.n):
        ref.on_message_received(st.message(i))
        ours.write_row(rows, i)
    ref.stop()
    ours.stop()
    a, b = (tmp_path / f"ref.{fmt}").read_bytes(), (tmp_path / f"ours.{fmt}").read_bytes()
    if fmt == "asc":
        assert a.startswith(b"date ") and b.startswith(b"date ")
        a, b = a.split(b"\n", 1)[1], b.split(b"\n", 1)[1]
    assert len(a) > 50_000 and a == b


def test_the_fast_writers_are_used_only_on_the_python_can_series_they_were_checked_on():
    assert hb.store_writers(hb.PYTHON_CAN_TESTED_SERIES + "9") is hb.STORE_WRITERS_FAST
    assert hb.store_writers("4.7.0") is hb.STORE_WRITERS_GENERIC and hb.store_writers("5.0.0") is hb.STORE_WRITERS_GENERIC


def test_the_in_process_bus_is_used_only_on_the_python_can_series_it_was_checked_on():
    assert hb.virtual_interface(hb.PYTHON_CAN_TESTED_SERIES + "9") == hb.IN_PROCESS_INTERFACE
    assert hb.virtual_interface("4.7.0") == "virtual" and hb.virtual_interface("5.0.0") == "virtual"
    bus = can.Bus(interface=hb.virtual_interface("5.0.0"), channel="t-series", receive_own_messages=False)
    try:
        assert type(bus).__name__ == "VirtualBus"  # python-can's own
    finally:
        bus.shutdown()
    if hb.tested_python_can(can.__version__):  # what the sessions open here
        b = hb.open_bus("virtual:t-series")
        try:
            assert isinstance(b, hb.InProcessBus)
        finally:
            b.shutdown()


def test_in_process_bus_is_python_cans_virtual_bus_with_its_own_copy_per_receiver():
    """InProcessBus shares python-can's virtual channels (a plain VirtualBus on the same channel
    hears it and is heard), opens through can.Bus under its interface name, and hands every
    receiver a Message of its own equal to what VirtualBus's deep copy gives."""
    from can.interfaces.virtual import VirtualBus

    hb.register_in_process_interface()
    ours = can.Bus(interface=hb.IN_PROCESS_INTERFACE, channel="t-inproc", receive_own_messages=False)
    plain = VirtualBus(channel="t-inproc")
    other = hb.InProcessBus(channel="t-inproc")
    try:
        assert isinstance(ours, hb.InProcessBus)
        msg = can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=True,
                          data=bytes(range(48)), timestamp=5.0)
        ours.send(msg)
        got = [plain.recv(1.0), other.recv(1.0)]
        assert ours.recv(0.0) is None  # receive_own_messages=False
        plain.send(msg)  # python-can's own send, for the reference copy
        want = ours.recv(1.0)
        assert other.recv(1.0) is not None
        for g in got:
            assert g is not msg and g.data is not msg.data
            for field in ("arbitration_id", "is_extended_id", "is_fd", "bitrate_switch", "error_state_indicator",
                          "is_remote_frame", "is_error_frame", "dlc", "data", "channel", "is_rx"):
                assert getattr(g, field) == getattr(want, field), field
            g.data[0] ^= 0xFF  # a receiver's copy is its own
        assert msg.data[0] == 0 and got[0].data[0] == got[1].data[0] == 0xFF
    finally:
        for b in (ours, plain, other):
            b.shutdown()
