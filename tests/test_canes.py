"""The per-cane model (`skeleton.canes`) and `vine skeleton canes`, on a constructed vine.

The vine: a trunk beside the post (x = 0.05) and two cordon arms along the wire at
z = 1.7; four canes of this vine (one of them with a lateral, two crossing each other at
a shared node, one with a 4 cm gap where it was occluded); on the right a neighbour's arm
(from x = 1.35 outwards, after a 35 cm gap) with one cane. Every answer is known from
the construction.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from skeleton.canes import BalancedRule, CaneError, CaneModel, SpurRule, make_rule
from skeleton.canes.decompose import edge_classes
from skeleton.canes.io import open_canes, read_scan_canes, write_scan_canes
from skeleton.canes.rules import KG_PER_LB, balanced_nodes
from skeleton.canes.truth import branching_metrics, cane_metrics, junction_kinds, true_canes
from skeleton.canes.vigor import pruned_cane_length_m, pruned_cane_volume_m3
from skeleton.model import Skeleton
from vine.cli import main as vine
from vinedata import format as F
from vinedata.errors import VineError
from vinedata.validate import validate

STEP = 0.02


class Builder:
    """Paths of nodes sharing indices where they join, with per-edge truth labels."""

    def __init__(self):
        self.nodes, self.edges, self.radius = [], [], []
        self.cls, self.cid, self.voff = [], [], []

    def path(self, pts, r, cls, cid, voff=0, start=None) -> list[int]:
        idx = []
        for k, p in enumerate(pts):
            if k == 0 and start is not None:
                idx.append(start)
                continue
            self.nodes.append(np.asarray(p, float))
            idx.append(len(self.nodes) - 1)
        for a, b in zip(idx[:-1], idx[1:]):
            self.edges.append((a, b))
            self.radius.append(r)
            self.cls.append(cls)
            self.cid.append(cid)
            self.voff.append(voff)
        return idx

    def skeleton(self) -> Skeleton:
        return Skeleton.from_graph(np.array(self.nodes), np.array(self.edges), np.array(self.radius))

    def truth(self) -> dict:
        n = len(self.edges)
        return {"nodes": np.array(self.nodes), "edges": np.array(self.edges, np.int64),
                "radius": np.array(self.radius), "edge_class": np.array(self.cls, np.uint8),
                "cane_age": np.where(np.array(self.cls) == F.CANE, 1, 4).astype(np.int8),
                "cane_id": np.array(self.cid, np.int32), "vine_offset": np.array(self.voff, np.int8)[:n]}


def line(a, b, step=STEP):
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    return a + np.linspace(0, 1, n)[:, None] * (b - a)


def arm_index(idx, pts, x):
    return idx[int(np.argmin(np.abs(pts[:, 0] - x)))]


def on_arm(pts, x):
    """The arm's node nearest x (canes start on a node of the cordon)."""
    return pts[int(np.argmin(np.abs(pts[:, 0] - x)))]


def build_vine(gap: bool = True):
    """The constructed vine; returns (builder, dict of named cane polylines as built)."""
    b = Builder()
    trunk = line([0.05, 0, 0.0], [0.05, 0, 1.7], 0.05)
    ti = b.path(trunk, 0.03, F.CORDON, 1)
    left = line([0.05, 0, 1.7], [-1.0, 0, 1.7])
    li = b.path(left, 0.02, F.CORDON, 2, start=ti[-1])
    right = line([0.05, 0, 1.7], [1.0, 0, 1.7])
    ri = b.path(right, 0.02, F.CORDON, 3, start=ti[-1])
    nb = line([2.4, 0, 1.7], [1.35, 0, 1.7])
    ni = b.path(nb, 0.02, F.CORDON, 4, voff=1)
    canes = {}
    # A: up and outwards on the left, with a lateral D from 40 cm along it
    a = line(on_arm(left, -0.5), [-0.8, -0.1, 2.5])
    ai = b.path(a, 0.0045, F.CANE, 10, start=arm_index(li, left, -0.5))
    canes["A"] = a
    k = int(0.4 / np.linalg.norm(a[1] - a[0]))
    d = line(a[k], a[k] + [0.25, -0.1, 0.05])
    b.path(d, 0.003, F.CANE, 10, start=ai[k])
    canes["D"] = d
    # B and C cross at a shared node 30 cm up
    x = np.array([0.55, -0.15, 2.0])
    b0, c0 = on_arm(right, 0.4), on_arm(right, 0.7)
    bpts = np.r_[line(b0, x), line(x, x + (x - b0))[1:]]
    bi = b.path(bpts, 0.004, F.CANE, 11, start=arm_index(ri, right, 0.4))
    canes["B"] = bpts
    cpts0 = line(c0, x)
    ci = b.path(cpts0, 0.0035, F.CANE, 12, start=arm_index(ri, right, 0.7))
    xi = bi[len(line(b0, x)) - 1]
    assert ci[-1] != xi
    # C's far half starts at the crossing node (shared), straight on
    cpts1 = line(x, x + (x - c0))
    b.path(cpts1, 0.0035, F.CANE, 12, start=xi)
    canes["C"] = np.r_[cpts0, cpts1[1:]]
    # E: straight up and out from x = -0.2, occluded for 4 cm on the way
    e = line(on_arm(left, -0.2), [-0.2, -0.3, 2.4])
    canes["E"] = e
    if gap:
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(e, axis=0), axis=1))])
        lo = int(np.searchsorted(s, 0.30))
        hi = int(np.searchsorted(s, 0.34))
        b.path(e[:lo + 1], 0.0042, F.CANE, 13, start=arm_index(li, left, -0.2))
        b.path(e[hi:], 0.0042, F.CANE, 13)
    else:
        b.path(e, 0.0042, F.CANE, 13, start=arm_index(li, left, -0.2))
    # N: the neighbour's cane, leaning towards this vine
    npts = line(on_arm(nb, 1.7), [1.3, -0.2, 2.3])
    b.path(npts, 0.004, F.CANE, 14, voff=1, start=arm_index(ni, nb, 1.7))
    canes["N"] = npts
    return b, canes, (ci, xi)


def merged_vine(gap=True):
    """The vine with C's first half ending on the crossing node (a 4-way junction)."""
    b, canes, (ci, xi) = build_vine(gap)
    last = ci[-1]
    # C's first half ends at `last`, which sits on the crossing point: fuse it with xi
    b.edges = [(xi if u == last else u, xi if v == last else v) for u, v in b.edges]
    return b, canes


@pytest.fixture(scope="module")
def vine_model():
    b, canes = merged_vine()
    sk = b.skeleton()
    return sk, canes, CaneModel().run(sk, scan_id="v")


def nearest(vc, pts):
    """The cane whose polyline runs closest along `pts` (mean distance)."""
    def cost(c):
        d = np.linalg.norm(pts[:, None] - c.polyline[None], axis=2).min(axis=1)
        return d.mean()
    return min(vc.canes, key=cost)


def test_edge_classes_from_thickness_and_from_labels(vine_model):
    sk, _, _ = vine_model
    geo = edge_classes(sk)
    assert set(np.unique(geo[sk.radius >= 0.02])) == {F.CORDON}
    assert set(np.unique(geo[sk.radius < 0.005])) == {F.CANE}
    # labelled points around every edge outvote thickness: label them all cane
    mid = 0.5 * (sk.nodes[sk.edges[:, 0]] + sk.nodes[sk.edges[:, 1]])
    lab = edge_classes(sk, mid, np.full(len(mid), F.CANE, np.uint8))
    assert (lab == F.CANE).all()


def test_canes_found_with_parents_sources_and_lengths(vine_model):
    sk, canes, vc = vine_model
    assert len(vc.canes) == 6, [(c.id, c.parent, round(c.length_m, 2)) for c in vc.canes]
    got = {k: nearest(vc, v) for k, v in canes.items()}
    assert len({c.id for c in got.values()}) == 6
    assert got["D"].parent == got["A"].id and got["A"].parent is None
    assert all(got[k].attached for k in "ABCEN")
    assert got["N"].source_vine == 1
    assert all(got[k].source_vine == 0 for k in "ABCDE")
    lo, hi = vc.cordon_extent_x
    # right: the cordon ends at the gap before the neighbour's arm; left: no neighbour is
    # seen, so half a vine spacing from the trunk
    assert hi == pytest.approx(1.0, abs=0.011) and lo == pytest.approx(0.05 - 2.44 / 2)
    assert vc.trunk_x_m == pytest.approx(0.05)
    for k in "ABCEN":  # canes start on the cordon's axis: lengths as built (E across its gap)
        true_len = np.linalg.norm(np.diff(canes[k], axis=0), axis=1).sum()
        assert got[k].length_m == pytest.approx(true_len, abs=0.01), k
        assert np.linalg.norm(got[k].tip - canes[k][-1]) < 0.01, k
    assert got["A"].n_nodes == int(got["A"].length_m / 0.10)
    assert got["B"].mean_diameter_m == pytest.approx(0.008)


def test_crossing_canes_go_straight_on(vine_model):
    _, canes, vc = vine_model
    for k in "BC":
        c = nearest(vc, canes[k])
        assert np.linalg.norm(c.base - canes[k][0]) < 1e-6
        assert np.linalg.norm(c.tip - canes[k][-1]) < 1e-6


def test_a_cane_base_is_found_on_the_cordon_axis_not_on_the_bump_where_canes_join():
    """The joint fit pulls the cordon nodes where canes leave a spur towards the canes (up
    and towards the camera): the base is looked for on the axis without that bump."""
    from skeleton.canes.decompose import base_on_axis, cordon_axis, split_cordon
    from vinedata.geometry import edge_samples
    from scipy.spatial import cKDTree

    b, canes, _ = build_vine()
    nodes = np.array(b.nodes)
    base = canes["A"][0].copy()  # on the left arm at x = -0.5, the true base
    arm = (np.abs(nodes[:, 2] - 1.7) < 1e-9) & (np.abs(nodes[:, 0] - base[0]) <= 0.021)
    assert arm.sum() == 3  # the base node and one on each side, 2 cm apart
    nodes[arm] += [0.0, -0.01, 0.02]  # pulled 2 cm up and 1 cm towards the camera
    b.nodes = list(nodes)
    sk = b.skeleton()
    vc = CaneModel().run(sk, scan_id="v")
    a = nearest(vc, canes["A"])
    assert a.attached and np.linalg.norm(a.polyline[0] - base) < 0.004
    # the cordon's samples as they are put it on the bump, 2 cm off
    ecls = edge_classes(sk)
    cordon = ecls == F.CORDON
    raw = edge_samples(sk.nodes, sk.edges[cordon], 0.01)[0]
    off = base_on_axis(a.polyline[1:], cKDTree(raw), raw)
    assert np.linalg.norm(off - base) > 0.015
    # the axis is the straight arm again, and nothing is removed where no cane joins
    axis = cordon_axis(sk, cordon, split_cordon(sk, ecls)[1])
    left = axis[(axis[:, 2] > 1.6) & (axis[:, 0] < -0.1)]
    assert np.abs(left[:, 1:] - [0.0, 1.7]).max() < 1e-9
    assert left[:, 0].min() < -0.98 and np.diff(np.sort(left[:, 0])).max() <= 0.01 + 1e-9


def occluded_behind_a_crossing(turn_deg: float = 0.0, tip=(0.3, -0.1, 1.95), beyond: bool = True):
    """Cane G leaves the right arm and stops where cane H crosses in front of it (the tip
    is a node of H); G goes on 3 cm beyond H (unless not `beyond`), turned by `turn_deg`
    about the row axis."""
    b = Builder()
    ti = b.path(line([0.05, 0, 0.0], [0.05, 0, 1.7], 0.05), 0.03, F.CORDON, 1)
    left = line([0.05, 0, 1.7], [-1.0, 0, 1.7])
    b.path(left, 0.02, F.CORDON, 2, start=ti[-1])
    right = line([0.05, 0, 1.7], [1.0, 0, 1.7])
    ri = b.path(right, 0.02, F.CORDON, 3, start=ti[-1])
    tip = np.array(tip, float)
    g = line(on_arm(right, 0.3), tip)
    gi = b.path(g, 0.004, F.CANE, 10, start=arm_index(ri, right, 0.3))
    u = (tip - g[0]) / np.linalg.norm(tip - g[0])
    t = np.radians(turn_deg)
    rot = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    g2 = line(tip + 0.03 * u, tip + 0.03 * u + 0.4 * (rot @ u))
    if beyond:
        b.path(g2, 0.004, F.CANE, 10)
    h0 = on_arm(right, 0.8)
    hi = b.path(line(h0, tip), 0.0045, F.CANE, 11, start=arm_index(ri, right, 0.8))
    # H passes through G's tip node: its first half ends there, its second leaves from it
    b.edges = [(gi[-1] if x == hi[-1] else x, gi[-1] if y == hi[-1] else y) for x, y in b.edges]
    b.path(line(tip, tip + 0.8 * (tip - h0)), 0.0045, F.CANE, 11, start=gi[-1])
    return b, np.r_[g, g2]


def test_a_fragment_beyond_a_crossing_is_adopted_by_the_cane_it_goes_on_from():
    b, g = occluded_behind_a_crossing()
    sk = b.skeleton()
    whole = float(np.linalg.norm(np.diff(g, axis=0), axis=1).sum())
    vc = CaneModel().run(sk, scan_id="v")
    got = nearest(vc, g)
    assert got.attached and got.parent is None
    assert got.length_m == pytest.approx(whole, abs=0.01)
    assert np.linalg.norm(got.tip - g[-1]) < 0.01
    assert len(vc.canes) == 2  # G and H (H straight on through the crossing)
    # without the step: G stops at H, its remainder is a fragment of its own
    vc0 = CaneModel(adopt_m=0.0).run(sk, scan_id="v")
    assert len(vc0.canes) == 3
    g_base = [c for c in vc0.canes if np.linalg.norm(c.base - g[0]) < 0.02]
    assert len(g_base) == 1 and g_base[0].length_m < 0.3
    assert sum(not c.attached for c in vc0.canes) == 1
    # a piece that leaves at 70 degrees is another cane's: not adopted
    vc70 = CaneModel().run(occluded_behind_a_crossing(70.0)[0].skeleton(), scan_id="v")
    assert len(vc70.canes) == 3 and sum(not c.attached for c in vc70.canes) == 1


def test_fragments_end_to_end_are_chained_into_one():
    """A cane whose base is hidden and which is broken again 20 cm on is two fragments end
    to end (a 4 cm gap where it bends 38 degrees, past what `bridge_gaps` follows): chained
    into one fragment as long as both. A piece that turns 70 degrees at the gap is another
    cane's: left alone; chain_m=0 keeps both."""
    def vine(turn_deg: float):
        b = Builder()
        ti = b.path(line([0.05, 0, 0.0], [0.05, 0, 1.7], 0.05), 0.03, F.CORDON, 1)
        b.path(line([0.05, 0, 1.7], [-1.0, 0, 1.7]), 0.02, F.CORDON, 2, start=ti[-1])
        b.path(line([0.05, 0, 1.7], [1.0, 0, 1.7]), 0.02, F.CORDON, 3, start=ti[-1])
        up = np.array([0.0, -0.3, 1.0]) / np.linalg.norm([0.0, -0.3, 1.0])
        a0 = np.array([0.5, -0.03, 1.8])  # 10 cm above the arm: the base is hidden
        a1 = a0 + 0.2 * up
        b.path(line(a0, a1), 0.004, F.CANE, 10)
        t = np.radians(turn_deg)
        d = np.cos(t) * up + np.sin(t) * np.array([1.0, 0, 0])
        b0 = a1 + 0.04 * up
        b.path(line(b0, b0 + 0.25 * d), 0.004, F.CANE, 10)
        return b.skeleton()

    vc = CaneModel().run(vine(38.0), scan_id="v")
    assert len(vc.canes) == 1 and not vc.canes[0].attached
    assert vc.canes[0].length_m == pytest.approx(0.49, abs=0.01)  # 20 + 4 (bridged) + 25 cm
    assert len(CaneModel(chain_m=0.0).run(vine(38.0), scan_id="v").canes) == 2
    assert len(CaneModel().run(vine(70.0), scan_id="v").canes) == 2


def test_a_cane_whose_first_centimetres_are_hidden_starts_on_the_cordon():
    """Three pieces above the right arm (axis z = 1.7, radius 2 cm), none joined to it: a
    40 cm cane starting 6 cm above the wood's surface (its base hidden) is attached, its
    base on the axis below; a 10 cm piece as near is not (too short to be told from a spike
    of the wood), nor a 40 cm one starting 12 cm above; with hidden_base_m=0 all are
    fragments."""
    b = Builder()
    ti = b.path(line([0.05, 0, 0.0], [0.05, 0, 1.7], 0.05), 0.03, F.CORDON, 1)
    b.path(line([0.05, 0, 1.7], [-1.0, 0, 1.7]), 0.02, F.CORDON, 2, start=ti[-1])
    b.path(line([0.05, 0, 1.7], [1.0, 0, 1.7]), 0.02, F.CORDON, 3, start=ti[-1])
    up = np.array([0.0, -0.2, 1.0]) / np.linalg.norm([0.0, -0.2, 1.0])
    starts = {"hidden": ([0.3, 0, 1.78], 0.40), "short": ([0.6, 0, 1.78], 0.10),
              "far": ([0.8, 0, 1.84], 0.40)}
    for k, (x0, length) in enumerate(starts.values()):
        x0 = np.asarray(x0, float)
        b.path(line(x0, x0 + length * up), 0.004, F.CANE, 10 + k)
    sk = b.skeleton()
    vc = CaneModel().run(sk, scan_id="v")
    near = {name: min(vc.canes, key=lambda c: np.linalg.norm(c.polyline - x0, axis=1).min())
            for name, (x0, _) in starts.items()}
    assert near["hidden"].attached and near["hidden"].parent is None
    assert np.linalg.norm(near["hidden"].base - [0.3, 0, 1.7]) < 0.02  # on the axis below
    assert near["hidden"].length_m > 0.45
    assert not near["short"].attached and not near["far"].attached
    assert not any(c.attached for c in CaneModel(hidden_base_m=0.0).run(sk, scan_id="v").canes)


def test_a_short_cane_ending_in_a_junction_is_a_stub_not_a_cane():
    """G rises 13 cm from the arm to where H crosses, and nothing goes on beyond H."""
    b, g = occluded_behind_a_crossing(tip=(0.3, -0.05, 1.82), beyond=False)
    sk = b.skeleton()
    vc = CaneModel().run(sk, scan_id="v")
    assert len(vc.canes) == 1 and vc.dropped_stub == 1  # H only
    assert np.linalg.norm(vc.canes[0].base - [0.8, 0, 1.7]) < 0.02
    kept = CaneModel(stub_m=0.0).run(sk, scan_id="v")
    assert len(kept.canes) == 2 and kept.dropped_stub == 0
    # the same short cane with a free tip (H passes 5 cm beyond it) is a cane
    b2 = Builder()
    ti = b2.path(line([0.05, 0, 0.0], [0.05, 0, 1.7], 0.05), 0.03, F.CORDON, 1)
    b2.path(line([0.05, 0, 1.7], [-1.0, 0, 1.7]), 0.02, F.CORDON, 2, start=ti[-1])
    right = line([0.05, 0, 1.7], [1.0, 0, 1.7])
    ri = b2.path(right, 0.02, F.CORDON, 3, start=ti[-1])
    b2.path(line(on_arm(right, 0.3), [0.3, -0.05, 1.82]), 0.004, F.CANE, 10,
            start=arm_index(ri, right, 0.3))
    b2.path(line(on_arm(right, 0.8), [0.2, -0.1, 2.1]), 0.0045, F.CANE, 11,
            start=arm_index(ri, right, 0.8))
    free = CaneModel().run(b2.skeleton(), scan_id="v")
    assert len(free.canes) == 2 and free.dropped_stub == 0


def test_adoption_takes_a_lateral_by_its_base_never_by_its_tip():
    """Pieces on a straight line: cane A (attached) to x = 0.3; a lateral L of cane P starts
    at A's tip node and goes straight on; a lateral M of P ends 2 cm past L's tip."""
    from skeleton.canes.trace import Piece, adopt_fragments

    xs = np.round(np.arange(0.0, 0.92, 0.02), 3)
    nodes = np.c_[xs, np.zeros_like(xs), np.full_like(xs, 2.0)]
    sk = Skeleton.from_graph(nodes, np.c_[np.arange(len(xs) - 1), np.arange(1, len(xs))],
                             np.full(len(xs) - 1, 0.004))
    ix = {x: i for i, x in enumerate(xs)}
    run = lambda a, b: list(range(ix[a], ix[b] + 1))
    def piece(k, ns, parent, attached):
        return Piece(k, ns, list(range(ns[0], ns[-1])), [0.004] * (len(ns) - 1), parent, attached)
    A = piece(0, run(0.0, 0.3), None, True)
    L = piece(2, run(0.3, 0.6), 1, True)
    M = piece(3, run(0.62, 0.9)[::-1], 1, True)  # its base at x = 0.9, its tip faces L's
    out, alias = adopt_fragments(sk, [A, L, M], bridge_m=0.1)
    assert len(out) == 2 and alias == {2: 0}
    a = next(p for p in out if p.trace == 0)
    assert a.nodes == run(0.0, 0.6)  # L appended without a doubled node or a bridge
    assert -1 not in a.edges and len(a.radius) == len(a.nodes) - 1
    assert any(p.trace == 3 for p in out)  # M: a lateral's tip is not a place to join


def test_a_second_track_beside_a_cane_is_dropped_as_a_duplicate():
    """Cane B traced twice near its base: a 20 cm strand from the cordon 8 mm beside it."""
    b, canes, _ = build_vine()
    bpts = canes["B"]
    u = bpts[10] - bpts[0]
    u /= np.linalg.norm(u)
    side = np.cross(u, [0, 1.0, 0])
    side /= np.linalg.norm(side)
    strand = line(bpts[0] + 0.008 * side, bpts[0] + 0.008 * side + 0.2 * u)
    b.path(strand, 0.004, F.CANE, 11)
    sk = b.skeleton()
    kept = CaneModel(dup_share=1.0).run(sk, scan_id="v")
    vc = CaneModel().run(sk, scan_id="v")
    assert len(kept.canes) == len(vc.canes) + 1 and vc.dropped_duplicate == 1
    assert kept.dropped_duplicate == 0
    # what is left is the model of the vine without the strand, ids and parents renumbered
    plain = CaneModel().run(build_vine()[0].skeleton(), scan_id="v")
    assert [round(c.length_m, 3) for c in vc.canes] == [round(c.length_m, 3) for c in plain.canes]
    assert [c.parent for c in vc.canes] == [c.parent for c in plain.canes]
    assert [c.id for c in vc.canes] == list(range(len(vc.canes)))
    assert vc.summary()["dropped_duplicate"] == 1


def test_spur_rule_cuts_two_nodes_up_perpendicular_from_the_camera_side(vine_model):
    _, canes, vc = vine_model
    cut = SpurRule(nodes=2).apply(vc)
    by_cane = {c.cane: c for c in cut.cuts}
    own_roots = [c for c in vc.canes if c.source_vine == 0 and c.parent is None]
    assert set(by_cane) >= {c.id for c in own_roots}
    a = nearest(vc, canes["A"])
    p = by_cane[a.id]
    # counted from the cordon's surface: A's base is on the axis of the 2 cm (radius) arm
    assert a.base_offset_m == pytest.approx(0.02)
    assert p.s_m == pytest.approx(0.02 + 2 * 0.10 + 0.02)
    pos, t = a.point_at(0.24)
    np.testing.assert_allclose(p.position, pos)
    assert abs(p.approach @ t) < 1e-9 and p.approach[1] > 0 and p.reachable
    assert p.keep_nodes == 2
    # the lateral starts 40 cm up, beyond the cut: it falls with the cane, no cut of its own
    assert nearest(vc, canes["D"]).id not in by_cane
    assert nearest(vc, canes["N"]).id not in by_cane  # the neighbour's cane is not ours to cut


def test_balanced_rule_30_plus_10():
    assert balanced_nodes(1 * KG_PER_LB) == 30
    assert balanced_nodes(3 * KG_PER_LB) == 50  # the extension's three-pound example
    assert balanced_nodes(0.5 * KG_PER_LB) == 30
    assert balanced_nodes(-0.2) == 30  # a linear model's prediction below zero


def test_balanced_rule_keeps_the_budget_on_the_thickest_canes(vine_model):
    _, canes, vc = vine_model
    rule = BalancedRule(first_pound_nodes=12, per_pound_nodes=0, nodes_per_cane=5,
                        rank="diameter")
    out = rule.apply(vc, pruning_weight_kg=0.4)
    keep = {c.cane: c.keep_nodes for c in out.cuts}
    order = [nearest(vc, canes[k]).id for k in "AEBC"]  # base radius 4.5, 4.2, 4.0, 3.5 mm
    assert [keep[i] for i in order] == [5, 5, 2, 0]
    assert out.rule["node_budget"] == 12 and out.rule["kept_nodes"] == 12
    removed = next(c for c in out.cuts if c.cane == order[-1])
    assert removed.s_m == pytest.approx(0.02 + 0.01)  # 1 cm beyond the arm's surface
    with pytest.raises(VineError, match="predicted pruning weight"):
        rule.apply(vc, None)
    # ranked by length C (0.74 m) goes before the thicker B (0.73 m): A 0.86, E 0.76 m first
    by_len = BalancedRule(first_pound_nodes=12, per_pound_nodes=0).apply(vc, 0.4)  # the default
    keep = {c.cane: c.keep_nodes for c in by_len.cuts}
    order = [nearest(vc, canes[k]).id for k in "AECB"]
    assert [keep[i] for i in order] == [5, 5, 2, 0]
    assert by_len.rule["rank"] == "length" and out.rule["rank"] == "diameter"


@pytest.mark.parametrize("name, params, match", [
    ("spur", {"nodes": 0}, "nodes must be an integer"),
    ("spur", {"nodes": 2.5}, "nodes must be an integer"),
    ("balanced", {"nodes_per_cane": -1}, "nodes_per_cane"),
    ("balanced", {"rank": "colour"}, "rank must be one of"),
    ("spur", {"above_node_m": 0.5}, "above_node_m"),
    ("pinch", {}, "unknown pruning rule"),
    ("spur", {"knots": 2}, "unexpected keyword"),
])
def test_rule_parameters_out_of_range(name, params, match):
    with pytest.raises(VineError, match=match):
        make_rule(name, **params)


def test_model_parameters_out_of_range():
    with pytest.raises(VineError, match="internode_m"):
        CaneModel(internode_m=0.0)
    with pytest.raises(VineError, match="max_turn_deg"):
        CaneModel(max_turn_deg=True)


def test_no_cordon_and_no_branching_are_one_clear_error():
    b = Builder()
    b.path(line([0, 0, 1], [0, 0, 2]), 0.004, F.CANE, 1)
    with pytest.raises(CaneError, match="no branching"):
        CaneModel().run(b.skeleton())
    b.path(line([0, 0, 1.5], [0.3, 0, 1.8]), 0.004, F.CANE, 2, start=25)
    with pytest.raises(CaneError, match="no cordon found"):
        CaneModel().run(b.skeleton())


def test_against_truth_perfect_and_missing_one():
    b, _ = merged_vine(gap=False)
    truth = b.truth()
    tc, seen = true_canes(truth, 0.10)
    assert len(tc.canes) == 6  # A, its lateral D, B, C, E, N
    assert sum(c.parent is not None for c in tc.canes) == 1
    sk = b.skeleton()
    rule = SpurRule()
    vc = rule.apply(CaneModel().run(sk, scan_id="v"))
    m = cane_metrics(vc, rule.apply(tc), seen)
    assert (m.precision, m.recall, m.f1, m.attribution_accuracy) == (1.0, 1.0, 1.0, 1.0)
    assert m.median_length_error < 1e-9 and m.median_cut_error_m < 1e-9 and m.cut_recall == 1.0
    assert m.median_base_error_mm < 1e-6 and m.median_base_offset_error_mm < 1e-6
    # both sides count from the parent wood's surface: the arm's radius, a lateral's parent's
    lateral = next(c for c in tc.canes if c.parent is not None)
    assert lateral.base_offset_m == pytest.approx(0.0045)
    assert sorted(round(c.base_offset_m, 4) for c in tc.canes) == \
        sorted(round(c.base_offset_m, 4) for c in vc.canes) == [0.0045, 0.02, 0.02, 0.02, 0.02, 0.02]
    # by kind: five canes on the cordon (A, B, C, E and the neighbour's N), one lateral (D)
    assert (m.n_matched_attached, m.n_matched_lateral, m.n_matched_fragment) == (5, 1, 0)
    assert m.median_length_error_lateral < 1e-9 and abs(m.median_length_bias) < 1e-9
    assert np.isnan(m.median_length_error_fragment)
    import dataclasses

    fewer = dataclasses.replace(vc, canes=vc.canes[1:])
    m2 = cane_metrics(fewer, rule.apply(tc), seen)
    assert m2.precision == 1.0 and m2.recall == pytest.approx(5 / 6)
    # no canes at all: nothing matched, counts 0, every error NaN
    m0 = cane_metrics(dataclasses.replace(vc, canes=[]), rule.apply(tc), seen)
    assert (m0.n_pred, m0.n_true, m0.n_matched, m0.n_cut_pairs, m0.recall, m0.f1) == (0, 6, 0, 0, 0.0, 0.0)
    assert (m0.n_matched_attached, m0.n_matched_lateral, m0.n_matched_fragment) == (0, 0, 0)
    assert np.isnan(m0.median_length_error) and np.isnan(m0.median_length_bias)
    # a lateral cut off its parent and shortened is a fragment with that length error
    d = next(c for c in vc.canes if c.parent is not None)
    s_d = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(d.polyline, axis=0), axis=1))])
    k = int(np.searchsorted(s_d, 0.8 * s_d[-1]))
    short = dataclasses.replace(d, parent=None, attached=False, polyline=d.polyline[:k + 1],
                                radius=d.radius[:k], edges=d.edges[:k])
    m3 = cane_metrics(dataclasses.replace(vc, canes=[short if c is d else c for c in vc.canes]),
                      rule.apply(tc), seen)
    assert (m3.n_matched_attached, m3.n_matched_lateral, m3.n_matched_fragment) == (5, 0, 1)
    assert m3.median_length_error_fragment == pytest.approx(1 - s_d[k] / s_d[-1], abs=1e-6)
    assert m3.median_length_error_fragment > 0.1
    assert m3.median_length_error_attached < 1e-9 and np.isnan(m3.median_length_error_lateral)


def test_junctions_scored_by_kind():
    from vinedata.geometry import edge_samples

    b, _ = merged_vine(gap=False)
    truth = b.truth()
    pts = edge_samples(truth["nodes"], truth["edges"], 0.005)[0]  # every edge observed
    from skeleton.evaluate.truth import true_junctions, truth_to_skeleton

    tj = true_junctions(truth_to_skeleton(truth), pts)
    kinds = junction_kinds(truth, tj)
    # the trunk's fork; A, B, C, E and N leaving the arms; D leaving A, and the node B and C
    # share where they cross (only cane wood meets there)
    assert sorted(kinds) == ["cordon"] * 5 + ["lateral"] * 2 + ["old_wood"]
    m = branching_metrics(CaneModel().run(b.skeleton(), scan_id="v"), truth, pts)
    assert (m["n_true_junctions_cordon"], m["junction_true_matched_cordon"]) == (5, 5)
    assert (m["n_true_junctions_old_wood"], m["junction_true_matched_old_wood"]) == (1, 1)
    # D's base is a branching; the crossing, walked straight through, is not
    assert (m["n_true_junctions_lateral"], m["junction_true_matched_lateral"]) == (2, 1)


def test_pruned_volume_and_length_count_only_this_vines_cut_wood(vine_model):
    _, canes, vc = vine_model
    cut = SpurRule().apply(vc)
    want_vol = want_len = 0.0
    for c in cut.canes:
        if c.source_vine != 0:
            continue
        s = next((p.s_m for p in cut.cuts if p.cane == c.id), None)
        if s is None and c.attached and c.parent is None:
            continue  # kept whole (fragments and laterals beyond a cut fall with the pruning)
        part = c.segment_lengths if s is None else np.clip(
            np.cumsum(c.segment_lengths) - s, 0, c.segment_lengths)
        want_vol += np.pi * np.sum(c.radius ** 2 * part)
        want_len += part.sum()
    assert pruned_cane_volume_m3(cut) == pytest.approx(want_vol)
    assert pruned_cane_length_m(cut) == pytest.approx(want_len)
    assert 0 < want_vol < sum(np.pi * np.sum(c.radius ** 2 * c.segment_lengths) for c in cut.canes)
    assert 0 < want_len < sum(c.length_m for c in cut.canes)
    # canes of constant radius r: the volume is π r² times the length
    import dataclasses

    r = 0.004
    even = dataclasses.replace(cut, canes=[dataclasses.replace(c, radius=np.full_like(c.radius, r))
                                           for c in cut.canes])
    assert pruned_cane_volume_m3(even) == pytest.approx(np.pi * r * r * pruned_cane_length_m(even))


# ---- the command ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def skeletons_h5(tmp_path_factory):
    """A skeletons file of two scans: the vine, and a bare cane with no cordon."""
    from skeleton.io import KIND, write_skeleton_group
    from vinedata.store import write_root_attrs

    path = tmp_path_factory.mktemp("skel") / "skeletons.h5"
    b, _ = merged_vine()
    bare = Builder()
    bi = bare.path(line([0, 0, 1], [0, 0, 2]), 0.004, F.CANE, 1)
    bare.path(line([0, 0, 1.5], [0.3, 0, 1.8]), 0.004, F.CANE, 2, start=bi[25])
    with h5py.File(path, "w") as f:
        write_root_attrs(f, source="synthetic", params={}, created_by="test",
                         extra={F.A_KIND: KIND, F.A_DATASET: "none.h5", F.A_DATASET_SHA256: "",
                                F.A_CLOUDS: "", F.A_CLOUDS_SHA256: ""})
        write_skeleton_group(f, "scan000", "graph", b.skeleton())
        write_skeleton_group(f, "scan001", "graph", bare.skeleton())
    return path


def test_cli_writes_h5_and_json_and_reports_the_bad_scan(skeletons_h5, tmp_path, capsys):
    out = tmp_path / "canes.h5"
    figs = tmp_path / "figs"
    assert vine(["skeleton", "canes", str(skeletons_h5), str(out), "--figures", str(figs)]) == 0
    cap = capsys.readouterr()
    err = [x for x in cap.err.splitlines() if "scan001" in x]
    assert len(err) == 1 and "no cordon found" in err[0]
    assert validate(out) == []
    with open_canes(out) as f:
        back = read_scan_canes(f, "scan000")
        assert "scan001" not in f[F.SCANS]
        assert json.loads(f.attrs[F.A_FAILED]) == {"scan001": err[0].split("scan001: ")[1]}
    direct = SpurRule().apply(CaneModel().run(_load(skeletons_h5, "scan000")))
    assert len(back.canes) == len(direct.canes) == 6
    assert [c.base_offset_m for c in back.canes] == pytest.approx([c.base_offset_m for c in direct.canes])
    assert [c.n_nodes for c in back.canes] == [c.n_nodes for c in direct.canes]
    np.testing.assert_allclose([c.length_m for c in back.canes], [c.length_m for c in direct.canes])
    np.testing.assert_allclose([c.position for c in back.cuts], [c.position for c in direct.cuts])
    assert (figs / "scan000_canes.png").stat().st_size > 10_000
    # JSON for one scan, printed
    js = tmp_path / "canes.json"
    assert vine(["skeleton", "canes", str(skeletons_h5), str(js), "--scans", "scan000",
                 "--rule", "balanced", "--pruning-weight-kg", "0.9", "--rank", "diameter",
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    model = doc["models"][0]
    assert model["schema"] == "vineskel.canes" and model["rule"]["node_budget"] == 40
    assert model["rule"]["rank"] == "diameter"
    assert {"id", "parent", "attached", "source_vine", "base", "tip", "polyline", "length_m",
            "base_diameter_m", "mean_diameter_m", "nodes"} <= set(model["canes"][0])
    filed = json.loads(js.read_text())
    assert [s["scan"] for s in filed["scans"]] == ["scan000"]


def test_silhouette_radius_reads_the_width_across_the_line_of_sight_not_the_depth():
    from skeleton.canes.decompose import point_views, silhouette_radius

    # a 2 cm (radius) cordon along x, seen by two cameras 1 m in front; each pixel row across
    # the silhouette samples it evenly, and every point's depth is off by 8 mm (stereo-like)
    rng = np.random.default_rng(3)
    centres = np.array([[-0.2, -1.0, 1.7], [0.2, -1.0, 1.75]])
    pts, cam = [], []
    for k, c in enumerate(centres):
        x = rng.uniform(-0.1, 0.1, 3000)
        u = rng.uniform(-0.02, 0.02, 3000)  # lateral offset: up/down as this camera sees it
        surf = np.column_stack([x, -np.sqrt(0.02**2 - u**2), 1.7 + u])
        ray = surf - c
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        pts.append(surf + ray * rng.normal(0, 0.008, (3000, 1)))
        cam.append(np.full(3000, k))
    pts, cam = np.concatenate(pts), np.concatenate(cam)
    r = silhouette_radius(np.array([0.0, 0.0, 1.7]), np.array([1.0, 0, 0]), pts, cam, centres)
    assert r == pytest.approx(0.02, abs=0.001)
    # too few points within the window: no estimate
    assert np.isnan(silhouette_radius(np.array([1.0, 0, 1.7]), np.array([1.0, 0, 0]), pts, cam,
                                      centres))
    # provenance (pair, position, row, column) and poses give each point's camera
    poses = {"side": np.tile(np.eye(4), (7, 1, 1))}
    poses["side"][3, :3, 3] = [1, 2, 3]
    cams, cen = point_views(np.array([[0, 3, 10, 20], [1, 0, 5, 5]]), poses)
    assert cams.tolist() == [3, 7] and cen[3].tolist() == [1, 2, 3] and np.isnan(cen[7]).all()


def test_the_model_takes_the_cordon_radius_from_its_silhouette_where_a_camera_saw_it(vine_model):
    sk, canes, plain = vine_model
    # the left arm as one camera saw it: 3 cm thick, where the skeleton says 2 cm
    rng = np.random.default_rng(0)
    x, u = rng.uniform(-0.9, 0.0, 20000), rng.uniform(-0.03, 0.03, 20000)
    pts = np.column_stack([x, -np.sqrt(0.03**2 - u**2), 1.7 + u])
    cls = np.full(len(pts), F.CORDON, np.uint8)
    centres = np.full((2 * F.N_POSITIONS, 3), np.nan)
    centres[0] = [-0.5, -1.0, 1.7]
    vc = CaneModel().run(sk, pts, cls, scan_id="v", views=(np.zeros(len(pts), np.int64), centres))
    for k in "AE":  # on the seen arm: the silhouette's radius
        assert nearest(plain, canes[k]).base_offset_m == pytest.approx(0.02)
        assert nearest(vc, canes[k]).base_offset_m == pytest.approx(0.03, abs=0.0015)
    for k in "BC":  # the right arm has no cordon points: the skeleton's radius stays
        assert nearest(vc, canes[k]).base_offset_m == pytest.approx(0.02)


def test_a_cane_table_of_the_older_layout_reads_with_bases_on_the_axis(vine_model, tmp_path):
    _, _, vc = vine_model
    path = tmp_path / "old.h5"
    with h5py.File(path, "w") as f:
        write_scan_canes(f, vc)
        g = f[F.scan_path("v")]
        table = g[F.C_CANE_TABLE][()]
        del g[F.C_CANE_TABLE]
        g[F.C_CANE_TABLE] = table[:, :F.CANE_COLUMNS_V1]  # as written before base offsets
    with h5py.File(path, "r") as f:
        old = read_scan_canes(f, "v")
    assert [c.base_offset_m for c in old.canes] == [0.0] * len(vc.canes)
    assert max(c.base_offset_m for c in vc.canes) == pytest.approx(0.02)


def _load(path, sid):
    from skeleton.io import load_batch_skeleton

    return load_batch_skeleton(path, sid, "graph")


def test_cli_strict_fails_and_writes_nothing(skeletons_h5, tmp_path, capsys):
    out = tmp_path / "canes.h5"
    assert vine(["skeleton", "canes", str(skeletons_h5), str(out), "--strict"]) != 0
    assert not out.exists()
    assert "failed (--strict)" in capsys.readouterr().err


@pytest.mark.parametrize("extra, match", [
    (["--nodes", "0"], "nodes must be an integer"),
    (["--rule", "balanced"], "needs --pruning-weights"),
    (["--internode-m", "-1"], "internode_m"),
])
def test_cli_bad_parameters_one_line(skeletons_h5, tmp_path, capsys, extra, match):
    assert vine(["skeleton", "canes", str(skeletons_h5), str(tmp_path / "c.h5"), *extra]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


def test_cli_pruning_weights_file_and_missing_vine(skeletons_h5, tmp_path, capsys):
    csv = tmp_path / "pw.csv"
    csv.write_text("scan,pruning_weight_kg\nscan000,1.3608\n")
    neg = tmp_path / "neg.json"
    neg.write_text('{"scan000": -0.49}')
    assert vine(["skeleton", "canes", str(skeletons_h5), str(tmp_path / "n.json"), "--rule",
                 "balanced", "--pruning-weights", str(neg), "--scans", "scan000"]) == 0
    assert json.loads((tmp_path / "n.json").read_text())["scans"][0]["rule"]["node_budget"] == 30
    out = tmp_path / "c.json"
    assert vine(["skeleton", "canes", str(skeletons_h5), str(out), "--rule", "balanced",
                 "--pruning-weights", str(csv)]) == 0
    doc = json.loads(out.read_text())
    assert doc["scans"][0]["rule"]["node_budget"] == 50
    assert "no predicted pruning weight" in doc["failed"]["scan001"]
    bad = tmp_path / "bad.csv"
    bad.write_text("vine,kg\nscan000,1\n")
    assert vine(["skeleton", "canes", str(skeletons_h5), str(tmp_path / "d.json"), "--rule",
                 "balanced", "--pruning-weights", str(bad)]) != 0
    assert "not a pruning-weight file" in capsys.readouterr().err


def test_cli_keeps_existing_output_and_refuses_other_kinds(skeletons_h5, tmp_path, capsys):
    out = tmp_path / "c.h5"
    out.write_bytes(b"precious")
    assert vine(["skeleton", "canes", str(skeletons_h5), str(out)]) != 0
    assert out.read_bytes() == b"precious"
    capsys.readouterr()
    old = tmp_path / "old.h5"
    with h5py.File(old, "w") as f:
        f.attrs[F.A_FORMAT] = F.FORMAT
        f.attrs[F.A_VERSION] = 0
        f.attrs[F.A_KIND] = "skeletons"
    assert vine(["skeleton", "canes", str(old), str(tmp_path / "x.h5")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1


def _truth_with_separate_crossing():
    """The vine's truth with C's far half on a node of its own at the crossing: canes that
    cross share no node (as the generator's do), so the crossing is no true junction."""
    b, canes, (_, xi) = build_vine(gap=False)
    b.nodes.append(b.nodes[xi].copy())
    twin = len(b.nodes) - 1
    b.edges = [((twin if u == xi else u), v) if c == 12 else (u, v)
               for (u, v), c in zip(b.edges, b.cid)]
    return b.truth(), canes


def test_branchings_are_the_vines_junctions_not_the_crossing(vine_model, tmp_path):
    """The skeleton has a 4-way junction where B and C cross; the model's branchings are the
    trunk's top, the five canes' bases on the cordon and the lateral's on A, and nothing at
    the crossing: against the truth, junction precision 1 and recall 1, where the skeleton's
    own junctions lose precision to the crossing."""
    from skeleton.canes.truth import branching_metrics
    from skeleton.evaluate.truth import (graph_junctions, junction_matches, true_junctions,
                                        truth_to_skeleton)

    sk, canes, vc = vine_model
    got = vc.branchings()
    want = [[0.05, 0, 1.7], *(canes[k][0] for k in "ABCDEN")]
    assert len(got) == 7
    d = np.linalg.norm(got[:, None] - np.array(want)[None], axis=2)
    assert d.min(axis=0).max() < 1e-6  # each expected point is one of them
    crossing = np.array([0.55, -0.15, 2.0])
    assert np.linalg.norm(got - crossing, axis=1).min() > 0.1
    assert np.linalg.norm(graph_junctions(sk) - crossing, axis=1).min() < 1e-6
    truth, _ = _truth_with_separate_crossing()
    tj = true_junctions(truth_to_skeleton(truth), truth["nodes"])
    assert len(tj) == 7
    m = branching_metrics(vc, truth, truth["nodes"])
    assert (m["junction_precision"], m["junction_recall"], m["n_branchings"]) == (1.0, 1.0, 7)
    n_pred, n_true = junction_matches(graph_junctions(sk), tj)
    assert n_true == 7 and n_pred == len(graph_junctions(sk)) - 1  # all but the crossing
    # the trunk's top goes to the canes file and back
    with h5py.File(tmp_path / "c.h5", "w") as f:
        write_scan_canes(f, vc)
    with h5py.File(tmp_path / "c.h5", "r") as f:
        back = read_scan_canes(f, "v")
    assert np.allclose(back.trunk_top, [0.05, 0, 1.7]) and len(back.branchings()) == 7


def test_trunk_top_is_the_fork_not_an_arm_rising_steeply_from_it():
    """The trunk forks 10 cm below the wire and each arm climbs to it at 63 degrees, steep
    enough to read as trunk: the highest trunk node is an arm's bend 11 cm from the fork;
    the trunk's top is the fork, where the trunk meets the arms below the cordon's height."""
    from skeleton.canes.decompose import TRUNK_WINDOW_M, cordon_height, split_cordon, trunk_top

    b = Builder()
    ti = b.path(line([0.05, 0, 0.0], [0.05, 0, 1.6], 0.05), 0.03, F.CORDON, 1)
    for sign in (-1, 1):
        bend = [0.05 + sign * 0.05, 0, 1.7]
        bi = b.path(line([0.05, 0, 1.6], bend), 0.02, F.CORDON, 2, start=ti[-1])
        b.path(line(bend, [sign * 1.0, 0, 1.7]), 0.02, F.CORDON, 2, start=bi[-1])
    sk = b.skeleton()
    trunk, arms = split_cordon(sk, np.full(len(sk.edges), F.CORDON, np.uint8))
    tn = np.unique(sk.edges[trunk])
    tn = tn[np.abs(sk.nodes[tn, 0]) <= TRUNK_WINDOW_M]
    highest = sk.nodes[tn[np.argmax(sk.nodes[tn, 2])]]  # the rule before: an arm's bend
    assert highest[2] == pytest.approx(1.7) and abs(highest[0] - 0.05) == pytest.approx(0.05)
    z = cordon_height(sk, arms)
    assert z == pytest.approx(1.7)
    assert np.allclose(trunk_top(sk, trunk, arms, z), [0.05, 0, 1.6])


def test_junction_matches_counts_both_ways():
    from skeleton.evaluate.truth import junction_matches

    pred = np.array([[0, 0, 0], [0.02, 0, 0], [1, 0, 0]], float)
    true = np.array([[0, 0, 0.01], [0.5, 0, 0]], float)
    assert junction_matches(pred, true, 0.03) == (2, 1)
    assert junction_matches(np.zeros((0, 3)), true) == (0, 0)


def test_cane_metrics_against_the_truth_the_cameras_see():
    """With every true edge seen the scores are the plain ones (this truth shares a node at
    B and C's crossing: 8 true junctions, the model's 7 branchings hit all but it); with cane
    E hidden from the cameras E is no true cane and its base no true junction, so the
    model's E (made from a cloud that did show it) is a false cane and a false branching."""
    from skeleton.canes.truth import truth_metrics

    b, _ = merged_vine(gap=False)
    truth = b.truth()
    vc = CaneModel().run(b.skeleton(), scan_id="v")
    rule = SpurRule()
    every = np.ones(len(truth["edges"]), bool)
    m = truth_metrics(vc, truth, every, 0.10, rule)
    assert (m["precision"], m["recall"], m["n_true"]) == (1.0, 1.0, 6)
    assert (m["n_true_junctions"], m["n_branchings"], m["junction_precision"]) == (8, 7, 1.0)
    assert m["junction_recall"] == pytest.approx(7 / 8)
    hidden = every & (truth["cane_id"] != 13)
    m = truth_metrics(vc, truth, hidden, 0.10, rule)
    assert (m["n_true"], m["n_pred"], m["n_matched"]) == (5, 6, 5)
    assert m["recall"] == 1.0 and m["precision"] == pytest.approx(5 / 6)
    assert m["n_true_junctions"] == 7
    assert m["junction_precision"] == m["junction_recall"] == pytest.approx(6 / 7)
    # branching_metrics needs one of the two truths to score against
    from skeleton.canes.truth import branching_metrics

    with pytest.raises(ValueError, match="points or the seen edges"):
        branching_metrics(vc, truth)
