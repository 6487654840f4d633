"""The vigor model: known linear relations, noise, seeded splits, no leakage, features, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from skeleton.vigor.features import FEATURES, KICHERER, MILLAN, OURS, feature_table
from skeleton.vigor.model import VigorModel, drop_one, evaluate_splits, split_indices
from vinedata.errors import VineError
from vinedata.testing import (CORDON_VOXELS, PIXEL_FOOTPRINT_M2, PRED_CANE_PIXELS,
                              TRUE_CANE_PIXELS, cane_voxels_of, skeleton_len_of, write_vine_files)


def _linear_data(n=60, seed=0, noise=1e-3):
    rng = np.random.default_rng(seed)
    # features on very different scales, as voxels, metres and pixels are
    X = rng.normal(size=(n, 5)) * np.array([300.0, 50.0, 0.1, 4.0, 2e4]) + \
        np.array([2000.0, 400.0, 1.2, 30.0, 1e5])
    w = np.array([1e-3, -2e-3, 0.5, 0.02, 5e-6])
    y = X @ w + 0.3 + rng.normal(scale=noise, size=n)
    return X, y, w


def test_known_linear_relation_recovered():
    X, y, w = _linear_data()
    s = evaluate_splits(X, y, folds=30, seed=1)
    assert s.summary()["r2_mean"] > 0.99
    assert s.summary()["rmse_mean"] < 3e-3
    m = VigorModel().fit(X, y)
    # weights on z-scores, divided by the feature scale, are the weights in feature units
    assert m.coef_ / m.scaler_.scale_ == pytest.approx(w, rel=1e-2)
    assert np.allclose(m.predict(X), y, atol=5e-3)


def test_pure_noise_gives_no_skill():
    rng = np.random.default_rng(5)
    X, y = rng.normal(size=(60, 5)), rng.normal(size=60)
    s = evaluate_splits(X, y, folds=100, seed=0).summary()
    # an uninformative fit does worse on held-out vines than predicting their mean
    assert s["r2_mean"] < 0.05
    assert s["r2_mean"] > -1.0


def test_splits_reproducible_by_seed():
    a, b, c = (split_indices(40, 100, 0.3, seed) for seed in (7, 7, 8))
    assert all(np.array_equal(t1, t2) and np.array_equal(e1, e2)
               for (t1, e1), (t2, e2) in zip(a, b))
    assert any(not np.array_equal(e1, e2) for (_, e1), (_, e2) in zip(a, c))
    for tr, te in a:
        assert len(te) == 12 and len(tr) == 28 and not set(tr) & set(te)
    X, y, _ = _linear_data(n=40, noise=0.5)
    r1 = evaluate_splits(X, y, folds=20, seed=3)
    r2 = evaluate_splits(X, y, folds=20, seed=3)
    r3 = evaluate_splits(X, y, folds=20, seed=4)
    assert np.array_equal(r1.r2, r2.r2) and not np.array_equal(r1.r2, r3.r2)


def test_shuffle_splits_are_70_30_disjoint_and_sklearns():
    from sklearn.model_selection import ShuffleSplit

    for n, n_test in ((10, 3), (40, 12), (41, 13)):  # ShuffleSplit: ceil(0.3 n) test vines
        splits = split_indices(n, folds=25, test_size=0.3, seed=5)
        want = ShuffleSplit(n_splits=25, test_size=0.3, random_state=5).split(np.zeros((n, 1)))
        assert len(splits) == 25
        for (tr, te), (wtr, wte) in zip(splits, want):
            assert len(te) == n_test and len(tr) == n - n_test
            assert not set(tr) & set(te) and sorted([*tr, *te]) == list(range(n))
            assert np.array_equal(tr, wtr) and np.array_equal(te, wte)
    with pytest.raises(VineError, match="fewer than 2"):
        split_indices(5, test_size=0.2)
    with pytest.raises(VineError, match="--test-size"):
        split_indices(10, test_size=1.0)
    with pytest.raises(VineError, match="--folds"):
        split_indices(10, folds=0)


def test_cross_validate_scores_equal_a_hand_loop():
    """`cross_validate` over the ShuffleSplit splits gives the numbers of fitting each split."""
    from sklearn.metrics import mean_squared_error, r2_score

    X, y, _ = _linear_data(n=30, noise=0.3)
    r = evaluate_splits(X, y, folds=15, seed=9)
    oof_sum, oof_n = np.zeros(30), np.zeros(30)
    for k, (tr, te) in enumerate(split_indices(30, 15, 0.3, 9)):
        p = VigorModel().fit(X[tr], y[tr]).predict(X[te])
        assert r.r2[k] == r2_score(y[te], p)
        assert r.rmse[k] == np.sqrt(mean_squared_error(y[te], p))
        oof_sum[te] += p
        oof_n[te] += 1
    tested = oof_n > 0
    assert np.allclose(r.oof_mean[tested], oof_sum[tested] / oof_n[tested], rtol=0, atol=1e-12)
    assert np.isnan(r.oof_mean[~tested]).all()


def test_every_model_sees_the_same_splits():
    X, y, _ = _linear_data(n=40, noise=0.5)
    r = evaluate_splits({"a": X, "b": X.copy(), "c": X[:, :2]}, y, folds=20, seed=2)
    assert np.array_equal(r["a"].r2, r["b"].r2)
    assert np.array_equal(r["a"].rmse, r["b"].rmse)
    assert not np.array_equal(r["a"].r2, r["c"].r2)


def test_normalisation_fitted_on_training_split_only():
    X, y, _ = _linear_data(n=40)
    # one extreme vine: a scaler fitted on all rows has a far larger mean and spread than
    # one fitted without it, so any leak of the test rows into the scaler is visible
    X[0, :] *= 100.0
    r = evaluate_splits(X, y, folds=20, seed=0, keep_models=True)
    splits = split_indices(len(y), 20, 0.3, 0)
    held_out = 0
    for m, (tr, te) in zip(r.models, splits):
        assert np.allclose(m.scaler_.mean_, X[tr].mean(axis=0))
        assert np.allclose(m.scaler_.scale_, X[tr].std(axis=0))
        if 0 in te:
            held_out += 1
            assert not np.allclose(m.scaler_.mean_, X.mean(axis=0), rtol=0.1)
    assert held_out > 0
    # the model's own fit is on exactly the rows it is given
    m = VigorModel().fit(X[5:], y[5:])
    assert np.allclose(m.scaler_.mean_, X[5:].mean(axis=0))


def test_drop_one_finds_the_informative_feature():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(50, 5))
    y = 2.0 * X[:, 0] + 0.2 * X[:, 3] + rng.normal(scale=0.1, size=50)
    names = [f"f{i}" for i in range(5)]
    d = {k: v.summary()["r2_mean"] for k, v in drop_one(X, y, names, folds=30).items()}
    assert list(d) == ["all"] + [f"without {n}" for n in names]
    assert d["all"] > 0.98
    assert d["without f0"] < 0.2  # the feature carrying the signal
    assert d["without f3"] < d["all"] - 0.005  # the weak one still helps
    assert abs(d["without f1"] - d["all"]) < 0.01  # pure noise features do not


def test_bad_input():
    with pytest.raises(VineError, match="NaN"):
        evaluate_splits(np.array([[1.0], [np.nan], [2.0], [3.0], [4.0]]), np.arange(5.0))
    with pytest.raises(VineError, match="at least 4"):
        evaluate_splits(np.ones((3, 2)), np.ones(3))
    with pytest.raises(VineError, match="rows"):
        evaluate_splits(np.ones((6, 2)), np.ones(7))


def test_feature_table_on_constructed_files(tmp_path):
    p = write_vine_files(tmp_path, n=8)
    t = feature_table(p["dataset"], p["clouds"], p["skeletons"])
    assert t.names == FEATURES and t.scan_ids[0] == "scan000" and len(t.y) == 8
    assert t.column("cane_voxels").tolist() == [cane_voxels_of(i) for i in range(8)]
    assert t.column("cordon_voxels").tolist() == [CORDON_VOXELS] * 8
    assert t.column("pole_distance_m").tolist() == [1.0] * 8
    assert t.column("skeleton_length_m") == pytest.approx([skeleton_len_of(i) for i in range(8)])
    assert t.column("cane_pixels").tolist() == [TRUE_CANE_PIXELS] * 8
    assert t.cane_area_m2 == pytest.approx([TRUE_CANE_PIXELS * PIXEL_FOOTPRINT_M2] * 8)
    assert t.y == pytest.approx(0.5 + 0.1 * np.arange(8))
    tp = feature_table(p["dataset"], p["clouds"], p["skeletons"], masks=p["masks"])
    assert tp.column("cane_pixels").tolist() == [PRED_CANE_PIXELS] * 8
    assert tp.inputs["masks"] == p["masks"]
    assert set(t.models()) == {OURS, MILLAN, KICHERER}


def test_vigor_cli(tmp_path, capsys):
    from vine.cli import main

    p = write_vine_files(tmp_path, n=8)
    out = tmp_path / "fig"
    rc = main(["vigor", "evaluate", p["dataset"], "--clouds", p["clouds"], "--skeletons",
               p["skeletons"], "--masks", p["masks"], "--folds", "10", "--seed", "1",
               "--json", "--out", str(out)])
    assert rc == 0
    r = json.loads(capsys.readouterr().out)
    assert r["n_vines"] == 8 and set(r["sources"]) == {"truth", "predicted"}
    # the weight is exactly linear in cane voxels here; pixel counts are the same for all
    ours = r["sources"]["truth"]["models"][OURS]
    assert ours["r2_mean"] > 0.999 and ours["rmse_mean"] < 1e-6
    assert r["sources"]["truth"]["models"][MILLAN]["r2_mean"] <= 0.0
    assert r["sources"]["truth"]["drop_one"]["without cane_voxels"]["r2_mean"] > 0.999  # skeleton length is linear in i too
    assert r["ceiling"] is not None  # tiny scans carry ground truth
    for f in r["figures"]:
        assert open(f, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert len(r["figures"]) == 4
    # plain-text table
    assert main(["vigor", "evaluate", p["dataset"], "--clouds", p["clouds"], "--skeletons",
                 p["skeletons"], "--folds", "5"]) == 0
    text = capsys.readouterr().out
    assert "cane pixel count (Millan 2019)" in text and "ceiling" in text
    # predicted source without masks, and a missing clouds file: one clear line, exit 2
    assert main(["vigor", "evaluate", p["dataset"], "--clouds", p["clouds"],
                 "--source", "predicted"]) == 2
    assert "--masks" in capsys.readouterr().err
    assert main(["vigor", "evaluate", p["dataset"], "--clouds", str(tmp_path / "no.h5")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_skeleton_length_computed_when_no_skeletons_file(tmp_path):
    p = write_vine_files(tmp_path, n=4, masks=False)
    t = feature_table(p["dataset"], p["clouds"])  # graph-and-refine on cane + cordon points
    assert t.inputs["skeletons"] == "computed (graph)"
    # two straight runs: the cane along x over its voxels, the cordon along y over 20 voxels
    expected = np.array([cane_voxels_of(i) + CORDON_VOXELS for i in range(4)]) * 0.02
    assert t.column("skeleton_length_m") == pytest.approx(expected, rel=0.25)


def test_true_features_match_synthetic_truth(synth_h5):
    from skeleton.vigor.features import TRUE_FEATURES, true_features
    from vinedata.store import VineFile

    with VineFile(synth_h5) as vf:
        for scan in vf.scans():
            t = dict(zip(TRUE_FEATURES, true_features(scan)))
            a = scan.attrs
            # the generator's one-year cane volume (truncated cones) vs sum of pi r^2 L per edge
            assert t["true_cane_volume_m3"] == pytest.approx(a["cane_volume_m3"], rel=1e-3)
            assert t["true_old_wood_volume_m3"] > t["true_cane_volume_m3"] * 0.05
            assert t["true_skeleton_length_m"] > a["cane_length_m"]  # cordon and trunk too
            assert t["pole_distance_m"] == pytest.approx(scan.pole_distance_m)
            assert t["true_cane_pixels"] > 0


@pytest.mark.slow
def test_synthetic_pipeline_end_to_end(tmp_path):
    """Six synthetic vines: synth -> clouds (true classes) -> features, report, export."""
    from skeleton.vigor.dataset import PruningWeightDataset
    from skeleton.vigor.export import export_pruning_weight
    from skeleton.vigor.report import CEILING, vigor_report
    from vinedata.clouds.fusion import build_clouds
    from vinedata.synth import synthesize

    ds = synthesize(tmp_path / "s.h5", n_scans=6, seed=2, preset="test")
    clouds = build_clouds(ds, tmp_path / "c.h5", labels="truth", progress=False)
    r = vigor_report(ds, clouds, folds=10, seed=0, out_dir=tmp_path / "fig")
    assert r["n_vines"] == 6 and len(r["figures"]) == 2
    assert r["ceiling"]["features"][0] == "true_cane_volume_m3"
    assert np.isfinite(r["ceiling"]["models"][CEILING]["rmse_mean"])
    # the weight's own parts: before the scale's noise (3 % + 20 g) it is nearly exact
    from skeleton.vigor.report import ORACLE_WEIGHT_PARTS

    parts = [r["ceiling"]["models"][k] for k in ORACLE_WEIGHT_PARTS]
    assert parts[1]["rmse_mean"] < 0.15 and parts[1]["rmse_mean"] <= parts[0]["rmse_mean"] + 0.05
    means = r["sources"]["truth"]["feature_mean"]
    assert means["cane_voxels"] > 100 and means["cordon_voxels"] > 50
    assert 0.5 < means["skeleton_length_m"] < 200 and means["cane_pixels"] > 1000
    assert 0.7 < means["pole_distance_m"] < 1.4
    t = feature_table(ds, clouds)
    from skeleton.vigor.features import true_feature_table

    Xt = true_feature_table(ds, t.scan_ids)
    # the synthetic weight is cane volume x density + a few % noise
    assert np.corrcoef(Xt[:, 0], t.y)[0, 1] > 0.95
    # more one-year wood, more cane voxels seen
    assert np.corrcoef(t.column("cane_voxels"), Xt[:, 0])[0, 1] > 0.5
    out = export_pruning_weight(ds, clouds, tmp_path / "pw.h5", n_points=256)
    assert out["scans"] == 6
    item = PruningWeightDataset(tmp_path / "pw.h5")[0]
    assert item["points"].shape == (256, 3)
    assert item["features"][0].item() == t.X[0, 0]


def test_masks_of_another_dataset_rejected(tmp_path):
    from vinedata.masks import write_masks_file
    from vinedata.store import VineFile
    from vinedata.testing import write_tiny_dataset

    (tmp_path / "a").mkdir()
    p = write_vine_files(tmp_path / "a", n=4)

    other = write_tiny_dataset(tmp_path / "other.h5", n_scans=4, h=16, w=20)
    with VineFile(other) as vf:
        masks = {s.scan_id: {pr: s.truth_classes(pr) for pr in s.pairs} for s in vf.scans()}
    write_masks_file(tmp_path / "om.h5", other, masks, params={})
    with pytest.raises(VineError, match="scan000 pair side: masks shape"):
        feature_table(p["dataset"], p["clouds"], p["skeletons"], masks=tmp_path / "om.h5")
