"""The graph skeletonizer under noise and gaps: our variant, the paper's, and each of our
steps switched off, on the same clouds, with seeds and 95 % confidence intervals.

Clouds: the camera-facing half of every tube of `skeleton.tubes` vines (`vine_skeleton`,
and `drooping_vine_skeleton` for every fourth), `--vines` vines × `--seeds` sampling seeds
per case; cases are Gaussian noise of 0.5, 1, 2 and 3 mm, the noisy ones with 5 % of the
points cut out in 2-6 cm gaps (`skeleton.tubes.cut_gaps`). Metrics
(`skeleton.evaluate.samples.compare`, truth restricted to what the cloud shows): F1 at
1 cm, clusters over true clusters, median radius error, junction precision / recall
within 3 cm (`skeleton.evaluate.truth`). `--synth` adds the true skeletons of synthetic
`test` scans (three vines each, canes that touch and cross) at 1 mm and at 2 mm + gaps.

    .venv/bin/python benchmarks/robust_skeleton.py [--vines 5] [--seeds 3] [--synth 3] [--json OUT]

Variants: `graph` (ours, the default), `graph-paper` (the paper's choices:
`skeleton.methods.PAPER`), `graph-nocycles`, `graph` with the paper's cycle closure (any
two leaves, `loop_angle_deg=180`), and `graph` without `axis_nodes`
(`axis_radius_m=0`), with `axis_nodes`' fixed circle-fit tolerance instead of the one the
cloud's noise sets (`axis_noise_rms=0`), without radius debiasing (`debias=False`), with the
paper's radius smoothing between every two segments instead of along chains only
(`radius_step_m=0`), without the radii's Huber weights (`radius_huber=0`), without pruning of
redundant edges, without gap bridges (`bridge_m=0`), with the paper's 30 mm barb length
(`barb_length_m=0.03`; ours 20 mm), without the second pass with the longer barbs a noisy
cloud's measured σ calls for (`barb_noise=0`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CASES = {"0.5 mm": (0.0005, 0.0), "1 mm": (0.001, 0.0), "2 mm, 5 % gaps": (0.002, 0.05),
         "3 mm, 5 % gaps": (0.003, 0.05)}
# the true skeletons of `generate_scan(preset="test")` scans: three vines, draped canes that
# touch and cross (where loops are real); fewer variants
SYNTH_CASES = {"synth 1 mm": (0.001, 0.0), "synth 2 mm, 5 % gaps": (0.002, 0.05)}
SYNTH_VARIANTS = ("graph", "graph-paper", "graph-nocycles", "graph, paper's closure")
VARIANTS = {"graph": ("graph", {}), "graph-paper": ("graph-paper", {}),
            "graph-nocycles": ("graph-nocycles", {}),
            "graph, paper's closure": ("graph", {"loop_angle_deg": 180.0}),
            "graph, no axis_nodes": ("graph", {"axis_radius_m": 0.0}),
            "graph, fixed shell RMS": ("graph", {"axis_noise_rms": 0.0}),
            "graph, no debias": ("graph", {"debias": False}),
            "graph, no chain smoothing": ("graph", {"radius_step_m": 0.0}),
            "graph, no radius Huber": ("graph", {"radius_huber": 0.0}),
            "graph, no pruning": ("graph", {"prune_redundant": False}),
            "graph, no bridges": ("graph", {"bridge_m": 0.0}),
            "graph, paper's 30 mm barbs": ("graph", {"barb_length_m": 0.03}),
            "graph, no noise barbs": ("graph", {"barb_noise": 0.0})}


def clouds(noise_m: float, gaps: float, n_vines: int, n_seeds: int):
    """(truth, points) for every vine and sampling seed of one case."""
    from skeleton.tubes import cut_gaps, drooping_vine_skeleton, sample_visible, vine_skeleton

    for v in range(n_vines):
        truth = drooping_vine_skeleton(v) if v % 4 == 3 else vine_skeleton(v)
        for s in range(n_seeds):
            pts = sample_visible(truth, seed=100 * v + s, noise_m=noise_m)
            yield truth, cut_gaps(pts, gaps, seed=100 * v + s)


def synth_clouds(noise_m: float, gaps: float, n_scans: int):
    """(truth, points) for the true skeletons of `n_scans` synthetic `test` scans."""
    from skeleton.model import Skeleton
    from skeleton.tubes import cut_gaps, sample_visible
    from vinedata.synth import generate_scan

    for i in range(n_scans):
        t = generate_scan(i, 0, "test").truth.skeleton
        truth = Skeleton.from_graph(t["nodes"], t["edges"], t["radius"])
        yield truth, cut_gaps(sample_visible(truth, seed=i, noise_m=noise_m), gaps, seed=i)


def mean_ci(x) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (t-free: 1.96 σ/√n)."""
    x = np.asarray(x, float)
    return float(x.mean()), float(1.96 * x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0


def main(argv=None) -> int:
    from skeleton.evaluate.samples import compare, observed
    from skeleton.evaluate.truth import junction_precision, junction_recall
    from skeleton.methods import get_method

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vines", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--synth", type=int, default=3, help="synthetic `test` scans (0: none)")
    ap.add_argument("--json", help="write the table here too")
    a = ap.parse_args(argv)
    out = {}
    print(f"{a.vines} vines x {a.seeds} seeds per case; mean ± 95 % CI")
    print(f"{'case':<22} {'variant':<26} {'F1':>15} {'clusters/true':>15} {'radius err mm':>15} "
          f"{'junct P':>8} {'junct R':>8} {'s':>6}")
    cases = [(c, nz, g, False) for c, (nz, g) in CASES.items()]
    if a.synth:
        cases += [(c, nz, g, True) for c, (nz, g) in SYNTH_CASES.items()]
    for case, noise, gaps, synth in cases:
        src = synth_clouds(noise, gaps, a.synth) if synth else clouds(noise, gaps, a.vines, a.seeds)
        data = [(t, p, observed(t, p)) for t, p in src]
        for v, (name, kw) in VARIANTS.items():
            if synth and v not in SYNTH_VARIANTS:
                continue
            ms, sec = [], 0.0
            for _, pts, obs in data:
                t = time.perf_counter()
                sk = get_method(name, **kw).run(pts)
                sec += time.perf_counter() - t
                m = compare(sk, obs)
                m["jp"], m["jr"] = junction_precision(sk, obs), junction_recall(sk, obs)[0]
                ms.append(m)
            f1 = mean_ci([m["f1"] for m in ms])
            cl = mean_ci([m["pred_clusters"] / max(m["true_clusters"], 1) for m in ms])
            re = mean_ci([m["median_radius_error_m"] * 1e3 for m in ms])
            jp = float(np.nanmean([m["jp"] for m in ms]))
            jr = float(np.nanmean([m["jr"] for m in ms]))
            out.setdefault(case, {})[v] = {"f1": f1, "clusters_ratio": cl, "radius_error_mm": re,
                                           "junction_precision": jp, "junction_recall": jr,
                                           "seconds": sec / len(ms), "clouds": len(ms)}
            print(f"{case:<22} {v:<26} {f1[0]:7.3f} ± {f1[1]:.3f} {cl[0]:7.2f} ± {cl[1]:.2f}  "
                  f"{re[0]:7.2f} ± {re[1]:.2f} {jp:8.2f} {jr:8.2f} {sec / len(ms):6.2f}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
