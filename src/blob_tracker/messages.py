"""The tracker's messages, built from and read into numpy: pure functions, no node or graph.

:mod:`blob_tracker.node` calls these once per input cloud; the tests drive them directly. What
each topic carries, and when it is published, is documented in :mod:`blob_tracker.node`. A
``stamp`` may be a ``builtin_interfaces/Time`` or integer nanoseconds
(:func:`occ_msgs_py.conversions.as_stamp`).

Reading
-------
:func:`cloud_to_points`
    An occupancy cloud (``/occupancy/points``) -> points (N, 3) m and weights (N,) in [0, 1].
:func:`cloud_to_occupancy`
    The same and the cloud's ``cameras`` field (how many fused cameras see each voxel), if any.
:func:`keypoints_from_message`
    A keypoints cloud -> (15, 3) m, NaN rows for keypoints absent from it.
:func:`diagnostics_values`
    The tracker's status (:data:`STATUS_NAME`) in a DiagnosticArray -> ``{key: value}``.

Building
--------
:func:`keypoints_message`
    sensor_msgs/PointCloud2: ``x, y, z`` (float32, m) and ``keypoint`` (uint8 index into
    :data:`occ_msgs_py.topics.KEYPOINT_NAMES`); width 0 without a pose.
:func:`joint_state_message`
    sensor_msgs/JointState: the six root joints and the model's joint angles
    (:func:`blob_tracker.joint_state.pose_to_joint_state`); empty name and position without a
    pose.
:func:`markers_message`
    visualization_msgs/MarkerArray: ``bones`` (LINE_LIST), ``joints`` (SPHERE_LIST), one
    ``blobs`` SPHERE per blob sized by :func:`ellipsoid_axes`; optionally a DELETEALL first.
:func:`diagnostics_message`
    diagnostic_msgs/DiagnosticArray: one status :data:`STATUS_NAME` with the state, fit
    quality, stage timings and the node's counters.
:func:`model_yaml`
    The std_msgs/String payload of ``/skeleton/model``: the model as skeleton_ik YAML.
"""

from __future__ import annotations

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from sensor_msgs.msg import JointState, PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from blob_tracker.joint_state import pose_to_joint_state
from occ_msgs_py import topics
from occ_msgs_py.cdr import CdrWriter
from occ_msgs_py.conversions import (
    array_to_pointcloud2,
    as_stamp,
    pointcloud2_to_array,
    stamp_to_ns,
)
from skeleton_ik.rotations import quaternion_from_matrix

#: ``name`` of the tracker's DiagnosticStatus.
STATUS_NAME = 'blob_tracker: tracking'
#: Marker colours, RGB(A) in [0, 1]: blob ``i`` takes ``BLOB_COLOURS[i % 8]``.
BONE_RGBA = (0.95, 0.95, 0.95, 1.0)
JOINT_RGBA = (1.0, 0.85, 0.1, 1.0)
BLOB_ALPHA = 0.45
BLOB_COLOURS = np.array([
    (0.90, 0.30, 0.30), (0.30, 0.70, 0.30), (0.30, 0.45, 0.90), (0.90, 0.75, 0.20),
    (0.70, 0.35, 0.85), (0.25, 0.80, 0.80), (0.95, 0.55, 0.20), (0.60, 0.60, 0.60),
])


# -- reading --------------------------------------------------------------------------------------
def cloud_to_points(msg: PointCloud2, min_probability: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) float64 m and weights (N,) float64 in [0, 1] from an occupancy cloud.

    Raises ``ValueError`` for a cloud without x, y, z or with a probability outside [0, 1] or
    non-finite coordinates; points below ``min_probability`` are dropped.
    """
    points, weights, _views = cloud_to_occupancy(msg, min_probability)
    return points, weights


def cloud_to_occupancy(msg: PointCloud2, min_probability: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`cloud_to_points` and the cloud's ``cameras`` field: (N,) int64, how many fused
    cameras see each voxel, or None when the cloud has no such field (another publisher).

    Raises ``ValueError`` as :func:`cloud_to_points`, and for a ``cameras`` field that is not
    an unsigned integer.
    """
    cloud = pointcloud2_to_array(msg)
    names = cloud.dtype.names or ()
    for axis in 'xyz':
        if axis not in names:
            raise ValueError(f'input cloud has no "{axis}" field (fields: {names})')
    points = np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1).astype(np.float64)
    if 'probability' in names:
        weights = np.asarray(cloud['probability'], dtype=np.float64)
        if weights.size and not (np.all(np.isfinite(weights)) and weights.min() >= 0.0
                                 and weights.max() <= 1.0):
            raise ValueError('input cloud: "probability" values must lie in [0, 1]')
    else:
        weights = np.ones(points.shape[0])
    if points.size and not np.all(np.isfinite(points)):
        raise ValueError('input cloud: x, y, z must be finite')
    views = None
    if 'cameras' in names:
        if cloud.dtype['cameras'].kind != 'u':
            raise ValueError(f'input cloud: "cameras" must be an unsigned integer field, got '
                             f'{cloud.dtype["cameras"]}')
        views = np.asarray(cloud['cameras'], dtype=np.int64)
    if min_probability > 0.0:
        keep = weights >= min_probability
        points, weights = points[keep], weights[keep]
        views = None if views is None else views[keep]
    return points, weights, views


def keypoints_from_message(msg: PointCloud2) -> np.ndarray:
    """(15, 3) float64 m from a keypoints cloud, NaN rows for keypoints absent from it."""
    cloud = pointcloud2_to_array(msg)
    out = np.full((len(topics.KEYPOINT_NAMES), 3), np.nan)
    if cloud.shape[0] == 0:
        return out
    index = np.asarray(cloud['keypoint'], dtype=np.int64)
    if index.min() < 0 or index.max() >= out.shape[0]:
        raise ValueError(f'keypoint index out of range 0..{out.shape[0] - 1}')
    out[index] = np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1)
    return out


def diagnostics_values(msg: DiagnosticArray) -> dict[str, str]:
    """``{key: value}`` of the tracker's status in a DiagnosticArray (empty if absent)."""
    for status in msg.status:
        if status.name == STATUS_NAME:
            return {kv.key: kv.value for kv in status.values}
    return {}


# -- building -------------------------------------------------------------------------------------
def keypoints_message(keypoints, stamp, frame_id: str) -> PointCloud2:
    """The keypoints cloud; ``keypoints`` (15, 3) m, or None for an empty cloud."""
    n = len(topics.KEYPOINT_NAMES)
    if keypoints is None:
        xyz = np.zeros((0, 3), dtype=np.float32)
    else:
        xyz = np.asarray(keypoints, dtype=np.float64)
        if xyz.shape != (n, 3):
            raise ValueError(f'keypoints must have shape ({n}, 3), got {xyz.shape}')
    index = np.arange(xyz.shape[0], dtype=np.uint8)
    return array_to_pointcloud2(xyz, stamp=stamp, frame_id=frame_id, keypoint=index)


def joint_state_message(pose, model, stamp, frame_id: str) -> JointState:
    """JointState of ``pose`` (names/positions from :func:`pose_to_joint_state`); empty when
    ``pose`` is None."""
    msg = JointState()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    if pose is not None:
        names, positions = pose_to_joint_state(pose, model)
        msg.name = list(names)
        msg.position = [float(p) for p in positions]
    return msg


def ellipsoid_axes(cov, sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Marker scale and orientation of a Gaussian blob.

    Parameters
    ----------
    cov : array-like, shape (3, 3)
        Covariance in the world frame, m^2 (``R diag(s^2) R^T``, eq. 18 with its transpose).
    sigma : float
        Semi-axes in standard deviations.

    Returns
    -------
    scale : ndarray, shape (3,)
        Full axis lengths (diameters) ``2 sigma sqrt(lambda_k)``, m, along the eigenvectors.
    quaternion_xyzw : ndarray, shape (4,)
        Rotation whose columns are the eigenvectors (right-handed), ROS order x, y, z, w.
    """
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (3, 3):
        raise ValueError(f'blob covariance must be a finite (3, 3) array, got {cov.shape}')
    scales, quats = ellipsoids_axes(cov[None], sigma)
    return scales[0], quats[0]


def ellipsoids_axes(covs, sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ellipsoid_axes` of many blobs at once, covariances (N, 3, 3) -> scales (N, 3) and
    quaternions (N, 4, x y z w): one batched eigendecomposition for all of a frame's blobs."""
    covs = np.asarray(covs, dtype=np.float64)
    if covs.ndim != 3 or covs.shape[1:] != (3, 3) or not np.all(np.isfinite(covs)):
        raise ValueError(f'blob covariance must be a finite (3, 3) array, got {covs.shape[1:]}')
    eigvals, eigvecs = np.linalg.eigh(0.5 * (covs + covs.transpose(0, 2, 1)))
    eigvecs[np.linalg.det(eigvecs) < 0, :, 2] *= -1.0     # right-handed
    scales = 2.0 * sigma * np.sqrt(np.maximum(eigvals, 0.0))
    # the eigenvectors are orthonormal to rounding: Shepperd's quaternion of them, as scipy's
    # Rotation.from_matrix gives it (w >= 0 here), in 1.4 us against its 102 us per blob
    quats = np.array([quaternion_from_matrix(v) for v in eigvecs]).reshape(-1, 4)[:, [1, 2, 3, 0]]
    return scales, quats


def _marker_specs(result, clear: bool, sigma: float, bone_width: float,
                  joint_diameter: float) -> list[tuple]:
    """What :func:`markers_message` and :func:`markers_cdr` carry, marker by marker: ``(ns,
    id, type, action, position (3,), orientation xyzw (4,), scale (3,), rgba (4,), points (K, 3)
    or None, text)``."""
    origin, identity = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    specs = []
    if clear:
        specs.append(('', 0, 0, Marker.DELETEALL, origin, identity, (0.0, 0.0, 0.0),
                      (0.0, 0.0, 0.0, 0.0), None, ''))
    if result is None or result.pose is None:
        return specs
    if result.bones:
        ends = np.asarray([p for bone in result.bones for p in bone], dtype=np.float64)
        specs.append(('bones', 0, Marker.LINE_LIST, Marker.ADD, origin, identity,
                      (float(bone_width), 0.0, 0.0), BONE_RGBA, ends.reshape(-1, 3), ''))
    if result.joint_positions is not None:
        d = float(joint_diameter)
        specs.append(('joints', 0, Marker.SPHERE_LIST, Marker.ADD, origin, identity, (d, d, d),
                      JOINT_RGBA, np.asarray(result.joint_positions, dtype=np.float64)
                      .reshape(-1, 3), ''))
    blobs = list(result.blobs or ())
    if blobs:
        scales, quats = ellipsoids_axes([blob.cov for blob in blobs], sigma)
    for i, blob in enumerate(blobs):
        scale, q = scales[i], quats[i]
        r, g, b = BLOB_COLOURS[i % len(BLOB_COLOURS)]
        specs.append(('blobs', i, Marker.SPHERE, Marker.ADD,
                      tuple(float(v) for v in blob.mean), tuple(float(v) for v in q),
                      tuple(max(float(v), 1e-4) for v in scale),
                      (float(r), float(g), float(b), BLOB_ALPHA), None, str(blob.name)))
    return specs


def markers_message(result, stamp, frame_id: str, clear: bool, sigma: float = 2.0,
                    bone_width: float = 0.02, joint_diameter: float = 0.04) -> MarkerArray:
    """MarkerArray of a TrackResult; ``clear`` puts a DELETEALL first. With no pose only the
    DELETEALL (if ``clear``) is in the array. Ids are stable from frame to frame (``bones`` 0,
    ``joints`` 0, ``blobs`` i), so viewers update in place. :func:`markers_cdr` writes the
    same message's bytes directly (what the node publishes)."""
    stamp = as_stamp(stamp)
    out = MarkerArray()
    for (ns, mid, mtype, action, position, orientation, scale, rgba, points,
         text) in _marker_specs(result, clear, sigma, bone_width, joint_diameter):
        m = Marker()
        m.header.stamp = stamp
        m.header.frame_id = frame_id
        m.ns, m.id, m.type, m.action = ns, int(mid), mtype, action
        m.pose.position.x, m.pose.position.y, m.pose.position.z = position
        (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
         m.pose.orientation.w) = orientation
        m.scale.x, m.scale.y, m.scale.z = scale
        m.color.r, m.color.g, m.color.b, m.color.a = rgba
        m.frame_locked = False
        if points is not None:
            m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points]
        m.text = text
        out.markers.append(m)
    return out


def markers_cdr(result, stamp, frame_id: str, clear: bool, sigma: float = 2.0,
                bone_width: float = 0.02, joint_diameter: float = 0.04) -> bytes:
    """The CDR bytes of :func:`markers_message` (same arguments), written directly
    (:class:`occ_msgs_py.cdr.CdrWriter`) for ``Publisher.publish(bytes)``: building and
    serialising the message objects of a 22-marker array cost about 1 ms a frame on the 2-core
    machine. Every field of the Jazzy ``visualization_msgs/Marker`` is written, in order."""
    stamp_ns = stamp_to_ns(as_stamp(stamp))
    specs = _marker_specs(result, clear, sigma, bone_width, joint_diameter)
    w = CdrWriter()
    w.u32(len(specs))
    for (ns, mid, mtype, action, position, orientation, scale, rgba, points, text) in specs:
        w.stamp(stamp_ns)                       # header
        w.string(frame_id)
        w.string(ns)
        w.i32s(int(mid), int(mtype), int(action))
        w.f64s(*position, *orientation, *scale)  # pose, scale
        w.f32s(*rgba)                           # color
        w.i32s(0, 0)                            # lifetime (sec, nanosec): forever
        w.boolean(False)                        # frame_locked
        pts = np.zeros((0, 3)) if points is None else points
        w.u32(len(pts))                         # points
        if len(pts):
            w.align(8)
            w.raw(np.ascontiguousarray(pts, dtype='<f8').tobytes())
        w.u32(0)                                # colors
        w.string('')                            # texture_resource
        w.stamp(0)                              # texture (CompressedImage): header,
        w.string('')
        w.string('')                            # format,
        w.u32(0)                                # data
        w.u32(0)                                # uv_coordinates
        w.string(text)
        w.string('')                            # mesh_resource
        w.string('')                            # mesh_file: filename,
        w.u32(0)                                # data
        w.boolean(False)                        # mesh_use_embedded_materials
    return w.getvalue()


def diagnostics_message(result, stamp, counters: dict, error: str = '',
                        refused: str = '') -> DiagnosticArray:
    """DiagnosticArray with the tracker's state, fit quality and timings.

    Level OK when tracking, WARN otherwise, ERROR with ``error`` (state ``error``), WARN with
    ``refused`` (state ``refused``: a grid not tracked, the reason in the message); values
    ``state``, ``fit_quality``, ``reinitialised``, ``<stage>_ms`` per entry of
    ``result.timings_ms``, then ``counters`` (floats with 3 decimals).
    """
    msg = DiagnosticArray()
    msg.header.stamp = as_stamp(stamp)
    status = DiagnosticStatus(name=STATUS_NAME, hardware_id='blob_tracker')
    values = []
    if error:
        status.level = DiagnosticStatus.ERROR
        status.message = f'tracker error: {error}'
        values.append(('state', 'error'))
    elif refused:
        status.level = DiagnosticStatus.WARN
        status.message = f'grid refused: {refused}'
        values.append(('state', 'refused'))
    else:
        state = result.state
        status.level = DiagnosticStatus.OK if state == 'tracking' else DiagnosticStatus.WARN
        status.message = state
        values += [('state', state), ('fit_quality', f'{float(result.fit_quality):.4f}'),
                   ('reinitialised', str(bool(result.reinitialised)).lower())]
        for stage, ms in sorted((result.timings_ms or {}).items()):
            values.append((f'{stage}_ms', f'{float(ms):.3f}'))
    for key, value in counters.items():
        values.append((key, f'{value:.3f}' if isinstance(value, float) else str(value)))
    status.values = [KeyValue(key=k, value=v) for k, v in values]
    msg.status = [status]
    return msg


def model_yaml(model) -> str:
    """The skeleton model as skeleton_ik YAML (``model.to_dict()``, keys in model order)."""
    return yaml.safe_dump(model.to_dict(), sort_keys=False, default_flow_style=None)
