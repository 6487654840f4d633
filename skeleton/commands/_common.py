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
    """The method instance, with unknown parameter names reported in one line."""
    import dataclasses
    import inspect

    from vinedata.errors import VineError

    from skeleton.methods import METHODS, get_method

    try:
        return get_method(name, **params)
    except TypeError as e:
        module, cls = METHODS[name].split(":")
        import importlib

        klass = getattr(importlib.import_module(module), cls)
        names = ([f.name for f in dataclasses.fields(klass)] if dataclasses.is_dataclass(klass)
                 else [n for n in inspect.signature(klass).parameters if n != "self"])
        raise VineError(f"method {name}: bad parameter ({e}); parameters are: "
                        f"{', '.join(names)}") from None


def group_name(method: str, params: dict) -> str:
    """The name a skeleton is stored under: the method, or graph-nocycles for that variant."""
    return "graph-nocycles" if method == "graph" and params.get("close_cycles") is False else method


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
