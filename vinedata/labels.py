"""Polygon labels: masks to polygons (as an annotator would draw them) and back.

A polygon is a dict {"label": class name, "points": [[x, y], ...], "holes": [[[x, y], ...]],
"instance": int}; x is the column and y the row, in pixels, pixel centres at integers.
"""

from __future__ import annotations

from typing import Iterable

import cv2
import numpy as np

from vinedata import format as F
from vinedata.errors import VineError

# Where polygons overlap, the class drawn last wins: cane over everything, leaf over cordon
# and post (the release's annotation rule); sign and post below.
PAINT_ORDER: tuple[int, ...] = (F.BACKGROUND, F.SIGN, F.POST, F.CORDON, F.LEAF, F.CANE)


def mask_to_polygons(classes: np.ndarray, instances: np.ndarray | None = None,
                     min_area_px: float = 2.0, epsilon_px: float = 0.0) -> list[dict]:
    """Outline every instance (or connected region) of every non-background class.

    Outer contours become polygons and inner contours their holes. `epsilon_px` > 0
    simplifies outlines with Douglas-Peucker, like a human annotator's coarser clicks.
    """
    polys: list[dict] = []
    if instances is None:
        instances = np.zeros(classes.shape, np.int32)
    for cid in range(1, len(F.CLASSES)):
        cls_mask = classes == cid
        if not cls_mask.any():
            continue
        for inst in np.unique(instances[cls_mask]):
            m = (cls_mask & (instances == inst)).astype(np.uint8)
            contours, hierarchy = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
            if hierarchy is None:
                continue
            hierarchy = hierarchy[0]
            for i, c in enumerate(contours):
                if hierarchy[i][3] != -1:
                    continue  # a hole; attached to its parent below
                if epsilon_px > 0:
                    c = cv2.approxPolyDP(c, epsilon_px, True)
                if len(c) < 3 and cv2.contourArea(c) < min_area_px:
                    # thin 1-2 px slivers: keep them as degenerate outlines only if they have
                    # pixels at all, padded to three points so every polygon is valid
                    if len(c) == 0:
                        continue
                pts = c[:, 0, :].tolist()
                while len(pts) < 3:
                    pts.append(pts[-1])
                holes = []
                j = hierarchy[i][2]
                while j != -1:
                    h = contours[j]
                    if epsilon_px > 0:
                        h = cv2.approxPolyDP(h, epsilon_px, True)
                    if len(h) >= 3:
                        holes.append(h[:, 0, :].tolist())
                    j = hierarchy[j][0]
                polys.append({"label": F.CLASSES[cid], "points": pts, "holes": holes,
                              "instance": int(inst)})
    return polys


def _ring(points: Iterable, where: str) -> np.ndarray:
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise VineError(f"{where}: polygon points are not numbers") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 3:
        raise VineError(f"{where}: a polygon needs at least three [x, y] points, got shape "
                        f"{arr.shape}")
    if not np.isfinite(arr).all():
        raise VineError(f"{where}: polygon has non-finite coordinates")
    return arr


def rasterize_polygons(polygons: list[dict], shape: tuple[int, int],
                       fill: int = F.BACKGROUND, where: str = "polygons") -> np.ndarray:
    """Class mask (H, W) uint8 from polygons, with the overlap priority of PAINT_ORDER.

    Self-intersecting outlines are filled by the even-odd rule of OpenCV's scanline fill,
    so each lobe of a bow-tie is filled; points outside the image are clipped. Pixels no
    polygon covers get `fill` (background, or UNLABELLED for partial annotations).
    """
    h, w = shape
    out = np.full((h, w), fill, np.uint8)
    rank = {c: i for i, c in enumerate(PAINT_ORDER)}
    ordered = []
    for k, p in enumerate(polygons):
        label = p.get("label")
        if label not in F.CLASS_ID:
            raise VineError(f"{where}[{k}]: unknown label {label!r}")
        ordered.append((rank[F.CLASS_ID[label]], k, p))
    ordered.sort(key=lambda t: (t[0], t[1]))
    # Fixed-point coordinates keep sub-pixel vertices from snapping differently per ring.
    shift = 4
    scale = 1 << shift
    for _, k, p in ordered:
        cid = F.CLASS_ID[p["label"]]
        layer = np.zeros((h, w), np.uint8)
        outer = _ring(p["points"], f"{where}[{k}]")
        cv2.fillPoly(layer, [np.round(outer * scale).astype(np.int32)], 1, cv2.LINE_8, shift)
        # fillPoly leaves out some boundary pixels of thin shapes; drawing the outline too
        # makes a rasterised annotator outline cover the pixels it passes through.
        cv2.polylines(layer, [np.round(outer * scale).astype(np.int32)], True, 1, 1,
                      cv2.LINE_8, shift)
        for hole in p.get("holes", []) or []:
            ring = np.round(_ring(hole, f"{where}[{k}] hole") * scale).astype(np.int32)
            hole_layer = np.zeros((h, w), np.uint8)
            cv2.fillPoly(hole_layer, [ring], 1, cv2.LINE_8, shift)
            # the hole's own outline pixels belong to the polygon (contours run on the
            # object's pixels), so only the strict interior is removed
            cv2.polylines(hole_layer, [ring], True, 0, 1, cv2.LINE_8, shift)
            layer[hole_layer > 0] = 0
        out[layer > 0] = cid
    return out
