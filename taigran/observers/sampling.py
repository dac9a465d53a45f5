"""An observer that records the end forces of every system over the last part of a run.

``EndForceSampler(max_steps, interval, fraction)`` is attached through
:func:`taigran.run.drive` with its ``attached()`` (interval = the sampling interval). Between
chunks it reads ``engine.diagnostics()`` (one force evaluation of the whole batch plus a copy of
the per-system sums) and keeps, per system, the steps and ``f_left`` / ``f_right`` at each
multiple of ``interval`` from ``start`` on. The driver ends a chunk on every multiple of an
observer's interval, and a sample is taken only where a system's own step count is such a
multiple, so the samples are the same whatever the chunk sizes. A system that stopped (diverged)
is not sampled again; its series just ends.

Cost: the driver caps each chunk at the smallest interval attached at its start and ends a
chunk on every multiple of an attached interval. ``attached(step)`` therefore hands the driver the
window's ``start`` as the interval while the run is before it (one chunk boundary, at ``start``),
and the sampler lowers its Attached's interval to ``interval`` once the furthest system reaches
``start`` (the driver reads ``Attached.interval`` afresh before every chunk): the chunks before the
window are as long as without the sampler, those in it at most ``interval``. Each sample is one
force evaluation of the batch. A sampler carried across an interruption (``to_arrays`` into the
engine checkpoint, ``restore``) must be attached with the step the run resumes from.
"""

from __future__ import annotations

import numpy as np

from . import Attached, Progress

DEFAULT_INTERVAL = 100
DEFAULT_FRACTION = 0.2


def window_start(max_steps: int, interval: int, fraction: float) -> int:
    """The first sampled step: the first multiple of ``interval`` in the last ``fraction`` of the run."""
    first = int(max_steps) - int(round(fraction * int(max_steps)))
    return -(-first // interval) * interval


class EndForceSampler:
    """Per-system time series of the end forces over the last ``fraction`` of ``max_steps``
    (or from step ``start`` on), one sample every ``interval`` steps of each system's own count."""

    def __init__(self, max_steps: int, interval: int = DEFAULT_INTERVAL, fraction: float = DEFAULT_FRACTION,
                 start: int | None = None):  # fmt: skip
        if interval < 1:
            raise ValueError(f"interval must be >= 1 (got {interval})")
        if not 0 < fraction <= 1:
            raise ValueError(f"fraction must be in (0, 1] (got {fraction})")
        self.interval = int(interval)
        self.max_steps = int(max_steps)
        self.start = window_start(max_steps, interval, fraction) if start is None else int(start)
        self._steps: list[list[int]] = []
        self._left: list[list[float]] = []
        self._right: list[list[float]] = []
        self._attached: Attached | None = None

    def attached(self, step: int = 0) -> Attached:
        """What to give the driver, for a run whose furthest system is at ``step`` (see the module
        docstring): interval ``start`` before the window, ``interval`` in it."""
        before = int(step) < self.start
        self._attached = Attached(self, self.start if before else self.interval)
        return self._attached

    def _grow(self, B: int) -> None:
        while len(self._steps) < B:
            self._steps.append([])
            self._left.append([])
            self._right.append([])

    def __call__(self, sim, progress: Progress | None = None) -> None:
        given = None if progress is None else progress.steps
        steps = np.asarray(given if given is not None else sim.steps, dtype=np.int64)
        self._grow(steps.size)
        if self._attached is not None and steps.size and steps.max() >= self.start:
            self._attached.interval = self.interval  # in the window: a chunk boundary at every sample
        last = np.array([s[-1] if s else -1 for s in self._steps])
        due = (steps % self.interval == 0) & (steps >= self.start) & (steps > last)
        if not due.any():
            return None
        d = sim.diagnostics()
        for b in np.flatnonzero(due):
            if d.status[b] == "diverged":
                continue
            self._steps[b].append(int(steps[b]))
            self._left[b].append(float(d.f_left[b]))
            self._right[b].append(float(d.f_right[b]))
        return None

    # ---------------------------------------------------------------- checkpoint
    # The driver raises RunInterrupted after a chunk but before its observers: call the sampler once
    # more (``sampler(sim)``) before ``to_arrays``, or a sample due at the checkpoint's step is lost.
    def to_arrays(self, prefix: str = "sampler_") -> dict[str, np.ndarray]:
        """The samples as arrays for a checkpoint (rows padded with -1 / NaN), exact in float64."""
        K = max((len(s) for s in self._steps), default=0)
        steps = np.full((self.B, K), -1, dtype=np.int64)
        left = np.full((self.B, K), np.nan)
        right = np.full((self.B, K), np.nan)
        for b in range(self.B):
            n = len(self._steps[b])
            steps[b, :n], left[b, :n], right[b, :n] = self._steps[b], self._left[b], self._right[b]
        window = np.array([self.interval, self.start, self.max_steps], dtype=np.int64)
        return {f"{prefix}window": window, f"{prefix}steps": steps, f"{prefix}f_left": left,
                f"{prefix}f_right": right}  # fmt: skip

    def restore(self, state: dict, prefix: str = "sampler_") -> bool:
        """Take the samples ``to_arrays`` wrote (False, nothing changed, where ``state`` has none). A
        checkpoint from another window (interval, start, max_steps) is refused."""
        if f"{prefix}window" not in state:
            return False
        window = [int(v) for v in np.asarray(state[f"{prefix}window"])]
        if window != [self.interval, self.start, self.max_steps]:
            raise ValueError(f"the checkpoint's sampling window {window} is not this run's "
                             f"{[self.interval, self.start, self.max_steps]}")  # fmt: skip
        steps = np.asarray(state[f"{prefix}steps"], dtype=np.int64)
        left, right = np.asarray(state[f"{prefix}f_left"]), np.asarray(state[f"{prefix}f_right"])
        keep = steps >= 0
        self._steps = [[int(v) for v in steps[b, keep[b]]] for b in range(steps.shape[0])]
        self._left = [[float(v) for v in left[b, keep[b]]] for b in range(steps.shape[0])]
        self._right = [[float(v) for v in right[b, keep[b]]] for b in range(steps.shape[0])]
        return True

    # ---------------------------------------------------------------- results
    @property
    def B(self) -> int:
        return len(self._steps)

    def steps(self, system: int) -> np.ndarray:
        return np.asarray(self._steps[system], dtype=np.int64)

    def f_left(self, system: int) -> np.ndarray:
        return np.asarray(self._left[system], dtype=float)

    def f_right(self, system: int) -> np.ndarray:
        return np.asarray(self._right[system], dtype=float)

    def F(self, system: int) -> np.ndarray:
        """The tension (f_left - f_right) / 2, as :func:`taigran.protocols.settle._measure` defines F."""
        return (self.f_left(system) - self.f_right(system)) / 2

    def stats(self, n_batches: int | None = None) -> list:
        """Per system: :func:`taigran.uncertainty.batch_means` of F (None where too few samples)."""
        from ..uncertainty import DEFAULT_BATCHES, batch_means

        n_batches = n_batches or DEFAULT_BATCHES
        return [batch_means(self.F(b), n_batches) if len(self._steps[b]) >= n_batches else None
                for b in range(self.B)]  # fmt: skip

    def to_dict(self) -> dict:
        return {
            "interval": self.interval,
            "start": self.start,
            "max_steps": self.max_steps,
            "steps": [list(s) for s in self._steps],
            "f_left": [list(v) for v in self._left],
            "f_right": [list(v) for v in self._right],
        }


__all__ = ["DEFAULT_FRACTION", "DEFAULT_INTERVAL", "EndForceSampler", "window_start"]
