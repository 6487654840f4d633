"""Our refinements around the paper's steps, each measured against the truth (docs/skeleton.md).

    axis_nodes        move the voxel nodes of thick wood's half-shell onto its axis
    smooth_nodes      fold the visible half-shell of thick wood onto a line (off by default)
    cluster_keep      drop clusters too small to be wood, before the topology steps
    continuing_closures  the paper's cycle closures that continue both ends' directions
    redundant_edges   topological edges that run inside a thicker branch's fitted tube
    drop_edges        the graph without such edges
    bridge_gaps       join a cluster's loose end to the cluster its cane runs on into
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


def axis_nodes(nodes: np.ndarray, counts: np.ndarray, voxel_m: float, radius_m: float = 0.05,
               k: int = 40, min_radius_m: float | None = None, max_radius_m: float = 0.06,
               rms_ratio: float = 0.15, max_gap_deg: float = 60.0, elongation: float = 1.2,
               depth_ratio: float = 0.15, shell_ratio: float = 0.3, slab_voxels: float = 0.75,
               noise_rms: float = 2.0, max_rms_ratio: float = 0.3
               ) -> tuple[np.ndarray, np.ndarray]:
    """Move each voxel node of thick wood onto its wood's axis; (nodes, moved mask).

    Stereo sees the camera-facing half-shell of a trunk or cordon. Its voxels tile a
    curved strip several voxels wide, and under 2-3 mm of depth noise two layers deep:
    the MST of that strip runs parallel paths and rungs that no barb length removes, the
    joint fit then shares the shell's points between them, and every one of them fits a
    partial arc (axis on the surface, radius too small). Here, per node, the point-count
    weighted neighbourhood within `radius_m` gives the wood's direction (its largest
    principal axis) and, in the plane across it, a circle (Kasa's algebraic fit); the node
    moves onto the circle's centre, keeping its place along the axis, when the
    neighbourhood really is a tube's shell:

    - a circle of radius in [min_radius_m, max_radius_m] (canes are thinner than a voxel,
      their cross-section is a dot) fitted to within `rms_ratio` of its radius, or within
      what the cloud's noise leaves (`noise_rms` × the lower quartile of RMS / radius over
      the nodes that pass every other test, at most `max_rms_ratio`; `noise_rms=0`: the
      fixed ratio only): under 3 mm of noise a 1-2 cm cordon's shell fits to 0.12-0.15 of
      its radius, so a fixed 0.15 left half of it as parallel paths on the surface;
    - the shell seen as one arc: no gap in it but the unseen back wider than `max_gap_deg`
      (two canes side by side are two dots on a circle, with two wide gaps);
    - elongated (first spread over `elongation` × the second) and with depth (third
      spread ≥ `depth_ratio` × radius: canes fanning out in a plane are flat);
    - the node on that shell (within `shell_ratio` × radius: a cane node beside a cordon
      is off the cordon's circle), and the slab of neighbours at its own place along the
      axis (± `slab_voxels` voxels) spanning at least a radius across it (a bent cane's
      neighbours are spread along it, not across).
    """
    n = len(nodes)
    if n < 6:
        return nodes, np.zeros(n, bool)
    lo = 0.6 * voxel_m if min_radius_m is None else min_radius_m
    tree = cKDTree(nodes)
    centre, shape = np.empty_like(nodes), np.zeros(n, bool)
    rel_rms = np.empty(n)
    # in blocks: a block's (nodes, k, 3) arrays stay a few tens of megabytes at 10 M points
    for s0 in range(0, n, _AXIS_BLOCK):
        sl = slice(s0, min(n, s0 + _AXIS_BLOCK))
        centre[sl], rel_rms[sl], shape[sl] = _axis_block(
            nodes, counts, nodes[sl], tree, voxel_m, radius_m, k, lo, max_radius_m, max_gap_deg,
            elongation, depth_ratio, shell_ratio, slab_voxels)
    moved = shape & (rel_rms <= shell_rms_ratio(rel_rms[shape], rms_ratio, noise_rms,
                                                max_rms_ratio))
    return np.where(moved[:, None], centre, nodes), moved


def shell_rms_ratio(rel_rms: np.ndarray, rms_ratio: float = 0.15, noise_rms: float = 2.0,
                    max_rms_ratio: float = 0.3, min_nodes: int = 20) -> float:
    """The circle-fit RMS (over radius) `axis_nodes` accepts: `rms_ratio`, or, where the
    cloud's shells fit worse because of noise, `noise_rms` × the lower quartile of the
    candidates' `rel_rms` (most candidates are thick wood, whose spread is the noise's; the
    canes that pass the shape tests by chance fit at 0.25-0.35 and sit in the upper part),
    never above `max_rms_ratio`. Fewer than `min_nodes` candidates: `rms_ratio`."""
    if noise_rms <= 0 or len(rel_rms) < min_nodes:
        return rms_ratio
    return float(np.clip(noise_rms * np.percentile(rel_rms, 25), rms_ratio, max_rms_ratio))


_AXIS_BLOCK = 1 << 14


def _axis_block(nodes, counts, own, tree, voxel_m, radius_m, k, lo, max_radius_m,
                max_gap_deg, elongation, depth_ratio, shell_ratio, slab_voxels):
    """`axis_nodes` for the nodes `own` (a block), against all nodes: each node's circle
    centre, its fit's RMS over the radius, and whether it passes the shape tests."""
    d, j = tree.query(own, k=min(k, len(nodes)), distance_upper_bound=radius_m, workers=-1)
    valid = np.isfinite(d)
    j = np.where(valid, j, 0)
    w = np.where(valid, counts[j], 0).astype(float)
    W = w.sum(axis=1)
    mu = np.einsum("nk,nki->ni", w, nodes[j]) / W[:, None]
    Q = nodes[j] - mu[:, None]
    lam, vec = np.linalg.eigh(np.einsum("nk,nki,nkj->nij", w, Q, Q) / W[:, None, None])
    e2, e1, u = vec[:, :, 0], vec[:, :, 1], vec[:, :, 2]  # depth, across, along
    x, y, t = (np.einsum("nki,ni->nk", Q, e) for e in (e1, e2, u))
    # Kasa: x² + y² + a x + b y + c = 0 in the weighted least-squares sense
    A = np.stack([x, y, np.ones_like(x)], axis=-1)
    AtA = np.einsum("nk,nki,nkj->nij", w, A, A) + 1e-15 * np.eye(3)
    sol = np.linalg.solve(AtA, np.einsum("nk,nki,nk->ni", w, A, -(x**2 + y**2))[..., None])[..., 0]
    cx, cy = -sol[:, 0] / 2, -sol[:, 1] / 2
    rad = np.sqrt(np.maximum(cx**2 + cy**2 - sol[:, 2], 0.0))
    rms = np.sqrt(np.einsum("nk,nk->n", w, (np.hypot(x - cx[:, None], y - cy[:, None]) - rad[:, None]) ** 2) / W)
    # the second-widest angular gap around the circle (the widest is the unseen back)
    ang = np.sort(np.where(valid, np.arctan2(y - cy[:, None], x - cx[:, None]), np.inf), axis=1)
    nv = valid.sum(axis=1)
    fin = np.isfinite(ang)  # sorted: the valid neighbours first
    gaps = np.where(fin[:, 1:], np.diff(np.where(fin, ang, 0.0), axis=1), 0.0)
    last = np.take_along_axis(ang, np.maximum(nv - 1, 0)[:, None], axis=1)[:, 0]
    gaps = np.sort(np.c_[gaps, 2 * np.pi - (last - ang[:, 0])], axis=1)
    # the node's own place, and the slab of neighbours at its place along the axis
    x0, y0, t0 = (np.einsum("ni,ni->n", own - mu, e) for e in (e1, e2, u))
    slab = valid & (np.abs(t - t0[:, None]) <= slab_voxels * voxel_m)
    span = np.where(slab, np.hypot(x - x0[:, None], y - y0[:, None]), 0.0).max(axis=1)
    ok = ((nv >= 6) & (rad >= lo) & (rad <= max_radius_m)
          & (gaps[:, -2] <= np.deg2rad(max_gap_deg))
          & (lam[:, 2] > elongation * lam[:, 1])
          & (np.sqrt(np.maximum(lam[:, 0], 0.0)) >= depth_ratio * rad)
          & (np.abs(np.hypot(x0 - cx, y0 - cy) - rad) <= shell_ratio * rad)
          & (slab.sum(axis=1) >= 3) & (span >= rad))
    centre = mu + cx[:, None] * e1 + cy[:, None] * e2 + t0[:, None] * u
    return centre, rms / np.maximum(rad, 1e-12), ok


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


def leaf_directions(tree: csr_matrix, nodes: np.ndarray, leaves: np.ndarray,
                    hops: int = 3) -> np.ndarray:
    """Outward unit direction of each leaf of a forest: from the node `hops` steps back
    along its branch (fewer where a junction comes first) to the leaf."""
    sym = (tree + tree.T).tocsr()
    out = np.zeros((len(leaves), 3))
    for i, leaf in enumerate(leaves):
        prev, cur = -1, int(leaf)
        for step in range(hops):
            nb = sym.indices[sym.indptr[cur]:sym.indptr[cur + 1]]
            nb = nb[nb != prev]
            if len(nb) != 1:
                break
            prev, cur = cur, int(nb[0])
        d = nodes[leaf] - nodes[cur]
        out[i] = d / max(np.linalg.norm(d), 1e-12)
    return out


def continuing_closures(closing: np.ndarray, tree: csr_matrix, nodes: np.ndarray,
                        max_angle_deg: float) -> np.ndarray:
    """The closing edges (`paper.close_cycles`) along which both leaves' branches continue.

    The paper closes any two MST leaves one radius-graph step (35 mm) apart that are far
    apart on the tree. Where canes cross or touch, the leaves of the broken cane point at
    each other; but the leaves of two different canes 3 cm apart qualify too, and under
    noise most closures are of that kind (on `skeleton.tubes` vines a third of them at
    1 mm noise and 60 % at 3 mm cross air: they merge canes). Kept: closures whose
    direction lies within `max_angle_deg` of the first leaf's outward direction and of
    the reverse of the second's (`leaf_directions`).
    """
    if len(closing) == 0:
        return closing
    ends = np.unique(closing.ravel())
    dirs = dict(zip(ends.tolist(), leaf_directions(tree, nodes, ends)))
    e = nodes[closing[:, 1]] - nodes[closing[:, 0]]
    e /= np.maximum(np.linalg.norm(e, axis=1), 1e-12)[:, None]
    du = np.array([dirs[int(u)] for u in closing[:, 0]])
    dv = np.array([dirs[int(v)] for v in closing[:, 1]])
    c = np.cos(np.deg2rad(max_angle_deg))
    ok = (np.einsum("ij,ij->i", du, e) >= c) & (-np.einsum("ij,ij->i", dv, e) >= c)
    return closing[ok]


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


def bridge_gaps(sk: Skeleton, max_gap_m: float = 0.06, max_angle_deg: float = 30.0,
                max_offset_m: float = 0.015, radius_ratio: float = 2.0, step_m: float = 0.005
                ) -> Skeleton:
    """Join clusters across gaps where the evidence says the cane continues.

    Stereo leaves gaps along canes (occlusion, dropouts) longer than r_s, and each gap
    splits a cane off its vine. A loose end (a leaf node) of one cluster is joined to a
    point of another cluster when that point lies within `max_gap_m` ahead of it: within
    `max_angle_deg` of the end's outward direction and `max_offset_m` of its line; when
    the point is itself a loose end (or within `max_offset_m` of one), that end must point
    back the same way (two halves of a cane meet head on) and the radii must agree within
    `radius_ratio`, as they must where the point's segment runs along the bridge; a point
    inside a segment running across may be thicker by any amount (a cane broken off its
    cordon), not thinner by more than `radius_ratio`. Bridges go in order of length, each
    only between clusters not yet joined (so no loop is made); a bridge into a segment
    splits it there. A bridge takes the loose end's radius.
    """
    if sk.n_clusters < 2 or len(sk.edges) == 0:
        return sk
    nodes, edges, radius = sk.nodes.copy(), sk.edges.copy(), sk.radius.copy()
    n = len(nodes)
    deg = np.bincount(edges.ravel(), minlength=n)
    node_cluster = np.zeros(n, np.int64)
    node_cluster[edges.ravel()] = np.repeat(sk.cluster, 2)
    leaves = np.flatnonzero(deg == 1)
    inc = np.full(n, -1, np.int64)  # a leaf's only edge
    inc[edges[:, 0]] = np.arange(len(edges))
    inc[edges[:, 1]] = np.arange(len(edges))
    le = inc[leaves]
    other = np.where(edges[le, 0] == leaves, edges[le, 1], edges[le, 0])
    out = nodes[leaves] - nodes[other]
    out /= np.maximum(np.linalg.norm(out, axis=1), 1e-12)[:, None]
    lr = radius[le]
    leaf_dir = dict(zip(leaves.tolist(), out))
    # targets: points every step_m along every segment (interior), and every node
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    seg_dir = (b - a) / np.maximum(np.linalg.norm(b - a, axis=1), 1e-12)[:, None]
    samples, sid = sample_segments(a, b, step_m, midpoints=True)
    tgt = np.r_[samples, nodes]
    t_seg = np.r_[sid, np.full(n, -1)]
    t_node = np.r_[np.full(len(samples), -1), np.arange(n)]
    t_cl = np.r_[sk.cluster[sid], node_cluster]
    node_r = np.bincount(edges.ravel(), np.repeat(radius, 2), minlength=n) / np.maximum(deg, 1)
    t_r = np.r_[radius[sid], node_r]
    # a target at or within max_offset_m of a loose end is that end: the head-on rule holds
    t_leaf = np.where(deg[np.maximum(t_node, 0)] == 1, t_node, -1)
    t_leaf[t_node < 0] = -1
    e_leaf = np.full(len(edges), -1, np.int64)
    e_leaf[le] = leaves
    near = (t_node < 0) & (e_leaf[np.maximum(t_seg, 0)] >= 0)
    near[near] = np.linalg.norm(tgt[near] - nodes[e_leaf[t_seg[near]]], axis=1) <= max_offset_m
    t_leaf[near] = e_leaf[t_seg[near]]
    cos_max = np.cos(np.deg2rad(max_angle_deg))
    cands = []
    for i, nbrs in enumerate(cKDTree(tgt).query_ball_point(nodes[leaves], max_gap_m)):
        j = np.asarray(nbrs, np.int64)
        j = j[t_cl[j] != node_cluster[leaves[i]]]
        if len(j) == 0:
            continue
        g = tgt[j] - nodes[leaves[i]]
        dist = np.linalg.norm(g, axis=1)
        along = g @ out[i]
        ok = (along >= cos_max * dist) & (np.sqrt(np.maximum(dist**2 - along**2, 0)) <= max_offset_m)
        ok &= t_r[j] * radius_ratio >= lr[i]
        for k in np.flatnonzero(ok & (t_leaf[j] >= 0)):
            back = leaf_dir[int(t_leaf[j[k]])]
            ok[k] = (-(g[k] @ back) >= cos_max * dist[k]) and t_r[j[k]] <= radius_ratio * lr[i]
        # a segment running along the bridge continues the cane: radii must agree there too
        inner = ok & (t_leaf[j] < 0) & (t_seg[j] >= 0)
        along_seg = np.abs(np.einsum("ij,ij->i", g[inner], seg_dir[t_seg[j[inner]]])) >= cos_max * dist[inner]
        ok[np.flatnonzero(inner)[along_seg]] &= t_r[j[inner][along_seg]] <= radius_ratio * lr[i]
        if ok.any():
            k = np.flatnonzero(ok)[np.argmin(dist[ok])]
            cands.append((dist[k], int(leaves[i]), int(j[k]), lr[i]))
    if not cands:
        return sk
    joined = DisjointSet(np.unique(sk.cluster).tolist())
    new_nodes, new_edges, new_r = [], [], []
    split: dict[int, list] = {}  # segment -> [(t along it, new node id)]
    for dist, leaf, j, r in sorted(cands):
        ca, cb = node_cluster[leaf], t_cl[j]
        if joined.connected(ca, cb):
            continue
        joined.merge(ca, cb)
        if t_node[j] >= 0:
            new_edges.append((leaf, int(t_node[j])))
        else:
            s_ = int(t_seg[j])
            nid = n + len(new_nodes)
            new_nodes.append(tgt[j])
            seg_len = np.linalg.norm(b[s_] - a[s_])
            split.setdefault(s_, []).append((np.linalg.norm(tgt[j] - a[s_]) / max(seg_len, 1e-12), nid))
            new_edges.append((leaf, nid))
        new_r.append(r)
    # split the segments bridges land in: a -> p1 -> p2 ... -> b, each piece its radius
    keep = np.ones(len(edges), bool)
    pieces, piece_r = [], []
    for s_, pts in split.items():
        keep[s_] = False
        chain = [int(edges[s_, 0])] + [nid for _, nid in sorted(pts)] + [int(edges[s_, 1])]
        pieces += list(zip(chain[:-1], chain[1:]))
        piece_r += [radius[s_]] * (len(chain) - 1)
    all_nodes = np.r_[nodes, np.asarray(new_nodes).reshape(-1, 3)]
    all_edges = np.r_[edges[keep], np.asarray(pieces, np.int64).reshape(-1, 2),
                      np.asarray(new_edges, np.int64).reshape(-1, 2)]
    all_r = np.r_[radius[keep], piece_r, new_r]
    return Skeleton.from_graph(all_nodes, all_edges, all_r, sk.params)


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
