"""Where tasks run: in this process (serial), or on Dask (a LocalCluster by default, a scheduler given)."""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from ..errors import InputError
from . import worker
from .tasks import Task, run_task

INSTALL_HINT = (
    "Dask (dask[distributed]) installed: pip install 'taigran[cluster]' (or pip install 'dask[distributed]'); "
    "--workers 0 runs the sweep in this process without it"
)
RETRIES = 3  # a task that raised is tried this often more; a lost worker's tasks are rescheduled by Dask

POLL_S = 0.05  # how often the wait for tasks looks for a requested stop

Done = Callable[[Task, list[dict] | None, BaseException | None], None]
Stop = Callable[[], bool]


class Stopped(KeyboardInterrupt):
    """A stop was requested (Ctrl-C, SIGTERM) while tasks ran; the tasks not finished were cancelled."""

    def __init__(self):
        super().__init__("interrupted")


def run_serial(tasks: list[Task], root: str, on_done: Done, stop: Stop = lambda: False) -> None:
    """Every task in this process, in order (the --workers 0 fallback, and what tests compare with).

    A stop requested between tasks raises Stopped; one during a task's run stops it at its next chunk
    (the runner's Interrupted)."""
    for task in tasks:
        if stop():
            raise Stopped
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
            # The workers ignore Ctrl-C and SIGTERM (preload .worker): this process owns them and stops the workers.
            cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                               dashboard_address=None, preload=[worker.NAME])  # fmt: skip
            client = distributed.Client(cluster, timeout=timeout)
    except InputError:
        raise
    except (OSError, TimeoutError, ValueError) as exc:
        if cluster is not None:
            cluster.close()
        raise InputError(field, value or "a LocalCluster", f"a reachable Dask scheduler ({exc})") from None
    quieted = None
    try:
        yield client
    except Stopped:
        if cluster is not None:  # our own workers: what Dask logs as it stops busy ones is noise after a Ctrl-C
            quieted = quiet_dask(client)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
        if quieted is not None:
            logging.getLogger("distributed").setLevel(quieted)


def quiet_dask(client) -> int:
    """Dask's log quiet below CRITICAL, here and on the workers; the level it had here.

    Closing a cluster whose workers are in a task logs a warning per cancelled task, a heartbeat
    traceback and "still alive, killing" (the nanny's SIGKILL after its grace time): after a stop
    the user asked for, the one line the sweep prints says what matters.
    """
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL)
    with contextlib.suppress(Exception):  # a worker that cannot be reached is stopped all the same
        client.run(_quiet_here, wait=False)  # on each worker's event loop, even mid-task; not waited for
    return level


async def _quiet_here() -> None:  # a coroutine: client.run does not wait for it (wait=False)
    logging.getLogger("distributed").setLevel(logging.CRITICAL)


def worker_pids(client) -> dict[str, int]:
    """worker address -> pid (printed at the start: a worker can be watched or stopped by it)."""
    return client.run(os.getpid)


def run_dask(client, tasks: list[Task], root: str, on_done: Done, retries: int = RETRIES,
             stop: Stop = lambda: False) -> None:  # fmt: skip
    """Submit every task (retried ``retries`` times; a lost worker's tasks go to another), collect as they end.

    ``stop`` is polled while waiting: when it says so, the tasks that ended are still collected, the
    others are cancelled, and Stopped is raised (closing the cluster stops what the workers run).
    """
    distributed = require_dask()
    futures = {
        client.submit(run_task, task, root, 1, key=task.key, retries=retries, pure=False): task for task in tasks
    }
    pending = distributed.as_completed(futures)
    while not pending.is_empty():
        ready = pending.next_batch(block=False)
        for future in ready:
            collect(future, futures[future], on_done)
        if stop():
            client.cancel([f for f in futures if not f.done()], force=True)
            raise Stopped
        if not ready:
            time.sleep(POLL_S)  # not a blocking wait: the main thread must see a stop request soon


def collect(future, task: Task, on_done: Done) -> None:
    """One ended task's rows (or its error, after every try) to ``on_done``; the future let go."""
    try:
        rows = future.result()
    except Exception as exc:  # noqa: BLE001 - a task that failed every try: recorded, the others go on
        on_done(task, None, exc)
    else:
        on_done(task, rows, None)
    future.release()
