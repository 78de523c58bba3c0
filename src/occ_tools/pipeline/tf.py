"""``/tf`` and ``/tf_static`` for ``output.mcap``, CDR written directly.

The recorder needs no tf2_msgs (the nodes' live transforms, :mod:`occ_msgs_py.tf`, do): these
messages are CDR-serialised by :func:`occ_msgs_py.tf.tf_message_cdr`, the bytes the rosbags
Jazzy type store writes for a ``tf2_msgs/msg/TFMessage`` (without building its message
objects), and written raw into the MCAP file:
Foxglove's 3D panel then places the skeleton's links (the URDF on ``/robot_description``) and
the cameras with no custom work.

- ``/tf``, one message per tracked frame, stamped with the frame: the world pose of every link
  of :func:`blob_tracker.robot_model.model_to_urdf` (parent ``world``; the links of the virtual
  root chain are left out: nothing hangs from them but the next one);
- ``/tf_static``, once: every camera's optical frame (``camN_optical``: x right, y down,
  z forward) in ``world``, from its calibration.
"""

from __future__ import annotations

from occ_msgs_py import topics
from occ_msgs_py.tf import TF_STATIC_TOPIC, TF_TOPIC, camera_transforms, tf_message_cdr

__all__ = ['TF_STATIC_TOPIC', 'TF_TOPIC', 'TF_TYPE', 'camera_transforms', 'skeleton_transforms',
           'tf_message_cdr']

TF_TYPE = 'tf2_msgs/msg/TFMessage'


def skeleton_transforms(model, pose) -> list:
    """``(world, link, t, R)`` of every link of the subject's URDF in ``pose``."""
    from blob_tracker.robot_model import link_poses

    return [(topics.WORLD_FRAME, link, t, R) for link, (t, R) in link_poses(model, pose).items()]


