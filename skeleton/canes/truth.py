"""The cane model against truth (synthetic scans): instances, attribution, lengths, cuts.

True canes come from the dataset's truth skeleton: each woody tube of the generator is a
run of consecutive edges (`vinedata.synth.growth.skeleton_arrays` writes a tube's edges in
order, each starting where the last ended); its one-year cane tubes are the true canes,
and a cane tube whose `cane_id` an earlier tube already has is a lateral of that tube.

- instance precision / recall: a predicted cane matches a true one when at least half of
  its length lies within `tol_m` (1 cm) of it; matches are one to one, the longest overlap first;
  recall is over the observable true canes (at least `min_seen_m` of the cane has cloud
  points around it, `skeleton.evaluate.samples.observed_edges`);
- attribution accuracy: matched canes whose source vine is the true one;
- length error: |L_pred - L_true| / L_true over matched canes, L_true the observed length
  (what a camera can measure), and the same against the full true length; also by kind of
  matched predicted cane: attached to the cordon (the ones a rule cuts), laterals (on a
  parent cane), fragments (neither), with their counts, and the signed median (the bias);
- diameter error: |d_pred - d_true| of the mean and of the base diameter (mm);
- cut-point error: the same rule applied to the true canes; distance between the cut on a
  matched predicted cane and the cut on its true cane, where both have one;
- junction precision / recall of the model's branchings (`VineCanes.branchings`: the
  trunk's top, cane bases on the cordon, lateral bases) against the observed true
  skeleton's junctions, within 3 cm as `skeleton.evaluate.truth` scores a skeleton's
  junctions; pooled over scans from the counts `junction_*_matched`, `n_branchings`,
  `n_true_junctions`; recall also by kind of true junction (`junction_kinds`: a cane's base
  on the cordon or trunk, a lateral's base on its cane, a fork of the old wood).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import spearmanr

from vinedata import format as F
from vinedata.geometry import edge_samples, sample_segments

from skeleton.canes.model import CANE_KINDS, Cane, VineCanes, cane_samples, surface_offset
from skeleton.canes.trace import overlap_counts
from skeleton.evaluate.samples import observed_edges
from skeleton.model import Skeleton

__all__ = ["true_canes", "match_canes", "CaneMetrics", "cane_metrics", "summarize_cane_metrics",
           "score_canes", "rule_metrics", "branching_metrics", "truth_metrics",
           "junction_kinds", "JUNCTION_KINDS"]

JUNCTION_KINDS = ("cordon", "lateral", "old_wood")  # of a true junction


def true_canes(truth: dict[str, np.ndarray], internode_m: float, points: np.ndarray | None = None,
               margin_m: float = 0.01, seen_edges: np.ndarray | None = None
               ) -> tuple[VineCanes, np.ndarray]:
    """The true canes of a truth skeleton as a `VineCanes`, and each cane's observed length (m):
    the length of its edges the cloud `points` shows, or of the edges flagged in `seen_edges`
    (e.g. `skeleton.evaluate.visible.visible_edges`: what the cameras see)."""
    nodes, edges = truth["nodes"], truth["edges"]
    radius = np.asarray(truth["radius"], np.float64)
    seen = np.ones(len(edges), bool)
    if seen_edges is not None:
        seen = np.asarray(seen_edges, bool)
    elif points is not None:
        sk = Skeleton.from_graph(nodes, edges, radius)
        seen = observed_edges(sk, points, margin_m=margin_m)
    # tubes: runs of edges each starting at the previous edge's end, with one cane id
    brk = np.ones(len(edges), bool)
    brk[1:] = (edges[1:, 0] != edges[:-1, 1]) | (truth["cane_id"][1:] != truth["cane_id"][:-1])
    start = np.nonzero(brk)[0]
    stop = np.append(start[1:], len(edges))
    is_cane = (truth["edge_class"] == F.CANE) & (truth["cane_age"] == 1)
    old_wood = truth["edge_class"] == F.CORDON
    wood_pts, wood_e = edge_samples(nodes, edges[old_wood], 0.01)
    wood_r = radius[old_wood][wood_e]
    canes, seen_len, first_of = [], [], {}
    for a, b in zip(start, stop):
        if not is_cane[a]:
            continue
        e = np.arange(a, b)
        poly = nodes[np.concatenate([[edges[a, 0]], edges[e, 1]])]
        cid = int(truth["cane_id"][a])
        parent = first_of.get(cid)
        k = len(canes)
        first_of.setdefault(cid, k)
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        seen_len.append(float(seg[seen[e]].sum()))
        # as the model measures it: the cordon's radius at the base, a lateral's parent's
        offset = (surface_offset(poly[0], *cane_samples(canes[parent]), window_m=0.03)
                  if parent is not None else surface_offset(poly[0], wood_pts, wood_r))
        canes.append(Cane(id=k, parent=parent, attached=True,
                          source_vine=int(truth["vine_offset"][a]), polyline=poly,
                          radius=radius[e], edges=e, internode_m=internode_m,
                          base_offset_m=min(offset, 0.5 * float(seg.sum()))))
    vc = VineCanes(scan_id="truth", canes=canes, cuts=[], cordon_extent_x=(np.nan, np.nan),
                   cordon_z_m=np.nan, trunk_x_m=np.nan)
    return vc, np.asarray(seen_len)


def _samples(c: Cane, step_m: float) -> np.ndarray:
    return sample_segments(c.polyline[:-1], c.polyline[1:], step_m, midpoints=True)[0]


def match_canes(pred: list[Cane], truth: list[Cane], eligible: np.ndarray, tol_m: float = 0.01,
                min_fraction: float = 0.5, step_m: float = 0.005) -> list[tuple[int, int, float]]:
    """One-to-one (pred index, true index, overlap fraction) pairs: ≥ `min_fraction` of the
    predicted cane's length within `tol_m` of the true cane, the longest overlap first."""
    tidx = [i for i in range(len(truth)) if eligible[i]]
    if not pred or not tidx:
        return []
    ts = [_samples(truth[i], step_m) for i in tidx]
    owner = np.concatenate([np.full(len(s), j) for j, s in enumerate(ts)])
    tree = cKDTree(np.concatenate(ts))
    pairs = []
    for p, c in enumerate(pred):
        ps = _samples(c, step_m)
        hit = overlap_counts(tree, owner, ps, tol_m, len(tidx))
        frac = hit / max(len(ps), 1)
        for j in np.nonzero(frac >= min_fraction)[0]:
            # ranked by the length that lies on the true cane: a short piece wholly on it
            # must not take the match from the long one that covers it
            pairs.append((float(hit[j]), float(frac[j]), p, tidx[j]))
    pairs.sort(key=lambda t: -t[0])
    used_p, used_t, out = set(), set(), []
    for _, f, p, t in pairs:
        if p in used_p or t in used_t:
            continue
        used_p.add(p)
        used_t.add(t)
        out.append((p, t, f))
    return out


@dataclass
class CaneMetrics:
    n_pred: int
    n_true: int
    n_matched: int
    precision: float
    recall: float
    f1: float
    attribution_accuracy: float
    median_length_error: float  # relative, against the observed true length
    median_length_error_full: float  # relative, against the full true length
    median_length_error_attached: float  # observed length, canes attached to the cordon
    median_length_error_lateral: float  # observed length, laterals (on a parent cane)
    median_length_error_fragment: float  # observed length, canes neither attached nor laterals
    median_length_bias: float  # signed (L_pred - L_seen) / L_seen, all matched canes
    n_matched_attached: int
    n_matched_lateral: int
    n_matched_fragment: int
    median_diameter_error_mm: float
    median_base_diameter_error_mm: float
    base_diameter_rank_corr: float  # Spearman ρ, measured vs true base diameter, matched canes
    median_base_error_mm: float  # base position, matched canes attached to the cordon
    median_base_offset_error_mm: float  # |base_offset_m| difference, the same canes
    n_cut_pairs: int
    median_cut_error_m: float
    cut_recall: float  # true cuts on matched canes with a predicted cut

    def as_dict(self) -> dict:
        return asdict(self)


def cane_metrics(pred: VineCanes, truth_canes: VineCanes, seen_len: np.ndarray,
                 min_seen_m: float = 0.1, tol_m: float = 0.01, min_pred_m: float = 0.1
                 ) -> CaneMetrics:
    """All cane metrics of one scan (the truth with the same rule applied, for cuts).

    Predicted canes shorter than `min_pred_m` are not scored (they cannot be told from
    skeleton noise by a 1 cm tolerance); true canes count when `min_seen_m` of them is seen.
    """
    P = [c for c in pred.canes if c.length_m >= min_pred_m]
    T = truth_canes.canes
    eligible = seen_len >= min_seen_m
    pairs = match_canes(P, T, eligible, tol_m=tol_m)
    n_p, n_t, n_m = len(P), int(eligible.sum()), len(pairs)
    prec = n_m / n_p if n_p else float("nan")
    rec = n_m / n_t if n_t else float("nan")
    f1 = 2 * prec * rec / (prec + rec) if n_m else 0.0
    nan = float("nan")
    if not pairs:
        # nothing matched: no errors to give (NaN), no matched canes or cut pairs to count (0)
        return CaneMetrics(**{f.name: 0 if f.type == "int" else nan for f in fields(CaneMetrics)}
                           | dict(n_pred=n_p, n_true=n_t, precision=prec, recall=rec, f1=f1))
    attr = np.mean([P[p].source_vine == T[t].source_vine for p, t, _ in pairs])
    signed = np.array([(P[p].length_m - seen_len[t]) / max(seen_len[t], 1e-9) for p, t, _ in pairs])
    len_err = np.abs(signed)
    len_full = [abs(P[p].length_m - T[t].length_m) / T[t].length_m for p, t, _ in pairs]
    kind = np.array([P[p].kind for p, _, _ in pairs])
    by_kind = {k: len_err[kind == k] for k in CANE_KINDS}

    def med_of(v):
        return float(np.median(v)) if len(v) else nan

    rooted = [pairs[i][:2] for i in np.nonzero(kind == "attached")[0]]
    base_err = [float(np.linalg.norm(P[p].base - T[t].base)) * 1e3 for p, t in rooted]
    off_err = [abs(P[p].base_offset_m - T[t].base_offset_m) * 1e3 for p, t in rooted]
    d_err = [abs(P[p].mean_diameter_m - T[t].mean_diameter_m) * 1e3 for p, t, _ in pairs]
    b_err = [abs(P[p].base_diameter_m() - T[t].base_diameter_m()) * 1e3 for p, t, _ in pairs]
    # can the measured diameters rank the canes, as the balanced rule does? (ties: mean ranks)
    bd_p = np.array([P[p].base_diameter_m() for p, _, _ in pairs])
    bd_t = np.array([T[t].base_diameter_m() for _, t, _ in pairs])
    rank_corr = (float(spearmanr(bd_p, bd_t).statistic)
                 if len(pairs) >= 3 and np.ptp(bd_p) > 0 and np.ptp(bd_t) > 0 else nan)
    pcut = {c.cane: c for c in pred.cuts}
    tcut = {c.cane: c for c in truth_canes.cuts}
    P_ids = {p: P[p].id for p, _, _ in pairs}
    cut_err, n_tcut, n_both = [], 0, 0
    for p, t, _ in pairs:
        tc = tcut.get(T[t].id)
        if tc is None:
            continue
        n_tcut += 1
        pc = pcut.get(P_ids[p])
        if pc is not None:
            n_both += 1
            cut_err.append(float(np.linalg.norm(pc.position - tc.position)))
    return CaneMetrics(
        n_p, n_t, n_m, prec, rec, f1, float(attr), float(np.median(len_err)),
        float(np.median(len_full)), med_of(by_kind["attached"]), med_of(by_kind["lateral"]),
        med_of(by_kind["fragment"]), float(np.median(signed)),
        *(int(len(by_kind[k])) for k in CANE_KINDS),
        float(np.median(d_err)), float(np.median(b_err)), rank_corr,
        float(np.median(base_err)) if base_err else nan,
        float(np.median(off_err)) if off_err else nan, n_both, float(np.median(cut_err)) if cut_err else nan,
        n_both / n_tcut if n_tcut else nan)


def summarize_cane_metrics(rows: list[dict]) -> dict:
    """Pooled over scans: instance counts summed, errors as the median of the scan medians."""
    if not rows:
        return {}
    n_p = sum(r["n_pred"] for r in rows)
    n_t = sum(r["n_true"] for r in rows)
    n_m = sum(r["n_matched"] for r in rows)
    p = n_m / n_p if n_p else float("nan")
    r = n_m / n_t if n_t else float("nan")

    def med(k):
        v = np.array([x[k] for x in rows], float)
        return float(np.nanmedian(v)) if np.isfinite(v).any() else float("nan")

    junctions = {}
    if all("n_branchings" in x for x in rows):
        nb, ntj = sum(x["n_branchings"] for x in rows), sum(x["n_true_junctions"] for x in rows)
        junctions = {"n_branchings": nb, "n_true_junctions": ntj,
                     "junction_precision": sum(x["junction_pred_matched"] for x in rows) / nb
                     if nb else float("nan"),
                     "junction_recall": sum(x["junction_true_matched"] for x in rows) / ntj
                     if ntj else float("nan")}
        for k in JUNCTION_KINDS:
            if all(f"n_true_junctions_{k}" in x for x in rows):
                n = sum(x[f"n_true_junctions_{k}"] for x in rows)
                junctions[f"n_true_junctions_{k}"] = n
                junctions[f"junction_recall_{k}"] = (
                    sum(x[f"junction_true_matched_{k}"] for x in rows) / n if n else float("nan"))
    return {"scans": len(rows), "n_pred": n_p, "n_true": n_t, "n_matched": n_m, **junctions,
            "precision": p, "recall": r, "f1": 2 * p * r / (p + r) if n_m else 0.0,
            "attribution_accuracy": float(np.nansum([x["attribution_accuracy"] * x["n_matched"]
                                                     for x in rows]) / max(n_m, 1)),
            **{f"n_matched_{k}": sum(x[f"n_matched_{k}"] for x in rows) for k in CANE_KINDS},
            **{k: med(k) for k in ("median_length_error", "median_length_error_full",
                                    "median_length_error_attached", "median_length_error_lateral",
                                    "median_length_error_fragment", "median_length_bias",
                                    "median_diameter_error_mm", "median_base_diameter_error_mm",
                                    "base_diameter_rank_corr", "median_base_error_mm",
                                    "median_base_offset_error_mm",
                                    "median_cut_error_m", "cut_recall")}}


def score_canes(skel: Skeleton, points: np.ndarray, classes: np.ndarray | None,
                truth: dict[str, np.ndarray], model=None, rule=None,
                pruning_weight_kg: float | None = None, scan_id: str = "",
                truth_rule=None, views=None) -> tuple[dict, VineCanes]:
    """Cane model of one skeleton scored against its truth (the same rule on both sides,
    unless `truth_rule` names another for the true canes; `views`: `CaneModel.run`'s).

    Returns the `CaneMetrics` as a dict (plus the model's seconds) and the cane model.
    """
    import time

    from skeleton.canes.decompose import CaneModel
    from skeleton.canes.rules import SpurRule

    model = model or CaneModel()
    rule = rule or SpurRule()
    t0 = time.perf_counter()
    vc = rule.apply(model.run(skel, points, classes, scan_id=scan_id, views=views),
                    pruning_weight_kg)
    seconds = time.perf_counter() - t0
    from skeleton.evaluate.truth import truth_to_skeleton

    seen = observed_edges(truth_to_skeleton(truth), points)
    return {**truth_metrics(vc, truth, seen, model.internode_m, rule, pruning_weight_kg,
                            truth_rule), "seconds": seconds}, vc


def branching_metrics(vc: VineCanes, truth: dict[str, np.ndarray], points: np.ndarray | None = None,
                      tol_m: float = 0.03, seen_edges: np.ndarray | None = None) -> dict:
    """Junction precision and recall of a cane model's branchings against the junctions of
    the true edges the cloud `points` shows (`observed_edges`), or of those flagged in
    `seen_edges`, with the counts they come from."""
    from skeleton.evaluate.samples import edge_subset
    from skeleton.evaluate.truth import graph_junctions, junction_hits, truth_to_skeleton

    if points is None and seen_edges is None:
        raise ValueError("branching_metrics needs the cloud's points or the seen edges")
    pred = vc.branchings()
    sk = truth_to_skeleton(truth)
    seen = np.asarray(seen_edges, bool) if seen_edges is not None else observed_edges(sk, points)
    tj = graph_junctions(edge_subset(sk, seen))
    pred_hit, true_hit = junction_hits(pred, tj, tol_m)
    n_p, n_t = int(pred_hit.sum()), int(true_hit.sum())
    out = {"n_branchings": len(pred), "n_true_junctions": len(tj),
           "junction_pred_matched": n_p, "junction_true_matched": n_t,
           "junction_precision": n_p / len(pred) if len(pred) else float("nan"),
           "junction_recall": n_t / len(tj) if len(tj) else float("nan")}
    kinds = junction_kinds(truth, tj)
    for k in JUNCTION_KINDS:
        out[f"n_true_junctions_{k}"] = int(np.sum(kinds == k))
        out[f"junction_true_matched_{k}"] = int(np.sum(true_hit[kinds == k]))
    return out


def truth_metrics(vc: VineCanes, truth: dict[str, np.ndarray], seen_edges: np.ndarray,
                  internode_m: float, rule, pruning_weight_kg: float | None = None,
                  truth_rule=None) -> dict:
    """`rule_metrics` and `branching_metrics` of a cane model against the true canes and
    junctions on the true edges flagged in `seen_edges`: those the model's cloud shows
    (`observed_edges`, as `score_canes` takes them), or those the cameras see
    (`skeleton.evaluate.visible.visible_edges`: the same truth for every input row, where a
    cloud's own leaves out the wood its depth or masks lost)."""
    tc, seen = true_canes(truth, internode_m, seen_edges=seen_edges)
    return {**rule_metrics(vc, tc, seen, rule, pruning_weight_kg, truth_rule),
            **branching_metrics(vc, truth, seen_edges=seen_edges)}


def junction_kinds(truth: dict[str, np.ndarray], junctions: np.ndarray) -> np.ndarray:
    """The kind of each true junction (k, 3), from the true edges meeting at its node:
    "cordon" where a one-year cane leaves the old wood (cordon, trunk or an older cane),
    "lateral" where only one-year cane edges meet (a lateral on its cane), "old_wood" where
    no one-year cane does (the trunk's fork into the arms)."""
    nodes, edges = truth["nodes"], truth["edges"].reshape(-1, 2)
    junctions = np.asarray(junctions, np.float64).reshape(-1, 3)
    if len(junctions) == 0:
        return np.zeros(0, dtype="<U8")
    young = (truth["edge_class"] == F.CANE) & (truth["cane_age"] == 1)
    deg_young = np.bincount(edges[young].ravel(), minlength=len(nodes))
    deg = np.bincount(edges.ravel(), minlength=len(nodes))
    # the edges of every node at the junction's position (a node may be repeated there)
    at = cKDTree(nodes).query_ball_point(junctions, r=1e-6)
    n_young = np.array([deg_young[i].sum() for i in at])
    n_all = np.array([deg[i].sum() for i in at])
    return np.where(n_young == 0, "old_wood", np.where(n_young == n_all, "lateral", "cordon"))


def rule_metrics(vc: VineCanes, truth_canes: VineCanes, seen_len: np.ndarray, rule,
                 pruning_weight_kg: float | None = None, truth_rule=None) -> dict:
    """`cane_metrics` of a cane model under `rule` against the true canes under the same rule
    (or `truth_rule`): one model scored under several rules without tracing it again."""
    return cane_metrics(rule.apply(vc, pruning_weight_kg),
                        (truth_rule or rule).apply(truth_canes, pruning_weight_kg),
                        seen_len).as_dict()
