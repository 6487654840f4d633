"""The paper's skeleton steps (§IV-C1 and the graph half of §IV-C2), in the paper's order.

    voxel_downsample ─ radius_graph ─ spanning_forest ─ close_cycles        (§IV-C1)
    ─ detect_loops ─ remove_barbs ─ topology                               (§IV-C2)

Data between steps are plain arrays and scipy sparse matrices. All lengths are metres.

The paper describes the MST as a directed graph (loop points have two incoming edges and the
shorter loop half is reversed so a collapsed loop spans junction to junction). Here the
graph stays undirected: a chain of degree-2 nodes between two junctions is a topological
edge whichever way it runs, so a closed loop between junctions A and C becomes two A–C
topological edges, which is exactly what the reversal achieves, without choosing a root.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix, diags
from scipy.sparse.csgraph import connected_components, dijkstra, minimum_spanning_tree
from scipy.spatial import cKDTree

from vinedata.geometry import voxel_centroids

from skeleton.graph.sparse import EPS, edge_lengths, symmetric, upper_edges


# ---- §IV-C1 locally connected graph and MST path ------------------------------------------
def voxel_downsample(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Downsampled cloud: the centroid and point count of every occupied voxel."""
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    # the grid starts at the cloud's corner, so the voxels do not depend on where the
    # world origin happens to be
    centroids, counts, _ = voxel_centroids(points, voxel_m, origin=points.min(axis=0).astype(np.float64))
    return centroids, counts


def radius_graph(nodes: np.ndarray, radius_m: float) -> csr_matrix:
    """Connect components: every pair of nodes closer than r_s, found with a KD-tree."""
    n = len(nodes)
    if n < 2:
        return csr_matrix((n, n))
    pairs = cKDTree(nodes).query_pairs(radius_m, output_type="ndarray")
    return coo_matrix((edge_lengths(nodes, pairs), (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()


def spanning_forest(graph: csr_matrix) -> tuple[csr_matrix, np.ndarray]:
    """MST per connected cluster (Kruskal, Euclidean weights) and each node's cluster label."""
    _, labels = connected_components(graph, directed=False)
    # scipy's minimum_spanning_tree is Kruskal's algorithm; on a disconnected graph it
    # returns the MST of every connected cluster at once.
    return minimum_spanning_tree(graph).tocsr(), labels


def tree_distance(tree: csr_matrix, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Path length in a forest between node pairs (a, b) of the same tree (binary lifting)."""
    n = tree.shape[0]
    sym = tree + tree.T
    _, comp = connected_components(sym, directed=False)
    first = np.unique(comp, return_index=True)[1]
    # a super-root tied to one node per tree turns the forest into one rooted tree
    rows = np.r_[sym.tocoo().row, np.full(len(first), n)]
    cols = np.r_[sym.tocoo().col, first]
    vals = np.r_[sym.tocoo().data, np.full(len(first), EPS)]
    g = coo_matrix((vals, (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    depth, parent = dijkstra(g, directed=True, indices=n, return_predecessors=True)
    hops = dijkstra(g, directed=True, indices=n, unweighted=True).astype(np.int64)
    parent = np.where(parent < 0, n, parent)
    levels = max(1, int(np.ceil(np.log2(max(hops.max(), 1) + 1))) + 1)
    up = [parent]
    for _ in range(1, levels):
        up.append(up[-1][up[-1]])
    x, y = a.copy(), b.copy()
    swap = hops[x] < hops[y]
    x[swap], y[swap] = y[swap], x[swap]
    diff = hops[x] - hops[y]
    for k in range(levels):
        sel = (diff >> k) & 1 == 1
        x[sel] = up[k][x[sel]]
    for k in reversed(range(levels)):
        sel = up[k][x] != up[k][y]
        x[sel], y[sel] = up[k][x[sel]], up[k][y[sel]]
    lca = np.where(x == y, x, parent[x])
    return depth[a] + depth[b] - 2 * depth[lca]


def close_cycles(tree: csr_matrix, graph: csr_matrix, min_loop_m: float) -> np.ndarray:
    """Close MST cycles: join two MST leaves one local-graph step apart but ≥ δ_l apart on the MST."""
    sym = tree + tree.T
    deg = np.diff(sym.indptr)
    leaf = deg == 1
    e, w = upper_edges(graph)
    cand = leaf[e[:, 0]] & leaf[e[:, 1]]
    e, w = e[cand], w[cand]
    if len(e) == 0:
        return np.zeros((0, 2), np.int64)
    far = tree_distance(tree, e[:, 0], e[:, 1]) >= min_loop_m
    e, w = e[far], w[far]
    # each leaf is joined once, to its nearest qualifying leaf
    used = np.zeros(len(deg), bool)
    out = []
    for i in np.argsort(w, kind="stable"):
        u, v = e[i]
        if not used[u] and not used[v]:
            used[u] = used[v] = True
            out.append((u, v))
    return np.asarray(out, np.int64).reshape(-1, 2)


def closed_forest(tree: csr_matrix, closing: np.ndarray, nodes: np.ndarray,
                  keep: np.ndarray) -> csr_matrix:
    """The MST with the closing edges added, as a symmetric graph over the kept clusters."""
    e, w = upper_edges(tree + tree.T)
    e, w = np.r_[e, closing], np.r_[w, edge_lengths(nodes, closing)]
    ok = keep[e[:, 0]] & keep[e[:, 1]]
    return symmetric(e[ok], w[ok], len(nodes))


# ---- §IV-C2 skeletal centerlines from topology --------------------------------------------
def detect_loops(adj: csr_matrix) -> np.ndarray:
    """Detect loop points: nodes on a cycle or between cycles (the graph's 2-core)."""
    e, _ = upper_edges(adj)
    n = adj.shape[0]
    deg = np.bincount(e.ravel(), minlength=n)
    alive = deg > 0
    live = np.ones(len(e), bool)
    # peel leaves until none is left; what remains lies on loops and is never a barb
    while True:
        peel = alive & (deg <= 1)
        if not peel.any():
            return alive
        alive &= ~peel
        hit = live & (peel[e[:, 0]] | peel[e[:, 1]])
        live &= ~hit
        deg -= np.bincount(e[hit].ravel(), minlength=n)


def remove_barbs(adj: csr_matrix, nodes: np.ndarray, min_barb_m: float,
                 keep: np.ndarray | None = None, max_rounds: int = 20) -> csr_matrix:
    """Remove barbs: leaf branches whose downstream length is below δ_b, never loop nodes."""
    adj = adj.tocsr()
    keep = detect_loops(adj) if keep is None else keep
    for _ in range(max_rounds):
        deg = np.diff(adj.indptr)
        t = topology(adj, nodes)
        if len(t.lengths) == 0:
            break
        ends = t.ends
        leaf0, leaf1 = deg[ends[:, 0]] == 1, deg[ends[:, 1]] == 1
        # a barb hangs off a junction; a leaf-to-leaf chain is a whole cane and stays
        barb = (leaf0 ^ leaf1) & (t.lengths < min_barb_m)
        if not barb.any():
            break
        # every node of a barb's path but its junction end
        pid, first, last = path_positions(t)
        junction_end = np.where(leaf1[pid], first, last)
        drop = np.zeros(len(nodes), bool)
        drop[t.path_nodes[barb[pid] & ~junction_end]] = True
        drop &= ~keep
        if not drop.any():
            break
        keepm = diags((~drop).astype(float))
        adj = (keepm @ adj @ keepm).tocsr()
        adj.eliminate_zeros()
    return adj


@dataclass
class Topology:
    """Topological edges as node paths: `path_nodes[path_start[i]:path_start[i+1]]` is edge i."""

    path_nodes: np.ndarray  # (P,) node ids, junction/leaf ... junction/leaf per edge
    path_start: np.ndarray  # (T+1,) offsets
    lengths: np.ndarray  # (T,) arc length of each topological edge

    @property
    def ends(self) -> np.ndarray:
        return np.stack([self.path_nodes[self.path_start[:-1]],
                         self.path_nodes[self.path_start[1:] - 1]], 1)


def path_positions(topo: Topology) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per entry of `topo.path_nodes`: its topological edge, and whether it is that path's
    first or last node (a path runs from one junction or leaf to the next)."""
    plen = np.diff(topo.path_start)
    pid = np.repeat(np.arange(len(plen)), plen)
    first = np.zeros(len(pid), bool)
    first[topo.path_start[:-1]] = True
    last = np.zeros(len(pid), bool)
    last[topo.path_start[1:] - 1] = True
    return pid, first, last


def topology(adj: csr_matrix, nodes: np.ndarray) -> Topology:
    """Get topology: collapse mid-nodes so each edge runs junction/leaf to junction/leaf."""
    adj = adj.tocsr()
    n = adj.shape[0]
    deg = np.diff(adj.indptr)
    alive = deg > 0
    topo = alive & (deg != 2)
    # a closed loop with no junction still needs one node to start and end at
    _, comp = connected_components(adj, directed=False)
    has = np.zeros(comp.max() + 1 if n else 0, bool)
    has[comp[topo]] = True
    lonely = alive & ~has[comp]
    if lonely.any():
        first = np.unique(comp[lonely], return_index=True)[1]
        topo[np.flatnonzero(lonely)[first]] = True
    e, w = upper_edges(adj)
    direct = topo[e[:, 0]] & topo[e[:, 1]]
    mid = alive & ~topo
    mm = mid[e[:, 0]] & mid[e[:, 1]]
    chains_nodes = np.zeros(0, np.int64)
    chains_start = np.zeros(1, np.int64)
    if mid.any():
        # chains of mid-nodes: components of the mid-node subgraph, each hung off two
        # attachment edges to junctions/leaves
        msub = symmetric(e[mm], w[mm], n)
        _, clab = connected_components(msub, directed=False)
        att = (mid[e[:, 0]] & topo[e[:, 1]]) | (topo[e[:, 0]] & mid[e[:, 1]])
        ea = e[att]
        m_of = np.where(mid[ea[:, 0]], ea[:, 0], ea[:, 1])
        t_of = np.where(mid[ea[:, 0]], ea[:, 1], ea[:, 0])
        order = np.argsort(clab[m_of], kind="stable")
        m_of, t_of = m_of[order], t_of[order]
        chain = clab[m_of]
        # each chain has exactly two attachments: the first starts it, the second ends it
        first = np.r_[True, chain[1:] != chain[:-1]]
        starts_m, starts_t = m_of[first], t_of[first]
        ends_t = t_of[~first]
        ch_ids = chain[first]
        # arc length from each chain's start, for all chains at once: one Dijkstra from a
        # super-root tied to every chain's first mid-node
        mc = msub.tocoo()
        g = coo_matrix((np.r_[mc.data, np.full(len(starts_m), EPS)],
                        (np.r_[mc.row, np.full(len(starts_m), n)], np.r_[mc.col, starts_m])),
                       shape=(n + 1, n + 1)).tocsr()
        dist = dijkstra(g, directed=True, indices=n)[:n]
        mids = np.flatnonzero(mid)
        mids = mids[np.lexsort((dist[mids], clab[mids]))]
        # assemble [start topo, mids..., end topo] per chain
        cnt = np.bincount(clab[mids], minlength=clab.max() + 1)[ch_ids]
        off = np.r_[0, np.cumsum(cnt + 2)]
        out = np.empty(off[-1], np.int64)
        out[off[:-1]] = starts_t
        out[off[1:] - 1] = ends_t
        pos = np.ones(off[-1], bool)
        pos[off[:-1]] = False
        pos[off[1:] - 1] = False
        # mids are sorted by chain label, and chains listed in label order (ch_ids rises)
        out[pos] = mids
        chains_nodes, chains_start = out, off
    de = e[direct]
    d_nodes = de.ravel()
    d_start = np.arange(0, 2 * len(de) + 1, 2)
    path_nodes = np.r_[chains_nodes, d_nodes].astype(np.int64)
    path_start = np.r_[chains_start[:-1], chains_start[-1] + d_start].astype(np.int64)
    step = np.linalg.norm(np.diff(nodes[path_nodes], axis=0), axis=1) if len(path_nodes) else np.zeros(0)
    inside = np.ones(max(len(path_nodes) - 1, 0), bool)
    inside[path_start[1:-1] - 1] = False  # the step from one path's end to the next's start
    csum = np.r_[0, np.cumsum(np.where(inside, step, 0.0))]
    lengths = csum[path_start[1:] - 1] - csum[path_start[:-1]]
    return Topology(path_nodes, path_start, lengths)
