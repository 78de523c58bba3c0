"""Renderer of synthetic sequences: the static scene, a chair, the volumetric body, image effects.

Per camera, the empty room is ray cast once (:func:`occ_tools.synth.scene.render_scene`). Per
frame, the body's capsules and ellipsoids are intersected analytically with the pixel rays, only
inside each primitive's projected bounding box (numba kernels), against a depth buffer that
starts at the scene's depth: the nearest hit wins.

``chair`` (:class:`RenderOptions`, off by default) puts a chair under a seated person
(:mod:`occ_tools.synth.chair`, placed by :func:`occ_tools.synth.generate.generate` from the body
at frame 0 and handed to :class:`Renderer`). It stands in the capture frames only, not in the
background frames (``background=True``: plates of the empty room), like the chair of a real
recording (``chair_in_background``: in the background plates too, as a recording whose
background was taken with the chair in place): it is ray cast once per camera and composited
over the room by depth into a second view used for capture frames, so per pixel the nearest of
room, chair and body wins. Where the chair hides the body the pixel is not silhouette. The chair
casts no shadow and receives none.

Effects, each with a switch and a level (:class:`RenderOptions`):

- ``texture``: contrast of the procedural scene textures (0: flat colours).
- ``shadow``: a soft shadow of the person on the floor, cast by an overhead directional light
  (:data:`LIGHT_DIRECTION`) into a floor shadow map that is blurred by a Gaussian of
  ``shadow_softness`` metres; ``shadow_level`` is the darkening of the floor in the full shadow.
- ``noise``: per-pixel Gaussian sensor noise, standard deviation
  ``noise_level * sqrt(0.3 + 0.7 I / 255)`` grey levels at intensity ``I`` (a read-noise floor
  plus shot noise), drawn from a counter-based hash so that it is identical for a seed whatever
  the threading.
- ``drift``: slow illumination drift, a gain ``1 + drift_level * g(t)`` with ``|g| <= 1`` made of
  two sinusoids (period ``drift_period`` seconds and a faster, per-camera one).
- ``camouflage``: moves some body colours toward the background's (the shins toward the floor,
  the shirt's stripes toward the walls) by ``camouflage_level`` in [0, 1].

The silhouette returned with each image is the true one: the pixels whose ray hits the body
before the scene and the chair, computed before any effect (a shadow is not silhouette).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numba
import numpy as np

import occ_msgs_py.jit  # noqa: F401  (numba threading layer, before any kernel runs)
from occ_msgs_py.camera import CameraModel
from occ_tools.synth.body import Body
from occ_tools.synth.chair import Chair, composite, render_chair
from occ_tools.synth.scene import FLOOR_COLOUR, WALL_COLOURS, SceneView, render_scene

#: Unit vector from the floor toward the (directional) key light, world frame.
LIGHT_DIRECTION = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
AMBIENT = 0.45
SHADOW_CELL = 0.02  # m, resolution of the floor shadow map


@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """Switches and levels of every image effect (see the module docstring for their meaning)."""

    texture: bool = False
    texture_level: float = 1.0          # contrast, 0..1
    shadow: bool = False
    shadow_level: float = 0.45          # floor darkening in the full shadow, 0..1
    shadow_softness: float = 0.06       # m, Gaussian sigma of the penumbra
    noise: bool = True
    noise_level: float = 1.5            # grey levels (sigma at white)
    drift: bool = False
    drift_level: float = 0.06           # relative gain amplitude
    drift_period: float = 12.0          # s
    camouflage: bool = False
    camouflage_level: float = 0.8       # 0..1
    chair: bool = False                 # a chair under a seated person, capture frames only
    chair_in_background: bool = False   # the chair in the background plates too

    def __post_init__(self):
        for name in ('chair', 'chair_in_background'):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f'{name} must be true or false, got {getattr(self, name)!r}')
        if self.chair_in_background and not self.chair:
            raise ValueError('chair_in_background=true needs chair=true')
        for name in ('texture_level', 'shadow_level', 'camouflage_level'):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f'{name} must be in [0, 1], got {v}')
        for name in ('noise_level', 'drift_level', 'shadow_softness'):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f'{name} must be >= 0, got {v}')
        if self.drift_level >= 1.0:
            raise ValueError(f'drift_level must be < 1, got {self.drift_level}')
        if not (np.isfinite(self.drift_period) and self.drift_period > 0):
            raise ValueError(f'drift_period must be > 0, got {self.drift_period}')

    def level(self, effect: str) -> float:
        """Effective level of ``effect`` (0 when switched off)."""
        return float(getattr(self, f'{effect}_level')) if getattr(self, effect) else 0.0

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d['chair'] = bool(self.chair)
        d['chair_in_background'] = bool(self.chair_in_background)
        return d


EFFECTS = ('texture', 'shadow', 'noise', 'drift', 'camouflage')

PRESETS = {
    'clean': RenderOptions(),
    'hard': RenderOptions(texture=True, shadow=True, noise=True, noise_level=4.0, drift=True,
                          camouflage=True),
}

# -- materials ------------------------------------------------------------------------------------
_SKIN = (224.0, 172.0, 140.0)
_SHIRT = (40.0, 90.0, 170.0)
_STRIPE = (230.0, 200.0, 60.0)
_TROUSERS = (62.0, 58.0, 72.0)
_SHINS = (84.0, 48.0, 40.0)
_SHOES = (28.0, 28.0, 32.0)
_PART_MATERIAL = {
    'head': (_SKIN, None), 'neck': (_SKIN, None), 'l_hand': (_SKIN, None),
    'r_hand': (_SKIN, None), 'l_forearm': (_SKIN, None), 'r_forearm': (_SKIN, None),
    'torso': (_SHIRT, 'stripes'), 'l_clavicle': (_SHIRT, None), 'r_clavicle': (_SHIRT, None),
    'l_upper_arm': (_SHIRT, None), 'r_upper_arm': (_SHIRT, None),
    'pelvis': (_TROUSERS, None), 'l_thigh': (_TROUSERS, None), 'r_thigh': (_TROUSERS, None),
    'l_shin': (_SHINS, 'floor'), 'r_shin': (_SHINS, 'floor'),
    'l_foot': (_SHOES, None), 'r_foot': (_SHOES, None),
}
STRIPE_PERIOD = 0.12  # m along the torso axis


def part_materials(part_names, camouflage: float):
    """Base colour (N, 3), stripe colour (N, 3) and stripe period (N,) per part, RGB 0..255."""
    base = np.zeros((len(part_names), 3))
    stripe = np.zeros((len(part_names), 3))
    period = np.zeros(len(part_names))
    wall = WALL_COLOURS.mean(axis=0)
    for i, name in enumerate(part_names):
        colour, kind = _PART_MATERIAL[name]
        c = np.array(colour)
        if kind == 'floor':
            c = (1 - camouflage) * c + camouflage * FLOOR_COLOUR
        base[i] = c
        stripe[i] = c
        if kind == 'stripes':
            stripe[i] = (1 - camouflage) * np.array(_STRIPE) + camouflage * wall
            period[i] = STRIPE_PERIOD
    return base, stripe, period


# -- numba kernels --------------------------------------------------------------------------------
@numba.njit(cache=True, inline='always')
def _capsule_hit(ox, oy, oz, dx, dy, dz, cap):
    """Ray-capsule intersection (I. Quilez); returns (t, h) with h in [0, 1] along the axis."""
    ax, ay, az = cap[0], cap[1], cap[2]
    bax, bay, baz = cap[3] - ax, cap[4] - ay, cap[5] - az
    r = cap[6]
    oax, oay, oaz = ox - ax, oy - ay, oz - az
    baba = bax * bax + bay * bay + baz * baz
    bard = bax * dx + bay * dy + baz * dz
    baoa = bax * oax + bay * oay + baz * oaz
    rdoa = dx * oax + dy * oay + dz * oaz
    oaoa = oax * oax + oay * oay + oaz * oaz
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r * r * baba
    if a > 1e-12:
        h = b * b - a * c
        if h < 0.0:
            return np.inf, 0.0
        t = (-b - math.sqrt(h)) / a
        y = baoa + t * bard
        if y > 0.0 and y < baba and t > 0.0:
            return t, y / baba
    # Otherwise the first hit, if any, is on one of the end spheres.
    best_t, best_h = np.inf, 0.0
    for e in (0.0, 1.0):
        cx, cy, cz = oax - e * bax, oay - e * bay, oaz - e * baz
        bb = dx * cx + dy * cy + dz * cz
        cc = cx * cx + cy * cy + cz * cz - r * r
        hh = bb * bb - cc
        if hh > 0.0:
            t = -bb - math.sqrt(hh)
            if t > 0.0 and t < best_t:
                best_t, best_h = t, e
    return best_t, best_h


@numba.njit(cache=True, inline='always')
def _ellipsoid_hit(ox, oy, oz, dx, dy, dz, ell):
    """Ray-ellipsoid intersection; ``ell`` = centre (3) then A = diag(1/r) R^T row-major (9)."""
    rx, ry, rz = ox - ell[0], oy - ell[1], oz - ell[2]
    qx = ell[3] * rx + ell[4] * ry + ell[5] * rz
    qy = ell[6] * rx + ell[7] * ry + ell[8] * rz
    qz = ell[9] * rx + ell[10] * ry + ell[11] * rz
    ex = ell[3] * dx + ell[4] * dy + ell[5] * dz
    ey = ell[6] * dx + ell[7] * dy + ell[8] * dz
    ez = ell[9] * dx + ell[10] * dy + ell[11] * dz
    a = ex * ex + ey * ey + ez * ez
    b = qx * ex + qy * ey + qz * ez
    c = qx * qx + qy * qy + qz * qz - 1.0
    disc = b * b - a * c
    if disc < 0.0 or a <= 0.0:
        return np.inf
    t = (-b - math.sqrt(disc)) / a
    if t <= 0.0:
        return np.inf
    return t


@numba.njit(cache=True)
def _render_body(img, silh, tbuf, pid, nbuf, cbuf, rays, origin, caps, ells, bbox,
                 base, stripe, period, light, ambient, gain):
    H, W = silh.shape
    nc = caps.shape[0]
    ox, oy, oz = origin[0], origin[1], origin[2]
    u_lo, u_hi, v_lo, v_hi = W, 0, H, 0
    for k in range(nc + ells.shape[0]):
        u0, u1, v0, v1 = bbox[k, 0], bbox[k, 1], bbox[k, 2], bbox[k, 3]
        if u1 <= u0 or v1 <= v0:
            continue
        u_lo, u_hi = min(u_lo, u0), max(u_hi, u1)
        v_lo, v_hi = min(v_lo, v0), max(v_hi, v1)
        for v in range(v0, v1):
            for u in range(u0, u1):
                dx, dy, dz = rays[v, u, 0], rays[v, u, 1], rays[v, u, 2]
                if k < nc:
                    t, h = _capsule_hit(ox, oy, oz, dx, dy, dz, caps[k])
                else:
                    t = _ellipsoid_hit(ox, oy, oz, dx, dy, dz, ells[k - nc])
                    h = 0.0
                if t < tbuf[v, u]:
                    tbuf[v, u] = t
                    pid[v, u] = k
                    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
                    if k < nc:
                        cap = caps[k]
                        bx, by, bz = cap[3] - cap[0], cap[4] - cap[1], cap[5] - cap[2]
                        nx = px - (cap[0] + h * bx)
                        ny = py - (cap[1] + h * by)
                        nz = pz - (cap[2] + h * bz)
                        cbuf[v, u] = h * math.sqrt(bx * bx + by * by + bz * bz)
                    else:
                        e = ells[k - nc]
                        rx, ry, rz = px - e[0], py - e[1], pz - e[2]
                        qx = e[3] * rx + e[4] * ry + e[5] * rz
                        qy = e[6] * rx + e[7] * ry + e[8] * rz
                        qz = e[9] * rx + e[10] * ry + e[11] * rz
                        # normal = A^T q; pattern coordinate = metres along the third axis
                        nx = e[3] * qx + e[6] * qy + e[9] * qz
                        ny = e[4] * qx + e[7] * qy + e[10] * qz
                        nz = e[5] * qx + e[8] * qy + e[11] * qz
                        inv_rz2 = e[9] * e[9] + e[10] * e[10] + e[11] * e[11]
                        cbuf[v, u] = qz / math.sqrt(inv_rz2)
                    nn = math.sqrt(nx * nx + ny * ny + nz * nz) + 1e-12
                    nbuf[v, u, 0] = nx / nn
                    nbuf[v, u, 1] = ny / nn
                    nbuf[v, u, 2] = nz / nn
    for v in range(v_lo, v_hi):
        for u in range(u_lo, u_hi):
            k = pid[v, u]
            if k < 0:
                continue
            silh[v, u] = 255
            ndotl = (nbuf[v, u, 0] * light[0] + nbuf[v, u, 1] * light[1]
                     + nbuf[v, u, 2] * light[2])
            shade = gain * (ambient + (1.0 - ambient) * max(ndotl, 0.0))
            use_stripe = False
            if period[k] > 0.0:
                use_stripe = (math.floor(cbuf[v, u] / (0.5 * period[k])) % 2) == 0
            for ch in range(3):
                col = stripe[k, ch] if use_stripe else base[k, ch]
                img[v, u, ch] = col * shade


@numba.njit(cache=True, parallel=True)
def _compose_background(img, bg, floor_xy, gain, smap, x0, y0, cell, shadow_level):
    H, W = bg.shape[0], bg.shape[1]
    ny, nx = smap.shape
    for v in numba.prange(H):
        for u in range(W):
            s = gain
            fx = floor_xy[v, u, 0]
            if shadow_level > 0.0 and fx == fx:
                gx = (fx - x0) / cell - 0.5
                gy = (floor_xy[v, u, 1] - y0) / cell - 0.5
                if gx >= 0.0 and gy >= 0.0 and gx < nx - 1 and gy < ny - 1:
                    ix, iy = int(gx), int(gy)
                    ax, ay = gx - ix, gy - iy
                    m = ((smap[iy, ix] * (1 - ax) + smap[iy, ix + 1] * ax) * (1 - ay)
                         + (smap[iy + 1, ix] * (1 - ax) + smap[iy + 1, ix + 1] * ax) * ay)
                    s *= 1.0 - shadow_level * m
            for ch in range(3):
                img[v, u, ch] = bg[v, u, ch] * s


@numba.njit(cache=True, inline='always')
def _splitmix(x):
    z = x + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, parallel=True)
def _finish(img, out_bgr, sigma, key):
    """Add noise, clip, round and write BGR uint8 (for cv2.imwrite)."""
    H, W = img.shape[0], img.shape[1]
    scale = math.sqrt(3.0) / 65536.0
    mask = np.uint64(0xFFFF)
    for v in numba.prange(H):
        for u in range(W):
            for ch in range(3):
                x = img[v, u, ch]
                if sigma > 0.0:
                    h = _splitmix(key + np.uint64((v * W + u) * 3 + ch))
                    s = (float(h & mask) + float((h >> np.uint64(16)) & mask)
                         + float((h >> np.uint64(32)) & mask) + float(h >> np.uint64(48))
                         + 2.0 - 2.0 * 65536.0)
                    x += sigma * math.sqrt(0.3 + 0.7 * min(max(x, 0.0), 255.0) / 255.0) \
                        * s * scale
                x = min(max(x + 0.5, 0.0), 255.0)
                out_bgr[v, u, 2 - ch] = np.uint8(int(x))


@numba.njit(cache=True)
def _shadow_cells(smap, x0, y0, cell, light, caps, ells):
    ny, nx = smap.shape
    nc = caps.shape[0]
    for iy in range(ny):
        for ix in range(nx):
            px = x0 + (ix + 0.5) * cell
            py = y0 + (iy + 0.5) * cell
            hit = 0.0
            for k in range(nc + ells.shape[0]):
                if k < nc:
                    t, _ = _capsule_hit(px, py, 0.0, light[0], light[1], light[2], caps[k])
                else:
                    t = _ellipsoid_hit(px, py, 0.0, light[0], light[1], light[2], ells[k - nc])
                if t < np.inf:
                    hit = 1.0
                    break
            smap[iy, ix] = hit


# -- Python side ---------------------------------------------------------------------------------
def primitive_arrays(body: Body, frame: int):
    """Kernel inputs for ``frame``: capsules (Nc, 7) and ellipsoids (Ne, 12), float64."""
    caps = np.concatenate([body.capsule_a[frame], body.capsule_b[frame],
                           body.capsule_radius[:, None]], axis=1)
    R = body.ellipsoid_axes[frame]
    A = np.transpose(R, (0, 2, 1)) / body.ellipsoid_radii[:, :, None]   # diag(1/r) R^T
    ells = np.concatenate([body.ellipsoid_center[frame], A.reshape(-1, 9)], axis=1)
    return np.ascontiguousarray(caps), np.ascontiguousarray(ells)


def primitive_bounds(body: Body, frame: int):
    """Axis-aligned bounds (lo, hi) of every primitive, each (Nc + Ne, 3), metres."""
    r = body.capsule_radius[:, None]
    a, b = body.capsule_a[frame], body.capsule_b[frame]
    ext = np.sqrt(np.sum((body.ellipsoid_axes[frame] * body.ellipsoid_radii[:, None, :]) ** 2,
                         axis=-1))
    c = body.ellipsoid_center[frame]
    lo = np.vstack([np.minimum(a, b) - r, c - ext])
    hi = np.vstack([np.maximum(a, b) + r, c + ext])
    return lo, hi


def projected_boxes(camera: CameraModel, lo, hi, min_depth: float = 0.05) -> np.ndarray:
    """Pixel bounding boxes ``[u0, u1, v0, v1)`` (N, 4) of 3D boxes, clipped to the image.

    A box reaching behind ``min_depth`` gets the whole image (the projection is unbounded).
    """
    corners = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing='ij'), -1).reshape(8, 3)
    pts = np.where(corners[None] == 0, lo[:, None, :], hi[:, None, :])   # (N, 8, 3)
    pix, depth = camera.project(pts, min_depth=min_depth)
    boxes = np.empty((lo.shape[0], 4), dtype=np.int64)
    full = np.any(~np.isfinite(depth), axis=1)
    with np.errstate(invalid='ignore'):
        u0 = np.floor(np.nanmin(pix[..., 0], axis=1)) - 1
        u1 = np.ceil(np.nanmax(pix[..., 0], axis=1)) + 2
        v0 = np.floor(np.nanmin(pix[..., 1], axis=1)) - 1
        v1 = np.ceil(np.nanmax(pix[..., 1], axis=1)) + 2
    W, H = camera.width, camera.height
    boxes[:, 0] = np.where(full, 0, np.clip(np.nan_to_num(u0), 0, W))
    boxes[:, 1] = np.where(full, W, np.clip(np.nan_to_num(u1), 0, W))
    boxes[:, 2] = np.where(full, 0, np.clip(np.nan_to_num(v0), 0, H))
    boxes[:, 3] = np.where(full, H, np.clip(np.nan_to_num(v1), 0, H))
    return boxes


def noise_key(seed: int, camera_index: int, frame_index: int, stream: int) -> np.uint64:
    """Counter-based noise key of one image (stream 0: capture, 1: background frames)."""
    h = np.uint64(0)
    with np.errstate(over='ignore'):
        for part in (seed, camera_index, frame_index, stream):
            h = np.uint64(_splitmix(np.uint64(h ^ np.uint64(part & 0xFFFFFFFFFFFF))))
    return h


class Renderer:
    """Renders frames of a body in the synthetic room for a set of cameras.

    Parameters
    ----------
    cameras : list of CameraModel
        Undistorted cameras inside the room.
    options : RenderOptions
    seed : int
        Seeds textures, drift phases and noise: equal seeds give identical images.
    chair : Chair, optional
        The chair (:func:`occ_tools.synth.chair.place_chair`), required with
        ``options.chair`` and refused without it.

    Attributes
    ----------
    views : list of SceneView
        The empty room per camera (background frames).
    capture_views : list of SceneView
        What stands behind the person in capture frames: ``views``, or the room with the chair.
    chair_views : list of ChairView or None
        The chair alone per camera (None without a chair).
    """

    def __init__(self, cameras: list[CameraModel], options: RenderOptions, seed: int,
                 chair: Chair | None = None):
        if options.chair and chair is None:
            raise ValueError('render option chair=true needs the chair: '
                             'Renderer(..., chair=place_chair(body))')
        if chair is not None and not options.chair:
            raise ValueError('a chair was given but the render option chair is false')
        self.cameras = list(cameras)
        self.options = options
        self.seed = int(seed)
        texture = options.level('texture')
        self.views: list[SceneView] = [render_scene(c, texture, self.seed) for c in self.cameras]
        self.chair = chair
        self.chair_views = None
        self.capture_views: list[SceneView] = self.views
        if chair is not None:
            self.chair_views = [render_chair(c, chair, v.rays, texture, self.seed)
                                for c, v in zip(self.cameras, self.views, strict=True)]
            self.capture_views = [composite(v, cv)
                                  for v, cv in zip(self.views, self.chair_views, strict=True)]
        rng = np.random.default_rng(self.seed)
        self._drift_phase = rng.uniform(0.0, 2.0 * np.pi)
        self._drift_cam_phase = rng.uniform(0.0, 2.0 * np.pi, size=len(self.cameras))
        self._buffers = {}
        self._materials_for = None
        self._materials = None

    # -- effects --------------------------------------------------------------------------------
    def gain(self, cam_index: int, time_s: float) -> float:
        """Illumination gain of camera ``cam_index`` at ``time_s`` seconds (1 without drift)."""
        level = self.options.level('drift')
        if level == 0.0:
            return 1.0
        w = 2.0 * np.pi / self.options.drift_period
        g = (0.8 * np.sin(w * time_s + self._drift_phase)
             + 0.2 * np.sin(w / 0.43 * time_s + self._drift_cam_phase[cam_index]))
        return float(1.0 + level * g)

    def shadow_map(self, body: Body, frame: int):
        """Soft floor shadow of the body: ``(map (ny, nx) in [0, 1], x0, y0, cell)``, or None."""
        if self.options.level('shadow') == 0.0:
            return None
        caps, ells = primitive_arrays(body, frame)
        lo, hi = primitive_bounds(body, frame)
        L = LIGHT_DIRECTION
        corners = np.concatenate([lo, hi])
        foot = corners[:, :2] - corners[:, 2:3] / L[2] * L[:2]
        margin = 3.0 * self.options.shadow_softness + 2 * SHADOW_CELL
        xy_lo = np.minimum(foot.min(axis=0), corners[:, :2].min(axis=0)) - margin
        xy_hi = np.maximum(foot.max(axis=0), corners[:, :2].max(axis=0)) + margin
        nx, ny = (np.ceil((xy_hi - xy_lo) / SHADOW_CELL).astype(int) + 1)
        smap = np.zeros((ny, nx))
        _shadow_cells(smap, xy_lo[0], xy_lo[1], SHADOW_CELL, L, caps, ells)
        sigma = self.options.shadow_softness / SHADOW_CELL
        if sigma > 0:
            smap = cv2.GaussianBlur(smap, (0, 0), sigmaX=sigma, sigmaY=sigma)
        return smap.astype(np.float32), float(xy_lo[0]), float(xy_lo[1]), SHADOW_CELL

    def _buffers_for(self, cam_index: int):
        if cam_index not in self._buffers:
            H, W = self.cameras[cam_index].image_shape
            self._buffers[cam_index] = dict(
                img=np.empty((H, W, 3), np.float32), tbuf=np.empty((H, W), np.float32),
                pid=np.empty((H, W), np.int16), nbuf=np.empty((H, W, 3), np.float32),
                cbuf=np.empty((H, W), np.float32))
        return self._buffers[cam_index]

    def _part_materials(self, body: Body):
        names = tuple(body.capsule_names) + tuple(body.ellipsoid_names)
        if self._materials_for != names:
            self._materials = part_materials(names, self.options.level('camouflage'))
            self._materials_for = names
        return self._materials

    # -- frames ---------------------------------------------------------------------------------
    def render(self, cam_index: int, body: Body | None, frame: int, time_s: float,
               frame_index: int, shadow=None, background: bool = False):
        """One image of camera ``cam_index``.

        Parameters
        ----------
        body : Body or None
            None renders no person.
        frame : int
            Frame of ``body``.
        time_s : float
            Capture time (s), drives the illumination drift.
        frame_index : int
            Keys the noise (with the seed, camera and ``background``).
        shadow : tuple, optional
            :meth:`shadow_map` of this frame (shared by all cameras; computed when omitted).
        background : bool
            A background frame: the empty room, without the chair unless
            ``chair_in_background`` (and a separate noise stream); otherwise the chair, if
            any, stands in the room.

        Returns
        -------
        image_bgr : ndarray, uint8, shape (H, W, 3)
            BGR (OpenCV order, ready for ``cv2.imwrite``).
        silhouette : ndarray, uint8, shape (H, W)
            True silhouette before any effect, 255 = body.
        """
        cam = self.cameras[cam_index]
        empty = background and not self.options.chair_in_background
        view = self.views[cam_index] if empty else self.capture_views[cam_index]
        buf = self._buffers_for(cam_index)
        gain = self.gain(cam_index, time_s)
        H, W = cam.image_shape
        silh = np.zeros((H, W), np.uint8)
        if body is not None and shadow is None:
            shadow = self.shadow_map(body, frame)
        if shadow is None:
            smap, x0, y0, cell, level = np.zeros((2, 2), np.float32), 0.0, 0.0, 1.0, 0.0
        else:
            (smap, x0, y0, cell), level = shadow, self.options.level('shadow')
        img = buf['img']
        _compose_background(img, view.rgb, view.floor_xy, gain, smap, x0, y0, cell, level)
        if body is not None:
            caps, ells = primitive_arrays(body, frame)
            lo, hi = primitive_bounds(body, frame)
            boxes = projected_boxes(cam, lo, hi)
            base, stripe, period = self._part_materials(body)
            tbuf = buf['tbuf']
            np.copyto(tbuf, view.depth)
            pid = buf['pid']
            pid.fill(-1)
            _render_body(img, silh, tbuf, pid, buf['nbuf'], buf['cbuf'], view.rays,
                         cam.center_in_world, caps, ells, boxes, base, stripe, period,
                         LIGHT_DIRECTION, AMBIENT, gain)
        out = np.empty((H, W, 3), np.uint8)
        key = noise_key(self.seed, cam_index, frame_index, 1 if background else 0)
        _finish(img, out, self.options.level('noise'), key)
        return out, silh
