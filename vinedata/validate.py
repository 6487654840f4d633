"""Full validation of every vinedata file kind: every group, attribute, shape, dtype, range.

One check per kind (`CHECKS`, keyed by `format.KINDS`: dataset, masks, clouds, skeletons, canes,
pruning-weight export); `validate` picks it by the file's root `kind` attribute (what
`vine data check` runs) and returns one line per problem, naming the HDF5 object
("/scans/s0/masks/side: dtype int16, expected uint8"); an empty list means valid.
"""

from __future__ import annotations

import json
import math
import os
from typing import Callable

import h5py
import numpy as np

from vinedata import codecs
from vinedata import format as F
from vinedata.errors import VineError
from vinedata.store import image_encoding_of, open_h5
from vinedata.validate_parts import array as _array
from vinedata.validate_parts import check_graph as _check_graph
from vinedata.validate_parts import check_pose_stack as _check_pose_stack
from vinedata.validate_parts import check_root as _check_root
from vinedata.validate_parts import dataset as _dataset
from vinedata.validate_parts import expect as _expect
from vinedata.validate_parts import mask_ids_ok as _mask_ids_ok
from vinedata.validate_parts import per_image as _per_image
from vinedata.validate_parts import per_scan as _per_scan


def _check_scan(f: h5py.File, sid: str, synthetic: bool, problems: list[str]) -> None:
    where = F.scan_path(sid)
    g = f[where]
    pw = g.attrs.get(F.A_PRUNING_WEIGHT)
    if pw is None:
        problems.append(f"{where}: attribute {F.A_PRUNING_WEIGHT} missing")
    elif not isinstance(pw, (float, np.floating)) or (not math.isnan(pw) and not 0 <= pw < 100):
        problems.append(f"{where}: {F.A_PRUNING_WEIGHT}={pw!r} is not NaN or a weight in kg")
    sizes: dict[str, tuple[int, int]] = {}
    for pair in F.PAIRS:
        cw = F.camera_path(sid, pair)
        if cw in f:
            c = f[cw]
            K = _dataset(c, F.K_NAME, cw, problems)
            if K is not None and _expect(K, f"{cw}/{F.K_NAME}", np.float64, (3, 3), problems):
                k = K[()]
                if not (np.isfinite(k).all() and k[0, 0] > 0 and k[1, 1] > 0 and k[2, 2] == 1):
                    problems.append(f"{cw}/{F.K_NAME}: not a valid intrinsics matrix")
            P = _dataset(c, F.POSES, cw, problems)
            if P is not None:
                _check_pose_stack(P[()], f"{cw}/{F.POSES}", problems)
            for a in (F.A_BASELINE, F.A_WIDTH, F.A_HEIGHT):
                if a not in c.attrs:
                    problems.append(f"{cw}: attribute {a} missing")
            if F.A_BASELINE in c.attrs and not c.attrs[F.A_BASELINE] > 0:
                problems.append(f"{cw}: {F.A_BASELINE} must be positive")
            if F.A_WIDTH in c.attrs and F.A_HEIGHT in c.attrs:
                sizes[pair] = (int(c.attrs[F.A_HEIGHT]), int(c.attrs[F.A_WIDTH]))
        elif synthetic:
            problems.append(f"{cw}: missing")
        shape = None
        for side in F.SIDES:
            ip = F.image_path(sid, pair, side)
            if ip not in f:
                problems.append(f"{ip}: missing")
                continue
            ds = f[ip]
            stack = _image_stack_shape(ds, ip, problems)
            if stack is None:
                continue
            if pair in sizes and stack[1:3] != sizes[pair]:
                problems.append(f"{ip}: image size {stack[1:3]} differs from the camera's "
                                f"{sizes[pair]}")
            if shape is not None and stack != shape:
                problems.append(f"{ip}: shape {stack} differs from the left image's {shape}")
            shape = stack
        if shape is None:
            continue
        hw = shape[1:3]
        dp = F.disparity_path(sid, pair)
        if dp in f:
            ds = f[dp]
            if _expect(ds, dp, np.float32, (F.N_POSITIONS, *hw), problems):
                _per_image(ds, dp, problems, lambda d: "negative or infinite disparity"
                           if (np.isinf(d).any() or (d[~np.isnan(d)] < 0).any()) else None)
        elif synthetic:
            problems.append(f"{dp}: missing")
        lp = F.labels_path(sid, pair)
        if lp in f:
            ds = f[lp]
            if _expect(ds, lp, np.uint8, (F.N_POSITIONS, *hw), problems):
                _per_image(ds, lp, problems, _mask_ids_ok)
                flags = ds.attrs.get(F.A_LABELLED)
                if flags is None or np.shape(flags) != (F.N_POSITIONS,):
                    problems.append(f"{lp}: attribute {F.A_LABELLED} missing or not ({F.N_POSITIONS},)")
        pp = F.polygons_path(sid, pair)
        if pp in f:
            ds = f[pp]
            if ds.shape != (F.N_POSITIONS,):
                problems.append(f"{pp}: shape {ds.shape}, expected ({F.N_POSITIONS},)")
            else:
                for i, raw in enumerate(ds[()]):
                    raw = raw.decode() if isinstance(raw, bytes) else raw
                    if raw:
                        try:
                            polys = json.loads(raw)
                            assert isinstance(polys, list)
                            for p in polys:
                                assert p["label"] in F.CLASSES and len(p["points"]) >= 3
                        except (ValueError, AssertionError, KeyError, TypeError):
                            problems.append(f"{pp}[{i}]: malformed polygon JSON")
        if synthetic:
            _check_truth_maps(f, sid, pair, (F.N_POSITIONS, *hw), problems)
    if synthetic:
        _check_truth_skeleton(f, sid, problems)


def _image_stack_shape(ds: h5py.Dataset, ip: str, problems: list[str]) -> tuple | None:
    """The decoded (7, H, W, 3) shape of one camera's images, each image checked as stored
    (a PNG's chunks and CRCs, or the pixel chunk read back); None when unusable."""
    enc = image_encoding_of(ds)
    if enc not in F.IMAGE_ENCODINGS:
        problems.append(f"{ip}: attribute {F.A_ENCODING}={enc!r}, expected one of "
                        f"{list(F.IMAGE_ENCODINGS)}")
        return None
    if enc == F.PIXELS:
        if not _expect(ds, ip, np.uint8, (F.N_POSITIONS, None, None, 3), problems):
            return None
        if ds.chunks is not None and ds.chunks[0] != 1:
            problems.append(f"{ip}: chunks {ds.chunks}, expected one image per chunk")
        _per_image(ds, ip, problems, lambda img: None)
        return tuple(ds.shape)
    if h5py.check_vlen_dtype(ds.dtype) != np.uint8 or ds.shape != (F.N_POSITIONS,):
        problems.append(f"{ip}: encoding png needs variable-length uint8 ({F.N_POSITIONS},), "
                        f"got {ds.dtype} {ds.shape}")
        return None
    try:
        hw = (int(ds.attrs[F.A_IMAGE_HEIGHT]), int(ds.attrs[F.A_IMAGE_WIDTH]))
    except (KeyError, TypeError, ValueError):
        problems.append(f"{ip}: attributes {F.A_IMAGE_HEIGHT}/{F.A_IMAGE_WIDTH} missing")
        return None
    _per_image(ds, ip, problems, lambda buf: codecs.png_problem(buf, hw))
    return (F.N_POSITIONS, *hw, 3)


def _check_truth_maps(f: h5py.File, sid: str, pair: str, shape: tuple, problems: list[str]) -> None:
    for sub, dtype in ((F.T_CLASSES, np.uint8), (F.T_INSTANCES, np.int32), (F.T_DEPTH, np.float32)):
        p = F.truth_path(sid, sub, pair)
        if p not in f:
            problems.append(f"{p}: missing")
            continue
        ds = f[p]
        if not _expect(ds, p, dtype, shape, problems):
            continue
        if sub == F.T_CLASSES:
            _per_image(ds, p, problems, lambda m: "class id outside the class table"
                       if m.max(initial=0) >= len(F.CLASSES) else None)
        elif sub == F.T_DEPTH:
            _per_image(ds, p, problems, lambda d: "negative or NaN depth"
                       if (np.isnan(d).any() or (d < 0).any()) else None)
    p = F.truth_path(sid, F.POSES, pair)
    if p not in f:
        problems.append(f"{p}: missing")
    else:
        _check_pose_stack(f[p][()], p, problems)


def _check_truth_skeleton(f: h5py.File, sid: str, problems: list[str]) -> None:
    p = F.truth_path(sid, F.SKELETON)
    if p not in f:
        problems.append(f"{p}: missing")
        return
    _check_graph(f[p], p, F.SKELETON_FIELDS, problems, positive_radius=True)


# ---- dataset ------------------------------------------------------------------------------
def _check_dataset(f: h5py.File, problems: list[str]) -> None:
    _check_root(f, F.KIND_DATASET, problems)
    source = f.attrs.get(F.A_SOURCE)
    if not source:
        problems.append("/: attribute source missing")
    synthetic = source == "synthetic"
    _per_scan(f, problems, lambda sid: _check_scan(f, sid, synthetic, problems))


# ---- masks --------------------------------------------------------------------------------
def _probabilities_ok(pr: np.ndarray) -> str | None:
    pr = pr.astype(np.float32)
    return "probabilities non-finite or outside [0, 1]" \
        if not (np.isfinite(pr).all() and pr.min(initial=0) >= 0 and pr.max(initial=0) <= 1.001) else None


def _check_masks(f: h5py.File, problems: list[str]) -> None:
    _check_root(f, F.KIND_MASKS, problems)

    def scan(sid: str) -> None:
        where = F.scan_path(sid)
        g = f[where]
        if F.MASKS not in g:
            problems.append(f"{where}/{F.MASKS}: missing")
        sizes = {}
        for pair in (sorted(g[F.MASKS]) if F.MASKS in g else []):
            mp = F.mask_path(sid, pair)
            if pair not in F.PAIRS:
                problems.append(f"{mp}: unknown pair {pair!r} (expected one of {list(F.PAIRS)})")
                continue
            ds = _array(g[F.MASKS], pair, f"{where}/{F.MASKS}", F.MASK_DTYPE,
                        (F.N_POSITIONS, None, None), problems)
            if ds is not None:
                sizes[pair] = ds.shape[1:]
                _per_image(ds, mp, problems, _mask_ids_ok)
        for pair in (sorted(g[F.PROBABILITIES]) if F.PROBABILITIES in g else []):
            pp = F.probabilities_path(sid, pair)
            ds = _array(g[F.PROBABILITIES], pair, f"{where}/{F.PROBABILITIES}",
                        F.PROBABILITY_DTYPE, (F.N_POSITIONS, None, None, None), problems)
            if ds is None:
                continue
            if pair not in sizes:
                problems.append(f"{pp}: no masks/{pair} beside it")
            elif ds.shape[2:] != sizes[pair]:
                problems.append(f"{pp}: image size {ds.shape[2:]} differs from the masks' "
                                f"{sizes[pair]}")
            else:
                _per_image(ds, pp, problems, _probabilities_ok)

    _per_scan(f, problems, scan)


# ---- clouds -------------------------------------------------------------------------------
def _check_clouds(f: h5py.File, problems: list[str]) -> None:
    _check_root(f, F.KIND_CLOUDS, problems)

    def scan(sid: str) -> None:
        where = F.scan_path(sid)
        g = f[where]
        arrays = {}
        for name, (dtype, shape) in F.CLOUD_ARRAYS.items():
            if (ds := _array(g, name, where, dtype, shape, problems)) is not None:
                arrays[name] = ds
        if len({len(ds) for ds in arrays.values()}) > 1:
            problems.append(f"{where}: cloud arrays differ in length "
                            f"({', '.join(f'{k} {len(v)}' for k, v in arrays.items())})")
        if F.POINTS in arrays and len(arrays[F.POINTS]) and \
                not np.isfinite(arrays[F.POINTS][()]).all():
            problems.append(f"{where}/{F.POINTS}: NaN or infinite values")
        if F.POINT_CLASSES in arrays:
            msg = _mask_ids_ok(arrays[F.POINT_CLASSES][()])
            if msg:
                problems.append(f"{where}/{F.POINT_CLASSES}: {msg}")
        if F.PROVENANCE in arrays and len(arrays[F.PROVENANCE]):
            prov = arrays[F.PROVENANCE][()]
            if prov[:, 0].min() < 0 or prov[:, 0].max() >= len(F.PAIRS) or \
                    prov[:, 1].min() < 0 or prov[:, 1].max() >= F.N_POSITIONS:
                problems.append(f"{where}/{F.PROVENANCE}: pair/position out of range")
            if prov[:, 2:].min() < 0:
                problems.append(f"{where}/{F.PROVENANCE}: negative row or column")
        poses = g.get(F.CLOUD_POSES)
        if not isinstance(poses, h5py.Group):
            problems.append(f"{where}/{F.CLOUD_POSES}: missing")
        else:
            for pair in sorted(poses):
                pp = F.cloud_pose_path(sid, pair)
                if pair not in F.PAIRS:
                    problems.append(f"{pp}: unknown pair {pair!r} (expected one of {list(F.PAIRS)})")
                elif (ds := _dataset(poses, pair, f"{where}/{F.CLOUD_POSES}", problems)) is not None:
                    _check_pose_stack(ds[()], pp, problems)
        raw = g.attrs.get(F.CLOUD_INFO)
        if raw is not None:
            try:
                json.loads(raw)
            except (TypeError, ValueError):
                problems.append(f"{where}: attribute {F.CLOUD_INFO} is not JSON")

    _per_scan(f, problems, scan)


# ---- skeletons ----------------------------------------------------------------------------
def _check_skeletons(f: h5py.File, problems: list[str]) -> None:
    _check_root(f, F.KIND_SKELETONS, problems)

    def scan(sid: str) -> None:
        g = f[F.scan_path(sid)]
        if not len(g):
            problems.append(f"{F.scan_path(sid)}: no skeleton of any method")
        for method in sorted(g):
            gp = F.skeleton_path(sid, method)
            if not isinstance(g[method], h5py.Group):
                problems.append(f"{gp}: expected a method group, found a dataset")
                continue
            _check_graph(g[method], gp, F.SKELETON_ARRAY_FIELDS, problems)
            try:
                json.loads(g[method].attrs.get(F.A_PARAMS, "{}"))
            except (TypeError, ValueError):
                problems.append(f"{gp}: attribute {F.A_PARAMS} is not JSON")

    _per_scan(f, problems, scan)


# ---- pruning-weight export ----------------------------------------------------------------
def _check_pruning_weight(f: h5py.File, problems: list[str]) -> None:
    _check_root(f, F.KIND_PRUNING_WEIGHT, problems)
    for a in (F.A_CLOUDS, F.A_SKELETONS):
        if a not in f.attrs:
            problems.append(f"/: attribute {a} missing")
    try:
        names = json.loads(f.attrs.get(F.A_FEATURE_NAMES, ""))
        assert isinstance(names, list) and all(isinstance(n, str) for n in names)
    except (TypeError, ValueError, AssertionError):
        problems.append(f"/: attribute {F.A_FEATURE_NAMES} missing or not a JSON list of names")
        names = None
    n_points = f.attrs.get(F.A_N_POINTS)
    if not isinstance(n_points, (int, np.integer)) or n_points < 1:
        problems.append(f"/: attribute {F.A_N_POINTS}={n_points!r} is not a positive integer")
        n_points = None
    with_skeletons = bool(f.attrs.get(F.A_SKELETONS, ""))
    fields = {F.E_CANE_POINTS: (np.float32, (None, 3)), F.E_CORDON_POINTS: (np.float32, (None, 3)),
              F.E_POINTS: (np.float32, (n_points, 3)), F.E_POINT_CLASSES: (np.uint8, (n_points,)),
              F.E_FEATURES: (np.float64, (len(names) if names is not None else None,))}

    def scan(sid: str) -> None:
        where = F.scan_path(sid)
        g = f[where]
        for a in (F.A_PRUNING_WEIGHT, F.A_POLE_DISTANCE):
            v = g.attrs.get(a)
            if v is None:
                problems.append(f"{where}: attribute {a} missing")
            elif not isinstance(v, (float, np.floating)) or (not math.isnan(v) and not 0 <= v < 100):
                problems.append(f"{where}: {a}={v!r} is not NaN or a non-negative number")
        arrays = {}
        for name, (dtype, shape) in fields.items():
            if (ds := _array(g, name, where, dtype, shape, problems)) is not None:
                arrays[name] = ds[()]
        for name in (F.E_CANE_POINTS, F.E_CORDON_POINTS, F.E_POINTS):
            if name in arrays and not np.isfinite(arrays[name]).all():
                problems.append(f"{where}/{name}: NaN or infinite values")
        if F.E_POINTS in arrays and F.E_POINT_CLASSES in arrays and \
                len(arrays[F.E_POINTS]) != len(arrays[F.E_POINT_CLASSES]):
            problems.append(f"{where}: {F.E_POINTS} ({len(arrays[F.E_POINTS])}) and "
                            f"{F.E_POINT_CLASSES} ({len(arrays[F.E_POINT_CLASSES])}) differ in length")
        if F.E_POINT_CLASSES in arrays:
            bad = set(np.unique(arrays[F.E_POINT_CLASSES]).tolist()) - {F.CANE, F.CORDON}
            if bad:
                problems.append(f"{where}/{F.E_POINT_CLASSES}: class ids {sorted(bad)}, "
                                f"expected cane ({F.CANE}) or cordon ({F.CORDON})")
        if F.E_VIEWS in g:  # absent in exports before views, and where masks were partial
            if (ds := _array(g, F.E_VIEWS, where, np.float16, (2 * F.N_POSITIONS, None, None),
                             problems)) is not None:
                v = ds[()].astype(np.float32)
                if not (np.isfinite(v).all() and v.min() >= 0 and v.max() <= 1):
                    problems.append(f"{where}/{F.E_VIEWS}: values outside [0, 1]")
        area = g.attrs.get(F.A_CANE_AREA, math.nan)
        if not isinstance(area, (float, np.floating)) or (not math.isnan(area) and area < 0):
            problems.append(f"{where}: {F.A_CANE_AREA}={area!r} is not NaN or an area in m²")
        sp = F.export_path(sid, F.E_SKELETON)
        if F.E_SKELETON in g:
            _check_graph(g[F.E_SKELETON], sp, F.SKELETON_ARRAY_FIELDS, problems)
        elif with_skeletons:
            problems.append(f"{sp}: missing (the file was exported with skeletons)")

    _per_scan(f, problems, scan)


# ---- cane models --------------------------------------------------------------------------
def _check_canes(f: h5py.File, problems: list[str]) -> None:
    _check_root(f, F.KIND_CANES, problems)
    for a in (F.A_SKELETONS, F.A_METHOD):
        if a not in f.attrs:
            problems.append(f"/: attribute {a} missing")

    def scan(sid: str) -> None:
        where = F.scan_path(sid)
        g = f[where]
        t = g.get(F.C_CANE_TABLE)
        if (isinstance(t, h5py.Dataset) and t.ndim == 2 and t.shape[1] == F.CANE_COLUMNS_V1):
            problems.append(f"{where}/{F.C_CANE_TABLE}: {F.CANE_COLUMNS_V1} columns, the layout "
                            f"before canes carried base_offset_m: run 'vine skeleton canes' "
                            f"again for cuts placed from the wood's surface")
            return
        fields = {F.C_CANE_TABLE: (np.float64, (None, len(F.CANE_COLUMNS))),
                  F.C_POLYLINES: (np.float64, (None, 3)),
                  F.C_POLYLINE_OFFSETS: (np.int64, (None,)),
                  F.C_CUT_TABLE: (np.float64, (None, len(F.CUT_COLUMNS)))}
        arrays = {}
        for name, (dtype, shape) in fields.items():
            if (ds := _array(g, name, where, dtype, shape, problems)) is not None:
                arrays[name] = ds[()]
        try:
            json.loads(g.attrs.get(F.A_MODEL, ""))
        except (TypeError, ValueError):
            problems.append(f"{where}: attribute {F.A_MODEL} missing or not JSON")
        if len(arrays) < len(fields):
            return
        table, off = arrays[F.C_CANE_TABLE], arrays[F.C_POLYLINE_OFFSETS]
        if len(off) != len(table) + 1 or (len(off) and (off[0] != 0 or np.any(np.diff(off) < 2)
                                                         or off[-1] != len(arrays[F.C_POLYLINES]))):
            problems.append(f"{where}/{F.C_POLYLINE_OFFSETS}: not K + 1 increasing offsets "
                            f"(>= 2 points per cane) ending at the number of polyline points")
        for name in fields:
            if not np.isfinite(arrays[name]).all():
                problems.append(f"{where}/{name}: NaN or infinite values")
        ids = set(table[:, 0].astype(int).tolist()) if len(table) else set()
        cuts = arrays[F.C_CUT_TABLE]
        if len(cuts) and not set(cuts[:, 0].astype(int).tolist()) <= ids:
            problems.append(f"{where}/{F.C_CUT_TABLE}: cut on a cane id not in {F.C_CANE_TABLE}")
        if len(table):
            parents = table[:, 1].astype(int)
            if not set(parents[parents >= 0].tolist()) <= ids:
                problems.append(f"{where}/{F.C_CANE_TABLE}: parent id not in the table")
            if not set(table[:, 3].astype(int).tolist()) <= {-1, 0, 1}:
                problems.append(f"{where}/{F.C_CANE_TABLE}: source_vine other than -1, 0, 1")

    _per_scan(f, problems, scan)


CHECKS: dict[str, Callable[[h5py.File, list[str]], None]] = {
    F.KIND_DATASET: _check_dataset,
    F.KIND_MASKS: _check_masks,
    F.KIND_CLOUDS: _check_clouds,
    F.KIND_SKELETONS: _check_skeletons,
    F.KIND_PRUNING_WEIGHT: _check_pruning_weight,
    F.KIND_CANES: _check_canes,
}
assert set(CHECKS) == set(F.KINDS)


def _kind(f: h5py.File) -> str:
    kind = f.attrs.get(F.A_KIND, F.KIND_DATASET)
    return kind.decode() if isinstance(kind, bytes) else str(kind)


def validate(path: str | os.PathLike, kind: str | None = None) -> list[str]:
    """Every problem of a vinedata file, one line each; an empty list means valid.

    The file's root `kind` picks the validator; `kind` (one of `format.KINDS`) also refuses
    a file of any other kind.
    """
    try:
        f = open_h5(path)
    except VineError as e:
        return [str(e)]
    with f:
        got = _kind(f)
        if kind is not None and got != kind:
            return [f"{path}: not a {kind} file (kind {got!r})"]
        if got not in CHECKS:
            return [f"{path}: unknown file kind {got!r} (expected one of {', '.join(F.KINDS)})"]
        problems: list[str] = []
        try:
            CHECKS[got](f, problems)
        except (OSError, RuntimeError, KeyError) as e:
            problems.append(f"{path}: unreadable (truncated or corrupt?): {e}")
    return problems


__all__ = ["CHECKS", "validate"]
