"""`vine skeleton batch CLOUDS.h5 OUT.h5`: the skeleton of every scan of a clouds file.

A scan's skeleton input is its cane and cordon points. Scans run in a pool of
`--workers` processes; the main process alone writes, into a temporary file renamed into
place at the end. `--append` adds a method to an existing skeletons file made from the
same clouds file (copied, extended, renamed: the original is never half-written).

Provenance: like every derived file, the skeletons file records its dataset (path and
sha256, as the clouds file records them), so `vinedata.provenance.check_derived_of` can
refuse it beside another dataset; it also records the clouds file and its sha256.
"""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, add_overwrite, add_scans, add_workers, print_json
from vinedata.parallel import check_workers, map_jobs

from skeleton.commands._common import add_method_args


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("clouds", help="clouds file (output of 'vine data clouds')")
    p.add_argument("out", help="skeletons file to write (.h5)")
    add_method_args(p)
    p.add_argument("--name", help="group name to store under (default: the method, or "
                                  "graph-nocycles with --no-close-cycles)")
    add_workers(p)
    add_scans(p)
    p.add_argument("--append", action="store_true",
                   help="add this method to an existing skeletons file of the same clouds file")
    add_overwrite(p)
    add_json(p)


def scan_job(job):
    """Skeleton of one scan (runs in a worker process)."""
    import time
    import warnings

    from skeleton.io import scan_input
    from skeleton.commands._common import make_method

    clouds, sid, method, params = job
    pts = scan_input(clouds, sid)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sk = make_method(method, params).run(pts)
    return sid, sk, len(pts), time.perf_counter() - t0, sorted({str(w.message) for w in caught})


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    import numpy as np

    from vinedata import format as F
    from vinedata.atomic import check_writable, sha256_file
    from vinedata.progress import progress
    from vinedata.clouds.file import cloud_scan_ids
    from vinedata.scans import select_scans
    from vinedata.errors import VineError
    from vinedata.store import atomic_h5, open_h5, write_root_attrs

    from skeleton.io import KIND, open_skeletons, recorded_clouds_sha256, write_skeleton_group
    from skeleton.commands._common import group_name, make_method, method_params

    clouds, out = Path(args.clouds), Path(args.out)
    check_workers(args.workers)
    params = method_params(args)
    make_method(args.method, params)  # bad parameter names fail before any work
    name = args.name or group_name(args.method, params)
    ids = select_scans(cloud_scan_ids(clouds), args.scans)
    if not ids:
        raise VineError(f"{clouds}: no scans selected")
    if out.resolve() == clouds.resolve():
        raise VineError(f"{out}: the output would replace the clouds file")
    digest = sha256_file(clouds)
    if args.append:
        if not out.exists():
            raise VineError(f"{out}: --append needs an existing skeletons file")
        with open_skeletons(out) as f:
            if recorded_clouds_sha256(f) != digest:
                raise VineError(f"{out}: made from a different clouds file "
                                f"({f.attrs.get(F.A_CLOUDS, f.attrs.get(F.A_DATASET, '?'))}), "
                                f"not {clouds}")
            clash = [s for s in ids if F.skeleton_path(s, name) in f]
        if clash and not args.overwrite:
            raise VineError(f"{out}: scan {clash[0]} already has a {name!r} skeleton; "
                            "pass --overwrite to replace it")
    else:
        check_writable(out, args.overwrite)
    with open_h5(clouds) as cf:
        source = str(cf.attrs.get(F.A_SOURCE, ""))
        dataset = str(cf.attrs.get(F.A_DATASET, ""))
        dataset_sha256 = str(cf.attrs.get(F.A_DATASET_SHA256, ""))
    jobs = [(str(clouds), sid, args.method, params) for sid in ids]
    rows = []
    with atomic_h5(out, overwrite=args.overwrite, append=args.append) as f:
        record = json.loads(f.attrs.get(F.A_PARAMS, "{}")) if args.append else {}
        record.setdefault("methods", {})[name] = {"method": args.method, "params": params,
                                                  "scans": ids}
        write_root_attrs(f, source=source, params=record, created_by="vine skeleton batch",
                         extra={F.A_KIND: KIND, F.A_DATASET: dataset,
                                F.A_DATASET_SHA256: dataset_sha256, F.A_CLOUDS: str(clouds),
                                F.A_CLOUDS_SHA256: digest})
        for sid, sk, n, sec, warns in progress(map_jobs(scan_job, jobs, args.workers), total=len(jobs),
                                               desc=f"skeletons ({name})", unit="scan"):
            if F.skeleton_path(sid, name) in f:
                del f[F.skeleton_path(sid, name)]
            write_skeleton_group(f, sid, name, sk)
            for w in warns:
                sys.stderr.write(f"vine skeleton batch: warning: scan {sid}: {w}\n")
            rows.append({"scan": sid, "points": n, "segments": len(sk.edges),
                         "clusters": sk.n_clusters, "length_m": round(sk.length_m, 4),
                         "seconds": round(sec, 3), "warnings": warns})
    summary = {"out": str(out), "method": name, "scans": rows,
               "total_seconds": round(float(np.sum([r["seconds"] for r in rows])), 3)}
    if args.json:
        print_json(summary)
    else:
        for r in rows:
            print(f"  {r['scan']}: {r['segments']} segments, {r['clusters']} clusters, "
                  f"{r['length_m']:.2f} m from {r['points']} points in {r['seconds']:.2f} s")
        print(f"{out}: {len(rows)} scans, method {name}, {summary['total_seconds']:.1f} s skeletonizing")
    return 0
