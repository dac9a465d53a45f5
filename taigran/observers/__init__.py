"""Observers run between chunks of steps (ASE-style ``attach(observer, interval)``).

An observer is any callable ``observer(sim, progress)``; it may return True to
ask the run to stop early (a closed window, say). ``sim`` is the MD engine, also
while FIRE moves it, so an observer can read positions in every kind of run.
Nothing runs when no observer is attached. Frame writers and the live window
are in :mod:`taigran.observers.frames`, trajectories for ParaView and OVITO in
:mod:`taigran.observers.trajectory`.

An observer attached with interval 0 (progress) is also called once before a stage's first
chunk, with ``progress.phase == "compiling"``; observers with an interval are not. An observer
with an ``announce(progress)`` method (the progress bar) is also told when a stage starts,
before its engine is built (``taigran.run.announce``), and one with a ``run_ended()`` method when
the run's stepping is over, however it ended, before its outputs are written (``taigran.runner``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class Progress:
    """Where a run stands, handed to every observer."""

    step: int  # steps (FIRE: iterations) taken by the furthest system
    max_steps: int  # the cap
    done: int  # systems no longer running
    total: int  # systems in the batch
    elapsed: float  # seconds since the run started (run.run_clock; without one, since the drive started)
    label: str = ""
    steps: np.ndarray | None = None  # per system; None where the caller did not give them
    unit: str = "step"  # "iteration" while FIRE minimises
    phase: str = "running"  # "compiling": the stage starts (kernels compile before its first steps)
    rate: float | None = None  # steps (iterations) per second of the furthest system, once measured
    early: bool = False  # the run may stop before max_steps (settling, FIRE): the time left is a bound

    @property
    def remaining(self) -> float | None:
        """Seconds until max_steps at the measured rate (None before it is measured or once done)."""
        if self.rate is None or self.rate <= 0 or self.done >= self.total:
            return None
        return max(0, self.max_steps - self.step) / self.rate

    def steps_of(self, system: int) -> int:
        """Steps taken by one system (the furthest system's count when per-system steps are missing)."""
        return int(self.steps[system]) if self.steps is not None else self.step


class Observer(Protocol):
    def __call__(self, sim, progress: Progress) -> bool | None: ...


@dataclass
class Attached:
    observer: Callable
    interval: int = 0  # steps between calls; 0: after every chunk, whatever its length


def _is_tty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def duration_text(seconds: float) -> str:
    """12 s, 3 min 5 s, 2 h 10 min, 3 d 4 h."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s"
    if s < 86400:
        return f"{s // 3600} h {s % 3600 // 60} min"
    return f"{s // 86400} d {s % 86400 // 3600} h"


def _left_text(p: Progress) -> str:
    left = p.remaining
    if left is None:
        return ""
    return f", {'up to' if p.early else 'about'} {duration_text(left)} left"


def progress_text(p: Progress) -> str:
    """The words of a progress report, without the bar."""
    label = f"{p.label}: " if p.label else ""
    if p.phase == "compiling":
        return f"{label}compiling kernels ({p.total} systems)..."
    return f"{label}{p.done}/{p.total} systems done, {p.unit} {p.step:,}, {p.elapsed:.1f} s{_left_text(p)}"


class ProgressBar:
    """Progress on stderr: on a terminal a one-line bar redrawn at most every ``min_seconds``;
    elsewhere (a pipe, a CI log, a file) plain lines with no carriage returns, at most one every
    ``line_seconds`` beside a run's start and end, however many stages or short drives it has (the
    FIRE rounds of pull: hundreds). The exceptions, a few per run: the first report; for each stage
    whose kernels compile, its "compiling" line, its first stepping line and its end (every system
    done); and, at the end of the run (``run_ended``, which the runner calls), the last report if it
    was held back. Once the step rate is measured the report says how long is left (``up to`` where
    settling or FIRE may stop sooner).

    A stage's "compiling" report is shown once in a run: a run resumed in-process from a periodic
    checkpoint starts its stage again with its kernels compiled, and its progress just goes on.

    ``plain`` forces one form (None: decide by ``stream.isatty()``); ``clock`` is for tests.
    """

    def __init__(
        self,
        stream=None,
        min_seconds: float = 0.2,
        width: int = 28,
        plain: bool | None = None,
        line_seconds: float = 5.0,
        clock: Callable[[], float] = time.perf_counter,
    ):
        self.stream = stream or sys.stderr
        self.min_seconds = min_seconds
        self.width = width
        self.plain = (not _is_tty(self.stream)) if plain is None else bool(plain)
        self.line_seconds = line_seconds
        self.clock = clock
        self._last = -1.0
        self._shown = False
        self._phase: tuple | None = None  # (label, phase) of the last call: a change is redrawn at once
        self._width_shown = 0
        self._start_run()

    def _start_run(self) -> None:
        self._compiled: set[str] = set()  # the labels whose "compiling" report this run has shown
        self._line_last: float | None = None  # plain form: when the last line was written (None: none yet)
        self._pending: Progress | None = None  # plain form: the last report held back by the rate
        self._under_way: str | None = None  # plain form: the stage just compiled; its first stepping line is due
        self._stage_ended = False  # plain form: the current stage's end was said

    def __call__(self, sim, p: Progress) -> None:
        if p.phase == "compiling":
            if p.label in self._compiled:
                return  # said already in this run (kernels compiled: a resumed stage, the driver's own call)
            self._compiled.add(p.label)
        if self.plain:
            self._line(p)
        else:
            self._bar(p)

    def announce(self, p: Progress) -> None:
        """A stage starts (its engine is not built yet): say so at once."""
        self(None, p)

    def run_ended(self) -> None:
        """The run is over (finished, stopped or failed): write the last report if the rate held it back
        (plain form) or end the bar's line, and start afresh for the next run."""
        if self.plain and self._pending is not None:
            self._write_line(self._pending, self.clock())
        self.close()
        self._start_run()
        self._phase = None

    def _new_phase(self, p: Progress) -> bool:
        key = (p.label, p.phase)
        new = key != self._phase
        self._phase = key
        return new

    def _line(self, p: Progress) -> None:
        now = self.clock()
        if p.phase == "compiling":  # a stage starts: the previous one's held-back end first
            if self._pending is not None and self._pending.done == self._pending.total:
                self._write_line(self._pending, now)
            self._under_way, self._stage_ended = p.label, False
            self._write_line(p, now)
            return
        final = p.done == p.total
        under_way = p.label == self._under_way
        stage_end = final and not self._stage_ended
        due = self._line_last is None or now - self._line_last >= self.line_seconds
        self._under_way = None
        if stage_end:
            self._stage_ended = True
        if not (due or under_way or stage_end):
            self._pending = p
            return
        self._write_line(p, now)

    def _write_line(self, p: Progress, now: float) -> None:
        self._line_last = now
        self._pending = None
        self.stream.write(progress_text(p) + "\n")
        self.stream.flush()

    def _bar(self, p: Progress) -> None:
        now = self.clock()
        final = p.done == p.total and p.phase != "compiling"
        new = self._new_phase(p)
        if not (final or new) and now - self._last < self.min_seconds:
            return
        self._last = now
        label = f"{p.label} " if p.label else ""
        if p.phase == "compiling":
            text = progress_text(p)
        else:
            frac = max(p.done / p.total, min(1.0, p.step / max(1, p.max_steps)))
            filled = int(round(frac * self.width))
            bar = "#" * filled + "-" * (self.width - filled)
            text = f"{label}[{bar}] {p.done}/{p.total} systems done, {p.unit} {p.step:,}, {p.elapsed:.1f} s"
            text += _left_text(p)
        pad = " " * max(0, self._width_shown - len(text))  # wipe what a longer report left
        self._width_shown = len(text)
        self.stream.write(f"\r{text}{pad}")
        self._shown = True
        if final:
            self.close()
        self.stream.flush()

    def close(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False
            self._width_shown = 0


class ProgressLines(ProgressBar):
    """The plain-line form of :class:`ProgressBar` whatever the stream (CI logs, batch jobs)."""

    def __init__(self, stream=None, line_seconds: float = 5.0, clock: Callable[[], float] = time.perf_counter):
        super().__init__(stream, plain=True, line_seconds=line_seconds, clock=clock)


__all__ = ["Attached", "Observer", "Progress", "ProgressBar", "ProgressLines", "duration_text", "progress_text"]
