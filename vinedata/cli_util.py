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
    # allow_abbrev=False: a prefix of one option must never be taken for another
    # (`convert --scans` was read as `--scans-table`)
    parser = argparse.ArgumentParser(prog=prog, description=description, allow_abbrev=False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    argv = list(sys.argv[1:] if argv is None else argv)
    # Only the chosen subcommand's module is imported (help for the group lists all names).
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_) in commands.items():
        p = sub.add_parser(name, help=help_, description=help_, allow_abbrev=False)
        if name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
            if getattr(mod, "PASSTHROUGH", False) and "--" in argv:
                # what follows `--` reaches the command unparsed, as args.passthrough
                # (argparse cannot keep it apart from positionals given before options)
                cut = argv.index("--")
                argv, rest = argv[:cut], argv[cut + 1:]
                p.set_defaults(passthrough=rest)
    args = parser.parse_args(argv)
    return int(args._run(args) or 0)


def print_json(obj: Any) -> None:
    """Print one JSON document to stdout (numpy scalars and arrays allowed)."""
    sys.stdout.write(json.dumps(json.loads(encode_json(obj)), indent=2) + "\n")



def add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")


def add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print results as JSON")
