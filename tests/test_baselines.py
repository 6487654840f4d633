"""Baselines on constructed tubes: Laplacian points on the axis, AdTree-style one cluster."""

from __future__ import annotations

import numpy as np
import pytest

from skeleton.baselines.adtree import AdTreeSkeletonizer, delaunay_graph, keep_main_skeleton, shortest_path_tree
from skeleton.baselines.laplacian import (LaplacianSkeletonizer, farthest_points, knn_mst_links,
                                         two_nearest_links)
from skeleton.baselines import subsample
from skeleton.graph import GraphSkeletonizer
from skeleton.methods import METHODS, get_method, method_name
from vinedata.errors import VineError


def tube(rng, a, b, r, n):
    """n points on the surface of the cylinder of radius r around segment a-b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = np.linalg.norm(d)
    d /= length
    u = np.cross(d, [0, 0, 1.0])
    if np.linalg.norm(u) < 1e-6:
        u = np.cross(d, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    t = rng.uniform(0, length, n)
    ang = rng.uniform(0, 2 * np.pi, n)
    return a + t[:, None] * d + r * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)


def axis_distance(p, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = (b - a) / np.linalg.norm(b - a)
    rel = p - a
    return np.linalg.norm(rel - (rel @ d)[:, None] * d, axis=1)


def test_laplacian_contracts_a_tube_onto_its_axis():
    rng = np.random.default_rng(0)
    a, b = [0, 0, 1.0], [0.6, 0, 1.0]
    pts = tube(rng, a, b, 0.006, 15000)
    sk = LaplacianSkeletonizer(voxel_m=0.003).run(pts)
    dist = axis_distance(sk.nodes, a, b)
    # Surface points sit 6 mm from the axis; contracted ones within a millimetre or so.
    assert np.median(dist) < 0.001 and dist.max() < 0.003
    # The chain spans the tube, a point per merge cell, and has the fixed radius.
    assert sk.nodes[:, 0].min() < 0.03 and sk.nodes[:, 0].max() > 0.57
    assert 40 <= len(sk.nodes) <= 70
    assert np.allclose(sk.radius, 0.005)
    assert sk.params["iterations"] >= 2


def test_laplacian_keeps_far_tubes_apart():
    rng = np.random.default_rng(1)
    pts = np.concatenate([tube(rng, [0, 0, 1], [0.4, 0, 1], 0.006, 8000),
                          tube(rng, [0, 0.3, 1], [0.4, 0.3, 1.1], 0.006, 8000)])
    sk = LaplacianSkeletonizer(voxel_m=0.003).run(pts)
    assert sk.n_clusters >= 2
    # No segment bridges the 30 cm gap.
    assert sk.segment_lengths().max() <= 0.05


def test_two_nearest_links_on_a_line():
    pts = np.c_[np.arange(5) * 0.01, np.zeros(5), np.zeros(5)]
    e = two_nearest_links(pts, 2, 0.05)
    # Every point links to its neighbours; ends also reach two along: a connected chain.
    assert {(0, 1), (1, 2), (2, 3), (3, 4)} <= set(map(tuple, e.tolist()))


def test_farthest_points_and_knn_mst_on_a_line_and_a_far_pair():
    pts = np.c_[np.arange(11) * 0.01, np.zeros(11), np.zeros(11)]
    idx = farthest_points(pts, 3, seed=0)
    # the second sample is the end farthest from the first; the third halves the longer gap
    assert idx[1] == (0 if idx[0] >= 5 else 10)
    assert np.diff(np.sort(pts[idx, 0])).min() >= 0.04
    e = knn_mst_links(pts, 4, 0.05)
    assert sorted(map(tuple, e.tolist())) == [(i, i + 1) for i in range(10)]  # the chain
    far = np.r_[pts, pts + [0, 1.0, 0]]
    e = knn_mst_links(far, 4, 0.05)
    assert len(e) == 20  # two chains, no 1 m link


def test_laplacian_mst_graph_is_one_tree_per_tube():
    rng = np.random.default_rng(1)
    pts = np.concatenate([tube(rng, [0, 0, 1], [0.4, 0, 1], 0.006, 8000),
                          tube(rng, [0, 0.3, 1], [0.4, 0.3, 1.1], 0.006, 8000)])
    two = LaplacianSkeletonizer(voxel_m=0.003).run(pts)
    mst = LaplacianSkeletonizer(voxel_m=0.003, graph="mst").run(pts)
    assert mst.n_clusters == 2 <= two.n_clusters
    assert len(mst.edges) == len(np.unique(mst.edges)) - 2  # a forest of two trees
    with pytest.raises(VineError, match="graph must be"):
        LaplacianSkeletonizer(graph="knn").run(pts)


def test_adtree_joins_everything_into_one_cluster_with_allometric_radii():
    rng = np.random.default_rng(2)
    trunk_r = 0.02
    pts = np.concatenate([
        tube(rng, [0, 0, 0], [0, 0, 0.5], trunk_r, 12000),
        tube(rng, [0, 0, 0.5], [0.4, 0, 0.9], 0.006, 5000),
        tube(rng, [0, 0, 0.5], [-0.4, 0, 0.9], 0.006, 5000),
        # a neighbour's cane 50 cm away: AdTree connects it anyway
        tube(rng, [1.0, 0.2, 0.3], [1.4, 0.2, 0.6], 0.005, 3000)])
    sk = AdTreeSkeletonizer().run(pts)
    assert sk.n_clusters == 1
    # The trunk radius comes from the trunk's column of round slices (`find_trunk`).
    assert abs(sk.params["trunk_radius_m"] - trunk_r) < 0.004
    assert abs(sk.radius.max() - sk.params["trunk_radius_m"]) < 1e-9
    # The far tube is reached by a long bridging edge.
    assert sk.nodes[:, 0].max() > 1.3


def test_adtree_radii_are_allometric_and_overestimated_up_the_main_path():
    rng = np.random.default_rng(4)
    pts = np.concatenate([
        tube(rng, [0, 0, 0], [0, 0, 0.5], 0.02, 12000),
        tube(rng, [0, 0, 0.5], [0.4, 0, 0.9], 0.006, 5000),
        tube(rng, [0, 0, 0.5], [-0.4, 0, 0.9], 0.006, 5000)])
    sk = AdTreeSkeletonizer().run(pts)
    mid = 0.5 * (sk.nodes[sk.edges[:, 0]] + sk.nodes[sk.edges[:, 1]])
    trunk = sk.radius[mid[:, 2] < 0.2].max()
    tips = sk.radius[mid[:, 2] > 0.85].max()
    # r = r_trunk (w / w_trunk)^1.1: thick at the root, thin toward the tips ...
    assert trunk > 3 * tips
    # ... but a branch carrying the longest path keeps most of the trunk's radius: its
    # 6 mm canes come out thicker than they are (the paper's criticism).
    branch = sk.radius[(mid[:, 2] > 0.6) & (mid[:, 2] < 0.8)].max()
    assert branch > 1.1 * 0.006


def test_adtree_trunk_is_the_trunk_not_the_drooping_cane_tips():
    """Canes hang 15 cm below the trunk's base: the lowest points are tips, not the trunk."""
    from skeleton.baselines.adtree import find_trunk
    from skeleton.tubes import drooping_vine_skeleton, sample_visible

    truth = drooping_vine_skeleton(seed=0, trunk_radius=0.022, cane_radius=0.004)
    pts = sample_visible(truth, noise_m=0.001, seed=0)
    z = pts[:, 2]
    low = pts[z - z.min() <= 0.02 * (z.max() - z.min())]
    # AdTree's rule (half the x-y extent of the lowest 2 % slice) read the tips spread along
    # the row: a "trunk" hundreds of millimetres thick, rooted at a cane tip.
    assert z.min() < 0.2 and (low[:, :2].max(0) - low[:, :2].min(0)).max() / 2 > 0.3
    base, r = find_trunk(pts)
    assert abs(r - 0.022) < 0.002
    assert abs(base[2] - 0.3) < 0.02 and np.hypot(base[0], base[1]) < 0.03
    sk = AdTreeSkeletonizer().run(pts)
    assert sk.params["trunk_found"] and abs(sk.params["trunk_radius_m"] - 0.022) < 0.002
    # radii scale down from the trunk's: nothing thicker than it, canes far thinner
    assert sk.radius.max() == pytest.approx(sk.params["trunk_radius_m"])
    mid = 0.5 * (sk.nodes[sk.edges[:, 0]] + sk.nodes[sk.edges[:, 1]])
    hanging = (mid[:, 2] < 0.95) & (np.abs(mid[:, 0]) > 0.05)  # cane edges, off trunk and cordon
    assert hanging.sum() > 20
    cane = sk.radius[hanging]
    assert (cane > 0).all() and np.percentile(cane, 95) < 2 * 0.004
    # the edges up the trunk carry the whole vine: they keep the trunk's radius
    trunk = (np.abs(mid[:, 0]) < 0.03) & (mid[:, 2] > 0.35) & (mid[:, 2] < 0.95)
    assert sk.radius[trunk].max() > 0.8 * 0.022


def test_adtree_without_a_trunk_warns_and_keeps_radii_small():
    from skeleton.baselines.adtree import find_trunk

    rng = np.random.default_rng(6)
    pts = tube(rng, [0, 0, 1.0], [0.6, 0, 1.0], 0.004, 6000)  # one horizontal cane
    assert find_trunk(pts) is None
    with pytest.warns(RuntimeWarning, match="no trunk"):
        sk = AdTreeSkeletonizer().run(pts)
    assert not sk.params["trunk_found"]
    assert 0.002 < sk.params["trunk_radius_m"] < 0.006  # the cane's own radius, fitted
    assert sk.radius.max() <= sk.params["trunk_radius_m"] + 1e-12
    # a hanging cane is a vertical stem, but no trunk: said, not taken for one
    hanging = tube(rng, [0, 0, 0.5], [0, 0, 1.0], 0.004, 6000)
    with pytest.warns(RuntimeWarning, match=r"thickest vertical stem is [34]\.\d mm"):
        sk = AdTreeSkeletonizer().run(hanging)
    assert not sk.params["trunk_found"]


def test_circle_fit_known_answer():
    from skeleton.baselines.adtree import circle_fit

    t = np.linspace(np.pi / 2, 3 * np.pi / 2, 40)  # the half a camera sees
    c, r, rms = circle_fit(np.c_[0.3 + 0.02 * np.cos(t), -0.1 + 0.02 * np.sin(t)])
    assert np.allclose(c, [0.3, -0.1]) and r == pytest.approx(0.02) and rms < 1e-12


def test_adtree_main_skeleton_drops_small_side_branches():
    # A 1 m chain, a 30 cm side branch at its middle and a one-point 9 mm spur near the
    # base: the spur's subtree is ~1% of its parent's (< 0.019) and goes; the branch stays.
    rng = np.random.default_rng(0)
    chain = np.c_[np.zeros(100), np.zeros(100), np.arange(100) * 0.01]
    branch = np.c_[np.arange(1, 31) * 0.01, np.zeros(30), np.full(30, 0.5)]
    spur = np.array([[0.008, 0.0, 0.055]])
    pts = np.concatenate([chain, branch, spur]) + rng.normal(0, 1e-5, (131, 3))
    parent, _ = shortest_path_tree(delaunay_graph(pts), 0)
    assert parent[130] >= 0 and not np.any(parent == 130)  # the spur is a leaf of the tree
    kept = keep_main_skeleton(pts, parent, 0, 0.019)
    assert kept[130] == -2
    assert (kept[100:130] >= 0).all() and (kept[1:100] >= 0).all()


def test_baselines_via_registry_and_bad_input():
    for name in ("laplacian", "adtree"):
        m = get_method(name)
        assert m.run(np.zeros((0, 3))).n_clusters == 0
        with pytest.raises(VineError):
            m.run(np.zeros((10, 2)))
        with pytest.warns(RuntimeWarning, match="NaN"):
            rng = np.random.default_rng(3)
            pts = tube(rng, [0, 0, 0], [0.3, 0, 0], 0.005, 3000)
            pts[:5] = np.nan
            sk = m.run(pts)
        assert len(sk.edges) > 0 and np.isfinite(sk.nodes).all()


def test_subsample_is_voxel_centroids_then_a_random_cap():
    pts = np.array([[0.001, 0.001, 0.001], [0.003, 0.003, 0.003], [0.05, 0, 0], [0.05, 0.05, 0]])
    out = subsample(pts, 0.01, 10)
    assert len(out) == 3 and np.allclose(out[0], [0.002, 0.002, 0.002])
    capped = subsample(pts, 0.0, 2, seed=1)
    assert len(capped) == 2 and all(any(np.array_equal(c, p) for p in pts) for c in capped)


# ---- one convention for every method ----------------------------------------------------------
@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_is_a_scikit_learn_estimator(name):
    from sklearn.base import clone

    m = get_method(name)
    params = m.get_params()
    twin = clone(m)
    assert type(twin) is type(m) and twin is not m and twin.get_params() == params
    key = next(k for k in params if k.endswith("_m"))
    assert m.set_params(**{key: 0.02}).get_params()[key] == 0.02
    assert type(m)(**params).get_params() == params
    # what the skeleton records: the method's name, then every parameter in __init__ order
    rec = m.recorded_params()
    assert rec["method"] == ("graph" if name.startswith("graph") else name)
    assert {k: v for k, v in rec.items() if k != "method"} == m.get_params()


def test_registry_names_fix_their_parameters_in_one_place():
    assert get_method("graph").close_cycles is True
    assert get_method("graph-nocycles").close_cycles is False
    assert isinstance(get_method("graph-nocycles"), GraphSkeletonizer)
    assert get_method("graph-nocycles", voxel_m=0.01).voxel_m == 0.01
    assert method_name("graph", {"close_cycles": False}) == "graph-nocycles"
    assert method_name("graph", {"voxel_m": 0.01}) == "graph"
    assert method_name("graph-nocycles", {}) == "graph-nocycles"
    assert method_name("adtree", {"close_cycles": False}) == "adtree"


def test_registry_rejects_unknown_names_and_bad_values_before_any_work():
    with pytest.raises(VineError, match="unknown skeleton method 'cubic'"):
        get_method("cubic")
    with pytest.raises(VineError, match="no_such.*parameters are: .*voxel_m"):
        get_method("adtree", no_such=1)
    with pytest.raises(VineError, match="fit must be"):
        get_method("graph", fit="cubic")
    with pytest.raises(VineError, match="max_points must be a positive number, got 0"):
        get_method("laplacian", max_points=0)
