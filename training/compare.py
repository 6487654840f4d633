"""The comparison study of `vine train compare`: every model x augmentation preset on one
dataset (paper Fig. 3).

Each run is `vine train fit` with the model's config (the `quick` variant by default) and
the preset, followed by `vine train test` of its best checkpoint; per-class and macro test
F1 go into `results.csv`, `results.md` and a grouped bar figure `f1.png`. Finished runs keep
a `result.json`, so a study that was interrupted picks up where it stopped.

    vine train compare DATA.h5 OUTDIR [--models unet fcn bisenet segformer]
        [--augment geometric] [--variant quick] [--epochs N] [-- LIGHTNINGCLI OVERRIDES...]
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


def run_one(data: str, out: Path, model: str, augment: str, variant: str,
            epochs: int | None, overrides: list[str]) -> dict:
    """Fit one model with one preset, test its best checkpoint, return the test scores."""
    from training.lightning import run_lightning
    from training.shipped import config_path

    name = f"{model}-{augment}"
    done = out / "runs" / name / "result.json"
    if done.exists():
        return json.loads(done.read_text())
    cfg = config_path(f"{model}-{variant}")
    argv = ["--config", str(cfg), "--data.path", data, "--data.augment", augment,
            "--trainer.default_root_dir", str(out / "runs"),
            "--trainer.logger.init_args.save_dir", str(out / "runs"),
            "--trainer.logger.init_args.name", name, "--trainer.logger.init_args.version", "0"]
    if epochs:
        argv += ["--trainer.max_epochs", str(epochs)]
    cli = run_lightning(argv + list(overrides), run=False)
    t0 = time.perf_counter()
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    seconds = time.perf_counter() - t0
    best = cli.trainer.checkpoint_callback.best_model_path
    cli.trainer.test(cli.model, datamodule=cli.datamodule, ckpt_path=best or None, verbose=False)
    res = {"model": model, "augment": augment, "epochs": cli.trainer.current_epoch,
           "train_seconds": round(seconds, 1), "best_ckpt": best,
           "best_val_macro_f1": float(cli.trainer.checkpoint_callback.best_model_score or math.nan),
           "split_by": cli.datamodule.split_by,
           "n_test_images": len(cli.datamodule.split["test"]),
           **{k: v for k, v in cli.model.last_scores["test"].items()}}
    done.write_text(json.dumps(res, indent=1))
    return res


def f1_columns() -> list[str]:
    return [f"f1_{c}" for c in F.CLASSES] + ["macro_f1"]


def write_table(rows: list[dict], out: Path) -> tuple[Path, Path]:
    """results.csv (every field) and results.md (test F1 per class and macro)."""
    csv_path, md_path = out / "results.csv", out / "results.md"
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    cols = f1_columns()

    def fmt(v):
        return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"

    lines = ["| model | augment | " + " | ".join(c.removeprefix("f1_") for c in cols)
             + " | epochs | train s |",
             "|" + "---|" * (len(cols) + 4)]
    for r in rows:
        lines.append(f"| {r['model']} | {r['augment']} | "
                     + " | ".join(fmt(r.get(c)) for c in cols)
                     + f" | {r['epochs']} | {r['train_seconds']:.0f} |")
    lines.append("")
    lines.append("Test-split F1 per class; macro = mean over the classes present in prediction "
                 "or truth (— = class absent from both).")
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


def plot(rows: list[dict], path: Path, title: str = "") -> Path:
    """Grouped bars of per-class and macro test F1, one bar per run (paper Fig. 3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cols = f1_columns()
    x = np.arange(len(cols))
    width = 0.8 / max(1, len(rows))
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(cols)), 3.6))
    for i, r in enumerate(rows):
        vals = [r.get(c, math.nan) for c in cols]
        vals = [0 if v is None or math.isnan(v) else v for v in vals]
        ax.bar(x - 0.4 + width * (i + 0.5), vals, width, label=f"{r['model']} ({r['augment']})")
    ax.set_xticks(x, [c.removeprefix("f1_") for c in cols])
    ax.set_ylim(0, 1)
    ax.set_ylabel("test F1")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    from vinedata.figures import save_png

    return save_png(fig, path, overwrite=True, dpi=120)  # a study folder is rewritten whole


def compare(data: str, out: str | Path, models: Sequence[str] = MODELS,
            augments: Sequence[str] = ("geometric",), variant: str = "quick",
            epochs: int | None = None, overrides: Sequence[str] = ()) -> list[dict]:
    """Train and test each model x preset; write the table and the figure; return the rows."""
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
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for m in models:
        for a in augments:
            sys.stderr.write(f"compare: {m} with {a} augmentation\n")
            rows.append(run_one(str(data), out, m, a, variant, epochs, list(overrides)))
            write_table(rows, out)
    plot(rows, out / "f1.png", title=f"{Path(data).name}: test F1 per class")
    return rows
