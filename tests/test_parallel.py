"""map_jobs, the one process pool: order, worker start-up, Ctrl-C, early stop, errors."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from contextlib import closing
from pathlib import Path

import pytest

from vinedata.parallel import map_jobs


def _probe(k: int) -> tuple[int, int, bool, str | None]:
    """k squared, and where and how it ran: pid, SIGINT ignored, the initializer's mark."""
    return (k * k, os.getpid(), signal.getsignal(signal.SIGINT) == signal.SIG_IGN,
            os.environ.get("VINE_TEST_WORKER"))


def _mark(value: str) -> None:
    os.environ["VINE_TEST_WORKER"] = value


def _touch_and_wait(path: str) -> str:
    Path(path).touch()
    time.sleep(0.3)
    return path


def _fail(k: int) -> int:
    if k == 2:
        raise ValueError(f"job {k} failed")
    return k


def test_in_order_in_spawned_workers_that_leave_ctrl_c_to_the_parent():
    inline = list(map_jobs(_probe, range(7), 1, initializer=_mark, initargs=("yes",)))
    assert [r[0] for r in inline] == [k * k for k in range(7)]
    # inline: this process, its own SIGINT handling, no initializer
    assert {r[1] for r in inline} == {os.getpid()} and not any(r[2] or r[3] for r in inline)
    pooled = list(map_jobs(_probe, range(7), 2, initializer=_mark, initargs=("yes",)))
    assert [r[0] for r in pooled] == [k * k for k in range(7)]
    pids = {r[1] for r in pooled}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert all(r[2] for r in pooled) and all(r[3] == "yes" for r in pooled)
    assert mp.active_children() == []


def test_stopping_early_cancels_the_rest_and_leaves_no_worker(tmp_path):
    jobs = [str(tmp_path / f"{k}.done") for k in range(20)]
    with closing(map_jobs(_touch_and_wait, jobs, 2)) as results:
        assert next(results) == jobs[0]
    # running and queued jobs finish; the others never start
    assert len(list(tmp_path.iterdir())) <= 2 * 2 + 1
    assert mp.active_children() == []
    with pytest.raises(ValueError, match="job 2 failed"):
        list(map_jobs(_fail, range(6), 2))
    assert mp.active_children() == []


def _pid_then_sleep(k: int) -> int:
    print(os.getpid(), flush=True)
    time.sleep(60)
    return k


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"  # zombies are gone
    except (OSError, IndexError):
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_workers_exit_when_their_parent_is_killed():
    import subprocess
    import sys

    code = ("import sys; sys.path.insert(0, sys.argv[1]); import test_parallel as t; "
            "from vinedata.parallel import map_jobs; list(map_jobs(t._pid_then_sleep, range(4), 2))")
    proc = subprocess.Popen([sys.executable, "-c", code, str(Path(__file__).parent)],
                            stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(proc.stdout.readline()) for _ in range(2)]  # both workers are busy
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(map(_alive, pids)):
        time.sleep(0.1)
    assert not any(map(_alive, pids))


def test_an_interrupt_python_swallowed_still_stops_the_run():
    from vinedata import parallel

    ran = []
    parallel._STOP.set()  # as the handler of install_interrupt_handlers leaves it
    try:
        with pytest.raises(KeyboardInterrupt):
            for k in map_jobs(ran.append, range(5), 1):
                pass
    finally:
        parallel._STOP.clear()
    assert ran == [0]


def test_an_output_that_appears_during_the_write_is_left_alone(tmp_path):
    """Without --overwrite the finished file is published with a no-replace link: a file
    another writer put there meanwhile survives, and this run fails with one line."""
    from vinedata.atomic import OutputAppeared, atomic_path

    out = tmp_path / "same.h5"
    with pytest.raises(OutputAppeared, match="appeared while this run was writing it"):
        with atomic_path(out) as tmp:
            tmp.write_bytes(b"second writer")
            out.write_bytes(b"first writer")  # the other run finished first
    assert out.read_bytes() == b"first writer"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.h5"]
    with atomic_path(out, overwrite=True) as tmp:  # asked for: replaced
        tmp.write_bytes(b"third")
    assert out.read_bytes() == b"third"


def test_two_synth_runs_on_one_path_the_second_fails(tmp_path):
    """Two `vine data synth same.h5` started side by side: one publishes, the other exits
    non-zero with one line and the published file stays whole and valid."""
    import subprocess
    import sys

    from vinedata.validate import validate

    out = tmp_path / "same.h5"
    cmd = [sys.executable, "-m", "vine.cli", "data", "synth", str(out), "--scans", "2",
           "--preset", "test", "--seed", "{}"]
    procs = [subprocess.Popen([c.format(seed) for c in cmd], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=tmp_path)
             for seed in (1, 2)]
    res = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _ in res)
    assert codes[0] == 0 and codes[1] != 0, res
    err = next(e for rc, e in res if rc != 0)
    lines = [ln for ln in err.splitlines() if ln.strip() and "%" not in ln and "it/s" not in ln
             and "scan/s" not in ln and "s/scan" not in ln]
    # on a loaded machine the second may start only after the first finished: then the
    # check before the work refuses it; either way the first's file is never replaced
    assert len(lines) == 1 and ("appeared while this run was writing it" in lines[0]
                                or "exists; pass --overwrite" in lines[0]), err
    assert validate(out) == []
    import h5py

    winner = (1, 2)[[rc for rc, _ in res].index(0)]
    with h5py.File(out) as f:
        assert all(int(f["scans"][s].attrs["seed"]) == winner for s in f["scans"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.h5"]
