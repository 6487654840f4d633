"""The `vine` console script: one subcommand group per package, errors as one line."""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from typing import Sequence

# group -> (module, what it is about); each group module's COMMANDS table (name -> (module,
# one-line help)) lists its commands, and `vine --help` lists them all from those tables.
GROUPS = {
    "data": ("vinedata.cli", "dataset files"),
    "train": ("training.cli", "segmentation models"),
    "skeleton": ("skeleton.cli", "skeletons from point clouds"),
    "vigor": ("skeleton.vigor.cli", "the pruning-weight model"),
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


def commands(group: str) -> dict[str, str]:
    """A group's commands and their one-line help, from its COMMANDS table (and EXTRA); empty
    for a group that is one command (demo). Cheap: the group modules import no command
    module (nor torch, open3d or h5py)."""
    table = getattr(importlib.import_module(GROUPS[group][0]), "COMMANDS", {})
    return {name: help_ for name, (_, help_) in {**table, **EXTRA.get(group, {})}.items()}


def _help() -> str:
    lines = [USAGE, "vineskel: 3D skeletonization of complex grapevines for robotic pruning.\n",
             "commands:"]
    for group, (_, about) in GROUPS.items():
        cmds = commands(group)
        if not cmds:
            lines.append(f"  vine {group:<14}{about}")
            continue
        lines.append(f"  vine {group} ...  ({about})")
        lines += [f"    {name:<15}{help_}" for name, help_ in cmds.items()]
    lines.append("\nRun 'vine GROUP COMMAND --help' for a command's options.")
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
    except BrokenPipeError:
        # the reader of stdout went away (`vine data info F | head`): stop quietly, as
        # Unix tools do, and keep Python from failing again on flushing stdout at exit
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:
        if os.environ.get("VINE_DEBUG"):
            raise
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        sys.stderr.write(f"vine {group}: error: {where}{e.strerror or e}\n")
        return 1


if __name__ == "__main__":
    sys.exit(main())
