"""Bus specs, the UDP loopback guard, node logs that survive their reader."""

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
