"""export-raw -> convert round trips, resume after interruption, problem reports, annotations."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from scipy import ndimage

from vinedata import format as F
from vinedata.atomic import sha256_file
from vinedata.errors import VineError
from vinedata.labels import rasterize_polygons
from vinedata.release.annotations import ImageLabels, LabelMap, rasterize_image
from vinedata.release.calibration import (calibration_from_options, load_calibration,
                                          save_calibration)
from vinedata.release.convert import convert, staging_dir
from vinedata.release.export import export_raw
from vinedata.release.raw import discover, parse_image_name
from vinedata.release.rle import decode_rle, encode_rle
from vinedata.store import VineFile
from vinedata.validate import validate


@pytest.fixture(scope="session")
def synth_src(synth_h5):
    """Engineer A's synthetic scans (2 scans, preset test), with polygons like an annotator's."""
    return str(synth_h5)


def _near_border(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pixels within 1 px (8-neighbourhood) of a class border in either mask."""
    fp = np.ones((3, 3), bool)

    def edge(m):
        return ndimage.maximum_filter(m, footprint=fp) != ndimage.minimum_filter(m, footprint=fp)
    return edge(a) | edge(b)


def assert_same_dataset(src: str, out: str, labels: str) -> dict:
    """Every image, disparity, camera, weight and mask of `out` against `src`."""
    a, b = VineFile(src), VineFile(out)
    assert b.scan_ids == a.scan_ids
    stats = {"label_px": 0, "diff_px": 0}
    for sid in a.scan_ids:
        ra, rb = a.scan(sid), b.scan(sid)
        assert math.isclose(rb.pruning_weight_kg, ra.pruning_weight_kg, rel_tol=1e-12)
        assert rb.pole_distance_m == ra.pole_distance_m
        assert rb.pairs == ra.pairs
        for pair in ra.pairs:
            for side in F.SIDES:
                assert np.array_equal(rb.image(pair, side), ra.image(pair, side))
            assert np.array_equal(rb.disparity(pair), ra.disparity(pair), equal_nan=True)
            ca, cb = ra.camera(pair), rb.camera(pair)
            assert np.array_equal(cb.K, ca.K) and cb.baseline_m == ca.baseline_m
            assert np.array_equal(cb.poses, ca.poses)
            assert np.array_equal(rb.labelled(pair), ra.labelled(pair))
            la, lb = ra.labels(pair), rb.labels(pair)
            for pos in np.nonzero(ra.labelled(pair))[0]:
                x, y = la[pos], lb[pos]
                if labels == "colour":
                    assert np.array_equal(x, y), f"{sid} {pair} {pos}"
                    continue
                # the converter draws exactly what the polygons say ...
                assert np.array_equal(y, rasterize_polygons(ra.polygons(pair, pos), x.shape))
                # ... and the polygons differ from the original mask only at borders
                diff = x != y
                assert not (diff & ~_near_border(x, y)).any(), f"{sid} {pair} {pos}"
                stats["label_px"] += x.size
                stats["diff_px"] += int(diff.sum())
            for pos in np.nonzero(~ra.labelled(pair))[0]:
                assert (lb[pos] == F.UNLABELLED).all()
    return stats


@pytest.mark.parametrize("labels", ["coco", "labelme", "colour"])
@pytest.mark.parametrize("naming", ["nested", "flat"])
@pytest.mark.parametrize("source", ["tiny", "synth"])
def test_round_trip(source, naming, labels, tiny_h5, synth_src, tmp_path):
    src = tiny_h5 if source == "tiny" else synth_src
    raw = export_raw(src, tmp_path / "raw", naming=naming, labels=labels, progress=False)
    if naming == "flat":
        assert not any(raw.glob("*/stage1_extraction"))
        assert (raw / "flat" / "scan000_cam3_6.png").is_file()
    else:
        assert (raw / "scan000/stage1_extraction/000/rectified_cam3_images/6.png").is_file()
        assert (raw / "scan000/stage1_extraction/000/disparities_cams23/6.npy").is_file()
    out = tmp_path / "out.h5"
    res = convert(raw, out, progress=False)
    assert res.problems == [] and res.failed == [] and res.has_calibration
    assert validate(out) == []
    stats = assert_same_dataset(src, str(out), labels)
    if labels != "colour" and source == "synth":
        assert stats["diff_px"] / stats["label_px"] < 0.01  # polygons hug the true masks


def test_interrupted_conversion_resumes_to_identical_file(synth_src, tmp_path):
    raw = export_raw(synth_src, tmp_path / "raw", progress=False)
    whole = convert(raw, tmp_path / "whole.h5", progress=False)
    assert whole.resumed == []

    class Crash(Exception):
        pass

    def crash_after_first(res):
        raise Crash(res.scan_id)

    out = tmp_path / "out.h5"
    with pytest.raises(Crash):
        convert(raw, out, progress=False, on_scan=crash_after_first)
    assert not out.exists()
    assert sorted(p.name for p in staging_dir(out).iterdir()) == ["scan000.h5"]
    again = convert(raw, out, progress=False, workers=2)
    assert again.resumed == ["scan000"] and again.scans == ["scan000", "scan001"]
    assert not staging_dir(out).exists()
    assert sha256_file(out) == sha256_file(tmp_path / "whole.h5")


def test_killed_conversion_process_resumes_to_identical_file(synth_src, tmp_path):
    raw = export_raw(synth_src, tmp_path / "raw", naming="flat", labels="labelme", progress=False)
    convert(raw, tmp_path / "whole.h5", progress=False)
    out = tmp_path / "out.h5"
    cmd = [sys.executable, "-m", "vine", "data", "convert", str(raw), str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stage = staging_dir(out)
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        if stage.is_dir() and any(p.suffix == ".h5" for p in stage.iterdir()):
            os.kill(proc.pid, signal.SIGKILL)  # no cleanup of any kind runs
            break
        time.sleep(0.005)
    proc.wait()
    if proc.returncode != -signal.SIGKILL:
        pytest.skip("the conversion finished before it could be killed")
    assert not out.exists()
    r = subprocess.run(cmd + ["--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["resumed"] >= 1
    assert sha256_file(out) == sha256_file(tmp_path / "whole.h5")


def test_problems_are_reported_with_paths_and_good_scans_kept(tiny_h5, tmp_path):
    from vinedata.testing import write_tiny_dataset

    src = write_tiny_dataset(tmp_path / "four.h5", n_scans=4)
    raw = export_raw(src, tmp_path / "raw", labels="labelme", progress=False)
    nested = "stage1_extraction/000"
    missing = raw / f"scan000/{nested}/rectified_cam1_images/3.png"
    missing.unlink()
    garbage = raw / f"scan001/{nested}/rectified_cam2_images/0.png"
    garbage.write_bytes(b"not a png")
    small = raw / f"scan002/{nested}/rectified_cam0_images/4.png"
    cv2.imwrite(str(small), np.zeros((10, 10, 3), np.uint8))
    lm = raw / "annotations/scan003_cam0_0.json"
    doc = json.loads(lm.read_text())
    doc["shapes"].append({"label": "Wire", "points": [[1, 1], [5, 1], [5, 5]],
                          "shape_type": "polygon", "group_id": None, "flags": {}})
    doc["shapes"].append({"label": "Post", "points": [[500, 500], [520, 500], [520, 520]],
                          "shape_type": "polygon", "group_id": None, "flags": {}})
    lm.write_text(json.dumps(doc))
    pr = raw / "pruning.csv"
    pr.write_text("\n".join(pr.read_text().splitlines()[:-1]) + "\n")  # drops vine V004

    res = convert(raw, tmp_path / "out.h5", progress=False)
    text = "\n".join(map(str, res.problems))
    assert f"{missing}: missing camera image" in text
    assert f"{garbage}: unreadable PNG" in text
    assert f"{small}: image is 10x10" in text
    assert f"{lm}: shape 2: unknown label 'Wire'" in text
    assert "lies outside the 40x32 image" in text and str(lm) in text
    assert "scan scan003 has no pruning weight" in text
    assert res.failed == ["scan000", "scan001", "scan002"] and res.scans == ["scan003"]
    assert validate(tmp_path / "out.h5") == []
    with VineFile(tmp_path / "out.h5") as vf:
        r = vf.scan("scan003")
        assert math.isnan(r.pruning_weight_kg)
        assert r.labels("side", 0)[1, 1] == F.BACKGROUND  # the unknown 'Wire' was skipped
    with pytest.raises(VineError, match="--strict"):
        convert(raw, tmp_path / "strict.h5", progress=False, strict=True)
    assert not (tmp_path / "strict.h5").exists()


def test_without_calibration_images_and_labels_are_converted(tiny_h5, tmp_path):
    raw = export_raw(tiny_h5, tmp_path / "raw", naming="flat", labels="colour", progress=False)
    (raw / "calibration.yaml").unlink()
    res = convert(raw, tmp_path / "out.h5", progress=False)
    assert not res.has_calibration
    assert any("clouds cannot be built" in n for n in res.notes)
    assert validate(tmp_path / "out.h5") == []
    with VineFile(tmp_path / "out.h5") as vf, VineFile(tiny_h5) as src:
        r = vf.scan("scan000")
        assert not r.has_camera("side")
        with pytest.raises(VineError, match="no calibration"):
            r.camera("side")
        assert np.array_equal(r.labels("down"), src.scan("scan000").labels("down"))
    # the same rig from command-line numbers
    cal = calibration_from_options((50, 50, 20, 16), 0.1, 40, 32, 0.2, 1.2, 1.0)
    res = convert(raw, tmp_path / "opt.h5", calibration=cal, progress=False)
    assert res.has_calibration and validate(tmp_path / "opt.h5") == []
    with VineFile(tmp_path / "opt.h5") as vf:
        c = vf.scan("scan001").camera("down")
        assert c.baseline_m == 0.1 and c.K[0, 2] == 20 and c.poses.shape == (7, 4, 4)
    bad = calibration_from_options((50, 50, 20, 16), 0.1, 64, 48, 0.2, 1.2, 1.0)
    with pytest.raises(VineError, match="the calibration says 64x48"):
        convert(raw, tmp_path / "bad.h5", calibration=bad, progress=False)


def test_pair_camera_choice_and_pruning_by_scan_with_column_mapping(tiny_h5, tmp_path):
    swapped = {"side": (2, 3), "down": (0, 1)}
    raw = export_raw(tiny_h5, tmp_path / "raw", pair_cameras=swapped, pruning_key="scan",
                     progress=False)
    # the rig file records the choice, so the default conversion reads it back right
    res = convert(raw, tmp_path / "a.h5", progress=False)
    assert res.problems == []
    assert_same_dataset(tiny_h5, str(tmp_path / "a.h5"), "coco")
    # a pruning table with other column names and grams, joined by scan id
    (raw / "weights.csv").write_text("Plant;Scan name;PW\nx;scan000;512.5\nx;scan001;601\n")
    res = convert(raw, tmp_path / "b.h5", pruning=raw / "weights.csv", progress=False,
                  pruning_columns={"scan": "Scan name", "weight": "PW"}, pruning_unit="g")
    with VineFile(tmp_path / "b.h5") as vf:
        assert vf.scan("scan000").pruning_weight_kg == pytest.approx(0.5125)
        assert vf.scan("scan001").pruning_weight_kg == pytest.approx(0.601)
    # overriding the pairs swaps what lands in side and down
    (raw / "calibration.yaml").unlink()
    convert(raw, tmp_path / "c.h5", progress=False, pair_cameras={"side": (0, 1), "down": (2, 3)})
    with VineFile(tmp_path / "c.h5") as vf, VineFile(tiny_h5) as src:
        assert np.array_equal(vf.scan("scan000").image("side", "left"),
                              src.scan("scan000").image("down", "left"))


def test_release_timestamp_scan_ids_in_both_namings(tmp_path):
    from vinedata.store import DatasetWriter
    from vinedata.testing import tiny_scan

    ids = ["2021-12-01-15-50-59", "2021-12-02-09-03-11"]
    with DatasetWriter(tmp_path / "ts.h5", source="synthetic", params={}) as w:
        for i, sid in enumerate(ids):
            w.add_scan(tiny_scan(sid, seed=i))
    for naming in ("nested", "flat"):
        raw = export_raw(tmp_path / "ts.h5", tmp_path / naming, naming=naming,
                         labels="colour", progress=False)
        scans, notes = discover(raw)
        assert [s.scan_id for s in scans] == ids and notes == []
        assert all(len(s.images) == 28 and len(s.disparities) == 14 for s in scans)
        if naming == "flat":
            assert (raw / "flat" / "2021-12-01-15-50-59_cam3_6.png").is_file()
        out = tmp_path / f"{naming}.h5"
        assert convert(raw, out, progress=False).scans == ids
        assert_same_dataset(str(tmp_path / "ts.h5"), str(out), "colour")


def test_discovery_and_names(tmp_path):
    assert parse_image_name("2021-12-01-15-50-59_cam3_6.png") == ("2021-12-01-15-50-59", 3, 6)
    assert parse_image_name("raw/2021-12-01-15-50-59/stage1_extraction/000/"
                            "rectified_cam1_images/4.png") == ("2021-12-01-15-50-59", 1, 4)
    assert parse_image_name("notes.png") is None
    with pytest.raises(VineError, match="no such raw-data folder"):
        discover(tmp_path / "nope")
    (tmp_path / "x").mkdir()
    with pytest.raises(VineError, match="no scans found"):
        convert(tmp_path / "x", tmp_path / "o.h5", progress=False)


# ---------------------------------------------------------------------------- annotations


def test_label_names_map_flexibly():
    m = LabelMap({"Shoot": "cane", "Wire": "background"})
    assert [m(n) for n in ("VINE", "Canes", "trunk", "Cordon", "leaves", "Post", "sign",
                           "Shoot", "wire", "Unlabeled")] == [
        F.CANE, F.CANE, F.CORDON, F.CORDON, F.LEAF, F.POST, F.SIGN, F.CANE, F.BACKGROUND,
        F.UNLABELLED]
    assert m("Wire post holder") is None
    with pytest.raises(ValueError, match="not a class"):
        LabelMap({"x": "grape"})


def test_self_intersecting_polygons_are_filled_whole_and_kept_as_drawn():
    # a pentagram drawn as one outline: even-odd fill would leave its centre empty
    a = np.deg2rad(90 + 144 * np.arange(5))
    star = np.stack([50 + 40 * np.cos(a), 50 - 40 * np.sin(a)], 1)
    ann = ImageLabels(source="star.json",
                      polygons=[{"label": "leaf", "points": star.tolist(), "holes": []}])
    mask, cleaned, problems = rasterize_image(ann, (100, 100))
    assert problems == [] and mask[50, 50] == F.LEAF and mask[20, 50] == F.LEAF
    # the stored polygon is the annotator's, and draws the same mask again
    assert cleaned == ann.polygons
    assert np.array_equal(rasterize_polygons(cleaned, (100, 100)), mask)
    # a bow-tie: both lobes, nothing beyond them
    bow = ImageLabels(source="bow", polygons=[{"label": "cane", "points":
                                               [[0, 0], [20, 20], [20, 0], [0, 20]]}])
    m, _, _ = rasterize_image(bow, (30, 30))
    assert m[10, 3] == F.CANE and m[10, 17] == F.CANE and m[3, 10] == F.BACKGROUND
    assert m[25, 25] == F.BACKGROUND


def test_overlap_priority_and_clipping():
    polys = [{"label": "post", "points": [[0, 0], [9, 0], [9, 9], [0, 9]]},
             {"label": "cane", "points": [[4, -5], [5, -5], [5, 15], [4, 15]]},
             {"label": "leaf", "points": [[0, 0], [3, 0], [3, 3], [0, 3]]},
             {"label": "cordon", "points": [[-3, 7], [12, 7], [12, 9], [-3, 9]]}]
    m, _, problems = rasterize_image(ImageLabels("p", polygons=polys), (10, 10))
    assert problems == []
    assert m[1, 1] == F.LEAF  # leaf over post
    assert (m[:, 4:6] == F.CANE).all()  # cane over everything, clipped to the image
    assert m[8, 1] == F.CORDON and m[8, 8] == F.CORDON  # cordon over post (drawn later)
    far = [{"label": "cane", "points": [[20, 20], [30, 20], [30, 30]]}]
    m, _, problems = rasterize_image(ImageLabels("q", polygons=far), (10, 10))
    assert (m == F.BACKGROUND).all() and "outside the 10x10 image" in str(problems[0])


# A 3x4 mask by hand; COCO runs go down the columns, background first:
#   . X . .      column-major: . . . | X X . | . . . | . . X
#   . X . .      runs: 3 background, 2 object, 6 background, 1 object
#   . . . X      compressed (pycocotools): each run a 6-bit character + 48, here "326O"
#                ('O' = 79 = 48 + 31: 31 is run 4 less run 2, i.e. 1 - 2 = -1, in 5 bits)
RLE_MASK = np.array([[0, 1, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]], bool)
RLE_COUNTS = [3, 2, 6, 1]
RLE_STRING = "326O"


def test_coco_rle_known_answers():
    assert np.array_equal(decode_rle({"size": [3, 4], "counts": RLE_COUNTS}), RLE_MASK)
    assert np.array_equal(decode_rle({"size": [3, 4], "counts": RLE_STRING}), RLE_MASK)
    assert encode_rle(RLE_MASK) == {"size": [3, 4], "counts": RLE_STRING}
    # a mask starting with the object: a first run of 0 background pixels
    assert np.array_equal(decode_rle({"size": [2, 2], "counts": [0, 1, 3]}),
                          [[True, False], [False, False]])
    rng = np.random.default_rng(0)
    mask = ndimage.binary_opening(rng.random((23, 17)) > 0.4)
    assert np.array_equal(decode_rle(encode_rle(mask)), mask)
    # runs that do not cover the mask exactly are refused, not read as garbage
    for counts in ([3, 2, 6], [3, 2, 60, 1], [-1, 13]):
        with pytest.raises(ValueError):
            decode_rle({"size": [3, 4], "counts": counts})


def test_colour_masks_report_unknown_colours(tmp_path):
    from vinedata.release.annotations import load_annotations

    (tmp_path / "colours.txt").write_text("0 0 0 Background\n147 203 131 Leaf\n9 9 9 Vine\n"
                                          "bad line\n")
    img = np.zeros((4, 5, 3), np.uint8)
    img[1, 1] = (131, 203, 147)  # BGR of the Leaf colour
    img[2, 2] = (9, 9, 9)
    img[3, 3] = (1, 2, 3)
    cv2.imwrite(str(tmp_path / "s1_cam0_2.png"), img)
    index, problems = load_annotations([tmp_path / "colours.txt"], LabelMap())
    assert "not 'R G B Name'" in str(problems[0]) and "colours.txt:4" in str(problems[0])
    m, _, probs = rasterize_image(index[("s1", 0, 2)], (4, 5))
    assert m[1, 1] == F.LEAF and m[2, 2] == F.CANE and m[0, 0] == F.BACKGROUND
    assert m[3, 3] == F.UNLABELLED and "3 2 1" in str(probs[0])


def test_calibration_files_round_trip_and_reject_bad_input(tiny_h5, tmp_path):
    with VineFile(tiny_h5) as vf:
        cams = {p: vf.scan("scan000").camera(p) for p in F.PAIRS}
    from vinedata.release.calibration import Calibration

    for name in ("rig.yaml", "rig.json"):
        save_calibration(tmp_path / name, Calibration(cams))
        back = load_calibration(tmp_path / name)
        for p in F.PAIRS:
            assert np.array_equal(back.cameras[p].poses, cams[p].poses)
            assert np.array_equal(back.cameras[p].K, cams[p].K)
    (tmp_path / "bad.yaml").write_text("format: vineskel-calibration\nversion: 1\npairs:\n"
                                       "  side: {K: [[1, 0], [0, 1]], baseline_m: 0.1, "
                                       "width: 4, height: 3, poses: []}\n")
    with pytest.raises(VineError, match=r"bad.yaml: pairs.side.K: shape \(2, 2\)"):
        load_calibration(tmp_path / "bad.yaml")
    (tmp_path / "junk.yaml").write_text("pairs: [1, 2\n")
    with pytest.raises(VineError, match="junk.yaml: malformed"):
        load_calibration(tmp_path / "junk.yaml")


def test_command_line_round_trip(tiny_h5, tmp_path):
    def vine(*args):
        return subprocess.run([sys.executable, "-m", "vine", "data", *map(str, args)],
                              capture_output=True, text=True)
    r = vine("export-raw", tiny_h5, tmp_path / "raw", "--naming", "flat", "--labels", "coco")
    assert r.returncode == 0, r.stderr
    r = vine("convert", tmp_path / "raw", tmp_path / "o.h5", "--workers", "2", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["scans"] == 2
    assert vine("check", tmp_path / "o.h5").returncode == 0
    r = vine("convert", tmp_path / "raw", tmp_path / "o.h5")
    assert r.returncode == 2 and "exists; pass --overwrite" in r.stderr
    r = vine("convert", tmp_path / "nothing", tmp_path / "p.h5")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_images_are_stored_as_the_release_bytes_and_checked(tmp_path):
    """Encoding png copies each camera PNG byte for byte (no decode); pixels decodes it; a
    truncated or bit-flipped PNG is refused by its chunk CRCs; a grey PNG is converted to
    8-bit RGB; both encodings read back the same pixels."""
    from vinedata.testing import write_tiny_dataset

    src = write_tiny_dataset(tmp_path / "three.h5", n_scans=3)
    raw = export_raw(src, tmp_path / "raw", progress=False)
    nested = "stage1_extraction/000"
    first = raw / f"scan000/{nested}/rectified_cam2_images/5.png"
    png = convert(raw, tmp_path / "png.h5", progress=False)
    pixels = convert(raw, tmp_path / "pixels.h5", progress=False, images="pixels")
    assert png.scans == pixels.scans == ["scan000", "scan001", "scan002"]
    with VineFile(tmp_path / "png.h5") as a, VineFile(tmp_path / "pixels.h5") as b:
        ra, rb = a.scan("scan000"), b.scan("scan000")
        assert ra.image_encoding("down") == F.PNG and rb.image_encoding("down") == F.PIXELS
        assert ra.image_bytes("down", "left", 5).tobytes() == first.read_bytes()
        assert np.array_equal(ra.image("down", "left"), rb.image("down", "left"))
    assert validate(tmp_path / "png.h5") == [] and validate(tmp_path / "pixels.h5") == []

    cut = raw / f"scan001/{nested}/rectified_cam0_images/2.png"
    cut.write_bytes(cut.read_bytes()[:-30])
    flip = raw / f"scan002/{nested}/rectified_cam1_images/6.png"
    b = bytearray(flip.read_bytes())
    b[len(b) // 2] ^= 0x01
    flip.write_bytes(bytes(b))
    grey = raw / f"scan000/{nested}/rectified_cam3_images/0.png"
    rgb = cv2.imread(str(grey), cv2.IMREAD_COLOR)
    cv2.imwrite(str(grey), rgb[..., 1])
    res = convert(raw, tmp_path / "bad.h5", progress=False)
    text = "\n".join(map(str, res.problems))
    assert f"{cut}: unreadable PNG: truncated PNG" in text
    assert f"{flip}: unreadable PNG: corrupt PNG (CRC mismatch in chunk 'IDAT')" in text
    assert res.scans == ["scan000"] and res.failed == ["scan001", "scan002"]
    with VineFile(tmp_path / "bad.h5") as vf:
        got = vf.scan("scan000").image("down", "right", 0)
    assert np.array_equal(got, np.repeat(rgb[..., 1:2], 3, axis=2))
