"""Synthetic scans: valid files, truth consistent with the images, determinism, atomicity."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.store import VineFile
from vinedata.synth import generate_scan, labelled_plan, synthesize
from vinedata.synth.analysis import cane_contacts
from vinedata.synth.growth import build_scene
from vinedata.synth.mesh import tube_mesh
from vinedata.validate import validate

VINE = str(Path(sys.executable).with_name("vine"))


def test_synth_file_is_valid(synth_h5):
    assert validate(synth_h5) == []
    vf = VineFile(synth_h5)
    assert vf.scan_ids == ["scan000", "scan001"]
    assert vf.classes == list(F.CLASSES)
    params = vf.attrs[F.A_PARAMS]
    assert params["preset"] == "test" and params["seed"] == 0 and params["n_scans"] == 2
    assert params["density_kg_m3"] > 0
    for s in vf.scans():
        assert s.pairs == list(F.PAIRS)
        assert s.image("side").shape[0] == F.N_POSITIONS
        assert 0.1 < s.pruning_weight_kg < 3.5
        assert 0.8 < s.pole_distance_m < 1.3
        a = s.attrs
        assert 15 <= a["n_canes"] <= 90 and 0 <= a["vigor"] <= 1
        # every class of a vine scene shows up somewhere in its images
        seen = set()
        for pair in F.PAIRS:
            seen |= set(np.unique(s.truth_classes(pair)).tolist())
        assert {F.BACKGROUND, F.CANE, F.CORDON, F.POST} <= seen


def test_truth_skeleton_structure(synth_h5):
    s = VineFile(synth_h5).scan("scan000")
    sk = s.truth_skeleton()
    own = sk["vine_offset"] == 0
    assert set(np.unique(sk["vine_offset"]).tolist()) == {-1, 0, 1}
    assert set(np.unique(sk["edge_class"]).tolist()) == {F.CANE, F.CORDON}
    # 1-year canes are canes; old wood is cordon class
    assert (sk["cane_age"][sk["edge_class"] == F.CANE] == 1).all()
    assert (sk["cane_age"][sk["edge_class"] == F.CORDON] >= 2).all()
    cane_r = sk["radius"][sk["edge_class"] == F.CANE]
    assert 0.0024 < cane_r.min() and cane_r.max() <= 0.0071
    # this vine's wood is one connected tree; neighbour wood never joins it
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = sk["edges"]
    n = len(sk["nodes"])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    own_nodes = np.unique(e[own])
    other_nodes = np.unique(e[~own])
    assert len(np.unique(comp[own_nodes])) == 1
    assert not set(comp[own_nodes]) & set(comp[other_nodes])
    # the cordon sits on the top wire at 1.6-1.9 m
    cordon_z = sk["nodes"][e[own & (sk["edge_class"] == F.CORDON)].ravel(), 2]
    assert 1.55 < np.percentile(cordon_z, 90) < 1.95


def _tube_skeleton(tubes):
    """Skeleton arrays for hand-made tubes: (points, radius, cane_id)."""
    nodes, edges, radius, cid = [], [], [], []
    n = 0
    for pts, r, c in tubes:
        pts = np.asarray(pts, float)
        nodes.append(pts)
        edges.append(np.stack([np.arange(n, n + len(pts) - 1), np.arange(n + 1, n + len(pts))], 1))
        radius.append(np.full(len(pts) - 1, r))
        cid.append(np.full(len(pts) - 1, c))
        n += len(pts)
    m = sum(len(e) for e in edges)
    return dict(nodes=np.concatenate(nodes), edges=np.concatenate(edges),
                radius=np.concatenate(radius), cane_id=np.concatenate(cid).astype(np.int32),
                edge_class=np.full(m, F.CANE, np.uint8), cane_age=np.ones(m, np.int8),
                vine_offset=np.zeros(m, np.int8))


def test_cane_contacts_known_answer():
    r = 0.004
    x = np.linspace(-0.5, 0.5, 11)
    a = (np.stack([x, 0 * x, 1 + 0 * x], 1), r, 1)
    # crosses a with a 5 mm gap between surfaces: counts
    b = (np.stack([0 * x, x, 1 + 2 * r + 0.005 + 0 * x], 1), r, 2)
    # crosses a with a 2 cm gap: does not count
    c = (np.stack([0.3 + 0 * x, x, 1 + 2 * r + 0.02 + 0 * x], 1), r, 3)
    # far away, and a lateral of cane 1 (same id) lying on it: neither counts
    d = (np.stack([x, 0 * x + 3, 1 + 0 * x], 1), r, 4)
    e = (np.stack([x, 0 * x + 0.005, 1 + 0 * x], 1), r, 1)
    assert cane_contacts(_tube_skeleton([a, b, c, d, e])) == 1
    assert cane_contacts(_tube_skeleton([a, b, c, d]), gap_m=0.03) == 2
    assert cane_contacts(_tube_skeleton([a, d])) == 0
    sk = _tube_skeleton([a, b, c, d, e])
    sk["vine_offset"][sk["cane_id"] == 2] = 1  # b belongs to a neighbour vine
    assert cane_contacts(sk, vine_offsets=(0,)) == 0 and cane_contacts(sk) == 1


def test_true_skeletons_have_proximity_loops(synth_h5):
    for s in VineFile(synth_h5).scans():
        sk = s.truth_skeleton()
        assert cane_contacts(sk) >= cane_contacts(sk, vine_offsets=(0,)) >= 5


def test_vigor_sets_canes_and_weight():
    vols, counts = {}, {}
    for v in (0.1, 0.5, 0.9):
        scenes = [build_scene(np.random.default_rng([7, i]), step=0.03, vigor=v) for i in range(4)]
        vols[v] = np.mean([sc.params["cane_volume_m3"] for sc in scenes])
        counts[v] = np.mean([sc.params["n_canes"] for sc in scenes])
        for sc in scenes:
            assert 15 <= sc.params["n_canes"] <= 90
    assert vols[0.1] < vols[0.5] < vols[0.9]
    assert counts[0.1] < counts[0.5] < counts[0.9]
    density = 950.0
    assert 0.1 < density * vols[0.1] and density * vols[0.9] < 3.5


def test_sign_rate_sets_the_share_of_signs_and_nothing_else():
    from vinedata import format as F

    def scene(i, rate):
        return build_scene(np.random.default_rng([11, i]), step=0.03, sign_rate=rate)

    def signs(sc):
        return sum(p.label == F.SIGN for p in sc.props)

    assert [signs(scene(i, 1.0)) for i in range(6)] == [1] * 6
    assert [signs(scene(i, 0.0)) for i in range(6)] == [0] * 6
    # one draw either way: a vine without a sign at the default rate is the same vine at 0
    plain = [i for i in range(12) if not scene(i, 0.3).params["has_sign"]]
    assert plain
    for i in plain[:3]:
        a, b = scene(i, 0.3), scene(i, 0.0)
        assert a.params == b.params and len(a.tubes) == len(b.tubes)
        assert all(np.array_equal(t.points, u.points) for t, u in zip(a.tubes, b.tubes))


def test_volume_of_a_cone_chain():
    from vinedata.synth.growth import Tube

    t = Tube(np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 2.0]]), np.array([0.01, 0.01, 0.01]),
             F.CANE, 1, 1, 0, np.ones(3))
    assert t.volume_m3() == pytest.approx(np.pi * 0.01 ** 2 * 2.0)
    assert t.length_m == pytest.approx(2.0)


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, S) distances from points to segments."""
    ab = b - a
    t = np.clip(np.einsum("psk,sk->ps", p[:, None, :] - a[None], ab) / (ab * ab).sum(1), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - closest, axis=2)


def test_stored_disparity_is_the_matchers_estimate_not_the_truth(synth_h5):
    """disparity/ holds what a release holds: a matcher's estimate, made from the images."""
    from vinedata.clouds.stereo import depth_to_disparity, match_disparity

    vf = VineFile(synth_h5)
    assert vf.attrs[F.A_PARAMS]["matcher"]["block_size"] == 5
    s = vf.scan("scan000")
    for pair in F.PAIRS:
        cam = s.camera(pair)
        for k in (0, 6):
            stored = s.disparity(pair, k)
            again = match_disparity(s.image(pair, "left", k), s.image(pair, "right", k), cam.fx,
                                    cam.baseline_m)
            assert np.array_equal(np.isnan(stored), np.isnan(again))
            assert np.allclose(stored, again, equal_nan=True)
            true = depth_to_disparity(s.truth_depth(pair, k), cam.fx, cam.baseline_m)
            both = np.isfinite(stored) & np.isfinite(true)
            assert 0 < np.median(np.abs(stored[both] - true[both])) < 1.0  # close, not equal


def test_matching_beside_the_renderer_stores_what_matching_in_turn_does():
    """The matcher threads (the default) and the serial schedule give the same scan."""
    from vinedata.synth import generate_scan

    a = generate_scan(1, 3, "test")  # two matcher threads beside the renderer
    b = generate_scan(1, 3, "test", match_threads=0)  # each pair matched after rendering
    for pair in F.PAIRS:
        np.testing.assert_array_equal(a.disparity[pair], b.disparity[pair])
        np.testing.assert_array_equal(a.images[pair]["left"], b.images[pair]["left"])
        np.testing.assert_array_equal(a.labels[pair], b.labels[pair])
    assert a.attrs[F.A_PRUNING_WEIGHT] == b.attrs[F.A_PRUNING_WEIGHT]  # the same rng draws
    assert np.isfinite(a.disparity["side"]).mean() > 0.2


def test_true_disparity_reprojects_onto_true_surfaces(synth_h5):
    """Cane pixels' true disparity (fx*B/truth/depth), back-projected with the true cameras,
    lies on the cane."""
    from vinedata.clouds.stereo import depth_to_disparity

    s = VineFile(synth_h5).scan("scan000")
    sk = s.truth_skeleton()
    errors, per_metre = [], []
    for pair in F.PAIRS:
        cam = s.camera(pair)
        poses = s.truth_poses(pair)
        Kinv = np.linalg.inv(cam.K)
        for k in (0, 3, 6):
            disp = depth_to_disparity(s.truth_depth(pair, k), cam.fx, cam.baseline_m)
            cls = s.truth_classes(pair, k)
            inst = s.truth_instances(pair, k)
            v, u = np.nonzero((cls == F.CANE) & np.isfinite(disp))
            z = cam.fx * cam.baseline_m / disp[v, u]
            xc = (Kinv @ np.stack([u, v, np.ones_like(u)]).astype(float)) * z
            pw = (poses[k][:3, :3] @ xc + poses[k][:3, 3:4]).T
            for cid in np.unique(inst[v, u]):
                sel = inst[v, u] == cid
                e = (sk["cane_id"] == cid) & (sk["edge_class"] == F.CANE)
                a, b = sk["nodes"][sk["edges"][e, 0]], sk["nodes"][sk["edges"][e, 1]]
                d = _point_segment_distance(pw[sel], a, b)
                j = d.argmin(1)
                err = np.abs(d[np.arange(len(j)), j] - sk["radius"][e][j])
                errors.append(err)
                per_metre.append(err / z[sel])
    errors = np.concatenate(errors)
    assert len(errors) > 200
    assert np.median(errors) < 0.002
    assert np.median(np.concatenate(per_metre)) < 0.002


def test_rendered_depth_lies_on_the_mesh_and_poses_are_perturbed():
    import open3d as o3d

    scan = generate_scan(3, 11, "test")
    V, T = scan.extra["raycaster_mesh"]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(T))
    cam = scan.cameras["side"]
    true = scan.truth.poses["side"]
    depth = scan.truth.depth["side"][2]
    v, u = np.nonzero(np.isfinite(depth))
    z = depth[v, u]
    xc = np.linalg.inv(cam.K) @ np.stack([u, v, np.ones_like(u)]).astype(float) * z
    pw = (true[2][:3, :3] @ xc + true[2][:3, 3:4]).T.astype(np.float32)
    dist = scene.compute_distance(o3d.core.Tensor(pw)).numpy()
    assert np.median(dist / z) < 0.002
    # the right image is rendered from +baseline along the left camera's x axis
    assert np.allclose(cam.right_poses()[:, :3, 3] - cam.poses[:, :3, 3],
                       cam.baseline_m * cam.poses[:, :3, 0])
    # stored poses: near the true ones, but not equal (registration has work to do)
    dt = np.linalg.norm(cam.poses[:, :3, 3] - true[:, :3, 3], axis=1)
    assert (dt > 1e-4).all() and (dt < 0.03).all()
    cos = (np.trace(np.swapaxes(cam.poses[:, :3, :3], 1, 2) @ true[:, :3, :3], axis1=1, axis2=2) - 1) / 2
    ang = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert (ang > 0.005).all() and (ang < 2.0).all()


def test_images_shaded_like_flash_photographs(synth_h5):
    s = VineFile(synth_h5).scan("scan001")
    img = s.image("side", "left", 3).astype(float).mean(2)
    depth = s.truth_depth("side", 3)
    cls = s.truth_classes("side", 3)
    none = ~np.isfinite(depth)
    near_wood = np.isin(cls, [F.CANE, F.CORDON, F.POST]) & (depth < 1.6)
    far_bg = (cls == F.BACKGROUND) & np.isfinite(depth) & (depth > 2.5)
    assert near_wood.sum() > 50 and far_bg.sum() > 50
    # near wood is bright, the far row dim, the night beyond black
    assert img[near_wood].mean() > 2 * img[far_bg].mean()
    if none.any():
        assert img[none].mean() < 15
    # right image differs (other viewpoint) but has the same exposure
    right = s.image("side", "right", 3).astype(float).mean(2)
    assert not np.array_equal(img, right)
    assert abs(img.mean() - right.mean()) < 0.2 * img.mean()


def test_labels_and_polygons_agree(synth_h5):
    from vinedata.labels import rasterize_polygons

    s = VineFile(synth_h5).scan("scan000")
    for pair in F.PAIRS:
        assert s.labelled(pair).all()
        for k in (0, 5):
            lab = s.labels(pair, k)
            assert np.array_equal(lab, s.truth_classes(pair, k))
            polys = s.polygons(pair, k)
            inst = s.truth_instances(pair, k)
            fg = lab > 0
            assert {p["instance"] for p in polys} == set(np.unique(inst[fg]).tolist())
            back = rasterize_polygons(polys, lab.shape)
            for c in (F.CANE, F.CORDON, F.POST):
                a, b = lab == c, back == c
                if a.sum() > 30:
                    assert (a & b).sum() / (a | b).sum() > 0.75, (pair, k, c)


def test_labelled_fraction_and_plan(tmp_path):
    plan = labelled_plan(4, 3, 0.25)
    assert plan.shape == (4, 14) and plan.sum() == 14
    assert np.array_equal(plan, labelled_plan(4, 3, 0.25))
    with pytest.raises(VineError, match="labelled-fraction"):
        labelled_plan(2, 0, 1.5)
    out = synthesize(tmp_path / "half.h5", 1, 5, preset="test", labelled_fraction=0.5)
    assert validate(out) == []
    s = VineFile(out).scan("scan000")
    flags = np.concatenate([s.labelled(p) for p in F.PAIRS])
    assert flags.sum() == 7
    for pi, pair in enumerate(F.PAIRS):
        for k in range(F.N_POSITIONS):
            if not flags[pi * F.N_POSITIONS + k]:
                assert (s.labels(pair, k) == F.UNLABELLED).all()
                assert s.polygons(pair, k) == []


def test_deterministic_and_independent_of_workers(synth_h5, tmp_path):
    out = synthesize(tmp_path / "again.h5", 2, 0, preset="test", workers=2)
    a, b = VineFile(synth_h5), VineFile(out)
    for sid in a.scan_ids:
        sa, sb = a.scan(sid), b.scan(sid)
        for pair in F.PAIRS:
            assert np.array_equal(sa.image(pair, "right"), sb.image(pair, "right"))
            assert np.array_equal(sa.disparity(pair), sb.disparity(pair), equal_nan=True)
        assert sa.pruning_weight_kg == sb.pruning_weight_kg
    # another seed gives another vine
    other = generate_scan(0, 1, "test")
    assert other.attrs[F.A_PRUNING_WEIGHT] != a.scan("scan000").pruning_weight_kg


def test_bad_arguments(tmp_path):
    with pytest.raises(VineError, match="preset"):
        synthesize(tmp_path / "x.h5", 1, 0, preset="huge")
    with pytest.raises(VineError, match="--scans"):
        synthesize(tmp_path / "x.h5", 0, 0, preset="test")
    with pytest.raises(VineError, match="unknown synth parameter"):
        synthesize(tmp_path / "x.h5", 1, 0, preset="test", colour="red")
    with pytest.raises(VineError, match="sign_rate must be in"):
        synthesize(tmp_path / "x.h5", 1, 0, preset="test", sign_rate=1.5)
    with pytest.raises(VineError, match="does not exist"):
        synthesize(tmp_path / "nowhere" / "x.h5", 1, 0, preset="test")
    assert not (tmp_path / "x.h5").exists()


def test_overwrite_refused_and_file_untouched(synth_h5):
    before = os.stat(synth_h5).st_mtime_ns
    with pytest.raises(VineError, match="--overwrite"):
        synthesize(synth_h5, 1, 0, preset="test")
    r = subprocess.run([VINE, "data", "synth", synth_h5, "--scans", "1", "--preset", "test"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--overwrite" in r.stderr
    assert os.stat(synth_h5).st_mtime_ns == before
    assert validate(synth_h5) == []


def _default_sigint() -> None:
    # a shell's background jobs start with SIGINT ignored, and Python then keeps it ignored
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_killed_synth_leaves_no_output(tmp_path, sig):
    out = tmp_path / "killed.h5"
    proc = subprocess.Popen([VINE, "data", "synth", str(out), "--scans", "40", "--preset", "test"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=_default_sigint)
    try:
        deadline = time.time() + 120
        # wait until the temporary file has scans in it (the writer is midway)
        while time.time() < deadline and not any(
                p.stat().st_size > 1_000_000 for p in tmp_path.glob(".killed.h5.*.part")):
            assert proc.poll() is None, "synth finished before it could be interrupted"
            time.sleep(0.2)
        proc.send_signal(sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    assert not out.exists()
    if sig != signal.SIGKILL:  # interrupted cleanly: the temporary file is gone too
        assert not list(tmp_path.glob("*.part"))


def test_show_writes_pngs(synth_h5, tmp_path):
    from vinedata.figures import scan_figures

    paths = scan_figures(synth_h5, "scan001", tmp_path / "fig")
    names = {p.name for p in paths}
    assert {"scan001_left.png", "scan001_masks.png", "scan001_skeleton.png",
            "scan001_side_3.png", "scan001_down_3.png"} <= names
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    with pytest.raises(VineError, match="no scan"):
        scan_figures(synth_h5, "scan999", tmp_path / "fig")


def test_tube_mesh_is_closed():
    import open3d as o3d

    pts = np.stack([np.linspace(0, 1, 20), np.zeros(20), np.sin(np.linspace(0, 3, 20))], 1)
    v, t = tube_mesh(pts, np.linspace(0.01, 0.005, 20), sides=8)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t))
    assert m.is_watertight()
