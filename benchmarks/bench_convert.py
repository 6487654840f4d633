"""Conversion throughput: MB of raw input per second, against plain file copy in the same run.

    .venv/bin/python benchmarks/bench_convert.py [--scans 2] [--preset small] [--workers 1 2]
        [--images png pixels]

Writes a synthetic dataset, exports it in the lab's raw layout (nested naming, COCO
labels), then times, side by side on the same tree: copying the raw tree file by file
(shutil.copyfile, the floor any converter must read and write), and `convert` with each
image encoding: png (the default: the PNG files' bytes checked and copied, disparities
compressed with the format's codec, polygons rasterized, final assembly) and pixels (PNG
decode + Blosc2). Both read the same page-cached files, so the ratio compares work, not
disks. Issue 18's targets: a ratio >= 0.5, and an output <= 1.1x the raw tree.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (the worker processes)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def tree_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def copy_tree(src: Path, dst: Path) -> float:
    """Seconds to copy every file of `src` under `dst` (folders made as needed)."""
    t = time.perf_counter()
    for p in sorted(src.rglob("*")):
        if p.is_file():
            q = dst / p.relative_to(src)
            q.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(p, q)
    return time.perf_counter() - t


def codec_write_seconds(src: Path, out: Path) -> float:
    """Seconds to write the source's disparities with the format's codec (what a png
    conversion compresses; its images are copied as bytes)."""
    import h5py

    from vinedata import format as F
    from vinedata.store import VineFile

    arrays = []
    with VineFile(src) as vf:
        for r in vf.scans():
            arrays += [r.disparity(pair) for pair in r.pairs]
    t = time.perf_counter()
    with h5py.File(out, "w") as f:
        for i, a in enumerate(arrays):
            f.create_dataset(str(i), data=a, **F.compressed(a.shape))
    dt = time.perf_counter() - t
    out.unlink()
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=2)
    ap.add_argument("--dataset", default=None, help="export this dataset file instead of "
                                                     "synthesizing one (e.g. full-resolution scans)")
    ap.add_argument("--preset", default="small", help="synth preset (test, small, full)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--labelled-fraction", type=float, default=0.05,
                    help="share of images with annotations; the release has 91 labelled "
                         "images of 144 scans x 14 left images, about 0.05")
    ap.add_argument("--repeats", type=int, default=2, help="best of N for each timing")
    ap.add_argument("--images", nargs="+", default=["png", "pixels"], choices=["png", "pixels"])
    ap.add_argument("--tmp", default=None, help="scratch folder (default: system temp)")
    args = ap.parse_args(argv)

    from vinedata.release.convert import convert
    from vinedata.release.export import export_raw
    from vinedata.synth import synthesize

    work = Path(tempfile.mkdtemp(prefix="bench_convert.", dir=args.tmp))
    try:
        src = args.dataset or synthesize(work / "src.h5", args.scans, seed=0, preset=args.preset,
                                         labelled_fraction=args.labelled_fraction)
        raw = export_raw(src, work / "raw", naming="nested", labels="coco", progress=False)
        mb = tree_bytes(raw) / 1e6
        copy_tree(raw, work / "warm")  # warms the page cache for both contenders
        shutil.rmtree(work / "warm")
        copy_s, copy_cpu = [], []
        for i in range(args.repeats):
            c0 = cpu_seconds()
            copy_s.append(copy_tree(raw, work / f"copy{i}"))
            copy_cpu.append(cpu_seconds() - c0)
            shutil.rmtree(work / f"copy{i}")
        copy_mbs = mb / min(copy_s)
        copy_cpu_mbs = mb / min(copy_cpu)
        print(f"raw input: {args.dataset or f'{args.scans} scan(s), preset {args.preset}'}, {mb:.1f} MB "
              f"({sum(1 for p in raw.rglob('*') if p.is_file())} files), labelled fraction "
              f"{args.labelled_fraction}, {os.cpu_count()} CPUs", flush=True)
        print(f"file copy:             {copy_mbs:8.1f} MB/s  (best of {args.repeats}); "
              f"{copy_cpu_mbs:.0f} MB per CPU-second", flush=True)
        disp_s = min(codec_write_seconds(src, work / "codec.h5") for _ in range(args.repeats))
        print(f"disparity codec alone: {disp_s:8.2f} s for the disparities (shuffle + Zstd-1, "
              "one process)", flush=True)
        for images in args.images:
            for w in args.workers:
                times, cpus = [], []
                for i in range(args.repeats):
                    out = work / f"out_{images}_w{w}_{i}.h5"
                    c0, t = cpu_seconds(), time.perf_counter()
                    convert(raw, out, workers=w, progress=False, images=images)
                    times.append(time.perf_counter() - t)
                    cpus.append(cpu_seconds() - c0)
                    size = out.stat().st_size / 1e6
                    out.unlink()
                conv_mbs = mb / min(times)
                cpu_mbs = mb / min(cpus)
                print(f"convert --images {images}, {w} worker(s): {conv_mbs:8.1f} MB/s  ratio "
                      f"to copy {conv_mbs / copy_mbs:.2f}; output {size:.1f} MB = "
                      f"{size / mb:.2f}x the raw tree; {cpu_mbs:.0f} MB per CPU-second, ratio "
                      f"{cpu_mbs / copy_cpu_mbs:.2f}", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
