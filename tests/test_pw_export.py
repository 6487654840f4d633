"""Pruning-weight training export: layout, resampling, features, the Dataset, bad input."""

from __future__ import annotations

import json
import math
import pickle

import h5py
import numpy as np
import pytest

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.testing import (CORDON_VOXELS, PIXEL_FOOTPRINT_M2, PRED_CANE_PIXELS,
                              TRUE_CANE_PIXELS, VOX, cane_voxels_of, skeleton_len_of,
                              voxel_points, write_vine_files)



def test_voxel_count_known():
    from vinedata.geometry import voxel_count

    rng = np.random.default_rng(1)
    assert voxel_count(voxel_points(17, 0, rng, per=5), VOX) == 17
    assert voxel_count(np.zeros((0, 3)), VOX) == 0
    # negative coordinates: floor, not truncation, decides the cell
    assert voxel_count(np.array([[-0.001, 0, 0], [0.001, 0, 0], [0.019, 0, 0]]), VOX) == 2
    with pytest.raises(VineError, match="NaN"):
        voxel_count(np.array([[np.nan, 0, 0]]), VOX)


def test_cane_pixels_and_area_known(tiny_h5):
    from skeleton.vigor.features import cane_pixel_count, cane_surface_area_m2, scan_masks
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

    from skeleton.vigor.dataset import PruningWeightDataset
    from skeleton.vigor.export import export_pruning_weight
    from skeleton.vigor.features import FEATURES as FEATURE_NAMES

    p = write_vine_files(tmp_path, n=5)
    out = tmp_path / "pw.h5"
    s = export_pruning_weight(p["dataset"], p["clouds"], out, skeletons=p["skeletons"],
                              n_points=64, seed=3)
    assert s["scans"] == 5 and s["with_weight"] == 5
    with h5py.File(out) as f:
        assert f.attrs[F.A_KIND] == F.KIND_PRUNING_WEIGHT == "pruning-weight"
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


def test_collate_full_batches_full_resolution_vines(tmp_path):
    """Full-resolution clouds differ in size per vine: collate_full pads them, with masks."""
    import torch
    from torch.utils.data import DataLoader

    from skeleton.vigor.dataset import PruningWeightDataset, collate_full
    from skeleton.vigor.export import export_pruning_weight

    p = write_vine_files(tmp_path, n=5, masks=False)
    out = tmp_path / "pw.h5"
    export_pruning_weight(p["dataset"], p["clouds"], out, skeletons=p["skeletons"], n_points=32)
    ds = PruningWeightDataset(out, full=True, skeleton=True)
    sizes = [len(ds[i]["cane_points"]) for i in range(len(ds))]
    assert len(set(sizes)) == 5  # every vine its own size: the default collate cannot stack
    with pytest.raises(RuntimeError):
        next(iter(DataLoader(ds, batch_size=2)))
    batches = list(DataLoader(ds, batch_size=2, collate_fn=collate_full))
    assert [len(b["scan_id"]) for b in batches] == [2, 2, 1]
    seen = 0
    for b in batches:
        n = b["cane_points_length"]
        assert b["cane_points"].shape == (len(n), int(n.max()), 3)
        assert b["cane_points_mask"].sum(1).tolist() == n.tolist()
        assert b["points"].shape == (len(n), 32, 3) and b["features"].shape == (len(n), 5)
        for i, sid in enumerate(b["scan_id"]):
            item = ds[ds.scan_ids.index(sid)]
            k = int(n[i])
            assert torch.equal(b["cane_points"][i, :k], item["cane_points"])
            assert (b["cane_points"][i, k:] == 0).all()
            assert torch.equal(b["cordon_points"][i, :b["cordon_points_length"][i]],
                               item["cordon_points"])
            assert torch.equal(b["edges"][i, :2], item["edges"])
            seen += 1
    assert seen == 5
    assert batches[0]["pruning_weight"].tolist() == pytest.approx([0.5, 0.6])
