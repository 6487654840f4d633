"""Library replacements for hand-written parts of `skeleton.graph`, measured side by side.

On the inputs the skeletonizer really gives each step (clouds of 60 k, 300 k and 1 M
points as in `bench_skeleton.py`, plus a thick cordon whose half-shell MST leaves parallel
paths for the redundant-edge pruning), times and compares:

    union-find   `refine.keep_connected` (scipy.cluster.hierarchy.DisjointSet) against
                 the hand-written path-halving union-find it replaced
    tree distance  `paper.tree_distance` (binary-lifting LCA over one Dijkstra) against
                 scipy.sparse.csgraph.dijkstra(..., limit=δ_l) from every candidate leaf,
                 over the whole forest and per cluster
    line fit     `fit.fit_lines` (Levenberg–Marquardt on the per-segment normal
                 equations) against scipy.optimize.least_squares (trf, Huber loss, sparse
                 Jacobian: analytic, and finite differences over `jac_sparsity`)

CPU seconds (median of `--repeats`) and whether the results match.

    .venv/bin/python benchmarks/bench_graph_libraries.py [--repeats 3] [--sizes 60k,300k,1M]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZES = {"60k": 1, "300k": 5, "1M": 17}


def cpu(f, repeats: int):
    """Result and median CPU seconds of `repeats` calls."""
    times = []
    for _ in range(repeats):
        t = time.process_time()
        out = f()
        times.append(time.process_time() - t)
    return out, float(np.median(times))


def step_inputs(points: np.ndarray) -> dict:
    """The arguments the skeletonizer passes to close_cycles, keep_connected and the first fit."""
    import skeleton.graph as G
    import skeleton.graph.refine as R

    seen: dict = {}
    wrapped = {}
    for mod, name in ((G, "close_cycles"), (R, "keep_connected"), (G, "fit_lines")):
        f = getattr(mod, name)

        def spy(*a, _f=f, _n=name, **kw):
            seen.setdefault(_n, (a, kw))
            return _f(*a, **kw)
        wrapped[(mod, name)] = f
        setattr(mod, name, spy)
    try:
        G.GraphSkeletonizer().run(points)
    finally:
        for (mod, name), f in wrapped.items():
            setattr(mod, name, f)
    return seen


# ---- union-find -----------------------------------------------------------------------------
def hand_keep_connected(ends, lengths, red, inner, n_nodes):
    """The hand-written union-find `keep_connected` replaced (path halving over all nodes)."""
    from scipy.sparse.csgraph import connected_components

    from skeleton.graph.sparse import symmetric

    red = red.copy()
    if not inner.any():
        return red
    parent = np.arange(n_nodes)

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    stay = ~red
    _, lab = connected_components(symmetric(ends[stay], np.ones(stay.sum()), n_nodes), directed=False)
    rep = np.zeros(lab.max() + 1, np.int64)
    rep[lab[::-1]] = np.arange(len(lab))[::-1]
    parent[:] = rep[lab]
    for i in np.flatnonzero(inner)[np.argsort(-lengths[inner])]:
        a, b = find(ends[i, 0]), find(ends[i, 1])
        if a != b:
            parent[a] = b
            red[i] = False
    return red


# ---- tree distance --------------------------------------------------------------------------
def leaf_pairs(tree, graph):
    from skeleton.graph.sparse import upper_edges

    leaf = np.diff((tree + tree.T).tocsr().indptr) == 1
    e, _ = upper_edges(graph)
    return e[leaf[e[:, 0]] & leaf[e[:, 1]]]


def dijkstra_distance(tree, a, b, limit):
    """Tree distance a–b by Dijkstra from every distinct a, cut off at `limit` (inf beyond)."""
    from scipy.sparse.csgraph import dijkstra

    sym = (tree + tree.T).tocsr()
    n = sym.shape[0]
    src, inv = np.unique(a, return_inverse=True)
    out = np.empty(len(a))
    chunk = max(1, 2**24 // max(n, 1))  # rows of the dense (sources, n) answer at a time
    for i in range(0, len(src), chunk):
        d = dijkstra(sym, directed=False, indices=src[i:i + chunk], limit=limit)
        sel = (inv >= i) & (inv < i + chunk)
        out[sel] = d[inv[sel] - i, b[sel]]
    return out


def dijkstra_distance_per_cluster(tree, a, b, limit):
    """The same, one Dijkstra per cluster on that cluster's block only."""
    from scipy.sparse.csgraph import connected_components, dijkstra

    sym = (tree + tree.T).tocsr()
    _, comp = connected_components(sym, directed=False)
    order = np.argsort(comp, kind="stable")
    pos = np.empty_like(order)
    pos[order] = np.arange(len(order))
    block = sym[order][:, order].tocsr()
    bounds = np.r_[0, np.cumsum(np.bincount(comp))]
    out = np.empty(len(a))
    c_of = comp[a]
    for c in np.unique(c_of):
        lo, hi = bounds[c], bounds[c + 1]
        sel = np.flatnonzero(c_of == c)
        src, inv = np.unique(pos[a[sel]] - lo, return_inverse=True)
        d = dijkstra(block[lo:hi, lo:hi], directed=False, indices=src, limit=limit)
        out[sel] = d[inv, pos[b[sel]] - lo]
    return out


# ---- line fit -------------------------------------------------------------------------------
def fit_lines_least_squares(points, seg, endpoints, segments, joint=True, huber_m=0.002,
                            iterations=8, anchor=1e-4, radius_range_m=(0.001, 0.06), tol=1e-3,
                            max_per_segment=48, jacobian="analytic", max_nfev=None):
    """`fit_lines`'s problem handed to scipy.optimize.least_squares (trf, Huber, sparse J).

    Same residuals (d − r per point, the endpoint anchor, the faint radius prior), same
    starting point, radii bounded to the range instead of clipped; at most `max_nfev`
    evaluations (None: until the relative cost decrease is below `tol`, as `fit_lines`). The Huber loss applies
    to every residual here; the anchor and prior residuals are far inside its quadratic
    zone, so the objective is the same in practice.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import coo_matrix, csr_matrix, diags, vstack

    from vinedata.geometry import segment_distance

    from skeleton.graph.fit import per_segment_subset

    E, S = len(endpoints), len(segments)
    m = per_segment_subset(seg, max_per_segment)
    p, s = points[m], seg[m]
    ia, ib = segments[s, 0], segments[s, 1]
    n_seg = np.bincount(s, minlength=S).astype(float)
    n_end = np.bincount(segments.ravel(), weights=np.repeat(n_seg, 2), minlength=E)
    wa = np.repeat(np.sqrt(anchor * np.maximum(n_end, 1.0)), 3)
    wr = np.sqrt(1e-3 * np.maximum(n_seg, 1.0))
    lo, hi = radius_range_m
    X0 = endpoints.ravel().copy()
    d0 = segment_distance(p, endpoints[ia], endpoints[ib])[0]
    r0 = np.clip(np.where(n_seg > 0, np.bincount(s, weights=d0, minlength=S) / np.maximum(n_seg, 1), lo),
                 lo, hi)
    nr = S if joint else 0
    n = 3 * E + nr
    K = len(p)

    def split(x):
        return x[:3 * E].reshape(E, 3), x[3 * E:]

    def fun(x):
        X, r = split(x)
        d = segment_distance(p, X[ia], X[ib])[0]
        res = d - r[s] if joint else d
        return np.r_[res, wa * (x[:3 * E] - X0)] if not joint else \
            np.r_[res, wa * (x[:3 * E] - X0), wr * (r - r0)]

    cols = np.concatenate([3 * ia[:, None] + np.arange(3), 3 * ib[:, None] + np.arange(3)]
                          + ([3 * E + s[:, None]] if joint else []), axis=1)
    rows = np.repeat(np.arange(K), cols.shape[1])
    reg = diags(np.ones(n), shape=(n, n))

    def jac(x):
        X, _ = split(x)
        d, t, c = segment_distance(p, X[ia], X[ib])
        g = (c - p) / np.maximum(d, 1e-12)[:, None]
        vals = np.concatenate([(1 - t)[:, None] * g, t[:, None] * g] + ([-np.ones((K, 1))] if joint else []),
                              axis=1)
        J = csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(K, n))
        return vstack([J, diags(np.r_[wa, wr if joint else np.zeros(0)], shape=(n, n))]).tocsr()

    x0 = np.r_[X0, r0 if joint else np.zeros(0)]
    lb = np.r_[np.full(3 * E, -np.inf), np.full(nr, lo)]
    ub = np.r_[np.full(3 * E, np.inf), np.full(nr, hi)]
    sparsity = vstack([coo_matrix((np.ones(len(rows)), (rows, cols.ravel())), shape=(K, n)), reg])
    kw = dict(jac=jac) if jacobian == "analytic" else dict(jac="2-point", jac_sparsity=sparsity)
    # x_scale="jac" and tight lsmr tolerances: with the defaults trf stalls at twice LM's
    # cost (endpoints in metres and radii in millimetres are badly scaled for it)
    out = least_squares(fun, x0, bounds=(lb, ub), method="trf", tr_solver="lsmr", loss="huber",
                        f_scale=huber_m, ftol=tol, max_nfev=max_nfev, x_scale="jac",
                        tr_options={"atol": 1e-10, "btol": 1e-10}, **kw)
    X, r = split(out.x)
    return X, (r if joint else np.full(S, np.nan))


def fit_cost(points, seg, endpoints, segments, X, r, huber_m, max_per_segment, anchor=1e-4):
    """`fit_lines`'s objective (Huber point term + anchor) at endpoints X and radii r."""
    from vinedata.geometry import segment_distance

    from skeleton.graph.fit import per_segment_subset

    m = per_segment_subset(seg, max_per_segment)
    p, s = points[m], seg[m]
    n_seg = np.bincount(s, minlength=len(segments)).astype(float)
    n_end = np.bincount(segments.ravel(), weights=np.repeat(n_seg, 2), minlength=len(endpoints))
    wa = np.sqrt(anchor * np.maximum(n_end, 1.0))
    a = np.abs(segment_distance(p, X[segments[s, 0]], X[segments[s, 1]])[0] - r[s])
    rho = np.where(a <= huber_m, 0.5 * a**2, huber_m * (a - 0.5 * huber_m))
    return float(rho.sum() + 0.5 * ((wa[:, None] * (X - endpoints)) ** 2).sum())


def thick_cloud() -> np.ndarray:
    """A 2 cm cordon with canes: its half-shell MST runs parallel paths (redundant edges)."""
    from skeleton.tubes import join, polyline, sample_visible

    parts = [polyline(np.linspace([0, 0, 1.0], [1.6, 0, 1.0], 81), 0.02)]
    for x in np.arange(0.1, 1.6, 0.2):
        parts.append(polyline(np.linspace([x, 0, 1.0], [x + 0.1, 0.05, 1.5], 26), 0.005))
    return sample_visible(join(*parts), seed=7, noise_m=0.001)


def main(argv=None) -> int:
    from skeleton.graph.fit import fit_lines
    from skeleton.graph.paper import tree_distance
    from skeleton.graph.refine import keep_connected

    from benchmarks.bench_skeleton import POINTS_PER_VINE, make_cloud

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", default="60k,300k,1M")
    ap.add_argument("--converge-max", type=int, default=100_000,
                    help="run least_squares to convergence only on clouds up to this many points")
    args = ap.parse_args(argv)
    clouds = {"thick": thick_cloud()}
    for name in args.sizes.split(","):
        clouds[name] = make_cloud(SIZES[name], SIZES[name] * POINTS_PER_VINE)
    R = args.repeats
    print(f"CPU seconds, median of {R}")
    for name, pts in clouds.items():
        seen = step_inputs(pts)
        print(f"\n{name}: {len(pts):,d} points")
        (tree, graph, limit), _ = seen["close_cycles"]
        e = leaf_pairs(tree, graph)
        d0, t0 = cpu(lambda: tree_distance(tree, e[:, 0], e[:, 1]), R)
        d1, t1 = cpu(lambda: dijkstra_distance(tree, e[:, 0], e[:, 1], limit), R)
        d2, t2 = cpu(lambda: dijkstra_distance_per_cluster(tree, e[:, 0], e[:, 1], limit), R)
        fin = np.isfinite(d1)
        same = np.array_equal(d0 >= limit, d1 >= limit) and np.array_equal(d1 >= limit, d2 >= limit)
        print(f"  tree distance, {len(e)} leaf pairs over {tree.shape[0]} nodes: binary lifting {t0:.4f} s, "
              f"dijkstra(limit) {t1:.4f} s ({t1 / t0:.1f}x), per cluster {t2:.4f} s ({t2 / t0:.1f}x); "
              f"same closures {same}, max |Δd| {np.abs(d0[fin] - d1[fin]).max() if fin.any() else 0:.1e} m")
        if "keep_connected" in seen:
            (ends, lengths, red, inner, n), _ = seen["keep_connected"]
            k0, u0 = cpu(lambda: hand_keep_connected(ends, lengths, red, inner, n), R)
            k1, u1 = cpu(lambda: keep_connected(ends, lengths, red, inner, n), R)
            print(f"  union-find, {int(inner.sum())} inner redundant edges of {len(red)}: hand-written "
                  f"{u0 * 1e3:.2f} ms, DisjointSet {u1 * 1e3:.2f} ms; same result {np.array_equal(k0, k1)}")
        a, kw = seen["fit_lines"]
        (X0, r0), f0 = cpu(lambda: fit_lines(*a, **kw), R)
        points, seg, endpoints, segments = a
        cost = lambda X, r: fit_cost(points, seg, endpoints, segments, X, r, kw["huber_m"],
                                     kw["max_per_segment"])
        (X9, r9), _ = cpu(lambda: fit_lines(*a, **{**kw, "iterations": 50, "tol": 1e-9}), 1)
        print(f"  line fit, {len(segments)} segments, {len(endpoints)} endpoints, "
              f"{kw['iterations']} LM steps: LM {f0:.3f} s, cost {cost(X0, r0):.4e} "
              f"(50 LM steps: {cost(X9, r9):.4e})")
        runs = (
                ("least_squares, analytic J, same budget", dict(max_nfev=kw["iterations"] + 1), R),
                ("least_squares, analytic J, to convergence", {}, R),
                ("least_squares, jac_sparsity, same budget",
                 dict(jacobian="sparsity", max_nfev=kw["iterations"] + 1), 1),
                ("least_squares, jac_sparsity, to convergence", dict(jacobian="sparsity"), 1))
        for label, extra, reps in runs:
            if "convergence" in label and len(pts) > args.converge_max:
                continue
            (X1, r1), f1 = cpu(lambda: fit_lines_least_squares(*a, **kw, **extra), reps)
            print(f"    {label}: {f1:.3f} s ({f1 / f0:.1f}x), cost {cost(X1, r1):.4e}, endpoints "
                  f"differ from LM's by up to {np.abs(X1 - X0).max() * 1e3:.2f} mm (median "
                  f"{np.median(np.abs(X1 - X0)) * 1e3:.3f} mm)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
