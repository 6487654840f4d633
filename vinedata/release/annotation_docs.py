"""Annotation documents as the release's tools write them, for export-raw: CVAT's COCO
export, labelme JSON, colour-mask PNGs with their colour table.

The names are the release's own (vine, trunk), so an export-raw -> convert round trip
exercises the converter's label-name mapping (`annotations.LabelMap`).
"""

from __future__ import annotations

import numpy as np

from vinedata import format as F
from vinedata.labels import fill_polygon
from vinedata.release.rle import encode_rle

# Leaf's colour is the one the release documents.
RELEASE_NAMES = {F.BACKGROUND: "Background", F.CANE: "Vine", F.CORDON: "Trunk",
                 F.POST: "Post", F.LEAF: "Leaf", F.SIGN: "Sign", F.UNLABELLED: "Unlabelled"}
RELEASE_COLOURS = {F.BACKGROUND: (0, 0, 0), F.CANE: (230, 25, 75), F.CORDON: (128, 64, 0),
                   F.POST: (70, 130, 180), F.LEAF: (147, 203, 131), F.SIGN: (255, 225, 25),
                   F.UNLABELLED: (255, 255, 255)}


def coco_document(images: list[tuple[str, tuple[int, int], list[dict]]]) -> dict:
    """A CVAT-style COCO document of (file name, (H, W), polygons) per image; polygons
    with holes become RLE masks (COCO polygons cannot hold holes)."""
    doc = {"info": {"description": "written by vine data export-raw"}, "licenses": [],
           "categories": [{"id": cid, "name": RELEASE_NAMES[cid], "supercategory": ""}
                          for cid in range(1, len(F.CLASSES))],
           "images": [], "annotations": []}
    aid = 1
    for iid, (name, (h, w), polys) in enumerate(images, 1):
        doc["images"].append({"id": iid, "file_name": name, "height": h, "width": w})
        for p in polys:
            cid = F.CLASS_ID[p["label"]]
            if p.get("holes"):
                seg: dict | list = encode_rle(fill_polygon(p["points"], (h, w), p["holes"]))
            else:
                seg = [np.asarray(p["points"], float).ravel().tolist()]
            doc["annotations"].append({"id": aid, "image_id": iid, "category_id": cid,
                                       "segmentation": seg, "iscrowd": int(isinstance(seg, dict)),
                                       "area": 0, "bbox": []})
            aid += 1
    return doc


def labelme_document(image_name: str, shape: tuple[int, int], polys: list[dict]) -> dict:
    """A labelme JSON; each hole is a shape flagged `hole` with its outer shape's group_id."""
    shapes = []
    for g, p in enumerate(polys, 1):
        shapes.append({"label": RELEASE_NAMES[F.CLASS_ID[p["label"]]],
                       "points": np.asarray(p["points"], float).tolist(),
                       "group_id": g, "shape_type": "polygon", "flags": {}})
        for hole in p.get("holes") or []:
            shapes.append({"label": RELEASE_NAMES[F.CLASS_ID[p["label"]]],
                           "points": np.asarray(hole, float).tolist(), "group_id": g,
                           "shape_type": "polygon", "flags": {"hole": True}})
    return {"version": "5.2.1", "flags": {}, "shapes": shapes, "imagePath": image_name,
            "imageData": None, "imageHeight": int(shape[0]), "imageWidth": int(shape[1])}


def colour_table_text() -> str:
    """The colour table of colour-mask PNGs: lines `R G B Name`."""
    return "".join(f"{r} {g} {b} {RELEASE_NAMES[cid]}\n"
                   for cid, (r, g, b) in RELEASE_COLOURS.items())


def colour_mask_bgr(mask: np.ndarray) -> np.ndarray:
    """A class mask painted with RELEASE_COLOURS, in OpenCV's BGR order for imwrite."""
    lut = np.zeros((256, 3), np.uint8)
    for cid, (r, g, b) in RELEASE_COLOURS.items():
        lut[cid] = (b, g, r)
    return lut[mask]


__all__ = ["RELEASE_NAMES", "RELEASE_COLOURS", "coco_document", "labelme_document",
           "colour_table_text", "colour_mask_bgr"]
