"""Reading skeletons files (`vine skeleton batch`) by the format's names, without `skeleton`.

A skeletons file (HDF5, root attr kind="skeletons") holds per scan and method the arrays
`/scans/<id>/<method>/{nodes,edges,radius,cluster}` (paths from `format.skeleton_path`),
with the method's parameters as JSON in the method group's `params` attribute. The reader
lives here, below `skeleton`, so that `vinedata` (the pruning-weight export) and
`skeleton.io` (which wraps the arrays in a `Skeleton`) share one implementation.
"""

from __future__ import annotations

import json
import os

import numpy as np

from vinedata import format as F
from vinedata.errors import FormatError, VineError

KIND = "skeletons"
A_METHOD_PARAMS = F.A_PARAMS


def open_skeletons(path: str | os.PathLike):
    """Open a skeletons file for reading (an h5py.File), checking its format and kind."""
    from vinedata.store import open_derived

    return open_derived(path, KIND, "expected output of 'vine skeleton batch'")


def read_skeleton_arrays(f, scan_id: str, method: str,
                         path: str | os.PathLike | None = None) -> dict:
    """One scan's skeleton of one method from a file opened by `open_skeletons`.

    Returns nodes (N,3) float64, edges (M,2) int64, radius (M,) float64, cluster (M,)
    int64 and params (dict), checked for consistency.
    """
    path = path if path is not None else f.filename
    gp = F.skeleton_path(scan_id, method)
    if F.scan_path(scan_id) not in f:
        raise VineError(f"{path}: no scan {scan_id!r}")
    if gp not in f:
        have = ", ".join(sorted(f[F.scan_path(scan_id)].keys())) or "none"
        raise VineError(f"{path}: scan {scan_id}: no skeleton of method {method!r} (has {have})")
    g = f[gp]
    try:
        arrs = {k: g[k][()] for k in F.SKELETON_ARRAYS}
    except KeyError as e:
        raise FormatError(f"{path}: scan {scan_id} method {method}: missing {e}") from None
    params = json.loads(g.attrs.get(A_METHOD_PARAMS, "{}") or "{}")
    nodes = np.asarray(arrs["nodes"], np.float64).reshape(-1, 3)
    edges = np.asarray(arrs["edges"], np.int64).reshape(-1, 2)
    radius = np.asarray(arrs["radius"], np.float64).reshape(-1)
    cluster = np.asarray(arrs["cluster"], np.int64).reshape(-1)
    if len(radius) != len(edges) or len(cluster) != len(edges) or \
            (edges.size and (edges.min() < 0 or edges.max() >= len(nodes))):
        raise FormatError(f"{path}: scan {scan_id} method {method}: inconsistent skeleton arrays")
    return {"nodes": nodes, "edges": edges, "radius": radius, "cluster": cluster,
            "params": params}


__all__ = ["A_METHOD_PARAMS", "KIND", "open_skeletons", "read_skeleton_arrays"]
