"""Live ``/tf`` and ``/tf_static`` (tf2_msgs/TFMessage) for the nodes, when tf2_msgs imports.

There is no tf2_msgs wheel on the package index; ``make install`` builds the package from the
ROS wheels' own interface generators (``tools/build-tf2-msgs``), and a ROS 2 installation has
it anyway. Where it is missing, :data:`TFMessage` is None and the nodes say once that they
publish no transforms; ``output.mcap`` gets its ``/tf`` either way
(:mod:`occ_tools.pipeline.tf`, through rosbags' type store).

QoS as tf2's broadcasters: ``/tf`` reliable, volatile, depth 100; ``/tf_static`` reliable,
transient local, depth 1 (a viewer started later still gets the cameras).

- :func:`camera_transforms`: every camera's optical frame (``camN_optical``: x right, y down,
  z forward, REP 103) in ``world``, from its calibration (the fusion node, once).
- :func:`transforms_message`: ``(parent, child, t, R)`` tuples -> one TFMessage, every
  transform with one stamp; :func:`tf_message_cdr` its CDR bytes, written directly (the
  tracker publishes those, per posed frame: the links of the subject's URDF).
- :class:`StaticTransforms`: what ``/tf_static`` says, and the pose of one frame in another
  through it (the fusion node: a driver's camera, whose camera_info is in its optical frame,
  placed in ``world`` by the rig's static transforms).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from occ_msgs_py import topics
from occ_msgs_py.cdr import CdrWriter
from occ_msgs_py.conversions import as_stamp

try:
    from tf2_msgs.msg import TFMessage
except ImportError:          # no tf2_msgs here: the nodes publish no transforms
    TFMessage = None

TF_TOPIC = '/tf'
TF_STATIC_TOPIC = '/tf_static'
#: Why the nodes cannot publish transforms here ('' when they can).
UNAVAILABLE = '' if TFMessage is not None else (
    'tf2_msgs is not importable (make install builds it: tools/build-tf2-msgs .venv .venv; a '
    'ROS 2 installation has it)')


def tf_qos():
    """``/tf``: reliable, volatile, keep last 100 (tf2's TransformBroadcaster)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def tf_static_qos():
    """``/tf_static``: reliable, transient local, keep last 1 (tf2's static broadcaster)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def camera_transforms(cameras: dict) -> list:
    """``(world, camN_optical, t, R)`` of each camera, ``cameras`` mapping index to model
    (:class:`occ_msgs_py.camera.CameraModel`): its centre and its axes in the world."""
    out = []
    for i, cam in sorted(cameras.items()):
        out.append((topics.WORLD_FRAME, topics.optical_frame(i), cam.center_in_world,
                    cam.world2cam_R.T))                       # camera axes in the world
    return out


def _checked(transforms) -> tuple[np.ndarray, np.ndarray]:
    """Translations (N, 3) and quaternions (N, 4, x y z w: ROS order) of ``(parent, child, t,
    R)`` tuples; ValueError for a non-finite translation or a rotation that is not one."""
    if not transforms:
        return np.zeros((0, 3)), np.zeros((0, 4))
    R = np.array([np.asarray(r, dtype=float) for _p, _c, _t, r in transforms])
    t = np.array([np.asarray(v, dtype=float) for _p, _c, v, _r in transforms])
    if R.shape[1:] != (3, 3) or t.shape[1:] != (3,):
        raise ValueError(f'transforms need (3,) translations and (3, 3) rotations, got '
                         f'{t.shape[1:]} and {R.shape[1:]}')
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(R))):
        raise ValueError('transforms must be finite')
    if np.max(np.abs(R @ R.transpose(0, 2, 1) - np.eye(3))) > 1e-6:
        raise ValueError('a transform rotation is not orthonormal')
    return t, Rotation.from_matrix(R).as_quat()


def transforms_message(transforms, stamp):
    """A ``tf2_msgs/TFMessage`` of ``(parent, child, translation (3,) m, rotation (3, 3))``
    tuples (the pose of ``child`` in ``parent``), all stamped ``stamp`` (Time or ns).

    Raises RuntimeError when tf2_msgs is not importable (:data:`UNAVAILABLE` says why) and
    ValueError for a non-finite translation or a rotation that is not one.
    """
    if TFMessage is None:
        raise RuntimeError(UNAVAILABLE)
    from geometry_msgs.msg import TransformStamped

    transforms = list(transforms)
    msg = TFMessage()
    t, q = _checked(transforms)
    stamp = as_stamp(stamp)
    for (parent, child, _t, _r), ti, qi in zip(transforms, t, q, strict=True):
        ts = TransformStamped()
        ts.header.stamp = stamp
        ts.header.frame_id = str(parent)
        ts.child_frame_id = str(child)
        tr = ts.transform.translation
        tr.x, tr.y, tr.z = (float(v) for v in ti)
        rot = ts.transform.rotation
        rot.x, rot.y, rot.z, rot.w = (float(v) for v in qi)
        msg.transforms.append(ts)
    return msg


def tf_message_cdr(transforms, stamp_ns: int) -> bytes:
    """The CDR bytes of :func:`transforms_message` (little endian; zeros where Fast CDR leaves
    its padding unset), written directly (:mod:`occ_msgs_py.cdr`): the tracker publishes them
    raw with every posed frame, and ``output.mcap`` records them; it needs no tf2_msgs.
    Building the message objects for the 22 links of the default model cost 0.4 ms, 0.1 ms
    here; ``tests/test_tf.py`` checks the bytes against rosbags' ``serialize_cdr`` and rclpy.

    Parameters
    ----------
    transforms : iterable of (parent, child, translation (3,) m, rotation (3, 3))
        The pose of frame ``child`` in frame ``parent``.
    stamp_ns : int
        Stamp of every transform, ns (>= 0).
    """
    transforms = list(transforms)
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise ValueError(f'stamp must be >= 0 ns, got {stamp_ns}')
    t, q = _checked(transforms)
    out = CdrWriter()
    out.u32(len(transforms))
    for (parent, child, _t, _R), ti, qi in zip(transforms, t, q, strict=True):
        out.stamp(stamp_ns)
        out.string(parent)
        out.string(child)
        out.f64s(*ti, *qi)
    return out.getvalue()


# -- reading /tf_static: a camera's pose from a driver's TF tree -----------------------------------
def _from_transform_stamped(ts) -> tuple[str, str, np.ndarray, np.ndarray]:
    """``(parent, child, t, R)`` of a geometry_msgs/TransformStamped; ValueError naming the
    child for a non-finite translation or a quaternion that is not a rotation."""
    child = ts.child_frame_id
    v, q = ts.transform.translation, ts.transform.rotation
    t = np.array([v.x, v.y, v.z], dtype=float)
    quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
    norm = float(np.linalg.norm(quat))
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(quat))):
        raise ValueError(f'transform {ts.header.frame_id!r} -> {child!r} is not finite')
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f'transform {ts.header.frame_id!r} -> {child!r}: quaternion of norm '
                         f'{norm:.4g}, not a rotation')
    return ts.header.frame_id, child, t, Rotation.from_quat(quat / norm).as_matrix()


class StaticTransforms:
    """The transforms heard on ``/tf_static`` and the pose of a frame in another through them
    (the part of tf2's buffer the fusion node needs: static, no time).

    A frame has one parent (the newest transform naming it as child wins, as tf2's static
    broadcasters replace theirs); :meth:`lookup` composes the chains of both frames up to their
    common ancestor.
    """

    def __init__(self):
        self._parent: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}

    @property
    def frames(self) -> set[str]:
        return set(self._parent) | {p for p, _t, _R in self._parent.values()}

    def add(self, parent: str, child: str, t, R) -> None:
        """The pose ``(t, R)`` of ``child`` in ``parent`` (``x_parent = R x_child + t``)."""
        if not parent or not child or parent == child:
            raise ValueError(f'transform {parent!r} -> {child!r}: needs two different frames')
        self._parent[child] = (parent, np.asarray(t, dtype=float), np.asarray(R, dtype=float))

    def add_message(self, msg) -> list[str]:
        """Every transform of a tf2_msgs/TFMessage; the problems of those that were not
        usable, one line each (the others are kept)."""
        problems = []
        for ts in msg.transforms:
            try:
                self.add(*_from_transform_stamped(ts))
            except ValueError as exc:
                problems.append(str(exc))
        return problems

    def _chain(self, frame: str) -> list[tuple[str, np.ndarray]]:
        """``[(frame, T_frame_in_it), (parent, T_in_grandparent), ...]``: the frame and its
        ancestors, each with the 4x4 pose of ``frame`` in it."""
        T = np.eye(4)
        out = [(frame, T)]
        seen = {frame}
        while frame in self._parent:
            parent, t, R = self._parent[frame]
            if parent in seen:
                raise LookupError(f'the transforms above {frame!r} form a loop')
            step = np.eye(4)
            step[:3, :3], step[:3, 3] = R, t
            T = step @ T
            out.append((parent, T))
            seen.add(parent)
            frame = parent
        return out

    def lookup(self, target: str, source: str) -> tuple[np.ndarray, np.ndarray]:
        """The pose ``(t, R)`` of frame ``source`` in frame ``target``
        (``x_target = R x_source + t``); LookupError saying what is missing."""
        if target == source:
            return np.zeros(3), np.eye(3)
        up_source = dict(self._chain(source))
        for frame, T_target_in in self._chain(target):
            if frame in up_source:
                T = np.linalg.inv(T_target_in) @ up_source[frame]
                return T[:3, 3].copy(), T[:3, :3].copy()
        known = ', '.join(sorted(self.frames)) or 'none yet'
        raise LookupError(f'no chain of /tf_static transforms joins {source!r} to {target!r} '
                          f'(frames heard: {known})')
