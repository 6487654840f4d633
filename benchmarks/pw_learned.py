"""Learned pruning-weight predictors against the linear model, on a training set built here
(issue 17): the recipe for >= 500 vines on this 2-core machine, timed stage by stage.

    .venv/bin/python benchmarks/pw_learned.py [--work DIR] [--scans 520] [--seed 1700]
        [--preset test] [--weights field] [--workers 2] [--folds 5]
        [--configs pointnet,viewcnn] [--points 1024] [--view-block PX] [--json OUT.json]

Stages (each a `vine` command, run in this process; a file already in `--work` is reused,
so an interrupted build resumes at the stage it stopped in):

    synth      vine data synth --preset test --weights field      (field pruning weights)
    predict    vine train predict --ckpt_path unet-synth           (predicted masks)
    clouds     vine data clouds --masks                            (estimated depth, the
                                                                    realistic path)
    skeletons  vine skeleton batch --method graph
    export     vine data export-pw --skeletons --masks             (measured pole distance)
    compare    vine vigor compare --folds K                        (every model, same splits)

Printed: seconds per stage and per vine, then R² and RMSE (mean ± sd over the splits) of
the linear five-feature model, the two prior-work baselines and each learned predictor,
the best learned model's R² gain over the linear model, and each fit's seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from realistic import vine  # noqa: E402


def build(work: Path, scans: int, seed: int, preset: str, weights: str, workers: int,
          points: int, view_block: int = 8) -> tuple[Path, dict]:
    """The training set's files in `work`, reusing any already there; seconds per stage."""
    f = {k: work / f"{k}.h5" for k in ("synth", "masks", "clouds", "skeletons", "export")}
    stages = [
        ("synth", ["data", "synth", f["synth"], "--scans", scans, "--seed", seed, "--preset",
                   preset, "--weights", weights, "--workers", workers, "--overwrite"]),
        ("predict", ["train", "predict", "--ckpt_path", "unet-synth", "--data.path", f["synth"],
                     "--out", f["masks"], "--overwrite"]),
        ("clouds", ["data", "clouds", f["synth"], f["clouds"], "--masks", f["masks"],
                    "--workers", workers, "--overwrite"]),
        ("skeletons", ["skeleton", "batch", f["clouds"], f["skeletons"], "--method", "graph",
                       "--workers", workers, "--overwrite"]),
        ("export", ["data", "export-pw", f["synth"], f["clouds"], f["export"], "--skeletons",
                    f["skeletons"], "--masks", f["masks"], "--points", points,
                    "--view-block", view_block, "--workers", workers, "--overwrite"]),
    ]
    out = {"synth": "synth", "predict": "masks", "clouds": "clouds", "skeletons": "skeletons",
           "export": "export"}
    seconds = {}
    for name, argv in stages:
        if f[out[name]].exists():
            seconds[name] = None  # reused
            continue
        t0 = time.perf_counter()
        vine(*argv)
        seconds[name] = time.perf_counter() - t0
        sys.stderr.write(f"{name}: {seconds[name]:.0f} s\n")
    return f["export"], seconds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", default="runs/pw-learned", help="folder of the set's files")
    ap.add_argument("--scans", type=int, default=520)
    ap.add_argument("--seed", type=int, default=1700)
    ap.add_argument("--preset", default="test")
    ap.add_argument("--weights", default="field", choices=["field", "volume"])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--view-block", type=int, default=None,
                    help="export-pw --view-block (default: 8 px scaled with the preset's image "
                         "width, 24 at small, 96 at full: the same 26x22 cells per view)")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--configs", default="pointnet,viewcnn")
    ap.add_argument("--trainer-arg", action="append", default=[],
                    help="passed to vine vigor compare (e.g. --trainer-arg=--trainer.max_epochs=30)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    if args.view_block is None:  # the `test` preset's 8 px cells, scaled with the image width
        from vinedata.synth import preset_params

        block = round(8 * preset_params(args.preset)["width"] / preset_params("test")["width"])
    else:
        block = args.view_block
    export, seconds = build(work, args.scans, args.seed, args.preset, args.weights,
                            args.workers, args.points, block)
    t0 = time.perf_counter()
    doc = json.loads(vine("vigor", "compare", export, "--configs", args.configs, "--folds",
                          args.folds, "--work", work / "fits", "--out", work / "figures",
                          "--overwrite", "--json",
                          *[f"--trainer-arg={a}" for a in args.trainer_arg]))
    seconds["compare"] = time.perf_counter() - t0
    n = doc["n_vines"]
    print(f"training set: {n} vines ({args.preset} preset, {args.weights} weights, seed "
          f"{args.seed}), {args.workers} workers")
    for k, v in seconds.items():
        print(f"  {k:10s} " + ("reused" if v is None else f"{v:7.0f} s  ({v / n:.2f} s/vine)"))
    print(f"\n{doc['folds']} random 70/30 splits, the same for every model:")
    from skeleton.vigor.learned.compare import summary_lines

    print("\n".join(summary_lines(doc)))
    linear = doc["models"]["ours"]
    learned = {k: m for k, m in doc["models"].items()
               if m is not None and "fit_seconds_mean" in m}
    if learned:
        best = max(learned, key=lambda k: learned[k]["r2_mean"])
        gain = [a - b for a, b in zip(learned[best]["r2"], linear["r2"])]
        import numpy as np

        print(f"\nbest learned: {best}, R² gain over the linear model per split "
              f"{np.mean(gain):+.3f} ± {np.std(gain):.3f} (target ≥ +0.05)")
        doc["best_learned"], doc["r2_gain_mean"], doc["r2_gain_std"] = (
            best, float(np.mean(gain)), float(np.std(gain)))
    doc["stage_seconds"] = seconds
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
