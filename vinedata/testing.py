"""Small constructed scans with known answers, for tests of every package.

`tiny_scan` builds a scan whose cameras look at a fronto-parallel plane at a known depth,
so disparity, depth and poses are exactly consistent; `write_tiny_dataset` writes several.
"""

from __future__ import annotations

import os

import numpy as np

from vinedata import format as F
from vinedata.store import DatasetWriter


# A tiny scan's images do not move with its cameras along the slider (the cane stripe stays
# in the middle of every image), so the multi-view checks of `vine data clouds`
# (`vinedata.clouds.consistency`) would judge the construction, not the code: tests of
# other things on tiny scans switch them off with these.
NO_MULTIVIEW = dict(silhouette_share=None, free_space_violations=None, multiview_average=False,
                    fragment_min_points=0)
NO_MULTIVIEW_ARGS = ["--silhouette", "0", "--free-space", "-1", "--no-average",
                     "--min-fragment", "0"]


def look_pose(position: np.ndarray, forward: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world pose (OpenCV axes) at `position` looking along `forward`."""
    z = np.asarray(forward, float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight up/down: pick the row direction as x
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, position
    return T


def tiny_scan(scan_id: str = "scan000", h: int = 32, w: int = 40, depth_m: float = 1.0,
              seed: int = 0, truth: bool = True) -> F.Scan:
    """A scan of a plane at `depth_m` in front of both pairs; labels: a cane stripe."""
    rng = np.random.default_rng(seed)
    K = np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])
    baseline = 0.1
    cameras, images, disparity, labels, polys = {}, {}, {}, {}, {}
    t_classes, t_inst, t_depth, t_poses = {}, {}, {}, {}
    for pair, fwd, z0 in (("side", (0, 1, 0), 1.2), ("down", (0, 0.6, -0.8), 2.0)):
        poses = np.stack([look_pose(np.array([0.1 * i, -depth_m, z0]), fwd)
                          for i in range(F.N_POSITIONS)])
        cameras[pair] = F.Camera(K=K, baseline_m=baseline, width=w, height=h, poses=poses)
        images[pair] = {s: rng.integers(0, 255, (F.N_POSITIONS, h, w, 3), dtype=np.uint8)
                        for s in F.SIDES}
        disparity[pair] = np.full((F.N_POSITIONS, h, w), K[0, 0] * baseline / depth_m, np.float32)
        cls = np.zeros((F.N_POSITIONS, h, w), np.uint8)
        cls[:, :, w // 2 - 2: w // 2 + 2] = F.CANE
        cls[:, h - 4:, :] = F.CORDON
        lab = cls.copy()
        lab[1::2] = F.UNLABELLED  # every other image unlabelled, as in the real release
        labels[pair] = lab
        polys[pair] = ["" if i % 2 else F.encode_json([
            {"label": "cane", "points": [[w // 2 - 2, 0], [w // 2 + 1, 0], [w // 2 + 1, h - 5],
                                         [w // 2 - 2, h - 5]], "holes": [], "instance": 1},
            {"label": "cordon", "points": [[0, h - 4], [w - 1, h - 4], [w - 1, h - 1], [0, h - 1]],
             "holes": [], "instance": 2}]) for i in range(F.N_POSITIONS)]
        t_classes[pair] = cls
        t_inst[pair] = (cls > 0).astype(np.int32)
        t_depth[pair] = np.full((F.N_POSITIONS, h, w), depth_m, np.float32)
        t_poses[pair] = poses
    skel = {
        "nodes": np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5], [0.5, 0.0, 1.5]]),
        "edges": np.array([[0, 1], [1, 2]]),
        "radius": np.array([0.005, 0.02]),
        "edge_class": np.array([F.CANE, F.CORDON], np.uint8),
        "cane_age": np.array([1, 3], np.int8),
        "cane_id": np.array([1, 0], np.int32),
        "vine_offset": np.array([0, 0], np.int8),
    }
    return F.Scan(
        scan_id=scan_id,
        attrs={F.A_PRUNING_WEIGHT: 0.5 + 0.1 * seed, F.A_POLE_DISTANCE: depth_m},
        cameras=cameras, images=images, disparity=disparity, labels=labels, polygons=polys,
        truth=F.Truth(skeleton=skel, classes=t_classes, instances=t_inst, depth=t_depth,
                      poses=t_poses) if truth else None,
    )


def write_tiny_dataset(path: str | os.PathLike, n_scans: int = 2, overwrite: bool = False,
                       **kw) -> str:
    """Write `n_scans` tiny scans to a synthetic-source dataset file; returns the path."""
    with DatasetWriter(path, source="synthetic", params={"tiny": True, "n_scans": n_scans},
                       overwrite=overwrite, created_by="vinedata.testing") as wr:
        for i in range(n_scans):
            wr.add_scan(tiny_scan(f"scan{i:03d}", seed=i, **kw))
    return str(path)




# ---- vines with known feature values (vigor and pruning-weight export tests) ------------
VOX = 0.02


def cane_voxels_of(i: int) -> int:
    """Scan i of the constructed files fills this many distinct 2 cm cane voxels."""
    return 10 + 5 * i


CORDON_VOXELS = 20


def skeleton_len_of(i: int) -> float:
    return 0.3 + 0.1 * i


def voxel_points(n_vox: int, axis: int, rng, per: int = 3, origin=(0.0, 0.0, 1.0)):
    """`per` points inside each of `n_vox` consecutive 2 cm voxels along `axis`."""
    base = np.zeros((n_vox, 3))
    base[:, axis] = np.arange(n_vox) * VOX
    base += np.floor(np.asarray(origin) / VOX) * VOX
    pts = base[:, None, :] + rng.uniform(0.002, VOX - 0.002, (n_vox, per, 3))
    return pts.reshape(-1, 3)


def write_vine_files(tmp_path, n: int = 8, masks: bool = True) -> dict:
    """A tiny dataset (pruning weight 0.5 + 0.1 i), its clouds, skeletons and masks files.

    Scan i: cane cloud in cane_voxels_of(i) voxels, cordon in CORDON_VOXELS, a few post
    points that no feature may count; skeleton of length skeleton_len_of(i); predicted
    masks = true classes with the cane stripe narrowed from 4 to 2 columns.
    """
    ds = write_tiny_dataset(tmp_path / "d.h5", n_scans=n)
    rng = np.random.default_rng(0)
    paths = {"dataset": ds, "clouds": str(tmp_path / "c.h5"), "skeletons": str(tmp_path / "s.h5"),
             "masks": str(tmp_path / "m.h5")}
    import h5py

    from vinedata.clouds.file import write_scan_cloud

    with h5py.File(paths["clouds"], "w") as c, h5py.File(paths["skeletons"], "w") as s:
        for f, kind in ((c, "clouds"), (s, "skeletons")):
            f.attrs[F.A_FORMAT], f.attrs[F.A_VERSION], f.attrs[F.A_KIND] = F.FORMAT, F.VERSION, kind
        for i in range(n):
            sid = f"scan{i:03d}"
            cane = voxel_points(cane_voxels_of(i), 0, rng)
            cordon = voxel_points(CORDON_VOXELS, 1, rng, origin=(0.0, 0.5, 1.6))
            post = voxel_points(4, 2, rng, origin=(-0.5, 0.0, 0.0))
            pts = np.concatenate([cane, cordon, post]).astype(np.float32)
            cls = np.concatenate([np.full(len(cane), F.CANE), np.full(len(cordon), F.CORDON),
                                  np.full(len(post), F.POST)]).astype(np.uint8)
            # through the clouds writer, so the shared reader sees the full layout
            n_pts = len(pts)
            # the pole record `vine data clouds` measures (vinedata.clouds.pole), constructed
            # equal to the dataset's attribute so the features' known answers hold either way
            with h5py.File(ds, "r") as d:
                pole = float(d[F.scan_path(sid)].attrs[F.A_POLE_DISTANCE])
            info = {"pole": {F.A_POLE_DISTANCE: pole, "method": "constructed",
                             "n_post_points": int(len(post))}}
            write_scan_cloud(c, sid, {"info": info, "points": pts, "classes": cls,
                                      "colors": np.zeros((n_pts, 3), np.uint8),
                                      "provenance": np.zeros((n_pts, 4), np.int32),
                                      "poses": {pair: np.tile(np.eye(4), (F.N_POSITIONS, 1, 1))
                                                for pair in F.PAIRS}})
            L = skeleton_len_of(i)
            nodes = np.array([[0, 0, 1.0], [L / 2, 0, 1.0], [L / 2, 0, 1.0 + L / 2]])
            s[F.skeleton_path(sid, "graph", "nodes")] = nodes
            s[F.skeleton_path(sid, "graph", "edges")] = np.array([[0, 1], [1, 2]], np.int64)
            s[F.skeleton_path(sid, "graph", "radius")] = np.full(2, 0.005)
            s[F.skeleton_path(sid, "graph", "cluster")] = np.zeros(2, np.int64)
    if masks:
        from vinedata.masks import write_masks_file
        from vinedata.store import VineFile

        pred = {}
        with VineFile(ds) as vf:
            for scan in vf.scans():
                for pair in scan.pairs:
                    cls = scan.truth_classes(pair).copy()
                    w = cls.shape[2]
                    for col in (w // 2 - 2, w // 2 + 1):
                        cls[:, :, col] = np.where(cls[:, :, col] == F.CANE, F.BACKGROUND,
                                                  cls[:, :, col])
                    pred.setdefault(scan.scan_id, {})[pair] = cls
        write_masks_file(paths["masks"], ds, pred, params={"constructed": True})
    return paths


# tiny_scan: cane stripe 4 columns wide over rows 0..27 (the cordon covers the last 4 rows),
# 7 positions x 2 pairs; fx = fy = 50 px, baseline 0.1 m, plane at 1 m.
TRUE_CANE_PIXELS = 4 * 28 * 7 * 2
PRED_CANE_PIXELS = 2 * 28 * 7 * 2
PIXEL_FOOTPRINT_M2 = (1.0 / 50) ** 2


__all__ = ["look_pose", "tiny_scan", "write_tiny_dataset", "VOX", "CORDON_VOXELS",
           "TRUE_CANE_PIXELS", "PRED_CANE_PIXELS", "PIXEL_FOOTPRINT_M2", "cane_voxels_of",
           "skeleton_len_of", "voxel_points", "write_vine_files"]
