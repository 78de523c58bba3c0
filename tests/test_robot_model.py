"""The URDF of the tracked skeleton, checked by an independent URDF forward kinematics.

The test walks the URDF's XML from ``world`` (origin ``xyz``/``rpy``, then the joint's motion
about or along its axis) with its own 4x4 matrices, fed the very ``/joint_states`` the tracker
publishes, and compares with skeleton_ik's forward kinematics: every bone must start and end
where the tracker's model says.
"""

import xml.etree.ElementTree as ET

import numpy as np
from scipy.spatial.transform import Rotation

from blob_tracker.joint_state import ROOT_JOINT_NAMES, pose_to_joint_state
from blob_tracker.robot_model import link_name, link_poses, model_to_urdf
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import load_model
from skeleton_ik.pose import Pose


def urdf_link_transforms(urdf: str, values: dict) -> dict:
    """World 4x4 transform of every link, from the URDF text alone."""
    robot = ET.fromstring(urdf)
    joints = {}
    for j in robot.findall('joint'):
        origin = j.find('origin')
        xyz = np.array([float(v) for v in origin.get('xyz').split()])
        rpy = np.array([float(v) for v in origin.get('rpy').split()])
        axis_el = j.find('axis')
        axis = np.array([float(v) for v in axis_el.get('xyz').split()]) if axis_el is not None \
            else np.array([1.0, 0.0, 0.0])
        joints[j.find('child').get('link')] = (j.get('name'), j.get('type'),
                                               j.find('parent').get('link'), xyz, rpy, axis)
    out = {'world': np.eye(4)}

    def world_of(link):
        if link in out:
            return out[link]
        name, kind, parent, xyz, rpy, axis = joints[link]
        origin = np.eye(4)
        origin[:3, :3] = Rotation.from_euler('xyz', rpy).as_matrix()   # URDF rpy: fixed axes
        origin[:3, 3] = xyz
        motion = np.eye(4)
        q = values.get(name, 0.0)
        if kind == 'prismatic':
            motion[:3, 3] = axis * q
        elif kind in ('revolute', 'continuous'):
            motion[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * q).as_matrix()
        out[link] = world_of(parent) @ origin @ motion
        return out[link]

    for link in joints:
        world_of(link)
    return out


def random_pose(model, rng):
    angles = rng.uniform(model.limits[:, 0], model.limits[:, 1])
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.8).as_matrix()
    return Pose(root_translation=rng.uniform(-2, 2, size=3) + [0, 0, 1], root_rotation=R,
                angles=angles, joint_names=model.joint_names)


def test_urdf_joints_are_the_joint_states():
    model = load_model()
    robot = ET.fromstring(model_to_urdf(model))
    names = [j.get('name') for j in robot.findall('joint')]
    assert sorted(names) == sorted([*ROOT_JOINT_NAMES, *model.joint_names])
    links = [link.get('name') for link in robot.findall('link')]
    assert len(links) == len(set(links)) == len(names) + 1          # a tree from 'world'
    limits = {j.get('name'): j.find('limit') for j in robot.findall('joint')}
    k = model.joint_index('r_knee_flexion')
    assert float(limits['r_knee_flexion'].get('lower')) == model.limits[k, 0]


def test_urdf_forward_kinematics_equals_the_models():
    rng = np.random.default_rng(3)
    model = load_model().scaled(1.62)
    urdf = model_to_urdf(model)
    for _ in range(20):
        pose = random_pose(model, rng)
        names, positions = pose_to_joint_state(pose, model)
        world = urdf_link_transforms(urdf, dict(zip(names, positions, strict=True)))
        fk = forward_kinematics(model, pose)
        ours = link_poses(model, pose)
        np.testing.assert_allclose(world['root'][:3, 3], pose.root_translation, atol=1e-9)
        np.testing.assert_allclose(world['root'][:3, :3], pose.root_rotation, atol=1e-9)
        for j, name in enumerate(model.joint_names):
            T = world[link_name(name)]
            # the link sits at the pivot; its bone ends where the model's joint ends
            np.testing.assert_allclose(T[:3, 3], fk.pivot_positions[j + 1], atol=1e-7)
            end = T[:3, 3] + T[:3, :3] @ model.rest_rotations[j] @ [model.lengths[j], 0, 0]
            np.testing.assert_allclose(end, fk.joint_positions[j + 1], atol=1e-7)
            np.testing.assert_allclose(ours[link_name(name)][0], T[:3, 3], atol=1e-7)
            np.testing.assert_allclose(ours[link_name(name)][1], T[:3, :3], atol=1e-7)


def test_cylinders_follow_the_bones():
    model = load_model()
    robot = ET.fromstring(model_to_urdf(model))
    cylinders = {link.get('name'): link.find('visual/geometry/cylinder')
                 for link in robot.findall('link')}
    for j, name in enumerate(model.joint_names):
        c = cylinders[link_name(name)]
        if model.lengths[j] > 0:
            assert abs(float(c.get('length')) - model.lengths[j]) < 1e-6
        else:
            assert c is None
