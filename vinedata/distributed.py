"""Per-scan work on a Dask cluster: one task per shard of the scans, one merge at the end.

`run_sharded` splits a run's scans into N shards and submits one `dask.distributed` task per
shard; each task runs the command's own per-scan code for its scans and writes its own shard
file (`vinedata.shards`), atomically, into a folder beside the output (OUT.h5.shards/). When
every shard is written, `vinedata.shards.merge_shards` joins them into the output and the
folder is removed. HDF5 allows one writer per file, so nothing is ever written to one file
from two processes: each shard has its writer, the merge has one.

What this gives, with no coordination of our own:
- resume: a shard whose file exists (complete, since it was renamed into place) and records
  this run's fingerprint is not redone, so a run stopped half-way starts where it stopped;
- a worker that dies is replaced and its task rescheduled by the Dask scheduler (up to its
  `distributed.scheduler.allowed-failures`), and a task that raises is retried `retries`
  times; a killed worker leaves at most a temporary `.part` file, never a half shard;
- bad input (a VineError) fails the same way on every try: it is sent back, not raised in
  the worker, so it is not retried, and the run stops with its one line.

The scheduler is `local` (a LocalCluster of `workers` processes, one thread each, started and
closed here) or the address of a running one (tcp://host:8786); the workers of a remote
cluster must see the inputs and the output folder at the same paths (a shared filesystem).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from vinedata.errors import VineError
from vinedata.shards import merge_shards, read_shard, shard_name, shard_record

LOCAL = "local"
# seconds to reach a remote scheduler: a wrong address should fail in one line, not hang
CONNECT_TIMEOUT_S = 10
# a task that raised (a transient I/O error on a shared filesystem) runs again this many times
RETRIES = 1
TRIM = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"


@dataclass(frozen=True)
class ShardTask:
    """One shard of a run: what a task writes, and where."""

    index: int
    count: int
    scans: tuple[str, ...]  # this shard's scans
    run_scans: tuple[str, ...]  # the whole run's
    key: str  # fingerprint of the run's inputs and parameters
    path: str  # the shard file to write

    def record(self) -> dict:
        """The shard record the task's writer stores in the file's root params."""
        return shard_record(self.index, self.count, self.run_scans, self.key)


@dataclass(frozen=True)
class ShardedRun:
    """What `run_sharded` did: the merged output, each shard's stored report, what was resumed."""

    out: Path
    reports: list  # per shard, in order: the report its writer stored (None where none)
    resumed: list[int]  # shards found complete and not redone
    shards: int


def check_options(scheduler: str | None, shards: int | None, keep_shards: bool = False) -> None:
    """Refuse `--shards` or `--keep-shards` without `--scheduler` before any work (the one
    check of the Dask options)."""
    for given, name in ((shards is not None, "--shards"), (keep_shards, "--keep-shards")):
        if given and scheduler is None:
            raise VineError(f"{name} needs --scheduler (local, or a scheduler's address)")
    if shards is not None and (isinstance(shards, bool) or not isinstance(shards, int)
                               or shards < 1):
        raise VineError(f"--shards must be >= 1, got {shards}")


def split_scans(scans: Sequence[str], n: int) -> list[list[str]]:
    """`scans` in `n` contiguous shards whose sizes differ by at most one."""
    q, r = divmod(len(scans), n)
    out, start = [], 0
    for i in range(n):
        stop = start + q + (i < r)
        out.append(list(scans[start:stop]))
        start = stop
    return out


def shard_folder(out: str | os.PathLike) -> Path:
    """Where the shard files of `out` are written: beside it, OUT.h5.shards/."""
    out = Path(out)
    return out.with_name(out.name + ".shards")


def run_key(describe: dict, scans: Sequence[str], count: int) -> str:
    """Fingerprint of a run: its inputs' checksums and parameters, scan list, shard count."""
    from vinedata.format import encode_json

    text = encode_json({"describe": describe, "scans": list(scans), "count": count})
    return hashlib.sha256(text.encode()).hexdigest()


def plan_shards(out: str | os.PathLike, scans: Sequence[str], shards: int | None,
                describe: dict) -> list[ShardTask]:
    """The shard tasks of a run; `shards` None: one per scan (more than the scans: as many)."""
    check_options(LOCAL, shards)
    n = len(scans) if shards is None else min(shards, len(scans))
    key = run_key(describe, scans, n)
    folder = shard_folder(out)
    return [ShardTask(i, n, tuple(part), tuple(scans), key, str(folder / shard_name(i, n)))
            for i, part in enumerate(split_scans(scans, n))]


def shard_done(task: ShardTask) -> bool:
    """Whether the task's shard file exists and holds what this run would write there."""
    if not os.path.exists(task.path):
        return False
    try:
        s = read_shard(task.path)
    except VineError:
        return False  # an unreadable or foreign file is written again
    return (s.index, s.count, s.key, s.scans) == (task.index, task.count, task.key,
                                                   tuple(sorted(task.scans)))


def _run_task(fn: Callable[[ShardTask], Any], task: ShardTask) -> None:
    """What a Dask worker runs for one shard (through `map_dask`)."""
    if not shard_done(task):  # done: a retry of a try that published its file, then died
        fn(task)


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Keep Dask's own log records (its reconnect attempts print tracebacks) off the user's
    terminal: every failure that stops a run reaches the caller as one VineError."""
    import importlib

    importlib.import_module("distributed")  # sets up its loggers, some with levels of their own
    logs = [logging.getLogger(name) for name in list(logging.root.manager.loggerDict)
            if name == "distributed" or name.startswith("distributed.")]
    levels = [log.level for log in logs]
    for log in logs:
        log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for log, level in zip(logs, levels):
            log.setLevel(level)


@contextlib.contextmanager
def connect(scheduler: str, workers: int = 1) -> Iterator[Any]:
    """A `dask.distributed.Client` of `scheduler` ("local" or an address), closed after."""
    with _quiet_dask():
        with _connect(scheduler, workers) as client:
            yield client


@contextlib.contextmanager
def _connect(scheduler: str, workers: int) -> Iterator[Any]:
    from dask.distributed import Client, LocalCluster

    from vinedata.parallel import check_workers

    if scheduler == LOCAL:
        import dask

        check_workers(workers)
        # processes: the per-scan code holds the GIL (numpy, open3d); one thread each, as
        # in the process pool; its web server on a free local port (8787 may be taken).
        # Dask starts workers with MALLOC_TRIM_THRESHOLD_=65536 (memory back to the OS at
        # once), which made the skeletonizer ~30% slower per scan than in the process pool:
        # unset, the workers' allocator behaves as the pool's does.
        with dask.config.set({TRIM: None}), \
                LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                             dashboard_address="127.0.0.1:0",
                             silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
            yield client
        return
    if not scheduler or scheduler.startswith("-"):
        raise VineError(f"--scheduler {scheduler!r}: expected 'local' or an address like "
                        "tcp://host:8786")
    try:
        client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
    except ValueError as e:
        raise VineError(f"--scheduler {scheduler}: not a scheduler address ({e}); expected "
                        "'local' or an address like tcp://host:8786") from None
    except (OSError, TimeoutError):
        raise VineError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                        f"{CONNECT_TIMEOUT_S} s (is 'dask scheduler' running there, and the "
                        "port open?)") from None
    with client:
        yield client


def run_sharded(fn: Callable[[ShardTask], Any], scans: Sequence[str], out: str | os.PathLike, *,
                scheduler: str, describe: dict, shards: int | None = None, workers: int = 1,
                overwrite: bool = False, retries: int = RETRIES, progress: bool = True,
                desc: str = "shards", keep_shards: bool = False) -> ShardedRun:
    """Run `fn(task)` for each shard on Dask, then merge the shard files into `out` (and
    remove them, unless `keep_shards`).

    `fn` must be picklable (a module-level function, or a functools.partial of one) and
    write `task.path` atomically with `task.record()` under "shard" in its root params
    (`vinedata.shards.SHARD`), reading its inputs by absolute paths; `describe` names the
    run's inputs (their checksums) and parameters, so shards of another run are never taken
    for this one's.
    """
    from vinedata.atomic import check_writable

    if not scans:
        raise VineError("no scans selected")
    out = check_writable(out, overwrite)
    # a worker elsewhere, or in another folder, finds only absolute paths
    tasks = plan_shards(out.absolute(), list(scans), shards, describe)
    folder = Path(tasks[0].path).parent
    if folder.exists() and not folder.is_dir():
        raise VineError(f"{folder}: exists and is not a folder (the shard folder of {out})")
    folder.mkdir(exist_ok=True)
    try:
        resumed = _run_tasks(fn, tasks, scheduler, workers, retries, progress, desc)
    except BaseException:
        with contextlib.suppress(OSError):  # a failed run's finished shards stay, for resume
            folder.rmdir()
        raise
    paths = [Path(t.path) for t in tasks]
    reports = [read_shard(p).report for p in paths]
    merge_shards(out, paths, overwrite=overwrite, progress=progress)
    if keep_shards:
        return ShardedRun(out, reports, resumed, len(tasks))
    # this run's shards, and those of an earlier run of the same output with another count
    for p in {*paths, *folder.glob("shard-[0-9]*-of-[0-9]*.h5")}:
        p.unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # left where it holds files not ours
        folder.rmdir()
    return ShardedRun(out, reports, resumed, len(tasks))


def _run_tasks(fn: Callable[[ShardTask], Any], tasks: list[ShardTask], scheduler: str,
               workers: int, retries: int, progress: bool, desc: str) -> list[int]:
    """Submit the tasks whose shard is not done yet and wait for all; the resumed indices."""
    from functools import partial

    from vinedata.progress import progress as bar

    resumed = [t.index for t in tasks if shard_done(t)]
    todo = [t for t in tasks if t.index not in set(resumed)]
    if not todo:
        return resumed
    resume = (f"the finished shards are kept in {Path(todo[0].path).parent}: run the same "
              "command again to resume")
    with bar(total=len(tasks), initial=len(resumed), desc=desc, unit="shard",
             disable=not progress) as it:
        for _ in map_dask(partial(_run_task, fn), todo, scheduler, workers, retries,
                          name="shard", describe=lambda t: t.path, resume=resume):
            it.update()
    return resumed


def _call(fn: Callable[[Any], Any], job: Any) -> tuple[str, Any]:
    """What a Dask worker runs for one job of `map_dask`: bad input comes back, not raised
    (a VineError would fail the same way on every retry)."""
    try:
        return "ok", fn(job)
    except VineError as e:
        return "error", str(e)


def map_dask(fn: Callable[[Any], Any], jobs: Sequence[Any], scheduler: str, workers: int = 1,
             retries: int = RETRIES, name: str = "job",
             describe: Callable[[Any], str] = str, ordered: bool = False,
             resume: str = "run the same command again to resume") -> Iterator[Any]:
    """`fn(job)` for each job as one Dask task each, yielded in the order they finish (in
    the jobs' order with `ordered`, as `vinedata.parallel.map_jobs` yields).

    For per-scan work whose tasks write files of their own atomically (the conversion's
    staging files): a worker that dies is replaced and its task rerun by the scheduler, a
    task that raises is retried `retries` times, a VineError stops the run with its line;
    `resume` ends the line of a run that stops for a dead worker or a lost scheduler.
    `fn` and the jobs must be picklable and name their files by absolute paths.
    """
    if not jobs:
        return
    with connect(scheduler, workers) as client:
        from concurrent.futures import CancelledError

        from dask.distributed import as_completed
        from distributed.comm.core import CommClosedError
        from distributed.scheduler import KilledWorker

        run = uuid.uuid4().hex[:8]
        futures = {client.submit(_call, fn, job, retries=retries, pure=False,
                                 key=f"vine-{run}-{name}-{i}"): job for i, job in enumerate(jobs)}
        try:
            for fut in (list(futures) if ordered else as_completed(futures)):
                try:
                    status, value = fut.result()
                except KilledWorker:
                    raise VineError(f"{describe(futures[fut])}: every worker that ran this "
                                    f"{name} died (out of memory?); {resume}") from None
                except (CancelledError, CommClosedError):
                    raise VineError(f"--scheduler {scheduler}: lost the connection to the Dask "
                                    f"scheduler; {resume}") from None
                if status == "error":
                    raise VineError(value)
                yield value
        finally:
            with contextlib.suppress(Exception):  # a scheduler gone takes no cancel
                client.cancel(list(futures))


__all__ = ["CONNECT_TIMEOUT_S", "LOCAL", "RETRIES", "ShardTask", "ShardedRun", "check_options",
           "connect", "map_dask", "plan_shards", "run_key", "run_sharded", "shard_done",
           "shard_folder", "split_scans"]
