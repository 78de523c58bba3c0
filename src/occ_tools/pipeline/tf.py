"""``/tf`` and ``/tf_static`` for ``output.mcap``, CDR written directly.

The recorder needs no tf2_msgs (the nodes' live transforms, :mod:`occ_msgs_py.tf`, do): these
messages are CDR-serialised here, the bytes the rosbags Jazzy type store writes for a
``tf2_msgs/msg/TFMessage`` (without building its message objects), and written raw into the
MCAP file:
Foxglove's 3D panel then places the skeleton's links (the URDF on ``/robot_description``) and
the cameras with no custom work.

- ``/tf``, one message per tracked frame, stamped with the frame: the world pose of every link
  of :func:`blob_tracker.robot_model.model_to_urdf` (parent ``world``; the links of the virtual
  root chain are left out: nothing hangs from them but the next one);
- ``/tf_static``, once: every camera's optical frame (``camN_optical``: x right, y down,
  z forward) in ``world``, from its calibration.
"""

from __future__ import annotations

import struct

import numpy as np
from scipy.spatial.transform import Rotation

from occ_msgs_py import topics
from occ_msgs_py.tf import TF_STATIC_TOPIC, TF_TOPIC, camera_transforms

__all__ = ['TF_STATIC_TOPIC', 'TF_TOPIC', 'TF_TYPE', 'camera_transforms', 'skeleton_transforms',
           'tf_message_cdr']

TF_TYPE = 'tf2_msgs/msg/TFMessage'


def _cdr_string(out: bytearray, text: str) -> None:
    """A CDR string at the end of ``out``: uint32 length (with the NUL), bytes, NUL; the
    length aligned to 4 relative to the body (after the 4-byte encapsulation header)."""
    raw = text.encode()
    out += bytes(-(len(out) - 4) % 4)
    out += struct.pack('<I', len(raw) + 1)
    out += raw
    out += b'\0'


def tf_message_cdr(transforms, stamp_ns: int) -> bytes:
    """CDR bytes (little endian) of a ``tf2_msgs/TFMessage``, the bytes rosbags'
    ``serialize_cdr`` writes for it (``tests/test_tf.py`` compares the two), written directly:
    the recorder writes one per tracked frame, and building rosbags' message objects for the
    22 links of the default model cost 2.5 ms a frame (0.2 ms here).

    Parameters
    ----------
    transforms : iterable of (parent, child, translation (3,) m, rotation (3, 3))
        The pose of frame ``child`` in frame ``parent``.
    stamp_ns : int
        Stamp of every transform, ns.
    """
    transforms = list(transforms)
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise ValueError(f'stamp must be >= 0 ns, got {stamp_ns}')
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    quats = (Rotation.from_matrix(np.asarray([R for *_, R in transforms], dtype=float)
                                  .reshape(-1, 3, 3)).as_quat() if transforms else ())
    out = bytearray(b'\x00\x01\x00\x00')          # CDR, little endian
    out += struct.pack('<I', len(transforms))
    for (parent, child, t, _R), q in zip(transforms, quats, strict=True):
        out += bytes(-(len(out) - 4) % 4)
        out += struct.pack('<iI', sec, nanosec)
        _cdr_string(out, str(parent))
        _cdr_string(out, str(child))
        out += bytes(-(len(out) - 4) % 8)             # float64 fields align to 8
        t = np.asarray(t, dtype=float).reshape(3)
        out += struct.pack('<7d', t[0], t[1], t[2], q[0], q[1], q[2], q[3])  # x y z w: ROS order
    return bytes(out)


def skeleton_transforms(model, pose) -> list:
    """``(world, link, t, R)`` of every link of the subject's URDF in ``pose``."""
    from blob_tracker.robot_model import link_poses

    return [(topics.WORLD_FRAME, link, t, R) for link, (t, R) in link_poses(model, pose).items()]


