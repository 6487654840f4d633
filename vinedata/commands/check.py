"""`vine data check FILE.h5 [--json]`: full validation of any vinedata file, one problem per line."""

from __future__ import annotations

import argparse
import sys

from vinedata.cli_util import add_json, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="vinedata file (.h5): dataset, masks, clouds, skeletons or "
                                "pruning-weight export (validated by its root kind attribute)")
    add_json(p)


def _kind(path: str) -> str | None:
    """The file's root kind attribute, for the JSON report (None where unreadable)."""
    import h5py

    from vinedata import format as F

    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get(F.A_KIND, F.KIND_DATASET))
    except (OSError, ValueError):
        return None


def run(args: argparse.Namespace) -> int:
    from vinedata.validate import validate

    name = str(args.file)
    problems = validate(args.file)
    if args.json:
        # the report is the result here: one document on stdout, exit 1 when not ok
        print_json({"file": name, "kind": _kind(name), "ok": not problems,
                    "problems": list(problems)})
        return 1 if problems else 0
    if len(problems) == 1:
        # One problem (an unreadable file, say): one line, naming the file.
        line = problems[0]
        sys.stderr.write(f"vine data check: {line if line.startswith(name) else f'{name}: {line}'}\n")
        return 1
    for line in problems:
        sys.stderr.write(f"{name}: {line}\n" if not line.startswith(name) else line + "\n")
    if problems:
        sys.stderr.write(f"vine data check: {len(problems)} problem(s) in {name}\n")
        return 1
    print(f"{name}: ok")
    return 0
