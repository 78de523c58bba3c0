"""skeleton_ik.pose: the pose file round trip and its errors."""

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from skeleton_ik.model import chain_model, load_model
from skeleton_ik.pose import Pose, load_pose, save_pose


@pytest.fixture(scope='module')
def model():
    return load_model()


def test_pose_file_round_trip(tmp_path, model):
    rng = np.random.default_rng(17)
    angles = rng.uniform(model.limits[:, 0], model.limits[:, 1])
    R = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    pose = Pose.for_model(model, angles, [0.5, -1.25, 0.93], R)
    path = tmp_path / 'init.yaml'
    save_pose(path, pose)
    assert not (tmp_path / 'init.yaml.part').exists()
    data = yaml.safe_load(path.read_text())
    assert list(data['joint_angles']) == list(model.joint_names)
    again = load_pose(path, model)
    # YAML writes floats with repr(): the angles come back exactly; the rotation goes through a
    # rotation vector, exact to a few ulps
    np.testing.assert_array_equal(again.angles, pose.angles)
    np.testing.assert_array_equal(again.root_translation, pose.root_translation)
    np.testing.assert_allclose(again.root_rotation, pose.root_rotation, atol=1e-14)
    assert again.joint_names == model.joint_names


def test_angles_are_matched_by_name_not_order(tmp_path, model):
    pose = Pose.for_model(model, model.clamp(np.linspace(-0.2, 0.4, 21)))
    path = tmp_path / 'p.yaml'
    save_pose(path, pose)
    data = yaml.safe_load(path.read_text())
    data['joint_angles'] = dict(reversed(list(data['joint_angles'].items())))
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    np.testing.assert_array_equal(load_pose(path, model).angles, pose.angles)


def test_pose_of_another_model_is_a_clear_error(tmp_path, model):
    chain = chain_model(axes=[[0, 0, 1], [0, 1, 0]], lengths=[1, 1])
    path = tmp_path / 'chain_pose.yaml'
    save_pose(path, Pose.for_model(chain, [0.1, 0.2]))
    with pytest.raises(ValueError, match=r'do not match model "default_adult".*missing '
                                         r"\['spine_1'.*unknown \['j1', 'j2'\]"):
        load_pose(path, model)
    # without a model the file loads with its own names
    assert load_pose(path).joint_names == ('j1', 'j2')


def test_bad_pose_files(tmp_path, model):
    path = tmp_path / 'p.yaml'
    save_pose(path, Pose.for_model(model))
    data = yaml.safe_load(path.read_text())
    bad = dict(data, joint_angles=dict(data['joint_angles'], l_elbow_flexion=-1.0))
    path.write_text(yaml.safe_dump(bad))
    with pytest.raises(ValueError, match='joint "l_elbow_flexion" angle -1 rad is outside'):
        load_pose(path, model)
    path.write_text(yaml.safe_dump(dict(data, joint_angles=dict(data['joint_angles'],
                                                                spine_1='x'))))
    with pytest.raises(ValueError, match='joint "spine_1": angle must be a finite number'):
        load_pose(path, model)
    path.write_text(yaml.safe_dump({k: v for k, v in data.items() if k != 'root_translation'}))
    with pytest.raises(ValueError, match=f'{path}: missing "root_translation"'):
        load_pose(path, model)
    with pytest.raises(ValueError, match='cannot read pose'):
        load_pose(tmp_path / 'absent.yaml', model)


@pytest.mark.parametrize('rotvec', ['[.inf, 0, 0]', '[0, .nan, 0]', '[-.inf, .inf, 1]'])
def test_non_finite_root_rotation_fails_clearly(tmp_path, model, rotvec):
    # an infinite rotation vector once divided inf by inf (a RuntimeWarning) before the matrix
    # check refused the NaNs; the file and the vector are named, and numpy stays silent
    path = tmp_path / 'p.yaml'
    save_pose(path, Pose.for_model(model))
    data = yaml.safe_load(path.read_text())
    data['root_rotation_vector'] = yaml.safe_load(rotvec)
    path.write_text(yaml.safe_dump(data))
    with np.errstate(all='raise'):
        with pytest.raises(ValueError, match=f'{path}: a rotation vector must be 3 finite'):
            load_pose(path, model)


def test_save_needs_joint_names(tmp_path, model):
    with pytest.raises(ValueError, match='needs joint names'):
        save_pose(tmp_path / 'p.yaml', Pose(np.zeros(3), np.eye(3), np.zeros(21)))
    save_pose(tmp_path / 'p.yaml', Pose(np.zeros(3), np.eye(3), model.zero_angles()), model)
    assert load_pose(tmp_path / 'p.yaml', model).joint_names == model.joint_names
