"""Reprojection IoU: rendering against analytic silhouettes, shifts, clipping, plumbing."""

from __future__ import annotations

import numpy as np
import pytest

from skeleton.model import Skeleton
from skeleton.evaluate.reproject import (GREEN, ORANGE, RED, View, iou_counts, overlay, render_skeleton,
                                reprojection_iou, scan_views)
from vinedata import format as F
from vinedata.testing import look_pose

H, W, FOCAL = 160, 200, 400.0
K = np.array([[FOCAL, 0, W / 2], [0, FOCAL, H / 2], [0, 0, 1]])
POSE = look_pose(np.array([0.0, -1.0, 1.0]), (0, 1, 0))  # 1 m in front of the plane y = 0


def analytic_silhouette(skel: Skeleton, K, pose, shape) -> np.ndarray:
    """Pixels whose ray passes within r of a segment (a capsule's exact silhouette)."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(K).T
    rays = rays @ pose[:3, :3].T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    o = pose[:3, 3]
    inside = np.zeros(u.size, bool)
    for (i, j), r in zip(skel.edges, skel.radius):
        a, b = skel.nodes[i], skel.nodes[j]
        # Closest approach of ray o + s d (s >= 0) and segment a + t (b - a), t in [0, 1],
        # by dense sampling of t (exact enough at 1/400 of a segment).
        t = np.linspace(0, 1, 400)
        pts = a + t[:, None] * (b - a)
        rel = pts - o
        s = np.clip(rays @ rel.T, 0, None)
        d2 = (rel ** 2).sum(1)[None, :] - 2 * s * (rays @ rel.T) + s ** 2
        inside |= (d2.min(1) <= r * r)
    return inside.reshape(h, w)


def cane_skeleton(shift=(0.0, 0.0, 0.0)) -> Skeleton:
    nodes = np.array([[-0.15, 0, 0.88], [0.0, 0, 1.0], [0.14, 0, 1.09], [0.05, 0.0, 1.15]])
    return Skeleton.from_graph(nodes + np.asarray(shift), [[0, 1], [1, 2], [1, 3]],
                               [0.008, 0.006, 0.004])


def test_true_skeleton_high_iou_and_2cm_shift_much_lower():
    truth = cane_skeleton()
    mask = analytic_silhouette(truth, K, POSE, (H, W))
    assert mask.sum() > 500
    iou_true = reprojection_iou(truth, [View("side", 0, K, POSE, mask)]).iou
    shifted = cane_skeleton(shift=(0.0, 0.0, 0.02))
    iou_shift = reprojection_iou(shifted, [View("side", 0, K, POSE, mask)]).iou
    print(f"IoU true {iou_true:.3f}, shifted 2 cm {iou_shift:.3f}")
    assert iou_true > 0.9
    assert iou_shift < 0.35 and iou_shift < 0.4 * iou_true


def test_width_follows_radius_and_depth():
    # A horizontal cane 1 m away of radius 5 mm is 2 r f / z = 4 px wide; at 2 m, 2 px.
    for depth, width in ((1.0, 4.0), (2.0, 2.0)):
        sk = Skeleton.from_graph([[-0.1, depth - 1.0, 1.0], [0.1, depth - 1.0, 1.0]], [[0, 1]], 0.005)
        m = render_skeleton(sk, K, POSE, (H, W))
        col = m[:, W // 2]
        assert abs(col.sum() - width) <= 1


def test_points_behind_camera_are_clipped():
    # Parallel to the optical axis, from 0.5 m behind the camera to 1.5 m in front of it.
    sk = Skeleton.from_graph([[0.05, -1.5, 1.0], [0.05, 0.5, 1.0]], [[0, 1]], 0.004)
    m = render_skeleton(sk, K, POSE, (H, W))
    ref = analytic_silhouette(sk, K, POSE, (H, W))
    inter, union = iou_counts(m, ref)
    assert union > 0 and inter / union > 0.8
    # Entirely behind: nothing drawn.
    behind = Skeleton.from_graph([[0.0, -1.5, 1.0], [0.1, -1.2, 1.0]], [[0, 1]], 0.01)
    assert not render_skeleton(behind, K, POSE, (H, W)).any()


def test_empty_skeleton_and_iou_counts_with_valid_pixels():
    assert not render_skeleton(Skeleton.empty(), K, POSE, (H, W)).any()
    model = np.zeros((4, 4), bool)
    model[:2] = True
    cane = np.zeros((4, 4), bool)
    cane[1:3] = True
    assert iou_counts(model, cane) == (4, 12)
    valid = np.ones((4, 4), bool)
    valid[0] = False
    assert iou_counts(model, cane, valid) == (4, 8)


def test_overlay_colours_as_fig6():
    model = np.array([[True, True, False, False]])
    cane = np.array([[True, False, True, False]])
    img = np.full((1, 4, 3), 90, np.uint8)
    out = overlay(img, model, cane)
    assert tuple(out[0, 0]) == GREEN and tuple(out[0, 1]) == RED
    assert tuple(out[0, 2]) == ORANGE and tuple(out[0, 3]) == (30, 30, 30)


def test_scan_views_on_tiny_dataset(tiny_h5):
    from vinedata.store import VineFile

    with VineFile(tiny_h5) as vf:
        scan = vf.scan("scan000")
        views = list(scan_views(scan))
        # Every other image is labelled in both pairs: positions 0, 2, 4, 6.
        assert [(v.pair, v.pos) for v in views] == [(p, i) for p in F.PAIRS for i in (0, 2, 4, 6)]
        v = views[0]
        cam = scan.camera("side")
        assert np.allclose(v.pose, cam.poses[0])
        # Cane stripe (4 columns, 28 rows) plus the cordon band (4 rows).
        assert v.cane.sum() == 4 * 28 + 4 * 40
        # Refined poses replace the initial ones when given.
        moved = {"side": cam.poses.copy()}
        moved["side"][:, 0, 3] += 0.05
        v2 = next(iter(scan_views(scan, poses=moved)))
        assert np.allclose(v2.pose[0, 3], cam.poses[0][0, 3] + 0.05)
        # A cane at the stripe of the first side view: the stripe is 4 px = 8 cm at 1 m
        # (f = 50 px), centred at u = 19.5 -> x = -1 cm, rows 0..27 -> z 0.97..1.53 m.
        x0 = cam.poses[0][0, 3] - 0.01
        sk = Skeleton.from_graph([[x0, 0, 0.99], [x0, 0, 1.52]], [[0, 1]], 0.04)
        only_cane = View("side", 0, cam.K, cam.poses[0], scan.labels("side", 0) == F.CANE)
        assert reprojection_iou(sk, [only_cane]).iou > 0.7


def test_scan_views_rejects_bad_poses(tiny_h5):
    from vinedata.errors import VineError
    from vinedata.store import VineFile

    with VineFile(tiny_h5) as vf:
        with pytest.raises(VineError, match="poses"):
            list(scan_views(vf.scan("scan000"), poses={"side": np.eye(4)[None]}))
