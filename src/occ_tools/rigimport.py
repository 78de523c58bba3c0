"""Calibration files of other tools -> the project's rig file, and what a rig looks like.

``occ-replay rig-import CALIB... OUT_RIG.yaml`` (:func:`import_rig`) reads every camera of the
given files, converts units and axes into the project's world frame (metres, z up, floor at
z = 0, REP 103) and writes :mod:`occ_msgs_py.rig`; ``occ-replay rig-info RIG.yaml``
(:func:`rig_report`) prints where the cameras are and where they look.

Formats (detected from the file; each reader follows the format's published definition)
----------------------------------------------------------------------------------------
``opencv``
    OpenCV FileStorage, XML or YAML (``cv::FileStorage``), one camera per file, as written by
    the Utrecht course code (``../shared/data/uu-seated/camN/config.xml``): ``CameraMatrix``
    3x3, ``DistortionCoeffs`` (4 or 5: k1 k2 p1 p2 [k3]), ``Rotation`` (Rodrigues 3-vector or
    3x3, world to camera), ``Translation`` (world to camera), optional ``image_width`` /
    ``image_height``. The names of OpenCV's ``calibration.cpp`` sample (``camera_matrix``,
    ``distortion_coefficients``) are accepted too.
``ros``
    ROS ``camera_calibration`` output (``ost.yaml``, the ``camera_calibration_parsers`` YAML:
    ``image_width``, ``image_height``, ``camera_name``, ``camera_matrix``,
    ``distortion_model``, ``distortion_coefficients``): intrinsics only. The extrinsics come from
    a ``tf2_msgs/TFMessage`` in YAML, as ``ros2 topic echo --once /tf_static > tf.yaml`` writes
    it (``transforms: [{header: {frame_id}, child_frame_id, transform: {translation: {x, y, z},
    rotation: {x, y, z, w}}}]``), given as another CALIB file. Camera ``NAME`` (the ost.yaml's
    ``camera_name``) takes the transform of the child frame ``NAME_optical_frame`` or
    ``NAME_optical`` (the optical convention, x right, y down, z forward) or else ``NAME`` or
    ``NAME_link`` (a REP 103 body frame, x forward, z up, turned into the optical frame here).
    Chains (``world -> rig -> cam0_optical_frame``) are composed; the root frame is the world.
    Metres.
``toml``
    The Anipose calibration TOML (``aniposelib.cameras.CameraGroup.dump``), which Pose2Sim and
    FreeMoCap write too: one table per camera with ``name``, ``size = [width, height]``,
    ``matrix`` 3x3, ``distortions`` (4 or 5), ``rotation`` (Rodrigues, world to camera),
    ``translation`` (world to camera, the calibration board's unit: metres in Pose2Sim,
    millimetres in FreeMoCap and usually Anipose), ``fisheye = false`` (Pose2Sim; a fisheye
    camera is refused), and a ``[metadata]`` table that is ignored.
``qca``
    A Qualisys Track Manager calibration exported as text (``.qca.txt``, XML), read as Pose2Sim
    (``Pose2Sim/Utilities/calib_qca_to_toml.py``) and Qualisys' own SDK read it:
    ``calibration/cameras/camera`` with ``transform`` (``x y z``: camera position, mm;
    ``r11 .. r33`` its orientation), ``intrinsic`` (``focalLengthU/V``, ``centerPointU/V`` in
    1/64 pixel; ``radialDistortion1..3``, ``tangentalDistortion1..2``, scaled by 1/64 as
    Pose2Sim does) and ``fov_video`` (``left top right bottom``: the image). World to camera is
    ``diag(1, -1, -1) M`` with ``M[i, j] = r(i+1)(j+1)`` (QTM's cameras look along -z, y up).
    Only video cameras (``model`` ``Miqus Video...`` or ``none``) are kept, as Pose2Sim does,
    unless there are none. Millimetres.
``matrix``
    A 3x4 world-to-pixel projection matrix: INRIA 4D Repository ``camNN.txt`` (12 numbers) or a
    GrImage ``<camera>`` XML element; decomposed by :func:`occ_msgs_py.camera.
    from_projection_matrix`. No distortion.
``rig``
    The project's own rig file (converted again, e.g. to turn it over).

Image sizes come from the file where it holds them, else from ``--image-size WxH``, else from a
video or image beside the calibration file (the uu-seated layout: ``camN/video.avi``).

Into the project's frame (:func:`to_project_frame`)
--------------------------------------------------
1. Units: the format's own where it has one (ros m, qca mm); otherwise ``--units`` or a guess
   from the cameras' distances to the origin (median above 50 units: millimetres, else metres).
2. Up: ``--up`` names the calibration axis that points up (``+z``, ``-z``, ``+y``, ...);
   ``auto`` takes the axis nearest to the mean "up" of the images (minus each camera's y axis:
   cameras are mounted upright). A proper rotation takes that axis to +z: 180 degrees about x
   for ``-z`` (right-handed kept), 90 degrees about x for ``+y``/``-y``, about y for ``x``.
3. Floor: ``--floor-height H`` (m, along up, in the rotated frame) is subtracted, so the floor
   ends at z = 0; the default 0 keeps the calibration's own origin plane as the floor.
Every step is reported in :attr:`ImportResult.notes`.
"""

from __future__ import annotations

import dataclasses
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import yaml

from occ_msgs_py.camera import (
    CalibrationError,
    CameraModel,
    from_projection_matrix,
)
from occ_msgs_py.camera import read_opencv_storage as read_storage_entries
from occ_msgs_py.rig import convergence_point, load_rig, rig_from_dict, save_rig
from occ_msgs_py.topics import camera_name

FORMATS = ('auto', 'opencv', 'ros', 'toml', 'qca', 'matrix', 'rig')
UNITS = {'m': 1.0, 'cm': 0.01, 'mm': 0.001}
VIDEO_SUFFIXES = ('.avi', '.mp4', '.mkv', '.mov', '.m4v', '.webm')
IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.pbm', '.pgm', '.ppm', '.tif', '.tiff')
#: Rotations taking the named axis of a calibration frame to +z (proper, det = +1).
UP_ROTATIONS = {
    '+z': np.eye(3),
    '-z': np.diag([1.0, -1.0, -1.0]),                                   # 180 deg about x
    '+y': np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),           # +90 deg about x
    '-y': np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),           # -90 deg about x
    '+x': np.array([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]),           # -90 deg about y
    '-x': np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]),           # +90 deg about y
}
_UP_WORDS = {'+z': '180 degrees about x', '-z': '', '+y': '+90 degrees about x',
             '-y': '-90 degrees about x', '+x': '-90 degrees about y',
             '-x': '+90 degrees about y'}
#: Optical frame axes (columns) in a REP 103 body frame (x forward, y left, z up).
BODY2OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
#: Auto units: a median camera distance above this (calibration units) means millimetres.
MM_GUESS_THRESHOLD = 50.0


@dataclasses.dataclass
class SourceCamera:
    """One camera as a calibration file gives it, before any conversion.

    Attributes
    ----------
    name : str
        The file's name for the camera.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,)
        OpenCV k1 k2 p1 p2 k3.
    world2cam_R : ndarray, shape (3, 3)
    world2cam_t : ndarray, shape (3,)
        In the file's length unit.
    size : tuple of int or None
        ``(width, height)`` in pixels when the file says.
    source : Path
    fmt : str
        One of :data:`FORMATS`.
    unit : float or None
        Metres per file unit when the format defines it.
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    world2cam_R: np.ndarray
    world2cam_t: np.ndarray
    size: tuple | None
    source: Path
    fmt: str
    unit: float | None = None


@dataclasses.dataclass
class ImportResult:
    """Cameras in the project's frame and what was done to get there."""

    cameras: list
    notes: list
    sources: list


def _err(path, msg) -> CalibrationError:
    return CalibrationError(f'{path}: {msg}')


def _array(value, shape, path, what) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _err(path, f'{what} is not a list of numbers') from None
    if a.size != int(np.prod(shape)):
        raise _err(path, f'{what} must have {int(np.prod(shape))} numbers '
                         f'{"x".join(map(str, shape))}, got {a.size}')
    a = a.reshape(shape)
    if not np.all(np.isfinite(a)):
        raise _err(path, f'{what} contains NaN or infinity')
    return a


def _dist5(value, path, what='distortion') -> np.ndarray:
    d = np.asarray(value if value is not None else [], dtype=np.float64).reshape(-1)
    if d.size > 5 and np.any(d[5:] != 0):
        raise _err(path, f'{what} has {d.size} coefficients with non-zero ones past k3 '
                         '(only the 5-coefficient plumb-bob model is supported)')
    d = d[:5]
    if d.size not in (0, 4, 5):
        raise _err(path, f'{what} must have 4 or 5 coefficients (k1 k2 p1 p2 [k3]), '
                         f'got {d.size}')
    if not np.all(np.isfinite(d)):
        raise _err(path, f'{what} contains NaN or infinity')
    return np.concatenate([d, np.zeros(5 - d.size)])


def _rotation(value, path, what='rotation') -> np.ndarray:
    r = np.asarray(value, dtype=np.float64)
    if r.size == 3:
        if not np.all(np.isfinite(r)):
            raise _err(path, f'{what} contains NaN or infinity')
        R, _ = cv2.Rodrigues(r.reshape(3, 1))
        return R
    if r.size == 9:
        R = _array(r, (3, 3), path, what)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
            raise _err(path, f'{what} is not a proper rotation matrix')
        return R
    raise _err(path, f'{what} must be a Rodrigues 3-vector or a 3x3 matrix, got {r.size} numbers')


# -- readers ----------------------------------------------------------------------------------
def _fs_mat(entries: dict, names, path, required=True):
    for n in names:
        if n in entries:
            value = entries[n]
            if isinstance(value, float):
                return np.array([value])
            if not isinstance(value, np.ndarray):
                raise _err(path, f'{n} is not a matrix')
            return value
    if required:
        raise _err(path, f'no {names[0]} (nor {", ".join(names[1:])})')
    return None


def _fs_int(entries: dict, names):
    for n in names:
        value = entries.get(n)
        if isinstance(value, float) and np.isfinite(value):
            return int(value)
    return None


def read_opencv_storage(path) -> list[SourceCamera]:
    """One camera from an OpenCV FileStorage file (XML or YAML); see the module docstring.

    Parsed by :func:`occ_msgs_py.camera.read_opencv_storage` (not OpenCV's ``FileStorage``,
    which aborts the process on some malformed files).
    """
    path = Path(path)
    try:
        entries = read_storage_entries(path)
    except CalibrationError as exc:
        raise _err(path, str(exc).removeprefix(f'{path}: ')) from None
    return _read_opencv_storage(path, entries)


def _read_opencv_storage(path: Path, root: dict) -> list[SourceCamera]:
    K = _fs_mat(root, ('CameraMatrix', 'camera_matrix', 'cameraMatrix', 'K'), path)
    dist = _fs_mat(root, ('DistortionCoeffs', 'distortion_coefficients', 'distCoeffs',
                          'dist_coeffs', 'D'), path, required=False)
    rot = _fs_mat(root, ('Rotation', 'rotation', 'rvec', 'R'), path)
    t = _fs_mat(root, ('Translation', 'translation', 'tvec', 'T'), path)
    w = _fs_int(root, ('image_width', 'ImageWidth', 'width'))
    h = _fs_int(root, ('image_height', 'ImageHeight', 'height'))
    if w is None or h is None:
        size = _fs_mat(root, ('ImageSize', 'image_size', 'imageSize'), path,
                       required=False)
        if size is not None and size.size == 2:
            w, h = int(size.reshape(-1)[0]), int(size.reshape(-1)[1])
    return [SourceCamera(
        name=path.parent.name if path.stem in ('config', 'calibration', 'calib') else path.stem,
        K=_array(K, (3, 3), path, 'CameraMatrix'), dist=_dist5(dist, path, 'DistortionCoeffs'),
        world2cam_R=_rotation(rot, path, 'Rotation'),
        world2cam_t=_array(t, (3,), path, 'Translation'),
        size=(w, h) if w and h else None, source=path, fmt='opencv')]


def _ros_matrix(data, key, shape, path):
    node = data.get(key)
    if not isinstance(node, dict) or 'data' not in node:
        raise _err(path, f'{key} must be a mapping with rows, cols and data')
    return _array(node['data'], shape, path, key)


def read_ros_camera_info(path, data: dict) -> SourceCamera:
    """Intrinsics from a ``camera_calibration_parsers`` YAML (``ost.yaml``)."""
    missing = [k for k in ('image_width', 'image_height', 'camera_matrix') if k not in data]
    if missing:
        raise _err(path, f'not a ROS camera calibration: lacks {", ".join(missing)}')
    model = str(data.get('distortion_model', 'plumb_bob'))
    if model not in ('plumb_bob', 'rational_polynomial'):
        raise _err(path, f'distortion_model {model!r} is not supported (plumb_bob only)')
    dist = data.get('distortion_coefficients') or {'data': []}
    d = _dist5((dist or {}).get('data', []), path, 'distortion_coefficients')
    return SourceCamera(
        name=str(data.get('camera_name') or path.stem),
        K=_ros_matrix(data, 'camera_matrix', (3, 3), path), dist=d,
        world2cam_R=np.eye(3), world2cam_t=np.zeros(3),
        size=(int(data['image_width']), int(data['image_height'])), source=path, fmt='ros',
        unit=1.0)


def _quaternion_matrix(q, path, what) -> np.ndarray:
    """Rotation matrix of a ROS quaternion ``(x, y, z, w)``, normalised."""
    x, y, z, w = _array(q, (4,), path, what)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-9:
        raise _err(path, f'{what} is a zero quaternion')
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_tf_message(path, docs: list) -> dict:
    """``{child_frame: (parent_frame, parent2child_R, parent2child_t)}`` from TFMessage YAML.

    The rotation and translation are those of the TF transform: they map points of the child
    frame into the parent frame (``p_parent = R p_child + t``), metres.
    """
    frames = {}
    for doc in docs:
        for k, tf in enumerate(doc.get('transforms') or []):
            where = f'transforms[{k}]'
            try:
                parent = str(tf['header']['frame_id']).lstrip('/')
                child = str(tf['child_frame_id']).lstrip('/')
                tr = tf['transform']['translation']
                rq = tf['transform']['rotation']
                t = _array([tr['x'], tr['y'], tr['z']], (3,), path, f'{where} translation')
                R = _quaternion_matrix([rq['x'], rq['y'], rq['z'], rq['w']], path,
                                       f'{where} rotation')
            except (KeyError, TypeError):
                raise _err(path, f'{where} is not a geometry_msgs/TransformStamped '
                                 '(header.frame_id, child_frame_id, transform.translation '
                                 'x y z, transform.rotation x y z w)') from None
            if child in frames:
                raise _err(path, f'frame {child!r} is the child of two transforms')
            frames[child] = (parent, R, t)
    if not frames:
        raise _err(path, 'no transforms')
    return frames


def _frame_to_root(frames: dict, frame: str, path) -> tuple[str, np.ndarray, np.ndarray]:
    """Compose the chain from ``frame`` up to its root: ``(root, frame2root_R, frame2root_t)``."""
    R, t = np.eye(3), np.zeros(3)
    seen = set()
    while frame in frames:
        if frame in seen:
            raise _err(path, f'the transforms form a loop through {frame!r}')
        seen.add(frame)
        parent, R_p, t_p = frames[frame]
        R, t = R_p @ R, R_p @ t + t_p
        frame = parent
    return frame, R, t


def _attach_tf(cameras: list[SourceCamera], frames: dict, tf_path) -> None:
    """Give every ROS camera its extrinsics from the TF frames (module docstring)."""
    roots = set()
    for cam in cameras:
        optical = [cam.name + s for s in ('_optical_frame', '_optical')]
        body = [cam.name, cam.name + '_link']
        match = next((f for f in optical + body if f in frames), None)
        if match is None:
            raise _err(tf_path, f'no transform for camera {cam.name!r} of {cam.source} '
                                f'(looked for child frames {", ".join(optical + body)}; the '
                                f'file has {", ".join(sorted(frames))})')
        root, R, t = _frame_to_root(frames, match, tf_path)
        if match not in optical:
            R = R @ BODY2OPTICAL
        roots.add(root)
        cam.world2cam_R = R.T
        cam.world2cam_t = -R.T @ t
    if len(roots) > 1:
        raise _err(tf_path, f'the cameras hang from different root frames {sorted(roots)}: '
                            'they need one common world')


def read_anipose_toml(path) -> list[SourceCamera]:
    """Cameras of an Anipose / Pose2Sim / FreeMoCap calibration TOML."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise _err(path, f'cannot read ({exc})') from None
    except tomllib.TOMLDecodeError as exc:
        raise _err(path, f'not valid TOML ({exc})') from None
    cams = []
    for key, table in data.items():
        if key == 'metadata' or not isinstance(table, dict):
            continue
        missing = [k for k in ('matrix', 'rotation', 'translation', 'size') if k not in table]
        if missing:
            raise _err(path, f'[{key}] lacks {", ".join(missing)}')
        if table.get('fisheye', False):
            raise _err(path, f'[{key}] is a fisheye camera: only the pinhole + plumb-bob model '
                             'is supported')
        size = _array(table['size'], (2,), path, f'[{key}] size')
        cams.append(SourceCamera(
            name=str(table.get('name', key)),
            K=_array(table['matrix'], (3, 3), path, f'[{key}] matrix'),
            dist=_dist5(table.get('distortions', []), path, f'[{key}] distortions'),
            world2cam_R=_rotation(table['rotation'], path, f'[{key}] rotation'),
            world2cam_t=_array(table['translation'], (3,), path, f'[{key}] translation'),
            size=(int(round(size[0])), int(round(size[1]))), source=path, fmt='toml'))
    if not cams:
        raise _err(path, 'no camera tables (each needs matrix, rotation, translation, size)')
    return cams


def _attr_floats(el, names, path, where) -> list[float]:
    try:
        return [float(el.attrib[n]) for n in names]
    except KeyError as exc:
        raise _err(path, f'{where} lacks attribute {exc.args[0]}') from None
    except ValueError:
        raise _err(path, f'{where}: an attribute is not a number') from None


def read_qca(path, root=None) -> list[SourceCamera]:
    """Cameras of a Qualisys ``.qca.txt`` calibration export (module docstring)."""
    path = Path(path)
    if root is None:
        root = _parse_xml(path)
    elements = root.findall('cameras/camera') or root.findall('.//cameras/camera')
    if not elements:
        raise _err(path, 'no calibration/cameras/camera elements')
    video = [e for e in elements
             if 'video' in e.attrib.get('model', '').lower() or e.attrib.get('model') == 'none']
    cams = []
    for k, e in enumerate(video or elements):
        serial = e.attrib.get('serial', str(k))
        where = f'camera {serial}'
        tr, intr, fov = e.find('transform'), e.find('intrinsic'), e.find('fov_video')
        if tr is None or intr is None or fov is None:
            raise _err(path, f'{where} lacks transform, intrinsic or fov_video')
        x, y, z, *r = _attr_floats(tr, ['x', 'y', 'z'] + [f'r{i}{j}' for i in (1, 2, 3)
                                                         for j in (1, 2, 3)], path, where)
        M = np.array(r).reshape(3, 3)
        if not np.allclose(M @ M.T, np.eye(3), atol=1e-4):
            raise _err(path, f'{where}: r11..r33 is not a rotation matrix')
        fu, fv, cu, cv = _attr_floats(
            intr, ['focalLengthU', 'focalLengthV', 'centerPointU', 'centerPointV'], path, where)
        k1, k2, k3, p1, p2 = _attr_floats(
            intr, ['radialDistortion1', 'radialDistortion2', 'radialDistortion3',
                   'tangentalDistortion1', 'tangentalDistortion2'], path, where)
        left, top, right, bottom = _attr_floats(fov, ['left', 'top', 'right', 'bottom'], path,
                                                where)
        R = np.diag([1.0, -1.0, -1.0]) @ M
        cams.append(SourceCamera(
            name=serial, K=np.array([[fu / 64, 0, cu / 64 - left], [0, fv / 64, cv / 64 - top],
                                     [0, 0, 1.0]]),
            dist=np.array([k1, k2, p1, p2, k3]) / 64, world2cam_R=R,
            world2cam_t=-R @ np.array([x, y, z]),
            size=(int(round(right - left + 1)), int(round(bottom - top + 1))), source=path,
            fmt='qca', unit=0.001))
    return cams


def _parse_xml(path: Path):
    try:
        return ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise _err(path, f'cannot parse XML ({exc})') from None


def read_matrix(path, root=None) -> list[SourceCamera]:
    """A 3x4 projection matrix (``camNN.txt`` or GrImage ``<camera>`` XML)."""
    path = Path(path)
    if root is not None:
        node = root if root.tag == 'camera' else root.find('.//camera')
        text = node.text if node is not None else ''
    else:
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise _err(path, f'cannot read ({exc})') from None
    try:
        numbers = [float(x) for x in (text or '').split()]
    except ValueError:
        raise _err(path, 'not a list of 12 numbers (a 3x4 projection matrix)') from None
    cam = from_projection_matrix(numbers, 1, 1, name=path.stem, source=path)
    return [SourceCamera(name=path.stem, K=cam.K, dist=np.zeros(5), world2cam_R=cam.world2cam_R,
                         world2cam_t=cam.world2cam_t, size=None, source=path, fmt='matrix')]


def _load_yaml_docs(path: Path) -> list:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise _err(path, f'cannot read ({exc})') from None
    try:
        return [d for d in yaml.safe_load_all(text) if d is not None]
    except yaml.YAMLError as exc:
        raise _err(path, f'not valid YAML ({str(exc).splitlines()[0]})') from None


def detect_format(path) -> str:
    """The format of a calibration file (one of :data:`FORMATS` but ``auto``), or ValueError."""
    path = Path(path)
    if not path.is_file():
        raise _err(path, 'no such file')
    name = path.name.lower()
    head = path.read_bytes()[:4096].decode('utf-8', errors='replace').lstrip()
    if name.endswith('.toml'):
        return 'toml'
    if name.endswith('.qca.txt') or name.endswith('.qca'):
        return 'qca'
    if head.startswith('<'):
        root = _parse_xml(path)
        if root.tag == 'opencv_storage':
            return 'opencv'
        if root.tag == 'calibration' or root.find('cameras/camera') is not None:
            return 'qca'
        if root.tag == 'camera' or root.find('.//camera') is not None:
            return 'matrix'
        raise _err(path, f'unknown XML calibration (root element <{root.tag}>)')
    if head.startswith('%YAML') or '!!opencv-matrix' in head:
        return 'opencv'
    if name.endswith(('.yaml', '.yml')):
        docs = _load_yaml_docs(path)
        first = docs[0] if docs else None
        if isinstance(first, dict):
            if 'transforms' in first:
                return 'tf'
            if 'camera_matrix' in first and 'image_width' in first:
                return 'ros'
            if 'cameras' in first:
                return 'rig'
        raise _err(path, 'unknown YAML calibration (expected a ROS ost.yaml, a TF message '
                         'from /tf_static, an OpenCV FileStorage or a rig file)')
    if name.endswith('.txt'):
        return 'matrix'
    raise _err(path, 'unknown calibration format (give --format)')


def read_calibrations(paths, fmt: str = 'auto') -> list[SourceCamera]:
    """Every camera of ``paths`` in order, in the files' own units and axes."""
    if fmt not in FORMATS:
        raise ValueError(f'--format must be one of {", ".join(FORMATS)}, got {fmt!r}')
    cameras: list[SourceCamera] = []
    ros: list[SourceCamera] = []
    tfs = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob('*/config.xml'))
            if not found:
                raise _err(p, 'a directory, but no */config.xml inside (give the files)')
            cameras += read_calibrations(found, fmt)
            continue
        kind = detect_format(p) if fmt == 'auto' else fmt
        if kind == 'opencv':
            cameras += read_opencv_storage(p)
        elif kind == 'toml':
            cameras += read_anipose_toml(p)
        elif kind == 'qca':
            cameras += read_qca(p)
        elif kind == 'matrix':
            root = _parse_xml(p) if p.read_bytes()[:64].lstrip().startswith(b'<') else None
            cameras += read_matrix(p, root)
        elif kind in ('ros', 'tf'):
            docs = _load_yaml_docs(p)
            if docs and isinstance(docs[0], dict) and 'transforms' in docs[0]:
                tfs.append((p, read_tf_message(p, docs)))
            elif docs and isinstance(docs[0], dict):
                cam = read_ros_camera_info(p, docs[0])
                ros.append(cam)
                cameras.append(cam)
            else:
                raise _err(p, 'empty YAML')
        elif kind == 'rig':
            for c in load_rig(p):
                cameras.append(SourceCamera(name=c.name, K=c.K, dist=c.dist,
                                            world2cam_R=c.world2cam_R,
                                            world2cam_t=c.world2cam_t,
                                            size=(c.width, c.height), source=p, fmt='rig',
                                            unit=1.0))
    if ros:
        if not tfs:
            raise _err(ros[0].source, 'a ROS camera calibration holds intrinsics only: give '
                                      'the extrinsics too, as a TF YAML (ros2 topic echo '
                                      '--once /tf_static > tf.yaml)')
        names = [c.name for c in ros]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise _err(ros[0].source, f'camera_name {dup[0]!r} appears in several files: each '
                                      'ost.yaml needs its own camera_name to find its TF frame')
        frames = {}
        for _tf_path, f in tfs:
            frames.update(f)
        _attach_tf(ros, frames, tfs[0][0])
    elif tfs:
        raise _err(tfs[0][0], 'a TF message gives extrinsics only: give the ROS ost.yaml '
                              'files too')
    if not cameras:
        raise ValueError('no calibration file given')
    return cameras


def image_size_near(path) -> tuple[tuple[int, int], Path] | None:
    """``((width, height), file)`` of the first video or image beside ``path``, or None."""
    folder = Path(path).parent
    files = sorted(p for p in folder.iterdir()
                   if p.suffix.lower() in VIDEO_SUFFIXES + IMAGE_SUFFIXES)
    for f in files:
        if f.suffix.lower() in VIDEO_SUFFIXES:
            cap = cv2.VideoCapture(str(f))
            try:
                w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
                h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            finally:
                cap.release()
        else:
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            w, h = (img.shape[1], img.shape[0]) if img is not None else (0, 0)
        if w > 0 and h > 0:
            return (w, h), f
    return None


def parse_size(text: str) -> tuple[int, int]:
    """``'644x486'`` -> ``(644, 486)``; ValueError otherwise."""
    try:
        w, h = (int(v) for v in str(text).lower().split('x'))
    except ValueError:
        raise ValueError(f'image size must be WIDTHxHEIGHT (e.g. 644x486), got {text!r}') from None
    if w <= 0 or h <= 0:
        raise ValueError(f'image size must be positive, got {text!r}')
    return w, h


# -- into the project's frame -----------------------------------------------------------------
def estimate_up(world2cam_Rs) -> np.ndarray:
    """Unit vector of the world's up in the calibration frame: minus the mean image y axis."""
    down = np.mean([np.asarray(R)[1] for R in world2cam_Rs], axis=0)
    n = np.linalg.norm(down)
    if n < 1e-6:
        raise ValueError('the cameras disagree on which way is up (their image y axes cancel '
                         'out): give --up')
    return -down / n


def nearest_axis(v) -> tuple[str, float]:
    """The signed axis name nearest to ``v`` and the angle to it (degrees)."""
    v = np.asarray(v, dtype=np.float64)
    k = int(np.argmax(np.abs(v)))
    name = ('+' if v[k] > 0 else '-') + 'xyz'[k]
    angle = float(np.degrees(np.arccos(np.clip(abs(v[k]) / np.linalg.norm(v), -1, 1))))
    return name, angle


def to_project_frame(cams: list[SourceCamera], units: str = 'auto', up: str = 'auto',
                     floor_height: float = 0.0, image_size=None) -> ImportResult:
    """Convert source cameras into the project's world frame (module docstring).

    Parameters
    ----------
    cams : list of SourceCamera
    units : {'auto', 'm', 'cm', 'mm'}
        The length unit of the files that do not define one.
    up : {'auto', '+z', '-z', '+y', '-y', '+x', '-x'}
        The calibration axis that points up.
    floor_height : float
        Height of the floor (m) along up after the rotation; subtracted.
    image_size : (int, int), optional
        ``(width, height)`` for cameras whose file gives none.

    Returns
    -------
    ImportResult
        Cameras named ``cam0..`` in order, and the notes of what was converted.
    """
    if units not in ('auto', *UNITS):
        raise ValueError(f'--units must be auto, m, cm or mm, got {units!r}')
    if up != 'auto' and up not in UP_ROTATIONS:
        raise ValueError(f'--up must be auto or one of {", ".join(UP_ROTATIONS)}, got {up!r}')
    if not np.isfinite(floor_height):
        raise ValueError(f'--floor-height must be finite, got {floor_height}')
    notes = []
    fmts = sorted({c.fmt for c in cams})
    notes.append(f'read {len(cams)} cameras ({", ".join(fmts)}) from '
                 f'{len({c.source for c in cams})} file(s)')
    # 1. units
    centres = [np.linalg.norm(-c.world2cam_R.T @ c.world2cam_t) for c in cams]
    scales = []
    guessed = None
    for c in cams:
        if c.unit is not None:
            scales.append(c.unit)
        elif units != 'auto':
            scales.append(UNITS[units])
        else:
            if guessed is None:
                free = [dd for cc, dd in zip(cams, centres, strict=True) if cc.unit is None]
                med = float(np.median(free))
                guessed = 0.001 if med > MM_GUESS_THRESHOLD else 1.0
                notes.append(f'units: millimetres (guessed: cameras a median {med:.4g} units '
                             'from the origin; give --units to override)'
                             if guessed == 0.001 else
                             f'units: metres (guessed: cameras a median {med:.4g} units from the '
                             'origin; give --units to override)')
            scales.append(guessed)
    defined = sorted({(c.fmt, c.unit) for c in cams if c.unit is not None})
    for fmt, unit in defined:
        notes.append(f'units: {fmt} files are in {"millimetres" if unit == 0.001 else "metres"}'
                     ' by definition')
    if units != 'auto' and any(c.unit is None for c in cams):
        notes.append(f'units: {units} (as given)')
    # 2. up
    if up == 'auto':
        est = estimate_up([c.world2cam_R for c in cams])
        up_axis, angle = nearest_axis(est)
        notes.append(f"up: {up_axis} of the calibration (the cameras' mean image up is "
                     f'{angle:.0f} degrees from it; give --up to override)')
        if angle > 30:
            notes.append(f"warning: the cameras' mean image up is {angle:.0f} degrees from "
                         f'every axis; {up_axis} may be wrong (check with rig-info)')
    else:
        up_axis = up
        notes.append(f'up: {up_axis} (as given)')
    A = UP_ROTATIONS[up_axis]
    if up_axis == '+z':
        notes.append('axes kept (z already up)')
    elif up_axis == '-z':
        notes.append('turned over: the calibration has +z down; rotated 180 degrees about x '
                     '(x kept, y and z negated; still right-handed)')
    else:
        notes.append(f'rotated {_UP_WORDS[up_axis]} to bring {up_axis} up')
    # 3. floor
    c_shift = np.array([0.0, 0.0, -float(floor_height)])
    if floor_height == 0.0:
        notes.append("floor: the calibration's own origin plane (its up coordinate = 0) is the "
                     'floor, z = 0 (give --floor-height to move it)')
    else:
        notes.append(f'floor: moved down by {floor_height:g} m to z = 0')
    out = []
    for k, (c, s) in enumerate(zip(cams, scales, strict=True)):
        size = c.size or image_size
        if size is None:
            near = image_size_near(c.source)
            if near is None:
                raise _err(c.source, f'camera {c.name!r}: no image size in the file and none '
                                     'given (--image-size WxH), and no video or image beside it')
            size, f = near
            notes.append(f'image size of {c.name}: {size[0]}x{size[1]} from {f}')
        R = c.world2cam_R @ A.T
        t = s * c.world2cam_t - R @ c_shift
        try:
            out.append(CameraModel(K=c.K, world2cam_R=R, world2cam_t=t, width=size[0],
                                   height=size[1], dist=c.dist, name=camera_name(k)))
        except CalibrationError as exc:
            raise _err(c.source, f'camera {c.name!r}: {exc}') from None
        notes.append(f'{camera_name(k)} <- {c.name} ({c.source})')
    below = [m.name for m in out if m.center_in_world[2] < 0]
    if below:
        notes.append(f'warning: {", ".join(below)} below the floor (z < 0): check --up and '
                     '--floor-height')
    return ImportResult(cameras=out, notes=notes, sources=[c.source for c in cams])


def import_rig(paths, out_path, fmt='auto', units='auto', up='auto', floor_height=0.0,
               image_size=None, force=False) -> ImportResult:
    """Read calibration files, convert them, write the rig file atomically."""
    out_path = Path(out_path)
    if out_path.exists() and not force:
        raise FileExistsError(f'{out_path} exists; pass --force to overwrite it')
    if out_path.suffix.lower() not in ('.yaml', '.yml'):
        raise ValueError(f'{out_path}: the rig file must end in .yaml')
    result = to_project_frame(read_calibrations(paths, fmt), units=units, up=up,
                              floor_height=floor_height, image_size=image_size)
    save_rig(out_path, result.cameras)
    return result


# -- rig-info ---------------------------------------------------------------------------------
def rig_report(cameras) -> dict:
    """What ``rig-info --json`` prints: the cameras and where they look together."""
    cams = []
    try:
        point, rms = convergence_point(cameras)
    except ValueError:
        point, rms = None, None
    for c in cameras:
        axis = c.world2cam_R[2]
        entry = {'name': c.name,
                 'position_m': [round(float(v), 4) for v in c.center_in_world],
                 'optical_axis': [round(float(v), 4) for v in axis],
                 'image_size': [c.width, c.height],
                 'pitch_deg': round(float(np.degrees(np.arcsin(np.clip(axis[2], -1, 1)))), 2),
                 'focal_px': round(float(c.K[0, 0]), 2)}
        if point is not None:
            v = point - c.center_in_world
            entry['distance_to_convergence_m'] = round(float(np.linalg.norm(v)), 4)
            entry['axis_miss_m'] = round(float(np.linalg.norm(v - (v @ axis) * axis)), 4)
            px, _ = c.project(point[None])
            entry['convergence_pixel'] = [round(float(x), 1) for x in px[0]]
        cams.append(entry)
    return {'cameras': cams,
            'convergence_point_m': None if point is None else [round(float(v), 4)
                                                                for v in point],
            'convergence_rms_m': None if rms is None else round(rms, 4)}


def format_rig_report(report: dict, path) -> str:
    lines = [f'rig: {path} ({len(report["cameras"])} cameras; world frame, m, z up)',
             f'  {"camera":<8} {"position (m)":<26} {"viewing direction":<26} '
             f'{"pitch":>7} {"image":>10}']
    for c in report['cameras']:
        pos = ' '.join(f'{v:+7.3f}' for v in c['position_m'])
        ax = ' '.join(f'{v:+7.3f}' for v in c['optical_axis'])
        size = f'{c["image_size"][0]}x{c["image_size"][1]}'
        lines.append(f'  {c["name"]:<8} {pos:<26} {ax:<26} {c["pitch_deg"]:>+6.1f}° {size:>10}')
    p = report['convergence_point_m']
    if p is None:
        lines.append('convergence: none (the optical axes are parallel or there is one camera)')
    else:
        lines.append(f'convergence point (m): {p[0]:+.3f} {p[1]:+.3f} {p[2]:+.3f} '
                     f'(the axes pass {report["convergence_rms_m"]:.3f} m from it, RMS)')
        for c in report['cameras']:
            lines.append(f'  {c["name"]}: {c["distance_to_convergence_m"]:.2f} m away, seen at '
                         f'pixel ({c["convergence_pixel"][0]:.0f}, '
                         f'{c["convergence_pixel"][1]:.0f})')
    below = [c['name'] for c in report['cameras'] if c['position_m'][2] < 0]
    if below:
        lines.append(f'warning: {", ".join(below)} below the floor (z < 0)')
    return '\n'.join(lines)


def load_rig_any(path) -> list[CameraModel]:
    """A rig file, or any calibration file :func:`read_calibrations` reads, converted with the
    defaults (for ``rig-info`` on a file not yet imported)."""
    path = Path(path)
    if path.suffix.lower() in ('.yaml', '.yml') and not path.is_dir():
        docs = _load_yaml_docs(path)
        if docs and isinstance(docs[0], dict) and 'cameras' in docs[0]:
            return rig_from_dict(docs[0], source=path)
    return to_project_frame(read_calibrations([path])).cameras


__all__ = ['FORMATS', 'ImportResult', 'SourceCamera', 'convergence_point', 'detect_format',
           'estimate_up', 'format_rig_report', 'image_size_near', 'import_rig', 'load_rig_any',
           'parse_size', 'read_anipose_toml', 'read_calibrations', 'read_matrix',
           'read_opencv_storage', 'read_qca', 'read_ros_camera_info', 'read_tf_message',
           'rig_report', 'to_project_frame']
