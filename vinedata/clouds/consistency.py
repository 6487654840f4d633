"""Multi-view consistency of a fused cloud: keep the points the other cameras agree with.

Block matching smears a thin cane into what lies behind it: a cane pixel takes the
background's disparity and becomes a point tens of centimetres behind the cane, still
labelled cane by its own image's mask. The other 13 images of the scan see that point from
elsewhere on the slider (and from the other pair); a real cane point falls on a plant pixel
in each of them (on the cane itself, or on whatever stands in front of it), a smeared
point falls on background. So:

    silhouette_votes   per point: in how many other images it lands inside the frame
                       (`seen`) and on a non-background pixel of that image's class map
                       (`hits`, the map dilated by `dilate_px` for pose and mask error)
    free_space_votes   per point: in how many other images it lies in front of the surface
                       that image's disparity sees there, by more than `tolerance` of its
                       depth (`violations`: had the point been real, that image would
                       have seen it instead)
    multiview_average  move each plant point to the mean of its observations by the other
                       images that agree with it (stereo noise averaged across views)
    fragment_filter    drop small isolated pieces of plant points (what the checks above
                       leave of a cane piece placed wholesale at a wrong depth)
    outlier_filter     open3d's statistical and radius outlier removal on the plant points
                       (single points the checks above let through)
    consistency_filter the three in one projection pass: keep plant points with hits >=
                       share * seen and at most `max_violations` violations (points no
                       other image sees, and background points, are kept), move them to
                       their multi-view mean

The class maps are the same the points' classes come from (predicted masks, labels or
truth), so the filter needs nothing a real user lacks; unlabelled images (255) abstain.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from vinedata import format as F
from vinedata.clouds.params import CloudParams
from vinedata.geometry import image_pixels

_D = CloudParams()  # the defaults of the checks below


def plant_mask(classes: np.ndarray) -> np.ndarray:
    """The points (or pixels) the checks judge: any class but background and unlabelled."""
    classes = np.asarray(classes)
    return (classes != F.BACKGROUND) & (classes != F.UNLABELLED)


def _plant_map(classes: np.ndarray, dilate_px: int) -> np.ndarray | None:
    """Non-background pixels of one class map, dilated; None for an unlabelled image."""
    classes = np.asarray(classes)
    if not (classes != F.UNLABELLED).any():
        return None
    fg = plant_mask(classes).astype(np.uint8)
    if dilate_px > 0:
        import cv2

        k = 2 * int(dilate_px) + 1
        fg = cv2.dilate(fg, np.ones((k, k), np.uint8))
    return fg.astype(bool)


def _nearest_disparity(disp: np.ndarray, radius: int) -> np.ndarray:
    """Largest disparity (nearest surface) within `radius` pixels; NaN where none is valid."""
    if radius <= 0:
        return disp
    import cv2

    filled = np.where(np.isfinite(disp), disp, -1.0).astype(np.float32)
    k = 2 * int(radius) + 1
    out = cv2.dilate(filled, np.ones((k, k), np.uint8))
    out[out < 0] = np.nan
    return out


@dataclass
class Votes:
    """What the other images say of each point (`multiview_votes`)."""

    hits: np.ndarray  # images that see it on a plant pixel
    seen: np.ndarray  # images it falls inside (with a class map)
    violations: np.ndarray  # images that see through it
    moved: np.ndarray  # the mean of it and its agreeing observations (N, 3)
    agree: np.ndarray  # images whose depth there agrees with it


def multiview_votes(points: np.ndarray, provenance: np.ndarray,
                    poses: Mapping[str, np.ndarray], cameras: Mapping[str, F.Camera],
                    class_maps: Mapping[str, Sequence[np.ndarray]] | None = None,
                    disparities: Mapping[str, Sequence[np.ndarray]] | None = None,
                    dilate_px: int = 1, tolerance: float = 0.015,
                    min_depth_m: float = 0.05) -> Votes:
    """Every point projected once into every other image; the three votes of the module
    doc from the class maps (silhouette) and the disparities (free space, average)."""
    pts = np.asarray(points, np.float64)
    provenance = np.asarray(provenance)
    n = len(pts)
    v = Votes(np.zeros(n, np.int32), np.zeros(n, np.int32), np.zeros(n, np.int32), pts.copy(),
              np.zeros(n, np.int32))
    pairs = list((class_maps or disparities or {}).keys())
    for pair in pairs:
        pi = F.PAIRS.index(pair)
        K = np.asarray(cameras[pair].K, np.float64)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        fb = float(fx) * float(cameras[pair].baseline_m)
        for pos in range(len((class_maps or disparities)[pair])):
            fg = _plant_map(class_maps[pair][pos], dilate_px) if class_maps else None
            disp = np.asarray(disparities[pair][pos]) if disparities else None
            if fg is None and disp is None:
                continue
            shape = fg.shape if fg is not None else disp.shape
            pose = np.asarray(poses[pair][pos], np.float64)
            u, vv, z, inside = image_pixels(pts, pose, K, shape, min_depth_m)
            inside &= ~((provenance[:, 0] == pi) & (provenance[:, 1] == pos))
            idx = np.flatnonzero(inside)
            if fg is not None:
                v.seen[idx] += 1
                v.hits[idx] += fg[vv[idx], u[idx]]
            if disp is None:
                continue
            dj = disp[vv[idx], u[idx]].astype(np.float64)
            # the nearest surface within `dilate_px` (as the silhouette's dilation): a point
            # on a thin cane's edge lands beside it in another image by a pixel of pose or
            # rounding error, and must not count the background behind as seen through it
            near = _nearest_disparity(disp, dilate_px)[vv[idx], u[idx]]
            zi = z[idx]
            with np.errstate(invalid="ignore", divide="ignore"):
                # in front of what image j saw there by more than the tolerance; NaN abstains
                v.violations[idx[fb / zi * (1.0 - tolerance) > near]] += 1
                zj = fb / dj
                ok = np.abs(zj - zi) <= tolerance * zi
            a, zj = idx[ok], zj[ok]
            cam = np.c_[(u[a] - cx) * zj / fx, (vv[a] - cy) * zj / fy, zj]
            v.moved[a] += cam @ pose[:3, :3].T + pose[:3, 3]
            v.agree[a] += 1
    v.moved /= (1 + v.agree)[:, None]
    return v


def free_space_votes(points: np.ndarray, provenance: np.ndarray,
                     poses: Mapping[str, np.ndarray], cameras: Mapping[str, F.Camera],
                     disparities: Mapping[str, Sequence[np.ndarray]], tolerance: float = 0.015,
                     min_depth_m: float = 0.05) -> np.ndarray:
    """Per point, the other images in which it lies in front of the surface they see.

    In image j the point has disparity d = fx*B/z_j; where d exceeds the image's own
    disparity at the pixel by more than `tolerance` * d (a relative depth margin: 1.5 % is
    1.5 cm at 1 m, whatever the resolution), the point floats in space image j saw
    through (a violation). Invalid (NaN) disparity abstains, as does a point behind the
    surface (occluded there: no evidence).
    """
    return multiview_votes(points, provenance, poses, cameras, None, disparities,
                           tolerance=tolerance, min_depth_m=min_depth_m).violations


def multiview_average(points: np.ndarray, provenance: np.ndarray,
                      poses: Mapping[str, np.ndarray], cameras: Mapping[str, F.Camera],
                      disparities: Mapping[str, Sequence[np.ndarray]], tolerance: float = 0.015,
                      min_depth_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Each point moved to the mean of itself and the other images' views of it: (points,
    number of images that agreed).

    Where image j's disparity at the point's pixel gives a depth within `tolerance` of the
    point's own depth in j, the surface point image j measured there is a second,
    independent observation of the same spot; stereo error runs along each camera's rays,
    in different directions per camera, so the mean of the agreeing observations is nearer
    the surface than any one of them (the fusion step of multi-view stereo, e.g. COLMAP's).
    """
    v = multiview_votes(points, provenance, poses, cameras, None, disparities,
                        tolerance=tolerance, min_depth_m=min_depth_m)
    return v.moved, v.agree


def silhouette_votes(points: np.ndarray, provenance: np.ndarray,
                     poses: Mapping[str, np.ndarray], cameras: Mapping[str, F.Camera],
                     class_maps: Mapping[str, Sequence[np.ndarray]], dilate_px: int = 1,
                     min_depth_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(hits, seen) per point over every image but the point's own (see the module doc).

    `provenance[:, :2]` = pair index (into `format.PAIRS`) and position of each point's
    image; `poses[pair]` (7, 4, 4) camera-to-world; `class_maps[pair][pos]` (H, W).
    """
    v = multiview_votes(points, provenance, poses, cameras, class_maps, None,
                        dilate_px=dilate_px, min_depth_m=min_depth_m)
    return v.hits, v.seen


def consistency_filter(points: np.ndarray, classes: np.ndarray, provenance: np.ndarray,
                       poses: Mapping[str, np.ndarray], cameras: Mapping[str, F.Camera],
                       class_maps: Mapping[str, Sequence[np.ndarray]],
                       disparities: Mapping[str, Sequence[np.ndarray]] | None,
                       share: float | None = _D.silhouette_share,
                       max_violations: int | None = _D.free_space_violations,
                       average: bool = _D.multiview_average, dilate_px: int = _D.silhouette_dilate_px,
                       tolerance: float = _D.free_space_tolerance
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(keep mask, points) after the silhouette (`share`) and free-space (`max_violations`)
    checks and the multi-view average, in one projection pass; None switches a check off.
    Background points and points no other image sees are kept as they are. The defaults
    are `CloudParams`' (`vine data clouds`')."""
    plant = plant_mask(classes)
    keep = np.ones(len(points), bool)
    out = np.array(points, copy=True)
    if not plant.any() or (share is None and max_violations is None and not average):
        return keep, out
    idx = np.flatnonzero(plant)
    v = multiview_votes(np.asarray(points)[idx], np.asarray(provenance)[idx], poses, cameras,
                        class_maps if share is not None else None,
                        disparities if (max_violations is not None or average) else None,
                        dilate_px, tolerance)
    ok = np.ones(len(idx), bool)
    if share is not None:
        ok &= (v.seen == 0) | (v.hits >= share * v.seen)
    if max_violations is not None and disparities is not None:
        ok &= v.violations <= max_violations
    keep[idx] = ok
    if average and disparities is not None:
        out[idx] = v.moved.astype(out.dtype)
    return keep, out


def fragment_filter(points: np.ndarray, classes: np.ndarray, min_points: int,
                    cell_m: float = 0.01) -> np.ndarray:
    """Keep mask without the plant fragments: connected pieces (occupied `cell_m` cells,
    26-connected) of the plant-class points holding fewer than `min_points` points.

    What survives the multi-view checks wrongly is mostly a short piece of cane placed
    wholesale at a wrong depth, away from everything else; a real cane, seen in pieces
    between occluders, stays within a cell of its neighbours' points.
    """
    from scipy import ndimage

    plant = plant_mask(classes)
    keep = np.ones(len(points), bool)
    if min_points <= 1 or not plant.any():
        return keep
    idx = np.flatnonzero(plant)
    ijk = np.floor(np.asarray(points, np.float64)[idx] / cell_m).astype(np.int64)
    ijk -= ijk.min(0)
    grid = np.zeros(ijk.max(0) + 1, bool)
    grid[tuple(ijk.T)] = True
    labels, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    lab = labels[tuple(ijk.T)]
    counts = np.bincount(lab)
    keep[idx] = counts[lab] >= min_points
    return keep


def outlier_filter(points: np.ndarray, classes: np.ndarray, statistical_neighbours: int = 0,
                   statistical_std: float = 2.0, radius_min_points: int = 0,
                   radius_m: float = 0.01) -> np.ndarray:
    """Keep mask without the plant points open3d calls outliers, among the plant points alone
    (the background neither supports nor loses points):

    - statistical (`remove_statistical_outlier`, on when `statistical_neighbours` > 0): a
      point whose mean distance to its `statistical_neighbours` nearest plant points exceeds
      the cloud's mean of that distance by more than `statistical_std` standard deviations;
    - radius (`remove_radius_outlier`, on when `radius_min_points` > 0): a point with fewer
      than `radius_min_points` other plant points within `radius_m`.
    """
    plant = plant_mask(classes)
    keep = np.ones(len(points), bool)
    idx = np.flatnonzero(plant)
    if (statistical_neighbours <= 0 and radius_min_points <= 0) or len(idx) < 2:
        return keep
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(points, np.float64)[idx])

    def kept(result) -> np.ndarray:  # open3d returns (cloud, indices of the points kept)
        mask = np.zeros(len(idx), bool)
        mask[np.asarray(result[1], np.int64)] = True
        return mask

    ok = np.ones(len(idx), bool)
    if statistical_neighbours > 0:
        ok &= kept(pc.remove_statistical_outlier(nb_neighbors=int(statistical_neighbours),
                                                 std_ratio=float(statistical_std)))
    if radius_min_points > 0:
        # (open3d counts the other points: a point with exactly N others stays)
        ok &= kept(pc.remove_radius_outlier(nb_points=int(radius_min_points),
                                            radius=float(radius_m)))
    keep[idx] = ok
    return keep


__all__ = ["Votes", "consistency_filter", "fragment_filter", "outlier_filter", "free_space_votes",
           "multiview_average", "multiview_votes", "plant_mask", "silhouette_votes"]
