"""Vine geometry in metres: a Concord-like high-cordon vine, its neighbours and the trellis.

The world frame is the format's: x along the row, y from the robot towards the vine, z up,
origin on the ground at this vine's post. Woody parts are `Tube`s (a centreline with a
radius per point); everything else (post, sign, leaves, ground) is a triangle `Prop`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vinedata import format as F
from vinedata.synth.mesh import tube_mesh

# Fresh dormant cane wood, kg/m^3 (see dataset_cards/vine-synth.md for the source).
CANE_DENSITY_KG_M3 = 950.0


@dataclass
class Tube:
    """A woody part: centreline points (n, 3) with a radius (n,) at each point."""

    points: np.ndarray
    radius: np.ndarray
    label: int  # class id drawn into the images
    cane_age: int  # 1 = one-year cane, >= 2 older wood; 0 = not wood (wire)
    cane_id: int  # unique per scan; also the instance id of its pixels
    vine_offset: int  # 0 = this vine, -1/+1 = neighbours
    albedo: np.ndarray  # (3,) linear RGB reflectance
    parent: tuple[int, int] | None = None  # (tube index, point index) the first point joins
    in_skeleton: bool = True

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def volume_m3(self) -> float:
        """Volume of the chain of truncated cones along the centreline."""
        from vinedata.synth.weights import cone_volume_m3

        return cone_volume_m3(self.points, self.radius)


@dataclass
class Prop:
    """A non-woody object as a triangle mesh."""

    vertices: np.ndarray  # (n, 3)
    triangles: np.ndarray  # (m, 3)
    label: int
    instance: int  # 0 for background things
    albedo: np.ndarray  # (3,)


@dataclass
class VineScene:
    """Everything in front of the cameras for one scan, plus the vine's parameters."""

    tubes: list[Tube]
    props: list[Prop]
    params: dict = field(default_factory=dict)
    post_xy: tuple[float, float] = (0.0, 0.0)


# Reflectances (linear RGB), jittered per object: dormant Concord canes are red-brown,
# the old wood grey-brown with shaggy bark, dry leaves tan, the post weathered wood.
ALBEDO = {
    "cane": (0.40, 0.20, 0.10),
    "cordon": (0.34, 0.26, 0.19),
    "post": (0.42, 0.34, 0.25),
    "leaf": (0.60, 0.45, 0.22),
    "sign": (0.85, 0.85, 0.80),
    "wire": (0.70, 0.70, 0.72),
    "ground": (0.25, 0.22, 0.16),
    "hedge": (0.12, 0.10, 0.07),
}


def _albedo(rng: np.random.Generator, name: str, jitter: float = 0.12) -> np.ndarray:
    """Reflectance of one object: its class's colour, brighter or darker by up to `jitter`,
    with a slight hue shift (a third of it per channel, so brown stays brown)."""
    base = np.asarray(ALBEDO[name])
    hue = 1.0 + (jitter / 3.0) * rng.standard_normal(3)
    return np.clip(base * hue * (1.0 + jitter * rng.uniform(-1, 1)), 0.02, 0.98)


def _resample(points: np.ndarray, step: float) -> np.ndarray:
    """Points along a polyline at equal arc-length spacing `step` (ends kept)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(s[-1] / step)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, k]) for k in range(3)], axis=1)


def smooth_noise(rng: np.random.Generator, n: int, corr: int) -> np.ndarray:
    """Zero-mean unit-ish noise of length n, correlated over about `corr` samples."""
    corr = max(1, corr)
    x = rng.standard_normal(n + 2 * corr)
    kernel = np.hanning(2 * corr + 1)
    kernel /= np.sqrt((kernel ** 2).sum())
    return np.convolve(x, kernel, mode="same")[corr:corr + n]


def grow_trunk(rng: np.random.Generator, base: np.ndarray, top: np.ndarray,
               step: float) -> tuple[np.ndarray, np.ndarray]:
    """Trunk centreline from the ground to the cordon head, gently wandering; radius 2-4 cm."""
    n = max(3, int(np.linalg.norm(top - base) / step) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = base + t * (top - base)
    for k in (0, 1):  # ends fixed, the middle wanders a few centimetres
        pts[:, k] += np.sin(np.pi * t[:, 0]) * 0.03 * smooth_noise(rng, n, n // 3)
    r = np.interp(t[:, 0], [0, 1], [rng.uniform(0.03, 0.042), rng.uniform(0.022, 0.03)])
    return pts, r


def grow_arm(rng: np.random.Generator, start: np.ndarray, sign: int, length: float,
             wire_z: float, wire_y: float, step: float, r_start: float) -> tuple[np.ndarray, np.ndarray]:
    """A cordon arm lying along the top wire, sagging and twisting a little; tapers to ~1.5 cm."""
    n = max(3, int(length / step) + 1)
    s = np.linspace(0.0, length, n)
    pts = np.zeros((n, 3))
    pts[:, 0] = start[0] + sign * s
    r = np.interp(s, [0, length], [r_start, rng.uniform(0.012, 0.017)])
    # it rides on the wire (centre one radius above it) after a short bend from the trunk head
    blend = np.clip(s / 0.12, 0, 1)
    wobble_y = 0.012 * smooth_noise(rng, n, 8)
    wobble_z = 0.008 * smooth_noise(rng, n, 8)
    pts[:, 1] = (1 - blend) * start[1] + blend * (wire_y + wobble_y)
    pts[:, 2] = (1 - blend) * start[2] + blend * (wire_z + r + 0.0015 + np.abs(wobble_z))
    return pts, r


def grow_cane(rng: np.random.Generator, base: np.ndarray, length: float, r0: float,
              step: float, side: int, along: float) -> tuple[np.ndarray, np.ndarray]:
    """A one-year cane: grows up from its spur, arches over and droops (curtain); tapers.

    The elevation angle falls from its starting value to pointing down with a bending
    length `ell`, so short canes are mostly upright and long ones hang.
    """
    n = max(3, int(np.ceil(length / step)) + 1)
    s = np.linspace(0.0, length, n)
    a0 = np.deg2rad(rng.uniform(25, 85))  # start: up and outwards
    a_end = -np.deg2rad(rng.uniform(45, 88))  # tip: hanging
    ell = rng.uniform(0.12, 0.45)
    frac = (1 - np.exp(-s / ell)) / (1 - np.exp(-length / ell))
    # longer canes droop further: a short cane may end only slightly below horizontal
    droop = min(1.0, 0.35 + length / 1.2)
    elev = a0 + (a_end - a0) * droop * frac + 0.08 * smooth_noise(rng, n, 6)
    heading0 = np.arctan2(side * rng.uniform(0.35, 1.0), along)
    heading = heading0 + 0.35 * np.cumsum(rng.standard_normal(n)) * np.sqrt(step)
    d = np.stack([np.cos(elev) * np.cos(heading), np.cos(elev) * np.sin(heading),
                  np.sin(elev)], axis=1)
    pts = base + np.concatenate([[np.zeros(3)], np.cumsum(d[:-1] * step, axis=0)])
    r_tip = max(0.0025, 0.45 * r0)
    r = r0 + (r_tip - r0) * (s / length) ** 0.8
    # canes that reach the ground lie on it
    pts[:, 2] = np.maximum(pts[:, 2], r + 0.02)
    return pts, r


def grow_lateral(rng: np.random.Generator, parent: np.ndarray, pr: np.ndarray, at: int,
                 step: float) -> tuple[np.ndarray, np.ndarray]:
    """A short lateral from a cane at point `at`: 0.1-0.45 m, thinner, drooping."""
    length = rng.uniform(0.1, 0.45)
    tangent = parent[min(at + 1, len(parent) - 1)] - parent[max(at - 1, 0)]
    tangent /= np.linalg.norm(tangent) + 1e-12
    side = rng.choice([-1, 1])
    along = float(tangent[0]) + 0.5 * rng.standard_normal()
    r0 = float(np.clip(0.7 * pr[at], 0.0025, 0.0045))
    pts, r = grow_cane(rng, parent[at], length, r0, step, side, along)
    return pts, r


def drape(rng: np.random.Generator, tubes: list[Tube], idx: list[int], fraction: float,
          reach: float = 0.15, min_base: float = 0.15) -> int:
    """Bend some canes so they rest on a neighbouring cane (they touch: surface gap 0).

    For a chosen cane, the nearest point of another cane within `reach` is found (away
    from both bases); the cane's far part is displaced smoothly so its centreline passes at
    the sum of the two radii there. Returns the number of contacts made.
    """
    from scipy.spatial import cKDTree

    def arc(t: Tube) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(t.points, axis=0), axis=1))])

    # one tree over every cane point beyond its base; a target found in it is re-read from
    # the (possibly already bent) cane, so each contact is exact when it is made
    owner, where, pts = [], [], []
    for j in idx:
        keep = np.nonzero(arc(tubes[j]) > min_base)[0]
        owner.append(np.full(len(keep), j))
        where.append(keep)
        pts.append(tubes[j].points[keep])
    if not pts or not sum(len(p) for p in pts):
        return 0
    owner_all, where_all = np.concatenate(owner), np.concatenate(where)
    tree = cKDTree(np.concatenate(pts))
    k_nn = min(24, len(owner_all))
    made = 0
    order = list(idx)
    rng.shuffle(order)
    for i in order:
        if rng.random() > fraction:
            continue
        a = tubes[i]
        sa = arc(a)
        ok_a = np.nonzero(sa > min_base)[0]
        if len(ok_a) < 3:
            continue
        dist, nn = tree.query(a.points[ok_a], k=k_nn, distance_upper_bound=reach)
        dist, nn = np.atleast_2d(dist), np.atleast_2d(nn)
        valid = np.isfinite(dist)
        nn_safe = np.where(valid, nn, 0)
        other = valid & (np.array([tubes[j].cane_id for j in owner_all])[nn_safe] != a.cane_id)
        if not other.any():
            continue
        dist = np.where(other, dist, np.inf)
        r, c = np.unravel_index(int(np.argmin(dist)), dist.shape)
        ia = ok_a[r]
        j, ib = owner_all[nn[r, c]], where_all[nn[r, c]]
        b = tubes[j]
        target_gap = a.radius[ia] + b.radius[ib]
        delta = a.points[ia] - b.points[ib]
        dn = np.linalg.norm(delta)
        direction = delta / dn if dn > 1e-9 else np.array([0.0, -1.0, 0.0])
        shift = b.points[ib] + direction * target_gap - a.points[ia]
        # smooth bump along the cane: zero at the base, full at the contact, fading after
        sigma = rng.uniform(0.12, 0.3)
        ramp = np.clip((sa - 0.05) / max(sa[ia] - 0.05, 1e-6), 0.0, 1.0)
        w = np.where(sa <= sa[ia], ramp * ramp * (3 - 2 * ramp),
                     np.exp(-0.5 * ((sa - sa[ia]) / sigma) ** 2))
        a.points = a.points + w[:, None] * shift[None, :]
        made += 1
    return made


def spur_canes(rng: np.random.Generator, tubes: list[Tube], arm_index: int, n_canes: int,
               vigor: float, vine_offset: int, next_id: int, step: float,
               along_bias: float = 0.0) -> tuple[list[int], int]:
    """Canes from spurs along one cordon arm; returns the new tube indices and the next id.

    Spurs sit every 8-20 cm; each carries one to three canes. Vigor sets the lengths and
    base radii (vigorous vines grow longer, thicker canes).
    """
    arm = tubes[arm_index]
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(arm.points, axis=0), axis=1))])
    new: list[int] = []
    placed = 0
    while placed < n_canes:
        at = int(np.searchsorted(s, rng.uniform(0.06, s[-1])))
        at = min(at, len(s) - 1)
        per_spur = min(n_canes - placed, int(rng.choice([1, 2, 2, 3])))
        for _ in range(per_spur):
            length = float(np.clip(rng.lognormal(np.log(0.42 + 0.33 * vigor), 0.4), 0.3, 1.8))
            r0 = float(np.clip(0.003 + 0.0015 * vigor + 0.0016 * (length - 0.3) / 1.5
                               + 0.0004 * rng.standard_normal(), 0.0028, 0.007))
            side = int(rng.choice([-1, 1]))
            along = along_bias + 0.7 * rng.standard_normal()
            pts, r = grow_cane(rng, arm.points[at], length, r0, step, side, along)
            tubes.append(Tube(pts, r, F.CANE, 1, next_id, vine_offset, _albedo(rng, "cane"),
                              parent=(arm_index, at)))
            new.append(len(tubes) - 1)
            next_id += 1
            placed += 1
    return new, next_id


def add_laterals(rng: np.random.Generator, tubes: list[Tube], canes: list[int], prob: float,
                 step: float) -> None:
    """Some canes carry a lateral; it keeps its parent's cane id (it is cut with it)."""
    for i in canes:
        c = tubes[i]
        if rng.random() > prob or len(c.points) < 6:
            continue
        at = int(rng.integers(len(c.points) // 5, 4 * len(c.points) // 5))
        pts, r = grow_lateral(rng, c.points, c.radius, at, step)
        tubes.append(Tube(pts, r, F.CANE, 1, c.cane_id, c.vine_offset, c.albedo.copy(),
                          parent=(i, at)))


def half_vine(rng: np.random.Generator, tubes: list[Tube], head: np.ndarray, sign: int,
              arm_length: float, wire_z: float, wire_y: float, n_canes: int, vigor: float,
              vine_offset: int, next_id: int, step: float, parent: tuple[int, int] | None,
              r_start: float) -> tuple[list[int], int]:
    """One cordon arm from the trunk head with its canes."""
    pts, r = grow_arm(rng, head, sign, arm_length, wire_z, wire_y, step, r_start)
    tubes.append(Tube(pts, r, F.CORDON, 4, next_id, vine_offset, _albedo(rng, "cordon"),
                      parent=parent))
    arm_i = len(tubes) - 1
    next_id += 1
    # canes of a neighbour lean towards this vine's space, where the camera sees them
    canes, next_id = spur_canes(rng, tubes, arm_i, n_canes, vigor, vine_offset, next_id, step,
                                along_bias=0.0 if vine_offset == 0 else 0.8 * sign)
    return canes, next_id


def leaf_prop(rng: np.random.Generator, centre: np.ndarray, instance: int) -> Prop:
    """A dry, curled leaf: a lobed disc 3-6 cm across, tilted at random, slightly cupped."""
    n = 14
    size = rng.uniform(0.03, 0.06)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rad = size * (0.75 + 0.25 * np.cos(5 * ang + rng.uniform(0, 6.3))) * rng.uniform(0.8, 1.0, n)
    ring = np.stack([rad * np.cos(ang), rad * np.sin(ang), 0.25 * rad ** 2 / size], axis=1)
    verts = np.vstack([[0, 0, 0], ring])
    # random orientation with a bias towards hanging (normal roughly horizontal)
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    theta = rng.uniform(0, np.pi)
    kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx
    verts = verts @ R.T + centre
    tris = np.array([[0, 1 + k, 1 + (k + 1) % n] for k in range(n)])
    return Prop(verts, tris, F.LEAF, instance, _albedo(rng, "leaf", 0.2))


def box_prop(centre: np.ndarray, size: np.ndarray, label: int, instance: int,
             albedo: np.ndarray) -> Prop:
    """An axis-aligned box (sign plates, the ground slab)."""
    c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    verts = centre + 0.5 * c * size
    tris = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return Prop(verts, tris, label, instance, albedo)


def quad_prop(corners: np.ndarray, label: int, albedo: np.ndarray) -> Prop:
    """A flat quadrilateral (ground, the next row as a far backdrop)."""
    return Prop(np.asarray(corners, float), np.array([[0, 1, 2], [0, 2, 3]]), label, 0, albedo)


def build_scene(rng: np.random.Generator, step: float = 0.02, vigor: float | None = None,
                sign_rate: float = 0.3) -> VineScene:
    """One vine, halves of its two neighbours, the trellis, ground and the next row; a row
    sign on the post with probability `sign_rate` (one draw either way, so the rate changes
    nothing else of a vine without a sign)."""
    vigor = float(rng.beta(2.0, 2.0) if vigor is None else vigor)
    cordon_h = rng.uniform(1.6, 1.9)
    post_r = rng.uniform(0.045, 0.065)
    wire_y = -(post_r + 0.002)  # the wire is stapled to the post's robot-facing side
    wire_z = cordon_h - 0.01
    spacing = rng.uniform(2.2, 2.6)
    tubes: list[Tube] = []
    next_id = 1
    # this vine: trunk beside the post, two arms
    tx = rng.choice([-1, 1]) * rng.uniform(0.08, 0.2)
    base = np.array([tx, wire_y + rng.uniform(-0.06, 0.0), 0.0])
    head = np.array([tx + rng.uniform(-0.05, 0.05), wire_y, wire_z - rng.uniform(0.02, 0.08)])
    pts, r = grow_trunk(rng, base, head, step)
    tubes.append(Tube(pts, r, F.CORDON, 10, next_id, 0, _albedo(rng, "cordon")))
    next_id += 1
    trunk_end = (0, len(pts) - 1)
    n_canes = int(np.clip(round(15 + 75 * vigor + 5 * rng.standard_normal()), 15, 90))
    n_left = int(rng.binomial(n_canes, 0.5))
    own: list[int] = []
    for sign, n in ((-1, n_left), (1, n_canes - n_left)):
        arm_len = rng.uniform(0.9, 1.2)
        c, next_id = half_vine(rng, tubes, head, sign, arm_len, wire_z, wire_y, n, vigor, 0,
                               next_id, step, trunk_end, float(r[-1]))
        own += c
    # neighbours: only the arm reaching towards this vine is in view
    neigh: list[int] = []
    neighbour_vigor = []
    for off in (-1, 1):
        v = float(rng.beta(2.0, 2.0))
        neighbour_vigor.append(v)
        nhead = np.array([off * spacing + rng.uniform(-0.15, 0.15), wire_y, wire_z - 0.05])
        arm_len = rng.uniform(0.9, 1.2)
        n = int(np.clip(round((15 + 75 * v) / 2), 8, 45))
        c, next_id = half_vine(rng, tubes, nhead, -off, arm_len, wire_z, wire_y, n, v, off,
                               next_id, step, None, rng.uniform(0.022, 0.03))
        neigh += c
    all_canes = own + neigh
    contacts = drape(rng, tubes, all_canes, fraction=0.25 + 0.3 * vigor)
    add_laterals(rng, tubes, all_canes, prob=0.1 + 0.25 * vigor, step=step)

    # wires: the top wire under the cordon and often a lower catch wire (drawn, not labelled)
    wire_tubes = []
    for z in [wire_z] + ([rng.uniform(0.9, 1.15)] if rng.random() < 0.5 else []):
        line = np.stack([np.linspace(-4, 4, 9), np.full(9, wire_y), np.full(9, z)], axis=1)
        wire_tubes.append(Tube(line, np.full(9, 0.0013), F.BACKGROUND, 0, 0, 0,
                               _albedo(rng, "wire", 0.05), in_skeleton=False))
    tubes += wire_tubes

    props: list[Prop] = []
    inst = next_id + 1
    post_top = cordon_h + rng.uniform(0.15, 0.35)
    v, tr = tube_mesh(np.array([[0, 0, -0.05], [0, 0, post_top]], float),
                      np.full(2, post_r), sides=16)
    props.append(Prop(v, tr, F.POST, inst, _albedo(rng, "post")))
    inst += 1
    has_sign = rng.random() < sign_rate
    if has_sign:
        props.append(box_prop(np.array([rng.uniform(-0.02, 0.02), -post_r - 0.006,
                                        rng.uniform(0.7, 1.3)]),
                              np.array([rng.uniform(0.12, 0.22), 0.006, rng.uniform(0.08, 0.15)]),
                              F.SIGN, inst, _albedo(rng, "sign", 0.05)))
        inst += 1
    n_leaves = int(rng.poisson(3))
    for _ in range(n_leaves):
        c = tubes[int(rng.choice(all_canes))]
        k = int(rng.integers(len(c.points) // 3, len(c.points)))
        props.append(leaf_prop(rng, c.points[k] + rng.normal(0, 0.02, 3), inst))
        inst += 1
    row = rng.uniform(2.6, 3.0)
    props.append(quad_prop([[-8, -4, 0], [8, -4, 0], [8, row + 2, 0], [-8, row + 2, 0]],
                           F.BACKGROUND, _albedo(rng, "ground", 0.1)))
    props.append(quad_prop([[-8, row, 0], [8, row, 0], [8, row, 2.2], [-8, row, 2.2]],
                           F.BACKGROUND, _albedo(rng, "hedge", 0.1)))
    ones = [tubes[i] for i in range(len(tubes)) if tubes[i].vine_offset == 0
            and tubes[i].cane_age == 1 and tubes[i].in_skeleton]
    params = dict(
        vigor=vigor, cordon_height_m=cordon_h, post_radius_m=post_r, vine_spacing_m=spacing,
        n_canes=n_canes, n_neighbour_canes=len(neigh), neighbour_vigor=neighbour_vigor,
        n_contacts_made=contacts, n_leaves=n_leaves, has_sign=bool(has_sign),
        cane_length_m=float(sum(t.length_m for t in ones)),
        cane_volume_m3=float(sum(t.volume_m3() for t in ones)),
        row_spacing_m=row, wire_y_m=wire_y,
    )
    return VineScene(tubes=tubes, props=props, params=params)


def skeleton_arrays(tubes: list[Tube]) -> dict[str, np.ndarray]:
    """The true skeleton: tube centrelines, joined where a tube starts on its parent."""
    nodes, edges, radius, ecls, age, cid, voff = [], [], [], [], [], [], []
    node_idx: dict[int, np.ndarray] = {}
    n = 0
    # parents come before their children in the list, so their node indices exist already
    for i, t in enumerate(tubes):
        if not t.in_skeleton:
            continue
        pts = t.points
        if t.parent is not None and t.parent[0] in node_idx:
            # the first point is the parent's node: reuse its index, drop the duplicate
            idx = np.concatenate([[node_idx[t.parent[0]][t.parent[1]]],
                                  np.arange(n, n + len(pts) - 1)])
            pts = pts[1:]
        else:
            idx = np.arange(n, n + len(pts))
        node_idx[i] = idx
        nodes.append(pts)
        n += len(pts)
        e = np.stack([idx[:-1], idx[1:]], axis=1)
        edges.append(e)
        radius.append(0.5 * (t.radius[:-1] + t.radius[1:]))
        m = len(e)
        ecls.append(np.full(m, F.CANE if t.label == F.CANE else F.CORDON, np.uint8))
        age.append(np.full(m, t.cane_age, np.int8))
        cid.append(np.full(m, t.cane_id, np.int32))
        voff.append(np.full(m, t.vine_offset, np.int8))
    return dict(nodes=np.concatenate(nodes), edges=np.concatenate(edges).astype(np.int64),
                radius=np.concatenate(radius), edge_class=np.concatenate(ecls),
                cane_age=np.concatenate(age), cane_id=np.concatenate(cid),
                vine_offset=np.concatenate(voff))
