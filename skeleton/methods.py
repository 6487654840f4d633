"""Skeletonization methods by name: each is a class with `run(points) -> Skeleton`."""

from __future__ import annotations

import importlib
from typing import Any

METHODS = {
    "graph": "skeleton.graph:GraphSkeletonizer",  # the paper's graph-and-refine (§IV-C)
    "laplacian": "skeleton.baselines.laplacian:LaplacianSkeletonizer",  # Cao et al. 2010 baseline
    "adtree": "skeleton.baselines.adtree:AdTreeSkeletonizer",  # Du et al. 2019, re-implemented
}


def get_method(name: str, **params: Any):
    """Instantiate the skeletonizer called `name` with keyword parameters."""
    from vinedata.errors import VineError

    if name not in METHODS:
        raise VineError(f"unknown skeleton method {name!r}; choose from {', '.join(METHODS)}")
    module, cls = METHODS[name].split(":")
    return getattr(importlib.import_module(module), cls)(**params)
