"""Benchmark of `vine skeleton batch` on Dask against the process pool, measured side by side.

Makes 24 scans (`--preset`, `test` by default; `small` is the project's default size) and their clouds (`vine data synth`, `vine data clouds
--labels truth --no-icp --pixel-step P`, P = 1 by default: full clouds, so that a scan's
skeleton takes a good part of a second) in a temporary folder, then times, alternating,
`repeats` times each, the whole command (process start, cluster start, merge included):

    pool-1   vine skeleton batch C OUT --workers 1                      (the plain path)
    pool-2   vine skeleton batch C OUT --workers 2
    dask-1   vine skeleton batch C OUT --scheduler local --workers 1 [--shards N]
    dask-2   vine skeleton batch C OUT --scheduler local --workers 2 [--shards N]

and prints the median wall seconds, the speed-ups dask-2/dask-1 and pool-1/dask-2, and
whether every output equals pool-1's scan by scan (`vinedata.shards.scan_differences`).

    .venv/bin/python benchmarks/bench_dask.py [--scans 24] [--repeats 1] [--shards N]
        [--pixel-step P] [--preset test|small] [--json OUT]

The machine may be shared with other jobs: run it on a quiet machine for numbers to quote.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
VINE = [sys.executable, "-m", "vine.cli"]


def vine(*argv: str, cwd: Path) -> float:
    """Wall seconds of one `vine` command (it must succeed)."""
    t = time.perf_counter()
    r = subprocess.run(VINE + list(argv), cwd=cwd, capture_output=True, text=True,
                       env={**os.environ, "VINE_PROGRESS": "0"})
    if r.returncode != 0:
        raise SystemExit(f"vine {' '.join(argv)} failed:\n{r.stderr[-3000:]}")
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--shards", type=int, default=None,
                    help="--shards of the Dask runs (default: the command's, one per scan)")
    ap.add_argument("--pixel-step", type=int, default=1,
                    help="vine data clouds --pixel-step of the inputs (2: quarter clouds)")
    ap.add_argument("--preset", default="test", choices=["test", "small"],
                    help="synth preset of the scans (small: the default size, ~10x the points)")
    ap.add_argument("--json", metavar="OUT", help="also write the results as JSON")
    a = ap.parse_args()

    from vinedata.shards import scan_differences

    runs = {"pool-1": ["--workers", "1"], "pool-2": ["--workers", "2"],
            "dask-1": ["--scheduler", "local", "--workers", "1"],
            "dask-2": ["--scheduler", "local", "--workers", "2"]}
    if a.shards is not None:
        for k in ("dask-1", "dask-2"):
            runs[k] += ["--shards", str(a.shards)]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t = vine("data", "synth", "s.h5", "--scans", str(a.scans), "--preset", a.preset,
                 "--workers", "2", cwd=d)
        t += vine("data", "clouds", "s.h5", "c.h5", "--labels", "truth", "--no-icp",
                  "--pixel-step", str(a.pixel_step), "--workers", "2", cwd=d)
        print(f"inputs: {a.scans} {a.preset}-preset scans and their clouds (pixel step "
              f"{a.pixel_step}) made in {t:.0f} s; "
              f"{os.cpu_count()} CPUs", file=sys.stderr)
        walls: dict[str, list[float]] = {k: [] for k in runs}
        same: dict[str, bool] = {}
        for i in range(a.repeats):
            for name, argv in runs.items():
                out = f"{name}-{i}.h5"
                walls[name].append(vine("skeleton", "batch", "c.h5", out, *argv, cwd=d))
                if name != "pool-1":
                    diff = scan_differences(d / f"pool-1-{i}.h5", d / out)
                    same[name] = same.get(name, True) and not diff
                    if diff:
                        print(f"{name}: {diff[0]}", file=sys.stderr)
                print(f"  {name} run {i + 1}: {walls[name][-1]:.2f} s", file=sys.stderr)
    med = {k: sorted(v)[len(v) // 2] for k, v in walls.items()}
    result = {"scans": a.scans, "repeats": a.repeats, "shards": a.shards or a.scans,
              "pixel_step": a.pixel_step, "preset": a.preset,
              "cpus": os.cpu_count(), "wall_s": med,
              "speedup_dask2_over_dask1": med["dask-1"] / med["dask-2"],
              "speedup_dask2_over_pool1": med["pool-1"] / med["dask-2"],
              "speedup_pool2_over_pool1": med["pool-1"] / med["pool-2"],
              "outputs_identical": same}
    print(f"vine skeleton batch, {a.scans} {a.preset}-preset scans (clouds at pixel step "
          f"{a.pixel_step}), median of {a.repeats} (wall seconds, whole command):")
    for k, v in med.items():
        print(f"  {k:7s} {v:7.2f} s" + ("" if k == "pool-1" else
                                        f"   output {'identical' if same[k] else 'DIFFERS'}"))
    print(f"  speed-up dask-2 / dask-1: {result['speedup_dask2_over_dask1']:.2f}x; "
          f"pool-1 / dask-2: {result['speedup_dask2_over_pool1']:.2f}x; "
          f"pool-1 / pool-2: {result['speedup_pool2_over_pool1']:.2f}x")
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
