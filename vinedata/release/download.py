"""`vine data download`: fetch the real release over HTTP(S), resumably, with checksums.

Standard library only (urllib). Each file is fetched into `NAME.part`; after a dropped
connection the next attempt asks for the rest with a Range request (a server that
ignores Range starts the file over). Attempts are retried with exponential backoff. A
finished file is checked against its sha256 (from `--sha256` or a manifest in
`sha256sum` format: `<hex>  <relative path>` per line); a file that fails the check is
fetched again, and on a rerun files that pass are not fetched at all. A file that never
passes (or arrives twice with the same wrong checksum: then the checksum is what is wrong)
is deleted, whether its checksum came from a manifest or from `--sha256`, and the error
names the checksum that was expected and where it came from. Archives (.zip,
.tar, .tar.gz, .tgz, .tar.bz2, .tar.xz) are extracted into a folder named after them.

The release's address is not known to this code: it is linked from the lab's page
https://labs.ri.cmu.edu/aiira/resources/ ("Stereo Data for 144 Winter Grapevines").
"""

from __future__ import annotations

import contextlib
import http.client
import json
import os
import re
import shutil
import tarfile
import time
import urllib.error
import urllib.parse
import urllib.request
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from vinedata.atomic import sha256_file
from vinedata.errors import VineError

LAB_PAGE = "https://labs.ri.cmu.edu/aiira/resources/"
STATE_FILE = ".vine-download.json"
ARCHIVE_SUFFIXES = (".tar.gz", ".tgz", ".tar.bz2", ".tbz2", ".tar.xz", ".txz", ".tar", ".zip")


class _Incomplete(Exception):
    """The server closed the connection before the whole file arrived."""


@dataclass
class Entry:
    name: str  # relative path under DEST
    url: str
    sha256: str | None
    sha256_from: str = "the manifest's"  # where the checksum came from, for the error line


@dataclass
class DownloadResult:
    dest: Path
    fetched: list[str] = field(default_factory=list)  # files transferred (in part or whole)
    verified: list[str] = field(default_factory=list)  # already present and correct
    refetched: list[str] = field(default_factory=list)  # failed the checksum, fetched again
    resumed: list[str] = field(default_factory=list)  # continued with a Range request
    extracted: list[str] = field(default_factory=list)
    unverified: list[str] = field(default_factory=list)  # no checksum known
    bytes: int = 0


def _safe_name(name: str, where: str) -> str:
    p = PurePosixPath(name)
    if p.is_absolute() or ".." in p.parts or not p.parts:
        raise VineError(f"{where}: unsafe file name {name!r}")
    return p.as_posix()


def parse_manifest(text: str, base_url: str, where: str) -> list[Entry]:
    """`sha256sum` lines (`<64 hex>  <name>`, `*` binary marker allowed) to entries."""
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        m = re.match(r"^([0-9a-fA-F]{64})\s+\*?(.+)$", line)
        if not m:
            raise VineError(f"{where}:{n}: not '<sha256>  <file>': {line[:60]!r}")
        name = _safe_name(m[2].strip(), f"{where}:{n}")
        out.append(Entry(name, urllib.parse.urljoin(base_url, urllib.parse.quote(name)),
                         m[1].lower()))
    if not out:
        raise VineError(f"{where}: manifest lists no files")
    return out


def _host(url: str) -> str:
    return urllib.parse.urlsplit(url).netloc or url


def _offline_error(url: str, err: BaseException) -> VineError:
    reason = getattr(err, "reason", err)
    return VineError(f"cannot reach {_host(url)} ({reason}); are you offline? The dataset is "
                     f"linked from {LAB_PAGE}")


def _read_text(url_or_path: str, timeout_s: float, retries: int, backoff_s: float) -> str:
    if not re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*://", url_or_path):
        p = Path(url_or_path)
        if not p.is_file():
            raise VineError(f"{p}: no such manifest file")
        return p.read_text()
    last: BaseException | None = None
    for attempt in range(retries + 1):
        try:
            with urllib.request.urlopen(_request(url_or_path), timeout=timeout_s) as r:
                return r.read().decode("utf-8")
        except urllib.error.HTTPError as e:
            if e.code < 500 and e.code not in (408, 429):
                raise VineError(f"{url_or_path}: HTTP {e.code} {e.reason}") from None
            last = e
        except (urllib.error.URLError, OSError, http.client.HTTPException) as e:
            last = e
        if attempt < retries:
            time.sleep(backoff_s * 2 ** attempt)
    raise _offline_error(url_or_path, last)  # type: ignore[arg-type]


def _request(url: str, start: int = 0) -> urllib.request.Request:
    headers = {"User-Agent": "vineskel-download/1"}
    if start:
        headers["Range"] = f"bytes={start}-"
    return urllib.request.Request(url, headers=headers)


def fetch(url: str, part: Path, *, retries: int = 5, backoff_s: float = 1.0,
          timeout_s: float = 30.0, progress: bool = True, chunk: int = 1 << 16,
          desc: str = "") -> tuple[int, bool]:
    """Fetch `url` into `part`, resuming what is there; (bytes transferred, resumed?)."""
    from vinedata.progress import progress as bar

    moved, resumed = 0, False
    last: BaseException | None = None
    for attempt in range(retries + 1):
        have = part.stat().st_size if part.exists() else 0
        try:
            with urllib.request.urlopen(_request(url, have), timeout=timeout_s) as resp:
                total = None
                if have and resp.status == 206:
                    m = re.match(r"bytes (\d+)-(\d+)/(\d+|\*)", resp.headers.get("Content-Range", ""))
                    if not m or int(m[1]) != have:
                        part.unlink()  # a range we did not ask for: start over, next attempt
                        raise _Incomplete(f"server sent range {resp.headers.get('Content-Range')!r}"
                                          f" for bytes={have}-")
                    else:
                        mode, resumed = "ab", True
                        total = int(m[3]) if m[3] != "*" else None
                else:
                    have, mode = 0, "wb"
                length = resp.headers.get("Content-Length")
                if total is None and length is not None and resp.status != 206:
                    total = int(length)
                with open(part, mode) as fh, bar(total=total, initial=have, unit="B",
                                                 unit_scale=True, desc=desc or part.name,
                                                 disable=not progress, leave=False) as pb:
                    while True:
                        block = resp.read(chunk)
                        if not block:
                            break
                        fh.write(block)
                        moved += len(block)
                        pb.update(len(block))
                if total is not None and part.stat().st_size < total:
                    raise _Incomplete(f"{part.stat().st_size} of {total} bytes")
            return moved, resumed
        except urllib.error.HTTPError as e:
            if e.code == 416 and have:
                return moved, resumed  # nothing left to send: the part is complete
            if e.code < 500 and e.code not in (408, 429):
                raise VineError(f"{url}: HTTP {e.code} {e.reason}") from None
            last = e
        except (urllib.error.URLError, OSError, http.client.HTTPException, _Incomplete) as e:
            # dropped connections surface as IncompleteRead, ConnectionResetError or a short body
            last = e
        if attempt < retries:
            time.sleep(backoff_s * 2 ** attempt)
    if isinstance(last, urllib.error.URLError) and not isinstance(last, urllib.error.HTTPError):
        raise _offline_error(url, last)
    raise VineError(f"{url}: download failed after {retries + 1} attempt(s): {last}")


def archive_folder(name: str) -> str | None:
    """The folder an archive is extracted into ('data.tar.gz' -> 'data'); None if no archive."""
    low = name.lower()
    for s in ARCHIVE_SUFFIXES:
        if low.endswith(s):
            return name[: -len(s)]
    return None


def extract(archive: Path, target: Path) -> None:
    """Extract a zip or tar archive into `target` (built beside it, renamed into place)."""
    tmp = target.with_name(f".{target.name}.extracting")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        if archive.name.lower().endswith(".zip"):
            with zipfile.ZipFile(archive) as z:
                root = tmp.resolve()
                for info in z.infolist():
                    dest = (tmp / info.filename).resolve()
                    if root not in dest.parents and dest != root:
                        raise VineError(f"{archive}: member {info.filename!r} escapes the folder")
                z.extractall(tmp)
        else:
            with tarfile.open(archive) as t:
                if hasattr(tarfile, "data_filter"):
                    t.extractall(tmp, filter="data")  # refuses links and paths outside
                else:
                    root = tmp.resolve()
                    for m in t.getmembers():
                        dest = (tmp / m.name).resolve()
                        if (root not in dest.parents and dest != root) or m.issym() or m.islnk():
                            raise VineError(f"{archive}: member {m.name!r} is unsafe")
                    t.extractall(tmp)
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except (zipfile.BadZipFile, tarfile.TarError, EOFError) as e:
        raise VineError(f"{archive}: cannot extract ({e})") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _load_state(dest: Path) -> dict:
    p = dest / STATE_FILE
    with contextlib.suppress(OSError, ValueError):
        return json.loads(p.read_text())
    return {}


def _save_state(dest: Path, state: dict) -> None:
    tmp = dest / (STATE_FILE + ".tmp")
    tmp.write_text(json.dumps(state, indent=1, sort_keys=True))
    os.replace(tmp, dest / STATE_FILE)


def download(dest: str | os.PathLike, url: str | None = None, *, manifest: str | None = None,
             sha256: str | None = None, retries: int = 5, backoff_s: float = 1.0,
             timeout_s: float = 30.0, extract_archives: bool = True,
             progress: bool = True) -> DownloadResult:
    """Fetch the files of `url` (one file) or of a manifest into `dest`, verify, extract.

    With a manifest, `url` (if given) is the base its names are relative to; otherwise
    they are relative to the manifest's own URL.
    """
    if not url and not manifest:
        raise VineError("no --url given: the release's address is not built in (these tools "
                        f"cannot check it); open {LAB_PAGE}, find 'Stereo Data for 144 Winter "
                        "Grapevines' and pass its link with --url (and --sha256 or --manifest)")
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    if manifest:
        base = url or manifest
        if "://" not in base:
            raise VineError("a local --manifest needs --url, the address its files are under")
        entries = parse_manifest(_read_text(manifest, timeout_s, retries, backoff_s),
                                 base if base.endswith("/") else base.rsplit("/", 1)[0] + "/",
                                 manifest)
    else:
        name = PurePosixPath(urllib.parse.unquote(urllib.parse.urlsplit(url).path)).name
        if not name:
            raise VineError(f"{url}: names no file")
        if sha256 is not None and not re.fullmatch(r"[0-9a-fA-F]{64}", sha256):
            raise VineError(f"--sha256 {sha256!r}: expected 64 hex digits")
        entries = [Entry(_safe_name(name, url), url, sha256.lower() if sha256 else None,
                         "the --sha256 given,")]
    state = _load_state(dest)
    res = DownloadResult(dest=dest)
    for e in entries:
        path = dest / e.name
        path.parent.mkdir(parents=True, exist_ok=True)
        part = path.with_name(path.name + ".part")
        known = e.sha256 or state.get("files", {}).get(e.name)
        if path.exists():
            if known and sha256_file(path) == known:
                res.verified.append(e.name)
                continue
            path.unlink()  # damaged or unverifiable: fetch again
            res.refetched.append(e.name)
        seen: set[str] = set()
        for attempt in range(retries + 1):
            moved, resumed = fetch(e.url, part, retries=retries, backoff_s=backoff_s,
                                   timeout_s=timeout_s, progress=progress, desc=e.name)
            res.bytes += moved
            if resumed and e.name not in res.resumed:
                res.resumed.append(e.name)
            digest = sha256_file(part)
            if e.sha256 is None or digest == e.sha256:
                break
            part.unlink()  # a corrupted transfer: the whole file again
            if e.name not in res.refetched:
                res.refetched.append(e.name)
            if digest in seen:
                # the same bytes twice: the transfer is fine, the expected checksum is not
                raise VineError(f"{e.url}: sha256 {digest} does not match {e.sha256_from} "
                                f"{e.sha256}; the same bytes arrived twice, so check that "
                                "checksum (the fetched file was deleted)")
            seen.add(digest)
            if attempt == retries:
                raise VineError(f"{e.url}: sha256 {digest} does not match {e.sha256_from} "
                                f"{e.sha256} after {retries + 1} attempt(s) (the fetched "
                                "file was deleted)")
            time.sleep(backoff_s * 2 ** attempt)
        os.replace(part, path)
        res.fetched.append(e.name)
        if e.sha256 is None:
            res.unverified.append(e.name)
        state.setdefault("files", {})[e.name] = digest
        state.setdefault("extracted", {}).pop(e.name, None)
        _save_state(dest, state)
    if extract_archives:
        for e in entries:
            folder = archive_folder(e.name)
            if folder is None:
                continue
            target = dest / folder
            digest = state.get("files", {}).get(e.name)
            if state.get("extracted", {}).get(e.name) == digest and target.is_dir():
                continue
            extract(dest / e.name, target)
            state.setdefault("extracted", {})[e.name] = digest
            _save_state(dest, state)
            res.extracted.append(folder)
    return res


def write_manifest(folder: str | os.PathLike, names: list[str]) -> str:
    """`sha256sum`-format text for files under `folder` (for publishing a mirror)."""
    folder = Path(folder)
    return "".join(f"{sha256_file(folder / n)}  {n}\n" for n in names)

