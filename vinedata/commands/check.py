"""`vine data check FILE.h5`: full validation of any vinedata file, one problem per line."""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="vinedata file (.h5): dataset, masks, clouds, skeletons or "
                                "pruning-weight export (validated by its root kind attribute)")


def run(args: argparse.Namespace) -> int:
    from vinedata.validate import validate

    problems = validate(args.file)
    if len(problems) == 1:
        # One problem (an unreadable file, say): one line, naming the file.
        line = problems[0]
        sys.stderr.write(f"vine data check: {line if line.startswith(str(args.file)) else f'{args.file}: {line}'}\n")
        return 1
    for line in problems:
        sys.stderr.write(f"{args.file}: {line}\n" if not line.startswith(str(args.file)) else line + "\n")
    if problems:
        sys.stderr.write(f"vine data check: {len(problems)} problem(s) in {args.file}\n")
        return 1
    print(f"{args.file}: ok")
    return 0
