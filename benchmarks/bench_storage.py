"""Storage of images and disparities in HDF5: the candidates of issue 18, side by side, one run,
then the format's choice (version 3) against version 2's lzf on whole dataset files.

    .venv/bin/python benchmarks/bench_storage.py [--dataset S.h5 | --preset small --scans 2]
        [--repeat 3] [--full FULL.h5] [--loader-batches 40] [--json OUT.json]

For the images and disparities of the given scans (a synthetic set rendered here when no
dataset is given) it writes one HDF5 file per candidate, one image per chunk as the format
does, and measures: bytes (and the ratio to the raw release tree the same scans export to:
PNG images as OpenCV writes them, float32 .npy disparities, `vine data export-raw`), write
speed (MB/s of decoded data), the time to read one whole image back (median over every
image, cold chunk cache), and a random read of 200 images.

Images:   lzf (version 2), gzip-1, Blosc2/Zstd level 5 with byte-shuffle and level 1
          (hdf5plugin), plain Zstd-1 and Zstd-5 (version 3 "pixels"), and the PNG bytes themselves (an opaque uint8 array per image,
          decoded with cv2.imdecode on read: what storing the release's own bytes costs).
Disparity: float32 lzf (version 2), fixed-point int16 at 1/16 px (OpenCV's matchers' own
          output; invalid = -16, exact for their output) with lzf and with Blosc2/Zstd, and
          float32 with Blosc2/Zstd-1 + shuffle (exact for any disparity: the format's choice).

Whole files: the synthetic dataset rewritten three ways, MB per scan: version 2 (every
array lzf), version 3 as `vine data synth` writes it (images "pixels"), and version 3 as
`vine data convert` writes it (images "png"); for each the training DataLoader's
throughput (VineDataModule, 256 px crops, geometric augmentation, rare crops 0.5, 2
workers, the same batches), without and with its decoded-image cache (cache_mb). `--full` adds the time to read one full-resolution image in
each encoding (median over its 28 images, cold chunk cache).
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

    from vinedata import codecs

    return {
        "lzf (version 2)": dict(compression="lzf"),
        "gzip-1": dict(compression="gzip", compression_opts=1),
        "blosc2-zstd5+shuffle": dict(**hdf5plugin.Blosc2(cname="zstd", clevel=5,
                                                           filters=hdf5plugin.Blosc2.SHUFFLE)),
        "blosc2-zstd1": dict(**hdf5plugin.Blosc2(cname="zstd", clevel=1,
                                                  filters=hdf5plugin.Blosc2.NOFILTER)),
        "zstd-1": codecs.pixel_codec(1),
        "zstd-5 (version 3 pixels)": codecs.pixel_codec(),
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


def VineFileIds(dataset: str) -> list[str]:
    from vinedata.store import VineFile

    with VineFile(dataset) as vf:
        return vf.scan_ids


def rewrite(dataset: str, out: Path, mode: str, n_scans: int) -> None:
    """The dataset's first scans written again: mode v2 (every array lzf, images decoded:
    what version 2 wrote, the version attribute aside), pixels or png (version 3)."""
    import h5py

    from vinedata import codecs
    from vinedata import format as F
    from vinedata.store import VineFile, write_images

    with VineFile(dataset) as vf, h5py.File(out, "w") as o:
        for k, v in vf.h5.attrs.items():
            o.attrs[k] = v
        for sid in vf.scan_ids[:n_scans]:
            sc = vf.scan(sid)

            def copy(name, obj):
                dst = f"{F.scan_path(sid)}/{name}"
                if isinstance(obj, h5py.Group):
                    o.require_group(dst)
                elif name.startswith(F.IMAGES + "/") and name.count("/") == 2:
                    pair, side = name.split("/")[1:3]
                    grp = o.require_group(f"{F.scan_path(sid)}/{F.IMAGES}/{pair}")
                    stack = sc.image(pair, side)
                    if mode == "png":
                        stack = codecs.PngStack([codecs.encode_png(i) for i in stack],
                                                *stack.shape[1:3])
                    if mode == "v2":
                        grp.create_dataset(side, data=stack, chunks=F.image_chunks(stack.shape),
                                           compression="lzf")
                    else:
                        write_images(grp, side, stack)
                    return None
                else:
                    data = obj[()]
                    kw = {}
                    if mode == "v2":  # version 2 compressed the per-image stacks only, lzf
                        if np.ndim(data) >= 3 and np.size(data):
                            kw = dict(compression="lzf", chunks=F.image_chunks(np.shape(data)))
                    elif obj.chunks is not None and np.size(data):
                        level = codecs.TRUTH_LEVEL if name.startswith(F.TRUTH) else codecs.ARRAY_LEVEL
                        kw = dict(F.compressed(np.shape(data), level=level), chunks=obj.chunks)
                    o.create_dataset(dst, data=data, **kw)
                for ak, av in obj.attrs.items():
                    o[dst].attrs[ak] = av
            for ak, av in sc.group.attrs.items():
                o.require_group(F.scan_path(sid)).attrs[ak] = av
            sc.group.visititems(copy)


def loader_rate(path: Path, batches: int, cache_mb: float) -> float:
    """Training samples per second through the DataLoader that `vine train fit` uses, over
    `batches` batches after the first (several epochs of this small split)."""
    import torch

    from training.data import VineDataModule

    torch.manual_seed(0)
    dm = VineDataModule(str(path), scale=1.0, crop=256, augment="geometric", batch_size=8,
                        num_workers=2, rare_crops=0.5, split=(0.8, 0.1, 0.1), cache_mb=cache_mb)
    dm.setup("fit")
    loader = dm.train_dataloader()  # one loader, persistent workers: as in Trainer.fit
    n, t = 0, None
    while n < batches:
        for b in loader:
            if t is None:  # the first batch pays for the workers' start
                t = time.perf_counter()
                continue
            n += 1
            if n >= batches:
                break
    return n * 8 / (time.perf_counter() - t)


def full_reads(full: str, work: Path) -> dict:
    """Median ms to read one full-resolution image, each encoding (and version 2's lzf)."""
    import h5py

    from vinedata import codecs
    from vinedata import format as F

    # h5py directly: any file with decoded images (version 2 or version 3 "pixels")
    with h5py.File(full, "r") as f:
        sid = sorted(f[F.SCANS])[0]
        images = [f[F.image_path(sid, p, s)][i] for p in F.PAIRS for s in F.SIDES for i in range(7)]
    out = {}
    for name in ("version 2 (lzf)", "version 3 pixels (Zstd-5)", "version 3 png (PNG bytes)"):
        path = work / "full_read.h5"
        with h5py.File(path, "w") as f:
            for i, im in enumerate(images):
                if "png" in name:
                    f.create_dataset(f"i{i}", data=codecs.encode_png(im))
                else:
                    kw = dict(compression="lzf") if "lzf" in name else codecs.pixel_codec()
                    f.create_dataset(f"i{i}", data=im[None], chunks=(1, *im.shape), **kw)
        times = []
        with h5py.File(path, "r", rdcc_nbytes=0) as f:
            for i in range(len(images)):
                t = time.perf_counter()
                a = f[f"i{i}"][()]
                a = codecs.decode_png(a) if "png" in name else a[0]
                times.append(time.perf_counter() - t)
                assert np.array_equal(a, images[i]), name
        out[name] = float(np.median(times) * 1e3)
        path.unlink()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--scans", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json")
    ap.add_argument("--full", help="a dataset with full-resolution scans: time one image read")
    ap.add_argument("--loader-batches", type=int, default=40)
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
        for name, kw in {**image_codecs(), "png bytes (version 3 png)": None}.items():
            res["images"][name] = bench_images(work, images, name, kw, a.repeat)
        blosc = dict(**hdf5plugin.Blosc2(cname="zstd", clevel=5, filters=hdf5plugin.Blosc2.SHUFFLE))
        from vinedata import codecs

        b2z1 = dict(**hdf5plugin.Blosc2(cname="zstd", clevel=1, filters=hdf5plugin.Blosc2.SHUFFLE))
        for name, kw, fixed in (("float32 lzf (version 2)", dict(compression="lzf"), False),
                                ("int16 1/16 px lzf", dict(compression="lzf"), True),
                                ("int16 1/16 px blosc2-zstd5+shuffle", blosc, True),
                                ("float32 blosc2-zstd1+shuffle", b2z1, False),
                                ("float32 shuffle + zstd-1 (version 3)", codecs.array_codec(), False)):
            res["disparity"][name] = bench_disp(work, disps, name, kw, fixed)
        n_scans = min(a.scans, len(VineFileIds(dataset)))
        res["files"] = {}
        for label, mode in (("version 2 (lzf)", "v2"), ("version 3, synth (pixels)", "pixels"),
                            ("version 3, convert (png)", "png")):
            path = work / f"file_{mode}.h5"
            rewrite(dataset, path, mode, n_scans)
            res["files"][label] = {"mb_per_scan": path.stat().st_size / 1e6 / n_scans,
                                   "samples_per_s": loader_rate(path, a.loader_batches, 256.0),
                                   "samples_per_s_uncached": loader_rate(path, a.loader_batches, 0)}
            path.unlink()
        if a.full:
            res["full_read_ms"] = full_reads(a.full, work)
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
    v2 = res["images"]["lzf (version 2)"]["bytes"] + res["disparity"]["float32 lzf (version 2)"]["bytes"]
    print(f"images + disparity vs raw tree: version 2 {v2 / raw_tree:.2f}×, smallest candidates "
          f"{(best_i + best_d) / raw_tree:.2f}×")
    print()
    print("| whole file | MB per scan | × version 2 | DataLoader samples/s, no cache | × version 2 "
          "| with cache_mb 256 (the default) | × version 2 without |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    base = res["files"]["version 2 (lzf)"]
    for k, v in res["files"].items():
        print(f"| {k} | {v['mb_per_scan']:.1f} | {v['mb_per_scan'] / base['mb_per_scan']:.2f} | "
              f"{v['samples_per_s_uncached']:.1f} | "
              f"{v['samples_per_s_uncached'] / base['samples_per_s_uncached']:.2f} | "
              f"{v['samples_per_s']:.1f} | {v['samples_per_s'] / base['samples_per_s_uncached']:.2f} |")
    if "full_read_ms" in res:
        print()
        print("| full-resolution image read | ms (median) |")
        print("| --- | --- |")
        for k, v in res["full_read_ms"].items():
            print(f"| {k} | {v:.1f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
