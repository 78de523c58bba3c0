"""Voxel -> pixel lookup tables, computed once per rig and grid.

This is the first half of why the fusion is fast: projecting a million voxel centres through
eight cameras (with distortion) costs far more than the fusion itself, and it depends only on the
calibration and the grid, never on the frame. So it is done once here, and every frame is then a
gather through these integer tables.

All cameras' per-pixel buffers are laid end to end in one flat float32 array (camera ``i``'s
pixel ``(row, col)`` at ``offsets[i] + row * width_i + col``), so a single int32 table of shape
``(num_voxels, num_cameras)`` addresses every camera, whatever its image size, and a voxel's
``num_cameras`` indices are contiguous in memory.
"""

from __future__ import annotations

import numpy as np

from occ_fusion.grid import GridSpec
from occ_fusion.project import RigArrays, project_points
from occ_msgs_py.camera import CameraModel

#: Voxels are projected in chunks to bound the temporary memory of CameraModel.project.
_CHUNK = 1 << 18


def project_to_pixel(camera: CameraModel, points_in_world) -> tuple[np.ndarray, np.ndarray]:
    """Nearest pixel of each point's projection.

    :meth:`CameraModel.project` (pinhole and distortion) and :meth:`CameraModel.in_image`,
    then ``floor(u + 0.5)``, computed by :func:`occ_fusion.project.project_points`, the one
    implementation of the fusion's tables (see :mod:`occ_fusion.project` for why one).

    Parameters
    ----------
    camera : CameraModel
    points_in_world : array-like, shape (n, 3)
        World points (m).

    Returns
    -------
    rows, cols : ndarray, shape (n,), int64
        Pixel row and column (rounded to the nearest pixel centre); -1 for both where the point is
        behind the camera or projects outside the image.
    """
    points = np.ascontiguousarray(points_in_world, dtype=np.float64).reshape(-1, 3)
    rows = np.empty(len(points), dtype=np.int64)
    cols = np.empty(len(points), dtype=np.int64)
    rig = RigArrays([camera])
    project_points(*rig.args(), 0, points, rows, cols)
    return rows, cols


class VoxelLookup:
    """Flat pixel index of every voxel centre in every camera.

    Parameters
    ----------
    cameras : list of CameraModel
    grid : GridSpec

    Attributes
    ----------
    flat_index : ndarray, shape (num_voxels, num_cameras), int32
        Index into the concatenated per-pixel buffer (see module docstring); -1 where the camera
        does not see the voxel centre (behind it or outside its image).
    offsets : ndarray, shape (num_cameras + 1,), int64
        Start of each camera's block in the buffer; ``offsets[-1]`` is the buffer length.
    image_shapes : list of (H, W)
    """

    def __init__(self, cameras: list[CameraModel], grid: GridSpec):
        if len(cameras) == 0:
            raise ValueError('the fusion needs at least one camera')
        self.cameras = list(cameras)
        self.grid = grid
        self.image_shapes = [(c.height, c.width) for c in self.cameras]
        sizes = [h * w for h, w in self.image_shapes]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        if self.offsets[-1] >= np.iinfo(np.int32).max:
            raise ValueError('the cameras have too many pixels in total for int32 indices')
        n = grid.num_voxels
        table = np.empty((n, len(self.cameras)), dtype=np.int32)
        centers = grid.centers()
        for start in range(0, n, _CHUNK):
            pts = centers[start:start + _CHUNK]
            for i, cam in enumerate(self.cameras):
                rows, cols = project_to_pixel(cam, pts)
                flat = self.offsets[i] + rows * cam.width + cols
                table[start:start + len(pts), i] = np.where(rows >= 0, flat, -1)
        self.flat_index = table

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    @property
    def buffer_size(self) -> int:
        return int(self.offsets[-1])

    def camera_view(self, buffer: np.ndarray, i: int) -> np.ndarray:
        """Camera ``i``'s block of a flat buffer, as an (H, W) view."""
        h, w = self.image_shapes[i]
        return buffer[self.offsets[i]:self.offsets[i + 1]].reshape(h, w)

    def regions_of_interest(self, margin: int = 0, layers: int | None = None
                            ) -> list[tuple[int, int, int, int]]:
        """Per camera, the bounding box ``(r0, r1, c0, c1)`` (half-open) of the pixels that voxel
        centres project to, grown by ``margin`` pixels and clipped to the image.

        The per-image work of the fusion is done only there: a pixel outside it is never read.
        An empty box ``(0, 0, 0, 0)`` for a camera that sees no voxel. ``layers``: only the
        voxels with ``iz < layers`` (the lowest layers of the grid).
        """
        rois = []
        nx, ny, nz = self.grid.shape
        table = self.flat_index
        if layers is not None:
            table = table.reshape(nx, ny, nz, -1)[:, :, :max(0, min(layers, nz))].reshape(
                -1, self.num_cameras)
        for i, (h, w) in enumerate(self.image_shapes):
            flat = table[:, i]
            flat = flat[flat >= 0] - self.offsets[i]
            if flat.size == 0:
                rois.append((0, 0, 0, 0))
                continue
            rows, cols = np.divmod(flat, w)
            rois.append((max(0, int(rows.min()) - margin), min(h, int(rows.max()) + 1 + margin),
                         max(0, int(cols.min()) - margin), min(w, int(cols.max()) + 1 + margin)))
        return rois

    def seen_by(self) -> np.ndarray:
        """Number of cameras that see each voxel centre, shape (num_voxels,)."""
        return np.count_nonzero(self.flat_index >= 0, axis=1)
