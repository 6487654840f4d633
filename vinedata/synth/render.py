"""Ray casting over the scene's meshes (open3d RaycastingScene, CPU) and flash shading.

Per image: z-depth, class id, instance id, and a flash photograph: intensity proportional
to albedo * cos(theta) / d^2 from one flash between the two cameras, bark texture from
3-D value noise fixed to the surfaces (so left and right images agree, as stereo needs),
the flash's beam falloff, a camera response curve, and sensor noise.

Arrays are kept as separate x, y, z columns (structure of arrays): numpy's (N, 3) paths
are several times slower for these per-pixel sums, and shading is most of the time spent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from vinedata import format as F
from vinedata.synth.growth import VineScene
from vinedata.synth.mesh import tube_mesh

# Texture amplitude per class: shaggy cordon bark varies most, sign plates least.
TEXTURE = {F.BACKGROUND: 0.5, F.CANE: 0.3, F.CORDON: 0.55, F.POST: 0.35, F.LEAF: 0.3, F.SIGN: 0.05}
NIGHT = 0.002  # linear radiance where the flash reaches nothing


@dataclass
class Raycaster:
    """One merged triangle mesh in an open3d scene, with per-triangle attributes."""

    scene: o3d.t.geometry.RaycastingScene
    label: np.ndarray  # (T,) uint8
    instance: np.ndarray  # (T,) int32
    albedo: np.ndarray  # (3, T) float32
    texture: np.ndarray  # (T,) float32
    normal: np.ndarray  # (3, T) float32 unit face normals
    vertices: np.ndarray
    triangles: np.ndarray


def build_raycaster(vs: VineScene, sides: int) -> Raycaster:
    """Mesh every tube and prop into one triangle soup and build the BVH once."""
    V, T, lab, ins, alb = [], [], [], [], []
    n = 0
    for t in vs.tubes:
        s = sides if t.cane_age < 2 else max(sides, 12)  # old wood is thick: more sides
        if t.cane_age == 0:
            s = 4  # wires are sub-pixel; four sides suffice
        v, tr = tube_mesh(t.points, t.radius, s)
        V.append(v)
        T.append(tr + n)
        n += len(v)
        lab.append(np.full(len(tr), t.label, np.uint8))
        ins.append(np.full(len(tr), t.cane_id if t.label != F.BACKGROUND else 0, np.int32))
        a = np.repeat(t.albedo[None], len(tr), 0)
        if t.cane_age == 1:
            # one-year canes weather darker towards the base and stay redder at the tip;
            # tube_mesh lists side triangles segment by segment (two blocks), then caps
            nseg = len(t.points) - 1
            seg = np.concatenate([np.tile(np.arange(nseg)[:, None], (1, s)).ravel()] * 2
                                 + [np.zeros(s, int), np.full(s, nseg - 1)])
            frac = seg / max(nseg - 1, 1)
            a = a * (0.8 + 0.35 * frac)[:, None]
        alb.append(a)
    for p in vs.props:
        V.append(p.vertices)
        T.append(p.triangles + n)
        n += len(p.vertices)
        lab.append(np.full(len(p.triangles), p.label, np.uint8))
        ins.append(np.full(len(p.triangles), p.instance, np.int32))
        alb.append(np.repeat(np.asarray(p.albedo)[None], len(p.triangles), 0))
    verts = np.concatenate(V).astype(np.float32)
    tris = np.concatenate(T).astype(np.uint32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
    label = np.concatenate(lab)
    tex = np.array([TEXTURE[int(c)] for c in range(len(F.CLASSES))], np.float32)[label]
    a, b, c = (verts[tris[:, k]].astype(np.float64) for k in range(3))
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-30
    return Raycaster(scene, label, np.concatenate(ins),
                     np.ascontiguousarray(np.concatenate(alb).T, dtype=np.float32), tex,
                     np.ascontiguousarray(nrm.T, dtype=np.float32), verts, tris)


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H*W, 3) float32 camera-frame directions with z = 1, so the ray parameter is z-depth."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3).astype(np.float32)


def world_dirs(dirs_cam: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(3, N) world directions of the camera rays (rows x, y, z)."""
    R = R.astype(np.float32)
    # column sums beat matmul here: numpy's (N, 3) @ (3, 3) takes a slow non-BLAS path
    return np.stack([dirs_cam[:, 0] * R[k, 0] + dirs_cam[:, 1] * R[k, 1] + dirs_cam[:, 2] * R[k, 2]
                     for k in range(3)])


def cast(rc: Raycaster, origin: np.ndarray, dirs: np.ndarray,
         rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """z-depth (inf = none) and triangle id of every ray from `origin` along `dirs` (3, N)."""
    if rays is None:
        rays = np.empty((dirs.shape[1], 6), np.float32)
    rays[:, :3] = np.asarray(origin, np.float32)
    rays[:, 3:] = dirs.T
    r = rc.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
    return r["t_hit"].numpy(), r["primitive_ids"].numpy()


_GRID = 64  # periodic lattice of random values (64 cells of 4 mm repeat every 26 cm)
_LATTICE = np.random.default_rng(54321).random(_GRID ** 3).astype(np.float32) * 2 - 1


def value_noise(x: np.ndarray, y: np.ndarray, z: np.ndarray, scale: float) -> np.ndarray:
    """Smooth 3-D value noise in [-1, 1] at feature size `scale` metres (vectorised)."""
    out = []
    idx = []
    for c in (x, y, z):
        q = c * np.float32(1.0 / scale)
        fl = np.floor(q)
        f = q - fl
        out.append(f * f * (3 - 2 * f))
        i = fl.astype(np.int32) & (_GRID - 1)
        idx.append((i, (i + 1) & (_GRID - 1)))
    fx, fy, fz = out
    (x0, x1), (y0, y1), (z0, z1) = idx
    g2 = _GRID * _GRID
    x0, x1, y0, y1 = x0 * g2, x1 * g2, y0 * _GRID, y1 * _GRID
    L = _LATTICE

    def edge(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        lo = L[a + b + z0]
        return lo + fz * (L[a + b + z1] - lo)

    c00, c01, c10, c11 = edge(x0, y0), edge(x0, y1), edge(x1, y0), edge(x1, y1)
    c0 = c00 + fy * (c01 - c00)
    c1 = c10 + fy * (c11 - c10)
    return c0 + fx * (c1 - c0)


_GAMMA_LUT = (np.linspace(0.0, 1.0, 4096) ** (1 / 1.8) * 255.0).astype(np.float32)


def shade(rc: Raycaster, depth: np.ndarray, tri: np.ndarray, dirs: np.ndarray,
          origin: np.ndarray, light: np.ndarray, axis: np.ndarray, exposure: float,
          rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """Flash photograph (H, W, 3) uint8 of one cast: albedo * cos(theta) / d^2, plus noise."""
    idx = np.flatnonzero(np.isfinite(depth))
    t = depth[idx]
    tr = tri[idx]
    o = np.asarray(origin, np.float32)
    L = np.asarray(light, np.float32)
    ax = np.asarray(axis, np.float32)
    p = [o[k] + dirs[k][idx] * t for k in range(3)]
    lv = [L[k] - p[k] for k in range(3)]  # towards the flash
    d2 = lv[0] * lv[0] + lv[1] * lv[1] + lv[2] * lv[2]
    inv = 1.0 / np.sqrt(d2)
    nrm = rc.normal
    # two-sided: leaves and flat props may face either way
    cos = np.abs(nrm[0][tr] * lv[0] + nrm[1][tr] * lv[1] + nrm[2][tr] * lv[2]) * inv
    # beam falloff of the flash away from its axis (about 40 degrees half-width)
    cb = np.clip(-(lv[0] * ax[0] + lv[1] * ax[1] + lv[2] * ax[2]) * inv, 0, 1)
    beam = np.exp(-0.5 * ((1 - cb) * np.float32(1 / 0.12)) ** 2)
    # coarse blotches on the ground and the far row, fine grain on the plants and props
    lab = rc.label[tr]
    fine = lab != F.BACKGROUND
    pattern = np.empty(len(idx), np.float32)
    bg = ~fine
    pattern[bg] = value_noise(p[0][bg], p[1][bg], p[2][bg], 0.025)
    pattern[fine] = value_noise(p[0][fine], p[1][fine], p[2][fine], 0.004)
    s = (1.0 + rc.texture[tr] * pattern) * cos * beam / d2 * np.float32(exposure)
    lin = np.full((3, width * height), NIGHT, np.float32)
    for k in range(3):
        lin[k, idx] = rc.albedo[k][tr] * s
    np.clip(lin, 0, 1, out=lin)
    img = _GAMMA_LUT[(lin * 4095).astype(np.int32)]
    # read noise floor plus shot noise growing with the signal; triangular noise (sum of
    # two uniforms, unit variance) costs a third of Gaussian draws and looks the same
    noise = rng.random(img.shape, dtype=np.float32)
    noise += rng.random(img.shape, dtype=np.float32)
    noise -= 1.0
    noise *= np.float32(np.sqrt(6.0))
    sigma = img * np.float32(0.015)
    sigma += np.float32(1.5)
    noise *= sigma
    img += noise
    img += 0.5
    np.clip(img, 0, 255, out=img)
    return img.astype(np.uint8).reshape(3, height, width).transpose(1, 2, 0)


def render_pair(rc: Raycaster, K: np.ndarray, baseline: float, poses: np.ndarray,
                width: int, height: int, rng: np.random.Generator,
                exposure: float = 1.4, on_position=None) -> dict[str, np.ndarray]:
    """Render one pair at every slider position: images, depth, classes, instances.

    `on_position(k, left, right)`, when given, is called as soon as position k's two
    images are rendered (the caller can start matching them while the rest renders)."""
    dirs_cam = pixel_rays(K, width, height)
    rays = np.empty((len(dirs_cam), 6), np.float32)
    npos = len(poses)
    out = {
        "left": np.empty((npos, height, width, 3), np.uint8),
        "right": np.empty((npos, height, width, 3), np.uint8),
        "depth": np.empty((npos, height, width), np.float32),
        "classes": np.empty((npos, height, width), np.uint8),
        "instances": np.empty((npos, height, width), np.int32),
    }
    right_offset = np.eye(4)
    right_offset[0, 3] = baseline
    cache_R, dirs = None, None
    for k in range(npos):
        left = poses[k]
        right = left @ right_offset
        if cache_R is None or not np.array_equal(cache_R, left[:3, :3]):
            # on a slider all positions share a rotation: rotate the rays once
            cache_R, dirs = left[:3, :3].copy(), world_dirs(dirs_cam, left[:3, :3])
        # one flash between the two cameras, a little above them
        light = (left @ np.array([baseline / 2, -0.06, 0.0, 1.0]))[:3]
        axis = left[:3, 2]
        depth, tri = cast(rc, left[:3, 3], dirs, rays)
        hit = np.isfinite(depth)
        out["depth"][k] = depth.reshape(height, width)
        th = tri[hit]
        cls = np.zeros(depth.shape, np.uint8)
        inst = np.zeros(depth.shape, np.int32)
        cls[hit] = rc.label[th]
        inst[hit] = rc.instance[th]
        out["classes"][k] = cls.reshape(height, width)
        out["instances"][k] = inst.reshape(height, width)
        out["left"][k] = shade(rc, depth, tri, dirs, left[:3, 3], light, axis, exposure, rng,
                               width, height)
        depth_r, tri_r = cast(rc, right[:3, 3], dirs, rays)
        out["right"][k] = shade(rc, depth_r, tri_r, dirs, right[:3, 3], light, axis, exposure,
                                rng, width, height)
        if on_position is not None:
            on_position(k, out["left"][k], out["right"][k])
    return out
