"""A pruning-weight feature from the cane model: only this vine's wood, only what is cut.

The paper's features count every cane the cameras see, the neighbours' included, and the
parts a pruner leaves on the vine. `pruned_cane_volume_m3` counts this vine's canes only
(attributed by `skeleton.canes.decompose.attribute`) and only beyond the rule's cuts:
Σ π r² L over each cane's segments past its cut (a cane with no cut is kept whole; a cane
cut at its base counts whole). Fragments (no base seen) count in full where they are this
vine's: their wood is pruned under any rule that keeps spurs, and leaving them out would
drop every occluded cane.
"""

from __future__ import annotations

from skeleton.canes.model import THIS_VINE, VineCanes

__all__ = ["pruned_cane_volume_m3", "own_cane_volume_m3"]


def pruned_cane_volume_m3(vc: VineCanes) -> float:
    """Volume (m³) of this vine's cane wood that the cuts of `vc` remove."""
    cut_at = {c.cane: c.s_m for c in vc.cuts}
    total = 0.0
    for c in vc.canes:
        if c.source_vine != THIS_VINE:
            continue
        if c.id in cut_at:
            total += c.volume_m3(from_m=cut_at[c.id])
        elif not c.attached or c.parent is not None:
            # a fragment, or a lateral beyond a cut: it falls with the pruning
            total += c.volume_m3()
    return total


def own_cane_volume_m3(vc: VineCanes) -> float:
    """Volume (m³) of all this vine's cane wood, kept parts included (the synthetic pruning
    weight's own definition: every one-year cane of the vine, `dataset_cards/vine-synth.md`)."""
    return float(sum(c.volume_m3() for c in vc.canes if c.source_vine == THIS_VINE))
