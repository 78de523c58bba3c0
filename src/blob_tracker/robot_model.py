"""The tracked skeleton as a robot model: URDF for ``/robot_description`` and TF link poses.

Pure (no rclpy). With the URDF of :func:`model_to_urdf` and the tracker's ``/joint_states``,
robot_state_publisher, RViz's RobotModel display and Foxglove's URDF display show the subject:
the URDF's joint names are exactly those of ``/joint_states``
(:data:`blob_tracker.joint_state.ROOT_JOINT_NAMES`, then the model's 21 joints).

The chain
---------
``world`` -> ``root_x``, ``root_y``, ``root_z`` (prismatic along the world axes, m) ->
``root_yaw`` (about z), ``root_pitch`` (y), ``root_roll`` (x) (revolute, rad) -> link ``root``
at the pelvis: ``R = Rz(yaw) Ry(pitch) Rx(roll)``, the fixed-axis XYZ convention of the joint
states (REP 103). Then one revolute joint per model joint, whose child link is that joint's
*pre-rest* frame (eqs. 11-13 of the paper, with the model's offsets and rest rotations): with
``p`` the parent joint, ``C`` rest rotations and ``l`` bone lengths,

.. math::

    T_{origin} = (C_p ([l_p, 0, 0] + \\mathrm{offset}_j),\\ C_p), \\qquad
    \\mathrm{axis} = w_j

so that link ``j`` sits at joint ``j``'s pivot with rotation ``R_p rot(w_j, theta_j)``; the
model's own frame of joint ``j`` is that rotation times ``C_j``, and its bone runs
``l_j C_j [1, 0, 0]`` from the pivot (the link's cylinder). The root link has ``C = I``,
``l = 0``.

Link names are ``<joint>_link`` (``root`` for the pelvis, ``root_x_link`` ... for the virtual
root chain), so they are TF frame names too (:func:`link_poses`).
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET

import numpy as np
from scipy.spatial.transform import Rotation

from blob_tracker.joint_state import ROOT_JOINT_NAMES
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose

ROOT_LINK = 'root'
#: Axis of each virtual root joint, in the frame of the link before it.
_ROOT_AXES = {'root_x': (1, 0, 0), 'root_y': (0, 1, 0), 'root_z': (0, 0, 1),
              'root_yaw': (0, 0, 1), 'root_pitch': (0, 1, 0), 'root_roll': (1, 0, 0)}
#: Order of the virtual root chain from the world to the pelvis (translation, then Rz Ry Rx).
ROOT_CHAIN = ('root_x', 'root_y', 'root_z', 'root_yaw', 'root_pitch', 'root_roll')
#: Travel of the prismatic root joints (m): a capture room.
ROOT_TRAVEL_M = 50.0
#: Effort and velocity limits URDF requires on revolute and prismatic joints (not used here).
_EFFORT, _VELOCITY = 100.0, 10.0
_BONE_RGBA = '0.85 0.85 0.85 1'


def link_name(joint_name: str) -> str:
    """TF frame / URDF link of a joint (the link its motion moves)."""
    return f'{joint_name}_link'


def _fmt(values) -> str:
    return ' '.join(f'{float(v):.9g}' for v in values)


def _rpy(R) -> tuple[float, float, float]:
    """URDF ``rpy`` of a rotation: fixed-axis roll, pitch, yaw (R = Rz Ry Rx).

    The rest rotations turn by a quarter about y (pitch 90 deg), where the angles are not
    unique: scipy then sets yaw to zero and warns; the angles it returns still give ``R``.
    """
    rotation = R if isinstance(R, Rotation) else Rotation.from_matrix(R)
    with warnings.catch_warnings():
        warnings.filterwarnings('ignore', message='Gimbal lock detected')
        return tuple(rotation.as_euler('xyz'))


def joint_origin(model: SkeletonModel, j: int) -> tuple[np.ndarray, np.ndarray]:
    """``(xyz, R)`` of joint ``j``'s URDF origin in its parent link (see the module docstring)."""
    p = int(model.parents[j])
    offset = np.asarray(model.offsets[j], dtype=float)
    if p < 0:
        return offset, np.eye(3)
    C_p = np.asarray(model.rest_rotations[p], dtype=float)
    return C_p @ (np.array([model.lengths[p], 0.0, 0.0]) + offset), C_p


def model_to_urdf(model: SkeletonModel, robot_name: str | None = None) -> str:
    """URDF (XML text) of ``model``: the virtual root chain and one revolute joint per joint.

    Every link with a bone gets a cylinder of the bone's length and the model's radius hint
    (RViz and Foxglove draw it); joint limits are the model's.
    """
    robot = ET.Element('robot', name=robot_name or model.name or 'subject')
    ET.SubElement(robot, 'link', name='world')

    def joint(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None,
              limits=None):
        el = ET.SubElement(robot, 'joint', name=name, type=kind)
        ET.SubElement(el, 'origin', xyz=_fmt(xyz), rpy=_fmt(rpy))
        ET.SubElement(el, 'parent', link=parent)
        ET.SubElement(el, 'child', link=child)
        if axis is not None:
            ET.SubElement(el, 'axis', xyz=_fmt(axis))
        if limits is not None:
            ET.SubElement(el, 'limit', lower=f'{limits[0]:.9g}', upper=f'{limits[1]:.9g}',
                          effort=f'{_EFFORT:g}', velocity=f'{_VELOCITY:g}')

    parent = 'world'
    for name in ROOT_CHAIN:
        child = ROOT_LINK if name == ROOT_CHAIN[-1] else link_name(name)
        if child != ROOT_LINK:
            ET.SubElement(robot, 'link', name=child)
        prismatic = name in ('root_x', 'root_y', 'root_z')
        joint(name, 'prismatic' if prismatic else 'continuous', parent, child,
              axis=_ROOT_AXES[name],
              limits=(-ROOT_TRAVEL_M, ROOT_TRAVEL_M) if prismatic else None)
        parent = child
    ET.SubElement(robot, 'link', name=ROOT_LINK)      # the pelvis: no bone of its own
    for j, name in enumerate(model.joint_names):
        link = ET.SubElement(robot, 'link', name=link_name(name))
        length = float(model.lengths[j])
        if length > 0:
            direction = np.asarray(model.rest_rotations[j], dtype=float) @ [1.0, 0.0, 0.0]
            # a URDF cylinder runs along its own z: turn z onto the bone's direction
            align, _ = Rotation.align_vectors([direction], [[0.0, 0.0, 1.0]])
            visual = ET.SubElement(link, 'visual')
            ET.SubElement(visual, 'origin', xyz=_fmt(direction * length / 2),
                          rpy=_fmt(_rpy(align)))
            geometry = ET.SubElement(visual, 'geometry')
            radius = max(0.2 * float(model.radii[j]), 0.01)
            ET.SubElement(geometry, 'cylinder', radius=f'{radius:.4g}', length=f'{length:.6g}')
            material = ET.SubElement(visual, 'material', name='bone')
            ET.SubElement(material, 'color', rgba=_BONE_RGBA)
        p = int(model.parents[j])
        xyz, R = joint_origin(model, j)
        joint(name, 'revolute', ROOT_LINK if p < 0 else link_name(model.joint_names[p]),
              link_name(name), xyz=xyz, rpy=_rpy(R), axis=model.axes[j], limits=model.limits[j])
    ET.indent(robot, space='  ')
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding='unicode') + '\n'


def link_poses(model: SkeletonModel, pose: Pose) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World pose ``(position (3,) m, rotation (3, 3))`` of every link of :func:`model_to_urdf`
    but the virtual root chain's: ``root`` and one ``<joint>_link`` per joint (for ``/tf``)."""
    fk = forward_kinematics(model, pose)
    out = {ROOT_LINK: (fk.joint_positions[0].copy(), fk.joint_rotations[0].copy())}
    for j, name in enumerate(model.joint_names):
        R = fk.joint_rotations[j + 1] @ np.asarray(model.rest_rotations[j], dtype=float).T
        out[link_name(name)] = (fk.pivot_positions[j + 1].copy(), R)
    return out


__all__ = ['ROOT_CHAIN', 'ROOT_JOINT_NAMES', 'ROOT_LINK', 'joint_origin', 'link_name',
           'link_poses', 'model_to_urdf']
