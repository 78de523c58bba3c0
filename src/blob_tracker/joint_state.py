"""A full pose as one sensor_msgs/JointState: the joint angles plus the root as six virtual joints.

Pure (no rclpy): the node copies ``names`` and ``positions`` into the message. The six root
joints come first::

    root_x, root_y, root_z            root translation in the world frame, m
    root_roll, root_pitch, root_yaw   root rotation, fixed-axis XYZ (REP 103):
                                      R = Rz(yaw) Ry(pitch) Rx(roll), rad

followed by the model's joints in its order (rad). :func:`joint_state_to_pose` matches by name,
so the order of a received message does not matter.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose

ROOT_JOINT_NAMES = ('root_x', 'root_y', 'root_z', 'root_roll', 'root_pitch', 'root_yaw')


def pose_to_joint_state(pose: Pose, model: SkeletonModel) -> tuple[list[str], list[float]]:
    """``(names, positions)`` of a JointState holding the whole pose (see the module docstring).
    """
    angles = model.check_angles(pose.angles, 'pose angles')
    # scipy's lower-case 'xyz' is extrinsic (fixed axes): R = Rz(yaw) Ry(pitch) Rx(roll).
    roll, pitch, yaw = Rotation.from_matrix(pose.root_rotation).as_euler('xyz')
    names = list(ROOT_JOINT_NAMES) + list(model.joint_names)
    positions = [float(v) for v in pose.root_translation] + [float(roll), float(pitch),
                                                              float(yaw)]
    positions += [float(a) for a in angles]
    return names, positions


def joint_state_to_pose(names, positions, model: SkeletonModel) -> Pose:
    """Rebuild the pose from a JointState's ``names`` and ``positions``.

    Raises
    ------
    ValueError
        Lengths differ, a name repeats, a root or model joint is missing (named), or a value is
        not finite.
    """
    names = [str(n) for n in names]
    positions = [float(p) for p in positions]
    if len(names) != len(positions):
        raise ValueError(f'joint state has {len(names)} names but {len(positions)} positions')
    if len(set(names)) != len(names):
        raise ValueError('joint state names repeat')
    values = dict(zip(names, positions, strict=True))
    missing = [n for n in (*ROOT_JOINT_NAMES, *model.joint_names) if n not in values]
    if missing:
        raise ValueError(f'joint state lacks {missing} (model "{model.name}")')
    bad = [n for n, v in values.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f'joint state values of {bad} are not finite')
    t = np.array([values['root_x'], values['root_y'], values['root_z']])
    R = Rotation.from_euler('xyz', [values['root_roll'], values['root_pitch'],
                                    values['root_yaw']]).as_matrix()
    angles = np.array([values[n] for n in model.joint_names])
    return Pose(root_translation=t, root_rotation=R, angles=angles,
                joint_names=model.joint_names)
