"""The format: writer, lazy reader, codecs and image encodings, validator, atomic writes."""

from __future__ import annotations

import pickle
import shutil

import h5py
import hdf5plugin
import numpy as np
import pytest

from vinedata import format as F
from vinedata.errors import FormatError, VineError
from vinedata.store import DatasetWriter, VineFile
from vinedata.testing import tiny_scan, write_tiny_dataset
from vinedata.validate import validate


def test_round_trip(tiny_h5):
    vf = VineFile(tiny_h5)
    assert vf.scan_ids == ["scan000", "scan001"]
    assert vf.classes == list(F.CLASSES)
    ref = tiny_scan("scan001", seed=1)
    s = vf.scan("scan001")
    np.testing.assert_array_equal(s.image("side", "right", 3), ref.images["side"]["right"][3])
    np.testing.assert_array_equal(s.labels("down"), ref.labels["down"])
    assert s.labelled("side").tolist() == [True, False] * 3 + [True]
    assert s.polygons("side", 0)[0]["label"] == "cane" and s.polygons("side", 1) == []
    cam = s.camera("down")
    np.testing.assert_allclose(cam.poses, ref.cameras["down"].poses)
    assert cam.right_poses()[0, :3, 3] == pytest.approx(cam.poses[0, :3, 3] + 0.1 * cam.poses[0, :3, 0])
    assert s.pruning_weight_kg == pytest.approx(0.6)
    ds = vf.h5[F.image_path("scan000", "side", "left")]
    assert ds.chunks == (1, 32, 40, 3) and ds.attrs[F.A_ENCODING] == F.PIXELS
    assert str(hdf5plugin.ZSTD_ID) in ds._filters  # the pixel codec
    disp = vf.h5[F.disparity_path("scan000", "side")]
    assert str(hdf5plugin.ZSTD_ID) in disp._filters and disp.shuffle
    assert validate(tiny_h5) == []


def test_reader_pickles_without_handle(tiny_h5):
    vf = VineFile(tiny_h5)
    _ = vf.scan_ids
    clone = pickle.loads(pickle.dumps(vf))
    assert clone._f is None and clone.scan_ids == vf.scan_ids


def test_refuses_overwrite_and_leaves_no_partial_file(tmp_path):
    out = tmp_path / "d.h5"
    write_tiny_dataset(out, 1)
    before = out.read_bytes()
    with pytest.raises(VineError, match="--overwrite"):
        write_tiny_dataset(out, 1)
    with pytest.raises(RuntimeError):
        with DatasetWriter(out, source="synthetic", params={}, overwrite=True) as w:
            w.add_scan(tiny_scan("a"))
            raise RuntimeError("killed midway")
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["d.h5"]


def test_check_names_each_problem(tmp_path, tiny_h5):
    bad = tmp_path / "bad.h5"
    shutil.copy(tiny_h5, bad)
    with h5py.File(bad, "r+") as f:
        del f[F.disparity_path("scan000", "side")]
        del f[F.labels_path("scan001", "down")]
        f[F.labels_path("scan001", "down")] = np.zeros((7, 32, 40), np.int16)
        f[F.labels_path("scan000", "down")][0, 0, 0] = 9
    problems = validate(bad)
    text = "\n".join(problems)
    assert "/scans/scan000/disparity/side: missing" in text
    assert "/scans/scan001/labels/down: dtype int16, expected uint8" in text
    assert "/scans/scan000/labels/down[0]: class ids [9]" in text


def test_truncated_and_foreign_files(tmp_path, tiny_h5):
    trunc = tmp_path / "trunc.h5"
    data = open(tiny_h5, "rb").read()
    trunc.write_bytes(data[: len(data) // 2])
    problems = validate(trunc)
    assert problems and ("truncated" in problems[0] or "unreadable" in "\n".join(problems))
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(FormatError, match="not a vinedata file"):
        VineFile(other)
    with pytest.raises(VineError, match="no such file"):
        VineFile(tmp_path / "missing.h5")


# ---- one validator per file kind ---------------------------------------------------------

def _root(f, kind, **extra):
    from vinedata.store import write_root_attrs

    write_root_attrs(f, source="synthetic", params={}, created_by="test",
                     extra={F.A_KIND: kind, F.A_DATASET: "d.h5", F.A_DATASET_SHA256: "0" * 64,
                            **extra})


def _skeleton_arrays(g):
    g.create_dataset("nodes", data=np.array([[0, 0, 0], [0, 0, 0.1], [0.1, 0, 0.1]], np.float64))
    g.create_dataset("edges", data=np.array([[0, 1], [1, 2]], np.int64))
    g.create_dataset("radius", data=np.array([0.01, 0.005], np.float64))
    g.create_dataset("cluster", data=np.zeros(2, np.int64))


@pytest.fixture(scope="module")
def kinds(tiny_h5, tmp_path_factory):
    """A valid file of every kind: path by kind."""
    from vinedata.clouds.fusion import build_clouds
    from vinedata.masks import write_masks_file

    root = tmp_path_factory.mktemp("kinds")
    vf = VineFile(tiny_h5)
    masks = {sid: {p: vf.scan(sid).truth_classes(p) for p in F.PAIRS} for sid in vf.scan_ids}
    probs = {"scan000": {"side": np.full((7, 6, 32, 40), 1 / 6, np.float32)}}
    out = {F.KIND_DATASET: tiny_h5,
           F.KIND_MASKS: write_masks_file(root / "masks.h5", tiny_h5, masks, {},
                                          probabilities=probs),
           F.KIND_CLOUDS: build_clouds(tiny_h5, root / "clouds.h5", progress=False,
                                       labels="truth", voxel_m=0.01, register=False)}
    with h5py.File(root / "skeletons.h5", "w") as f:
        _root(f, F.KIND_SKELETONS)
        for sid in ("scan000", "scan001"):
            _skeleton_arrays(f.create_group(F.skeleton_path(sid, "graph")))
            f[F.skeleton_path(sid, "graph")].attrs[F.A_PARAMS] = "{}"
    out[F.KIND_SKELETONS] = root / "skeletons.h5"
    with h5py.File(root / "pw.h5", "w") as f:
        _root(f, F.KIND_PRUNING_WEIGHT, **{F.A_CLOUDS: "c.h5", F.A_SKELETONS: "s.h5",
                                           F.A_FEATURE_NAMES: '["a", "b", "c"]', F.A_N_POINTS: 8})
        for sid in ("scan000", "scan001"):
            g = f.create_group(F.scan_path(sid))
            g.attrs[F.A_PRUNING_WEIGHT], g.attrs[F.A_POLE_DISTANCE] = 0.5, float("nan")
            g.create_dataset(F.E_CANE_POINTS, data=np.zeros((5, 3), np.float32))
            g.create_dataset(F.E_CORDON_POINTS, data=np.ones((3, 3), np.float32))
            g.create_dataset(F.E_POINTS, data=np.zeros((8, 3), np.float32))
            g.create_dataset(F.E_POINT_CLASSES, data=np.array([F.CANE] * 5 + [F.CORDON] * 3, np.uint8))
            g.create_dataset(F.E_FEATURES, data=np.array([1.0, 2.0, np.nan]))
            _skeleton_arrays(g.create_group(F.E_SKELETON))
    out[F.KIND_PRUNING_WEIGHT] = root / "pw.h5"
    out[F.KIND_CANES] = _canes_file(root / "canes.h5")
    return out


def _canes_file(path):
    """A canes file of two scans: a cordon with two canes, the spur rule's cuts."""
    from skeleton.canes import CaneModel, SpurRule
    from skeleton.canes.io import write_scan_canes
    from skeleton.model import Skeleton

    arm = np.c_[np.linspace(-1, 1, 101), np.zeros(101), np.full(101, 1.7)]
    nodes = [arm]
    edges = [np.c_[np.arange(100), np.arange(1, 101)]]
    radius = [np.full(100, 0.02)]
    for k, (x0, dx) in enumerate(((30, 0.3), (70, -0.2))):
        cane = arm[x0] + np.linspace(0, 1, 31)[1:, None] * [dx, -0.1, 0.6]
        base = sum(len(n) for n in nodes)
        nodes.append(cane)
        edges.append(np.c_[[x0, *range(base, base + 29)], range(base, base + 30)])
        radius.append(np.full(30, 0.004))
    sk = Skeleton.from_graph(np.vstack(nodes), np.vstack(edges), np.concatenate(radius))
    with h5py.File(path, "w") as f:
        _root(f, F.KIND_CANES, **{F.A_SKELETONS: "s.h5", F.A_METHOD: "graph", F.A_FAILED: "{}"})
        for sid in ("scan000", "scan001"):
            write_scan_canes(f, SpurRule().apply(CaneModel().run(sk, scan_id=sid)))
    return path


def _put(f, path, data):
    del f[path]
    f.create_dataset(path, data=data)


S0 = "/scans/scan000"
SK = F.skeleton_path("scan000", "graph")
PW = F.export_path("scan000", F.E_SKELETON)
DAMAGE = [
    # masks
    ("masks", lambda f: _put(f, F.mask_path("scan000", "side"), np.zeros((7, 32, 40), np.int16)),
     f"{S0}/masks/side: dtype int16, expected uint8"),
    ("masks", lambda f: _put(f, F.mask_path("scan000", "side"), np.zeros((6, 32, 40), np.uint8)),
     f"{S0}/masks/side: shape (6, 32, 40), expected (7, N, N)"),
    ("masks", lambda f: f[F.mask_path("scan001", "down")].__setitem__((2, 0, 0), 9),
     "/scans/scan001/masks/down[2]: class ids [9] outside the class table"),
    ("masks", lambda f: _put(f, F.probabilities_path("scan000", "side"),
                             np.zeros((7, 6, 30, 40), np.float16)),
     f"{S0}/probabilities/side: image size (30, 40) differs from the masks' (32, 40)"),
    ("masks", lambda f: f.__delitem__(f"{S0}/masks"), f"{S0}/masks: missing"),
    # clouds
    ("clouds", lambda f: _put(f, F.cloud_path("scan000", F.POINTS),
                              f[F.cloud_path("scan000", F.POINTS)][()].astype(np.float64)),
     f"{S0}/points: dtype float64, expected float32"),
    ("clouds", lambda f: _put(f, F.cloud_path("scan000", F.COLORS), np.zeros((3, 3), np.uint8)),
     f"{S0}: cloud arrays differ in length (points "),
    ("clouds", lambda f: _put(f, F.cloud_path("scan000", F.PROVENANCE),
                              f[F.cloud_path("scan000", F.PROVENANCE)][()] + np.int32([0, 7, 0, 0])),
     f"{S0}/provenance: pair/position out of range"),
    ("clouds", lambda f: _put(f, F.cloud_pose_path("scan001", "side"), np.zeros((6, 4, 4))),
     "/scans/scan001/poses/side: shape (6, 4, 4), expected (7, 4, 4)"),
    ("clouds", lambda f: f.__delitem__(F.cloud_path("scan001", F.POINT_CLASSES)),
     "/scans/scan001/classes: missing"),
    # skeletons
    ("skeletons", lambda f: _put(f, f"{SK}/edges", np.array([[0, 1], [1, 3]], np.int64)),
     f"{SK}/edges: index outside nodes (0..2, got 0..3)"),
    ("skeletons", lambda f: _put(f, f"{SK}/radius", np.array([0.01], np.float64)),
     f"{SK}/radius: length 1 != 2 edges"),
    ("skeletons", lambda f: _put(f, f"{SK}/nodes", f[f"{SK}/nodes"][()].astype(np.float32)),
     f"{SK}/nodes: dtype float32, expected float64"),
    ("skeletons", lambda f: _put(f, f"{SK}/edges", np.zeros((2, 3), np.int64)),
     f"{SK}/edges: shape (2, 3), expected (N, 2)"),
    ("skeletons", lambda f: f.__delitem__(f"{SK}/cluster"), f"{SK}/cluster: missing"),
    # pruning-weight export
    ("pruning-weight", lambda f: f[f"{S0}/{F.E_POINT_CLASSES}"].__setitem__(0, F.POST),
     f"{S0}/point_classes: class ids [3], expected cane (1) or cordon (2)"),
    ("pruning-weight", lambda f: _put(f, f"{S0}/{F.E_POINTS}", np.zeros((7, 3), np.float32)),
     f"{S0}/points: shape (7, 3), expected (8, 3)"),
    ("pruning-weight", lambda f: _put(f, f"{S0}/{F.E_FEATURES}", np.zeros(3, np.float32)),
     f"{S0}/features: dtype float32, expected float64"),
    ("pruning-weight", lambda f: _put(f, f"{S0}/{F.E_FEATURES}", np.zeros(4)),
     f"{S0}/features: shape (4,), expected (3,)"),
    ("pruning-weight", lambda f: f.__delitem__(f"{S0}/{F.E_CORDON_POINTS}"),
     f"{S0}/cordon_points: missing"),
    ("pruning-weight", lambda f: _put(f, f"{PW}/edges", np.array([[0, 1], [-1, 2]], np.int64)),
     f"{PW}/edges: index outside nodes"),
    ("pruning-weight", lambda f: f.__delitem__(PW), f"{PW}: missing (the file was exported with"),
    # canes
    ("canes", lambda f: _put(f, f"{S0}/{F.C_POLYLINE_OFFSETS}", np.array([0, 5, 3], np.int64)),
     f"{S0}/{F.C_POLYLINE_OFFSETS}: not K + 1 increasing offsets"),
    ("canes", lambda f: f[f"{S0}/{F.C_CUT_TABLE}"].__setitem__((0, 0), 99.0),
     f"{S0}/{F.C_CUT_TABLE}: cut on a cane id not in"),
    ("canes", lambda f: _put(f, f"{S0}/{F.C_CANE_TABLE}", np.zeros((2, 3))),
     f"{S0}/{F.C_CANE_TABLE}: shape (2, 3), expected (N, 15)"),
    ("canes", lambda f: _put(f, f"{S0}/{F.C_CANE_TABLE}", np.zeros((2, 14))),
     f"{S0}/{F.C_CANE_TABLE}: 14 columns, the layout before canes carried base_offset_m"),
    ("canes", lambda f: f[S0].attrs.__delitem__(F.A_MODEL), f"{S0}: attribute model missing"),
]


def test_every_kind_valid(kinds):
    assert set(kinds) == set(F.KINDS)
    for kind, path in kinds.items():
        assert validate(path) == [], kind


@pytest.mark.parametrize("kind, damage, line", DAMAGE, ids=[f"{k}: {l.split(': ', 1)[-1][:40]}"
                                                             for k, _, l in DAMAGE])
def test_each_kind_reports_damage(kinds, tmp_path, kind, damage, line):
    bad = tmp_path / "bad.h5"
    shutil.copy(kinds[kind], bad)
    with h5py.File(bad, "r+") as f:
        damage(f)
    problems = validate(bad)
    assert any(p.startswith(line) for p in problems), problems


def test_validators_by_kind_and_root_contract(kinds, tmp_path):
    assert validate(kinds["clouds"], F.KIND_CLOUDS) == []
    assert validate(kinds["dataset"], F.KIND_CLOUDS) == [f"{kinds['dataset']}: not a clouds file "
                                                        "(kind 'dataset')"]
    assert "not a masks file (kind 'clouds')" in validate(kinds["clouds"], F.KIND_MASKS)[0]
    odd = tmp_path / "odd.h5"
    shutil.copy(kinds["masks"], odd)
    with h5py.File(odd, "r+") as f:
        f.attrs[F.A_KIND] = "meshes"
    assert "unknown file kind 'meshes'" in validate(odd)[0]
    with h5py.File(odd, "r+") as f:
        f.attrs[F.A_KIND] = F.KIND_MASKS
        del f.attrs[F.A_DATASET_SHA256]
        f.attrs[F.A_VERSION] = 4
    problems = validate(odd)
    assert "/: attribute version=4, expected 3" in problems
    assert "/: attribute dataset_sha256 missing in a 'masks' file" in problems


def test_cli_check_and_info_on_every_kind(kinds, tmp_path, capsys):
    from vine.cli import main

    for kind, path in kinds.items():
        assert main(["data", "check", str(path)]) == 0, kind
        assert capsys.readouterr().out.strip() == f"{path}: ok"
        assert main(["data", "info", str(path)]) == 0, kind
        out = capsys.readouterr().out
        assert out.startswith(f"{path}: {kind} file, vinedata v{F.VERSION}") and "2" in out.splitlines()[1]
        assert main(["data", "info", str(path), "--json"]) == 0
        import json

        s = json.loads(capsys.readouterr().out)
        assert s["kind"] == kind and s["n_scans"] == 2
    bad = tmp_path / "bad.h5"
    shutil.copy(kinds["skeletons"], bad)
    with h5py.File(bad, "r+") as f:
        _put(f, f"{SK}/edges", np.array([[0, 1], [1, 5]], np.int64))
    assert main(["data", "check", str(bad)]) == 1
    assert f"{bad}: {SK}/edges: index outside nodes" in capsys.readouterr().err


def test_info_summaries(kinds):
    from vinedata.info import summarize

    m = summarize(kinds["masks"])
    assert m["images"] == 2 * 2 * 7 and m["with_probabilities"]
    assert m["scans"][0]["pairs"]["side"] == {"positions": 7, "image_size": [32, 40],
                                               "probabilities": True}
    c = summarize(kinds["clouds"])
    assert c["n_points"] == sum(s["n_points"] for s in c["scans"]) > 0
    assert set(c["scans"][0]["classes"]) <= set(F.CLASSES) and c["scans"][0]["pairs"] == list(F.PAIRS)
    s = summarize(kinds["skeletons"])
    assert s["methods"] == ["graph"]
    assert s["scans"][0]["methods"]["graph"] == {"nodes": 3, "segments": 2, "clusters": 1,
                                                 "length_m": pytest.approx(0.2)}
    p = summarize(kinds["pruning-weight"])
    assert p["n_points"] == 8 and p["with_weight"] == 2 and p["feature_names"] == ["a", "b", "c"]
    d = summarize(kinds["dataset"])
    assert d["kind"] == "dataset" and d["labelled_images"] > 0 and "dataset" not in d


# ---- version 3 storage: the PNG encoding and its checks ------------------------------------


def _png_scan(sid: str = "scan000", seed: int = 0) -> F.Scan:
    """tiny_scan with its images as PNG bytes (encoding png), as a conversion stores them."""
    from vinedata.codecs import PngStack, encode_png

    sc = tiny_scan(sid, seed=seed)
    sc.images = {pair: {side: PngStack([encode_png(im) for im in stack], *stack.shape[1:3])
                        for side, stack in sides.items()} for pair, sides in sc.images.items()}
    return sc


def test_png_encoding_round_trip(tmp_path):
    from vinedata.codecs import encode_png

    path = tmp_path / "png.h5"
    with DatasetWriter(path, source="test", params={}) as w:
        w.add_scan(_png_scan())
    ref = tiny_scan("scan000")
    s = VineFile(path).scan("scan000")
    assert s.image_encoding("side") == F.PNG and s.image_shape("side") == (32, 40)
    np.testing.assert_array_equal(s.image("down", "right", 2), ref.images["down"]["right"][2])
    np.testing.assert_array_equal(s.image("side", "left"), ref.images["side"]["left"])
    # the stored bytes come back byte for byte (export-raw writes them unchanged)
    assert s.image_bytes("side", "left", 4).tobytes() == encode_png(ref.images["side"]["left"][4]).tobytes()
    assert validate(path) == []


def test_png_checks_catch_truncation_and_bit_flips():
    from vinedata.codecs import encode_png, png_problem

    import cv2

    img = np.random.default_rng(0).integers(0, 255, (20, 30, 3), np.uint8)
    buf = encode_png(img).tobytes()
    assert png_problem(buf, (20, 30)) is None
    assert png_problem(buf, (21, 30)) == "image is 30x20, expected 30x21"
    assert png_problem(buf[:-20]).startswith("truncated PNG")
    flipped = bytearray(buf)
    flipped[len(buf) // 2] ^= 0x10
    assert png_problem(bytes(flipped)).startswith("corrupt PNG (CRC mismatch in chunk 'IDAT')")
    assert png_problem(b"junk") == "not a PNG (bad signature)"
    ok, grey = cv2.imencode(".png", img[..., 0])
    assert png_problem(grey.tobytes()).startswith("PNG is not 8-bit RGB (bit depth 8, colour type 0")


def test_check_reports_a_damaged_png_image(tmp_path):
    path = tmp_path / "png.h5"
    with DatasetWriter(path, source="test", params={}) as w:
        w.add_scan(_png_scan())
    with h5py.File(path, "r+") as f:
        ds = f[F.image_path("scan000", "down", "left")]
        buf = ds[3].copy()
        buf[len(buf) // 2] ^= 0xFF
        ds[3] = buf
    ip = F.image_path("scan000", "down", "left")
    assert validate(path) == [f"{ip}[3]: corrupt PNG (CRC mismatch in chunk 'IDAT')"]
    with pytest.raises(FormatError, match=r"images/down/left\[3\]: PNG does not decode"):
        VineFile(path).scan("scan000").image("down", "left", 3)


@pytest.mark.parametrize("version,says", [
    (1, "stored the TRUE disparity"),
    (2, "version 2 files store images decoded and every array with lzf")])
def test_older_format_versions_are_explained(tmp_path, tiny_h5, capsys, version, says):
    from vine.cli import main

    old = tmp_path / f"v{version}.h5"
    shutil.copy(tiny_h5, old)
    with h5py.File(old, "a") as f:
        f.attrs[F.A_VERSION] = version
    assert main(["data", "check", str(old)]) != 0
    err = capsys.readouterr()
    assert says in err.out + err.err
    out = tmp_path / "c.h5"
    assert main(["data", "clouds", str(old), str(out)]) == 2
    assert f"format version {version}, this code reads version {F.VERSION}" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(FormatError, match=f"format version {version}, this code reads version 3"):
        VineFile(old)
