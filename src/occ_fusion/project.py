"""World points to pixels in numba kernels: the projection of :class:`CameraModel` and the
rounding to the nearest pixel centre, the one implementation every table of the fusion uses
(:func:`occ_fusion.lookup.project_to_pixel` calls :func:`project_points`; the coarse-to-fine
tables call :func:`project_lattice`). One implementation matters: a synthetic rig with its
principal point on a half pixel puts many voxel centres exactly on the border between two pixels,
and two formulas that round differently (numpy's batched matrix product uses fused
multiply-adds, a scalar loop does not) then pick different pixels.

A *pixel key* packs a pixel into one int32: ``row << shift | col`` with ``shift`` the bit
length of ``width - 1`` (:func:`pitch_shift`), so that a kernel recovers the row and column
with a shift and a mask instead of a division, and a per-pixel buffer of row pitch
``1 << shift`` is addressed as ``buffer[row, col]``. Bit 30 (:data:`LOW_BIT`) is free for a
flag of the voxel (it lies below ``shadow_height``); ``-1`` means the camera does not see the
voxel centre (behind it or outside its image).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from occ_msgs_py.camera import CameraModel

#: Set in a key when the voxel's centre lies below ``shadow_height`` (the shadow-tolerant term).
LOW_BIT = 1 << 30
#: Depth below which a point counts as behind the camera (as ``CameraModel.project``).
MIN_DEPTH = 1e-6


def pitch_shift(width: int) -> int:
    """Bits of the column in a pixel key: the smallest ``s`` with ``2**s >= width``."""
    return max(1, int(width - 1).bit_length())


class RigArrays:
    """The cameras' parameters as arrays for :func:`project_lattice` (all float64).

    Attributes
    ----------
    R : ndarray, shape (m, 3, 3)
    t : ndarray, shape (m, 3)
    K : ndarray, shape (m, 3, 3)
    dist : ndarray, shape (m, 5)
    size : ndarray, shape (m, 2), int64
        ``(width, height)``.
    shift : ndarray, shape (m,), int64
        :func:`pitch_shift` of each camera.
    """

    def __init__(self, cameras: list[CameraModel]):
        self.R = np.array([c.world2cam_R for c in cameras], dtype=np.float64)
        self.t = np.array([c.world2cam_t for c in cameras], dtype=np.float64)
        self.K = np.array([c.K for c in cameras], dtype=np.float64)
        self.dist = np.array([c.dist for c in cameras], dtype=np.float64)
        self.size = np.array([(c.width, c.height) for c in cameras], dtype=np.int64)
        self.shift = np.array([pitch_shift(c.width) for c in cameras], dtype=np.int64)

    def args(self):
        return self.R, self.t, self.K, self.dist, self.size, self.shift


@numba.njit(nogil=True, cache=True)
def pixel_key(R, t, K, dist, size, shift, i, x, y, z):
    """Key of world point ``(x, y, z)`` (m) in camera ``i``, or -1 (see the module docstring).

    The arithmetic of :meth:`CameraModel.project` (world -> optical frame, pinhole, OpenCV
    radial-tangential distortion, ``K``) and :meth:`CameraModel.in_image`, then the pixel whose
    centre is nearest, ``floor(u + 0.5)`` (pixel centres at integers, OpenCV).
    """
    pcx = x * R[i, 0, 0] + y * R[i, 0, 1] + z * R[i, 0, 2] + t[i, 0]
    pcy = x * R[i, 1, 0] + y * R[i, 1, 1] + z * R[i, 1, 2] + t[i, 1]
    pcz = x * R[i, 2, 0] + y * R[i, 2, 1] + z * R[i, 2, 2] + t[i, 2]
    if not pcz > MIN_DEPTH:
        return -1
    xn = pcx / pcz
    yn = pcy / pcz
    k1, k2, p1, p2, k3 = dist[i, 0], dist[i, 1], dist[i, 2], dist[i, 3], dist[i, 4]
    if k1 != 0.0 or k2 != 0.0 or p1 != 0.0 or p2 != 0.0 or k3 != 0.0:
        r2 = xn * xn + yn * yn
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
        xn, yn = xd, yd
    u = K[i, 0, 0] * xn + K[i, 0, 1] * yn + K[i, 0, 2]
    v = K[i, 1, 1] * yn + K[i, 1, 2]
    width, height = size[i, 0], size[i, 1]
    if not (u >= -0.5 and u < width - 0.5 and v >= -0.5 and v < height - 0.5):
        return -1
    col = int(math.floor(u + 0.5))
    row = int(math.floor(v + 0.5))
    if col < 0 or col >= width or row < 0 or row >= height:
        return -1
    return (row << shift[i]) | col


@numba.njit(nogil=True, cache=True)
def project_points(R, t, K, dist, size, shift, i, points, rows, cols):
    """Nearest pixel ``(rows, cols)`` of each world point of ``points`` (shape (n, 3), m) in
    camera ``i``; -1 for both where the camera does not see it (:func:`pixel_key`)."""
    mask = (1 << shift[i]) - 1
    for n in range(points.shape[0]):
        key = pixel_key(R, t, K, dist, size, shift, i, points[n, 0], points[n, 1], points[n, 2])
        if key < 0:
            rows[n] = -1
            cols[n] = -1
        else:
            rows[n] = key >> shift[i]
            cols[n] = key & mask


@numba.njit(nogil=True, cache=True)
def project_lattice(R, t, K, dist, size, shift, origin, step, cells, shape, factor, low_layers,
                    out):
    """Keys of the ``factor**3`` lattice points of each cell in ``cells``, in every camera.

    The points are the centres of the fine voxels of coarse cells: cell ``c`` (flat C index in
    a lattice of ``shape`` cells) holds the fine voxels ``(cx * factor + dx, ...)``, ``dx, dy,
    dz < factor`` (``dz`` fastest), whose centres are ``origin + (index + 0.5) * step`` (m), as
    :meth:`GridSpec.axis_centers` computes them. ``factor = 1`` gives the cell centres
    themselves. A voxel with fine ``iz < low_layers`` gets :data:`LOW_BIT`.

    Parameters
    ----------
    origin : ndarray, shape (3,)
        Min corner of the fine lattice (m).
    step : float
        Fine voxel edge (m).
    cells : ndarray, shape (n,), int64
    shape : ndarray, shape (3,), int64
        Cells along x, y, z.
    out : ndarray, shape (m, n, factor**3), int32
    """
    m = R.shape[0]
    ny, nz = shape[1], shape[2]
    for n in range(cells.size):
        c = cells[n]
        cx = c // (ny * nz)
        cy = (c // nz) % ny
        cz = c % nz
        k = 0
        for dx in range(factor):
            x = origin[0] + ((cx * factor + dx) + 0.5) * step
            for dy in range(factor):
                y = origin[1] + ((cy * factor + dy) + 0.5) * step
                for dz in range(factor):
                    iz = cz * factor + dz
                    z = origin[2] + (iz + 0.5) * step
                    flag = LOW_BIT if iz < low_layers else 0
                    for i in range(m):
                        key = pixel_key(R, t, K, dist, size, shift, i, x, y, z)
                        out[i, n, k] = key | flag if key >= 0 else -1
                    k += 1


@numba.njit(nogil=True, cache=True)
def _count_views(R, t, K, dist, size, shift, cams, points, out):
    """``out[n]`` += 1 for each camera of ``cams`` whose :func:`pixel_key` of point ``n`` is
    not -1: the same arithmetic, with each camera's constants loaded once (calling
    :func:`pixel_key` per point costs about six times as much)."""
    for i in cams:
        r00, r01, r02 = R[i, 0, 0], R[i, 0, 1], R[i, 0, 2]
        r10, r11, r12 = R[i, 1, 0], R[i, 1, 1], R[i, 1, 2]
        r20, r21, r22 = R[i, 2, 0], R[i, 2, 1], R[i, 2, 2]
        t0, t1, t2 = t[i, 0], t[i, 1], t[i, 2]
        fx, skew, cx, fy, cy = K[i, 0, 0], K[i, 0, 1], K[i, 0, 2], K[i, 1, 1], K[i, 1, 2]
        k1, k2, p1, p2, k3 = dist[i, 0], dist[i, 1], dist[i, 2], dist[i, 3], dist[i, 4]
        distorted = k1 != 0.0 or k2 != 0.0 or p1 != 0.0 or p2 != 0.0 or k3 != 0.0
        width, height = size[i, 0], size[i, 1]
        for n in range(points.shape[0]):
            x, y, z = points[n, 0], points[n, 1], points[n, 2]
            pcz = x * r20 + y * r21 + z * r22 + t2
            if not pcz > MIN_DEPTH:
                continue
            xn = (x * r00 + y * r01 + z * r02 + t0) / pcz
            yn = (x * r10 + y * r11 + z * r12 + t1) / pcz
            if distorted:
                r2 = xn * xn + yn * yn
                radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
                yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
                xn, yn = xd, yd
            u = fx * xn + skew * yn + cx
            v = fy * yn + cy
            if not (u >= -0.5 and u < width - 0.5 and v >= -0.5 and v < height - 0.5):
                continue
            col = math.floor(u + 0.5)
            row = math.floor(v + 0.5)
            if col < 0 or col >= width or row < 0 or row >= height:
                continue
            out[n] += 1


def count_views(rig: RigArrays, cams, points) -> np.ndarray:
    """How many of the cameras ``cams`` (indices into ``rig``) see each point: its centre
    projects into the camera's image (:func:`pixel_key`, the test every fusion table uses).

    Parameters
    ----------
    rig : RigArrays
    cams : sequence of int
        The cameras to count (those whose image was fused).
    points : ndarray, shape (n, 3)
        World points (m).

    Returns
    -------
    ndarray, shape (n,), uint8
    """
    cams = np.asarray(cams, dtype=np.int64).reshape(-1)
    if cams.size > 255:
        raise ValueError(f'at most 255 cameras can be counted, got {cams.size}')
    if cams.size and (cams.min() < 0 or cams.max() >= rig.R.shape[0]):
        raise ValueError(f'camera indices {cams.tolist()} outside 0..{rig.R.shape[0] - 1}')
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f'points must have shape (n, 3), got {pts.shape}')
    out = np.zeros(pts.shape[0], dtype=np.uint8)
    _count_views(*rig.args(), cams, pts, out)
    return out
