"""Shards, `vine data merge`, and per-scan work on Dask (`--scheduler`), on 3 synthetic scans.

Known answers: shards written by the per-scan writers and merged equal a single run's file,
scan by scan (`vinedata.shards.scan_differences`), and `vine data check` accepts them; a real
2-worker LocalCluster gives the process pool's skeletons; every bad merge input is one line,
exit 2, and no output (an existing one untouched).
"""

from __future__ import annotations

import json
import os
import shutil
from functools import partial
from pathlib import Path

import h5py
import numpy as np
import pytest

from vine.cli import main as vine
from vinedata import format as F
from vinedata.distributed import plan_shards, run_sharded, shard_folder, split_scans
from vinedata.shards import SHARD, scan_differences, shard_record
from vinedata.validate import validate

PARAMS = {}  # the graph method's defaults


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """3 test-preset scans, their clouds, and single-run skeletons, clouds and masks files."""
    from vinedata.clouds.fusion import build_clouds
    from vinedata.masks import write_masks_file
    from vinedata.store import VineFile
    from vinedata.synth import synthesize

    from skeleton.batch import write_skeletons

    d = tmp_path_factory.mktemp("dist")
    ds = str(synthesize(d / "x.h5", n_scans=3, seed=0, preset="test"))
    clouds = str(build_clouds(ds, d / "c.h5", labels="truth", register=False, pixel_step=2,
                              progress=False))
    with VineFile(ds) as vf:
        ids = vf.scan_ids
        masks = {s.scan_id: {pair: s.truth_classes(pair) for pair in s.pairs} for s in vf.scans()}
    write_masks_file(d / "m.h5", ds, masks, params={"constructed": True})
    write_skeletons(clouds, d / "s.h5", ids, "graph", PARAMS, "graph", progress=False)
    return {"dir": d, "dataset": ds, "clouds": clouds, "skeletons": str(d / "s.h5"),
            "masks_single": str(d / "m.h5"), "masks": masks, "ids": ids}


def skeleton_shards(made, folder: Path, n: int = 3, params=PARAMS, key: str = "k") -> list[str]:
    """The run's scans in `n` shards, each written by the batch writer as a task would."""
    from skeleton.batch import write_skeletons

    folder.mkdir(exist_ok=True)
    paths = []
    for i, part in enumerate(split_scans(made["ids"], n)):
        p = folder / f"sk{i}.h5"
        write_skeletons(made["clouds"], p, part, "graph", params, "graph", progress=False,
                        shard=shard_record(i, n, made["ids"], key))
        paths.append(str(p))
    return paths


def vine_run(argv, capsys):
    rc = vine(argv)
    out, err = capsys.readouterr()
    return rc, out, [ln for ln in err.splitlines() if ln.strip()]


# ---------------------------------------------------------------------------- merge: known answers
def test_merged_skeleton_shards_equal_the_single_run(made, tmp_path, capsys):
    shards = skeleton_shards(made, tmp_path / "shards")
    out = tmp_path / "merged.h5"
    rc, stdout, err = vine_run(["data", "merge", str(out), *shards, "--json"], capsys)
    assert rc == 0, err
    doc = json.loads(stdout)
    assert doc["kind"] == "skeletons" and doc["shards"] == 3 and doc["scans"] == made["ids"]
    assert scan_differences(made["skeletons"], out) == []
    assert validate(out) == []
    assert vine_run(["data", "check", str(out)], capsys)[0] == 0
    with h5py.File(out) as f:
        params = json.loads(f.attrs[F.A_PARAMS])
    assert SHARD not in params and params["methods"]["graph"]["scans"] == made["ids"]


def test_merged_clouds_and_masks_shards_equal_the_single_run(made, tmp_path, capsys):
    from vinedata.clouds.fusion import build_clouds
    from vinedata.masks import write_masks_file

    ids, d = made["ids"], tmp_path
    single = build_clouds(made["dataset"], d / "c1.h5", labels="truth", register=False,
                          pixel_step=2, scans=ids[:2], progress=False)
    clouds = [str(build_clouds(made["dataset"], d / f"c1-{i}.h5", labels="truth",
                               register=False, pixel_step=2, scans=[sid], progress=False,
                               shard=shard_record(i, 2, ids[:2], "k")))
              for i, sid in enumerate(ids[:2])]
    masks = []
    for i, part in enumerate(split_scans(ids, 2)):
        masks.append(str(write_masks_file(
            d / f"m-{i}.h5", made["dataset"], {s: made["masks"][s] for s in part},
            params={"constructed": True, SHARD: shard_record(i, 2, ids, "k")})))
    for kind, shards, want in (("clouds", clouds, single), ("masks", masks, made["masks_single"])):
        out = d / f"{kind}.h5"
        rc, _, err = vine_run(["data", "merge", str(out), *shards], capsys)
        assert rc == 0, err
        assert scan_differences(want, out) == [], kind
        assert validate(out, kind) == [], kind


# ---------------------------------------------------------------------------- merge: bad inputs
def _set_attr(path, name, value):
    with h5py.File(path, "a") as f:
        f.attrs[name] = value


def _other_params(made, shards, tmp):
    return shards[:2] + skeleton_shards(made, tmp / "other", params={"voxel_m": 0.01})[2:]


def _truncated(made, shards, tmp):
    with open(shards[1], "r+b") as f:
        f.truncate(os.path.getsize(shards[1]) // 2)
    return shards


def _masks_shard(made, tmp):
    from vinedata.masks import write_masks_file

    sid = made["ids"][2]
    return str(write_masks_file(tmp / "m2.h5", made["dataset"], {sid: made["masks"][sid]},
                                params={SHARD: shard_record(2, 3, made["ids"], "k")}))


def _copied(shards, i, tmp, edit=None):
    p = tmp / f"copy{i}.h5"
    shutil.copy(shards[i], p)
    if edit:
        edit(p)
    return str(p)


BAD = [
    ("a shard missing", lambda m, s, t: [s[0], s[2]],
     "shard 1 of 3 (shard-0001-of-0003.h5) missing"),
    ("a scan in two shards", lambda m, s, t: s + [_copied(s, 1, t)], "is in two shards"),
    ("a shard given twice", lambda m, s, t: s + [s[1]], "given twice"),
    ("another dataset", lambda m, s, t: s[:2] + [_copied(s, 2, t, lambda p: _set_attr(
        p, F.A_DATASET_SHA256, "0" * 64))], "made from a different dataset"),
    ("other parameters", _other_params, "different methods or parameters"),
    ("another kind", lambda m, s, t: s[:2] + [_masks_shard(m, t)], "a masks shard, but"),
    ("an old format", lambda m, s, t: s[:2] + [_copied(s, 2, t, lambda p: _set_attr(
        p, F.A_VERSION, 1))], "format version 1"),
    ("a truncated file", _truncated, "truncated or corrupt"),
    ("a single-run file", lambda m, s, t: [m["skeletons"]], "not a shard"),
    ("another run", lambda m, s, t: s[:2] + skeleton_shards(m, t / "run2", key="k2")[2:],
     "a shard of another run"),
]


@pytest.mark.parametrize("name,make,says", BAD, ids=[b[0].replace(" ", "_") for b in BAD])
def test_bad_merge_is_one_line_and_writes_nothing(made, tmp_path, capsys, name, make, says):
    shards = make(made, skeleton_shards(made, tmp_path / "shards"), tmp_path)
    before = {p: Path(p).read_bytes() for p in shards}
    out = tmp_path / "out.h5"
    rc, stdout, err = vine_run(["data", "merge", str(out), *shards], capsys)
    assert rc == 2 and len(err) == 1 and says in err[0], err
    assert err[0].startswith("vine data: error: ") and not out.exists()
    # an existing output, even with --overwrite, is untouched by a refused merge
    out.write_bytes(b"precious\n")
    rc, _, err = vine_run(["data", "merge", str(out), *shards, "--overwrite"], capsys)
    assert rc == 2 and len(err) == 1 and says in err[0], err
    assert out.read_bytes() == b"precious\n"
    assert {p: Path(p).read_bytes() for p in shards} == before
    assert not list(tmp_path.glob(".*.part"))


def test_merge_refuses_an_existing_output(made, tmp_path, capsys):
    shards = skeleton_shards(made, tmp_path / "shards")
    out = tmp_path / "out.h5"
    out.write_bytes(b"precious\n")
    rc, _, err = vine_run(["data", "merge", str(out), *shards], capsys)
    assert rc == 2 and len(err) == 1 and "exists; pass --overwrite" in err[0], err
    assert out.read_bytes() == b"precious\n"
    assert vine_run(["data", "merge", str(out), *shards, "--overwrite"], capsys)[0] == 0
    assert scan_differences(made["skeletons"], out) == []


# ---------------------------------------------------------------------------- Dask
def test_batch_on_a_local_cluster_equals_the_process_pool(made, tmp_path, capsys, monkeypatch):
    one, dask = tmp_path / "one.h5", tmp_path / "dask.h5"
    assert vine_run(["skeleton", "batch", made["clouds"], str(one), "--workers", "1"],
                    capsys)[0] == 0
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path / "sub")  # relative paths reach the workers as absolute ones
    rc, stdout, err = vine_run(["skeleton", "batch", os.path.relpath(made["clouds"]),
                                "../dask.h5", "--scheduler", "local", "--workers", "2",
                                "--shards", "3", "--json"], capsys)
    assert rc == 0, err
    assert [r["scan"] for r in json.loads(stdout)["scans"]] == made["ids"]
    assert scan_differences(one, dask) == []
    assert vine_run(["data", "check", str(dask)], capsys)[0] == 0
    assert sorted(os.listdir(tmp_path)) == ["dask.h5", "one.h5", "sub"]  # shard folder removed


@pytest.fixture(scope="module")
def cluster():
    """A running 2-worker scheduler, reached by its address as a remote one would be."""
    import logging

    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR) as c:
        yield c.scheduler_address


def test_resume_keeps_finished_shards_and_redoes_foreign_ones(made, tmp_path, capsys, cluster):
    from vinedata.atomic import sha256_file

    from skeleton.batch import run_description, write_shard

    out = tmp_path / "s.h5"
    describe = run_description("graph", PARAMS, "graph", sha256_file(made["clouds"]))
    tasks = plan_shards(out, made["ids"], 3, describe)
    shard_folder(out).mkdir()
    write_shard(tasks[1], clouds=made["clouds"], method="graph", params=PARAMS, name="graph",
                clouds_sha256=describe["clouds_sha256"])
    with h5py.File(tasks[1].path, "a") as f:  # a marker: its report says -1 s if reused
        params = json.loads(f.attrs[F.A_PARAMS])
        for row in params[SHARD]["report"]:
            row["seconds"] = -1.0
        f.attrs[F.A_PARAMS] = json.dumps(params)
    # a shard of another run (other parameters) where shard 2 belongs: not taken, redone
    other = plan_shards(out, made["ids"], 3, {**describe, "params": {"voxel_m": 0.01}})[2]
    write_shard(other, clouds=made["clouds"], method="graph", params={"voxel_m": 0.01},
                name="graph", clouds_sha256=describe["clouds_sha256"])
    # and an older run's shard of another count: removed with the folder
    shutil.copy(tasks[1].path, shard_folder(out) / "shard-0000-of-0005.h5")
    rc, stdout, err = vine_run(["skeleton", "batch", made["clouds"], str(out), "--scheduler",
                                cluster, "--shards", "3", "--json"], capsys)
    assert rc == 0, err
    seconds = {r["scan"]: r["seconds"] for r in json.loads(stdout)["scans"]}
    assert {s for s, sec in seconds.items() if sec == -1.0} == set(tasks[1].scans)
    assert scan_differences(made["skeletons"], out) == []
    assert not shard_folder(out).exists()
    # --keep-shards: the folder stays, a by-hand merge of it gives the same file
    rc, _, err = vine_run(["skeleton", "batch", made["clouds"], str(out), "--scheduler",
                           cluster, "--shards", "2", "--keep-shards", "--overwrite"], capsys)
    assert rc == 0, err
    kept = sorted(str(p) for p in shard_folder(out).iterdir())
    assert [Path(p).name for p in kept] == ["shard-0000-of-0002.h5", "shard-0001-of-0002.h5"]
    assert vine_run(["data", "merge", str(tmp_path / "again.h5"), *kept], capsys)[0] == 0
    assert scan_differences(out, tmp_path / "again.h5") == []


def die_once(marker: str, fn, task):
    """A task whose first try kills its worker process (the OOM killer, a lost node)."""
    if not os.path.exists(marker):
        Path(marker).touch()
        os._exit(1)
    return fn(task)


def test_a_killed_worker_is_replaced_and_its_shard_redone(made, tmp_path, cluster):
    from vinedata.atomic import sha256_file

    from skeleton.batch import run_description, write_shard

    digest = sha256_file(made["clouds"])
    fn = partial(write_shard, clouds=made["clouds"], method="graph", params=PARAMS,
                 name="graph", clouds_sha256=digest)
    out = tmp_path / "s.h5"
    run = run_sharded(partial(die_once, str(tmp_path / "died"), fn), made["ids"], out,
                      scheduler=cluster, describe=run_description("graph", PARAMS, "graph",
                                                                  digest),
                      shards=1, progress=False)
    assert (tmp_path / "died").exists() and run.shards == 1 and run.resumed == []
    assert scan_differences(made["skeletons"], out) == []
    assert sorted(os.listdir(tmp_path)) == ["died", "s.h5"]


def die(task):
    os._exit(1)


def test_a_shard_whose_workers_all_die_is_one_line(tmp_path):
    import dask
    import logging

    from dask.distributed import LocalCluster

    from vinedata.errors import VineError

    out = tmp_path / "s.h5"
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                         dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR) as c:
        with pytest.raises(VineError, match="every worker that ran this shard died"):
            run_sharded(die, ["a", "b"], out, scheduler=c.scheduler_address,
                        describe={}, shards=2, progress=False)
    assert os.listdir(tmp_path) == []


def test_unreachable_scheduler_is_one_line(made, tmp_path, capsys, monkeypatch):
    import socket

    import vinedata.distributed as D

    monkeypatch.setattr(D, "CONNECT_TIMEOUT_S", 1)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "s.h5"
    rc, _, err = vine_run(["skeleton", "batch", made["clouds"], str(out), "--scheduler",
                           f"tcp://127.0.0.1:{port}"], capsys)
    assert rc == 2 and len(err) == 1 and "no Dask scheduler answered within 1 s" in err[0], err
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("argv,says", [
    (["--shards", "2"], "--shards needs --scheduler"),
    (["--keep-shards"], "--keep-shards needs --scheduler"),
    (["--scheduler", "local", "--shards", "0"], "--shards must be >= 1"),
    (["--scheduler", "local", "--workers", "0"], "--workers must be >= 1"),
    (["--scheduler", "local", "--append"], "--append works without --scheduler only"),
])
def test_bad_dask_options_are_one_line(made, tmp_path, capsys, argv, says):
    rc, _, err = vine_run(["skeleton", "batch", made["clouds"], str(tmp_path / "s.h5"), *argv],
                          capsys)
    assert rc == 2 and len(err) == 1 and says in err[0], err
    assert os.listdir(tmp_path) == []


def test_clouds_on_a_local_cluster_equal_the_process_pool(made, tmp_path, capsys):
    out = tmp_path / "c.h5"
    rc, _, err = vine_run(["data", "clouds", made["dataset"], str(out), "--labels", "truth",
                           "--no-icp", "--pixel-step", "2", "--scheduler", "local",
                           "--workers", "2", "--shards", "2"], capsys)
    assert rc == 0, err
    assert scan_differences(made["clouds"], out) == []
    with h5py.File(out) as f:
        assert json.loads(f.attrs[F.A_PARAMS])["scans"] == made["ids"]
    assert np.array_equal(sorted(os.listdir(tmp_path)), ["c.h5"])


def _square(x: int) -> int:
    return x * x


def test_map_dask_redoes_the_job_of_a_killed_worker(tmp_path, cluster):
    from vinedata.distributed import map_dask

    marker = str(tmp_path / "died")
    got = sorted(map_dask(partial(die_once, marker, _square), [1, 2, 3], cluster))
    assert got == [1, 4, 9] and os.path.exists(marker)


def test_convert_on_dask_equals_the_process_pool(made, tmp_path, capsys, cluster):
    from vinedata.atomic import sha256_file
    from vinedata.release.convert import convert
    from vinedata.release.export import export_raw

    raw = export_raw(made["dataset"], tmp_path / "raw", progress=False)
    convert(raw, tmp_path / "pool.h5", progress=False)
    rc, _, err = vine_run(["data", "convert", str(raw), str(tmp_path / "dask.h5"),
                           "--scheduler", cluster], capsys)
    assert rc == 0, err
    assert sha256_file(tmp_path / "dask.h5") == sha256_file(tmp_path / "pool.h5")
    assert validate(tmp_path / "dask.h5") == []


def test_vigor_feature_pass_on_dask_equals_the_process_pool(made, cluster):
    from skeleton.vigor.features import feature_table

    pool = feature_table(made["dataset"], made["clouds"], made["skeletons"])
    dask = feature_table(made["dataset"], made["clouds"], made["skeletons"], scheduler=cluster)
    assert dask.scan_ids == pool.scan_ids == made["ids"]
    assert np.array_equal(dask.X, pool.X) and np.array_equal(dask.y, pool.y)
    assert np.array_equal(dask.cane_area_m2, pool.cane_area_m2)
