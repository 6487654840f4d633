"""Write-to-temp-then-rename, so a crash or a bad run never leaves a half-written file."""

from __future__ import annotations

import contextlib
import errno
import glob
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

from vinedata.errors import VineError


def check_writable(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Refuse an existing output unless overwriting was asked for; the folder must exist."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise VineError(f"{path} exists; pass --overwrite to replace it")
    if path.is_dir():
        raise VineError(f"{path} is a directory, expected a file path")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise VineError(f"output folder {parent} does not exist")
    return path


def check_outputs(paths, overwrite: bool = False) -> list[Path]:
    """The same rule for a command's several outputs (a folder of figures and tables):
    refuse before any work when one of them exists and overwriting was not asked for."""
    paths = [Path(p) for p in paths]
    existing = [p for p in paths if p.exists()]
    if existing and not overwrite:
        more = f" (and {len(existing) - 1} more)" if len(existing) > 1 else ""
        raise VineError(f"{existing[0]} exists{more}; pass --overwrite to replace it")
    for p in paths:
        if p.is_dir():
            raise VineError(f"{p} is a directory, expected a file path")
    return paths


def _remove_orphans(path: Path) -> None:
    """Delete temporaries of `path` left by writers that were killed (SIGKILL, power loss)."""
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.part"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            with contextlib.suppress(OSError):
                tmp.unlink()
        except PermissionError:
            pass  # another user's live process


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it into place only if the block succeeds.

    On any exception (KeyboardInterrupt and a full disk included) the temporary file is
    removed and `path`, if it existed, is untouched. Without `overwrite` the file is
    published with a no-replace link (`_publish`): of two runs writing one path at once,
    the second to finish fails with one line instead of replacing the first's file.
    """
    path = check_writable(path, overwrite)
    _remove_orphans(path)
    # the writer's pid in the name lets a later run tell an orphan from a live writer's file
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".part",
                               dir=path.parent or ".")
    os.close(fd)
    tmp = Path(tmp)
    # mkstemp creates 0600; a finished output should get the usual permissions (umask).
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)
    try:
        yield tmp
        _publish(tmp, path, overwrite)
    except BaseException as e:
        # Emptying before unlinking frees the disk at once: a writer that still holds the
        # file open (HDF5 flushing its cache when its objects are freed) then finds room,
        # instead of printing one "No space left" traceback per cached object.
        published = False
        with contextlib.suppress(OSError):
            published = os.path.samefile(tmp, path)  # linked into place already
        if not published:
            with contextlib.suppress(OSError):
                os.truncate(tmp, 0)
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if isinstance(e, OSError) and (e.errno == errno.ENOSPC or "No space left" in str(e)):
            raise VineError(f"{path}: write failed (no space left on device); any existing "
                            "file is unchanged") from None
        raise


class OutputAppeared(VineError):
    """The output path was created by someone else while this run was writing it."""


def _publish(tmp: Path, path: Path, overwrite: bool) -> None:
    """Move the finished temporary onto `path`; replace an existing file only if `overwrite`.

    The check before the work cannot see a second writer that started at the same time,
    so without `overwrite` the move is a hard link, which fails when `path` exists (the
    no-replace rename POSIX offers portably), then the temporary's name is dropped.
    """
    if overwrite:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise OutputAppeared(f"{path} appeared while this run was writing it (another run "
                             "writing the same file?); it was left as it is, this run's output "
                             "discarded: pass --overwrite to replace it") from None
    except OSError as e:
        if e.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK):
            raise
        # a filesystem without hard links: the best it allows is a check just before
        if path.exists():
            raise OutputAppeared(f"{path} appeared while this run was writing it; it was "
                                 "left as it is: pass --overwrite to replace it") from None
        os.replace(tmp, path)
        return
    tmp.unlink()


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in chunks (derived files record their source's checksum)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()
