"""Polygon labels: known masks from constructed polygons, and the mask round trip."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vinedata import format as F
from vinedata.errors import VineError
from vinedata.labels import fill_polygon, mask_to_polygons, rasterize_polygons, winding_numbers


def test_square_with_hole():
    poly = {"label": "post", "points": [[2, 2], [17, 2], [17, 17], [2, 17]],
            "holes": [[[6, 6], [13, 6], [13, 13], [6, 13]]]}
    m = rasterize_polygons([poly], (20, 20))
    assert m[2:18, 2:18].sum() // F.POST == 16 * 16 - 6 * 6  # the hole's interior is 6x6
    assert m[9, 9] == F.BACKGROUND and m[6, 6] == F.POST and m[0, 0] == F.BACKGROUND


def test_winding_numbers_known_answer():
    # a square traced twice: winding -2 at the pixel centres inside (its left edge runs up,
    # -1 to its right, each time round), half-open on the border (left and top rows in)
    sq = np.array([[1, 1], [4, 1], [4, 4], [1, 4]] * 2, float)
    r0, c0, wind = winding_numbers(sq, (6, 6))
    assert (r0, c0) == (1, 1) and wind.shape == (4, 4)
    assert (wind[:3, :3] == -2).all() and (wind[3, :] == 0).all() and (wind[:, 3] == 0).all()
    assert winding_numbers(sq + 10, (6, 6)) is None  # misses the image


def test_fill_polygon_one_rule_hole_and_self_overlap():
    # a polygon with a hole: the outline's pixels in, the hole's strict interior out
    m = fill_polygon([[1, 1], [8, 1], [8, 8], [1, 8]], (10, 10), [[[3, 3], [6, 3], [6, 6], [3, 6]]])
    want = np.zeros((10, 10), bool)
    want[1:9, 1:9] = True
    want[4:6, 4:6] = False
    assert np.array_equal(m, want)
    # self-overlapping: a square traced twice is wound twice, and filled (even-odd: empty)
    twice = [[1, 1], [8, 1], [8, 8], [1, 8]] * 2
    assert np.array_equal(fill_polygon(twice, (10, 10)), fill_polygon(twice[:4], (10, 10)))
    # a pentagram: its doubly wound centre is filled too
    a = np.deg2rad(90 + 144 * np.arange(5))
    star = np.stack([20 + 15 * np.cos(a), 20 - 15 * np.sin(a)], 1)
    m = fill_polygon(star, (40, 40))
    assert m[20, 20] and m[8, 20] and not m[20, 3]
    # rasterize_polygons paints exactly fill_polygon's pixels
    poly = {"label": "leaf", "points": star.tolist()}
    assert np.array_equal(rasterize_polygons([poly], (40, 40)) == F.LEAF, m)


def test_priority_cane_over_leaf_over_cordon():
    cordon = {"label": "cordon", "points": [[0, 0], [9, 0], [9, 9], [0, 9]]}
    leaf = {"label": "leaf", "points": [[3, 0], [9, 0], [9, 9], [3, 9]]}
    cane = {"label": "cane", "points": [[6, 0], [9, 0], [9, 9], [6, 9]]}
    for order in ([cordon, leaf, cane], [cane, leaf, cordon], [leaf, cane, cordon]):
        m = rasterize_polygons(order, (10, 10))
        assert (m[:, :3] == F.CORDON).all() and (m[:, 3:6] == F.LEAF).all()
        assert (m[:, 6:] == F.CANE).all()


def test_self_intersecting_bow_tie_fills_both_lobes():
    bow = {"label": "cane", "points": [[0, 0], [20, 20], [20, 0], [0, 20]]}
    m = rasterize_polygons([bow], (21, 21))
    assert m[10, 2] == F.CANE and m[10, 18] == F.CANE  # left and right lobes
    assert m[2, 10] == F.BACKGROUND and m[18, 10] == F.BACKGROUND


def test_clipped_to_image_and_bad_polygons():
    m = rasterize_polygons([{"label": "sign", "points": [[-50, -50], [5, -50], [5, 5], [-50, 5]]}],
                           (10, 10), fill=F.UNLABELLED)
    assert (m[:6, :6] == F.SIGN).all() and m[9, 9] == F.UNLABELLED
    with pytest.raises(VineError, match="unknown label"):
        rasterize_polygons([{"label": "grape", "points": [[0, 0], [1, 0], [1, 1]]}], (4, 4))
    with pytest.raises(VineError, match="at least three"):
        rasterize_polygons([{"label": "cane", "points": [[0, 0], [1, 0]]}], (4, 4))


def test_mask_round_trip_is_pixel_exact_for_blobs():
    rng = np.random.default_rng(0)
    cls = np.zeros((60, 80), np.uint8)
    inst = np.zeros((60, 80), np.int32)
    cls[5:20, 5:40], inst[5:20, 5:40] = F.CORDON, 1
    cls[25:55, 10:14], inst[25:55, 10:14] = F.CANE, 2
    yy, xx = np.mgrid[:60, :80]
    disk = (yy - 40) ** 2 + (xx - 60) ** 2 < 12 ** 2
    cls[disk], inst[disk] = F.LEAF, 3
    cls[38:42, 58:62], inst[38:42, 58:62] = F.BACKGROUND, 0  # a hole in the leaf
    polys = mask_to_polygons(cls, inst)
    back = rasterize_polygons(polys, cls.shape)
    assert (back == cls).mean() == 1.0, rng


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-30, 70), st.floats(-30, 70)), min_size=3, max_size=12),
       st.sampled_from(F.CLASSES[1:]))
def test_rasteriser_never_crashes_and_stays_in_range(points, label):
    m = rasterize_polygons([{"label": label, "points": [list(p) for p in points]}], (40, 40))
    assert m.shape == (40, 40) and m.dtype == np.uint8
    assert set(np.unique(m)) <= {F.BACKGROUND, F.CLASS_ID[label]}
