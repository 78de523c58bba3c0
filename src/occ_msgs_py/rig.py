"""The project's rig file: every camera of a capture set-up in one human-readable YAML file.

Format (metres, world frame ``world``; ``world2cam_*`` map world points into each camera's
optical frame, x right, y down, z forward; ``K`` in pixels; ``dist`` OpenCV k1 k2 p1 p2 k3)::

    frame_id: world
    cameras:
      - name: cam0
        width: 780
        height: 582
        K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
        dist: [0, 0, 0, 0, 0]
        world2cam_R: [[...], [...], [...]]
        world2cam_t: [tx, ty, tz]
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from occ_msgs_py.camera import CalibrationError, CameraModel
from occ_msgs_py.fileio import read_yaml, write_text_atomic
from occ_msgs_py.topics import WORLD_FRAME

_REQUIRED = ('name', 'width', 'height', 'K', 'world2cam_R', 'world2cam_t')


def rig_to_dict(cameras: list[CameraModel]) -> dict:
    return {'frame_id': WORLD_FRAME, 'cameras': [c.to_dict() for c in cameras]}


def rig_to_yaml(cameras: list[CameraModel]) -> str:
    """The rig file's YAML, without its comment header (the fusion node's
    ``/occupancy/cameras``; :func:`rig_from_dict` of ``yaml.safe_load`` reads it back)."""
    return yaml.safe_dump(rig_to_dict(cameras), sort_keys=False, default_flow_style=None)


def save_rig(path: os.PathLike | str, cameras: list[CameraModel]) -> None:
    """Write the rig file (atomically: a temporary name, then a rename)."""
    header = ('# occ_mocap camera rig. Metres, radians; world2cam_R/t map world points into the\n'
              '# camera optical frame (x right, y down, z forward). K in pixels, dist = OpenCV\n'
              '# plumb-bob k1 k2 p1 p2 k3.\n')
    write_text_atomic(path, header + rig_to_yaml(cameras))


def rig_from_dict(data, source='rig') -> list[CameraModel]:
    if not isinstance(data, dict) or not isinstance(data.get('cameras'), list):
        raise CalibrationError(f'{source}: expected a mapping with a list under "cameras"')
    frame = data.get('frame_id', WORLD_FRAME)
    if frame != WORLD_FRAME:
        raise CalibrationError(f'{source}: frame_id must be "{WORLD_FRAME}", got "{frame}"')
    cameras = []
    names = set()
    for i, entry in enumerate(data['cameras']):
        if not isinstance(entry, dict):
            raise CalibrationError(f'{source}: camera #{i} is not a mapping')
        missing = [k for k in _REQUIRED if k not in entry]
        if missing:
            raise CalibrationError(f'{source}: camera #{i} lacks {", ".join(missing)}')
        name = str(entry['name'])
        if name in names:
            raise CalibrationError(f'{source}: camera name "{name}" appears twice')
        names.add(name)
        try:
            cameras.append(CameraModel(
                K=entry['K'], world2cam_R=entry['world2cam_R'], world2cam_t=entry['world2cam_t'],
                width=entry['width'], height=entry['height'], dist=entry.get('dist', [0] * 5),
                name=name))
        except (CalibrationError, ValueError, TypeError) as exc:
            raise CalibrationError(f'{source}: camera "{name}": {exc}') from None
    if not cameras:
        raise CalibrationError(f'{source}: no cameras')
    return cameras


def load_rig(path: os.PathLike | str) -> list[CameraModel]:
    """Read a rig file; :class:`CalibrationError` names the file, the camera and the problem."""
    path = Path(path)
    return rig_from_dict(read_yaml(path, 'rig file', CalibrationError), source=path)


def convergence_point(cameras) -> tuple[np.ndarray, float]:
    """The point nearest to every camera's optical axis (least squares), and the RMS distance.

    .. math::
        \\min_p \\sum_i \\| (I - d_i d_i^T)(p - c_i) \\|^2
        \\;\\Rightarrow\\; \\Big[\\sum_i (I - d_i d_i^T)\\Big] p = \\sum_i (I - d_i d_i^T) c_i

    with ``c_i`` the centre and ``d_i`` the unit optical axis of camera ``i`` (world, m).
    ValueError when the axes are parallel (no single point).
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    projs = []
    for cam in cameras:
        d = cam.world2cam_R[2]
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.center_in_world
        projs.append((P, cam.center_in_world))
    if len(cameras) < 2 or np.linalg.cond(A) > 1e8:
        raise ValueError('the optical axes are parallel (or there is one camera): they do not '
                         'meet near one point')
    p = np.linalg.solve(A, b)
    rms = float(np.sqrt(np.mean([np.sum((P @ (p - c)) ** 2) for P, c in projs])))
    return p, rms
