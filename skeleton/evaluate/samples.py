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

from vinedata.geometry import sample_segments

from skeleton.model import Skeleton


def f1_score(precision: float, recall: float) -> float:
    """The harmonic mean of precision and recall (0 when both are 0)."""
    return 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0


def match_samples(pred_pts, truth_pts, tol_m, recall_mask=None):
    """Precision and recall of samples within a tolerance (metres, scalar or per true sample).

    Returns (precision, recall, nearest, matched): each predicted sample's nearest true
    sample and whether it lies within that sample's tolerance. Recall is over the true
    samples in `recall_mask` (all by default; NaN when it selects none).
    """
    pred_pts, truth_pts = np.asarray(pred_pts, float), np.asarray(truth_pts, float)
    if recall_mask is None:
        recall_mask = np.ones(len(truth_pts), bool)
    if len(pred_pts) == 0 or len(truth_pts) == 0:
        return 0.0, 0.0, np.zeros(len(pred_pts), np.int64), np.zeros(len(pred_pts), bool)
    tol = np.broadcast_to(np.asarray(tol_m, float), (len(truth_pts),))
    d_pt, nearest = cKDTree(truth_pts).query(pred_pts, k=1)
    matched = d_pt <= tol[nearest]
    target = truth_pts[recall_mask]
    if len(target) == 0:
        return float(matched.mean()), float("nan"), nearest, matched
    d_tp, _ = cKDTree(pred_pts).query(target, k=1)
    return float(matched.mean()), float(np.mean(d_tp <= tol[recall_mask])), nearest, matched


def sample_skeleton(sk: Skeleton, step_m: float = 0.002) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points every `step_m` along each segment, with their edge's radius and cluster."""
    if len(sk.edges) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
    # midpoints of equal pieces: each sample stands for the same length of skeleton
    pts, sid = sample_segments(sk.nodes[sk.edges[:, 0]], sk.nodes[sk.edges[:, 1]], step_m,
                               midpoints=True)
    return pts, sk.radius[sid], sk.cluster[sid]


def observed_edges(truth: Skeleton, points: np.ndarray, margin_m: float = 0.01) -> np.ndarray:
    """Edges of a true skeleton the cloud shows: a point within r + margin of the edge's middle
    (plus half its length, so a long edge seen anywhere counts)."""
    if len(truth.edges) == 0 or len(points) == 0:
        return np.zeros(len(truth.edges), bool)
    a, b = truth.nodes[truth.edges[:, 0]], truth.nodes[truth.edges[:, 1]]
    mid = 0.5 * (a + b)
    d, _ = cKDTree(np.asarray(points, np.float64)).query(mid)
    return d <= truth.radius + margin_m + 0.5 * np.linalg.norm(b - a, axis=1)


def observed(truth: Skeleton, points: np.ndarray, margin_m: float = 0.01,
             step_m: float = 0.002) -> Skeleton:
    """The part of a true skeleton the cloud shows: the `observed_edges`."""
    return edge_subset(truth, observed_edges(truth, points, margin_m))


def edge_subset(truth: Skeleton, keep: np.ndarray) -> Skeleton:
    """The skeleton of the flagged edges alone (the nodes they use, renumbered)."""
    if not keep.any():
        return Skeleton.empty(truth.params)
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
    precision, recall, j, matched = match_samples(ps, ts, tol_m)
    rerr = np.abs(pr[matched] - tr[j[matched]])
    centre = np.linalg.norm(ps[matched] - ts[j[matched]], axis=1)
    out.update(precision=precision, recall=recall, f1=f1_score(precision, recall),
               median_radius_error_m=float(np.median(rerr)) if len(rerr) else float("nan"),
               mean_radius_error_m=float(np.mean(rerr)) if len(rerr) else float("nan"),
               median_center_error_m=float(np.median(centre)) if len(centre) else float("nan"))
    return out


def cycle_rank(sk: Skeleton) -> int:
    """Independent loops of a skeleton graph: edges − nodes used + clusters."""
    if len(sk.edges) == 0:
        return 0
    used = len(np.unique(sk.edges))
    return int(len(sk.edges) - used + sk.n_clusters)


__all__ = ["f1_score", "match_samples", "sample_skeleton", "observed_edges", "observed", "edge_subset", "compare", "cycle_rank"]
