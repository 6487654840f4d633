"""One consistent command line for `vine skeleton`, `vine vigor` and `vine data export-pw`.

Provenance checked wherever files are combined, the same `--scans`/`--workers`/`--overwrite`
everywhere, small samples said plainly, bounded figures with legends, one JSON document.
Constructed files (`vinedata.testing.write_vine_files`) with known provenance.
"""

from __future__ import annotations

import json
import math
import shutil

import h5py
import numpy as np
import pytest

from vine.cli import main as vine
from vinedata import format as F
from vinedata.atomic import sha256_file


def _record(path, dataset, clouds=None):
    """Give a constructed clouds or skeletons file the provenance the real writers record."""
    with h5py.File(path, "a") as f:
        f.attrs[F.A_DATASET] = str(dataset)
        f.attrs[F.A_DATASET_SHA256] = sha256_file(dataset)
        if clouds is not None:
            f.attrs[F.A_CLOUDS] = str(clouds)
            f.attrs[F.A_CLOUDS_SHA256] = sha256_file(clouds)


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    """Dataset A with its clouds, skeletons and masks; dataset B (same scan ids, other
    data) with clouds, skeletons and masks of its own."""
    from vinedata.masks import write_masks_file
    from vinedata.store import VineFile
    from vinedata.testing import write_vine_files

    d = tmp_path_factory.mktemp("two")
    (d / "a").mkdir()
    (d / "b").mkdir()
    a = write_vine_files(d / "a", n=8)
    _record(a["clouds"], a["dataset"])
    _record(a["skeletons"], a["dataset"], a["clouds"])
    # B: the same constructed scans with other pruning weights: other bytes, same ids
    b = {"dataset": str(d / "b" / "d.h5")}
    shutil.copy(a["dataset"], b["dataset"])
    with h5py.File(b["dataset"], "a") as f:
        for sid in f[F.SCANS]:
            f[F.scan_path(sid)].attrs[F.A_PRUNING_WEIGHT] = 2.0
    for kind in ("clouds", "skeletons"):
        b[kind] = str(d / "b" / f"{kind}.h5")
        shutil.copy(a[kind], b[kind])
    _record(b["clouds"], b["dataset"])
    _record(b["skeletons"], b["dataset"], b["clouds"])
    b["masks"] = str(d / "b" / "m.h5")
    with VineFile(b["dataset"]) as vf:
        masks = {s.scan_id: {p: s.truth_classes(p) for p in s.pairs} for s in vf.scans()}
    write_masks_file(b["masks"], b["dataset"], masks, params={})
    return a, b, d


# ---- provenance ------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["skeleton evaluate", "vigor evaluate", "data export-pw"])
@pytest.mark.parametrize("kind, made", [("masks", "masks were predicted for"),
                                        ("clouds", "clouds were built from"),
                                        ("skeletons", "skeletons were computed from")])
def test_files_of_another_dataset_are_refused(two, command, kind, made, tmp_path, capsys):
    a, b, _ = two
    files = {k: a[k] for k in ("clouds", "skeletons", "masks")}
    files[kind] = b[kind]  # the same scan ids, another dataset
    out = tmp_path / "out"
    if command == "skeleton evaluate":
        argv = ["skeleton", "evaluate", a["dataset"], files["clouds"], "--masks", files["masks"],
                "--skeletons", files["skeletons"], "--methods", "graph", "--out", str(out)]
    elif command == "vigor evaluate":
        argv = ["vigor", "evaluate", a["dataset"], "--clouds", files["clouds"], "--masks",
                files["masks"], "--skeletons", files["skeletons"], "--folds", "3",
                "--out", str(out)]
    else:
        out = tmp_path / "pw.h5"
        argv = ["data", "export-pw", a["dataset"], files["clouds"], str(out), "--masks",
                files["masks"], "--skeletons", files["skeletons"]]
    assert vine(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"{files[kind]}: {made} a different dataset" in err and a["dataset"] in err
    assert not out.exists()


def test_files_of_the_same_dataset_are_accepted(two, tmp_path, capsys):
    a, _, _ = two
    assert vine(["vigor", "evaluate", a["dataset"], "--clouds", a["clouds"], "--masks",
                 a["masks"], "--skeletons", a["skeletons"], "--folds", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_vines"] == 8
    assert vine(["data", "export-pw", a["dataset"], a["clouds"], str(tmp_path / "pw.h5"),
                 "--masks", a["masks"], "--skeletons", a["skeletons"], "--points", "16"]) == 0
    # moved, same bytes: the same dataset
    moved = tmp_path / "moved.h5"
    shutil.copy(a["dataset"], moved)
    assert vine(["data", "export-pw", str(moved), a["clouds"], str(tmp_path / "pw2.h5"),
                 "--masks", a["masks"], "--points", "16"]) == 0


def test_batch_records_the_dataset_and_its_file_is_refused_beside_another(two, tmp_path,
                                                                          capsys):
    from skeleton.io import check_skeletons_of
    from vinedata.errors import VineError

    a, b, _ = two
    out = tmp_path / "sk.h5"
    assert vine(["skeleton", "batch", a["clouds"], str(out), "--scans", "0:2"]) == 0
    with h5py.File(out) as f:
        assert f.attrs[F.A_DATASET] == a["dataset"]
        assert f.attrs[F.A_DATASET_SHA256] == sha256_file(a["dataset"])
        assert f.attrs[F.A_CLOUDS] == a["clouds"]
        assert f.attrs[F.A_CLOUDS_SHA256] == sha256_file(a["clouds"])
    check_skeletons_of(out, a["dataset"], a["clouds"])
    with pytest.raises(VineError, match="skeletons were computed from a different dataset"):
        check_skeletons_of(out, b["dataset"], b["clouds"])
    capsys.readouterr()
    assert vine(["skeleton", "evaluate", b["dataset"], b["clouds"], "--skeletons", str(out),
                 "--methods", "graph"]) == 2
    assert "skeletons were computed from a different dataset" in capsys.readouterr().err
    # a file of the older layout names its clouds file as its dataset: checked against it
    legacy = tmp_path / "legacy.h5"
    shutil.copy(out, legacy)
    with h5py.File(legacy, "a") as f:
        f.attrs[F.A_DATASET], f.attrs[F.A_DATASET_SHA256] = a["clouds"], sha256_file(a["clouds"])
        del f.attrs[F.A_CLOUDS_SHA256]
    check_skeletons_of(legacy, a["dataset"], a["clouds"])
    with pytest.raises(VineError, match="legacy.h5"):
        check_skeletons_of(legacy, b["dataset"], b["clouds"])


# ---- the same options everywhere ----------------------------------------------------------------
def test_workers_and_scans_give_the_same_results(two, tmp_path, capsys):
    a, _, _ = two
    common = ["--masks", a["masks"], "--skeletons", a["skeletons"]]
    docs = []
    for w in ("1", "2"):
        assert vine(["vigor", "evaluate", a["dataset"], "--clouds", a["clouds"], *common,
                     "--folds", "4", "--scans", "1:", "--workers", w, "--json"]) == 0
        docs.append(json.loads(capsys.readouterr().out))
    assert docs[0]["n_vines"] == 7 and docs[0]["scans"][0] == "scan001"
    assert docs[0]["sources"] == docs[1]["sources"]
    for w in ("1", "2"):
        assert vine(["data", "export-pw", a["dataset"], a["clouds"], str(tmp_path / f"pw{w}.h5"),
                     *common, "--points", "16", "--scans", "scan002,scan005", "--workers", w,
                     "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["scans"] == 2
    with h5py.File(tmp_path / "pw1.h5") as f1, h5py.File(tmp_path / "pw2.h5") as f2:
        assert sorted(f1[F.SCANS]) == ["scan002", "scan005"]
        for sid in f1[F.SCANS]:
            for k in (F.E_POINTS, F.E_FEATURES, F.E_CANE_POINTS):
                assert np.array_equal(f1[F.export_path(sid, k)][()], f2[F.export_path(sid, k)][()])
    rows = []
    for w in ("1", "2"):
        assert vine(["skeleton", "evaluate", a["dataset"], a["clouds"], "--skeletons",
                     a["skeletons"], "--methods", "graph", "--scans", "0:2", "--workers", w,
                     "--json"]) == 0
        rows.append([{k: v for k, v in r.items() if k != "seconds"}
                     for r in json.loads(capsys.readouterr().out)["scans"]])
    assert [r["scan"] for r in rows[0]] == ["scan000", "scan001"] and rows[0] == rows[1]
    for argv in (["skeleton", "evaluate", a["dataset"], a["clouds"]],
                 ["vigor", "evaluate", a["dataset"], "--clouds", a["clouds"]],
                 ["data", "export-pw", a["dataset"], a["clouds"], str(tmp_path / "x.h5")]):
        assert vine([*argv, "--workers", "0"]) == 2
        assert "--workers must be >= 1" in capsys.readouterr().err
        assert vine([*argv, "--scans", "nope"]) == 2
        assert "nope" in capsys.readouterr().err


def test_vigor_out_refuses_existing_figures_like_every_output(two, tmp_path, capsys):
    a, _, _ = two
    out = tmp_path / "fig"
    argv = ["vigor", "evaluate", a["dataset"], "--clouds", a["clouds"], "--skeletons",
            a["skeletons"], "--folds", "3", "--out", str(out)]
    assert vine(argv) == 0
    capsys.readouterr()
    png = out / "drop_one_truth.png"
    before = png.read_bytes()
    assert vine(argv) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "--overwrite" in err and png.read_bytes() == before
    assert vine([*argv, "--overwrite"]) == 0


def test_skeleton_evaluate_refuses_existing_overlays(two, tmp_path):
    from skeleton.evaluate.runner import evaluate
    from vinedata.errors import VineError

    a, _, _ = two
    kw = dict(methods=["truth"], scans="0:1", out_dir=tmp_path, show_progress=False)
    ev = evaluate(a["dataset"], a["clouds"], **kw)
    assert ev.overlays
    with pytest.raises(VineError, match="exists"):
        evaluate(a["dataset"], a["clouds"], **kw)  # nothing but the overlay is there
    assert len(evaluate(a["dataset"], a["clouds"], overwrite=True, **kw).overlays) == 1


# ---- small samples said plainly ----------------------------------------------------------------
def test_small_sample_warning_known_answers():
    from skeleton.vigor.report import MIN_TEST_VINES, small_sample_warning

    assert MIN_TEST_VINES == 10
    assert small_sample_warning(31, 0.3) is None  # ShuffleSplit: ceil(9.3) = 10 test vines
    w = small_sample_warning(6, 0.3)
    assert w.startswith("only 2 test vines per split (6 vines") and "at least 31 vines" in w
    assert "at least 19 vines" in small_sample_warning(8, 0.5)  # ceil(9.5) = 10


def test_vigor_on_few_vines_warns_loudly_and_pools_r2(two, capsys):
    a, _, _ = two
    argv = ["vigor", "evaluate", a["dataset"], "--clouds", a["clouds"], "--skeletons",
            a["skeletons"], "--folds", "5"]
    assert vine([*argv, "--json"]) == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)  # stdout: one JSON document, the warning on stderr
    assert doc["n_test"] == 3 and doc["warnings"] and "only 3 test vines" in doc["warnings"][0]
    assert "vine vigor evaluate: WARNING: only 3 test vines per split" in cap.err
    ours = doc["sources"]["truth"]["models"]["ours"]
    assert ours["r2_pooled"] > 0.999  # the weight is linear in the features here
    assert vine(argv) == 0
    cap = capsys.readouterr()
    assert "R² unreliable: 3 test vines per split" in cap.out and "pooled R²" in cap.out


def test_pooled_r2_known_answers():
    from skeleton.vigor.model import SplitScores

    y = np.array([1.0, 2.0, 3.0, 4.0])
    perfect = SplitScores(np.zeros(1), np.zeros(1), y.copy(), y=y)
    mean = SplitScores(np.zeros(1), np.zeros(1), np.full(4, 2.5), y=y)
    assert perfect.r2_pooled == 1.0 and mean.r2_pooled == 0.0
    assert math.isnan(SplitScores(np.zeros(1), np.zeros(1), y).r2_pooled)  # no y given


def test_r2_bars_clipped_to_the_axis_and_rmse_bars_at_zero(tmp_path):
    from skeleton.vigor.model import SplitScores
    from skeleton.vigor.report import clip_r2, plot_drop_one, rmse_error_bars

    # the numbers: ours -19969.799 ± 42476.556 on 6 vines
    shown, err, cut = clip_r2([-19969.799, 0.9], [42476.556, 0.05])
    assert shown.tolist() == [-1.0, 0.9] and cut.tolist() == [0]
    assert err[:, 0].tolist() == [0.0, 2.0] and err[:, 1] == pytest.approx([0.05, 0.05])
    assert rmse_error_bars([0.1, 0.5], [0.3, 0.2]).tolist() == [[0.1, 0.2], [0.3, 0.2]]
    r2 = np.array([-60000.0, 0.5, 0.2])
    res = {"all": SplitScores(r2, np.array([0.1, 0.9, 0.2]), np.zeros(3)),
           "without cane_voxels": SplitScores(r2 / 2, np.array([0.3, 0.3, 0.3]), np.zeros(3))}
    png = plot_drop_one(res, tmp_path / "d.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- one JSON document, a palette and legends --------------------------------------------------
def test_every_json_is_one_document_with_nan_as_null(two, tmp_path, capsys):
    a, _, _ = two
    np.save(tmp_path / "c.npy", np.c_[np.linspace(0, 0.5, 200), np.zeros(200), np.ones(200)])
    runs = [["skeleton", "run", str(tmp_path / "c.npy"), str(tmp_path / "s.npz")],
            ["skeleton", "batch", a["clouds"], str(tmp_path / "b.h5"), "--scans", "0:1"],
            ["skeleton", "show", str(tmp_path / "s.npz"), "--out", str(tmp_path / "s.png")],
            # stored skeletons: their seconds are NaN, printed as null
            ["skeleton", "evaluate", a["dataset"], a["clouds"], "--skeletons", a["skeletons"],
             "--methods", "graph", "--scans", "0:1"],
            ["vigor", "evaluate", a["dataset"], "--clouds", a["clouds"], "--folds", "3",
             "--skeletons", a["skeletons"]],
            ["data", "export-pw", a["dataset"], a["clouds"], str(tmp_path / "pw.h5"),
             "--points", "8"]]
    for argv in runs:
        assert vine([*argv, "--json"]) == 0, argv
        out = capsys.readouterr().out
        doc = json.loads(out)  # the whole of stdout is one document
        assert isinstance(doc, dict) and "NaN" not in out and "Infinity" not in out
    assert doc["out"] == str(tmp_path / "pw.h5")


def test_method_palette_and_overlay_legend():
    from skeleton.evaluate.reproject import GREEN, ORANGE, RED
    from skeleton.figures import METHOD_COLOURS, method_colour, overlay_legend

    assert method_colour("graph") == METHOD_COLOURS["graph"]
    assert method_colour("something new") == method_colour("something new")
    rgb = np.zeros((171, 204, 3), np.uint8)
    out = overlay_legend(rgb)
    assert out.shape[1] == 204 and out.shape[0] > 171 and (out[:171] == 0).all()
    strip = out[171:].reshape(-1, 3)
    for colour in (GREEN, ORANGE, RED):
        assert (strip == colour).all(axis=1).any()


def test_show_colours_the_cloud_by_class(two, tmp_path, capsys):
    a, _, _ = two
    png = tmp_path / "show.png"
    assert vine(["skeleton", "show", a["skeletons"], "--scan", "scan001", "--cloud",
                 a["clouds"], "--out", str(png), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["classes"] == {"cane": 3 * 15, "cordon": 3 * 20} and png.stat().st_size > 5000
