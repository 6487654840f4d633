"""Argument helpers shared by the skeleton commands."""

from __future__ import annotations

import argparse
import json
import warnings
from contextlib import contextmanager


def add_method_args(p: argparse.ArgumentParser) -> None:
    from skeleton.methods import METHODS

    p.add_argument("--method", default="graph", choices=sorted(METHODS),
                   help="skeletonization method (default: graph, the paper's)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a method parameter, repeatable (e.g. --param voxel_m=0.01)")
    p.add_argument("--no-close-cycles", action="store_true",
                   help="graph method: keep the loops the MST broke open (the graph-nocycles variant)")


def parse_value(text: str):
    """A --param value: JSON (numbers, true/false, null, lists) or else a plain string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        low = text.lower()
        return {"true": True, "false": False}.get(low, text)


def method_params(args: argparse.Namespace) -> dict:
    from vinedata.errors import VineError

    params = {}
    for item in args.param:
        if "=" not in item:
            raise VineError(f"--param {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        params[k.strip()] = parse_value(v.strip())
    if args.no_close_cycles:
        if args.method != "graph":
            raise VineError("--no-close-cycles applies to --method graph only")
        params["close_cycles"] = False
    return params


def make_method(name: str, params: dict):
    """The method instance; an unknown name or parameter is one VineError line."""
    from skeleton.methods import get_method

    return get_method(name, **params)


def group_name(method: str, params: dict) -> str:
    """The name a skeleton is stored under: the registry's name for the method and params."""
    from skeleton.methods import method_name

    return method_name(method, params)


@contextmanager
def collected_warnings():
    """Collect warnings so a command can print each as one line (and put them in --json)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield caught


def warning_lines(caught) -> list[str]:
    seen, out = set(), []
    for w in caught:
        msg = str(w.message)
        if msg not in seen:
            seen.add(msg)
            out.append(msg)
    return out
