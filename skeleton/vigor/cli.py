"""`vine vigor ...`: the pruning-weight model (paper §IV-D, §V-B)."""

from __future__ import annotations

from typing import Sequence

from vinedata.cli_util import run_group

COMMANDS = {
    "evaluate": ("skeleton.vigor.commands.evaluate",
                 "Table I: the five-feature model against the prior-work baselines, 100 splits"),
}


def main(argv: Sequence[str] | None = None) -> int:
    return run_group("vine vigor", "Pruning-weight (vigor) estimation (paper §IV-D).",
                     COMMANDS, argv)
