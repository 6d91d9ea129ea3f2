"""The DBC and the fast codec, checked against cantools (the real decoder) and autosar-e2e."""

from __future__ import annotations

import math
import re

import cantools
import can
import numpy as np
import pytest
from e2e.p05 import e2e_p05_check, e2e_p05_protect
from hypothesis import given, settings
from hypothesis import strategies as st

from canframes import codec
from canframes.codec import (
    ACT_SENSOR_QUANT,
    COMMAND_QUANT,
    DBC_PATH,
    FRAME_CODECS,
    SENSOR_QUANT,
    ActSensorFrame,
    CommandFrame,
    ControllerKind,
    DiagFrame,
    SensorFrame,
    SessionCommand,
    SessionFrame,
    SessionMode,
    layout_for_id,
    make_can_message,
    quantize_act_sensors,
    quantize_command,
    quantize_into,
    quantize_sensors,
    saturation_mask,
)
from canframes.e2e import E2EStatus
from afsmc_common import CORNERS, ConfigError

# A database of our own, so the reference does not share objects with the code under test.
DB = cantools.database.load_file(str(DBC_PATH))
SENSOR = DB.get_message_by_name("AFSMC_Sensor")
COMMAND = DB.get_message_by_name("AFSMC_Command")
DIAG = DB.get_message_by_name("AFSMC_Diag")
SESSION = DB.get_message_by_name("AFSMC_Session")
ACT = DB.get_message_by_name("AFSMC_ActSensor")
SENSOR_NAMES = [f"{q}_{c}" for c in CORNERS for q in ("Z", "ZD", "W", "WD", "F")]
ACT_NAMES = [f"{q}_{c}" for c in CORNERS for q in ("PL", "XV")]
U_NAMES = [f"U_{c}" for c in CORNERS]
relaxed = settings(deadline=None, max_examples=150)


def data_id(msg) -> int:
    return msg.dbc.attributes["E2EDataID"].value


def prefix(msg) -> str:
    return msg.name.removeprefix("AFSMC_")


def reference_frame(msg, values: dict, counter: int) -> bytes:
    """cantools packs the signals (strict: in range), autosar-e2e writes the Profile 5 CRC."""
    p = prefix(msg)
    buf = bytearray(msg.encode({**values, f"{p}_CRC": 0, f"{p}_Alive": counter}))
    e2e_p05_protect(buf, data_id(msg), increment_counter=False)
    return bytes(buf)


def sig(msg, name):
    return msg.get_signal_by_name(name)


def signal_values(msg, name) -> st.SearchStrategy[float]:
    """In-range values that stress the rounding: arbitrary floats, exact raw multiples, half-way
    points between raws, the extremes and signed zeros."""
    s = sig(msg, name)
    lo, hi = round(s.minimum / s.scale), round(s.maximum / s.scale)
    return st.one_of(
        st.floats(s.minimum, s.maximum),
        st.integers(lo, hi).map(lambda k: k * s.scale),
        st.integers(lo, hi - 1).map(lambda k: (k + 0.5) * s.scale),
        st.sampled_from([s.minimum, s.maximum, 0.0, -0.0]),
    )


sensor_blocks = st.tuples(*(signal_values(SENSOR, n) for n in SENSOR_NAMES)).map(
    lambda t: np.array(t, dtype=np.float64).reshape(4, 5)
)
volt_vectors = st.tuples(*(signal_values(COMMAND, n) for n in U_NAMES)).map(np.array)
samples = st.integers(0, 2**32 - 1)
counters = st.integers(0, 255)


def sensor_dict(values: np.ndarray) -> dict:
    return {n: float(v) for n, v in zip(SENSOR_NAMES, values.reshape(20))}


def clamp_to_dbc(msg, names, values: np.ndarray) -> np.ndarray:
    lo = np.array([sig(msg, n).minimum for n in names]).reshape(values.shape)
    hi = np.array([sig(msg, n).maximum for n in names]).reshape(values.shape)
    return np.clip(values, lo, hi)


# ---------------------------------------------------------------------------------- the DBC


def test_dbc_nodes_frames_and_attributes():
    assert {n.name for n in DB.nodes} == {"PLANT", "ECU", "HOST"}
    table = {m.name: (m.frame_id, m.length, m.cycle_time, tuple(m.senders), set(m.receivers)) for m in DB.messages}
    assert table == {
        "AFSMC_Session": (0x050, 12, None, ("HOST",), {"PLANT", "ECU"}),
        "AFSMC_Sensor": (0x100, 64, 1, ("PLANT",), {"ECU"}),
        "AFSMC_Command": (0x101, 16, 1, ("ECU",), {"PLANT"}),
        "AFSMC_ActSensor": (0x102, 32, 1, ("PLANT",), {"ECU"}),
        "AFSMC_Diag": (0x300, 64, 10, ("ECU",), {"HOST"}),
    }
    text = DBC_PATH.read_text()
    assert re.search(r'^BA_DEF_ BO_ "VFrameFormat" ENUM .*"StandardCAN_FD"', text, re.M)
    for m in DB.messages:
        assert m.is_fd and not m.is_extended_frame
        assert f'BA_ "VFrameFormat" BO_ {m.frame_id} 14;' in text
        assert m.dbc.attributes["VFrameFormat"].value == 14
        assert all(s.byte_order == "little_endian" for s in m.signals)
        assert m.signals[0].name == f"{prefix(m)}_CRC" and (m.signals[0].start, m.signals[0].length) == (0, 16)
        assert m.signals[1].name == f"{prefix(m)}_Alive" and (m.signals[1].start, m.signals[1].length) == (16, 8)
    assert len({data_id(m) for m in DB.messages}) == len(DB.messages)
    assert DB.dbc.attributes["Baudrate"].value == 500_000
    assert DB.dbc.attributes["BaudrateCANFD"].value == 2_000_000


@pytest.mark.parametrize(
    "msg, quantity, unit, max_step, min_range",
    [  # the controller's needs: resolution at least this fine, symmetric range at least this wide
        (SENSOR, "Z", "m", 1e-5, 0.3),
        (SENSOR, "ZD", "m/s", 1e-4, 5.0),
        (SENSOR, "W", "m", 1e-5, 0.3),
        (SENSOR, "WD", "m/s", 1e-4, 10.0),
        (SENSOR, "F", "N", 0.1, 8000.0),
        (COMMAND, "U", "V", 1e-3, 10.0),
        # the inner force loop's transducers (the physics behind these: tests/test_dbc_contract.py)
        (ACT, "PL", "Pa", 7.0, 1.8e7),
        (ACT, "XV", "m", 2.5e-8, 0.0165),
    ],
)
def test_signal_resolution_and_range_meet_the_requirements(msg, quantity, unit, max_step, min_range):
    for c in CORNERS:
        s = sig(msg, f"{quantity}_{c}")
        assert s.unit == unit and s.is_signed
        assert s.scale <= max_step
        assert s.minimum <= -min_range and s.maximum >= min_range
        assert s.maximum / s.scale <= 2 ** (s.length - 1) - 1 + 1e-6  # the range fits the bits


# ---------------------------------------------------------------------------- sensor frame


@relaxed
@given(samples, sensor_blocks, counters)
def test_sensor_encode_is_byte_identical_to_cantools(sample, values, counter):
    ref = reference_frame(SENSOR, {**sensor_dict(values), "Sensor_Sample": sample}, counter)
    tx = SensorFrame()
    assert tx.encode(sample, values, counter) == ref
    assert tx.saturated == 0


@relaxed
@given(st.binary(min_size=64, max_size=64))
def test_sensor_decode_is_bit_identical_to_cantools_for_any_payload(data):
    ref = SENSOR.decode(data)
    sample, values = SensorFrame().decode(data)
    assert sample == ref["Sensor_Sample"]
    assert values.tobytes() == np.array([ref[n] for n in SENSOR_NAMES], dtype=np.float64).tobytes()


@relaxed
@given(sensor_blocks, st.lists(st.floats(-50, 50), min_size=20, max_size=20))
def test_quantize_sensors_is_bit_identical_to_the_received_values(values, stretch):
    # Stretching pushes some values out of range, to cover saturation as well.
    v = values * np.array(stretch).reshape(4, 5)
    rx = SENSOR.decode(reference_frame(SENSOR, {**sensor_dict(clamp_to_dbc(SENSOR, SENSOR_NAMES, v)),
                                                "Sensor_Sample": 0}, 0))
    received = np.array([rx[n] for n in SENSOR_NAMES], dtype=np.float64).reshape(4, 5)
    tx = SensorFrame()
    assert tx.decode(tx.encode(3, v, 1))[1].tobytes() == received.tobytes()
    assert quantize_sensors(v).tobytes() == received.tobytes()
    out = np.empty(20)
    n_sat = quantize_into(v.reshape(-1), *(t.reshape(-1) for t in SENSOR_QUANT), out)
    assert out.tobytes() == received.reshape(-1).tobytes()
    assert n_sat == tx.saturated == int(saturation_mask(v).sum())


def test_rounding_is_half_to_even_like_cantools():
    s = sig(SENSOR, "F_FL")
    # Exact half-way values: k + 0.5 raws, kept only where value / scale is exactly k + 0.5.
    halves = [v for k in range(-40, 40) if (v := (k + 0.5) * s.scale) / s.scale == k + 0.5]
    assert len(halves) > 10
    for v in halves:
        values = np.zeros((4, 5))
        values[0, 4] = v
        raw = SENSOR.decode(reference_frame(SENSOR, {**sensor_dict(values), "Sensor_Sample": 0}, 0),
                            scaling=False)["F_FL"]
        k = math.floor(v / s.scale)
        assert raw == (k if k % 2 == 0 else k + 1)  # the even neighbour
        assert SensorFrame().decode(SensorFrame().encode(0, values, 0))[1][0, 4] == raw * s.scale
        assert quantize_sensors(values)[0, 4] == raw * s.scale


def test_quantize_matches_cantools_conversion_at_half_steps():
    """Values within an ulp of the half-way points between raws, across the whole range of every
    sensor signal: where the rounding decision is most fragile (e.g. x * (1 / scale) != x / scale)."""
    rng = np.random.default_rng(20240611)
    rows = []
    for _ in range(400):
        block = np.empty(20)
        for i, n in enumerate(SENSOR_NAMES):
            s = sig(SENSOR, n)
            k = int(rng.integers(round(s.minimum / s.scale), round(s.maximum / s.scale)))
            half = (k + 0.5) * s.scale
            block[i] = (half, np.nextafter(half, -np.inf), np.nextafter(half, np.inf))[rng.integers(3)]
        rows.append(block)
    values = np.array(rows).reshape(-1, 4, 5)
    for v in values:
        expected = [sig(SENSOR, n).conversion.raw_to_scaled(sig(SENSOR, n).conversion.numeric_scaled_to_raw(x))
                    for n, x in zip(SENSOR_NAMES, v.reshape(20))]
        assert quantize_sensors(v).reshape(20).tolist() == expected
        assert SensorFrame().decode(SensorFrame().encode(0, v, 0))[1].reshape(20).tolist() == expected


def test_out_of_range_values_saturate_and_are_counted():
    values = np.zeros((4, 5))
    values[0] = [5.0, -1e9, -math.inf, math.inf, 20000.0]  # all beyond the DBC range
    values[3, 4] = 10485.74  # exactly the maximum: not saturated
    tx = SensorFrame()
    got = tx.encode(7, values, 9)
    clamped = clamp_to_dbc(SENSOR, SENSOR_NAMES, values)
    assert got == reference_frame(SENSOR, {**sensor_dict(clamped), "Sensor_Sample": 7}, 9)
    assert tx.saturated == 5
    assert quantize_sensors(values)[0].tolist() == [2097151 * 1e-06, -2097151 * 1e-05, -2097151 * 1e-06,
                                                    2097151 * 1e-05, 524287 * 0.02]
    with pytest.raises(cantools.database.EncodeError):  # what cantools itself would do
        SENSOR.encode({**sensor_dict(values), "Sensor_Sample": 0, "Sensor_CRC": 0, "Sensor_Alive": 0})


def test_nan_is_refused_naming_the_signal():
    values = np.zeros((4, 5))
    values[2, 3] = math.nan
    with pytest.raises(ConfigError, match="WD_RR"):
        SensorFrame().encode(0, values, 0)
    with pytest.raises(ConfigError, match="WD_RR"):
        quantize_sensors(values)
    assert quantize_into(values.reshape(-1), *(t.reshape(-1) for t in SENSOR_QUANT), np.empty(20)) == -1


@pytest.mark.parametrize("sample", [-1, 2**32, 1.0, True])
def test_sample_index_out_of_range_raises(sample):
    with pytest.raises(ConfigError, match="sample index"):
        SensorFrame().encode(sample, np.zeros((4, 5)), 0)


def test_sensor_shape_is_checked():
    with pytest.raises(ConfigError, match=r"shape \(4, 5\)"):
        SensorFrame().encode(0, np.zeros(20), 0)
    with pytest.raises(ConfigError, match=r"shape \(4, 5\)"):
        quantize_sensors(np.zeros((5, 4)))


def test_alive_counter_is_taken_mod_256():
    assert SensorFrame().encode(0, np.zeros((4, 5)), 258)[2] == 2


# ------------------------------------------------------------------- actuator-sensor frame

act_blocks = st.tuples(*(signal_values(ACT, n) for n in ACT_NAMES)).map(
    lambda t: np.array(t, dtype=np.float64).reshape(4, 2)
)


def act_dict(values: np.ndarray) -> dict:
    return {n: float(v) for n, v in zip(ACT_NAMES, values.reshape(8))}


@relaxed
@given(samples, act_blocks, counters)
def test_act_sensor_encode_is_byte_identical_to_cantools(sample, values, counter):
    ref = reference_frame(ACT, {**act_dict(values), "ActSensor_Sample": sample}, counter)
    tx = ActSensorFrame()
    assert tx.encode(sample, values, counter) == ref
    assert tx.saturated == 0
    assert len(ref) == 32 and e2e_p05_check(bytearray(ref), data_id(ACT))


@relaxed
@given(st.binary(min_size=32, max_size=32))
def test_act_sensor_decode_is_bit_identical_to_cantools_for_any_payload(data):
    ref = ACT.decode(data)
    sample, values = ActSensorFrame().decode(data)
    assert sample == ref["ActSensor_Sample"]
    assert values.tobytes() == np.array([ref[n] for n in ACT_NAMES], dtype=np.float64).tobytes()


@relaxed
@given(act_blocks, st.lists(st.floats(-4, 4), min_size=8, max_size=8))
def test_quantize_act_sensors_is_bit_identical_to_the_received_values(values, stretch):
    v = values * np.array(stretch).reshape(4, 2)  # some beyond the range: saturation too
    rx = ACT.decode(reference_frame(ACT, {**act_dict(clamp_to_dbc(ACT, ACT_NAMES, v)), "ActSensor_Sample": 0}, 0))
    received = np.array([rx[n] for n in ACT_NAMES], dtype=np.float64).reshape(4, 2)
    tx = ActSensorFrame()
    assert tx.decode(tx.encode(3, v, 1))[1].tobytes() == received.tobytes()
    assert quantize_act_sensors(v).tobytes() == received.tobytes()
    out = np.empty(8)
    n_sat = quantize_into(v.reshape(-1), *(t.reshape(-1) for t in ACT_SENSOR_QUANT), out)
    assert out.tobytes() == received.reshape(-1).tobytes()
    assert n_sat == tx.saturated == int(saturation_mask(v, ACT_SENSOR_QUANT).sum())


def test_act_sensor_half_steps_saturation_and_nan():
    # within an ulp of half-way points: cantools' own conversion decides, as for the sensor frame
    rng = np.random.default_rng(7)
    for _ in range(200):
        v = np.empty(8)
        for i, n in enumerate(ACT_NAMES):
            s = sig(ACT, n)
            half = (int(rng.integers(round(s.minimum / s.scale), round(s.maximum / s.scale))) + 0.5) * s.scale
            v[i] = (half, np.nextafter(half, -np.inf), np.nextafter(half, np.inf))[rng.integers(3)]
        want = [sig(ACT, n).conversion.raw_to_scaled(sig(ACT, n).conversion.numeric_scaled_to_raw(x))
                for n, x in zip(ACT_NAMES, v)]
        assert quantize_act_sensors(v.reshape(4, 2)).reshape(8).tolist() == want
        assert ActSensorFrame().decode(ActSensorFrame().encode(0, v.reshape(4, 2), 0))[1].reshape(8).tolist() == want
    tx = ActSensorFrame()
    big = np.array([[3e7, 0.05], [-math.inf, -1.0], [0.0, 0.0], [20971517.5, 0.02097151]])
    _, got = tx.decode(tx.encode(1, big, 0))
    pl, xv = 8388607 * 2.5, 2097151 * 1e-08  # the largest raws, decoded as cantools does
    assert got.tolist() == [[pl, xv], [-pl, -xv], [0.0, 0.0], [pl, xv]]
    assert tx.saturated == 4  # the exact maxima are not clamped
    nan = np.zeros((4, 2))
    nan[1, 1] = math.nan
    with pytest.raises(ConfigError, match="XV_FR"):
        ActSensorFrame().encode(0, nan, 0)
    with pytest.raises(ConfigError, match="XV_FR"):
        quantize_act_sensors(nan)
    with pytest.raises(ConfigError, match=r"shape \(4, 2\)"):
        ActSensorFrame().encode(0, np.zeros((4, 5)), 0)
    with pytest.raises(ConfigError, match="sample index"):
        ActSensorFrame().encode(2**32, np.zeros((4, 2)), 0)


def test_act_sensor_receiver_rejects_the_sensor_frame_and_foreign_data_ids():
    rx = ActSensorFrame().receiver()
    good = ActSensorFrame().encode(5, np.full((4, 2), 1e-3), 5)
    assert rx.check(ACT.frame_id, good) is E2EStatus.OK
    assert rx.check(SENSOR.frame_id, SensorFrame().encode(6, np.zeros((4, 5)), 6)) is E2EStatus.WRONG_ID
    # 32 bytes of the command frame's Data ID on the actuator frame's ID: the CRC tells them apart
    assert rx.check(ACT.frame_id, CommandFrame().encode(0, np.zeros(4), 6) + bytes(16)) is E2EStatus.BAD_CRC
    assert rx.check(ACT.frame_id, good[:16]) is E2EStatus.WRONG_LENGTH


# --------------------------------------------------------------------------- command frame


@relaxed
@given(samples, volt_vectors, counters, st.booleans(), st.booleans(), st.booleans())
def test_command_round_trip_matches_cantools(sample, volts, counter, ok, stale, failsafe):
    values = {**{n: float(v) for n, v in zip(U_NAMES, volts)}, "Command_Sample": sample, "Command_Ok": int(ok),
              "Command_SensorStale": int(stale), "Command_Failsafe": int(failsafe)}
    ref = reference_frame(COMMAND, values, counter)
    tx = CommandFrame()
    data = tx.encode(sample, volts, counter, ok=ok, sensor_stale=stale, failsafe=failsafe)
    assert data == ref
    got_sample, got_volts, status = tx.decode(data)
    dec = COMMAND.decode(ref)
    assert got_sample == sample and status == (ok, stale, failsafe)
    assert got_volts.tobytes() == np.array([dec[n] for n in U_NAMES]).tobytes()
    assert quantize_command(volts).tobytes() == got_volts.tobytes()


def test_command_volts_saturate_at_the_valve_limit():
    tx = CommandFrame()
    # 0.00025 V is exactly half a raw step: it rounds to the even raw 0.
    _, volts, _ = tx.decode(tx.encode(1, [12.0, -10.0004, 0.00025, -math.inf], 0))
    assert volts.tolist() == [10.0, -10.0, 0.0, -10.0]
    assert tx.saturated == 3
    out = np.empty(4)
    assert quantize_into(np.array([12.0, 0.0, 0.0, -11.0]), *COMMAND_QUANT, out) == 2
    assert out.tolist() == [10.0, 0.0, 0.0, -10.0]


# ----------------------------------------------------------------- diagnostics and session


@relaxed
@given(
    samples,
    counters,
    st.sampled_from(list(ControllerKind)),
    st.tuples(*(signal_values(DIAG, f"FD_{c}") for c in CORNERS)),
    st.lists(st.floats(width=32, allow_nan=False).filter(lambda x: abs(x) <= 3.4e38), min_size=8, max_size=8),
    st.lists(st.integers(0, 70000), min_size=6, max_size=6),
    st.integers(0, 70000),
)
def test_diag_matches_cantools(sample, counter, kind, fd, floats, rx, exec_us):
    fields = dict(zip(codec.RX_COUNTER_FIELDS, rx))
    values = {"Diag_Sample": sample, "Diag_Kind": int(kind), "Diag_Ok": 1, "Diag_SensorStale": 0,
              "Diag_Failsafe": 1, "Diag_ExecTime": min(exec_us, 65535)}
    for j, c in enumerate(CORNERS):
        values |= {f"FD_{c}": fd[j], f"S_{c}": floats[j], f"PHI_{c}": floats[4 + j]}
    for name, n in zip(("RxBadCrc", "RxRepeated", "RxJumped", "RxLost", "RxBadLength", "RxWrongId"), rx):
        values[f"Diag_{name}"] = min(n, 65535)  # counters saturate
    tx = DiagFrame()
    data = tx.encode(sample, counter, kind=kind, fd_n=fd, s=floats[:4], phi_hat=floats[4:], rx=fields,
                     exec_time_us=exec_us, ok=True, sensor_stale=False, failsafe=True)
    assert data == reference_frame(DIAG, values, counter)
    d = tx.decode(data)
    ref = DIAG.decode(data, decode_choices=False)
    assert d.kind is kind and d.sample == sample and d.failsafe and not d.sensor_stale
    assert d.s.tolist() == [ref[f"S_{c}"] for c in CORNERS] == floats[:4]  # float32 values survive
    assert d.fd_n.tolist() == [ref[f"FD_{c}"] for c in CORNERS]
    assert d.rx == {f: min(n, 65535) for f, n in fields.items()}


def test_diag_carries_nan_and_receiver_counts():
    rx = SensorFrame().receiver()
    rx.check(0x123, b"")
    d = DiagFrame().decode(DiagFrame().encode(1, 0, kind=ControllerKind.AFSMC, fd_n=np.zeros(4),
                                              s=[math.nan, 0, 0, 0], phi_hat=np.zeros(4), rx=rx))
    assert math.isnan(d.s[0]) and d.rx["wrong_id"] == 1 and d.rx["bad_crc"] == 0


@relaxed
@given(counters, st.sampled_from(list(SessionCommand)), st.sampled_from(list(SessionMode)),
       st.sampled_from(list(ControllerKind)), samples, samples)
def test_session_matches_cantools(counter, command, mode, kind, seed, n):
    values = {"Session_Cmd": int(command), "Session_Mode": int(mode), "Session_Kind": int(kind),
              "Session_Seed": seed, "Session_Samples": n}
    tx = SessionFrame()
    data = tx.encode(counter, command, mode=mode, kind=kind, seed=seed, n_samples=n)
    assert data == reference_frame(SESSION, values, counter)
    assert tx.decode(data) == codec.SessionControl(command, mode, kind, seed, n)
    assert SESSION.decode(data)["Session_Cmd"] == command.name.lower()


def test_session_fields_are_validated():
    assert SessionFrame().decode(SessionFrame().encode(0, "start", mode="realtime", kind="smc")) == \
        codec.SessionControl(SessionCommand.START, SessionMode.REALTIME, ControllerKind.SMC, 0, 0)
    with pytest.raises(ConfigError, match="session command"):
        SessionFrame().encode(0, 7)
    with pytest.raises(ConfigError, match="controller kind"):
        SessionFrame().encode(0, SessionCommand.START, kind=8)  # 3 bits: 0-7 are all kinds
    with pytest.raises(ConfigError, match="seed"):
        SessionFrame().encode(0, SessionCommand.START, seed=-1)


def test_enums_follow_the_dbc_value_tables():
    choices = {int(k): str(v) for k, v in sig(SESSION, "Session_Kind").choices.items()}
    assert choices == {0: "passive", 1: "smc", 2: "afsmc", 3: "smc_force", 4: "afsmc_force", 5: "skyhook", 6: "lqr",
                       7: "afsmc_eq"}
    assert {int(k): str(v) for k, v in sig(DIAG, "Diag_Kind").choices.items()} == choices
    assert {int(k): str(v) for k, v in sig(SESSION, "Session_Cmd").choices.items()} == {
        m.value: m.name.lower() for m in SessionCommand
    }


# ------------------------------------------------------------------ messages and receivers


def test_make_can_message_is_fd_with_bitrate_switch():
    data = SensorFrame().encode(1, np.zeros((4, 5)), 0)
    msg = make_can_message(0x100, data, timestamp=2.5)
    assert isinstance(msg, can.Message)
    assert msg.is_fd and msg.bitrate_switch and not msg.is_extended_id and not msg.is_remote_frame
    assert (msg.arbitration_id, msg.dlc, bytes(msg.data), msg.timestamp) == (0x100, 64, data, 2.5)
    assert SensorFrame().message(data).arbitration_id == SENSOR.frame_id


def test_receivers_accept_their_stream_and_reject_foreign_frames():
    tx, rx = SensorFrame(), SensorFrame().receiver()
    values = np.full((4, 5), 0.01)
    frames = [tx.encode(k, values, k) for k in range(300)]
    assert all(rx.check(SENSOR.frame_id, f) is E2EStatus.OK for f in frames)
    assert rx.check(SENSOR.frame_id, frames[-1]) is E2EStatus.REPEATED
    cmd = CommandFrame().encode(0, np.zeros(4), 44)
    padded = cmd + bytes(48)  # right length, but the command's Data ID
    assert rx.check(SENSOR.frame_id, padded) is E2EStatus.BAD_CRC
    assert rx.check(COMMAND.frame_id, cmd) is E2EStatus.WRONG_ID
    assert e2e_p05_check(bytearray(frames[5]), data_id(SENSOR))


def test_frame_lookup_by_id():
    assert FRAME_CODECS[0x101] is CommandFrame and FRAME_CODECS[0x050] is SessionFrame
    assert FRAME_CODECS[0x102] is ActSensorFrame
    assert layout_for_id(0x300).name == "AFSMC_Diag"
    with pytest.raises(ConfigError, match="0x7ff"):
        layout_for_id(0x7FF)


def test_dbc_survives_a_cantools_write_and_reload():
    again = cantools.database.load_string(DB.as_dbc_string(), database_format="dbc")
    for m in DB.messages:
        n = again.get_message_by_frame_id(m.frame_id)
        assert n.is_fd and n.cycle_time == m.cycle_time and n.length == m.length
        assert [(s.name, s.start, s.length, s.is_signed, s.scale, s.minimum, s.maximum, s.is_float)
                for s in n.signals] == [(s.name, s.start, s.length, s.is_signed, s.scale, s.minimum, s.maximum,
                                         s.is_float) for s in m.signals]


def test_docs_show_the_dbc_tables():
    from canframes import doc

    text = (DBC_PATH.parents[1] / "docs" / "can.md").read_text()
    assert doc.frame_table() in text
    for m in DB.messages:
        assert doc.signal_table(m.name) in text


def test_codes_agree_with_the_controller_package():
    from firmware_model import reference as ref

    assert [int(ControllerKind.PASSIVE), int(ControllerKind.SMC), int(ControllerKind.AFSMC)] == [
        ref.KIND_PASSIVE, ref.KIND_SMC, ref.KIND_AFSMC]
    assert [ref.S_Z, ref.S_ZD, ref.S_W, ref.S_WD, ref.S_F] == [codec.SENSOR_QUANTITIES.index(q)
                                                              for q in ("Z", "ZD", "W", "WD", "F")]
    from firmware_model import force_loop as fl
    from plant import sensors as ps

    # the actuator frame's columns are plant.sensors' AS_PL, AS_XV and the inner loop's S_PL, S_XV
    assert [ps.AS_PL, ps.AS_XV] == [codec.ACT_SENSOR_QUANTITIES.index(q) for q in ("PL", "XV")]
    assert [fl.S_PL, fl.S_XV] == [ps.N_SENSORS + ps.AS_PL, ps.N_SENSORS + ps.AS_XV]


def test_frames_cross_a_python_can_bus_intact():
    values = np.arange(20, dtype=np.float64).reshape(4, 5) * 1e-3
    with can.Bus(interface="virtual", channel="afsmc-frames-test", fd=True) as plant, \
            can.Bus(interface="virtual", channel="afsmc-frames-test", fd=True) as ecu:
        tx, rx = SensorFrame(), SensorFrame().receiver()
        plant.send(tx.message(tx.encode(41, values, 41)))
        msg = ecu.recv(timeout=1.0)
    assert msg is not None and msg.is_fd and msg.bitrate_switch
    data = rx.accept(msg.arbitration_id, msg.data)
    assert data is not None
    sample, got = SensorFrame().decode(data)
    assert sample == 41 and got.tobytes() == quantize_sensors(values).tobytes()
