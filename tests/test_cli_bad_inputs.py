"""Every `vine` command on the bad inputs users produce: one clear line, non-zero exit, no damage.

Each case runs `vine.cli.main(argv)` in-process and asserts: exit code non-zero, exactly one
line on stderr, that line names the offending file (or value), no traceback, and every file
the case protects is byte-identical afterwards. `benchmarks/bad_inputs_table.py` runs the
same CASES and writes the table in docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess

import pytest

from vine.testing import (CASES, FULL_DISK, INTERRUPTS, ROOT, TRAIN_CASES, VINE, build_inputs,
                          fill, is_progress_bar, problems, run_case, run_until_part,
                          stderr_lines)


# ----------------------------------------------------------------------------- tests
@pytest.fixture(scope="module")
def inputs(tmp_path_factory, synth_h5, tiny_h5):
    return build_inputs(tmp_path_factory.mktemp("bad"), synth_h5, tiny_h5)


def _case_id(c):
    return c[0].replace(" ", "_")


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_bad_input(case, inputs, tmp_path):
    r = run_case(case, inputs, tmp_path)
    assert not problems(r), (problems(r), r["lines"], r["traceback"])


@pytest.mark.slow
@pytest.mark.parametrize("case", TRAIN_CASES, ids=_case_id)
def test_bad_input_train(case, inputs, tmp_path):
    r = run_case(case, inputs, tmp_path)
    assert not problems(r), (problems(r), r["lines"], r["traceback"])


# ----------------------------------------------------------------------------- interrupted runs
@pytest.mark.parametrize("case", INTERRUPTS, ids=lambda c: c[0].replace(" ", "_"))
def test_sigint_mid_run_leaves_nothing(case, inputs, tmp_path):
    cid, argv, name = case
    out = tmp_path / name
    argv = [a.format(out=out, **inputs) for a in argv]
    rc, err = run_until_part(argv, tmp_path, signal.SIGINT)
    lines = [ln for ln in stderr_lines(err) if not is_progress_bar(ln)]
    assert rc == 130 and len(lines) == 1, err
    assert lines[-1].endswith("interrupted") and "Traceback" not in err, err
    assert sorted(os.listdir(tmp_path)) == [], os.listdir(tmp_path)


def test_sigkill_mid_run_leaves_no_output_and_next_run_cleans_up(inputs, tmp_path):
    out = tmp_path / "s.h5"
    argv = ["data", "synth", "--preset", "test", "--scans", "6", str(out)]
    rc, _ = run_until_part(argv, tmp_path, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    assert not out.exists()
    # The killed run could not remove its temporary file; the next write to the same
    # output removes temporaries whose writer is gone, and succeeds.
    from vine.cli import main

    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        assert main(["data", "synth", "--preset", "test", "--scans", "1", str(out)]) == 0
    assert sorted(os.listdir(tmp_path)) == ["s.h5"]


# ----------------------------------------------------------------------------- failed writes


@pytest.mark.parametrize("case", FULL_DISK, ids=lambda c: c[0].replace(" ", "_"))
def test_full_disk_leaves_existing_output_intact(case, inputs, small_fs):
    cid, argv, name = case
    out = small_fs / name
    out.write_bytes(b"the previous result\n")
    # 8 KiB free: HDF5 writers get their header down and fail inside the scans; the small
    # .npz/.ply/.png writers fit in that, so they get nothing
    fill(small_fs, 8 << 10 if name.endswith(".h5") else 0)
    r = run_case((f"{cid}: full disk", argv, "{out}", []),
                 {**inputs, "out": str(out)}, small_fs / "work")
    assert r["traceback"] is None, r["traceback"]
    lines = [ln for ln in r["lines"] if not is_progress_bar(ln)]
    assert r["rc"] not in (0, None) and len(lines) == 1, r["lines"]
    assert str(out) in lines[0] and "no space left" in lines[0].lower(), r["lines"]
    assert out.read_bytes() == b"the previous result\n"
    assert sorted(os.listdir(small_fs)) == sorted(["filler", name, "work"]), os.listdir(small_fs)


def test_corrupt_ply_is_one_line_on_the_process_stderr(inputs, tmp_path):
    """A whole process: nothing a parser prints on its own (open3d's wrote to file
    descriptor 2, which in-process capture misses) reaches the user besides the one line."""
    r = subprocess.run(VINE + ["skeleton", "run", inputs["corrupt_ply"], str(tmp_path / "o.npz")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert len(r.stderr.splitlines()) == 1, r.stderr
    assert r.stderr.startswith(f"vine skeleton: error: {inputs['corrupt_ply']}: not a readable "
                               "PLY file ("), r.stderr
    assert "Open3D" not in r.stdout and os.listdir(tmp_path) == []
