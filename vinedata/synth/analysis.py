"""Measurements on true skeletons: how often distinct canes touch (proximity loops)."""

from __future__ import annotations

import numpy as np

from vinedata import format as F
from vinedata.geometry import edge_samples


def cane_contacts(skeleton: dict[str, np.ndarray], gap_m: float = 0.01, step_m: float = 0.004,
                  base_m: float = 0.05, vine_offsets: tuple[int, ...] | None = None) -> int:
    """Number of pairs of distinct canes whose surfaces pass within `gap_m` of each other.

    Canes are told apart by `cane_id` (a lateral shares its parent's id). Near the node
    where a cane joins other wood (its spur) every cane is in contact with its siblings, so
    points within `base_m` of such a node are left out. `vine_offsets` restricts the count
    to canes of those vines (e.g. (0,) for this vine's own canes); default all.
    """
    nodes, edges = skeleton["nodes"], skeleton["edges"]
    keep = skeleton["edge_class"] == F.CANE
    if vine_offsets is not None:
        keep &= np.isin(skeleton["vine_offset"], vine_offsets)
    if not keep.any():
        return 0
    cid = skeleton["cane_id"]
    # nodes shared by a cane and any edge of another cane id (or of old wood) are joints
    owners: dict[int, set] = {}
    for (u, v), c, k in zip(edges, cid, keep):
        tag = int(c) if k else -1
        owners.setdefault(int(u), set()).add(tag)
        owners.setdefault(int(v), set()).add(tag)
    joints = np.array([u for u, s in owners.items() if len(s) > 1], int)
    pts, which = edge_samples(nodes, edges[keep], step_m)  # both ends of each edge
    rad = skeleton["radius"][keep][which]
    ids = cid[keep][which]
    from scipy.spatial import cKDTree

    if len(joints):
        d, _ = cKDTree(nodes[joints]).query(pts)
        far = d > base_m
        pts, ids, rad = pts[far], ids[far], rad[far]
    if len(pts) < 2:
        return 0
    tree = cKDTree(pts)
    pairs = tree.query_pairs(gap_m + 2 * float(rad.max()), output_type="ndarray")
    if not len(pairs):
        return 0
    i, j = pairs[:, 0], pairs[:, 1]
    distinct = ids[i] != ids[j]
    i, j = i[distinct], j[distinct]
    gap = np.linalg.norm(pts[i] - pts[j], axis=1) - rad[i] - rad[j]
    close = gap <= gap_m
    a, b = ids[i][close], ids[j][close]
    return len({(min(x, y), max(x, y)) for x, y in zip(a.tolist(), b.tolist())})
