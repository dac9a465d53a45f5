"""Where tasks run: in this process (serial), or on Dask (a LocalCluster by default, a scheduler given)."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from ..errors import InputError
from .tasks import Task, run_task

INSTALL_HINT = (
    "Dask (dask[distributed]) installed: pip install 'taigran[cluster]' (or pip install 'dask[distributed]'); "
    "--workers 0 runs the sweep in this process without it"
)
RETRIES = 3  # a task that raised is tried this often more; a lost worker's tasks are rescheduled by Dask

Done = Callable[[Task, list[dict] | None, BaseException | None], None]


def run_serial(tasks: list[Task], root: str, on_done: Done) -> None:
    """Every task in this process, in order (the --workers 0 fallback, and what tests compare with)."""
    for task in tasks:
        on_done(task, run_task(task, root), None)


def require_dask():
    """distributed, or an InputError with the install hint (exit 2, before any work)."""
    try:
        import distributed
    except ImportError:
        raise InputError("--workers", "a Dask cluster", INSTALL_HINT) from None
    return distributed


@contextmanager
def dask_client(workers: int, scheduler: str | None, scheduler_file: str | None, timeout: float) -> Iterator:
    """A Client of the given scheduler, or of a new LocalCluster of ``workers`` processes, one thread each.

    An unreachable scheduler is an InputError (exit 2) raised here, before any task is submitted.
    """
    distributed = require_dask()
    cluster = None
    field, value = ("--scheduler-file", scheduler_file) if scheduler_file else ("--scheduler", scheduler)
    try:
        if scheduler or scheduler_file:
            if scheduler_file and not os.path.isfile(scheduler_file):
                raise InputError(field, value, "a scheduler file written by a running Dask scheduler (no such file)")
            client = distributed.Client(address=scheduler, scheduler_file=scheduler_file, timeout=timeout)
        else:
            # processes, one thread each: Taichi holds one runtime per process, and each worker runs one
            # batch on one core. No dashboard: it needs bokeh and a free port.
            cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                               dashboard_address=None)  # fmt: skip
            client = distributed.Client(cluster, timeout=timeout)
    except InputError:
        raise
    except (OSError, TimeoutError, ValueError) as exc:
        if cluster is not None:
            cluster.close()
        raise InputError(field, value or "a LocalCluster", f"a reachable Dask scheduler ({exc})") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def worker_pids(client) -> dict[str, int]:
    """worker address -> pid (printed at the start: a worker can be watched or stopped by it)."""
    return client.run(os.getpid)


def run_dask(client, tasks: list[Task], root: str, on_done: Done, retries: int = RETRIES) -> None:
    """Submit every task (retried ``retries`` times; a lost worker's tasks go to another), collect as they end."""
    distributed = require_dask()
    futures = {
        client.submit(run_task, task, root, 1, key=task.key, retries=retries, pure=False): task for task in tasks
    }
    for future in distributed.as_completed(futures):
        task = futures[future]
        try:
            rows = future.result()
        except Exception as exc:  # noqa: BLE001 - a task that failed every try: recorded, the others go on
            on_done(task, None, exc)
        else:
            on_done(task, rows, None)
        future.release()
