"""Run every bad-input case of vine.testing (tests/test_cli_bad_inputs.py runs the same) and print the Markdown table.

    .venv/bin/python benchmarks/bad_inputs_table.py [--train] > /tmp/table.md

Each row is a real run: the exit code and the exact line the user sees on stderr (paths of
the temporary folder shortened to <tmp>).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import vine.testing as T  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--train", action="store_true", help="also the vine train predict cases")
    ap.add_argument("--only", default="", help="substring of case ids to run")
    args = ap.parse_args()
    from vinedata.synth import synthesize
    from vinedata.testing import write_tiny_dataset

    tmp = Path(tempfile.mkdtemp(prefix="badin-"))
    synth = str(synthesize(tmp / "synth.h5", n_scans=2, seed=0, preset="test"))
    tiny = write_tiny_dataset(tmp / "tiny.h5", n_scans=2)
    inputs = T.build_inputs(tmp / "in", synth, tiny)
    cases = T.CASES + (T.TRAIN_CASES if args.train else [])
    cases = [c for c in cases if args.only in c[0]]
    group = None
    n_bad = 0
    t0 = time.perf_counter()
    for i, case in enumerate(cases):
        cmd = case[0].split(":")[0]
        if cmd != group:
            group = cmd
            print(f"\n### vine {cmd}\n\n| bad input | exit | what the user sees (stderr) | result |\n|---|---|---|---|")
        r = T.run_case(case, inputs, tmp / f"case{i:03d}")
        bad = T.problems(r)
        n_bad += bool(bad)
        line = " / ".join(r["lines"]) if r["lines"] else "(nothing)"
        if r["traceback"]:
            line = "TRACEBACK " + r["traceback"].strip().splitlines()[-1]
        line = line.replace(str(tmp), "<tmp>").replace("|", "\\|")
        print(f"| {case[0].split(': ', 1)[1]} | {r['rc']} | `{line}` | {'; '.join(bad).replace(str(tmp), '<tmp>') or 'ok'} |")
    if not args.only:
        n_bad += failed_writes(inputs, tmp)
        n_bad += interrupts(inputs, tmp)
    print(f"\n{n_bad} case(s) not refused cleanly; {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


def _row(label: str, rc, lines: list[str], verdict: str, tmp: Path) -> str:
    line = " / ".join(lines) if lines else "(nothing)"
    line = line.replace(str(tmp), "<tmp>").replace("|", "\\|")
    return f"| {label} | {rc} | `{line}` | {verdict} |"


def failed_writes(inputs: dict, tmp: Path) -> int:
    """Each FULL_DISK case: an existing output on a full 1 MiB tmpfs, rewritten with --overwrite."""
    import os
    import shutil
    import subprocess

    print("\n### a failed write: the output on a full 1 MiB filesystem (existing file must survive)\n")
    print("| command | exit | what the user sees (stderr, progress bars dropped) | result |\n|---|---|---|---|")
    bad = 0
    for cid, argv, name in T.FULL_DISK:
        mnt = tmp / f"fs-{name}"
        mnt.mkdir()
        if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)]).returncode:
            print(f"| {cid} | - | (cannot mount a tmpfs here) | skipped |")
            continue
        try:
            out = mnt / name
            out.write_bytes(b"the previous result\n")
            T.fill(mnt, 8 << 10 if name.endswith(".h5") else 0)
            r = T.run_case((cid, argv, "{out}", []), {**inputs, "out": str(out)}, mnt / "work")
            lines = [ln for ln in r["lines"] if not T.is_progress_bar(ln)]
            ok = (r["traceback"] is None and r["rc"] not in (0, None) and len(lines) == 1
                  and str(out) in lines[0] and out.read_bytes() == b"the previous result\n"
                  and sorted(os.listdir(mnt)) == sorted(["filler", name, "work"]))
            bad += not ok
            verdict = "ok: old file byte-identical, no temporary left" if ok else \
                f"NOT OK: {r['traceback'] or sorted(os.listdir(mnt))}"
            print(_row(cid, r["rc"], lines, verdict, tmp).replace(str(mnt), "<fs>"))
        finally:
            subprocess.run(["umount", str(mnt)])
            shutil.rmtree(mnt, ignore_errors=True)
    return bad


def interrupts(inputs: dict, tmp: Path) -> int:
    """SIGINT / SIGKILL mid-write (subprocesses), then what is left in the output folder."""
    import os
    import signal

    print("\n### an interrupted run (signal sent once the temporary output holds data)\n")
    print("| command | signal | exit | what the user sees (stderr, progress bars dropped) | left in the folder |\n|---|---|---|---|---|")
    bad = 0
    for cid, argv, name in T.INTERRUPTS:
        for sig in (signal.SIGINT, signal.SIGKILL):
            d = tmp / f"int-{name}-{sig.name}"
            d.mkdir()
            rc, err = T.run_until_part([a.format(out=d / name, **inputs) for a in argv], d, sig)
            lines = [ln for ln in T.stderr_lines(err) if not T.is_progress_bar(ln)]
            left = sorted(os.listdir(d))
            if sig == signal.SIGKILL:  # the next write to that output removes the orphan
                T.run_vine(["data", "synth", "--preset", "test", "--scans", "1", str(d / name)])
                after = sorted(os.listdir(d))
                left_s = f"{', '.join(left) or 'nothing'}; after the next run: {', '.join(after)}"
                bad += after != [name] or (d / name).exists() is False
            else:
                left_s = ", ".join(left) or "nothing"
                bad += rc != 130 or bool(left) or len(lines) != 1
            line = " / ".join(lines).replace(str(tmp), "<tmp>") or "(nothing: killed)"
            print(f"| {cid} | {sig.name} | {rc} | `{line}` | {left_s.replace(str(tmp), '<tmp>')} |")
    return bad


if __name__ == "__main__":
    sys.exit(main())
