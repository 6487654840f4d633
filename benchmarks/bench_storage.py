"""Storage of images and disparities in HDF5: the candidates of issue 18, side by side, one run.

    .venv/bin/pip install -e '.[bench]'    # hdf5plugin, for the Blosc2/Zstd candidate
    .venv/bin/python benchmarks/bench_storage.py [--dataset S.h5 | --preset small --scans 2]
        [--repeat 3] [--json OUT.json]

For the images and disparities of the given scans (a synthetic set rendered here when no
dataset is given) it writes one HDF5 file per candidate, one image per chunk as the format
does, and measures: bytes (and the ratio to the raw release tree the same scans export to:
PNG images as OpenCV writes them, float32 .npy disparities, `vine data export-raw`), write
speed (MB/s of decoded data), the time to read one whole image back (median over every
image, cold chunk cache), and a random read of 200 images.

Images:   lzf (today), gzip-1, Blosc2/Zstd level 5 with byte-shuffle (hdf5plugin,
          multi-threaded), and the PNG bytes themselves (an opaque uint8 array per image,
          decoded with cv2.imdecode on read: what storing the release's own bytes costs).
Disparity: float32 lzf (today), fixed-point int16 at 1/16 px (OpenCV's matchers' own
          output; invalid = -16, exact for their output) with lzf and with Blosc2/Zstd.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def load(dataset: str, scans: int):
    from vinedata import format as F
    from vinedata.store import VineFile

    images, disps = [], []
    with VineFile(dataset) as vf:
        for sid in vf.scan_ids[:scans]:
            sc = vf.scan(sid)
            for pair in F.PAIRS:
                for side in ("left", "right"):
                    images += list(sc.image(pair, side))
                disps += list(vf.h5[F.disparity_path(sid, pair)][()])
    return images, disps


def raw_tree_bytes(images, disps) -> int:
    import cv2

    total = 0
    for im in images:
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(im[..., ::-1]))
        total += len(buf)
    return total + sum(d.astype(np.float32).nbytes + 128 for d in disps)


def image_codecs():
    import hdf5plugin

    return {
        "lzf (today)": dict(compression="lzf"),
        "gzip-1": dict(compression="gzip", compression_opts=1),
        "blosc2-zstd5+shuffle": dict(**hdf5plugin.Blosc2(cname="zstd", clevel=5,
                                                           filters=hdf5plugin.Blosc2.SHUFFLE)),
    }


def fixed16(d: np.ndarray) -> np.ndarray:
    """Disparity in 1/16 px as int16, invalid (<= 0 or NaN) as -16."""
    ok = np.isfinite(d) & (d > 0)
    return np.where(ok, np.round(d * 16), -16).astype(np.int16)


def bench_images(work: Path, images, name: str, kw: dict | None, repeat: int) -> dict:
    import cv2
    import h5py

    path = work / f"img_{abs(hash(name))}.h5"
    raw = sum(im.nbytes for im in images)
    t0 = time.perf_counter()
    with h5py.File(path, "w") as f:
        for i, im in enumerate(images):
            if kw is None:  # the PNG bytes, opaque
                ok, buf = cv2.imencode(".png", np.ascontiguousarray(im[..., ::-1]))
                f.create_dataset(f"i{i}", data=np.frombuffer(buf.tobytes(), np.uint8))
            else:
                f.create_dataset(f"i{i}", data=im, chunks=im.shape, **kw)
    write_s = time.perf_counter() - t0
    size = path.stat().st_size
    reads = []
    for _ in range(repeat):
        with h5py.File(path, "r", rdcc_nbytes=0) as f:
            for i in range(len(images)):
                t = time.perf_counter()
                a = f[f"i{i}"][()]
                if kw is None:
                    a = cv2.imdecode(a, cv2.IMREAD_COLOR)[..., ::-1]
                reads.append(time.perf_counter() - t)
    with h5py.File(path, "r", rdcc_nbytes=0) as f:
        a = f["i0"][()]
        if kw is None:
            a = cv2.imdecode(a, cv2.IMREAD_COLOR)[..., ::-1]
        assert np.array_equal(a, images[0]), name  # every candidate is lossless
        rng = np.random.default_rng(0)
        t = time.perf_counter()
        for i in rng.integers(0, len(images), 200):
            a = f[f"i{i}"][()]
            if kw is None:
                cv2.imdecode(a, cv2.IMREAD_COLOR)
        rand_ms = (time.perf_counter() - t) / 200 * 1e3
    path.unlink()
    return {"bytes": size, "ratio_to_decoded": size / raw, "write_MBps": raw / write_s / 1e6,
            "read_ms": float(np.median(reads) * 1e3), "random_read_ms": rand_ms}


def bench_disp(work: Path, disps, name: str, kw: dict, fixed: bool) -> dict:
    import h5py

    path = work / f"disp_{abs(hash(name))}.h5"
    t0 = time.perf_counter()
    with h5py.File(path, "w") as f:
        for i, d in enumerate(disps):
            a = fixed16(d) if fixed else d.astype(np.float32)
            f.create_dataset(f"d{i}", data=a, chunks=a.shape, **kw)
    write_s = time.perf_counter() - t0
    size = path.stat().st_size
    with h5py.File(path, "r") as f:
        back = f["d0"][()]
    if fixed:  # lossless for a matcher's 1/16-px output: decoding gives the float map back
        back = np.where(back < 0, np.nan, back / 16.0).astype(np.float32)
    assert np.array_equal(back, disps[0].astype(np.float32), equal_nan=True), name
    path.unlink()
    raw = sum(d.astype(np.float32).nbytes for d in disps)
    return {"bytes": size, "ratio_to_float32": size / raw, "write_MBps": raw / write_s / 1e6}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--scans", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    import hdf5plugin

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        dataset = a.dataset
        if dataset is None:
            from vinedata.synth import synthesize

            dataset = str(work / "s.h5")
            synthesize(dataset, n_scans=a.scans, seed=7, preset=a.preset, workers=2)
        images, disps = load(dataset, a.scans)
        h, w = images[0].shape[:2]
        raw_tree = raw_tree_bytes(images, disps)
        res = {"images": {}, "disparity": {}, "image_size": [w, h], "n_images": len(images),
               "raw_tree_bytes": raw_tree, "hdf5plugin": hdf5plugin.version,
               "threads": os.cpu_count()}
        for name, kw in {**image_codecs(), "png bytes": None}.items():
            res["images"][name] = bench_images(work, images, name, kw, a.repeat)
        blosc = dict(**hdf5plugin.Blosc2(cname="zstd", clevel=5, filters=hdf5plugin.Blosc2.SHUFFLE))
        for name, kw, fixed in (("float32 lzf (today)", dict(compression="lzf"), False),
                                ("int16 1/16 px lzf", dict(compression="lzf"), True),
                                ("int16 1/16 px blosc2-zstd5+shuffle", blosc, True)):
            res["disparity"][name] = bench_disp(work, disps, name, kw, fixed)
    print(f"{len(images)} images {w}x{h} and {len(disps)} disparity maps; raw release tree "
          f"(PNG + float32 .npy) {raw_tree / 1e6:.1f} MB")
    print("| images | MB | × decoded | write MB/s | read one image ms | random read ms |")
    print("| --- | --- | --- | --- | --- | --- |")
    for k, v in res["images"].items():
        print(f"| {k} | {v['bytes'] / 1e6:.1f} | {v['ratio_to_decoded']:.3f} | "
              f"{v['write_MBps']:.0f} | {v['read_ms']:.1f} | {v['random_read_ms']:.1f} |")
    print("| disparity | MB | × float32 | write MB/s |")
    print("| --- | --- | --- | --- |")
    for k, v in res["disparity"].items():
        print(f"| {k} | {v['bytes'] / 1e6:.1f} | {v['ratio_to_float32']:.3f} | {v['write_MBps']:.0f} |")
    best_i = min(res["images"].values(), key=lambda v: v["bytes"])["bytes"]
    best_d = min(res["disparity"].values(), key=lambda v: v["bytes"])["bytes"]
    today = res["images"]["lzf (today)"]["bytes"] + res["disparity"]["float32 lzf (today)"]["bytes"]
    print(f"total vs raw tree: today {today / raw_tree:.2f}×, smallest candidates "
          f"{(best_i + best_d) / raw_tree:.2f}×")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
