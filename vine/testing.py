"""The bad-input harness of the `vine` commands, shared by tests/test_cli_bad_inputs.py and
benchmarks/bad_inputs_table.py (which writes the table in docs/reliability.md).

`build_inputs` makes every bad (and a few good) input file once; each case of `CASES` runs
`vine.cli.main(argv)` in-process and `problems` lists what is wrong with the result: an
exit code of 0, more or less than one line on stderr, a line that does not name the offending
file or value, a traceback, or a protected file that changed.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- inputs
def build_inputs(root: Path, synth_h5: str, tiny_h5: str) -> dict[str, str]:
    """Every bad (and a few good) input file the cases refer to, built once under `root`."""
    from vine.cli import main
    from vinedata.store import DatasetWriter

    root.mkdir(parents=True, exist_ok=True)
    p: dict[str, str] = {"synth": synth_h5, "tiny": tiny_h5, "root": str(root)}
    p["missing"] = str(root / "no-such-file.h5")
    p["missing_npy"] = str(root / "no-such-cloud.npy")
    p["missing_dir"] = str(root / "no-such-folder")
    rng = np.random.default_rng(0)
    (root / "corrupt.h5").write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    p["corrupt"] = str(root / "corrupt.h5")
    data = Path(tiny_h5).read_bytes()
    (root / "truncated.h5").write_bytes(data[: len(data) // 2])
    p["truncated"] = str(root / "truncated.h5")
    (root / "notes.txt").write_text("these are my notes, not a point cloud\n")
    p["txt"] = str(root / "notes.txt")
    (root / "empty.h5").write_bytes(b"")
    p["empty_file"] = str(root / "empty.h5")
    with DatasetWriter(root / "noscans.h5", source="synthetic", params={}) as _:
        pass
    p["noscans"] = str(root / "noscans.h5")

    # Derived files of the synthetic fixture, built with the commands themselves.
    p["clouds"] = str(root / "clouds.h5")
    p["skeletons"] = str(root / "skeletons.h5")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        assert main(["data", "clouds", synth_h5, p["clouds"], "--labels", "truth"]) == 0, err.getvalue()
        assert main(["skeleton", "batch", p["clouds"], p["skeletons"]]) == 0, err.getvalue()
    cdata = Path(p["clouds"]).read_bytes()
    (root / "clouds_truncated.h5").write_bytes(cdata[: len(cdata) // 2])
    p["clouds_truncated"] = str(root / "clouds_truncated.h5")

    # Point clouds.
    line = np.c_[np.linspace(0, 0.5, 200), np.zeros(200), np.linspace(0, 0.2, 200)]
    np.save(root / "good.npy", line.astype(np.float32))
    p["good_npy"] = str(root / "good.npy")
    np.save(root / "empty.npy", np.zeros((0, 3), np.float32))
    p["empty_npy"] = str(root / "empty.npy")
    np.save(root / "nan.npy", np.full((50, 3), np.nan, np.float32))
    p["nan_npy"] = str(root / "nan.npy")
    np.save(root / "inf.npy", np.full((50, 3), np.inf, np.float32))
    p["inf_npy"] = str(root / "inf.npy")
    np.save(root / "flat.npy", line[:, :2].astype(np.float32))
    p["n2_npy"] = str(root / "flat.npy")
    np.save(root / "strings.npy", np.array(["a", "b", "c"]))
    p["str_npy"] = str(root / "strings.npy")
    (root / "corrupt.npy").write_bytes(rng.integers(0, 256, 512, dtype=np.uint8).tobytes())
    p["corrupt_npy"] = str(root / "corrupt.npy")
    (root / "corrupt.ply").write_bytes(b"ply\nformat garbage\n" + bytes(range(256)))
    p["corrupt_ply"] = str(root / "corrupt.ply")
    (root / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\n"
                                    "property float x\nproperty float y\nproperty float z\nend_header\n")
    p["empty_ply"] = str(root / "empty.ply")
    (root / "empty.xyz").write_text("")
    p["empty_xyz"] = str(root / "empty.xyz")
    (root / "cloud.txt").write_text("1 2 3\n4 5 6\n")
    p["cloud_txt"] = str(root / "cloud.txt")

    # Skeleton files.
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        assert main(["skeleton", "run", p["good_npy"], str(root / "good.npz")]) == 0
    p["good_npz"] = str(root / "good.npz")
    (root / "corrupt.npz").write_bytes(rng.integers(0, 256, 1024, dtype=np.uint8).tobytes())
    p["corrupt_npz"] = str(root / "corrupt.npz")
    (root / "corrupt.json").write_text('{"nodes": [[0, 0, ')
    p["corrupt_json"] = str(root / "corrupt.json")
    np.savez(root / "wrong.npz", a=np.arange(3))
    p["wrong_npz"] = str(root / "wrong.npz")

    # Raw-layout folders.
    (root / "raw_empty").mkdir(exist_ok=True)
    p["raw_empty"] = str(root / "raw_empty")
    (root / "calib.yaml").write_text("rig: [unclosed\n")
    p["corrupt_calib"] = str(root / "calib.yaml")
    (root / "manifest.txt").write_text("not-a-sha  file.zip\n")
    p["bad_manifest"] = str(root / "manifest.txt")
    (root / "nonempty_out").mkdir(exist_ok=True)
    (root / "nonempty_out" / "keep.txt").write_text("keep me\n")
    p["nonempty_dir"] = str(root / "nonempty_out")
    p["nonempty_keep"] = str(root / "nonempty_out" / "keep.txt")
    (root / "ckpt.ckpt").write_bytes(rng.integers(0, 256, 2048, dtype=np.uint8).tobytes())
    p["corrupt_ckpt"] = str(root / "ckpt.ckpt")
    p["ckpt"] = str(ROOT / "training" / "checkpoints" / "unet-synth.ckpt")
    return p


def existing(root: Path, name: str, content: bytes = b"precious bytes: do not touch\n") -> str:
    """An existing output file whose bytes the case checks afterwards."""
    f = root / "existing" / name
    f.parent.mkdir(parents=True, exist_ok=True)
    f.write_bytes(content)
    return str(f)


# ----------------------------------------------------------------------------- cases
# (id, argv with {name} placeholders, text the error line must contain (placeholders too),
#  names of files that must be unchanged). "{out:NAME}" is a fresh output path that must not
#  appear; "{exists:NAME}" an existing output that must stay byte-identical.
CASES: list[tuple[str, list[str], str, list[str]]] = [
    # vine data synth
    ("data synth: existing output, no --overwrite", ["data", "synth", "--preset", "test", "--scans", "1", "{exists:s.h5}"], "{exists:s.h5}", []),
    ("data synth: output folder missing", ["data", "synth", "--preset", "test", "--scans", "1", "{missing_dir}/s.h5"], "{missing_dir}", []),
    ("data synth: --scans 0", ["data", "synth", "--preset", "test", "--scans", "0", "{out:s0.h5}"], "scans", []),
    ("data synth: --labelled-fraction 2", ["data", "synth", "--preset", "test", "--scans", "1", "--labelled-fraction", "2", "{out:s1.h5}"], "fraction", []),
    # vine data export-raw
    ("data export-raw: missing dataset", ["data", "export-raw", "{missing}", "{out:raw1}"], "{missing}", []),
    ("data export-raw: corrupt dataset", ["data", "export-raw", "{corrupt}", "{out:raw2}"], "{corrupt}", []),
    ("data export-raw: truncated dataset", ["data", "export-raw", "{truncated}", "{out:raw3}"], "{truncated}", []),
    ("data export-raw: clouds file as dataset", ["data", "export-raw", "{clouds}", "{out:raw4}"], "{clouds}", []),
    ("data export-raw: dataset with no scans", ["data", "export-raw", "{noscans}", "{out:raw5}"], "{noscans}", []),
    ("data export-raw: output folder not empty", ["data", "export-raw", "{tiny}", "{nonempty_dir}"], "{nonempty_dir}", ["{nonempty_keep}"]),
    # vine data download (offline: nothing is reachable)
    ("data download: unreachable --url", ["data", "download", "--url", "http://127.0.0.1:9/vine.zip", "--retries", "0", "{out:dl1}"], "127.0.0.1:9", []),
    ("data download: missing manifest file", ["data", "download", "--manifest", "{missing_dir}/m.txt", "--url", "http://127.0.0.1:9/", "--retries", "0", "{out:dl2}"], "{missing_dir}/m.txt", []),
    ("data download: malformed manifest", ["data", "download", "--manifest", "{bad_manifest}", "--url", "http://127.0.0.1:9/", "--retries", "0", "{out:dl3}"], "{bad_manifest}", []),
    ("data download: dest is a file", ["data", "download", "--url", "http://127.0.0.1:9/vine.zip", "--retries", "0", "{exists:dest}"], "{exists:dest}", []),
    # vine data convert
    ("data convert: missing raw folder", ["data", "convert", "{missing_dir}", "{out:conv1.h5}"], "{missing_dir}", []),
    ("data convert: empty raw folder", ["data", "convert", "{raw_empty}", "{out:conv2.h5}"], "{raw_empty}", []),
    ("data convert: raw is a file", ["data", "convert", "{txt}", "{out:conv3.h5}"], "{txt}", []),
    ("data convert: corrupt calibration", ["data", "convert", "{raw_empty}", "{out:conv4.h5}", "--calibration", "{corrupt_calib}"], "{corrupt_calib}", []),
    ("data convert: existing output, no --overwrite", ["data", "convert", "{raw_empty}", "{exists:conv.h5}"], "{exists:conv.h5}", []),
    # vine data info / check
    ("data info: missing file", ["data", "info", "{missing}"], "{missing}", []),
    ("data info: corrupt file", ["data", "info", "{corrupt}"], "{corrupt}", []),
    ("data info: truncated file", ["data", "info", "{truncated}"], "{truncated}", []),
    ("data info: empty (0-byte) file", ["data", "info", "{empty_file}"], "{empty_file}", []),
    ("data info: text file", ["data", "info", "{txt}"], "{txt}", []),
    ("data check: missing file", ["data", "check", "{missing}"], "{missing}", []),
    ("data check: corrupt file", ["data", "check", "{corrupt}"], "{corrupt}", []),
    ("data check: truncated file", ["data", "check", "{truncated}"], "{truncated}", []),
    ("data check: truncated clouds file", ["data", "check", "{clouds_truncated}"], "{clouds_truncated}", []),
    ("data check: text file", ["data", "check", "{txt}"], "{txt}", []),
    # vine data show
    ("data show: missing file", ["data", "show", "{missing}", "--out", "{out:show1}"], "{missing}", []),
    ("data show: corrupt file", ["data", "show", "{corrupt}", "--out", "{out:show2}"], "{corrupt}", []),
    ("data show: truncated file", ["data", "show", "{truncated}", "--out", "{out:show3}"], "{truncated}", []),
    ("data show: clouds file as dataset", ["data", "show", "{clouds}", "--out", "{out:show4}"], "{clouds}", []),
    ("data show: dataset with no scans", ["data", "show", "{noscans}", "--out", "{out:show5}"], "{noscans}", []),
    ("data show: unknown --scan", ["data", "show", "{tiny}", "--scan", "nope", "--out", "{out:show6}"], "nope", []),
    ("data show: --position 9", ["data", "show", "{tiny}", "--position", "9", "--out", "{out:show7}"], "position", []),
    # vine data clouds
    ("data clouds: missing dataset", ["data", "clouds", "{missing}", "{out:c1.h5}"], "{missing}", []),
    ("data clouds: corrupt dataset", ["data", "clouds", "{corrupt}", "{out:c2.h5}"], "{corrupt}", []),
    ("data clouds: truncated dataset", ["data", "clouds", "{truncated}", "{out:c3.h5}"], "{truncated}", []),
    ("data clouds: clouds file as dataset", ["data", "clouds", "{clouds}", "{out:c4.h5}"], "{clouds}", []),
    ("data clouds: dataset with no scans", ["data", "clouds", "{noscans}", "{out:c5.h5}"], "{noscans}", []),
    ("data clouds: corrupt --masks", ["data", "clouds", "{tiny}", "{out:c6.h5}", "--masks", "{corrupt}"], "{corrupt}", []),
    ("data clouds: dataset as --masks", ["data", "clouds", "{tiny}", "{out:c7.h5}", "--masks", "{synth}"], "{synth}", []),
    ("data clouds: unknown --scans id", ["data", "clouds", "{tiny}", "{out:c8.h5}", "--scans", "nope"], "nope", []),
    ("data clouds: existing output, no --overwrite", ["data", "clouds", "{tiny}", "{exists:c.h5}"], "{exists:c.h5}", []),
    # vine data export-pw
    ("data export-pw: missing dataset", ["data", "export-pw", "{missing}", "{clouds}", "{out:pw1.h5}"], "{missing}", []),
    ("data export-pw: corrupt clouds", ["data", "export-pw", "{synth}", "{corrupt}", "{out:pw2.h5}"], "{corrupt}", []),
    ("data export-pw: truncated clouds", ["data", "export-pw", "{synth}", "{clouds_truncated}", "{out:pw3.h5}"], "{clouds_truncated}", []),
    ("data export-pw: dataset as clouds", ["data", "export-pw", "{synth}", "{synth}", "{out:pw4.h5}"], "{synth}", []),
    ("data export-pw: clouds as dataset", ["data", "export-pw", "{clouds}", "{clouds}", "{out:pw5.h5}"], "{clouds}", []),
    ("data export-pw: clouds of another dataset", ["data", "export-pw", "{tiny}", "{clouds}", "{out:pw6.h5}"], "{clouds}", []),
    ("data export-pw: corrupt --skeletons", ["data", "export-pw", "{synth}", "{clouds}", "{out:pw7.h5}", "--skeletons", "{corrupt}"], "{corrupt}", []),
    ("data export-pw: existing output, no --overwrite", ["data", "export-pw", "{synth}", "{clouds}", "{exists:pw.h5}"], "{exists:pw.h5}", []),
    # vine skeleton run
    ("skeleton run: missing cloud", ["skeleton", "run", "{missing_npy}", "{out:r1.npz}"], "{missing_npy}", []),
    ("skeleton run: corrupt .npy", ["skeleton", "run", "{corrupt_npy}", "{out:r2.npz}"], "{corrupt_npy}", []),
    ("skeleton run: corrupt .ply", ["skeleton", "run", "{corrupt_ply}", "{out:r3.npz}"], "{corrupt_ply}", []),
    ("skeleton run: .txt as cloud", ["skeleton", "run", "{cloud_txt}", "{out:r4.npz}"], "{cloud_txt}", []),
    ("skeleton run: clouds .h5 as cloud", ["skeleton", "run", "{clouds}", "{out:r5.npz}"], "{clouds}", []),
    ("skeleton run: empty .npy (0,3)", ["skeleton", "run", "{empty_npy}", "{out:r6.npz}"], "{empty_npy}", []),
    ("skeleton run: empty .ply", ["skeleton", "run", "{empty_ply}", "{out:r7.npz}"], "{empty_ply}", []),
    ("skeleton run: empty .xyz", ["skeleton", "run", "{empty_xyz}", "{out:r8.npz}"], "{empty_xyz}", []),
    ("skeleton run: all-NaN cloud", ["skeleton", "run", "{nan_npy}", "{out:r9.npz}"], "{nan_npy}", []),
    ("skeleton run: all-inf cloud", ["skeleton", "run", "{inf_npy}", "{out:r10.npz}"], "{inf_npy}", []),
    ("skeleton run: (N,2) .npy", ["skeleton", "run", "{n2_npy}", "{out:r11.npz}"], "{n2_npy}", []),
    ("skeleton run: string .npy", ["skeleton", "run", "{str_npy}", "{out:r12.npz}"], "{str_npy}", []),
    ("skeleton run: unknown output suffix", ["skeleton", "run", "{good_npy}", "{out:r13.vtk}"], "r13.vtk", []),
    ("skeleton run: bad --param", ["skeleton", "run", "{good_npy}", "{out:r14.npz}", "--param", "nonsense"], "nonsense", []),
    ("skeleton run: unknown --param name", ["skeleton", "run", "{good_npy}", "{out:r15.npz}", "--param", "no_such=1"], "no_such", []),
    ("skeleton run: existing output, no --overwrite", ["skeleton", "run", "{good_npy}", "{exists:r.npz}"], "{exists:r.npz}", []),
    # vine skeleton batch
    ("skeleton batch: missing clouds", ["skeleton", "batch", "{missing}", "{out:b1.h5}"], "{missing}", []),
    ("skeleton batch: corrupt clouds", ["skeleton", "batch", "{corrupt}", "{out:b2.h5}"], "{corrupt}", []),
    ("skeleton batch: truncated clouds", ["skeleton", "batch", "{clouds_truncated}", "{out:b3.h5}"], "{clouds_truncated}", []),
    ("skeleton batch: dataset as clouds", ["skeleton", "batch", "{synth}", "{out:b4.h5}"], "{synth}", []),
    ("skeleton batch: unknown --scans id", ["skeleton", "batch", "{clouds}", "{out:b5.h5}", "--scans", "nope"], "nope", []),
    ("skeleton batch: --append to a corrupt file", ["skeleton", "batch", "{clouds}", "{exists:b_corrupt.h5}", "--append", "--method", "adtree"], "{exists:b_corrupt.h5}", []),
    ("skeleton batch: existing output, no --overwrite", ["skeleton", "batch", "{clouds}", "{exists:b.h5}"], "{exists:b.h5}", []),
    # vine skeleton evaluate
    ("skeleton evaluate: missing dataset", ["skeleton", "evaluate", "{missing}", "{clouds}"], "{missing}", []),
    ("skeleton evaluate: corrupt clouds", ["skeleton", "evaluate", "{synth}", "{corrupt}"], "{corrupt}", []),
    ("skeleton evaluate: truncated dataset", ["skeleton", "evaluate", "{truncated}", "{clouds}"], "{truncated}", []),
    ("skeleton evaluate: dataset as clouds", ["skeleton", "evaluate", "{synth}", "{synth}"], "{synth}", []),
    ("skeleton evaluate: clouds as dataset", ["skeleton", "evaluate", "{clouds}", "{clouds}"], "{clouds}", []),
    ("skeleton evaluate: corrupt --masks", ["skeleton", "evaluate", "{synth}", "{clouds}", "--masks", "{corrupt}"], "{corrupt}", []),
    ("skeleton evaluate: clouds of another dataset", ["skeleton", "evaluate", "{tiny}", "{clouds}"], "{clouds}", []),
    ("skeleton evaluate: unknown method", ["skeleton", "evaluate", "{synth}", "{clouds}", "--methods", "nope"], "nope", []),
    # vine skeleton show
    ("skeleton show: missing skeleton", ["skeleton", "show", "{missing_npy}", "--out", "{out:v1.png}"], "{missing_npy}", []),
    ("skeleton show: corrupt .npz", ["skeleton", "show", "{corrupt_npz}", "--out", "{out:v2.png}"], "{corrupt_npz}", []),
    ("skeleton show: .npz without skeleton arrays", ["skeleton", "show", "{wrong_npz}", "--out", "{out:v3.png}"], "{wrong_npz}", []),
    ("skeleton show: truncated .json", ["skeleton", "show", "{corrupt_json}", "--out", "{out:v4.png}"], "{corrupt_json}", []),
    ("skeleton show: .txt as skeleton", ["skeleton", "show", "{txt}", "--out", "{out:v5.png}"], "{txt}", []),
    ("skeleton show: corrupt skeletons .h5", ["skeleton", "show", "{corrupt}", "--out", "{out:v6.png}"], "{corrupt}", []),
    ("skeleton show: clouds .h5 as skeletons", ["skeleton", "show", "{clouds}", "--out", "{out:v7.png}"], "{clouds}", []),
    ("skeleton show: unknown --method", ["skeleton", "show", "{skeletons}", "--method", "nope", "--out", "{out:v8.png}"], "nope", []),
    ("skeleton show: corrupt --cloud", ["skeleton", "show", "{good_npz}", "--cloud", "{corrupt_npy}", "--out", "{out:v9.png}"], "{corrupt_npy}", []),
    ("skeleton show: existing output, no --overwrite", ["skeleton", "show", "{good_npz}", "--out", "{exists:v.png}"], "{exists:v.png}", []),
    # vine skeleton canes
    ("skeleton canes: missing skeletons", ["skeleton", "canes", "{missing}", "{out:k1.h5}"], "{missing}", []),
    ("skeleton canes: corrupt skeletons", ["skeleton", "canes", "{corrupt}", "{out:k2.h5}"], "{corrupt}", []),
    ("skeleton canes: truncated .h5", ["skeleton", "canes", "{truncated}", "{out:k3.h5}"], "{truncated}", []),
    ("skeleton canes: clouds .h5 as skeletons", ["skeleton", "canes", "{clouds}", "{out:k4.h5}"], "{clouds}", []),
    ("skeleton canes: spur nodes out of range", ["skeleton", "canes", "{skeletons}", "{out:k5.h5}", "--nodes", "0"], "nodes", []),
    ("skeleton canes: balanced without weights", ["skeleton", "canes", "{skeletons}", "{out:k6.h5}", "--rule", "balanced"], "--pruning-weights", []),
    ("skeleton canes: malformed --pruning-weights", ["skeleton", "canes", "{skeletons}", "{out:k7.h5}", "--rule", "balanced", "--pruning-weights", "{txt}"], "{txt}", []),
    ("skeleton canes: unknown output suffix", ["skeleton", "canes", "{skeletons}", "{out:k8.txt}"], "k8.txt", []),
    ("skeleton canes: existing output, no --overwrite", ["skeleton", "canes", "{skeletons}", "{exists:k.h5}"], "{exists:k.h5}", []),
    # vine vigor evaluate
    ("vigor evaluate: missing dataset", ["vigor", "evaluate", "{missing}", "--clouds", "{clouds}"], "{missing}", []),
    ("vigor evaluate: corrupt clouds", ["vigor", "evaluate", "{synth}", "--clouds", "{corrupt}"], "{corrupt}", []),
    ("vigor evaluate: dataset as clouds", ["vigor", "evaluate", "{synth}", "--clouds", "{synth}"], "{synth}", []),
    ("vigor evaluate: clouds as dataset", ["vigor", "evaluate", "{clouds}", "--clouds", "{clouds}"], "{clouds}", []),
    ("vigor evaluate: truncated dataset", ["vigor", "evaluate", "{truncated}", "--clouds", "{clouds}"], "{truncated}", []),
    ("vigor evaluate: corrupt --skeletons", ["vigor", "evaluate", "{synth}", "--clouds", "{clouds}", "--skeletons", "{corrupt}"], "{corrupt}", []),
    ("vigor evaluate: corrupt --masks", ["vigor", "evaluate", "{synth}", "--clouds", "{clouds}", "--masks", "{corrupt}"], "{corrupt}", []),
    ("vigor evaluate: clouds of another dataset", ["vigor", "evaluate", "{tiny}", "--clouds", "{clouds}"], "{clouds}", []),
    ("vigor evaluate: too few vines for splits", ["vigor", "evaluate", "{synth}", "--clouds", "{clouds}"], "{synth}", []),
    # vine vigor fit / compare (learned predictors)
    ("vigor fit: missing export", ["vigor", "fit", "--config", "pointnet", "--data.path", "{missing}"], "{missing}", []),
    ("vigor fit: dataset as export", ["vigor", "fit", "--config", "pointnet", "--data.path", "{synth}"], "{synth}", []),
    ("vigor fit: corrupt export", ["vigor", "fit", "--config", "pointnet", "--data.path", "{corrupt}"], "{corrupt}", []),
    ("vigor compare: missing export", ["vigor", "compare", "{missing}"], "{missing}", []),
    ("vigor compare: clouds as export", ["vigor", "compare", "{clouds}"], "{clouds}", []),
    ("vigor compare: unknown config", ["vigor", "compare", "{clouds}", "--configs", "nosuch"], "nosuch", []),
]

# `vine train predict` imports torch and Lightning (seconds each): slow cases.
TRAIN_CASES = [
    ("train predict: missing checkpoint", ["train", "predict", "--ckpt_path", "{missing_dir}/m.ckpt", "--data.path", "{tiny}", "--out", "{out:m1.h5}"], "{missing_dir}/m.ckpt", []),
    ("train predict: corrupt checkpoint", ["train", "predict", "--ckpt_path", "{corrupt_ckpt}", "--data.path", "{tiny}", "--out", "{out:m2.h5}"], "{corrupt_ckpt}", []),
    # with the shipped checkpoint
    ("train predict: corrupt dataset", ["train", "predict", "--ckpt_path", "{ckpt}", "--data.path", "{corrupt}", "--out", "{out:m3.h5}"], "{corrupt}", []),
    ("train predict: truncated dataset", ["train", "predict", "--ckpt_path", "{ckpt}", "--data.path", "{truncated}", "--out", "{out:m4.h5}"], "{truncated}", []),
    ("train predict: clouds file as dataset", ["train", "predict", "--ckpt_path", "{ckpt}", "--data.path", "{clouds}", "--out", "{out:m5.h5}"], "{clouds}", []),
    ("train predict: dataset with no scans", ["train", "predict", "--ckpt_path", "{ckpt}", "--data.path", "{noscans}", "--out", "{out:m6.h5}"], "{noscans}", []),
    ("train predict: existing output, no --overwrite", ["train", "predict", "--ckpt_path", "{ckpt}", "--data.path", "{tiny}", "--out", "{exists:m.h5}"], "{exists:m.h5}", []),
    ("train predict: scale out of range", ["train", "predict", "--ckpt_path", "{ckpt}", "--data.path", "{tiny}", "--out", "{out:m7.h5}", "--scale", "0"], "--scale", []),
    ("train quantize: missing checkpoint", ["train", "quantize", "{missing_dir}/m.ckpt", "{tiny}", "{out:q1.ckpt}"], "{missing_dir}/m.ckpt", []),
    ("train quantize: corrupt checkpoint", ["train", "quantize", "{corrupt_ckpt}", "{tiny}", "{out:q2.ckpt}"], "{corrupt_ckpt}", []),
    ("train quantize: truncated calibration dataset", ["train", "quantize", "{ckpt}", "{truncated}", "{out:q3.ckpt}"], "{truncated}", []),
    ("train quantize: clouds file as calibration dataset", ["train", "quantize", "{ckpt}", "{clouds}", "{out:q4.ckpt}"], "{clouds}", []),
    ("train quantize: no calibration images", ["train", "quantize", "{ckpt}", "{tiny}", "{out:q5.ckpt}", "--images", "0"], "--images", []),
    ("train quantize: existing output, no --overwrite", ["train", "quantize", "{ckpt}", "{tiny}", "{exists:q.ckpt}"], "{exists:q.ckpt}", []),
]


# ----------------------------------------------------------------------------- running
def expand(argv: list[str], inputs: dict[str, str], outdir: Path) -> tuple[list[str], list[str], dict[str, bytes]]:
    """Fill placeholders; returns argv, fresh outputs that must not appear, protected files' bytes."""
    fresh: list[str] = []
    protected: dict[str, bytes] = {}
    out = []
    for a in argv:
        if "{out:" in a:
            name = a[a.index("{out:") + 5:a.index("}")]
            path = str(outdir / name)
            fresh.append(path)
            a = path
        elif "{exists:" in a:
            name = a[a.index("{exists:") + 8:a.index("}")]
            path = existing(outdir, name)
            protected[path] = Path(path).read_bytes()
            a = path
        else:
            a = a.format(**inputs)
        out.append(a)
    return out, fresh, protected


def run_vine(argv: list[str]) -> tuple[int, str, str | None]:
    """(exit code, stderr, traceback text if an exception escaped main) of one in-process run."""
    from vine.cli import main

    err = io.StringIO()
    tb = None
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else 1
        except BaseException:  # noqa: BLE001 - what escaped is the finding
            tb = traceback.format_exc()
            rc = None
    return rc, err.getvalue(), tb


def stderr_lines(text: str) -> list[str]:
    """Lines the user sees; tqdm redraws (carriage returns) collapse into their last state."""
    return [ln.split("\r")[-1] for ln in text.splitlines() if ln.split("\r")[-1].strip()]


def is_progress_bar(line: str) -> bool:
    """A tqdm bar's line (its elapsed-time bracket): shown while work runs, not an error."""
    return re.search(r"\[\d+:\d\d(:\d\d)?[<,]", line) is not None


def run_case(case, inputs: dict[str, str], outdir: Path) -> dict:
    """Run one case; returns what the table and the assertions need."""
    cid, argv, needle, protect = case
    outdir.mkdir(parents=True, exist_ok=True)
    argv, fresh, protected = expand(argv, inputs, outdir)
    for p in protect:
        path = p.format(**inputs)
        protected[path] = Path(path).read_bytes()
    for k, v in _named(argv, case[1]):
        needle = needle.replace("{" + k + "}", v)
    needle = needle.format(**inputs)
    rc, err, tb = run_vine(argv)
    lines = stderr_lines(err)
    damaged = [p for p, b in protected.items() if not Path(p).is_file() or Path(p).read_bytes() != b]
    appeared = [p for p in fresh if os.path.exists(p)]
    strays = [str(q) for q in outdir.rglob("*.part")] + [str(q) for q in outdir.rglob(".*.tmp")]
    return {"id": cid, "argv": argv, "rc": rc, "lines": lines, "traceback": tb, "needle": needle,
            "damaged": damaged, "appeared": appeared, "strays": strays}


def _named(argv: list[str], template: list[str]):
    """Map '{out:x}'/'{exists:x}' placeholders to the paths they became (for the needle)."""
    for a, t in zip(argv, template):
        if t.startswith("{out:") or t.startswith("{exists:"):
            yield t[1:-1], a


def problems(r: dict) -> list[str]:
    """Why a case's result is not a clean refusal (empty list: it is)."""
    bad = []
    if r["traceback"]:
        bad.append("traceback: " + r["traceback"].strip().splitlines()[-1])
    if r["rc"] in (0, None):
        bad.append(f"exit code {r['rc']}")
    if len(r["lines"]) != 1:
        bad.append(f"{len(r['lines'])} stderr lines")
    if any("Traceback" in ln for ln in r["lines"]):
        bad.append("traceback on stderr")
    if r["lines"] and r["needle"] not in r["lines"][-1]:
        bad.append(f"error line does not name {r['needle']!r}")
    for k in ("damaged", "appeared", "strays"):
        if r[k]:
            bad.append(f"{k}: {r[k]}")
    return bad




# ----------------------------------------------------------------------------- interrupted runs
VINE = [sys.executable, "-m", "vine.cli"]

INTERRUPTS = [
    # (id, argv after `vine`, output name) -- each runs long enough to be caught mid-write
    ("data synth", ["data", "synth", "--preset", "test", "--scans", "6", "{out}"], "s.h5"),
    ("data clouds", ["data", "clouds", "{synth}", "{out}", "--labels", "truth"], "c.h5"),
]


def run_until_part(argv: list[str], outdir: Path, sig: int) -> tuple[int, str]:
    """Start `vine argv`, wait until its temporary output exists, send `sig`; (rc, stderr)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(VINE + argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60 and proc.poll() is None:
        # past the imports and the first scan: the temporary file holds data
        if any(q.stat().st_size > 100_000 for q in outdir.glob(".*.part")):
            break
        time.sleep(0.05)
    if proc.poll() is not None:
        raise RuntimeError(f"vine {' '.join(argv)} finished before it could be interrupted")
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err


# ----------------------------------------------------------------------------- failed writes
FULL_DISK = [
    # (id, argv; {out} is an existing file on a full 1 MiB filesystem)
    ("data synth", ["data", "synth", "--preset", "test", "--scans", "2", "--overwrite", "{out}"], "s.h5"),
    ("data clouds", ["data", "clouds", "{synth}", "{out}", "--labels", "truth", "--overwrite"], "c.h5"),
    ("data export-pw", ["data", "export-pw", "{synth}", "{clouds}", "{out}", "--overwrite"], "pw.h5"),
    ("skeleton batch", ["skeleton", "batch", "{clouds}", "{out}", "--overwrite"], "k.h5"),
    ("skeleton run", ["skeleton", "run", "{good_npy}", "{out}", "--overwrite"], "r.npz"),
    ("skeleton run .ply", ["skeleton", "run", "{good_npy}", "{out}", "--overwrite"], "r.ply"),
    ("skeleton show", ["skeleton", "show", "{good_npz}", "--cloud", "{good_npy}", "--out", "{out}", "--overwrite"], "v.png"),
]


def fill(mnt: Path, leave: int) -> None:
    """Fill the filesystem at `mnt` until about `leave` bytes are free."""
    import shutil

    free = shutil.disk_usage(mnt).free
    with open(mnt / "filler", "wb") as f:
        f.write(b"\0" * max(0, free - leave))
