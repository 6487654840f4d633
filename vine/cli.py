"""The `vine` console script: one subcommand group per package, errors as one line."""

from __future__ import annotations

import importlib
import os
import sys
from typing import Sequence

GROUPS = {
    "data": ("vinedata.cli", "dataset files: synth, download, convert, info, check, show, clouds, export-pw"),
    "train": ("training.cli", "segmentation: fit, validate, test, predict (LightningCLI), compare"),
    "skeleton": ("skeleton.cli", "skeletons: run, batch, evaluate, show"),
    "vigor": ("skeleton.vigor.cli", "pruning-weight model: evaluate"),
    "demo": ("vine.demo", "the whole pipeline on a small synthetic set, ending in a report"),
}

# Commands a group shows whose code lives in a package above it: `vine data export-pw` reads
# skeletons and computes vigor features, so it lives in skeleton.vigor (vinedata imports
# neither skeleton nor training).
EXTRA = {
    "data": {"export-pw": ("skeleton.vigor.commands.export_pw",
                           "training data for learned pruning-weight predictors")},
}

USAGE = "usage: vine {" + ",".join(GROUPS) + "} ...\n"


def _help() -> str:
    lines = [USAGE, "vineskel: 3D skeletonization of complex grapevines for robotic pruning.\n",
             "command groups:"]
    lines += [f"  {name:<10}{help_}" for name, (_, help_) in GROUPS.items()]
    lines.append("\nRun 'vine GROUP --help' for a group's commands.")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        sys.stdout.write(_help())
        return 0 if argv else 2
    group, rest = argv[0], argv[1:]
    if group not in GROUPS:
        sys.stderr.write(USAGE + f"vine: error: unknown command group {group!r}\n")
        return 2
    from vinedata.errors import VineError

    try:
        mod = importlib.import_module(GROUPS[group][0])
        extra = {"extra": EXTRA[group]} if group in EXTRA else {}
        return int(mod.main(rest, **extra) or 0)
    except VineError as e:
        if os.environ.get("VINE_DEBUG"):
            raise
        sys.stderr.write(f"vine {group}: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"vine {group}: interrupted\n")
        return 130
    except OSError as e:
        if os.environ.get("VINE_DEBUG"):
            raise
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        sys.stderr.write(f"vine {group}: error: {where}{e.strerror or e}\n")
        return 1


if __name__ == "__main__":
    sys.exit(main())
