"""Benchmark of the graph-and-refine skeletonizer against its floor, measured side by side.

For clouds of 60 k, 300 k and 1 M points (rows of 1, 5 and 17 synthetic vines sampled on
the camera-facing half of every tube, `skeleton.tubes`), each size runs in a fresh
process that loads the cloud and then, alternating, `repeats` times:

    total  GraphSkeletonizer().run(points)
    floor  the KD-tree radius graph plus the MST alone, on the same downsampled cloud
           (floor+voxel: the same with the voxel downsampling, which the floor omits)

and prints the median wall and CPU seconds, total/floor ratios, the growth against
n log n from the smallest size, the peak RSS above the loaded cloud, and a per-step
breakdown. `--ten-million` adds a 10 M point cloud (memory check).

    .venv/bin/python benchmarks/bench_skeleton.py [--repeats 3] [--ten-million] [--json OUT]

The machine is shared: CPU seconds are steadier than wall seconds when it is loaded.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SIZES = {"60k": 1, "300k": 5, "1M": 17}
POINTS_PER_VINE = 60_000

CHILD = r"""
import json, sys, time
import numpy as np
from vinedata.geometry import clean_points
from skeleton.graph import GraphSkeletonizer
from skeleton.graph.paper import voxel_downsample, radius_graph, spanning_forest
path, repeats = sys.argv[1], int(sys.argv[2])
pts = np.load(path)
# VmHWM (this process's peak RSS), not ru_maxrss, which Linux carries over exec
hwm = lambda: int([l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1])
base = hwm()
g = GraphSkeletonizer()
def clock(f):
    t, c = time.perf_counter(), time.process_time()
    out = f()
    return out, time.perf_counter() - t, time.process_time() - c
nodes, _ = voxel_downsample(clean_points(pts), g.voxel_m)
def floor():
    return spanning_forest(radius_graph(nodes, g.neighbour_radius_m))
def floor_voxel():
    n, _ = voxel_downsample(clean_points(pts), g.voxel_m)
    return spanning_forest(radius_graph(n, g.neighbour_radius_m))
rows = {"total": [], "floor": [], "floor+voxel": []}
steps = {}
for i in range(repeats):
    t = {}
    sk, w, c = clock(lambda: g.run(pts, timings=t))
    rows["total"].append((w, c))
    for k, v in t.items():
        steps.setdefault(k, []).append(v)
    rows["floor"].append(clock(floor)[1:])
    rows["floor+voxel"].append(clock(floor_voxel)[1:])
peak = hwm()
med = lambda xs, j: float(np.median([x[j] for x in xs]))
print(json.dumps({
    "points": int(len(pts)), "voxels": int(len(nodes)), "segments": int(len(sk.edges)),
    "clusters": sk.n_clusters,
    **{f"{k}_wall_s": med(v, 0) for k, v in rows.items()},
    **{f"{k}_cpu_s": med(v, 1) for k, v in rows.items()},
    "steps_cpu_s": {k: med(v, 1) for k, v in steps.items()},
    "cloud_mb": pts.nbytes / 2**20, "peak_rss_mb": peak / 1024, "rss_above_cloud_mb": (peak - base) / 1024,
}))
"""


def make_cloud(n_vines: int, n_points: int, seed: int = 0) -> np.ndarray:
    from skeleton.tubes import row_skeleton, sample_visible

    sk = row_skeleton(n_vines, seed=seed)
    # density chosen so the row has about n_points points
    trial = sample_visible(sk, density_per_m2=1e5, seed=seed)
    return sample_visible(sk, density_per_m2=1e5 * n_points / len(trial), seed=seed, noise_m=0.001)


def run_child(path: Path, repeats: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), str(repeats)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def process_seconds(cloud: np.ndarray, tmp: Path, repeats: int) -> dict:
    """Whole-process wall seconds of `vine skeleton run` on the cloud as a PLY and as an NPY
    (interpreter start, imports, reading, the skeleton, writing), median of `repeats`."""
    from plyfile import PlyData, PlyElement

    v = np.zeros(len(cloud), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = cloud.T
    paths = {"ply": tmp / "cloud.ply", "npy": tmp / "cloud.npy"}
    PlyData([PlyElement.describe(v, "vertex")]).write(str(paths["ply"]))
    np.save(paths["npy"], cloud)
    vine = Path(sys.executable).with_name("vine")
    out = {}
    for kind, path in paths.items():
        walls = []
        for _ in range(repeats):
            t = time.perf_counter()
            subprocess.run([str(vine), "skeleton", "run", str(path), str(tmp / "sk.npz"),
                            "--overwrite"], check=True, capture_output=True)
            walls.append(time.perf_counter() - t)
        out[kind] = float(np.median(walls))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ten-million", action="store_true", help="also a 10 M point cloud")
    ap.add_argument("--json", help="write the results here too")
    args = ap.parse_args(argv)
    sizes = dict(SIZES)
    if args.ten_million:
        sizes["10M"] = 167
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, vines in sizes.items():
            path = Path(tmp) / f"{name}.npy"
            np.save(path, make_cloud(vines, vines * POINTS_PER_VINE))
            results[name] = r = run_child(path, 1 if name == "10M" else args.repeats)
            path.unlink()
            print(f"{name:>5}: {r['points']:>9,d} points, {r['voxels']:>7,d} voxels, "
                  f"{r['segments']:>6,d} segments, {r['clusters']:>3d} clusters | "
                  f"total {r['total_wall_s']:.3f} s wall / {r['total_cpu_s']:.3f} s CPU | "
                  f"floor {r['floor_wall_s']:.3f} / {r['floor_cpu_s']:.3f} s | "
                  f"floor+voxel {r['floor+voxel_wall_s']:.3f} / {r['floor+voxel_cpu_s']:.3f} s | "
                  f"total/floor {r['total_cpu_s'] / r['floor_cpu_s']:.1f}x CPU, "
                  f"total/(floor+voxel) {r['total_cpu_s'] / r['floor+voxel_cpu_s']:.1f}x | "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB ({r['rss_above_cloud_mb']:.0f} MB above "
                  f"the {r['cloud_mb']:.0f} MB cloud)", flush=True)
        proc = process_seconds(make_cloud(1, POINTS_PER_VINE), Path(tmp), args.repeats)
    results["process_60k_wall_s"] = proc
    print(f"\nwhole process, `vine skeleton run` on the 60k cloud (median of {args.repeats}): "
          f"PLY {proc['ply']:.2f} s, NPY {proc['npy']:.2f} s")
    results_sizes = {k: v for k, v in results.items() if k in sizes}
    first = next(iter(results_sizes.values()))
    print("\ngrowth from the smallest cloud (time ratio vs n log n ratio):")
    for name, r in results_sizes.items():
        n0, n1 = first["points"], r["points"]
        nlogn = n1 * math.log(n1) / (n0 * math.log(n0))
        print(f"  {name:>5}: points x{n1 / n0:6.1f}, n log n x{nlogn:6.1f}, "
              f"total CPU x{r['total_cpu_s'] / first['total_cpu_s']:6.1f}, "
              f"floor CPU x{r['floor_cpu_s'] / first['floor_cpu_s']:6.1f}")
    print("\nCPU seconds per step:")
    steps = list(first["steps_cpu_s"])
    print("  " + " ".join(f"{s[:16]:>16}" for s in ["size"] + steps))
    for name, r in results_sizes.items():
        print("  " + " ".join([f"{name:>16}"] + [f"{r['steps_cpu_s'].get(s, 0):16.3f}" for s in steps]))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
