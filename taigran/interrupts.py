"""Ctrl-C and SIGTERM during a run: finish the chunk in flight, then stop cleanly.

While a run is in progress the signals only set a flag; the driver checks it
between chunks, so the state it checkpoints is always a whole number of steps.

Deferrals nest: the runner defers the signals from the moment it claims the output
folder until it lets go of it (so a stop never cuts a results file or a checkpoint
in half), and the protocol's own deferral inside that keeps the flag an earlier
signal set, so the driver still sees it at its next chunk boundary.

Periodic checkpoints (``output.checkpoint_every``) take the same path: the runner opens a
``schedule``; when a checkpoint falls due the driver raises :class:`CheckpointDue` (a
RunInterrupted) at a chunk boundary, each protocol layer adds its state as it does for a
signal, and the runner saves the checkpoint and resumes from it in-process. A stage that a
resume runs again from its start (a rest stage, one FIRE round of pull) is marked with
``redone_on_resume``: a checkpoint falls only before its first chunk, never inside it, so a
resume never throws away work and an interval shorter than such a stage cannot loop.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

_requested = False
_depth = 0  # how many deferrals are open (main thread only)
_saved: dict = {}  # the handlers the outermost deferral replaced


class RunInterrupted(Exception):
    """Raised by the driver between chunks after Ctrl-C or SIGTERM; carries what a checkpoint needs."""

    def __init__(self, state: dict | None = None):
        super().__init__("interrupted")
        self.state = state or {}


class CheckpointDue(RunInterrupted):
    """Raised by the driver when a periodic checkpoint is due; the runner saves it and goes on."""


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


# ------------------------------------------------------------------ the command line's start-up
_early: dict = {}  # the handlers hold_early replaced, while it holds
_early_stop = False  # a SIGINT or SIGTERM came while it held


def _early_handler(signum, frame) -> None:
    global _early_stop
    _early_stop = True


def started_as_cli(orig_argv: list[str] | None = None) -> bool:
    """Whether this process is the scene command line: ``python [options] -m taigran.scene ...`` or the
    ``taigran`` script. Read from ``sys.orig_argv``, which is complete while the package is still being
    imported (``sys.argv[0]`` is "-m" then)."""
    argv = list(getattr(sys, "orig_argv", []) if orig_argv is None else orig_argv)
    k = 1
    while k < len(argv):
        word = argv[k]
        if word == "-m":
            return k + 1 < len(argv) and argv[k + 1] == "taigran.scene"
        if word.startswith("-m"):
            return word[2:] == "taigran.scene"
        if word in ("-X", "-W", "--check-hash-based-pycs"):  # an option with its value as the next word
            k += 2
            continue
        if word.startswith("-c") or word == "-":
            return False  # python -c CODE, or a script on stdin
        if not word.startswith("-"):  # the script: the console script is named taigran
            return os.path.splitext(os.path.basename(word))[0] in ("taigran", "taigran-script")
        k += 1
    return False


def hold_early_if_cli() -> bool:
    """At the command line's start (before its imports of Taichi and NumPy, which take about half a
    second): SIGINT and SIGTERM only request a stop until :func:`release_early`, so a Ctrl-C then is
    neither lost nor a traceback from inside an import. Does nothing in any other process (a library
    import keeps Python's own Ctrl-C) or off the main thread. Whether it now holds."""
    if _early or not started_as_cli() or threading.current_thread() is not threading.main_thread():
        return bool(_early)
    _early.update({s: signal.signal(s, _early_handler) for s in (signal.SIGINT, signal.SIGTERM)})
    return True


def release_early() -> bool:
    """Put back the handlers :func:`hold_early_if_cli` replaced; whether a stop came while it held (the
    command line then stops at once: exit 130). Nothing held: False."""
    global _early_stop
    if not _early:
        return False
    for s, h in _early.items():
        signal.signal(s, h)
    _early.clear()
    # Read after the handlers are back: a signal before that set the flag, one after raises as usual.
    stop, _early_stop = _early_stop, False
    return stop


@contextlib.contextmanager
def deferred():
    """Within this block SIGINT and SIGTERM only request a stop (main thread only; blocks nest)."""
    opened = defer()
    try:
        yield
    finally:
        if opened:
            undefer()


# ------------------------------------------------------------------ periodic checkpoints
class Schedule:
    """When the next periodic checkpoint is due: after ``steps`` steps (counted by the driver, the
    furthest system's, over every stage) or ``seconds`` of wall time since the last one. ``clock``
    is for tests."""

    def __init__(self, steps: int | None = None, seconds: float | None = None,
                 clock: Callable[[], float] = time.monotonic):  # fmt: skip
        self.steps, self.seconds, self.clock = steps, seconds, clock
        self.restart()

    def restart(self) -> None:
        """A checkpoint was just written (or the run started): count from here."""
        self.counted = 0
        self.since = self.clock()

    def count(self, steps: int) -> None:
        self.counted += max(0, int(steps))

    def due(self) -> bool:
        """Due by the interval, and only after a step since the last one: a resume that took longer
        than a wall interval must not checkpoint again before any progress (it would loop)."""
        if self.counted == 0:
            return False
        if self.steps is not None:
            return self.counted >= self.steps
        return self.seconds is not None and self.clock() - self.since >= self.seconds

    def steps_left(self) -> int | None:
        """Steps until a step-counted checkpoint is due (at least 1); None for a wall interval."""
        return None if self.steps is None else max(1, self.steps - self.counted)


_schedule: Schedule | None = None
_regions: list[list[bool]] = []  # the open redone_on_resume stages: whether a chunk has run in each


@contextlib.contextmanager
def schedule(plan: Schedule | None):
    """Periodic checkpoints by ``plan`` within this block (None: none); the runner opens it."""
    global _schedule
    saved, _schedule = _schedule, plan
    try:
        yield plan
    finally:
        _schedule = saved


@contextlib.contextmanager
def redone_on_resume():
    """A stage a resume runs again from its start: no periodic checkpoint falls inside it (one that
    falls due there waits for the next stage), only before its first chunk, where nothing is lost."""
    _regions.append([False])
    try:
        yield
    finally:
        _regions.pop()


def stepped(steps: int) -> None:
    """The driver ran a chunk of ``steps`` steps (of the furthest system)."""
    for region in _regions:
        region[0] = True
    if _schedule is not None:
        _schedule.count(steps)


def checkpoint_due(at_start: bool) -> bool:
    """Whether the driver should raise CheckpointDue here: ``at_start`` before a drive's first chunk
    (only inside a redone_on_resume stage none of which has run), else after a chunk (only outside
    such stages)."""
    if _schedule is None or not _schedule.due():
        return False
    if at_start:
        return bool(_regions) and not any(region[0] for region in _regions)
    return not _regions


def steps_to_checkpoint() -> int | None:
    """The most steps the next chunk may take so that a step-counted checkpoint falls on time."""
    if _schedule is None or _regions:
        return None
    return _schedule.steps_left()
