"""Reprojection IoU of a skeleton (after Botterill et al. 2017; vine paper §V-A, Fig. 6).

Each skeleton segment is a cylinder of its own radius. It is rendered into every
labelled image with that image's camera (rectified intrinsics; the refined pose from the
clouds file when there is one, else the dataset's initial pose) and compared with the
cane mask of that image: IoU = |model ∩ cane| / |model ∪ cane| over the labelled pixels.
A scan's IoU pools the intersections and unions of all its images.

Rendering: a cylinder seen from a pinhole camera projects (up to the small perspective
taper) to a quad of width 2·r·f/z around the projected axis, capped by discs of radius
r·f/z at both ends, which also fills the joints between consecutive segments. Segments
are first clipped in 3-D to the near plane and to a frustum widened by a margin, so points
behind the camera never project and far-off-image coordinates never overflow.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Sequence

import cv2
import numpy as np

from vinedata import format as F

from skeleton.model import Skeleton

__all__ = ["View", "render_skeleton", "clip_segments", "iou_counts", "overlay",
           "scan_views", "reprojection_iou", "ScanIoU", "DEFAULT_MASK_CLASSES"]

# The skeleton is built from cane and cordon points (trunk counts as cordon), so the model
# is compared with the union of the two classes.
DEFAULT_MASK_CLASSES = (F.CANE, F.CORDON)
_SHIFT = 4  # cv2 sub-pixel bits: 1/16 px vertex precision
_NEAR_M = 0.02
_SUPERSAMPLE = 4


@dataclass
class View:
    """One labelled image: its camera and its cane mask."""

    pair: str
    pos: int
    K: np.ndarray  # (3, 3)
    pose: np.ndarray  # (4, 4) camera-to-world
    cane: np.ndarray  # (H, W) bool
    valid: np.ndarray | None = None  # (H, W) bool labelled pixels, None = all
    image: np.ndarray | None = None  # (H, W, 3) uint8 for overlays

    @property
    def shape(self) -> tuple[int, int]:
        return self.cane.shape


def clip_segments(a: np.ndarray, b: np.ndarray, K: np.ndarray, shape: tuple[int, int],
                  margin_px: float, near_m: float = _NEAR_M):
    """Liang-Barsky clip of camera-frame segments a-b to the near plane and widened frustum."""
    h, w = shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    m = margin_px
    # Each half-space is n·p + d >= 0 in camera coordinates (planes through the centre,
    # so the image bounds become linear in x, y, z).
    planes = np.array([[0, 0, 1, -near_m],
                       [fx, 0, cx + m, 0], [-fx, 0, w + m - cx, 0],
                       [0, fy, cy + m, 0], [0, -fy, h + m - cy, 0]], float)
    fa = a @ planes[:, :3].T + planes[:, 3]
    fb = b @ planes[:, :3].T + planes[:, 3]
    out = ((fa < 0) & (fb < 0)).any(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = fa / (fa - fb)
    enter = (fa < 0) & (fb >= 0)
    leave = (fa >= 0) & (fb < 0)
    t0 = np.max(np.where(enter, t, 0.0), axis=1, initial=0.0)
    t1 = np.min(np.where(leave, t, 1.0), axis=1, initial=1.0)
    keep = ~out & (t0 < t1)
    d = b - a
    return a + t0[:, None] * d, a + t1[:, None] * d, keep


def render_skeleton(skel: Skeleton, K: np.ndarray, pose: np.ndarray, shape: tuple[int, int],
                    near_m: float = _NEAR_M, supersample: int = _SUPERSAMPLE) -> np.ndarray:
    """(H, W) bool: pixels at least half covered by the skeleton's cylinders seen from `pose`."""
    h, w = shape
    if supersample > 1:
        # cv2 fills every pixel a polygon's outline touches, which widens a 4 px cane by
        # about a pixel; drawing at s times the resolution and keeping pixels whose area is
        # at least half covered removes that bias.
        S = np.diag([supersample, supersample, 1.0]) @ np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
        Ks = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]]) @ S @ np.asarray(K, float)
        big = render_skeleton(skel, Ks, pose, (h * supersample, w * supersample), near_m, 1)
        cover = cv2.resize(big.view(np.uint8) * np.uint8(255), (w, h), interpolation=cv2.INTER_AREA)
        return cover >= 128
    mask = np.zeros((h, w), np.uint8)
    if len(skel.edges) == 0:
        return mask.astype(bool)
    world_to_cam = np.linalg.inv(pose)
    nodes = skel.nodes @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    a, b = nodes[skel.edges[:, 0]], nodes[skel.edges[:, 1]]
    r = np.asarray(skel.radius, float)
    # The margin exceeds the widest cylinder's half width anywhere in view, so clipped ends
    # (where caps are drawn) stay outside the image.
    margin = 0.25 * max(h, w)
    a, b, keep = clip_segments(a, b, K, shape, margin, near_m)
    a, b, r = a[keep], b[keep], r[keep]
    if len(a) == 0:
        return mask.astype(bool)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    f = 0.5 * (fx + fy)
    ua = np.stack([fx * a[:, 0] / a[:, 2] + cx, fy * a[:, 1] / a[:, 2] + cy], 1)
    ub = np.stack([fx * b[:, 0] / b[:, 2] + cx, fy * b[:, 1] / b[:, 2] + cy], 1)
    ha = r * f / a[:, 2]
    hb = r * f / b[:, 2]
    d = ub - ua
    n = np.linalg.norm(d, axis=1, keepdims=True)
    perp = np.where(n > 1e-9, np.stack([-d[:, 1], d[:, 0]], 1) / np.maximum(n, 1e-9), 0.0)
    quads = np.stack([ua + perp * ha[:, None], ub + perp * hb[:, None],
                      ub - perp * hb[:, None], ua - perp * ha[:, None]], 1)
    scale = float(1 << _SHIFT)
    quads = np.round(quads * scale).astype(np.int32)
    ca = np.round(ua * scale).astype(np.int32)
    cb = np.round(ub * scale).astype(np.int32)
    ra = np.maximum(np.round(ha * scale), 1).astype(np.int32)
    rb = np.maximum(np.round(hb * scale), 1).astype(np.int32)
    # Skip segments whose bounding box misses the image (cheap, and most do for far views).
    lo = np.minimum(ua - ha[:, None], ub - hb[:, None])
    hi = np.maximum(ua + ha[:, None], ub + hb[:, None])
    visible = np.flatnonzero((hi[:, 0] >= 0) & (lo[:, 0] < w) & (hi[:, 1] >= 0) & (lo[:, 1] < h))
    for i in visible:
        cv2.fillConvexPoly(mask, quads[i], 1, lineType=cv2.LINE_8, shift=_SHIFT)
        cv2.circle(mask, (int(ca[i, 0]), int(ca[i, 1])), int(ra[i]), 1, -1, cv2.LINE_8, _SHIFT)
        cv2.circle(mask, (int(cb[i, 0]), int(cb[i, 1])), int(rb[i]), 1, -1, cv2.LINE_8, _SHIFT)
    return mask.astype(bool)


def iou_counts(model: np.ndarray, cane: np.ndarray, valid: np.ndarray | None = None
               ) -> tuple[int, int]:
    """(intersection, union) pixel counts over the valid (labelled) pixels."""
    if valid is not None:
        model = model & valid
        cane = cane & valid
    return int((model & cane).sum()), int((model | cane).sum())


# Fig. 6 colours (RGB): green model on cane, orange cane without model, red model alone.
GREEN, ORANGE, RED = (40, 200, 40), (255, 150, 0), (230, 30, 30)


def overlay(image: np.ndarray | None, model: np.ndarray, cane: np.ndarray,
            valid: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB: the image dimmed, with Fig. 6's colours painted over it."""
    h, w = model.shape
    base = np.zeros((h, w, 3), np.uint8) if image is None else (np.asarray(image) // 3)
    out = base.astype(np.uint8).copy()
    if valid is not None:
        model, cane = model & valid, cane & valid
    out[model & cane] = GREEN
    out[cane & ~model] = ORANGE
    out[model & ~cane] = RED
    return out


@dataclass
class ScanIoU:
    """Reprojection IoU of one skeleton on one scan."""

    iou: float  # pooled over the scan's images
    mean_image_iou: float
    per_image: list[dict] = field(default_factory=list)  # pair, pos, iou, inter, union


def reprojection_iou(skel: Skeleton, views: Sequence[View]) -> ScanIoU:
    """IoU per image and pooled over all images of a scan."""
    rows, inter_sum, union_sum = [], 0, 0
    for v in views:
        model = render_skeleton(skel, v.K, v.pose, v.shape)
        inter, union = iou_counts(model, v.cane, v.valid)
        rows.append({"pair": v.pair, "pos": v.pos, "inter": inter, "union": union,
                     "iou": inter / union if union else float("nan")})
        inter_sum += inter
        union_sum += union
    ious = [r["iou"] for r in rows if np.isfinite(r["iou"])]
    return ScanIoU(iou=inter_sum / union_sum if union_sum else float("nan"),
                   mean_image_iou=float(np.mean(ious)) if ious else float("nan"),
                   per_image=rows)


def scan_views(scan, poses: dict[str, np.ndarray] | None = None, masks_path=None,
               mask_classes: Sequence[int] = DEFAULT_MASK_CLASSES,
               with_images: bool = False) -> Iterator[View]:
    """The labelled images of a scan (`vinedata.store.ScanReader`) as Views.

    Cane masks come from the true labels (labelled images, labelled pixels only), or from a
    predicted masks file (every image of the pair, every pixel). `poses` (pair -> (7,4,4))
    are the refined poses from a clouds file; the dataset's initial poses otherwise.
    """
    from vinedata.errors import VineError

    classes = np.asarray(list(mask_classes), np.uint8)
    for pair in scan.pairs:
        if not scan.has_camera(pair):
            continue
        cam = scan.camera(pair)
        pair_poses = cam.poses if poses is None or pair not in poses else np.asarray(poses[pair])
        if pair_poses.shape != (F.N_POSITIONS, 4, 4):
            raise VineError(f"scan {scan.scan_id}: poses of pair {pair!r} have shape "
                            f"{pair_poses.shape}, expected ({F.N_POSITIONS}, 4, 4)")
        if masks_path is not None:
            from vinedata.masks import read_masks

            stack = read_masks(masks_path, scan.scan_id, pair)
            positions = range(stack.shape[0])
            valid_stack = None
        else:
            if not scan.has_labels(pair):
                continue
            stack = scan.labels(pair)
            positions = np.flatnonzero(scan.labelled(pair))
            valid_stack = stack != F.UNLABELLED
        for pos in positions:
            lab = stack[pos]
            if lab.shape != (cam.height, cam.width):
                raise VineError(f"scan {scan.scan_id}: mask of {pair}/{pos} has shape "
                                f"{lab.shape}, camera is {cam.height}x{cam.width}")
            yield View(pair=pair, pos=int(pos), K=cam.K, pose=pair_poses[pos],
                       cane=np.isin(lab, classes),
                       valid=None if valid_stack is None else valid_stack[pos],
                       image=scan.image(pair, "left", int(pos)) if with_images else None)
