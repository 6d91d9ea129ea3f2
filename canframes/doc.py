"""Markdown tables for docs/can.md, generated from the DBC so the page cannot drift from it
(`python -m canframes.doc` prints them; tests/test_busload.py checks the page contains them)."""

from __future__ import annotations

from .codec import LAYOUTS


def _fmt(x) -> str:
    return f"{x:.10g}" if isinstance(x, float) else str(x)


def frame_table() -> str:
    lines = [
        "| ID | frame | bytes | cycle | sender | receivers | E2E Data ID |",
        "|---|---|---|---|---|---|---|",
    ]
    for lay in sorted(LAYOUTS.values(), key=lambda m: m.frame_id):
        cycle = "event" if lay.cycle_time_s is None else f"{lay.cycle_time_s * 1e3:g} ms"
        lines.append(
            f"| 0x{lay.frame_id:03X} | {lay.name} | {lay.length} | {cycle} | {', '.join(lay.senders)} | "
            f"{', '.join(lay.receivers)} | 0x{lay.data_id:04X} |"
        )
    return "\n".join(lines)


def signal_table(message: str) -> str:
    lay = LAYOUTS[message]
    lines = [
        "| signal | bits | type | scale | range | unit |",
        "|---|---|---|---|---|---|",
    ]
    for s in lay.signals:
        if s.is_float:
            kind, scale = "float32", "-"
        else:
            kind, scale = ("int" if s.is_signed else "uint") + str(s.length_bits), _fmt(s.scale)
        rng = f"{_fmt(s.minimum)} .. {_fmt(s.maximum)}"
        if s.choices:
            rng += " (" + ", ".join(f"{k} {v}" for k, v in sorted(s.choices.items())) + ")"
        bits = f"{s.start_bit}..{s.start_bit + s.length_bits - 1}"
        lines.append(f"| {s.name} | {bits} | {kind} | {scale} | {rng} | {s.unit} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(frame_table())
    for name in sorted(LAYOUTS, key=lambda n: LAYOUTS[n].frame_id):
        print(f"\n### {name}\n")
        print(signal_table(name))
