"""Canes from a skeleton, one function per step (issue 16; the paper's future work).

    edge_classes     cane or cordon per skeleton edge (the cloud's labels, else thickness)
    split_cordon     the cordon's edges into trunk (near-vertical) and arms (along the wire)
    cordon_height    the cordon's height: its arms' median z
    trunk_top        where the trunk forks into its arms (the vine's first branching)
    cordon_extent    this vine's cordon along the row: from its trunk to the vine boundary
    branches         the cane edges as chains between junctions, tips and cordon contacts
                     (`skeleton.canes.trace`, with the tracing steps)
    base_nodes       where canes start: cane nodes on or against the cordon
    trace_canes      walk each cane from its base, straight on through crossings and gaps
                     (`skeleton.canes.trace`: pair_junctions, bridge_gaps, split_kinks);
                     fragments onto the canes they continue and onto each other
                     (`adopt_fragments`)
    root_fragments   a fragment that ends on or starts close to the cordon starts on it
    cordon_axis      the cordon's axis without the bumps where canes join it
    base_on_axis     where a cane meets the cordon's axis
    silhouette_radius the cordon's radius at a base from its width in each camera's view
    attribute        this vine / left / right neighbour, from where the base sits
    CaneModel.run    the steps above in order -> `VineCanes` (cuts by a rule: `rules`)

A skeleton is a forest of line segments that meet at shared nodes (`skeleton.model`). Canes
cross and touch, so a junction of the graph is not always a branching of the plant: a cane
goes on through a junction along the branch that continues its direction and radius best
(turn within `max_turn_deg`); what is left at a junction is a lateral of the cane that
passes there, or another cane crossing it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.geometry import arc_lengths, edge_samples, points_at_arc

from skeleton.canes.model import (LEFT_NEIGHBOUR, RIGHT_NEIGHBOUR, THIS_VINE, Cane, VineCanes,
                                  cane_samples, check_number, surface_offset)
from skeleton.canes.trace import (Piece, adopt_fragments, bridge_gaps, branches, drop_barbs,
                                  duplicate_tracks, pair_junctions, split_kinks, trace_canes)
from skeleton.model import Skeleton

__all__ = ["CaneError", "CaneModel", "edge_classes", "split_cordon", "cordon_height",
           "cordon_extent", "trunk_top", "stubs", "root_fragments", "branches", "base_nodes",
           "cordon_axis", "base_on_axis", "trace_canes", "attribute", "point_views",
           "silhouette_radius", "model_inputs", "CONCORD_INTERNODE_M", "CONCORD_VINE_SPACING_M"]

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
    pts, sid = edge_samples(skel.nodes, skel.edges, step_m, midpoints=True)
    r = skel.radius[sid] + margin_m
    # points near each sample, all and cordon only, summed per edge
    n_all = np.bincount(sid, cKDTree(points[keep]).query_ball_point(pts, r, return_length=True),
                        minlength=m)
    cord = keep & (classes == F.CORDON)
    n_cordon = np.bincount(sid, cKDTree(points[cord]).query_ball_point(pts, r, return_length=True),
                           minlength=m) if cord.any() else np.zeros(m)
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


# ---- step 3: this vine's cordon ---------------------------------------------------------
MIN_ARM = 0.3  # of the vine spacing: shorter arms than this are not seen in a trained vineyard
TRUNK_WINDOW_M = 0.4  # how far from the post (x = 0) this vine's trunk may stand


def cordon_height(skel: Skeleton, arms: np.ndarray, step_m: float = 0.01) -> float:
    """The cordon's height: the median z of its arms, sampled every `step_m` along them."""
    if not arms.any():
        raise CaneError("no cordon found (no thick, near-horizontal old wood in the skeleton)")
    pts, _ = edge_samples(skel.nodes, skel.edges[arms], step_m, midpoints=True)
    return float(np.median(pts[:, 2]))


def cordon_extent(skel: Skeleton, arms: np.ndarray, top: np.ndarray | None, gap_m: float = 0.08,
                  vine_spacing_m: float = CONCORD_VINE_SPACING_M, step_m: float = 0.01
                  ) -> tuple[float, float]:
    """This vine's cordon along the row: (x_lo, x_hi); `arms` not empty (`cordon_height`).

    A neighbour's arm is a separate piece of wood along the same wire, so on each side of
    the trunk's top (`top`, from `trunk_top`; None when no trunk is seen: then x = 0, the
    post) this vine's cordon ends at a gap of at least `gap_m` in the arms' coverage of x.
    Occlusion makes gaps too, so the gap taken is the one nearest half a vine spacing out
    (where the arms of two vines meet), among those beyond MIN_ARM spacings; with none
    there, the cordon ends half a spacing out.
    """
    pts, _ = edge_samples(skel.nodes, skel.edges[arms], step_m, midpoints=True)
    x0 = float(top[0]) if top is not None else 0.0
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

    return side(-1), side(1)


def trunk_top(skel: Skeleton, trunk: np.ndarray, arms: np.ndarray, cordon_z: float,
              fork_m: float = 0.2) -> np.ndarray | None:
    """Where this vine's trunk forks into its arms, within TRUNK_WINDOW_M of the post (the
    trunk stands beside it, at the frame's x = 0: steep old wood further out is a
    neighbour's arm bending or a mislabelled cane); None when no trunk is seen there.

    A trunk forks below the wire and its arms rise to it, so the steep first centimetres
    of an arm read as trunk: the highest trunk node lies up to 10 cm above and beside the
    fork. The fork is the lowest trunk node within `fork_m` below the cordon's height
    (`cordon_height`) that an arm leaves or where the trunk itself branches (three trunk
    edges: both arms steep at first); without one, the highest trunk node.
    """
    if not trunk.any():
        return None
    tn = np.unique(skel.edges[trunk])
    tn = tn[np.abs(skel.nodes[tn, 0]) <= TRUNK_WINDOW_M]
    if not len(tn):
        return None
    branches = np.bincount(skel.edges[trunk].ravel(), minlength=len(skel.nodes)) >= 3
    branches[skel.edges[arms].ravel()] = True
    z = skel.nodes[tn, 2]
    fork = tn[branches[tn] & (z >= cordon_z - fork_m) & (z <= cordon_z)]
    if len(fork):
        return skel.nodes[fork[np.argmin(skel.nodes[fork, 2])]].copy()
    return skel.nodes[tn[np.argmax(z)]].copy()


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
    near = np.nonzero(cane_nodes & (deg != 2) & ~on)[0]  # cane ends and junctions
    if len(near):
        pts, sid = edge_samples(skel.nodes, skel.edges[cordon], step_m)
        d, j = cKDTree(pts).query(skel.nodes[near])
        r = skel.radius[cordon][sid[j]]
        on[near[d - r <= attach_m]] = True
    return on


def base_on_axis(poly: np.ndarray, axis: cKDTree, axis_pts: np.ndarray, reach_m: float = 0.04,
                 back_m: float = 0.08, step_m: float = 0.002) -> np.ndarray:
    """Where a cane meets the cordon's axis: its first `reach_m` followed back up to
    `back_m` beyond its first point, to the axis point nearest that line (a cane leaves the
    wood at a slant, so the foot of the perpendicular from its first point lies off its
    base by up to the cordon's radius over the tangent of the angle)."""
    d = points_at_arc(poly, reach_m) - poly[0]
    n = np.linalg.norm(d)
    if n < 1e-9:
        return axis_pts[axis.query(poly[0])[1]]
    ray = poly[0] - np.outer(np.arange(0.0, back_m + 1e-12, step_m), d / n)
    dist, j = axis.query(ray)
    return axis_pts[j[int(np.argmin(dist))]]


def cordon_axis(skel: Skeleton, cordon: np.ndarray, arms: np.ndarray | None = None,
                step_m: float = 0.01, window_m: float = 0.1) -> np.ndarray:
    """Samples along the cordon's axis: its edges, with each node where canes join it taken
    out (A-J-B becomes A-B where J is shared with other edges and has two cordon edges).

    The joint line fit places a node shared by the cordon and a cane between the two lines,
    towards the wood's surface where the cane leaves it: the cordon's polyline has a bump
    there of up to its radius (2-3 cm), and a base looked for on it lands on the surface.
    Where canes leave a spur together the pull spans several nodes, so the samples of the
    `arms` (old wood along the row, x) also take the median height and depth (y, z) of the
    arm samples within `window_m` along the row (and 0.1 m across it): a bump that covers less
    than half of a window is removed.
    """
    e = skel.edges[cordon]
    n = len(skel.nodes)
    if len(e) == 0:
        return np.zeros((0, 3))
    cdeg = np.bincount(e.ravel(), minlength=n)
    other = np.zeros(n, bool)
    other[skel.edges[~cordon].ravel()] = True
    bump = (cdeg == 2) & other
    nbr: dict[int, list[int]] = {}
    for a, b in e:
        nbr.setdefault(int(a), []).append(int(b))
        nbr.setdefault(int(b), []).append(int(a))
    out = set()
    for a, b in e:
        for u, v in ((int(a), int(b)), (int(b), int(a))):
            if bump[u]:
                continue
            prev, w, steps = u, v, 0
            while bump[w] and steps < len(e):  # through the bumps to the next plain node
                prev, w = w, next(x for x in nbr[w] if x != prev)
                steps += 1
            if not bump[w]:
                out.add((min(u, w), max(u, w)))
    if bump[e].all(axis=1).any():  # a loop of bumps only: its edges as they are
        out |= {(int(min(a, b)), int(max(a, b))) for a, b in e[bump[e].all(axis=1)]}
    ax = np.array(sorted(out), np.int64).reshape(-1, 2)
    ax = ax[ax[:, 0] != ax[:, 1]]
    if len(ax) == 0:
        ax = e
    pts, sid = edge_samples(skel.nodes, ax, step_m)
    if arms is None or not arms.any() or window_m <= 0:
        return pts
    arm_nodes = np.zeros(n, bool)
    arm_nodes[skel.edges[arms].ravel()] = True
    a = arm_nodes[ax].all(axis=1)[sid]
    if a.sum() < 3:
        return pts
    ap = pts[a]
    tree = cKDTree(ap)
    smooth = ap.copy()
    for i, nb in enumerate(tree.query_ball_point(ap, np.hypot(window_m, 0.1))):
        nb = np.asarray(nb)
        nb = nb[(np.abs(ap[nb, 0] - ap[i, 0]) <= window_m)
                & (np.linalg.norm(ap[nb, 1:] - ap[i, 1:], axis=1) <= 0.1)]
        smooth[i, 1:] = np.median(ap[nb, 1:], axis=0)
    pts = pts.copy()
    pts[a] = smooth
    return pts


def stubs(canes: list[Cane], tip_degree: np.ndarray, stub_m: float = 0.2) -> np.ndarray:
    """Flags of the canes that are a cane's first centimetres with its way on lost.

    A cane from the cordon shorter than `stub_m` whose tip is a junction of the skeleton
    does not end there: its wood goes on through the junction along a path the tracing
    could not tell from the other canes meeting there (nothing joined it back). Its length,
    node count and source are unknown, so it is not reported as a cane. Canes with a free
    tip (a short cane, or one whose far part is occluded) stay.
    """
    return np.array([c.attached and c.parent is None and c.length_m < stub_m and d >= 3
                     for c, d in zip(canes, tip_degree)], bool)


def root_fragments(skel: Skeleton, pieces: list[Piece], near: cKDTree, cordon_r: np.ndarray,
                   reach_m: float, min_length_m: float = 0.0) -> list[Piece]:
    """Fragments with an end within `reach_m` of the cordon's surface start there: attached,
    that end first (`near`: the cordon's samples, `cordon_r` their radii; `base_on_axis`
    then carries the base to the axis). Pieces shorter than `min_length_m` are left alone.

    Run twice. Before `adopt_fragments`, with `attach_m`: a piece split off at a kink, or
    walked from a junction, may still end on the wood. After it, with `hidden_base_m` and
    `hidden_min_m` (the hidden bases): a cane's first centimetres are where canes crowd,
    cross and leave the wood together, and where the cordon hides them from one camera or
    the other, so the skeleton starts the cane a few centimetres out, as a fragment no
    other step claimed (no cane's tip it goes on from, no fragment before it); one long
    enough to be a cane rather than a spike of the wood, whose nearer end is that close,
    is that cane. After adoption, so that a piece another cane goes on into stays that
    cane's.
    """
    out = list(pieces)
    for i, pc in enumerate(pieces):
        if not pc.fragment or len(pc.nodes) < 2:
            continue
        xyz = skel.nodes[pc.nodes]
        if min_length_m > 0 and arc_lengths(xyz)[-1] < min_length_m:
            continue
        d, j = near.query(xyz[[0, -1]])
        gap = d - cordon_r[j]
        if gap.min() > reach_m:
            continue
        if gap[1] < gap[0]:
            pc = pc._replace(nodes=pc.nodes[::-1], edges=pc.edges[::-1], radius=pc.radius[::-1])
        out[i] = pc._replace(attached=True)
    return out


# ---- the wood's surface at a base -----------------------------------------------------------
def point_views(provenance: np.ndarray, poses: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(camera index per point (N,), camera centres (C, 3)) of a clouds file's points, from
    their `provenance` (pair index, position, row, column) and the cloud's camera-to-world
    `poses` (pair -> (7, 4, 4)); a pair without poses has NaN centres."""
    prov = np.asarray(provenance)
    centres = np.full((len(F.PAIRS) * F.N_POSITIONS, 3), np.nan)
    for i, pair in enumerate(F.PAIRS):
        if pair in poses:
            c = np.asarray(poses[pair], np.float64)[:, :3, 3]
            centres[i * F.N_POSITIONS:i * F.N_POSITIONS + len(c)] = c
    cam = prov[:, 0].astype(np.int64) * F.N_POSITIONS + prov[:, 1].astype(np.int64)
    return cam, centres


def silhouette_radius(base: np.ndarray, axis_dir: np.ndarray, points: np.ndarray,
                      camera: np.ndarray, centres: np.ndarray, window_m: float = 0.06,
                      min_points: int = 15, tree: cKDTree | None = None) -> float:
    """The wood's radius at `base` (on its axis, along `axis_dir`) from its width as each
    camera saw it; NaN when no camera has `min_points` of `points` within `window_m`.

    A camera's pixels sample the wood evenly across its silhouette, so the points' offsets
    along the lateral direction (across the axis and the line of sight) are uniform on
    [-r, r] and their interquartile range is r. Depth errors run along the line of sight and
    barely move that offset, where they pull a circle fitted to the visible half towards the
    camera (the cordon's fitted radius runs about 6 mm low at `small`). The median over the
    cameras is returned. `tree`: a `cKDTree` of `points`, for many bases.

    `vinedata.clouds.pole.silhouette_centre` reads a post's radius the same way from the
    1st-99th percentile width; near a cane's base that width takes in the cane's own points
    and the next cane's (offset error 0.8 mm median but 7.1 mm p90 against 1.4 / 5.0 with the
    interquartile range, spur cuts 1.29 against 1.25 cm on the 12 scans of docs/canes.md).
    """
    base = np.asarray(base, np.float64)
    d = np.asarray(axis_dir, np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    near = (np.asarray(tree.query_ball_point(base, window_m), np.int64) if tree is not None
            else np.flatnonzero(np.linalg.norm(points - base, axis=1) <= window_m))
    cams = camera[near]
    est = []
    for k in np.unique(cams):
        q = points[near[cams == k]]
        if len(q) < min_points or not np.isfinite(centres[k]).all():
            continue
        lat = np.cross(d, base - centres[k])
        n = np.linalg.norm(lat)
        if n < 1e-9:
            continue
        lo, hi = np.percentile((q - base) @ (lat / n), [25, 75])
        est.append(hi - lo)
    return float(np.median(est)) if est else float("nan")


def model_inputs(cloud) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """What `CaneModel.run` takes from a scan's fused cloud (`vinedata.clouds.file.ScanCloud`):
    its cane and cordon points (`skeleton.io.skeleton_input`, in its order), their classes,
    and their `views`."""
    from skeleton.io import SKELETON_CLASSES, skeleton_input

    keep = cloud.mask(*SKELETON_CLASSES)
    return (skeleton_input(cloud), cloud.classes[keep],
            point_views(cloud.provenance[keep], cloud.poses))


def _axis_direction(axis_pts: np.ndarray, at: np.ndarray, window_m: float = 0.1) -> np.ndarray:
    """The cordon axis' direction near `at`: the principal axis of its samples within
    `window_m` (along the row, x, where fewer than three are)."""
    q = axis_pts[np.linalg.norm(axis_pts - at, axis=1) <= window_m]
    if len(q) < 3:
        return np.array([1.0, 0.0, 0.0])
    return np.linalg.svd(q - q.mean(axis=0), full_matrices=False)[2][0]


# ---- step 7: attribution ------------------------------------------------------------------
def attribute(base: np.ndarray, extent: tuple[float, float]) -> int:
    """This vine when the base lies within the cordon's extent along the row, else the side.

    Only where the cane attaches decides; how (which way it leans at its base) is not used.
    """
    lo, hi = extent
    if base[0] < lo:
        return LEFT_NEIGHBOUR
    if base[0] > hi:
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
    axis_window_m: the run along the row over which the cordon's axis is taken as the
    median of its skeleton (`cordon_axis`), where bases are placed;
    barb_m: side spikes shorter than this are removed before tracing;
    merge_m: junctions closer than this along the skeleton are one junction;
    max_turn_deg / radius_weight_deg: how a cane goes on through a junction;
    bridge_m: the longest gap (occlusion) a cane is followed across;
    kink_deg: a traced path turning sharper than this is split there (180: never);
    max_diameter_m: thicker traced paths are old wood or a tangle, not canes (Concord canes
    are pencil-thick, 7-10 mm; the odd bull cane reaches 15 mm);
    min_cane_m: traced pieces shorter than this are skeleton noise, not canes;
    adopt_m / adopt_turn_deg: a fragment within this of a cane's tip, leaving in its
    direction, is that cane going on (`adopt_fragments`);
    chain_m: fragments end to end within this (the same turn) are one fragment (0: never);
    hidden_base_m / hidden_min_m: a fragment at least hidden_min_m long whose nearer end
    lies within hidden_base_m of the cordon's surface starts on it (`root_fragments`; 0: never).
    """

    RANGES = {"internode_m": (0.02, 0.5), "vine_spacing_m": (0.5, 6.0),
              "cordon_radius_m": (0.002, 0.05), "gap_m": (0.005, 1.0), "attach_m": (0.0, 0.2),
              "axis_window_m": (0.0, 0.5),
              "barb_m": (0.0, 0.2), "merge_m": (0.0, 0.2),
              "max_turn_deg": (5.0, 120.0), "radius_weight_deg": (0.0, 200.0),
              "bridge_m": (0.0, 0.5), "kink_deg": (10.0, 180.0), "max_diameter_m": (0.002, 0.1),
              "min_cane_m": (0.0, 0.5), "adopt_m": (0.0, 0.5), "adopt_turn_deg": (5.0, 120.0),
              "dup_m": (0.0, 0.1), "dup_share": (0.0, 1.0), "stub_m": (0.0, 1.0),
              "chain_m": (0.0, 0.5), "hidden_base_m": (0.0, 0.3), "hidden_min_m": (0.0, 1.0)}

    def __init__(self, internode_m: float = CONCORD_INTERNODE_M,
                 vine_spacing_m: float = CONCORD_VINE_SPACING_M, cordon_radius_m: float = 0.009,
                 gap_m: float = 0.08, attach_m: float = 0.03, axis_window_m: float = 0.1,
                 barb_m: float = 0.03,
                 merge_m: float = 0.03, max_turn_deg: float = 45.0,
                 radius_weight_deg: float = 20.0, bridge_m: float = 0.15,
                 kink_deg: float = 60.0, max_diameter_m: float = 0.016,
                 min_cane_m: float = 0.04, adopt_m: float = 0.10, adopt_turn_deg: float = 45.0,
                 dup_m: float = 0.015, dup_share: float = 0.3, stub_m: float = 0.2,
                 chain_m: float = 0.10, hidden_base_m: float = 0.08,
                 hidden_min_m: float = 0.15):
        self.internode_m = internode_m
        self.vine_spacing_m = vine_spacing_m
        self.cordon_radius_m = cordon_radius_m
        self.gap_m = gap_m
        self.attach_m = attach_m
        self.axis_window_m = axis_window_m
        self.barb_m = barb_m
        self.merge_m = merge_m
        self.max_turn_deg = max_turn_deg
        self.radius_weight_deg = radius_weight_deg
        self.bridge_m = bridge_m
        self.kink_deg = kink_deg
        self.max_diameter_m = max_diameter_m
        self.min_cane_m = min_cane_m
        self.adopt_m = adopt_m
        self.adopt_turn_deg = adopt_turn_deg
        self.dup_m = dup_m
        self.dup_share = dup_share
        self.stub_m = stub_m
        self.chain_m = chain_m
        self.hidden_base_m = hidden_base_m
        self.hidden_min_m = hidden_min_m
        for k, (lo, hi) in self.RANGES.items():
            check_number("cane model", k, getattr(self, k), lo, hi)

    def get_params(self) -> dict:
        return {k: getattr(self, k) for k in self.RANGES}

    def run(self, skel: Skeleton, points: np.ndarray | None = None,
            classes: np.ndarray | None = None, scan_id: str = "",
            views: tuple[np.ndarray, np.ndarray] | None = None) -> VineCanes:
        """The per-cane model of one skeleton: the steps above, in order (no cuts yet).

        `points`, `classes`: the labelled skeleton input (cane and cordon points), for the
        edge classes; without them the classes come from thickness alone. `views`: the
        camera of each point and the camera centres (`point_views`), for the cordon's radius
        at each base from its silhouette (`silhouette_radius`); without them, or where too
        few cordon points are seen, the skeleton's radius.
        """
        return _run(self, skel, points, classes, scan_id, views)


def _run(p: CaneModel, skel: Skeleton, points, classes, scan_id: str, views=None) -> VineCanes:
    if len(skel.edges) == 0:
        raise CaneError("empty skeleton")
    deg = np.bincount(skel.edges.ravel(), minlength=len(skel.nodes))
    if deg.max() < 3 and skel.n_clusters == 1:
        raise CaneError("a single cluster with no branching: no cordon with canes on it")
    ecls = edge_classes(skel, points, classes, cordon_radius_m=p.cordon_radius_m)
    trunk, arms = split_cordon(skel, ecls)
    z = cordon_height(skel, arms)
    top = trunk_top(skel, trunk, arms, z)
    lo, hi = cordon_extent(skel, arms, top, gap_m=p.gap_m, vine_spacing_m=p.vine_spacing_m)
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
    axis_pts = cordon_axis(skel, cordon, arms, window_m=p.axis_window_m)
    axis = cKDTree(axis_pts) if len(axis_pts) else None
    near = cKDTree(cordon_pts) if len(cordon_pts) else None
    sil = None  # the cordon's labelled points with their cameras, for silhouette radii
    if views is not None and points is not None and classes is not None and axis is not None:
        on = np.asarray(classes) == F.CORDON
        cam, centres = views
        sil_pts = np.asarray(points, np.float64)[on]
        sil = dict(points=sil_pts, camera=np.asarray(cam)[on], centres=centres,
                   tree=cKDTree(sil_pts) if len(sil_pts) else None)
    canes: list[Cane] = []
    new_id: dict[int, int] = {}
    dropped = thick = 0
    pieces: list[Piece] = []
    tip_degree: list[int] = []  # per cane, the skeleton degree of its tip's node
    for k, (nodes, edges, rad, parent, attached) in enumerate(traced):
        cut = split_kinks(skel.nodes[nodes], p.kink_deg) if p.kink_deg < 180 else []
        bounds = [0, *cut, len(nodes) - 1]
        for j, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            # the part beyond a kink is another cane's: a fragment of its own
            pieces.append(Piece(k if j == 0 else None, nodes[a:b + 1], edges[a:b], rad[a:b],
                                parent if j == 0 else None, attached and j == 0))
    if axis is not None:
        # a piece split off at a kink, or walked from a junction, may still end on the
        # cordon: that end is its base
        pieces = root_fragments(skel, pieces, near, cordon_r, p.attach_m)
    alias: dict[int, int] = {}
    if p.adopt_m > 0:
        pieces, alias = adopt_fragments(skel, pieces, bridge_m=p.adopt_m,
                                        max_turn_deg=p.adopt_turn_deg)
    if p.chain_m > 0:
        pieces, chained = adopt_fragments(skel, pieces, bridge_m=p.chain_m,
                                          max_turn_deg=p.adopt_turn_deg, fragment_tips=True)
        alias.update(chained)
    if p.hidden_base_m > 0 and axis is not None:
        # a base hidden from the cameras
        pieces = root_fragments(skel, pieces, near, cordon_r, p.hidden_base_m, p.hidden_min_m)
    for k, nodes, edges, rad, parent, attached in pieces:
        poly = skel.nodes[nodes]
        rad = np.asarray(rad, np.float64)
        edges = np.asarray(edges, np.int64)
        parent = alias.get(parent, parent)
        if attached and parent is None and axis is not None:
            # a cane starts on the cordon's axis (as the truth's do): the skeleton joins it
            # at the wood's surface or short of it, so its first direction is followed back
            # to where it passes closest to the axis
            base = base_on_axis(poly, axis, axis_pts)
            if np.linalg.norm(base - poly[0]) > 1e-6:
                poly = np.vstack([base, poly])
                rad = np.concatenate([[rad[0]], rad])
                edges = np.concatenate([[-1], edges])
        w = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        if w.sum() < p.min_cane_m:
            dropped += 1
            continue
        if 2 * np.sum(w * rad) / max(w.sum(), 1e-12) > p.max_diameter_m:
            thick += 1
            continue
        pid = new_id.get(parent) if parent is not None else None
        source = canes[pid].source_vine if pid is not None else attribute(poly[0], (lo, hi))
        if k is not None:
            new_id[k] = len(canes)
        tip_degree.append(int(deg[nodes[-1]]))
        attached = bool(attached) and (parent is None or pid is not None)
        # nodes and cuts count from where the cane leaves the wood it grows on
        offset = 0.0
        if attached and pid is not None:
            offset = surface_offset(poly[0], *cane_samples(canes[pid]), window_m=0.03)
        elif attached:
            offset = surface_offset(poly[0], cordon_pts, cordon_r)
            if sil is not None:
                r = silhouette_radius(poly[0], _axis_direction(axis_pts, poly[0]), **sil)
                offset = r if np.isfinite(r) else offset
        canes.append(Cane(id=len(canes), parent=pid, attached=attached, source_vine=source,
                          polyline=poly, radius=rad, edges=edges, internode_m=p.internode_m,
                          base_offset_m=min(offset, 0.5 * float(w.sum()))))
    parent_ids = {c.parent for c in canes}
    parents = np.array([c.id in parent_ids for c in canes], bool)
    dup = np.zeros(len(canes), bool)
    if p.dup_share < 1 and len(canes) > 1:
        dup = duplicate_tracks([c.polyline for c in canes], dup_m=p.dup_m,
                               dup_share=p.dup_share, keep=parents)
    stub = stubs(canes, np.array(tip_degree, np.int64), p.stub_m) & ~parents & ~dup
    if dup.any() or stub.any():
        kept = [c for c, f in zip(canes, dup | stub) if not f]
        renum = {c.id: i for i, c in enumerate(kept)}  # parents are never dropped
        canes = [replace(c, id=renum[c.id], parent=None if c.parent is None else renum[c.parent])
                 for c in kept]
    params = {**p.get_params(), "labels": points is not None and classes is not None}
    return VineCanes(scan_id=scan_id, canes=canes, cuts=[], cordon_extent_x=(lo, hi),
                     cordon_z_m=z, trunk_x_m=float(top[0]) if top is not None else float("nan"),
                     trunk_top=top,
                     params=params, dropped_short=dropped,
                     dropped_thick=thick, dropped_duplicate=int(dup.sum()),
                     dropped_stub=int(stub.sum()))
