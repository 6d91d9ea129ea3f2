"""The firmware's sensor and command boundary against the DBC (afsmc_common/afsmc.dbc, read here
with cantools; the firmware reads it with its own regular expression, tables.sensor_boundary_from_dbc).

- every sensor signal of every corner: scale = the firmware's LSB (tables.IN_LSB and the arrays the
  kernels get, controller.INPUT_LSB), offset 0, signed, the raw limit = the largest raw inside the
  DBC range (IN_RAW_MAX, INPUT_RAW_MAX), and the format table's input formats hold exactly that;
- the command signals: the firmware's u limit equals the DBC range, its grid is finer than the
  DBC scale, and +-u_max encodes without clipping;
- a frame encoded by cantools and decoded back gives the firmware the DBC raw, bit for bit;
- the design point: the format table (formats.toml) was sized for these resolutions (kx, kv, kf,
  cz, kcz are folded from them), so a change of a DBC scale or width fails here and must come with
  a reviewed format table.
"""

from __future__ import annotations

from fractions import Fraction
import math

import cantools
import numpy as np
import pytest

from afsmc_common import CORNERS, DBC_PATH
from firmware_model.fixed import controller as C
from firmware_model.fixed import tables as T
from firmware_model.fixed.formats import load_table

DB = cantools.database.load_file(str(DBC_PATH))
SENSOR = DB.get_message_by_name("AFSMC_Sensor")
COMMAND = DB.get_message_by_name("AFSMC_Command")
COLUMNS = ("Z", "ZD", "W", "WD", "F")
INPUT_FORMATS = ("z_in", "zd_in", "w_in", "wd_in", "f_in")
# The resolutions and widths the format table was designed for (docs/can.md, formats.toml):
# (scale, bits) per sensor column and for the command, with the command range.
DESIGN_SENSOR = ((Fraction("1e-6"), 22), (Fraction("1e-5"), 22), (Fraction("1e-6"), 22),
                 (Fraction("1e-5"), 22), (Fraction("0.02"), 20))
DESIGN_COMMAND = (Fraction("0.0005"), 16, Fraction(10))


def dec(x: float) -> Fraction:
    """The decimal the DBC writes (cantools parses it to the nearest float; repr gives it back)."""
    return Fraction(repr(float(x)))


def raw_limit(sig) -> int:
    """Largest raw whose physical value lies inside the DBC's symmetric [min, max]."""
    assert dec(sig.minimum) == -dec(sig.maximum), sig.name
    return math.floor(dec(sig.maximum) / dec(sig.scale))


@pytest.mark.parametrize("col", range(5))
def test_sensor_lsb_and_raw_limit_equal_the_dbc(col):
    for corner in CORNERS:
        sig = SENSOR.get_signal_by_name(f"{COLUMNS[col]}_{corner}")
        assert sig.is_signed and sig.offset == 0 and not sig.is_float
        assert sig.scale == T.IN_LSB[col] == C.INPUT_LSB[col], sig.name
        r = raw_limit(sig)
        assert r == T.IN_RAW_MAX[col] == C.INPUT_RAW_MAX[col], sig.name
        assert r <= 2 ** (sig.length - 1) - 1  # the limit is a raw the frame can carry


def test_input_formats_hold_exactly_the_dbc_range():
    t = load_table()
    for col, name in enumerate(INPUT_FORMATS):
        f = t[name]
        sig = SENSOR.get_signal_by_name(f"{COLUMNS[col]}_FL")
        assert f.signed and f.frac_bits == 0
        assert f.total_bits == sig.length  # the firmware's input register is the frame's width
        assert f.range == (-T.IN_RAW_MAX[col], T.IN_RAW_MAX[col])  # the must-hold range
        assert f.min_raw <= -T.IN_RAW_MAX[col] and T.IN_RAW_MAX[col] <= f.max_raw


def test_command_scale_and_range_against_the_dbc():
    t = load_table()
    tab = T.build_tables()
    u = t["u"]
    umax = Fraction(int(tab.pc[T.P_UMAX]), 2 ** u.frac_bits)
    for corner in CORNERS:
        sig = COMMAND.get_signal_by_name(f"U_{corner}")
        assert sig.is_signed and sig.offset == 0
        assert dec(sig.minimum) == -dec(sig.maximum)
        assert umax == dec(sig.maximum)  # the firmware saturates where the frame does
        assert Fraction(1, 2 ** u.frac_bits) < dec(sig.scale)  # the frame's LSB is the coarse step
        assert raw_limit(sig) <= 2 ** (sig.length - 1) - 1
        assert umax / dec(sig.scale) == raw_limit(sig)  # +-u_max is a frame raw, unclipped
    # and cantools agrees: +-u_max encodes to +-raw_limit and decodes back to +-u_max
    values = {f"U_{c}": float(umax) * (1 if i % 2 else -1) for i, c in enumerate(CORNERS)}
    msg = {s.name: 0 for s in COMMAND.signals}
    msg.update(values)
    back = COMMAND.decode(COMMAND.encode(msg, strict=False, padding=True), decode_choices=False)
    for k, v in values.items():
        assert back[k] == v


def test_frame_raws_reach_the_firmware_unchanged():
    """cantools encodes raws (limits, +-1, 0, random) into a sensor frame; its decoded values pass the
    firmware boundary (quantise_inputs with INPUT_LSB, INPUT_RAW_MAX) and come out as the raws."""
    rng = np.random.default_rng(3)
    rmax = np.array(T.IN_RAW_MAX)
    cases = [rmax, -rmax, np.ones(5, int), -np.ones(5, int), np.zeros(5, int), rmax - 1]
    cases += [rng.integers(-rmax, rmax + 1) for _ in range(40)]
    for raw in cases:
        raws4 = np.stack([np.roll(raw, c) if c % 2 else raw for c in range(4)])  # corners differ
        raws4 = np.clip(raws4, -rmax, rmax)
        msg = {s.name: 0 for s in SENSOR.signals}
        for c, corner in enumerate(CORNERS):
            for j, col in enumerate(COLUMNS):
                msg[f"{col}_{corner}"] = int(raws4[c, j])
        data = SENSOR.encode(msg, scaling=False, strict=False, padding=True)
        phys = SENSOR.decode(data, decode_choices=False)
        sensors = np.array([[phys[f"{col}_{corner}"] for col in COLUMNS] for corner in CORNERS], dtype=np.float64)
        out = np.zeros((4, 5), dtype=np.int64)
        C.quantise_inputs(sensors, C.INPUT_LSB, C.INPUT_RAW_MAX, out)
        assert np.array_equal(out, raws4)
    # beyond the frame range the boundary saturates at the DBC limit
    out = np.zeros((4, 5), dtype=np.int64)
    C.quantise_inputs(np.tile(3.0 * rmax * C.INPUT_LSB, (4, 1)), C.INPUT_LSB, C.INPUT_RAW_MAX, out)
    assert np.array_equal(out, np.tile(rmax, (4, 1)))


def test_dbc_is_the_one_the_format_table_was_sized_for():
    """A change of a DBC scale or width fails here: the coefficient formats (kx, kv, kf, cz, kcz) and
    the input formats were chosen for these resolutions."""
    for col, (scale, bits) in enumerate(DESIGN_SENSOR):
        for corner in CORNERS:
            sig = SENSOR.get_signal_by_name(f"{COLUMNS[col]}_{corner}")
            assert (dec(sig.scale), sig.length) == (scale, bits), sig.name
            assert raw_limit(sig) == 2 ** (bits - 1) - 1, sig.name  # symmetric full-width range
    scale, bits, vmax = DESIGN_COMMAND
    for corner in CORNERS:
        sig = COMMAND.get_signal_by_name(f"U_{corner}")
        assert (dec(sig.scale), sig.length, dec(sig.maximum)) == (scale, bits, vmax), sig.name


def test_folded_constants_lie_in_their_declared_ranges():
    """The constants folded from the DBC LSBs stay inside the must-hold ranges of formats.toml
    (the format designer's statement of what they are) with the default configuration."""
    t = load_table()
    v = T.build_tables().values()
    pc = v["pc"]
    checks = {"kv": [pc[T.P_KV]], "kf": [pc[T.P_KF]], "kinvf": [pc[T.P_KINVF]], "kx": pc[T.P_KX:T.P_KX + 4],
              "cz": v["kc"][:, T.K_CZ], "kcz": v["kc"][:, T.K_KCZ]}
    for name, values in checks.items():
        lo, hi = t[name].range
        for x in values:
            assert lo * (1 - 1e-3) <= x <= hi * (1 + 1e-3), (name, x, (lo, hi))


# ------------------------------------------------------------ the actuator-sensor frame (PL, xv)

ACT = DB.get_message_by_name("AFSMC_ActSensor")


def _act_signals(quantity):
    sigs = [ACT.get_signal_by_name(f"{quantity}_{c}") for c in CORNERS]
    assert len({(s.length, s.scale, s.minimum, s.maximum, s.unit) for s in sigs}) == 1  # corners agree
    return sigs[0]


def test_actuator_frame_is_a_sample_frame_like_the_sensor_frame():
    """Same node pair, cycle time and E2E header as the sensor frame (so SAMPLE_PERIOD_S, taken from
    the sensor and command frames, is its period too), its own Data ID, a payload inside its DLC."""
    from afsmc_common import SAMPLE_PERIOD_S

    assert ACT.cycle_time == SENSOR.cycle_time == round(SAMPLE_PERIOD_S * 1e3)
    assert (ACT.senders, ACT.receivers, ACT.is_fd) == (SENSOR.senders, SENSOR.receivers, True)
    head = [(s.name, s.start, s.length, s.is_signed) for s in ACT.signals[:3]]
    assert head == [("ActSensor_CRC", 0, 16, False), ("ActSensor_Alive", 16, 8, False),
                    ("ActSensor_Sample", 24, 32, False)]
    ids = {m.name: m.dbc.attributes["E2EDataID"].value for m in DB.messages}
    assert len(set(ids.values())) == len(ids)
    assert max(s.start + s.length for s in ACT.signals) <= 8 * ACT.length
    assert ACT.frame_id > SENSOR.frame_id  # the sensor frame of a sample wins arbitration, goes first


def test_pressure_scale_and_range_against_the_actuator_physics():
    """PL: the range holds the relief valves' steady overshoot (plant/params.py: past Psup the load
    pressure bleeds at g (|PL| - Psup) after a band) against the oil column's inflow sigma Ap dv at
    the 5 m/s the sensor frame's body-rate requirement names; the LSB moves the valve less than one
    LSB of the force feedback does. The inner loop reads PL in the valve's flow law
    xv = q / (gamma sqrt(Psup - sgn(q) PL)): a PL error d changes xv by d / (2 (Psup -+ PL)) of
    itself, i.e. the flow demand q by q d / (2 rad); at the full opening (q = gamma xv_max sqrt(rad),
    rad = Psup) that must stay below the force term's step kF dF / Ap for every kF the tuner
    searches (from 300 1/s): d <= 2 sqrt(Psup) kF dF / (Ap gamma xv_max)."""
    from plant.params import VehicleParams

    v = VehicleParams()
    s = _act_signals("PL")
    f = SENSOR.get_signal_by_name("F_FL")
    assert s.unit == "Pa" and s.is_signed and s.offset == 0 and dec(s.minimum) == -dec(s.maximum)
    dv_mps = 5.0
    overshoot_pa = v.oil_sigma * v.piston_area_m2 * dv_mps / v.relief_rate_per_s
    assert dec(s.maximum) >= v.supply_pressure_pa + v.relief_band_pa + overshoot_pa  # 18.0 MPa of 20.97
    assert raw_limit(s) == 2 ** (s.length - 1) - 1
    from studies.tuning.force_params import AFSMC_FORCE

    kf_min = next(c.lo for c in AFSMC_FORCE if c.name == "kF")
    xv_max = v.valve_gain_m_per_v * 10.0
    need = 2.0 * math.sqrt(v.supply_pressure_pa) * kf_min * f.scale / (v.piston_area_m2 * v.flow_gamma * xv_max)
    assert s.scale <= need  # 2.5 Pa against 7.45 Pa
    assert s.scale * v.piston_area_m2 < f.scale  # as a force, finer than the force sensor


def test_spool_scale_and_range_against_the_valve():
    """xv (m, as plant/params.py's valve gain m/V): the range holds the stroke Kc Umax (the valve
    settles at Kc u, |u| <= the command frame's 10 V) with the +10 % valve-gain robustness corner
    and margin; the LSB, through the spool loop's ks / Kc (ks up to its bound 20), moves the command
    less than the command frame's LSB."""
    from firmware_model.gains import InnerGains
    from plant.params import VehicleParams

    v = VehicleParams()
    s = _act_signals("XV")
    u = COMMAND.get_signal_by_name("U_FL")
    assert s.unit == "m" and s.is_signed and s.offset == 0 and dec(s.minimum) == -dec(s.maximum)
    stroke_m = v.valve_gain_m_per_v * u.maximum
    assert dec(s.maximum) >= 1.1 * stroke_m * 1.5
    ks_max = dict((n, hi) for n, _, hi in InnerGains.SPEC)["ks"]
    assert s.scale * ks_max / v.valve_gain_m_per_v < u.scale  # 0.2 mV against 0.5 mV
    assert raw_limit(s) == 2 ** (s.length - 1) - 1


def test_frame_kind_fields_hold_every_hil_controller():
    """Session_Kind and Diag_Kind: one width and value table, naming every registry frame kind."""
    from closedloop.registry import CONTROLLERS

    session = DB.get_message_by_name("AFSMC_Session").get_signal_by_name("Session_Kind")
    diag = DB.get_message_by_name("AFSMC_Diag").get_signal_by_name("Diag_Kind")
    assert (session.length, session.maximum, dict(session.choices)) == (diag.length, diag.maximum, dict(diag.choices))
    names = {str(v) for v in session.choices.values()}
    kinds = {s.frame_kind for s in CONTROLLERS.values() if s.frame_kind is not None}
    assert kinds <= names and max(session.choices) == session.maximum < 2 ** session.length
    assert {"afsmc_force", "smc_force", "skyhook", "lqr"} <= kinds  # the force family runs over CAN


# ------------------------------- the fixed inner force loop's PL and xv boundary (from the DBC)

ACT_COLUMNS = ("PL", "XV")
ACT_INPUT_FORMATS = ("pl_in", "xv_in")
#: What the inner loop's formats (pl_in, xv_in, kpl, c_leak, c_ksx) were sized for: (scale, bits).
DESIGN_ACT = ((Fraction("2.5"), 24), (Fraction("1e-8"), 22))


def test_fixed_force_loop_reads_pl_and_xv_at_the_dbc_lsb():
    """force_tables' PL and xv LSBs and raw limits are the actuator frame's (cantools), the arrays the
    kernel gets carry them, and the input formats hold exactly that range at the frame's width.
    (Mutation: force_tables.PL_LSB_PA set to 2.5 (1 + 2^-20) in that one place fails here.)"""
    from firmware_model.fixed import force_loop as FL
    from firmware_model.fixed import force_tables as FT

    t = load_table()
    lsb = (FT.PL_LSB_PA, FT.XV_LSB_M)
    rmax = (FT.PL_RAW_MAX, FT.XV_RAW_MAX)
    for col, q in enumerate(ACT_COLUMNS):
        for corner in CORNERS:
            sig = ACT.get_signal_by_name(f"{q}_{corner}")
            assert sig.is_signed and sig.offset == 0 and not sig.is_float
            assert sig.scale == lsb[col] == FT.FULL_LSB[5 + col] == FL.FULL_INPUT_LSB[5 + col], sig.name
            assert raw_limit(sig) == rmax[col] == FL.FULL_INPUT_RAW_MAX[5 + col], sig.name
        f = t[ACT_INPUT_FORMATS[col]]
        assert f.signed and f.frac_bits == 0 and f.total_bits == sig.length
        assert f.range == (-rmax[col], rmax[col]) and f.min_raw <= -rmax[col] and rmax[col] <= f.max_raw
    assert FT.FULL_LSB[:5] == T.IN_LSB and FT.FULL_RAW_MAX[:5] == T.IN_RAW_MAX


def _edited_dbc(tmp_path, old, new, count):
    text = DBC_PATH.read_text(encoding="ascii")
    assert text.count(old) == count, old
    p = tmp_path / f"edited{len(list(tmp_path.iterdir()))}.dbc"
    p.write_text(text.replace(old, new), encoding="ascii")
    return p


def test_a_dbc_pl_scale_change_reaches_the_firmware_or_fails(tmp_path):
    """The firmware takes PL's LSB from the DBC text, not a constant of its own: a DBC with PL at 5 Pa
    (same width) gives the firmware 5 Pa (as cantools reads it), which the design check below then
    refuses; a DBC whose corners disagree, or with an asymmetric range, is refused outright (the
    input formats would need redesigning)."""
    pl = "(2.5,0) [-20971517.5|20971517.5]"
    p = _edited_dbc(tmp_path, pl, "(5,0) [-41943035|41943035]", 4)
    got = T.act_sensor_boundary_from_dbc(p)
    assert got == ((5.0, 1e-8), (8388607, 2097151)) != T.act_sensor_boundary_from_dbc()
    msg = cantools.database.load_file(str(p)).get_message_by_name("AFSMC_ActSensor")
    assert {msg.get_signal_by_name(f"PL_{c}").scale for c in CORNERS} == {got[0][0]}
    assert Fraction(repr(got[0][0])) != DESIGN_ACT[0][0]  # what the design check compares
    fl = f"SG_ PL_FL : 56|24@1- {pl}"
    bad = _edited_dbc(tmp_path, fl, "SG_ PL_FL : 56|24@1- (5,0) [-41943035|41943035]", 1)
    with pytest.raises(RuntimeError, match="differ between corners"):
        T.act_sensor_boundary_from_dbc(bad)
    asym = _edited_dbc(tmp_path, pl, "(2.5,0) [-20971517.5|20971515]", 4)
    with pytest.raises(RuntimeError, match="symmetric"):
        T.act_sensor_boundary_from_dbc(asym)


def test_actuator_frame_is_the_one_the_inner_formats_were_sized_for():
    """A change of PL's or xv's DBC scale or width fails here (pl_in, xv_in hold the frame's raws;
    kpl, c_leak, c_ksx are folded from the LSBs); and the folded constants lie in their declared
    ranges with the default configuration."""
    from firmware_model.fixed import force_tables as FT

    for col, (scale, bits) in enumerate(DESIGN_ACT):
        for corner in CORNERS:
            sig = ACT.get_signal_by_name(f"{ACT_COLUMNS[col]}_{corner}")
            assert (dec(sig.scale), sig.length) == (scale, bits), sig.name
            assert raw_limit(sig) == 2 ** (bits - 1) - 1, sig.name
    t = load_table()
    ft = FT.build_force_tables()
    v = ft.values()
    checks = {"kpl": [v["fpc"][FT.FP_KPL]], "c_leak": [v["fpc"][FT.FP_C_LEAK]], "c_ksx": v["fkc"][:, FT.FK_C_KSX]}
    for name, values in checks.items():
        lo, hi = t[name].range
        for x in values:
            assert lo * (1 - 1e-3) <= x <= hi * (1 + 1e-3), (name, x, (lo, hi))


def test_actuator_frame_raws_reach_the_fixed_force_loop_unchanged():
    """cantools encodes PL, xv raws (limits, +-1, 0, random) into an actuator frame; the decoded
    values pass the fixed inner loop's boundary (force_loop.quantise_full) and come out as the raws."""
    from firmware_model.fixed import force_loop as FL

    rng = np.random.default_rng(5)
    rmax = np.array(FL.FULL_INPUT_RAW_MAX[5:])
    cases = [rmax, -rmax, np.ones(2, int), -np.ones(2, int), np.zeros(2, int), rmax - 1]
    cases += [rng.integers(-rmax, rmax + 1) for _ in range(40)]
    out = np.zeros((4, 7), dtype=np.int64)
    for raw in cases:
        raws4 = np.stack([raw if c % 2 else -raw for c in range(4)])  # corners differ
        msg = {s.name: 0 for s in ACT.signals}
        for c, corner in enumerate(CORNERS):
            for j, q in enumerate(ACT_COLUMNS):
                msg[f"{q}_{corner}"] = int(raws4[c, j])
        phys = ACT.decode(ACT.encode(msg, scaling=False, strict=False, padding=True), decode_choices=False)
        sensors = np.zeros((4, 7))
        sensors[:, 5:] = [[phys[f"{q}_{corner}"] for q in ACT_COLUMNS] for corner in CORNERS]
        FL.quantise_full(sensors, FL.FULL_INPUT_LSB, FL.FULL_INPUT_RAW_MAX, out)
        assert np.array_equal(out[:, 5:], raws4) and not out[:, :5].any()
