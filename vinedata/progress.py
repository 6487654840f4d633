"""The one progress bar of the project (tqdm on stderr), for library and command code alike."""

from __future__ import annotations

import os
import sys
from typing import Iterable

from tqdm import tqdm

# VINE_PROGRESS=1 shows bars even when stderr is not a terminal (a CI log that wants them);
# VINE_PROGRESS=0 hides them on a terminal too.
ENV = "VINE_PROGRESS"


def _wanted(file) -> bool:
    v = os.environ.get(ENV, "").strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    try:
        return bool(file.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed file
        return False


def progress(iterable: Iterable | None = None, **kw) -> tqdm:
    """A progress bar on stderr; quiet when stderr is not a terminal unless asked
    (env VINE_PROGRESS=1), so `2> log` gets the notes and errors, not carriage-return lines.

    `disable=True` from the caller (a library call with progress=False) always wins.
    """
    kw.setdefault("file", sys.stderr)
    kw.setdefault("dynamic_ncols", True)
    kw.setdefault("mininterval", 0.5)
    kw["disable"] = bool(kw.get("disable")) or not _wanted(kw["file"])
    return tqdm(iterable, **kw)


__all__ = ["ENV", "progress"]
