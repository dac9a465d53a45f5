"""The driver: MD engines and FIRE minimisers alike, in chunks, with observers between chunks.

A *stepper* is anything with the stepping interface of an MD engine
(:class:`taigran.engine.Simulation`, :class:`taigran.engine.LargeSimulation`) or of a
FIRE minimiser (:class:`taigran.engine.FireStepping`): ``B``, ``set_step_cap(n)``,
``advance(n, settle, raise_on_diverge)``, ``running``, ``steps`` (MD steps or FIRE
iterations, per system) and ``checkpoint()``. A FIRE minimiser also has ``sim``, the
engine it moves; observers always get that engine, so they read positions the same way
in both kinds of run. After a FIRE run the caller calls ``finish()`` (it restarts the
engine's integrator at the minimised positions).
"""

from __future__ import annotations

import time

from . import interrupts
from .observers import Attached, Progress


def drive(
    stepper,
    max_steps: int,
    settle=None,
    observers: list[Attached] | None = None,
    chunk: int = 20000,
    label: str = "",
    raise_on_diverge: bool = True,
) -> bool:
    """Advance every system until it stops or reaches ``max_steps``; call observers between chunks.

    ``settle`` (a :class:`taigran.engine.SettleCriteria`) applies to MD; FIRE stops at its
    own ``force_tol``. On Ctrl-C / SIGTERM (inside :func:`taigran.interrupts.deferred`) it
    raises RunInterrupted with ``{"sim": stepper.checkpoint()}`` (None for FIRE: an
    interrupted minimisation is run again on resume). Returns False when an observer asked
    to stop early.
    """
    observers = observers or []
    engine = getattr(stepper, "sim", stepper)  # what observers read: the MD engine, also under FIRE
    unit = "iteration" if engine is not stepper else "step"
    stepper.set_step_cap(max_steps)
    # Observers with interval 0 (a progress bar) run after every chunk and do not shorten it.
    step_chunk = min([chunk] + [a.interval for a in observers if a.interval > 0])
    start = time.perf_counter()
    last_call = [-1] * len(observers)
    while True:
        stepper.advance(step_chunk, settle, raise_on_diverge=raise_on_diverge)
        steps = stepper.steps
        running = stepper.running
        p = Progress(
            step=int(steps.max()),
            max_steps=int(max_steps),
            done=int((~running).sum()),
            total=stepper.B,
            elapsed=time.perf_counter() - start,
            label=label,
            steps=steps,
            unit=unit,
        )
        finished = not running.any()
        if interrupts.requested() and not finished:
            raise interrupts.RunInterrupted({"sim": stepper.checkpoint()})
        for k, a in enumerate(observers):
            due = p.step // a.interval if a.interval > 0 else p.step
            if due != last_call[k] or finished:
                last_call[k] = due
                if a.observer(engine, p):
                    return False
        if finished:
            return True


__all__ = ["drive"]
