"""`vine data download DEST [--url URL]`: fetch the real release with resume and checksums."""

from __future__ import annotations

import argparse

from vinedata.cli_util import add_json, print_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dest", help="folder to download into (created if missing)")
    p.add_argument("--url", default=None,
                   help="address of the release's archive (or, with --manifest, of the folder "
                        "its files are in). Not built in: the release is linked from "
                        "https://labs.ri.cmu.edu/aiira/resources/ ('Stereo Data for 144 "
                        "Winter Grapevines')")
    p.add_argument("--manifest", default=None, metavar="URL_OR_FILE",
                   help="sha256sum-format list of the files to fetch ('<sha256>  <name>')")
    p.add_argument("--sha256", default=None, help="expected sha256 of the --url file")
    p.add_argument("--retries", type=int, default=5, help="attempts after the first (default 5)")
    p.add_argument("--backoff-s", type=float, default=1.0,
                   help="first retry delay; doubles each retry (default 1 s)")
    p.add_argument("--timeout-s", type=float, default=30.0, help="socket timeout (default 30 s)")
    p.add_argument("--no-extract", action="store_true", help="keep archives packed")
    add_json(p)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vinedata.release.download import download

    dest = Path(args.dest)
    created = not dest.exists()
    try:
        res = download(dest, args.url, manifest=args.manifest, sha256=args.sha256,
                       retries=args.retries, backoff_s=args.backoff_s, timeout_s=args.timeout_s,
                       extract_archives=not args.no_extract)
    except BaseException:
        # A run that fetched nothing (offline, bad manifest) leaves no empty folder behind.
        if created and dest.is_dir() and not any(dest.iterdir()):
            dest.rmdir()
        raise
    if args.json:
        print_json(vars(res))
        return 0
    print(f"{res.dest}: {len(res.fetched)} file(s) fetched ({res.bytes / 1e6:.1f} MB), "
          f"{len(res.verified)} already present and verified, "
          f"{len(res.refetched)} fetched again after a failed checksum, "
          f"{len(res.resumed)} resumed; extracted: {', '.join(res.extracted) or 'nothing new'}")
    for name in res.unverified:
        print(f"  {name}: no checksum given; its sha256 is recorded in {res.dest}/.vine-download.json")
    return 0
