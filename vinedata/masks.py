"""The masks file: reading and writing predicted class masks.

A masks file (written by `vine train predict`) is a derived vinedata file with root attr
`kind="masks"` holding `/scans/<id>/masks/<pair>` uint8 (7, H, W) class ids and optionally
`/scans/<id>/probabilities/<pair>` float16 (7, C, H, W) (DESIGN.md, "File formats");
`vinedata.validate` checks one, `vinedata.scores.mask_scores` scores one against labels.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import h5py
import numpy as np

from vinedata import format as F
from vinedata.atomic import sha256_file
from vinedata.errors import FormatError, VineError

KIND = F.KIND_MASKS


# --- masks files --------------------------------------------------------------------------

def open_masks(path: str | os.PathLike) -> h5py.File:
    """Open a masks file for reading (an h5py.File), checking its format and kind."""
    from vinedata.store import open_derived

    return open_derived(path, KIND, "expected a file from 'vine train predict'")


def masks_scan_ids(path: str | os.PathLike) -> list[str]:
    """Scan ids held by a masks file."""
    with open_masks(path) as f:
        return sorted(f[F.SCANS].keys()) if F.SCANS in f else []


def read_masks(path: str | os.PathLike, scan_id: str, pair: str) -> np.ndarray:
    """One pair's predicted class masks (7, H, W) uint8 from a masks file."""
    with open_masks(path) as f:
        p = F.mask_path(scan_id, pair)
        if p not in f:
            raise VineError(f"{path}: no masks for scan {scan_id} pair {pair!r}")
        m = f[p][()]
    if m.ndim != 3 or m.shape[0] != F.N_POSITIONS:
        raise FormatError(f"{path}: scan {scan_id} pair {pair}: masks have shape {m.shape}, "
                          f"expected ({F.N_POSITIONS}, H, W)")
    return m.astype(F.MASK_DTYPE, copy=False)


def read_probabilities(path: str | os.PathLike, scan_id: str, pair: str) -> np.ndarray | None:
    """One pair's class probabilities (7, C, H, W) float16, or None when not stored."""
    with open_masks(path) as f:
        p = F.probabilities_path(scan_id, pair)
        return f[p][()] if p in f else None


class MasksWriter:
    """Write a masks file atomically, one (scan, pair) at a time (for datasets too big to hold).

    with MasksWriter("masks.h5", "dataset.h5", params={...}) as w:
        w.add("scan000", "side", masks_7hw)

    Every mask is checked against its image in the dataset (same scan, pair and size), so a
    masks file always lines up pixel for pixel with the dataset it names.
    """

    def __init__(self, out: str | os.PathLike, dataset_path: str | os.PathLike, params: dict,
                 overwrite: bool = False, created_by: str = "vine train predict"):
        self.out = Path(out)
        self.dataset_path = Path(dataset_path)
        self.params = params
        self.overwrite = overwrite
        self.created_by = created_by
        self._cm = None
        self._f: h5py.File | None = None
        self._ds = None

    def __enter__(self) -> "MasksWriter":
        from vinedata.store import VineFile, atomic_h5, write_root_attrs

        self._ds = VineFile(self.dataset_path)
        digest = sha256_file(self.dataset_path)
        self._cm = atomic_h5(self.out, self.overwrite)
        self._f = self._cm.__enter__()
        write_root_attrs(self._f, source=self._ds.source, params=self.params,
                         created_by=self.created_by,
                         extra={F.A_KIND: KIND, F.A_DATASET: str(self.dataset_path),
                                F.A_DATASET_SHA256: digest})
        return self

    def add(self, scan_id: str, pair: str, masks: np.ndarray,
            probabilities: np.ndarray | None = None) -> None:
        """Check one pair's masks (7, H, W) (and probabilities (7, C, H, W)) and write them."""
        assert self._f is not None and self._ds is not None, "writer is not open"
        if scan_id not in set(self._ds.scan_ids):
            raise VineError(f"masks for scan {scan_id}: no such scan in {self.dataset_path}")
        sc = self._ds.scan(scan_id)
        if pair not in sc.pairs:
            raise VineError(f"masks for scan {scan_id} pair {pair!r}: the dataset has no "
                            f"images for that pair")
        h, w = sc.image_shape(pair)
        m = np.asarray(masks)
        if m.shape != (F.N_POSITIONS, h, w):
            raise VineError(f"masks for scan {scan_id} pair {pair}: shape {m.shape} differs "
                            f"from the images' ({F.N_POSITIONS}, {h}, {w})")
        if m.dtype.kind not in "ui" or (m.size and (int(m.max()) > 255 or int(m.min()) < 0)):
            raise VineError(f"masks for scan {scan_id} pair {pair}: expected class ids 0..255, "
                            f"got dtype {m.dtype}")
        m = m.astype(F.MASK_DTYPE)
        from vinedata.store import ensure_room

        ensure_room(self._f, m.nbytes + (0 if probabilities is None else
                                          np.asarray(probabilities).size * 2))
        self._f.create_dataset(F.mask_path(scan_id, pair), data=m, **F.compressed(m.shape))
        if probabilities is not None:
            pr = np.asarray(probabilities)
            if pr.ndim != 4 or pr.shape[0] != F.N_POSITIONS or pr.shape[2:] != (h, w):
                raise VineError(f"probabilities for scan {scan_id} pair {pair}: shape "
                                f"{pr.shape}, expected ({F.N_POSITIONS}, C, {h}, {w})")
            pr = pr.astype(F.PROBABILITY_DTYPE)
            self._f.create_dataset(F.probabilities_path(scan_id, pair), data=pr,
                                   **F.compressed(pr.shape))

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._ds is not None:
            self._ds.close()
        assert self._cm is not None, "writer is not open"
        cm, self._cm, self._f = self._cm, None, None
        return bool(cm.__exit__(exc_type, exc, tb))


def write_masks_file(out: str | os.PathLike, dataset_path: str | os.PathLike,
                     masks: Mapping[str, Mapping[str, np.ndarray]], params: dict,
                     probabilities: Mapping[str, Mapping[str, np.ndarray]] | None = None,
                     overwrite: bool = False, created_by: str = "vine train predict") -> Path:
    """Write a masks file atomically: masks[scan_id][pair] -> uint8 (7, H, W) class ids."""
    with MasksWriter(out, dataset_path, params, overwrite=overwrite,
                     created_by=created_by) as w:
        for sid in sorted(masks):
            for pair, m in masks[sid].items():
                pr = ((probabilities or {}).get(sid) or {}).get(pair)
                w.add(sid, pair, m, pr)
    return Path(out)


__all__ = ["KIND", "MasksWriter", "masks_scan_ids", "open_masks", "read_masks",
           "read_probabilities", "write_masks_file"]
