"""CAN FD frame layer (depends on neither the plant nor the firmware): the DBC (`afsmc.dbc`) is the single source of truth for every
frame; `codec` packs and unpacks it (bit-identical to cantools), `e2e` protects it (AUTOSAR E2E
Profile 5), `busload` checks that the schedule fits the bus, `faultspec` parses the fault syntax
(the HIL's --fault, a campaign's can.faults). See docs/can.md."""

# The names below load their module on first use (PEP 562): `codec` builds the DBC with cantools and
# imports python-can (~0.3 s), which an offline run that only needs `canframes.kernels` (the
# closed loop's quantisation kernels) should not pay for.
_LAZY = {
    "codec": (
        "ACT_SENSOR_QUANT", "COMMAND_QUANT", "DATABASE", "DBC_PATH", "FRAME_CODECS", "LAYOUTS", "SENSOR_QUANT",
        "ActSensorFrame", "CommandFrame", "CommandStatus", "ControllerKind", "DiagData", "DiagFrame", "QuantTables",
        "SensorFrame", "SessionCommand", "SessionControl", "SessionFrame", "SessionMode", "layout_for_id",
        "make_can_message", "quantize_act_sensors", "quantize_command", "quantize_into", "quantize_sensors",
        "rx_counters", "saturation_mask",
    ),
    "e2e": ("FAILSAFE_AFTER_MISSES", "RECOVER_AFTER_VALID", "E2EReceiver", "E2EStatus"),
}
_MODULE_OF = {name: mod for mod, names in _LAZY.items() for name in names}


def __getattr__(name: str):
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = [
    "FAILSAFE_AFTER_MISSES",
    "RECOVER_AFTER_VALID",
    "ACT_SENSOR_QUANT",
    "COMMAND_QUANT",
    "DATABASE",
    "DBC_PATH",
    "FRAME_CODECS",
    "LAYOUTS",
    "SENSOR_QUANT",
    "ActSensorFrame",
    "CommandFrame",
    "CommandStatus",
    "ControllerKind",
    "DiagData",
    "DiagFrame",
    "E2EReceiver",
    "E2EStatus",
    "QuantTables",
    "SensorFrame",
    "SessionCommand",
    "SessionControl",
    "SessionFrame",
    "SessionMode",
    "layout_for_id",
    "make_can_message",
    "quantize_act_sensors",
    "quantize_command",
    "quantize_into",
    "quantize_sensors",
    "rx_counters",
    "saturation_mask",
]
