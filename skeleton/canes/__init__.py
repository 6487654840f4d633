"""The per-cane vine model: skeleton -> canes -> source vine -> pruning cut points (issue 16).

`decompose` (the steps, one function each, and `CaneModel`), `rules` (spur and "30 + 10"
balanced pruning), `model` (the results and their JSON schema), `truth` (scores against
synthetic truth), `figures` (one PNG per scan). docs/canes.md describes them.
"""

from skeleton.canes.decompose import CaneError, CaneModel
from skeleton.canes.model import Cane, CutPoint, VineCanes
from skeleton.canes.rules import BalancedRule, SpurRule, make_rule

__all__ = ["CaneError", "CaneModel", "Cane", "CutPoint", "VineCanes",
           "BalancedRule", "SpurRule", "make_rule"]
