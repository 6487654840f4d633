"""Our refinements around the paper's steps, each measured against the truth (docs/skeleton.md).

    smooth_nodes      fold the visible half-shell of thick wood onto a line (off by default)
    cluster_keep      drop clusters too small to be wood, before the topology steps
    redundant_edges   topological edges that run inside a thicker branch's fitted tube
    drop_edges        the graph without such edges
    drop_short_clusters  clusters whose final skeleton is too short to matter
"""

from __future__ import annotations

import numpy as np
from scipy.cluster.hierarchy import DisjointSet
from scipy.sparse import coo_matrix, csr_matrix, diags
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vinedata.geometry import sample_segments

from skeleton.graph.paper import Topology, path_positions
from skeleton.graph.sparse import compact, edge_lengths, symmetric, upper_edges
from skeleton.model import Skeleton

# a node is on a sheet when its neighbourhood's second spread is over half its first, and
# it has enough neighbours for the spread to mean anything
SHEET_RATIO, SHEET_NEIGHBOURS = 0.5, 7


def sheet_nodes(nodes: np.ndarray, graph: csr_matrix, ratio: float = SHEET_RATIO,
                min_neighbours: int = SHEET_NEIGHBOURS) -> np.ndarray:
    """Nodes whose local-graph neighbourhood spreads in two directions (a surface, not a line)."""
    sym = (graph + graph.T).tocsr()
    sym.data[:] = 1.0
    A = sym + diags(np.ones(len(nodes)))
    n = np.asarray(A.sum(axis=1)).ravel()
    m1 = (A @ nodes) / n[:, None]
    outer = np.einsum("ni,nj->nij", nodes, nodes).reshape(len(nodes), 9)
    cov = ((A @ outer) / n[:, None]).reshape(-1, 3, 3) - np.einsum("ni,nj->nij", m1, m1)
    lam = np.linalg.eigvalsh(cov)  # ascending
    return (n >= min_neighbours) & (lam[:, 1] > ratio * np.maximum(lam[:, 2], 1e-18))


def smooth_nodes(nodes: np.ndarray, counts: np.ndarray, graph: csr_matrix,
                 iterations: int) -> tuple[np.ndarray, csr_matrix]:
    """Smooth graph: fold the visible half-shell of thick wood onto a line.

    Stereo sees the camera-facing half-shell of thick wood (a 2 cm cordon, a 3.5 cm
    trunk): its voxels tile a curved sheet several voxels wide, whose MST runs parallel
    zig-zag paths that are too long to be barbs. Nodes whose neighbourhood is a surface
    (`sheet_nodes`) move a few times to the point-weighted mean of their local-graph
    neighbours, which folds each cross-section onto one line; nodes on lines (canes,
    thinner than a voxel, and canes running side by side) stay where they are.
    Edge lengths are recomputed.
    """
    if iterations <= 0 or graph.nnz == 0:
        return nodes, graph
    sheet = sheet_nodes(nodes, graph)
    if not sheet.any():
        return nodes, graph
    sym = (graph + graph.T).tocsr()
    sym.data[:] = 1.0
    W = (sym + diags(np.ones(len(nodes)))) @ diags(counts.astype(float))
    W = diags(1.0 / np.asarray(W.sum(axis=1)).ravel()) @ W
    fixed = diags((~sheet).astype(float))
    W = (diags(sheet.astype(float)) @ W + fixed).tocsr()
    x = nodes
    for _ in range(iterations):
        x = W @ x
    c = graph.tocoo()
    pairs = np.stack([c.row, c.col], 1)
    return x, coo_matrix((edge_lengths(x, pairs), (c.row, c.col)), shape=graph.shape).tocsr()


def cluster_keep(nodes: np.ndarray, counts: np.ndarray, labels: np.ndarray,
                 min_points: int, min_extent_m: float) -> np.ndarray:
    """Drop clusters with fewer than `min_points` cloud points or a smaller extent."""
    if len(nodes) == 0:
        return np.zeros(0, bool)
    n = labels.max() + 1
    pts = np.bincount(labels, weights=counts, minlength=n)
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    np.minimum.at(lo, labels, nodes)
    np.maximum.at(hi, labels, nodes)
    extent = np.linalg.norm(hi - lo, axis=1)
    good = (pts >= min_points) & (extent >= min_extent_m)
    return good[labels]


def redundant_edges(topo: Topology, adj: csr_matrix, endpoints: np.ndarray,
                    segments: np.ndarray, seg_topo: np.ndarray, radius: np.ndarray,
                    tol_m: float, step_m: float = 0.005) -> np.ndarray:
    """Topological edges that run inside another branch's fitted tube (half-shell artefacts).

    On thick wood the MST of the visible half-shell runs several paths side by side; after
    the joint fit the main one sits on the axis with the wood's radius, and the others lie
    inside its tube; barb tips closed into loops there run alongside too. An edge is
    redundant when nearly all of it lies within (radius + tol) of a *longer* edge's
    segments: the longest of a mutually redundant group always survives. Leaf edges go
    freely; of the others, only those whose removal keeps every cluster connected
    (`keep_connected`).
    """
    T = len(topo.lengths)
    if T < 2 or len(segments) == 0:
        return np.zeros(T, bool)
    deg = np.diff(adj.indptr)
    ends = topo.ends
    leafy = (deg[ends[:, 0]] == 1) | (deg[ends[:, 1]] == 1)
    samples, sid = sample_segments(endpoints[segments[:, 0]], endpoints[segments[:, 1]], step_m)
    own = seg_topo[sid]
    # rank by length: an edge can only be explained away by a longer one
    rank = np.empty(T, np.int64)
    rank[np.lexsort((np.arange(T), topo.lengths))] = np.arange(T)
    k = min(16, len(samples))
    d, j = cKDTree(samples).query(samples, k=k, workers=-1)
    d, j = d.reshape(len(samples), k), j.reshape(len(samples), k)
    other = own[j]
    ok = (other != own[:, None]) & (rank[other] > rank[own][:, None]) & (d <= radius[sid[j]] + tol_m)
    frac = np.bincount(own, weights=ok.any(axis=1), minlength=T) / np.maximum(
        np.bincount(own, minlength=T), 1)
    red = frac >= 0.9
    return keep_connected(ends, topo.lengths, red, red & ~leafy, adj.shape[0])


def keep_connected(ends: np.ndarray, lengths: np.ndarray, red: np.ndarray, inner: np.ndarray,
                   n_nodes: int) -> np.ndarray:
    """`red` less the `inner` edges whose removal would split a cluster, longest re-admitted first."""
    red = red.copy()
    if not inner.any():
        return red
    # the parts the staying edges leave, then the redundant inner edges re-admitted,
    # longest first, wherever one joins two separate parts
    stay = ~red
    _, part = connected_components(symmetric(ends[stay], np.ones(stay.sum()), n_nodes),
                                   directed=False)
    joined = DisjointSet()
    for i in np.flatnonzero(inner)[np.argsort(-lengths[inner])]:
        a, b = part[ends[i, 0]], part[ends[i, 1]]
        joined.add(a)
        joined.add(b)
        if joined.merge(a, b):
            red[i] = False
    return red


def drop_edges(adj: csr_matrix, topo: Topology, which: np.ndarray) -> csr_matrix:
    """The graph without the given topological edges (their interior nodes and links)."""
    if not which.any():
        return adj
    pid, first, last = path_positions(topo)
    n = adj.shape[0]
    drop = np.zeros(n, bool)
    drop[topo.path_nodes[which[pid] & ~first & ~last]] = True
    e, w = upper_edges(adj)
    keep = ~drop[e[:, 0]] & ~drop[e[:, 1]]
    # an edge of two nodes has no interior: drop the link itself
    direct = which & (np.diff(topo.path_start) == 2)
    if direct.any():
        de = np.sort(topo.ends[direct], axis=1)
        dkey = set(map(tuple, de.tolist()))
        keep &= np.array([tuple(x) not in dkey for x in np.sort(e, axis=1).tolist()], bool) \
            if len(e) else keep
    return symmetric(e[keep], w[keep], n)


def drop_short_clusters(sk: Skeleton, min_m: float) -> Skeleton:
    """Drop clusters whose skeleton is shorter than `min_m`: no cane worth planning on."""
    if len(sk.edges) == 0:
        return sk
    L = np.bincount(sk.cluster, weights=sk.segment_lengths())
    good = L[sk.cluster] >= min_m
    if good.all():
        return sk
    nodes, edges = compact(sk.nodes, sk.edges[good]) if good.any() else (np.zeros((0, 3)), np.zeros((0, 2), np.int64))
    return Skeleton.from_graph(nodes, edges, sk.radius[good], sk.params)
