"""Binary shape-from-silhouette (visual hull): the baseline the probabilistic grid must beat.

- :func:`threshold_silhouette`: background subtraction by a hard threshold on the squared
  Mahalanobis distance to the same YUV Gaussian background model as the fusion uses;
- :func:`carve`: a voxel is kept when every camera that sees its centre sees silhouette at the
  pixel of that centre, and at least one camera sees it;
- :class:`VisualHull`: both, with the voxel -> pixel table computed once per rig and grid (the
  same :class:`~occ_fusion.lookup.VoxelLookup` as the fusion, so the baseline is not slowed by
  work the fusion does not do).

Carving the true silhouettes gives the *ideal visual hull*: the best any silhouette-based method
can do (concavities that no camera sees stay filled).
"""

from __future__ import annotations

import numba
import numpy as np

import occ_msgs_py.jit  # noqa: F401  (numba threading layer, before any kernel runs)
from occ_fusion.background import BackgroundModel, check_rgb, rgb_to_yuv
from occ_fusion.grid import GridSpec
from occ_fusion.lookup import VoxelLookup
from occ_msgs_py.camera import CameraModel

#: Default threshold on the squared Mahalanobis distance (3 degrees of freedom); chosen by
#: measurement on the synthetic sequences like the fusion's parameters (``python -m
#: occ_tools.tune``: best of 9, 16, 25 with the best sigma floor, IoU clean 0.858, hard 0.533).
DEFAULT_THRESHOLD = 9.0


def threshold_silhouette(image, background: BackgroundModel,
                         threshold: float = DEFAULT_THRESHOLD) -> np.ndarray:
    """Foreground mask: squared Mahalanobis distance to the background above ``threshold``.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8 RGB
    background : BackgroundModel
    threshold : float
        In units of sigma squared.

    Returns
    -------
    ndarray, shape (H, W), bool
    """
    rgb = check_rgb(image, 'image', background.shape)
    return background.squared_distance(rgb_to_yuv(rgb)) > threshold


@numba.njit(nogil=True, parallel=True, cache=True)
def _carve(flat_index, buffer, active, out):
    n, m = flat_index.shape
    for v in numba.prange(n):
        views = 0
        keep = True
        for i in range(m):
            j = flat_index[v, i]
            if j >= 0 and active[i]:
                views += 1
                if buffer[j] == 0:
                    keep = False
                    break
        out[v] = keep and views > 0


class VisualHull:
    """Binary visual hull for one rig and grid.

    Parameters
    ----------
    cameras : list of CameraModel
    grid : GridSpec
    threshold : float
        Background-subtraction threshold (squared Mahalanobis distance).
    lookup : VoxelLookup, optional
        Reuse a table computed for the same cameras and grid.
    """

    def __init__(self, cameras: list[CameraModel], grid: GridSpec,
                 threshold: float = DEFAULT_THRESHOLD, lookup: VoxelLookup | None = None):
        self.cameras = list(cameras)
        self.grid = grid
        self.threshold = float(threshold)
        self.lookup = lookup if lookup is not None else VoxelLookup(self.cameras, grid)
        self._buffer = np.zeros(self.lookup.buffer_size, dtype=np.uint8)
        self._backgrounds: list[BackgroundModel | None] = [None] * len(self.cameras)

    def set_background(self, cam_index: int, model: BackgroundModel) -> None:
        if model.shape != self.lookup.image_shapes[cam_index]:
            raise ValueError(f'camera {cam_index}: background model size {model.shape} differs '
                             f'from the camera image {self.lookup.image_shapes[cam_index]}')
        self._backgrounds[cam_index] = model

    def carve(self, silhouettes) -> np.ndarray:
        """Carve from binary silhouettes.

        Parameters
        ----------
        silhouettes : list of (ndarray (H, W), bool or uint8 with nonzero = silhouette) or None

        Returns
        -------
        ndarray, shape (nx, ny, nz), bool
        """
        if len(silhouettes) != len(self.cameras):
            raise ValueError(f'expected {len(self.cameras)} silhouettes, got {len(silhouettes)}')
        active = np.zeros(len(self.cameras), dtype=np.bool_)
        for i, s in enumerate(silhouettes):
            if s is None:
                continue
            a = np.asarray(s)
            if a.shape != self.lookup.image_shapes[i]:
                raise ValueError(f'camera {i}: silhouette must have shape '
                                 f'{self.lookup.image_shapes[i]}, got {a.shape}')
            self.lookup.camera_view(self._buffer, i)[...] = a != 0
            active[i] = True
        out = np.empty(self.grid.num_voxels, dtype=np.bool_)
        _carve(self.lookup.flat_index, self._buffer, active, out)
        return out.reshape(self.grid.shape)

    def from_images(self, images) -> np.ndarray:
        """Threshold background subtraction, then carve. ``images``: list of RGB or None."""
        if len(images) != len(self.cameras):
            raise ValueError(f'expected {len(self.cameras)} images, got {len(images)}')
        masks = []
        for i, image in enumerate(images):
            if image is None:
                masks.append(None)
                continue
            bg = self._backgrounds[i]
            if bg is None:
                raise ValueError(f'camera {i}: no background model; call set_background() first')
            masks.append(threshold_silhouette(image, bg, self.threshold))
        return self.carve(masks)
