"""Annotations of the real release, read into class masks (export-raw writes them:
`annotation_docs`).

Three forms are read (issue 3): CVAT's COCO export (polygons; RLE masks too), labelme
JSON (one file per image, `shapes` with `label`, `shape_type`, `points`), and colour-mask
PNGs with a colour table of lines like `147 203 131 Leaf`. Label names map flexibly to
the class table (vine = cane, trunk = cordon, case-insensitive, overridable). Where
shapes overlap the release's rule holds: cane over everything, leaf over cordon and post
(`labels.PAINT_ORDER`, applied by `labels.rasterize_polygons`), and a polygon covers the
pixels of `labels.fill_polygon` (non-zero winding: an outline that crosses itself encloses
all it goes round).

Images are matched by file name (`raw.parse_image_name`): a flat name
`2021-12-01-15-50-59_cam3_6.png` or a nested path `.../<scan>/stage1_extraction/000/
rectified_cam3_images/6.png`; the key is (scan id, camera number, position).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vinedata import format as F
from vinedata.labels import PAINT_ORDER, mask_to_polygons, rasterize_polygons
from vinedata.release.raw import Problem, parse_image_name
from vinedata.release.rle import decode_rle

ImageKey = tuple[str, int, int]  # (scan id, raw camera number, slider position)


# Names seen in vineyard annotation tools, lower-cased with separators removed.
LABEL_ALIASES: dict[str, int] = {
    "background": F.BACKGROUND, "bg": F.BACKGROUND, "backgroundclass": F.BACKGROUND,
    "cane": F.CANE, "canes": F.CANE, "vine": F.CANE, "vines": F.CANE, "shoot": F.CANE,
    "cordon": F.CORDON, "cordons": F.CORDON, "trunk": F.CORDON, "trunks": F.CORDON,
    "post": F.POST, "posts": F.POST, "pole": F.POST, "stake": F.POST,
    "leaf": F.LEAF, "leaves": F.LEAF, "foliage": F.LEAF,
    "sign": F.SIGN, "signs": F.SIGN, "tag": F.SIGN,
    "unlabelled": F.UNLABELLED, "unlabeled": F.UNLABELLED, "ignore": F.UNLABELLED,
    "void": F.UNLABELLED,
}

def _norm(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", str(name).lower())


class LabelMap:
    """Annotation label name -> class id; `overrides` ({name: class name}) win over aliases."""

    def __init__(self, overrides: dict[str, str] | None = None):
        self.table = dict(LABEL_ALIASES)
        for name, target in (overrides or {}).items():
            t = _norm(target)
            if t not in self.table:
                raise ValueError(f"label map: {target!r} is not a class "
                                 f"({', '.join(F.CLASSES)}, unlabelled)")
            self.table[_norm(name)] = self.table[t]

    def __call__(self, name: str) -> int | None:
        return self.table.get(_norm(name))


@dataclass
class ImageLabels:
    """The annotation of one image, before rasterising."""

    source: str  # the annotation file, for problem reports
    polygons: list[dict] = field(default_factory=list)  # labels.py polygon dicts, class names
    layers: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (class, bool mask) RLE
    colour_mask: str | None = None  # path of a colour-mask PNG
    size: tuple[int, int] | None = None  # (H, W) the annotation file states


# ---------------------------------------------------------------------------- polygons


def clean_polygon(poly: dict, shape: tuple[int, int], where: str) -> tuple[list[dict], list[Problem]]:
    """Validate one polygon against the image: drop it if degenerate or wholly outside.

    A polygon partly outside is kept (the rasteriser clips it), and one whose outline
    crosses itself is kept as drawn: `labels.fill_polygon` fills all it encloses.
    """
    h, w = shape
    try:
        ring = np.asarray(poly["points"], np.float64)
    except (TypeError, ValueError, KeyError):
        return [], [Problem(where, "polygon points are not [x, y] numbers")]
    if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3 or not np.isfinite(ring).all():
        return [], [Problem(where, f"polygon with {len(ring)} point(s) skipped (needs >= 3 "
                                   "finite [x, y] points)")]
    if (ring[:, 0].max() < -0.5 or ring[:, 0].min() > w - 0.5
            or ring[:, 1].max() < -0.5 or ring[:, 1].min() > h - 0.5):
        return [], [Problem(where, f"polygon {poly.get('label')!r} lies outside the "
                                   f"{w}x{h} image; skipped")]
    return [poly], []


def rasterize_image(ann: ImageLabels, shape: tuple[int, int]
                    ) -> tuple[np.ndarray, list[dict], list[Problem]]:
    """The (H, W) uint8 class mask of one annotated image, with the overlap priority, and
    the cleaned polygons it was drawn from (none for colour masks)."""
    if isinstance(ann, ColourImageLabels):
        mask, problems = read_colour_mask(ann.colour_mask, shape, ann.table)
        return mask, [], problems
    problems: list[Problem] = []
    if ann.size is not None and tuple(ann.size) != tuple(shape):
        problems.append(Problem(ann.source, f"annotation is for a {ann.size[1]}x{ann.size[0]} "
                                            f"image, the image is {shape[1]}x{shape[0]}"))
    cleaned: list[dict] = []
    for k, p in enumerate(ann.polygons):
        polys, probs = clean_polygon(p, shape, f"{ann.source} shape {k}")
        cleaned += polys
        problems += probs
    out = np.full(shape, F.BACKGROUND, np.uint8)
    by_class: dict[int, list[dict]] = {}
    for p in cleaned:
        by_class.setdefault(F.CLASS_ID[p["label"]], []).append(p)
    for cid in PAINT_ORDER:  # paint class by class in priority order: same rule as one call
        polys = by_class.get(cid, [])
        if polys:
            layer = rasterize_polygons(polys, shape, fill=F.UNLABELLED, where=ann.source)
            out[layer != F.UNLABELLED] = cid
        for lcid, m in ann.layers:
            if lcid == cid:
                if m.shape != tuple(shape):
                    problems.append(Problem(ann.source, f"RLE mask {m.shape[1]}x{m.shape[0]} "
                                                        "differs from the image size; skipped"))
                    continue
                out[m] = cid
    for lcid, m in ann.layers:  # RLE masks are stored as outlines, like polygons
        if m.shape == tuple(shape):
            cleaned += mask_to_polygons(np.where(m, lcid, 0).astype(np.uint8))
    return out, cleaned, problems


def _shape_polygon(shape: dict) -> tuple[list | None, str]:
    """A labelme shape's outline; None and a reason for shapes that enclose no area."""
    kind = shape.get("shape_type") or "polygon"
    pts = shape.get("points") or []
    if kind == "polygon":
        return pts, ""
    if kind == "rectangle" and len(pts) == 2:
        (x0, y0), (x1, y1) = pts
        return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]], ""
    if kind == "circle" and len(pts) == 2:
        (cx, cy), (px, py) = pts
        r = float(np.hypot(px - cx, py - cy))
        a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], 1).tolist(), ""
    return None, f"shape type {kind!r} encloses no area; skipped"


# ---------------------------------------------------------------------------- readers


def _add(index: dict, key: ImageKey, ann: ImageLabels, problems: list[Problem]) -> None:
    if key in index:
        problems.append(Problem(ann.source, f"second annotation of image {key[0]} cam{key[1]} "
                                            f"#{key[2]} (first: {index[key].source}); ignored"))
        return
    index[key] = ann


def read_coco(path: Path, labels: LabelMap, index: dict, problems: list[Problem]) -> None:
    """CVAT's COCO export: polygons (flat [x1, y1, x2, y2, ...] lists) or RLE masks."""
    doc = json.loads(path.read_text())
    cats = {}
    for c in doc.get("categories", []):
        cid = labels(c.get("name", ""))
        if cid is None:
            problems.append(Problem(str(path), f"unknown label {c.get('name')!r} (category "
                                               f"{c.get('id')}); its shapes are skipped "
                                               "(map it with --label-map NAME=CLASS)"))
        cats[c.get("id")] = cid
    images = {}
    for im in doc.get("images", []):
        key = parse_image_name(str(im.get("file_name", "")))
        if key is None:
            problems.append(Problem(str(path), f"image {im.get('file_name')!r}: file name "
                                               "names no scan, camera and position; skipped"))
            continue
        ann = ImageLabels(source=f"{path} [{im.get('file_name')}]",
                          size=(int(im["height"]), int(im["width"]))
                          if "height" in im and "width" in im else None)
        images[im.get("id")] = ann
        _add(index, key, ann, problems)
    for a in doc.get("annotations", []):
        ann = images.get(a.get("image_id"))
        if ann is None:
            continue
        cid = cats.get(a.get("category_id"))
        if cid is None or cid == F.BACKGROUND:
            continue
        seg = a.get("segmentation")
        if isinstance(seg, dict):
            if cid == F.UNLABELLED:
                continue
            try:
                ann.layers.append((cid, decode_rle(seg)))
            except (ValueError, KeyError, TypeError) as e:
                problems.append(Problem(ann.source, f"annotation {a.get('id')}: bad RLE: {e}"))
            continue
        for flat in seg or []:
            pts = np.asarray(flat, np.float64).reshape(-1, 2).tolist() if len(flat) % 2 == 0 else None
            if pts is None:
                problems.append(Problem(ann.source, f"annotation {a.get('id')}: odd number of "
                                                    "polygon coordinates; skipped"))
                continue
            if cid != F.UNLABELLED:
                ann.polygons.append({"label": F.CLASSES[cid], "points": pts, "holes": [],
                                     "instance": int(a.get("id", 0))})


def read_labelme(path: Path, labels: LabelMap, index: dict, problems: list[Problem],
                 doc: dict | None = None) -> None:
    """One labelme JSON; shapes flagged `hole` cut holes in the shape of their group_id."""
    doc = doc if doc is not None else json.loads(path.read_text())
    key = parse_image_name(str(doc.get("imagePath") or "")) or parse_image_name(path.stem + ".png")
    if key is None:
        problems.append(Problem(str(path), "neither imagePath nor the file name names a scan, "
                                           "camera and position; skipped"))
        return
    size = ((int(doc["imageHeight"]), int(doc["imageWidth"]))
            if doc.get("imageHeight") and doc.get("imageWidth") else None)
    ann = ImageLabels(source=str(path), size=size)
    groups: dict = {}
    holes = []
    for k, s in enumerate(doc.get("shapes", [])):
        pts, why = _shape_polygon(s)
        if pts is None:
            problems.append(Problem(str(path), f"shape {k} ({s.get('label')!r}): {why}"))
            continue
        if (s.get("flags") or {}).get("hole"):
            holes.append((s.get("group_id"), pts))
            continue
        cid = labels(s.get("label", ""))
        if cid is None:
            problems.append(Problem(str(path), f"shape {k}: unknown label {s.get('label')!r}; "
                                               "skipped (map it with --label-map NAME=CLASS)"))
            continue
        if cid in (F.BACKGROUND, F.UNLABELLED):
            continue
        poly = {"label": F.CLASSES[cid], "points": pts, "holes": [],
                "instance": int(s["group_id"]) if s.get("group_id") is not None else k}
        ann.polygons.append(poly)
        if s.get("group_id") is not None:
            groups[s["group_id"]] = poly
    for gid, pts in holes:
        if gid in groups:
            groups[gid]["holes"].append(pts)
        else:
            problems.append(Problem(str(path), f"hole shape with group_id {gid!r} has no "
                                               "outer shape; skipped"))
    _add(index, key, ann, problems)


def read_colour_table(path: Path, labels: LabelMap, problems: list[Problem]) -> dict[tuple, int]:
    """Lines `R G B Name` -> {(r, g, b): class id}; blank and # lines ignored."""
    table: dict[tuple, int] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(None, 3)
        try:
            rgb = tuple(int(v) for v in parts[:3])
            name = parts[3]
            assert all(0 <= v <= 255 for v in rgb)
        except (ValueError, IndexError, AssertionError):
            problems.append(Problem(f"{path}:{n}", f"not 'R G B Name': {line!r}"))
            continue
        cid = labels(name)
        if cid is None:
            problems.append(Problem(f"{path}:{n}", f"unknown label {name!r}; its pixels are "
                                                   "unlabelled (map it with --label-map)"))
            cid = F.UNLABELLED
        table[rgb] = cid
    return table


def read_colour_mask(path: str, shape: tuple[int, int], table: dict[tuple, int]
                     ) -> tuple[np.ndarray, list[Problem]]:
    """A colour-mask PNG to class ids through the colour table; unknown colours unlabelled."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        return np.full(shape, F.UNLABELLED, np.uint8), [Problem(path, "unreadable PNG")]
    problems = []
    if img.shape[:2] != tuple(shape):
        return (np.full(shape, F.UNLABELLED, np.uint8),
                [Problem(path, f"mask is {img.shape[1]}x{img.shape[0]}, the image "
                               f"{shape[1]}x{shape[0]}; image left unlabelled")])
    code = (img[..., 2].astype(np.int32) << 16) | (img[..., 1].astype(np.int32) << 8) | img[..., 0]
    lut = np.full(1 << 24, 254, np.uint8)  # 254: a colour the table lacks
    for (r, g, b), cid in table.items():
        lut[(r << 16) | (g << 8) | b] = cid
    out = lut[code]
    unknown = out == 254
    if unknown.any():
        colours = np.unique(code[unknown])[:5]
        problems.append(Problem(path, f"{int(unknown.sum())} pixel(s) of colours not in the "
                                      "colour table (" + ", ".join(
                                          f"{c >> 16} {(c >> 8) & 255} {c & 255}" for c in colours)
                                + "); left unlabelled"))
        out[unknown] = F.UNLABELLED
    return out, problems


class ColourImageLabels(ImageLabels):
    def __init__(self, source: str, table: dict):
        super().__init__(source=source, colour_mask=source)
        self.table = table


def load_annotations(sources: list[str | os.PathLike], labels: LabelMap
                     ) -> tuple[dict[ImageKey, ImageLabels], list[Problem]]:
    """Index every annotation under the given files/folders by (scan, camera, position).

    A .json is COCO if it has `images` and `annotations`, labelme if it has `shapes`
    (other JSON is ignored); a .txt is a colour table for the .png masks in its folder tree.
    """
    index: dict[ImageKey, ImageLabels] = {}
    problems: list[Problem] = []
    files: list[Path] = []
    for s in sources:
        s = Path(s)
        if s.is_dir():
            files += sorted(p for p in s.rglob("*") if p.is_file())
        elif s.is_file():
            files.append(s)
        else:
            problems.append(Problem(str(s), "no such annotation file or folder", fatal=True))
    tables = [p for p in files if p.suffix.lower() == ".txt"]
    for p in files:
        if p.suffix.lower() != ".json":
            continue
        try:
            doc = json.loads(p.read_text())
        except (ValueError, UnicodeDecodeError) as e:
            problems.append(Problem(str(p), f"malformed JSON: {e}"))
            continue
        if isinstance(doc, dict) and "images" in doc and "annotations" in doc:
            read_coco(p, labels, index, problems)
        elif isinstance(doc, dict) and "shapes" in doc:
            read_labelme(p, labels, index, problems, doc)
    for t in tables:
        table = read_colour_table(t, labels, problems)
        if not table:
            continue
        for png in sorted(t.parent.rglob("*.png")):
            key = parse_image_name(str(png.relative_to(t.parent)))
            if key is None:
                problems.append(Problem(str(png), "mask name names no scan, camera and "
                                                  "position; skipped"))
                continue
            _add(index, key, ColourImageLabels(str(png), table), problems)
    return index, problems
