"""`vine train compare DATA.h5 OUTDIR [...] [-- LIGHTNINGCLI OVERRIDES...]`: the four-model /
augmentation study (training.compare), its table printed."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, print_json

# What follows `--` reaches run() unparsed, as args.passthrough (see vinedata.cli_util).
PASSTHROUGH = True


def add_arguments(p: argparse.ArgumentParser) -> None:
    from training.compare import MODELS

    p.epilog = "Arguments after -- go to each LightningCLI fit (e.g. -- --data.crop 96)."
    p.add_argument("data", help="dataset file (.h5)")
    p.add_argument("out", help="output folder (runs/, results.csv, results.md, f1.png)")
    p.add_argument("--models", nargs="+", default=list(MODELS))
    p.add_argument("--augment", nargs="+", default=["geometric"],
                   help="presets: none geometric photometric both")
    p.add_argument("--seeds", type=int, default=3,
                   help="training seeds per model x preset (0..N-1; the split stays the same)")
    p.add_argument("--steps", type=int, default=None,
                   help="equal optimizer-step budget for every run (max_steps; default: the "
                        "config's epochs)")
    p.add_argument("--variant", default="quick", choices=["quick", "full"])
    p.add_argument("--epochs", type=int, default=None, help="override max_epochs")
    p.add_argument("--verbose", action="store_true",
                   help="show Lightning's INFO lines (seed, GPU available, tips)")
    add_json(p)
    p.set_defaults(passthrough=[])


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from training.commands.lightning import quiet_lightning
    from training.compare import best, compare, summarise

    quiet_lightning(args.verbose)
    rows = compare(args.data, args.out, args.models, args.augment, args.variant, args.epochs,
                   args.passthrough, seeds=args.seeds, steps=args.steps)
    out = Path(args.out)
    if args.json:
        summary = summarise(rows)
        # keys: docs/json.md
        print_json({"out": str(out), "results_csv": str(out / "results.csv"),
                    "results_md": str(out / "results.md"), "figure": str(out / "f1.png"),
                    "summary": summary, "best_macro_f1": _pick(best(summary, "macro_f1")),
                    "best_cane_f1": _pick(best(summary, "f1_cane")), "runs": rows})
    else:
        sys.stdout.write((out / "results.md").read_text())
    return 0


def _pick(s: dict | None) -> dict | None:
    return None if s is None else {"model": s["model"], "augment": s["augment"]}
