"""PNG of a skeleton over its cloud: front (x–z) and top (x–y) views, one colour per cluster."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vinedata.atomic import atomic_path

from skeleton.model import Skeleton

VIEWS = (("front (x–z)", 0, 2), ("top (x–y)", 0, 1))


def skeleton_png(sk: Skeleton, out: str | os.PathLike, cloud: np.ndarray | None = None,
                 title: str | None = None, max_points: int = 200_000, overwrite: bool = True,
                 seed: int = 0) -> Path:
    """Draw `sk` (segments coloured by cluster, width by radius) over `cloud` (grey dots)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    fig, axes = plt.subplots(1, 2, figsize=(14, 6), dpi=110)
    if cloud is not None and len(cloud):
        cloud = np.asarray(cloud)
        if len(cloud) > max_points:  # a dot per point is unreadable past this anyway
            cloud = cloud[np.random.default_rng(seed).choice(len(cloud), max_points, replace=False)]
    cmap = plt.get_cmap("tab20")
    colors = cmap(sk.cluster % 20) if len(sk.cluster) else np.zeros((0, 4))
    # line width in points from radius: 1 mm -> 0.6 pt, 20 mm -> 3.5 pt (readable, ordered)
    widths = 0.45 + 150.0 * sk.radius if len(sk.radius) else []
    for ax, (name, i, j) in zip(axes, VIEWS):
        if cloud is not None and len(cloud):
            ax.scatter(cloud[:, i], cloud[:, j], s=0.2, c="0.75", linewidths=0, rasterized=True)
        if len(sk.edges):
            segs = sk.nodes[sk.edges][:, :, [i, j]]
            ax.add_collection(LineCollection(segs, colors=colors, linewidths=widths))
        ax.set_aspect("equal")
        ax.autoscale()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("zy"[j == 1] + " (m)")
        ax.set_title(name)
    head = title or "skeleton"
    fig.suptitle(f"{head}: {len(sk.edges)} segments, {sk.n_clusters} clusters, "
                 f"{sk.length_m:.2f} m" + (f", {len(cloud)} points shown" if cloud is not None else ""))
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out, overwrite=overwrite) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return out
