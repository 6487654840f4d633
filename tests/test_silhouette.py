"""Multi-view silhouette filter (`vinedata.clouds.consistency`) on constructed cameras."""

import numpy as np
import pytest

from vinedata import format as F
from vinedata.clouds.consistency import consistency_filter, silhouette_votes


def silhouette_filter(pts, classes, prov, poses, cams, maps, share=0.9):
    """The silhouette check alone, through the one filter `vine data clouds` runs."""
    return consistency_filter(pts, classes, prov, poses, cams, maps, None, share, None,
                              average=False)[0]

W, H, FX = 200, 100, 100.0
K = np.array([[FX, 0, W / 2], [0, FX, H / 2], [0, 0, 1]], float)


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def _setup(n_views: int = 3, spacing: float = 0.2):
    """A vertical cane at world x=0, z=1 seen by `n_views` cameras along x, looking +z."""
    poses = np.stack([_pose(k * spacing) for k in range(n_views)])
    maps = []
    for k in range(n_views):
        m = np.zeros((H, W), np.uint8)
        u = int(round(FX * (0.0 - k * spacing) / 1.0 + W / 2))
        m[:, u] = F.CANE
        maps.append(m)
    cams = {"side": F.Camera(K=K, baseline_m=0.1, width=W, height=H, poses=poses)}
    return {"side": poses}, cams, {"side": maps}


def test_smeared_point_dropped_true_point_kept():
    poses, cams, maps = _setup()
    # both from view 0's pixel of the cane: at the cane's depth, and smeared to 2 m behind it
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.0, 0.1, 1.0]])
    prov = np.zeros((3, 4), np.int32)
    hits, seen = silhouette_votes(pts, prov, poses, cams, maps, dilate_px=1)
    assert seen.tolist() == [2, 2, 2]  # the two other views; the own view abstains
    assert hits.tolist() == [2, 0, 2]
    classes = np.full(3, F.CANE, np.uint8)
    keep = silhouette_filter(pts, classes, prov, poses, cams, maps, share=0.75)
    assert keep.tolist() == [True, False, True]


def test_background_unlabelled_and_unseen_points_kept():
    poses, cams, maps = _setup()
    maps["side"][2][:] = F.UNLABELLED  # an unlabelled image abstains
    pts = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0], [50.0, 0.0, 1.0]])
    prov = np.zeros((3, 4), np.int32)
    classes = np.array([F.BACKGROUND, F.CANE, F.CANE], np.uint8)
    hits, seen = silhouette_votes(pts, prov, poses, cams, maps)
    assert seen.tolist() == [1, 1, 0]  # point 2 is outside every other frame
    keep = silhouette_filter(pts, classes, prov, poses, cams, maps)
    # background is not judged; the smeared cane point fails its one vote; unseen is kept
    assert keep.tolist() == [True, False, True]


def test_dilation_tolerates_a_pixel_of_pose_error():
    poses, cams, maps = _setup()
    pts = np.array([[0.012, 0.0, 1.0]])  # 1.2 px off the cane in every view
    prov = np.zeros((1, 4), np.int32)
    assert silhouette_votes(pts, prov, poses, cams, maps, dilate_px=0)[0].tolist() == [0]
    assert silhouette_votes(pts, prov, poses, cams, maps, dilate_px=2)[0].tolist() == [2]


def test_free_space_violation_counts_images_that_saw_through_the_point():
    from vinedata.clouds.consistency import free_space_votes

    poses, cams, _ = _setup()
    fb = FX * 0.1
    # every image sees a wall at 2 m; a point at 1 m floats in front of it in the two
    # other images, a point at 2 m lies on it, one at 3 m is hidden behind it
    disp = {"side": [np.full((H, W), fb / 2.0, np.float32) for _ in range(3)]}
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.0, 0.0, 3.0]])
    prov = np.zeros((3, 4), np.int32)
    assert free_space_votes(pts, prov, poses, cams, disp).tolist() == [2, 0, 0]
    # an image without a valid disparity there abstains
    disp["side"][1][:] = np.nan
    assert free_space_votes(pts, prov, poses, cams, disp).tolist() == [1, 0, 0]
    # within the relative tolerance is not a violation: 1.9 m before a 2 m wall at 10 %
    near = np.array([[0.0, 0.0, 1.9]])
    assert free_space_votes(near, prov[:1], poses, cams, disp, tolerance=0.1).tolist() == [0]
    assert free_space_votes(near, prov[:1], poses, cams, disp, tolerance=0.01).tolist() == [1]


def test_the_default_free_space_check_lets_one_image_dissent():
    from vinedata.clouds.params import CloudParams

    poses, cams, _ = _setup()
    fb = FX * 0.1
    # a cane point at 1 m, from image 0, in front of a wall at 2 m that images 1 and 2 see
    disp = {"side": [np.full((H, W), fb / 2.0, np.float32) for _ in range(3)]}
    pts, classes = np.array([[0.0, 0.0, 1.0]]), np.array([F.CANE])
    prov = np.zeros((1, 4), np.int32)
    n = CloudParams().free_space_violations
    assert n == 1

    def kept(max_violations):
        return consistency_filter(pts, classes, prov, poses, cams, None, disp, None,
                                  max_violations, average=False)[0].tolist()

    assert kept(n) == [False]  # two images saw through it
    disp["side"][1][:] = np.nan  # now only image 2 does
    assert kept(n) == [True] and kept(0) == [False]


def test_fragment_filter_drops_small_isolated_plant_pieces():
    from vinedata.clouds.consistency import fragment_filter

    line = np.c_[np.linspace(0, 0.5, 200), np.zeros(200), np.zeros(200)]  # 0.5 m cane
    piece = np.c_[np.linspace(0, 0.02, 10), np.full(10, 0.3), np.zeros(10)]  # 2 cm, 30 cm off
    bg = np.array([[5.0, 5.0, 5.0]])  # background is never judged
    pts = np.concatenate([line, piece, bg])
    cls = np.r_[np.full(210, F.CANE), F.BACKGROUND].astype(np.uint8)
    keep = fragment_filter(pts, cls, min_points=50)
    assert keep[:200].all() and not keep[200:210].any() and keep[210]
    assert fragment_filter(pts, cls, min_points=0).all()


def test_multiview_average_moves_a_point_to_the_mean_of_agreeing_views():
    from vinedata.clouds.consistency import multiview_average

    poses, cams, _ = _setup()
    fb = FX * 0.1
    # views 1 and 2 see a wall at exactly 1 m; view 0's point is 1 cm too far
    disp = {"side": [np.full((H, W), fb / 1.0, np.float32) for _ in range(3)]}
    pts = np.array([[0.0, 0.0, 1.01], [0.0, 0.0, 1.5]])
    prov = np.zeros((2, 4), np.int32)
    moved, agree = multiview_average(pts, prov, poses, cams, disp, tolerance=0.015)
    assert agree.tolist() == [2, 0]  # the point 50 cm off agrees with nothing: left alone
    assert moved[0, 2] == pytest.approx((1.01 + 1.0 + 1.0) / 3, abs=1e-9)
    assert np.allclose(moved[1], pts[1])


def test_outlier_filter_drops_lone_plant_points_and_never_background():
    from vinedata.clouds.consistency import outlier_filter

    line = np.c_[np.linspace(0, 0.5, 250), np.zeros(250), np.zeros(250)]  # 2 mm spacing
    stray = np.array([[0.25, 0.05, 0.0]])  # 5 cm beside the cane
    bg = np.array([[5.0, 5.0, 5.0]])  # a lone background point is never judged
    pts = np.concatenate([line, stray, bg])
    cls = np.r_[np.full(251, F.CANE), F.BACKGROUND].astype(np.uint8)
    assert outlier_filter(pts, cls).all()  # both tests off by default
    stat = outlier_filter(pts, cls, statistical_neighbours=10, statistical_std=2.0)
    assert stat[:250].all() and not stat[250] and stat[251]
    # radius: a cane point has 8 others within 1 cm (4 each side), the stray none; the
    # line's last 4 points at each end have 4-7
    rad = outlier_filter(pts, cls, radius_min_points=8, radius_m=0.01)
    assert rad[4:246].all() and not rad[:4].any() and not rad[246:250].any()
    assert not rad[250] and rad[251]
    loose = outlier_filter(pts, cls, radius_min_points=6, radius_m=0.01)
    assert loose[2:248].all() and not loose[[0, 1, 248, 249, 250]].any()


def test_cloud_params_reject_bad_outlier_settings():
    from vinedata.clouds.params import CloudParams
    from vinedata.errors import VineError

    CloudParams(statistical_neighbours=20, radius_min_points=3)
    for bad in (dict(statistical_neighbours=-1), dict(statistical_std=0.0),
                dict(radius_min_points=-2), dict(radius_outlier_m=0.0)):
        with pytest.raises(VineError, match="outlier removal"):
            CloudParams(**bad)
