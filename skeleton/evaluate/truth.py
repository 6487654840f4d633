"""Skeleton accuracy against a true skeleton (synthetic scans): what the paper could not measure.

Both skeletons are sampled densely along their segments (each sample keeps its segment's
radius). Then:
- precision / recall / F1 within a fixed tolerance (1 cm): a predicted sample is correct
  when a true sample lies within the tolerance; a true sample is recovered when a predicted
  sample does;
- the radius-relative curve (as Smart-Tree, Dobbs et al. 2023, reports): the same F1 with
  the tolerance a fraction t in [0, 1] of the local true radius, and its area under the
  curve (mean F1 over t);
- median radius error: |r_pred - r_true| over true samples recovered within the tolerance;
- junction recall: true junctions (degree >= 3) with a predicted junction within 3 cm, and
  junction precision, the other way round (spurious forks and filaments lower it);
- signed radius bias per true class (cane, cordon incl. trunk): median over recovered true
  samples of (largest predicted radius within the tolerance) - r_true, i.e. how much wider
  the rendered model is than the wood (AdTree's allometry shows here);
- the scan's registration offset and the F1 without it (`rigid_offset`, an oracle
  alignment, a diagnostic only): the rigid motion that best lays the predicted samples on
  the true ones, how far it moves them (mean, mm), and F1 after it. A scan's cameras are
  placed by its stored poses, whose calibration error no data in the scan reveals (on
  synthetic scans 4 mm and 0.3° per stereo pair: a few millimetres and a few tenths of a
  degree for the fused cloud); F1 at 1 cm counts that error, the aligned F1 shows the
  skeleton's shape alone.

Stereo sees only part of a vine (and parts of its neighbours), so every metric is taken
against the *observable* truth: true edges with cloud points within their radius plus a
margin (`skeleton.evaluate.samples.observed`); visible canes of neighbour vines are part of it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from skeleton.evaluate.samples import compare, f1_score, match_samples, observed, sample_skeleton
from skeleton.model import Skeleton

__all__ = ["truth_to_skeleton", "precision_recall", "radius_relative_curve", "graph_junctions",
           "true_junctions", "junction_hits", "junction_matches", "junction_recall", "junction_precision",
           "radius_bias_by_class", "rigid_offset", "apply_rigid", "GTMetrics",
           "ground_truth_metrics"]


def truth_to_skeleton(truth: dict[str, np.ndarray]) -> Skeleton:
    """A true skeleton (dataset `truth/skeleton` arrays) as a Skeleton."""
    return Skeleton.from_graph(truth["nodes"], truth["edges"], truth["radius"],
                               {"method": "truth"})


def precision_recall(pred_pts, truth_pts, tol_m, recall_mask=None) -> tuple[float, float, float]:
    """Precision, recall, F1 of samples within a tolerance (metres, scalar or per true sample)."""
    precision, recall, _, _ = match_samples(pred_pts, truth_pts, tol_m, recall_mask)
    return precision, recall, f1_score(precision, recall) if np.isfinite(recall) else float("nan")


def radius_relative_curve(pred_pts, truth_pts, truth_r, recall_mask=None,
                          thresholds=np.linspace(0.0, 1.0, 21)) -> tuple[np.ndarray, np.ndarray, float]:
    """F1 at tolerance t x (true radius) for each t; and the area under that curve."""
    thresholds = np.asarray(thresholds, float)
    f1 = np.array([precision_recall(pred_pts, truth_pts, t * truth_r, recall_mask)[2]
                   for t in thresholds])
    f1 = np.nan_to_num(f1)
    span = thresholds[-1] - thresholds[0]
    auc = float(np.trapezoid(f1, thresholds) / span) if span > 0 else float(f1.mean())
    return thresholds, f1, auc


def true_junctions(truth: Skeleton, points: np.ndarray, margin_m: float = 0.01) -> np.ndarray:
    """The junctions (degree >= 3 nodes) of the part of a true skeleton the cloud shows
    (`observed`), as `ground_truth_metrics` scores them."""
    return graph_junctions(observed(truth, points, margin_m))


def graph_junctions(skel: Skeleton) -> np.ndarray:
    """The nodes of degree >= 3 of a skeleton graph (k, 3)."""
    if len(skel.edges) == 0:
        return np.zeros((0, 3))
    deg = np.bincount(skel.edges.reshape(-1), minlength=len(skel.nodes))
    return skel.nodes[deg >= 3]


def junction_hits(pred_pts: np.ndarray, true_pts: np.ndarray, tol_m: float = 0.03
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per predicted junction, whether a true one lies within tol_m; per true junction,
    whether a predicted one does (bool arrays), for points (k, 3)."""
    pred_pts = np.asarray(pred_pts, np.float64).reshape(-1, 3)
    true_pts = np.asarray(true_pts, np.float64).reshape(-1, 3)
    if len(pred_pts) == 0 or len(true_pts) == 0:
        return np.zeros(len(pred_pts), bool), np.zeros(len(true_pts), bool)
    dp, _ = cKDTree(true_pts).query(pred_pts, k=1)
    dt, _ = cKDTree(pred_pts).query(true_pts, k=1)
    return dp <= tol_m, dt <= tol_m


def junction_matches(pred_pts: np.ndarray, true_pts: np.ndarray, tol_m: float = 0.03
                     ) -> tuple[int, int]:
    """(predicted junctions with a true one within tol_m, true junctions with a predicted one
    within tol_m): the counts behind junction precision and recall, for points (k, 3)."""
    pred_hit, true_hit = junction_hits(pred_pts, true_pts, tol_m)
    return int(pred_hit.sum()), int(true_hit.sum())


def junction_recall(pred: Skeleton, truth: Skeleton, tol_m: float = 0.03,
                    truth_mask_fn=None) -> tuple[float, int]:
    """Fraction of (observable) true junctions with a predicted junction within tol_m."""
    tj = graph_junctions(truth)
    if truth_mask_fn is not None and len(tj):
        tj = tj[truth_mask_fn(tj)]
    if len(tj) == 0:
        return float("nan"), 0
    return junction_matches(graph_junctions(pred), tj, tol_m)[1] / len(tj), len(tj)


def junction_precision(pred: Skeleton, truth: Skeleton, tol_m: float = 0.03) -> float:
    """Fraction of predicted junctions with a true junction within tol_m (spurious forks)."""
    pj = graph_junctions(pred)
    if len(pj) == 0:
        return float("nan")
    return junction_matches(pj, graph_junctions(truth), tol_m)[0] / len(pj)


def radius_bias_by_class(pred: Skeleton, truth: Skeleton, edge_class: np.ndarray,
                         tol_m: float = 0.01, step_m: float = 0.002) -> dict[int, float]:
    """Median over true samples of (largest predicted radius within tol) - r_true, per class.

    The largest radius nearby is what the rendered model shows there, so a thick cylinder
    laid over the wood counts even when hair-thin filaments run beside it.
    """
    if len(pred.edges) == 0 or len(truth.edges) == 0:
        return {}
    labelled = Skeleton(truth.nodes, truth.edges, truth.radius,
                        np.asarray(edge_class, np.int64), truth.params)
    # sample_skeleton reports each sample's `cluster` field; here it carries the class.
    tp, tr, tc = sample_skeleton(labelled, step_m)
    pp, pr, _ = sample_skeleton(pred, step_m)
    near = cKDTree(pp).query_ball_point(tp, tol_m)
    has = np.array([len(n) > 0 for n in near])
    rmax = np.array([pr[n].max() if n else np.nan for n in near])
    out = {}
    for c in np.unique(tc):
        sel = has & (tc == c)
        out[int(c)] = float(np.median(rmax[sel] - tr[sel])) if sel.any() else float("nan")
    return out


def rigid_offset(pred_pts: np.ndarray, true_pts: np.ndarray, max_pair_m: float = 0.03,
                 iterations: int = 10, max_points: int = 20000, seed: int = 0) -> np.ndarray:
    """The rigid motion (4, 4) that best lays `pred_pts` on `true_pts`: point-to-point ICP
    (nearest true sample, pairs within `max_pair_m`, Kabsch per step) from the identity.
    Identity when fewer than 10 pairs are found."""
    pred_pts, true_pts = np.asarray(pred_pts, float), np.asarray(true_pts, float)
    G = np.eye(4)
    if len(pred_pts) < 10 or len(true_pts) < 10:
        return G
    if len(pred_pts) > max_points:
        pred_pts = pred_pts[np.random.default_rng(seed).choice(len(pred_pts), max_points, replace=False)]
    tree = cKDTree(true_pts)
    x = pred_pts
    for _ in range(iterations):
        d, j = tree.query(x, distance_upper_bound=max_pair_m)
        ok = np.isfinite(d)
        if ok.sum() < 10:
            break
        a, b = x[ok], true_pts[j[ok]]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        R = Vt.T @ D @ U.T
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = R, cb - R @ ca
        G = step @ G
        x = x @ R.T + step[:3, 3]
    return G


def apply_rigid(G: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (N, 3) moved by the rigid motion G (4, 4)."""
    return np.asarray(pts, float) @ G[:3, :3].T + G[:3, 3]


@dataclass
class GTMetrics:
    precision: float
    recall: float
    f1: float
    radius_auc: float
    median_radius_error_mm: float
    junction_recall: float
    junction_precision: float
    n_true_junctions: int
    true_clusters: int
    true_length_m: float
    radius_bias_cane_mm: float = float("nan")
    radius_bias_cordon_mm: float = float("nan")
    # the registration diagnostic (oracle alignment, `rigid_offset`): F1 after the best
    # rigid motion of the prediction onto the truth, and how far it moved the samples
    f1_aligned: float = float("nan")
    registration_offset_mm: float = float("nan")
    # against the truth the cameras see (`skeleton.evaluate.visible`), not the skeleton's own
    # cloud: what the whole path from images loses counts as missed
    precision_visible: float = float("nan")
    recall_visible: float = float("nan")
    f1_visible: float = float("nan")
    true_length_visible_m: float = float("nan")

    def as_dict(self) -> dict:
        return asdict(self)


def ground_truth_metrics(pred: Skeleton, truth: Skeleton, cloud: np.ndarray | None = None,
                         tol_m: float = 0.01, step_m: float = 0.002, support_m: float = 0.01,
                         junction_tol_m: float = 0.03,
                         edge_class: np.ndarray | None = None,
                         visible: Skeleton | None = None) -> GTMetrics:
    """All ground-truth metrics of one predicted skeleton against the observable truth.

    Precision/recall/F1 within `tol_m` and the median radius error are
    `skeleton.evaluate.samples.compare` (the same numbers the graph method's tests assert), on the
    truth restricted by `skeleton.evaluate.samples.observed` to edges the cloud shows;
    `visible` (`skeleton.evaluate.visible.camera_visible`: the truth the images see) adds
    the `*_visible` precision, recall and F1 against it.
    """
    seen = observed(truth, cloud, margin_m=support_m) if cloud is not None else truth
    base = compare(pred, seen, tol_m=tol_m, step_m=step_m)
    pp = sample_skeleton(pred, step_m)[0]
    tp, tr, _ = sample_skeleton(seen, step_m)
    _, _, auc = radius_relative_curve(pp, tp, tr)
    jr, nj = junction_recall(pred, seen, junction_tol_m)
    rad = base["median_radius_error_m"]
    aligned = {}
    if len(pp) and len(tp):
        G = rigid_offset(pp, tp)
        moved = replace(pred, nodes=apply_rigid(G, pred.nodes))  # the same graph, moved
        aligned = {"f1_aligned": compare(moved, seen, tol_m=tol_m, step_m=step_m)["f1"],
                   "registration_offset_mm": float(np.linalg.norm(apply_rigid(G, pp) - pp,
                                                                  axis=1).mean() * 1000)}
    bias = {}
    if edge_class is not None:
        from vinedata.format import CANE, CORDON

        b = radius_bias_by_class(pred, truth, edge_class, tol_m, step_m)
        bias = {"radius_bias_cane_mm": b.get(CANE, float("nan")) * 1000,
                "radius_bias_cordon_mm": b.get(CORDON, float("nan")) * 1000}
    vis = {}
    if visible is not None:
        v = compare(pred, visible, tol_m=tol_m, step_m=step_m)
        vis = {"precision_visible": v["precision"], "recall_visible": v["recall"],
               "f1_visible": v["f1"], "true_length_visible_m": visible.length_m}
    return GTMetrics(precision=base["precision"], recall=base["recall"], f1=base["f1"],
                     radius_auc=auc,
                     median_radius_error_mm=rad * 1000 if np.isfinite(rad) else float("nan"),
                     junction_recall=jr,
                     junction_precision=junction_precision(pred, seen, junction_tol_m),
                     n_true_junctions=nj, true_clusters=seen.n_clusters,
                     true_length_m=seen.length_m, **bias, **aligned, **vis)
