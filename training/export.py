"""Shrink a training checkpoint into a shippable one: weights only (float16), the
hyper-parameters LightningCLI and `load_from_checkpoint` need, the data split, and a card.

    .venv/bin/python -m training.export RUN/checkpoints/best-XXX.ckpt training/checkpoints/NAME.ckpt

(a checkpoint in `training/checkpoints/` ships in the package and is found by NAME; its model
card goes in the repository's `checkpoints/README.md`)
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

from vinedata.atomic import atomic_path
from vinedata.errors import VineError

KEEP = ("epoch", "global_step", "pytorch-lightning_version", "hyper_parameters",
        "hparams_name", "VineDataModule",
        "int8_observers", "train_image_width")  # SegModule's own: quantize.OBSERVERS_KEY,
# module.TRAIN_WIDTH_KEY (predict's int8 network and its "auto" scale need them)


def export_checkpoint(src: str | os.PathLike, dst: str | os.PathLike, half: bool = True,
                      card: dict | None = None, overwrite: bool = False) -> Path:
    """Write `dst`: `src` without optimizer/loop state, floating weights in float16."""
    try:
        ck = torch.load(src, map_location="cpu", weights_only=False)
    except (OSError, RuntimeError, EOFError) as e:
        raise VineError(f"{src}: not a readable checkpoint: {e}") from None
    if "state_dict" not in ck or "hyper_parameters" not in ck:
        raise VineError(f"{src}: not a Lightning checkpoint of a SegModule")
    # Float16 halves the file; predictions are made in float32 after loading (the weights are
    # cast back), and the model card's test F1 is measured from this exported file.
    sd = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ck["state_dict"].items()}
    out = {k: ck[k] for k in KEEP if k in ck}
    out["state_dict"] = sd
    out["vineskel_card"] = dict(card or {}, source_checkpoint=str(src), float16=half)
    # A fine-tuned run names the checkpoint it started from (a path on the training
    # machine): provenance for the card, not a hyper-parameter that loading would open.
    hp = out["hyper_parameters"] = dict(out["hyper_parameters"])
    if hp.get("init_weights"):
        out["vineskel_card"]["init_weights"] = str(hp["init_weights"])
    hp["init_weights"] = None
    with atomic_path(dst, overwrite) as tmp:
        torch.save(out, tmp)
    return Path(dst)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.add_argument("src")
    p.add_argument("dst")
    p.add_argument("--float32", action="store_true")
    p.add_argument("--overwrite", action="store_true")
    a = p.parse_args()
    try:
        path = export_checkpoint(a.src, a.dst, half=not a.float32, overwrite=a.overwrite)
    except VineError as e:  # one line, like every vine command (it was a traceback)
        print(f"python -m training.export: error: {e}", file=sys.stderr)
        return 2
    print(f"{path}: {path.stat().st_size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
