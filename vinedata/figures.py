"""PNG figures of one scan (matplotlib Agg): images, masks, disparity, true skeleton."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vinedata import format as F
from vinedata.palette import CLASS_COLOURS, UNKNOWN_COLOUR, legend_handles

# the true skeleton's colours: the palette's cane and cordon, and grey for the canes of
# neighbouring vines (not this vine's wood)
_CANE = CLASS_COLOURS[F.CANE] / 255.0
_CORDON = CLASS_COLOURS[F.CORDON] / 255.0
_NEIGHBOUR = np.array([0.55, 0.55, 0.55])


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str | os.PathLike, overwrite: bool = False, **savefig_kw) -> Path:
    """Write a matplotlib figure as PNG through the one atomic writer, then close it.

    Every PNG the project writes goes through here (previews, overlays, study figures).
    """
    import matplotlib.pyplot as plt

    from vinedata.atomic import atomic_path

    path = Path(path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        fig.savefig(tmp, format="png", **savefig_kw)
    plt.close(fig)
    return path


def _save(fig, path: Path, overwrite: bool = False) -> Path:
    return save_png(fig, path, overwrite, dpi=110, bbox_inches="tight")


def mask_overlay(image: np.ndarray, mask: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """Class colours (the palette) blended over an RGB image (background left as it is);
    unlabelled (255) pixels greyed towards the palette's unknown colour."""
    out = image.astype(np.float32).copy()
    known = (mask != F.UNLABELLED) & (mask > 0) & (mask < len(F.CLASSES))
    col = CLASS_COLOURS[np.clip(mask, 0, len(F.CLASSES) - 1)].astype(np.float32)
    out[known] = (1 - alpha) * out[known] + alpha * col[known]
    unl = mask == F.UNLABELLED
    out[unl] = 0.5 * out[unl] + 0.5 * UNKNOWN_COLOUR.astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


def oblique(points: np.ndarray, azimuth_deg: float = -25.0, elevation_deg: float = 15.0) -> np.ndarray:
    """Project world points (x along row, z up) to 2-D for an oblique view."""
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    right = np.array([np.cos(az), np.sin(az), 0.0])
    toward = np.array([-np.sin(az), np.cos(az), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    screen_up = np.cos(el) * up - np.sin(el) * toward
    return np.stack([points @ right, points @ screen_up], axis=1)


def _class_legend(fig, present: set[int]) -> None:
    """The palette's legend for the class ids drawn (255: unlabelled), below the figure."""
    handles = legend_handles(sorted(present), unknown_label="unlabelled")
    if handles:
        fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                   ncol=len(handles), fontsize=8, frameon=False)


def skeleton_figure(sk: dict[str, np.ndarray], path: Path, title: str = "",
                    overwrite: bool = False) -> Path:
    """The true skeleton in an oblique projection, coloured by class and vine."""
    from matplotlib.collections import LineCollection

    plt = _plt()
    nodes, edges = sk["nodes"], sk["edges"]
    xy = oblique(nodes)
    segs = xy[edges]
    voff = sk.get("vine_offset", np.zeros(len(edges), np.int8))
    ecls = sk.get("edge_class", np.full(len(edges), F.CANE, np.uint8))
    colours = np.where((ecls == F.CORDON)[:, None], [[*_CORDON, 1.0]],
                       np.where((voff == 0)[:, None], [[*_CANE, 1.0]], [[*_NEIGHBOUR, 0.8]]))
    # line width from radius, so cordon reads thicker than canes
    widths = np.clip(sk["radius"] * 250, 0.4, 6)
    fig, ax = plt.subplots(figsize=(10, 6))
    ax.add_collection(LineCollection(segs, colors=colours, linewidths=widths))
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("oblique x (m)")
    ax.set_ylabel("oblique up (m)")
    from matplotlib.lines import Line2D

    ax.legend(handles=[Line2D([], [], color=_CANE, label="1-year canes (this vine)"),
                       Line2D([], [], color=_NEIGHBOUR, label="neighbour canes"),
                       Line2D([], [], color=_CORDON, lw=3, label="trunk and cordon")],
              loc="upper right", fontsize=8)
    ax.set_title(title or "true skeleton (oblique projection)")
    return _save(fig, path, overwrite)


def figure_names(scan_id: str, pairs, position: int, truth: bool) -> list[str]:
    """The files `scan_figures` writes for a scan, in order (known before any is drawn)."""
    return ([f"{scan_id}_left.png"] + [f"{scan_id}_{pair}_{position}.png" for pair in pairs]
            + [f"{scan_id}_masks.png"] + ([f"{scan_id}_skeleton.png"] if truth else []))


def scan_figures(dataset: str | os.PathLike, scan_id: str, out_dir: str | os.PathLike,
                 position: int = 3, overwrite: bool = False) -> list[Path]:
    """Write left images, mask overlays, disparity and (if known) the true skeleton.

    Like every output, existing figures are refused (before anything is drawn) unless
    `overwrite`; figures that show classes carry the palette's legend.
    """
    from vinedata.atomic import check_outputs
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
    pairs = s.pairs
    if not pairs:
        raise VineError(f"{dataset}: scan {scan_id} has no images")
    names = [out / n for n in figure_names(scan_id, pairs, position, s.has_truth)]
    check_outputs(names, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    save = iter(names)
    written: list[Path] = []
    # left images: all 7 positions of each pair (photographs: no class colours, no legend)
    fig, axes = plt.subplots(len(pairs), F.N_POSITIONS, figsize=(2.6 * F.N_POSITIONS, 2.4 * len(pairs)),
                             squeeze=False)
    for r, pair in enumerate(pairs):
        for k in range(F.N_POSITIONS):
            axes[r, k].imshow(s.image(pair, "left", k))
            axes[r, k].set_title(f"{pair} {k}", fontsize=8)
            axes[r, k].axis("off")
    fig.suptitle(f"{scan_id}: left images")
    written.append(_save(fig, next(save), overwrite))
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
            _class_legend(fig, set(np.unique(lab).tolist()) - {F.BACKGROUND})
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
        written.append(_save(fig, next(save), overwrite))
    # mask overlays of every labelled image
    fig, axes = plt.subplots(len(pairs), F.N_POSITIONS, figsize=(2.6 * F.N_POSITIONS, 2.4 * len(pairs)),
                             squeeze=False)
    present: set[int] = set()
    for r, pair in enumerate(pairs):
        for k in range(F.N_POSITIONS):
            img = s.image(pair, "left", k)
            if s.has_labels(pair):
                lab = s.labels(pair, k)
                present |= set(np.unique(lab).tolist())
                img = mask_overlay(img, lab)
            axes[r, k].imshow(img)
            axes[r, k].set_title(f"{pair} {k}", fontsize=8)
            axes[r, k].axis("off")
    fig.suptitle(f"{scan_id}: labels over the left images (grey: unlabelled)")
    _class_legend(fig, present - {F.BACKGROUND})
    written.append(_save(fig, next(save), overwrite))
    if s.has_truth:
        sk = s.truth_skeleton()
        attrs = s.attrs
        title = (f"{scan_id}: true skeleton, vigor {float(attrs.get('vigor', np.nan)):.2f}, "
                 f"pruning weight {s.pruning_weight_kg:.2f} kg")
        written.append(skeleton_figure(sk, next(save), title, overwrite))
    return written
