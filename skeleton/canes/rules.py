"""Pruning rules: where to cut the canes of a `VineCanes`, as a viticulturist would.

    SpurRule(nodes=2)             every cane of this vine cut just above its node `nodes`
                                  (two-node spurs: Badr, Hoffman & Bates 2018, Am. J. Enol.
                                  Vitic. 69(4):386, the Concord spur treatment)
    BalancedRule(30, 10, 5)       Concord's "30 + 10" balanced pruning: 30 nodes kept for the
                                  first pound of prunings, 10 for each further pound (Univ. of
                                  Illinois Extension, "Pruning and training grape vines"),
                                  kept on the longest (most vigorous) canes as
                                  `nodes_per_cane`-node canes (Badr et al.'s five-node canes);
                                  every other cane of this vine is cut at its base.
                                  `rank="diameter"` keeps the thickest instead, the pruner's
                                  eye, which stereo at `small` cannot rank by (docs/canes.md)

Node k of a cane sits k internodes beyond where it leaves the parent wood's surface
(`Cane.base_offset_m` from its base on the axis; `Cane.internode_m`); a cut "just above
node n" is `above_node_m` beyond it, a cane removed is cut `above_base_m` beyond the surface. Canes of neighbouring vines are never cut here (they
are their own vine's); laterals on a kept part of a cane are cut at their base, laterals
beyond a cut fall with it. Fragments (canes whose base was not seen) get no cut: their nodes
cannot be counted from the base. Each cut's approach is the camera-side direction (+y, the
robot looking at the vine) made perpendicular to the cane there.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from vinedata.errors import VineError
from vinedata.pruning import KG_PER_LB, balanced_nodes  # noqa: F401 (KG_PER_LB re-exported)

from skeleton.canes.model import THIS_VINE, Cane, CutPoint, VineCanes, check_number

__all__ = ["SpurRule", "BalancedRule", "make_rule", "RULES", "approach_direction",
           "KG_PER_LB", "balanced_nodes"]

TOWARDS_VINE = np.array([0.0, 1.0, 0.0])


def approach_direction(tangent: np.ndarray, towards: np.ndarray = TOWARDS_VINE) -> np.ndarray:
    """`towards` with its component along the cane removed (unit); straight up if parallel."""
    t = tangent / max(np.linalg.norm(tangent), 1e-12)
    a = towards - (towards @ t) * t
    n = np.linalg.norm(a)
    if n < 1e-6:  # a cane pointing at the camera: come from above instead
        up = np.array([0.0, 0.0, -1.0])
        a = up - (up @ t) * t
        n = np.linalg.norm(a)
    return a / n


def _check_number(name: str, value, lo: float, hi: float, integer: bool = False) -> None:
    check_number("pruning rule", name, value, lo, hi, integer)


class _Rule:
    """Shared by the rules: cut placement on one cane."""

    name = ""
    above_node_m: float
    above_base_m: float
    max_approach_deg: float

    def cut_at(self, cane: Cane, keep_nodes: int) -> CutPoint | None:
        """The cut that leaves `keep_nodes` nodes on the cane (None: it has no more)."""
        # from where the cane leaves its parent wood's surface, not from the axis
        if keep_nodes == 0:
            s = cane.base_offset_m + self.above_base_m
        else:
            s = cane.base_offset_m + keep_nodes * cane.internode_m + self.above_node_m
        if s >= cane.length_m:
            return None
        pos, tangent = cane.point_at(s)
        a = approach_direction(tangent)
        reachable = bool(np.degrees(np.arccos(np.clip(a @ TOWARDS_VINE, -1, 1)))
                         <= self.max_approach_deg)
        return CutPoint(cane=cane.id, position=pos, approach=a, s_m=float(s),
                        keep_nodes=int(keep_nodes), reachable=reachable)

    def laterals(self, vc: VineCanes, kept_s: dict[int, float]) -> list[CutPoint]:
        """Laterals that start on a kept part of their parent are cut at their base."""
        out = []
        for c in vc.canes:
            if c.parent is None or c.parent not in kept_s or not c.attached:
                continue
            parent = vc.canes[c.parent]
            # where the lateral leaves its parent, as arc length along the parent
            d = np.linalg.norm(parent.polyline - c.base, axis=1)
            s_on = float(np.concatenate([[0], np.cumsum(parent.segment_lengths)])[int(np.argmin(d))])
            if s_on < kept_s[c.parent]:
                cut = self.cut_at(c, 0)
                if cut is not None:
                    out.append(cut)
        return out


class SpurRule(_Rule):
    """Spur pruning: each cane of this vine cut just above node `nodes` from its base."""

    name = "spur"

    def __init__(self, nodes: int = 2, above_node_m: float = 0.02, above_base_m: float = 0.01,
                 max_approach_deg: float = 60.0):
        self.nodes = nodes
        self.above_node_m = above_node_m
        self.above_base_m = above_base_m
        self.max_approach_deg = max_approach_deg
        _check_number("nodes", nodes, 1, 20, integer=True)
        _check_common(self)

    def get_params(self) -> dict:
        return {"rule": self.name, "nodes": int(self.nodes), "above_node_m": self.above_node_m,
                "above_base_m": self.above_base_m, "max_approach_deg": self.max_approach_deg}

    def apply(self, vc: VineCanes, pruning_weight_kg: float | None = None) -> VineCanes:
        cuts, kept = [], {}
        for c in vc.canes:
            if c.source_vine != THIS_VINE or not c.attached or c.parent is not None:
                continue
            cut = self.cut_at(c, int(self.nodes))
            kept[c.id] = cut.s_m if cut is not None else c.length_m
            if cut is not None:
                cuts.append(cut)
        cuts += self.laterals(vc, kept)
        return replace(vc, cuts=cuts, rule=self.get_params())


# sort keys of the balanced rule's canes (`rank`), the first kept first
RANKS = {"diameter": lambda c: -c.base_diameter_m(), "length": lambda c: -c.length_m}


class BalancedRule(_Rule):
    """Concord's "30 + 10" balanced pruning, from the vine's (predicted) pruning weight."""

    name = "balanced"

    def __init__(self, first_pound_nodes: int = 30, per_pound_nodes: int = 10,
                 nodes_per_cane: int = 5, above_node_m: float = 0.02, above_base_m: float = 0.01,
                 max_approach_deg: float = 60.0, rank: str = "length"):
        self.first_pound_nodes = first_pound_nodes
        self.per_pound_nodes = per_pound_nodes
        self.nodes_per_cane = nodes_per_cane
        self.above_node_m = above_node_m
        self.above_base_m = above_base_m
        self.max_approach_deg = max_approach_deg
        self.rank = rank
        _check_number("first_pound_nodes", first_pound_nodes, 1, 500, integer=True)
        _check_number("per_pound_nodes", per_pound_nodes, 0, 200, integer=True)
        _check_number("nodes_per_cane", nodes_per_cane, 1, 30, integer=True)
        if rank not in RANKS:
            raise VineError(f"balanced rule: rank must be one of {', '.join(RANKS)}, got {rank!r}")
        _check_common(self)

    def get_params(self) -> dict:
        return {"rule": self.name, "first_pound_nodes": int(self.first_pound_nodes),
                "per_pound_nodes": int(self.per_pound_nodes),
                "nodes_per_cane": int(self.nodes_per_cane), "above_node_m": self.above_node_m,
                "above_base_m": self.above_base_m, "max_approach_deg": self.max_approach_deg,
                "rank": self.rank}

    def apply(self, vc: VineCanes, pruning_weight_kg: float | None = None) -> VineCanes:
        if pruning_weight_kg is None or not math.isfinite(pruning_weight_kg):
            raise VineError(f"scan {vc.scan_id}: the balanced rule needs the vine's predicted "
                            f"pruning weight (kg), got {pruning_weight_kg!r}")
        budget = balanced_nodes(pruning_weight_kg, self.first_pound_nodes, self.per_pound_nodes)
        own = [c for c in vc.canes if c.source_vine == THIS_VINE and c.attached
               and c.parent is None]
        # the most vigorous canes carry the crop: the longest, or the thickest (the pencil-thick
        # canes a pruner's eye keeps); measured diameters at `small` barely rank the canes
        # (Spearman ρ 0.1-0.2 against the truth, docs/canes.md), lengths do
        own.sort(key=RANKS[self.rank])
        cuts, kept, left = [], {}, budget
        for c in own:
            keep = int(min(self.nodes_per_cane, left, c.n_nodes))
            cut = self.cut_at(c, keep)
            kept_s = cut.s_m if cut is not None else c.length_m
            if keep > 0:
                kept[c.id] = kept_s
            left -= keep
            if cut is not None:
                cuts.append(cut)
        cuts += self.laterals(vc, kept)
        rule = {**self.get_params(), "pruning_weight_kg": round(float(pruning_weight_kg), 4),
                "node_budget": budget, "kept_nodes": budget - left}
        return replace(vc, cuts=cuts, rule=rule)


def _check_common(rule: _Rule) -> None:
    _check_number("above_node_m", rule.above_node_m, 0.0, 0.1)
    _check_number("above_base_m", rule.above_base_m, 0.0, 0.1)
    _check_number("max_approach_deg", rule.max_approach_deg, 0.0, 90.0)


RULES = {"spur": SpurRule, "balanced": BalancedRule}


def make_rule(name: str, **params) -> _Rule:
    """A rule by name with its parameters (bad names and out-of-range values: VineError)."""
    if name not in RULES:
        raise VineError(f"unknown pruning rule {name!r} (choose {', '.join(RULES)})")
    try:
        return RULES[name](**params)
    except TypeError as e:
        raise VineError(f"pruning rule {name}: {e}") from None
