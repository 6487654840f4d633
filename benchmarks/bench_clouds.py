"""Time per scan of `vine data clouds` on synthetic `small` and `full` scans, side by side.

    .venv/bin/python benchmarks/bench_clouds.py [--small 2] [--full 1] [--sgbm] [--keep DIR]

Synthesizes the scans (not timed), then times `scan_cloud` per scan with the stored
disparity (and with SGBM when asked), split into points (disparity, back-projection,
classes, per-image voxels), registration (ICP) and fusion (overlap filter, voxels); prints
seconds per scan, points per scan, and the full/small ratios.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vinedata.clouds.fusion import scan_cloud  # noqa: E402
from vinedata.clouds.params import CloudParams  # noqa: E402
from vinedata.store import VineFile  # noqa: E402


def time_scans(path: str, **kw) -> dict:
    """Mean seconds per scan (total and per stage) and mean points of every scan in `path`."""
    with VineFile(path) as vf:
        ids = vf.scan_ids
    rows = []
    for sid in ids:
        t = time.perf_counter()
        res = scan_cloud(path, sid, CloudParams(labels="truth", **kw))
        total = time.perf_counter() - t
        rows.append({"total": total, **res["info"]["seconds"], "n_points": res["info"]["n_points"],
                     "image_points": res["info"]["n_image_points"]})
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"n": len(rows)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", type=int, default=2, help="small-preset scans (612x512)")
    ap.add_argument("--full", type=int, default=1, help="full-preset scans (2448x2048)")
    ap.add_argument("--sgbm", action="store_true", help="also time SGBM disparity")
    ap.add_argument("--keep", help="folder for the synthetic files (default: a temporary one)")
    a = ap.parse_args()
    from vinedata.synth import synthesize

    folder = Path(a.keep or tempfile.mkdtemp(prefix="bench_clouds_"))
    folder.mkdir(parents=True, exist_ok=True)
    files = {}
    for preset, n in (("small", a.small), ("full", a.full)):
        if n <= 0:
            continue
        f = folder / f"{preset}_{n}.h5"
        if not f.exists():
            t = time.perf_counter()
            synthesize(f, n, seed=3, preset=preset)
            print(f"synthesized {n} {preset} scan(s) in {time.perf_counter() - t:.0f} s",
                  file=sys.stderr)
        files[preset] = str(f)
    modes = {"stored": dict(disparity="stored")}
    if a.sgbm:
        modes["sgbm"] = dict(disparity="sgbm")
    results = {(p, m): time_scans(f, **kw) for p, f in files.items() for m, kw in modes.items()}
    print(f"threads: OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
          f"cpus {os.cpu_count()}")
    print(f"{'preset':<7}{'disparity':<10}{'scans':>6}{'s/scan':>9}{'points':>8}{'ICP':>8}"
          f"{'fusion':>8}{'image pts':>11}{'out pts':>9}")
    for (preset, mode), r in results.items():
        print(f"{preset:<7}{mode:<10}{r['n']:>6}{r['total']:>9.1f}{r['points']:>8.1f}"
              f"{r['registration']:>8.1f}{r['fusion']:>8.1f}{r['image_points']:>11.0f}"
              f"{r['n_points']:>9.0f}")
    for mode in modes:
        if ("small", mode) in results and ("full", mode) in results:
            s, f = results[("small", mode)], results[("full", mode)]
            print(f"full/small ({mode}): time x{f['total'] / s['total']:.1f} for "
                  f"x16 pixels; output points x{f['n_points'] / max(s['n_points'], 1):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
