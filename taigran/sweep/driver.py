"""A sweep end to end: points, the folder ROOT, what is done already, tasks, sweep.csv, progress."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .. import interrupts, io
from ..errors import InputError
from . import backends, table
from .points import Point, SweepSpec, build_points
from .tasks import batch_size, check_worker_cache, make_tasks, read_complete, status_of

TABLE = "sweep.csv"
SUMMARY = "summary.csv"
DEFINITION = "sweep.json"


@dataclass
class SweepOutcome:
    """What a sweep did: points in all, already complete, run now, failed (id -> why)."""

    root: Path
    points: int
    skipped: int
    ran: int
    failed: dict[str, str] = field(default_factory=dict)
    diverged: list[str] = field(default_factory=list)  # points with a diverged system (complete, numbers null)
    wall_s: float = 0.0
    summary: list[dict] = field(default_factory=list)


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped the sweep: ``complete`` of its ``points`` are complete in ``root``
    (their folders and sweep.csv rows kept); the same sweep again runs only the rest."""

    def __init__(self, root: Path, complete: int, points: int):
        super().__init__("interrupted")
        self.root, self.complete, self.points = root, complete, points


class Progress:
    """One line per finished task on stderr: points done of all, tasks, elapsed, time left."""

    def __init__(self, total: int, skipped: int, tasks: int, quiet: bool):
        self.total, self.done, self.tasks, self.finished = total, skipped, tasks, 0
        self.skipped, self.quiet, self.start = skipped, quiet, time.perf_counter()

    def advance(self, points: int) -> None:
        self.done += points
        self.finished += 1
        if self.quiet:
            return
        elapsed = time.perf_counter() - self.start
        ran = self.done - self.skipped
        left = (self.total - self.done) * elapsed / ran if ran else 0.0
        print(f"sweep: {self.done:,}/{self.total:,} points ({self.finished}/{self.tasks} tasks), {elapsed:.0f} s"
              f"{f', ~{left:.0f} s left' if self.done < self.total else ''}", file=sys.stderr, flush=True)  # fmt: skip


def say(text: str, quiet: bool) -> None:
    if not quiet:
        print(f"sweep: {text}", file=sys.stderr, flush=True)


def folder_of(spec: SweepSpec, root: str | Path | None) -> Path:
    return Path(root or spec.out or f"runs/sweep-{Path(spec.scene).stem}")


def write_definition(path: Path, spec: SweepSpec, points: list[Point]) -> None:
    """ROOT, made, with sweep.json (the spec and every point's id and parameters) written in it."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        definition = {"spec": {k: v for k, v in asdict(spec).items() if k != "base"},
                      "points": [{"id": p.id, "params": p.params} for p in points]}  # fmt: skip
        io.atomic_write_text(path / DEFINITION, json.dumps(io._clean(definition), indent=1) + "\n")
    except OSError as exc:
        raise InputError("--out", str(path), f"a folder the sweep can write ({exc.strerror or exc})") from None


def complete_rows(points: list[Point], path: Path) -> dict[str, dict]:
    """id -> sweep.csv row of every point whose folder already holds complete results."""
    rows = {}
    for p in points:
        done = read_complete(path / p.id, p.id)
        if done is not None:
            rows[p.id] = table.row(p, status_of(done), done)
    return rows


def run_sweep(
    spec: SweepSpec,
    root: str | Path | None = None,
    workers: int = 2,
    scheduler: str | None = None,
    scheduler_file: str | None = None,
    timeout: float = 10.0,
    quiet: bool = False,
    limit: int | None = None,
) -> SweepOutcome:
    """Run the points not complete yet; on Dask (``workers`` > 0 or a scheduler) or in this process.

    ``limit``: only the first ``limit`` points (a slice, to time a long sweep). Points whose folder
    holds a complete results.json are skipped (a diverged point's too); sweep.csv is rewritten
    (atomically) as tasks finish. Ctrl-C or SIGTERM (in the main thread) stops it: the tasks are
    cancelled, the workers stopped, and SweepInterrupted (a KeyboardInterrupt) says how many points
    are complete.
    """
    start = time.perf_counter()
    # This process owns Ctrl-C and SIGTERM for the whole sweep (also where it was started with SIGINT
    # ignored, as a background job of a script is): they only request a stop, looked for between
    # steps and while waiting for tasks; then the workers are stopped and what finished is kept.
    with interrupts.deferred():
        points = build_points(spec)  # every point validated: an InputError here is before any work
        if not points:
            raise InputError("--grid", spec.grid, "a grid with at least one point")
        points = points[:limit] if limit is not None else points
        path = folder_of(spec, root)
        rows = complete_rows(points, path)
        distributed = bool(workers > 0 or scheduler or scheduler_file) and len(rows) < len(points)
        local = distributed and not (scheduler or scheduler_file)
        if local:
            check_worker_cache()  # a folder the workers cannot use: exit 2 before any of them starts
        try:
            with contextlib.ExitStack() as stack:  # closed (the workers stopped) within the deferral
                client = None
                if interrupts.requested():
                    raise backends.Stopped
                if distributed:  # reached (or started) before anything is written: an unreachable one is exit 2
                    n_workers = workers if local else 0
                    try:
                        client = stack.enter_context(backends.dask_client(n_workers, scheduler, scheduler_file,
                                                                          timeout))  # fmt: skip
                    except Exception:
                        if interrupts.requested():  # a worker the signal reached as it started: the stop's doing
                            raise backends.Stopped from None
                        raise
                if interrupts.requested():  # a stop while the cluster started
                    raise backends.Stopped
                write_definition(path, spec, points)
                outcome = _run_points(spec, points, path, rows, client, max(workers, 1), quiet, interrupts.requested)
        except KeyboardInterrupt:  # Stopped, or the runner's Interrupted of a point run here
            raise SweepInterrupted(path, kept_after_stop(points, path, rows), len(points)) from None
    outcome.wall_s = time.perf_counter() - start
    return outcome


def kept_after_stop(points: list[Point], path: Path, rows: dict[str, dict]) -> int:
    """How many points are complete after a stop; sweep.csv rewritten with them.

    ``rows`` has the tasks collected before the stop; the folders of the others are read too: a
    task cut short (or not collected yet) may have finished some of its points.
    """
    for p in points:
        if p.id not in rows:
            done = read_complete(path / p.id, p.id)
            if done is not None:
                rows[p.id] = table.row(p, status_of(done), done)
    if rows and path.is_dir():
        with contextlib.suppress(OSError):  # the count is what matters here; a rerun writes the table again
            table.write_table(path / TABLE, points, rows)
    return len(rows)


def _run_points(
    spec: SweepSpec,
    points: list[Point],
    path: Path,
    rows: dict[str, dict],
    client,
    workers: int,
    quiet: bool,
    stop: backends.Stop,
) -> SweepOutcome:
    """Run the points without a row (complete ones have one) in tasks, on ``client`` or here; write sweep.csv."""
    todo = [p for p in points if p.id not in rows]
    if client is not None:
        workers = max(len(client.scheduler_info()["workers"]), 1)
    tasks = make_tasks(todo, spec.batch or batch_size(len(todo), workers))
    outcome = SweepOutcome(path, len(points), len(rows), 0)
    by_id = {p.id: p for p in points}
    progress = Progress(len(points), len(rows), len(tasks), quiet)

    def on_done(task, results, error) -> None:
        if error is not None:
            for p in task.points:
                outcome.failed[p.id] = f"{type(error).__name__}: {error}"
            say(f"task {task.key} failed after its retries ({type(error).__name__}: {error})", quiet)
        for r in results or []:
            rows[r["id"]] = table.row(by_id[r["id"]], r["status"], r["results"])
            outcome.ran += 1
        table.write_table(path / TABLE, points, rows)
        progress.advance(len(task.points))

    table.write_table(path / TABLE, points, rows)
    say(f"{len(points):,} points in {path}/, {len(rows):,} complete already; {len(todo):,} to run in "
        f"{len(tasks)} tasks", quiet)  # fmt: skip
    if tasks and client is not None:
        pids = backends.worker_pids(client)
        say(f"{len(pids)} Dask workers (pids {', '.join(str(v) for v in pids.values())})", quiet)
        # absolute: a worker's working folder may not be this one (on a cluster ROOT must be shared)
        backends.run_dask(client, tasks, str(path.resolve()), on_done, stop=stop)
    elif tasks:
        backends.run_serial(tasks, str(path), on_done, stop)
    outcome.diverged = [p.id for p in points if rows.get(p.id, {}).get("status") == "diverged"]
    outcome.summary = table.summary_per_c(points, rows)
    if outcome.summary:
        table.write_summary(path / SUMMARY, outcome.summary)
    return outcome
