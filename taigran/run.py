"""The driver: MD engines and FIRE minimisers alike, in chunks, with observers between chunks.

A *stepper* is anything with the stepping interface of an MD engine
(:class:`taigran.engine.Simulation`, :class:`taigran.engine.GrainsEngine`) or of a
FIRE minimiser (:class:`taigran.engine.FireStepping`): ``B``, ``set_step_cap(n)``,
``advance(n, settle, raise_on_diverge)``, ``running``, ``steps`` (MD steps or FIRE
iterations, per system) and ``checkpoint()``. A FIRE minimiser also has ``sim``, the
engine it moves; observers always get that engine, so they read positions the same way
in both kinds of run. After a FIRE run the caller calls ``finish()`` (it restarts the
engine's integrator at the minimised positions).

Every chunk is one call of ``advance`` (one kernel launch, or a few short ones), during
which Python cannot act on a signal; so chunks are sized from the measured cost of a step
to last about ``TARGET_SECONDS`` each (:class:`ChunkSizer`): a run stops within about that
long of Ctrl-C, progress is reported as often, and the chunking never changes the numbers
(the settle checks fall every ``check_every`` steps of each system's own count, whatever
the chunks).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

import numpy as np

from . import interrupts
from .observers import Attached, Progress

TARGET_SECONDS = 0.25  # wall time a chunk aims at: the longest a stop request waits
FIRST_CHUNK = 1  # the first chunk also compiles the step kernels: its time says little of a step's
GROWTH = 4  # a chunk is at most this many times the one before (its cost was measured smaller)
DEFAULT_CHUNK = 1_000_000  # the most steps in a chunk when the caller names no maximum


class ChunkSizer:
    """How many steps the next chunk gets: from the last chunk's measured seconds per step,
    aimed at ``target`` seconds, growing at most ``growth``-fold per chunk, shrinking at once
    when a chunk took too long, never above ``maximum`` and never below one step.

    ``clock`` is for tests. Call ``next()`` for a size, run the chunk, then ``done(steps)``.
    """

    def __init__(self, maximum: int, target: float | None = None, first: int = FIRST_CHUNK,
                 growth: float = GROWTH, clock: Callable[[], float] | None = None):  # fmt: skip
        self.maximum = max(1, int(maximum))
        self.target = float(TARGET_SECONDS if target is None else target)
        self.growth = float(growth)
        self.clock = clock or time.perf_counter
        self.size = max(1, min(int(first), self.maximum))
        self.chunks = 0
        self.rate: float | None = None  # steps per second over the chunks after the first
        self._t0: float | None = None
        self._measured_steps = 0
        self._measured_s = 0.0

    def next(self) -> int:
        self._t0 = self.clock()
        return self.size

    def done(self, steps: int) -> None:
        """The chunk just run took ``steps`` steps (of the furthest system); plan the next one."""
        seconds = max(self.clock() - self._t0, 1e-9)
        self.chunks += 1
        planned = self.size
        if self.chunks == 1 or steps <= 0:  # compilation, or nothing measurable: grow blindly
            self.size = min(self.maximum, max(1, int(planned * self.growth)))
            return
        self._measured_steps += steps
        self._measured_s += seconds
        self.rate = self._measured_steps / self._measured_s
        aim = round(self.target * steps / seconds)  # this chunk's own rate: follows a change at once
        self.size = max(1, min(self.maximum, aim, int(planned * self.growth)))


_origins: list[float] = []  # the open run clocks (``run_clock``), innermost last


@contextlib.contextmanager
def run_clock(before: float = 0.0):
    """Within this block the progress every drive reports counts the seconds since the block opened,
    plus ``before`` (the time a resumed run had taken), instead of since that drive began: a run of
    many stages or short drives (pull's FIRE rounds), or one resumed in-process from a periodic
    checkpoint, reports the time it has really taken. The runner opens one around a run."""
    _origins.append(time.perf_counter() - float(before))
    try:
        yield
    finally:
        _origins.pop()


def _elapsed_since(start: float | None = None) -> float:
    """Seconds since the open run clock's start, else since ``start`` (0 without either)."""
    origin = _origins[-1] if _origins else start
    return 0.0 if origin is None else time.perf_counter() - origin


def announce(observers: list[Attached] | None, label: str, systems: int, unit: str = "step") -> None:
    """Tell the observers that have an ``announce(progress)`` method (the progress bar) that a stage
    starts, before its engine is built: building one compiles its first kernels, which can take a
    while on a fresh kernel cache. Plain callables are not called here: they always get an engine."""
    p = Progress(step=0, max_steps=0, done=0, total=systems, elapsed=_elapsed_since(), label=label, unit=unit,
                 phase="compiling")  # fmt: skip
    for a in observers or []:
        hook = getattr(a.observer, "announce", None)
        if callable(hook):
            hook(p)


def drive(
    stepper,
    max_steps: int | np.ndarray,
    settle=None,
    observers: list[Attached] | None = None,
    chunk: int = DEFAULT_CHUNK,
    label: str = "",
    raise_on_diverge: bool = True,
    target_seconds: float | None = None,
) -> bool:
    """Advance every system until it stops or reaches ``max_steps`` (one count, or one a system: MD engines only,
    FIRE takes one); call observers between chunks.

    ``settle`` (a :class:`taigran.engine.SettleCriteria`) applies to MD; FIRE stops at its
    own ``force_tol``. ``chunk`` is the most steps one chunk may take; chunks aim at
    ``target_seconds`` of wall time each (default ``TARGET_SECONDS``) and end on every multiple of each observer's
    interval. Interval-0 observers (progress) are called once before the first chunk with
    ``phase = "compiling"``, then after every chunk. On Ctrl-C / SIGTERM (inside
    :func:`taigran.interrupts.deferred`) it raises RunInterrupted with
    ``{"sim": stepper.checkpoint()}`` at the next chunk boundary (before the first chunk if
    the signal came while the stage was being set up), finished or not. A periodic checkpoint
    (:func:`taigran.interrupts.schedule`) raises CheckpointDue, a RunInterrupted, the same way:
    after a chunk that left systems running (and after its observers), or before the first
    chunk of a stage marked ``interrupts.redone_on_resume``. Returns False when an observer asked to stop early.
    """
    observers = observers or []
    engine = getattr(stepper, "sim", stepper)  # what observers read: the MD engine, also under FIRE
    unit = "iteration" if engine is not stepper else "step"
    early = settle is not None or engine is not stepper  # settling and FIRE may stop before max_steps
    stepper.set_step_cap(max_steps)
    maximum = min([chunk] + [a.interval for a in observers if a.interval > 0])
    sizer = ChunkSizer(maximum, TARGET_SECONDS if target_seconds is None else target_seconds)
    start = time.perf_counter()

    def progress(phase: str) -> Progress:
        steps = stepper.steps
        return Progress(
            step=int(steps.max()),
            max_steps=int(np.max(max_steps)),  # (an array: each system's own cap)
            done=int((~stepper.running).sum()),
            total=stepper.B,
            elapsed=_elapsed_since(start),  # since the run started where a run clock is open
            label=label,
            steps=steps,
            unit=unit,
            phase=phase,
            rate=sizer.rate,
            early=early,
        )

    p = progress("compiling")
    if interrupts.requested():
        raise interrupts.RunInterrupted({"sim": stepper.checkpoint()})
    if interrupts.checkpoint_due(at_start=True):
        raise interrupts.CheckpointDue({"sim": stepper.checkpoint()})
    # An observer with an interval is called each time the furthest system passes a multiple of it.
    last_call = [p.step // a.interval if a.interval > 0 else -1 for a in observers]
    if p.done < p.total:  # say at once that the stage started: compiling its kernels can take a while
        for a in observers:
            if a.interval == 0 and a.observer(engine, p):
                return False
    while True:
        n = sizer.next()
        for a in observers:  # end the chunk on the observer's next multiple
            if a.interval > 0:
                n = min(n, a.interval - p.step % a.interval)
        n = min(n, interrupts.steps_to_checkpoint() or n)  # a step-counted checkpoint falls on its step
        before = p.step
        stepper.advance(n, settle, raise_on_diverge=raise_on_diverge)
        p = progress("running")
        sizer.done(p.step - before)
        interrupts.stepped(p.step - before)
        p.rate = sizer.rate
        finished = p.done == p.total
        if interrupts.requested():
            raise interrupts.RunInterrupted({"sim": stepper.checkpoint()})
        for k, a in enumerate(observers):
            due = p.step // a.interval if a.interval > 0 else p.step
            if due != last_call[k] or finished:
                last_call[k] = due
                if a.observer(engine, p):
                    return False
        if finished and not stepper.running.any():  # (an observer may set a stopped system going again)
            return True
        # after the observers, unlike a stop: the resume calls none at this step (a frame would be lost)
        if interrupts.checkpoint_due(at_start=False):
            raise interrupts.CheckpointDue({"sim": stepper.checkpoint()})


__all__ = ["DEFAULT_CHUNK", "TARGET_SECONDS", "ChunkSizer", "announce", "drive", "run_clock"]
