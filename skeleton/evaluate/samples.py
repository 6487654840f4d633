"""Skeletons against a true skeleton: precision/recall/F1 of samples within 1 cm, radius
error and cluster counts.

Both skeletons are sampled every `step_m` along their segments. A predicted sample is a
true positive for precision when a true sample lies within `tol_m`; a true sample is
recalled when a predicted sample lies within `tol_m`. The radius error is taken over the
matched predicted samples against the radius of their nearest true sample.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from skeleton.model import Skeleton


def sample_skeleton(sk: Skeleton, step_m: float = 0.002) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points every `step_m` along each segment, with their edge's radius and cluster."""
    if len(sk.edges) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
    a, b = sk.nodes[sk.edges[:, 0]], sk.nodes[sk.edges[:, 1]]
    L = np.linalg.norm(b - a, axis=1)
    n = np.maximum(1, np.ceil(L / step_m).astype(np.int64))
    sid = np.repeat(np.arange(len(L)), n)
    # midpoints of n equal pieces: each sample stands for step_m of length
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 0.5) / n[sid]
    return a[sid] + t[:, None] * (b - a)[sid], sk.radius[sid], sk.cluster[sid]


def observed(truth: Skeleton, points: np.ndarray, margin_m: float = 0.01,
             step_m: float = 0.002) -> Skeleton:
    """The part of a true skeleton the cloud shows: edges with a point within r + margin."""
    if len(truth.edges) == 0 or len(points) == 0:
        return Skeleton.empty(truth.params)
    a, b = truth.nodes[truth.edges[:, 0]], truth.nodes[truth.edges[:, 1]]
    mid = 0.5 * (a + b)
    d, _ = cKDTree(np.asarray(points, np.float64)).query(mid)
    keep = d <= truth.radius + margin_m + 0.5 * np.linalg.norm(b - a, axis=1)
    used, inv = np.unique(truth.edges[keep].ravel(), return_inverse=True)
    return Skeleton.from_graph(truth.nodes[used], inv.reshape(-1, 2), truth.radius[keep],
                               truth.params)


def compare(pred: Skeleton, truth: Skeleton, tol_m: float = 0.01, step_m: float = 0.002) -> dict:
    """Precision, recall, F1 within `tol_m`, radius errors (m) and cluster counts."""
    ps, pr, _ = sample_skeleton(pred, step_m)
    ts, tr, _ = sample_skeleton(truth, step_m)
    out = {"tol_m": tol_m, "pred_length_m": pred.length_m, "true_length_m": truth.length_m,
           "pred_clusters": pred.n_clusters, "true_clusters": truth.n_clusters}
    if len(ps) == 0 or len(ts) == 0:
        out.update(precision=0.0, recall=0.0, f1=0.0, median_radius_error_m=float("nan"),
                   mean_radius_error_m=float("nan"), median_center_error_m=float("nan"))
        return out
    d_p, j = cKDTree(ts).query(ps, distance_upper_bound=tol_m)
    matched = np.isfinite(d_p)
    d_t, _ = cKDTree(ps).query(ts, distance_upper_bound=tol_m)
    precision = float(matched.mean())
    recall = float(np.isfinite(d_t).mean())
    f1 = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    rerr = np.abs(pr[matched] - tr[j[matched]])
    out.update(precision=precision, recall=recall, f1=f1,
               median_radius_error_m=float(np.median(rerr)) if len(rerr) else float("nan"),
               mean_radius_error_m=float(np.mean(rerr)) if len(rerr) else float("nan"),
               median_center_error_m=float(np.median(d_p[matched])) if matched.any() else float("nan"))
    return out


def cycle_rank(sk: Skeleton) -> int:
    """Independent loops of a skeleton graph: edges − nodes used + clusters."""
    if len(sk.edges) == 0:
        return 0
    used = len(np.unique(sk.edges))
    return int(len(sk.edges) - used + sk.n_clusters)
