"""Property-based tests (hypothesis) of the graph skeletonizer and the skeleton file formats.

The polygon rasteriser's property test is in tests/test_labels.py.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from skeleton.graph import GraphSkeletonizer
from skeleton.model import Skeleton

SETTINGS = settings(max_examples=100, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
P = GraphSkeletonizer()  # defaults: radius clamp [1 mm, 60 mm], clusters >= 8 points and 40 mm


def _run(points: np.ndarray) -> Skeleton:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # empty-skeleton and dropped-point warnings
        return GraphSkeletonizer().run(points)


def check_invariants(sk: Skeleton) -> None:
    """What every skeleton must satisfy, whatever the cloud."""
    n = len(sk.nodes)
    assert sk.nodes.shape == (n, 3) and np.isfinite(sk.nodes).all()
    assert sk.edges.ndim == 2 and sk.edges.shape[1] == 2
    if len(sk.edges):
        assert sk.edges.min() >= 0 and sk.edges.max() < n
        assert (sk.edges[:, 0] != sk.edges[:, 1]).all()
    assert sk.radius.shape == (len(sk.edges),) and sk.cluster.shape == (len(sk.edges),)
    assert np.isfinite(sk.radius).all() and (sk.radius > 0).all()
    assert (sk.radius >= P.radius_min_m - 1e-12).all() and (sk.radius <= P.radius_max_m + 1e-12).all()
    ids = np.unique(sk.cluster)
    assert ids.tolist() == list(range(len(ids))) and sk.n_clusters == len(ids)  # dense 0..k-1
    assert np.isfinite(sk.length_m) and sk.length_m >= 0


scales = st.sampled_from([1e-4, 1e-2, 0.3, 1.0, 30.0, 1e4])
offsets = st.sampled_from([0.0, 1.0, -50.0, 1e5])


@st.composite
def finite_clouds(draw):
    """Arbitrary finite clouds of 0-300 points at extents from 0.1 mm to 10 km."""
    n = draw(st.integers(0, 300))
    unit = draw(arrays(np.float64, (n, 3), elements=st.floats(-1, 1, allow_nan=False, width=32)))
    return unit * draw(scales) + draw(offsets)


@st.composite
def degenerate_clouds(draw):
    """Collinear, coplanar or duplicated points (and mixtures of duplicates)."""
    kind = draw(st.sampled_from(["collinear", "coplanar", "duplicated", "two_points"]))
    n = draw(st.integers(1, 300))
    scale, origin = draw(scales), np.array(draw(st.tuples(offsets, offsets, offsets)))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31)))
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    if kind == "collinear":
        pts = origin + np.outer(rng.uniform(-1, 1, n) * scale, d)
    elif kind == "coplanar":
        e = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        e /= np.linalg.norm(e)
        pts = origin + scale * (np.outer(rng.uniform(-1, 1, n), d) + np.outer(rng.uniform(-1, 1, n), e))
    elif kind == "duplicated":
        pts = np.repeat(origin[None] + rng.normal(size=(1, 3)) * scale, n, axis=0)
    else:
        pts = np.repeat(origin[None] + np.stack([np.zeros(3), d * scale]), n, axis=0)[:n]
    return pts


@SETTINGS
@given(finite_clouds())
def test_no_crash_and_outputs_in_range_on_arbitrary_finite_clouds(points):
    check_invariants(_run(points))


@SETTINGS
@given(degenerate_clouds())
def test_no_crash_and_outputs_in_range_on_degenerate_clouds(points):
    check_invariants(_run(points))


@SETTINGS
@given(st.integers(0, 2 ** 31), st.floats(0.1, 2.0), st.integers(0, 200), offsets)
def test_a_dense_run_always_gives_a_cluster(seed, length_m, n_extra, offset):
    """Exact condition: a straight run of points 5 mm apart (within 1 mm noise) spanning
    `length_m` >= 0.1 m in any direction -- so its voxel nodes (15 mm) are connected within
    r_s = 35 mm, hold >= 8 points and span > 40 mm, passing every drop rule -- yields at least
    one cluster, whatever up to 200 other points (anywhere within 1 m) are added."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    t = np.arange(0.0, length_m, 0.005)
    run = offset + np.outer(t, d) + rng.normal(scale=0.001, size=(len(t), 3))
    extra = offset + rng.uniform(-1, 1, size=(n_extra, 3))
    sk = _run(np.concatenate([run, extra]))
    check_invariants(sk)
    assert sk.n_clusters >= 1
    assert sk.length_m >= 0.5 * length_m  # the run itself is skeletonized, not a fragment


def test_non_finite_points_are_dropped_not_propagated():
    t = np.arange(0.0, 0.5, 0.005)
    run = np.c_[t, np.zeros_like(t), np.zeros_like(t)]
    bad = np.array([[np.nan, 0, 0], [np.inf, 1, 1], [0, -np.inf, 0]])
    sk = _run(np.concatenate([run, bad]))
    check_invariants(sk)
    assert sk.n_clusters == 1 and np.isfinite(sk.nodes).all()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2 ** 31), st.integers(1, 4))
def test_save_load_round_trip(seed, n_runs):
    """A skeleton saved as .npz, .ply or .json loads back with the same graph and values."""
    rng = np.random.default_rng(seed)
    parts = []
    for k in range(n_runs):  # separate runs 0.5 m apart: several clusters
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        t = np.arange(0.0, rng.uniform(0.1, 0.6), 0.005)
        parts.append(np.array([0.5 * k, 0, 0]) + np.outer(t, d))
    sk = _run(np.concatenate(parts))
    assert sk.n_clusters >= 1
    with tempfile.TemporaryDirectory() as d:
        for suffix in (".npz", ".ply", ".json"):
            path = Path(d) / f"s{suffix}"
            sk.save(path)
            back = Skeleton.load(path)
            tol = 1e-6 if suffix == ".ply" else 1e-12  # a .ply may hold float32 coordinates
            np.testing.assert_allclose(back.nodes, sk.nodes, rtol=tol, atol=tol)
            np.testing.assert_array_equal(back.edges, sk.edges)
            np.testing.assert_allclose(back.radius, sk.radius, rtol=tol, atol=tol)
            np.testing.assert_array_equal(back.cluster, sk.cluster)
            assert back.n_clusters == sk.n_clusters


def test_a_cloud_whose_points_all_miss_the_fit_still_gives_a_skeleton():
    """Found by the property test above: 287 points on one spot and a short line of 8 beside
    it. The joint fit then had no point assigned to the segments it fits, its normal
    equations summed nothing (an int 0) and it crashed. Now: a valid skeleton."""
    pts = np.array([[0.3, 0.3, 0.3]] * 287 + [[0.3, 0.0, 0.3]] * 5
                   + [[0.3, -0.01875, 0.3], [0.3, 0.01875, 0.3], [0.3, 0.0375, 0.3]])
    check_invariants(_run(pts))
