"""What the cameras see beyond the hull: the silhouette term of the arm check (beyond the paper).

The visual hull is fatter than the body: with eight cameras the space between an arm and the
trunk is carved only where some camera looks through it, and a trunk's hull bulges. The voxels
therefore let an arm's blobs settle in the trunk's voxels, which the classification likelihood
rewards (:mod:`blob_tracker.arms`). The images say more: every foreground pixel of every camera
sees some part of the body, so a body whose arm lies in the trunk leaves the pixels where a
camera sees the arm apart from the trunk unexplained, while the hull's own bulges project
inside the trunk's silhouette and cost nothing.

Each camera's silhouette is the projection of the frame's occupied voxels (:func:`hull_masks`;
the hull's reprojection is its silhouette, to the voxel size), rendered at a common angular
resolution (:data:`RENDER_FOCAL_PX`: the same pixel is the same angle in every rig). A posed
body is its bones as capsules of the model's radius hints (:func:`body_segments`). An arm pose's
gain (:func:`arm_gains`) sums over the cameras the silhouette pixels its capsules cover that the
rest of the body does not, less the pixels it covers outside the silhouette; the rest of the
body is drawn :data:`REST_BODY_DILATION` times as thick as its hints, so that a trunk fatter
than the model's does not leave free pixels for an arm to sweep up. The arm check adds the gain,
times ``arm_silhouette_weight``, to each hypothesis's score.

Measured on the tuning sequences (``docs/tracker_parameters.md``, ``arm_silhouette_weight``).
Pure numpy and numba: the cameras are anything with ``projection_matrix`` (3, 4), ``K``,
``width``, ``height`` and ``name`` (:class:`occ_msgs_py.camera.CameraModel`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

#: The focal length, px, the silhouettes are rendered at (each camera scaled to it, never above
#: its own resolution): a quarter of the synthetic rigs' 485 px.
RENDER_FOCAL_PX = 120.0
#: How much thicker than its radius hints the rest of the body is drawn (module docstring;
#: chosen on the tuning sequences among 1.0 to 1.7).
REST_BODY_DILATION = 1.3
#: Spacing of the disks along a capsule's axis, m.
AXIS_STEP_M = 0.015


@dataclass(frozen=True, eq=False)
class Views:
    """The cameras the silhouettes are rendered in.

    Attributes
    ----------
    projections : ndarray, shape (C, 3, 4)
        Each camera's ``K [R | t]`` scaled to the render resolution: world points to
        homogeneous render pixels.
    focal : ndarray, shape (C,)
        Each camera's render focal length, px.
    shapes : ndarray, shape (C, 2)
        Each render's (height, width), px.
    names : tuple of str
    """

    projections: np.ndarray
    focal: np.ndarray
    shapes: np.ndarray
    names: tuple

    @classmethod
    def from_cameras(cls, cameras) -> Views:
        """The views of ``cameras`` (at least one; see the module docstring for the type)."""
        cameras = list(cameras)
        if not cameras:
            raise ValueError('silhouette views: no cameras')
        proj, focal, shapes = [], [], []
        for cam in cameras:
            fx = float(cam.K[0, 0])
            if not fx > 0.0 or cam.width < 1 or cam.height < 1:
                raise ValueError(f'camera {cam.name!r}: focal length {fx} px, size '
                                 f'{cam.width}x{cam.height}: not a camera to render')
            s = min(1.0, RENDER_FOCAL_PX / fx)
            proj.append(np.diag([s, s, 1.0]) @ np.asarray(cam.projection_matrix, dtype=float))
            focal.append(s * fx)
            shapes.append((max(1, int(round(cam.height * s))), max(1, int(round(cam.width * s)))))
        return cls(projections=np.ascontiguousarray(proj), focal=np.asarray(focal),
                   shapes=np.asarray(shapes, dtype=np.int64),
                   names=tuple(str(c.name) for c in cameras))

    @property
    def count(self) -> int:
        return len(self.names)


def hull_masks(views: Views, points, cell_m: float) -> np.ndarray:
    """uint8 (C, H, W) masks (H, W the largest render): 1 where a cell of ``points`` (N, 3,
    centres of cubes of edge ``cell_m``) projects, each drawn as a square of its projected
    half-edge (at least one pixel either side of its centre's pixel)."""
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    h, w = int(views.shapes[:, 0].max()), int(views.shapes[:, 1].max())
    out = np.zeros((views.count, h, w), dtype=np.uint8)
    _hull_masks(views.projections, views.focal, views.shapes, points, 0.5 * float(cell_m), out)
    return out


def body_segments(model, joint_positions, pivot_positions, rows, scale: float = 1.0):
    """(M, 7) capsules ``[start xyz, end xyz, radius]`` of the FK rows ``rows`` that are bones
    (a length), radius the model's hint times ``scale``."""
    rows = [r for r in rows if model.lengths[r - 1] > 0.0]
    out = np.empty((len(rows), 7))
    for k, r in enumerate(rows):
        out[k, :3] = pivot_positions[r]
        out[k, 3:6] = joint_positions[r]
        out[k, 6] = model.radii[r - 1] * scale
    return out


def arm_gains(views: Views, masks: np.ndarray, rest: np.ndarray, arms: np.ndarray) -> np.ndarray:
    """Per candidate arm ``arms[k]`` (K, S, 7 capsules), summed over the cameras: the silhouette
    pixels (``masks``, :func:`hull_masks`) it covers that the ``rest`` (M, 7) of the body does
    not, less the pixels it covers outside the silhouette; each pixel counted once per camera."""
    out = np.zeros(arms.shape[0])
    h, w = masks.shape[1:]
    stamp = np.full((h, w), -1, dtype=np.int64)
    body = np.zeros((h, w), dtype=np.uint8)
    _arm_gains(views.projections, views.focal, views.shapes, masks,
               np.ascontiguousarray(rest, dtype=np.float64),
               np.ascontiguousarray(arms, dtype=np.float64), stamp, body, out)
    return out


@dataclass(frozen=True, eq=False)
class SilhouetteTerm:
    """One frame's silhouettes and the weight of their gain in the arm check."""

    views: Views
    masks: np.ndarray
    weight: float

    @classmethod
    def for_frame(cls, views: Views | None, points, cell_m: float,
                  weight: float) -> SilhouetteTerm | None:
        """The silhouettes of the occupied cells ``points`` (edge ``cell_m``); None without
        views or with a weight of 0 (the term off)."""
        if views is None or not weight > 0.0:
            return None
        return cls(views=views, masks=hull_masks(views, points, cell_m), weight=float(weight))


@numba.njit(cache=True)
def _pixel(P, c, x, y, z):
    """The render pixel (u, v) of the world point (x, y, z) in camera ``c`` (nearest pixel
    centre) and its depth ``d``; (0, 0, d) when ``d <= 1e-6`` (behind the camera)."""
    d = P[c, 2, 0] * x + P[c, 2, 1] * y + P[c, 2, 2] * z + P[c, 2, 3]
    if d <= 1e-6:
        return 0, 0, d
    u = int(np.floor((P[c, 0, 0] * x + P[c, 0, 1] * y + P[c, 0, 2] * z + P[c, 0, 3]) / d + 0.5))
    v = int(np.floor((P[c, 1, 0] * x + P[c, 1, 1] * y + P[c, 1, 2] * z + P[c, 1, 3]) / d + 0.5))
    return u, v, d


@numba.njit(cache=True)
def _hull_masks(P, focal, shapes, points, half_m, out):
    for c in range(P.shape[0]):
        h = shapes[c, 0]
        w = shapes[c, 1]
        f = focal[c]
        for i in range(points.shape[0]):
            x = points[i, 0]
            y = points[i, 1]
            z = points[i, 2]
            u, v, d = _pixel(P, c, x, y, z)
            if d <= 1e-6:
                continue
            r = max(1, int(np.floor(f * half_m / d + 0.5)))
            if r == 1:      # the usual case, a voxel about a pixel: a fixed 3 x 3 (3x faster)
                for dv in range(-1, 2):
                    vv = v + dv
                    if vv < 0 or vv >= h:
                        continue
                    for du in range(-1, 2):
                        uu = u + du
                        if 0 <= uu < w:
                            out[c, vv, uu] = 1
                continue
            for vv in range(max(0, v - r), min(h, v + r + 1)):
                for uu in range(max(0, u - r), min(w, u + r + 1)):
                    out[c, vv, uu] = 1


@numba.njit(cache=True)
def _draw(P, c, f, h, w, seg, mark, stamp, body, mask, counting):
    """Draw the capsule ``seg`` in camera ``c``: into ``body`` (``counting`` false), or stamp
    its pixels with ``mark`` and return (silhouette pixels free of ``body``, pixels outside the
    silhouette) of those not stamped yet."""
    free = 0
    outside = 0
    dx = seg[3] - seg[0]
    dy = seg[4] - seg[1]
    dz = seg[5] - seg[2]
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    n = max(2, int(length / AXIS_STEP_M) + 1)
    for s in range(n):
        t = s / (n - 1)
        x = seg[0] + t * dx
        y = seg[1] + t * dy
        z = seg[2] + t * dz
        u, v, d = _pixel(P, c, x, y, z)
        if d <= 1e-6:
            continue
        r = max(1, int(np.floor(f * seg[6] / d + 0.5)))
        r2 = r * r
        for vv in range(max(0, v - r), min(h, v + r + 1)):
            for uu in range(max(0, u - r), min(w, u + r + 1)):
                if (uu - u) * (uu - u) + (vv - v) * (vv - v) > r2:
                    continue
                if not counting:
                    body[vv, uu] = 1
                elif stamp[vv, uu] != mark:
                    stamp[vv, uu] = mark
                    if mask[vv, uu]:
                        if not body[vv, uu]:
                            free += 1
                    else:
                        outside += 1
    return free, outside


@numba.njit(cache=True)
def _arm_gains(P, focal, shapes, masks, rest, arms, stamp, body, out):
    mark = 0
    for c in range(P.shape[0]):
        h = shapes[c, 0]
        w = shapes[c, 1]
        f = focal[c]
        body[:, :] = 0
        mask = masks[c]
        for m in range(rest.shape[0]):
            _draw(P, c, f, h, w, rest[m], 0, stamp, body, mask, False)
        for k in range(arms.shape[0]):
            mark += 1
            for m in range(arms.shape[1]):
                free, outside = _draw(P, c, f, h, w, arms[k, m], mark, stamp, body, mask, True)
                out[k] += free - outside
