"""Files around skeletons: input clouds, and skeletons files (`vine skeleton batch`).

A skeletons file (HDF5, root attr kind="skeletons") holds per scan and method the
arrays of the skeleton file: `/scans/<id>/<method>/{nodes,edges,radius,cluster}` (paths
from `vinedata.format.skeleton_path`), with the method's parameters as JSON in the
method group's `params` attribute. `read_skeleton_arrays` is its one reader (the
pruning-weight export reads arrays through it); `load_batch_skeleton` wraps what it reads
in a `Skeleton`.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path

import numpy as np

from vinedata import format as F
from vinedata.errors import FormatError, VineError

from skeleton.model import Skeleton

KIND = F.KIND_SKELETONS
A_METHOD_PARAMS = F.A_PARAMS


def read_cloud(path: str | os.PathLike) -> np.ndarray:
    """Points (N, 3) of a cloud file: `.npy` (N, 3), `.ply` (plyfile: its vertex x, y, z),
    or anything else open3d reads (.pcd/.xyz/...; open3d is imported only for those)."""
    path = Path(path)
    if not path.exists():
        raise VineError(f"{path}: no such file")
    if path.is_dir():
        raise VineError(f"{path}: is a directory, expected a point cloud file")
    if path.suffix.lower() == ".npy":
        try:
            pts = np.load(path, allow_pickle=False, mmap_mode="r")
        except (ValueError, OSError) as e:
            # numpy's reason for a corrupt header is its advice on pickles: not the user's case
            why = "corrupt, or it holds Python objects" if "pickle" in str(e) else str(e)
            raise VineError(f"{path}: not a readable .npy array ({why})") from None
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.issubdtype(pts.dtype, np.number):
            raise VineError(f"{path}: expected a numeric (N, 3) array, got {pts.dtype} {pts.shape}")
        return np.asarray(pts)
    if path.suffix.lower() == ".ply":
        return read_ply_points(path)
    if path.suffix.lower() not in (".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts"):
        raise VineError(f"{path}: unknown point cloud format {path.suffix!r} "
                        "(use .npy, .ply, .pcd, .xyz, .xyzn, .xyzrgb or .pts)")
    import open3d as o3d

    # open3d reports unreadable files on stdout (and some parsers on fd 2) and returns an
    # empty cloud: silenced, so the user sees the one line below
    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    try:
        with _quiet_fd(2):
            pc = o3d.io.read_point_cloud(str(path), print_progress=False)
    finally:
        o3d.utility.set_verbosity_level(level)
    pts = np.asarray(pc.points)
    if len(pts) == 0 and path.stat().st_size > 0:
        raise VineError(f"{path}: open3d could not read any point from this file")
    return pts


def read_ply_points(path: Path) -> np.ndarray:
    """The vertex positions (N, 3) of a PLY point cloud (binary or ASCII), with plyfile."""
    from plyfile import PlyData, PlyParseError

    try:
        ply = PlyData.read(str(path))
    except (PlyParseError, ValueError, IndexError, EOFError, UnicodeDecodeError, OSError) as e:
        raise VineError(f"{path}: not a readable PLY file ({str(e).strip() or type(e).__name__})") from None
    names = [el.name for el in ply.elements]
    if "vertex" not in names:
        raise VineError(f"{path}: the PLY file has no vertex element (it holds: "
                        f"{', '.join(names) or 'nothing'})")
    v = ply["vertex"].data
    missing = [c for c in ("x", "y", "z") if c not in (v.dtype.names or ())]
    if missing:
        raise VineError(f"{path}: the PLY vertices have no {', '.join(missing)} coordinate")
    return np.stack([np.asarray(v[c], np.float64) for c in ("x", "y", "z")], axis=1)


@contextlib.contextmanager
def _quiet_fd(fd: int):
    """Send what C code writes to file descriptor `fd` to /dev/null for the block."""
    sys.stderr.flush()
    saved = os.dup(fd)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(null)


# the classes of a fused cloud that are the skeleton's input (the contract between stages)
SKELETON_CLASSES = (F.CANE, F.CORDON)


def skeleton_input(cloud) -> np.ndarray:
    """A fused cloud's (`vinedata.clouds.file.ScanCloud`) skeleton input, float64."""
    return np.asarray(cloud.select(*SKELETON_CLASSES), np.float64)


def scan_input(clouds_path: str | os.PathLike, scan_id: str) -> np.ndarray:
    """The skeleton input of a scan: its cane and cordon points from a clouds file."""
    from vinedata.clouds.file import load_scan_cloud

    return load_scan_cloud(clouds_path, scan_id).select(*SKELETON_CLASSES)


def write_skeleton_group(f, scan_id: str, method: str, sk: Skeleton) -> None:
    """One scan's skeleton under `/scans/<id>/<method>` of an open skeletons file."""
    from vinedata.store import ensure_room

    ensure_room(f, sum(np.asarray(a).nbytes for a in sk.arrays().values()))
    g = f.create_group(F.skeleton_path(scan_id, method))
    for name, arr in sk.arrays().items():
        g.create_dataset(name, data=np.ascontiguousarray(arr))
    g.attrs[A_METHOD_PARAMS] = F.encode_json(sk.params)


# ---- skeletons files ------------------------------------------------------------------------
def open_skeletons(path: str | os.PathLike):
    """Open a skeletons file for reading (an h5py.File), checking its format and kind."""
    from vinedata.store import open_derived

    return open_derived(path, KIND, "expected output of 'vine skeleton batch'")


def read_skeleton_arrays(f, scan_id: str, method: str,
                         path: str | os.PathLike | None = None) -> dict:
    """One scan's skeleton of one method from a file opened by `open_skeletons`.

    Returns nodes (N,3) float64, edges (M,2) int64, radius (M,) float64, cluster (M,)
    int64 and params (dict), checked for consistency.
    """
    path = path if path is not None else f.filename
    gp = F.skeleton_path(scan_id, method)
    if F.scan_path(scan_id) not in f:
        raise VineError(f"{path}: no scan {scan_id!r}")
    if gp not in f:
        have = ", ".join(sorted(f[F.scan_path(scan_id)].keys())) or "none"
        raise VineError(f"{path}: scan {scan_id}: no skeleton of method {method!r} (has {have})")
    g = f[gp]
    try:
        arrs = {k: g[k][()] for k in F.SKELETON_ARRAYS}
    except KeyError as e:
        raise FormatError(f"{path}: scan {scan_id} method {method}: missing {e}") from None
    params = json.loads(g.attrs.get(A_METHOD_PARAMS, "{}") or "{}")
    nodes = np.asarray(arrs["nodes"], np.float64).reshape(-1, 3)
    edges = np.asarray(arrs["edges"], np.int64).reshape(-1, 2)
    radius = np.asarray(arrs["radius"], np.float64).reshape(-1)
    cluster = np.asarray(arrs["cluster"], np.int64).reshape(-1)
    if len(radius) != len(edges) or len(cluster) != len(edges) or \
            (edges.size and (edges.min() < 0 or edges.max() >= len(nodes))):
        raise FormatError(f"{path}: scan {scan_id} method {method}: inconsistent skeleton arrays")
    return {"nodes": nodes, "edges": edges, "radius": radius, "cluster": cluster,
            "params": params}


def recorded_clouds_sha256(f) -> str:
    """sha256 of the clouds file an open skeletons file was computed from.

    Files written before skeletons files recorded their dataset kept the clouds file's
    path and sha256 in the dataset attributes.
    """
    if F.A_CLOUDS_SHA256 in f.attrs:
        return str(f.attrs[F.A_CLOUDS_SHA256])
    return str(f.attrs.get(F.A_DATASET_SHA256, ""))


def check_skeletons_of(path: str | os.PathLike, dataset: str | os.PathLike,
                       clouds: str | os.PathLike | None = None) -> None:
    """Refuse a skeletons file computed from another dataset (`check_derived_of`).

    A file of the older layout names its clouds file where its dataset belongs: it is
    checked against `clouds`, the file it must then have been computed from.
    """
    from vinedata.provenance import check_derived_of

    with open_skeletons(path) as f:
        legacy = F.A_CLOUDS_SHA256 not in f.attrs
    if not legacy:
        check_derived_of(path, dataset)
    elif clouds is not None:
        check_derived_of(path, clouds)


def skeleton_methods(path: str | os.PathLike) -> dict[str, list[str]]:
    """Scan id -> methods stored for it, in a skeletons file."""
    with open_skeletons(path) as f:
        scans = f.get(F.SCANS)
        return {} if scans is None else {sid: sorted(scans[sid].keys()) for sid in sorted(scans)}


def load_batch_skeleton(path: str | os.PathLike, scan_id: str, method: str) -> Skeleton:
    """One scan's skeleton of one method from a skeletons file."""
    with open_skeletons(path) as f:
        a = read_skeleton_arrays(f, scan_id, method, path)
    return Skeleton(a["nodes"], a["edges"], a["radius"], a["cluster"], a["params"])
