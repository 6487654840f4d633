"""Canes from a skeleton, one function per step (issue 16; the paper's future work).

    edge_classes     cane or cordon per skeleton edge (the cloud's labels, else thickness)
    split_cordon     the cordon's edges into trunk (near-vertical) and arms (along the wire)
    cordon_extent    this vine's cordon along the row: from its trunk to the first gap
    branches         the cane edges as chains between junctions, tips and cordon contacts
    base_nodes       where canes start: cane nodes on or against the cordon
    trace_canes      walk each cane from its base, straight on through crossings
    attribute        this vine / left / right neighbour, from where the base sits
    cane_model       the steps above in order -> `VineCanes` (cuts by a rule: `rules`)

A skeleton is a forest of line segments that meet at shared nodes (`skeleton.model`). Canes
cross and touch, so a junction of the graph is not always a branching of the plant: a cane
goes on through a junction along the branch that continues its direction and radius best
(turn within `max_turn_deg`); what is left at a junction is a lateral of the cane that
passes there, or another cane crossing it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.cluster.hierarchy import DisjointSet
from scipy.spatial import cKDTree

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.geometry import edge_samples

from skeleton.canes.model import (LEFT_NEIGHBOUR, RIGHT_NEIGHBOUR, THIS_VINE, Cane, VineCanes,
                                  check_number)
from skeleton.model import Skeleton

__all__ = ["CaneError", "CaneModel", "edge_classes", "split_cordon", "cordon_extent",
           "branches", "base_nodes", "trace_canes", "attribute", "cane_model",
           "CONCORD_INTERNODE_M", "CONCORD_VINE_SPACING_M"]

# Internode length of the default node (bud) count. The Oxford Companion to Wine (3rd ed.,
# "internode") gives 50-150 mm for commercial cuttings, shorter on weak shoots; Concord
# canes of the pencil thickness kept at pruning sit in the middle: 0.10 m.
CONCORD_INTERNODE_M = 0.10
# 8 ft in-row spacing, the usual Concord planting in the Lake Erie belt.
CONCORD_VINE_SPACING_M = 2.44


class CaneError(VineError):
    """A skeleton the cane model cannot read as a vine (no cordon, no branching)."""


# ---- step 1: classes ----------------------------------------------------------------------
def edge_classes(skel: Skeleton, points: np.ndarray | None = None,
                 classes: np.ndarray | None = None, cordon_radius_m: float = 0.009,
                 margin_m: float = 0.01, step_m: float = 0.01) -> np.ndarray:
    """Cane or cordon per edge: the majority label of the cloud points around it.

    With labelled points (cane / cordon, as the skeleton input carries them) each edge takes
    the majority class of the points within its radius + `margin_m` of samples along it;
    an edge with no labelled point near it, or every edge without labels, is cordon when
    its radius is at least `cordon_radius_m` (older wood is 2-5 cm across, canes < 1.5 cm).
    """
    m = len(skel.edges)
    geometric = np.where(skel.radius >= cordon_radius_m, F.CORDON, F.CANE).astype(np.uint8)
    if points is None or classes is None or len(points) == 0 or m == 0:
        return geometric
    points = np.asarray(points, np.float64)
    classes = np.asarray(classes)
    keep = np.isin(classes, (F.CANE, F.CORDON))
    if not keep.any():
        return geometric
    tree = cKDTree(points[keep])
    cls = classes[keep]
    pts, sid = edge_samples(skel.nodes, skel.edges, step_m, midpoints=True)
    near = tree.query_ball_point(pts, skel.radius[sid] + margin_m)
    n_cordon, n_all = np.zeros(m), np.zeros(m)
    for s, nb in zip(sid, near):
        if nb:
            n_all[s] += len(nb)
            n_cordon[s] += int(np.count_nonzero(cls[nb] == F.CORDON))
    voted = np.where(n_cordon * 2 > n_all, F.CORDON, F.CANE).astype(np.uint8)
    return np.where(n_all > 0, voted, geometric)


# ---- step 2: trunk and arms ---------------------------------------------------------------
def split_cordon(skel: Skeleton, ecls: np.ndarray, trunk_min_tilt_deg: float = 50.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Cordon edges split into the trunk (steeper than `trunk_min_tilt_deg`) and the arms."""
    d = skel.nodes[skel.edges[:, 1]] - skel.nodes[skel.edges[:, 0]]
    tilt = np.degrees(np.arcsin(np.clip(np.abs(d[:, 2]) / np.maximum(np.linalg.norm(d, axis=1),
                                                                       1e-12), 0, 1)))
    cordon = ecls == F.CORDON
    trunk = cordon & (tilt >= trunk_min_tilt_deg)
    arms = cordon & ~trunk
    if trunk.any() and arms.any():
        # the trunk is below the arms: a steep piece of old wood above the cordon is an arm's bend
        za = np.median(0.5 * (skel.nodes[skel.edges[arms, 0], 2] + skel.nodes[skel.edges[arms, 1], 2]))
        zt = 0.5 * (skel.nodes[skel.edges[:, 0], 2] + skel.nodes[skel.edges[:, 1], 2])
        high = trunk & (zt > za)
        trunk, arms = trunk & ~high, arms | high
    return trunk, arms


# ---- step 3: this vine's cordon
MIN_ARM = 0.3  # of the vine spacing: shorter arms than this are not seen in a trained vineyard
TRUNK_WINDOW_M = 0.4
def cordon_extent(skel: Skeleton, arms: np.ndarray, trunk: np.ndarray, gap_m: float = 0.08,
                  vine_spacing_m: float = CONCORD_VINE_SPACING_M, step_m: float = 0.01
                  ) -> tuple[float, float, float, float]:
    """This vine's cordon along the row: (x_lo, x_hi, trunk x, cordon z).

    A neighbour's arm is a separate piece of wood along the same wire, so on each side of
    the trunk's top (x = 0, the post, when no trunk is seen) this vine's cordon ends at a
    gap of at least `gap_m` in the arms' coverage of x. Occlusion makes gaps too, so the
    gap taken is the one nearest half a vine spacing out (where the arms of two vines
    meet), among those beyond 0.3 spacing; with none there, the cordon ends half a
    spacing out, or where the seen cordon ends.
    """
    if not arms.any():
        raise CaneError("no cordon found (no thick, near-horizontal old wood in the skeleton)")
    pts, _ = edge_samples(skel.nodes, skel.edges[arms], step_m, midpoints=True)
    z = float(np.median(pts[:, 2]))
    t = skel.nodes[np.unique(skel.edges[trunk])] if trunk.any() else np.zeros((0, 3))
    # the trunk stands beside the post (the frame's x = 0): steep old wood further out is
    # a neighbour's arm bending or a mislabelled cane
    t = t[np.abs(t[:, 0]) <= TRUNK_WINDOW_M]
    x0 = float(t[np.argmax(t[:, 2]), 0]) if len(t) else 0.0
    x = np.sort(pts[:, 0])
    half = 0.5 * vine_spacing_m
    gaps = np.nonzero(np.diff(x) >= gap_m)[0]  # a gap between x[g] and x[g + 1]

    def side(sign: int) -> float:
        best, cost = None, np.inf
        for g in gaps:
            lo_, hi_ = (x[g], x[g + 1]) if sign > 0 else (x[g + 1], x[g])
            if sign * (lo_ - x0) < MIN_ARM * vine_spacing_m:
                continue
            c = abs(sign * (0.5 * (lo_ + hi_) - x0) - half)
            if c < cost:
                best, cost = lo_, c
        if best is not None:
            return float(best)
        return float(x0 + sign * half)

    trunk_x = x0 if len(t) else float("nan")
    return side(-1), side(1), trunk_x, z


# ---- step 4: branches ---------------------------------------------------------------------
@dataclass
class Branch:
    """A chain of cane edges between two special nodes (junction, tip, cordon contact)."""

    nodes: list[int]
    edges: list[int]


def branches(skel: Skeleton, cane: np.ndarray, special: np.ndarray) -> list[Branch]:
    """The cane edges as chains between special nodes (and closed loops cut open once)."""
    idx = np.nonzero(cane)[0]
    adj: dict[int, list[tuple[int, int]]] = {}
    for e in idx:
        a, b = (int(v) for v in skel.edges[e])
        adj.setdefault(a, []).append((b, int(e)))
        adj.setdefault(b, []).append((a, int(e)))
    stop = {v for v, nb in adj.items() if len(nb) != 2 or special[v]}
    used = np.zeros(len(skel.edges), bool)
    out: list[Branch] = []

    def walk(start: int, nxt: int, e: int) -> Branch:
        nodes, edges = [start, nxt], [e]
        used[e] = True
        cur = nxt
        while cur not in stop:
            cand = [(v, k) for v, k in adj[cur] if not used[k]]
            if not cand:
                break
            v, k = cand[0]
            used[k] = True
            nodes.append(v)
            edges.append(k)
            cur = v
        return Branch(nodes, edges)

    for s in sorted(stop):
        for v, e in adj[s]:
            if not used[e]:
                out.append(walk(s, v, e))
    for e in idx:  # loops with no special node on them
        if not used[e]:
            a, b = (int(v) for v in skel.edges[e])
            stop.add(a)
            out.append(walk(a, b, int(e)))
    return out


def drop_barbs(skel: Skeleton, cane: np.ndarray, bases: np.ndarray, barb_m: float = 0.03,
               rounds: int = 3) -> np.ndarray:
    """The cane edges without barbs: side branches shorter than `barb_m` ending in a free tip.

    The skeletonizer's own barb removal leaves short spikes where canes cross; at a
    junction they would compete with the cane's real continuation. Removing one can leave
    another (a fork of two spikes), so it runs `rounds` times.
    """
    cane = cane.copy()
    for _ in range(rounds):
        brs = branches(skel, cane, bases)
        deg = np.bincount(skel.edges[cane].ravel(), minlength=len(skel.nodes))
        drop = []
        for b in brs:
            a, z = b.nodes[0], b.nodes[-1]
            free_a, free_z = deg[a] == 1 and not bases[a], deg[z] == 1 and not bases[z]
            if free_a == free_z:  # a whole piece, or a branch between junctions
                continue
            if deg[z if free_a else a] < 3:
                continue
            if np.linalg.norm(np.diff(skel.nodes[b.nodes], axis=0), axis=1).sum() < barb_m:
                drop += b.edges
        if not drop:
            break
        cane[drop] = False
    return cane


# ---- step 5: bases ------------------------------------------------------------------------
def base_nodes(skel: Skeleton, cane: np.ndarray, cordon: np.ndarray, attach_m: float = 0.03,
               step_m: float = 0.01) -> np.ndarray:
    """Cane nodes where canes start: shared with a cordon edge, or a cane end or junction
    within `attach_m` of the cordon's surface (the skeleton did not join them; where canes
    leave a spur together they meet a little above the wood)."""
    n = len(skel.nodes)
    on = np.zeros(n, bool)
    if not cordon.any() or not cane.any():
        return on
    cane_nodes = np.zeros(n, bool)
    cane_nodes[skel.edges[cane].ravel()] = True
    cordon_nodes = np.zeros(n, bool)
    cordon_nodes[skel.edges[cordon].ravel()] = True
    on |= cane_nodes & cordon_nodes
    deg = np.bincount(skel.edges[cane].ravel(), minlength=n)
    ends = np.nonzero(cane_nodes & (deg != 2) & ~on)[0]
    if len(ends):
        pts, sid = edge_samples(skel.nodes, skel.edges[cordon], step_m)
        d, j = cKDTree(pts).query(skel.nodes[ends])
        r = skel.radius[cordon][sid[j]]
        on[ends[d - r <= attach_m]] = True
    return on


# ---- step 6: tracing ----------------------------------------------------------------------
def _direction(skel: Skeleton, nodes: list[int], from_end: bool, reach_m: float,
               skip_m: float = 0.02) -> np.ndarray:
    """Unit direction of a branch leaving its end (`from_end`: its last node).

    Taken between the points `skip_m` and `reach_m` along it: the fit pulls the last
    centimetres of every segment towards the junction they share, so the wood's own
    direction shows only a little way off it (short branches: their far half).
    """
    seq = nodes[::-1] if from_end else nodes
    p = skel.nodes[seq]
    acc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    total = acc[-1]
    s1 = min(reach_m, total)
    s0 = min(skip_m, 0.5 * s1)
    q = [np.array([np.interp(s_, acc, p[:, k]) for k in range(3)]) for s_ in (s0, s1)]
    d = q[1] - q[0]
    n = np.linalg.norm(d)
    if n < 1e-9:
        d, n = p[-1] - p[0], max(np.linalg.norm(p[-1] - p[0]), 1e-12)
    return d / n


def _branch_lengths(skel: Skeleton, brs: list[Branch]) -> np.ndarray:
    return np.array([np.linalg.norm(np.diff(skel.nodes[b.nodes], axis=0), axis=1).sum()
                     for b in brs])


def _end_node(b: Branch, side: int) -> int:
    return b.nodes[0] if side == 0 else b.nodes[-1]


def _end_direction(skel: Skeleton, b: Branch, side: int, reach_m: float) -> np.ndarray:
    return _direction(skel, b.nodes, side == 1, reach_m)


def _end_radius(skel: Skeleton, b: Branch, side: int) -> float:
    e = b.edges[:3] if side == 0 else b.edges[-3:]
    return float(np.mean(skel.radius[e]))


def _turn_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Turn (degrees) from arriving along -a to leaving along b: 0 when straight on."""
    return float(np.degrees(np.arccos(np.clip(-(a @ b), -1.0, 1.0))))


def greedy_pairs(cand: list[tuple[float, int, int]], allowed=None) -> list[tuple[int, int]]:
    """Pairs (p, q) from (cost, p, q) candidates, cheapest first, each item in one pair at
    most; `allowed(p, q)` is asked at the moment a pair would be taken."""
    done: set[int] = set()
    out = []
    for _, p, q in sorted(cand):
        if p in done or q in done or (allowed is not None and not allowed(p, q)):
            continue
        done |= {p, q}
        out.append((p, q))
    return out


def pair_junctions(skel: Skeleton, brs: list[Branch], bases: np.ndarray,
                   max_turn_deg: float = 45.0, radius_weight_deg: float = 20.0,
                   reach_m: float = 0.04, merge_m: float = 0.03) -> dict:
    """Which branch ends go on into which at each junction: straight on, like radius.

    Junction nodes joined by branches shorter than `merge_m` are one junction (two canes
    crossing off-centre make two forks a few millimetres apart). At each junction the ends
    are paired greedily by cost (turn in degrees + `radius_weight_deg` × |log radius
    ratio|), turns above `max_turn_deg` never; unpaired ends at a base are where canes
    start. Returns {(branch, side): ((branch, side), node path inside the junction)}.
    """
    length = _branch_lengths(skel, brs)
    ends_at: dict[int, list[tuple[int, int]]] = {}
    for i, b in enumerate(brs):
        for side in (0, 1):
            ends_at.setdefault(_end_node(b, side), []).append((i, side))
    # a cane passing over the cordon is two collinear ends at a base node: they pair too, while
    # canes that start together on a spur leave it side by side (a turn of 90° or more)
    junction = {v for v, es in ends_at.items() if len(es) >= 3 or (bases[v] and len(es) >= 2)}
    internal = {i for i, b in enumerate(brs) if length[i] < merge_m
                and b.nodes[0] in junction and b.nodes[-1] in junction and b.nodes[0] != b.nodes[-1]
                and not bases[b.nodes[0]] and not bases[b.nodes[-1]]}
    merged = DisjointSet(junction)
    for i in internal:
        merged.merge(brs[i].nodes[0], brs[i].nodes[-1])
    clusters = [sorted(c) for c in merged.subsets()]
    links = {}
    for members in clusters:
        ends = [(i, s) for v in members for i, s in ends_at[v] if i not in internal]
        dirs = [_end_direction(skel, brs[i], s, reach_m) for i, s in ends]
        rads = [_end_radius(skel, brs[i], s) for i, s in ends]
        cand = []
        for p in range(len(ends)):
            for q in range(p + 1, len(ends)):
                if ends[p][0] == ends[q][0]:
                    continue  # a loop's two ends
                turn = _turn_deg(dirs[p], dirs[q])
                if turn > max_turn_deg:
                    continue
                cost = turn + radius_weight_deg * abs(np.log(max(rads[p], 1e-5) / max(rads[q], 1e-5)))
                cand.append((cost, p, q))
        for p, q in greedy_pairs(cand):
            path = _internal_path(brs, internal, _end_node(brs[ends[p][0]], ends[p][1]),
                                  _end_node(brs[ends[q][0]], ends[q][1]))
            links[ends[p]] = (ends[q], path)
            links[ends[q]] = (ends[p], path[::-1])
    return links


def _internal_path(brs: list[Branch], internal: set[int], a: int, b: int) -> list[int]:
    """Nodes from a to b (both included) along the junction's short branches (BFS)."""
    if a == b:
        return [a]
    adj: dict[int, list[tuple[int, list[int]]]] = {}
    for i in internal:
        nodes = brs[i].nodes
        adj.setdefault(nodes[0], []).append((nodes[-1], nodes))
        adj.setdefault(nodes[-1], []).append((nodes[0], nodes[::-1]))
    prev: dict[int, tuple[int, list[int]]] = {a: (a, [a])}
    queue = [a]
    while queue:
        v = queue.pop(0)
        if v == b:
            break
        for w, seq in adj.get(v, []):
            if w not in prev:
                prev[w] = (v, seq)
                queue.append(w)
    if b not in prev:
        return [a, b]
    out = [b]
    v = b
    while v != a:
        u, seq = prev[v]
        out = list(seq[:-1]) + out
        v = u
    return out


def bridge_gaps(skel: Skeleton, brs: list[Branch], links: dict, bases: np.ndarray,
                bridge_m: float = 0.06, max_turn_deg: float = 30.0, reach_m: float = 0.04) -> dict:
    """Join a cane's free tip to a piece that goes on where it left off (occlusion gaps).

    A free end (a tip of the cane graph, not a base) is joined to another free end within
    `bridge_m` when the gap and the far piece both continue its direction within
    `max_turn_deg`; nearest first, never closing a chain onto itself. Adds to `links`
    (with an empty node path: the bridge is a straight segment).
    """
    ends_at: dict[int, list[tuple[int, int]]] = {}
    for i, b in enumerate(brs):
        for side in (0, 1):
            ends_at.setdefault(_end_node(b, side), []).append((i, side))
    free = [(i, s) for i, b in enumerate(brs) for s in (0, 1)
            if (i, s) not in links and len(ends_at[_end_node(b, s)]) == 1
            and not bases[_end_node(b, s)]]
    if len(free) < 2:
        return links
    pos = np.array([skel.nodes[_end_node(brs[i], s)] for i, s in free])
    out_dir = np.array([-_end_direction(skel, brs[i], s, reach_m) for i, s in free])
    # chains so far, so a bridge never closes one onto itself
    chains = DisjointSet(range(len(brs)))
    for (i, _), ((j, _), _) in links.items():
        chains.merge(i, j)
    cand = []
    cos_max = np.cos(np.radians(max_turn_deg))
    tree = cKDTree(pos)
    for p, q in tree.query_pairs(bridge_m):
        gap = pos[q] - pos[p]
        d = np.linalg.norm(gap)
        if d < 1e-9:
            continue
        g = gap / d
        # p's tip points across the gap, q's piece leaves along it (q's out_dir points back)
        if out_dir[p] @ g >= cos_max and -out_dir[q] @ g >= cos_max:
            cand.append((d, p, q))
    for p, q in greedy_pairs(cand, lambda p, q: not chains.connected(free[p][0], free[q][0])):
        a, b = free[p], free[q]
        chains.merge(a[0], b[0])
        links[a] = (b, [])
        links[b] = (a, [])
    return links


def trace_canes(skel: Skeleton, brs: list[Branch], links: dict, bases: np.ndarray,
                cordon_pts: np.ndarray) -> list[tuple[list[int], list[int], list[float], int | None, bool]]:
    """Canes as chains of branches joined by `links`, each walked from its base.

    Returns (node path, edge path (-1 for a bridged gap), radius per segment, parent index or
    None, attached) per cane, parents before their laterals: canes from the cordon
    (thickest base first), laterals (a chain whose end sits free at a junction another
    cane passes through), fragments (no base seen: walked from the end nearest the cordon).
    """
    nb = len(brs)
    seen = np.zeros(nb, bool)
    chains = []  # list of (ends, [(branch, side entered)])
    for i in range(nb):
        if seen[i]:
            continue
        # walk to one end of the chain (or round a loop), then collect forwards
        b, side = i, 0
        start = (i, 0)
        steps = 0
        while (b, side) in links and steps <= nb:
            (b, s2), _ = links[(b, side)]
            side = 1 - s2
            steps += 1
            if (b, side) == start:
                break
        start = (b, side)
        seq = []
        b, side = start
        while True:
            seen[b] = True
            seq.append((b, side))
            far = (b, 1 - side)
            if far not in links:
                break
            (b2, s2), _ = links[far]
            if seen[b2]:
                break
            b, side = b2, s2
        chains.append(seq)

    def ends_of(seq):
        (b0, s0), (b1, s1) = seq[0], seq[-1]
        return (b0, s0), (b1, 1 - s1)

    junction_nodes = {}
    for c, seq in enumerate(chains):
        for (b, side) in seq:
            far = (b, 1 - side)
            if far in links:
                for v in links[far][1]:
                    junction_nodes.setdefault(v, c)
                junction_nodes.setdefault(_end_node(brs[b], 1 - side), c)
    deg_at: dict[int, int] = {}
    for b in brs:
        for v in (b.nodes[0], b.nodes[-1]):
            deg_at[v] = deg_at.get(v, 0) + 1

    def walk(seq, reverse):
        if reverse:
            seq = [(b, 1 - s) for b, s in reversed(seq)]
        nodes, edges, rad = [], [], []
        for k, (b, side) in enumerate(seq):
            br = brs[b]
            bn = br.nodes if side == 0 else br.nodes[::-1]
            be = br.edges if side == 0 else br.edges[::-1]
            if k == 0:
                nodes.append(int(bn[0]))
            else:
                # through a junction: the nodes of its short branches; across a gap: a bridge
                path = links[(seq[k - 1][0], 1 - seq[k - 1][1])][1]
                for v in (path[1:] if path else [bn[0]]):
                    nodes.append(int(v))
                    edges.append(-1)
                    rad.append(rad[-1])
            for v, e in zip(bn[1:], be):
                nodes.append(int(v))
                edges.append(int(e))
                rad.append(float(skel.radius[e]))
        return nodes, edges, rad

    tree = cKDTree(cordon_pts) if len(cordon_pts) else None
    out, index_of = [], {}
    kind = []
    for c, seq in enumerate(chains):
        a, z = ends_of(seq)
        na, nz = _end_node(brs[a[0]], a[1]), _end_node(brs[z[0]], z[1])
        if bases[na] or bases[nz]:
            if bases[na] and bases[nz]:
                rev = _end_radius(skel, brs[z[0]], z[1]) > _end_radius(skel, brs[a[0]], a[1])
            else:
                rev = bool(bases[nz])
            kind.append((0, -(_end_radius(skel, brs[(z if rev else a)[0]], (z if rev else a)[1])), c, rev))
            continue
        lat_a = deg_at.get(na, 0) >= 2 and junction_nodes.get(na, c) != c
        lat_z = deg_at.get(nz, 0) >= 2 and junction_nodes.get(nz, c) != c
        if lat_a or lat_z:
            kind.append((1, 0.0, c, bool(lat_z and not lat_a)))
            continue
        if tree is not None:
            da, dz = tree.query(skel.nodes[[na, nz]])[0]
        else:
            da, dz = -skel.nodes[na, 2], -skel.nodes[nz, 2]
        kind.append((2, float(min(da, dz)), c, bool(dz < da)))
    kind.sort()
    pending = [k for k in kind if k[0] == 1]
    order = [k for k in kind if k[0] == 0]
    rest = [k for k in kind if k[0] == 2]

    def emit(k, parent, attached):
        _, _, c, rev = k
        nodes, edges, rad = walk(chains[c], rev)
        index_of[c] = len(out)
        out.append((nodes, edges, rad, parent, attached))

    def emit_laterals():
        changed = True
        while changed:
            changed = False
            for k in list(pending):
                _, _, c, rev = k
                a, z = ends_of(chains[c])
                start = z if rev else a
                host = junction_nodes.get(_end_node(brs[start[0]], start[1]))
                if host is not None and host in index_of:
                    pending.remove(k)
                    emit(k, index_of[host], out[index_of[host]][4])
                    changed = True

    for k in order:
        emit(k, None, True)
    emit_laterals()
    for k in rest:
        emit(k, None, False)
        emit_laterals()
    for k in pending:  # laterals of nothing traced (a loop of junctions): fragments
        emit(k, None, False)
    return out


def split_kinks(nodes_xyz: np.ndarray, kink_deg: float = 60.0, reach_m: float = 0.03
                ) -> list[int]:
    """Polyline vertex indices where the path turns by more than `kink_deg` (a cane bends
    smoothly; a kink is where a walk went from one cane onto another), measured between
    the directions over `reach_m` before and after each vertex."""
    p = np.asarray(nodes_xyz, np.float64)
    if len(p) < 3:
        return []
    acc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    cuts = []
    for i in range(1, len(p) - 1):
        a = np.array([np.interp(max(acc[i] - reach_m, 0.0), acc, p[:, k]) for k in range(3)])
        b = np.array([np.interp(min(acc[i] + reach_m, acc[-1]), acc, p[:, k]) for k in range(3)])
        u, v = p[i] - a, b - p[i]
        nu, nv = np.linalg.norm(u), np.linalg.norm(v)
        if nu < 1e-6 or nv < 1e-6:
            continue
        if np.degrees(np.arccos(np.clip(u @ v / (nu * nv), -1, 1))) > kink_deg:
            if not cuts or acc[i] - acc[cuts[-1]] > reach_m:
                cuts.append(i)
    return cuts


def base_on_axis(poly: np.ndarray, axis: cKDTree, axis_pts: np.ndarray, reach_m: float = 0.04,
                 back_m: float = 0.08, step_m: float = 0.002) -> np.ndarray:
    """Where a cane meets the cordon's axis: its first `reach_m` followed back up to
    `back_m` beyond its first point, to the axis point nearest that line (a cane leaves the
    wood at a slant, so the foot of the perpendicular from its first point lies off its
    base by up to the cordon's radius over the tangent of the angle)."""
    acc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    k = int(np.clip(np.searchsorted(acc, reach_m), 1, len(poly) - 1))
    d = poly[k] - poly[0]
    n = np.linalg.norm(d)
    if n < 1e-9:
        return axis_pts[axis.query(poly[0])[1]]
    t = np.arange(0.0, back_m + 1e-12, step_m)
    ray = poly[0] - np.outer(t, d / n)
    dist, j = axis.query(ray)
    return axis_pts[j[int(np.argmin(dist))]]


# ---- step 7: attribution ------------------------------------------------------------------
def attribute(base: np.ndarray, extent: tuple[float, float], margin_m: float = 0.0) -> int:
    """This vine when the base lies within the cordon's extent along the row, else the side."""
    lo, hi = extent
    if base[0] < lo - margin_m:
        return LEFT_NEIGHBOUR
    if base[0] > hi + margin_m:
        return RIGHT_NEIGHBOUR
    return THIS_VINE


# ---- the model ----------------------------------------------------------------------------
class CaneModel:
    """Skeleton -> canes: the steps of this module with named parameters (metres, degrees).

    internode_m: spacing of the estimated nodes (buds) along a cane (Concord default);
    vine_spacing_m: in-row vine spacing, bounding this vine's cordon where arms meet;
    cordon_radius_m: thickness that makes an unlabelled edge old wood;
    gap_m: gap along the wire that ends this vine's cordon;
    attach_m: how far from the cordon's surface a cane end still counts as its base;
    barb_m: side spikes shorter than this are removed before tracing;
    merge_m: junctions closer than this along the skeleton are one junction;
    max_turn_deg / radius_weight_deg: how a cane goes on through a junction;
    bridge_m: the longest gap (occlusion) a cane is followed across;
    kink_deg: a traced path turning sharper than this is split there (180: never);
    max_diameter_m: thicker traced paths are old wood or a tangle, not canes (Concord canes
    are pencil-thick, 7-10 mm; the odd bull cane reaches 15 mm);
    min_cane_m: traced pieces shorter than this are skeleton noise, not canes.
    """

    RANGES = {"internode_m": (0.02, 0.5), "vine_spacing_m": (0.5, 6.0),
              "cordon_radius_m": (0.002, 0.05), "gap_m": (0.005, 1.0), "attach_m": (0.0, 0.2),
              "barb_m": (0.0, 0.2), "merge_m": (0.0, 0.2),
              "max_turn_deg": (5.0, 120.0), "radius_weight_deg": (0.0, 200.0),
              "bridge_m": (0.0, 0.5), "kink_deg": (10.0, 180.0), "max_diameter_m": (0.002, 0.1),
              "min_cane_m": (0.0, 0.5)}

    def __init__(self, internode_m: float = CONCORD_INTERNODE_M,
                 vine_spacing_m: float = CONCORD_VINE_SPACING_M, cordon_radius_m: float = 0.009,
                 gap_m: float = 0.08, attach_m: float = 0.03, barb_m: float = 0.03,
                 merge_m: float = 0.03, max_turn_deg: float = 45.0,
                 radius_weight_deg: float = 20.0, bridge_m: float = 0.15,
                 kink_deg: float = 60.0, max_diameter_m: float = 0.016,
                 min_cane_m: float = 0.04):
        self.internode_m = internode_m
        self.vine_spacing_m = vine_spacing_m
        self.cordon_radius_m = cordon_radius_m
        self.gap_m = gap_m
        self.attach_m = attach_m
        self.barb_m = barb_m
        self.merge_m = merge_m
        self.max_turn_deg = max_turn_deg
        self.radius_weight_deg = radius_weight_deg
        self.bridge_m = bridge_m
        self.kink_deg = kink_deg
        self.max_diameter_m = max_diameter_m
        self.min_cane_m = min_cane_m
        for k, (lo, hi) in self.RANGES.items():
            check_number("cane model", k, getattr(self, k), lo, hi)

    def get_params(self) -> dict:
        return {k: getattr(self, k) for k in self.RANGES}

    def run(self, skel: Skeleton, points: np.ndarray | None = None,
            classes: np.ndarray | None = None, scan_id: str = "") -> VineCanes:
        """The per-cane model of one skeleton: the steps above, in order (no cuts yet).

        `points`, `classes`: the labelled skeleton input (cane and cordon points), for the
        edge classes; without them the classes come from thickness alone.
        """
        return _run(self, skel, points, classes, scan_id)


def cane_model(skel: Skeleton, points: np.ndarray | None = None, classes: np.ndarray | None = None,
               scan_id: str = "", **params) -> VineCanes:
    """`CaneModel(**params).run(...)`."""
    return CaneModel(**params).run(skel, points, classes, scan_id)


def _run(p: CaneModel, skel: Skeleton, points, classes, scan_id: str) -> VineCanes:
    if len(skel.edges) == 0:
        raise CaneError("empty skeleton")
    deg = np.bincount(skel.edges.ravel(), minlength=len(skel.nodes))
    if deg.max() < 3 and skel.n_clusters == 1:
        raise CaneError("a single cluster with no branching: no cordon with canes on it")
    ecls = edge_classes(skel, points, classes, cordon_radius_m=p.cordon_radius_m)
    trunk, arms = split_cordon(skel, ecls)
    lo, hi, trunk_x, z = cordon_extent(skel, arms, trunk, gap_m=p.gap_m,
                                       vine_spacing_m=p.vine_spacing_m)
    cane = ecls == F.CANE
    if not cane.any():
        raise CaneError("no cane edges in the skeleton")
    cordon = ecls == F.CORDON
    bases = base_nodes(skel, cane, cordon, attach_m=p.attach_m)
    cane = drop_barbs(skel, cane, bases, barb_m=p.barb_m)
    brs = branches(skel, cane, bases)
    links = pair_junctions(skel, brs, bases, max_turn_deg=p.max_turn_deg,
                           radius_weight_deg=p.radius_weight_deg, merge_m=p.merge_m)
    links = bridge_gaps(skel, brs, links, bases, bridge_m=p.bridge_m)
    cordon_pts, cordon_sid = edge_samples(skel.nodes, skel.edges[cordon], 0.01)
    cordon_r = skel.radius[cordon][cordon_sid]
    traced = trace_canes(skel, brs, links, bases, cordon_pts)
    axis = cKDTree(cordon_pts) if len(cordon_pts) else None
    canes: list[Cane] = []
    new_id: dict[int, int] = {}
    dropped = thick = 0
    pieces = []
    for k, (nodes, edges, rad, parent, attached) in enumerate(traced):
        cut = split_kinks(skel.nodes[nodes], p.kink_deg) if p.kink_deg < 180 else []
        bounds = [0, *cut, len(nodes) - 1]
        for j, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            # the part beyond a kink is another cane's: a fragment of its own
            pieces.append((k if j == 0 else None, nodes[a:b + 1], edges[a:b], rad[a:b],
                           parent if j == 0 else None, attached and j == 0))
    for k, nodes, edges, rad, parent, attached in pieces:
        poly = skel.nodes[nodes]
        rad = np.asarray(rad, np.float64)
        edges = np.asarray(edges, np.int64)
        if not attached and parent is None and axis is not None:
            # a piece split off at a kink, or walked from a junction, may still end on the
            # cordon: that end is its base
            d, j = axis.query(poly[[0, -1]])
            gap = d - cordon_r[j]
            if min(gap) <= p.attach_m:
                attached = True
                if gap[1] < gap[0]:
                    poly, rad, edges = poly[::-1], rad[::-1], edges[::-1]
        if attached and parent is None and axis is not None:
            # a cane starts on the cordon's axis (as the truth's do): the skeleton joins it
            # at the wood's surface or short of it, so its first direction is followed back
            # to where it passes closest to the axis
            base = base_on_axis(poly, axis, cordon_pts)
            if np.linalg.norm(base - poly[0]) > 1e-6:
                poly = np.vstack([base, poly])
                rad = np.concatenate([[rad[0]], rad])
                edges = np.concatenate([[-1], edges])
        length = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
        if length < p.min_cane_m:
            dropped += 1
            continue
        w = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        if 2 * np.sum(w * rad) / max(w.sum(), 1e-12) > p.max_diameter_m:
            thick += 1
            continue
        pid = new_id.get(parent) if parent is not None else None
        source = canes[pid].source_vine if pid is not None else attribute(poly[0], (lo, hi))
        if k is not None:
            new_id[k] = len(canes)
        canes.append(Cane(id=len(canes), parent=pid,
                          attached=bool(attached) and (parent is None or pid is not None),
                          source_vine=source, polyline=poly, radius=rad, edges=edges,
                          internode_m=p.internode_m))
    params = {**p.get_params(), "labels": points is not None and classes is not None}
    return VineCanes(scan_id=scan_id, canes=canes, cuts=[], cordon_extent_x=(lo, hi),
                     cordon_z_m=z, trunk_x_m=trunk_x, params=params, dropped_short=dropped,
                     dropped_thick=thick)
