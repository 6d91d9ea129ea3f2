"""Cost of the CAN frame codec (`python -m bench.frames`), printed as JSON.

Per frame, encode + decode with the fast codec (`canframes.codec`, E2E CRC included) against the
baseline a node would otherwise run: cantools `encode` + autosar-e2e `e2e_p05_protect` + cantools
`decode`, measured in the same run on the same values; the bytes are checked identical first.
Also the CRC-16 over a 64-byte frame (ours, crccheck, autosar-e2e's C extension) and
`quantize_sensors`. Times are best-of-repeats means, in microseconds.
"""

from __future__ import annotations

import argparse
import json
import platform
import timeit

import numpy as np
from crccheck.crc import Crc16CcittFalse
from e2e.crc import calculate_crc16
from e2e.p05 import e2e_p05_protect

from canframes.codec import DATABASE, CommandFrame, SensorFrame, quantize_sensors
from canframes.e2e import crc16_ccitt_false


def _best_us(fn, number: int, repeats: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeats)) / number * 1e6


def _sensor_case(rng):
    tx = SensorFrame()
    values = rng.uniform(-1, 1, (4, 5)) * np.array([0.1, 1.0, 0.05, 2.0, 3000.0])
    msg = DATABASE.get_message_by_name("AFSMC_Sensor")
    signals = {n: float(v) for n, v in zip(SensorFrame.NAMES, values.reshape(20))}
    signals |= {"Sensor_Sample": 123456, "Sensor_CRC": 0, "Sensor_Alive": 17}

    def fast():
        tx.decode(tx.encode(123456, values, 17))

    return tx, msg, signals, fast, lambda: tx.encode(123456, values, 17)


def _command_case(rng):
    tx = CommandFrame()
    volts = rng.uniform(-10, 10, 4)
    msg = DATABASE.get_message_by_name("AFSMC_Command")
    signals = {n: float(v) for n, v in zip(CommandFrame.NAMES, volts)}
    signals |= {"Command_Sample": 123456, "Command_CRC": 0, "Command_Alive": 17, "Command_Ok": 1,
                "Command_SensorStale": 0, "Command_Failsafe": 0}

    def fast():
        tx.decode(tx.encode(123456, volts, 17))

    return tx, msg, signals, fast, lambda: tx.encode(123456, volts, 17)


def run(number: int, repeats: int) -> dict:
    rng = np.random.default_rng(0)
    frames = {}
    for name, case in (("sensor", _sensor_case), ("command", _command_case)):
        tx, msg, signals, fast, encode = case(rng)

        def baseline(msg=msg, signals=signals, data_id=tx.data_id):
            buf = bytearray(msg.encode(signals))
            e2e_p05_protect(buf, data_id, increment_counter=False)
            msg.decode(bytes(buf))

        ref = bytearray(msg.encode(signals))
        e2e_p05_protect(ref, tx.data_id, increment_counter=False)
        if encode() != bytes(ref):
            raise SystemExit(f"{name}: fast codec bytes differ from cantools + autosar-e2e")
        fast()  # compile / load the numba kernels before timing
        t_fast = _best_us(fast, number, repeats)
        t_base = _best_us(baseline, max(1, number // 5), repeats)
        frames[name] = {
            "bytes": msg.length,
            "signals": len(msg.signals),
            "fast_encode_decode_us": round(t_fast, 2),
            "cantools_e2e_encode_decode_us": round(t_base, 2),
            "ratio_baseline_over_fast": round(t_base / t_fast, 2),
        }
    data = bytes(rng.integers(0, 256, 64, dtype=np.uint8))
    crc16_ccitt_false(data)
    crc = {
        "ours_us": round(_best_us(lambda: crc16_ccitt_false(data), number, repeats), 3),
        "crccheck_us": round(_best_us(lambda: Crc16CcittFalse.calc(data), max(1, number // 5), repeats), 3),
        "autosar_e2e_c_us": round(_best_us(lambda: calculate_crc16(data), number, repeats), 3),
    }
    values = rng.uniform(-0.1, 0.1, (4, 5))
    return {
        "bench": "frames",
        "python": platform.python_version(),
        "number": number,
        "repeats": repeats,
        "frames": frames,
        "crc16_64_bytes": crc,
        "quantize_sensors_us": round(_best_us(lambda: quantize_sensors(values), number, repeats), 2),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--number", type=int, default=5000, help="calls per timing")
    ap.add_argument("--repeats", type=int, default=5, help="timings; the best is kept")
    args = ap.parse_args(argv)
    print(json.dumps(run(args.number, args.repeats), indent=2))


if __name__ == "__main__":
    main()
