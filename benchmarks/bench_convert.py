"""Conversion throughput: MB of raw input per second, against plain file copy in the same run.

    .venv/bin/python benchmarks/bench_convert.py [--scans 2] [--preset small] [--workers 1 2]

Writes a synthetic dataset, exports it in the lab's raw layout (nested naming, COCO
labels), then times, side by side on the same tree: copying the raw tree file by file
(shutil.copyfile, the floor any converter must read and write), and `convert` (PNG
decode, disparities, polygons, compressed HDF5 write, final assembly). Both read the same
page-cached files, so the ratio compares work, not disks. The issue's target is a ratio
>= 0.5 with compression on (lzf, the format's fixed setting).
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


def lzf_write_seconds(src: Path, out: Path) -> float:
    """Seconds to write the source's images and disparities with the format's compression."""
    import h5py

    from vinedata import format as F
    from vinedata.store import VineFile

    arrays = []
    with VineFile(src) as vf:
        for r in vf.scans():
            for pair in r.pairs:
                arrays += [r.image(pair, s) for s in F.SIDES] + [r.disparity(pair)]
    t = time.perf_counter()
    with h5py.File(out, "w") as f:
        for i, a in enumerate(arrays):
            f.create_dataset(str(i), data=a, chunks=F.image_chunks(a.shape),
                             compression=F.COMPRESSION)
    dt = time.perf_counter() - t
    out.unlink()
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=2)
    ap.add_argument("--preset", default="small", help="synth preset (test, small, full)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--labelled-fraction", type=float, default=0.05,
                    help="share of images with annotations; the release has 91 labelled "
                         "images of 144 scans x 14 left images, about 0.05")
    ap.add_argument("--repeats", type=int, default=2, help="best of N for each timing")
    ap.add_argument("--tmp", default=None, help="scratch folder (default: system temp)")
    args = ap.parse_args(argv)

    from vinedata.release.convert import convert
    from vinedata.release.export import export_raw
    from vinedata.synth import synthesize

    work = Path(tempfile.mkdtemp(prefix="bench_convert.", dir=args.tmp))
    try:
        src = synthesize(work / "src.h5", args.scans, seed=0, preset=args.preset,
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
        print(f"raw input: {args.scans} scan(s), preset {args.preset}, {mb:.1f} MB "
              f"({sum(1 for p in raw.rglob('*') if p.is_file())} files), labelled fraction "
              f"{args.labelled_fraction}, {os.cpu_count()} CPUs", flush=True)
        print(f"file copy:             {copy_mbs:8.1f} MB/s  (best of {args.repeats}); "
              f"{copy_cpu_mbs:.0f} MB per CPU-second", flush=True)
        lzf_mbs = mb / min(lzf_write_seconds(src, work / "lzf.h5") for _ in range(args.repeats))
        print(f"lzf write alone:       {lzf_mbs:8.1f} MB/s  ratio to copy "
              f"{lzf_mbs / copy_mbs:.2f}  (the decoded arrays of the same scans, one "
              "process: the floor of any compressed converter)", flush=True)
        for w in args.workers:
            times, cpus = [], []
            for i in range(args.repeats):
                out = work / f"out_w{w}_{i}.h5"
                c0, t = cpu_seconds(), time.perf_counter()
                convert(raw, out, workers=w, progress=False)
                times.append(time.perf_counter() - t)
                cpus.append(cpu_seconds() - c0)
                size = out.stat().st_size / 1e6
                out.unlink()
            conv_mbs = mb / min(times)
            cpu_mbs = mb / min(cpus)
            print(f"convert, {w} worker(s):  {conv_mbs:8.1f} MB/s  ratio to copy "
                  f"{conv_mbs / copy_mbs:.2f}  (output {size:.1f} MB, lzf); {cpu_mbs:.0f} MB "
                  f"per CPU-second, ratio {cpu_mbs / copy_cpu_mbs:.2f}", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
