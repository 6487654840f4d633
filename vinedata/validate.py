"""Full validation of a vinedata v1 dataset file: every group, attribute, shape, dtype, range."""

from __future__ import annotations

import json
import math
import os
from typing import Callable

import h5py
import numpy as np

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.store import open_h5


def _check_pose_stack(poses: np.ndarray, where: str, problems: list[str]) -> None:
    if poses.shape != (F.N_POSITIONS, 4, 4):
        problems.append(f"{where}: shape {poses.shape}, expected ({F.N_POSITIONS}, 4, 4)")
        return
    if not np.isfinite(poses).all():
        problems.append(f"{where}: non-finite values")
        return
    R = poses[:, :3, :3]
    if not np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-4):
        problems.append(f"{where}: rotation part is not orthonormal")
    if not np.allclose(poses[:, 3], [0, 0, 0, 1], atol=1e-9):
        problems.append(f"{where}: last row is not [0 0 0 1]")


def _dataset(g: h5py.Group, name: str, where: str, problems: list[str]) -> h5py.Dataset | None:
    obj = g.get(name)
    if obj is None:
        problems.append(f"{where}/{name}: missing")
        return None
    if not isinstance(obj, h5py.Dataset):
        problems.append(f"{where}/{name}: expected a dataset, found a group")
        return None
    return obj


def _expect(ds: h5py.Dataset, where: str, dtype, shape: tuple, problems: list[str]) -> bool:
    ok = True
    if ds.dtype != np.dtype(dtype):
        problems.append(f"{where}: dtype {ds.dtype}, expected {np.dtype(dtype)}")
        ok = False
    if len(ds.shape) != len(shape) or any(s is not None and s != d for s, d in zip(shape, ds.shape)):
        problems.append(f"{where}: shape {ds.shape}, expected {tuple('N' if s is None else s for s in shape)}")
        ok = False
    return ok


def _per_image(ds: h5py.Dataset, where: str, problems: list[str],
               check: Callable[[np.ndarray], str | None]) -> None:
    """Read a (7, ...) stack one image at a time (one chunk each) and check each."""
    for i in range(ds.shape[0]):
        try:
            img = ds[i]
        except (OSError, RuntimeError, ValueError) as e:
            problems.append(f"{where}[{i}]: unreadable (truncated or corrupt?): {e}")
            continue
        msg = check(img)
        if msg:
            problems.append(f"{where}[{i}]: {msg}")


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
            if not _expect(ds, ip, np.uint8, (F.N_POSITIONS, None, None, 3), problems):
                continue
            if ds.chunks is not None and ds.chunks[0] != 1:
                problems.append(f"{ip}: chunks {ds.chunks}, expected one image per chunk")
            if pair in sizes and ds.shape[1:3] != sizes[pair]:
                problems.append(f"{ip}: image size {ds.shape[1:3]} differs from the camera's "
                                f"{sizes[pair]}")
            if shape is not None and ds.shape != shape:
                problems.append(f"{ip}: shape {ds.shape} differs from the left image's {shape}")
            shape = ds.shape
            _per_image(ds, ip, problems, lambda img: None)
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
                valid = set(range(len(F.CLASSES))) | {F.UNLABELLED}

                def _labels_ok(m: np.ndarray) -> str | None:
                    bad = set(np.unique(m).tolist()) - valid
                    return f"class ids {sorted(bad)} outside the class table" if bad else None
                _per_image(ds, lp, problems, _labels_ok)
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
    g = f[p]
    arrays = {}
    for name, (dtype, shape) in F.SKELETON_FIELDS.items():
        ds = _dataset(g, name, p, problems)
        if ds is not None and _expect(ds, f"{p}/{name}", dtype, shape, problems):
            arrays[name] = ds[()]
    if "nodes" in arrays and "edges" in arrays:
        n, e = arrays["nodes"], arrays["edges"]
        if not np.isfinite(n).all():
            problems.append(f"{p}/nodes: non-finite values")
        if e.size and (e.min() < 0 or e.max() >= len(n)):
            problems.append(f"{p}/edges: index outside nodes")
        for name in ("radius", "edge_class", "cane_age", "cane_id", "vine_offset"):
            if name in arrays and len(arrays[name]) != len(e):
                problems.append(f"{p}/{name}: length {len(arrays[name])} != {len(e)} edges")
    if "radius" in arrays and not (arrays["radius"] > 0).all():
        problems.append(f"{p}/radius: non-positive radius")


def validate(path: str | os.PathLike) -> list[str]:
    """Every problem of a dataset file, one line each; an empty list means valid."""
    try:
        f = open_h5(path)
    except VineError as e:
        return [str(e)]
    problems: list[str] = []
    kind = f.attrs.get(F.A_KIND, "dataset")
    if kind == "clouds":
        f.close()
        from vinedata.clouds.fusion import validate_clouds

        return validate_clouds(path)
    with f:
        if kind != "dataset":
            # masks, skeletons and export files: the root contract every derived file shares
            for a in (F.A_FORMAT, F.A_VERSION, F.A_DATASET, F.A_PARAMS):
                if a not in f.attrs:
                    problems.append(f"/: attribute {a} missing in a {kind!r} file")
            return problems
        if f.attrs.get(F.A_FORMAT) != F.FORMAT:
            problems.append(f"/: attribute format={f.attrs.get(F.A_FORMAT)!r}, expected {F.FORMAT!r}")
        if f.attrs.get(F.A_VERSION) != F.VERSION:
            problems.append(f"/: attribute version={f.attrs.get(F.A_VERSION)!r}, expected {F.VERSION}")
        try:
            classes = json.loads(f.attrs.get(F.A_CLASSES, "null"))
        except (TypeError, ValueError):
            classes = None
        if classes != list(F.CLASSES):
            problems.append(f"/: attribute classes={classes!r}, expected {list(F.CLASSES)}")
        try:
            json.loads(f.attrs.get(F.A_PARAMS, ""))
        except (TypeError, ValueError):
            problems.append("/: attribute params missing or not JSON")
        source = f.attrs.get(F.A_SOURCE)
        if not source:
            problems.append("/: attribute source missing")
        if F.SCANS not in f or not len(f[F.SCANS]):
            problems.append(f"/{F.SCANS}: missing or empty")
            return problems
        synthetic = source == "synthetic"
        for sid in sorted(f[F.SCANS].keys()):
            try:
                _check_scan(f, sid, synthetic, problems)
            except (OSError, RuntimeError, KeyError) as e:
                problems.append(f"{F.scan_path(sid)}: unreadable (truncated or corrupt?): {e}")
    return problems
