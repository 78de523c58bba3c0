"""The default synthetic camera rig: a ring of cameras around a 3 m x 3 m capture space.

Cameras stand on a circle of radius :data:`RING_RADIUS` around the origin, at heights between
2.1 m and 2.5 m (camera 0 higher, at 3.0 m), all looking at :data:`TARGET` = (0, 0, 1) m. One focal
length serves every camera: the largest for which every point of the capture volume
(:data:`CAPTURE_HALF_SIZE`, up to :data:`CAPTURE_HEIGHT`) projects inside every image with a
margin, so that a person anywhere in the space is fully seen.
"""

from __future__ import annotations

import numpy as np

from occ_msgs_py.camera import CameraModel, intrinsics, look_at
from occ_msgs_py.topics import camera_name

RING_RADIUS = 4.0          # m
CAPTURE_HALF_SIZE = 1.5    # m: the capture space is [-1.5, 1.5]^2
CAPTURE_HEIGHT = 2.1       # m: tallest point a person in the space may reach
TARGET = (0.0, 0.0, 1.0)   # m
HIGH_CAMERA_HEIGHT = 3.0   # m
CAMERA_HEIGHTS = (2.1, 2.5)
MARGIN_PX = 6.0


def camera_centres(num_cameras: int) -> np.ndarray:
    """Camera centres, shape (num_cameras, 3), metres."""
    if num_cameras < 1:
        raise ValueError(f'num_cameras must be >= 1, got {num_cameras}')
    az = 2.0 * np.pi * (np.arange(num_cameras) + 0.5) / num_cameras
    z = np.array([CAMERA_HEIGHTS[i % 2] for i in range(num_cameras)])
    z[0] = HIGH_CAMERA_HEIGHT
    return np.stack([RING_RADIUS * np.cos(az), RING_RADIUS * np.sin(az), z], axis=1)


def capture_volume_points(n: int = 9) -> np.ndarray:
    """Sample points, shape (2 n^2, 3), of the capture volume's bottom and top faces (m)."""
    s = np.linspace(-CAPTURE_HALF_SIZE, CAPTURE_HALF_SIZE, n)
    g = np.stack(np.meshgrid(s, s, [0.0, CAPTURE_HEIGHT], indexing='ij'), axis=-1)
    return g.reshape(-1, 3)


def default_rig(num_cameras: int = 8, width: int = 780, height: int = 582) -> list[CameraModel]:
    """The default ring of ``num_cameras`` pinhole cameras (no distortion), named ``camN``."""
    if width < 16 or height < 16:
        raise ValueError(f'image size must be at least 16x16, got {width}x{height}')
    centres = camera_centres(num_cameras)
    unit = [look_at(c, TARGET, intrinsics(1.0, 1.0, 0.0, 0.0), width, height)
            for c in centres]
    pts = capture_volume_points()
    focal = np.inf
    for cam in unit:
        pc = cam.world_to_cam(pts)
        x = np.abs(pc[:, 0] / pc[:, 2]).max()
        y = np.abs(pc[:, 1] / pc[:, 2]).max()
        focal = min(focal, (width / 2.0 - MARGIN_PX) / x, (height / 2.0 - MARGIN_PX) / y)
    K = intrinsics(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)
    return [look_at(c, TARGET, K, width, height, name=camera_name(i))
            for i, c in enumerate(centres)]
