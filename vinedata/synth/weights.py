"""What a vine's measured pruning weight is: the wood a pruner cut off, as a scale read it.

    WEIGHT_MODELS = ("field", "volume")
    measured_weight(tubes, spacing_m, rng, params) -> (kg, record)

`volume` (generator version 2's only model): density x the vine's whole one-year wood
volume, plus scale noise. `field` (the default) adds the sources a field measurement
carries, each a named parameter whose value and source are in dataset_cards/vine-synth.md:

- `density_cv`: fresh density varies from vine to vine (dry matter and water content);
- `retain_rule`: only the pruned part is weighed; the pruner leaves nodes on the vine
  (`balanced`: Concord's "30 + 10" from the vine's own prunings, laid as 5-node canes on
  its thickest canes; `spur`: two nodes on every cane; `none`: everything is cut);
- `misassign_prob`: a cane grown into the neighbour's space is, with this chance, pulled
  out with the neighbour's prunings (and a neighbour cane in this vine's space with this
  vine's), though the paper's crew assigned canes to their source vine;
- `weight_noise_rel`, `weight_noise_kg`: the scale and what clings to the canes.

Only the scene's tubes are read: every number is a function of the true geometry and
the scan's random stream, so images never depend on the weight model.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from vinedata.pruning import balanced_nodes

WEIGHT_MODELS = ("field", "volume")
RETAIN_RULES = ("balanced", "spur", "none")
# the "30 + 10" arithmetic is vinedata.pruning's (skeleton.canes.rules applies it to
# predictions); the retained nodes go on the thickest canes five to a cane (Badr et al.)
BALANCED_BASE_NODES, BALANCED_CANE_NODES = 30, 5
SPUR_NODES = 2


def cone_volume_m3(points: np.ndarray, radius: np.ndarray, upto_m: float = math.inf) -> float:
    """Volume of a tube's chain of truncated cones from its first point to arc length `upto_m`."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    if not np.isfinite(upto_m):
        r0, r1 = radius[:-1], radius[1:]
        return float((np.pi / 3.0 * seg * (r0 * r0 + r0 * r1 + r1 * r1)).sum())
    s = np.concatenate([[0.0], np.cumsum(seg)])
    upto = float(np.clip(upto_m, 0.0, s[-1]))
    k = int(np.searchsorted(s, upto, side="right"))  # points [0, k) lie within
    keep_pts = points[:k]
    keep_r = radius[:k]
    if k < len(points) and upto > s[k - 1]:
        t = (upto - s[k - 1]) / max(s[k] - s[k - 1], 1e-12)
        keep_pts = np.vstack([keep_pts, points[k - 1] + t * (points[k] - points[k - 1])])
        keep_r = np.concatenate([keep_r, [radius[k - 1] + t * (radius[k] - radius[k - 1])]])
    if len(keep_pts) < 2:
        return 0.0
    return cone_volume_m3(keep_pts, keep_r)


def _one_year(tubes: Sequence, vine_offset: int) -> list[int]:
    return [i for i, t in enumerate(tubes)
            if t.vine_offset == vine_offset and t.cane_age == 1 and t.in_skeleton]


def _primary(tubes: Sequence, i: int) -> bool:
    """A cane from the cordon (a lateral's parent is another one-year tube)."""
    p = tubes[i].parent
    return p is None or tubes[p[0]].cane_age != 1


def retained_volume_m3(tubes: Sequence, own: Sequence[int], rule: str, internode_m: float,
                       density_kg_m3: float, volume_m3: float) -> tuple[float, int]:
    """Wood the pruner leaves on the vine under `rule`, and the nodes it keeps.

    Balanced pruning needs the weight of the prunings, which depends on what is kept: the
    answer is the fewest nodes n with n >= 30 + 10 (prunings_lb(n) - 1).
    """
    canes = [i for i in own if _primary(tubes, i)]
    if rule == "none" or not canes:
        return 0.0, 0
    if rule == "spur":
        vol = sum(cone_volume_m3(tubes[i].points, tubes[i].radius, SPUR_NODES * internode_m)
                  for i in canes)
        return float(vol), SPUR_NODES * len(canes)
    # the thickest canes carry the retained nodes, five to a cane (base radius ranks them):
    # vol_at[n] is the wood kept with n nodes
    order = sorted(canes, key=lambda i: -float(tubes[i].radius[0]))
    steps = [0.0]
    for i in order:
        at = [cone_volume_m3(tubes[i].points, tubes[i].radius, j * internode_m)
              for j in range(BALANCED_CANE_NODES + 1)]
        steps += list(np.diff(at))
    vol_at = np.cumsum(steps)

    def wanted(n: int) -> int:  # nodes the rule asks for when n nodes are kept
        return balanced_nodes(density_kg_m3 * (volume_m3 - vol_at[n]), BALANCED_BASE_NODES)

    # more nodes kept -> lighter prunings -> fewer nodes wanted: the fewest nodes that are at
    # least what their own prunings ask for (iterating nodes from 30 can oscillate)
    top = len(vol_at) - 1
    n = next((n for n in range(BALANCED_BASE_NODES, top + 1) if n >= wanted(n)), top)
    n = min(n, top)
    return float(vol_at[n]), int(n)


def crossing(tubes: Sequence, i: int, centre_x: float, spacing_m: float) -> bool:
    """Whether one-year tube `i` reaches past the half-way line towards the other vine."""
    x = tubes[i].points[:, 0] - centre_x
    return bool(np.any(np.abs(x) > 0.5 * spacing_m))


def measured_weight(tubes: Sequence, spacing_m: float, rng: np.random.Generator,
                    params: dict[str, Any]) -> tuple[float, dict[str, Any]]:
    """The pruning weight a crew would record for this vine (kg), and how it was made."""
    rho0 = float(params["density_kg_m3"])
    own = _one_year(tubes, 0)
    volume = float(sum(cone_volume_m3(tubes[i].points, tubes[i].radius) for i in own))
    model = params["weight_model"]
    if model == "volume":
        true_mass = rho0 * volume
        rec = {"weight_model": model, "wood_density_kg_m3": rho0,
               "true_cane_mass_kg": true_mass, "pruned_mass_kg": true_mass}
    else:
        rho = rho0 * float(np.exp(params["density_cv"] * rng.standard_normal()
                                  - 0.5 * params["density_cv"] ** 2))
        kept, nodes = retained_volume_m3(tubes, own, params["retain_rule"], params["internode_m"],
                                         rho, volume)
        pruned = rho * (volume - kept)
        # canes pulled out with the wrong vine; the cane's pruned wood moves (its retained
        # base stays, but a crossing cane is long, so its whole volume is a fair measure)
        out_kg = in_kg = 0.0
        p = params["misassign_prob"]
        for i in own:
            if _primary(tubes, i) and crossing(tubes, i, 0.0, spacing_m) and rng.random() < p:
                out_kg += rho * _with_laterals(tubes, i)
        for off in (-1, 1):
            for i in _one_year(tubes, off):
                if _primary(tubes, i) and crossing(tubes, i, off * spacing_m, spacing_m) \
                        and rng.random() < p:
                    in_kg += rho0 * _with_laterals(tubes, i)
        true_mass = pruned - out_kg + in_kg
        rec = {"weight_model": model, "wood_density_kg_m3": rho, "true_cane_mass_kg": rho * volume,
               "kept_nodes": int(nodes), "kept_mass_kg": rho * kept,
               "misassigned_out_kg": out_kg, "misassigned_in_kg": in_kg,
               "pruned_mass_kg": max(true_mass, 0.0)}
    measured = rec["pruned_mass_kg"] * (1 + params["weight_noise_rel"] * rng.standard_normal()) \
        + params["weight_noise_kg"] * rng.standard_normal()
    rec["cane_volume_m3"] = volume
    return float(max(measured, 0.01)), rec


def _with_laterals(tubes: Sequence, i: int) -> float:
    """Volume of cane `i` and the laterals it carries (they come out with it)."""
    vol = cone_volume_m3(tubes[i].points, tubes[i].radius)
    for t in tubes:
        if t.parent is not None and t.parent[0] == i and t.cane_age == 1:
            vol += cone_volume_m3(t.points, t.radius)
    return vol


def check_weight_params(params: dict[str, Any]) -> None:
    """Range checks, one clear line each (a VineError)."""
    from vinedata.errors import VineError

    if params["weight_model"] not in WEIGHT_MODELS:
        raise VineError(f"unknown weight model {params['weight_model']!r}; choose from "
                        f"{', '.join(WEIGHT_MODELS)}")
    if params["retain_rule"] not in RETAIN_RULES:
        raise VineError(f"unknown retain rule {params['retain_rule']!r}; choose from "
                        f"{', '.join(RETAIN_RULES)}")
    for name, lo, hi in (("density_cv", 0.0, 1.0), ("misassign_prob", 0.0, 1.0),
                         ("internode_m", 0.01, 0.5), ("weight_noise_rel", 0.0, 1.0),
                         ("weight_noise_kg", 0.0, 10.0), ("sign_rate", 0.0, 1.0)):
        v = float(params[name])
        if not lo <= v <= hi:
            raise VineError(f"synth parameter {name} must be in [{lo}, {hi}], got {v}")


__all__ = ["WEIGHT_MODELS", "RETAIN_RULES", "measured_weight", "retained_volume_m3",
           "cone_volume_m3", "check_weight_params"]
