"""Skeletonization methods by name: each a `skeleton.skeletonizer.Skeletonizer` with `run(points)`.

A name is a class and the parameters it fixes: `graph-nocycles`, the ablation without MST
cycle closure, is the graph method with `close_cycles=False`, here and nowhere else.
"""

from __future__ import annotations

import importlib
from typing import Any

# the graph method as the paper describes it
PAPER: dict[str, Any] = {"neighbour_radius_m": 0.025, "fit": "line", "prior_factor": 1.0,
                         "axis_radius_m": 0.0, "prune_redundant": False, "debias": False,
                         "radius_step_m": 0.0, "radius_huber": 0.0,
                         "smooth_iterations": 0, "bridge_m": 0.0, "loop_angle_deg": 180.0,
                         "barb_length_m": 0.03, "barb_noise": 0.0}

# name -> ("module:class", parameters the name fixes)
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "graph": ("skeleton.graph:GraphSkeletonizer", {}),  # the paper's graph-and-refine (§IV-C)
    "graph-nocycles": ("skeleton.graph:GraphSkeletonizer", {"close_cycles": False}),
    # the paper's own choices (§IV-C): r_s 25 mm, point-to-line fit, γ_p = k, none of our
    # added steps (the fit's Huber loss and point subset stay: docs/skeleton.md); every
    # change of ours is scored against it
    "graph-paper": ("skeleton.graph:GraphSkeletonizer", PAPER),
    "laplacian": ("skeleton.baselines.laplacian:LaplacianSkeletonizer", {}),  # Cao et al. 2010
    "adtree": ("skeleton.baselines.adtree:AdTreeSkeletonizer", {}),  # Du et al. 2019, re-implemented
}


def get_method(name: str, **params: Any):
    """The skeletonizer called `name`, with its fixed parameters and then `params`, checked."""
    from vinedata.errors import VineError

    if name not in METHODS:
        raise VineError(f"unknown skeleton method {name!r}; choose from {', '.join(METHODS)}")
    path, fixed = METHODS[name]
    module, cls = path.split(":")
    method = getattr(importlib.import_module(module), cls)(**fixed)
    unknown = sorted(set(params) - set(method.get_params()))
    if unknown:
        raise VineError(f"method {name}: unknown parameter {unknown[0]!r}; parameters are: "
                        f"{', '.join(method.get_params())}")
    method.set_params(**params)
    method.check_params()
    return method


def method_name(name: str, params: dict[str, Any]) -> str:
    """The registry name for method `name` run with `params`: the variant whose fixed
    parameters they set (graph with close_cycles=False is graph-nocycles), else `name`."""
    path = METHODS[name][0]
    for other, (other_path, fixed) in METHODS.items():
        if other_path == path and fixed and all(params.get(k) == v for k, v in fixed.items()):
            return other
    return name
