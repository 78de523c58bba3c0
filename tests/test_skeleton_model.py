"""skeleton_ik.model: the default model, malformed files, scaling, subject fitting."""

import re

import numpy as np
import pytest

from occ_msgs_py.topics import KEYPOINT_NAMES
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import load_model, save_model
from skeleton_ik.pose import Pose

GOOD = """\
name: tiny
height_m: 1.0
joints:
  - {name: a, parent: root, axis: [0, 0, 1], length: 0.5, limits: [-1.0, 1.0]}
  - {name: b, parent: a, axis: [0, 1, 0], length: 0.3, limits: [-1.0, 1.0]}
keypoints:
  tip: {joint: b}
"""


def write(tmp_path, text, name='model.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope='module')
def model():
    return load_model()


def test_default_model_has_21_one_dof_joints_and_the_15_keypoints(model):
    assert model.num_joints == 21
    assert model.has_standard_keypoints()
    assert set(KEYPOINT_NAMES) == set(model.keypoint_names)
    # the documented split: spine 3, neck 2, shoulders 3 + 3, elbows 1 + 1, hips 3 + 3, knees 1 + 1
    groups = {'spine_': 3, 'neck_': 2, 'l_shoulder_': 3, 'r_shoulder_': 3, 'l_elbow_': 1,
              'r_elbow_': 1, 'l_hip_': 3, 'r_hip_': 3, 'l_knee_': 1, 'r_knee_': 1}
    for prefix, count in groups.items():
        assert sum(n.startswith(prefix) for n in model.joint_names) == count, prefix
    assert all(re.fullmatch(r'[a-z][a-z0-9_]*', n) for n in model.joint_names)
    np.testing.assert_allclose(np.linalg.norm(model.axes, axis=1), 1.0, atol=1e-12)
    assert np.all(model.limits[:, 0] <= model.limits[:, 1])
    # every bone has a radius hint, zero-length joints none
    assert np.all((model.radii > 0) == (model.lengths > 0))
    assert np.all(model.radii < 0.2)


def test_default_zero_pose_stands_upright(model):
    pelvis_height = 0.530 * model.height_m        # Winter's hip height
    fk = forward_kinematics(model, Pose.for_model(model, root_translation=[0, 0, pelvis_height]))
    kp = dict(zip(KEYPOINT_NAMES, fk.keypoints(), strict=True))
    # ankles a few cm above the floor (ankle height 0.039 H), head below the full height
    for side in 'lr':
        assert 0.0 < kp[f'{side}_ankle'][2] < 0.1
        assert kp[f'{side}_wrist'][2] < kp[f'{side}_elbow'][2] < kp[f'{side}_shoulder'][2]
    assert kp['pelvis'][2] < kp['neck'][2] < kp['head'][2] < model.height_m
    assert kp['l_shoulder'][1] > 0 > kp['r_shoulder'][1]       # y is the subject's left
    assert kp['l_hip'][1] > 0 > kp['r_hip'][1]


@pytest.mark.parametrize('joint, keypoint, axis, sign', [
    ('l_shoulder_flexion', 'l_wrist', 0, +1),     # arm forward (+x)
    ('l_shoulder_abduction', 'l_wrist', 1, +1),   # left arm away from the body (+y)
    ('r_shoulder_abduction', 'r_wrist', 1, -1),   # right arm away from the body (-y)
    ('l_elbow_flexion', 'l_wrist', 0, +1),        # forearm forward
    ('l_hip_flexion', 'l_knee', 0, +1),           # thigh forward
    ('r_hip_abduction', 'r_knee', 1, -1),
    ('l_knee_flexion', 'l_ankle', 0, -1),         # shank backward
    ('spine_1', 'neck', 0, +1),                   # trunk bends forward
    ('spine_2', 'neck', 1, +1),                   # trunk bends to the left
    ('neck_flexion', 'head', 0, +1),              # nod forward
])
def test_sign_conventions(model, joint, keypoint, axis, sign):
    """Positive angles mean flexion / abduction / bend to the left, as the YAML documents."""
    base = forward_kinematics(model, Pose.for_model(model)).keypoints()
    angles = model.zero_angles()
    angles[model.joint_index(joint)] = 0.3
    moved = forward_kinematics(model, Pose.for_model(model, angles)).keypoints()
    k = KEYPOINT_NAMES.index(keypoint)
    assert sign * (moved[k, axis] - base[k, axis]) > 0.02


@pytest.mark.parametrize('change, message', [
    (('parent: a', 'parent: nowhere'), r'joint "b".*unknown parent "nowhere"'),
    (('limits: [-1.0, 1.0]}\n  - {name: b', 'limits: [1.0, -1.0]}\n  - {name: b'),
     r'joint "a".*theta- > theta\+'),
    (('axis: [0, 1, 0]', 'axis: [0, 0, 0]'), r'joint "b".*axis .* is zero'),
    (('length: 0.3', 'length: -0.3'), r'joint "b".*length must be >= 0'),
    (('length: 0.3', 'length: abc'), r'joint "b".*length must be a number'),
    (('{joint: b}', '{joint: c}'), r'keypoint "tip".*unknown joint "c"'),
    (('axis: [0, 1, 0], ', ''), r'joint "b".*missing axis'),
    (('limits: [-1.0, 1.0]}\n  - {name: b', 'limits: [-1.0, 1.0], start_limits: [-1.5, 0.5]}'
      '\n  - {name: b'), r'joint "a".*start_limits \[-1.5, 0.5\] are not within its limits'),
    (('limits: [-1.0, 1.0]}\n  - {name: b', 'limits: [-1.0, 1.0], start_limits: [0.5, -0.5]}'
      '\n  - {name: b'), r'joint "a".*start_limits \[0.5, -0.5\] have theta- > theta\+'),
    (('limits: [-1.0, 1.0]}\n  - {name: b', 'limits: [-1.0, 1.0], start_limits: [0.5]}'
      '\n  - {name: b'), r'joint "a".*start_limits must be \[theta-, theta\+\]'),
])
def test_malformed_model_names_file_and_joint(tmp_path, change, message):
    path = write(tmp_path, GOOD.replace(*change))
    with pytest.raises(ValueError, match=message) as info:
        load_model(path)
    assert str(path) in str(info.value)


def test_parent_cycle_is_an_error_naming_the_joints(tmp_path):
    text = GOOD.replace('{name: a, parent: root', '{name: a, parent: b')
    path = write(tmp_path, text)
    with pytest.raises(ValueError, match=r'joint "[ab]" is in a parent cycle: (a -> b -> a|b -> a'
                                         r' -> b)') as info:
        load_model(path)
    assert str(path) in str(info.value)


def test_self_parent_and_duplicate_names(tmp_path):
    with pytest.raises(ValueError, match='joint "b" is its own parent'):
        load_model(write(tmp_path, GOOD.replace('parent: a', 'parent: b')))
    with pytest.raises(ValueError, match='joint "a" appears twice'):
        load_model(write(tmp_path, GOOD.replace('{name: b', '{name: a')))
    with pytest.raises(ValueError, match='not valid YAML'):
        load_model(write(tmp_path, 'joints: [\n'))


def test_children_listed_before_their_parents_are_ordered_topologically(tmp_path):
    lines = GOOD.splitlines()
    swapped = '\n'.join(lines[:3] + [lines[4], lines[3]] + lines[5:]) + '\n'
    model = load_model(write(tmp_path, swapped))
    assert model.joint_names == ('b', 'a')
    assert list(model.order) == [1, 0]
    fk = forward_kinematics(model, Pose.for_model(model))
    np.testing.assert_allclose(fk.keypoint_positions(['tip'])[0], [0.8, 0, 0], atol=1e-12)


def test_scaled_model_scales_every_length(model):
    small = model.scaled(1.40)
    s = 1.40 / model.height_m
    np.testing.assert_allclose(small.lengths, model.lengths * s, rtol=1e-12)
    np.testing.assert_allclose(small.offsets, model.offsets * s, rtol=1e-12)
    np.testing.assert_allclose(small.radii, model.radii * s, rtol=1e-12)
    rng = np.random.default_rng(3)
    angles = rng.uniform(model.limits[:, 0], model.limits[:, 1])
    big_kp = forward_kinematics(model, Pose.for_model(model, angles)).keypoints()
    small_kp = forward_kinematics(small, Pose.for_model(small, angles)).keypoints()
    # with the root at the origin every keypoint scales about it
    np.testing.assert_allclose(small_kp, big_kp * s, atol=1e-12)
    with pytest.raises(ValueError, match='height_m'):
        model.scaled(-1.0)


def test_with_bone_lengths(model):
    fitted = model.with_bone_lengths({'l_elbow_flexion': 0.30, 'r_knee_flexion': 0.45})
    assert fitted.lengths[fitted.joint_index('l_elbow_flexion')] == 0.30
    assert fitted.lengths[fitted.joint_index('r_knee_flexion')] == 0.45
    assert fitted.lengths[fitted.joint_index('r_elbow_flexion')] == \
        model.lengths[model.joint_index('r_elbow_flexion')]
    fk = forward_kinematics(fitted, Pose.for_model(fitted))
    np.testing.assert_allclose(np.linalg.norm(fk.position('l_elbow_flexion')
                                              - fk.position('l_shoulder_rotation')), 0.30,
                               atol=1e-12)
    with pytest.raises(ValueError, match='no joint "l_wing"'):
        model.with_bone_lengths({'l_wing': 0.3})
    with pytest.raises(ValueError, match='joint "spine_1": bone length'):
        model.with_bone_lengths({'spine_1': -0.1})


def test_model_is_frozen(model):
    with pytest.raises(ValueError):
        model.lengths[0] = 1.0
    with pytest.raises(AttributeError):
        model.name = 'other'


def test_save_and_reload_model(tmp_path, model):
    path = tmp_path / 'fitted.yaml'
    fitted = model.scaled(1.62).with_bone_lengths({'l_shoulder_rotation': 0.31})
    save_model(path, fitted)
    again = load_model(path)
    assert again.joint_names == fitted.joint_names
    assert again.keypoint_names == fitted.keypoint_names
    for attr in ('parents', 'axes', 'lengths', 'offsets', 'rest_rotations', 'limits', 'radii',
                 'keypoint_frames', 'keypoint_offsets', 'start_limits'):
        np.testing.assert_allclose(getattr(again, attr), getattr(fitted, attr), atol=1e-12,
                                   err_msg=attr)
    assert not (tmp_path / 'fitted.yaml.part').exists()


def test_start_limits_default_to_the_limits_and_narrow_the_start_range(tmp_path):
    tiny = load_model(write(tmp_path, GOOD))
    np.testing.assert_array_equal(tiny.start_limits, tiny.limits)
    assert 'start_limits' not in str(tiny.to_dict())
    narrow = load_model(write(tmp_path, GOOD.replace(
        'limits: [-1.0, 1.0]}\n  - {name: b', 'limits: [-1.0, 1.0], start_limits: [-0.2, 0.4]}'
        '\n  - {name: b'), 'narrow.yaml'))
    np.testing.assert_array_equal(narrow.start_limits, [[-0.2, 0.4], [-1.0, 1.0]])
    start = narrow.start_range()
    np.testing.assert_array_equal(start.limits, start.start_limits)
    np.testing.assert_array_equal(start.clamp([0.9, 0.9]), [0.4, 0.9])
    # back to the whole range; limits narrower than the start range are an error
    np.testing.assert_array_equal(start.with_limits(narrow.limits).limits, narrow.limits)
    with pytest.raises(ValueError, match=r'joint "a".*not within its limits'):
        narrow.with_limits([[-0.1, 0.4], [-1.0, 1.0]])


def test_the_default_models_hips_reach_a_dancers_range_and_start_in_a_walkers(model):
    for side in 'lr':
        for joint, start_range, whole in (('hip_flexion', (-0.5, 2.1), (-0.9, 2.1)),
                                          ('hip_abduction', (-0.5, 0.8), (-0.5, 1.3))):
            j = model.joint_index(f'{side}_{joint}')
            np.testing.assert_allclose(model.start_limits[j], start_range)
            np.testing.assert_allclose(model.limits[j], whole)
    others = [j for j, n in enumerate(model.joint_names) if 'hip_flexion' not in n
              and 'hip_abduction' not in n]
    np.testing.assert_array_equal(model.start_limits[others], model.limits[others])
