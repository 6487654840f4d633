"""Shared command-line plumbing: subcommand dispatch, JSON output, common options.

Each subcommand lives in its own module exposing `add_arguments(parser)` and
`run(args) -> int`; heavy imports happen inside `run`, so `--help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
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
    """Print one valid JSON document to stdout: numpy values allowed, paths as strings,
    NaN and infinities as null (progress and notes go to stderr, never here)."""
    sys.stdout.write(encode_json(obj, strict=True, indent=2) + "\n")
    sys.stdout.flush()



def add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing output files (without it, a command refuses before "
                        "any work when one of its outputs exists)")


def add_workers(p: argparse.ArgumentParser) -> None:
    """`--workers K`: the per-scan process pool (vinedata.parallel), the same on every command."""
    # checked by the library (vinedata.parallel.check_workers), as one line like every
    # other bad value, not by argparse (whose errors repeat the usage)
    p.add_argument("--workers", type=int, default=1, metavar="K",
                   help="processes working on scans in parallel (default 1)")


def add_scans(p: argparse.ArgumentParser) -> None:
    """`--scans A:B|ID,...`: the scan selection (vinedata.scans.select_scans) of every
    per-scan command."""
    p.add_argument("--scans", metavar="A:B|ID,...", default=None,
                   help="scans to process: an index range over the sorted scan ids (Python "
                        "slice: 0:2, 5:) or comma-separated scan ids (default: all)")


def add_scheduler(p: argparse.ArgumentParser) -> None:
    """`--scheduler ADDRESS|local`: the scans as Dask tasks instead of the process pool."""
    p.add_argument("--scheduler", metavar="ADDRESS|local", default=None,
                   help="run the scans on Dask: 'local' starts a local cluster of --workers "
                        "processes; an address (tcp://host:8786) uses a running scheduler, whose "
                        "workers must see the input and output paths (default: the process pool)")


def add_dask(p: argparse.ArgumentParser) -> None:
    """`--scheduler ADDRESS|local`, `--shards N`, `--keep-shards`: per-scan work as Dask
    tasks, one shard file each, merged at the end (vinedata.distributed), the same on every
    command."""
    add_scheduler(p)
    p.add_argument("--shards", type=int, metavar="N", default=None,
                   help="with --scheduler: split the scans into N shards, one Dask task and "
                        "one shard file (OUT.shards/) each (default: one per scan)")
    p.add_argument("--keep-shards", action="store_true",
                   help="with --scheduler: leave the shard folder after the merge (a later run "
                        "of the same command merges it again without redoing any shard)")


def add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print results as JSON")
