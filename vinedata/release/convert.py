"""`vine data convert`: the lab's raw layout (vinedata.release.raw) into a dataset file.

Per scan, in worker processes: read the 28 rectified PNGs (stored as the files' own bytes,
checked but not decoded; `images="pixels"` decodes them to RGB instead), the disparities, and the annotations of the left images; write the scan to its
own staging file `OUT.h5.staging/<scan>.h5` (atomically, so a staging file exists only
when complete). The main process then copies the staged scans, in scan-id order, into
`OUT.h5` (written to a temporary name and renamed) and removes the staging folder.
A run that was interrupted is resumed by running the same command again: staged scans
whose inputs and options are unchanged are not read again, and the output is identical
to an uninterrupted run's.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

from vinedata import codecs
from vinedata import format as F
from vinedata.atomic import atomic_path, check_writable
from vinedata.errors import VineError
from vinedata.parallel import check_workers, map_jobs
from vinedata.release.annotations import ImageLabels, LabelMap, load_annotations, rasterize_image
from vinedata.release.calibration import DEFAULT_PAIR_CAMERAS, Calibration, load_calibration
from vinedata.release.raw import (ANNOTATIONS_DIR, CALIBRATION_FILE, PRUNING_CSV, SCANS_CSV,
                                  Problem, RawScan, discover)
from vinedata.release.tables import load_pruning
from vinedata.scans import select_scans
from vinedata.store import DatasetWriter, write_scan

SOURCE = "vine-stereo-144"
A_JOB_KEY = "convert_job_key"


def staging_dir(out: str | os.PathLike) -> Path:
    """Where per-scan staging files of an unfinished conversion live."""
    out = Path(out)
    return out.with_name(out.name + ".staging")


# ---------------------------------------------------------------------------- per scan


@dataclass
class ScanJob:
    """Everything one worker needs to convert one scan (picklable)."""

    raw: RawScan
    pair_cameras: dict[str, tuple[int, int]]
    annotations: dict[tuple[str, int], ImageLabels]  # (pair, position) -> left-image labels
    cameras: dict[str, F.Camera] | None
    attrs: dict
    staging: Path
    key: str
    negative_disparity_invalid: bool = True
    images: str = F.PNG  # the image encoding written (vinedata.codecs)


@dataclass
class ScanResult:
    scan_id: str
    problems: list[Problem]
    staged: bool
    resumed: bool = False
    input_bytes: int = 0


def _read_image(path: Path, problems: list[Problem], encoding: str):
    """(image, (height, width)) of one camera PNG, or None when unusable (a fatal problem).

    Encoding png: the file's bytes themselves, checked chunk by chunk (CRCs) without
    decoding; a valid PNG that is not 8-bit RGB (grey, RGBA, 16-bit, interlaced) is decoded
    and written again as 8-bit RGB. Encoding pixels: the decoded RGB array.
    """
    import cv2

    buf = path.read_bytes()
    problem, (h, w, depth, colour, interlace) = codecs.png_structure(buf)
    if problem:
        problems.append(Problem(str(path), f"unreadable PNG: {problem}", fatal=True))
        return None
    if encoding == F.PNG and codecs.is_rgb8(depth, colour, interlace):
        return np.frombuffer(buf, np.uint8), (h, w)
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        problems.append(Problem(str(path), "unreadable PNG: does not decode", fatal=True))
        return None
    # OpenCV decodes BGR; the format holds RGB (cvtColor: one SIMD pass, in place)
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB, dst=img)
    return (codecs.encode_png(img) if encoding == F.PNG else img), img.shape[:2]


def read_scan(job: ScanJob) -> tuple[F.Scan | None, list[Problem], int]:
    """One scan's images, disparities and labels from the raw files; None if unusable."""
    r = job.raw
    problems: list[Problem] = []
    nbytes = 0
    images: dict[str, dict[str, np.ndarray]] = {}
    disparity: dict[str, np.ndarray] = {}
    labels: dict[str, np.ndarray] = {}
    polygons: dict[str, list[str]] = {}
    for pair, cams in job.pair_cameras.items():
        stacks = {}
        shape = None
        for side, cam in zip(F.SIDES, cams):
            imgs = []
            for pos in range(F.N_POSITIONS):
                p = r.images.get((cam, pos))
                if p is None:
                    problems.append(Problem(str(r.expected_image(cam, pos)),
                                            f"missing camera image ({pair} {side}, position "
                                            f"{pos})", fatal=True))
                    continue
                nbytes += p.stat().st_size
                got = _read_image(p, problems, job.images)
                if got is None:
                    continue
                img, hw = got
                if shape is None:
                    shape = hw
                    cal = (job.cameras or {}).get(pair)
                    if cal is not None and shape != (cal.height, cal.width):
                        problems.append(Problem(str(p), f"image is {shape[1]}x{shape[0]}, the "
                                                        f"calibration says {cal.width}x"
                                                        f"{cal.height}", fatal=True))
                elif hw != shape:
                    problems.append(Problem(str(p), f"image is {hw[1]}x{hw[0]}, "
                                                    f"other images of the pair {shape[1]}x"
                                                    f"{shape[0]}", fatal=True))
                    continue
                imgs.append(img)
            if len(imgs) == F.N_POSITIONS:
                stacks[side] = (codecs.PngStack(imgs, *shape) if job.images == F.PNG
                                else np.stack(imgs))
        if any(p.fatal for p in problems):
            continue
        images[pair] = stacks
        h, w = shape
        found = [r.disparities.get((cams, pos)) for pos in range(F.N_POSITIONS)]
        if any(p is not None for p in found):
            disp = np.full((F.N_POSITIONS, h, w), np.nan, np.float32)
            for pos, p in enumerate(found):
                if p is None:
                    problems.append(Problem(str(r.expected_disparity(cams, pos)),
                                            "missing disparity; left NaN"))
                    continue
                nbytes += p.stat().st_size
                try:
                    d = np.load(p, allow_pickle=False)
                except (OSError, ValueError) as e:
                    problems.append(Problem(str(p), f"unreadable disparity: {e}; left NaN"))
                    continue
                if d.shape != (h, w):
                    problems.append(Problem(str(p), f"disparity shape {d.shape}, images are "
                                                    f"{(h, w)}; left NaN"))
                    continue
                d = d.astype(np.float32)
                if job.negative_disparity_invalid:
                    # OpenCV's matchers mark invalid pixels with negative values
                    d[d < 0] = np.nan
                d[~np.isfinite(d)] = np.nan
                disp[pos] = d
            disparity[pair] = disp
        mask = np.full((F.N_POSITIONS, h, w), F.UNLABELLED, np.uint8)
        polys = [""] * F.N_POSITIONS
        for pos in range(F.N_POSITIONS):
            ann = job.annotations.get((pair, pos))
            if ann is None:
                continue
            m, cleaned, probs = rasterize_image(ann, (h, w))
            problems += probs
            mask[pos] = m
            polys[pos] = F.encode_json(cleaned) if cleaned else ""
        if (mask != F.UNLABELLED).any():
            labels[pair] = mask
            if any(polys):
                polygons[pair] = polys
    if any(p.fatal for p in problems):
        return None, problems, nbytes
    cameras = {}
    for pair in images:
        if job.cameras and pair in job.cameras:
            cameras[pair] = job.cameras[pair]
    scan = F.Scan(scan_id=r.scan_id, attrs=job.attrs, cameras=cameras, images=images,
                  disparity=disparity or None, labels=labels or None, polygons=polygons or None)
    return scan, problems, nbytes


def convert_scan(job: ScanJob) -> ScanResult:
    """Convert one scan into its staging file (skipped when already staged with this key)."""
    if job.staging.exists():
        try:
            with h5py.File(job.staging, "r") as f:
                if f.attrs.get(A_JOB_KEY) == job.key:
                    return ScanResult(job.raw.scan_id, [], True, resumed=True)
        except OSError:
            pass  # a damaged staging file is converted again
    scan, problems, nbytes = read_scan(job)
    if scan is None:
        return ScanResult(job.raw.scan_id, problems, False, input_bytes=nbytes)
    with atomic_path(job.staging, overwrite=True) as tmp:
        with h5py.File(tmp, "w") as f:
            write_scan(f, scan)
            f.attrs[A_JOB_KEY] = job.key
    return ScanResult(job.raw.scan_id, problems, True, input_bytes=nbytes)


def _init_worker() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core already: threads would only contend


# ---------------------------------------------------------------------------- orchestration


@dataclass
class ConvertResult:
    out: Path
    scans: list[str]
    resumed: list[str]
    failed: list[str]
    problems: list[Problem]
    notes: list[str]
    input_bytes: int
    has_calibration: bool


def _job_key(raw: RawScan, params: dict, attrs: dict, ann: dict, cams) -> str:
    """Identifies a scan's inputs (file names, sizes, mtimes) and the options used."""
    h = hashlib.sha256()
    files = sorted([*raw.images.values(), *raw.disparities.values()]
                   + [Path(a.source.split(" [")[0]) for a in ann.values()])
    for p in files:
        st = p.stat() if p.exists() else None
        h.update(f"{p}|{st.st_size if st else -1}|{st.st_mtime_ns if st else -1}\n".encode())
    cam_doc = {k: [c.K, c.baseline_m, c.width, c.height, c.poses] for k, c in (cams or {}).items()}
    tables = sorted({str(sorted(a.table.items())) for a in ann.values() if hasattr(a, "table")})
    h.update(F.encode_json([params, attrs, cam_doc, sorted(map(str, ann)), tables]).encode())
    return h.hexdigest()


def _absolute(job: ScanJob) -> ScanJob:
    """The job with every path absolute (its key, naming the inputs, stays as it is)."""
    from dataclasses import replace

    r = job.raw
    raw = replace(r, folder=r.folder.absolute(),
                  images={k: p.absolute() for k, p in r.images.items()},
                  disparities={k: p.absolute() for k, p in r.disparities.items()})
    return replace(job, raw=raw, staging=job.staging.absolute())


def _auto(raw: Path, name: str) -> Path | None:
    p = raw / name
    return p if p.exists() else None


def convert(raw: str | os.PathLike, out: str | os.PathLike, *,
            labels: list[str | os.PathLike] | None = None,
            pruning: str | os.PathLike | None = None,
            scans_table: str | os.PathLike | None = None,
            calibration: str | os.PathLike | Calibration | None = None,
            pair_cameras: dict[str, tuple[int, int]] | None = None,
            label_map: dict[str, str] | None = None,
            pruning_columns: dict[str, str] | None = None,
            pruning_unit: str | None = None,
            source: str = SOURCE, workers: int = 1, strict: bool = False,
            images: str = F.PNG, scheduler: str | None = None,
            scans: str | list[str] | None = None,
            overwrite: bool = False, progress: bool = True,
            on_scan: Callable[[ScanResult], None] | None = None) -> ConvertResult:
    """Convert a raw tree into a dataset file; see the module docstring.

    Without `labels`, `pruning`, `scans_table` or `calibration`, the files export-raw
    writes are used when present (`annotations/`, `pruning.csv`, `scans.csv`,
    `calibration.yaml`). `scans` picks among the discovered scan ids (`A:B` or ids, as
    `--scans` everywhere). `on_scan` is called after each scan is staged.

    A run that is refused (`strict`, or no scan converts) removes the staging folder it
    made; only an interrupted run (Ctrl-C, a crash, SIGKILL) leaves it, for resuming.

    `scheduler` ("local" or a Dask scheduler's address) runs the per-scan reads as Dask
    tasks (`vinedata.distributed.map_dask`) instead of the process pool: each task writes
    its scan's staging file atomically, a dead worker's scan is redone, and the assembly
    is the same, so the output is byte-identical to a pool run's.
    """
    from vinedata.progress import progress as bar

    raw = Path(raw)
    check_workers(workers)
    if images not in F.IMAGE_ENCODINGS:
        raise VineError(f"--images must be one of {', '.join(F.IMAGE_ENCODINGS)}, got {images!r}")
    out = check_writable(out, overwrite)
    label_sources = [Path(p) for p in labels] if labels else (
        [raw / ANNOTATIONS_DIR] if (raw / ANNOTATIONS_DIR).is_dir() else [])
    pruning = Path(pruning) if pruning else _auto(raw, PRUNING_CSV)
    scans_table = Path(scans_table) if scans_table else _auto(raw, SCANS_CSV)
    if isinstance(calibration, Calibration):
        cal, cal_name = calibration, "options"
    else:
        cal_path = Path(calibration) if calibration else next(
            (p for p in (raw / CALIBRATION_FILE, raw / "calibration.yml", raw / "calibration.json")
             if p.exists()), None)
        cal = load_calibration(cal_path) if cal_path else None
        cal_name = str(cal_path) if cal_path else None
    pair_cameras = dict(pair_cameras or (cal.pair_cameras if cal else DEFAULT_PAIR_CAMERAS))
    try:
        lmap = LabelMap(label_map)
    except ValueError as e:
        raise VineError(str(e)) from None

    problems: list[Problem] = []
    found, notes = discover(raw, exclude=[p for p in label_sources if p.is_dir()])
    if not found:
        raise VineError(f"{raw}: no scans found (expected <scan>/{'stage1_extraction'}/000/"
                        "rectified_cam0_images/0.png or <scan>_cam0_0.png)")
    chosen = set(select_scans([s.scan_id for s in found], scans, where=str(raw)))
    raw_scans = [s for s in found if s.scan_id in chosen]
    index, ann_problems = load_annotations(label_sources, lmap)
    problems += ann_problems
    table = load_pruning(pruning, scans_table, dict(pruning_columns or {}), pruning_unit, problems)
    if cal is None:
        notes.append("no calibration given: images and labels converted, but clouds cannot be "
                     "built from this file (pass --calibration FILE, or --intrinsics and --baseline-m)")
    cam_of = {c: (pair, side) for pair, cams in pair_cameras.items()
              for side, c in zip(F.SIDES, cams)}
    known = {s.scan_id for s in found}  # annotations of unselected scans are no problem
    for (sid, cam, pos), ann in sorted(index.items(), key=lambda kv: kv[0]):
        if sid not in known:
            problems.append(Problem(ann.source, f"annotation for scan {sid!r}, which is not in "
                                                f"{raw}; ignored"))
        elif cam not in cam_of:
            problems.append(Problem(ann.source, f"annotation for camera {cam}, which is in no "
                                                "pair; ignored"))
        elif cam_of[cam][1] != "left":
            problems.append(Problem(ann.source, f"annotation of a right camera (cam{cam}); "
                                                "labels are kept for left images only; ignored"))
        elif not 0 <= pos < F.N_POSITIONS:
            problems.append(Problem(ann.source, f"position {pos} outside 0-{F.N_POSITIONS - 1}; "
                                                "ignored"))
    for sid in sorted(set(table.scan_attrs) - known):
        notes.append(f"{scans_table}: scan {sid!r} is not in {raw}")

    params = {"raw": str(raw), "labels": [str(p) for p in label_sources],
              "pruning": str(pruning) if pruning else None,
              "scans_table": str(scans_table) if scans_table else None,
              "calibration": cal_name, "pair_cameras": pair_cameras, "label_map": label_map or {},
              "pruning_columns": pruning_columns or {}, "pruning_unit": pruning_unit,
              "images": images}
    stage = staging_dir(out)
    jobs = []
    for s in raw_scans:
        attrs = dict(table.scan_attrs.get(s.scan_id, {}))
        w = table.weight(s.scan_id)
        if w is None:
            problems.append(Problem(str(pruning or raw), f"scan {s.scan_id} has no pruning "
                                                         "weight; stored as NaN"))
            w = math.nan
        attrs[F.A_PRUNING_WEIGHT] = float(w)
        ann = {(pair, pos): index[(s.scan_id, cams[0], pos)]
               for pair, cams in pair_cameras.items() for pos in range(F.N_POSITIONS)
               if (s.scan_id, cams[0], pos) in index}
        cams = ({pair: cal.camera_for(s.scan_id, pair) for pair in pair_cameras
                 if pair in cal.cameras} if cal else None)
        jobs.append(ScanJob(raw=s, pair_cameras=pair_cameras, annotations=ann, cameras=cams,
                            attrs=attrs, staging=stage / f"{s.scan_id}.h5",
                            key=_job_key(s, params, attrs, ann, cams), images=images))
    if strict and problems:
        raise VineError(f"{problems[0]} (and {len(problems) - 1} more problem(s); --strict)"
                        if len(problems) > 1 else f"{problems[0]} (--strict)")
    made_stage = not stage.exists()
    stage.mkdir(exist_ok=True)
    results: list[ScanResult] = []
    total_bytes = 0
    pb = bar(total=len(jobs), desc="convert", unit="scan", disable=not progress)
    try:
        if scheduler:
            from vinedata.distributed import map_dask

            # a worker elsewhere finds only absolute paths
            jobs = [_absolute(j) for j in jobs]
            done = map_dask(convert_scan, jobs, scheduler, workers, name="scan",
                            describe=lambda j: f"{j.raw.scan_id} ({j.staging})")
        else:
            done = map_jobs(convert_scan, jobs, workers, initializer=_init_worker)
        with closing(done):
            for res in done:
                results.append(res)
                total_bytes += res.input_bytes
                problems += res.problems
                pb.update(1)
                if strict and res.problems:
                    raise VineError(f"{res.problems[0]} (--strict)")
                if on_scan is not None:
                    on_scan(res)
        staged = [r.scan_id for r in results if r.staged]
        failed = [r.scan_id for r in results if not r.staged]
        if not staged:
            first = next((p for p in problems if p.fatal), None)
            raise VineError(f"no scan could be converted{': ' + str(first) if first else ''}")
    except VineError:
        # refused, not interrupted: nothing to resume, so leave nothing behind (a folder an
        # earlier interrupted run made is its own, kept for that run's resume)
        if made_stage:
            shutil.rmtree(stage, ignore_errors=True)
        raise
    finally:
        pb.close()
    with DatasetWriter(out, source=source, params=params, overwrite=overwrite,
                       created_by="vine data convert") as wr:
        scans_group = wr.h5.require_group(F.SCANS)
        for sid in bar(sorted(staged), desc="assemble", unit="scan", disable=not progress):
            with h5py.File(stage / f"{sid}.h5", "r") as src:
                # H5Ocopy moves the compressed chunks as they are: no recompression
                src.copy(src[F.scan_path(sid)], scans_group, name=sid)
    shutil.rmtree(stage, ignore_errors=True)
    return ConvertResult(out=out, scans=sorted(staged), resumed=[r.scan_id for r in results if r.resumed],
                         failed=failed, problems=problems, notes=notes, input_bytes=total_bytes,
                         has_calibration=cal is not None)
