"""The parameters of `vine data clouds` (`CloudParams`), shared by every step of the build."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from vinedata.clouds.registration import ICPParams
from vinedata.clouds.stereo import SGBMParams
from vinedata.errors import VineError

LABEL_SOURCES = ("labels", "truth")
DISPARITY_SOURCES = ("auto", "stored", "sgbm", "truth")


@dataclass(frozen=True)
class CloudParams:
    """Parameters of `vine data clouds`; lengths in metres."""

    labels: str = "labels"  # class source without a masks file: dataset labels or truth/classes
    disparity: str = "auto"  # stored disparity, SGBM, stored where present else SGBM, or the
    # synthetic true disparity (fx * baseline / truth/depth: an oracle ablation only)
    dilate_px: float | None = None  # §IV-B2 dilation for precision of the cane class, pixels
    voxel_m: float = 0.002  # output voxel size (one point per voxel and class); 0 = keep all
    pixel_step: int = 1  # use every step-th pixel row and column
    min_depth_m: float = 0.3  # points nearer than this to their camera are dropped ...
    max_depth_m: float = 2.5  # ... and farther (stereo depth error grows as z^2)
    overlap_ratio: float | None = 1.1  # drop points this much farther than the nearest camera
    overlap_voxel_m: float = 0.02  # the cell size in which cameras' distances are compared
    silhouette_share: float | None = 0.9  # keep plant points that this share of the other
    # images see on a plant pixel (vinedata.clouds.consistency); None disables
    silhouette_dilate_px: int = 1  # the other images' plant pixels dilated by this much
    free_space_violations: int | None = 1  # ... and that float in front of the surface at
    # most this many other images see (None: no free-space check). 1 since 2026-12-25 (0
    # before): with the left border matched, GT F1 against what the cameras see +0.012 to
    # +0.019 on three 12-scan seeds (docs/clouds.md, "One free-space violation")
    free_space_tolerance: float = 0.015  # in front by more than this share of the depth
    multiview_average: bool = True  # plant points moved to the mean of the other images'
    # agreeing observations of them (vinedata.clouds.consistency.multiview_average)
    relabel_post: bool = True  # cordon and cane points on the post found by geometry
    # (vinedata.clouds.pole.post_cylinder: within 1 cm / 5 mm of its surface, up to its top) become
    # post; where the masks label old wood beside the post post, those points
    # (pole.off_post) become cordon (vinedata.clouds.pole.post_relabelling)
    fragment_min_points: int = 50  # drop isolated plant pieces of fewer points (0: keep all)
    # open3d outlier removal on the plant points (vinedata.clouds.consistency.outlier_filter):
    statistical_neighbours: int = 0  # statistical, over this many neighbours (0: off) ...
    statistical_std: float = 2.0  # ... dropping points this many std above the mean distance
    radius_min_points: int = 0  # radius: drop points with fewer other plant points (0: off) ...
    radius_outlier_m: float = 0.01  # ... within this radius
    register: bool = True  # ICP refinement of the initial poses
    icp: ICPParams = field(default_factory=ICPParams)
    sgbm: SGBMParams = field(default_factory=SGBMParams)

    def __post_init__(self):
        if self.labels not in LABEL_SOURCES:
            raise VineError(f"labels must be one of {LABEL_SOURCES}, got {self.labels!r}")
        if self.disparity not in DISPARITY_SOURCES:
            raise VineError(f"disparity must be one of {DISPARITY_SOURCES}, got {self.disparity!r}")
        if self.voxel_m < 0 or self.overlap_voxel_m <= 0 or self.pixel_step < 1:
            raise VineError("voxel sizes must be >= 0 (overlap cell > 0) and pixel_step >= 1")
        if self.overlap_ratio is not None and self.overlap_ratio < 1.0:
            raise VineError(f"overlap ratio must be >= 1 (or None to disable), got "
                            f"{self.overlap_ratio}")
        if self.silhouette_share is not None and not 0.0 <= self.silhouette_share <= 1.0:
            raise VineError(f"silhouette share must be in [0, 1] (or None to disable), got "
                            f"{self.silhouette_share}")
        if self.free_space_violations is not None and self.free_space_violations < 0:
            raise VineError(f"free-space violations must be >= 0 (or None to disable), got "
                            f"{self.free_space_violations}")
        if not 0.0 <= self.free_space_tolerance < 1.0 or self.fragment_min_points < 0:
            raise VineError(f"free-space tolerance must be in [0, 1) and fragment_min_points "
                            f">= 0, got {self.free_space_tolerance}, {self.fragment_min_points}")
        if self.statistical_neighbours < 0 or self.radius_min_points < 0 or \
                self.statistical_std <= 0 or self.radius_outlier_m <= 0:
            raise VineError(f"outlier removal needs neighbour counts >= 0 and a positive std "
                            f"ratio and radius, got {self.statistical_neighbours}, "
                            f"{self.statistical_std}, {self.radius_min_points}, "
                            f"{self.radius_outlier_m}")
        if self.silhouette_dilate_px < 0:
            raise VineError(f"silhouette dilation must be >= 0 pixels, got "
                            f"{self.silhouette_dilate_px}")
        if self.dilate_px is not None and self.dilate_px < 0:
            raise VineError(f"dilation cutoff must be >= 0 pixels, got {self.dilate_px}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_kwargs(cls, **kw) -> "CloudParams":
        """Build from flat keyword arguments; `icp`/`sgbm` may be dicts or param objects."""
        icp = kw.pop("icp", None)
        sgbm = kw.pop("sgbm", None)
        unknown = set(kw) - set(cls.__dataclass_fields__)
        if unknown:
            raise VineError(f"unknown cloud parameter(s): {', '.join(sorted(unknown))}")
        p = cls(**kw)
        if icp is not None:
            p = replace(p, icp=icp if isinstance(icp, ICPParams) else ICPParams(**icp))
        if sgbm is not None:
            p = replace(p, sgbm=sgbm if isinstance(sgbm, SGBMParams) else SGBMParams(**sgbm))
        return p


__all__ = ["CloudParams", "DISPARITY_SOURCES", "LABEL_SOURCES"]
