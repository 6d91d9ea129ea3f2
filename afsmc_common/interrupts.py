"""SIGINT / SIGTERM as a request that a per-sample loop honours at a safe point.

Python raises KeyboardInterrupt wherever the main thread happens to be when the signal arrives.
Inside a HIL node's sample loop that can be the middle of a compiled call's Python callback
(numba unpickling a constant: the call then fails with SystemError "returned a result with an
exception set") or the middle of a queue or lock that the ECU thread shares (measured: an
interrupted lockstep session on the virtual bus sometimes never exited, its ECU thread waiting on
the bus for good). So while a loop runs `with honoured():`, the handler only records the request
and the loop calls `check()` once per sample, where raising KeyboardInterrupt is safe; outside
such a loop the handler raises at once, as Python's default does.
"""

from __future__ import annotations

import signal
import threading

#: The signal number of the pending request (0: none).
_pending = 0
#: Loops currently honouring requests (nested sessions, e.g. the demo's, count once each).
_loops = 0


def handler(signum, frame) -> None:
    """The SIGINT / SIGTERM handler (install with `install`)."""
    global _pending
    if _loops > 0:
        _pending = signum
        return
    raise KeyboardInterrupt()


def install() -> dict:
    """Install `handler` for SIGINT and SIGTERM (main thread only); returns the old handlers."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}


def restore(old: dict) -> None:
    for s, h in old.items():
        signal.signal(s, h)


class honoured:
    """Context of a loop that calls `check()` at least once per iteration. Only a loop on the
    main thread (where Python runs signal handlers) defers them: an ECU thread's loop must not
    make a Ctrl-C wait for a main-thread loop that is not running."""

    def __enter__(self):
        global _loops, _pending
        self._counted = threading.current_thread() is threading.main_thread()
        if self._counted:
            if _loops == 0:
                _pending = 0
            _loops += 1
        return self

    def __exit__(self, *exc) -> None:
        global _loops
        if self._counted:
            _loops -= 1


def check() -> None:
    """Raise KeyboardInterrupt (on the main thread) if a SIGINT / SIGTERM arrived since the loop
    began; a no-op elsewhere."""
    global _pending
    if _pending and threading.current_thread() is threading.main_thread():
        _pending = 0
        raise KeyboardInterrupt()
