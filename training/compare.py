"""The comparison study of `vine train compare`: every model x augmentation preset x seed on
one dataset (paper Fig. 3).

Each run is `vine train fit` with the model's config (the `quick` variant by default), the
preset and a training seed (`seed_everything`: initial weights, crops, augmentation; the
data split stays the config's, so every run is tested on the same images), followed by
`vine train test` of its best checkpoint. `steps` gives every run the same optimizer-step
budget (`max_steps`, the cosine schedule over those steps). Per-run test F1 go into
`results.csv`; `results.md` and the figure `f1.png` (paper Fig. 3, with error bars) give
mean ± sd over the seeds of per-class and macro F1 (a class absent from a run's test
images and predictions is left out of that run's macro and of the class's mean) and name
the best model on macro F1 (the paper's measure) and on cane F1 (what the pipeline uses).
Finished runs keep a `result.json`, so an interrupted study picks up where it stopped.

    vine train compare DATA.h5 OUTDIR [--models unet fcn bisenet segformer]
        [--augment geometric] [--seeds 3] [--steps N] [--variant quick] [--epochs N]
        [-- LIGHTNINGCLI OVERRIDES...]
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Sequence

from vinedata import format as F
from vinedata.errors import VineError

MODELS = ("fcn", "unet", "bisenet", "segformer")


def run_name(model: str, augment: str, seed: int) -> str:
    return f"{model}-{augment}-s{seed}"


def run_one(data: str, out: Path, model: str, augment: str, variant: str,
            epochs: int | None, overrides: list[str], seed: int = 0,
            steps: int | None = None) -> dict:
    """Fit one model with one preset and training seed, test its best checkpoint, return the
    test scores."""
    from training.lightning import run_lightning
    from training.shipped import config_path

    name = run_name(model, augment, seed)
    done = out / "runs" / name / "result.json"
    if done.exists():
        return json.loads(done.read_text())
    cfg = config_path(f"{model}-{variant}")
    argv = ["--config", str(cfg), "--data.path", data, "--data.augment", augment,
            "--seed_everything", str(seed),
            "--trainer.default_root_dir", str(out / "runs"),
            "--trainer.logger.init_args.save_dir", str(out / "runs"),
            "--trainer.logger.init_args.name", name, "--trainer.logger.init_args.version", "0"]
    if epochs:
        argv += ["--trainer.max_epochs", str(epochs)]
    if steps:
        argv += ["--trainer.max_steps", str(steps), "--trainer.max_epochs", "-1"]
    cli = run_lightning(argv + list(overrides), run=False)
    t0 = time.perf_counter()
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    seconds = time.perf_counter() - t0
    best = cli.trainer.checkpoint_callback.best_model_path
    cli.trainer.test(cli.model, datamodule=cli.datamodule, ckpt_path=best or None, verbose=False)
    res = {"model": model, "augment": augment, "seed": seed,
           "epochs": cli.trainer.current_epoch, "steps": cli.trainer.global_step,
           "train_seconds": round(seconds, 1), "best_ckpt": best,
           "best_val_macro_f1": float(cli.trainer.checkpoint_callback.best_model_score or math.nan),
           "split_by": cli.datamodule.split_by,
           "n_test_images": len(cli.datamodule.split["test"]),
           **{k: v for k, v in cli.model.last_scores["test"].items()}}
    done.write_text(json.dumps(res, indent=1))
    return res


def f1_columns() -> list[str]:
    return [f"f1_{c}" for c in F.CLASSES] + ["macro_f1"]


def _fmt(v) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def summarise(rows: list[dict]) -> list[dict]:
    """One row per model x preset: mean and sd (over seeds, classes absent from a run left
    out) of each F1 column, the seeds, and the steps and seconds per run."""
    import numpy as np

    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["model"], r["augment"]), []).append(r)
    out = []
    for (model, augment), rs in groups.items():
        s = {"model": model, "augment": augment, "seeds": [r["seed"] for r in rs],
             "steps": sorted({int(r["steps"]) for r in rs}),
             "train_seconds": float(np.mean([r["train_seconds"] for r in rs]))}
        for c in f1_columns():
            v = np.array([r.get(c) for r in rs], dtype=float)
            v = v[np.isfinite(v)]
            s[c] = float(v.mean()) if len(v) else math.nan
            s[c + "_sd"] = float(v.std(ddof=1)) if len(v) > 1 else math.nan
            s[c + "_n"] = int(len(v))
        out.append(s)
    return out


def best(summary: list[dict], column: str) -> dict | None:
    """The model x preset with the highest mean `column` (None if no run has it)."""
    have = [s for s in summary if not math.isnan(s[column])]
    return max(have, key=lambda s: s[column]) if have else None


def write_table(rows: list[dict], out: Path) -> tuple[Path, Path]:
    """results.csv (every field of every run) and results.md (mean ± sd over seeds of test
    F1 per class and macro, the winners, then every run)."""
    csv_path, md_path = out / "results.csv", out / "results.md"
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    cols = f1_columns()
    summary = summarise(rows)

    def pm(s, c):
        if math.isnan(s[c]):
            return "—"
        return _fmt(s[c]) + ("" if math.isnan(s[c + "_sd"]) else f" ± {s[c + '_sd']:.3f}")

    head = " | ".join(c.removeprefix("f1_") for c in cols)
    lines = ["| model | augment | seeds | " + head + " | steps | train s |",
             "|" + "---|" * (len(cols) + 5)]
    for s in summary:
        steps = "/".join(str(x) for x in s["steps"])
        lines.append(f"| {s['model']} | {s['augment']} | {len(s['seeds'])} | "
                     + " | ".join(pm(s, c) for c in cols)
                     + f" | {steps} | {s['train_seconds']:.0f} |")
    lines += ["", "Test-split F1 per class, mean ± sd over the training seeds; macro = mean "
              "over the classes present in a run's prediction or truth (— = class absent from "
              "both in every run).", ""]
    for column, what in (("macro_f1", "macro F1 (the paper's measure)"),
                         ("f1_cane", "cane F1 (what the skeletons use)")):
        b = best(summary, column)
        if b is not None:
            lines.append(f"- best on {what}: **{b['model']}** ({b['augment']}), {pm(b, column)}")
    lines += ["", "Every run:", "",
              "| model | augment | seed | " + head + " | steps | train s |",
              "|" + "---|" * (len(cols) + 5)]
    for r in rows:
        lines.append(f"| {r['model']} | {r['augment']} | {r['seed']} | "
                     + " | ".join(_fmt(r.get(c)) for c in cols)
                     + f" | {r['steps']} | {r['train_seconds']:.0f} |")
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


def plot(rows: list[dict], path: Path, title: str = "") -> Path:
    """Grouped bars of per-class and macro test F1, one bar per model x preset (the mean
    over seeds, the sd as an error bar) (paper Fig. 3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from matplotlib.colors import to_rgb

    cols = f1_columns()
    summary = summarise(rows)
    x = np.arange(len(cols))
    width = 0.8 / max(1, len(summary))
    # one hue per model, lighter for each further augmentation preset of that model, so
    # that a dozen bars stay tellable apart (the default cycle repeats after ten)
    models = list(dict.fromkeys(s["model"] for s in summary))
    augments = list(dict.fromkeys(s["augment"] for s in summary))
    hue = {m: np.array(to_rgb(f"C{i % 10}")) for i, m in enumerate(models)}
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(cols)), 3.6 + 0.22 * len(summary) / 3))
    for i, s in enumerate(summary):
        vals = np.nan_to_num([s[c] for c in cols])
        err = np.nan_to_num([s[c + "_sd"] for c in cols])
        light = 0.55 * augments.index(s["augment"]) / max(1, len(augments) - 1)
        colour = hue[s["model"]] + (1 - hue[s["model"]]) * light
        ax.bar(x - 0.4 + width * (i + 0.5), vals, width, yerr=err, capsize=2,
               color=colour, edgecolor="0.3", linewidth=0.3,
               label=f"{s['model']} ({s['augment']}, {len(s['seeds'])} seeds)")
    ax.set_xticks(x, [c.removeprefix("f1_") for c in cols])
    ax.set_ylim(0, 1)
    ax.set_ylabel("test F1 (mean ± sd)")
    ax.grid(axis="y", alpha=0.3)
    # below the axes: inside, the legend of a full study hides the post and macro bars
    ax.legend(fontsize=7, ncol=min(3, len(summary)), loc="upper center",
              bbox_to_anchor=(0.5, -0.1), frameon=False)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    from vinedata.figures import save_png

    return save_png(fig, path, overwrite=True, dpi=120)  # a study folder is rewritten whole


def compare(data: str, out: str | Path, models: Sequence[str] = MODELS,
            augments: Sequence[str] = ("geometric",), variant: str = "quick",
            epochs: int | None = None, overrides: Sequence[str] = (), seeds: int = 3,
            steps: int | None = None) -> list[dict]:
    """Train and test each model x preset x seed (0..seeds-1); write the table and the
    figure; return the rows (one per run)."""
    from training.augment import PRESETS
    from training.models import list_models

    if not Path(data).is_file():
        raise VineError(f"{data}: no such file")
    for m in models:
        if m not in list_models():
            raise VineError(f"unknown model {m!r}; choose from {', '.join(list_models())}")
    for a in augments:
        if a not in PRESETS:
            raise VineError(f"unknown augmentation preset {a!r}; choose from {', '.join(PRESETS)}")
    if seeds < 1:
        raise VineError(f"--seeds must be at least 1, got {seeds}")
    if steps is not None and steps < 1:
        raise VineError(f"--steps must be at least 1, got {steps}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for m in models:
        for a in augments:
            for seed in range(seeds):
                sys.stderr.write(f"compare: {m} with {a} augmentation, seed {seed}\n")
                rows.append(run_one(str(data), out, m, a, variant, epochs, list(overrides),
                                    seed=seed, steps=steps))
                write_table(rows, out)
    budget = f", {steps} steps per run" if steps else ""
    plot(rows, out / "f1.png", title=f"{Path(data).name}: test F1 per class, {seeds} "
                                     f"seed{'s' * (seeds > 1)}{budget}")
    return rows
