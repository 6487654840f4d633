"""Tracing canes through a skeleton's cane edges (steps 4 and 6 of `skeleton.canes.decompose`).

    branches, drop_barbs   the cane edges as chains between junctions, tips and bases
    pair_junctions         which branch ends go on into which at each junction
    bridge_gaps            free tips joined across occlusion gaps
    trace_canes            chains of linked branches, each walked from its base
    split_kinks            where a traced path turns too sharply to be one cane

Data between the steps is plain: a list of `Branch` (node and edge indices) and a dict of
links {(branch, side): ((branch, side), node path)}.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.cluster.hierarchy import DisjointSet
from scipy.spatial import cKDTree

from vinedata.geometry import arc_lengths, points_at_arc, sample_segments

from skeleton.model import Skeleton

__all__ = ["Branch", "branches", "drop_barbs", "greedy_pairs", "pair_junctions", "bridge_gaps",
           "trace_canes", "split_kinks", "Piece", "adopt_fragments", "duplicate_tracks",
           "overlap_counts"]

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


# ---- step 6: tracing ----------------------------------------------------------------------
def _direction(skel: Skeleton, nodes: list[int], from_end: bool, reach_m: float,
               skip_m: float = 0.02) -> np.ndarray:
    """Unit direction of a branch leaving its end (`from_end`: its last node).

    Taken between the points `skip_m` and `reach_m` along it: the fit pulls the last
    centimetres of every segment towards the junction they share, so the wood's own
    direction shows only a little way off it (short branches: their far half).
    """
    p = skel.nodes[nodes[::-1] if from_end else nodes]
    s1 = min(reach_m, arc_lengths(p)[-1])
    q0, q1 = points_at_arc(p, [min(skip_m, 0.5 * s1), s1])
    d = q1 - q0
    n = np.linalg.norm(d)
    if n < 1e-9:
        d, n = p[-1] - p[0], max(np.linalg.norm(p[-1] - p[0]), 1e-12)
    return d / n


def _ends_at(brs: list[Branch]) -> dict[int, list[tuple[int, int]]]:
    """Node -> the (branch, side) ends that meet there."""
    out: dict[int, list[tuple[int, int]]] = {}
    for i, b in enumerate(brs):
        for side in (0, 1):
            out.setdefault(_end_node(b, side), []).append((i, side))
    return out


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
    ends_at = _ends_at(brs)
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
    ends_at = _ends_at(brs)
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
    chains = []  # per chain, its branches in order: [(branch, side entered at)]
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
    deg_at = {v: len(es) for v, es in _ends_at(brs).items()}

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
    acc = arc_lengths(p)
    inner = p[1:-1]
    u = inner - points_at_arc(p, acc[1:-1] - reach_m)
    v = points_at_arc(p, acc[1:-1] + reach_m) - inner
    nu, nv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
    ok = (nu >= 1e-6) & (nv >= 1e-6)
    cos = np.einsum("ij,ij->i", u, v) / np.maximum(nu * nv, 1e-12)
    sharp = ok & (np.degrees(np.arccos(np.clip(cos, -1, 1))) > kink_deg)
    cuts: list[int] = []
    for i in np.nonzero(sharp)[0] + 1:  # one cut per kink, not one per vertex around it
        if not cuts or acc[i] - acc[cuts[-1]] > reach_m:
            cuts.append(int(i))
    return cuts


class Piece(NamedTuple):
    """One traced piece of cane, as `decompose._run` carries it between the steps."""

    trace: int | None  # index of the traced path it starts (None: split off at a kink)
    nodes: list  # skeleton node indices, base first
    edges: list  # skeleton edge per step (-1: a bridged gap)
    radius: list  # radius per step
    parent: int | None  # trace index of the cane a lateral leaves
    attached: bool  # its base is on the cordon

    @property
    def fragment(self) -> bool:
        return not self.attached and self.parent is None


def adopt_fragments(skel: Skeleton, pieces: list[Piece], bridge_m: float = 0.15,
                    max_turn_deg: float = 45.0, reach_m: float = 0.04, touch_m: float = 0.02,
                    fragment_tips: bool = False) -> tuple[list[Piece], dict[int, int]]:
    """Append each fragment (no base seen) to the cane whose tip it goes on from.

    Where the skeleton breaks a cane (occlusion, stereo noise, a crossing the walk turned
    at), its base part ends short and the rest is traced as a fragment starting a few
    centimetres on, or as a lateral of a cane it touches there. A fragment end (or a
    lateral's base) within `bridge_m` of a cane's tip is joined to it when
    the fragment leaves in the tip's direction (turn within `max_turn_deg`) and, for gaps
    over `touch_m`, the gap itself runs along both; nearest and straightest first, one
    fragment per tip, repeated so a cane can take a chain of them. Unlike `bridge_gaps`
    (free ends of the cane graph), this also joins ends that stop at a junction.

    `fragment_tips`: join fragments to each other instead, a fragment's last node as its
    tip (a cane broken twice above a hidden base is two fragments end to end; neither has
    a tip of a cane to go on from). Run after the canes have taken theirs.

    Returns the pieces left and {adopted piece's trace index: its adopter's}, for the
    parents of laterals.
    """
    pieces = list(pieces)
    alias: dict[int, int] = {}
    cos_max = np.cos(np.radians(max_turn_deg))
    alive = np.ones(len(pieces), bool)
    xyz = skel.nodes
    for _ in range(len(pieces)):
        live = [i for i in range(len(pieces)) if alive[i] and len(pieces[i].nodes) >= 2]
        if fragment_tips:
            tips = [i for i in live if pieces[i].fragment]
            frags = tips
        else:
            tips = [i for i in live if not pieces[i].fragment]
            # fragments (either end) and laterals (by their base: one that leaves straight on
            # from a cane's tip is that cane going on, not a side shoot of the cane it touches)
            frags = [j for j in live if pieces[j].fragment or pieces[j].parent is not None]
        if not tips or not frags:
            break
        ends = np.array([xyz[pieces[j].nodes[s]] for j in frags for s in (0, -1)])
        tree = cKDTree(ends)
        cand = []
        for i in tips:
            a = pieces[i]
            tip = xyz[a.nodes[-1]]
            out = -_direction(skel, a.nodes, True, reach_m)
            for e in tree.query_ball_point(tip, bridge_m):
                j, tail = frags[e // 2], e % 2 == 1
                b = pieces[j]
                if j == i or (tail and b.parent is not None) or \
                        (a.parent is not None and a.parent == b.trace):
                    continue  # itself, a lateral's free end, the cane the tip grows from
                fin = _direction(skel, b.nodes, tail, reach_m)
                if out @ fin < cos_max:
                    continue
                gap = ends[e] - tip
                d = float(np.linalg.norm(gap))
                if d > touch_m and ((gap @ out) / d < cos_max or (gap @ fin) / d < cos_max):
                    continue
                # centimetres of gap plus the turn (in degrees over 10): nearest, straightest
                turn = float(np.degrees(np.arccos(np.clip(out @ fin, -1.0, 1.0))))
                cand.append((100 * d + turn / 10, i, j, tail))
        taken: set[int] = set()
        joined = 0
        for _, i, j, tail in sorted(cand, key=lambda c: c[0]):
            if not alive[i] or not alive[j] or i in taken or j in taken:
                continue
            a, b = pieces[i], pieces[j]
            nodes, edges, rad = (b.nodes[::-1], b.edges[::-1], b.radius[::-1]) if tail \
                else (b.nodes, b.edges, b.radius)
            if nodes[0] == a.nodes[-1]:  # they share the tip's node: no gap to bridge
                pieces[i] = a._replace(nodes=list(a.nodes) + list(nodes[1:]),
                                       edges=list(a.edges) + list(edges),
                                       radius=list(a.radius) + list(rad))
            else:
                pieces[i] = a._replace(
                    nodes=list(a.nodes) + list(nodes), edges=list(a.edges) + [-1] + list(edges),
                    radius=list(a.radius) + [0.5 * (float(a.radius[-1]) + float(rad[0]))] + list(rad))
            alive[j] = False
            taken |= {i, j}  # one join per tip a round: its new tip is looked at next
            if b.trace is not None and a.trace is not None:
                alias[b.trace] = a.trace
            joined += 1
        if not joined:
            break
    # an alias of an alias resolves to the piece that holds both
    for k in list(alias):
        while alias[k] in alias:
            alias[k] = alias[alias[k]]
    return [p for p, ok in zip(pieces, alive) if ok], alias


def overlap_counts(tree: cKDTree, owner: np.ndarray, samples: np.ndarray, tol_m: float,
                   n_owners: int) -> np.ndarray:
    """Per owner, how many of `samples` have one of its samples within `tol_m` (`tree` holds
    every owner's samples, `owner` says whose each is): the length two polylines share."""
    hits = np.zeros(n_owners)
    for nb in tree.query_ball_point(samples, tol_m):
        if nb:
            hits[np.unique(owner[nb])] += 1
    return hits


def duplicate_tracks(polylines: list[np.ndarray], dup_m: float = 0.015, dup_share: float = 0.3,
                     keep: np.ndarray | None = None, step_m: float = 0.005) -> np.ndarray:
    """Flags of the canes that are the same wood as a longer cane, traced a second time.

    A stereo cloud can hold a cane twice (two views' surfaces a few millimetres apart,
    never merged by registration) and the skeleton then carries a second strand beside the
    first; traced, it is a short cane running alongside a longer one. A cane with at least
    `dup_share` of its length within `dup_m` of one longer cane is flagged; `keep` (e.g.
    canes other canes grow from) are never flagged. Length-weighted (samples `step_m` apart).
    """
    n = len(polylines)
    flags = np.zeros(n, bool)
    if n < 2:
        return flags
    samples = [sample_segments(p[:-1], p[1:], step_m, midpoints=True)[0] for p in polylines]
    length = np.array([arc_lengths(p)[-1] for p in polylines])
    owner = np.concatenate([np.full(len(s), i) for i, s in enumerate(samples)])
    tree = cKDTree(np.concatenate(samples))
    for i in np.argsort(length):  # shortest first: the longer cane of a pair survives
        if (keep is not None and keep[i]) or not len(samples[i]):
            continue
        hits = overlap_counts(tree, owner, samples[i], dup_m, n)
        hits[(length <= length[i]) | flags] = 0  # only a longer cane, still standing
        if hits.max() >= dup_share * len(samples[i]):
            flags[i] = True
    return flags
