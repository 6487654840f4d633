"""Pole distance measured from the fused cloud: the paper's "average distance from the robot
to the central pole the vine grows on" (§IV-D), from data a real user has.

    post_column    the post points of the vine's own post: the tall slices along the rail
                   under the level top of the post nearest the slider's middle (a
                   neighbour's post may be in view; trunk or cordon points labelled post
                   end lower)
    central_post   where no slice is a tall column: the run of post points along the
                   slider nearest the slider's middle
    post_axis      the post's axis direction by PCA (the post is the vertical)
    silhouette_centre  its centre: the width along the rail is its diameter, the median
                   depth of its middle third the front surface (stereo sees only the
                   robot-facing side, and its noise runs along the rays, which pulls a
                   circle fit towards the camera; `centre="circle"` keeps that fit)
    pole_distance  mean over the side pair's slider positions of the horizontal distance,
                   across the rail, from the carriage (midway between the two cameras) to
                   the axis; the `pole` record of each scan of a clouds file

Where the class maps have (almost) no post, as masks of a model that labels the post as
cordon do, `tallest_column` finds it from the geometry instead: the post is the vine's
tallest vertical structure of old wood (it stands 15-35 cm above the cordon wire the trunk
ends at), so the band `COLUMN_TOP_M` below the top of the tallest column of post and cordon points near the
slider's middle is post alone. The record's `source` says which was used.

When the post was found that way, `post_cylinder` gives the cordon points within its radius
(+1 cm) of its axis, which `vine data clouds` relabels post (`relabel_post`, on by
default): they are not old wood, and would otherwise enter the skeleton input.

A scan where neither finds enough points gets a record with a NaN distance and the reason;
the consumers (`vine vigor`) turn it into one error line naming the scan. World z is up
(`vinedata.format`).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from vinedata import format as F

MIN_POST_POINTS = 50  # fewer cannot place a 5 cm-radius cylinder
METHOD = "post axis (PCA direction; centre from the width along the rail and the front depth) to the side carriage, across the rail"
RADIUS_RANGE_M = (0.01, 0.25)  # a circle outside this is not a post: fall back to the centroid
COLUMN_CELL_M = 0.02  # the horizontal grid in which vertical columns are found
COLUMN_MIN_SPAN_M = 0.5  # a column: points spanning at least this height in one cell
OLD_WOOD_REACH_M = 1.0  # post-labelled points off the post but this near it are old wood
POST_BIN_M = 0.01  # slices along the rail in which the post's top is found
POST_TOP_TOL_M = 0.08  # slices whose top is this much below the post's are not the post
COLUMN_TOP_M = (0.02, 0.14)  # the band below the tallest column's top kept as the post:
# under its cap (seen from above, a disc) and above the cordon (the post stands >= 15 cm
# above the wire the trunk and arms end at)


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


def post_column(post: np.ndarray, rail_point: np.ndarray, rail_dir: np.ndarray,
                bin_m: float = POST_BIN_M, top_tol_m: float = POST_TOP_TOL_M) -> np.ndarray:
    """Keep mask of the points of the post in front of the slider's middle, under its own top
    (all False when no slice of the points is a tall column).

    The points are cut in `bin_m` slices along the rail. Tall slices (a height span of
    `COLUMN_MIN_SPAN_M`) whose top (99th percentile of height) is within `top_tol_m` of the
    second highest such top are posts; the one nearest the slider's middle seeds the run,
    which grows over neighbouring slices level with that top. A post's cap is level across
    its width and nothing else of the vine reaches it: masks that label the trunk beside
    the post or the cordon along the wire post (the shipped UNet at `full` does both) give
    slices that end lower or are flat, which would otherwise widen the silhouette, and with
    it the fitted radius and the distance, by many centimetres.
    """
    p = np.asarray(post, np.float64)
    keep = np.zeros(len(p), bool)
    if not len(p):
        return keep
    h = rail_dir - (rail_dir @ Z_UP) * Z_UP
    h = h / (np.linalg.norm(h) + 1e-12)
    b = np.floor((p - rail_point) @ h / bin_m).astype(np.int64)
    bins, inv, counts = np.unique(b, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    # per-slice 1st and 99th percentiles of height (under a level top the 99th varies
    # least): heights sorted within slices, slices in order
    z = p[np.lexsort((p[:, 2], inv)), 2]
    start = np.r_[0, np.cumsum(counts)[:-1]]
    top = z[start + np.floor(0.99 * (counts - 1)).astype(np.int64)]
    bottom = z[start + np.floor(0.01 * (counts - 1)).astype(np.int64)]
    tall = (counts >= max(3, 0.1 * counts.max())) & (top - bottom >= COLUMN_MIN_SPAN_M)
    if not tall.any():
        return keep
    # the second highest top as the reference: one slice's noise does not set the bar
    floor = np.sort(top[tall])[-min(2, int(tall.sum()))] - top_tol_m
    ok = top >= floor
    posts = np.flatnonzero(tall & ok)
    seed = int(posts[np.argmin(np.abs((bins[posts] + 0.5) * bin_m))])

    def grow(i: int, step: int) -> int:
        # on to the next slice level with the top; one low slice between two level ones is
        # sampling noise (a percentile of ~100 heights), not the post's edge
        while True:
            for k in (1, 2):
                j = i + k * step
                if 0 <= j < len(bins) and bins[j] == bins[i] + k * step and ok[j]:
                    i = j
                    break
            else:
                return i

    keep[(inv >= grow(seed, -1)) & (inv <= grow(seed, 1))] = True
    return keep


def tallest_column(points: np.ndarray, rail_point: np.ndarray, rail_dir: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Keep masks (band, column): the COLUMN_TOP_M band under the top of the tallest
    vertical column of `points` (post and cordon points) among the columns of the run
    nearest the slider's middle, and that whole column (whose PCA gives the axis)."""
    p = np.asarray(points, np.float64)
    keep = np.zeros(len(p), bool)
    column = np.zeros(len(p), bool)
    if not len(p):
        return keep, column
    ij = np.floor(p[:, :2] / COLUMN_CELL_M).astype(np.int64)
    cells, inv = np.unique(ij, axis=0, return_inverse=True)
    inv = inv.ravel()
    n = len(cells)
    zmax = np.full(n, -np.inf)
    zmin = np.full(n, np.inf)
    np.maximum.at(zmax, inv, p[:, 2])
    np.minimum.at(zmin, inv, p[:, 2])
    tall = (zmax - zmin) >= COLUMN_MIN_SPAN_M
    if not tall.any():
        return keep, column
    cand = tall[inv]
    # the columns of the vine in front of the slider's middle, not a neighbour's
    near = central_post(p[cand], rail_point, rail_dir)
    idx = np.flatnonzero(cand)[near]
    top = np.percentile(p[idx, 2], 99)
    z = p[idx, 2]
    keep[idx[(z <= top - COLUMN_TOP_M[0]) & (z >= top - COLUMN_TOP_M[1])]] = True
    column[idx] = True
    return keep, column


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


Z_UP = np.array([0.0, 0.0, 1.0])  # the world's vertical (`vinedata.format`)


def post_axis(post: np.ndarray) -> np.ndarray:
    """Unit direction of a post's principal axis (PCA), pointing up."""
    p = np.asarray(post, np.float64)
    _, _, vt = np.linalg.svd(p - p.mean(0), full_matrices=False)
    axis = vt[0] / np.linalg.norm(vt[0])
    return axis if axis[2] >= 0 else -axis


def circle_centre(post: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, float, str]:
    """Axis point, radius and how, from a circle fit of the points projected across `axis`
    (the centroid where the circle is not a post's): the `centre="circle"` variant."""
    p = np.asarray(post, np.float64)
    mean = p.mean(0)
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    centre, radius = fit_circle(np.c_[(p - mean) @ e1, (p - mean) @ e2])
    if RADIUS_RANGE_M[0] <= radius <= RADIUS_RANGE_M[1]:
        return mean + centre[0] * e1 + centre[1] * e2, radius, "circle fit"
    return mean, radius, "centroid (circle fit failed)"


def silhouette_centre(post: np.ndarray, along: np.ndarray, across: np.ndarray
                      ) -> tuple[np.ndarray, float]:
    """Axis point and radius of a post seen from one side, robust to depth noise.

    Stereo error lies along the viewing rays (`across`); the post's width along the rail
    (`along`, the 1st to 99th percentile) is 2 r, and the median depth of the points in the
    middle third of that width is the front surface, r (times 0.985, the mean of the
    circle's depth over that third) in front of the axis. A circle fit to the same noisy
    half-shell is pulled towards the camera.
    """
    p = np.asarray(post, np.float64)
    mean = p.mean(0)
    s, t = (p - mean) @ along, (p - mean) @ across
    lo, hi = np.percentile(s, [1.0, 99.0])
    r = 0.5 * (hi - lo)
    sc = 0.5 * (hi + lo)
    mid = np.abs(s - sc) < 0.3 * r
    front = float(np.median(t[mid])) if mid.any() else float(np.median(t))
    return mean + sc * along + (front + 0.985 * r) * across, float(r)


def pole_distance(points: np.ndarray, classes: np.ndarray, poses: Mapping[str, np.ndarray],
                  baselines: Mapping[str, float], centre: str = "silhouette") -> dict:
    """A scan's pole record: `pole_distance_m` (NaN when it cannot be measured), `method`,
    `n_post_points` (of the central post), and the fitted axis or the `reason` it failed."""
    record = {F.A_POLE_DISTANCE: float("nan"), "method": METHOD, "n_post_points": 0}
    pair = "side" if "side" in poses else next(iter(poses), None)
    if pair is None:
        return {**record, "reason": "no camera poses"}
    points, classes = np.asarray(points, np.float64), np.asarray(classes)
    post = points[classes == F.POST]
    centres = carriage_centres(poses[pair], baselines[pair])
    rail = centres[-1] - centres[0]
    mid = centres.mean(0)
    rail_dir = rail / (np.linalg.norm(rail) + 1e-12)
    source = "post points"
    if len(post) >= MIN_POST_POINTS:
        column = post_column(post, mid, rail_dir)
        post = post[column] if column.sum() >= MIN_POST_POINTS \
            else post[central_post(post, mid, rail_dir)]
    if len(post) < MIN_POST_POINTS:
        wood = points[(classes == F.POST) | (classes == F.CORDON)]
        band, _ = tallest_column(wood, mid, rail_dir)
        column = wood[band]
        if len(column) < MIN_POST_POINTS:
            return {**record, "n_post_points": int(len(post)),
                    "reason": f"{len(post)} post points and no vertical column of post or "
                              f"cordon points to take for the post (at least "
                              f"{MIN_POST_POINTS} points needed)"}
        post, source = column, (f"{COLUMN_TOP_M[0]:g}-{COLUMN_TOP_M[1]:g} m below the top of "
                                f"the tallest post/cordon column (only {len(post)} post points)")
    # a short band has no principal axis of its own, and the column around it holds the
    # trunk too: the fallback takes the world's vertical
    up = post_axis(post) if source == "post points" else Z_UP
    # "horizontal" is across the post, the one vertical a cloud surely has
    along = rail - (rail @ up) * up
    along /= np.linalg.norm(along) + 1e-12
    across = np.cross(up, along)
    if (post.mean(0) - mid) @ across < 0:
        across = -across  # from the robot towards the post
    if centre == "circle":
        point, radius, how = circle_centre(post, up)
    else:
        (point, radius), how = silhouette_centre(post, along, across), "silhouette width and front depth"
    dist = np.abs((point - centres) @ across)
    # the post's top above the axis point (the band of the fallback starts below the top)
    top = float(np.max((post - point) @ up)) + (COLUMN_TOP_M[0] if source != "post points" else 0.0)
    return {**record, F.A_POLE_DISTANCE: float(dist.mean()), "n_post_points": int(len(post)),
            "source": source, "pair": pair, "axis_point": np.asarray(point).round(5).tolist(),
            "top_m": round(top, 4),
            "axis_direction": up.round(5).tolist(), "post_radius_m": round(radius, 5),
            "centre": how}


def post_offsets(points: np.ndarray, record: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """Per point, (distance out from the fitted post's surface, height above its top along
    the axis; 0 for records without `top_m`), or None when no pole was measured."""
    if not np.isfinite(record.get(F.A_POLE_DISTANCE, np.nan)) or "axis_point" not in record:
        return None
    a = np.asarray(record["axis_point"], np.float64)
    d = np.asarray(record["axis_direction"], np.float64)
    q = np.asarray(points, np.float64) - a
    along = q @ d
    radial = np.linalg.norm(q - np.outer(along, d), axis=1)
    above = along - float(record["top_m"]) if "top_m" in record else np.zeros(len(q))
    return radial - float(record["post_radius_m"]), above


CORDON_ON_POST_M = 0.01  # cordon points this near the post's surface (or inside it) are post


def _on_post(off: tuple[np.ndarray, np.ndarray], margin) -> np.ndarray:
    """Within `margin` (metres, scalar or per point) of the post's surface or inside it, and
    not more than `margin` above its top, from `post_offsets`."""
    out, above = off
    return (out <= margin) & (above <= margin)


def _near_post(off: tuple[np.ndarray, np.ndarray], record: dict, reach_m: float,
               margin_m: float) -> np.ndarray:
    """Off the post (`_on_post` with `margin_m`) but within `reach_m` of its axis."""
    return ~_on_post(off, margin_m) & (off[0] + float(record["post_radius_m"]) <= reach_m)


def post_cylinder(points: np.ndarray, record: dict, margin_m: float = CORDON_ON_POST_M) -> np.ndarray:
    """Mask of the points within `margin_m` of the fitted post's surface or inside it, up to
    `margin_m` above its top (`top_m` along the axis from `axis_point`; records without it:
    any height): the post as geometry found it."""
    off = post_offsets(points, record)
    return np.zeros(len(points), bool) if off is None else _on_post(off, margin_m)


def off_post(points: np.ndarray, record: dict, reach_m: float = OLD_WOOD_REACH_M,
             margin_m: float = CORDON_ON_POST_M) -> np.ndarray:
    """Mask of the points outside the fitted post (`post_cylinder` with `margin_m`) but
    within `reach_m` of its axis: where masks label the trunk or cordon beside the post as
    post, these are that old wood (a neighbour's post stands farther away)."""
    off = post_offsets(points, record)
    return np.zeros(len(points), bool) if off is None else _near_post(off, record, reach_m,
                                                                        margin_m)


CANE_ON_POST_M = 0.005  # cane points this near the post's surface lie on it (a cane's own
# points in front of the post stand out by up to its diameter, 5-10 mm)


def post_relabelling(points: np.ndarray, classes: np.ndarray, record: dict) -> np.ndarray:
    """The classes with what the measured post corrects (a new array; no pole: a copy).

    - Cordon points inside the fitted post or within 1 cm of its surface, up to its top
      (`post_cylinder`), and cane points within `CANE_ON_POST_M` (5 mm) of it become post.
      A cane pixel in front of the post takes the post's disparity in block matching (the
      post is textured, the cane a few pixels wide), and predicted masks call parts of the
      post cordon, or miss the post altogether: either way those points lie on the post,
      not on wood (on 12 `small` scans of the realistic path, 80-86 % of the cane and
      cordon points within 5 mm of its surface lie more than 1 cm from any true wood
      surface), and they would put a skeleton along the post. A real cane hanging against
      the post stands out by its diameter, hence the smaller margin for canes (1 cm cost
      cane instances: cane F1 0.760 -> 0.748 on those scans, 0.757 with 5 mm).
    - Where the post came from post points, the post points off it but near it
      (`off_post`: the trunk, the cordon along the wire, which masks at `full` call post)
      become cordon, so they reach the skeleton.
    """
    classes = np.array(classes, copy=True)
    off = post_offsets(points, record)
    if off is None:
        return classes
    # one set of offsets for both corrections (they are the costly part: a projection of
    # every point onto the axis)
    margin = np.select([classes == F.CORDON, classes == F.CANE], [CORDON_ON_POST_M, CANE_ON_POST_M],
                       -np.inf)
    on_post = _on_post(off, margin)
    if record.get("source", "post points") == "post points":
        classes[_near_post(off, record, OLD_WOOD_REACH_M, CORDON_ON_POST_M) & (classes == F.POST)] = F.CORDON
    classes[on_post] = F.POST
    return classes


__all__ = ["CANE_ON_POST_M", "CORDON_ON_POST_M", "MIN_POST_POINTS", "OLD_WOOD_REACH_M", "off_post", "post_offsets", "post_relabelling", "Z_UP", "carriage_centres", "central_post", "circle_centre", "post_column",
           "fit_circle", "pole_distance", "post_axis", "post_cylinder", "silhouette_centre",
           "tallest_column"]
