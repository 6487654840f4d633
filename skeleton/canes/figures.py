"""One PNG per scan: the canes over the cloud, coloured by source vine, cut points marked."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from skeleton.canes.model import LEFT_NEIGHBOUR, RIGHT_NEIGHBOUR, THIS_VINE, VineCanes

COLOURS = {THIS_VINE: "#1b7837", LEFT_NEIGHBOUR: "#e08214", RIGHT_NEIGHBOUR: "#7b3294"}
LABELS = {THIS_VINE: "this vine", LEFT_NEIGHBOUR: "left neighbour",
          RIGHT_NEIGHBOUR: "right neighbour"}


def plot_canes(vc: VineCanes, path: str | os.PathLike, points: np.ndarray | None = None,
               overwrite: bool = False) -> Path:
    """Front view (x along the row, z up) and top view (x, y) of a cane model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vinedata.atomic import atomic_path

    fig, axes = plt.subplots(2, 1, figsize=(12, 9), height_ratios=[2, 1], sharex=True)
    for ax, (i, j), name in zip(axes, ((0, 2), (0, 1)), ("front (x, z)", "top (x, y)")):
        if points is not None and len(points):
            p = points[:: max(1, len(points) // 40000)]
            ax.scatter(p[:, i], p[:, j], s=0.2, c="0.8", rasterized=True, linewidths=0)
        for c in vc.canes:
            ax.plot(c.polyline[:, i], c.polyline[:, j], color=COLOURS[c.source_vine],
                    lw=1.4 if c.parent is None else 0.8, ls="-" if c.attached else ":")
        bases = np.array([c.base for c in vc.canes if c.attached and c.parent is None])
        if len(bases):
            ax.scatter(bases[:, i], bases[:, j], s=8, c="k", marker="o", zorder=3)
        if vc.cuts:
            cp = np.array([c.position for c in vc.cuts])
            keep = np.array([c.keep_nodes > 0 for c in vc.cuts])
            ax.scatter(cp[keep, i], cp[keep, j], s=40, c="red", marker="x", zorder=4)
            ax.scatter(cp[~keep, i], cp[~keep, j], s=40, facecolors="none", edgecolors="red",
                       marker="o", zorder=4)
        lo, hi = vc.cordon_extent_x
        ax.axvspan(lo, hi, color=COLOURS[THIS_VINE], alpha=0.05)
        ax.set_aspect("equal")
        ax.set_ylabel(f"{'z' if j == 2 else 'y'} (m)")
        ax.set_title(name, fontsize=9, loc="left")
    axes[1].set_xlabel("x along the row (m)")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=COLOURS[k], label=LABELS[k]) for k in COLOURS]
    handles += [Line2D([], [], color="0.3", ls=":", label="fragment (base not seen)"),
                Line2D([], [], color="red", marker="x", ls="", label="cut (nodes kept)"),
                Line2D([], [], color="red", marker="o", mfc="none", ls="",
                       label="cut at base (cane removed)")]
    axes[0].legend(handles=handles, fontsize=7, loc="upper right")
    s = vc.summary()
    rule = vc.rule.get("rule", "none")
    fig.suptitle(f"{vc.scan_id}: {s['own_canes']} canes of this vine, {s['neighbour_canes']} of "
                 f"neighbours; rule {rule}: {s['cuts']} cuts, {s['kept_nodes']} nodes kept",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path
