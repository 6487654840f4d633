"""Pruning-weight features from the cane model: only this vine's wood, only what is cut.

The paper's features count every cane the cameras see, the neighbours' included, and the
parts a pruner leaves on the vine. `pruned_cane_volume_m3` counts this vine's canes only
(attributed by `skeleton.canes.decompose.attribute`) and only beyond the rule's cuts:
Σ π r² L over each cane's segments past its cut (a cane with no cut is kept whole; a cane
cut at its base counts whole). Fragments (no base seen) count in full where they are this
vine's: their wood is pruned under any rule that keeps spurs, and leaving them out would
drop every occluded cane. `pruned_cane_length_m` is the same wood's length, Σ L, free of
the skeleton's radius error (1.3-1.6 mm in diameter at `small`, squared in a volume);
`benchmarks/canes.py` scores both against the five-feature model (docs/canes.md).
"""

from __future__ import annotations

from skeleton.canes.model import THIS_VINE, VineCanes

__all__ = ["pruned_cane_volume_m3", "pruned_cane_length_m", "own_cane_volume_m3"]


def _pruned(vc: VineCanes):
    """(cane, arc length from which it is cut away) for this vine's wood the cuts remove."""
    cut_at = {c.cane: c.s_m for c in vc.cuts}
    for c in vc.canes:
        if c.source_vine != THIS_VINE:
            continue
        if c.id in cut_at:
            yield c, cut_at[c.id]
        elif not c.attached or c.parent is not None:
            # a fragment, or a lateral beyond a cut: it falls with the pruning
            yield c, 0.0


def pruned_cane_volume_m3(vc: VineCanes) -> float:
    """Volume (m³) of this vine's cane wood that the cuts of `vc` remove."""
    return float(sum(c.volume_m3(from_m=s) for c, s in _pruned(vc)))


def pruned_cane_length_m(vc: VineCanes) -> float:
    """Length (m) of this vine's cane wood that the cuts of `vc` remove."""
    return float(sum(max(c.length_m - s, 0.0) for c, s in _pruned(vc)))


def own_cane_volume_m3(vc: VineCanes) -> float:
    """Volume (m³) of all this vine's cane wood, kept parts included (the synthetic pruning
    weight's own definition: every one-year cane of the vine, `dataset_cards/vine-synth.md`)."""
    return float(sum(c.volume_m3() for c in vc.canes if c.source_vine == THIS_VINE))
