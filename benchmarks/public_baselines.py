"""Our baselines against their public implementations, on the same clouds and metric.

Clouds: the camera-facing half of every tube of `skeleton.tubes` vines (`--vines`, one
sampling seed each) at 1 mm noise, and at 3 mm noise with 5 % of the points cut out in
2-6 cm gaps. Every skeleton is scored with `skeleton.evaluate.samples.compare` against
the truth the cloud shows (F1 at 1 cm, clusters against true clusters), as its own graph.

Rows:
    graph                  ours (`skeleton.graph`), for reference
    laplacian              our Laplacian contraction, linked the vine paper's way (§V-A:
                           each contracted point to its two nearest)
    laplacian, mst graph   the same contraction, pc-skeletor's graph (`graph="mst"`)
    pc-skeletor LBC        pc-skeletor 1.0.0's `LBC` (default parameters, `down_sample`
                           = `--pcs-voxel`), its topology graph
    pc-skeletor LBC, 2-NN  pc-skeletor's contracted points, linked the paper's way
    adtree                 our AdTree-style re-implementation
    AdTree                 the AdTree binary (tudelft3d/AdTree, `AdTree IN_DIR OUT_DIR -s`),
                           its smoothed skeleton graph with its radii

The public ones run only where installed: pc-skeletor when `import pc_skeletor` works
(its wheel and mistree's install with `pip install --no-deps --target DIR pc-skeletor==1.0.0
mistree numba`, then PYTHONPATH=DIR; its declared dependencies do not install here), AdTree
when `--adtree PATH` names a built binary. Missing ones are listed as not run.

    .venv/bin/python benchmarks/public_baselines.py [--vines 3] [--adtree PATH] [--json OUT]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CASES = {"1 mm": (0.001, 0.0), "3 mm, 5 % gaps": (0.003, 0.05)}


def pc_skeletor_lbc(points: np.ndarray, voxel_m: float):
    """(topology graph skeleton, contracted points linked 2-NN) from pc-skeletor's LBC."""
    import open3d as o3d
    from pc_skeletor import LBC

    from skeleton.baselines.laplacian import merge_contracted, two_nearest_links
    from skeleton.model import Skeleton

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        lbc = LBC(point_cloud=pc, down_sample=voxel_m)
        contracted = np.asarray(lbc.extract_skeleton())
        topo = lbc.extract_topology()
    own = Skeleton.from_graph(np.asarray(topo.points), np.asarray(topo.lines), 0.005)
    nodes = merge_contracted(contracted, 0.01)
    e = two_nearest_links(nodes, 2, 0.05)
    used, inv = np.unique(e, return_inverse=True)
    return own, Skeleton.from_graph(nodes[used], inv.reshape(-1, 2), 0.005)


def adtree_binary(points: np.ndarray, binary: str, tmp: Path):
    """The AdTree binary's skeleton of a cloud (batch mode on one .xyz), radii included."""
    from plyfile import PlyData

    from skeleton.model import Skeleton

    src, out = tmp / "in", tmp / "out"
    src.mkdir(exist_ok=True)
    out.mkdir(exist_ok=True)
    centre = points.mean(axis=0)  # AdTree works in single precision: near the origin
    np.savetxt(src / "cloud.xyz", points - centre, fmt="%.6f")
    # AdTree's main returns 1 when it processed a file (`batch_reconstruct(...) > 0`):
    # success is the skeleton file, not the exit status
    r = subprocess.run([binary, str(src), str(out), "-s"], capture_output=True, text=True,
                       timeout=600)
    if not (out / "cloud_skeleton.ply").exists():
        raise RuntimeError(f"AdTree wrote no skeleton: {r.stderr.strip()[-300:]}")
    ply = PlyData.read(str(out / "cloud_skeleton.ply"))
    v = ply["vertex"].data
    nodes = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64) + centre
    radius = np.asarray(v["radius"], float)
    edges = np.stack([np.asarray(x, np.int64) for x in ply["edge"].data["vertex_indices"]])
    r = 0.5 * (radius[edges[:, 0]] + radius[edges[:, 1]])
    # the file repeats a vertex for every edge it ends: one node per position
    _, first, inv = np.unique(np.round(nodes, 7), axis=0, return_index=True, return_inverse=True)
    return Skeleton.from_graph(nodes[first], inv.ravel()[edges], r)


def main(argv=None) -> int:
    from skeleton.evaluate.samples import compare, observed
    from skeleton.methods import get_method
    from skeleton.tubes import cut_gaps, sample_visible, vine_skeleton

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vines", type=int, default=3)
    ap.add_argument("--adtree", help="path of a built AdTree binary")
    ap.add_argument("--pcs-voxel", type=float, default=0.003,
                    help="pc-skeletor's down_sample (m; default 0.003, our Laplacian's voxel)")
    ap.add_argument("--json", help="write the results here too")
    a = ap.parse_args(argv)
    import importlib.util

    have_pcs = importlib.util.find_spec("pc_skeletor") is not None
    runners = {
        "graph": lambda p, t: {"graph": get_method("graph").run(p)},
        "laplacian": lambda p, t: {"laplacian (2-NN, the paper's)": get_method("laplacian").run(p),
                                   "laplacian, mst graph": get_method("laplacian", graph="mst").run(p)},
        "adtree": lambda p, t: {"adtree (ours)": get_method("adtree").run(p)},
    }
    if have_pcs:
        runners["pc-skeletor"] = lambda p, t: dict(zip(
            ("pc-skeletor LBC", "pc-skeletor LBC, 2-NN"), pc_skeletor_lbc(p, a.pcs_voxel)))
    if a.adtree:
        runners["AdTree"] = lambda p, t: {"AdTree (binary)": adtree_binary(p, a.adtree, t)}
    print("not run: " + (", ".join(n for n, ok in (("pc-skeletor", have_pcs), ("AdTree", a.adtree))
                                    if not ok) or "none"))
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case, (noise, gaps) in CASES.items():
            rows = {}
            for v in range(a.vines):
                truth = vine_skeleton(v)
                pts = cut_gaps(sample_visible(truth, seed=v, noise_m=noise), gaps, seed=v)
                pts = np.asarray(pts, np.float64)
                seen = observed(truth, pts)
                for runner in runners.values():
                    t = time.perf_counter()
                    out = runner(pts, Path(tmp))
                    sec = (time.perf_counter() - t) / len(out)
                    for name, sk in out.items():
                        m = compare(sk, seen)
                        m["seconds"] = sec
                        rows.setdefault(name, []).append(m)
            results[case] = {}
            print(f"\n{case} ({a.vines} vines): F1 / precision / recall, clusters (true), seconds")
            for name, ms in rows.items():
                f = lambda k: float(np.mean([m[k] for m in ms]))
                results[case][name] = {k: f(k) for k in ("f1", "precision", "recall", "seconds")}
                results[case][name]["clusters"] = [m["pred_clusters"] for m in ms]
                results[case][name]["true_clusters"] = [m["true_clusters"] for m in ms]
                print(f"  {name:<30} {f('f1'):.3f} / {f('precision'):.3f} / {f('recall'):.3f}  "
                      f"{[m['pred_clusters'] for m in ms]} ({[m['true_clusters'] for m in ms]})  "
                      f"{f('seconds'):6.1f} s", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
