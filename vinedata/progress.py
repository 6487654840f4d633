"""The one progress bar of the project (tqdm on stderr), for library and command code alike."""

from __future__ import annotations

import sys
from typing import Iterable

from tqdm import tqdm


def progress(iterable: Iterable | None = None, **kw) -> tqdm:
    """A progress bar on stderr; quiet when stderr is not a terminal unless asked."""
    kw.setdefault("file", sys.stderr)
    kw.setdefault("dynamic_ncols", True)
    kw.setdefault("mininterval", 0.5)
    return tqdm(iterable, **kw)


__all__ = ["progress"]
