"""Accuracy of the graph skeletonizer against true skeletons, variants side by side.

Clouds: the camera-facing half of every tube of (a) `skeleton.tubes.vine_skeleton`
vines and (b) the true skeletons of `vinedata.synth.generate_scan(preset="test")`
scans (three vines each, dense canopy), 1 mm noise. Variants: the default (joint
axis+radius fit, cycle closure), without cycle closure, and the pure point-to-line fit.
Metrics (`skeleton.evaluate.samples.compare`, truth restricted to what the cloud shows):
precision / recall / F1 of skeleton samples within 1 cm, median radius error,
predicted vs true clusters.

    .venv/bin/python benchmarks/accuracy_skeleton.py [--vines 5] [--scans 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# registry names (`skeleton.methods`) and their parameters; line-fit is the paper's pure
# point-to-line fit, an option of the graph method rather than a method of its own
VARIANTS = {"graph": ("graph", {}), "graph-nocycles": ("graph-nocycles", {}),
            "line-fit": ("graph", {"fit": "line"})}


def clouds(n_vines: int, n_scans: int):
    from skeleton.model import Skeleton
    from skeleton.tubes import sample_visible, vine_skeleton

    for seed in range(n_vines):
        truth = vine_skeleton(seed)
        yield f"tubes vine {seed}", truth, sample_visible(truth, seed=seed, noise_m=0.001)
    if n_scans:
        from vinedata.synth import generate_scan

        for i in range(n_scans):
            t = generate_scan(i, 0, "test").truth.skeleton
            truth = Skeleton.from_graph(t["nodes"], t["edges"], t["radius"])
            yield f"synth scan {i}", truth, sample_visible(truth, seed=i, noise_m=0.001)


def main(argv=None) -> int:
    from skeleton.evaluate.samples import compare, observed
    from skeleton.methods import get_method

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vines", type=int, default=5)
    ap.add_argument("--scans", type=int, default=3)
    args = ap.parse_args(argv)
    rows = {v: [] for v in VARIANTS}
    print(f"{'cloud':<14} {'points':>8} {'variant':<15} {'P':>6} {'R':>6} {'F1':>6} "
          f"{'r err mm':>8} {'clusters':>9} {'s':>6}")
    for name, truth, pts in clouds(args.vines, args.scans):
        obs = observed(truth, pts)
        for v, (name, kw) in VARIANTS.items():
            t = time.perf_counter()
            sk = get_method(name, **kw).run(pts)
            sec = time.perf_counter() - t
            m = compare(sk, obs)
            rows[v].append(m)
            print(f"{name:<14} {len(pts):>8} {v:<15} {m['precision']:6.3f} {m['recall']:6.3f} "
                  f"{m['f1']:6.3f} {m['median_radius_error_m'] * 1e3:8.2f} "
                  f"{m['pred_clusters']:>4}/{m['true_clusters']:<4} {sec:6.2f}", flush=True)
    print("\nmean over clouds:")
    for v, ms in rows.items():
        f = lambda k: np.mean([m[k] for m in ms])
        worst = max(m["pred_clusters"] / max(m["true_clusters"], 1) for m in ms)
        print(f"  {v:<15} P {f('precision'):.3f}  R {f('recall'):.3f}  F1 {f('f1'):.3f} "
              f"(min {min(m['f1'] for m in ms):.3f})  median radius error "
              f"{np.median([m['median_radius_error_m'] for m in ms]) * 1e3:.2f} mm  "
              f"clusters/true at most {worst:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
