"""Ctrl-C and SIGTERM during a run: finish the chunk in flight, then stop cleanly.

While a run is in progress the signals only set a flag; the driver checks it
between chunks, so the state it checkpoints is always a whole number of steps.

Deferrals nest: the runner defers the signals from the moment it claims the output
folder until it lets go of it (so a stop never cuts a results file or a checkpoint
in half), and the protocol's own deferral inside that keeps the flag an earlier
signal set, so the driver still sees it at its next chunk boundary.
"""

from __future__ import annotations

import contextlib
import signal
import threading

_requested = False
_depth = 0  # how many deferrals are open (main thread only)
_saved: dict = {}  # the handlers the outermost deferral replaced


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


def defer() -> bool:
    """Open a deferral: SIGINT and SIGTERM only request a stop until the matching ``undefer``.

    The outermost one installs the handlers and clears the flag; an inner one keeps the flag,
    so a stop requested before it is not lost. False (and nothing done) off the main thread,
    where signal handlers cannot be set: then do not call ``undefer``.
    """
    global _requested, _depth, _saved
    if threading.current_thread() is not threading.main_thread():
        return False
    if _depth == 0:
        _requested = False
        _saved = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    _depth += 1
    return True


def undefer() -> bool:
    """Close a deferral; whether a stop was requested while it was open (or before, in an outer one).

    The outermost one restores the handlers it replaced and clears the flag.
    """
    global _requested, _depth, _saved
    was = _requested
    _depth -= 1
    if _depth == 0:
        for s, h in _saved.items():
            signal.signal(s, h)
        _saved = {}
        _requested = False
    return was


@contextlib.contextmanager
def deferred():
    """Within this block SIGINT and SIGTERM only request a stop (main thread only; blocks nest)."""
    opened = defer()
    try:
        yield
    finally:
        if opened:
            undefer()
