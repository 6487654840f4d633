"""Choosing scans: the one `--scans` parser every per-scan command shares."""

from __future__ import annotations

from typing import Sequence

from .errors import VineError


def select_scans(scan_ids: Sequence[str], spec: str | Sequence[str] | None,
                 where: str = "the file") -> list[str]:
    """Scan ids picked by `A:B` (index range, Python slice rules), `ID[,ID...]`, or all for None.

    A selection that picks nothing is an error, not an empty run.
    """
    ids = list(scan_ids)
    if spec is None or (isinstance(spec, str) and not spec.strip()):
        return ids
    if not isinstance(spec, str):
        spec = ",".join(spec)
    if ":" in spec:
        try:
            a, b = (int(x) if x.strip() else None for x in spec.split(":", 1))
        except ValueError:
            raise VineError(f"--scans {spec!r}: expected A:B with integer bounds") from None
        chosen = ids[slice(a, b)]
    else:
        chosen = [s.strip() for s in spec.split(",") if s.strip()]
        missing = [s for s in chosen if s not in ids]
        if missing:
            raise VineError(f"--scans: no scan(s) {', '.join(missing)} in {where}")
    if not chosen:
        raise VineError(f"--scans {spec!r} selects no scans (there are {len(ids)})")
    return chosen


__all__ = ["select_scans"]
