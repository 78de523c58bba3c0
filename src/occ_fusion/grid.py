"""The voxel grid: an axis-aligned box in the world frame cut into cubic voxels.

Convention (the whole project's): an occupancy array has shape ``(nx, ny, nz)`` and is indexed
``[ix, iy, iz]`` along world x, y, z (metres, frame ``world``, z up, floor at z = 0). The centre
of voxel ``[ix, iy, iz]`` is ``min_xyz + (index + 0.5) * voxel_size``. Flattening is C order, so
the flat index is ``(ix * ny + iy) * nz + iz``, the order of :meth:`GridSpec.centers`.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def check_box(min_xyz, max_xyz, voxel_size) -> tuple[np.ndarray, np.ndarray, float]:
    """Coerce and check a grid box; raise ValueError naming the bad value.

    Returns
    -------
    min_xyz, max_xyz : ndarray, shape (3,)
        Corners (m), float64.
    voxel_size : float
        Edge of a voxel (m).
    """
    lo = np.asarray(min_xyz, dtype=np.float64).reshape(-1)
    hi = np.asarray(max_xyz, dtype=np.float64).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError('grid min_xyz and max_xyz need 3 values each, '
                         f'got {lo.size} and {hi.size}')
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError('grid min_xyz/max_xyz contain NaN or infinity')
    try:
        size = float(voxel_size)
    except (TypeError, ValueError):
        raise ValueError(f'grid voxel_size must be a number, got {voxel_size!r}') from None
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f'grid voxel_size must be positive and finite, got {voxel_size!r}')
    if np.any(hi <= lo):
        raise ValueError(f'grid max_xyz {hi.tolist()} must exceed min_xyz {lo.tolist()} '
                         'on every axis')
    return lo, hi, size


@dataclasses.dataclass(frozen=True, eq=False)
class GridSpec:
    """An axis-aligned voxel grid in the world frame.

    Parameters
    ----------
    min_xyz, max_xyz : array-like, shape (3,)
        Opposite corners of the box (m). The number of voxels along each axis is
        ``round((max - min) / voxel_size)`` (at least 1); ``max_xyz`` is then snapped to
        ``min_xyz + shape * voxel_size`` so that every voxel is a cube.
    voxel_size : float
        Voxel edge (m).
    """

    min_xyz: np.ndarray
    max_xyz: np.ndarray
    voxel_size: float

    def __post_init__(self):
        lo, hi, size = check_box(self.min_xyz, self.max_xyz, self.voxel_size)
        shape = np.maximum(1, np.round((hi - lo) / size).astype(np.int64))
        hi = lo + shape * size
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, 'min_xyz', lo)
        object.__setattr__(self, 'max_xyz', hi)
        object.__setattr__(self, 'voxel_size', size)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(nx, ny, nz)``."""
        n = np.round((self.max_xyz - self.min_xyz) / self.voxel_size).astype(np.int64)
        return int(n[0]), int(n[1]), int(n[2])

    @property
    def num_voxels(self) -> int:
        nx, ny, nz = self.shape
        return nx * ny * nz

    @property
    def voxel_volume(self) -> float:
        """Volume of one voxel (m^3)."""
        return self.voxel_size ** 3

    def axis_centers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Voxel-centre coordinates along x, y and z (m), shapes (nx,), (ny,), (nz,)."""
        return tuple(self.min_xyz[a] + (np.arange(n) + 0.5) * self.voxel_size
                     for a, n in enumerate(self.shape))

    def centers(self, dtype=np.float64) -> np.ndarray:
        """Every voxel centre in the world frame, shape (nx*ny*nz, 3), C order over (ix, iy, iz)."""
        xs, ys, zs = self.axis_centers()
        gx, gy, gz = np.meshgrid(xs, ys, zs, indexing='ij')
        return np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1).astype(dtype, copy=False)

    def index_of(self, points_in_world) -> np.ndarray:
        """Integer voxel index ``[ix, iy, iz]`` of world points, shape (..., 3); -1 outside."""
        p = np.asarray(points_in_world, dtype=np.float64)
        idx = np.floor((p - self.min_xyz) / self.voxel_size).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < np.array(self.shape)), axis=-1)
        idx[~inside] = -1
        return idx

    def to_dict(self) -> dict:
        """Plain types (for YAML/JSON)."""
        return {'min_xyz': self.min_xyz.tolist(), 'max_xyz': self.max_xyz.tolist(),
                'voxel_size': self.voxel_size}

    @classmethod
    def from_dict(cls, d: dict) -> GridSpec:
        """Inverse of :meth:`to_dict`; raises ValueError naming a missing key."""
        if not isinstance(d, dict):
            raise ValueError(f'grid spec must be a mapping, got {type(d).__name__}')
        for key in ('min_xyz', 'max_xyz', 'voxel_size'):
            if key not in d:
                raise ValueError(f'grid spec is missing {key!r}')
        return cls(d['min_xyz'], d['max_xyz'], d['voxel_size'])

    def __repr__(self) -> str:
        return (f'GridSpec(min_xyz={self.min_xyz.tolist()}, max_xyz={self.max_xyz.tolist()}, '
                f'voxel_size={self.voxel_size}, shape={self.shape})')
