"""Seconds per synthetic scan, `small` and `full` presets, measured side by side.

    .venv/bin/python benchmarks/bench_synth.py [--small N] [--full N] [--seed S] [--grey]

Prints wall and CPU seconds per scan for rendering (generate_scan, the stereo matcher
included) and for writing one scan to HDF5, the machine's load average (the CPU is shared:
wall time under load is not the code's cost alone), and the full/small ratios. Target:
small <= 5 s per scan. `--grey` adds, in the same run, `small` scans matched on the luma
instead of the three colour channels (`SGBMParams(grey=True)`, an option).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import h5py
import numpy as np


def measure(preset: str, n: int, seed: int, matcher=None, label: str | None = None) -> dict:
    """Render n scans of a preset; returns per-scan wall/CPU times and their breakdown."""
    from vinedata.store import write_root_attrs, write_scan
    from vinedata.synth import generate_scan

    wall, cpu, write, write_cpu = [], [], [], []
    for i in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        scan = generate_scan(i, seed, preset, matcher=matcher)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        with tempfile.TemporaryDirectory() as d:
            t0, c0 = time.perf_counter(), time.process_time()
            with h5py.File(os.path.join(d, "x.h5"), "w") as f:
                write_root_attrs(f, source="synthetic", params={})
                write_scan(f, scan)
            write.append(time.perf_counter() - t0)
            write_cpu.append(time.process_time() - c0)
            size = os.path.getsize(os.path.join(d, "x.h5"))
        del scan
    return dict(preset=label or preset, n=n, wall=float(np.mean(wall)), cpu=float(np.mean(cpu)),
                write=float(np.mean(write)), write_cpu=float(np.mean(write_cpu)), mb=size / 1e6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", type=int, default=3, help="scans of preset small")
    ap.add_argument("--full", type=int, default=1, help="scans of preset full (0 to skip)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--grey", action="store_true",
                    help="also small scans matched on the luma (SGBMParams(grey=True))")
    args = ap.parse_args()
    from vinedata.clouds.stereo import SGBMParams
    from vinedata.synth import generate_scan

    generate_scan(0, args.seed, "test")  # imports and first-call set-up out of the timings
    load0 = os.getloadavg()[0]
    rows = [measure("small", args.small, args.seed)]
    if args.grey:
        rows.append(measure("small", args.small, args.seed, SGBMParams(grey=True), "grey"))
    if args.full:
        rows.append(measure("full", args.full, args.seed))
    load1 = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} CPUs, load average {load0:.1f} -> {load1:.1f}")
    print(f"{'preset':<8}{'scans':>6}{'render wall s':>15}{'render CPU s':>14}{'write wall s':>14}"
          f"{'write CPU s':>13}{'MB/scan':>9}")
    for r in rows:
        print(f"{r['preset']:<8}{r['n']:>6}{r['wall']:>15.2f}{r['cpu']:>14.2f}{r['write']:>14.2f}"
              f"{r['write_cpu']:>13.2f}{r['mb']:>9.0f}")
    small = rows[0]
    total = small["wall"] + small["write"]
    cpu = small["cpu"] + small["write_cpu"]
    # on a shared machine wall time includes waiting for the CPU; CPU seconds are what a
    # scan costs, and bound its wall time on an idle machine (ray casting uses both cores)
    print(f"small: {total:.2f} s/scan wall, {cpu:.2f} CPU s/scan rendered and written "
          f"(target <= 5 s): wall {'met' if total <= 5 else 'not met'}, "
          f"CPU {'met' if cpu <= 5 else 'not met'}")
    if args.grey:
        g = rows[1]
        print(f"small matched on the luma: {g['wall'] + g['write']:.2f} s/scan wall, "
              f"{g['cpu'] + g['write_cpu']:.2f} CPU s/scan; luma / colour: wall "
              f"{(g['wall'] + g['write']) / total:.2f}x, CPU "
              f"{(g['cpu'] + g['write_cpu']) / cpu:.2f}x")
    if args.full:
        full = rows[-1]
        print(f"full/small ratio: wall {full['wall'] / small['wall']:.1f}x, "
              f"CPU {full['cpu'] / small['cpu']:.1f}x (pixels: 16x)")


if __name__ == "__main__":
    main()
