"""`vine data ...` as a script sees it: one valid JSON document per --json, the same options
and overwrite rule on every command, no leftovers, quiet progress in logs, class-coloured PLYs."""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vinedata.testing import NO_MULTIVIEW_ARGS
from vinedata import format as F
from vinedata.release.convert import staging_dir
from vinedata.release.export import export_raw
from vinedata.store import VineFile
from vinedata.testing import write_tiny_dataset, write_vine_files


def _no_nan(token):
    raise AssertionError(f"not JSON: {token}")


def _doc(text: str):
    """The one JSON document of a --json run (NaN or a second document fail)."""
    return json.loads(text, parse_constant=_no_nan)


def vine(*args, env=None):
    return subprocess.run([sys.executable, "-m", "vine", "data", *map(str, args)],
                          capture_output=True, text=True, env=env)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("datacli")
    out = write_vine_files(d, n=2)  # dataset d.h5, masks, clouds, skeletons
    ds = out["dataset"]
    raw = export_raw(ds, d / "raw", progress=False)
    nan_raw = export_raw(ds, d / "nan_raw", progress=False)
    (nan_raw / "pruning.csv").unlink()  # no pruning weights known: stored as NaN
    from vinedata.release.convert import convert

    out["nan_dataset"] = str(convert(nan_raw, d / "nan.h5", progress=False).out)
    out.update(raw=str(raw), nan_raw=str(nan_raw), dir=d)
    return out


# --------------------------------------------------------------------- every --json

@pytest.mark.parametrize("case", ["synth", "export-raw", "convert", "info-dataset", "info-nan",
                                  "info-masks", "info-clouds", "info-skeletons", "check-ok",
                                  "check-bad", "show", "clouds"])
def test_every_json_is_one_valid_document_with_paths_as_strings(case, files, tmp_path, capsys):
    from vine.cli import main

    ds = files["dataset"]
    argv, want_rc = {
        "synth": (["synth", tmp_path / "s.h5", "--scans", "1", "--preset", "test"], 0),
        "export-raw": (["export-raw", ds, tmp_path / "raw"], 0),
        "convert": (["convert", files["nan_raw"], tmp_path / "c.h5"], 0),
        "info-dataset": (["info", ds], 0),
        "info-nan": (["info", files["nan_dataset"]], 0),
        "info-masks": (["info", files["masks"]], 0),
        "info-clouds": (["info", files["clouds"]], 0),
        "info-skeletons": (["info", files["skeletons"]], 0),
        "check-ok": (["check", ds], 0),
        "check-bad": (["check", files["skeletons"]], 1),  # records no dataset: problems
        "show": (["show", ds, "--out", tmp_path / "fig"], 0),
        "clouds": (["clouds", ds, tmp_path / "cl.h5", "--labels", "truth", "--no-icp",
                    "--ply-dir", tmp_path / "ply", *NO_MULTIVIEW_ARGS], 0),
    }[case]
    capsys.readouterr()
    rc = main(["data", *map(str, argv), "--json"])
    out = capsys.readouterr().out
    assert rc == want_rc
    doc = _doc(out)  # exactly one document: json.loads refuses trailing text
    assert isinstance(doc, dict)
    if case == "info-nan":
        assert doc["pruning_weight_kg"]["known"] == 0 and doc["pruning_weight_kg"]["mean"] is None
        assert all(s["attrs"]["pruning_weight_kg"] is None for s in doc["scans"])
    if case == "convert":
        assert doc["out"] == str(tmp_path / "c.h5") and doc["scan_ids"] == ["scan000", "scan001"]
        assert any("no pruning weight" in p for p in doc["problems"])
    if case.startswith("check"):
        assert doc["ok"] is (rc == 0) and isinstance(doc["problems"], list)
        assert all(isinstance(p, str) for p in doc["problems"])
        assert (doc["problems"] == []) is doc["ok"]
        if case == "check-bad":
            assert any("dataset_sha256 missing" in p for p in doc["problems"])
    if case == "show":
        assert all(isinstance(p, str) and Path(p).is_file() for p in doc["figures"])
    if case == "clouds":
        assert all(Path(p).is_file() for s in doc["scans"] for p in s["files"])


def test_json_on_stdout_notes_and_warnings_on_stderr(files, tmp_path):
    r = vine("convert", files["nan_raw"], tmp_path / "c.h5", "--json")
    assert r.returncode == 0, r.stderr
    assert _doc(r.stdout)["scans"] == 2
    assert "no pruning weight" in r.stderr and "{" not in r.stderr


def test_encode_json_paths_and_non_finite_numbers():
    text = F.encode_json({"p": Path("/a/b"), "x": np.float32("nan"), "y": [math.inf, 1.5],
                          "n": np.int64(3)}, strict=True)
    assert _doc(text) == {"p": "/a/b", "x": None, "y": [None, 1.5], "n": 3}
    # stored parameters keep NaN (Python reads it back)
    assert math.isnan(json.loads(F.encode_json({"x": math.nan}))["x"])


def test_info_prints_unknown_weights_in_words(files):
    r = vine("info", files["nan_dataset"])
    assert r.returncode == 0, r.stderr
    assert "pruning weight: none known" in r.stdout
    assert "scan000: " in r.stdout and "pruning weight unknown" in r.stdout


# --------------------------------------------------------------------- convert

def test_convert_scans_picks_discovered_scans_not_the_scans_table(files, tmp_path):
    r = vine("convert", files["raw"], tmp_path / "one.h5", "--scans", "1:2")
    assert r.returncode == 0, r.stderr
    with VineFile(tmp_path / "one.h5") as a, VineFile(files["dataset"]) as b:
        assert a.scan_ids == ["scan001"]
        assert math.isclose(a.scan("scan001").pruning_weight_kg,
                            b.scan("scan001").pruning_weight_kg, rel_tol=1e-12)
    r = vine("convert", files["raw"], tmp_path / "two.h5", "--scans", "scan000", "--json")
    assert r.returncode == 0 and _doc(r.stdout)["scan_ids"] == ["scan000"]
    # a prefix of --scans-table is no longer taken for it
    r = vine("convert", files["raw"], tmp_path / "x.h5", "--scans-t", "t.csv")
    assert r.returncode == 2 and "unrecognized arguments: --scans-t" in r.stderr
    r = vine("convert", files["raw"], tmp_path / "x.h5", "--scans", "7:9")
    assert r.returncode == 2 and "selects no scans" in r.stderr
    assert not (tmp_path / "x.h5").exists() and not staging_dir(tmp_path / "x.h5").exists()


def test_strict_refusal_leaves_no_staging_folder(files, tmp_path):
    import shutil

    raw = Path(shutil.copytree(files["raw"], tmp_path / "broken"))
    (raw / "scan001/stage1_extraction/000/rectified_cam2_images/0.png").write_bytes(b"junk")
    out = tmp_path / "b.h5"
    r = vine("convert", raw, out, "--strict")
    assert r.returncode == 2 and "0.png: unreadable PNG: not a PNG (bad signature) (--strict)" in r.stderr
    assert not out.exists() and not staging_dir(out).exists()
    assert not list(tmp_path.glob(".b.h5*"))
    # every scan broken, without --strict: refused too, and nothing left behind
    (raw / "scan000/stage1_extraction/000/rectified_cam0_images/0.png").write_bytes(b"junk")
    r = vine("convert", raw, out)
    assert r.returncode == 2 and "no scan could be converted" in r.stderr
    assert not staging_dir(out).exists()


def test_workers_and_scans_on_export_raw(files, tmp_path):
    one = export_raw(files["dataset"], tmp_path / "a", progress=False)
    two = export_raw(files["dataset"], tmp_path / "b", progress=False, workers=2)
    ta = {p.relative_to(one): p.read_bytes() for p in one.rglob("*") if p.is_file()}
    tb = {p.relative_to(two): p.read_bytes() for p in two.rglob("*") if p.is_file()}
    assert ta == tb
    r = vine("export-raw", files["dataset"], tmp_path / "c", "--scans", "scan001", "--json")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "c").iterdir() if p.is_dir()) == \
        ["annotations", "scan001"]
    r = vine("export-raw", files["dataset"], tmp_path / "d", "--workers", "0")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "vine data: error: --workers must be >= 1, got 0"]


# --------------------------------------------------------------------- progress

def test_progress_is_quiet_when_stderr_is_not_a_terminal(monkeypatch):
    from vinedata.progress import progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.delenv("VINE_PROGRESS", raising=False)
    log = io.StringIO()
    for _ in progress(range(3), file=log, mininterval=0):
        pass
    assert log.getvalue() == ""
    tty = Tty()
    for _ in progress(range(3), file=tty, mininterval=0):
        pass
    assert "3/3" in tty.getvalue()
    monkeypatch.setenv("VINE_PROGRESS", "1")  # asked for: shown in a log too
    for _ in progress(range(3), file=log, mininterval=0):
        pass
    assert "3/3" in log.getvalue()
    monkeypatch.setenv("VINE_PROGRESS", "0")
    tty = Tty()
    for _ in progress(range(3), file=tty, mininterval=0):
        pass
    assert tty.getvalue() == ""
    # a caller's disable=True always wins
    monkeypatch.setenv("VINE_PROGRESS", "1")
    before = log.getvalue()
    for _ in progress(range(3), file=log, mininterval=0, disable=True):
        pass
    assert log.getvalue() == before


def test_redirected_stderr_log_has_no_carriage_returns(files, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "VINE_PROGRESS"}
    cmd = [sys.executable, "-m", "vine", "data", "export-raw", files["dataset"]]
    # bytes, not text: text mode would turn the carriage returns into newlines
    r = subprocess.run(cmd + [str(tmp_path / "r")], capture_output=True, env=env)
    assert r.returncode == 0 and r.stderr == b""
    r = subprocess.run(cmd + [str(tmp_path / "s")], capture_output=True,
                       env={**env, "VINE_PROGRESS": "1"})
    assert r.returncode == 0 and b"\r" in r.stderr and b"export-raw" in r.stderr


# --------------------------------------------------------------------- figures, PLY

def test_ply_color_class_is_the_palette_and_image_is_the_camera(files, tmp_path):
    import open3d as o3d

    from vinedata.clouds.file import load_scan_cloud
    from vinedata.palette import CLASS_COLOURS, class_colours

    ds = files["dataset"]
    base = ["clouds", ds, tmp_path / "c.h5", "--labels", "truth", "--no-icp", "--voxel", "0",
            "--overlap-ratio", "0", "--scans", "scan000", *NO_MULTIVIEW_ARGS]
    r = vine(*base, "--ply-dir", tmp_path / "cls")
    assert r.returncode == 0, r.stderr
    c = load_scan_cloud(tmp_path / "c.h5", "scan000")
    pc = o3d.io.read_point_cloud(str(tmp_path / "cls/scan000_cane.ply"))
    rgb = np.rint(np.asarray(pc.colors) * 255).astype(int)
    assert len(rgb) == int((c.classes == F.CANE).sum()) > 0
    assert (rgb == CLASS_COLOURS[F.CANE]).all()  # the default: class colours
    pc = o3d.io.read_point_cloud(str(tmp_path / "cls/scan000_all.ply"))
    assert np.array_equal(np.rint(np.asarray(pc.colors) * 255).astype(int), class_colours(c.classes))
    r = vine(*base, "--ply-dir", tmp_path / "img", "--ply-color", "image", "--overwrite")
    assert r.returncode == 0, r.stderr
    pc = o3d.io.read_point_cloud(str(tmp_path / "img/scan000_all.ply"))
    assert np.array_equal(np.rint(np.asarray(pc.colors) * 255).astype(int), c.colors)


def test_clouds_refuses_existing_ply_before_any_work(files, tmp_path):
    ply = tmp_path / "ply"
    ply.mkdir()
    (ply / "scan000_cane.ply").write_text("old")
    r = vine("clouds", files["dataset"], tmp_path / "c.h5", "--labels", "truth", "--no-icp",
             "--ply-dir", ply)
    assert r.returncode == 2 and "scan000_cane.ply exists; pass --overwrite" in r.stderr
    assert not (tmp_path / "c.h5").exists()
    assert (ply / "scan000_cane.ply").read_text() == "old"


def test_show_refuses_existing_figures_without_overwrite(files, tmp_path):
    fig = tmp_path / "fig"
    r = vine("show", files["dataset"], "--out", fig, "--json")
    assert r.returncode == 0, r.stderr
    first = {p: Path(p).stat().st_mtime_ns for p in _doc(r.stdout)["figures"]}
    r = vine("show", files["dataset"], "--out", fig)
    assert r.returncode == 2 and "exists" in r.stderr and "pass --overwrite" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert {p: Path(p).stat().st_mtime_ns for p in first} == first  # untouched
    r = vine("show", files["dataset"], "--out", fig, "--overwrite")
    assert r.returncode == 0, r.stderr


def test_one_palette_legend_with_an_unknown_entry():
    from vinedata.palette import CLASS_COLOURS, UNKNOWN_COLOUR, legend_handles

    h = legend_handles([F.UNLABELLED, F.CANE, F.CANE, F.CORDON])
    assert [x.get_label() for x in h] == ["cane", "cordon", "unknown"]
    assert np.allclose(h[0].get_facecolor()[:3], CLASS_COLOURS[F.CANE] / 255)
    assert np.allclose(h[2].get_facecolor()[:3], UNKNOWN_COLOUR / 255)
    assert [x.get_label() for x in legend_handles([F.UNLABELLED], unknown_label="unlabelled")] \
        == ["unlabelled"]
    assert [x.get_label() for x in legend_handles()] == list(F.CLASSES)


def test_masks_of_another_dataset_are_refused_by_scores_and_clouds(files, tmp_path):
    from vinedata.errors import VineError
    from vinedata.scores import mask_scores

    other = write_tiny_dataset(tmp_path / "other.h5", n_scans=3)  # same ids, other scans
    with pytest.raises(VineError, match="masks were predicted for a different dataset"):
        mask_scores(other, files["masks"])
    r = vine("clouds", other, tmp_path / "c.h5", "--masks", files["masks"])
    assert r.returncode == 2
    assert "masks were predicted for a different dataset" in r.stderr


def test_a_closed_stdout_stops_quietly(files):
    """`vine data info F | head -1`: the reader goes away; no error line, exit 141."""
    p = subprocess.Popen([sys.executable, "-m", "vine", "data", "info", str(files["dataset"])],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # before the command writes anything: its first write gets EPIPE
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141 and err == "", err


def test_clouds_outlier_removal_options(files, tmp_path):
    import h5py

    from vinedata.clouds.file import load_scan_cloud

    ds = files["dataset"]
    base = ["clouds", ds, "--labels", "truth", "--no-icp", "--scans", "scan000", "--min-fragment", "0"]
    r = vine(*base, tmp_path / "plain.h5")
    assert r.returncode == 0, r.stderr
    r = vine(*base, tmp_path / "out.h5", "--statistical-outliers", "10,1.0",
             "--radius-outliers", "3,0.05")
    assert r.returncode == 0, r.stderr
    plain, out = load_scan_cloud(tmp_path / "plain.h5", "scan000"), load_scan_cloud(tmp_path / "out.h5", "scan000")
    plant = (F.CANE, F.CORDON, F.POST, F.LEAF, F.SIGN)
    assert 0 < len(out.select(*plant)) < len(plain.select(*plant))
    assert len(out.select(F.BACKGROUND)) == len(plain.select(F.BACKGROUND))
    with h5py.File(tmp_path / "out.h5") as f:
        params = json.loads(f.attrs[F.A_PARAMS])
    assert (params["statistical_neighbours"], params["statistical_std"]) == (10, 1.0)
    assert (params["radius_min_points"], params["radius_outlier_m"]) == (3, 0.05)
    for bad, why in (("6", "expected COUNT,NUMBER"), ("-1,0.01", "count must be >= 0"),
                     ("6,0", "number > 0")):
        r = vine(*base, tmp_path / "bad.h5", f"--radius-outliers={bad}")
        assert r.returncode == 2 and why in r.stderr and not (tmp_path / "bad.h5").exists()
