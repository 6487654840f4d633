"""`vine skeleton ...`: skeleton commands."""

from __future__ import annotations

from typing import Sequence

from vinedata.cli_util import run_group

COMMANDS = {
    "run": ("skeleton.commands.run", "one point cloud file to one skeleton file"),
    "batch": ("skeleton.commands.batch", "skeletons of every scan of a clouds file"),
    "evaluate": ("skeleton.commands.evaluate", "reprojection IoU, clusters and ground-truth metrics per method"),
    "show": ("skeleton.commands.show", "PNG of a skeleton over its cloud"),
    "canes": ("skeleton.commands.canes", "canes, their source vine and pruning cut points per scan"),
}


def main(argv: Sequence[str] | None = None) -> int:
    return run_group("vine skeleton", "Skeletons from point clouds (paper §IV-C).", COMMANDS, argv)
