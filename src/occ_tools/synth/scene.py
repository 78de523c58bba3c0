"""The static synthetic scene: a room (floor, four walls, ceiling) with props, ray cast per camera.

The room is the box ``[-ROOM_HALF_SIZE, ROOM_HALF_SIZE]^2 x [0, ROOM_HEIGHT]`` (m). Every prop
stands outside the camera ring (more than :data:`occ_tools.synth.rig.RING_RADIUS` from the z
axis), so no prop ever hides a person inside the capture space from a ring camera. Textures are
procedural (tiles, panels, hashed value noise) with a contrast level in [0, 1]; level 0 gives
flat-coloured surfaces. Box faces are shaded by their orientation (x faces 0.85, y faces 0.75,
tops 1.0 of the prop's colour), without a light direction.

The one exception to "no prop hides the person" is the chair of a seated sequence (render
option ``chair``): it is not part of this static scene, because it must not appear in the
background plates; :mod:`occ_tools.synth.chair` ray casts it separately (shaded the same way)
and the renderer composites it into the capture frames by depth.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from occ_msgs_py.camera import CameraModel

ROOM_HALF_SIZE = 5.5  # m
ROOM_HEIGHT = 4.0     # m

FLOOR_COLOUR = np.array([150.0, 140.0, 124.0])          # RGB, 0..255
WALL_COLOURS = np.array([[172.0, 166.0, 150.0],          # +x, -x, +y, -y
                         [138.0, 150.0, 162.0],
                         [162.0, 148.0, 138.0],
                         [148.0, 160.0, 146.0]])
CEILING_COLOUR = np.array([205.0, 205.0, 200.0])

# Surface ids in the id map.
FLOOR, WALL, CEILING, PROP = 0, 1, 2, 3


@dataclasses.dataclass(frozen=True)
class BoxProp:
    lo: tuple
    hi: tuple
    colour: tuple
    stripes: float = 0.0  # horizontal stripe period (m), 0 for none


@dataclasses.dataclass(frozen=True)
class PoleProp:
    x: float
    y: float
    radius: float
    height: float
    colour: tuple


PROPS = (
    BoxProp((4.6, -1.5, 0.0), (5.3, -0.3, 1.8), (92, 70, 52)),            # cabinet
    BoxProp((-1.2, 4.5, 0.0), (0.6, 5.3, 0.75), (124, 92, 62)),           # table
    BoxProp((-5.3, 1.0, 0.0), (-4.5, 1.8, 0.8), (64, 92, 64)),            # crate
    BoxProp((-0.5, -5.4, 0.0), (1.5, -4.8, 2.0), (110, 84, 60), 0.4),     # bookcase
    BoxProp((-3.8, -4.2, 0.0), (-3.2, -3.6, 0.6), (176, 64, 52)),         # red box
    PoleProp(3.6, 3.6, 0.05, ROOM_HEIGHT, (200, 200, 212)),               # pole
)


@dataclasses.dataclass
class SceneView:
    """The empty scene as seen by one camera.

    Attributes
    ----------
    rgb : ndarray, float32, shape (H, W, 3)
        Colour before illumination and noise, RGB in 0..255.
    depth : ndarray, float32, shape (H, W)
        Distance along each pixel's ray to the first surface (m).
    floor_xy : ndarray, float32, shape (H, W, 2)
        World (x, y) of the visible floor point; NaN where the first surface is not the floor.
    rays : ndarray, float32, shape (H, W, 3)
        Unit ray direction of each pixel centre in the world.
    """

    rgb: np.ndarray
    depth: np.ndarray
    floor_xy: np.ndarray
    rays: np.ndarray


def pixel_rays(camera: CameraModel) -> np.ndarray:
    """Unit world-frame ray directions through every pixel centre, shape (H, W, 3).

    The rig is undistorted (``dist`` = 0), so a ray is ``R^T K^-1 [u, v, 1]^T`` normalised.
    """
    if camera.has_distortion:
        raise ValueError(f'{camera.name}: the synthetic renderer needs an undistorted camera')
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    d_cam = pix @ np.linalg.inv(camera.K).T
    d = d_cam @ camera.world2cam_R  # (R^T d_cam) for row vectors
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d


def _hash2(ix, iy, seed: int) -> np.ndarray:
    """Deterministic hash of integer lattice points to [0, 1)."""
    with np.errstate(over='ignore'):
        h = (ix.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
             ^ iy.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
             ^ np.uint64(seed & 0xFFFFFFFF) * np.uint64(0x165667B19E3779F9))
        h ^= h >> np.uint64(31)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(29)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def value_noise(x, y, cell: float, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1) on a lattice of ``cell`` metres."""
    gx, gy = x / cell, y / cell
    ix, iy = np.floor(gx), np.floor(gy)
    fx, fy = gx - ix, gy - iy
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    ix = ix.astype(np.int64)
    iy = iy.astype(np.int64)
    n00 = _hash2(ix, iy, seed)
    n10 = _hash2(ix + 1, iy, seed)
    n01 = _hash2(ix, iy + 1, seed)
    n11 = _hash2(ix + 1, iy + 1, seed)
    return (n00 * (1 - fx) + n10 * fx) * (1 - fy) + (n01 * (1 - fx) + n11 * fx) * fy


def _fractal(x, y, seed: int) -> np.ndarray:
    """Two octaves of value noise, zero mean, about [-1, 1]."""
    n = 0.65 * value_noise(x, y, 0.35, seed) + 0.35 * value_noise(x, y, 0.08, seed + 1)
    return 2.0 * n - 1.0


def _ray_box(origin, d, lo, hi):
    """Entry distance of rays into an axis-aligned box (inf on a miss), and the hit axis."""
    with np.errstate(divide='ignore', invalid='ignore'):
        inv = 1.0 / d
        t1 = (np.asarray(lo) - origin) * inv
        t2 = (np.asarray(hi) - origin) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    tmin = np.nan_to_num(tmin, nan=-np.inf)
    tmax = np.nan_to_num(tmax, nan=np.inf)
    t_enter = tmin.max(axis=-1)
    t_exit = tmax.min(axis=-1)
    hit = (t_enter <= t_exit) & (t_enter > 1e-6)
    return np.where(hit, t_enter, np.inf), tmin.argmax(axis=-1)


def _ray_pole(origin, d, pole: PoleProp):
    ox, oy = origin[0] - pole.x, origin[1] - pole.y
    dx, dy = d[..., 0], d[..., 1]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - pole.radius ** 2
    disc = b * b - a * c
    with np.errstate(invalid='ignore', divide='ignore'):
        t = (-b - np.sqrt(disc)) / a
    z = origin[2] + t * d[..., 2]
    ok = (disc > 0) & (a > 1e-12) & (t > 1e-6) & (z >= 0) & (z <= pole.height)
    return np.where(ok, t, np.inf)


def render_scene(camera: CameraModel, texture_level: float, seed: int) -> SceneView:
    """Ray cast the empty room for ``camera``.

    Parameters
    ----------
    camera : CameraModel
        Undistorted camera inside the room.
    texture_level : float
        Texture contrast in [0, 1] (0: flat colours).
    seed : int
        Seeds the procedural textures.
    """
    rays = pixel_rays(camera)
    o = camera.center_in_world
    H, W = camera.height, camera.width
    L = ROOM_HALF_SIZE
    # Inside the room: the exit distance through the room box is the first surface.
    with np.errstate(divide='ignore', invalid='ignore'):
        tx = np.where(rays[..., 0] > 0, (L - o[0]) / rays[..., 0], (-L - o[0]) / rays[..., 0])
        ty = np.where(rays[..., 1] > 0, (L - o[1]) / rays[..., 1], (-L - o[1]) / rays[..., 1])
        tz = np.where(rays[..., 2] > 0, (ROOM_HEIGHT - o[2]) / rays[..., 2],
                      -o[2] / rays[..., 2])
    tx, ty, tz = (np.nan_to_num(a, nan=np.inf, posinf=np.inf, neginf=np.inf) for a in (tx, ty, tz))
    t_room = np.minimum(np.minimum(tx, ty), tz)
    depth = t_room.copy()
    surf = np.full((H, W), WALL, dtype=np.int8)
    surf[tz <= np.minimum(tx, ty)] = FLOOR
    surf[(tz <= np.minimum(tx, ty)) & (rays[..., 2] > 0)] = CEILING
    prop_id = np.full((H, W), -1, dtype=np.int16)
    prop_axis = np.zeros((H, W), dtype=np.int8)
    for k, prop in enumerate(PROPS):
        if isinstance(prop, BoxProp):
            t, axis = _ray_box(o, rays, prop.lo, prop.hi)
        else:
            t, axis = _ray_pole(o, rays, prop), np.zeros((H, W), dtype=np.int64)
        closer = t < depth
        depth[closer] = t[closer]
        surf[closer] = PROP
        prop_id[closer] = k
        prop_axis[closer] = axis[closer]
    p = o + depth[..., None] * rays
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    lvl = float(np.clip(texture_level, 0.0, 1.0))
    rgb = np.zeros((H, W, 3))

    m = surf == FLOOR
    if np.any(m):
        fx, fy = x[m], y[m]
        tile = (np.floor(fx / 0.6) + np.floor(fy / 0.6)) % 2
        grout = ((np.abs((fx / 0.6) - np.round(fx / 0.6)) < 0.012)
                 | (np.abs((fy / 0.6) - np.round(fy / 0.6)) < 0.012))
        shade = (1.0 + lvl * (0.07 * (2 * tile - 1) + 0.12 * _fractal(fx, fy, seed))
                 - lvl * 0.25 * grout)
        falloff = 1.0 - 0.12 * (fx ** 2 + fy ** 2) / L ** 2
        rgb[m] = FLOOR_COLOUR * (shade * falloff)[:, None]
    m = surf == WALL
    if np.any(m):
        wx, wy, wz = x[m], y[m], z[m]
        which = np.where(np.abs(np.abs(wx) - L) < 1e-6,
                         np.where(wx > 0, 0, 1), np.where(wy > 0, 2, 3))
        along = np.where(which < 2, wy, wx)
        panel = np.floor(along / 1.2) % 2
        skirting = wz < 0.12
        shade = (0.92 + lvl * (0.05 * (2 * panel - 1) + 0.10 * _fractal(along, wz, seed + 7))
                 - 0.35 * skirting)
        rgb[m] = WALL_COLOURS[which] * shade[:, None]
    m = surf == CEILING
    if np.any(m):
        rgb[m] = CEILING_COLOUR * (0.8 + lvl * 0.05 * _fractal(x[m], y[m], seed + 11))[:, None]
    for k, prop in enumerate(PROPS):
        m = prop_id == k
        if not np.any(m):
            continue
        face = prop_axis[m]
        face_shade = np.choose(face, [0.85, 0.75, 1.0])
        shade = face_shade + lvl * 0.08 * _fractal(x[m] + y[m], z[m], seed + 20 + k)
        if isinstance(prop, BoxProp) and prop.stripes > 0:
            shade = shade - 0.3 * ((z[m] % prop.stripes) < 0.03)
        rgb[m] = np.asarray(prop.colour, dtype=np.float64) * shade[:, None]
    floor_xy = np.full((H, W, 2), np.nan, dtype=np.float32)
    m = surf == FLOOR
    floor_xy[m, 0] = x[m]
    floor_xy[m, 1] = y[m]
    return SceneView(rgb=np.clip(rgb, 0, 255).astype(np.float32),
                     depth=depth.astype(np.float32), floor_xy=floor_xy,
                     rays=rays.astype(np.float32))
