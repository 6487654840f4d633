"""Figures of skeletons and their evaluation: one colour per method, legends on every figure.

Class colours come from `vinedata.palette` (the one class palette); `METHOD_COLOURS` is the
one palette of methods and models, shared by the skeleton figures (`skeleton show`, the
Fig. 7 comparison) and the vigor figures, so a method has the same colour everywhere.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import numpy as np

from vinedata.figures import save_png

from skeleton.model import Skeleton

VIEWS = (("front (x–z)", 0, 2), ("top (x–y)", 0, 1))

# methods of `skeleton.methods`, the truth, and the vigor models of Table I and Fig. 8
METHOD_COLOURS = {
    "graph": "#1b9e77", "graph-paper": "#b3de69", "graph-nocycles": "#66c2a5", "laplacian": "#d95f02",
    "adtree": "#7570b3", "truth": "#555555",
    "ours": "#1b9e77", "cane pixel count (Millan 2019)": "#e7298a",
    "cane surface area (Kicherer 2017)": "#e6ab02", "ceiling: true features": "#555555",
    "true cane volume alone": "#a6761d", "drop one": "#7fa7d9",
}


def method_colour(name: str) -> str:
    """The colour of a method or model: fixed for the known ones, stable for any other."""
    if name in METHOD_COLOURS:
        return METHOD_COLOURS[name]
    import matplotlib

    r, g, b, _ = matplotlib.colormaps["tab10"](zlib.crc32(name.encode()) % 10)
    return f"#{int(r * 255):02x}{int(g * 255):02x}{int(b * 255):02x}"


def method_legend(names) -> list:
    """matplotlib legend patches, one per method, in the given order."""
    from matplotlib.patches import Patch

    return [Patch(color=method_colour(n), label=n) for n in names]


def skeleton_png(sk: Skeleton, out: str | os.PathLike, cloud: np.ndarray | None = None,
                 title: str | None = None, max_points: int = 200_000, overwrite: bool = True,
                 seed: int = 0, cloud_classes: np.ndarray | None = None) -> Path:
    """Draw `sk` (segments coloured by cluster, width by radius) over `cloud`.

    The cloud's dots take their class colours (`vinedata.palette`) when `cloud_classes`
    is given, else grey; the legend names the classes drawn and the skeleton.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from vinedata.palette import class_colours, legend_handles

    fig, axes = plt.subplots(1, 2, figsize=(14, 6), dpi=110)
    dots = None
    if cloud is not None and len(cloud):
        cloud = np.asarray(cloud)
        keep = np.arange(len(cloud))
        if len(cloud) > max_points:  # a dot per point is unreadable past this anyway
            keep = np.sort(np.random.default_rng(seed).choice(len(cloud), max_points,
                                                              replace=False))
        cloud = cloud[keep]
        if cloud_classes is not None:
            cloud_classes = np.asarray(cloud_classes)[keep]
            dots = class_colours(cloud_classes) / 255.0
    cmap = plt.get_cmap("tab20")
    colors = cmap(sk.cluster % 20) if len(sk.cluster) else np.zeros((0, 4))
    # line width in points from radius: 1 mm -> 0.6 pt, 20 mm -> 3.5 pt (readable, ordered)
    widths = 0.45 + 150.0 * sk.radius if len(sk.radius) else []
    for ax, (name, i, j) in zip(axes, VIEWS):
        if cloud is not None and len(cloud):
            ax.scatter(cloud[:, i], cloud[:, j], s=0.6 if dots is not None else 0.2,
                       linewidths=0, rasterized=True, c=dots if dots is not None else "0.75",
                       alpha=0.5 if dots is not None else 1.0)
        if len(sk.edges):
            segs = sk.nodes[sk.edges][:, :, [i, j]]
            ax.add_collection(LineCollection(segs, colors=colors, linewidths=widths))
        ax.set_aspect("equal")
        ax.autoscale()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("zy"[j == 1] + " (m)")
        ax.set_title(name)
    # the legend's line takes the colour of the largest cluster (the one most drawn)
    big = int(np.bincount(sk.cluster).argmax()) if len(sk.cluster) else 0
    handles = [Line2D([], [], color=cmap(big % 20), lw=2,
                      label=f"skeleton: {sk.n_clusters} clusters, one colour each, "
                            "width ∝ radius")]
    if cloud is not None and len(cloud):
        if cloud_classes is not None:
            handles += [Patch(color=h.get_facecolor(), label=f"{h.get_label()} points")
                        for h in legend_handles(np.unique(cloud_classes))]
        else:
            handles.append(Patch(color="0.75", label="cloud points"))
    axes[0].legend(handles=handles, fontsize=7, loc="best", markerscale=4)
    head = title or "skeleton"
    fig.suptitle(f"{head}: {len(sk.edges)} segments, {sk.n_clusters} clusters, "
                 f"{sk.length_m:.2f} m" + (f", {len(cloud)} points shown" if cloud is not None else ""))
    fig.tight_layout()
    return save_png(fig, out, overwrite)


def overlay_legend(rgb: np.ndarray) -> np.ndarray:
    """An overlay picture (Fig. 6 colours) with a legend strip below it naming each colour."""
    import cv2

    from skeleton.evaluate.reproject import GREEN, ORANGE, RED

    h, w = rgb.shape[:2]
    entries = (("skeleton on cane", GREEN), ("cane, no skeleton", ORANGE),
               ("skeleton, no cane", RED))
    scale = max(0.3, min(0.6, w / 700))
    row = int(round(24 * scale / 0.5))
    strip = np.full((row * len(entries) + 4, w, 3), 255, np.uint8)
    for k, (label, colour) in enumerate(entries):
        y0 = 2 + k * row
        cv2.rectangle(strip, (4, y0 + 2), (4 + row - 4, y0 + row - 2), colour, -1)
        cv2.putText(strip, label, (row + 4, y0 + row - 5), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([rgb, strip])
