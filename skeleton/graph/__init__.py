"""The paper's graph-and-refine skeletonizer (§IV-C): `GraphSkeletonizer().run(points)`.

    clean_points ─ voxel_downsample ─ [axis_nodes] ─ radius_graph ─ spanning_forest
    ─ close_cycles ─ [continuing_closures] ─ detect_loops ─ remove_barbs ─ topology
    ─ split_segments ─ assign_points ─ fit_lines ─ [redundant_edges: prune, refit]
    ─ assign_points ─ fit_lines ─ estimate_radii ─ [chain_smoothing, huber_weights, debias_radii]
    ─ [bridge_gaps]
    ─ drop_short_clusters ─> Skeleton

[bracketed] steps are ours, each with a parameter that turns it off (`graph-paper`).

The steps live where they come from: `paper` (the paper's graph steps, in its order),
`fit` (lines along topology, radius estimation), `refine` (our additions, each measured),
`sparse` (the adjacency helpers they share). `skeletonize` calls them in order.
"""

from __future__ import annotations

import time
import warnings
from contextlib import contextmanager

import numpy as np

from vinedata.errors import VineError
from vinedata.geometry import clean_points

from skeleton.graph.fit import (assign_points, debias_radii, estimate_radii, fit_lines, fit_subset,
                                huber_weights, mean_radii, noise_variance, point_distances,
                                split_segments)
from skeleton.graph.paper import (close_cycles, closed_forest, detect_loops, radius_graph, remove_barbs,
                                  spanning_forest, topology, voxel_downsample)
from skeleton.graph.refine import (axis_nodes, bridge_gaps, cluster_keep, continuing_closures,
                                   drop_edges, drop_short_clusters, redundant_edges, smooth_nodes)
from skeleton.graph.sparse import compact
from skeleton.model import Skeleton
from skeleton.skeletonizer import Skeletonizer


class GraphSkeletonizer(Skeletonizer):
    """The paper's graph-and-refine skeletonizer (§IV-C). Lengths in metres.

    Parameters
    ----------
    voxel_m : voxel downsampling size (15 mm).
    neighbour_radius_m : r_s of the locally connected graph (the paper's starting point
        is 25 mm; 35 mm joins the gaps stereo leaves in occluded canes, halving clusters on
        fused synthetic stereo clouds at equal F1).
    barb_length_m : δ_b, shorter leaf branches are removed (20 mm; the paper's 30 mm
        also removes the first 2-3 cm of short laterals, and with them the junction).
    barb_noise, barb_max_m : a noisier cloud grows longer barbs, and they steer the
        topology and the fit: where the fit measures a noise σ (`fit.noise_variance`) with
        barb_noise·σ over barb_length_m, the steps from barb removal on run again with
        barbs up to barb_noise·σ, at most barb_max_m (11, 30 mm: fused stereo clouds measure σ
        0.7-1.7 mm and keep 20 mm; under 3 mm of noise 30 mm lifts F1 0.903 -> 0.925;
        0: never).
    loop_length_m : δ_l, the MST distance two leaves need before a cycle between them is
        closed (220 mm).
    segment_m : target segment length along a topological edge (60 mm).
    min_cluster_points, min_cluster_m : smaller clusters (cloud points, extent; skeleton
        length at the end) are dropped (8 points, 40 mm).
    close_cycles : close the loops the MST broke (False: the graph-nocycles variant).
    loop_angle_deg : a cycle is closed only where both leaves' branches continue along the
        closing edge within this angle (`refine.continuing_closures`; 45°; 180: the
        paper's closure, any two leaves).
    axis_radius_m : neighbourhood of `refine.axis_nodes`, which moves the voxel nodes of
        thick wood's visible half-shell onto its axis before the graph is built (50 mm; 0:
        off). Under 3 mm of noise and 5 % gaps it lifts F1 from 0.78 to 0.90 on
        `skeleton.tubes` vines (`benchmarks/robust_skeleton.py`, docs/skeleton.md).
    axis_noise_rms : how much worse than `refine.axis_nodes`' fixed 0.15 of the radius a
        shell's circle may fit where the cloud's noise thickens every shell (× the lower
        quartile of the candidates' RMS / radius, at most 0.3; `refine.shell_rms_ratio`;
        2.0; 0: the fixed ratio only). Under 3 mm of noise F1 0.903 -> 0.925.
    smooth_iterations : sheet smoothing (`refine.smooth_nodes`; 0, off: it costs cane recall).
    prune_redundant : drop topological edges that run inside a thicker branch's fitted tube.
    fit : "joint" (axis and radius, (d − r)²) or "line" (point-to-line only; on half-shell
        stereo points it pulls a 2 cm cordon's axis ~1 cm toward the camera: F1 0.70 vs 0.98).
    radius_prior_m, prior_factor, smooth_factor : radius regression (γ_p = prior_factor·k,
        γ_s = smooth_factor·k). The paper's γ_p = k halves the gap between a cordon's
        radius and the 5 mm prior (median radius error 0.8 mm on synthetic vines); 0.05·k
        keeps the prior for segments with few points and gives 0.4 mm.
    debias : take the noise's bias out of the radii (`fit.debias_radii`, with the noise
        variance `fit.noise_variance` measured on the cloud itself): under 3 mm noise a
        4.5 mm cane's points lie 5.4 mm from its axis on average.
    radius_step_m : `fit.chain_smoothing`: how much a radius may change from one segment to
        the next along a chain; smoothing there weighs σ²/step² points (σ² measured as for
        `debias`), none across junctions, where a cane meets thicker wood (0.15 mm; 0: the
        paper's γ_s between every two segments that share an endpoint).
    radius_huber : the radii's points weighted by a Huber loss of this many noise σ (at
        least 1 mm) on their distance's residual (`fit.huber_weights`, 3 reweightings;
        1.0; 0: every point counts fully, as in the paper).
    radius_min_m, radius_max_m : physical radius range (1 mm, 60 mm).
    assign_m : points farther than this from every segment are not fitted (30 mm).
    fit_points_per_segment : the line and radius fits use a random subset of the cloud of
        this many points per segment on average (a 6 cm line and its radius are fixed to a
        fraction of a millimetre by a few dozen points; the fit's cost then follows the
        skeleton's length, not the cloud's density).
    fit_iterations : Levenberg–Marquardt steps of the first fit (5).
    huber_m : robust-loss scale of the fit (2 mm).
    bridge_m : longest gap `refine.bridge_gaps` joins, from a cluster's loose end to the
        cluster its cane runs on into (60 mm; 0: off).
    seed : the fit subset's random draw.
    """

    method = "graph"
    positive = ("voxel_m", "neighbour_radius_m", "segment_m", "assign_m", "loop_angle_deg")
    optional = ("axis_radius_m", "axis_noise_rms", "bridge_m", "radius_step_m", "radius_huber",
                "barb_noise", "barb_max_m")

    def __init__(self, voxel_m: float = 0.015, neighbour_radius_m: float = 0.035,
                 barb_length_m: float = 0.02, barb_noise: float = 11.0,
                 barb_max_m: float = 0.03, loop_length_m: float = 0.22,
                 segment_m: float = 0.06, min_cluster_points: int = 8,
                 min_cluster_m: float = 0.04, close_cycles: bool = True,
                 loop_angle_deg: float = 45.0, axis_radius_m: float = 0.05,
                 axis_noise_rms: float = 2.0,
                 smooth_iterations: int = 0, prune_redundant: bool = True, fit: str = "joint",
                 radius_prior_m: float = 0.005, prior_factor: float = 0.05,
                 smooth_factor: float = 0.1, debias: bool = True, radius_step_m: float = 0.00015,
                 radius_huber: float = 1.0, radius_min_m: float = 0.001,
                 radius_max_m: float = 0.06, assign_m: float = 0.03,
                 fit_points_per_segment: int = 48, fit_iterations: int = 5,
                 huber_m: float = 0.002, bridge_m: float = 0.06, seed: int = 0):
        self.voxel_m = voxel_m
        self.neighbour_radius_m = neighbour_radius_m
        self.barb_length_m = barb_length_m
        self.barb_noise = barb_noise
        self.barb_max_m = barb_max_m
        self.loop_length_m = loop_length_m
        self.segment_m = segment_m
        self.min_cluster_points = min_cluster_points
        self.min_cluster_m = min_cluster_m
        self.close_cycles = close_cycles
        self.loop_angle_deg = loop_angle_deg
        self.axis_radius_m = axis_radius_m
        self.axis_noise_rms = axis_noise_rms
        self.smooth_iterations = smooth_iterations
        self.prune_redundant = prune_redundant
        self.fit = fit
        self.radius_prior_m = radius_prior_m
        self.prior_factor = prior_factor
        self.smooth_factor = smooth_factor
        self.debias = debias
        self.radius_step_m = radius_step_m
        self.radius_huber = radius_huber
        self.radius_min_m = radius_min_m
        self.radius_max_m = radius_max_m
        self.assign_m = assign_m
        self.fit_points_per_segment = fit_points_per_segment
        self.fit_iterations = fit_iterations
        self.huber_m = huber_m
        self.bridge_m = bridge_m
        self.seed = seed

    def check_params(self) -> None:
        """Raise VineError on the first parameter outside its range."""
        if self.fit not in ("joint", "line"):
            raise VineError(f"fit must be 'joint' or 'line', got {self.fit!r}")
        super().check_params()
        if not self.loop_angle_deg <= 180:  # > 0 and a number: `positive`
            raise VineError(f"loop_angle_deg must be in (0, 180], got {self.loop_angle_deg!r}")

    def run(self, points, timings: dict | None = None) -> Skeleton:
        """Skeleton of a cloud of cane/cordon points (N, 3) in metres (`timings`: seconds per step)."""
        self.check_params()
        return skeletonize(points, self, timings)


class StepTimer:
    """Wall and CPU seconds per named step, summed over repeats, into a dict (none: no-op)."""

    def __init__(self, out: dict | None = None):
        self.out = out

    @contextmanager
    def __call__(self, name: str):
        if self.out is None:
            yield
            return
        t, c = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            wall, cpu = self.out.get(name, (0.0, 0.0))
            self.out[name] = [wall + time.perf_counter() - t, cpu + time.process_time() - c]


def skeletonize(points, p: GraphSkeletonizer, timings: dict | None = None) -> Skeleton:
    """The §IV-C pipeline, step by step (`timings`, if given, gets seconds per step)."""
    params = p.recorded_params()
    timer = StepTimer(timings)
    with timer("voxel_downsample"):
        pts = clean_points(points)
        nodes, counts = voxel_downsample(pts, p.voxel_m)
    with timer("axis_nodes"):
        if p.axis_radius_m > 0:
            nodes, _ = axis_nodes(nodes, counts, p.voxel_m, p.axis_radius_m,
                                  noise_rms=p.axis_noise_rms)
    # §IV-C1: locally connected graph, MST per cluster, closing the cycles it broke
    with timer("radius_graph"):
        graph = radius_graph(nodes, p.neighbour_radius_m)
    with timer("smooth_nodes"):
        nodes, graph = smooth_nodes(nodes, counts, graph, p.smooth_iterations)
    with timer("spanning_forest"):
        tree, labels = spanning_forest(graph)
    with timer("close_cycles"):
        keep = cluster_keep(nodes, counts, labels, p.min_cluster_points, p.min_cluster_m)
        closing = close_cycles(tree, graph, p.loop_length_m) if p.close_cycles \
            else np.zeros((0, 2), np.int64)
        if p.loop_angle_deg < 180:
            closing = continuing_closures(closing, tree, nodes, p.loop_angle_deg)
        adj = closed_forest(tree, closing, nodes, keep)
    # §IV-C2: loops, barbs, topology, lines along it
    sk, sigma2 = fitted_skeleton(adj, nodes, pts, p, params, timer, p.barb_length_m,
                                 final=False)
    if sk is None:  # a noisy cloud: its longer barbs out before the topology, and again
        sk, _ = fitted_skeleton(adj, nodes, pts, p, params, timer, noise_barb_m(p, sigma2))
    if len(sk.edges) == 0:
        _warn_empty(len(pts), len(nodes))
    return sk


def noise_barb_m(p: GraphSkeletonizer, sigma2: float) -> float:
    """The barb length a cloud of noise variance `sigma2` calls for: barb_noise·σ, at most
    barb_max_m (0 with `barb_noise` 0)."""
    return min(p.barb_noise * float(np.sqrt(sigma2)), p.barb_max_m)


def fitted_skeleton(adj, nodes: np.ndarray, pts: np.ndarray, p: GraphSkeletonizer, params: dict,
                    timer: StepTimer, barb_m: float, final: bool = True
                    ) -> tuple[Skeleton | None, float]:
    """§IV-C2 on the closed forest `adj`: barbs shorter than `barb_m` removed, topology,
    lines and radii fitted, our refinements; the skeleton and the noise variance the fit
    measured (0 where no segment had enough points). Not `final`: where that noise calls
    for barbs longer than `barb_m` (`noise_barb_m`), (None, σ²) as soon as σ² is known,
    without the steps after it, for the caller to run again with them."""
    with timer("remove_barbs"):
        adj = remove_barbs(adj, nodes, barb_m, keep=detect_loops(adj))
    topo, endpoints, segments, seg_topo, fit_pts, seg, r = fit_topology(adj, nodes, pts, p, timer)
    if len(segments) == 0:
        return Skeleton.empty(params), 0.0
    if p.prune_redundant:
        with timer("prune_redundant"):
            if p.fit != "joint":  # the tube test needs radii: take the mean point distance
                r = mean_radii(fit_pts, seg, endpoints, segments)
            extra = redundant_edges(topo, adj, endpoints, segments, seg_topo, r, p.voxel_m / 2)
        if extra.any():
            with timer("remove_barbs"):
                adj = remove_barbs(drop_edges(adj, topo, extra), nodes, barb_m)
            topo, endpoints, segments, seg_topo, fit_pts, seg, r = fit_topology(
                adj, nodes, fit_pts, p, timer)
    # the fit moved lines onto their axes; points are re-associated with the moved lines
    # (crossing canes trade points) and the fit refined
    with timer("assign_points"):
        seg = assign_points(fit_pts, endpoints, segments, p.assign_m)
    with timer("fit_lines"):
        endpoints, _ = fit_lines(fit_pts, seg, endpoints, segments, joint=p.fit == "joint",
                                 huber_m=p.huber_m, iterations=max(2, p.fit_iterations // 2),
                                 radius_range_m=(p.radius_min_m, p.radius_max_m),
                                 max_per_segment=p.fit_points_per_segment)
    with timer("estimate_radii"):
        dist = point_distances(fit_pts, seg, endpoints, segments)
        radius = estimate_radii(dist, seg, segments, len(endpoints), p.radius_prior_m,
                                p.prior_factor, p.smooth_factor, (p.radius_min_m, p.radius_max_m))
        sigma2 = noise_variance(dist, seg, len(segments), radius)
        if not final and noise_barb_m(p, sigma2) > barb_m:
            return None, sigma2
        if p.debias or p.radius_step_m > 0 or p.radius_huber > 0:
            radius = noise_aware_radii(dist, seg, segments, len(endpoints), radius, p, sigma2)
    endpoints, segments = compact(endpoints, segments)
    sk = Skeleton.from_graph(endpoints, segments, radius, params)
    if p.bridge_m > 0:
        with timer("bridge_gaps"):
            sk = bridge_gaps(sk, p.bridge_m)
    with timer("drop_short_clusters"):
        sk = drop_short_clusters(sk, p.min_cluster_m)
    return sk, sigma2


def noise_aware_radii(dist: np.ndarray, seg: np.ndarray, segments: np.ndarray, n_endpoints: int,
                      radius: np.ndarray, p: GraphSkeletonizer, sigma2: float | None = None,
                      reweightings: int = 3) -> np.ndarray:
    """The radii again with what the cloud's noise says: σ² (`fit.noise_variance`, on the
    first radii's thick wood, unless given) sets the smoothing along chains (`radius_step_m`),
    the Huber weights of the points (`radius_huber`) and the debiasing (`debias`)."""
    if sigma2 is None:
        sigma2 = noise_variance(dist, seg, len(segments), radius)
    args = (dist, seg, segments, n_endpoints, p.radius_prior_m, p.prior_factor, p.smooth_factor,
            (p.radius_min_m, p.radius_max_m))
    if p.radius_step_m > 0:  # (without it the solve is the first one's)
        radius = estimate_radii(*args, variance=sigma2, step_m=p.radius_step_m)
    if p.radius_huber > 0:
        scale = max(p.radius_huber * np.sqrt(sigma2), 0.001)
        on = seg >= 0  # (points of no segment are not in the radii)
        for _ in range(reweightings):
            res = np.where(on, dist - radius[np.where(on, seg, 0)], 0.0)
            radius = estimate_radii(*args, weights=huber_weights(res, scale), variance=sigma2,
                                    step_m=p.radius_step_m)
    return debias_radii(radius, sigma2, p.radius_min_m) if p.debias else radius


def fit_topology(adj, nodes: np.ndarray, points: np.ndarray, p: GraphSkeletonizer,
                 timer: StepTimer) -> tuple:
    """Get lines along topology: topology, segments, fit subset, assigned points, one fit."""
    with timer("topology"):
        topo = topology(adj, nodes)
        endpoints, segments, seg_topo = split_segments(topo, nodes, p.segment_m)
    with timer("assign_points"):
        points = fit_subset(points, len(segments), p.fit_points_per_segment, p.seed)
        if len(segments) == 0:
            unassigned = np.full(len(points), -1, np.int64)
            return topo, endpoints, segments, seg_topo, points, unassigned, np.zeros(0)
        seg = assign_points(points, endpoints, segments, p.assign_m)
    with timer("fit_lines"):
        endpoints, r = fit_lines(points, seg, endpoints, segments, joint=p.fit == "joint",
                                 huber_m=p.huber_m, iterations=p.fit_iterations,
                                 radius_range_m=(p.radius_min_m, p.radius_max_m),
                                 max_per_segment=p.fit_points_per_segment)
    return topo, endpoints, segments, seg_topo, points, seg, r


def _warn_empty(n_points: int, n_voxels: int) -> None:
    warnings.warn(f"no skeleton: no cluster of {n_points} points ({n_voxels} voxels) is big "
                  "enough to keep", RuntimeWarning, stacklevel=4)


__all__ = ["GraphSkeletonizer", "skeletonize", "fitted_skeleton", "noise_barb_m", "fit_topology",
           "StepTimer"]
