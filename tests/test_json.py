"""Every command that takes `--json` prints exactly one JSON document on stdout: the whole of
stdout parses with `json.loads`, holds no NaN or Infinity token, and paths are strings.

The commands run as a script runs them (a subprocess, from a folder that is not the
repository) along the data flow on `test`-preset scans, each command's output feeding the
next; the two that train or run everything (`vine train compare`, `vine demo`) are slow.
A test also finds every command whose parser has `--json`, so a new one needs a case here.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import threading
import time
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# (case id, command, arguments before --json), in the order the data flows; {url} is a file
# served on localhost for `vine data download`.
PIPELINE = [
    ("data synth", ["data", "synth", "s.h5", "--scans", "4", "--seed", "1", "--preset", "test",
                    "--workers", "2"]),
    ("data info (dataset)", ["data", "info", "s.h5"]),
    ("data check", ["data", "check", "s.h5"]),
    ("data show", ["data", "show", "s.h5", "--scan", "scan000", "--out", "fig"]),
    ("data export-raw", ["data", "export-raw", "s.h5", "raw", "--scans", "scan000"]),
    ("data convert", ["data", "convert", "raw", "conv.h5"]),
    ("data download", ["data", "download", "dl", "--url", "{url}"]),
    ("data clouds", ["data", "clouds", "s.h5", "c.h5", "--labels", "truth", "--no-icp",
                     "--pixel-step", "2", "--ply-dir", "ply", "--workers", "2"]),
    ("data info (clouds)", ["data", "info", "c.h5"]),
    ("skeleton run", ["skeleton", "run", "ply/scan000_cane.ply", "sk.npz"]),
    ("skeleton batch", ["skeleton", "batch", "c.h5", "skel.h5", "--workers", "2"]),
    ("skeleton batch (dask)", ["skeleton", "batch", "c.h5", "skel-dask.h5", "--scheduler", "local",
                               "--workers", "2", "--shards", "2", "--keep-shards"]),
    ("data merge", ["data", "merge", "skel-merged.h5", "skel-dask.h5.shards/shard-0000-of-0002.h5",
                    "skel-dask.h5.shards/shard-0001-of-0002.h5"]),
    ("data info (skeletons)", ["data", "info", "skel.h5"]),
    ("skeleton show", ["skeleton", "show", "skel.h5", "--scan", "scan000", "--cloud", "c.h5",
                       "--out", "scan000.png"]),
    ("skeleton evaluate", ["skeleton", "evaluate", "s.h5", "c.h5", "--skeletons", "skel.h5",
                           "--methods", "graph", "--scans", "0:2", "--out", "eval", "--canes"]),
    ("skeleton canes", ["skeleton", "canes", "skel.h5", "canes.h5", "--figures", "canes"]),
    ("data info (canes)", ["data", "info", "canes.h5"]),
    ("vigor evaluate", ["vigor", "evaluate", "s.h5", "--clouds", "c.h5", "--skeletons",
                        "skel.h5", "--folds", "5", "--out", "vigor"]),
    ("data export-pw", ["data", "export-pw", "s.h5", "c.h5", "pw.h5", "--skeletons", "skel.h5",
                        "--points", "256"]),
    ("data info (pruning-weight)", ["data", "info", "pw.h5"]),
    ("vigor compare", ["vigor", "compare", "pw.h5", "--folds", "2", "--work", "pwfits",
                       "--out", "pwcmp", "--trainer-arg=--trainer.max_epochs=1"]),
]
QUICK = ["--data.scale", "1", "--data.crop", "32", "--data.batch_size", "8",
         "--trainer.enable_progress_bar", "false", "--model.arch_kwargs", "{base: 8, depth: 3}"]
# Minutes each: `make test-all` only. They read the pipeline's s.h5.
SLOW = [
    ("train compare", ["train", "compare", "s.h5", "study", "--models", "unet", "--augment",
                       "none", "--seeds", "2", "--steps", "2", "--json", "--", *QUICK]),
    ("demo", ["demo", "demo_out", "--scans", "4", "--preset", "test", "--segmentation", "truth",
              "--folds", "2", "--vigor-scans", "8", "--vigor-folds", "2", "--json"]),
]
# keys whose values are paths wherever they appear (strings, or lists of strings)
PATH_KEYS = {"out", "file", "dest", "figure", "figures", "overlays", "report_html", "report_md",
             "results_csv", "results_md", "best_ckpt"}


def _command(argv: list[str]) -> str:
    return " ".join(argv[:1] if argv[0] == "demo" else argv[:2])


def json_commands() -> set[str]:
    """`GROUP COMMAND` of every command whose parser has --json (its module's add_arguments)."""
    from vine.cli import EXTRA, GROUPS

    found = set()
    for group, (module, _) in GROUPS.items():
        mod = importlib.import_module(module)
        table = {**getattr(mod, "COMMANDS", {}), **EXTRA.get(group, {})}
        if not table:  # one command (vine demo)
            if "--json" in mod._parser()._option_string_actions:
                found.add(group)
            continue
        for name, (cmd_module, _) in table.items():
            p = argparse.ArgumentParser()
            importlib.import_module(cmd_module).add_arguments(p)
            if "--json" in p._option_string_actions:
                found.add(f"{group} {name}")
    return found


def _no_constant(token):
    raise AssertionError(f"{token} is not JSON")


def check_document(stdout: str) -> dict:
    """The one JSON document of a whole stdout, without NaN/Infinity, paths as strings."""
    assert stdout.strip(), "nothing on stdout"
    doc = json.loads(stdout, parse_constant=_no_constant)  # a second document fails here too

    def walk(v, key=None):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, k)
        elif isinstance(v, list):
            for x in v:
                walk(x, key)
        else:
            if key in PATH_KEYS:
                assert v is None or isinstance(v, str), (key, v)
            # a path object encoded by its repr instead of as the path
            assert not (isinstance(v, str) and "Path(" in v), (key, v)

    walk(doc)
    return doc


def vine(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg", HF_HUB_OFFLINE="1",
               PYTHONPATH=os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH"))
                                          if p))
    return subprocess.run([sys.executable, "-m", "vine.cli", *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=1800)


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *args):  # keep the test output clean
        pass


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every PIPELINE command run once with --json, in order, in one folder: id -> result."""
    d = tmp_path_factory.mktemp("json")
    served = tmp_path_factory.mktemp("served")
    (served / "notes.txt").write_text("vineskel\n")
    server = ThreadingHTTPServer(("127.0.0.1", 0), partial(_Quiet, directory=str(served)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}/notes.txt"
    out = {}
    try:
        for case, argv in PIPELINE:
            t0 = time.perf_counter()
            out[case] = vine([a.format(url=url) for a in argv] + ["--json"], d)
            sys.stderr.write(f"{time.perf_counter() - t0:6.1f} s  {case}\n")  # seen with -s
    finally:
        server.shutdown()
    out["_dir"] = d
    return out


def test_every_command_with_json_has_a_case():
    covered = {_command(argv) for _, argv in PIPELINE + SLOW}
    assert json_commands() == covered


@pytest.mark.parametrize("case", [c for c, _ in PIPELINE])
def test_json_is_one_document(case, runs):
    r = runs[case]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.returncode == 0, f"exit {r.returncode}: {r.stderr[-2000:]}"
    doc = check_document(r.stdout)
    assert isinstance(doc, dict) and doc


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c, _ in SLOW])
def test_json_is_one_document_slow(case, runs):
    argv = dict(SLOW)[case]
    r = vine(argv, runs["_dir"])
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.returncode == 0, f"exit {r.returncode}: {r.stderr[-2000:]}"
    doc = check_document(r.stdout)
    if case == "train compare":
        assert [(row["model"], row["augment"], row["seed"], row["steps"])
                for row in doc["runs"]] == [("unet", "none", 0, 2), ("unet", "none", 1, 2)]
        assert 0 <= doc["runs"][0]["macro_f1"] <= 1
        (summary,) = doc["summary"]
        assert summary["seeds"] == [0, 1] and summary["steps"] == [2]
        assert summary["macro_f1"] == pytest.approx(
            (doc["runs"][0]["macro_f1"] + doc["runs"][1]["macro_f1"]) / 2)
        assert doc["best_cane_f1"] == {"model": "unet", "augment": "none"}
        assert Path(runs["_dir"], doc["figure"]).is_file()
    if case == "demo":
        assert Path(runs["_dir"], doc["report_html"]).is_file()
        assert [s["title"][:2] for s in doc["stages"]] == ["1.", "2.", "3.", "4.", "5.", "6.", "6b",
                                                            "7."]
