"""`vine skeleton run|batch|show` and the skeletons file, on constructed clouds."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from skeleton.graph import GraphSkeletonizer
from skeleton.io import load_batch_skeleton, read_cloud, skeleton_methods
from skeleton.model import Skeleton
from skeleton.tubes import join, polyline, sample_visible
from vine.cli import main as vine
from vinedata import format as F


def y_cloud(seed=0, shift=0.0):
    j = np.array([shift, 0, 1.0])
    stem = polyline(np.linspace([shift, 0, 0.7], j, 16), 0.006)
    arm1 = polyline(j + np.outer(np.linspace(0, 0.4, 21), [0.6, 0, 0.8]), 0.005)
    arm2 = polyline(j + np.outer(np.linspace(0, 0.4, 21), [-0.6, 0, 0.8]), 0.005)
    return sample_visible(join(stem, arm1, arm2), seed=seed)


@pytest.fixture(scope="module")
def cloud_npy(tmp_path_factory):
    p = tmp_path_factory.mktemp("cloud") / "y.npy"
    np.save(p, y_cloud())
    return p


@pytest.fixture(scope="module")
def clouds_h5(tmp_path_factory):
    """A clouds file per DESIGN.md: two scans, cane + cordon points and some leaf points."""
    from vinedata.clouds.file import KIND, write_scan_cloud
    from vinedata.store import write_root_attrs

    path = tmp_path_factory.mktemp("clouds") / "clouds.h5"
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        write_root_attrs(f, source="synthetic", params={}, created_by="test",
                         extra={F.A_KIND: KIND, F.A_DATASET: "none.h5", F.A_DATASET_SHA256: ""})
        for i in range(2):
            vine = y_cloud(seed=i, shift=3.0 * i)
            leaves = rng.uniform([-1, 0.2, 0.5], [1, 0.4, 1.5], (400, 3)).astype(np.float32)
            pts = np.r_[vine, leaves]
            classes = np.r_[np.where(vine[:, 2] < 1.0, F.CORDON, F.CANE),
                            np.full(len(leaves), F.LEAF)].astype(np.uint8)
            n = len(pts)
            write_scan_cloud(f, f"scan{i:03d}", {
                "points": pts, "classes": classes, "colors": np.zeros((n, 3), np.uint8),
                "provenance": np.zeros((n, 4), np.int32),
                "poses": {p: np.tile(np.eye(4), (F.N_POSITIONS, 1, 1)) for p in F.PAIRS}})
    return path


def test_run_npy_to_npz_matches_the_library(cloud_npy, tmp_path, capsys):
    out = tmp_path / "y.npz"
    assert vine(["skeleton", "run", str(cloud_npy), str(out)]) == 0
    assert "segments" in capsys.readouterr().out
    sk = Skeleton.load(out)
    ref = GraphSkeletonizer().run(np.load(cloud_npy))
    assert np.allclose(sk.nodes, ref.nodes) and np.array_equal(sk.edges, ref.edges)
    assert sk.params["method"] == "graph" and sk.params["close_cycles"] is True


def test_run_ply_in_json_and_ply_out_with_params(cloud_npy, tmp_path, capsys):
    import open3d as o3d

    ply = tmp_path / "y.ply"
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.load(cloud_npy).astype(np.float64))
    o3d.io.write_point_cloud(str(ply), pc)
    assert len(read_cloud(ply)) == len(np.load(cloud_npy))
    out = tmp_path / "y.json"
    assert vine(["skeleton", "run", str(ply), str(out), "--param", "segment_m=0.04",
                 "--no-close-cycles", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["clusters"] == 1 and doc["segments"] > 0
    sk = Skeleton.load(out)
    assert sk.params["segment_m"] == 0.04 and sk.params["close_cycles"] is False
    out_ply = tmp_path / "y_sk.ply"
    assert vine(["skeleton", "run", str(ply), str(out_ply)]) == 0
    assert len(Skeleton.load(out_ply).edges) > 0


def test_run_warns_on_nan_rows_and_millimetres(tmp_path, capsys):
    pts = y_cloud().astype(np.float64)
    pts[::20] = np.nan
    p = tmp_path / "nan.npy"
    np.save(p, pts)
    assert vine(["skeleton", "run", str(p), str(tmp_path / "a.npz")]) == 0
    assert "NaN/inf" in capsys.readouterr().err
    # a cloud in millimetres leaves no skeleton at metre parameters: one line saying why
    np.save(p, y_cloud() * 1000)
    assert vine(["skeleton", "run", str(p), str(tmp_path / "b.npz")]) == 2
    err = capsys.readouterr().err
    assert "millimetres" in err and "no skeleton" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "b.npz").exists()


@pytest.mark.parametrize("case, message", [
    ("missing", "no such file"), ("shape", "(N, 3)"), ("empty", "no points"),
    ("allnan", "finite"), ("suffix", ".npz, .ply or .json"), ("param", "parameters are"),
    ("exists", "exists"), ("format", "unknown point cloud format"),
    ("same", "the same point"), ("noskeleton", "no skeleton"),
    ("ply-novertex", "no vertex element"), ("ply-truncated", "not a readable PLY"),
    ("ply-garbage", "not a readable PLY"), ("ply-empty", "no points"),
])
def test_run_bad_input_is_one_clear_line(case, message, cloud_npy, tmp_path, capsys):
    out, args = tmp_path / "o.npz", None
    src = str(cloud_npy)
    if case == "missing":
        src = str(tmp_path / "nope.npy")
    elif case == "shape":
        np.save(tmp_path / "s.npy", np.zeros((10, 2)))
        src = str(tmp_path / "s.npy")
    elif case == "empty":
        np.save(tmp_path / "e.npy", np.zeros((0, 3)))
        src = str(tmp_path / "e.npy")
    elif case == "allnan":
        np.save(tmp_path / "n.npy", np.full((5, 3), np.nan))
        src = str(tmp_path / "n.npy")
    elif case == "suffix":
        out = tmp_path / "o.txt"
    elif case == "param":
        args = ["--param", "no_such=1"]
    elif case == "exists":
        out.write_bytes(b"keep me")
    elif case == "format":
        (tmp_path / "c.las").write_bytes(b"x")
        src = str(tmp_path / "c.las")
    elif case == "same":
        np.save(tmp_path / "same.npy", np.ones((500, 3)))
        src = str(tmp_path / "same.npy")
    elif case == "noskeleton":  # scattered dust: no cluster big enough to keep
        np.save(tmp_path / "dust.npy", np.random.default_rng(0).uniform(0, 5, (300, 3)))
        src = str(tmp_path / "dust.npy")
    elif case.startswith("ply"):
        src = str(tmp_path / "c.ply")
        write_ply_case(case, np.load(cloud_npy), src)
    rc = vine(["skeleton", "run", src, str(out), *(args or [])])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1
    if case == "exists":
        assert out.read_bytes() == b"keep me"
    else:
        assert not out.exists()


def write_ply_case(case: str, pts: np.ndarray, path: str) -> None:
    """A broken PLY: faces only, cut short, not PLY at all, or zero vertices."""
    from plyfile import PlyData, PlyElement

    v = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = pts.T
    if case == "ply-novertex":
        f = np.zeros(2, dtype=[("vertex_indices", "i4", (3,))])
        PlyData([PlyElement.describe(f, "face")]).write(path)
    elif case == "ply-empty":
        PlyData([PlyElement.describe(v[:0], "vertex")]).write(path)
    elif case == "ply-truncated":
        PlyData([PlyElement.describe(v, "vertex")]).write(path)
        with open(path, "rb") as fh:
            head = fh.read(len(pts) * 6)
        with open(path, "wb") as fh:
            fh.write(head)
    else:
        with open(path, "wb") as fh:
            fh.write(b"not a ply file\n")


def test_run_process_imports_neither_torch_open3d_nor_sklearn(cloud_npy, tmp_path):
    # the whole-process time of `vine skeleton run` is mostly imports: the heavy ones stay out
    import subprocess
    import sys

    from plyfile import PlyData, PlyElement

    pts = np.load(cloud_npy)
    v = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = pts.T
    ply = tmp_path / "y.ply"
    PlyData([PlyElement.describe(v, "vertex")]).write(str(ply))
    code = ("import sys; from vine.cli import main; "
            f"rc = main(['skeleton', 'run', {str(ply)!r}, {str(tmp_path / 'o.npz')!r}]); "
            "print(sorted(m for m in ('torch', 'open3d', 'sklearn', 'lightning') if m in sys.modules)); "
            "sys.exit(rc)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"
    assert len(Skeleton.load(tmp_path / "o.npz").edges) > 0


def test_batch_writes_every_scan_and_appends_a_variant(clouds_h5, tmp_path, capsys):
    from vinedata.clouds.file import load_scan_cloud

    out = tmp_path / "sk.h5"
    assert vine(["skeleton", "batch", str(clouds_h5), str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["scan"] for r in doc["scans"]] == ["scan000", "scan001"]
    with h5py.File(out) as f:
        assert f.attrs[F.A_KIND] == "skeletons" and f.attrs[F.A_CLOUDS] == str(clouds_h5)
        # the dataset the clouds file names is the skeletons file's dataset too
        assert f.attrs[F.A_DATASET] == "none.h5" and len(f.attrs[F.A_CLOUDS_SHA256]) == 64
    for sid in ("scan000", "scan001"):
        sk = load_batch_skeleton(out, sid, "graph")
        # the input is the scan's cane + cordon points, leaves excluded
        ref = GraphSkeletonizer().run(load_scan_cloud(clouds_h5, sid).select(F.CANE, F.CORDON))
        assert np.allclose(sk.nodes, ref.nodes) and sk.n_clusters == 1
    assert vine(["skeleton", "batch", str(clouds_h5), str(out), "--append",
                 "--no-close-cycles", "--scans", "1:2", "--workers", "2"]) == 0
    assert skeleton_methods(out) == {"scan000": ["graph"], "scan001": ["graph", "graph-nocycles"]}
    assert load_batch_skeleton(out, "scan001", "graph-nocycles").params["close_cycles"] is False
    capsys.readouterr()
    # appending the same method again is refused and leaves the file as it was
    before = out.read_bytes()
    assert vine(["skeleton", "batch", str(clouds_h5), str(out), "--append"]) == 2
    assert "already has" in capsys.readouterr().err and out.read_bytes() == before


def test_batch_and_reader_bad_input(clouds_h5, tmp_path, capsys):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    assert vine(["skeleton", "batch", str(bad), str(tmp_path / "o.h5")]) == 2
    assert "not a readable HDF5" in capsys.readouterr().err
    assert vine(["skeleton", "batch", str(clouds_h5), str(tmp_path / "o.h5"), "--scans", "5:9"]) == 2
    assert "no scans" in capsys.readouterr().err
    from vinedata.errors import VineError

    with pytest.raises(VineError, match="not a skeletons file"):
        load_batch_skeleton(clouds_h5, "scan000", "graph")
    out = tmp_path / "ok.h5"
    assert vine(["skeleton", "batch", str(clouds_h5), str(out), "--scans", "0:1"]) == 0
    with pytest.raises(VineError, match="no skeleton of method 'adtree'"):
        load_batch_skeleton(out, "scan000", "adtree")
    with pytest.raises(VineError, match="no scan"):
        load_batch_skeleton(out, "scan009", "graph")


def test_show_writes_pngs(cloud_npy, clouds_h5, tmp_path, capsys):
    sk = tmp_path / "y.npz"
    assert vine(["skeleton", "run", str(cloud_npy), str(sk)]) == 0
    png = tmp_path / "y.png"
    assert vine(["skeleton", "show", str(sk), "--cloud", str(cloud_npy), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = tmp_path / "sk.h5"
    assert vine(["skeleton", "batch", str(clouds_h5), str(out)]) == 0
    png2 = tmp_path / "scan.png"
    assert vine(["skeleton", "show", str(out), "--scan", "scan001", "--cloud", str(clouds_h5),
                 "--out", str(png2)]) == 0
    assert png2.stat().st_size > 10_000
    capsys.readouterr()
    assert vine(["skeleton", "show", str(sk), "--out", str(tmp_path / "x.jpg")]) == 2
    assert ".png" in capsys.readouterr().err
