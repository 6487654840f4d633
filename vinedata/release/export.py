"""`vine data export-raw`: a dataset in the lab's raw layout (`release.raw`), with its
annotations (`release.annotation_docs`), pruning and scans tables and calibration: the
converter's fixture, with known truth.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.labels import mask_to_polygons
from vinedata.release.annotation_docs import (coco_document, colour_mask_bgr, colour_table_text,
                                              labelme_document)
from vinedata.release.calibration import DEFAULT_PAIR_CAMERAS, Calibration, save_calibration
from vinedata.release.raw import (ANNOTATIONS_DIR, CALIBRATION_FILE, FLAT_DIR, PRUNING_CSV,
                                  SCANS_CSV, flat_disparity_name, flat_image_name,
                                  nested_disparity, nested_image, parse_image_name)
from vinedata.release.tables import LB_KG


def _polygons_for(reader, pair: str, pos: int) -> list[dict]:
    """The stored polygons of a labelled image, or outlines of its mask if none stored."""
    polys = reader.polygons(pair, pos)
    if polys:
        return polys
    mask = reader.labels(pair, pos)
    return mask_to_polygons(np.where(mask == F.UNLABELLED, 0, mask))


@dataclass
class _ScanJob:
    """One scan's share of an export (picklable, for the process pool)."""

    dataset: str
    scan_id: str
    index: int  # in the dataset's scan order: vine ids V001, V002, ... stay the same
    tmp: Path
    naming: str
    labels: str
    pruning_key: str
    pair_cameras: dict[str, tuple[int, int]]


def _export_scan(job: _ScanJob) -> dict:
    """Write one scan's images, disparities and annotations; return its table rows."""
    from vinedata.store import VineFile

    sid, tmp, naming, labels = job.scan_id, job.tmp, job.naming, job.labels
    if parse_image_name(flat_image_name(sid, 0, 0)) != (sid, 0, 0) or "/" in sid:
        raise VineError(f"{job.dataset}: scan id {sid!r} cannot be a raw folder name")
    ann_dir = tmp / ANNOTATIONS_DIR
    flat_dir = tmp / FLAT_DIR
    coco_images: list = []
    cameras: dict[str, F.Camera] = {}
    with VineFile(job.dataset, kind="dataset") as vf:
        r = vf.scan(sid)
        for pair in r.pairs:
            cams = job.pair_cameras[pair]
            for side, cam in zip(F.SIDES, cams):
                for pos in range(F.N_POSITIONS):
                    p = (nested_image(tmp, sid, cam, pos) if naming == "nested"
                         else flat_dir / flat_image_name(sid, cam, pos))
                    p.parent.mkdir(parents=True, exist_ok=True)
                    # stored PNG bytes go out as they came in; pixels are encoded here
                    p.write_bytes(r.image_bytes(pair, side, pos).tobytes())
            if r.has_disparity(pair):
                disp = r.disparity(pair)
                for pos in range(disp.shape[0]):
                    p = (nested_disparity(tmp, sid, cams, pos) if naming == "nested"
                         else flat_dir / flat_disparity_name(sid, cams, pos))
                    p.parent.mkdir(parents=True, exist_ok=True)
                    np.save(p, disp[pos].astype(np.float32))
            flags = r.labelled(pair)
            shape = r.image_shape(pair)
            for pos in np.nonzero(flags)[0]:
                pos = int(pos)
                name = (nested_image(tmp, sid, cams[0], pos).relative_to(tmp).as_posix()
                        if naming == "nested" else flat_image_name(sid, cams[0], pos))
                if labels == "coco":
                    coco_images.append((name, shape, _polygons_for(r, pair, pos)))
                elif labels == "labelme":
                    stem = flat_image_name(sid, cams[0], pos)[:-4]
                    doc = labelme_document(name, shape, _polygons_for(r, pair, pos))
                    (ann_dir / f"{stem}.json").write_text(json.dumps(doc))
                else:
                    p = ann_dir / "masks" / flat_image_name(sid, cams[0], pos)
                    p.parent.mkdir(exist_ok=True)
                    cv2.imwrite(str(p), colour_mask_bgr(r.labels(pair, pos)))
            if r.has_camera(pair):
                cameras[pair] = r.camera(pair)
        vine = f"V{job.index + 1:03d}"
        row = {"scan": sid, "vine_id": vine, "row": "R1"}
        for k, v in r.attrs.items():
            if k in row or k == F.A_PRUNING_WEIGHT or isinstance(v, (bool, np.bool_)):
                continue
            if isinstance(v, (int, float, np.integer, np.floating)):
                row[k] = repr(float(v))
        w = r.pruning_weight_kg
    pruning_row = None
    if not math.isnan(w):
        # the field table is in pounds (US growers' unit), as a real one may be
        pruning_row = {("Vine" if job.pruning_key == "vine" else "Scan"):
                       (vine if job.pruning_key == "vine" else sid),
                       "Pruning Weight (lb)": repr(w / LB_KG)}
    return {"scan_id": sid, "coco": coco_images, "row": row, "pruning": pruning_row,
            "cameras": cameras}


def export_raw(dataset: str | os.PathLike, outdir: str | os.PathLike, naming: str = "nested",
               labels: str = "coco", pruning_key: str = "vine",
               pair_cameras: dict[str, tuple[int, int]] | None = None,
               overwrite: bool = False, progress: bool = True,
               scans: str | list[str] | None = None, workers: int = 1) -> Path:
    """Write a dataset in the lab's raw layout, with annotations, pruning CSV and calibration.

    `scans` picks scans as `--scans` does everywhere; `workers` processes write them. The
    tree is built in a temporary folder beside `outdir` and renamed into place.
    """
    from contextlib import closing

    from vinedata.parallel import check_workers, map_jobs
    from vinedata.progress import progress as bar
    from vinedata.scans import select_scans
    from vinedata.store import VineFile

    if naming not in ("nested", "flat"):
        raise VineError(f"naming {naming!r}: expected nested or flat")
    if labels not in ("coco", "labelme", "colour"):
        raise VineError(f"labels {labels!r}: expected coco, labelme or colour")
    if pruning_key not in ("vine", "scan"):
        raise VineError(f"pruning key {pruning_key!r}: expected vine or scan")
    check_workers(workers)
    pair_cameras = dict(pair_cameras or DEFAULT_PAIR_CAMERAS)
    out = Path(outdir)
    if out.exists() and not (overwrite or (out.is_dir() and not any(out.iterdir()))):
        raise VineError(f"{out} exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise VineError(f"output folder {out.parent} does not exist")
    with VineFile(dataset, kind="dataset") as vf:
        all_ids = vf.scan_ids
    if not all_ids:
        raise VineError(f"{dataset}: no scans to export")
    chosen = select_scans(all_ids, scans, where=str(dataset))
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    try:
        ann_dir = tmp / ANNOTATIONS_DIR
        ann_dir.mkdir()
        jobs = [_ScanJob(str(dataset), sid, all_ids.index(sid), tmp, naming, labels,
                         pruning_key, pair_cameras) for sid in chosen]
        coco_images: list = []
        scan_rows, pruning_rows = [], []
        cameras: dict[str, F.Camera] = {}
        scan_cameras: dict[str, dict[str, F.Camera]] = {}
        with closing(map_jobs(_export_scan, jobs, workers)) as done:
            for res in bar(done, total=len(jobs), desc="export-raw", unit="scan",
                           disable=not progress):
                coco_images += res["coco"]
                scan_rows.append(res["row"])
                if res["pruning"] is not None:
                    pruning_rows.append(res["pruning"])
                for pair, cam in res["cameras"].items():
                    if pair not in cameras:
                        cameras[pair] = cam
                    else:  # the rig is the first scan's; the other scans' are listed per scan
                        scan_cameras.setdefault(res["scan_id"], {})[pair] = cam
        if labels == "coco":
            (ann_dir / "instances_default.json").write_text(json.dumps(coco_document(coco_images)))
        elif labels == "colour":
            (ann_dir / "masks" / "colours.txt").parent.mkdir(exist_ok=True)
            (ann_dir / "masks" / "colours.txt").write_text(colour_table_text())
        _write_csv(tmp / SCANS_CSV, scan_rows)
        _write_csv(tmp / PRUNING_CSV, pruning_rows,
                   ["Vine" if pruning_key == "vine" else "Scan", "Pruning Weight (lb)"])
        if cameras:
            save_calibration(tmp / CALIBRATION_FILE,
                             Calibration(cameras, pair_cameras, scan_cameras))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _write_csv(path: Path, rows: list[dict], columns: list[str] | None = None) -> None:
    cols = columns or sorted({k for r in rows for k in r}, key=lambda c: (c not in ("scan", "vine_id", "row"), c))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)


__all__ = ["export_raw"]
