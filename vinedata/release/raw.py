"""The lab's raw layout: its names, and finding scans under either naming (export-raw
writes the layout: `release.export`; convert reads it: `release.convert`).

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

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from vinedata.errors import VineError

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


@dataclass
class Problem:
    """One problem found in the raw data, reported with the file it concerns."""

    path: str
    message: str
    fatal: bool = False  # the scan cannot be converted

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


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
