"""Get lines along topology and radius estimation (§IV-C2, last step, and §IV-C3).

    split_segments ─ assign_points ─ fit_lines ─ estimate_radii ─ [debias_radii]

Each topological edge becomes segments of about 6 cm whose endpoints (shared at junctions)
are fitted to the cloud jointly; the radii of all segments then come from one linear
least-squares system. All lengths are metres.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csc_matrix, diags
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from vinedata.geometry import sample_segments, segment_distance

from skeleton.graph.paper import Topology

_CHUNK = 1 << 18  # points per block when summing the normal equations


def split_segments(topo: Topology, nodes: np.ndarray, segment_m: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split each topological edge into segments of about the target length.

    Returns endpoints (E, 3), segments (S, 2) into endpoints, and each segment's
    topological edge. Junction/leaf nodes become endpoints shared by all their edges.
    """
    T = len(topo.lengths)
    if T == 0:
        return np.zeros((0, 3)), np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    ends = topo.ends
    n_seg = np.maximum(1, np.rint(topo.lengths / segment_m).astype(np.int64))
    # a self-loop needs 3 segments to stay a loop; parallel edges between the same two
    # junctions (a collapsed loop) need 2 each so they do not become the same segment
    key = np.sort(ends, axis=1)
    _, kinv, kcnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    n_seg = np.where(kcnt[kinv.ravel()] > 1, np.maximum(n_seg, 2), n_seg)
    n_seg = np.where(ends[:, 0] == ends[:, 1], np.maximum(n_seg, 3), n_seg)
    tnodes, tid = np.unique(ends.ravel(), return_inverse=True)
    tid = tid.reshape(-1, 2)
    # arc-length interpolation along all paths at once: each path gets its own stretch
    # of a global arc-length axis, with a gap so that paths do not blend
    pn = topo.path_nodes
    step = np.linalg.norm(np.diff(nodes[pn], axis=0), axis=1)
    brk = topo.path_start[1:-1] - 1
    step[brk] = 1.0 + segment_m  # gap between consecutive paths
    s = np.r_[0, np.cumsum(step)]
    s0 = s[topo.path_start[:-1]]
    n_inner = n_seg - 1
    which = np.repeat(np.arange(T), n_inner)
    k = np.arange(n_inner.sum()) - np.repeat(np.cumsum(n_inner) - n_inner, n_inner) + 1
    q = s0[which] + topo.lengths[which] * k / n_seg[which]
    inner = np.stack([np.interp(q, s, nodes[pn, d]) for d in range(3)], 1)
    endpoints = np.r_[nodes[tnodes], inner]
    inner_id = len(tnodes) + np.arange(len(inner))
    # per path: [start, inner..., end]
    seq_len = n_seg + 1
    off = np.r_[0, np.cumsum(seq_len)]
    seq = np.empty(off[-1], np.int64)
    seq[off[:-1]] = tid[:, 0]
    seq[off[1:] - 1] = tid[:, 1]
    mask = np.ones(off[-1], bool)
    mask[off[:-1]] = False
    mask[off[1:] - 1] = False
    seq[mask] = inner_id
    a = np.ones(off[-1], bool)
    a[off[1:] - 1] = False
    segments = np.stack([seq[a], seq[np.r_[False, a[:-1]]]], 1)
    return endpoints, segments, np.repeat(np.arange(T), n_seg)


def fit_subset(points: np.ndarray, n_segments: int, per_segment: int, seed: int) -> np.ndarray:
    """The cloud the fits use: a random `per_segment` points per segment on average."""
    # a 6 cm line and its radius are fixed to a fraction of a millimetre by a few dozen
    # points, so the fits' cost follows the skeleton's length, not the cloud's density
    n_fit = per_segment * max(n_segments, 1)
    if len(points) <= n_fit:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n_fit, replace=False)]


def assign_points(points: np.ndarray, endpoints: np.ndarray, segments: np.ndarray,
                  max_dist_m: float, step_m: float = 0.004) -> np.ndarray:
    """Associate each point with its nearest segment (−1 beyond `max_dist_m`)."""
    if len(segments) == 0 or len(points) == 0:
        return np.full(len(points), -1, np.int64)
    samples, sid = sample_segments(endpoints[segments[:, 0]], endpoints[segments[:, 1]], step_m)
    # the nearest dense sample is within step/2 of the nearest segment point: close enough
    # to pick the segment, and the fit below uses the exact point-to-segment distance
    d, j = cKDTree(samples).query(points, distance_upper_bound=max_dist_m, workers=-1)
    out = np.full(len(points), -1, np.int64)
    ok = np.isfinite(d)
    out[ok] = sid[j[ok]]
    return out


def point_distances(points: np.ndarray, seg: np.ndarray, endpoints: np.ndarray,
                    segments: np.ndarray) -> np.ndarray:
    """Each point's distance to its assigned segment (0 for unassigned points)."""
    m = seg >= 0
    dist = np.zeros(len(points))
    dist[m] = segment_distance(points[m], endpoints[segments[seg[m], 0]],
                               endpoints[segments[seg[m], 1]])[0]
    return dist


def mean_radii(points: np.ndarray, seg: np.ndarray, endpoints: np.ndarray,
               segments: np.ndarray) -> np.ndarray:
    """Per segment, the mean distance of its points: the radius a line-only fit implies."""
    m = seg >= 0
    dd = segment_distance(points[m], endpoints[segments[seg[m], 0]], endpoints[segments[seg[m], 1]])[0]
    return np.bincount(seg[m], weights=dd, minlength=len(segments)) / np.maximum(
        np.bincount(seg[m], minlength=len(segments)), 1)


def per_segment_subset(seg: np.ndarray, max_per_segment: int | None) -> np.ndarray:
    """Mask of the assigned points a fit uses: at most `max_per_segment` random ones per segment."""
    m = seg >= 0
    if not max_per_segment:
        return m
    # a random `max_per_segment` points per segment fix a 6 cm line and its radius to a
    # fraction of a millimetre; more only cost time
    idx = np.flatnonzero(m)
    key = np.random.default_rng(0).random(len(idx))
    order = np.lexsort((key, seg[idx]))
    ss = seg[idx][order]
    start = np.r_[0, np.flatnonzero(np.diff(ss)) + 1]
    rank = np.arange(len(ss)) - np.repeat(start, np.diff(np.r_[start, len(ss)]))
    m = np.zeros(len(seg), bool)
    m[idx[order][rank < max_per_segment]] = True
    return m


def fit_lines(points: np.ndarray, seg: np.ndarray, endpoints: np.ndarray, segments: np.ndarray,
              joint: bool = True, huber_m: float = 0.002, iterations: int = 8,
              anchor: float = 1e-4, radius_range_m: tuple[float, float] = (0.001, 0.06),
              tol: float = 1e-3, max_per_segment: int | None = 48) -> tuple[np.ndarray, np.ndarray]:
    """Get lines along topology: fit all segment endpoints jointly, shared endpoints shared.

    Minimises Σ ρ(d_k − r_s)² over points k of segment s (joint axis+radius, `joint=True`)
    or Σ ρ(d_k)² (pure point-to-line), ρ Huber, by Levenberg–Marquardt on the sparse
    normal equations. A weak anchor to the starting endpoints (weight `anchor` per point)
    pins what the points leave free (an endpoint's slide along its line).
    Returns endpoints and per-segment radii (the radii are NaN when `joint=False`).
    """
    E, S = len(endpoints), len(segments)
    m = per_segment_subset(seg, max_per_segment)
    p, s = points[m], seg[m]
    ia, ib = segments[s, 0], segments[s, 1]
    n_seg = np.bincount(s, minlength=S).astype(float)
    n_end = np.bincount(segments.ravel(), weights=np.repeat(n_seg, 2), minlength=E)
    wa = np.sqrt(anchor * np.maximum(n_end, 1.0))
    nr = S if joint else 0
    X0 = endpoints.copy()
    X = X0.copy()
    d0 = segment_distance(p, X[ia], X[ib])[0]
    r0 = np.bincount(s, weights=d0, minlength=S) / np.maximum(n_seg, 1)
    lo, hi = radius_range_m
    r = np.clip(np.where(n_seg > 0, r0, lo), lo, hi)
    # a faint radius prior keeps segments with almost no points from running off
    wr = np.sqrt(1e-3 * np.maximum(n_seg, 1.0))
    r_init = r.copy()

    def cost_terms(X, r):
        d, t, c = segment_distance(p, X[ia], X[ib])
        res = d - r[s] if joint else d
        a = np.abs(res)
        rho = np.where(a <= huber_m, 0.5 * res**2, huber_m * (a - 0.5 * huber_m))
        cost = rho.sum() + 0.5 * ((wa[:, None] * (X - X0)) ** 2).sum()
        if joint:
            cost += 0.5 * ((wr * (r - r_init)) ** 2).sum()
        return cost, res, d, t, c

    n_unk = 3 * E + nr
    # Gauss–Newton normal equations assembled per segment: every point of segment s has
    # the same 6 (7 with the radius) unknowns, so JᵀJ is a sum of small dense 7×7 blocks,
    # summed per segment by one sparse product (several times faster than np.add.reduceat
    # and than forming J and JᵀJ as sparse matrices)
    segs, grp = np.unique(s, return_inverse=True)
    group = csc_matrix((np.ones(len(s)), (grp.ravel(), np.arange(len(s)))), shape=(len(segs), len(s)))
    var = np.concatenate([3 * segments[segs, 0][:, None] + np.arange(3),
                          3 * segments[segs, 1][:, None] + np.arange(3)]
                         + ([3 * E + segs[:, None]] if joint else []), axis=1)
    nv = var.shape[1]
    rows_blk = np.repeat(var, nv, axis=1).ravel()
    cols_blk = np.tile(var, (1, nv)).ravel()
    cost, res, d, t, c = cost_terms(X, r)
    mu = 1e-3
    for _ in range(iterations):
        w = np.sqrt(huber_weights(res, huber_m))
        g = (c - p) / np.maximum(d, 1e-12)[:, None]
        q = np.concatenate([(w * (1 - t))[:, None] * g, (w * t)[:, None] * g]
                           + ([-w[:, None]] if joint else []), axis=1)
        # in chunks: the (points, 49) products of a 10M-point row would take a gigabyte
        # (started from zeros: with no point assigned to any segment the sum is empty)
        blk = sum((group[:, i:i + _CHUNK] @ np.einsum("ni,nj->nij", q[i:i + _CHUNK],
                                                       q[i:i + _CHUNK]).reshape(-1, nv * nv)
                   for i in range(0, len(q), _CHUNK)), np.zeros((len(segs), nv * nv)))
        gblk = group @ (q * (w * res)[:, None])
        H = coo_matrix((blk.ravel(), (rows_blk, cols_blk)), shape=(n_unk, n_unk)).tocsr()
        grad = np.bincount(var.ravel(), weights=gblk.ravel(), minlength=n_unk)
        hd = np.r_[np.repeat(wa**2, 3), wr**2 if joint else np.zeros(0)]
        grad = grad + np.r_[(wa[:, None] ** 2 * (X - X0)).ravel(),
                            wr**2 * (r - r_init) if joint else np.zeros(0)]
        H = H + diags(hd)
        converged = False
        while True:
            A = H + diags(mu * H.diagonal() + 1e-12)
            step = spsolve(A.tocsc(), -grad)
            Xn = X + step[: 3 * E].reshape(E, 3)
            rn = np.clip(r + step[3 * E:], lo, hi) if joint else r
            new = cost_terms(Xn, rn)
            if new[0] <= cost:
                X, r = Xn, rn
                converged = cost - new[0] < tol * cost
                cost, res, d, t, c = new
                mu = max(mu / 3, 1e-7)
                break
            mu *= 10
            if mu > 1e4:
                break
        if mu > 1e4 or converged:
            break
    return X, (r if joint else np.full(S, np.nan))


def estimate_radii(dist: np.ndarray, seg: np.ndarray, segments: np.ndarray, n_endpoints: int,
                   prior_m: float = 0.005, prior_factor: float = 1.0, smooth_factor: float = 0.1,
                   radius_range_m: tuple[float, float] = (0.001, 0.06),
                   weights: np.ndarray | None = None, variance: float = 0.0,
                   step_m: float = 0.0) -> np.ndarray:
    """Radius estimation: joint linear least squares of prior, smoothing and point fitting.

    Minimises Σ_k w_k (r_{s_k} − δ_k)² + γ_p Σ_i (r_i − r_prior)² + Σ_{i~j} γ_ij (r_i − r_j)²,
    with γ_p = prior_factor·k, k = points per radius, i~j for segments sharing an endpoint.
    The paper's smoothing is γ_ij = γ_s = smooth_factor·k for every pair. With `step_m` > 0
    (`chain_smoothing`) pairs that meet at a junction (an endpoint of degree 3+: a cane on a
    cordon) are not smoothed, and pairs along a chain get the weight a radius step of
    `step_m` per segment has against the points' noise, max(σ²/step_m², γ_s), σ² =
    `variance`. The system is block-diagonal over clusters, so one sparse solve is the
    per-cluster solves at once. Radii are clamped to `radius_range_m`.
    """
    S = len(segments)
    if S == 0:
        return np.zeros(0)
    m = seg >= 0
    w = np.ones(m.sum()) if weights is None else weights[m]
    s = seg[m]
    n = np.bincount(s, weights=w, minlength=S)
    k = max(n.sum() / S, 1.0)
    gp, gs = prior_factor * k, smooth_factor * k
    # segments sharing an endpoint: pairs within each endpoint's incidence list, weighted by
    # the endpoint (the paper's γ_s everywhere, or `chain_smoothing`'s weights)
    inc_end = segments.ravel()
    inc_seg = np.repeat(np.arange(S), 2)
    M = coo_matrix((np.ones(2 * S), (inc_end, inc_seg)), shape=(n_endpoints, S)).tocsr()
    wend = chain_smoothing(segments, n_endpoints, gs, variance, step_m) if step_m > 0 \
        else np.full(n_endpoints, gs)
    adj = (M.T @ diags(wend) @ M).tocoo()
    off = adj.row != adj.col
    Adj = coo_matrix((adj.data[off], (adj.row[off], adj.col[off])), shape=(S, S)).tocsr()
    L = diags(np.asarray(Adj.sum(axis=1)).ravel()) - Adj
    A = diags(n + gp) + L
    b = np.bincount(s, weights=w * dist[m], minlength=S) + gp * prior_m
    r = spsolve(A.tocsc(), b)
    return np.clip(np.atleast_1d(r), *radius_range_m)


def chain_smoothing(segments: np.ndarray, n_endpoints: int, smooth: float, variance: float,
                    step_m: float) -> np.ndarray:
    """Per endpoint, the smoothing weight between the segments that meet there: along a
    chain (degree 2) the weight of a radius step of `step_m` against noise of `variance`
    (σ²/step², in points), at least `smooth`; none at a junction (degree 3+), where a cane
    meets thicker wood and the radius jumps."""
    deg = np.bincount(segments.ravel(), minlength=n_endpoints)
    return np.where(deg == 2, max(variance / step_m**2, smooth), 0.0)


def noise_variance(dist: np.ndarray, seg: np.ndarray, n_segments: int,
                   radius: np.ndarray | None = None, min_points: int = 10,
                   thick_ratio: float = 2.5, min_thick: int = 5) -> float:
    """The cloud's noise variance across the wood surface (m²): robust spread of point
    distances about their segment's median, the median over segments of `min_points`+.

    Per segment the MAD of the distances (×1.4826: σ for Gaussian noise); segments with
    fewer points give no estimate. On a cane not much thicker than the noise the distances
    fold at the axis and spread less than the noise does, so with `radius` given, and at
    least `min_thick` segments `thick_ratio` × the first estimate's σ thick, those alone
    give the estimate. 0 when no segment has enough points.
    """
    m = seg >= 0
    s, d = seg[m], dist[m]
    n = np.bincount(s, minlength=n_segments)
    if len(s) == 0 or n.max() < min_points:
        return 0.0
    start = np.r_[0, np.cumsum(n)[:-1]]

    def seg_median(v):  # per-segment median: v sorted within segments, segments in order
        vs = v[np.lexsort((v, s))]
        lo = start + (n - 1) // 2
        hi = start + n // 2
        return 0.5 * (vs[np.minimum(lo, len(vs) - 1)] + vs[np.minimum(hi, len(vs) - 1)])

    med = seg_median(d)
    mad = seg_median(np.abs(d - med[s]))
    var = (1.4826 * mad) ** 2
    good = n >= min_points
    first = float(np.median(var[good]))
    if radius is not None:
        thick = good & (radius >= thick_ratio * np.sqrt(first))
        if thick.sum() >= min_thick:
            return float(np.median(var[thick]))
    return first


def huber_weights(residual: np.ndarray, scale_m: float) -> np.ndarray:
    """Per residual, the weight of a Huber loss of scale `scale_m` in iteratively reweighted
    least squares: 1 within the scale, scale/|residual| beyond. `fit_lines` takes their
    square roots on its Jacobian rows; the radii take them on the points (a neighbouring
    cane's points, a mismatched pixel or a cane's fringe count as far as the noise explains
    them)."""
    a = np.abs(residual)
    return np.where(a <= scale_m, 1.0, scale_m / np.maximum(a, 1e-12))


def debias_radii(radius: np.ndarray, variance: float, radius_min_m: float = 0.001) -> np.ndarray:
    """Radii less the bias noise adds: the mean distance of noisy surface points from an axis.

    Noise of variance σ² in the cross-section moves a point of a circle of radius r to a
    mean squared distance r² + 2σ², its mean distance to about √(r² + σ²): a 4.5 mm cane
    under 3 mm noise measures 5.4 mm. The fitted radius r̂ (a mean distance) is mapped back
    to √(r̂² − σ²), never below half of r̂ or `radius_min_m`.
    """
    if variance <= 0:
        return radius
    return np.maximum(np.sqrt(np.maximum(radius**2 - variance, (radius / 2) ** 2)), radius_min_m)
