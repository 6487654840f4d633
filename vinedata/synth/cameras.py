"""The camera rig: side- and down-facing rectified stereo pairs on a linear slider.

Intrinsics follow the real cameras (2448 x 2048 px, about 8 mm lens on 3.45 um pixels, so
fx ~ 2320 px, ~56 degrees horizontal field); lower-resolution presets scale K. The slider
runs along the row at the pole distance from the post, slightly yawed, as a robot parked
beside a vine would be; the stored ("initial") poses carry a calibration and slider error.
"""

from __future__ import annotations

import numpy as np

from vinedata import format as F

FULL_WIDTH, FULL_HEIGHT = 2448, 2048
FULL_FX = 2320.0
BASELINE_M = {"side": 0.10, "down": 0.10}
SLIDER_SPAN_M = 1.0  # first to last of the 7 positions


def intrinsics(width: int, height: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """Rectified K scaled from the full-resolution camera (pixel centres at integers)."""
    s = width / FULL_WIDTH
    fx = FULL_FX * s * (1.0 + (0.01 * rng.standard_normal() if rng is not None else 0.0))
    cx = (FULL_WIDTH / 2 + (8 * rng.standard_normal() if rng is not None else 0.0)) * s - 0.5
    cy = (FULL_HEIGHT / 2 + (8 * rng.standard_normal() if rng is not None else 0.0)) * s - 0.5
    return np.array([[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]])


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix."""
    axis = np.asarray(axis, float)
    axis = axis / (np.linalg.norm(axis) + 1e-15)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def look_rotation(forward: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Camera-to-world rotation (OpenCV axes: x right, y down, z forward)."""
    z = forward / np.linalg.norm(forward)
    x = right - np.dot(right, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def perturb(pose: np.ndarray, rng: np.random.Generator, rot_deg: float, trans_m: float) -> np.ndarray:
    """A pose moved by a random small rotation and translation (in the camera frame)."""
    d = np.eye(4)
    d[:3, :3] = rotation(rng.standard_normal(3), np.deg2rad(rot_deg) * rng.standard_normal())
    d[:3, 3] = trans_m * rng.standard_normal(3)
    return pose @ d


def rig(rng: np.random.Generator, width: int, height: int) -> dict:
    """True and initial poses of both pairs, their K and baselines, and the pole distance."""
    pole_distance = rng.uniform(0.85, 1.25)  # post centre to the side cameras' rail
    yaw = np.deg2rad(rng.uniform(-3.0, 3.0))  # robot not quite parallel to the row
    x0 = rng.uniform(-0.1, 0.1)
    along = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    toward = np.array([-np.sin(yaw), np.cos(yaw), 0.0])  # robot -> vine
    up = np.array([0.0, 0.0, 1.0])
    offsets = np.linspace(-SLIDER_SPAN_M / 2, SLIDER_SPAN_M / 2, F.N_POSITIONS) + x0
    # the rail passes pole_distance in front of the post at x0, yawed about that point
    rail0 = np.array([x0, -pole_distance, 0.0])
    out: dict = {"pairs": {}, "yaw_rad": float(yaw)}
    specs = {
        # side pair: about chest height looking across at the curtain, tilted up a little
        "side": dict(height=rng.uniform(1.35, 1.55), back=0.0, pitch=np.deg2rad(rng.uniform(4, 10))),
        # down pair: above the cordon looking across and down onto it
        "down": dict(height=rng.uniform(2.15, 2.35), back=0.05, pitch=-np.deg2rad(rng.uniform(24, 34))),
    }
    centres_y = []
    for pair, sp in specs.items():
        B = BASELINE_M[pair]
        fwd = rotation(along, sp["pitch"]) @ toward
        R = look_rotation(fwd, along)
        true = np.zeros((F.N_POSITIONS, 4, 4))
        for k, off in enumerate(offsets):
            # the pair is centred on the slider carriage; the left camera is B/2 to the left
            c = rail0 + (off - x0) * along - sp["back"] * toward + sp["height"] * up - 0.5 * B * along
            true[k] = np.eye(4)
            true[k, :3, :3] = R
            true[k, :3, 3] = c
            if pair == "side":
                centres_y.append(c + 0.5 * B * along)
        # stored poses: one calibration error for the pair, plus slider error per position
        calib = perturb(np.eye(4), rng, 0.3, 0.004)
        init = np.stack([perturb(true[k] @ calib, rng, 0.1, 0.002) for k in range(F.N_POSITIONS)])
        out["pairs"][pair] = dict(K=intrinsics(width, height, rng), baseline=B, true=true, init=init)
    # pole distance as the robot measures it: mean horizontal distance rail -> post axis
    # along the viewing direction
    cy = np.array(centres_y)
    out["pole_distance_m"] = float(np.mean(np.abs((-cy[:, :2]) @ toward[:2])))
    return out
