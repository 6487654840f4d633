"""Canes files: the per-cane models of a skeletons file's scans, as HDF5 or JSON.

HDF5 (root attr kind="canes", layout in `vinedata.format`, checked by `vine data check`):
per scan the cane table, the polylines, the cut table and the model's JSON attribute.
JSON: one document {"schema", "version", "skeletons", "method", "scans": [VineCanes...],
"failed": {scan: reason}} (docs/canes.md). Both are written to a temporary name and
renamed into place.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from vinedata import format as F
from vinedata.atomic import atomic_path
from vinedata.errors import FormatError, VineError

from skeleton.canes.model import SCHEMA, SCHEMA_VERSION, Cane, CutPoint, VineCanes

__all__ = ["cane_table", "cut_table", "write_scan_canes", "write_canes_json", "read_scan_canes",
           "open_canes", "canes_document"]


def cane_table(vc: VineCanes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(table (K, CANE_COLUMNS), polylines (P, 3), offsets (K + 1,)) of a cane model."""
    rows = [[c.id, -1 if c.parent is None else c.parent, float(c.attached), c.source_vine,
             c.length_m, c.base_diameter_m(), c.mean_diameter_m, c.n_nodes, *c.base, *c.tip,
             c.base_offset_m]
            for c in vc.canes]
    table = np.asarray(rows, np.float64).reshape(-1, len(F.CANE_COLUMNS))
    polys = [c.polyline for c in vc.canes]
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in polys])]).astype(np.int64)
    points = np.concatenate(polys) if polys else np.zeros((0, 3))
    return table, np.asarray(points, np.float64), offsets


def cut_table(vc: VineCanes) -> np.ndarray:
    rows = [[c.cane, *c.position, *c.approach, c.s_m, c.keep_nodes, float(c.reachable)]
            for c in vc.cuts]
    return np.asarray(rows, np.float64).reshape(-1, len(F.CUT_COLUMNS))


def model_attrs(vc: VineCanes) -> str:
    d = vc.as_dict()
    return F.encode_json({k: d[k] for k in ("cordon", "rule", "params", "summary")}, strict=True)


def write_scan_canes(f, vc: VineCanes) -> None:
    """One scan's cane model into an open canes file."""
    g = f.require_group(F.scan_path(vc.scan_id))
    table, points, offsets = cane_table(vc)
    for name, arr in ((F.C_CANE_TABLE, table), (F.C_POLYLINES, points),
                      (F.C_POLYLINE_OFFSETS, offsets), (F.C_CUT_TABLE, cut_table(vc))):
        if name in g:
            del g[name]
        g.create_dataset(name, data=arr)
    g.attrs[F.A_MODEL] = model_attrs(vc)


def canes_document(models: list[VineCanes], skeletons: str, method: str,
                   failed: dict[str, str]) -> dict:
    return {"schema": SCHEMA, "version": SCHEMA_VERSION, "skeletons": str(skeletons),
            "method": method, "scans": [m.as_dict() for m in models], "failed": failed}


def write_canes_json(path: str | os.PathLike, doc: dict, overwrite: bool = False) -> Path:
    with atomic_path(Path(path), overwrite=overwrite) as tmp:
        Path(tmp).write_text(F.encode_json(doc, strict=True, indent=1) + "\n")
    return Path(path)


def open_canes(path: str | os.PathLike):
    from vinedata.store import open_derived

    return open_derived(path, F.KIND_CANES, "expected output of 'vine skeleton canes'")


def read_scan_canes(f, scan_id: str) -> VineCanes:
    """One scan's cane model from an open canes file (polylines, table and cuts; per-segment
    radii are not stored, so each cane carries its mean radius)."""
    where = F.scan_path(scan_id)
    if where not in f:
        raise VineError(f"{f.filename}: no scan {scan_id!r}")
    g = f[where]
    try:
        table = g[F.C_CANE_TABLE][()]
        points = g[F.C_POLYLINES][()]
        offsets = g[F.C_POLYLINE_OFFSETS][()]
        cuts = g[F.C_CUT_TABLE][()]
        model = json.loads(g.attrs[F.A_MODEL])
    except (KeyError, ValueError) as e:
        raise FormatError(f"{f.filename}: scan {scan_id}: unreadable cane model ({e})") from None
    col = {n: i for i, n in enumerate(F.CANE_COLUMNS)}
    if table.ndim != 2 or table.shape[1] not in (len(F.CANE_COLUMNS), F.CANE_COLUMNS_V1):
        raise FormatError(f"{f.filename}: scan {scan_id}: cane table of shape {table.shape}")
    # a table of the older layout has no base offsets: its canes start at the axis (0)
    has_offset = table.shape[1] == len(F.CANE_COLUMNS)
    internode = float(model["params"].get("internode_m", 0.1))
    canes = []
    for k, row in enumerate(table):
        poly = points[offsets[k]:offsets[k + 1]]
        canes.append(Cane(id=int(row[col["id"]]),
                          parent=None if row[col["parent"]] < 0 else int(row[col["parent"]]),
                          attached=bool(row[col["attached"]]),
                          source_vine=int(row[col["source_vine"]]), polyline=poly,
                          radius=np.full(len(poly) - 1, 0.5 * row[col["mean_diameter_m"]]),
                          edges=np.full(len(poly) - 1, -1, np.int64), internode_m=internode,
                          base_offset_m=float(row[col["base_offset_m"]]) if has_offset else 0.0))
    cut = [CutPoint(cane=int(r[0]), position=r[1:4], approach=r[4:7], s_m=float(r[7]),
                    keep_nodes=int(r[8]), reachable=bool(r[9])) for r in cuts]
    cordon = model["cordon"]
    trunk = cordon.get("trunk_x_m")
    return VineCanes(scan_id=scan_id, canes=canes, cuts=cut,
                     cordon_extent_x=tuple(cordon["extent_x"]), cordon_z_m=cordon["z_m"],
                     trunk_x_m=float("nan") if trunk is None else trunk,
                     trunk_top=None if cordon.get("trunk_top") is None
                     else np.asarray(cordon["trunk_top"], np.float64),
                     rule=model["rule"], params=model["params"])
