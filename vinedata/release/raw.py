"""The lab's raw layout: finding scans under either naming, and writing it (export-raw).

Nested naming (the lab's processing code, 2022):

    <root>/<scan>/stage1_extraction/000/rectified_cam{0,1,2,3}_images/<idx>.png
    <root>/<scan>/stage1_extraction/000/disparities_cams01/<idx>.npy   (and cams23)

Flat naming (the same images in one folder):

    <root>/.../2021-12-01-15-50-59_cam3_6.png      (scan _ camera _ position)
    <root>/.../2021-12-01-15-50-59_disparities_cams23_6.npy   (our convention: the release
                                                               names no flat disparities)

`idx` is the slider position 0-6. Which camera numbers form which pair is a choice (the
release does not say): by default cams 0/1 are the side pair and cams 2/3 the down pair,
left camera first; `pair_cameras` overrides it. The `annotations/` folder is not searched
for images (colour masks share the flat names).
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vinedata import format as F
from vinedata.release.annotations import coco_document, colour_mask_bgr, colour_table_text, labelme_document
from vinedata.release.calibration import DEFAULT_PAIR_CAMERAS, Calibration, save_calibration
from vinedata.errors import VineError
from vinedata.labels import mask_to_polygons

STAGE = "stage1_extraction"
SEQUENCE = "000"
ANNOTATIONS_DIR = "annotations"
FLAT_DIR = "flat"
PRUNING_CSV = "pruning.csv"
SCANS_CSV = "scans.csv"
CALIBRATION_FILE = "calibration.yaml"

_NESTED = re.compile(r"(?:^|/)(?P<scan>[^/]+)/" + STAGE + r"/[^/]+/rectified_cam(?P<cam>\d+)_images/"
                     r"(?P<idx>\d+)\.png$", re.IGNORECASE)
_NESTED_DISP = re.compile(r"(?:^|/)(?P<scan>[^/]+)/" + STAGE + r"/[^/]+/disparities_cams"
                          r"(?P<a>\d)(?P<b>\d)/(?P<idx>\d+)\.npy$", re.IGNORECASE)
_FLAT = re.compile(r"^(?P<scan>.+)_cam(?P<cam>\d+)_(?P<idx>\d+)\.png$", re.IGNORECASE)
_FLAT_DISP = re.compile(r"^(?P<scan>.+)_disparities_cams(?P<a>\d)(?P<b>\d)_(?P<idx>\d+)\.npy$",
                        re.IGNORECASE)


def rectified_dir(cam: int) -> str:
    return f"rectified_cam{cam}_images"


def disparity_dir(cams: tuple[int, int]) -> str:
    return f"disparities_cams{cams[0]}{cams[1]}"


def nested_image(root: Path, scan: str, cam: int, idx: int) -> Path:
    return root / scan / STAGE / SEQUENCE / rectified_dir(cam) / f"{idx}.png"


def nested_disparity(root: Path, scan: str, cams: tuple[int, int], idx: int) -> Path:
    return root / scan / STAGE / SEQUENCE / disparity_dir(cams) / f"{idx}.npy"


def flat_image_name(scan: str, cam: int, idx: int) -> str:
    return f"{scan}_cam{cam}_{idx}.png"


def flat_disparity_name(scan: str, cams: tuple[int, int], idx: int) -> str:
    return f"{scan}_{disparity_dir(cams)}_{idx}.npy"


def parse_image_name(name: str) -> tuple[str, int, int] | None:
    """(scan, camera, position) from a nested path or a flat file name; None if neither."""
    name = str(name).replace("\\", "/")
    m = _NESTED.search(name)
    if m is None:
        m = _FLAT.match(name.rsplit("/", 1)[-1])
    if m is None:
        return None
    return m["scan"], int(m["cam"]), int(m["idx"])


@dataclass
class RawScan:
    """The files found for one scan."""

    scan_id: str
    naming: str  # "nested" or "flat"
    folder: Path  # where missing files are expected (for problem reports)
    images: dict[tuple[int, int], Path] = field(default_factory=dict)  # (camera, idx) -> png
    disparities: dict[tuple[tuple[int, int], int], Path] = field(default_factory=dict)

    def expected_image(self, cam: int, idx: int) -> Path:
        if self.naming == "nested":
            return nested_image(self.folder, self.scan_id, cam, idx)
        return self.folder / flat_image_name(self.scan_id, cam, idx)

    def expected_disparity(self, cams: tuple[int, int], idx: int) -> Path:
        if self.naming == "nested":
            return nested_disparity(self.folder, self.scan_id, cams, idx)
        return self.folder / flat_disparity_name(self.scan_id, cams, idx)


def discover(root: str | os.PathLike, exclude: list[Path] | None = None
             ) -> tuple[list[RawScan], list[str]]:
    """Every scan under `root` in either naming; notes on duplicates and stray files."""
    root = Path(root)
    if not root.is_dir():
        raise VineError(f"{root}: no such raw-data folder")
    skip = {Path(p).resolve() for p in (exclude or [])} | {(root / ANNOTATIONS_DIR).resolve()}
    scans: dict[str, RawScan] = {}
    notes: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        dirnames[:] = sorted(x for x in dirnames if (d / x).resolve() not in skip)
        rel_dir = d.relative_to(root).as_posix()
        for fn in sorted(filenames):
            rel = f"{rel_dir}/{fn}" if rel_dir != "." else fn
            low = fn.lower()
            if low.endswith(".png"):
                m, naming = _NESTED.search(rel), "nested"
                if m is None:
                    m, naming = _FLAT.match(fn), "flat"
                if m is None:
                    continue
                key = (int(m["cam"]), int(m["idx"]))
            elif low.endswith(".npy"):
                m, naming = _NESTED_DISP.search(rel), "nested"
                if m is None:
                    m, naming = _FLAT_DISP.match(fn), "flat"
                if m is None:
                    continue
                key = ((int(m["a"]), int(m["b"])), int(m["idx"]))
            else:
                continue
            sid = m["scan"]
            folder = (d.parents[3] if naming == "nested" else d)
            s = scans.get(sid)
            if s is None:
                s = scans[sid] = RawScan(sid, naming, folder)
            target = s.images if low.endswith(".png") else s.disparities
            if key in target:
                notes.append(f"{d / fn}: duplicate of {target[key]}; ignored")
                continue
            target[key] = d / fn
    return [scans[k] for k in sorted(scans)], notes


# ---------------------------------------------------------------------------- export


def _polygons_for(reader, pair: str, pos: int) -> list[dict]:
    """The stored polygons of a labelled image, or outlines of its mask if none stored."""
    polys = reader.polygons(pair, pos)
    if polys:
        return polys
    mask = reader.labels(pair, pos)
    return mask_to_polygons(np.where(mask == F.UNLABELLED, 0, mask))


def export_raw(dataset: str | os.PathLike, outdir: str | os.PathLike, naming: str = "nested",
               labels: str = "coco", pruning_key: str = "vine",
               pair_cameras: dict[str, tuple[int, int]] | None = None,
               overwrite: bool = False, progress: bool = True) -> Path:
    """Write a dataset in the lab's raw layout, with annotations, pruning CSV and calibration.

    The tree is built in a temporary folder beside `outdir` and renamed into place.
    """
    from vinedata.progress import progress as bar
    from vinedata.store import VineFile

    if naming not in ("nested", "flat"):
        raise VineError(f"naming {naming!r}: expected nested or flat")
    if labels not in ("coco", "labelme", "colour"):
        raise VineError(f"labels {labels!r}: expected coco, labelme or colour")
    if pruning_key not in ("vine", "scan"):
        raise VineError(f"pruning key {pruning_key!r}: expected vine or scan")
    pair_cameras = dict(pair_cameras or DEFAULT_PAIR_CAMERAS)
    out = Path(outdir)
    if out.exists() and not (overwrite or (out.is_dir() and not any(out.iterdir()))):
        raise VineError(f"{out} exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise VineError(f"output folder {out.parent} does not exist")
    vf = VineFile(dataset, kind="dataset")
    if not len(vf):
        raise VineError(f"{dataset}: no scans to export")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    try:
        ann_dir = tmp / ANNOTATIONS_DIR
        ann_dir.mkdir()
        coco_images: list = []
        scan_rows, pruning_rows = [], []
        cameras: dict[str, F.Camera] = {}
        scan_cameras: dict[str, dict[str, F.Camera]] = {}
        for i, r in enumerate(bar(vf.scans(), total=len(vf), desc="export-raw",
                                  unit="scan", disable=not progress)):
            sid = r.scan_id
            if _FLAT.match(flat_image_name(sid, 0, 0))["scan"] != sid or "/" in sid:
                raise VineError(f"{dataset}: scan id {sid!r} cannot be a raw folder name")
            flat_dir = tmp / FLAT_DIR
            for pair in r.pairs:
                cams = pair_cameras[pair]
                for side, cam in zip(F.SIDES, cams):
                    stack = r.image(pair, side)
                    for pos in range(stack.shape[0]):
                        p = (nested_image(tmp, sid, cam, pos) if naming == "nested"
                             else flat_dir / flat_image_name(sid, cam, pos))
                        p.parent.mkdir(parents=True, exist_ok=True)
                        if not cv2.imwrite(str(p), np.ascontiguousarray(stack[pos][..., ::-1])):
                            raise VineError(f"{p}: could not write PNG")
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
                    cam = r.camera(pair)
                    if pair not in cameras:
                        cameras[pair] = cam
                    else:  # the rig is the first scan's; others only where they differ
                        scan_cameras.setdefault(sid, {})[pair] = cam
            vine = f"V{i + 1:03d}"
            row = {"scan": sid, "vine_id": vine, "row": "R1"}
            for k, v in r.attrs.items():
                if k in row or k == F.A_PRUNING_WEIGHT or isinstance(v, (bool, np.bool_)):
                    continue
                if isinstance(v, (int, float, np.integer, np.floating)):
                    row[k] = repr(float(v))
            scan_rows.append(row)
            w = r.pruning_weight_kg
            if not math.isnan(w):
                # the field table is in pounds (US growers' unit), as a real one may be
                pruning_rows.append({("Vine" if pruning_key == "vine" else "Scan"):
                                     (vine if pruning_key == "vine" else sid),
                                     "Pruning Weight (lb)": repr(w / LB_KG)})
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
        vf.close()
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


LB_KG = 0.45359237  # kilograms per international pound


def _write_csv(path: Path, rows: list[dict], columns: list[str] | None = None) -> None:
    cols = columns or sorted({k for r in rows for k in r}, key=lambda c: (c not in ("scan", "vine_id", "row"), c))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
