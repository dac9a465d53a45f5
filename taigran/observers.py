"""Observers run between chunks of steps (ASE-style ``attach(observer, interval)``).

An observer is any callable ``observer(sim, progress)``; it may return True to
ask the run to stop early (a closed window, say). Nothing runs when no
observer is attached.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol


@dataclass
class Progress:
    """Where a run stands, handed to every observer."""

    step: int  # steps taken by the furthest system
    max_steps: int  # the cap
    done: int  # systems no longer running
    total: int  # systems in the batch
    elapsed: float  # seconds since the run started
    label: str = ""


class Observer(Protocol):
    def __call__(self, sim, progress: Progress) -> bool | None: ...


@dataclass
class Attached:
    observer: Callable
    interval: int = 0  # steps between calls; 0: after every chunk, whatever its length


class ProgressBar:
    """A one-line progress bar on stderr, redrawn at most every ``min_seconds``."""

    def __init__(self, stream=None, min_seconds: float = 0.2, width: int = 28):
        self.stream = stream or sys.stderr
        self.min_seconds = min_seconds
        self.width = width
        self._last = -1.0
        self._shown = False

    def __call__(self, sim, p: Progress) -> None:
        now = time.perf_counter()
        final = p.done == p.total
        if not final and now - self._last < self.min_seconds:
            return
        self._last = now
        frac = max(p.done / p.total, min(1.0, p.step / max(1, p.max_steps)))
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        label = f"{p.label} " if p.label else ""
        self.stream.write(
            f"\r{label}[{bar}] {p.done}/{p.total} systems done, step {p.step:,}, {p.elapsed:.1f} s"
        )
        self._shown = True
        if final:
            self.close()
        self.stream.flush()

    def close(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False
