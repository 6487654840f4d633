"""Per-scan work over a process pool: the one place that decides how workers start.

Workers are spawned, never forked: open HDF5 handles and the OpenMP threads of open3d,
OpenCV and torch do not survive a fork safely (a forked child can wait forever on a lock
held by a thread it lacks). They ignore SIGINT: the parent owns the output file, so it
alone handles Ctrl-C (and the terminal sends SIGINT to every process of the group). They
exit when the parent dies without shutting the pool down (SIGKILL, the OOM killer).

A command whose run must stop cleanly on Ctrl-C or SIGTERM calls
`install_interrupt_handlers()` first; `map_jobs` then stops at the next result even when
the interrupt struck where Python swallows it.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections import deque
from typing import Callable, Iterator, Sequence, TypeVar

J = TypeVar("J")
R = TypeVar("R")


_STOP = threading.Event()


def _on_signal(signum, frame):  # noqa: ARG001
    _STOP.set()
    raise KeyboardInterrupt


def install_interrupt_handlers() -> None:
    """Ctrl-C and SIGTERM raise KeyboardInterrupt in this process, and are not lost.

    A KeyboardInterrupt raised while Python runs a weakref or __del__ callback (h5py frees
    objects that way) is swallowed ("Exception ignored in ..."), so the handler also sets
    a flag that `check_stop` and `map_jobs` look at.
    """
    _STOP.clear()
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    # ...and that swallowed interrupt must not print its traceback on the user's terminal.
    if getattr(sys.unraisablehook, "__name__", "") != "_quiet_interrupts":
        default = sys.unraisablehook

        def _quiet_interrupts(u):
            if not isinstance(u.exc_value, KeyboardInterrupt):
                default(u)
        sys.unraisablehook = _quiet_interrupts


def check_stop() -> None:
    """Raise KeyboardInterrupt if an interrupt arrived since `install_interrupt_handlers`."""
    if _STOP.is_set():
        raise KeyboardInterrupt


def check_workers(workers: int) -> int:
    """Refuse a pool size below 1 before any work (the one `--workers` check)."""
    from vinedata.errors import VineError

    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise VineError(f"--workers must be >= 1, got {workers}")
    return workers


def _exit_with_parent(parent: int) -> None:
    import time

    # a worker whose parent was killed would otherwise wait for work forever
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _start_worker(parent: int, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    if initializer is not None:
        initializer(*initargs)


def map_jobs(fn: Callable[[J], R], jobs: Sequence[J], workers: int, *,
             initializer: Callable[..., None] | None = None, initargs: tuple = ()
             ) -> Iterator[R]:
    """Yield fn(job) for each job, in order, from `workers` processes (inline for one).

    `fn` and `initializer` must be module-level functions (spawned workers import them);
    `initializer(*initargs)` runs once in each worker process, never inline. At most two
    jobs per worker are handed out ahead of the one being yielded, so results of a slow
    consumer do not pile up in memory. Closing the generator early (an exception in the
    consumer, `contextlib.closing`) cancels the jobs not started and waits for the running
    ones, so no worker outlives the call.
    """
    jobs = list(jobs)
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            result = fn(job)
            check_stop()
            yield result
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    n = min(workers, len(jobs))
    pool = ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"),
                               initializer=_start_worker,
                               initargs=(os.getpid(), initializer, initargs))
    try:
        todo = iter(jobs)
        pending = deque(pool.submit(fn, job) for _, job in zip(range(2 * n), todo))
        while pending:
            result = pending.popleft().result()
            check_stop()
            for job in todo:  # keep the workers busy while the consumer has this result
                pending.append(pool.submit(fn, job))
                break
            yield result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


__all__ = ["map_jobs", "install_interrupt_handlers", "check_stop", "check_workers"]
