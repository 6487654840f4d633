"""Frame-to-frame registration (paper §IV-A): initial poses refined by ICP.

The clouds of one scan are first placed by the stored (robot-extrinsic) poses. ICP then
refines them horizontally, each slider position against its already-placed neighbours in
the same pair, and afterwards vertically, the down pair's merged cloud against the side
pair's. ICP only fixes the cameras relative to each other; the whole set is finally
re-anchored to the initial poses by the rigid transform that fits them best, since the
initial poses' errors are independent per camera and average out over the 14 of them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from vinedata.errors import VineError


@dataclass(frozen=True)
class ICPParams:
    """ICP settings; distances in metres. Coarse then fine, on voxel-downsampled clouds."""

    coarse_voxel_m: float = 0.008  # clouds downsampled to this for the coarse pass
    coarse_distance_m: float = 0.04  # correspondence cut-off of the coarse pass (> pose error)
    fine_voxel_m: float = 0.004  # ... and for the fine pass
    fine_distance_m: float = 0.012
    max_iterations: int = 30  # per pass
    max_source_points: int = 15000  # ICP moves a random subset this large (speed; ample for 6 DoF)
    method: str = "point_to_plane"  # or "point_to_point"
    min_fitness: float = 0.15  # fewer inliers than this (fraction of source) -> keep the start
    max_correction_m: float = 0.10  # a larger jump than this is a wrong match -> keep the start
    max_correction_deg: float = 10.0
    anchor: bool = True  # re-anchor the refined set to the initial poses (see module doc)

    def to_dict(self) -> dict:
        return asdict(self)


def _o3d_cloud(points: np.ndarray):
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(points, np.float64))
    return pc


def _rotation_deg(R: np.ndarray) -> float:
    c = (np.trace(R[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def prepare(points_cam: np.ndarray, p: ICPParams) -> list:
    """One image's camera-frame cloud at the coarse and fine ICP voxel sizes, with normals.

    Downsampling and normals are done once per image, in its own frame; ICP then only
    moves copies, instead of re-estimating them for every pairing.
    """
    import open3d as o3d

    full = _o3d_cloud(points_cam)
    levels = []
    for voxel in (p.coarse_voxel_m, p.fine_voxel_m):
        pc = full.voxel_down_sample(voxel)
        if p.method == "point_to_plane" and len(pc.points) >= 3:
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=20))
            pc.orient_normals_towards_camera_location(np.zeros(3))
        levels.append(pc)
    return levels


def _placed(levels: list, pose: np.ndarray) -> list:
    import copy

    return [copy.deepcopy(pc).transform(pose) for pc in levels]


def _merged(placed: list[list]) -> list:
    out = []
    for level in zip(*placed):
        acc = level[0].__class__()
        for pc in level:
            acc += pc
        out.append(acc)
    return out


def icp(source: list, target: list, p: ICPParams) -> tuple[np.ndarray, dict]:
    """Coarse-to-fine ICP of placed `source` levels onto `target` levels: correction T, info.

    T maps the source onto the target (target ~ T source). A result with too few inliers
    or an implausibly large jump is rejected (identity returned, `accepted` False).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    T = np.eye(4)
    n_src, n_tgt = len(source[-1].points), len(target[-1].points)
    info = {"fitness": 0.0, "rmse": float("nan"), "accepted": False,
            "n_source": int(n_src), "n_target": int(n_tgt)}
    if n_src < 10 or n_tgt < 10:
        return T, info
    if p.method == "point_to_plane":
        # A robust kernel keeps thin canes' stray correspondences from dragging the fit.
        make = lambda dist: reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=dist / 2))
    elif p.method == "point_to_point":
        make = lambda dist: reg.TransformationEstimationPointToPoint()
    else:
        raise VineError(f"unknown ICP method {p.method!r}; use point_to_plane or point_to_point")
    result = None
    rng = np.random.default_rng(0)
    for src, tgt, dist in zip(source, target, (p.coarse_distance_m, p.fine_distance_m)):
        if len(src.points) > p.max_source_points:
            src = src.select_by_index(np.sort(rng.choice(len(src.points), p.max_source_points,
                                                         replace=False)).tolist())
        criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-5, relative_rmse=1e-5,
                                              max_iteration=p.max_iterations)
        result = reg.registration_icp(src, tgt, dist, T, make(dist), criteria)
        T = np.asarray(result.transformation)
    shift = float(np.linalg.norm(T[:3, 3]))
    turn = _rotation_deg(T)
    info.update(fitness=float(result.fitness), rmse=float(result.inlier_rmse),
                shift_m=shift, turn_deg=turn)
    if result.fitness < p.min_fitness or shift > p.max_correction_m or turn > p.max_correction_deg:
        return np.eye(4), info
    info["accepted"] = True
    return T, info


def register_horizontal(clouds: list[list], poses: np.ndarray, p: ICPParams
                        ) -> tuple[np.ndarray, list[dict]]:
    """Horizontal ICP along the slider: each position onto its already-placed neighbours.

    Starts from the middle position and grows outwards, registering each next position
    against the merged cloud of the positions placed so far (its neighbour included), so
    the chain's errors do not pile up from one end. `clouds` are `prepare`d images.
    """
    n = len(clouds)
    poses = np.array(poses, np.float64)
    mid = n // 2
    placed = {mid: _placed(clouds[mid], poses[mid])}
    infos: list[dict] = [{} for _ in range(n)]
    infos[mid] = {"reference": True}
    order = [i for k in range(1, n) for i in (mid + k, mid - k) if 0 <= i < n]
    for i in order:
        T, info = icp(_placed(clouds[i], poses[i]), _merged(list(placed.values())), p)
        info["neighbour"] = i - 1 if i > mid else i + 1
        poses[i] = T @ poses[i]
        infos[i] = info
        placed[i] = _placed(clouds[i], poses[i])
    return poses, infos


def register_vertical(side: list[list], side_poses: np.ndarray, down: list[list],
                      down_poses: np.ndarray, p: ICPParams) -> tuple[np.ndarray, dict]:
    """Vertical ICP: the down pair's merged cloud onto the side pair's; the down poses' correction."""
    tgt = _merged([_placed(c, T) for c, T in zip(side, side_poses)])
    src = _merged([_placed(c, T) for c, T in zip(down, down_poses)])
    return icp(src, tgt, p)


def common_motion(refined: dict[str, np.ndarray], initial: dict[str, np.ndarray]) -> np.ndarray:
    """The rigid G that moves the refined set to agree best with the initial poses, on average.

    The rotation is the chordal mean of the per-camera rotation differences, the
    translation the mean camera-centre difference after it: with independent errors in
    the initial poses, both shrink as one over the square root of the number of cameras.
    """
    pairs = sorted(refined)
    ref = np.concatenate([refined[k] for k in pairs])
    ini = np.concatenate([np.asarray(initial[k], float) for k in pairs])
    M = np.einsum("kij,klj->il", ini[:, :3, :3], ref[:, :3, :3])  # sum R_init R_ref^T
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    G = np.eye(4)
    G[:3, :3] = R
    G[:3, 3] = (ini[:, :3, 3] - ref[:, :3, 3] @ R.T).mean(axis=0)
    return G


def anchor_to_initial(refined: dict[str, np.ndarray], initial: dict[str, np.ndarray]
                      ) -> dict[str, np.ndarray]:
    """Move the refined set rigidly (`common_motion`) to agree best with the initial poses."""
    G = common_motion(refined, initial)
    return {k: G @ refined[k] for k in refined}


def register_scan(clouds: dict[str, list[np.ndarray]], poses: dict[str, np.ndarray],
                  p: ICPParams | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """§IV-A for one scan: horizontal ICP per pair, then vertical between pairs, then anchoring.

    `clouds[pair][pos]` are camera-frame points; returns refined poses per pair and a report.
    """
    p = p or ICPParams()
    prepared = {pair: [prepare(c, p) for c in clouds[pair]] for pair in clouds}
    refined, report = {}, {"horizontal": {}, "vertical": None}
    for pair in clouds:
        refined[pair], report["horizontal"][pair] = register_horizontal(prepared[pair],
                                                                        poses[pair], p)
    pairs = list(clouds)
    if len(pairs) == 2:
        a, b = pairs  # the first ("side") is the reference, the second ("down") moves
        T, info = register_vertical(prepared[a], refined[a], prepared[b], refined[b], p)
        refined[b] = T[None] @ refined[b]
        report["vertical"] = info
    if p.anchor:
        refined = anchor_to_initial(refined, {k: np.asarray(poses[k], float) for k in refined})
    return refined, report


def pose_errors(estimated: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-camera translation error (m) and rotation error (degrees) of (K,4,4) poses."""
    estimated, true = np.asarray(estimated), np.asarray(true)
    t = np.linalg.norm(estimated[..., :3, 3] - true[..., :3, 3], axis=-1)
    rel = np.swapaxes(true[..., :3, :3], -1, -2) @ estimated[..., :3, :3]
    r = np.array([_rotation_deg(R) for R in rel.reshape(-1, 3, 3)]).reshape(t.shape)
    return t, r




def registration_errors(estimated: dict[str, np.ndarray], true: dict[str, np.ndarray]) -> dict:
    """Pose errors of a scan's cameras: absolute, and relative (after the best common motion).

    The relative errors are what ICP can fix (how well the cameras agree with each other);
    the absolute ones also carry the world frame's error, which only the stored poses fix.
    """
    pairs = sorted(estimated)
    est = np.concatenate([estimated[k] for k in pairs])
    tru = np.concatenate([true[k] for k in pairs])
    t_abs, r_abs = pose_errors(est, tru)
    aligned = anchor_to_initial(estimated, true)
    t_rel, r_rel = pose_errors(np.concatenate([aligned[k] for k in pairs]), tru)
    return {"translation_m": t_abs, "rotation_deg": r_abs,
            "relative_translation_m": t_rel, "relative_rotation_deg": r_rel}


__all__ = ["ICPParams", "prepare", "icp", "register_horizontal", "register_vertical",
           "common_motion", "anchor_to_initial", "register_scan", "pose_errors", "registration_errors"]
