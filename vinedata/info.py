"""Summaries of vinedata files of every kind (what `vine data info` prints).

`summarize` reads the root attributes every kind shares, then adds what the file's kind
holds: a dataset's scans, images and weights; a masks file's pairs and probabilities; a
clouds file's points per class; a skeletons file's methods; an export's vines.
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable

import numpy as np

from vinedata import format as F
from vinedata.store import VineFile


def _plain(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def _dataset(vf: VineFile) -> dict[str, Any]:
    scans = []
    for s in vf.scans():
        pairs = {}
        for pair in s.pairs:
            pairs[pair] = {
                "positions": int(vf.h5[F.image_path(s.scan_id, pair, "left")].shape[0]),
                "image_size": list(s.image_shape(pair)),
                "image_encoding": s.image_encoding(pair),
                "labelled_images": int(s.labelled(pair).sum()),
                "disparity": s.has_disparity(pair),
                "calibrated": s.has_camera(pair),
            }
        a = {k: _plain(v) for k, v in s.attrs.items()}
        scans.append({"scan_id": s.scan_id, "pairs": pairs, "truth": s.has_truth, "attrs": a})
    pw = [s["attrs"].get(F.A_PRUNING_WEIGHT, math.nan) for s in scans]
    pw_known = [w for w in pw if not math.isnan(w)]
    return {
        "pairs": sorted({p for s in scans for p in s["pairs"]}, key=F.PAIRS.index),
        "positions": sorted({v["positions"] for s in scans for v in s["pairs"].values()}),
        "labelled_images": sum(v["labelled_images"] for s in scans for v in s["pairs"].values()),
        "pruning_weight_kg": {
            "known": len(pw_known),
            "min": min(pw_known) if pw_known else None,
            "mean": float(np.mean(pw_known)) if pw_known else None,
            "max": max(pw_known) if pw_known else None,
        },
        "scans": scans,
    }


def _masks(vf: VineFile) -> dict[str, Any]:
    scans = []
    for sid in vf.scan_ids:
        g = vf.h5[F.scan_path(sid)]
        pairs = {}
        for pair in (sorted(g[F.MASKS], key=_pair_order) if F.MASKS in g else []):
            shape = g[F.MASKS][pair].shape
            pairs[pair] = {"positions": int(shape[0]), "image_size": list(shape[1:3]),
                           "probabilities": F.PROBABILITIES in g and pair in g[F.PROBABILITIES]}
        scans.append({"scan_id": sid, "pairs": pairs})
    return {"images": sum(v["positions"] for s in scans for v in s["pairs"].values()),
            "with_probabilities": any(v["probabilities"] for s in scans
                                      for v in s["pairs"].values()),
            "scans": scans}


def _clouds(vf: VineFile) -> dict[str, Any]:
    scans = []
    for sid in vf.scan_ids:
        g = vf.h5[F.scan_path(sid)]
        cls = g[F.POINT_CLASSES][()] if F.POINT_CLASSES in g else np.zeros(0, np.uint8)
        counts = {(F.CLASSES[c] if c < len(F.CLASSES) else "unknown"): int(n)
                  for c, n in zip(*np.unique(cls, return_counts=True))}
        poses = sorted(g[F.CLOUD_POSES], key=_pair_order) if F.CLOUD_POSES in g else []
        scans.append({"scan_id": sid, "n_points": int(len(cls)), "classes": counts,
                      "pairs": poses})
    return {"n_points": sum(s["n_points"] for s in scans), "scans": scans}


def _skeletons(vf: VineFile) -> dict[str, Any]:
    scans = []
    for sid in vf.scan_ids:
        g = vf.h5[F.scan_path(sid)]
        methods = {}
        for m in sorted(g):
            arrays = {k: g[m][k][()] for k in ("nodes", "edges", "cluster") if k in g[m]}
            nodes = np.asarray(arrays.get("nodes", np.zeros((0, 3))), float).reshape(-1, 3)
            edges = np.asarray(arrays.get("edges", np.zeros((0, 2))), np.int64).reshape(-1, 2)
            ok = edges.size == 0 or (edges.min() >= 0 and edges.max() < len(nodes))
            length = float(np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1).sum()) \
                if ok and len(edges) else (0.0 if ok else None)
            methods[m] = {"nodes": len(nodes), "segments": len(edges),
                          "clusters": int(len(np.unique(arrays.get("cluster", [])))),
                          "length_m": length}
        scans.append({"scan_id": sid, "methods": methods})
    return {"methods": sorted({m for s in scans for m in s["methods"]}), "scans": scans}


def _pruning_weight(vf: VineFile) -> dict[str, Any]:
    import json

    scans = []
    for sid in vf.scan_ids:
        g = vf.h5[F.scan_path(sid)]
        scans.append({"scan_id": sid,
                      "pruning_weight_kg": float(g.attrs.get(F.A_PRUNING_WEIGHT, math.nan)),
                      "cane_points": len(g[F.E_CANE_POINTS]) if F.E_CANE_POINTS in g else 0,
                      "cordon_points": len(g[F.E_CORDON_POINTS]) if F.E_CORDON_POINTS in g else 0,
                      "skeleton": F.E_SKELETON in g})
    try:
        names = json.loads(vf.h5.attrs.get(F.A_FEATURE_NAMES, "[]"))
    except ValueError:
        names = []
    return {"n_points": _plain(vf.h5.attrs.get(F.A_N_POINTS)), "feature_names": names,
            "with_weight": sum(not math.isnan(s["pruning_weight_kg"]) for s in scans),
            "clouds": str(vf.h5.attrs.get(F.A_CLOUDS, "")),
            "skeletons": str(vf.h5.attrs.get(F.A_SKELETONS, "")), "scans": scans}


def _canes(vf: VineFile) -> dict[str, Any]:
    import json

    scans = []
    for sid in vf.scan_ids:
        g = vf.h5[F.scan_path(sid)]
        try:
            summary = json.loads(g.attrs.get(F.A_MODEL, "{}")).get("summary", {})
        except ValueError:
            summary = {}
        scans.append({"scan_id": sid, **{k: summary.get(k) for k in (
            "own_canes", "neighbour_canes", "laterals", "fragments", "cuts", "kept_nodes")}})
    try:
        failed = json.loads(vf.h5.attrs.get(F.A_FAILED, "{}"))
    except ValueError:
        failed = {}
    return {"skeletons": str(vf.h5.attrs.get(F.A_SKELETONS, "")),
            "method": str(vf.h5.attrs.get(F.A_METHOD, "")), "failed": failed, "scans": scans}


def _pair_order(pair: str) -> int:
    return F.PAIRS.index(pair) if pair in F.PAIRS else len(F.PAIRS)


SUMMARIES: dict[str, Callable[[VineFile], dict[str, Any]]] = {
    F.KIND_DATASET: _dataset, F.KIND_MASKS: _masks, F.KIND_CLOUDS: _clouds,
    F.KIND_SKELETONS: _skeletons, F.KIND_PRUNING_WEIGHT: _pruning_weight, F.KIND_CANES: _canes,
}


def summarize(path: str | os.PathLike) -> dict[str, Any]:
    """A JSON-ready summary of a vinedata file of any kind (`kind` says which).

    Every summary has the root fields and `n_scans`; the rest depends on the kind. A file
    of a kind this code does not know gets the root fields only.
    """
    with VineFile(path) as vf:
        attrs = vf.attrs
        kind = str(attrs.get(F.A_KIND, F.KIND_DATASET))
        out = {
            "file": str(path), "kind": kind,
            "format": attrs.get(F.A_FORMAT), "version": int(attrs.get(F.A_VERSION)),
            "source": attrs.get(F.A_SOURCE), "classes": attrs.get(F.A_CLASSES),
            "params": attrs.get(F.A_PARAMS), "created_by": attrs.get(F.A_CREATED_BY, ""),
            "size_mb": os.path.getsize(path) / 1e6,
            "n_scans": len(vf.scan_ids),
        }
        if kind != F.KIND_DATASET:
            out["dataset"] = str(attrs.get(F.A_DATASET, ""))
        if kind in SUMMARIES:
            out.update(SUMMARIES[kind](vf))
    return out


__all__ = ["SUMMARIES", "summarize"]
