"""Provenance: every derived file records the dataset it came from (path and sha256), and
this one check refuses a pairing of files made from different datasets.

Scan ids alone cannot tell: every synthetic set and every conversion names its scans
`scan000`, `scan001`, ..., so masks, clouds, skeletons or exports of another dataset would
otherwise be combined silently with the wrong images, labels and pruning weights.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py

from . import format as F
from .errors import FormatError, VineError

# how each derived kind says where it came from, for the error line
_MADE = {F.KIND_MASKS: "masks were predicted for", F.KIND_CLOUDS: "clouds were built from",
         F.KIND_SKELETONS: "skeletons were computed from",
         F.KIND_PRUNING_WEIGHT: "the export was made from"}


def recorded_dataset(path: str | os.PathLike) -> tuple[str, str, str]:
    """(kind, dataset path, dataset sha256) a derived file records ('' where absent)."""
    try:
        with h5py.File(path, "r") as f:
            a = f.attrs
            return (str(a.get(F.A_KIND, "")), str(a.get(F.A_DATASET, "")),
                    str(a.get(F.A_DATASET_SHA256, "")))
    except FileNotFoundError:
        raise VineError(f"{path}: no such file") from None
    except OSError as e:
        raise FormatError(f"{path}: not a readable HDF5 file ({e})") from None


def check_derived_of(derived: str | os.PathLike, dataset: str | os.PathLike,
                     dataset_sha256: str | None = None) -> None:
    """Refuse `derived` (masks, clouds, skeletons, export) made from another dataset.

    The dataset is hashed only when its recorded path is not the one given (or use
    `dataset_sha256` when the caller has it already): the common case costs nothing.
    """
    kind, src, digest = recorded_dataset(derived)
    if not digest:
        return  # files of tools that record no provenance cannot be checked
    same_path = bool(src) and Path(src).resolve() == Path(dataset).resolve()
    if dataset_sha256 is None:
        if same_path:
            return
        from .atomic import sha256_file

        dataset_sha256 = sha256_file(dataset)
    if dataset_sha256 != digest:
        made = _MADE.get(kind, f"{kind or 'this file'} was made from")
        raise VineError(f"{derived}: {made} a different dataset ({src or '?'}), not {dataset}")


__all__ = ["check_derived_of", "recorded_dataset"]
