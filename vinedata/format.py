"""The vinedata HDF5 format, version 3: every name, dtype, shape and chunking, in one place.

Writers and readers use the names defined here and never spell a path string twice.

Layout (DESIGN.md, "Dataset file"):

    /                       attrs: format="vinedata", version=3, source, classes (JSON list),
                                   params (JSON), created_by
    /scans/<scan_id>        attrs: pruning_weight_kg (NaN if unknown), pole_distance_m, ...
        cameras/<pair>      K (3,3) float64 rectified intrinsics; poses (7,4,4) float64
                            initial camera-to-world of the left camera;
                            attrs baseline_m, height, width
        images/<pair>/left  attr encoding (`vinedata.codecs`), height, width; either
                            "png": vlen uint8 (7,), each the PNG file's bytes (8-bit RGB;
                            `vine data convert` copies the release's files unchanged), or
                            "pixels": uint8 (7,H,W,3) RGB, one image per chunk, Zstd-5
                            (what `vine data synth` writes). Read through
                            `ScanReader.image`, which decodes either.
        images/<pair>/right the same
        disparity/<pair>    float32 (7,H,W) pixels, NaN invalid (optional): *estimated* by
                            a stereo matcher, never the truth: a release's is the lab's; a
                            synthetic scan's is `vinedata.clouds.stereo.match_disparity` run
                            on its rendered pair (its parameters in the root params, key
                            "matcher")
        labels/<pair>       uint8 (7,H,W) class ids, 255 = unlabelled; attr labelled (7,) bool
        polygons/<pair>     vlen str (7,): per image a JSON list of polygons ("" = none)
        truth/              synthetic only:
            skeleton/{nodes (N,3) f64, edges (M,2) i64, radius (M,) f64, edge_class (M,) u8,
                      cane_age (M,) i8, cane_id (M,) i32, vine_offset (M,) i8}
            classes/<pair>  uint8 (7,H,W); instances/<pair> int32 (7,H,W);
            depth/<pair>    float32 (7,H,W) z-depth in metres along the optical axis (inf = none);
                            the true disparity is fx * baseline_m / depth (`vine data clouds
                            --disparity truth`, an oracle ablation)
            poses/<pair>    float64 (7,4,4) true camera-to-world

Derived files (root attr kind, one of KINDS, plus dataset and dataset_sha256 of the file
they came from) hold per scan:

    masks           masks/<pair> uint8 (7,H,W); probabilities/<pair> float16 (7,C,H,W)
    clouds          CLOUD_ARRAYS (points, classes, colors, provenance); poses/<pair> (7,4,4);
                    attr info (JSON build report)
    skeletons       <method>/{SKELETON_ARRAY_FIELDS}; attr params (JSON)
    pruning-weight  the E_* arrays (block at the end of this module)
    canes           the C_* arrays and attrs (`vine skeleton canes`; block at the end)

Storage: every array other than the images is compressed with HDF5's byte shuffle and
Zstd (level 1; 5 for synthetic truth) (hdf5plugin, lossless; `vinedata.codecs` registers it on import; `compressed`),
one image per chunk for (7, H, W) stacks. Measured on 1 `full` scan
(`benchmarks/bench_storage.py`, docs/synth.md): float32 disparity 9.4x smaller than raw
(lzf: 3.8x), true depth 4.5x (lzf: 1.4x).

Conventions: camera frames are OpenCV's (x right, y down, z forward); a pose maps camera
coordinates of the *left* rectified camera to world metres; the right camera sits at
+baseline_m along the left camera's x axis. Disparity d = fx * baseline_m / z.
The world frame: x along the row (the slider's direction), y from the robot towards the
vine, z up, origin on the ground at the vine's post.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FORMAT = "vinedata"
VERSION = 3
# what changed at each version, for the error that meets an older file
VERSION_CHANGES = {
    2: "version 2 files store images decoded and every array with lzf (about 1.6x the size "
       "of version 3); make it again with the command that wrote it (vine data synth / "
       "convert, then the derived files)",
    1: "version 1 synthetic files stored the TRUE disparity in disparity/ (an oracle input) "
       "and its clouds files lack the measured pole distance; make it again with the command "
       "that wrote it (vine data synth / convert, then the derived files)",
}


def version_problem(version) -> str | None:
    """None for a readable version, else one sentence on why this one is not."""
    try:
        v = int(version)
    except (TypeError, ValueError):
        return f"unsupported format version {version!r} (this code reads version {VERSION})"
    if v == VERSION:
        return None
    why = VERSION_CHANGES.get(v)
    return (f"format version {v}, this code reads version {VERSION}" + (f": {why}" if why else ""))

CLASSES: tuple[str, ...] = ("background", "cane", "cordon", "post", "leaf", "sign")
CLASS_ID = {name: i for i, name in enumerate(CLASSES)}
BACKGROUND, CANE, CORDON, POST, LEAF, SIGN = range(6)
UNLABELLED = 255

PAIRS: tuple[str, ...] = ("side", "down")
SIDES: tuple[str, ...] = ("left", "right")
N_POSITIONS = 7

# Root attributes.
A_FORMAT = "format"
A_VERSION = "version"
A_SOURCE = "source"
A_CLASSES = "classes"
A_PARAMS = "params"
A_CREATED_BY = "created_by"
# Derived files record the dataset they came from.
A_DATASET = "dataset"
A_DATASET_SHA256 = "dataset_sha256"
A_KIND = "kind"  # one of KINDS; a dataset file may omit it

# File kinds (the root `kind` attribute): `vinedata.validate` has one validator for each.
KIND_DATASET = "dataset"
KIND_MASKS = "masks"
KIND_CLOUDS = "clouds"
KIND_SKELETONS = "skeletons"
KIND_PRUNING_WEIGHT = "pruning-weight"
KIND_CANES = "canes"
KINDS: tuple[str, ...] = (KIND_DATASET, KIND_MASKS, KIND_CLOUDS, KIND_SKELETONS,
                          KIND_PRUNING_WEIGHT, KIND_CANES)

# Scan attributes.
A_PRUNING_WEIGHT = "pruning_weight_kg"
A_POLE_DISTANCE = "pole_distance_m"
A_BASELINE = "baseline_m"
A_HEIGHT = "height"
A_WIDTH = "width"
A_LABELLED = "labelled"

# Group and dataset names.
SCANS = "scans"
CAMERAS = "cameras"
IMAGES = "images"
DISPARITY = "disparity"
LABELS = "labels"
POLYGONS = "polygons"
TRUTH = "truth"
K_NAME = "K"
POSES = "poses"
SKELETON = "skeleton"
T_CLASSES = "classes"
T_INSTANCES = "instances"
T_DEPTH = "depth"
SKELETON_FIELDS = {
    "nodes": (np.float64, (None, 3)),
    "edges": (np.int64, (None, 2)),
    "radius": (np.float64, (None,)),
    "edge_class": (np.uint8, (None,)),
    "cane_age": (np.int8, (None,)),
    "cane_id": (np.int32, (None,)),
    "vine_offset": (np.int8, (None,)),
}

# Derived files (masks, clouds, skeletons) per scan.
MASKS = "masks"
PROBABILITIES = "probabilities"
MASK_DTYPE = np.uint8  # masks/<pair> (7, H, W) class ids, 255 = unknown
PROBABILITY_DTYPE = np.float16  # probabilities/<pair> (7, C, H, W)
POINTS = "points"
POINT_CLASSES = "classes"
COLORS = "colors"
PROVENANCE = "provenance"
# A clouds file's per-scan arrays: dtype and shape (None = the scan's point count N).
CLOUD_ARRAYS = {
    POINTS: (np.float32, (None, 3)),  # world metres
    POINT_CLASSES: (np.uint8, (None,)),  # class ids, 255 = unknown
    COLORS: (np.uint8, (None, 3)),
    PROVENANCE: (np.int32, (None, 4)),  # pair index (into PAIRS), position, row, column
}

# Image encodings (attribute A_ENCODING of each image dataset; see the layout above).
A_ENCODING = "encoding"
PNG = "png"
PIXELS = "pixels"
IMAGE_ENCODINGS = (PNG, PIXELS)
A_IMAGE_HEIGHT = "height"  # image datasets: the size of each image (PNG ones have no pixels shape)
A_IMAGE_WIDTH = "width"


def compressed(shape: tuple[int, ...], per_image: bool = True, level: int = 1) -> dict:
    """create_dataset keywords for an array of `shape`: shuffle + Zstd at `level`, one image
    per chunk when `per_image` (for (7, H, W, ...) stacks), else h5py's own chunking."""
    from vinedata.codecs import array_codec  # hdf5plugin (and h5py) only when writing

    if not all(shape):
        return {}
    kw = array_codec(level)
    if per_image and len(shape) >= 3:
        kw["chunks"] = image_chunks(shape)
    else:
        kw["chunks"] = True
    return kw


def scan_path(scan_id: str) -> str:
    return f"/{SCANS}/{scan_id}"


def image_path(scan_id: str, pair: str, side: str) -> str:
    return f"{scan_path(scan_id)}/{IMAGES}/{pair}/{side}"


def disparity_path(scan_id: str, pair: str) -> str:
    return f"{scan_path(scan_id)}/{DISPARITY}/{pair}"


def labels_path(scan_id: str, pair: str) -> str:
    return f"{scan_path(scan_id)}/{LABELS}/{pair}"


def polygons_path(scan_id: str, pair: str) -> str:
    return f"{scan_path(scan_id)}/{POLYGONS}/{pair}"


def camera_path(scan_id: str, pair: str) -> str:
    return f"{scan_path(scan_id)}/{CAMERAS}/{pair}"


def truth_path(scan_id: str, *parts: str) -> str:
    return "/".join([f"{scan_path(scan_id)}/{TRUTH}", *parts])


def mask_path(scan_id: str, pair: str) -> str:
    """Predicted masks in a masks file."""
    return f"{scan_path(scan_id)}/{MASKS}/{pair}"


def probabilities_path(scan_id: str, pair: str) -> str:
    return f"{scan_path(scan_id)}/{PROBABILITIES}/{pair}"


def image_chunks(shape: tuple[int, ...]) -> tuple[int, ...]:
    """One image per chunk: reading one image decompresses exactly one chunk."""
    return (1, *shape[1:])


@dataclass
class Camera:
    """One rectified stereo pair on the slider."""

    K: np.ndarray  # (3, 3) rectified intrinsics, shared by left and right
    baseline_m: float
    width: int
    height: int
    poses: np.ndarray  # (7, 4, 4) camera-to-world of the left camera, per slider position

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    def right_poses(self) -> np.ndarray:
        """Camera-to-world of the right camera: +baseline along the left camera's x."""
        offset = np.eye(4)
        offset[0, 3] = self.baseline_m
        return self.poses @ offset


@dataclass
class Truth:
    """Synthetic ground truth of one scan."""

    skeleton: dict[str, np.ndarray]  # SKELETON_FIELDS
    classes: dict[str, np.ndarray]  # pair -> uint8 (7, H, W)
    instances: dict[str, np.ndarray]  # pair -> int32 (7, H, W)
    depth: dict[str, np.ndarray]  # pair -> float32 (7, H, W)
    poses: dict[str, np.ndarray]  # pair -> (7, 4, 4)


@dataclass
class Scan:
    """Everything stored for one scan, as plain arrays (what writers take)."""

    scan_id: str
    attrs: dict[str, Any]
    cameras: dict[str, Camera]
    images: dict[str, dict[str, np.ndarray]]  # pair -> side -> uint8 (7, H, W, 3)
    disparity: dict[str, np.ndarray] | None = None  # pair -> float32 (7, H, W)
    labels: dict[str, np.ndarray] | None = None  # pair -> uint8 (7, H, W), 255 unlabelled
    polygons: dict[str, list[str]] | None = None  # pair -> 7 JSON strings
    truth: Truth | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def labelled_flags(mask: np.ndarray) -> np.ndarray:
    """Which images of a (7, H, W) label stack carry any label."""
    return (mask != UNLABELLED).reshape(mask.shape[0], -1).any(axis=1)


def encode_json(obj: Any, *, strict: bool = False, indent: int | None = None) -> str:
    """JSON text of `obj`: numpy scalars and arrays as numbers and lists, paths as strings.

    `strict` gives a document every JSON reader accepts (what `--json` prints): NaN and
    infinities become null. Without it they stay NaN, which Python's json reads back, so
    parameters stored in a file keep their NaN.
    """
    if strict:
        return json.dumps(_strict(obj), sort_keys=True, indent=indent, allow_nan=False)
    return json.dumps(obj, sort_keys=True, default=_json_default, indent=indent)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    if isinstance(o, (set, frozenset)):
        return sorted(o, key=str)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _strict(o: Any) -> Any:
    """`o` as plain JSON values, non-finite floats as None."""
    if isinstance(o, dict):
        return {(k if isinstance(k, (str, int, float, bool)) or k is None else
                 str(_strict(k))): _strict(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_strict(v) for v in o]
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    return _strict(_json_default(o))


# Derived-file paths (clouds and skeletons files), next to the dataset-file ones above.
CLOUD_POSES = "poses"
CLOUD_INFO = "info"  # scan attr of a clouds file: the build report (JSON)
SKELETON_ARRAYS = ("nodes", "edges", "radius", "cluster")
# dtype and shape of each, as in the skeleton file (None = N nodes or M edges)
SKELETON_ARRAY_FIELDS = {
    "nodes": (np.float64, (None, 3)),
    "edges": (np.int64, (None, 2)),
    "radius": (np.float64, (None,)),
    "cluster": (np.int64, (None,)),
}
assert tuple(SKELETON_ARRAY_FIELDS) == SKELETON_ARRAYS


def cloud_path(scan_id: str, name: str) -> str:
    """`name` is POINTS, POINT_CLASSES, COLORS or PROVENANCE."""
    return f"{scan_path(scan_id)}/{name}"


def cloud_pose_path(scan_id: str, pair: str) -> str:
    """Refined camera-to-world poses (7, 4, 4) of one pair in a clouds file."""
    return f"{scan_path(scan_id)}/{CLOUD_POSES}/{pair}"


def skeleton_path(scan_id: str, method: str, name: str | None = None) -> str:
    """A skeletons file's group for one scan and method, or one of its SKELETON_ARRAYS."""
    base = f"{scan_path(scan_id)}/{method}"
    return base if name is None else f"{base}/{name}"


# ---- pruning-weight export (`vine data export-pw`; written by skeleton.vigor.export) ----------
# /scans/<id>/{cane_points, cordon_points} float32 (N, 3), points float32 (P, 3),
# point_classes uint8 (P,) CANE or CORDON, features float64 (len(feature_names),),
# optional skeleton/{SKELETON_ARRAYS}; views float16 (14, h, w): the share of cane pixels in
# each view_block x view_block block of the 14 images (side 0-6, then down 0-6), the 2-D
# predictors' input; attr cane_surface_area_m2 (the Kicherer 2017 baseline's feature);
# root attrs clouds, skeletons, feature_names (JSON), n_points, view_block.
E_CANE_POINTS = "cane_points"
E_CORDON_POINTS = "cordon_points"
E_POINTS = "points"
E_POINT_CLASSES = "point_classes"
E_FEATURES = "features"
E_SKELETON = "skeleton"
E_VIEWS = "views"
A_CANE_AREA = "cane_surface_area_m2"
A_VIEW_BLOCK = "view_block"
A_CLOUDS = "clouds"
A_CLOUDS_SHA256 = "clouds_sha256"  # skeletons files: the clouds file they were computed from
A_SKELETONS = "skeletons"
A_FEATURE_NAMES = "feature_names"
A_N_POINTS = "n_points"


def export_path(scan_id: str, name: str) -> str:
    """One array of one scan in a pruning-weight export file (`name` is one of the E_* names)."""
    return f"{scan_path(scan_id)}/{name}"
# ---- end of pruning-weight export -----------------------------------------------------------


# ---- cane models (`vine skeleton canes`; written by skeleton.canes.io) ------------------------
# /scans/<id>/cane_table float64 (K, len(CANE_COLUMNS)), one row per cane (parent -1: none;
# source_vine 0 this vine, -1 left, +1 right; base_offset_m: base on the axis to the wood's
# surface, where nodes count from); polylines float64 (P, 3), cane k's points are
# rows polyline_offsets[k]:polyline_offsets[k + 1] (int64 (K + 1,)), base first;
# cut_table float64 (Q, len(CUT_COLUMNS)); scan attr `model` (JSON: cordon, rule, params,
# summary). Root attrs: skeletons (path), skeletons_sha256, method, failed (JSON scan -> reason).
C_CANE_TABLE = "cane_table"
C_POLYLINES = "polylines"
C_POLYLINE_OFFSETS = "polyline_offsets"
C_CUT_TABLE = "cut_table"
A_MODEL = "model"
A_SKELETONS_SHA256 = "skeletons_sha256"
A_METHOD = "method"
A_FAILED = "failed"
CANE_COLUMNS = ("id", "parent", "attached", "source_vine", "length_m", "base_diameter_m",
                "mean_diameter_m", "nodes", "base_x", "base_y", "base_z", "tip_x", "tip_y",
                "tip_z", "base_offset_m")
# cane tables written before canes carried a base offset (2026-12-22) have one column less
CANE_COLUMNS_V1 = len(CANE_COLUMNS) - 1
CUT_COLUMNS = ("cane", "x", "y", "z", "approach_x", "approach_y", "approach_z", "s_m",
               "keep_nodes", "reachable")


def canes_path(scan_id: str, name: str) -> str:
    """One array of one scan in a canes file (`name` is one of the C_* names)."""
    return f"{scan_path(scan_id)}/{name}"
# ---- end of cane models -------------------------------------------------------------------
