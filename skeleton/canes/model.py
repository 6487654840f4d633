"""The per-cane vine model: canes, their source vine, cut points (results and their JSON form).

A `VineCanes` is what `skeleton.canes.CaneModel.run` returns for one scan and what
`vine skeleton canes` writes (docs/canes.md has the JSON schema robots read). Everything is
in the dataset's world frame, metres: x along the row, y from the robot towards the vine,
z up, origin on the ground at this vine's post.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from vinedata.errors import VineError

SCHEMA = "vineskel.canes"
SCHEMA_VERSION = 2  # 2: canes carry base_offset_m (nodes and cuts from the wood's surface)
# source vine codes: the dataset's truth `vine_offset` convention
THIS_VINE, LEFT_NEIGHBOUR, RIGHT_NEIGHBOUR = 0, -1, 1
SOURCE_NAMES = {THIS_VINE: "this", LEFT_NEIGHBOUR: "left", RIGHT_NEIGHBOUR: "right"}
CANE_KINDS = ("attached", "lateral", "fragment")  # `Cane.kind`


def check_number(what: str, name: str, value, lo: float, hi: float, integer: bool = False) -> None:
    """One line for a parameter out of range (bools and NaN are not numbers here)."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and \
        math.isfinite(value) and lo <= value <= hi
    if ok and integer:
        ok = float(value).is_integer()
    if not ok:
        kind = "an integer" if integer else "a number"
        raise VineError(f"{what}: {name} must be {kind} in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class Cane:
    """One cane: a path from its base (on the cordon, or on its parent cane) to its tip.

    `parent` is the id of the cane a lateral grows from (None for canes on the cordon and
    for fragments); `attached` is False for a fragment whose base was not seen (occluded),
    so its length and node count are lower bounds and no cut is placed on it.
    """

    id: int
    parent: int | None
    attached: bool
    source_vine: int  # THIS_VINE, LEFT_NEIGHBOUR or RIGHT_NEIGHBOUR
    polyline: np.ndarray  # (k, 3) from base to tip
    radius: np.ndarray  # (k - 1,) per polyline segment, metres
    edges: np.ndarray  # (k - 1,) skeleton edge index per polyline segment
    internode_m: float
    # arc length from the base (on the parent wood's axis) to where the cane leaves that
    # wood's surface: the cordon's radius there (a lateral: its parent's); 0 for a fragment.
    # Nodes are counted, and cuts placed, from the surface: a cut 1 cm "above the base"
    # measured from the axis would lie inside a 2.4-6 cm cordon
    base_offset_m: float = 0.0

    @property
    def kind(self) -> str:
        """"lateral" (on a parent cane), "attached" (on the cordon) or "fragment" (no base seen)."""
        return "lateral" if self.parent is not None else ("attached" if self.attached else "fragment")

    @property
    def base(self) -> np.ndarray:
        return self.polyline[0]

    @property
    def tip(self) -> np.ndarray:
        return self.polyline[-1]

    @property
    def segment_lengths(self) -> np.ndarray:
        return np.linalg.norm(np.diff(self.polyline, axis=0), axis=1)

    @property
    def length_m(self) -> float:
        return float(self.segment_lengths.sum())

    @property
    def mean_diameter_m(self) -> float:
        """Length-weighted mean diameter."""
        w = self.segment_lengths
        return float(2 * np.sum(w * self.radius) / max(w.sum(), 1e-12))

    def base_diameter_m(self, over_m: float = 0.05) -> float:
        """Length-weighted mean diameter over the first `over_m` of the cane."""
        w = self.segment_lengths
        s0 = np.concatenate([[0.0], np.cumsum(w)[:-1]])
        wk = np.clip(over_m - s0, 0.0, w)
        if wk.sum() <= 0:
            return float(2 * self.radius[0])
        return float(2 * np.sum(wk * self.radius) / wk.sum())

    @property
    def n_nodes(self) -> int:
        """Estimated node (bud) count: one node per internode along the cane beyond the
        parent wood's surface."""
        return int(np.floor(max(self.length_m - self.base_offset_m, 0.0) / self.internode_m
                            + 1e-9))

    def volume_m3(self, from_m: float = 0.0) -> float:
        """Wood volume (Σ π r² L) of the cane beyond arc length `from_m` from its base."""
        w = self.segment_lengths
        s0 = np.concatenate([[0.0], np.cumsum(w)[:-1]])
        part = np.clip(s0 + w - from_m, 0.0, w)
        return float(np.sum(np.pi * self.radius ** 2 * part))

    def point_at(self, s_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Point at arc length `s_m` from the base and the unit tangent there."""
        w = self.segment_lengths
        cum = np.concatenate([[0.0], np.cumsum(w)])
        s = float(np.clip(s_m, 0.0, cum[-1]))
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(w) - 1))
        t = (s - cum[i]) / max(w[i], 1e-12)
        d = self.polyline[i + 1] - self.polyline[i]
        return self.polyline[i] + t * d, d / max(np.linalg.norm(d), 1e-12)

    def as_dict(self) -> dict:
        return {"id": self.id, "parent": self.parent, "attached": self.attached,
                "source_vine": SOURCE_NAMES[self.source_vine],
                "base": _r(self.base), "tip": _r(self.tip),
                "polyline": [_r(p) for p in self.polyline],
                "length_m": round(self.length_m, 4),
                "base_diameter_m": round(self.base_diameter_m(), 5),
                "mean_diameter_m": round(self.mean_diameter_m, 5),
                "base_offset_m": round(self.base_offset_m, 4),
                "nodes": self.n_nodes}


@dataclass(frozen=True)
class CutPoint:
    """Where to cut: on cane `cane`, at arc length `s_m` from its base.

    `approach` is the unit direction the cutter moves in: perpendicular to the cane and
    towards the vine from the camera side (+y); `reachable` says it stays within
    `max_approach_deg` of +y, so the tool can come from the robot's side of the row.
    `keep_nodes` is the number of nodes the cut leaves on the cane (0: the cane is removed).
    """

    cane: int
    position: np.ndarray
    approach: np.ndarray
    s_m: float
    keep_nodes: int
    reachable: bool

    def as_dict(self) -> dict:
        return {"cane": self.cane, "position": _r(self.position),
                "approach": [round(float(v), 4) for v in self.approach],
                "s_m": round(self.s_m, 4), "keep_nodes": self.keep_nodes,
                "reachable": self.reachable}


@dataclass(frozen=True)
class VineCanes:
    """One scan's cane model: the cordon found, the canes, the cut points of a rule."""

    scan_id: str
    canes: list[Cane]
    cuts: list[CutPoint]
    cordon_extent_x: tuple[float, float]  # this vine's cordon along the row (m)
    cordon_z_m: float  # median cordon height
    trunk_x_m: float  # where this vine's trunk meets the cordon (NaN: no trunk seen)
    rule: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    dropped_short: int = 0  # traced pieces shorter than the minimum cane length
    dropped_thick: int = 0  # traced pieces thicker than a cane
    dropped_duplicate: int = 0  # canes that were a longer cane's wood traced twice
    dropped_stub: int = 0  # short canes from the cordon ending in a junction (way on lost)
    trunk_top: np.ndarray | None = None  # (3,) where the trunk meets the cordon; None: not seen

    def own(self) -> list[Cane]:
        return [c for c in self.canes if c.source_vine == THIS_VINE]

    def branchings(self) -> np.ndarray:
        """Where the vine branches, (k, 3): the trunk's top, the base of every cane on the
        cordon and of every lateral on its parent cane. These are the plant's junctions; a
        skeleton's junctions also hold every place where canes cross or touch, which the
        tracing walks straight through (`skeleton.canes.trace.pair_junctions`)."""
        pts = [c.base for c in self.canes if c.parent is not None or c.attached]
        if self.trunk_top is not None:
            pts.append(np.asarray(self.trunk_top, np.float64))
        return np.array(pts, np.float64).reshape(-1, 3)

    def summary(self) -> dict:
        own = self.own()
        return {"scan": self.scan_id, "canes": len(self.canes), "own_canes": len(own),
                "laterals": sum(c.parent is not None for c in self.canes),
                "fragments": sum(not c.attached for c in self.canes),
                "neighbour_canes": len(self.canes) - len(own),
                "own_length_m": round(sum(c.length_m for c in own), 3),
                "own_nodes": int(sum(c.n_nodes for c in own)),
                "cuts": len(self.cuts), "kept_nodes": int(sum(c.keep_nodes for c in self.cuts)),
                "cordon_extent_x": [round(v, 3) for v in self.cordon_extent_x],
                "dropped_short": self.dropped_short, "dropped_thick": self.dropped_thick,
                "dropped_duplicate": self.dropped_duplicate, "dropped_stub": self.dropped_stub}

    def as_dict(self) -> dict:
        return {"schema": SCHEMA, "version": SCHEMA_VERSION, "scan": self.scan_id,
                "frame": "dataset world frame, metres: x along the row, y robot to vine, z up",
                "cordon": {"extent_x": [round(v, 4) for v in self.cordon_extent_x],
                           "z_m": round(self.cordon_z_m, 4),
                           "trunk_x_m": None if not np.isfinite(self.trunk_x_m)
                           else round(self.trunk_x_m, 4),
                           "trunk_top": None if self.trunk_top is None else _r(self.trunk_top)},
                "rule": self.rule, "params": self.params,
                "canes": [c.as_dict() for c in self.canes],
                "cuts": [c.as_dict() for c in self.cuts],
                "summary": self.summary()}

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), indent=1)


def surface_offset(base: np.ndarray, samples: np.ndarray, radius: np.ndarray,
                   window_m: float = 0.05) -> float:
    """Distance from a base on the parent wood's axis to its surface: the median radius of
    the parent's samples (`samples` (n, 3), `radius` (n,)) within `window_m` of the base,
    the nearest sample's where none is (0 without samples)."""
    if len(samples) == 0:
        return 0.0
    d = np.linalg.norm(np.asarray(samples, np.float64) - np.asarray(base, np.float64), axis=1)
    near = d <= window_m
    return float(np.median(radius[near]) if near.any() else radius[int(np.argmin(d))])


def cane_samples(c: Cane, step_m: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Points every `step_m` along a cane's polyline and the radius of the segment each is on."""
    from vinedata.geometry import sample_segments

    pts, seg = sample_segments(c.polyline[:-1], c.polyline[1:], step_m)
    return pts, c.radius[seg]


def _r(p) -> list[float]:
    return [round(float(v), 4) for v in p]
