"""Stereo: back-projection of known disparity, and SGBM on textured planes at known depths."""

from __future__ import annotations

import numpy as np
import pytest

from vinedata.errors import VineError
from vinedata.clouds.stereo import (SGBMParams, depth_to_disparity, disparity_range,
                             disparity_to_points, sgbm_disparity, transform)
from vinedata.testing import tiny_scan

FX, B = 400.0, 0.1


def _texture(h, w, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float64)
    for scale in (1, 3, 9):  # multi-scale noise so every window has texture
        n = rng.random((h // scale + 2, w // scale + 2))
        img += cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC)
    img = (255 * (img - img.min()) / np.ptp(img)).astype(np.uint8)
    return np.repeat(img[..., None], 3, axis=2)


def _pair(d_of_u, h=120, w=200, seed=0):
    """Left texture and the right image a plane of disparity d(u_left) = a + b*u_left gives."""
    import cv2

    a, b = d_of_u
    left = _texture(h, w + 64, seed)[:, :w]
    src = _texture(h, w + 64, seed)
    ur = np.arange(w, dtype=np.float32)
    ul = (ur + a) / (1.0 - b)  # solve u_r = u_l - (a + b u_l) for u_l
    mx = np.repeat(ul[None], h, axis=0).astype(np.float32)
    my = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
    right = cv2.remap(src, mx, my, cv2.INTER_LINEAR)
    return left, right


def test_back_projection_of_tiny_scan_plane_is_exact():
    s = tiny_scan(depth_m=1.0)
    cam = s.cameras["side"]
    pts, rows, cols = disparity_to_points(s.disparity["side"][0], cam.K, cam.baseline_m)
    assert pts.shape == (32 * 40, 3)
    assert np.allclose(pts[:, 2], 1.0, atol=1e-6)
    i = np.flatnonzero((rows == 16) & (cols == 20))[0]  # the principal point
    assert np.allclose(pts[i], [0, 0, 1.0], atol=1e-6)
    j = np.flatnonzero((rows == 0) & (cols == 0))[0]
    assert np.allclose(pts[j], [-20 / 50.0, -16 / 50.0, 1.0], atol=1e-6)
    # into the world: every point lies on the plane 1 m in front of the side camera (y = 0)
    world = transform(pts, cam.poses[3])
    assert np.allclose(world[:, 1], 0.0, atol=1e-6)


def test_back_projection_skips_invalid_and_steps():
    d = np.full((10, 12), 20.0, np.float32)
    d[0, 0] = np.nan
    d[1, 1] = -3.0
    d[2, 2] = 0.0
    pts, rows, cols = disparity_to_points(d, np.array([[100, 0, 6], [0, 100, 5], [0, 0, 1.0]]), 0.1)
    assert len(pts) == 120 - 3
    pts2, rows2, cols2 = disparity_to_points(d, np.eye(3) * 100, 0.1, step=2)
    assert set(rows2.tolist()) == {2, 4, 6, 8} | {0} and len(pts2) == 5 * 6 - 2
    valid = np.zeros_like(d, bool)
    valid[5, 5] = True
    assert len(disparity_to_points(d, np.eye(3), 1.0, valid=valid)[0]) == 1
    with pytest.raises(VineError, match="2-D"):
        disparity_to_points(np.zeros((2, 3, 4)), np.eye(3), 1.0)


def test_depth_to_disparity():
    depth = np.array([[1.0, 2.0], [np.inf, 0.0]])
    d = depth_to_disparity(depth, FX, B)
    assert d[0, 0] == pytest.approx(40.0) and d[0, 1] == pytest.approx(20.0)
    assert np.isnan(d[1]).all()


def test_disparity_range_covers_depths():
    lo, n = disparity_range(FX, B, SGBMParams(min_depth_m=0.5, max_depth_m=2.0))
    assert lo == 20 and n % 16 == 0 and lo + n >= 80
    with pytest.raises(VineError, match="depth range"):
        disparity_range(FX, B, SGBMParams(min_depth_m=2.0, max_depth_m=1.0))


@pytest.mark.parametrize("depth_m", [0.8, 1.25])
def test_sgbm_recovers_fronto_parallel_plane_depth(depth_m):
    d_true = FX * B / depth_m  # 50 and 32 px
    left, right = _pair((d_true, 0.0))
    disp = sgbm_disparity(left, right, FX, B, SGBMParams(min_depth_m=0.5, max_depth_m=3.0))
    inner = disp[10:-10, 90:-10]  # columns that the right image sees
    assert np.isfinite(inner).mean() > 0.9
    assert np.nanmedian(np.abs(inner - d_true)) < 0.25
    K = np.array([[FX, 0, 100], [0, FX, 60], [0, 0, 1.0]])
    pts, _, _ = disparity_to_points(disp, K, B)
    assert np.median(pts[:, 2]) == pytest.approx(depth_m, rel=0.01)


def test_sgbm_recovers_slanted_plane():
    a, b = 30.0, 0.05  # disparity grows from 30 px to 40 px across the image
    left, right = _pair((a, b))
    disp = sgbm_disparity(left, right, FX, B, SGBMParams(min_depth_m=0.5, max_depth_m=3.0))
    u = np.arange(disp.shape[1])
    truth = np.broadcast_to(a + b * u, disp.shape)
    err = np.abs(disp - truth)[10:-10, 100:-10]  # SGBM leaves min+num disparities columns
    assert np.isfinite(err).mean() > 0.85
    assert np.nanmedian(err) < 0.35


def test_sgbm_matches_the_left_border_when_padded():
    d_true = FX * B / 0.8  # 50 px
    left, right = _pair((d_true, 0.0))
    p = SGBMParams(min_depth_m=0.5, max_depth_m=3.0, upsample=1)
    d_min, n = disparity_range(FX, B, p)
    assert d_min + n == 93  # the columns OpenCV leaves out of an unpadded match
    border = (slice(10, -10), slice(60, 90))  # their match (u - 50) lies inside the right image
    bare = sgbm_disparity(left, right, FX, B, SGBMParams(**{**p.to_dict(), "pad_left": False}))
    assert np.isnan(bare[border]).all()
    padded = sgbm_disparity(left, right, FX, B, p)
    assert padded.shape == left.shape[:2]
    assert np.isfinite(padded[border]).mean() > 0.9
    assert np.nanmedian(np.abs(padded[border] - d_true)) < 0.25
    # away from the border the padding changes (almost) nothing
    inner = (slice(10, -10), slice(100, -10))
    assert np.nanmedian(np.abs(padded[inner] - bare[inner])) < 1e-6


def test_an_image_narrower_than_the_search_is_matched_when_padded():
    d_true = FX * B / 0.8  # 50 px
    left, right = _pair((d_true, 0.0), w=84)
    p = SGBMParams(min_depth_m=0.5, max_depth_m=3.0, upsample=1)
    d_min, n = disparity_range(FX, B, p)
    assert d_min < 84 < d_min + n  # wider than minDisparity, narrower than the search
    with pytest.raises(VineError, match="cannot search disparities .* unpadded"):
        sgbm_disparity(left, right, FX, B, SGBMParams(**{**p.to_dict(), "pad_left": False}))
    d = sgbm_disparity(left, right, FX, B, p)
    assert d.shape == left.shape[:2]
    inside = (slice(10, -10), slice(60, 80))  # their match (u - 50) lies in the right image
    assert np.isfinite(d[inside]).mean() > 0.9
    assert np.nanmedian(np.abs(d[inside] - d_true)) < 0.25


def test_sgbm_bad_input():
    with pytest.raises(VineError, match="shapes differ"):
        sgbm_disparity(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 12, 3), np.uint8), FX, B)
    with pytest.raises(VineError, match="cannot search disparities 6..102 unpadded"):
        sgbm_disparity(np.zeros((32, 32), np.uint8), np.zeros((32, 32), np.uint8), FX, B,
                       SGBMParams(pad_left=False))
    # padded, an image must still be wider than minDisparity (6 px at 6 m here)
    with pytest.raises(VineError, match="cannot search disparities 6..102;"):
        sgbm_disparity(np.zeros((32, 6), np.uint8), np.zeros((32, 6), np.uint8), FX, B)
    with pytest.raises(VineError, match="unknown SGBM mode"):
        sgbm_disparity(np.zeros((32, 32), np.uint8), np.zeros((32, 32), np.uint8), FX, B,
                       SGBMParams(mode="fast"))


def test_sgbm_wide_search_runs_downscaled_and_keeps_scale():
    d_true = 60.0
    left, right = _pair((d_true, 0.0), h=120, w=480)
    # 0.2..3 m at fx 400 needs 192 levels: with at most 100 it matches at half size
    p = SGBMParams(min_depth_m=0.2, max_depth_m=3.0, max_disparities=100, block_size=3)
    disp = sgbm_disparity(left, right, FX, B, p)
    assert disp.shape == (120, 480)
    inner = disp[10:-10, 240:-10]
    assert np.isfinite(inner).mean() > 0.6
    assert np.nanmedian(np.abs(inner - d_true)) < 2.0


def _bar_pair(width_px=3, d_bg=20, d_bar=40, h=120, w=240, seed=0):
    """A textured background plane at disparity `d_bg` and, in front of it, a vertical bar
    `width_px` wide (a cane at `small`) at `d_bar`, with its own texture along it."""
    bg = _texture(h, w + 64, seed)
    rng = np.random.default_rng(seed + 1)
    bar = (rng.random((h, 1, 1)) * 120 + 130 * (rng.random() > 0.5)).astype(np.uint8)
    bar = bar.repeat(width_px, 1).repeat(3, 2)
    left, right, u0 = bg[:, :w].copy(), bg[:, d_bg:d_bg + w].copy(), 150
    left[:, u0:u0 + width_px] = bar
    right[:, u0 - d_bar:u0 - d_bar + width_px] = bar
    return left, right, u0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_matching_enlarged_images_keeps_a_three_pixel_cane_off_the_background(seed):
    # at its own size a 3 px bar sits inside one 5 px window with the background: SGBM
    # gives most of it the background's disparity (20 px off); matched at twice the size
    # (the default below 1000 px) it keeps its own
    left, right, u0 = _bar_pair(3, seed=seed)
    within = {}
    for up in (1, 2):
        d = sgbm_disparity(left, right, FX, B,
                           SGBMParams(min_depth_m=0.5, max_depth_m=3.0, upsample=up))
        assert d.shape == left.shape[:2] and d.dtype == np.float32
        err = np.abs(d[10:-10, u0:u0 + 3] - 40.0)
        within[up] = float(np.mean(np.nan_to_num(err, nan=99.0) <= 1.0))
    assert within[1] < 0.3 and within[2] > 0.8
    assert SGBMParams().upsample == 2  # the default
    with pytest.raises(VineError, match="must be whole factors"):
        sgbm_disparity(left, right, FX, B, SGBMParams(upsample=1.5))


def test_upsampled_disparity_is_the_block_mean_of_valid_values_on_the_original_grid(
        monkeypatch):
    from vinedata.clouds import stereo

    big = np.array([[1.0, 3.0, np.nan, np.nan], [5.0, 7.0, np.nan, 8.0]], np.float32)
    seen = {}

    def fake(left, right, fx, baseline_m, p):
        seen.update(shape=left.shape, fx=fx, block=p.block_size, p=(p.p1_per_px, p.p2_per_px))
        return big if left.shape[0] == 2 else big[1:]

    monkeypatch.setattr(stereo, "_sgbm", fake)  # the enlarged map, 2 x 4 (or its 2nd row)
    d = stereo.upsampled_disparity(np.zeros((1, 2), np.uint8), np.zeros((1, 2), np.uint8),
                                   FX, B, SGBMParams(upsample_rows=2))
    np.testing.assert_allclose(d, [[(1 + 3 + 5 + 7) / 4 / 2, 8.0 / 2]])
    assert seen == {"shape": (2, 4), "fx": 2 * FX, "block": 3, "p": (4, 16)}
    # the columns alone (the default): each pixel the mean of its two enlarged columns
    d = stereo.upsampled_disparity(np.zeros((1, 2), np.uint8), np.zeros((1, 2), np.uint8),
                                   FX, B, SGBMParams())
    np.testing.assert_allclose(d, [[(5 + 7) / 2 / 2, 8.0 / 2]])
    assert seen["shape"] == (1, 4) and seen["block"] == 3


def test_the_default_matcher_enlarges_the_columns_alone_with_a_three_pixel_window(monkeypatch):
    from vinedata.clouds import stereo

    shapes = []
    real = stereo._sgbm

    def spy(left, right, fx, baseline_m, p):
        shapes.append((left.shape[:2], p.block_size))
        return real(left, right, fx, baseline_m, p)

    monkeypatch.setattr(stereo, "_sgbm", spy)
    left, right, _ = _bar_pair(3, seed=1)
    p = SGBMParams(min_depth_m=0.5, max_depth_m=3.0)
    d = sgbm_disparity(left, right, FX, B, p)
    h, w = left.shape[:2]
    assert d.shape == (h, w) and shapes == [((h, 2 * w), 3)]
    sgbm_disparity(left, right, FX, B, SGBMParams(min_depth_m=0.5, max_depth_m=3.0,
                                                  upsample_rows=2, upsampled_block_size=5))
    assert shapes[-1] == ((2 * h, 2 * w), 5)
    for bad in (dict(upsample_rows=0), dict(upsampled_block_size=4),
                dict(upsampled_p1_per_px=16, upsampled_p2_per_px=16)):
        with pytest.raises(VineError, match="upsample"):
            sgbm_disparity(left, right, FX, B, SGBMParams(**bad))


def test_matcher_runs_on_the_luma_of_colour_pairs_when_asked():
    import cv2

    left, right, u0 = _bar_pair(3, seed=5)
    # colour the pair: the same luma texture under a tint the grey matcher must not see
    tint = np.array([1.0, 0.7, 0.4])
    left = np.clip(left * tint, 0, 255).astype(np.uint8)
    right = np.clip(right * tint, 0, 255).astype(np.uint8)
    p = SGBMParams(min_depth_m=0.5, max_depth_m=3.0, grey=True)
    assert not SGBMParams().grey  # the default matches the colour channels
    grey = [cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (left, right)]
    d = sgbm_disparity(left, right, FX, B, p)
    np.testing.assert_array_equal(d, sgbm_disparity(*grey, FX, B, p))
    colour = sgbm_disparity(left, right, FX, B, SGBMParams(min_depth_m=0.5, max_depth_m=3.0))
    assert not np.array_equal(np.isnan(d), np.isnan(colour)) or not np.allclose(
        d, colour, equal_nan=True)  # the three channels were matched: another map
    # on luma the 3 px bar still keeps its own disparity (40 px) where it is matched
    err = np.abs(d[10:-10, u0:u0 + 3] - 40.0)
    assert np.mean(np.nan_to_num(err, nan=99.0) <= 1.0) > 0.8


def test_opencv_threads_sets_the_count_inside_and_restores_it():
    import cv2

    from vinedata.clouds.stereo import opencv_threads

    before = cv2.getNumThreads()
    with opencv_threads(1):
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == before
    with pytest.raises(RuntimeError):
        with opencv_threads(1):
            raise RuntimeError("inside")
    assert cv2.getNumThreads() == before
