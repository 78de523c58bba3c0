"""Conversions between numpy arrays and ROS 2 messages (Image, CameraInfo, PointCloud2, Time).

Decoding is zero-copy where the message allows it: ``np.ndarray(buffer=msg.data, ...)`` views the
message's bytes (as ``sensor_msgs_py.point_cloud2`` does). Encoding assigns an ``array.array``
built with ``frombytes`` to ``msg.data``, which rclpy stores without the per-element check of the
constructor path (about 100x faster, ros2/common_interfaces#176).

Errors are ``ValueError`` naming what is wrong: an unknown encoding, a data size that does not
match ``height * step``, a ``step`` too small for the row, a projection matrix that is not finite.
"""

from __future__ import annotations

import array

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField

from occ_msgs_py.camera import CalibrationError, CameraModel
from occ_msgs_py.topics import WORLD_FRAME

# encoding -> (channels, numpy dtype)
IMAGE_ENCODINGS = {
    'rgb8': (3, np.uint8),
    'bgr8': (3, np.uint8),
    'mono8': (1, np.uint8),
    'mono16': (1, np.uint16),
    '32FC1': (1, np.float32),
    # packed 4:2:2 YUV, two bytes a pixel: 'yuv422' is UYVY, 'yuv422_yuy2' is YUYV (YUY2)
    'yuv422': (2, np.uint8),
    'uyvy': (2, np.uint8),
    'yuv422_yuy2': (2, np.uint8),
    'yuyv': (2, np.uint8),
    # raw colour-filter mosaics of camera drivers, demosaiced by image_to_rgb
    'bayer_rggb8': (1, np.uint8),
    'bayer_bggr8': (1, np.uint8),
    'bayer_gbrg8': (1, np.uint8),
    'bayer_grbg8': (1, np.uint8),
}
#: Encodings :func:`image_to_rgb` turns into RGB (what the fusion node accepts).
RGB_ENCODINGS = ('rgb8', 'bgr8', 'mono8', 'yuv422', 'uyvy', 'yuv422_yuy2', 'yuyv',
                 'bayer_rggb8', 'bayer_bggr8', 'bayer_gbrg8', 'bayer_grbg8')
#: OpenCV's conversion to RGB of each packed or mosaic encoding. OpenCV names a Bayer pattern by
#: its second row's last two pixels, so ROS's ``bayer_rggb8`` is OpenCV's ``BayerBG``
#: (cv_bridge makes the same pairing).
_CV_TO_RGB = {
    'yuv422': 'COLOR_YUV2RGB_UYVY', 'uyvy': 'COLOR_YUV2RGB_UYVY',
    'yuv422_yuy2': 'COLOR_YUV2RGB_YUY2', 'yuyv': 'COLOR_YUV2RGB_YUY2',
    'bayer_rggb8': 'COLOR_BayerBG2RGB', 'bayer_bggr8': 'COLOR_BayerRG2RGB',
    'bayer_gbrg8': 'COLOR_BayerGR2RGB', 'bayer_grbg8': 'COLOR_BayerGB2RGB',
}


# -- time -----------------------------------------------------------------------------------------
def stamp_to_ns(stamp) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    ns = int(ns)
    if ns < 0:
        raise ValueError(f'stamp must be >= 0 ns, got {ns}')
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _bytes_to_array(buf) -> array.array:
    """The bytes of a C-contiguous array (any shape, empty ones too: memoryview.cast refuses
    a zero in the shape) as the ``uint8[]`` field type rclpy takes without a copy per item."""
    out = array.array('B')
    out.frombytes(np.ascontiguousarray(buf).reshape(-1).view(np.uint8))
    return out


def as_stamp(stamp) -> Time:
    """A header stamp from ``None`` (zero), a ``builtin_interfaces/Time`` (as is) or integer
    nanoseconds (:func:`ns_to_stamp`)."""
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return stamp
    return ns_to_stamp(stamp)


# -- Image ----------------------------------------------------------------------------------------
def image_to_numpy(msg: Image) -> np.ndarray:
    """View an Image's pixels as an array, shape (H, W, C) or (H, W) for one channel.

    The channel order is the message's (``bgr8`` stays BGR); see :func:`image_to_rgb`. Row
    padding (``step`` larger than ``width * bytes per pixel``) is dropped by a strided view.
    """
    enc = msg.encoding
    if enc not in IMAGE_ENCODINGS:
        raise ValueError(f'unsupported image encoding "{enc}" (supported: '
                         f'{", ".join(IMAGE_ENCODINGS)})')
    channels, dtype = IMAGE_ENCODINGS[enc]
    dtype = np.dtype(dtype)
    if msg.is_bigendian and dtype.itemsize > 1:
        dtype = dtype.newbyteorder('>')
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = w * channels * dtype.itemsize
    if step < row_bytes:
        raise ValueError(f'image step {step} is smaller than width*bytes per pixel = {row_bytes} '
                         f'({w}x{h} {enc})')
    size = len(msg.data)
    if size != h * step:
        raise ValueError(f'image data has {size} bytes, expected height*step = {h}*{step} = '
                         f'{h * step} ({w}x{h} {enc})')
    if h == 0 or w == 0:
        return np.zeros((h, w, channels) if channels > 1 else (h, w), dtype=dtype)
    shape = (h, w, channels) if channels > 1 else (h, w)
    strides = ((step, channels * dtype.itemsize, dtype.itemsize) if channels > 1
               else (step, dtype.itemsize))
    return np.ndarray(shape=shape, dtype=dtype, buffer=msg.data, strides=strides)


def image_to_rgb(msg: Image) -> np.ndarray:
    """Pixels as (H, W, 3) uint8 RGB from any of :data:`RGB_ENCODINGS`.

    ``rgb8`` is a view of the message; ``bgr8`` a reversed view; ``mono8`` is repeated; packed
    YUV 4:2:2 (``yuv422`` = UYVY, ``yuv422_yuy2`` = YUYV) is converted and ``bayer_*8``
    demosaiced with OpenCV (bilinear). Other encodings raise ``ValueError`` naming them.
    """
    enc = msg.encoding
    if enc not in RGB_ENCODINGS:
        raise ValueError(f'cannot convert encoding "{enc}" to rgb8 (accepted: '
                         f'{", ".join(RGB_ENCODINGS)})')
    a = image_to_numpy(msg)
    if enc == 'rgb8':
        return a
    if enc == 'bgr8':
        return a[..., ::-1]
    if enc == 'mono8':
        return np.repeat(a[..., None], 3, axis=2)
    import cv2

    if a.size == 0:
        return np.zeros((a.shape[0], a.shape[1], 3), np.uint8)
    if a.shape[1] % 2 and enc in ('yuv422', 'uyvy', 'yuv422_yuy2', 'yuyv'):
        raise ValueError(f'{enc} images need an even width, got {a.shape[1]}')
    return cv2.cvtColor(np.ascontiguousarray(a), getattr(cv2, _CV_TO_RGB[enc]))


def compressed_to_rgb(msg) -> np.ndarray:
    """Pixels as (H, W, 3) uint8 RGB of a sensor_msgs/CompressedImage (``jpeg`` or ``png``, as
    image_transport's ``compressed`` plugin publishes them); ``ValueError`` when it does not
    decode."""
    import cv2

    fmt = str(msg.format).lower()
    if fmt and not any(k in fmt for k in ('jpeg', 'jpg', 'png')):
        raise ValueError(f'compressed image format "{msg.format}" is not jpeg or png')
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise ValueError(f'compressed image ({msg.format or "no format"}, {data.size} bytes) '
                         'does not decode')
    return bgr[..., ::-1]


def message_to_rgb(msg) -> np.ndarray:
    """RGB pixels of an Image (:func:`image_to_rgb`) or a CompressedImage
    (:func:`compressed_to_rgb`)."""
    if isinstance(msg, CompressedImage):
        return compressed_to_rgb(msg)
    return image_to_rgb(msg)


def numpy_to_image(image, encoding: str, stamp=None, frame_id: str = '') -> Image:
    """Build an Image from an array, shape (H, W, C) or (H, W), matching ``encoding``."""
    if encoding not in IMAGE_ENCODINGS:
        raise ValueError(f'unsupported image encoding "{encoding}"')
    channels, dtype = IMAGE_ENCODINGS[encoding]
    a = np.asarray(image)
    if a.dtype != np.dtype(dtype):
        raise ValueError(f'encoding {encoding} needs dtype {np.dtype(dtype)}, got {a.dtype}')
    expected_ndim = 3 if channels > 1 else 2
    if a.ndim == 3 and channels == 1 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != expected_ndim or (channels > 1 and a.shape[2] != channels):
        want = f'(H, W, {channels})' if channels > 1 else '(H, W)'
        raise ValueError(f'encoding {encoding} needs shape {want}, got {a.shape}')
    a = np.ascontiguousarray(a)
    msg = Image()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(a.shape[0]), int(a.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(a.shape[1] * channels * a.dtype.itemsize)
    msg.data = _bytes_to_array(a)
    return msg


# -- CameraInfo -----------------------------------------------------------------------------------
def model_to_camera_info(model: CameraModel, stamp=None) -> CameraInfo:
    """CameraInfo whose ``P`` is the world-to-pixel matrix ``K [R | t]`` (see topics.py)."""
    msg = CameraInfo()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = WORLD_FRAME
    msg.width, msg.height = model.width, model.height
    msg.distortion_model = 'plumb_bob'
    msg.d = array.array('d', model.dist.tolist())
    msg.k = model.K.reshape(-1).astype(np.float64)
    msg.r = np.eye(3).reshape(-1)
    msg.p = model.projection_matrix.reshape(-1).astype(np.float64)
    return msg


def camera_info_to_model(msg: CameraInfo, name: str = '') -> CameraModel:
    """Recover the camera model from a CameraInfo that carries extrinsics in ``P``.

    ``[R | t] = K^-1 P``; ``R`` is re-orthonormalised (SVD) to absorb float rounding.
    Raises :class:`occ_msgs_py.camera.CalibrationError` for a message that cannot describe a
    camera (zero K, a P that is not a projection, unsupported distortion model).
    """
    where = name or 'camera_info'
    K = _intrinsics(msg, where)
    P = np.asarray(msg.p, dtype=np.float64).reshape(3, 4)
    if not np.all(np.isfinite(P)):
        raise CalibrationError(f'{where}: K or P contains NaN or infinity')
    Rt = np.linalg.solve(K, P)
    U, _, Vt = np.linalg.svd(Rt[:, :3])
    R = U @ Vt
    if not np.allclose(R, Rt[:, :3], atol=1e-5):
        raise CalibrationError(f'{where}: K^-1 P is not [R | t] with a rotation R')
    return CameraModel(K=K, world2cam_R=R, world2cam_t=Rt[:, 3], width=msg.width,
                       height=msg.height, dist=list(msg.d), name=name)


def _intrinsics(msg: CameraInfo, where: str) -> np.ndarray:
    """``K`` of a CameraInfo, checked with its distortion model (CalibrationError)."""
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise CalibrationError(f'{where}: K or P contains NaN or infinity')
    if abs(np.linalg.det(K)) < 1e-12:
        raise CalibrationError(f'{where}: K is singular (is the camera_info filled in?)')
    model = msg.distortion_model or 'plumb_bob'
    if model not in ('plumb_bob', 'rational_polynomial') or len(msg.d) not in (0, 4, 5):
        raise CalibrationError(f'{where}: unsupported distortion model "{model}" with '
                               f'{len(msg.d)} coefficients (need plumb_bob, 5)')
    return K


def driver_camera_info_to_model(msg: CameraInfo, t_world, R_world, name: str = '') -> CameraModel:
    """A camera driver's CameraInfo (``K``, ``D`` of the raw image in its optical frame
    ``header.frame_id``) and that frame's pose in ``world`` (``x_world = R_world x_cam +
    t_world``, e.g. from ``/tf_static``): the camera model. ``P`` is not read (a driver's is
    ``K'[I|0]`` of the rectified image). CalibrationError as :func:`camera_info_to_model`."""
    where = name or 'camera_info'
    K = _intrinsics(msg, where)
    R = np.asarray(R_world, dtype=np.float64)
    t = np.asarray(t_world, dtype=np.float64)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R))
                                                     and np.all(np.isfinite(t))):
        raise CalibrationError(f'{where}: the pose of {msg.header.frame_id!r} in world is not a '
                               'finite (3,) translation and (3, 3) rotation')
    return CameraModel(K=K, world2cam_R=R.T, world2cam_t=-R.T @ t, width=msg.width,
                       height=msg.height, dist=list(msg.d), name=name)


# -- PointCloud2 ----------------------------------------------------------------------------------
_POINTFIELD_DTYPES = {
    PointField.INT8: np.int8, PointField.UINT8: np.uint8, PointField.INT16: np.int16,
    PointField.UINT16: np.uint16, PointField.INT32: np.int32, PointField.UINT32: np.uint32,
    PointField.FLOAT32: np.float32, PointField.FLOAT64: np.float64,
}
_DTYPE_TO_POINTFIELD = {np.dtype(v): k for k, v in _POINTFIELD_DTYPES.items()}


def array_to_pointcloud2(points=None, stamp=None, frame_id: str = WORLD_FRAME,
                         **fields) -> PointCloud2:
    """An unordered PointCloud2 (height 1) from (N, 3) points and extra per-point fields.

    ``points`` become float32 fields ``x, y, z``; each keyword is a field of shape (N,) whose
    dtype is kept as given. ``points=None`` builds a cloud of the keyword fields only.
    """
    columns = []
    if points is not None:
        p = np.asarray(points)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f'points must have shape (N, 3), got {p.shape}')
        p = p.astype(np.float32, copy=False)
        columns += [('x', p[:, 0]), ('y', p[:, 1]), ('z', p[:, 2])]
    for name, values in fields.items():
        columns.append((name, np.asarray(values)))
    if not columns:
        raise ValueError('a point cloud needs points or at least one field')
    n = columns[0][1].shape[0]
    for name, v in columns:
        if v.ndim != 1 or v.shape[0] != n:
            raise ValueError(f'field "{name}" must have shape ({n},), got {v.shape}')
        if v.dtype not in _DTYPE_TO_POINTFIELD:
            raise ValueError(f'field "{name}" has unsupported dtype {v.dtype}')
    dtype = np.dtype([(name, v.dtype) for name, v in columns])
    cloud = np.empty(n, dtype=dtype)
    for name, v in columns:
        cloud[name] = v
    msg = PointCloud2()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height, msg.width = 1, n
    msg.fields = [PointField(name=name, offset=dtype.fields[name][1],
                             datatype=_DTYPE_TO_POINTFIELD[v.dtype], count=1)
                  for name, v in columns]
    msg.is_bigendian = False
    msg.point_step = dtype.itemsize
    msg.row_step = dtype.itemsize * n
    msg.is_dense = True
    msg.data = _bytes_to_array(cloud)
    return msg


def pointcloud2_to_array(msg: PointCloud2) -> np.ndarray:
    """The cloud as a structured array of shape (height * width,), a view of ``msg.data``."""
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in _POINTFIELD_DTYPES:
            raise ValueError(f'PointCloud2 field "{f.name}" has unknown datatype {f.datatype}')
        dt = np.dtype(_POINTFIELD_DTYPES[f.datatype])
        if msg.is_bigendian:
            dt = dt.newbyteorder('>')
        names.append(f.name)
        formats.append(dt if f.count <= 1 else (dt, (f.count,)))
        offsets.append(f.offset)
    dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                      'itemsize': msg.point_step})
    n = int(msg.height) * int(msg.width)
    if msg.row_step != msg.point_step * msg.width:
        raise ValueError(f'PointCloud2 row_step {msg.row_step} != point_step*width '
                         f'{msg.point_step * msg.width} (padded rows are not supported)')
    if len(msg.data) != n * msg.point_step:
        raise ValueError(f'PointCloud2 data has {len(msg.data)} bytes, expected '
                         f'height*width*point_step = {n * msg.point_step}')
    if n == 0:
        return np.zeros(0, dtype=dtype)
    return np.ndarray(shape=(n,), dtype=dtype, buffer=msg.data)


def pointcloud2_xyz(msg: PointCloud2) -> np.ndarray:
    """The x, y, z fields as an (N, 3) float64 array (a copy)."""
    a = pointcloud2_to_array(msg)
    for axis in 'xyz':
        if axis not in a.dtype.names:
            raise ValueError(f'PointCloud2 has no "{axis}" field (fields: {a.dtype.names})')
    return np.stack([a['x'], a['y'], a['z']], axis=1).astype(np.float64)
