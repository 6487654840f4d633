"""Seconds per synthetic scan, `small` and `full` presets, measured side by side.

    .venv/bin/python benchmarks/bench_synth.py [--small N] [--full N] [--seed S] [--grey]
        [--serial] [--both-ways] [--no-pad]

Prints wall and CPU seconds per scan for rendering (generate_scan, the stereo matcher
included) and for writing one scan to HDF5, the machine's load average (the CPU is shared:
wall time under load is not the code's cost alone), and the full/small ratios. Target:
small <= 5 s per scan. `--grey` adds, in the same run, `small` scans matched on the luma
instead of the three colour channels (`SGBMParams(grey=True)`, an option); `--both-ways` adds
`small` scans matched as generator version 4 did (the pair enlarged both ways, 5 x 5 window,
P1 8 / P2 32); `--no-pad` adds `small` scans matched without the left border (as generator
version 5 did: `SGBMParams(pad_left=False)`); `--serial` adds
`small` scans with the matcher run after rendering (`generate_scan(match_threads=0)`, the
schedule before the matcher threads; the same disparities) and prints the ratio. The
`small` variants alternate scan by scan, so the host's load drifts into all of them alike.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import h5py
import numpy as np


def measure(preset: str, n: int, seed: int, variants: dict[str, dict] | None = None) -> list[dict]:
    """Render n scans of a preset under each variant (generate_scan keywords), alternating
    variant by variant for each scan; per variant the mean per-scan wall/CPU times."""
    from vinedata.store import write_root_attrs, write_scan
    from vinedata.synth import generate_scan

    variants = variants or {preset: {}}
    times = {name: ([], [], [], []) for name in variants}
    size = 0
    for i in range(n):
        for name, kw in variants.items():
            wall, cpu, write, write_cpu = times[name]
            t0, c0 = time.perf_counter(), time.process_time()
            scan = generate_scan(i, seed, preset, **kw)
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
    return [dict(preset=name, n=n, wall=float(np.mean(w)), cpu=float(np.mean(c)),
                 write=float(np.mean(wr)), write_cpu=float(np.mean(wc)), mb=size / 1e6)
            for name, (w, c, wr, wc) in times.items()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", type=int, default=3, help="scans of preset small")
    ap.add_argument("--full", type=int, default=1, help="scans of preset full (0 to skip)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--grey", action="store_true",
                    help="also small scans matched on the luma (SGBMParams(grey=True))")
    ap.add_argument("--serial", action="store_true",
                    help="also small scans matched after rendering (match_threads=0)")
    ap.add_argument("--both-ways", action="store_true",
                    help="also small scans matched on the pair enlarged both ways, 5 x 5 window, "
                         "P1 8 / P2 32 (the matcher of generator version 4)")
    ap.add_argument("--no-pad", action="store_true",
                    help="also small scans matched without the left border "
                         "(SGBMParams(pad_left=False), the matcher of generator version 5)")
    args = ap.parse_args()
    from vinedata.clouds.stereo import SGBMParams
    from vinedata.synth import generate_scan

    generate_scan(0, args.seed, "test")  # imports and first-call set-up out of the timings
    load0 = os.getloadavg()[0]
    variants = {"small": {}}
    if args.serial:
        variants["serial"] = {"match_threads": 0}
    if args.grey:
        variants["grey"] = {"matcher": SGBMParams(grey=True)}
    if args.both_ways:
        variants["both"] = {"matcher": SGBMParams(upsample_rows=2, upsampled_block_size=5,
                                                  upsampled_p1_per_px=8, upsampled_p2_per_px=32)}
    if args.no_pad:
        variants["nopad"] = {"matcher": SGBMParams(pad_left=False)}
    rows = measure("small", args.small, args.seed, variants)
    if args.full:
        rows += measure("full", args.full, args.seed)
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
    by = {r["preset"]: r for r in rows}
    for name, what in (("serial", "matched after rendering (the schedule before)"),
                       ("grey", "matched on the luma"),
                       ("both", "matched on the pair enlarged both ways (generator v4)"),
                       ("nopad", "matched without the left border (generator v5)")):
        if name in by:
            g = by[name]
            print(f"small {what}: {g['wall'] + g['write']:.2f} s/scan wall, "
                  f"{g['cpu'] + g['write_cpu']:.2f} CPU s/scan; default / this: wall "
                  f"{total / (g['wall'] + g['write']):.2f}x, CPU {cpu / (g['cpu'] + g['write_cpu']):.2f}x")
    if args.full:
        full = rows[-1]
        print(f"full/small ratio: wall {full['wall'] / small['wall']:.1f}x, "
              f"CPU {full['cpu'] / small['cpu']:.1f}x (pixels: 16x)")


if __name__ == "__main__":
    main()
