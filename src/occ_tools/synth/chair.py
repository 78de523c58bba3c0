"""A chair under a seated person (``occ-synth --set chair=true``): placed from the body, ray cast.

Like the chair of a real recording, this chair is part of the capture but not of the background
plates (taken of the empty room), so a fusion's background subtraction sees it as foreground.
The renderer (:class:`occ_tools.synth.render.Renderer`) therefore draws it into the capture
frames only: it is ray cast once per camera (:func:`render_chair`), composited over the room's
image by depth (:func:`composite`), and the body is then depth-tested against that, so per pixel
the nearest of room, chair and body wins. It is a real occluder: where it hides the person, the
pixel is not silhouette (the silhouettes stay the person's alone).

Geometry (:func:`place_chair`, world frame, metres, from the body at frame 0)
--------------------------------------------------------------------------------
- the chair's frame: ``forward`` = the thighs' mean horizontal direction (the way the person
  faces), ``left`` = up x forward, ``up`` = +z;
- the seat, :data:`SEAT_SIZE` (depth x width x thickness), its top :data:`SEAT_GAP` below the
  lowest point of the thighs, centred laterally on the hip joints, its back edge at the back
  rest;
- the back rest, :data:`BACK_WIDTH` wide and :data:`BACK_THICKNESS` thick, from the seat's
  underside up to :data:`BACK_TOP` above the floor, its front face :data:`BACK_GAP` behind the
  back of the pelvis and torso;
- four legs, :data:`LEG_SIDE` square, from the floor (z = 0) up to the seat's underside, at the
  seat's corners.

The pelvis ellipsoid reaches about 1.5 cm below the thighs' undersides, so it sinks 1 cm into
the seat (a cushion): hidden from every camera, it is not silhouette, but it stays in the
ground-truth volume (``ground_truth_body.npz`` is the person alone). The chair is lit like the
room's props (a fixed shade per face orientation, textured with the ``texture`` level); it casts
no shadow and receives none (the ``shadow`` effect darkens the visible floor only).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from occ_fusion.props import Props
from occ_msgs_py.camera import CameraModel
from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.synth.scene import SceneView, _fractal

SEAT_SIZE = (0.45, 0.45, 0.04)   # m: depth (along forward), width, thickness
LEG_SIDE = 0.035                 # m, square section of a leg
LEG_INSET = 0.01                 # m from the seat's edges to a leg's side
BACK_WIDTH = 0.45                # m
BACK_THICKNESS = 0.03            # m
BACK_TOP = 0.88                  # m above the floor (at least BACK_MIN_HEIGHT above the seat)
BACK_MIN_HEIGHT = 0.25           # m
SEAT_GAP = 0.005                 # m between the thighs' lowest point and the seat's top
BACK_GAP = 0.02                  # m between the back of the pelvis/torso and the back rest
#: Wood brown, RGB 0..255 (the shirt is blue, the trousers dark grey, the skin light).
CHAIR_COLOUR = (138, 92, 52)
#: A thigh steeper than this (deg from horizontal) at frame 0 is not sitting: no chair fits.
MAX_THIGH_TILT_DEG = 35.0
MIN_SEAT_HEIGHT = 0.2            # m
# Face shades by the face's axis in the chair frame (forward, left, up), as the props' (x, y, z).
_FACE_SHADE = (0.85, 0.75, 1.0)


@dataclasses.dataclass(frozen=True)
class ChairBox:
    """One box of the chair: ``centre`` (3,), ``axes`` (3, 3) whose columns are the box's
    forward, left and up directions in the world, and edge lengths ``size`` (3,) along them, m."""

    name: str
    centre: np.ndarray
    axes: np.ndarray
    size: np.ndarray

    def corners(self) -> np.ndarray:
        """The 8 corners, shape (8, 3), world metres."""
        signs = np.stack(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing='ij'), -1).reshape(8, 3)
        return self.centre + (signs * (0.5 * self.size)) @ self.axes.T

    def to_dict(self) -> dict:
        return {'name': self.name,
                'centre_m': [round(float(x), 6) for x in self.centre],
                'size_m': [round(float(x), 6) for x in self.size],
                'axes': {k: [round(float(x), 6) for x in self.axes[:, i]]
                         for i, k in enumerate(('forward', 'left', 'up'))},
                'corners_m': [[round(float(x), 6) for x in c] for c in self.corners()]}


@dataclasses.dataclass(frozen=True)
class Chair:
    """The chair's boxes (seat, four legs, back rest) and where it stands."""

    boxes: tuple
    forward: np.ndarray      # (3,) unit, horizontal: the way the seated person faces
    seat_top: float          # m above the floor
    back_top: float          # m above the floor
    colour: tuple = CHAIR_COLOUR

    def box(self, name: str) -> ChairBox:
        for b in self.boxes:
            if b.name == name:
                return b
        raise KeyError(name)

    def props(self) -> dict:
        """The chair as a user measures it for the fusion (:mod:`occ_fusion.props`, the
        ``props.yaml`` form): the seat as one block from the floor to its top (legs and the
        space between them included) and the back rest; yaw about z from ``forward``."""
        yaw = float(np.arctan2(self.forward[1], self.forward[0]))
        seat, back = self.box('seat'), self.box('back_rest')
        block = seat.centre.copy()
        block[2] = 0.5 * self.seat_top
        return Props(('seat', 'back_rest'), np.array([block, back.centre]),
                     np.array([[seat.size[0], seat.size[1], self.seat_top], back.size]),
                     np.array([yaw, yaw])).to_dict()

    def to_dict(self) -> dict:
        """For ``sequence.yaml``: every box in world metres."""
        return {'placed_from': 'the body at frame 0 (thighs, pelvis, torso)',
                'forward': [round(float(x), 6) for x in self.forward],
                'seat_top_m': round(float(self.seat_top), 6),
                'back_top_m': round(float(self.back_top), 6),
                'colour_rgb': [int(c) for c in self.colour],
                'boxes': [b.to_dict() for b in self.boxes]}


def _backmost(centre, axes, radii, direction) -> float:
    """Smallest coordinate along unit ``direction`` of an ellipsoid's points."""
    return float(centre @ direction
                 - np.sqrt(np.sum((radii * (axes.T @ direction)) ** 2)))


def place_chair(body, frame: int = 0) -> Chair:
    """The chair under the seated ``body`` (:class:`occ_tools.synth.body.Body`) at ``frame``.

    Raises
    ------
    ValueError
        The body is not sitting at ``frame`` (thighs steeper than :data:`MAX_THIGH_TILT_DEG`
        or their undersides lower than :data:`MIN_SEAT_HEIGHT`).
    """
    f = int(frame)
    if not 0 <= f < body.num_frames:
        raise ValueError(f'chair: frame {frame} out of range 0..{body.num_frames - 1}')
    kp = body.keypoints[f]
    k = KEYPOINT_NAMES.index
    hips = kp[[k('l_hip'), k('r_hip')]]
    thighs = kp[[k('l_knee'), k('r_knee')]] - hips
    length = np.linalg.norm(thighs, axis=1)
    tilt = np.degrees(np.arcsin(np.clip(np.abs(thighs[:, 2]) / np.maximum(length, 1e-9), 0, 1)))
    if np.any(length < 1e-6) or tilt.max() > MAX_THIGH_TILT_DEG:
        raise ValueError(
            f'chair=true needs a person seated at the first frame, with the thighs within '
            f'{MAX_THIGH_TILT_DEG:g} deg of horizontal; here they are {tilt.max():.0f} deg from '
            f'it (write a seated motion with: python -m occ_tools.synth.procedural_motion '
            f'OUT.bvh --motion sit)')
    fwd = thighs[:, :2].sum(axis=0)
    fwd = np.array([fwd[0], fwd[1], 0.0]) / np.linalg.norm(fwd)
    up = np.array([0.0, 0.0, 1.0])
    left = np.cross(up, fwd)
    axes = np.stack([fwd, left, up], axis=1)

    names = body.capsule_names
    ti = [names.index('l_thigh'), names.index('r_thigh')]
    thigh_low = float(np.min(np.minimum(body.capsule_a[f, ti, 2], body.capsule_b[f, ti, 2])
                             - body.capsule_radius[ti]))
    seat_top = thigh_low - SEAT_GAP
    if seat_top < MIN_SEAT_HEIGHT:
        raise ValueError(f'chair=true: the thighs are {thigh_low:.2f} m above the floor at the '
                         f'first frame, too low for a seat (at least {MIN_SEAT_HEIGHT:g} m)')
    back = min(_backmost(body.ellipsoid_center[f, e], body.ellipsoid_axes[f, e],
                         body.ellipsoid_radii[e], fwd)
               for e in (body.ellipsoid_names.index(n) for n in ('pelvis', 'torso')))
    s0 = back - BACK_GAP                    # the back rest's front face, along forward
    l0 = float(np.mean(hips @ left))        # the chair's middle, along left
    depth, width, thick = SEAT_SIZE
    seat_low = seat_top - thick
    back_top = max(BACK_TOP, seat_top + BACK_MIN_HEIGHT)

    def box(name, s_lo, s_hi, l_lo, l_hi, z_lo, z_hi):
        centre = (0.5 * (s_lo + s_hi) * fwd + 0.5 * (l_lo + l_hi) * left
                  + 0.5 * (z_lo + z_hi) * up)
        size = np.array([s_hi - s_lo, l_hi - l_lo, z_hi - z_lo])
        return ChairBox(name, centre, axes.copy(), size)

    boxes = [box('seat', s0, s0 + depth, l0 - width / 2, l0 + width / 2, seat_low, seat_top),
             box('back_rest', s0 - BACK_THICKNESS, s0, l0 - BACK_WIDTH / 2, l0 + BACK_WIDTH / 2,
                 seat_low, back_top)]
    a = LEG_INSET
    for fb, s_lo in (('front', s0 + depth - a - LEG_SIDE), ('back', s0 + a)):
        for side, l_lo in (('left', l0 + width / 2 - a - LEG_SIDE), ('right', l0 - width / 2 + a)):
            boxes.append(box(f'leg_{fb}_{side}', s_lo, s_lo + LEG_SIDE, l_lo, l_lo + LEG_SIDE,
                             0.0, seat_low))
    return Chair(boxes=tuple(boxes), forward=fwd, seat_top=seat_top, back_top=back_top)


@dataclasses.dataclass
class ChairView:
    """The chair alone as seen by one camera: ``depth`` (H, W) float32, distance along each
    pixel's ray to the chair (inf where it misses), and ``rgb`` (H, W, 3) float32, its colour
    before illumination drift and noise (0 where it misses)."""

    depth: np.ndarray
    rgb: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """Pixels whose ray hits the chair (whatever is in front of it)."""
        return np.isfinite(self.depth)


def _ray_oriented_box(origin, rays, b: ChairBox):
    """Entry distance (N,) of rays (N, 3) into box ``b`` (inf on a miss) and the entry face's
    axis (N,) in the box frame."""
    o = (origin - b.centre) @ b.axes        # the box frame
    d = rays @ b.axes
    half = 0.5 * b.size
    with np.errstate(divide='ignore', invalid='ignore'):
        inv = 1.0 / d
        t1 = (-half - o) * inv
        t2 = (half - o) * inv
    tmin = np.nan_to_num(np.minimum(t1, t2), nan=-np.inf)
    tmax = np.nan_to_num(np.maximum(t1, t2), nan=np.inf)
    t_enter = tmin.max(axis=-1)
    t_exit = tmax.min(axis=-1)
    hit = (t_enter <= t_exit) & (t_enter > 1e-6)
    return np.where(hit, t_enter, np.inf), tmin.argmax(axis=-1)


def _pixel_window(camera: CameraModel, chair: Chair):
    """Pixel bounds ``(u0, u1, v0, v1)`` of the chair's projection, clipped to the image."""
    pts = np.concatenate([b.corners() for b in chair.boxes])
    pix, depth = camera.project(pts, min_depth=0.05)
    W, H = camera.width, camera.height
    if not np.all(np.isfinite(depth)):
        return 0, W, 0, H
    u0 = int(np.clip(np.floor(pix[:, 0].min()) - 1, 0, W))
    u1 = int(np.clip(np.ceil(pix[:, 0].max()) + 2, 0, W))
    v0 = int(np.clip(np.floor(pix[:, 1].min()) - 1, 0, H))
    v1 = int(np.clip(np.ceil(pix[:, 1].max()) + 2, 0, H))
    return u0, u1, v0, v1


def render_chair(camera: CameraModel, chair: Chair, rays: np.ndarray, texture_level: float,
                 seed: int) -> ChairView:
    """Ray cast ``chair`` for ``camera`` (``rays``: :func:`occ_tools.synth.scene.pixel_rays`)."""
    H, W = camera.height, camera.width
    depth = np.full((H, W), np.inf, dtype=np.float32)
    rgb = np.zeros((H, W, 3), dtype=np.float32)
    u0, u1, v0, v1 = _pixel_window(camera, chair)
    if u1 <= u0 or v1 <= v0:
        return ChairView(depth=depth, rgb=rgb)
    r = np.asarray(rays[v0:v1, u0:u1], dtype=np.float64).reshape(-1, 3)
    o = np.asarray(camera.center_in_world, dtype=np.float64)
    best = np.full(r.shape[0], np.inf)
    which = np.full(r.shape[0], -1, dtype=np.int64)
    face = np.zeros(r.shape[0], dtype=np.int64)
    for i, b in enumerate(chair.boxes):
        t, axis = _ray_oriented_box(o, r, b)
        closer = t < best
        best[closer] = t[closer]
        which[closer] = i
        face[closer] = axis[closer]
    hit = which >= 0
    p = o + best[hit, None] * r[hit]
    lvl = float(np.clip(texture_level, 0.0, 1.0))
    shade = np.choose(face[hit], _FACE_SHADE)
    shade = shade + lvl * 0.08 * _fractal(p[:, 0] + p[:, 1], p[:, 2], seed + 40)
    col = np.zeros((r.shape[0], 3))
    col[hit] = np.asarray(chair.colour, dtype=np.float64) * shade[:, None]
    h, w = v1 - v0, u1 - u0
    depth[v0:v1, u0:u1] = best.reshape(h, w)
    rgb[v0:v1, u0:u1] = np.clip(col, 0, 255).reshape(h, w, 3)
    return ChairView(depth=depth, rgb=rgb)


def composite(view: SceneView, chair: ChairView) -> SceneView:
    """The room with the chair in it: per pixel the nearer of the two; no floor where the chair
    hides it (so no floor shadow falls there)."""
    nearer = chair.depth < view.depth
    floor_xy = view.floor_xy.copy()
    floor_xy[nearer] = np.nan
    return SceneView(rgb=np.where(nearer[..., None], chair.rgb, view.rgb).astype(np.float32),
                     depth=np.where(nearer, chair.depth, view.depth).astype(np.float32),
                     floor_xy=floor_xy, rays=view.rays)
