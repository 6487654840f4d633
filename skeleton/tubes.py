"""Clouds of tubes with known skeletons, as stereo sees them: only the camera-facing half.

Used by the skeleton tests and benchmarks. `vine_skeleton` draws a vine (trunk, a
cordon along the row, canes rising and draping over each other); `sample_visible`
samples points on the half of every tube surface that faces a camera looking along +y
(world y runs from the robot towards the vine), with Gaussian noise.
"""

from __future__ import annotations

import numpy as np

from skeleton.model import Skeleton


def polyline(points, radius) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes, consecutive edges and per-edge radii of one polyline."""
    p = np.asarray(points, float)
    e = np.stack([np.arange(len(p) - 1), np.arange(1, len(p))], 1)
    r = np.broadcast_to(np.asarray(radius, float), (len(e),)).copy()
    return p, e, r


def join(*parts) -> Skeleton:
    """One skeleton from several (nodes, edges, radius) parts; equal nodes are merged."""
    nodes, edges, radius, off = [], [], [], 0
    for p, e, r in parts:
        nodes.append(p)
        edges.append(e + off)
        radius.append(r)
        off += len(p)
    nodes = np.concatenate(nodes)
    # parts that start on another part's node share it (a cane on the cordon)
    _, first, inv = np.unique(np.round(nodes, 9), axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    new = rank[inv.ravel()]
    uniq = nodes[first[order]]
    return Skeleton.from_graph(uniq, new[np.concatenate(edges)], np.concatenate(radius))


def sample_visible(sk: Skeleton, density_per_m2: float = 2.0e5, noise_m: float = 0.0005,
                   view=(0.0, 1.0, 0.0), seed: int = 0) -> np.ndarray:
    """Points on the camera-facing half of every tube of `sk`, with Gaussian noise."""
    rng = np.random.default_rng(seed)
    view = np.asarray(view, float) / np.linalg.norm(view)
    a, b = sk.nodes[sk.edges[:, 0]], sk.nodes[sk.edges[:, 1]]
    L = np.linalg.norm(b - a, axis=1)
    r = sk.radius
    n = rng.poisson(density_per_m2 * L * np.pi * r)  # half the lateral surface
    sid = np.repeat(np.arange(len(L)), n)
    t = rng.random(len(sid))
    u = (b - a) / np.maximum(L, 1e-12)[:, None]
    # the visible half-circle around each axis: normals that face the camera
    e1 = view - (u @ view)[:, None] * u
    bad = np.linalg.norm(e1, axis=1) < 1e-6  # a tube along the view direction
    e1[bad] = np.cross(u[bad], [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(u, e1)
    th = rng.uniform(np.pi / 2, 3 * np.pi / 2, len(sid))  # cos θ < 0: facing −view
    normal = np.cos(th)[:, None] * e1[sid] + np.sin(th)[:, None] * e2[sid]
    pts = a[sid] + t[:, None] * (b - a)[sid] + r[sid, None] * normal
    pts += rng.normal(0.0, noise_m, pts.shape)
    # a tube hidden inside a thicker one (a cane's base inside the cordon) shows nothing
    return _outside_thicker(pts, sid, sk)


def cut_gaps(points: np.ndarray, fraction: float = 0.05, length_m=(0.02, 0.06), seed: int = 0
             ) -> np.ndarray:
    """The cloud with gaps, as occlusion and stereo dropouts leave them: balls of diameter
    drawn from `length_m` around random cloud points are emptied until `fraction` of the
    points is gone."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points)
    if fraction <= 0 or len(pts) == 0:
        return pts
    rng = np.random.default_rng(seed)
    tree = cKDTree(pts)
    keep = np.ones(len(pts), bool)
    while (~keep).mean() < fraction:
        keep[tree.query_ball_point(pts[rng.integers(len(pts))], rng.uniform(*length_m) / 2)] = False
    return pts[keep]


def _outside_thicker(pts, sid, sk: Skeleton) -> np.ndarray:
    from scipy.spatial import cKDTree

    thick = sk.radius > 0.012
    if not thick.any():
        return pts.astype(np.float32)
    a, b = sk.nodes[sk.edges[thick, 0]], sk.nodes[sk.edges[thick, 1]]
    samples = np.concatenate([a + (b - a) * f for f in np.linspace(0, 1, 6)])
    rad = np.tile(sk.radius[thick], 6)
    d, j = cKDTree(samples).query(pts)
    inside = (d < rad[j] - 0.001) & ~thick[sid]
    return pts[~inside].astype(np.float32)


def cane_curve(start, direction, length, rng, step=0.02, bend=0.12):
    """A smoothly bending cane: a random walk of the direction, mostly upward."""
    n = max(2, int(length / step) + 1)
    pts = [np.asarray(start, float)]
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    for _ in range(n - 1):
        d = d + rng.normal(0, bend, 3) * np.array([1, 0.5, 1])
        d /= np.linalg.norm(d)
        pts.append(pts[-1] + step * d)
    return np.asarray(pts)


def vine_skeleton(seed: int = 0, n_canes: int = 14, x0: float = 0.0,
                  cordon_radius: float = 0.018, cane_radius=(0.003, 0.006)) -> Skeleton:
    """A vine: trunk, a two-armed cordon along x and canes rising from the cordon."""
    rng = np.random.default_rng(seed)
    z_c = 1.0
    trunk = polyline(np.stack([np.full(11, x0), np.zeros(11), np.linspace(0.3, z_c, 11)], 1),
                     0.022)
    xs = np.linspace(-0.9, 0.9, 37) + x0
    cordon_nodes = np.stack([xs, 0.01 * np.sin(3 * xs), np.full(len(xs), z_c)], 1)
    mid = np.argmin(np.abs(xs - x0))
    cordon_nodes[mid] = trunk[0][-1]
    cordon = polyline(cordon_nodes, cordon_radius)
    parts = [trunk, cordon]
    picks = rng.choice(np.r_[2:mid - 1, mid + 2:len(xs) - 2], n_canes, replace=False)
    for i in picks:
        direction = np.array([rng.normal(0, 0.6), rng.normal(0, 0.15), 1.0])
        length = rng.uniform(0.5, 1.1)
        c = cane_curve(cordon_nodes[i], direction, length, rng)
        parts.append(polyline(c, rng.uniform(*cane_radius)))
    return join(*parts)


def drooping_vine_skeleton(seed: int = 0, n_canes: int = 10, tip_z: float = 0.15,
                           trunk_radius: float = 0.022, cane_radius: float = 0.004) -> Skeleton:
    """A vine whose canes rise, arch over and hang down past the trunk's base (at z 0.3).

    The trunk (z 0.3-1.0), a cordon along x at 1 m, and `n_canes` canes that climb 0.15-0.3
    m from the cordon, arch over sideways and hang straight down to `tip_z`: the lowest
    points of the cloud are cane tips, as on a pruning-season vine.
    """
    rng = np.random.default_rng(seed)
    z_c = 1.0
    trunk = polyline(np.stack([np.zeros(11), np.zeros(11), np.linspace(0.3, z_c, 11)], 1),
                     trunk_radius)
    xs = np.linspace(-0.9, 0.9, 37)
    cordon_nodes = np.stack([xs, np.zeros(len(xs)), np.full(len(xs), z_c)], 1)
    mid = len(xs) // 2
    parts = [trunk, polyline(cordon_nodes, 0.018)]
    picks = rng.choice(np.r_[3:mid - 2, mid + 3:len(xs) - 3], n_canes, replace=False)
    for i in picks:
        x0 = xs[i]
        rise = rng.uniform(0.15, 0.3)
        arch = rng.uniform(0.08, 0.15) * np.sign(x0)  # arching away from the trunk
        y = rng.uniform(-0.05, 0.05)
        t = np.linspace(0, np.pi, 13)[1:]
        up = np.stack([np.full(6, x0), np.linspace(0, y, 6), z_c + np.linspace(0, rise, 6)], 1)
        over = np.stack([x0 + arch * (1 - np.cos(t)) / 2, np.full(len(t), y),
                         z_c + rise + 0.05 * np.sin(t)], 1)
        down = np.stack([np.full(12, x0 + arch), np.full(12, y),
                         np.linspace(z_c + rise - 0.05, tip_z, 13)[1:]], 1)
        parts.append(polyline(np.concatenate([up, over, down]), cane_radius))
    return join(*parts)


def row_skeleton(n_vines: int, seed: int = 0, spacing: float = 2.2) -> Skeleton:
    """Several vines along the row, `spacing` metres apart."""
    parts = []
    for v in range(n_vines):
        sk = vine_skeleton(seed + v, x0=v * spacing)
        parts.append((sk.nodes, sk.edges, sk.radius))
    return join(*parts)
