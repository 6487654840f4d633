"""Pole distance measured from the fused cloud: the paper's "average distance from the robot
to the central pole the vine grows on" (§IV-D), from data a real user has.

    central_post   the post points of the vine's own post: the run of post points along the
                   slider nearest the slider's middle (a neighbour's post may be in view)
    post_axis      the post's axis: its direction by PCA (the post is the vertical), its
                   centre by a circle fit of the points projected across it (stereo sees
                   only the robot-facing side, so the points' centroid lies about a radius
                   in front of the axis)
    pole_distance  mean over the side pair's slider positions of the horizontal distance,
                   across the rail, from the carriage (midway between the two cameras) to
                   the axis; the `pole` record of each scan of a clouds file

A scan without enough post points gets a record with a NaN distance and the reason; the
consumers (`vine vigor`) turn it into one error line naming the scan.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from vinedata import format as F

MIN_POST_POINTS = 50  # fewer cannot place a 5 cm-radius cylinder
METHOD = "post axis (PCA direction, circle-fit centre) to the side carriage, across the rail"
RADIUS_RANGE_M = (0.01, 0.25)  # a circle outside this is not a post: fall back to the centroid


def carriage_centres(poses: np.ndarray, baseline_m: float) -> np.ndarray:
    """(7, 3) world positions midway between a pair's cameras, from the left camera poses."""
    poses = np.asarray(poses, np.float64)
    return poses[:, :3, 3] + 0.5 * baseline_m * poses[:, :3, 0]


def central_post(post: np.ndarray, rail_point: np.ndarray, rail_dir: np.ndarray,
                 bin_m: float = 0.05) -> np.ndarray:
    """Keep mask of the post points whose run along the rail lies nearest `rail_point`."""
    s = (np.asarray(post, np.float64) - rail_point) @ rail_dir
    b = np.floor(s / bin_m).astype(np.int64)
    bins, counts = np.unique(b, return_counts=True)
    occupied = bins[counts >= max(3, 0.01 * len(s))]
    if not len(occupied):
        return np.ones(len(s), bool)
    runs = np.split(occupied, np.flatnonzero(np.diff(occupied) > 1) + 1)
    # the run whose centre lies nearest the slider's middle (s = 0)
    best = min(runs, key=lambda r: abs((r[0] + r[-1] + 1) * 0.5 * bin_m))
    return (b >= best[0]) & (b <= best[-1])


def fit_circle(xy: np.ndarray, iterations: int = 3) -> tuple[np.ndarray, float]:
    """Centre (2,) and radius of a least-squares circle (Kasa), refit after trimming points
    whose residual exceeds 3 median absolute deviations; points far from the median point
    (more than 4 times the median distance to it) are left out from the start."""
    xy = np.asarray(xy, np.float64)
    spread = np.linalg.norm(xy - np.median(xy, axis=0), axis=1)
    keep = spread <= 4.0 * np.median(spread) + 1e-9
    centre, radius = xy.mean(0), 0.0
    for _ in range(iterations):
        p = xy[keep]
        A = np.c_[2 * p, np.ones(len(p))]
        sol, *_ = np.linalg.lstsq(A, (p ** 2).sum(1), rcond=None)
        centre = sol[:2]
        radius = float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))
        res = np.abs(np.linalg.norm(xy - centre, axis=1) - radius)
        mad = np.median(res[keep]) + 1e-9
        new = res <= 3.0 * 1.4826 * mad
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    return centre, radius


def post_axis(post: np.ndarray) -> dict:
    """Axis point (3,), unit direction (3,) (pointing up the post's principal axis), radius
    and which centre was used, of one post's surface points."""
    p = np.asarray(post, np.float64)
    mean = p.mean(0)
    _, _, vt = np.linalg.svd(p - mean, full_matrices=False)
    axis = vt[0] / np.linalg.norm(vt[0])
    # an orthonormal frame across the axis
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    xy = np.c_[(p - mean) @ e1, (p - mean) @ e2]
    centre, radius = fit_circle(xy)
    if RADIUS_RANGE_M[0] <= radius <= RADIUS_RANGE_M[1]:
        point, how = mean + centre[0] * e1 + centre[1] * e2, "circle fit"
    else:
        point, how = mean, "centroid (circle fit failed)"
    return {"point": point, "direction": axis, "radius_m": radius, "centre": how}


def pole_distance(points: np.ndarray, classes: np.ndarray, poses: Mapping[str, np.ndarray],
                  baselines: Mapping[str, float]) -> dict:
    """A scan's pole record: `pole_distance_m` (NaN when it cannot be measured), `method`,
    `n_post_points` (of the central post), and the fitted axis or the `reason` it failed."""
    record = {F.A_POLE_DISTANCE: float("nan"), "method": METHOD, "n_post_points": 0}
    pair = "side" if "side" in poses else next(iter(poses), None)
    if pair is None:
        return {**record, "reason": "no camera poses"}
    post = np.asarray(points, np.float64)[np.asarray(classes) == F.POST]
    if len(post) < MIN_POST_POINTS:
        return {**record, "n_post_points": int(len(post)),
                "reason": f"{len(post)} post points (at least {MIN_POST_POINTS} needed)"}
    centres = carriage_centres(poses[pair], baselines[pair])
    rail = centres[-1] - centres[0]
    mid = centres.mean(0)
    sel = central_post(post, mid, rail / (np.linalg.norm(rail) + 1e-12))
    post = post[sel]
    if len(post) < MIN_POST_POINTS:
        return {**record, "n_post_points": int(len(post)),
                "reason": f"{len(post)} points on the central post (at least "
                          f"{MIN_POST_POINTS} needed)"}
    ax = post_axis(post)
    up = ax["direction"]
    # "horizontal" is across the post, the one vertical a cloud surely has
    along = rail - (rail @ up) * up
    across = np.cross(up, along / (np.linalg.norm(along) + 1e-12))
    dist = np.abs((ax["point"] - centres) @ across)
    return {**record, F.A_POLE_DISTANCE: float(dist.mean()), "n_post_points": int(len(post)),
            "pair": pair, "axis_point": ax["point"].round(5).tolist(),
            "axis_direction": up.round(5).tolist(), "post_radius_m": round(ax["radius_m"], 5),
            "centre": ax["centre"]}


__all__ = ["MIN_POST_POINTS", "carriage_centres", "central_post", "fit_circle", "pole_distance",
           "post_axis"]
