"""SIGINT / SIGTERM honoured between samples (afsmc_common.interrupts): the handler's three
cases by hand, and a lockstep session interrupted by a real SIGINT ending at the plant loop's
check, not wherever the signal landed (before: a KeyboardInterrupt inside a compiled call's
callback became a SystemError, or inside the virtual bus's queue left the ECU thread waiting)."""

import os
import signal
import threading
import time
import traceback

import pytest

from afsmc_common import interrupts


def test_handler_defers_inside_a_honoured_loop_and_raises_outside():
    with pytest.raises(KeyboardInterrupt):
        interrupts.handler(signal.SIGINT, None)  # no loop: at once, as Python's default
    with interrupts.honoured():
        interrupts.handler(signal.SIGTERM, None)  # recorded, not raised
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
        interrupts.check()  # the request is consumed: no second raise
    interrupts.check()


def test_a_loop_on_another_thread_does_not_defer_the_main_threads_signals():
    seen = {}

    def ecu_like():
        with interrupts.honoured():
            seen["loops"] = interrupts._loops
            interrupts._pending = signal.SIGINT
            interrupts.check()  # off the main thread: never raises
            seen["pending"] = interrupts._pending

    t = threading.Thread(target=ecu_like)
    t.start()
    t.join()
    interrupts._pending = 0
    assert seen == {"loops": 0, "pending": signal.SIGINT}
    with pytest.raises(KeyboardInterrupt):
        interrupts.handler(signal.SIGINT, None)


def test_a_sigint_mid_session_ends_it_at_the_plant_loops_check(tmp_path):
    from hil.session import SessionConfig, run_session

    done = threading.Event()

    def interrupt_once_running():
        # The plant's BLF grows past its 144-byte header once frames flow: the loop is running.
        t_end = time.monotonic() + 240
        while not done.is_set() and time.monotonic() < t_end:
            blf = [q / "plant.blf" for q in tmp_path.iterdir() if q.name.startswith(".s.tmp-")]
            if blf and blf[0].exists() and blf[0].stat().st_size > 144:
                time.sleep(0.3)
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.05)

    old = interrupts.install()
    killer = threading.Thread(target=interrupt_once_running, daemon=True)
    try:
        killer.start()
        with pytest.raises(KeyboardInterrupt) as info:
            run_session(SessionConfig(controller="afsmc", bus="virtual:test-interrupts", duration_s=60.0,
                                      out_dir=tmp_path / "s"))
    finally:
        done.set()
        killer.join()
        interrupts.restore(old)
    frames = traceback.extract_tb(info.value.__traceback__)
    assert frames[-1].name == "check" and frames[-1].filename.endswith("interrupts.py"), frames[-3:]
    assert any(f.name == "_run" and f.filename.endswith("plant_node.py") for f in frames)
    summary = (tmp_path / "s" / "summary.json")
    assert summary.exists() and '"interrupted": true' in summary.read_text()
