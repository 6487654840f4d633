"""Baseline skeletonizers against graph-and-refine: seconds on the same clouds, side by side.

    .venv/bin/python benchmarks/bench_baselines.py [CLOUDS.h5] [--scans 3] [--preset test]
                                                   [--repeat 1]

Without a clouds file, synthesizes `--scans` scans (preset `test` by default) and fuses
their clouds in a temporary folder. For each scan, times `GraphSkeletonizer` (the paper's
graph-and-refine), `LaplacianSkeletonizer` (Cao 2010) and `AdTreeSkeletonizer` (Du 2019
style) on the same cane + cordon points in the same process, best of `--repeat` runs,
and prints seconds per method and the ratio of each baseline to graph-and-refine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def best_time(fn, points, repeat: int) -> tuple[float, float]:
    """Best wall seconds and best CPU seconds (all threads) of `repeat` runs.

    CPU time is reported too because on a shared machine wall time mostly measures the
    neighbours; the ratios of CPU times are the stable comparison.
    """
    wall, cpu = float("inf"), float("inf")
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn(points)
        wall = min(wall, time.perf_counter() - t)
        cpu = min(cpu, time.process_time() - c)
    return wall, cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clouds", nargs="?", help="clouds file (default: synthesize one)")
    ap.add_argument("--scans", type=int, default=3)
    ap.add_argument("--preset", default="test")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)

    import numpy as np

    from skeleton.methods import get_method
    from vinedata import format as F
    from vinedata.clouds.file import cloud_scan_ids, load_scan_cloud

    tmp = None
    clouds = args.clouds
    if clouds is None:
        from vinedata.clouds.fusion import build_clouds
        from vinedata.synth import synthesize

        tmp = tempfile.TemporaryDirectory(prefix="bench_baselines_")
        ds = synthesize(Path(tmp.name) / "s.h5", n_scans=args.scans, seed=11, preset=args.preset)
        clouds = Path(tmp.name) / "c.h5"
        build_clouds(ds, clouds)
    methods = {m: get_method(m) for m in ("graph", "laplacian", "adtree")}
    ids = cloud_scan_ids(clouds)[: args.scans]
    print("wall / CPU seconds per method; ratios of CPU seconds to graph-and-refine")
    print(f"{'scan':10s} {'points':>8s} " + " ".join(f"{m + ' s':>14s}" for m in methods)
          + f" {'lap/graph':>10s} {'adtree/graph':>13s}")
    totals = {m: [0.0, 0.0] for m in methods}

    def line(name, n, secs):
        cells = " ".join(f"{secs[m][0]:6.2f}/{secs[m][1]:<7.2f}" for m in methods)
        print(f"{name:10s} {n:>8} {cells} {secs['laplacian'][1] / secs['graph'][1]:10.1f} "
              f"{secs['adtree'][1] / secs['graph'][1]:13.1f}")

    for sid in ids:
        pts = np.asarray(load_scan_cloud(clouds, sid).select(F.CANE, F.CORDON), np.float64)
        secs = {}
        for m, runner in methods.items():
            secs[m] = best_time(runner.run, pts, args.repeat)
            totals[m][0] += secs[m][0]
            totals[m][1] += secs[m][1]
        line(sid, len(pts), secs)
    line("total", "", totals)
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
