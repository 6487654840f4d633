"""Synthetic vine scans with full ground truth: the embedded default dataset.

    synthesize(out, n_scans, seed, preset="small", workers=1, overwrite=False,
               labelled_fraction=1.0, **overrides) -> Path
    generate_scan(index, seed, preset) -> format.Scan

Each scan: one Concord-like high-cordon vine (growth.py) with neighbours, trellis, ground
and the next row, meshed (mesh.py) and ray cast (render.py) from two rectified stereo pairs
at seven slider positions (cameras.py). Scan `index` of seed `seed` is the same whatever
the number of workers (each scan draws from its own random stream, `scan_rng`).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vinedata import format as F
from vinedata.parallel import check_stop, check_workers, map_jobs

GENERATOR_VERSION = 6  # 6: the matcher matches the left border too (SGBMParams.pad_left);
#                        5: the matcher enlarges the columns alone, 3 x 3 window
#                        (SGBMParams.upsample_rows, upsampled_block_size); 4: the matcher runs
#                        on images enlarged twice below 1000 px (SGBMParams.upsample); 3: field
#                        pruning weights; 2: disparity/ holds the matcher's estimate; 1: the
#                        true disparity

PRESETS: dict[str, dict[str, Any]] = {
    # the real cameras' resolution
    "full": dict(width=2448, height=2048, tube_sides=10, step_m=0.015),
    # a quarter of it: the default, seconds per scan
    "small": dict(width=612, height=512, tube_sides=8, step_m=0.02),
    # tiny images for unit tests
    "test": dict(width=204, height=171, tube_sides=6, step_m=0.03),
}
COMMON = dict(
    density_kg_m3=None,  # filled from growth.CANE_DENSITY_KG_M3
    weight_noise_rel=0.03,  # scale and handling: about 3 % ...
    weight_noise_kg=0.02,  # ... plus 20 g (leaves, tendrils, wet canes)
    # what the measured pruning weight holds (vinedata.synth.weights; sources in the card)
    weight_model="field",  # field | volume (every one-year cane, generator version 2)
    density_cv=0.10,  # vine-to-vine spread of fresh cane density
    retain_rule="balanced",  # what the pruner leaves: balanced ("30 + 10") | spur | none
    internode_m=0.10,  # node spacing, for the nodes a rule keeps
    misassign_prob=0.15,  # a cane crossing into the other vine's space weighed with it
    polygon_epsilon_px=0.5,  # annotators' outlines are slightly simplified
    vigor=None,  # None: drawn per vine from Beta(2, 2)
    sign_rate=0.3,  # share of vines with a row sign on the post (a segmentation class)
)


def preset_params(preset: str, **overrides) -> dict[str, Any]:
    """The full parameter set of a preset with overrides applied."""
    from vinedata.synth.growth import CANE_DENSITY_KG_M3
    from vinedata.errors import VineError

    if preset not in PRESETS:
        raise VineError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    p = {**COMMON, "density_kg_m3": CANE_DENSITY_KG_M3, **PRESETS[preset], "preset": preset}
    unknown = set(overrides) - set(p)
    if unknown:
        raise VineError(f"unknown synth parameter(s): {', '.join(sorted(unknown))}")
    p.update(overrides)
    from vinedata.synth.weights import check_weight_params

    check_weight_params(p)
    return p


def scan_id(index: int) -> str:
    return f"scan{index:03d}"


def scan_rng(seed: int, index: int) -> np.random.Generator:
    """Independent stream per (seed, scan): results do not depend on worker scheduling."""
    return np.random.default_rng([int(seed), int(index), 0x5EED])


def instance_polygons(classes: np.ndarray, instances: np.ndarray, epsilon_px: float) -> list[dict]:
    """Per-instance polygons of one image, each outlined on its own crop (fast)."""
    from scipy import ndimage

    from vinedata.labels import mask_to_polygons

    inst = np.where(classes > 0, instances, 0)
    # background-class things (ground, wires) carry instance 0; foreground instance 0 cannot
    # occur because every labelled object has its own id >= 1
    out: list[dict] = []
    for i, sl in enumerate(ndimage.find_objects(inst), start=1):
        if sl is None:
            continue
        r0, c0 = max(sl[0].start - 1, 0), max(sl[1].start - 1, 0)
        crop = (slice(r0, sl[0].stop + 1), slice(c0, sl[1].stop + 1))
        m = inst[crop] == i
        polys = mask_to_polygons(np.where(m, classes[crop], 0).astype(np.uint8),
                                 np.where(m, i, 0).astype(np.int32), epsilon_px=epsilon_px)
        for p in polys:
            p["points"] = [[x + c0, y + r0] for x, y in p["points"]]
            p["holes"] = [[[x + c0, y + r0] for x, y in h] for h in p["holes"]]
        out += polys
    return out


MATCH_THREADS = 2  # matcher threads beside the renderer of `vine data synth` in one process
POOL_MATCH_THREADS = 1  # ... and in each of its --workers processes, which fill the cores


def _render_and_match(rc, cams: dict, p: dict, rng: np.random.Generator, matcher,
                      threads: int) -> tuple[dict[str, dict], dict[str, np.ndarray]]:
    """Both pairs rendered at every position, and the matcher's disparity of each image pair.

    As a release stores the lab's, `disparity/` holds the matcher's estimate, never the
    truth (which is truth/depth: fx * baseline / depth). With `threads` > 0 the matcher
    runs in that many threads while the next images render (OpenCV and most of the
    renderer's numpy work release the GIL), one OpenCV thread per match: SGBM's own threads
    cost a sixth more CPU for the same disparities (docs/synth.md, "The matcher beside the
    renderer"). `threads=0` matches each pair after it is rendered, in this thread on
    OpenCV's threads (the schedule before; benchmarks/bench_synth.py --serial). The
    disparities are the same.
    """
    from vinedata.clouds.stereo import match_disparity, opencv_threads
    from vinedata.synth.render import render_pair

    def match(c, left, right):
        return match_disparity(left, right, c["K"][0, 0], c["baseline"], matcher)

    renders = {}
    if threads <= 0:
        for pair in F.PAIRS:
            c = cams["pairs"][pair]
            renders[pair] = render_pair(rc, c["K"], c["baseline"], c["true"], p["width"],
                                        p["height"], rng)
        disparity = {pair: np.stack([match(cams["pairs"][pair], r["left"][k], r["right"][k])
                                     for k in range(F.N_POSITIONS)])
                     for pair, r in renders.items()}
        return renders, disparity
    pool = ThreadPoolExecutor(max_workers=threads)
    matches = {}
    try:
        with opencv_threads(1):
            for pair in F.PAIRS:
                c = cams["pairs"][pair]

                def submit(k, left, right, c=c, pair=pair):
                    matches[pair, k] = pool.submit(match, c, left, right)

                renders[pair] = render_pair(rc, c["K"], c["baseline"], c["true"], p["width"],
                                            p["height"], rng, on_position=submit)
            disparity = {pair: np.stack([matches[pair, k].result() for k in range(F.N_POSITIONS)])
                         for pair in F.PAIRS}
    finally:
        # an interrupted scan (Ctrl-C, an error) does not wait for matches not yet begun
        pool.shutdown(wait=True, cancel_futures=True)
    return renders, disparity


def generate_scan(index: int, seed: int, preset: str = "small",
                  labelled: Sequence[bool] | None = None, matcher=None,
                  match_threads: int = MATCH_THREADS,
                  **overrides) -> F.Scan:
    """Grow, mesh, place cameras, render, match and label one synthetic scan.

    `labelled`: 14 flags (side positions 0-6, then down) choosing which images carry
    labels; default all. `matcher`: the `vinedata.clouds.stereo.SGBMParams` whose
    disparity is stored (default: the defaults); `match_threads`: the threads it runs in
    beside the renderer (0: after rendering, the schedule before; the same disparities).
    The returned scan's `extra` holds the scene (for tests).
    """
    from vinedata.synth.cameras import rig
    from vinedata.synth.growth import build_scene, skeleton_arrays
    from vinedata.synth.render import build_raycaster
    from vinedata.synth.weights import measured_weight

    p = preset_params(preset, **overrides)
    rng = scan_rng(seed, index)
    vs = build_scene(rng, step=p["step_m"], vigor=p["vigor"], sign_rate=p["sign_rate"])
    cams = rig(rng, p["width"], p["height"])
    rc = build_raycaster(vs, p["tube_sides"])
    flags = np.ones(2 * F.N_POSITIONS, bool) if labelled is None else np.asarray(labelled, bool)
    cameras, images, labels, polygons = {}, {}, {}, {}
    t_cls, t_inst, t_depth, t_poses = {}, {}, {}, {}
    renders, disparity = _render_and_match(rc, cams, p, rng, matcher, match_threads)
    for pi, pair in enumerate(F.PAIRS):
        c = cams["pairs"][pair]
        r = renders[pair]
        cameras[pair] = F.Camera(K=c["K"], baseline_m=c["baseline"], width=p["width"],
                                 height=p["height"], poses=c["init"])
        images[pair] = {"left": r["left"], "right": r["right"]}
        lab = r["classes"].copy()
        polys = []
        for k in range(F.N_POSITIONS):
            if flags[pi * F.N_POSITIONS + k]:
                polys.append(F.encode_json(instance_polygons(
                    r["classes"][k], r["instances"][k], p["polygon_epsilon_px"])))
            else:
                lab[k] = F.UNLABELLED
                polys.append("")
        labels[pair] = lab
        polygons[pair] = polys
        t_cls[pair], t_inst[pair], t_depth[pair] = r["classes"], r["instances"], r["depth"]
        t_poses[pair] = c["true"]
    sk = skeleton_arrays(vs.tubes)
    vp = vs.params
    measured, weighed = measured_weight(vs.tubes, vp["vine_spacing_m"], rng, p)
    attrs = {
        F.A_PRUNING_WEIGHT: measured,
        F.A_POLE_DISTANCE: cams["pole_distance_m"],
        "vigor": vp["vigor"],
        **weighed,
        "cane_length_m": vp["cane_length_m"],
        "n_canes": int(vp["n_canes"]),
        "n_neighbour_canes": int(vp["n_neighbour_canes"]),
        "cordon_height_m": vp["cordon_height_m"],
        "vine_spacing_m": vp["vine_spacing_m"],
        "row_spacing_m": vp["row_spacing_m"],
        "n_leaves": int(vp["n_leaves"]),
        "has_sign": bool(vp["has_sign"]),
        "slider_yaw_deg": math.degrees(cams["yaw_rad"]),
        "vine": int(index),
        "seed": int(seed),
        "preset": preset,
    }
    return F.Scan(
        scan_id=scan_id(index), attrs=attrs, cameras=cameras, images=images,
        disparity=disparity, labels=labels, polygons=polygons,
        truth=F.Truth(skeleton=sk, classes=t_cls, instances=t_inst, depth=t_depth, poses=t_poses),
        extra={"scene": vs, "raycaster_mesh": (rc.vertices, rc.triangles)},
    )


def labelled_plan(n_scans: int, seed: int, fraction: float) -> np.ndarray:
    """(n_scans, 14) flags: exactly round(fraction * images) labelled images, chosen at random."""
    from vinedata.errors import VineError

    if not 0.0 <= fraction <= 1.0 or math.isnan(fraction):
        raise VineError(f"--labelled-fraction must be in [0, 1], got {fraction}")
    total = n_scans * 2 * F.N_POSITIONS
    flags = np.zeros(total, bool)
    k = int(round(fraction * total))
    flags[np.random.default_rng([int(seed), 0x1ABE1]).permutation(total)[:k]] = True
    return flags.reshape(n_scans, 2 * F.N_POSITIONS)


def _worker(args: tuple) -> F.Scan:
    index, seed, preset, flags, overrides, match_threads = args
    scan = generate_scan(index, seed, preset, labelled=flags, match_threads=match_threads,
                         **overrides)
    scan.extra = {}  # the scene does not need to travel back to the writer
    return scan


def synthesize(out: str | os.PathLike, n_scans: int, seed: int, preset: str = "small",
               workers: int = 1, overwrite: bool = False, labelled_fraction: float = 1.0,
               progress: bool = False, **overrides) -> Path:
    """Render `n_scans` scans into a dataset file, written atomically; returns its path."""
    from vinedata.atomic import check_writable
    from vinedata.errors import VineError
    from vinedata.progress import progress as bar
    from vinedata.store import DatasetWriter

    if n_scans < 1:
        raise VineError(f"--scans must be at least 1, got {n_scans}")
    check_workers(workers)
    out = check_writable(out, overwrite)
    params = preset_params(preset, **overrides)
    plan = labelled_plan(n_scans, seed, labelled_fraction)
    from vinedata.clouds.stereo import SGBMParams

    record = {"generator": "vinedata.synth", "generator_version": GENERATOR_VERSION,
              "n_scans": n_scans, "seed": seed, "labelled_fraction": labelled_fraction,
              **params, "matcher": SGBMParams().to_dict()}
    threads = MATCH_THREADS if workers == 1 else POOL_MATCH_THREADS
    jobs = [(i, seed, preset, plan[i], overrides, threads) for i in range(n_scans)]
    with DatasetWriter(out, source="synthetic", params=record, overwrite=overwrite,
                       created_by="vine data synth") as w:
        # `with`: the bar ends before the error line, not after it at garbage collection
        with bar(total=n_scans, desc="synth", unit="scan", disable=not progress) as it:
            # workers (vinedata.parallel) ignore Ctrl-C: this process owns the file
            with closing(map_jobs(_worker, jobs, workers)) as scans:
                for scan in scans:
                    w.add_scan(scan)
                    check_stop()  # an interrupt swallowed while the scan was written
                    it.update()
    return out


__all__ = ["PRESETS", "generate_scan", "synthesize", "preset_params", "labelled_plan"]
