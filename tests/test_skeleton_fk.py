"""skeleton_ik.fk: hand-computed chains, orthonormality, batched and quaternion paths."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occ_msgs_py.topics import KEYPOINT_NAMES
from skeleton_ik.fk import (
    forward_kinematics,
    forward_kinematics_batch,
    forward_kinematics_quaternion,
)
from skeleton_ik.model import chain_model, load_model, rotation_about_axis
from skeleton_ik.pose import Pose

# Positions are sums of a few products of unit-scale numbers: float64 round-off is ~1e-16 m.
ATOL = 1e-12


@pytest.fixture(scope='module')
def model():
    return load_model()


def random_angles(model, rng, size=None):
    return rng.uniform(model.limits[:, 0], model.limits[:, 1],
                       size=None if size is None else (size, model.num_joints))


def test_two_link_planar_chain_against_hand_computation():
    l1, l2 = 0.7, 0.4
    chain = chain_model(axes=[[0, 0, 1], [0, 0, 1]], lengths=[l1, l2])
    for t1, t2 in [(0.0, 0.0), (math.pi / 2, 0.0), (math.pi / 6, math.pi / 3), (-0.4, 1.9)]:
        fk = forward_kinematics(chain, Pose.for_model(chain, [t1, t2]))
        p1 = [l1 * math.cos(t1), l1 * math.sin(t1), 0.0]
        p2 = [p1[0] + l2 * math.cos(t1 + t2), p1[1] + l2 * math.sin(t1 + t2), 0.0]
        np.testing.assert_allclose(fk.joint_positions, [[0, 0, 0], p1, p2], atol=ATOL)
        np.testing.assert_allclose(fk.pivot_positions, [[0, 0, 0], [0, 0, 0], p1], atol=ATOL)


def test_three_link_chain_with_mixed_axes_against_hand_computation():
    """Axes z, y, x; angles 90, 90, 45 degrees; root moved and turned 90 degrees about z."""
    l1, l2, l3 = 0.5, 0.3, 0.2
    chain = chain_model(axes=[[0, 0, 1], [0, 1, 0], [1, 0, 0]], lengths=[l1, l2, l3])
    angles = [math.pi / 2, math.pi / 2, math.pi / 4]
    fk = forward_kinematics(chain, Pose.for_model(chain, angles))
    # Rz(90): bone 1 along +y. Then Ry(90) turns local x to -z: bone 2 along -z. Rx(45) keeps
    # the local x axis: bone 3 also along -z.
    expected = [[0, 0, 0], [0, l1, 0], [0, l1, -l2], [0, l1, -l2 - l3]]
    np.testing.assert_allclose(fk.joint_positions, expected, atol=ATOL)
    # global rotation of joint 3: Rz(90) Ry(90) Rx(45); its y axis is Rz(90) Ry(90) of
    # [0, cos 45, sin 45] = Rz(90) [sin 45, cos 45, 0] = [-cos 45, sin 45, 0]
    c = math.sqrt(0.5)
    np.testing.assert_allclose(fk.joint_rotations[3][:, 0], [0, 0, -1], atol=ATOL)
    np.testing.assert_allclose(fk.joint_rotations[3][:, 1], [-c, c, 0], atol=ATOL)
    # root at (1, 2, 3) turned 90 degrees about z: x -> y, y -> -x
    R0 = rotation_about_axis([0, 0, 1], math.pi / 2)
    moved = forward_kinematics(chain, Pose.for_model(chain, angles, [1, 2, 3], R0))
    expected_moved = [[1, 2, 3], [1 - l1, 2, 3], [1 - l1, 2, 3 - l2], [1 - l1, 2, 3 - l2 - l3]]
    np.testing.assert_allclose(moved.joint_positions, expected_moved, atol=ATOL)


def test_rotations_stay_orthonormal(model):
    rng = np.random.default_rng(11)
    angles = random_angles(model, rng, 200)
    root = Rotation.random(200, random_state=rng.integers(1 << 31)).as_matrix()
    batch = forward_kinematics_batch(model, angles, rng.normal(size=(200, 3)), root)
    R = batch.joint_rotations
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    for i in range(0, 200, 20):
        fk = forward_kinematics(model, Pose.for_model(model, angles[i], root_rotation=root[i]))
        Ri = fk.joint_rotations
        np.testing.assert_allclose(Ri @ np.swapaxes(Ri, -1, -2),
                                   np.broadcast_to(np.eye(3), Ri.shape), atol=1e-12)


def test_bone_lengths_are_preserved(model):
    rng = np.random.default_rng(5)
    for _ in range(10):
        fk = forward_kinematics(model, Pose.for_model(model, random_angles(model, rng)))
        bones = fk.bone_segments()
        np.testing.assert_allclose(np.linalg.norm(bones.end - bones.start, axis=1),
                                   bones.lengths, atol=ATOL)


def test_batched_and_quaternion_paths_match_the_scalar_one(model):
    rng = np.random.default_rng(7)
    angles = random_angles(model, rng, 30)
    t = rng.normal(size=(30, 3))
    R = Rotation.random(30, random_state=4).as_matrix()
    batch = forward_kinematics_batch(model, angles, t, R)
    for i in range(30):
        pose = Pose.for_model(model, angles[i], t[i], R[i])
        fk = forward_kinematics(model, pose)
        # the same kernel: equal bit for bit (the tracker's arm check relies on it)
        np.testing.assert_array_equal(batch.joint_positions[i], fk.joint_positions)
        np.testing.assert_array_equal(batch.joint_rotations[i], fk.joint_rotations)
        np.testing.assert_array_equal(batch.pivot_positions[i], fk.pivot_positions)
        np.testing.assert_allclose(batch.keypoints()[i], fk.keypoints(), atol=ATOL)
        pos_q, quat = forward_kinematics_quaternion(model, pose)
        np.testing.assert_allclose(pos_q, fk.joint_positions, atol=ATOL)
        as_matrix = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_matrix()
        np.testing.assert_allclose(as_matrix, fk.joint_rotations, atol=1e-12)


def test_batch_with_one_root_for_every_pose(model):
    # the tracker's arm check: the hypotheses of one arm share the root of the start pose
    rng = np.random.default_rng(8)
    angles = random_angles(model, rng, 7)
    t = rng.normal(size=3)
    R = Rotation.random(random_state=5).as_matrix()
    batch = forward_kinematics_batch(model, angles, t, R)
    assert batch.joint_rotations.shape == (7, model.num_joints + 1, 3, 3)
    for i in range(7):
        fk = forward_kinematics(model, Pose.for_model(model, angles[i], t, R))
        np.testing.assert_array_equal(batch.pivot_positions[i], fk.pivot_positions)
        np.testing.assert_array_equal(batch.joint_rotations[i], fk.joint_rotations)
    with pytest.raises(ValueError, match='root_translations'):
        forward_kinematics_batch(model, angles, np.zeros((2, 3)))
    with pytest.raises(ValueError, match='root_rotations'):
        forward_kinematics_batch(model, angles, t, np.zeros((7, 3, 3)))


def test_bone_segments_follow_eq_17(model):
    rng = np.random.default_rng(2)
    fk = forward_kinematics(model, Pose.for_model(model, random_angles(model, rng),
                                                  [0.2, -0.1, 1.0]))
    bones = fk.bone_segments()
    assert len(bones.names) == int(np.sum(model.lengths > 0))
    direction = (bones.end - bones.start) / bones.lengths[:, None]
    np.testing.assert_allclose(bones.rotations[:, :, 0], direction, atol=ATOL)
    # eq. 17: mu = P + R [alpha, 0, 0] with alpha = half the bone is the bone's midpoint
    mu = bones.start + np.einsum('bij,bj->bi', bones.rotations,
                                 np.column_stack([bones.lengths / 2, np.zeros((len(bones.names),
                                                                               2))]))
    np.testing.assert_allclose(mu, (bones.start + bones.end) / 2, atol=ATOL)
    assert 'l_elbow_flexion' in bones.names and 'l_shoulder_flexion' not in bones.names


def test_keypoints_come_in_the_topics_order(model):
    rng = np.random.default_rng(9)
    fk = forward_kinematics(model, Pose.for_model(model, random_angles(model, rng)))
    kp = fk.keypoints()
    assert kp.shape == (len(KEYPOINT_NAMES), 3)
    np.testing.assert_allclose(kp[KEYPOINT_NAMES.index('l_wrist')],
                               fk.position('l_elbow_flexion'), atol=0)
    np.testing.assert_allclose(kp[KEYPOINT_NAMES.index('r_knee')],
                               fk.position('r_hip_rotation'), atol=0)
    np.testing.assert_allclose(kp[KEYPOINT_NAMES.index('pelvis')], fk.position('root'), atol=0)


def test_bad_inputs_are_named(model):
    chain = chain_model(axes=[[0, 0, 1]], lengths=[1.0])
    with pytest.raises(ValueError, match='do not match model'):
        forward_kinematics(model, Pose.for_model(chain))
    with pytest.raises(ValueError, match=r'shape \(21,\)'):
        forward_kinematics(model, Pose(np.zeros(3), np.eye(3), np.zeros(20)))
    with pytest.raises(ValueError, match=r'angles must have shape \(B, 21\)'):
        forward_kinematics_batch(model, np.zeros(21))
    with pytest.raises(ValueError, match='not a rotation matrix'):
        Pose(np.zeros(3), 2 * np.eye(3), np.zeros(21))
    with pytest.raises(ValueError, match='lacks the keypoints'):
        forward_kinematics(chain, Pose.for_model(chain)).keypoints()


def test_batch_defaults_and_named_keypoints(model):
    rng = np.random.default_rng(9)
    angles = random_angles(model, rng, 3)
    batch = forward_kinematics_batch(model, angles)      # root at the origin, unrotated
    names = ['head', 'l_wrist', 'r_ankle']
    for i in range(3):
        fk = forward_kinematics(model, Pose.for_model(model, angles[i]))
        np.testing.assert_array_equal(batch.pivot_positions[i], fk.pivot_positions)
        np.testing.assert_allclose(batch.keypoint_positions(names)[i],
                                   fk.keypoint_positions(names), atol=ATOL)
        np.testing.assert_allclose(batch.keypoint_positions()[i], fk.keypoint_positions(),
                                   atol=ATOL)
    assert batch.keypoint_positions(names).shape == (3, 3, 3)
    pos_q, quat = forward_kinematics_quaternion(model, Pose.for_model(model, angles[0]))
    assert pos_q.shape == (model.num_joints + 1, 3) and quat.shape == (model.num_joints + 1, 4)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)


def test_rotation_kernels_rotate_like_scipy():
    from skeleton_ik import _kernels

    rng = np.random.default_rng(10)
    rot = Rotation.random(random_state=6)
    v = rng.normal(size=(7, 3))
    out = np.empty_like(v)
    _kernels.rotate_vectors_matrix(rot.as_matrix(), v, out)
    np.testing.assert_allclose(out, rot.apply(v), atol=1e-12)
    out = np.empty_like(v)
    _kernels.rotate_vectors_quaternion(rot.as_quat()[[3, 0, 1, 2]], v, out)   # w, x, y, z
    np.testing.assert_allclose(out, rot.apply(v), atol=1e-12)


@pytest.mark.parametrize('case', ['quarter_turn', 'half_turn', 'mirrored'])
def test_root_step_is_the_weighted_kabsch_fit(case):
    # one rigid step of the root against scipy's weighted least-squares rotation
    from skeleton_ik import _kernels

    rng = np.random.default_rng(11)
    pts = rng.normal(size=(6, 3))
    w = rng.uniform(0.5, 2.0, size=6)
    if case == 'mirrored':       # no rotation maps these: the best proper one is the answer
        goals = pts * [1.0, 1.0, -1.0] + [0.2, 0.0, 0.1]
    else:
        angle = np.pi / 2 if case == 'quarter_turn' else np.pi
        goals = Rotation.from_rotvec(angle * np.array([0.0, 0.6, 0.8])).apply(pts) + [0.3, -0.1, 0]
    cp, cg = np.average(pts, axis=0, weights=w), np.average(goals, axis=0, weights=w)
    expected = Rotation.align_vectors(goals - cg, pts - cp, weights=w)[0]
    for eta in (1.0, 0.5):
        root_t, root_R = np.array([0.1, 0.2, 0.3]), np.eye(3)
        # the cached frames move with the root, rigidly
        pos, piv = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
        rot = Rotation.random(4, random_state=3).as_matrix()
        pos0, piv0, rot0 = pos.copy(), piv.copy(), rot.copy()
        _kernels._root_step(pts, goals, w, root_t, root_R, eta, pos, rot, piv)
        step = Rotation.from_rotvec(eta * expected.as_rotvec())
        if case == 'half_turn' and eta < 1.0:
            # a half turn has no preferred sense: half of it is a quarter turn either way
            got = Rotation.from_matrix(root_R).as_rotvec()
            sign = np.sign(got @ step.as_rotvec())
            step = Rotation.from_rotvec(sign * step.as_rotvec())
        np.testing.assert_allclose(root_R, step.as_matrix(), atol=1e-9)
        np.testing.assert_allclose(root_t, cp + step.apply([0.1, 0.2, 0.3] - cp)
                                   + eta * (cg - cp), atol=1e-9)
        for before, after in ((pos0, pos), (piv0, piv)):
            np.testing.assert_allclose(after, cp + step.apply(before - cp) + eta * (cg - cp),
                                       atol=1e-9)
        np.testing.assert_allclose(rot, step.as_matrix() @ rot0, atol=1e-9)


def test_fk_buffers_hold_every_frame_the_kernels_write(model, monkeypatch):
    """The arrays forward_kinematics, forward_kinematics_quaternion and forward_kinematics_batch
    hand to the kernels (every frame's end point, pivot and rotation) hold every element the
    kernels write: checked with the kernels run as plain Python (``py_func``), where numpy
    checks every index (the compiled kernels check none; an overrun corrupts memory unseen).
    The results still agree with the compiled path."""
    from skeleton_ik import _kernels

    rng = np.random.default_rng(12)
    angles = random_angles(model, rng, 3)
    t = rng.normal(size=(3, 3))
    R = Rotation.random(3, random_state=6).as_matrix()
    pose = Pose.for_model(model, angles[0], t[0], R[0])
    with monkeypatch.context() as patch:
        for name in ('fk_matrix', 'fk_quaternion', 'fk_matrix_batch'):
            patch.setattr(_kernels, name, getattr(_kernels, name).py_func)
        fk = forward_kinematics(model, pose)
        pos_q, quat = forward_kinematics_quaternion(model, pose)
        batch = forward_kinematics_batch(model, angles, t, R)
    n1 = model.num_joints + 1
    assert fk.joint_rotations.shape == (n1, 3, 3)
    assert batch.pivot_positions.shape == (3, n1, 3)
    compiled = forward_kinematics(model, pose)
    np.testing.assert_allclose(fk.joint_positions, compiled.joint_positions, atol=ATOL)
    np.testing.assert_allclose(fk.joint_rotations, compiled.joint_rotations, atol=ATOL)
    np.testing.assert_allclose(fk.pivot_positions, compiled.pivot_positions, atol=ATOL)
    compiled_q = forward_kinematics_quaternion(model, pose)
    np.testing.assert_allclose(pos_q, compiled_q[0], atol=ATOL)
    np.testing.assert_allclose(quat, compiled_q[1], atol=ATOL)
    compiled_b = forward_kinematics_batch(model, angles, t, R)
    np.testing.assert_allclose(batch.joint_positions, compiled_b.joint_positions, atol=ATOL)
    np.testing.assert_allclose(batch.pivot_positions, compiled_b.pivot_positions, atol=ATOL)


def test_batch_root_rotations_are_held_to_the_single_rotations_tolerance(model):
    """forward_kinematics_batch accepts per-pose root rotations up to the bound
    check_rotation_matrix puts on one (``max |R R^T - I| <= 1e-6``, the bound included) and
    refuses them beyond it, as it does for a single (3, 3) root rotation. ``R`` below has
    ``(R R^T)[0, 1] = 1e-6`` exactly (products of 1 and 0) and its other errors ~1e-12."""
    from skeleton_ik.model import check_rotation_matrix

    angles = np.zeros((2, model.num_joints))
    for eps, ok in ((1e-6, True), (1.5e-6, False)):
        R = np.array([[1.0, 0.0, 0.0], [eps, 1.0, 0.0], [0.0, 0.0, 1.0]])
        assert np.max(np.abs(R @ R.T - np.eye(3))) == eps
        for roots in (R, np.stack([np.eye(3), R])):
            if ok:
                check_rotation_matrix(R, 'R')
                batch = forward_kinematics_batch(model, angles, None, roots)
                np.testing.assert_array_equal(batch.joint_rotations[1, 0], R)
            else:
                with pytest.raises(ValueError, match='not a rotation matri'):
                    check_rotation_matrix(R, 'R')
                with pytest.raises(ValueError, match='root_rotations .*not a? ?rotation'):
                    forward_kinematics_batch(model, angles, None, roots)
