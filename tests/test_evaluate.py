"""`vine skeleton evaluate` and the evaluation library on a synthetic scan with truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from skeleton.evaluate.runner import evaluate, format_table, parse_methods, write_outputs
from skeleton.evaluate.truth import ground_truth_metrics, junction_recall, radius_relative_curve, truth_to_skeleton
from skeleton.model import Skeleton
from skeleton.evaluate.reproject import reprojection_iou, scan_views
from vinedata import format as F
from vinedata.errors import VineError

FAST = {"laplacian": {"max_points": 1500}, "adtree": {"max_points": 3000}}


@pytest.fixture(scope="module")
def synth_clouds(tmp_path_factory):
    """One synthetic scan (preset `test`) and its fused clouds file, from the true disparity:
    these tests check the metrics, and at the `test` preset's 204x171 pixels one pixel of
    estimated disparity is 5 cm of depth (the realistic path is measured in
    benchmarks/realistic.py at `small` and `full`)."""
    from vinedata.clouds.fusion import build_clouds
    from vinedata.synth import synthesize

    d = tmp_path_factory.mktemp("evalsynth")
    ds = synthesize(d / "s.h5", n_scans=1, seed=3, preset="test")
    clouds = d / "c.h5"
    build_clouds(ds, clouds, disparity="truth")
    return str(ds), str(clouds)


def test_true_skeleton_on_true_mask_high_iou_shift_lower(synth_clouds):
    from vinedata.store import VineFile

    ds, _ = synth_clouds
    with VineFile(ds) as vf:
        scan = vf.scan(vf.scan_ids[0])
        truth = truth_to_skeleton(scan.truth_skeleton())
        views = list(scan_views(scan, poses={p: scan.truth_poses(p) for p in scan.pairs}))
        iou = reprojection_iou(truth, views).iou
        moved = Skeleton.from_graph(truth.nodes + [0.0, 0.0, 0.02], truth.edges, truth.radius)
        iou_moved = reprojection_iou(moved, views).iou
    print(f"synthetic truth IoU {iou:.3f}, shifted 2 cm {iou_moved:.3f}")
    assert len(views) == 14
    assert iou > 0.85
    assert iou_moved < 0.6 * iou


def test_evaluate_all_methods_on_a_synthetic_scan(synth_clouds, tmp_path):
    ds, clouds = synth_clouds
    ev = evaluate(ds, clouds, ["graph", "laplacian", "adtree", "truth"],
                  method_params=FAST, out_dir=tmp_path, show_progress=False)
    rows = {r["method"]: r for r in ev.rows}
    assert set(rows) == {"graph", "laplacian", "adtree", "truth"}
    for r in rows.values():
        assert 0 <= r["iou"] <= 1 and r["n_images"] == 14
        assert 0 <= r["f1"] <= 1
    # AdTree-style joins everything: one cluster; the truth recalls all observable truth.
    assert rows["adtree"]["clusters"] == 1
    assert rows["truth"]["recall"] == 1.0 and rows["truth"]["junction_recall"] == 1.0
    # Graph-and-refine is the accurate one against the truth.
    assert rows["graph"]["f1"] > 0.7
    assert rows["graph"]["f1"] > rows["laplacian"]["f1"]
    assert rows["graph"]["iou"] > rows["laplacian"]["iou"]
    # One overlay per method, Fig. 6 colours in it.
    assert len(ev.overlays) == 4
    paths = write_outputs(ev, tmp_path)
    doc = json.loads(open(paths["json"]).read())
    assert doc["summary"]["adtree"]["clusters"] == 1.0
    assert "graph" in format_table(ev)
    with pytest.raises(VineError, match="exists"):
        write_outputs(ev, tmp_path)


def test_cli_json_means_and_errors(synth_clouds, tmp_path, capsys):
    from vine.cli import main

    ds, clouds = synth_clouds
    rc = main(["skeleton", "evaluate", ds, clouds, "--methods", "truth", "--json",
               "--means-only", "--out", str(tmp_path / "o"), "--overlays", "0",
               "--poses", "truth"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["summary"]["truth"]["iou"] > 0.85
    assert (tmp_path / "o" / "comparison.png").stat().st_size > 1000
    # Existing outputs are refused before any work.
    assert main(["skeleton", "evaluate", ds, clouds, "--methods", "truth",
                 "--out", str(tmp_path / "o")]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["skeleton", "evaluate", ds, str(tmp_path / "nope.h5")]) == 2
    assert "no such" in capsys.readouterr().err
    assert main(["skeleton", "evaluate", ds, clouds, "--methods", "magic"]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main(["skeleton", "evaluate", ds, clouds, "--scans", "5:9"]) == 2
    assert "selects no scans" in capsys.readouterr().err
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    assert main(["skeleton", "evaluate", ds, str(bad)]) == 2
    assert "bad.h5" in capsys.readouterr().err


def test_parsers():
    assert parse_methods("graph, adtree,graph") == ["graph", "adtree"]
    with pytest.raises(VineError):
        parse_methods("")
    with pytest.raises(VineError, match="unknown method"):
        parse_methods("graph,nope")


def test_gt_metrics_known_answers():
    # Truth: a T (junction at the middle); prediction: the same T shifted 3 mm, radii +1 mm.
    nodes = np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [0.5, 0, 0.4]], float)
    edges = [[0, 1], [1, 2], [1, 3]]
    truth = Skeleton.from_graph(nodes, edges, 0.005)
    pred = Skeleton.from_graph(nodes + [0, 0.003, 0], edges, 0.006)
    g = ground_truth_metrics(pred, truth)
    assert g.f1 == 1.0 and g.junction_recall == 1.0 and g.n_true_junctions == 1
    assert abs(g.median_radius_error_mm - 1.0) < 1e-6
    # Radius-relative curve: a 3 mm offset is 0.6 true radii, so F1 is 0 below t = 0.6
    # and 1 from there: area ~ 0.4.
    from skeleton.evaluate.samples import sample_skeleton

    pp = sample_skeleton(pred)[0]
    tp, tr, _ = sample_skeleton(truth)
    t, f1, auc = radius_relative_curve(pp, tp, tr)
    assert f1[t < 0.55].max() == 0 and f1[t > 0.65].min() == 1.0
    assert abs(auc - 0.4) < 0.03
    # Missing the branch: recall drops by its share of length (0.4 of 1.4), no junction.
    partial = Skeleton.from_graph(nodes[:3], edges[:2], 0.005)
    g2 = ground_truth_metrics(partial, truth)
    assert abs(g2.recall - 1.0 / 1.4) < 0.01 and g2.precision == 1.0
    assert junction_recall(partial, truth) == (0.0, 1)


def test_junction_precision_and_radius_bias_by_class():
    from skeleton.evaluate.truth import junction_precision, radius_bias_by_class
    from vinedata import format as F

    nodes = np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [0.5, 0, 0.4]], float)
    truth = Skeleton.from_graph(nodes, [[0, 1], [1, 2], [1, 3]], [0.02, 0.02, 0.005])
    cls = np.array([F.CORDON, F.CORDON, F.CANE])
    # Prediction: cordon 5 mm too thick, cane right, and a spurious fork at x = 0.9.
    pn = np.concatenate([nodes, [[0.9, 0, 0], [0.9, 0, 0.1]]])
    pred = Skeleton.from_graph(pn, [[0, 1], [1, 4], [4, 2], [1, 3], [4, 5]],
                               [0.025, 0.025, 0.025, 0.005, 0.005])
    b = radius_bias_by_class(pred, truth, cls)
    assert abs(b[F.CORDON] - 0.005) < 1e-9 and abs(b[F.CANE]) < 1e-9
    assert junction_precision(pred, truth) == 0.5
    g = ground_truth_metrics(pred, truth, edge_class=cls)
    assert abs(g.radius_bias_cordon_mm - 5.0) < 1e-6


def test_aligned_f1_separates_a_registration_offset_from_the_skeletons_shape():
    from skeleton.evaluate.truth import apply_rigid, rigid_offset
    from skeleton.tubes import vine_skeleton

    # a vine-sized truth: a cordon and canes; the prediction is the same skeleton placed
    # 8 mm off and turned 0.4 degrees, as a stored pose's calibration error places a cloud
    truth = vine_skeleton(1)
    a = np.deg2rad(0.4)
    G = np.eye(4)
    G[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    G[:3, 3] = [0.006, -0.004, 0.004]
    pred = Skeleton.from_graph(apply_rigid(G, truth.nodes), truth.edges, truth.radius)
    g = ground_truth_metrics(pred, truth)
    assert g.f1 < 0.95  # F1 at 1 cm counts the offset (0.92 here)
    assert g.f1_aligned > 0.99  # the shape itself is exact
    moved = np.linalg.norm(apply_rigid(G, truth.nodes) - truth.nodes, axis=1).mean() * 1000
    assert abs(g.registration_offset_mm - moved) < 0.5
    # the motion found is the inverse of the one applied
    back = rigid_offset(apply_rigid(G, truth.nodes), truth.nodes)
    assert np.abs(apply_rigid(back @ G, truth.nodes) - truth.nodes).max() < 1e-4
    # a prediction already in place: no motion, the same F1
    g0 = ground_truth_metrics(truth, truth)
    assert g0.f1 == g0.f1_aligned == 1.0 and g0.registration_offset_mm < 1e-6


def test_predicted_masks_file_replaces_labels(synth_clouds, tmp_path):
    from vinedata.masks import write_masks_file
    from vinedata.store import VineFile

    ds, clouds = synth_clouds
    with VineFile(ds) as vf:
        sid = vf.scan_ids[0]
        scan = vf.scan(sid)
        good = {sid: {p: scan.truth_classes(p) for p in scan.pairs}}
        empty = {sid: {p: np.zeros_like(scan.truth_classes(p)) for p in scan.pairs}}
    write_masks_file(tmp_path / "good.h5", ds, good, params={})
    write_masks_file(tmp_path / "empty.h5", ds, empty, params={})
    ev = evaluate(ds, clouds, ["truth"], masks_path=tmp_path / "good.h5", poses="truth",
                  show_progress=False)
    assert ev.rows[0]["n_images"] == 14 and ev.rows[0]["iou"] > 0.85
    # A mask without cane: nothing intersects, everything drawn is "red".
    ev0 = evaluate(ds, clouds, ["truth"], masks_path=tmp_path / "empty.h5", poses="truth",
                   show_progress=False)
    assert ev0.rows[0]["iou"] == 0.0
    with pytest.raises(VineError):
        evaluate(ds, clouds, ["truth"], masks_path=tmp_path / "missing.h5", show_progress=False)


def test_stored_skeletons_are_read_not_rerun(synth_clouds, tmp_path):
    """--skeletons: a method stored by `vine skeleton batch` scores exactly as a fresh run."""
    from vine.cli import main

    ds, clouds = synth_clouds
    skels = tmp_path / "sk.h5"
    assert main(["skeleton", "batch", clouds, str(skels), "--method", "graph"]) == 0
    fresh = evaluate(ds, clouds, ["graph"], show_progress=False)
    stored = evaluate(ds, clouds, ["graph", "adtree"], skeletons_path=skels, show_progress=False,
                      method_params=FAST)
    a, b = fresh.rows[0], stored.rows[0]
    assert a["iou"] == pytest.approx(b["iou"]) and a["clusters"] == b["clusters"]
    assert np.isnan(b["seconds"]) and not np.isnan(stored.rows[1]["seconds"])  # adtree was run


def test_cane_columns_score_the_cane_model_and_match_the_library(synth_clouds):
    """--canes: graph's row holds what `skeleton.canes.truth.score_canes` gives for the same
    skeleton."""
    from skeleton.canes.truth import score_canes
    from skeleton.graph import GraphSkeletonizer
    from vinedata.clouds.file import load_scan_cloud
    from vinedata.store import VineFile

    ds, clouds = synth_clouds
    ev = evaluate(ds, clouds, ["graph"], show_progress=False, canes=True)
    row = ev.rows[0]
    cloud = load_scan_cloud(clouds, row["scan"])
    keep = np.isin(cloud.classes, (F.CANE, F.CORDON))
    pts, cls = np.asarray(cloud.points[keep], np.float64), cloud.classes[keep]
    with VineFile(ds) as vf:
        truth = vf.scan(row["scan"]).truth_skeleton()
    sk = GraphSkeletonizer().run(pts)
    want, _ = score_canes(sk, pts, cls, truth)
    for k in ("f1", "attribution_accuracy", "median_length_error", "n_matched"):
        assert row[f"cane_{k}"] == pytest.approx(want[k], nan_ok=True), k
    assert 0 < row["cane_n_matched"] <= row["cane_n_true"]
    # true disparity, true labels at the `test` preset: measured 0.80 and 0.92
    assert row["cane_f1"] > 0.6 and row["cane_attribution_accuracy"] > 0.8
    assert "cane_f1" in ev.summary["graph"]


def test_camera_visible_keeps_what_an_image_sees_and_drops_the_hidden():
    from skeleton.evaluate.visible import camera_visible, visible_edges

    # one camera at the origin looking down +z (camera frame = world), 100 x 80 pixels
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    pose = np.eye(4)
    depth = np.full((80, 100), np.inf)
    depth[:, 50:] = 0.8  # a wall 0.8 m away over the right half of the image
    r = 0.004
    nodes = np.array([[-0.2, 0, 1.0], [-0.05, 0, 1.0],   # 0-1: in front of the camera, seen
                      [0.05, 0, 1.0], [0.2, 0, 1.0],     # 2-3: behind the wall, hidden
                      [3.0, 0, 1.0], [3.2, 0, 1.0]])     # 4-5: outside the frame
    sk = Skeleton.from_graph(nodes, np.array([[0, 1], [2, 3], [4, 5]]), np.full(3, r))
    depth[:, :50] = 1.0 - r  # the left half sees the first cane's front surface
    assert visible_edges(sk, [(K, pose, depth)]).tolist() == [True, False, False]
    # no image: nothing seen; the wall taken away: the second cane is seen too
    assert not visible_edges(sk, []).any()
    open_depth = np.where(np.arange(100)[None, :] >= 50, 1.0 - r, depth)
    assert visible_edges(sk, [(K, pose, depth), (K, pose, open_depth)]).tolist() == [True, True, False]
    vis = camera_visible(sk, [(K, pose, depth)])
    assert len(vis.edges) == 1 and abs(vis.length_m - 0.15) < 1e-9
    # scored against it, a prediction of the first cane recalls all of what is seen
    g = ground_truth_metrics(Skeleton.from_graph(nodes[:2], np.array([[0, 1]]), np.full(1, r)),
                             sk, visible=vis)
    assert g.recall_visible == 1.0 and g.f1_visible == 1.0 and g.recall < 0.5
    assert np.isnan(ground_truth_metrics(sk, sk).f1_visible)  # not asked for: NaN


def test_evaluate_scores_against_the_truth_the_cameras_see(synth_clouds):
    ds, clouds = synth_clouds
    ev = evaluate(ds, clouds, ["graph", "truth"], show_progress=False)
    rows = {r["method"]: r for r in ev.rows}
    t, g = rows["truth"], rows["graph"]
    # the truth itself recalls all the cameras see, and the true-depth cloud shows about what
    # the images see (at the `test` preset's 204 x 171 pixels the images see 12 % more wood
    # than the filtered cloud keeps: slivers a few pixels long)
    assert t["recall_visible"] == 1.0 and 0 < t["true_length_visible_m"]
    assert 0.9 * t["true_length_m"] < t["true_length_visible_m"] < 1.2 * t["true_length_m"]
    assert 0.5 < g["f1_visible"] <= 1.0
    assert "F1 visible" in format_table(ev)
