"""Pinhole camera model with OpenCV distortion, and readers for the calibration formats we meet.

Conventions
-----------
- ``world2cam_R`` (3, 3) and ``world2cam_t`` (3,) map a world point to the camera's optical frame
  (x right, y down, z forward): ``points_in_cam = points_in_world @ R.T + t``. Metres.
- ``K`` (3, 3) maps normalised camera coordinates to pixels. Pixel coordinates are ``(u, v)``
  with ``u`` along image columns and ``v`` along rows; the centre of the top-left pixel is
  ``(0, 0)`` (OpenCV). An image array is indexed ``image[row, col] = image[v, u]``.
- ``dist`` holds OpenCV's plumb-bob coefficients ``(k1, k2, p1, p2, k3)``; zeros for none.

Readers
-------
- :func:`from_projection_matrix`: a 3x4 world-to-pixel matrix (INRIA 4D Repository
  ``setup/camNN.txt``, GrImage ``<camera>`` XML), decomposed by RQ into ``K [R | t]``.
- :func:`read_projection_txt`, :func:`read_grimage_xml`: the two files holding those 12 numbers.
- :func:`read_opencv_xml`: OpenCV FileStorage as in the Utrecht data (Rodrigues rotation,
  translation in millimetres).

Every reader raises :class:`CalibrationError` (a ``ValueError``) naming the file and the problem.
"""

from __future__ import annotations

import dataclasses
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import scipy.linalg


class CalibrationError(ValueError):
    """A calibration file or matrix that cannot describe a camera."""


def _where(source) -> str:
    return f'{source}: ' if source else ''


@dataclasses.dataclass(frozen=True, eq=False)
class CameraModel:
    """One calibrated camera.

    Parameters
    ----------
    K : array-like, shape (3, 3)
        Intrinsic matrix (pixels).
    world2cam_R : array-like, shape (3, 3)
        Rotation from the world frame to the camera's optical frame.
    world2cam_t : array-like, shape (3,)
        Translation from the world frame to the camera's optical frame (m).
    width, height : int
        Image size in pixels.
    dist : array-like, shape (5,), optional
        OpenCV distortion ``(k1, k2, p1, p2, k3)``.
    name : str
        Camera name (``cam0`` ...).
    """

    K: np.ndarray
    world2cam_R: np.ndarray
    world2cam_t: np.ndarray
    width: int
    height: int
    dist: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(5))
    name: str = ''

    def __post_init__(self):
        src = self.name
        K = np.array(self.K, dtype=np.float64)
        R = np.array(self.world2cam_R, dtype=np.float64)
        t = np.array(self.world2cam_t, dtype=np.float64).reshape(-1)
        d = np.array(self.dist, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3):
            raise CalibrationError(f'{_where(src)}K must be 3x3, got shape {K.shape}')
        if R.shape != (3, 3):
            raise CalibrationError(f'{_where(src)}rotation must be 3x3, got shape {R.shape}')
        if t.shape != (3,):
            raise CalibrationError(f'{_where(src)}translation must have 3 values, got {t.size}')
        if d.size > 5 or d.size not in (0, 4, 5):
            raise CalibrationError(
                f'{_where(src)}distortion must have 0, 4 or 5 coefficients (k1 k2 p1 p2 [k3]), '
                f'got {d.size}')
        d = np.concatenate([d, np.zeros(5 - d.size)])
        for label, a in (('K', K), ('rotation', R), ('translation', t), ('distortion', d)):
            if not np.all(np.isfinite(a)):
                raise CalibrationError(f'{_where(src)}{label} contains NaN or infinity')
        if abs(K[2, 2]) < 1e-12 or abs(np.linalg.det(K)) < 1e-12:
            raise CalibrationError(f'{_where(src)}K is singular: {K.tolist()}')
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(
                f'{_where(src)}focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}')
        K = K / K[2, 2]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise CalibrationError(f'{_where(src)}rotation is not a proper rotation matrix')
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(
                f'{_where(src)}image size must be positive, got {self.width}x{self.height}')
        for a in (K, R, t, d):
            a.setflags(write=False)
        object.__setattr__(self, 'K', K)
        object.__setattr__(self, 'world2cam_R', R)
        object.__setattr__(self, 'world2cam_t', t)
        object.__setattr__(self, 'dist', d)
        object.__setattr__(self, 'width', int(self.width))
        object.__setattr__(self, 'height', int(self.height))

    # -- derived quantities -------------------------------------------------------------------
    @property
    def center_in_world(self) -> np.ndarray:
        """Optical centre in the world frame, shape (3,): ``-R^T t``."""
        return -self.world2cam_R.T @ self.world2cam_t

    @property
    def projection_matrix(self) -> np.ndarray:
        """``K [R | t]``, shape (3, 4): world points to homogeneous pixels (no distortion)."""
        return self.K @ np.hstack([self.world2cam_R, self.world2cam_t[:, None]])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(height, width)``, as numpy indexes an image."""
        return self.height, self.width

    def world_to_cam(self, points_in_world) -> np.ndarray:
        """Points in the camera's optical frame, shape (..., 3)."""
        p = np.asarray(points_in_world, dtype=np.float64)
        return p @ self.world2cam_R.T + self.world2cam_t

    # -- projection ---------------------------------------------------------------------------
    def project(self, points_in_world, min_depth: float = 1e-6):
        """Project world points to pixels.

        Parameters
        ----------
        points_in_world : array-like, shape (..., 3)
            Points in the world frame (m).
        min_depth : float
            Points with camera depth ``z <= min_depth`` are behind the camera.

        Returns
        -------
        pixels : ndarray, shape (..., 2)
            ``(u, v)`` pixel coordinates; NaN for points behind the camera.
        depth : ndarray, shape (...)
            Depth along the optical axis (m); NaN behind the camera.

        .. math::
            x' = x/z,\\; y' = y/z,\\; r^2 = x'^2 + y'^2,\\;
            x'' = x'(1 + k_1 r^2 + k_2 r^4 + k_3 r^6) + 2 p_1 x' y' + p_2 (r^2 + 2x'^2),\\;
            u = f_x x'' + c_x  (and likewise for y, v)
        """
        p = np.asarray(points_in_world, dtype=np.float64)
        if p.shape[-1] != 3:
            raise ValueError(f'points must have shape (..., 3), got {p.shape}')
        pc = self.world_to_cam(p)
        z = pc[..., 2]
        behind = ~(z > min_depth)
        with np.errstate(divide='ignore', invalid='ignore'):
            x = pc[..., 0] / z
            y = pc[..., 1] / z
        if self.has_distortion:
            k1, k2, p1, p2, k3 = self.dist
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x, y = xd, yd
        K = self.K
        u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        v = K[1, 1] * y + K[1, 2]
        pixels = np.stack([u, v], axis=-1)
        pixels[behind] = np.nan
        depth = np.where(behind, np.nan, z)
        return pixels, depth

    def in_image(self, pixels, margin: float = 0.0) -> np.ndarray:
        """Mask of pixels inside the image (NaN counts as outside), shape (...)."""
        px = np.asarray(pixels, dtype=np.float64)
        u, v = px[..., 0], px[..., 1]
        with np.errstate(invalid='ignore'):
            return ((u >= -0.5 + margin) & (u < self.width - 0.5 - margin)
                    & (v >= -0.5 + margin) & (v < self.height - 0.5 - margin))

    def scaled(self, factor: float) -> CameraModel:
        """The same camera for an image resized by ``factor`` (pixel centres kept consistent)."""
        S = np.diag([factor, factor, 1.0])
        K = S @ self.K
        K[0, 2] = (self.K[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * factor - 0.5
        return dataclasses.replace(
            self, K=K, width=int(round(self.width * factor)),
            height=int(round(self.height * factor)))

    def to_dict(self) -> dict:
        """Plain types for the rig file."""
        return {
            'name': self.name,
            'width': self.width,
            'height': self.height,
            'K': self.K.tolist(),
            'dist': self.dist.tolist(),
            'world2cam_R': self.world2cam_R.tolist(),
            'world2cam_t': self.world2cam_t.tolist(),
        }


def look_at(center_in_world, target_in_world, K, width, height, name='',
            up=(0.0, 0.0, 1.0)) -> CameraModel:
    """A camera at ``center_in_world`` whose optical axis points at ``target_in_world``.

    The image ``v`` axis points as close to ``-up`` as possible (upright images).
    """
    c = np.asarray(center_in_world, dtype=np.float64)
    z = np.asarray(target_in_world, dtype=np.float64) - c
    nz = np.linalg.norm(z)
    if nz < 1e-9:
        raise ValueError('camera centre and target coincide')
    z /= nz
    x = np.cross(z, np.asarray(up, dtype=np.float64))  # image right = forward x up
    if np.linalg.norm(x) < 1e-9:
        raise ValueError('viewing direction is parallel to the up vector')
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes expressed in the world
    return CameraModel(K=K, world2cam_R=R, world2cam_t=-R @ c, width=width, height=height,
                       name=name)


def intrinsics(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def from_projection_matrix(P, width: int, height: int, name: str = '',
                           source=None) -> CameraModel:
    """Decompose a 3x4 world-to-pixel projection matrix into ``K [R | t]``.

    ``P`` is defined up to scale (and sign). The decomposition is the RQ factorisation of the left
    3x3 block, with signs fixed so that ``K`` has a positive diagonal and ``det R = +1``; the
    overall sign is the one that puts the scene (the world origin) in front of the camera, the
    usual assumption for a rig looking at its capture space.

    Raises
    ------
    CalibrationError
        Wrong number of values, NaN, a singular left block, or a world origin that projects
        behind the camera (the matrix sees nothing of the capture space).
    """
    where = _where(source or name)
    P = np.asarray(P, dtype=np.float64)
    if P.size != 12:
        raise CalibrationError(f'{where}a projection matrix needs 12 numbers, got {P.size}')
    P = P.reshape(3, 4)
    if not np.all(np.isfinite(P)):
        raise CalibrationError(f'{where}projection matrix contains NaN or infinity')
    M = P[:, :3]
    det = np.linalg.det(M)
    if abs(det) < 1e-12 * max(1.0, np.abs(M).max() ** 3):
        raise CalibrationError(
            f'{where}projection matrix is singular (det of its 3x3 block = {det})')
    # Choose the sign of P so that det(M) > 0: then R = sign-fixed RQ factor is a proper rotation.
    if det < 0:
        P = -P
        M = -M
    K, R = scipy.linalg.rq(M)
    signs = np.diag(np.sign(np.diag(K)))
    K = K @ signs
    R = signs @ R
    # P = s K [R | t] with K[2, 2] = 1: the RQ factor is s K, so solving with it gives t directly.
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    # det(R) is +1 here because det(M) > 0 and K's diagonal is positive.
    if np.linalg.det(R) < 0:  # pragma: no cover - guarded by the sign choice above
        R = -R
        t = -t
    # The world origin must be in front of the camera (depth > 0).
    depth_of_origin = t[2]
    if depth_of_origin <= 0:
        raise CalibrationError(
            f'{where}the world origin is behind the camera (depth {depth_of_origin:.3g} m): '
            'this projection matrix cannot see the capture space')
    return CameraModel(K=K, world2cam_R=R, world2cam_t=t, width=width, height=height,
                       name=name or (Path(str(source)).stem if source else ''))


def _parse_numbers(text: str, path) -> np.ndarray:
    try:
        return np.array([float(x) for x in text.split()], dtype=np.float64)
    except ValueError as exc:
        raise CalibrationError(f'{path}: not a list of numbers ({exc})') from None


def read_projection_txt(path: os.PathLike | str, width: int, height: int,
                        name: str = '') -> CameraModel:
    """Read an INRIA 4D Repository ``setup/camNN.txt``: 12 numbers, a row-major 3x4 matrix."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise CalibrationError(f'{path}: cannot read ({exc.strerror})') from None
    numbers = _parse_numbers(text, path)
    return from_projection_matrix(numbers, width, height, name=name or path.stem, source=path)


def read_grimage_xml(path: os.PathLike | str, width: int, height: int,
                     name: str = '') -> CameraModel:
    """Read a GrImage ``<camera>`` XML element holding the 12 numbers of a 3x4 matrix."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise CalibrationError(f'{path}: cannot parse XML ({exc})') from None
    node = root if root.tag == 'camera' else root.find('.//camera')
    if node is None or not (node.text or '').strip():
        raise CalibrationError(f'{path}: no <camera> element with 12 numbers')
    numbers = _parse_numbers(node.text, path)
    return from_projection_matrix(numbers, width, height, name=name or path.stem, source=path)


def read_opencv_storage(path: os.PathLike | str) -> dict:
    """The top-level entries of an OpenCV FileStorage file, XML or YAML, read without OpenCV.

    Returns ``{name: value}``: an ``opencv-matrix`` becomes a float64 array of shape
    ``(rows, cols)``, a number a float, anything else its text. Our own parser, because
    OpenCV's ``FileStorage`` aborts the whole process on some malformed files (found by
    fuzzing) -- a user's calibration file must give an error, not a crash. Raises
    :class:`CalibrationError` naming the file for anything unreadable.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CalibrationError(f'{path}: cannot read ({exc.strerror or exc})') from None
    text = raw.decode('utf-8', errors='replace').lstrip()
    try:
        entries = _storage_xml(text) if text.startswith('<') else _storage_yaml(text)
    except CalibrationError as exc:
        raise CalibrationError(f'{path}: {exc}') from None
    if not isinstance(entries, dict) or not entries:
        raise CalibrationError(f'{path}: not an OpenCV FileStorage file (no entries)')
    return entries


def _storage_float(v) -> float:
    """A number of a FileStorage matrix; OpenCV writes NaN and infinity as ``.Nan``, ``.Inf``,
    ``-.Inf``."""
    if isinstance(v, str):
        v = v.strip().lower().replace('.nan', 'nan').replace('.inf', 'inf')
    return float(v)


def _storage_matrix(rows, cols, data) -> np.ndarray:
    try:
        rows, cols = int(rows), int(cols)
        values = np.array([_storage_float(v) for v in data], dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError('an opencv-matrix has a rows, cols or data entry that is not '
                               'a number') from None
    if rows < 0 or cols < 0 or values.size != rows * cols:
        raise CalibrationError(f'an opencv-matrix of {rows}x{cols} holds {values.size} numbers')
    return values.reshape(rows, cols)


def _storage_scalar(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return text


def _storage_xml(text: str) -> dict:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise CalibrationError(f'not valid XML ({exc})') from None
    out = {}
    for el in root:
        if el.get('type_id') == 'opencv-matrix':
            data = (el.findtext('data') or '').split()
            out[el.tag] = _storage_matrix(el.findtext('rows'), el.findtext('cols'), data)
        else:
            out[el.tag] = _storage_scalar((el.text or '').strip())
    return out


def _storage_yaml(text: str) -> dict:
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def matrix(loader, node):
        m = loader.construct_mapping(node, deep=True)
        if not isinstance(m, dict):
            raise CalibrationError('an opencv-matrix is not a mapping')
        data = m.get('data')
        return _storage_matrix(m.get('rows'), m.get('cols'), data if isinstance(data, list)
                               else [])

    Loader.add_constructor('tag:yaml.org,2002:opencv-matrix', matrix)
    Loader.add_constructor('!opencv-matrix', matrix)
    # OpenCV writes a "%YAML:1.0" directive that PyYAML does not take
    body = '\n'.join(line for line in text.splitlines() if not line.startswith('%YAML'))
    try:
        data = yaml.load(body, Loader=Loader)
    except yaml.YAMLError as exc:
        from occ_msgs_py.fileio import yaml_problem

        raise CalibrationError(f'not valid YAML ({yaml_problem(exc)})') from None
    if not isinstance(data, dict):
        raise CalibrationError('not an OpenCV FileStorage file (the top level is no mapping)')
    return {str(k): (_storage_scalar(v) if isinstance(v, (int, float, str)) else v)
            for k, v in data.items()}


def _fs_matrix(entries: dict, key: str, path) -> np.ndarray:
    if key not in entries:
        raise CalibrationError(f'{path}: missing {key}')
    value = entries[key]
    if isinstance(value, float):
        return np.array([[value]])
    if not isinstance(value, np.ndarray):
        raise CalibrationError(f'{path}: {key} is not a matrix')
    return value


def read_opencv_xml(path: os.PathLike | str, width: int, height: int, name: str = '',
                    translation_unit: float = 1e-3) -> CameraModel:
    """Read OpenCV FileStorage calibration (``CameraMatrix``, ``DistortionCoeffs``,
    ``Rotation`` as a Rodrigues vector or 3x3 matrix, world to camera, and ``Translation``).

    ``translation_unit`` converts the file's translation to metres (default: millimetres).
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f'{path}: no such file')
    entries = read_opencv_storage(path)
    K = _fs_matrix(entries, 'CameraMatrix', path)
    dist = _fs_matrix(entries, 'DistortionCoeffs', path).reshape(-1)
    rot = _fs_matrix(entries, 'Rotation', path)
    t = _fs_matrix(entries, 'Translation', path).reshape(-1) * translation_unit
    if K.shape != (3, 3):
        raise CalibrationError(f'{path}: CameraMatrix must be 3x3, got {K.shape}')
    if not np.all(np.isfinite(rot)):
        raise CalibrationError(f'{path}: Rotation contains NaN or infinity')
    if rot.size == 3:
        R, _ = cv2.Rodrigues(rot.reshape(3, 1))
    elif rot.shape == (3, 3):
        R = rot
    else:
        raise CalibrationError(
            f'{path}: Rotation must be a Rodrigues 3-vector or 3x3, got {rot.shape}')
    try:
        return CameraModel(K=K, world2cam_R=R, world2cam_t=t, width=width, height=height,
                           dist=dist, name=name or path.parent.name)
    except CalibrationError as exc:
        raise CalibrationError(f'{path}: {exc}') from None
