"""PNG figures of one scan (matplotlib Agg): images, masks, disparity, true skeleton."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vinedata import format as F
from vinedata.palette import CLASS_COLOURS


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    from vinedata.atomic import atomic_path

    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return path


def mask_overlay(image: np.ndarray, mask: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """Class colours blended over an RGB image (background left as it is); unlabelled (255)
    pixels greyed."""
    out = image.astype(np.float32).copy()
    known = (mask != F.UNLABELLED) & (mask > 0) & (mask < len(F.CLASSES))
    col = CLASS_COLOURS[np.clip(mask, 0, len(F.CLASSES) - 1)].astype(np.float32)
    out[known] = (1 - alpha) * out[known] + alpha * col[known]
    unl = mask == F.UNLABELLED
    out[unl] = 0.5 * out[unl] + 0.5 * 128
    return np.clip(out, 0, 255).astype(np.uint8)


def oblique(points: np.ndarray, azimuth_deg: float = -25.0, elevation_deg: float = 15.0) -> np.ndarray:
    """Project world points (x along row, z up) to 2-D for an oblique view."""
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    right = np.array([np.cos(az), np.sin(az), 0.0])
    toward = np.array([-np.sin(az), np.cos(az), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    screen_up = np.cos(el) * up - np.sin(el) * toward
    return np.stack([points @ right, points @ screen_up], axis=1)


def skeleton_figure(sk: dict[str, np.ndarray], path: Path, title: str = "") -> Path:
    """The true skeleton in an oblique projection, coloured by class and vine."""
    from matplotlib.collections import LineCollection

    plt = _plt()
    nodes, edges = sk["nodes"], sk["edges"]
    xy = oblique(nodes)
    segs = xy[edges]
    voff = sk.get("vine_offset", np.zeros(len(edges), np.int8))
    ecls = sk.get("edge_class", np.full(len(edges), F.CANE, np.uint8))
    colours = np.where((ecls == F.CORDON)[:, None], [[0.15, 0.35, 0.9, 1.0]],
                       np.where((voff == 0)[:, None], [[0.85, 0.2, 0.1, 1.0]],
                                [[0.55, 0.55, 0.55, 0.8]]))
    # line width from radius, so cordon reads thicker than canes
    widths = np.clip(sk["radius"] * 250, 0.4, 6)
    fig, ax = plt.subplots(figsize=(10, 6))
    ax.add_collection(LineCollection(segs, colors=colours, linewidths=widths))
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("oblique x (m)")
    ax.set_ylabel("oblique up (m)")
    from matplotlib.lines import Line2D

    ax.legend(handles=[Line2D([], [], color=(0.85, 0.2, 0.1), label="1-year canes (this vine)"),
                       Line2D([], [], color=(0.55, 0.55, 0.55), label="neighbour canes"),
                       Line2D([], [], color=(0.15, 0.35, 0.9), lw=3, label="trunk and cordon")],
              loc="upper right", fontsize=8)
    ax.set_title(title or "true skeleton (oblique projection)")
    return _save(fig, path)


def scan_figures(dataset: str | os.PathLike, scan_id: str, out_dir: str | os.PathLike,
                 position: int = 3) -> list[Path]:
    """Write left images, mask overlays, disparity and (if known) the true skeleton."""
    from vinedata.errors import VineError
    from vinedata.store import VineFile

    plt = _plt()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise VineError(f"{out} exists and is not a folder")
    # Every input is checked before the folder is made: a refused run leaves nothing behind.
    if not 0 <= position < F.N_POSITIONS:
        raise VineError(f"--position must be in 0..{F.N_POSITIONS - 1}, got {position}")
    vf = VineFile(dataset, kind=F.KIND_DATASET)
    s = vf.scan(scan_id)
    written: list[Path] = []
    pairs = s.pairs
    if not pairs:
        raise VineError(f"{dataset}: scan {scan_id} has no images")
    out.mkdir(parents=True, exist_ok=True)
    # left images: all 7 positions of each pair
    fig, axes = plt.subplots(len(pairs), F.N_POSITIONS, figsize=(2.6 * F.N_POSITIONS, 2.4 * len(pairs)),
                             squeeze=False)
    for r, pair in enumerate(pairs):
        for k in range(F.N_POSITIONS):
            axes[r, k].imshow(s.image(pair, "left", k))
            axes[r, k].set_title(f"{pair} {k}", fontsize=8)
            axes[r, k].axis("off")
    fig.suptitle(f"{scan_id}: left images")
    written.append(_save(fig, out / f"{scan_id}_left.png"))
    # one position large: left, right, masks, disparity
    for pair in pairs:
        left = s.image(pair, "left", position)
        fig, axes = plt.subplots(2, 2, figsize=(11, 9))
        axes[0, 0].imshow(left)
        axes[0, 0].set_title(f"{pair} left, position {position}")
        axes[0, 1].imshow(s.image(pair, "right", position))
        axes[0, 1].set_title("right")
        if s.has_labels(pair):
            lab = s.labels(pair, position)
            axes[1, 0].imshow(mask_overlay(left, lab))
            axes[1, 0].set_title("labels" + ("" if s.labelled(pair)[position] else " (unlabelled)"))
        else:
            axes[1, 0].imshow(left)
            axes[1, 0].set_title("no labels")
        if s.has_disparity(pair):
            d = s.disparity(pair, position)
            im = axes[1, 1].imshow(d, cmap="turbo")
            fig.colorbar(im, ax=axes[1, 1], fraction=0.04, label="disparity (px)")
            axes[1, 1].set_title("disparity (NaN white)")
        for a in axes.ravel():
            a.axis("off")
        written.append(_save(fig, out / f"{scan_id}_{pair}_{position}.png"))
    # mask overlays of every labelled image
    fig, axes = plt.subplots(len(pairs), F.N_POSITIONS, figsize=(2.6 * F.N_POSITIONS, 2.4 * len(pairs)),
                             squeeze=False)
    for r, pair in enumerate(pairs):
        for k in range(F.N_POSITIONS):
            img = s.image(pair, "left", k)
            axes[r, k].imshow(mask_overlay(img, s.labels(pair, k)) if s.has_labels(pair) else img)
            axes[r, k].set_title(f"{pair} {k}", fontsize=8)
            axes[r, k].axis("off")
    fig.suptitle(f"{scan_id}: labels over the left images (grey: unlabelled)")
    written.append(_save(fig, out / f"{scan_id}_masks.png"))
    if s.has_truth:
        sk = s.truth_skeleton()
        attrs = s.attrs
        title = (f"{scan_id}: true skeleton, vigor {float(attrs.get('vigor', np.nan)):.2f}, "
                 f"pruning weight {s.pruning_weight_kg:.2f} kg")
        written.append(skeleton_figure(sk, out / f"{scan_id}_skeleton.png", title))
    return written
