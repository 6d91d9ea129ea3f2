"""The ECU node's command-line arguments (`afsmc hil ecu`, `python -m hil.nodes.ecu_node`).

Apart from the node (hil.nodes.ecu_node, which loads the CAN stack and the firmware kernels) so
that building the `afsmc` parser, which every command and `--help` does, stays light: this
module needs argparse, the registry's table and afsmc_common's log flush default only.
"""

from __future__ import annotations

import argparse

from afsmc_common.outputs import LOG_FLUSH_MS_DEFAULT


def add_ecu_args(p: argparse.ArgumentParser) -> None:
    from closedloop.registry import CONTROLLER_NAMES as CONTROLLERS

    p.add_argument("--bus", default="auto", help="socketcan:IFACE, udp:GROUP[:PORT] (virtual is in-process only)")
    p.add_argument("--controller", default="afsmc", choices=CONTROLLERS, help="firmware to run (default afsmc)")
    p.add_argument("--gains", default=None, help="gain file (JSON); default: the controller's default gains")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="fault on this node's command frames (seeded by the session frame's seed), e.g. drop:0.05")
    p.add_argument("--out", default=None, help="folder for ecu.asc/.blf/.log and ecu.json")
    p.add_argument("--no-log", action="store_true", help="with --out: write ecu.json only, no CAN log")
    p.add_argument("--force", action="store_true", help="replace an existing non-empty --out folder")
    p.add_argument("--sessions", type=int, default=0, help="runs to serve before exiting (0: until interrupted)")
    p.add_argument("--max-delta-counter", type=int, default=None,
                   help="E2E: counter gap still accepted on sensor frames (default: the DBC's, 1)")
    p.add_argument("--rt-priority", type=int, default=None,
                   help="run under SCHED_FIFO at this priority, 1..99 (needs root); default: normal scheduling")
    p.add_argument("--cpu", type=int, default=None,
                   help="pin the node to this CPU (os.sched_setaffinity); default: anywhere")
    p.add_argument("--log-flush-ms", type=float, default=LOG_FLUSH_MS_DEFAULT, metavar="MS",
                   help=f"write the CAN logs out every MS ms, 10..10000, from a log thread in the node's idle "
                        f"time (default {LOG_FLUSH_MS_DEFAULT:g}): a SIGKILL loses at most the last MS ms of "
                        f"frames; 0: write them at exit only (a SIGKILL loses them all)")
    p.add_argument("--buffer-log", action="store_true",
                   help="with --log-flush-ms 0: keep the CAN log in memory and write it at exit (real-time: no "
                        "zlib stalls mid-run; a SIGKILL loses it)")
    p.add_argument("--no-spin", action="store_true",
                   help="real time: never busy-poll for the next sensor frame (default: under --rt-priority on "
                        "udp / socketcan the node polls from 0.15 ms before a frame is due to 0.25 ms after)")
    p.add_argument("--idle-timeout", type=float, default=30.0,
                   help="end a run when no frame arrives for this long, s (default 30)")
