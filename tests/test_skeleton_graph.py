"""The graph-and-refine skeletonizer (§IV-C) on constructed clouds with known answers."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.sparse import coo_matrix

from vinedata.geometry import ScaleWarning

from skeleton.graph import GraphSkeletonizer, StepTimer
from skeleton.graph import fit, paper, refine
from skeleton.graph.sparse import symmetric
from skeleton.evaluate.samples import compare, cycle_rank, observed
from skeleton.model import Skeleton
from skeleton.tubes import join, polyline, sample_visible, vine_skeleton


def degrees(sk: Skeleton) -> np.ndarray:
    return np.bincount(sk.edges.ravel(), minlength=len(sk.nodes))


def line(a, b, n=26):
    return np.linspace(a, b, n)


def draped_canes():
    """Cane B drapes over cane A, touching it at x=0.3 and x=0.7: one 0.9 m loop."""
    A = polyline(line([0, 0, 1.0], [1, 0, 1.0], 51), 0.005)
    xb = np.linspace(0.1, 0.9, 81)
    arch = (xb > 0.3) & (xb < 0.7)
    zb = (1.0 + 0.15 * np.sin(np.pi * (xb - 0.3) / 0.4) * arch
          - 0.8 * np.clip(0.3 - xb, 0, None) - 0.8 * np.clip(xb - 0.7, 0, None))
    B = polyline(np.stack([xb, np.full_like(xb, -0.011), zb], 1), 0.005)
    return join(A, B)


# ---- known answers ------------------------------------------------------------------------
def test_straight_tube_is_one_chain_of_right_length_and_radius():
    truth = join(polyline(line([0, 0, 1.0], [0.5, 0, 1.0]), 0.005))
    sk = GraphSkeletonizer().run(sample_visible(truth, seed=1))
    d = degrees(sk)
    assert sk.n_clusters == 1
    assert (d == 1).sum() == 2 and (d > 2).sum() == 0  # one chain, no branch
    assert len(sk.edges) >= 5  # split into ~6 cm segments
    assert abs(sk.length_m - 0.5) < 0.015
    assert np.abs(sk.radius - 0.005).max() < 0.0005
    # the axis, not the camera-facing surface 5 mm in front of it
    assert np.abs(sk.nodes[:, 1]).max() < 0.001 and np.abs(sk.nodes[:, 2] - 1.0).max() < 0.001


def test_y_has_one_junction():
    j = np.array([0, 0, 1.0])
    stem = polyline(line([0, 0, 0.7], j, 16), 0.006)
    arm1 = polyline(j + np.outer(np.linspace(0, 0.4, 21), [0.6, 0, 0.8]), 0.005)
    arm2 = polyline(j + np.outer(np.linspace(0, 0.4, 21), [-0.6, 0, 0.8]), 0.005)
    truth = join(stem, arm1, arm2)
    sk = GraphSkeletonizer().run(sample_visible(truth, seed=2))
    d = degrees(sk)
    assert (d == 3).sum() == 1 and (d > 3).sum() == 0 and (d == 1).sum() == 3
    assert np.linalg.norm(sk.nodes[d == 3][0] - j) < 0.03
    assert compare(sk, truth)["f1"] > 0.98


def test_draped_canes_keep_their_loop_only_with_cycle_closure():
    truth = draped_canes()
    pts = sample_visible(truth, seed=3)
    closed = GraphSkeletonizer().run(pts)
    opened = GraphSkeletonizer(close_cycles=False).run(pts)
    assert cycle_rank(closed) == 1
    # without closure the MST's break stays: no loop, and the broken half ends in a
    # free leaf next to the other cane (two leaves more than the four cane tips)
    assert cycle_rank(opened) == 0
    assert (degrees(closed) == 1).sum() == 4
    assert (degrees(opened) == 1).sum() == 6
    for sk in (closed, opened):
        assert sk.n_clusters == 1 and compare(sk, truth)["f1"] > 0.97


def test_three_far_clusters_stay_three():
    parts = [polyline(line([k * 0.6, 0, 1.0], [k * 0.6 + 0.4, 0, 1.0], 21), 0.005)
             for k in range(3)]
    sk = GraphSkeletonizer().run(sample_visible(join(*parts), seed=4))
    assert sk.n_clusters == 3


# ---- the steps ------------------------------------------------------------------------------
def test_voxel_downsample_centroids_and_counts():
    pts = np.array([[0.001, 0.001, 0.001], [0.003, 0.003, 0.003], [0.05, 0, 0]])
    c, n = paper.voxel_downsample(pts, 0.01)
    assert sorted(n.tolist()) == [1, 2]
    assert np.allclose(c[np.argmax(n)], [0.002, 0.002, 0.002])


def test_radius_graph_and_spanning_forest():
    nodes = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [1, 0, 0], [1.01, 0, 0]], float)
    g = paper.radius_graph(nodes, 0.025)
    assert g.nnz == 4  # 0-1, 0-2, 1-2, 3-4
    tree, labels = paper.spanning_forest(g)
    assert tree.nnz == 3 and len(set(labels[:3])) == 1 and labels[3] == labels[4] != labels[0]
    assert tree[0, 2] == 0  # the long side of the triangle is what the MST drops


def ring_tree():
    """A ring of 40 nodes (1.26 m), its radius graph, MST (which breaks one link) and closure."""
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ring = np.stack([0.2 * np.cos(th), 0.2 * np.sin(th), np.zeros(40)], 1)
    g = paper.radius_graph(ring, 0.035)
    tree, _ = paper.spanning_forest(g)
    return ring, g, tree, paper.close_cycles(tree, g, 0.22)


def test_close_cycles_joins_leaves_far_apart_on_the_tree_only():
    ring, g, tree, closing = ring_tree()
    assert len(closing) == 1
    assert paper.close_cycles(tree, g, 2.0).shape == (0, 2)  # δ_l longer than the loop


def test_continuing_closures_keep_a_broken_loop_and_drop_side_by_side_leaves():
    # the ring's MST breaks one link: its two leaves point at each other (a loop to close)
    ring, _, tree, closing = ring_tree()
    assert len(refine.continuing_closures(closing, tree, ring, 45.0)) == 1
    # a U: two parallel canes 3 cm apart joined at the bottom; their tips are leaves one
    # radius-graph step apart and far apart on the tree, but they point the same way
    up = np.linspace(0, 0.3, 16)
    u = np.r_[np.c_[np.zeros(16), np.zeros(16), up[::-1]],
              np.c_[np.full(16, 0.03), np.zeros(16), up]]
    g = paper.radius_graph(u, 0.035)
    tree, _ = paper.spanning_forest(g)
    closing = paper.close_cycles(tree, g, 0.22)
    assert len(closing) == 1  # the paper's closure joins the two tips
    assert len(refine.continuing_closures(closing, tree, u, 45.0)) == 0
    assert len(refine.continuing_closures(closing, tree, u, 180.0)) == 1


def test_remove_barbs_drops_short_spurs_keeps_branches_and_loops():
    main = line([0, 0, 0], [0.3, 0, 0], 31)  # 1 cm spacing
    spur = line([0.15, 0.01, 0], [0.15, 0.02, 0], 2)  # 2 cm barb
    branch = line([0.1, 0.01, 0], [0.1, 0.1, 0], 10)  # 10 cm branch
    nodes = np.r_[main, spur, branch]
    e = [(i, i + 1) for i in range(30)] + [(15, 31), (31, 32), (10, 33)] + \
        [(33 + i, 34 + i) for i in range(9)]
    e = np.array(e)
    adj = symmetric(e, np.linalg.norm(nodes[e[:, 0]] - nodes[e[:, 1]], axis=1), len(nodes))
    out = paper.remove_barbs(adj, nodes, 0.03)
    deg = np.diff(out.indptr)
    assert deg[31] == deg[32] == 0 and deg[42] == 1 and (deg == 3).sum() == 1
    t = paper.topology(out, nodes)
    assert len(t.lengths) == 3 and np.isclose(t.lengths.sum(), 0.3 + 0.1, atol=1e-6)


def test_topology_collapses_a_loop_between_two_junctions_into_two_edges():
    th = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    ring = np.stack([0.1 * np.cos(th), 0.1 * np.sin(th), np.zeros(20)], 1)
    tails = np.array([[0.2, 0, 0], [-0.2, 0, 0]])
    nodes = np.r_[ring, tails]
    e = np.array([(i, (i + 1) % 20) for i in range(20)] + [(0, 20), (10, 21)])
    adj = symmetric(e, np.linalg.norm(nodes[e[:, 0]] - nodes[e[:, 1]], axis=1), len(nodes))
    assert paper.detect_loops(adj)[:20].all() and not paper.detect_loops(adj)[20:].any()
    t = paper.topology(adj, nodes)
    ends = np.sort(t.ends, axis=1).tolist()
    assert sorted(ends) == [[0, 10], [0, 10], [0, 20], [10, 21]]
    ep, segs, _ = fit.split_segments(t, nodes, 0.06)
    # parallel edges must not collapse into one segment
    assert len(np.unique(np.sort(segs, axis=1), axis=0)) == len(segs)


def test_joint_fit_recovers_a_thick_axis_that_line_fit_pulls_to_the_camera():
    truth = join(polyline(line([0, 0, 1.0], [0.4, 0, 1.0], 21), 0.02))  # a 2 cm cordon
    pts = sample_visible(truth, seed=5).astype(np.float64)
    ep = np.array([[0, -0.012, 1.0], [0.2, -0.012, 1.0], [0.4, -0.012, 1.0]])
    segs = np.array([[0, 1], [1, 2]])
    seg = fit.assign_points(pts, ep, segs, 0.05)
    joint, r = fit.fit_lines(pts, seg, ep, segs, joint=True)
    lin, _ = fit.fit_lines(pts, seg, ep, segs, joint=False)
    assert np.abs(joint[:, 1]).max() < 0.001 and np.abs(r - 0.02).max() < 0.0007
    assert np.abs(lin[:, 1]).min() > 0.01  # the stereo bias the joint fit removes


def test_estimate_radii_balances_prior_smoothing_and_points():
    segs = np.array([[0, 1], [1, 2]])
    seg = np.r_[np.zeros(100, int), np.ones(100, int)]
    dist = np.r_[np.full(100, 0.004), np.full(100, 0.008)]
    r = fit.estimate_radii(dist, seg, segs, 3, prior_factor=0.0, smooth_factor=0.0)
    assert np.allclose(r, [0.004, 0.008])
    # γ_p = k, γ_s = 0: each radius halfway to the 5 mm prior
    r = fit.estimate_radii(dist, seg, segs, 3, prior_factor=1.0, smooth_factor=0.0)
    assert np.allclose(r, [0.0045, 0.0065])
    # smoothing pulls neighbours together, symmetrically
    r = fit.estimate_radii(dist, seg, segs, 3, prior_factor=0.0, smooth_factor=1.0)
    assert r[0] > 0.004 and r[1] < 0.008 and np.isclose(r.mean(), 0.006)
    r = fit.estimate_radii(np.full(200, 0.5), seg, segs, 3, prior_factor=0.0, smooth_factor=0.0)
    assert np.allclose(r, 0.06)  # clamped to the physical range


def test_axis_nodes_moves_a_trunks_half_shell_onto_its_axis_under_noise():
    # a 22 mm trunk seen from one side under 3 mm noise: its voxels lie on the surface
    trunk = join(polyline(line([0, 0, 0.3], [0, 0, 1.0], 11), 0.022))
    pts = sample_visible(trunk, seed=0, noise_m=0.003).astype(float)
    nodes, counts = paper.voxel_downsample(pts, 0.015)
    moved, ok = refine.axis_nodes(nodes, counts, 0.015)
    before, after = np.hypot(nodes[:, 0], nodes[:, 1]), np.hypot(moved[:, 0], moved[:, 1])
    assert np.median(before) > 0.018  # on the shell
    assert ok.mean() > 0.8 and np.median(after[ok]) < 0.004  # on the axis
    assert np.allclose(moved[:, 2], nodes[:, 2], atol=0.006)  # each stays at its height
    assert np.array_equal(moved[~ok], nodes[~ok])


def test_shell_rms_ratio_follows_the_noise_the_shells_show():
    quiet = np.r_[np.full(75, 0.05), np.full(25, 0.30)]  # shells at 0.05, chance canes at 0.3
    assert refine.shell_rms_ratio(quiet) == 0.15  # 2 x 0.05 is below the fixed ratio
    noisy = np.r_[np.full(75, 0.12), np.full(25, 0.30)]
    assert np.isclose(refine.shell_rms_ratio(noisy), 0.24)
    assert refine.shell_rms_ratio(np.full(100, 0.4)) == 0.3  # capped
    assert refine.shell_rms_ratio(noisy, noise_rms=0.0) == 0.15  # off
    assert refine.shell_rms_ratio(noisy[:19]) == 0.15  # too few candidates to measure


def test_axis_nodes_centres_a_cordon_whose_shell_the_noise_thickens():
    # a 14 mm cordon under 3 mm noise fits its circles to ~0.17 of its radius: the fixed
    # 0.15 leaves its nodes on the surface, the ratio measured on the cloud moves them
    cordon = join(polyline(line([0, 0, 1.0], [0.8, 0, 1.0], 11), 0.014))
    pts = sample_visible(cordon, seed=2, noise_m=0.003).astype(float)
    nodes, counts = paper.voxel_downsample(pts, 0.015)
    _, fixed = refine.axis_nodes(nodes, counts, 0.015, noise_rms=0.0)
    moved, ok = refine.axis_nodes(nodes, counts, 0.015)
    assert fixed.mean() < 0.1 and ok.mean() > 0.7
    off_axis = lambda p: np.hypot(p[:, 1], p[:, 2] - 1.0)
    assert np.median(off_axis(moved)[ok]) < 0.004 < 0.012 < np.median(off_axis(nodes))


def test_axis_nodes_leaves_canes_side_by_side_and_fanning_out_alone():
    # a thin cane, two canes 3 cm apart (two dots on a circle), and a flat fan of canes
    thin = polyline(line([0, 0, 1.0], [0.6, 0, 1.0]), 0.004)
    pair = (polyline(line([0, 0.5, 1.0], [0.6, 0.5, 1.0]), 0.004),
            polyline(line([0, 0.53, 1.0], [0.6, 0.53, 1.0]), 0.004))
    fan = [polyline(np.outer(np.linspace(0, 0.4, 21), [np.sin(a), 0, np.cos(a)]) + [2, 0, 1], 0.004)
           for a in np.linspace(-0.5, 0.5, 6)]
    pts = sample_visible(join(thin, *pair, *fan), seed=3, noise_m=0.001).astype(float)
    nodes, counts = paper.voxel_downsample(pts, 0.015)
    moved, ok = refine.axis_nodes(nodes, counts, 0.015)
    assert ok.mean() < 0.03
    assert np.abs(moved - nodes).max(axis=1)[~ok].max() == 0


def test_axis_nodes_makes_a_noisy_trunk_one_chain_on_its_axis():
    trunk = join(polyline(line([0, 0, 0.3], [0, 0, 1.0], 11), 0.022))
    pts = sample_visible(trunk, seed=0, noise_m=0.003)
    on, off = GraphSkeletonizer().run(pts), GraphSkeletonizer(axis_radius_m=0).run(pts)
    axis_err = lambda sk: np.median(np.hypot(*sk.nodes[:, :2].T))
    assert axis_err(on) < 0.004 < 0.008 < axis_err(off)
    # off: parallel paths along the shell, 2.6x the trunk; on: the trunk and a few short spurs
    assert on.length_m < 1.0 < 1.5 < off.length_m
    assert (degrees(on) >= 3).sum() < (degrees(off) >= 3).sum()
    assert abs(np.median(on.radius) - 0.022) < 0.003


def test_noise_variance_and_debiased_radii_on_known_noise():
    # points around a 4.5 mm cane axis with 3 mm isotropic noise in the cross-section
    rng = np.random.default_rng(0)
    n, r, sigma = 4000, 0.0045, 0.003
    th = rng.uniform(0, 2 * np.pi, n)
    xy = r * np.c_[np.cos(th), np.sin(th)] + rng.normal(0, sigma, (n, 2))
    d = np.hypot(*xy.T)
    seg = np.repeat(np.arange(40), n // 40)
    mean_d = np.bincount(seg, d) / np.bincount(seg)
    assert mean_d.mean() > r + 0.0007  # the bias: ~√(r² + σ²)
    # thick segments (2 cm) under the same noise give σ itself
    thick_d = 0.02 + rng.normal(0, sigma, n)
    v = fit.noise_variance(np.r_[d, thick_d], np.r_[seg, seg + 40], 80,
                           radius=np.r_[mean_d, np.full(40, 0.02)])
    assert abs(np.sqrt(v) - sigma) < 0.0003
    assert abs(np.median(fit.debias_radii(mean_d, v)) - r) < 0.0004
    assert np.array_equal(fit.debias_radii(mean_d, 0.0), mean_d)
    assert (fit.debias_radii(np.array([0.001]), 1.0) >= 0.0005).all()  # never below r/2


def test_huber_weights_let_a_neighbours_points_count_as_far_as_the_noise_explains():
    # one 4 mm segment: 90 points at 4 mm, 10 of a neighbouring cane at 14 mm
    seg = np.r_[np.zeros(100, int), -1]
    dist = np.r_[np.full(90, 0.004), np.full(10, 0.014), 0.004]
    segs = np.array([[0, 1]])
    plain = fit.estimate_radii(dist, seg, segs, 2, prior_factor=0.0, smooth_factor=0.0)
    assert np.isclose(plain[0], 0.005)  # the mean: 1 mm too thick
    w = fit.huber_weights(dist - plain[0], 0.001)
    assert np.allclose(w[:90], 1.0) and np.allclose(w[90:100], 0.001 / 0.009)
    assert np.array_equal(fit.huber_weights(np.array([-0.0005, 0.0]), 0.001), [1.0, 1.0])
    r = plain
    for _ in range(3):
        r = fit.estimate_radii(dist, seg, segs, 2, prior_factor=0.0, smooth_factor=0.0,
                               weights=fit.huber_weights(dist - r[0], 0.001))
    assert abs(r[0] - 0.004) < 0.0002
    # the point of no segment (seg −1) weighs nothing, whatever its weight
    w_odd = fit.huber_weights(dist - r[0], 0.001)
    w_odd[100] = 50.0
    assert np.allclose(fit.estimate_radii(dist, seg, segs, 2, prior_factor=0.0, smooth_factor=0.0,
                                          weights=w_odd),
                       fit.estimate_radii(dist, seg, segs, 2, prior_factor=0.0, smooth_factor=0.0,
                                          weights=fit.huber_weights(dist - r[0], 0.001)))


def test_chain_smoothing_smooths_along_a_cane_not_across_its_junction():
    # a cordon (segments 0, 1; 20 mm) meeting a cane (segments 2, 3; 4 mm) at endpoint 2,
    # the cane's radii noisy per segment (3.5 and 4.5 mm); endpoint 2 is a junction
    segs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [2, 5]])
    seg = np.repeat(np.arange(5), 100)
    dist = np.repeat([0.02, 0.02, 0.0035, 0.0045, 0.02], 100)
    w = fit.chain_smoothing(segs, 6, 0.5, variance=0.003**2, step_m=0.00015)
    assert w[2] == 0.0 and w[0] == w[4] == w[5] == 0.0  # junction and loose ends
    assert np.isclose(w[1], 400.0) and np.isclose(w[3], 400.0)  # (3 mm / 0.15 mm)² points
    r = fit.estimate_radii(dist, seg, segs, 6, prior_factor=0.0, smooth_factor=0.1,
                           variance=0.003**2, step_m=0.00015)
    assert np.allclose(r[[0, 1, 4]], 0.02)  # the cordon untouched by the cane
    assert abs(r[2] - r[3]) < 0.0003 and np.isclose(r[2:4].mean(), 0.004)
    # the paper's smoothing between every two segments pulls the cordon down at the junction
    paper = fit.estimate_radii(dist, seg, segs, 6, prior_factor=0.0, smooth_factor=0.1)
    assert paper[1] < 0.0195 and paper[2] > 0.005


def test_cut_gaps_removes_the_asked_share_in_balls():
    from skeleton.tubes import cut_gaps

    truth = join(polyline(line([0, 0, 1.0], [1.0, 0, 1.0]), 0.005))
    pts = sample_visible(truth, seed=0)
    cut = cut_gaps(pts, 0.05, seed=1)
    assert 0.05 <= 1 - len(cut) / len(pts) < 0.12
    assert len(cut_gaps(pts, 0.0)) == len(pts)
    # what is gone is gone in runs along the cane, not scattered
    xs = np.sort(cut[:, 0])
    assert np.diff(xs).max() > 0.015


def test_graph_paper_is_the_papers_choices_and_ours_beats_it():
    from skeleton.methods import PAPER, get_method, method_name

    p = get_method("graph-paper")
    assert isinstance(p, GraphSkeletonizer)
    assert p.fit == "line" and p.neighbour_radius_m == 0.025 and p.prior_factor == 1.0
    assert not p.prune_redundant and p.axis_radius_m == 0 and not p.debias
    assert method_name("graph", dict(PAPER)) == "graph-paper"
    truth = vine_skeleton(1)
    pts = sample_visible(truth, seed=1, noise_m=0.001)
    seen = observed(truth, pts)
    ours, theirs = compare(get_method("graph").run(pts), seen), compare(p.run(pts), seen)
    assert ours["f1"] > 0.95 and theirs["f1"] < ours["f1"] - 0.1


def chain(a, b, r, n=6):
    """A straight skeleton piece of n nodes from a to b."""
    return polyline(line(a, b, n), r)


def test_bridge_gaps_joins_a_cane_across_a_gap_and_into_its_cordon():
    cordon = chain([-0.5, 0, 1.0], [0.5, 0, 1.0], 0.018, 11)
    low = chain([0.1, 0, 1.04], [0.1, 0, 1.3], 0.005)  # broken 2 cm above the cordon
    high = chain([0.1, 0, 1.35], [0.1, 0, 1.7], 0.005)  # and again 5 cm higher up
    sk = refine.bridge_gaps(join(cordon, low, high))
    assert sk.n_clusters == 1 and cycle_rank(sk) == 0
    assert abs(sk.length_m - (1.0 + 0.26 + 0.35 + 0.04 + 0.05)) < 0.005
    # the bridge into the cordon lands on its axis below the cane, splitting a segment
    d = degrees(sk)
    assert ((d == 3) & (np.linalg.norm(sk.nodes - [0.1, 0, 1.0], axis=1) < 0.01)).sum() == 1


def test_bridge_gaps_leaves_what_does_not_continue_apart():
    a = chain([0, 0, 1.0], [0.3, 0, 1.0], 0.005)
    side = chain([0.33, 0.03, 1.0], [0.6, 0.03, 1.0], 0.005)  # offset 3 cm sideways
    turned = chain([0.34, 0, 1.0], [0.34, 0, 1.3], 0.005)  # starts ahead, runs across
    thick = chain([0.34, -0.2, 1.0], [0.6, -0.2, 1.0], 0.005)
    far = chain([0, -0.2, 1.0], [0.25, -0.2, 1.0], 0.005)  # 9 cm gap
    thin = chain([0, 0.4, 1.0], [0.3, 0.4, 1.0], 0.012)
    thin2 = chain([0.33, 0.4, 1.0], [0.6, 0.4, 1.0], 0.004)  # radii 3x apart, head on
    for parts, k in [((a, side), 2), ((a, turned), 2), ((far, thick), 2), ((thin, thin2), 2)]:
        assert refine.bridge_gaps(join(*parts)).n_clusters == k
    # head on and alike: joined
    b = chain([0.33, 0, 1.0], [0.6, 0, 1.0], 0.005)
    assert refine.bridge_gaps(join(a, b)).n_clusters == 1
    assert refine.bridge_gaps(join(a, b), max_gap_m=0.02).n_clusters == 2


def test_bridges_bring_a_gappy_vine_near_its_true_cluster_count():
    from skeleton.tubes import cut_gaps

    truth = vine_skeleton(0)
    pts = cut_gaps(sample_visible(truth, seed=0, noise_m=0.002), 0.05, seed=0)
    seen = observed(truth, pts)
    on, off = GraphSkeletonizer().run(pts), GraphSkeletonizer(bridge_m=0).run(pts)
    assert off.n_clusters >= 2 * seen.n_clusters >= 2 * on.n_clusters
    assert compare(on, seen)["f1"] >= compare(off, seen)["f1"] - 0.005


def test_tree_distance_is_the_path_length_through_the_tree():
    # a Y: 0-1-2 stem (1 cm steps), 2-3 and 2-4 arms of 2 cm and 3 cm; a separate tree 5-6
    nodes = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.04, 0, 0], [0.02, 0.03, 0],
                      [1, 0, 0], [1.05, 0, 0]], float)
    e = np.array([[0, 1], [1, 2], [2, 3], [2, 4], [5, 6]])
    # one entry per edge, as minimum_spanning_tree gives it
    tree = coo_matrix((np.linalg.norm(nodes[e[:, 0]] - nodes[e[:, 1]], axis=1), e.T), shape=(7, 7)).tocsr()
    d = paper.tree_distance(tree, np.array([0, 3, 4, 0, 5]), np.array([3, 4, 0, 0, 6]))
    assert np.allclose(d, [0.04, 0.05, 0.05, 0.0, 0.05])


def test_closed_forest_adds_the_closing_edges_and_drops_dropped_clusters():
    nodes = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [1, 0, 0], [1.01, 0, 0]], float)
    tree = symmetric(np.array([[0, 1], [1, 2], [3, 4]]), np.full(3, 0.01), 5)
    keep = np.array([True, True, True, False, False])
    adj = paper.closed_forest(tree, np.array([[0, 2]]), nodes, keep)
    assert sorted(map(tuple, np.argwhere(adj.toarray() > 0).tolist())) == \
        [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    assert np.isclose(adj[0, 2], 0.02)


def test_keep_connected_readmits_the_longest_redundant_bridge_only():
    # parts {0, 1} and {2, 3} (edge 0 and edge 1 stay); edges 2 (long) and 3 (short) both
    # bridge them and are redundant, edge 4 is redundant inside part {0, 1}
    ends = np.array([[0, 1], [2, 3], [1, 2], [0, 3], [0, 1]])
    lengths = np.array([0.1, 0.1, 0.3, 0.2, 0.05])
    red = np.array([False, False, True, True, True])
    out = refine.keep_connected(ends, lengths, red, red.copy(), 4)
    assert out.tolist() == [False, False, False, True, True]
    assert red.tolist() == [False, False, True, True, True]  # the input is left alone
    # leaf edges (not inner) are never re-admitted
    assert refine.keep_connected(ends, lengths, red, np.zeros(5, bool), 4).tolist() == red.tolist()


def test_fit_subsets_keep_a_bounded_random_share_per_segment():
    seg = np.r_[np.full(100, 0), np.full(10, 1), np.full(5, -1)]
    m = fit.per_segment_subset(seg, 48)
    assert m[:100].sum() == 48 and m[100:110].all() and not m[110:].any()
    assert fit.per_segment_subset(seg, None).tolist() == (seg >= 0).tolist()
    pts = np.arange(300.0).reshape(100, 3)
    sub = fit.fit_subset(pts, 2, 10, seed=0)
    assert len(sub) == 20 and len(np.unique(sub[:, 0])) == 20
    assert fit.fit_subset(pts, 3, 48, seed=0) is pts  # fewer points than asked: all of them


def test_point_distances_and_mean_radii_on_a_known_segment():
    ep = np.array([[0, 0, 0], [1, 0, 0.0]])
    segs = np.array([[0, 1]])
    pts = np.array([[0.5, 0.004, 0], [0.2, 0, 0.006], [5, 5, 5]])
    seg = np.array([0, 0, -1])
    assert np.allclose(fit.point_distances(pts, seg, ep, segs), [0.004, 0.006, 0.0])
    assert np.allclose(fit.mean_radii(pts, seg, ep, segs), [0.005])


def test_drop_short_clusters_removes_only_the_short_one():
    nodes = np.array([[0, 0, 0], [0.1, 0, 0], [1, 0, 0], [1.01, 0, 0]], float)
    sk = Skeleton.from_graph(nodes, np.array([[0, 1], [2, 3]]), [0.005, 0.006])
    out = refine.drop_short_clusters(sk, 0.04)
    assert len(out.edges) == 1 and np.allclose(out.nodes, nodes[:2]) and out.radius.tolist() == [0.005]


# ---- the skeletonizer's conventions -----------------------------------------------------------
def test_step_timer_sums_wall_and_cpu_seconds_per_step():
    out = {}
    timer = StepTimer(out)
    for _ in range(2):
        with timer("a"):
            sum(range(20000))
    with timer("b"):
        pass
    assert list(out) == ["a", "b"]
    assert all(len(v) == 2 and v[0] >= 0 and v[1] >= 0 for v in out.values())
    with timer("a"):
        time_before = list(out["a"])
        sum(range(20000))
    assert out["a"][0] >= time_before[0]  # repeats add up
    with StepTimer()("a"):  # no dict: nothing is recorded, nothing fails
        pass


def test_run_times_every_step_of_the_pipeline():
    truth = join(polyline(line([0, 0, 1.0], [0.5, 0, 1.0]), 0.005))
    t = {}
    GraphSkeletonizer().run(sample_visible(truth, seed=1), timings=t)
    assert {"voxel_downsample", "axis_nodes", "radius_graph", "spanning_forest", "close_cycles", "remove_barbs",
            "topology", "assign_points", "fit_lines", "estimate_radii"} <= set(t)


@pytest.mark.parametrize("seed", [2, 3])
def test_a_4_cm_lateral_keeps_its_junction_where_the_papers_30_mm_barbs_cut_it(seed):
    # a 3 mm lateral standing 4 cm off a 5 mm cane: its MST leaf chain is 25-30 mm long
    main = polyline(line([0, 0, 1.0], [0.6, 0, 1.0], 61), 0.005)
    lateral = polyline(line([0.3, 0, 1.0], [0.3, 0, 1.04], 8), 0.003)
    pts = sample_visible(join(main, lateral), seed=seed, noise_m=0.001)
    ours = GraphSkeletonizer().run(pts)
    paper_barbs = GraphSkeletonizer(barb_length_m=0.03, barb_noise=0).run(pts)
    assert (degrees(ours) >= 3).sum() == 1
    assert abs(ours.nodes[:, 2].max() - 1.04) < 0.006
    assert (degrees(paper_barbs) >= 3).sum() == 0
    assert paper_barbs.nodes[:, 2].max() < 1.01


def test_a_noisy_cloud_is_skeletonized_again_with_the_longer_barbs_its_noise_calls_for():
    truth = vine_skeleton(0)

    def same(a: Skeleton, b: Skeleton) -> bool:
        return a.nodes.shape == b.nodes.shape and np.allclose(a.nodes, b.nodes) \
            and np.array_equal(a.edges, b.edges) and np.allclose(a.radius, b.radius)

    # 1 mm: σ ≈ 1 mm, 11σ under the 20 mm barbs: one pass, as without the step
    calm = sample_visible(truth, seed=0, noise_m=0.001)
    assert same(GraphSkeletonizer().run(calm), GraphSkeletonizer(barb_noise=0).run(calm))
    # 4 mm: 11σ over the 30 mm cap: the second pass is the one with 30 mm barbs
    noisy = sample_visible(truth, seed=0, noise_m=0.004)
    ours = GraphSkeletonizer().run(noisy)
    assert same(ours, GraphSkeletonizer(barb_length_m=0.03, barb_noise=0).run(noisy))
    assert not same(ours, GraphSkeletonizer(barb_noise=0).run(noisy))


def test_parameters_round_trip_and_are_what_the_skeleton_records():
    from sklearn.base import clone

    p = GraphSkeletonizer(voxel_m=0.012, close_cycles=False)
    params = p.get_params()
    assert params["voxel_m"] == 0.012 and params["close_cycles"] is False
    assert GraphSkeletonizer(**params).get_params() == params
    q = clone(p)
    assert q is not p and q.get_params() == params
    assert p.set_params(voxel_m=0.02) is p and p.voxel_m == 0.02
    truth = join(polyline(line([0, 0, 1.0], [0.5, 0, 1.0]), 0.005))
    sk = GraphSkeletonizer().run(sample_visible(truth, seed=1))
    # the keys, values and order a skeleton file records (axis_radius_m, debias and
    # axis_noise_rms came with the thick-wood and noise steps; files written before them
    # lack those keys)
    assert list(sk.params.items()) == [
        ("method", "graph"), ("voxel_m", 0.015), ("neighbour_radius_m", 0.035),
        ("barb_length_m", 0.02), ("barb_noise", 11.0), ("barb_max_m", 0.03),
        ("loop_length_m", 0.22), ("segment_m", 0.06),
        ("min_cluster_points", 8), ("min_cluster_m", 0.04), ("close_cycles", True),
        ("loop_angle_deg", 45.0), ("axis_radius_m", 0.05), ("axis_noise_rms", 2.0),
        ("smooth_iterations", 0), ("prune_redundant", True), ("fit", "joint"),
        ("radius_prior_m", 0.005), ("prior_factor", 0.05), ("smooth_factor", 0.1),
        ("debias", True), ("radius_step_m", 0.00015), ("radius_huber", 1.0), ("radius_min_m", 0.001), ("radius_max_m", 0.06), ("assign_m", 0.03),
        ("fit_points_per_segment", 48), ("fit_iterations", 5), ("huber_m", 0.002), ("bridge_m", 0.06), ("seed", 0)]


# ---- accuracy against the true skeleton ---------------------------------------------------
@pytest.mark.parametrize("close", [True, False])
def test_accuracy_on_a_synthetic_vine(close):
    truth = vine_skeleton(0)
    pts = sample_visible(truth, seed=0, noise_m=0.001)
    sk = GraphSkeletonizer(close_cycles=close).run(pts)
    m = compare(sk, observed(truth, pts))
    assert m["f1"] >= 0.95
    assert m["median_radius_error_m"] <= 0.0005
    assert m["pred_clusters"] <= 2 * m["true_clusters"]


@pytest.mark.slow
@pytest.mark.parametrize("close", [True, False])
def test_accuracy_on_five_synthetic_vines(close):
    f1, rerr = [], []
    for seed in range(5):
        truth = vine_skeleton(seed)
        pts = sample_visible(truth, seed=seed, noise_m=0.001)
        m = compare(GraphSkeletonizer(close_cycles=close).run(pts), observed(truth, pts))
        assert m["pred_clusters"] <= 2 * m["true_clusters"]
        f1.append(m["f1"])
        rerr.append(m["median_radius_error_m"])
    assert np.mean(f1) >= 0.95 and min(f1) >= 0.93
    assert np.median(rerr) <= 0.0005


# ---- bad input --------------------------------------------------------------------------------
@pytest.mark.parametrize("pts", [np.zeros((0, 3)), np.array([[0.1, 0.2, 0.3]]),
                                 np.tile([[0.1, 0.2, 0.3]], (500, 1))],
                         ids=["empty", "one-point", "identical"])
def test_degenerate_clouds_give_an_empty_skeleton(pts):
    with pytest.warns(RuntimeWarning, match="no skeleton"):
        sk = GraphSkeletonizer().run(pts)
    assert len(sk.edges) == 0 and sk.n_clusters == 0


def test_non_finite_rows_are_dropped_with_a_warning():
    truth = join(polyline(line([0, 0, 1.0], [0.5, 0, 1.0]), 0.005))
    pts = sample_visible(truth, seed=1).astype(np.float64)
    bad = pts.copy()
    bad[::50] = np.nan
    bad[1::97, 2] = np.inf
    with pytest.warns(RuntimeWarning, match="NaN/inf"):
        sk = GraphSkeletonizer().run(bad)
    assert sk.n_clusters == 1 and abs(sk.length_m - 0.5) < 0.02


def test_millimetre_cloud_warns_about_scale():
    truth = join(polyline(line([0, 0, 1.0], [0.5, 0, 1.0]), 0.005))
    pts = sample_visible(truth, seed=1) * 1000.0
    with pytest.warns(ScaleWarning, match="millimetres"):
        # in millimetres every voxel holds one point and no cluster survives
        with pytest.warns(RuntimeWarning, match="no skeleton"):
            GraphSkeletonizer().run(pts)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        GraphSkeletonizer().run(pts / 1000.0)  # metres: no warning


def test_wrong_shape_and_bad_parameters_raise_vine_error():
    from vinedata.errors import VineError

    with pytest.raises(VineError, match="shape"):
        GraphSkeletonizer().run(np.zeros((10, 2)))
    pts = np.random.default_rng(0).random((50, 3))
    # scikit-learn's convention: __init__ only stores; values are checked when work starts
    with pytest.raises(VineError, match="fit"):
        GraphSkeletonizer(fit="cubic").run(pts)
    with pytest.raises(VineError, match="voxel_m"):
        GraphSkeletonizer(voxel_m=0).run(pts)
    with pytest.raises(VineError, match="neighbour_radius_m"):
        GraphSkeletonizer().set_params(neighbour_radius_m="wide").run(pts)


@pytest.mark.slow
def test_ten_million_points_stay_memory_bounded(tmp_path):
    import subprocess
    import sys

    from skeleton.tubes import row_skeleton

    path = tmp_path / "10M.npy"
    np.save(path, sample_visible(row_skeleton(4), density_per_m2=8.5e6, seed=0))
    code = (
        "import numpy as np, sys, time\n"
        # VmHWM, not ru_maxrss: Linux carries ru_maxrss over exec from the parent
        "hwm = lambda: int([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1])\n"
        "from skeleton.graph import GraphSkeletonizer\n"
        "pts = np.load(sys.argv[1])\n"
        "base = hwm()\n"
        "t = time.perf_counter(); sk = GraphSkeletonizer().run(pts)\n"
        "print(len(pts), hwm(), base,\n"
        "      sk.n_clusters, time.perf_counter() - t)\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                         text=True, check=True)
    n, peak_kb, base_kb, clusters, sec = out.stdout.split()
    print(f"10M: {n} points, peak RSS {int(peak_kb) / 1024:.0f} MB "
          f"({(int(peak_kb) - int(base_kb)) / 1024:.0f} MB above the loaded cloud), {float(sec):.1f} s")
    assert int(n) > 9_000_000 and int(clusters) == 4
    # the cloud is 120 MB of float32; the working set stays a small multiple of it
    assert (int(peak_kb) - int(base_kb)) / 1024 < 1500, out.stdout
