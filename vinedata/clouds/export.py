"""A scan's cloud out of the clouds file: PLY subsets for viewers, and a class-coloured preview."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vinedata import format as F
from vinedata.clouds.file import ScanCloud
from vinedata.errors import VineError
from vinedata.palette import class_colours, legend_handles

SUBSETS = {"all": (), "cane": (F.CANE,), "cordon": (F.CORDON,), "vine": (F.CANE, F.CORDON)}


COLOR_BY = ("class", "image")


def export_ply(cloud: ScanCloud, out: str | os.PathLike, subset: str = "all",
               color_by: str = "class", overwrite: bool = False) -> Path:
    """Write one subset (all, cane, cordon, vine) of a scan's cloud as a PLY file, atomically.

    `color_by`: `class` (the palette of every figure and preview) or `image` (the colour
    the camera saw)."""
    import open3d as o3d

    from vinedata.atomic import atomic_path

    if subset not in SUBSETS:
        raise VineError(f"unknown subset {subset!r}; choose from {sorted(SUBSETS)}")
    if color_by not in COLOR_BY:
        raise VineError(f"unknown PLY colouring {color_by!r}; choose from {', '.join(COLOR_BY)}")
    keep = cloud.mask(*SUBSETS[subset]) if SUBSETS[subset] else np.ones(len(cloud), bool)
    rgb = cloud.colors if color_by == "image" else class_colours(cloud.classes)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(cloud.points[keep].astype(np.float64))
    pc.colors = o3d.utility.Vector3dVector(rgb[keep].astype(np.float64) / 255.0)
    out = Path(out)
    with atomic_path(out, overwrite) as tmp:
        # open3d picks the writer by extension, so the temporary name must end in .ply.
        tmp_ply = tmp.with_suffix(".ply")
        if not o3d.io.write_point_cloud(str(tmp_ply), pc, write_ascii=False):
            raise VineError(f"{out}: open3d could not write the PLY file")
        os.replace(tmp_ply, tmp)
    return out


def preview_png(cloud: ScanCloud, out: str | os.PathLike, max_points: int = 150_000,
                overwrite: bool = False) -> Path:
    """A PNG of a scan's cloud coloured by class: front (x-z) and top (x-y) views."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(0)
    idx = np.arange(len(cloud))
    if len(idx) > max_points:
        idx = np.sort(rng.choice(idx, max_points, replace=False))
    pts, cls = cloud.points[idx], cloud.classes[idx]
    rgb = class_colours(cls) / 255.0
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    for ax, (a, b, name) in zip(axes, ((0, 2, "front (x along row, z up)"),
                                       (0, 1, "top (x along row, y towards vine)"))):
        ax.scatter(pts[:, a], pts[:, b], c=rgb, s=0.3, linewidths=0, rasterized=True)
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
    # ids outside the class table (unlabelled pixels, dilation's discards): one grey entry
    axes[1].legend(handles=legend_handles(np.unique(cls)), loc="upper right", fontsize=8)
    fig.suptitle(f"scan {cloud.scan_id}: {len(cloud)} points")
    fig.tight_layout()
    from vinedata.figures import save_png

    return save_png(fig, out, overwrite, dpi=110)


__all__ = ["COLOR_BY", "SUBSETS", "export_ply", "preview_png"]
