"""`vine data download` against a local HTTP server on loopback serving fixture archives.

The server supports Range requests and misbehaves on purpose: it drops the connection
half-way through one file once, and serves one file with a flipped byte once.
"""

from __future__ import annotations

import hashlib
import io
import os
import socket
import subprocess
import sys
import tarfile
import threading
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

from vinedata.release.download import download, parse_manifest
from vinedata.errors import VineError


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _fixture_tree(root: Path) -> dict[str, bytes]:
    """A small raw-layout-like tree of incompressible files (so archives stay large)."""
    rng = np.random.default_rng(3)
    files = {
        "2021-12-01-15-50-59/stage1_extraction/000/rectified_cam0_images/0.png":
            rng.bytes(180_000),
        "2021-12-01-15-50-59/stage1_extraction/000/disparities_cams01/0.npy": rng.bytes(120_000),
        "pruning.csv": b"Vine,Pruning Weight (lb)\nV001,1.25\n",
    }
    for name, data in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_bytes(data)
    return files


def _tar_gz(src: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as t:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                t.add(p, arcname=p.relative_to(src).as_posix())
    return buf.getvalue()


def _zip(src: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(src).as_posix())
    return buf.getvalue()


class _Server:
    """ThreadingHTTPServer on 127.0.0.1 with Range support and one-shot faults."""

    def __init__(self, files: dict[str, bytes]):
        self.files = files
        self.drop_once: set[str] = set()
        self.corrupt_once: set[str] = set()
        self.ignore_range = False  # like a server without Range support
        self.log: list[tuple[str, str | None]] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):  # keep pytest output clean
                pass

            def finish(self):
                try:
                    super().finish()
                except OSError:
                    pass  # the socket we shut down on purpose

            def do_GET(self):
                name = self.path.lstrip("/")
                rng = self.headers.get("Range")
                server.log.append((name, rng))
                data = server.files.get(name)
                if server.ignore_range:
                    rng = None
                if data is None:
                    self.send_error(404)
                    return
                start = int(rng.split("=")[1].split("-")[0]) if rng else 0
                if start >= len(data) and rng:
                    self.send_response(416)
                    self.send_header("Content-Range", f"bytes */{len(data)}")
                    self.end_headers()
                    return
                body = data[start:]
                if name in server.corrupt_once and not rng:
                    server.corrupt_once.discard(name)
                    b = bytearray(body)
                    b[len(b) // 3] ^= 0xFF
                    body = bytes(b)
                self.send_response(206 if rng else 200)
                if rng:
                    self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                if name in server.drop_once:
                    server.drop_once.discard(name)
                    self.wfile.write(body[: len(body) // 2])
                    self.wfile.flush()
                    self.connection.shutdown(socket.SHUT_RDWR)
                    self.close_connection = True
                    return
                self.wfile.write(body)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture()
def release(tmp_path):
    """The source tree, its two archives and a sha256 manifest, as served files."""
    src = tmp_path / "src"
    _fixture_tree(src)
    tgz, zp = _tar_gz(src), _zip(src)
    files = {"vine-stereo.tar.gz": tgz, "vine-stereo-copy.zip": zp}
    files["SHA256SUMS"] = "".join(f"{hashlib.sha256(d).hexdigest()}  {n}\n"
                                  for n, d in files.items()).encode()
    return src, files


def test_resume_after_drop_and_refetch_after_corruption(release, tmp_path):
    src, files = release
    with _Server(files) as srv:
        srv.drop_once.add("vine-stereo.tar.gz")
        srv.corrupt_once.add("vine-stereo-copy.zip")
        dest = tmp_path / "dest"
        res = download(dest, manifest=srv.url + "SHA256SUMS", retries=3, backoff_s=0.0,
                       progress=False)
        tar_requests = [r for n, r in srv.log if n == "vine-stereo.tar.gz"]
        zip_requests = [r for n, r in srv.log if n == "vine-stereo-copy.zip"]
        # the dropped file was continued from where it broke, not started over
        assert len(tar_requests) == 2 and tar_requests[0] is None
        half = len(files["vine-stereo.tar.gz"]) // 2
        assert tar_requests[1] == f"bytes={half}-"
        assert res.resumed == ["vine-stereo.tar.gz"]
        # the corrupted one was detected by its checksum and fetched whole again
        assert zip_requests == [None, None]
        assert res.refetched == ["vine-stereo-copy.zip"]
        for name in ("vine-stereo.tar.gz", "vine-stereo-copy.zip"):
            assert (dest / name).read_bytes() == files[name]
        # the final trees are identical to the source tree
        assert _tree(dest / "vine-stereo") == _tree(src)
        assert _tree(dest / "vine-stereo-copy") == _tree(src)
        assert sorted(res.extracted) == ["vine-stereo", "vine-stereo-copy"]
        assert not list(dest.rglob("*.part"))

        # a rerun verifies what is there and fetches nothing but the manifest
        n_before = len(srv.log)
        again = download(dest, manifest=srv.url + "SHA256SUMS", retries=0, progress=False)
        assert [n for n, _ in srv.log[n_before:]] == ["SHA256SUMS"]
        assert sorted(again.verified) == ["vine-stereo-copy.zip", "vine-stereo.tar.gz"]
        assert again.fetched == [] and again.extracted == []

        # a file damaged on disk is the only one fetched again
        p = dest / "vine-stereo-copy.zip"
        p.write_bytes(p.read_bytes()[:-10])
        n_before = len(srv.log)
        third = download(dest, manifest=srv.url + "SHA256SUMS", retries=0, progress=False)
        assert [n for n, _ in srv.log[n_before:]] == ["SHA256SUMS", "vine-stereo-copy.zip"]
        assert third.refetched == ["vine-stereo-copy.zip"]
        assert _tree(dest / "vine-stereo-copy") == _tree(src)


def test_single_url_with_sha256_and_partial_file_resume(release, tmp_path):
    src, files = release
    data = files["vine-stereo.tar.gz"]
    with _Server(files) as srv:
        dest = tmp_path / "d"
        dest.mkdir()
        # an earlier run left a partial file behind
        (dest / "vine-stereo.tar.gz.part").write_bytes(data[:1000])
        res = download(dest, srv.url + "vine-stereo.tar.gz",
                       sha256=hashlib.sha256(data).hexdigest(), retries=0, progress=False)
        assert srv.log == [("vine-stereo.tar.gz", "bytes=1000-")]
        assert res.resumed == ["vine-stereo.tar.gz"] and res.bytes == len(data) - 1000
        assert _tree(dest / "vine-stereo") == _tree(src)


def test_server_without_range_support_restarts_the_file(release, tmp_path):
    src, files = release
    data = files["vine-stereo-copy.zip"]
    with _Server(files) as srv:
        srv.ignore_range = True
        dest = tmp_path / "d"
        dest.mkdir()
        (dest / "vine-stereo-copy.zip.part").write_bytes(b"stale bytes from elsewhere")
        res = download(dest, srv.url + "vine-stereo-copy.zip",
                       sha256=hashlib.sha256(data).hexdigest(), retries=0, progress=False)
        assert srv.log == [("vine-stereo-copy.zip", "bytes=26-")]  # asked, got 200
        assert res.resumed == [] and (dest / "vine-stereo-copy.zip").read_bytes() == data
        assert _tree(dest / "vine-stereo-copy") == _tree(src)


def test_checksum_never_matches_is_one_clear_error(release, tmp_path):
    _, files = release
    with _Server(files) as srv:
        with pytest.raises(VineError, match="does not match"):
            download(tmp_path / "d", srv.url + "vine-stereo.tar.gz", sha256="0" * 64,
                     retries=1, backoff_s=0.0, progress=False)
        assert not (tmp_path / "d" / "vine-stereo.tar.gz").exists()
        with pytest.raises(VineError, match="HTTP 404"):
            download(tmp_path / "d", srv.url + "missing.zip", retries=0, progress=False)


def test_offline_and_missing_url_fail_with_one_line(tmp_path):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(VineError, match=r"cannot reach 127\.0\.0\.1.*offline"):
        download(tmp_path / "d", f"http://127.0.0.1:{port}/x.tar.gz", retries=1, backoff_s=0.0,
                 progress=False)
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-m", "vine", "data", "download", str(tmp_path / "e")],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "labs.ri.cmu.edu/aiira/resources" in lines[0]


def test_manifest_parsing_rejects_unsafe_names():
    good = parse_manifest("a" * 64 + "  dir/x.zip\n# comment\n" + "b" * 64 + " *y.tar\n",
                          "http://h/base/", "m")
    assert [(e.name, e.url) for e in good] == [("dir/x.zip", "http://h/base/dir/x.zip"),
                                               ("y.tar", "http://h/base/y.tar")]
    with pytest.raises(VineError, match="unsafe"):
        parse_manifest("a" * 64 + "  ../etc/passwd\n", "http://h/", "m")
    with pytest.raises(VineError, match="m:1"):
        parse_manifest("nothex  x.zip\n", "http://h/", "m")


def test_wrong_sha256_given_is_named_and_the_same_bytes_twice_stop_the_retries(release, tmp_path):
    _, files = release
    wrong = "0" * 64
    with _Server(files) as srv:
        with pytest.raises(VineError) as e:
            download(tmp_path / "d", srv.url + "vine-stereo.tar.gz", sha256=wrong, retries=5,
                     backoff_s=0.0, progress=False)
        msg = str(e.value)
        assert f"does not match the --sha256 given, {wrong}" in msg and "manifest" not in msg
        assert "the same bytes arrived twice" in msg and "deleted" in msg
        assert hashlib.sha256(files["vine-stereo.tar.gz"]).hexdigest() in msg
        # a checksum that is simply wrong costs two transfers, not retries + 1
        assert [n for n, _ in srv.log] == ["vine-stereo.tar.gz"] * 2
        # the documented rule for a file that never passes: deleted, as for a manifest's
        assert not list((tmp_path / "d").glob("vine-stereo.tar.gz*"))
        bad = tmp_path / "SHA256SUMS"
        bad.write_text(f"{wrong}  vine-stereo-copy.zip\n")
        with pytest.raises(VineError, match=f"does not match the manifest's {wrong}"):
            download(tmp_path / "m", srv.url, manifest=str(bad), retries=1, backoff_s=0.0,
                     progress=False)
        assert not list((tmp_path / "m").glob("vine-stereo-copy.zip*"))


def test_download_json_is_one_document_with_paths_as_strings(release, tmp_path):
    import json

    _, files = release
    data = files["vine-stereo.tar.gz"]
    with _Server(files) as srv:
        r = subprocess.run([sys.executable, "-m", "vine", "data", "download", str(tmp_path / "d"),
                            "--url", srv.url + "vine-stereo.tar.gz",
                            "--sha256", hashlib.sha256(data).hexdigest(), "--json"],
                           capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["dest"] == str(tmp_path / "d") and doc["fetched"] == ["vine-stereo.tar.gz"]
    assert doc["extracted"] == ["vine-stereo"] and doc["bytes"] == len(data)
