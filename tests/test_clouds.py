"""Clouds: exact points from constructed scans, overlap filter, voxels, ICP, files, bad input."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from vinedata import format as F
from vinedata.clouds.accuracy import surface_distance
from vinedata.clouds.export import export_ply, preview_png
from vinedata.clouds.file import ScanCloud, cloud_scan_ids, load_scan_cloud
from vinedata.clouds.fusion import build_clouds, overlap_filter, scan_cloud, voxel_downsample
from vinedata.clouds.params import CloudParams
from vinedata.clouds.registration import ICPParams, common_motion, pose_errors, register_scan
from vinedata.errors import VineError
from vinedata.masks import write_masks_file
from vinedata.validate import validate
from vinedata.store import DatasetWriter
from vinedata.testing import NO_MULTIVIEW, NO_MULTIVIEW_ARGS, tiny_scan

EXACT = dict(register=False, voxel_m=0.0, overlap_ratio=None, **NO_MULTIVIEW)


def _write(path, scans):
    with DatasetWriter(path, source="synthetic", params={}) as w:
        for s in scans:
            w.add_scan(s)
    return path


def test_tiny_scan_points_are_exact(tiny_h5):
    res = scan_cloud(tiny_h5, "scan000", CloudParams(labels="truth", **EXACT))
    pts, prov = res["points"], res["provenance"]
    assert len(pts) == 2 * 7 * 32 * 40
    s = tiny_scan("scan000", seed=0)
    for pair in F.PAIRS:
        cam = s.cameras[pair]
        sel = prov[:, 0] == F.PAIRS.index(pair)
        # each point sits 1 m along its own camera's optical axis, on the plane z_cam = 1
        for pos in (0, 6):
            m = sel & (prov[:, 1] == pos)
            local = (pts[m] - cam.poses[pos][:3, 3]) @ cam.poses[pos][:3, :3]
            assert np.allclose(local[:, 2], 1.0, atol=1e-5)
            r, c = prov[m, 2], prov[m, 3]
            assert np.allclose(local[:, 0], (c - 20) / 50.0, atol=1e-5)
            assert np.allclose(local[:, 1], (r - 16) / 50.0, atol=1e-5)
            # classes and colours through provenance
            assert (res["classes"][m] == s.truth.classes[pair][pos][r, c]).all()
            assert (res["colors"][m] == s.images[pair]["left"][pos][r, c]).all()
    side = prov[:, 0] == 0
    assert np.allclose(pts[side, 1], 0.0, atol=1e-5)  # the side cameras' plane is y = 0


def test_label_sources(tiny_h5):
    lab = scan_cloud(tiny_h5, "scan000", CloudParams(labels="labels", **EXACT))
    odd = lab["provenance"][:, 1] % 2 == 1  # every other image is unlabelled in tiny scans
    assert (lab["classes"][odd] == F.UNLABELLED).all()
    assert (lab["classes"][~odd] != F.UNLABELLED).all()
    truth = scan_cloud(tiny_h5, "scan000", CloudParams(labels="truth", **EXACT))
    assert (truth["classes"] != F.UNLABELLED).all()
    assert (truth["classes"][~odd] == lab["classes"][~odd]).all()
    with pytest.raises(VineError, match="labels must be one of"):
        CloudParams(labels="guess")


def test_voxel_downsample_one_point_per_voxel_and_class():
    rng = np.random.default_rng(0)
    pts = rng.random((5000, 3)) * 0.01  # all inside a 1-cm cube
    cls = np.where(np.arange(5000) < 2500, F.CANE, F.CORDON).astype(np.uint8)
    keep, group = voxel_downsample(pts, cls, 0.005)
    assert len(keep) == 8 * 2  # 2x2x2 voxels, two classes in each
    assert sorted(np.unique(cls[keep], return_counts=True)[1].tolist()) == [8, 8]
    assert len(np.unique(group)) == 16
    keep0, _ = voxel_downsample(pts, cls, 0.0)
    assert len(keep0) == 5000


def test_overlap_filter_drops_far_camera_where_near_one_sees():
    rng = np.random.default_rng(1)
    patch = rng.random((400, 3)) * [0.1, 0.002, 0.1]  # a 10 x 10 cm patch
    alone = patch + [0.5, 0, 0]  # seen by the far camera only
    pts = np.concatenate([patch, patch + rng.normal(0, 0.003, patch.shape), alone])
    dist = np.concatenate([np.full(400, 1.0), np.full(400, 2.0), np.full(400, 2.0)])
    keep = overlap_filter(pts, dist, 1.3, 0.01)
    assert keep[:400].all() and not keep[400:800].any() and keep[800:].all()
    assert overlap_filter(pts, dist, 2.5, 0.01).all()  # within the ratio: all kept


def _structured_scene(rng):
    """Points on a box corner, a post and sticks: enough structure to pin ICP in 6 DoF."""
    parts = []
    n = 3000
    u, v = rng.random(n), rng.random(n)
    parts.append(np.c_[-0.6 + 1.6 * u, np.full(n, 0.35), 0.5 + 1.0 * v])  # back wall
    parts.append(np.c_[-0.6 + 1.6 * u, 1.0 * v - 0.5, np.full(n, 0.5)])  # floor under it
    for k in range(12):  # slanted sticks in front of the wall
        a = np.array([-0.5 + 0.12 * k, 0.2 * rng.random(), 0.6 + 0.2 * rng.random()])
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        t = rng.random(300)[:, None] * 0.5
        parts.append(a + t * d + rng.normal(0, 0.002, (300, 3)))
    return np.concatenate(parts)


def _perturb(T, rng, t_sigma, r_sigma_deg):
    from scipy.spatial.transform import Rotation

    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(np.radians(rng.normal(0, r_sigma_deg, 3))).as_matrix()
    D[:3, 3] = rng.normal(0, t_sigma, 3)
    return T @ D


def test_icp_registration_brings_perturbed_poses_closer_to_truth():
    from vinedata.testing import look_pose

    rng = np.random.default_rng(2)
    scene = _structured_scene(rng)
    true, init, clouds = {}, {}, {}
    for pair, fwd, z0 in (("side", (0, 1, 0), 1.0), ("down", (0, 0.7, -0.7), 1.6)):
        true[pair] = np.stack([look_pose(np.array([-0.3 + 0.1 * i, -0.8, z0]), fwd)
                               for i in range(7)])
        init[pair] = np.stack([_perturb(T, rng, 0.006, 0.4) for T in true[pair]])
        clouds[pair] = []
        for T in true[pair]:
            local = (scene - T[:3, 3]) @ T[:3, :3]  # world -> camera frame
            seen = (local[:, 2] > 0.3) & (np.abs(local[:, 0]) < 0.45 * local[:, 2])
            clouds[pair].append(local[seen])
    refined, report = register_scan(clouds, init, ICPParams())
    t0, r0 = pose_errors(np.concatenate([init[k] for k in F.PAIRS]),
                         np.concatenate([true[k] for k in F.PAIRS]))
    t1, r1 = pose_errors(np.concatenate([refined[k] for k in F.PAIRS]),
                         np.concatenate([true[k] for k in F.PAIRS]))
    assert report["vertical"]["accepted"]
    assert np.median(t1) < 0.6 * np.median(t0) and np.median(r1) < 0.6 * np.median(r0)


def test_surface_distance_of_points_on_a_tube_is_zero():
    skel = {"nodes": np.array([[0, 0, 0], [0, 0, 1.0], [0, 1.0, 1.0]]),
            "edges": np.array([[0, 1], [1, 2]]), "radius": np.array([0.01, 0.05]),
            "edge_class": np.array([F.CANE, F.CORDON], np.uint8)}
    th = np.linspace(0, 2 * np.pi, 50)
    z = np.linspace(0.1, 0.9, 50)
    on = np.c_[0.01 * np.cos(th), 0.01 * np.sin(th), z]
    d = surface_distance(on, skel)
    assert np.all(d < 2e-5)
    off = on * [3, 3, 1]  # 2 cm off the axis: 1 cm out of the surface
    assert np.allclose(surface_distance(off, skel), 0.02, atol=1e-4)


def test_build_clouds_file_and_reader(tiny_h5, tmp_path):
    out = build_clouds(tiny_h5, tmp_path / "c.h5", progress=False, labels="truth",
                       voxel_m=0.01, register=False, **NO_MULTIVIEW)
    assert cloud_scan_ids(out) == ["scan000", "scan001"]
    c = load_scan_cloud(out, "scan001")
    assert isinstance(c, ScanCloud) and c.points.dtype == np.float32
    assert c.provenance.shape == (len(c), 4) and c.colors.shape == (len(c), 3)
    assert set(c.poses) == set(F.PAIRS) and c.poses["side"].shape == (7, 4, 4)
    assert len(c.select(F.CANE)) == int((c.classes == F.CANE).sum()) > 0
    assert len(c.select(F.CANE, F.CORDON)) > len(c.select(F.CANE))
    assert len(c) < 2 * 7 * 32 * 40  # voxel downsampling thinned it
    with h5py.File(out) as f:
        assert f.attrs[F.A_KIND] == "clouds" and len(f.attrs[F.A_DATASET_SHA256]) == 64
        params = json.loads(f.attrs[F.A_PARAMS])
        assert params["voxel_m"] == 0.01 and params["class_source"] == "truth"
    assert validate(out, F.KIND_CLOUDS) == []
    with pytest.raises(VineError, match="exists"):
        build_clouds(tiny_h5, out, progress=False)
    with pytest.raises(VineError, match="not a clouds file"):
        load_scan_cloud(tiny_h5, "scan000")
    with pytest.raises(VineError, match="no scan 'nope'"):
        load_scan_cloud(out, "nope")


def test_masks_file_as_class_source_with_dilation(tiny_h5, tmp_path):
    h, w = 32, 40
    m = np.zeros((7, h, w), np.uint8)
    m[:, :, 10:21] = F.CANE  # an 11-px-wide cane
    masks = {sid: {p: m for p in F.PAIRS} for sid in ("scan000", "scan001")}
    mf = write_masks_file(tmp_path / "m.h5", tiny_h5, masks, {})
    plain = scan_cloud(tiny_h5, "scan000", CloudParams(**EXACT), masks_path=mf)
    cane = plain["classes"] == F.CANE
    assert set(np.unique(plain["provenance"][cane, 3]).tolist()) == set(range(10, 21))
    dil = scan_cloud(tiny_h5, "scan000", CloudParams(dilate_px=2, **EXACT), masks_path=mf)
    prov = dil["provenance"]
    middle = (dil["classes"] == F.CANE) & (prov[:, 2] > 8) & (prov[:, 2] < 24)
    # the centre column 15 +- 2 px (away from the stripe's ends, where skeletons fork)
    assert np.unique(prov[middle, 3]).tolist() == [13, 14, 15, 16, 17]
    assert ((dil["classes"] == F.UNLABELLED) & middle.__invert__()).sum() > 0
    # masks from another dataset are refused
    other = tmp_path / "other.h5"
    _write(other, [tiny_scan("scan000", seed=5)])
    with pytest.raises(VineError, match="masks were predicted for a different dataset"):
        build_clouds(other, tmp_path / "o.h5", masks=mf, progress=False)


def test_bad_input_names_scan_and_image(tmp_path):
    # missing calibration
    s = tiny_scan("scan007")
    s.cameras = {}
    p1 = _write(tmp_path / "nocal.h5", [s])
    with pytest.raises(VineError, match=r"scan scan007 pair side: no calibration"):
        build_clouds(p1, tmp_path / "o1.h5", progress=False)
    # an all-NaN disparity
    s = tiny_scan("scan003")
    s.disparity["down"][2] = np.nan
    p2 = _write(tmp_path / "nan.h5", [s])
    with pytest.raises(VineError, match=r"scan scan003 image down/2: stored disparity is all NaN"):
        build_clouds(p2, tmp_path / "o2.h5", progress=False)
    # a mask whose size differs from its image (a hand-made, malformed masks file)
    p3 = _write(tmp_path / "ok.h5", [tiny_scan("scan001")])
    bad = tmp_path / "badmasks.h5"
    from vinedata.store import write_root_attrs

    with h5py.File(bad, "w") as f:
        write_root_attrs(f, source="synthetic", params={}, extra={F.A_KIND: "masks"})
        for pair in F.PAIRS:
            f.create_dataset(F.mask_path("scan001", pair), data=np.zeros((7, 30, 40), np.uint8))
    with pytest.raises(VineError, match=r"scan scan001 image side/0: mask is 40x30, "
                                        r"the image is 40x32"):
        build_clouds(p3, tmp_path / "o3.h5", masks=bad, progress=False)
    for o in ("o1.h5", "o2.h5", "o3.h5"):
        assert not (tmp_path / o).exists()
    assert not list(tmp_path.glob(".o*.part"))


def test_ply_and_preview(tiny_h5, tmp_path):
    import open3d as o3d

    out = build_clouds(tiny_h5, tmp_path / "c.h5", progress=False, labels="truth", **EXACT)
    c = load_scan_cloud(out, "scan000")
    ply = export_ply(c, tmp_path / "cane.ply", "cane")
    pc = o3d.io.read_point_cloud(str(ply))
    assert len(pc.points) == int((c.classes == F.CANE).sum())
    assert np.allclose(np.asarray(pc.points), c.select(F.CANE), atol=1e-6)
    # class colours are the project's one palette (as in every figure)
    from vinedata.palette import class_colours

    pc = o3d.io.read_point_cloud(str(export_ply(c, tmp_path / "cls.ply", color_by="class")))
    assert np.allclose(np.asarray(pc.colors) * 255, class_colours(c.classes), atol=0.5)
    png = preview_png(c, tmp_path / "p.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(VineError, match="unknown subset"):
        export_ply(c, tmp_path / "x.ply", "leaves")


def test_cli_clouds(tiny_h5, tmp_path, capsys):
    from vine.cli import main

    plydir = tmp_path / "ply"
    plydir.mkdir()
    rc = main(["data", "clouds", tiny_h5, str(tmp_path / "c.h5"), "--labels", "truth",
               "--no-icp", "--scans", "0:1", "--ply-dir", str(plydir), "--preview",
               str(plydir), "--json", *NO_MULTIVIEW_ARGS])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert [s["scan_id"] for s in summary["scans"]] == ["scan000"]
    assert sorted(p.name for p in plydir.iterdir()) == [
        "scan000_all.ply", "scan000_cane.ply", "scan000_cloud.png", "scan000_cordon.ply"]
    rc = main(["data", "clouds", tiny_h5, str(tmp_path / "c.h5")])
    assert rc == 2 and "exists" in capsys.readouterr().err


@pytest.mark.slow
def test_workers_give_the_same_cloud(tiny_h5, tmp_path):
    # no ICP: on the tiny scans' featureless planes ICP may slide either way
    a = build_clouds(tiny_h5, tmp_path / "a.h5", progress=False, workers=1, register=False)
    b = build_clouds(tiny_h5, tmp_path / "b.h5", progress=False, workers=2, register=False)
    for sid in cloud_scan_ids(a):
        ca, cb = load_scan_cloud(a, sid), load_scan_cloud(b, sid)
        assert np.array_equal(ca.points, cb.points) and np.array_equal(ca.classes, cb.classes)


def _synth_eval(path, sid, **kw):
    from vinedata.clouds.registration import registration_errors
    from vinedata.store import VineFile

    res = scan_cloud(path, sid, CloudParams(labels="truth", **kw))
    with VineFile(path) as vf:
        sc = vf.scan(sid)
        true = {p: sc.truth_poses(p) for p in F.PAIRS}
        before = registration_errors({p: sc.camera(p).poses for p in F.PAIRS}, true)
        skel = sc.truth_skeleton()
    after = registration_errors(res["poses"], true)
    cane = res["points"][res["classes"] == F.CANE]
    d = surface_distance(cane, skel, (F.CANE,))
    # the same with the cloud's common frame error removed: the reconstruction's own accuracy
    G = common_motion(res["poses"], true)
    d_rel = surface_distance(cane @ G[:3, :3].T + G[:3, 3], skel, (F.CANE,))
    return res, before, after, d, d_rel


def test_synthetic_scan_registration_and_cane_accuracy(synth_h5):
    res, before, after, d, d_rel = _synth_eval(synth_h5, "scan000", disparity="truth")
    # ICP makes the 14 cameras agree with each other far better than the stored poses ...
    assert after["relative_translation_m"].mean() < 0.3 * before["relative_translation_m"].mean()
    assert after["relative_rotation_deg"].mean() < 0.5 * before["relative_rotation_deg"].mean()
    # ... and, anchored to the stored poses on average, lands closer to the truth too
    assert after["translation_m"].mean() < before["translation_m"].mean()
    assert after["rotation_deg"].mean() < before["rotation_deg"].mean()
    assert res["info"]["registration"]["vertical"]["accepted"]
    # cane points from the true disparity lie on the true cane surfaces within millimetres,
    # once the world frame's own error (the stored poses' mean error) is taken out
    assert len(d) > 1000 and np.median(d) < 0.01
    assert np.median(d_rel) < 0.0015 and np.percentile(d_rel, 95) < 0.005


@pytest.mark.slow
def test_synthetic_sgbm_and_overlap_filter(synth_h5):
    p95 = {}
    for ratio in (1.1, None):
        _, before, after, _, d = _synth_eval(synth_h5, "scan001", disparity="sgbm",
                                             overlap_ratio=ratio)
        assert after["relative_translation_m"].mean() < before["relative_translation_m"].mean()
        p95[ratio] = np.percentile(d, 95)
        assert np.median(d) < 0.015
    assert p95[1.1] <= p95[None]


def test_bad_stereo_inputs_name_scan_pair_and_position(tiny_h5, tmp_path, capsys):
    """A pair of different sizes: one line, nothing written."""
    import shutil

    import h5py

    from vine.cli import main

    bad = tmp_path / "bad.h5"
    shutil.copy(tiny_h5, bad)
    with h5py.File(bad, "a") as f:
        path = F.image_path("scan000", "side", "right")
        right = f[path][()]
        del f[path]
        f[path] = right[:, :, :-4]
    out = tmp_path / "c.h5"
    assert main(["data", "clouds", str(bad), str(out), "--disparity", "sgbm"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "scan scan000 image side/0: left image is 40x32, right 36x32" in err
    assert not out.exists()  # older format versions: tests/test_format.py


def test_the_clouds_command_defaults_are_cloud_params():
    import argparse

    from vinedata.clouds.params import CloudParams
    from vinedata.commands.clouds import add_arguments, cloud_params

    p = argparse.ArgumentParser()
    add_arguments(p)
    assert CloudParams(**cloud_params(p.parse_args(["in.h5", "out.h5"]))) == CloudParams()
    # 0 / -1 switch a check off: None in CloudParams
    off = CloudParams(**cloud_params(p.parse_args(
        ["in.h5", "out.h5", "--silhouette", "0", "--free-space", "-1", "--overlap-ratio", "0",
         "--no-icp"])))
    assert off.silhouette_share is None and off.free_space_violations is None
    assert off.overlap_ratio is None and off.register is False
    assert "(default: 1)" in " ".join(a.help for a in p._actions if a.dest == "free_space")
