"""Pruning-weight training export: layout, resampling, features, the Dataset, bad input."""

from __future__ import annotations

import json
import math
import pickle

import h5py
import numpy as np
import pytest

from vinedata import format as F
from vinedata.clouds.fusion import write_scan_cloud
from vinedata.errors import VineError
from vinedata.testing import write_tiny_dataset

VOX = 0.02


def cane_voxels_of(i: int) -> int:
    """Scan i of the constructed files fills this many distinct 2 cm cane voxels."""
    return 10 + 5 * i


CORDON_VOXELS = 20


def skeleton_len_of(i: int) -> float:
    return 0.3 + 0.1 * i


def _voxel_points(n_vox: int, axis: int, rng, per: int = 3, origin=(0.0, 0.0, 1.0)):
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
    with h5py.File(paths["clouds"], "w") as c, h5py.File(paths["skeletons"], "w") as s:
        for f, kind in ((c, "clouds"), (s, "skeletons")):
            f.attrs[F.A_FORMAT], f.attrs[F.A_VERSION], f.attrs[F.A_KIND] = F.FORMAT, F.VERSION, kind
        for i in range(n):
            sid = f"scan{i:03d}"
            cane = _voxel_points(cane_voxels_of(i), 0, rng)
            cordon = _voxel_points(CORDON_VOXELS, 1, rng, origin=(0.0, 0.5, 1.6))
            post = _voxel_points(4, 2, rng, origin=(-0.5, 0.0, 0.0))
            pts = np.concatenate([cane, cordon, post]).astype(np.float32)
            cls = np.concatenate([np.full(len(cane), F.CANE), np.full(len(cordon), F.CORDON),
                                  np.full(len(post), F.POST)]).astype(np.uint8)
            # through the clouds writer, so the shared reader sees the full layout
            n_pts = len(pts)
            write_scan_cloud(c, sid, {"points": pts, "classes": cls,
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


def test_voxel_count_known():
    from skeleton.vigor.export import voxel_count

    rng = np.random.default_rng(1)
    assert voxel_count(_voxel_points(17, 0, rng, per=5)) == 17
    assert voxel_count(np.zeros((0, 3))) == 0
    # negative coordinates: floor, not truncation, decides the cell
    assert voxel_count(np.array([[-0.001, 0, 0], [0.001, 0, 0], [0.019, 0, 0]])) == 2
    with pytest.raises(VineError, match="NaN"):
        voxel_count(np.array([[np.nan, 0, 0]]))


def test_cane_pixels_and_area_known(tiny_h5):
    from skeleton.vigor.export import cane_pixel_count, cane_surface_area_m2, scan_masks
    from vinedata.store import VineFile

    with VineFile(tiny_h5) as vf:
        scan = vf.scan("scan000")
        m = scan_masks(scan)
        assert cane_pixel_count(m) == TRUE_CANE_PIXELS
        disp = {p: scan.disparity(p) for p in m}
        cams = {p: scan.camera(p) for p in m}
        area = cane_surface_area_m2(m, disp, cams)
        assert area == pytest.approx(TRUE_CANE_PIXELS * PIXEL_FOOTPRINT_M2, rel=1e-6)
        # twice the depth: disparity halves, each pixel's footprint quadruples
        area2 = cane_surface_area_m2(m, {p: d / 2 for p, d in disp.items()}, cams)
        assert area2 == pytest.approx(4 * area, rel=1e-6)
        # pixels without a valid disparity have no depth and count nothing
        nan = {p: np.full_like(d, np.nan) for p, d in disp.items()}
        assert cane_surface_area_m2(m, nan, cams) == 0.0


def test_resample_exact_size():
    from skeleton.vigor.export import resample_points

    rng = np.random.default_rng(0)
    idx = resample_points(np.zeros((10, 3)), 4, rng)
    assert len(idx) == 4 and len(set(idx.tolist())) == 4
    idx = resample_points(np.zeros((3, 3)), 8, rng)
    assert len(idx) == 8 and set(idx.tolist()) == {0, 1, 2}
    with pytest.raises(VineError):
        resample_points(np.zeros((0, 3)), 8, rng)


def test_export_layout_features_and_dataset(tmp_path):
    import torch
    from torch.utils.data import DataLoader

    from skeleton.vigor.export import FEATURE_NAMES, KIND, PruningWeightDataset, export_pruning_weight

    p = write_vine_files(tmp_path, n=5)
    out = tmp_path / "pw.h5"
    s = export_pruning_weight(p["dataset"], p["clouds"], out, skeletons=p["skeletons"],
                              n_points=64, seed=3)
    assert s["scans"] == 5 and s["with_weight"] == 5
    with h5py.File(out) as f:
        assert f.attrs[F.A_KIND] == KIND
        assert json.loads(f.attrs["feature_names"]) == list(FEATURE_NAMES)
        g = f[F.scan_path("scan002")]
        assert g["cane_points"].shape == (3 * cane_voxels_of(2), 3)
        assert g["cordon_points"].shape == (3 * CORDON_VOXELS, 3)
        assert g["points"].shape == (64, 3) and g["point_classes"].shape == (64,)
        assert set(np.unique(g["point_classes"][()])) <= {F.CANE, F.CORDON}
        feats = g["features"][()]
        assert feats.tolist() == pytest.approx([cane_voxels_of(2), CORDON_VOXELS, 1.0,
                                                skeleton_len_of(2), TRUE_CANE_PIXELS])
        assert g.attrs[F.A_PRUNING_WEIGHT] == pytest.approx(0.7)
        assert g["skeleton/edges"].shape == (2, 2)
        first = g["points"][()]
    # same seed, same sample; another seed, another sample
    export_pruning_weight(p["dataset"], p["clouds"], tmp_path / "pw2.h5", n_points=64, seed=3)
    export_pruning_weight(p["dataset"], p["clouds"], tmp_path / "pw3.h5", n_points=64, seed=4)
    with h5py.File(tmp_path / "pw2.h5") as f2, h5py.File(tmp_path / "pw3.h5") as f3:
        assert np.array_equal(f2[F.scan_path("scan002")]["points"][()], first)
        assert not np.array_equal(f3[F.scan_path("scan002")]["points"][()], first)
        assert math.isnan(f2[F.scan_path("scan002")]["features"][3])  # no skeletons given

    ds = PruningWeightDataset(out, full=True, skeleton=True)
    assert len(ds) == 5 and ds.feature_names == FEATURE_NAMES
    item = ds[1]
    assert item["points"].shape == (64, 3) and item["points"].dtype == torch.float32
    assert item["pruning_weight"].item() == pytest.approx(0.6)
    assert item["cane_points"].shape == (3 * cane_voxels_of(1), 3)
    assert item["nodes"].shape == (3, 3)
    ds = pickle.loads(pickle.dumps(PruningWeightDataset(out)))  # as DataLoader workers get it
    batch = next(iter(DataLoader(ds, batch_size=4)))
    assert batch["points"].shape == (4, 64, 3) and batch["features"].shape == (4, 5)
    assert batch["features"][:, 0].tolist() == [cane_voxels_of(i) for i in range(4)]
    with pytest.raises(VineError, match="without skeletons"):
        PruningWeightDataset(tmp_path / "pw2.h5", skeleton=True)


def test_export_cli_and_bad_input(tmp_path, capsys):
    from vine.cli import main

    p = write_vine_files(tmp_path, n=3)
    out = tmp_path / "pw.h5"
    assert main(["data", "export-pw", p["dataset"], p["clouds"], str(out), "--skeletons",
                 p["skeletons"], "--masks", p["masks"], "--points", "32", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["scans"] == 3 and doc["n_points"] == 32
    with h5py.File(out) as f:
        assert f[F.scan_path("scan000")]["features"][4] == PRED_CANE_PIXELS
    before = out.read_bytes()
    # refuses to overwrite; the existing file is untouched
    assert main(["data", "export-pw", p["dataset"], p["clouds"], str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == before
    # a dataset file passed as the clouds file, a truncated file, a missing file
    assert main(["data", "export-pw", p["dataset"], p["dataset"], str(tmp_path / "x.h5")]) == 2
    assert "not a clouds file" in capsys.readouterr().err
    bad = tmp_path / "trunc.h5"
    bad.write_bytes(open(p["clouds"], "rb").read()[:500])
    assert main(["data", "export-pw", p["dataset"], str(bad), str(tmp_path / "y.h5")]) == 2
    assert "trunc.h5" in capsys.readouterr().err
    assert main(["data", "export-pw", p["dataset"], str(tmp_path / "nope.h5"),
                 str(tmp_path / "z.h5")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists() and not (tmp_path / "y.h5").exists()
    # a cloud with NaN coordinates names the file and the scan
    with h5py.File(p["clouds"], "a") as f:
        ds = f[F.cloud_path("scan001", F.POINTS)]
        arr = ds[()]
        arr[0, 0] = np.nan
        ds[...] = arr
    assert main(["data", "export-pw", p["dataset"], p["clouds"], str(tmp_path / "w.h5")]) == 2
    err = capsys.readouterr().err
    assert "scan001" in err and "NaN" in err and not (tmp_path / "w.h5").exists()
