"""Writer and lazy reader of vinedata files; all names come from `vinedata.format`.

Importing it registers the format's HDF5 codecs (`vinedata.codecs`)."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
import sys
import traceback
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from vinedata import codecs
from vinedata import format as F
from vinedata.atomic import atomic_path
from vinedata.errors import FormatError, VineError


def open_h5(path: str | os.PathLike, mode: str = "r") -> h5py.File:
    """Open an HDF5 file, turning h5py's errors into one clear line."""
    path = Path(path)
    if mode == "r" and not path.exists():
        raise VineError(f"{path}: no such file")
    if mode == "r" and path.is_dir():
        raise VineError(f"{path}: is a directory, expected an HDF5 file")
    try:
        return h5py.File(path, mode)
    except OSError as e:
        raise FormatError(f"{path}: not a readable HDF5 file (truncated or corrupt?): {e}") from None


def _write_array(group: h5py.Group, name: str, data: np.ndarray, dtype, per_image: bool,
                 level: int = codecs.ARRAY_LEVEL) -> None:
    data = np.ascontiguousarray(data, dtype=dtype)
    kw: dict[str, Any] = {}
    if per_image and data.ndim >= 3 and data.size:
        kw = F.compressed(data.shape, level=level)
    group.create_dataset(name, data=data, **kw)


def write_images(group: h5py.Group, name: str, images: "np.ndarray | codecs.PngStack") -> None:
    """One camera's stack: a PngStack as its PNG bytes (encoding png), an array of RGB
    pixels (n, H, W, 3) with the pixel codec (encoding pixels)."""
    if isinstance(images, codecs.PngStack):
        ds = group.create_dataset(name, shape=(len(images),), dtype=h5py.vlen_dtype(np.uint8))
        for i, buf in enumerate(images.buffers):
            ds[i] = buf
        encoding = F.PNG
    else:
        data = np.ascontiguousarray(images, dtype=np.uint8)
        kw = dict(codecs.pixel_codec(), chunks=F.image_chunks(data.shape)) if data.size else {}
        ds = group.create_dataset(name, data=data, **kw)
        encoding = F.PIXELS
    ds.attrs[F.A_ENCODING] = encoding
    ds.attrs[F.A_IMAGE_HEIGHT] = int(images.shape[1])
    ds.attrs[F.A_IMAGE_WIDTH] = int(images.shape[2])


def image_encoding_of(ds: h5py.Dataset) -> str:
    """An image dataset's encoding (F.PNG or F.PIXELS); a dataset without the attribute
    holds pixels."""
    enc = ds.attrs.get(F.A_ENCODING, F.PIXELS)
    return enc.decode() if isinstance(enc, bytes) else str(enc)


def write_root_attrs(f: h5py.File, *, source: str, params: dict, created_by: str = "",
                     extra: dict | None = None) -> None:
    f.attrs[F.A_FORMAT] = F.FORMAT
    f.attrs[F.A_VERSION] = F.VERSION
    f.attrs[F.A_SOURCE] = source
    f.attrs[F.A_CLASSES] = json.dumps(list(F.CLASSES))
    f.attrs[F.A_PARAMS] = F.encode_json(params)
    f.attrs[F.A_CREATED_BY] = created_by
    for k, v in (extra or {}).items():
        f.attrs[k] = v


def write_scan(f: h5py.File, scan: F.Scan) -> None:
    """Write one scan's group; raises if the scan id exists already."""
    g = f.create_group(F.scan_path(scan.scan_id))
    attrs = {F.A_PRUNING_WEIGHT: math.nan, **scan.attrs}
    for k, v in attrs.items():
        g.attrs[k] = v if not isinstance(v, (dict, list)) else F.encode_json(v)
    for pair, cam in scan.cameras.items():
        c = f.require_group(F.camera_path(scan.scan_id, pair))
        c.create_dataset(F.K_NAME, data=np.asarray(cam.K, np.float64))
        c.create_dataset(F.POSES, data=np.asarray(cam.poses, np.float64))
        c.attrs[F.A_BASELINE] = float(cam.baseline_m)
        c.attrs[F.A_HEIGHT] = int(cam.height)
        c.attrs[F.A_WIDTH] = int(cam.width)
    for pair, sides in scan.images.items():
        grp = f.require_group(f"{F.scan_path(scan.scan_id)}/{F.IMAGES}/{pair}")
        for side, arr in sides.items():
            write_images(grp, side, arr)
    for pair, disp in (scan.disparity or {}).items():
        grp = f.require_group(f"{F.scan_path(scan.scan_id)}/{F.DISPARITY}")
        _write_array(grp, pair, disp, np.float32, per_image=True)
    for pair, mask in (scan.labels or {}).items():
        grp = f.require_group(f"{F.scan_path(scan.scan_id)}/{F.LABELS}")
        _write_array(grp, pair, mask, np.uint8, per_image=True)
        grp[pair].attrs[F.A_LABELLED] = F.labelled_flags(np.asarray(mask))
    for pair, polys in (scan.polygons or {}).items():
        grp = f.require_group(f"{F.scan_path(scan.scan_id)}/{F.POLYGONS}")
        grp.create_dataset(pair, data=np.array(list(polys), dtype=object),
                           dtype=h5py.string_dtype())
    if scan.truth is not None:
        t = scan.truth
        sk = f.require_group(F.truth_path(scan.scan_id, F.SKELETON))
        for name, (dtype, _) in F.SKELETON_FIELDS.items():
            a = np.asarray(t.skeleton[name], dtype)
            sk.create_dataset(name, data=a, **F.compressed(a.shape, per_image=False,
                                                           level=codecs.TRUTH_LEVEL))
        for sub, maps, dtype in ((F.T_CLASSES, t.classes, np.uint8),
                                 (F.T_INSTANCES, t.instances, np.int32),
                                 (F.T_DEPTH, t.depth, np.float32)):
            grp = f.require_group(F.truth_path(scan.scan_id, sub))
            for pair, arr in maps.items():
                _write_array(grp, pair, arr, dtype, per_image=True, level=codecs.TRUTH_LEVEL)
        grp = f.require_group(F.truth_path(scan.scan_id, F.POSES))
        for pair, poses in t.poses.items():
            grp.create_dataset(pair, data=np.asarray(poses, np.float64))


class DatasetWriter:
    """Write a dataset file atomically: scans go into a temporary file renamed on success.

    with DatasetWriter("out.h5", source="synthetic", params={...}) as w:
        w.add_scan(scan)

    Built on `atomic_h5`, as every derived-file writer is: a failed or interrupted run
    leaves any existing file untouched, and a full disk is one line naming the output.
    """

    def __init__(self, path: str | os.PathLike, *, source: str, params: dict,
                 overwrite: bool = False, created_by: str = "", extra_attrs: dict | None = None):
        self.path = Path(path)
        self.source = source
        self.params = params
        self.overwrite = overwrite
        self.created_by = created_by
        self.extra_attrs = extra_attrs or {}
        self._cm = None
        self._f: h5py.File | None = None

    def __enter__(self) -> "DatasetWriter":
        self._cm = atomic_h5(self.path, self.overwrite)
        self._f = self._cm.__enter__()
        try:
            write_root_attrs(self._f, source=self.source, params=self.params,
                             created_by=self.created_by, extra=self.extra_attrs)
        except BaseException as e:
            self.__exit__(type(e), e, e.__traceback__)
            raise
        return self

    @property
    def h5(self) -> h5py.File:
        assert self._f is not None, "writer is not open"
        return self._f

    def add_scan(self, scan: F.Scan) -> None:
        # an upper bound (uncompressed) checked before HDF5 writes any of the scan
        ensure_room(self.h5, _scan_nbytes(scan))
        write_scan(self.h5, scan)
        # Flushing per scan makes a full disk fail here, at the scan that did not fit,
        # rather than in the final close.
        self.h5.flush()

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self._cm is not None, "writer is not open"
        cm, self._cm, self._f = self._cm, None, None
        return bool(cm.__exit__(exc_type, exc, tb))


def _scan_nbytes(scan: F.Scan) -> int:
    images = sum(a.nbytes for sides in scan.images.values() for a in sides.values())
    arrays: list[np.ndarray] = []
    for maps in (scan.disparity, scan.labels):
        arrays += list((maps or {}).values())
    if scan.truth is not None:
        t = scan.truth
        arrays += list(t.skeleton.values()) + list(t.classes.values())
        arrays += list(t.instances.values()) + list(t.depth.values())
    text = sum(len(p) for polys in (scan.polygons or {}).values() for p in polys)
    return int(images + sum(np.asarray(a).nbytes for a in arrays)) + text


def _write_error(path: Path, e: OSError) -> VineError:
    reason = "no space left on device" if getattr(e, "errno", None) == errno.ENOSPC or "No space" in str(e) \
        else (getattr(e, "strerror", None) or str(e)).split("(")[0].strip()
    return VineError(f"{path}: write failed ({reason}); any existing file is unchanged")


class VineFile:
    """Lazy reader of a dataset (or derived) file.

    The HDF5 handle is opened on first use in each process, so a VineFile can be handed to
    DataLoader workers (it pickles without its handle).
    """

    def __init__(self, path: str | os.PathLike, kind: str | None = None):
        self.path = Path(path)
        self._f: h5py.File | None = None
        self._pid: int | None = None
        f = self.h5
        fmt = f.attrs.get(F.A_FORMAT)
        if fmt != F.FORMAT:
            raise FormatError(f"{self.path}: not a vinedata file (format attribute is {fmt!r})")
        problem = F.version_problem(f.attrs.get(F.A_VERSION))
        if problem:
            raise FormatError(f"{self.path}: {problem}")
        if kind is not None and f.attrs.get(F.A_KIND, F.KIND_DATASET) != kind:
            raise FormatError(f"{self.path}: is a {f.attrs.get(F.A_KIND, F.KIND_DATASET)!r} file, "
                              f"expected {kind!r}")

    @property
    def h5(self) -> h5py.File:
        if self._f is None or self._pid != os.getpid():
            self._f = open_h5(self.path, "r")
            self._pid = os.getpid()
        return self._f

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_f"] = None
        state["_pid"] = None
        return state

    def close(self) -> None:
        if self._f is not None and self._pid == os.getpid():
            self._f.close()
        self._f = None

    def __enter__(self) -> "VineFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def attrs(self) -> dict[str, Any]:
        out = dict(self.h5.attrs)
        for k in (F.A_PARAMS, F.A_CLASSES):
            if k in out:
                out[k] = json.loads(out[k])
        return out

    @property
    def source(self) -> str:
        return str(self.h5.attrs.get(F.A_SOURCE, ""))

    @property
    def classes(self) -> list[str]:
        return json.loads(self.h5.attrs[F.A_CLASSES])

    @property
    def scan_ids(self) -> list[str]:
        if F.SCANS not in self.h5:
            return []
        return sorted(self.h5[F.SCANS].keys())

    def __len__(self) -> int:
        return len(self.scan_ids)

    def scan(self, scan_id: str) -> "ScanReader":
        if F.scan_path(scan_id) not in self.h5:
            raise VineError(f"{self.path}: no scan {scan_id!r}")
        return ScanReader(self, scan_id)

    def scans(self) -> Iterator["ScanReader"]:
        for sid in self.scan_ids:
            yield ScanReader(self, sid)


def _sel(ds: h5py.Dataset, pos: int | None) -> np.ndarray:
    return ds[()] if pos is None else ds[pos]


class ScanReader:
    """Read access to one scan; arrays are read on demand."""

    def __init__(self, vf: VineFile, scan_id: str):
        self.vf = vf
        self.scan_id = scan_id

    def _get(self, path: str) -> h5py.Dataset:
        try:
            return self.vf.h5[path]
        except KeyError:
            raise FormatError(f"{self.vf.path}: scan {self.scan_id}: missing {path}") from None

    def _has(self, path: str) -> bool:
        return path in self.vf.h5

    @property
    def group(self) -> h5py.Group:
        return self.vf.h5[F.scan_path(self.scan_id)]

    @property
    def attrs(self) -> dict[str, Any]:
        return dict(self.group.attrs)

    @property
    def pruning_weight_kg(self) -> float:
        return float(self.group.attrs.get(F.A_PRUNING_WEIGHT, math.nan))

    @property
    def pole_distance_m(self) -> float:
        return float(self.group.attrs.get(F.A_POLE_DISTANCE, math.nan))

    @property
    def pairs(self) -> list[str]:
        p = f"{F.scan_path(self.scan_id)}/{F.IMAGES}"
        return [x for x in F.PAIRS if x in self.vf.h5[p]] if self._has(p) else []

    def has_camera(self, pair: str) -> bool:
        return self._has(F.camera_path(self.scan_id, pair))

    def camera(self, pair: str) -> F.Camera:
        p = F.camera_path(self.scan_id, pair)
        if not self._has(p):
            raise VineError(f"{self.vf.path}: scan {self.scan_id}: no calibration for pair "
                            f"{pair!r} (convert with a calibration file to build clouds)")
        g = self.vf.h5[p]
        return F.Camera(K=g[F.K_NAME][()], baseline_m=float(g.attrs[F.A_BASELINE]),
                        width=int(g.attrs[F.A_WIDTH]), height=int(g.attrs[F.A_HEIGHT]),
                        poses=g[F.POSES][()])

    def image(self, pair: str, side: str = "left", pos: int | None = None) -> np.ndarray:
        """RGB uint8 (H, W, 3) at `pos`, or the (7, H, W, 3) stack; decoded from PNG bytes
        when the file stores those."""
        ds = self._get(F.image_path(self.scan_id, pair, side))
        if image_encoding_of(ds) != F.PNG:
            return _sel(ds, pos)
        where = f"{self.vf.path}: {F.image_path(self.scan_id, pair, side)}"
        if pos is None:
            return np.stack([self._decode(ds[i], f"{where}[{i}]") for i in range(ds.shape[0])])
        return self._decode(ds[pos], f"{where}[{pos}]")

    @staticmethod
    def _decode(buf: np.ndarray, where: str) -> np.ndarray:
        try:
            return codecs.decode_png(buf)
        except ValueError as e:
            raise FormatError(f"{where}: {e} (corrupt image bytes)") from None

    def image_bytes(self, pair: str, side: str, pos: int) -> np.ndarray:
        """The image at `pos` as PNG bytes: the stored ones for encoding png (what the
        release delivered, byte for byte), else encoded now."""
        ds = self._get(F.image_path(self.scan_id, pair, side))
        if image_encoding_of(ds) == F.PNG:
            return np.asarray(ds[pos], np.uint8)
        return codecs.encode_png(ds[pos])

    def image_encoding(self, pair: str) -> str:
        return image_encoding_of(self._get(F.image_path(self.scan_id, pair, "left")))

    def image_shape(self, pair: str) -> tuple[int, int]:
        ds = self._get(F.image_path(self.scan_id, pair, "left"))
        if F.A_IMAGE_HEIGHT in ds.attrs:
            return int(ds.attrs[F.A_IMAGE_HEIGHT]), int(ds.attrs[F.A_IMAGE_WIDTH])
        return tuple(ds.shape[1:3])

    def has_disparity(self, pair: str) -> bool:
        return self._has(F.disparity_path(self.scan_id, pair))

    def disparity(self, pair: str, pos: int | None = None) -> np.ndarray:
        return _sel(self._get(F.disparity_path(self.scan_id, pair)), pos)

    def has_labels(self, pair: str) -> bool:
        return self._has(F.labels_path(self.scan_id, pair))

    def labels(self, pair: str, pos: int | None = None) -> np.ndarray:
        return _sel(self._get(F.labels_path(self.scan_id, pair)), pos)

    def labelled(self, pair: str) -> np.ndarray:
        """(7,) bool: which images of this pair carry labels."""
        if not self.has_labels(pair):
            return np.zeros(F.N_POSITIONS, bool)
        return np.asarray(self._get(F.labels_path(self.scan_id, pair)).attrs[F.A_LABELLED], bool)

    def polygons(self, pair: str, pos: int) -> list[dict]:
        p = F.polygons_path(self.scan_id, pair)
        if not self._has(p):
            return []
        raw = self.vf.h5[p][pos]
        raw = raw.decode() if isinstance(raw, bytes) else raw
        return json.loads(raw) if raw else []

    @property
    def has_truth(self) -> bool:
        return self._has(F.truth_path(self.scan_id))

    def has_truth_views(self, pair: str) -> bool:
        """Whether the pair's images have true depth and true poses (synthetic scans)."""
        return all(self._has(F.truth_path(self.scan_id, part, pair))
                   for part in (F.T_DEPTH, F.POSES))

    def truth_skeleton(self) -> dict[str, np.ndarray]:
        p = F.truth_path(self.scan_id, F.SKELETON)
        g = self._get(p)
        return {k: g[k][()] for k in F.SKELETON_FIELDS if k in g}

    def truth_classes(self, pair: str, pos: int | None = None) -> np.ndarray:
        return _sel(self._get(F.truth_path(self.scan_id, F.T_CLASSES, pair)), pos)

    def truth_instances(self, pair: str, pos: int | None = None) -> np.ndarray:
        return _sel(self._get(F.truth_path(self.scan_id, F.T_INSTANCES, pair)), pos)

    def truth_depth(self, pair: str, pos: int | None = None) -> np.ndarray:
        return _sel(self._get(F.truth_path(self.scan_id, F.T_DEPTH, pair)), pos)

    def truth_poses(self, pair: str) -> np.ndarray:
        return self._get(F.truth_path(self.scan_id, F.POSES, pair))[()]


def open_derived(path: str | os.PathLike, kind: str, expected: str) -> h5py.File:
    """Open a derived file (clouds, masks, skeletons) for reading, checking format and kind.

    `expected` ends the error line, saying which command writes such files.
    """
    f = open_h5(path, "r")
    fmt, got = f.attrs.get(F.A_FORMAT), f.attrs.get(F.A_KIND)
    if fmt != F.FORMAT or got != kind:
        f.close()
        raise FormatError(f"{path}: not a {kind} file (format {fmt!r}, kind {got!r}; {expected})")
    problem = F.version_problem(f.attrs.get(F.A_VERSION))
    if problem:
        f.close()
        raise FormatError(f"{path}: {problem}")
    return f


@contextlib.contextmanager
def atomic_h5(path: str | os.PathLike, overwrite: bool = False,
              append: bool = False) -> Iterator[h5py.File]:
    """An HDF5 file open for writing, renamed onto `path` only if the block succeeds.

    `append`: start from a copy of the existing `path`. A write error (a full disk) is one
    VineError naming `path`; the temporary is emptied before HDF5 closes it, so its last
    flush finds room instead of failing once per cached object (tracebacks on stderr).
    """
    path = Path(path)
    with atomic_path(path, overwrite=overwrite or append) as tmp, _quiet_h5_write_failures():
        if append:
            shutil.copyfile(path, tmp)
        f = h5py.File(tmp, "a" if append else "w")
        fd, inode = f.id.get_vfd_handle(), os.stat(tmp).st_ino
        try:
            yield f
            # a flush that fails leaves the file open and sane; a close that fails does not
            f.flush()
            f.close()
        except BaseException as e:
            with contextlib.suppress(OSError):
                os.truncate(tmp, 0)
                # HDF5 keeps retrying its cached writes (and has crashed at exit on a full
                # disk): while it still holds the file, point its descriptor at /dev/null
                if os.fstat(fd).st_ino == inode:
                    null = os.open(os.devnull, os.O_RDWR)
                    os.dup2(null, fd)
                    os.close(null)
            # free the h5py objects the failed block still references, while the failures
            # their frees print are being dropped (not later, on the user's terminal)
            traceback.clear_frames(e.__traceback__)
            with contextlib.suppress(Exception):
                f.close()
            if (isinstance(e, OSError) and not isinstance(e, FileNotFoundError)
                    or isinstance(e, RuntimeError) and "file write failed" in str(e)):
                raise _write_error(path, e) from None
            raise


@contextlib.contextmanager
def _quiet_h5_write_failures() -> Iterator[None]:
    """Drop the "Exception ignored in ObjectID.__dealloc__" tracebacks of a failed HDF5 write.

    When a write fails (ENOSPC) h5py frees the objects involved at once and each free
    retries the write, printing its traceback (Cython's unraisable path goes through
    sys.excepthook); the failure itself is raised once, as an OSError, and reported in one
    line by `atomic_h5`. Other exceptions still print.
    """
    default_unraisable, default_except = sys.unraisablehook, sys.excepthook

    def write_failure(exc) -> bool:
        return isinstance(exc, (OSError, RuntimeError)) and "file write failed" in str(exc)

    def unraisable(u):
        if not write_failure(u.exc_value):
            default_unraisable(u)

    def excepthook(et, ev, tb):
        if not write_failure(ev):
            default_except(et, ev, tb)

    sys.unraisablehook, sys.excepthook = unraisable, excepthook
    try:
        yield
    finally:
        sys.unraisablehook, sys.excepthook = default_unraisable, default_except


def ensure_room(f: h5py.File, nbytes: int) -> None:
    """Raise ENOSPC before HDF5 writes `nbytes` into `f` on a disk without room for them.

    HDF5 does not survive a write that fails for space (its next flush has segfaulted), so
    writers of derived files check each scan's arrays first, as `DatasetWriter` does;
    `atomic_h5` reports the error in one line naming the output.
    """
    need = int(nbytes * 1.1) + (256 << 10)
    free = shutil.disk_usage(Path(f.filename).parent).free
    if free < need:
        raise OSError(errno.ENOSPC, f"No space left on device (needs up to {need / 1e6:.1f} MB, "
                                    f"{free / 1e6:.1f} MB free)")
