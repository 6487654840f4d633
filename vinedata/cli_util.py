"""Shared command-line plumbing: subcommand dispatch, JSON output, common options.

Each subcommand lives in its own module exposing `add_arguments(parser)` and
`run(args) -> int`; heavy imports happen inside `run`, so `--help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any, Sequence

from vinedata.format import encode_json


def run_group(prog: str, description: str, commands: dict[str, tuple[str, str]],
              argv: Sequence[str] | None) -> int:
    """Parse `argv` for one command group; `commands` maps name -> (module, one-line help)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    argv = list(sys.argv[1:] if argv is None else argv)
    # Only the chosen subcommand's module is imported (help for the group lists all names).
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_) in commands.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    args = parser.parse_args(argv)
    return int(args._run(args) or 0)


def print_json(obj: Any) -> None:
    """Print one JSON document to stdout (numpy scalars and arrays allowed)."""
    sys.stdout.write(json.dumps(json.loads(encode_json(obj)), indent=2) + "\n")



def add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")


def add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print results as JSON")
