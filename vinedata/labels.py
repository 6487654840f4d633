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


def winding_numbers(ring: np.ndarray, shape: tuple[int, int]
                    ) -> tuple[int, int, np.ndarray] | None:
    """Winding number of a closed ring about each pixel centre of its bounding box (clipped
    to the image): (row0, col0, int32 array), or None if the box misses the image.

    Half-open in y and x, so a vertex or an edge through a pixel centre counts once.
    """
    h, w = shape
    ring = np.asarray(ring, np.float64)
    x0, y0 = ring[:, 0], ring[:, 1]
    x1, y1 = np.concatenate([x0[1:], x0[:1]]), np.concatenate([y0[1:], y0[:1]])
    live = y0 != y1
    x0, y0, x1, y1 = x0[live], y0[live], x1[live], y1[live]
    if not len(x0):
        return None
    r0 = max(0, int(np.ceil(min(y0.min(), y1.min()))))
    r1 = min(h - 1, int(np.floor(max(y0.max(), y1.max()))))
    c0 = max(0, int(np.ceil(min(x0.min(), x1.min()))))
    c1 = min(w - 1, int(np.floor(max(x0.max(), x1.max()))))
    if r0 > r1 or c0 > c1:
        return None
    ys = np.arange(r0, r1 + 1, dtype=np.float64)[:, None]
    hit = (ys >= np.minimum(y0, y1)) & (ys < np.maximum(y0, y1))
    rows, edges = np.nonzero(hit)
    t = (ys[rows, 0] - y0[edges]) / (y1[edges] - y0[edges])
    xc = x0[edges] + t * (x1[edges] - x0[edges])
    # a crossing at x adds its direction to every pixel centre c >= x of its row
    cols = np.clip(np.ceil(xc).astype(np.int64) - c0, 0, c1 - c0 + 1)
    nr, nc = r1 - r0 + 1, c1 - c0 + 2
    diff = np.bincount(rows * nc + cols, weights=np.where(y1[edges] > y0[edges], 1.0, -1.0),
                       minlength=nr * nc).reshape(nr, nc)
    return r0, c0, np.cumsum(diff, axis=1)[:, :-1].astype(np.int32)


# Fixed-point coordinates keep sub-pixel vertices from snapping differently per ring.
_SHIFT = 4


def _outline(ring: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The pixels a ring's outline passes through (OpenCV's 8-connected lines)."""
    layer = np.zeros(shape, np.uint8)
    cv2.polylines(layer, [np.round(ring * (1 << _SHIFT)).astype(np.int32)], True, 1, 1,
                  cv2.LINE_8, _SHIFT)
    return layer > 0


def _nonzero(ring: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    out = np.zeros(shape, bool)
    wn = winding_numbers(ring, shape)
    if wn is not None:
        r0, c0, wind = wn
        out[r0:r0 + wind.shape[0], c0:c0 + wind.shape[1]] = wind != 0
    return out


def _fill_window(outer: np.ndarray, holes: list[np.ndarray], shape: tuple[int, int]
                 ) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """fill_polygon's pixels within the window of the image its rings span (plus one
    pixel), so that a small polygon on a large image costs its own size."""
    pts = np.concatenate([outer, *holes])
    h, w = shape
    r0, r1 = max(0, int(np.floor(pts[:, 1].min())) - 1), min(h, int(np.ceil(pts[:, 1].max())) + 2)
    c0, c1 = max(0, int(np.floor(pts[:, 0].min())) - 1), min(w, int(np.ceil(pts[:, 0].max())) + 2)
    if r0 >= r1 or c0 >= c1:
        return None
    # whole-pixel shifts: the same fixed-point vertices, so the same pixels as on the image
    off, win = np.array([c0, r0], np.float64), (r1 - r0, c1 - c0)
    layer = _nonzero(outer - off, win) | _outline(outer - off, win)
    for hole in holes:
        ring = hole - off
        layer &= ~(_nonzero(ring, win) & ~_outline(ring, win))
    return (slice(r0, r1), slice(c0, c1)), layer


def fill_polygon(points: Iterable, shape: tuple[int, int], holes: Iterable = (),
                 where: str = "polygon") -> np.ndarray:
    """The pixels of one polygon: the one fill rule of the project, (H, W) bool.

    A pixel belongs to the polygon if its centre has a non-zero winding number about the
    outline, or the outline passes through it; a hole removes its strict interior (the
    pixels its own outline passes through stay: contours run on the object's pixels).
    Non-zero winding, not even-odd, because annotators who cross their own outline mean
    the whole enclosed area (the middle of a pentagram, both lobes of a bow-tie);
    the outline pixels make a traced contour (mask_to_polygons) give its mask back
    exactly. Points outside the image are clipped.
    """
    out = np.zeros(shape, bool)
    filled = _fill_window(_ring(points, where),
                          [_ring(h, f"{where} hole") for h in holes or []], shape)
    if filled is not None:
        out[filled[0]] = filled[1]
    return out


def rasterize_polygons(polygons: list[dict], shape: tuple[int, int],
                       fill: int = F.BACKGROUND, where: str = "polygons") -> np.ndarray:
    """Class mask (H, W) uint8 from polygons (`fill_polygon` each), with the overlap
    priority of PAINT_ORDER. Pixels no polygon covers get `fill` (background, or
    UNLABELLED for partial annotations).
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
    for _, k, p in ordered:
        where_k = f"{where}[{k}]"
        filled = _fill_window(_ring(p["points"], where_k),
                              [_ring(r, f"{where_k} hole") for r in p.get("holes") or []],
                              (h, w))
        if filled is not None:
            out[filled[0]][filled[1]] = F.CLASS_ID[p["label"]]
    return out


__all__ = ["PAINT_ORDER", "mask_to_polygons", "winding_numbers", "fill_polygon",
           "rasterize_polygons"]
