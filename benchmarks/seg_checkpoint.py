"""A segmentation checkpoint against issue 14's targets, on scans it never saw.

1. Accuracy: `vine train predict` on every image of a held-out synthetic file (a generator
   seed the checkpoint was not trained on), scored by our own pixel count against the true
   class maps (`vinedata.scores.mask_scores`): per-class precision, recall, F1, and macro F1
   over the classes present. Targets: cane >= 0.93, cordon >= 0.85, post >= 0.90, macro
   >= 0.80. A grouped bar figure (`--figure`) and an overlay of one image (`--overlay`).
2. Speed: the network's forward pass with the class ids (what predict runs per image) on the
   file's full-size images, `--threads` CPU threads, median over `--repeat` images after
   one warm-up, for the checkpoint and, side by side in the same run, for a reference
   (`--reference`, e.g. the previous shipped file). Target: <= 100 ms per `small` image.
   The int8 default (oneDNN kernels, `training.quantize.KERNEL_ENGINES`) is timed beside
   the same network packed for torch's `x86` engine.

A checkpoint with int8 observers (`vine train quantize`) predicts int8 on the CPU by
default; then its float32 predictions are scored and timed beside, same weights, same run.

    .venv/bin/python benchmarks/seg_checkpoint.py [--ckpt unet-synth] [--data HELD_OUT.h5 |
        --scans 6 --seed 777 --preset small] [--reference OLD.ckpt] [--threads 2]
        [--figure f1.png] [--overlay overlay.png] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGETS = {"cane": 0.93, "cordon": 0.85, "post": 0.90, "macro": 0.80}
VINE = [sys.executable, "-m", "vine"]


def held_out(work: Path, scans: int, seed: int, preset: str) -> str:
    path = work / f"heldout-{preset}-{seed}-{scans}.h5"
    if not path.exists():
        subprocess.run([*VINE, "data", "synth", str(path), "--scans", str(scans), "--seed",
                        str(seed), "--preset", preset], check=True, stdout=subprocess.DEVNULL)
    return str(path)


def forward_ms(variants: dict[str, tuple], data: str, repeat: int,
               threads: int) -> dict[str, float]:
    """Median milliseconds of `predict_step` (forward pass and class ids) over `repeat`
    full-size images for each variant {label: (checkpoint, int8[, int8 kernel engine])}, the
    variants taking turns on every image so that load from other jobs falls on all of them
    alike."""
    import torch

    from training.predict import load_model
    from vinedata.torch_data import ScanImages

    torch.set_num_threads(threads)
    models = {}
    for label, (ckpt, int8, *engine) in variants.items():
        models[label] = load_model(ckpt, int8)
        models[label].use_int8(*engine)
    ds = ScanImages(data)
    times = {label: [] for label in models}
    with torch.inference_mode():
        for i in range(repeat + 1):
            x = ds[i % len(ds)]["image"][None]
            for label, model in models.items():
                t = time.perf_counter()
                model.predict_step({"image": x, "ref": ["x"]}, 0)
                if i:  # the first is the warm-up
                    times[label].append((time.perf_counter() - t) * 1000)
    return {label: statistics.median(v) for label, v in times.items()}


def plot(scores: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vinedata.figures import save_png

    names = [c for c in scores if c != "macro"] + ["macro"]
    vals = [scores[c]["f1"] for c in names]
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.bar(names, np.nan_to_num(vals), color="#4c72b0")
    for name, target in TARGETS.items():
        i = names.index(name)
        ax.hlines(target, i - 0.4, i + 0.4, colors="#c44e52", linestyles="--", lw=1.5)
    for i, v in enumerate(vals):
        ax.text(i, (0 if np.isnan(v) else v) + 0.02, "—" if np.isnan(v) else f"{v:.3f}",
                ha="center", fontsize=8)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("F1 (held-out scans)")
    ax.set_title(title + "  (red: targets)", fontsize=9)
    fig.tight_layout()
    save_png(fig, path, overwrite=True, dpi=120)


def overlay(data: str, masks: str, path: Path) -> None:
    """Left image, true classes, predicted classes (the project's palette), both pairs of the
    first scan's middle position, one row per pair."""
    from PIL import Image

    from vinedata.atomic import atomic_path
    from vinedata.masks import masks_scan_ids, read_masks
    from vinedata.palette import class_colours
    from vinedata.store import VineFile

    sid = masks_scan_ids(masks)[0]
    with VineFile(data) as vf:
        scan = vf.scan(sid)
        rows = [np.concatenate([scan.image(pair, "left", 3), class_colours(scan.labels(pair, 3)),
                                class_colours(read_masks(masks, sid, pair)[3])], 1)
                for pair in scan.pairs]
    with atomic_path(path, overwrite=True) as tmp:
        Image.fromarray(np.concatenate(rows, 0)).save(tmp, format="PNG")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ckpt", default="unet-synth")
    ap.add_argument("--reference", help="a second checkpoint timed beside it")
    ap.add_argument("--data", help="held-out dataset (default: synthesised)")
    ap.add_argument("--scans", type=int, default=6)
    ap.add_argument("--seed", type=int, default=777)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--work", help="folder for the held-out file and masks (default: temp)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=14)
    ap.add_argument("--figure")
    ap.add_argument("--overlay")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    from training.predict import load_model, predict_file
    from training.quantize import kernel_engine
    from vinedata.scores import mask_scores

    quantized = bool(load_model(a.ckpt).int8_observers)
    engine = kernel_engine()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.work or tmp)
        work.mkdir(parents=True, exist_ok=True)
        data = a.data or held_out(work, a.scans, a.seed, a.preset)
        masks = work / "heldout-masks.h5"
        t = time.perf_counter()
        predict_file(a.ckpt, data, masks, overwrite=True, progress=not a.json)
        predict_s = time.perf_counter() - t
        scores = mask_scores(data, masks)
        variants = {"default": (a.ckpt, True)}
        float_scores = None
        if quantized:  # the same weights in float32, scored and timed beside the int8 default
            float_masks = work / "heldout-masks-float32.h5"
            predict_file(a.ckpt, data, float_masks, overwrite=True, progress=not a.json,
                         int8=False)
            float_scores = mask_scores(data, float_masks)
            variants["float32"] = (a.ckpt, False)
            import torch

            if engine != "x86" and "x86" in torch.backends.quantized.supported_engines:
                variants["x86 engine"] = (a.ckpt, True, "x86")  # torch's default int8 kernels
        if a.reference:
            variants["reference"] = (a.reference, True)
        times = forward_ms(variants, data, a.repeat, a.threads)
        if a.figure:
            plot(scores, Path(a.figure), f"{Path(a.ckpt).name}{' (int8)' if quantized else ''}"
                                         f" on {Path(data).name}")
        if a.overlay:
            overlay(data, str(masks), Path(a.overlay))
    ms = times["default"]
    met = {name: bool(scores[name]["f1"] >= target) for name, target in TARGETS.items()}
    out = {"ckpt": a.ckpt, "data": data, "int8": quantized, "scores": scores,
           "float32_scores": float_scores, "targets": TARGETS, "met": met,
           "forward_ms": ms, "float32_ms": times.get("float32"),
           "reference_ms": times.get("reference"), "x86_engine_ms": times.get("x86 engine"),
           "int8_engine": engine if quantized else None, "threads": a.threads,
           "predict_seconds": predict_s, "speed_met": ms <= 100}
    if a.json:
        print(json.dumps(out, indent=1, default=float))
        return 0
    f = lambda x: "—" if x is None or np.isnan(x) else f"{x:.3f}"  # noqa: E731
    print(f"{a.ckpt}{' (int8 prediction, the default)' if quantized else ''} on {data} "
          f"(held out), our pixel count against the true class maps:")
    print("| class | precision | recall | F1 | target |"
          + (" F1 float32 |" if quantized else ""))
    print("| --- | --- | --- | --- | --- |" + (" --- |" if quantized else ""))
    for c, v in scores.items():
        tgt = TARGETS.get(c)
        row = (f"| {c} | {f(v.get('precision'))} | {f(v.get('recall'))} | {f(v['f1'])} | "
               f"{'' if tgt is None else ('>= %.2f ' % tgt) + ('met' if met[c] else 'MISSED')} |")
        if quantized:
            row += f" {f(float_scores[c]['f1'])} |"
        print(row)
    line = (f"forward + class ids: {ms:.1f} ms per full-size image ({a.threads} threads"
            f"{f', {engine} int8 kernels' if quantized else ''})")
    for label in ("float32", "x86 engine", "reference"):
        if label in times:
            line += f"; {label} {times[label]:.1f} ms (ratio {ms / times[label]:.2f})"
    print(line + f"; target <= 100 ms {'met' if ms <= 100 else 'MISSED'}")
    return 0

if __name__ == "__main__":
    raise SystemExit(main())
