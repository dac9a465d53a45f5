"""Ctrl-C and SIGTERM during a run: finish the chunk in flight, then stop cleanly.

While a run is in progress the signals only set a flag; the driver checks it
between chunks, so the state it checkpoints is always a whole number of steps.
"""

from __future__ import annotations

import contextlib
import signal
import threading

_requested = False


class RunInterrupted(Exception):
    """Raised by the driver between chunks after Ctrl-C or SIGTERM; carries what a checkpoint needs."""

    def __init__(self, state: dict | None = None):
        super().__init__("interrupted")
        self.state = state or {}


def requested() -> bool:
    return _requested


def _handler(signum, frame) -> None:
    global _requested
    _requested = True


@contextlib.contextmanager
def deferred():
    """Within this block SIGINT and SIGTERM only request a stop (main thread only)."""
    global _requested
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _requested = False
    old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _requested = False
