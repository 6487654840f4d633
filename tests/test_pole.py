"""Pole distance from post points (`vinedata.clouds.pole`) on constructed posts and rails."""

import numpy as np
import pytest

from vinedata import format as F
from vinedata.clouds.pole import central_post, fit_circle, pole_distance


def _rail(distance: float, yaw_deg: float = 0.0) -> np.ndarray:
    """Side-pair left-camera poses along a rail `distance` in front of a post at the origin,
    looking along +y (OpenCV axes: x along the rail, y down, z towards the vine)."""
    a = np.deg2rad(yaw_deg)
    along = np.array([np.cos(a), np.sin(a), 0.0])
    toward = np.array([-np.sin(a), np.cos(a), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    R = np.c_[along, down, toward]
    poses = np.zeros((7, 4, 4))
    for k, s in enumerate(np.linspace(-0.3, 0.3, 7)):
        poses[k] = np.eye(4)
        poses[k, :3, :3] = R
        # the carriage (midway between the cameras) is at s along the rail
        poses[k, :3, 3] = -distance * toward + s * along + 1.4 * np.array([0, 0, 1.0]) - 0.05 * along
    return poses


def _post(x: float, radius: float, n: int, rng, facing=(0.0, -1.0)) -> np.ndarray:
    """Surface points of the robot-facing half of a vertical post at (x, 0)."""
    phi0 = np.arctan2(facing[1], facing[0])
    phi = phi0 + rng.uniform(-np.pi / 2, np.pi / 2, n)
    z = rng.uniform(0.2, 1.8, n)
    pts = np.c_[x + radius * np.cos(phi), radius * np.sin(phi), z]
    return pts + rng.normal(0, 0.001, pts.shape)


def test_circle_fit_recovers_centre_of_a_half_circle():
    rng = np.random.default_rng(0)
    phi = rng.uniform(np.pi, 2 * np.pi, 300)
    xy = np.c_[0.3 + 0.05 * np.cos(phi), -0.2 + 0.05 * np.sin(phi)]
    xy[:10] += 0.5  # outliers are trimmed
    c, r = fit_circle(xy)
    assert np.allclose(c, [0.3, -0.2], atol=1e-3) and r == pytest.approx(0.05, abs=1e-3)


@pytest.mark.parametrize("yaw", [0.0, 3.0])
def test_pole_distance_is_to_the_axis_not_the_surface(yaw):
    rng = np.random.default_rng(1)
    post = _post(0.0, 0.055, 2000, rng)
    neighbour = _post(2.4, 0.055, 2000, rng)  # the next vine's post, at the frame's edge
    cane = rng.normal(0, 0.3, (500, 3))
    pts = np.concatenate([post, neighbour, cane])
    cls = np.r_[np.full(4000, F.POST), np.full(500, F.CANE)].astype(np.uint8)
    rec = pole_distance(pts, cls, {"side": _rail(1.05, yaw)}, {"side": 0.1})
    assert rec["n_post_points"] == 2000  # the central post only
    assert rec["centre"] == "silhouette width and front depth"
    assert rec["post_radius_m"] == pytest.approx(0.055, abs=0.003)
    assert rec[F.A_POLE_DISTANCE] == pytest.approx(1.05, abs=0.003)
    # the surface's centroid would be ~3.5 cm nearer: the axis is what is measured
    assert abs(rec[F.A_POLE_DISTANCE] - (1.05 - 0.035)) > 0.02


def test_too_few_post_points_give_nan_and_a_reason():
    rng = np.random.default_rng(2)
    pts = _post(0.0, 0.05, 20, rng)
    rec = pole_distance(pts, np.full(20, F.POST, np.uint8), {"side": _rail(1.0)}, {"side": 0.1})
    assert np.isnan(rec[F.A_POLE_DISTANCE]) and rec["n_post_points"] == 20
    assert "20 post points" in rec["reason"]
    rec = pole_distance(pts, np.full(20, F.CANE, np.uint8), {"side": _rail(1.0)}, {"side": 0.1})
    assert rec["n_post_points"] == 0 and "0 post points" in rec["reason"]


def test_central_post_picks_the_run_nearest_the_slider_middle():
    s = np.r_[np.full(100, -1.2), np.full(100, 0.05), np.full(100, 1.3)]
    pts = np.c_[s, np.zeros(300), np.zeros(300)]
    keep = central_post(pts, np.zeros(3), np.array([1.0, 0, 0]))
    assert keep.sum() == 100 and np.all(pts[keep, 0] == 0.05)


def test_post_labelled_cordon_is_found_as_the_tallest_column():
    """Masks that call the post cordon: the top of the tallest old-wood column is the post."""
    rng = np.random.default_rng(3)
    post = _post(0.0, 0.055, 3000, rng)  # z 0.2 .. 1.8
    trunk = _post(0.09, 0.03, 1500, rng)
    trunk = trunk[trunk[:, 2] < 1.55]  # the trunk ends at the cordon wire
    arms = np.c_[rng.uniform(-1, 1, 2000), rng.normal(-0.03, 0.01, 2000), rng.normal(1.55, 0.01, 2000)]
    pts = np.concatenate([post, trunk, arms])
    cls = np.full(len(pts), F.CORDON, np.uint8)
    rec = pole_distance(pts, cls, {"side": _rail(0.95)}, {"side": 0.1})
    assert rec["source"].startswith("0.02-0.14 m below the top of the tallest post/cordon column")
    assert rec[F.A_POLE_DISTANCE] == pytest.approx(0.95, abs=0.005)
    # nothing tall: no guess
    flat = pole_distance(arms, np.full(len(arms), F.CORDON, np.uint8), {"side": _rail(0.95)},
                         {"side": 0.1})
    assert np.isnan(flat[F.A_POLE_DISTANCE]) and "no vertical column" in flat["reason"]


def test_silhouette_centre_is_unbiased_by_depth_noise_where_a_circle_fit_is_not():
    rng = np.random.default_rng(4)
    post = _post(0.0, 0.05, 4000, rng)
    post[:, 1] += rng.normal(0, 0.006, len(post))  # stereo noise along the viewing rays
    cls = np.full(len(post), F.POST, np.uint8)
    sil = pole_distance(post, cls, {"side": _rail(1.0)}, {"side": 0.1})
    circ = pole_distance(post, cls, {"side": _rail(1.0)}, {"side": 0.1}, centre="circle")
    assert abs(sil[F.A_POLE_DISTANCE] - 1.0) < 0.004
    assert abs(circ[F.A_POLE_DISTANCE] - 1.0) > abs(sil[F.A_POLE_DISTANCE] - 1.0)


def test_post_cylinder_selects_the_post_not_the_trunk_beside_it():
    from vinedata.clouds.pole import post_cylinder

    rng = np.random.default_rng(5)
    post = _post(0.0, 0.055, 3000, rng)
    trunk = _post(0.12, 0.03, 1500, rng)
    trunk = trunk[trunk[:, 2] < 1.55]
    pts = np.concatenate([post, trunk])
    rec = pole_distance(pts, np.full(len(pts), F.CORDON, np.uint8), {"side": _rail(0.95)},
                        {"side": 0.1})
    hit = post_cylinder(pts, rec)
    assert hit[:3000].mean() > 0.99 and hit[3000:].mean() < 0.05
    assert not post_cylinder(pts, {F.A_POLE_DISTANCE: float("nan")}).any()


def _post_with_old_wood_labelled_post(rng):
    """A post (z 0.2-1.8) with the trunk beside it and the cordon along the wire also
    labelled post, as the shipped UNet does at `full`, and a neighbour's post."""
    post = _post(0.0, 0.055, 3000, rng)
    trunk = _post(0.13, 0.03, 2000, rng)
    trunk = trunk[trunk[:, 2] < 1.55]  # the trunk ends at the cordon wire
    wire = np.c_[rng.uniform(-0.9, 0.9, 3000), rng.normal(-0.03, 0.01, 3000),
                 rng.normal(1.55, 0.01, 3000)]
    neighbour = _post(2.4, 0.055, 2000, rng)
    return post, trunk, wire, neighbour


def test_post_column_keeps_the_post_under_its_own_top_not_the_trunk_or_wire():
    from vinedata.clouds.pole import post_column

    rng = np.random.default_rng(7)
    post, trunk, wire, _ = _post_with_old_wood_labelled_post(rng)
    pts = np.concatenate([post, trunk, wire])
    keep = post_column(pts, np.zeros(3), np.array([1.0, 0.0, 0.0]))
    is_post = np.r_[np.ones(len(post), bool), np.zeros(len(trunk) + len(wire), bool)]
    # every post point kept; of the rest only the wire's few points in front of the post
    assert keep[is_post].all()
    assert (keep & ~is_post).sum() < 0.05 * (~is_post).sum()
    assert np.abs(pts[keep, 0]).max() < 0.07

    rec = pole_distance(pts, np.full(len(pts), F.POST, np.uint8), {"side": _rail(0.95)},
                        {"side": 0.1})
    assert rec["source"] == "post points"
    assert rec["post_radius_m"] == pytest.approx(0.055, abs=0.005)
    assert rec[F.A_POLE_DISTANCE] == pytest.approx(0.95, abs=0.005)


def test_off_post_is_the_old_wood_beside_the_post_not_the_post_or_a_neighbours():
    from vinedata.clouds.pole import off_post

    rng = np.random.default_rng(8)
    post, trunk, wire, neighbour = _post_with_old_wood_labelled_post(rng)
    pts = np.concatenate([post, trunk, wire, neighbour])
    rec = pole_distance(pts, np.full(len(pts), F.POST, np.uint8), {"side": _rail(0.95)},
                        {"side": 0.1})
    off = off_post(pts, rec)
    n1, n2, n3 = len(post), len(post) + len(trunk), len(post) + len(trunk) + len(wire)
    assert not off[:n1].any()  # the post itself
    assert off[n1:n2].all()  # the trunk beside it
    # the wire within 1 m of the axis (but not where it passes the post), no neighbour post
    assert off[n2:n3].mean() > 0.9 and not off[n3:].any()
    assert not off_post(pts, {F.A_POLE_DISTANCE: float("nan")}).any()


def test_post_relabelling_corrects_the_masks_in_the_direction_the_record_says():
    from vinedata.clouds.pole import post_relabelling

    rng = np.random.default_rng(9)
    post, trunk, wire, neighbour = _post_with_old_wood_labelled_post(rng)
    pts = np.concatenate([post, trunk, wire, neighbour])
    n1, n2 = len(post), len(post) + len(trunk)
    n3 = n2 + len(wire)
    # masks that call the trunk and wire post: those points become cordon, the posts stay
    cls = np.full(len(pts), F.POST, np.uint8)
    rec = pole_distance(pts, cls, {"side": _rail(0.95)}, {"side": 0.1})
    assert rec["top_m"] + rec["axis_point"][2] == pytest.approx(1.8, abs=0.02)
    new = post_relabelling(pts, cls, rec)
    assert (new[:n1] == F.POST).all() and (new[n1:n2] == F.CORDON).all()
    assert (new[n3:] == F.POST).all()  # the neighbour's post is left alone
    # masks that call the post cordon: the geometry's post becomes post, the arms stay
    cls = np.full(len(pts), F.CORDON, np.uint8)
    rec = pole_distance(pts, cls, {"side": _rail(0.95)}, {"side": 0.1})
    assert rec["source"] != "post points"
    new = post_relabelling(pts, cls, rec)
    assert (new[:n1] == F.POST).mean() > 0.95 and (new[n2:n3] == F.POST).mean() < 0.1
    # no pole measured: nothing changes
    assert np.array_equal(post_relabelling(pts, cls, {F.A_POLE_DISTANCE: float("nan")}), cls)


def test_cane_points_on_the_post_become_post_canes_in_front_and_above_stay():
    """Block matching gives a cane pixel in front of the post the post's disparity: the
    cane's points land on the post's surface, labelled cane by the masks."""
    from vinedata.clouds.pole import post_relabelling

    rng = np.random.default_rng(4)
    post = _post(0.0, 0.055, 3000, rng)
    smeared = post[(post[:, 2] > 1.0) & (post[:, 2] < 1.2)]  # on the post's surface
    z = rng.uniform(0.9, 1.3, 400)  # the front of a cane hanging against the post: 8 mm out
    front = np.c_[rng.normal(0.0, 0.003, 400), np.full(400, -0.063), z]
    top = np.c_[rng.normal(0.0, 0.003, 200), np.zeros(200), rng.uniform(1.85, 2.0, 200)]
    pts = np.concatenate([post, smeared, front, top])
    cls = np.r_[np.full(len(post), F.POST), np.full(len(smeared) + 600, F.CANE)].astype(np.uint8)
    rec = pole_distance(pts, cls, {"side": _rail(0.95)}, {"side": 0.1})
    assert rec["source"] == "post points"
    new = post_relabelling(pts, cls, rec)
    a, b = len(post), len(post) + len(smeared)
    assert (new[a:b] == F.POST).all()  # the smeared cane points
    assert (new[b:b + 400] == F.CANE).all()  # the real cane in front of the post
    assert (new[b + 400:] == F.CANE).all()  # and one above its top (the cylinder ends there)
    assert (new[:a] == F.POST).all()
    # cordon there (masks that call the post's edge cordon) is taken up to 1 cm out
    cls[b:b + 400] = F.CORDON
    assert (post_relabelling(pts, cls, rec)[b:b + 400] == F.POST).all()
