"""A Dask worker preload for the sweep's own LocalCluster: the worker ignores Ctrl-C and SIGTERM.

A Ctrl-C at the terminal goes to the whole process group: without this each worker process would
raise KeyboardInterrupt in its event loop (a traceback each) and its nanny restart it while the
sweep shuts down. The sweep's process owns the signals (taigran.sweep.driver): it cancels the
tasks and closes the cluster, whose nannies stop the workers (SIGKILL after a grace time). A worker
still exits when that process dies (Dask watches its parent), and SIGKILL by its pid still stops it.
"""

from __future__ import annotations

import signal
import threading

NAME = __name__  # what LocalCluster(preload=[...]) is given


def dask_setup(worker=None) -> None:
    """Run by Dask as the worker starts, in the worker process's main thread (its event loop)."""
    if threading.current_thread() is not threading.main_thread():
        return  # signal dispositions can be set only there; a thread of some other host: leave it
    for name in ("SIGINT", "SIGTERM"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
