"""``/tf`` and ``/tf_static`` for ``output.mcap``, serialised through rosbags' type store.

The recorder needs no tf2_msgs (the nodes' live transforms, :mod:`occ_msgs_py.tf`, do): these
messages are built and CDR-serialised with the rosbags Jazzy type store
(``tf2_msgs/msg/TFMessage``) and written raw into the MCAP file:
Foxglove's 3D panel then places the skeleton's links (the URDF on ``/robot_description``) and
the cameras with no custom work.

- ``/tf``, one message per tracked frame, stamped with the frame: the world pose of every link
  of :func:`blob_tracker.robot_model.model_to_urdf` (parent ``world``; the links of the virtual
  root chain are left out: nothing hangs from them but the next one);
- ``/tf_static``, once: every camera's optical frame (``camN_optical``: x right, y down,
  z forward) in ``world``, from its calibration.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from occ_msgs_py import topics
from occ_msgs_py.tf import TF_STATIC_TOPIC, TF_TOPIC, camera_transforms
from occ_tools.bagio import typestore

__all__ = ['TF_STATIC_TOPIC', 'TF_TOPIC', 'TF_TYPE', 'camera_transforms', 'skeleton_transforms',
           'tf_message_cdr']

TF_TYPE = 'tf2_msgs/msg/TFMessage'


def tf_message_cdr(transforms, stamp_ns: int) -> bytes:
    """CDR bytes of a ``tf2_msgs/TFMessage``.

    Parameters
    ----------
    transforms : iterable of (parent, child, translation (3,) m, rotation (3, 3))
        The pose of frame ``child`` in frame ``parent``.
    stamp_ns : int
        Stamp of every transform, ns.
    """
    store = typestore()
    types = store.types
    Time = types['builtin_interfaces/msg/Time']
    Header = types['std_msgs/msg/Header']
    Vector3 = types['geometry_msgs/msg/Vector3']
    Quaternion = types['geometry_msgs/msg/Quaternion']
    Transform = types['geometry_msgs/msg/Transform']
    TransformStamped = types['geometry_msgs/msg/TransformStamped']
    TFMessage = types[TF_TYPE]
    stamp = Time(sec=int(stamp_ns) // 1_000_000_000, nanosec=int(stamp_ns) % 1_000_000_000)
    out = []
    for parent, child, t, R in transforms:
        x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()  # ROS order
        out.append(TransformStamped(
            header=Header(stamp=stamp, frame_id=str(parent)), child_frame_id=str(child),
            transform=Transform(translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                                rotation=Quaternion(x=float(x), y=float(y), z=float(z),
                                                    w=float(w)))))
    return bytes(store.serialize_cdr(TFMessage(transforms=out), TF_TYPE))


def skeleton_transforms(model, pose) -> list:
    """``(world, link, t, R)`` of every link of the subject's URDF in ``pose``."""
    from blob_tracker.robot_model import link_poses

    return [(topics.WORLD_FRAME, link, t, R) for link, (t, R) in link_poses(model, pose).items()]


