"""BVH export of tracked poses: read back with the project's BVH reader, every joint lands where
forward kinematics puts it, in the world frame, for random poses within the limits."""

import numpy as np
import pytest

from occ_tools.bvh import read_bvh
from skeleton_ik.bvh_export import write_skeleton_bvh
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import chain_model, load_model
from skeleton_ik.pose import Pose


def random_poses(model, count, rng):
    lo, hi = np.asarray(model.limits).T
    poses = []
    for _ in range(count):
        angles = rng.uniform(lo, hi)
        rotvec = rng.normal(scale=0.6, size=3)
        poses.append(Pose.for_model(model, root_translation=rng.uniform(-1, 1, 3) + [0, 0, 1],
                                    root_rotation=rotvec, angles=angles))
    return poses


def test_bvh_round_trip_puts_every_joint_where_fk_does(tmp_path):
    rng = np.random.default_rng(11)
    model = load_model().scaled(1.68)
    poses = random_poses(model, 6, rng)
    path = write_skeleton_bvh(tmp_path / 'track.bvh', model, poses, fps=25.0)
    bvh = read_bvh(path)
    assert bvh.num_frames == 6 and abs(bvh.fps - 25.0) < 1e-6
    positions = bvh.global_positions()  # world frame, z up
    names = bvh.joint_names
    for f, pose in enumerate(poses):
        fk = forward_kinematics(model, pose)
        for i, name in enumerate(model.frame_names):
            # BVH joints sit at the pivots; end sites at the ends of leaf bones
            np.testing.assert_allclose(positions[f, names.index(name)], fk.pivot_positions[i],
                                       atol=2e-5, err_msg=f'frame {f} joint {name}')
            if name + '_End' in names:
                np.testing.assert_allclose(positions[f, names.index(name + '_End')],
                                           fk.joint_positions[i], atol=2e-5)


def test_missing_frames_repeat_the_last_pose_and_bad_input(tmp_path):
    model = load_model()
    pose = random_poses(model, 1, np.random.default_rng(2))[0]
    path = write_skeleton_bvh(tmp_path / 'gap.bvh', model, [None, pose, None], fps=30.0)
    p = read_bvh(path).global_positions()
    np.testing.assert_allclose(p[2], p[1], atol=1e-6)
    with pytest.raises(ValueError, match='no poses'):
        write_skeleton_bvh(tmp_path / 'x.bvh', model, [], fps=30.0)
    with pytest.raises(ValueError, match='fps'):
        write_skeleton_bvh(tmp_path / 'x.bvh', model, [pose], fps=0.0)
    assert not (tmp_path / 'x.bvh').exists()


def test_hierarchy_nests_by_depth_and_ends_every_leaf(tmp_path):
    model = load_model()
    path = write_skeleton_bvh(tmp_path / 'h.bvh', model, [Pose.for_model(model)], fps=0.5)
    bvh = read_bvh(path)
    assert abs(bvh.fps - 0.5) < 1e-9
    parents = [-1] + [p + 1 for p in model.parents]   # frame 0 is the root
    leaves = {n for i, n in enumerate(model.frame_names) if i not in parents}
    assert {n[:-len('_End')] for n in bvh.joint_names if n.endswith('_End')} == leaves
    # each ROOT/JOINT line is indented by one tab per level below the root
    depth = {}
    for i, name in enumerate(model.frame_names):
        depth[name] = 0 if i == 0 else depth[model.frame_names[parents[i]]] + 1
    text = path.read_text().split('MOTION')[0]
    for line in text.splitlines():
        if line.lstrip('\t').startswith(('ROOT ', 'JOINT ')):
            name = line.split()[1]
            assert len(line) - len(line.lstrip('\t')) == depth[name], line


def test_a_first_joint_offset_from_the_root_keeps_the_root_at_the_root(tmp_path):
    """A model whose first joint (frame 1) pivots away from the root (every joint of the
    default model that hangs on the root pivots on it): the root's position channel is the
    root's own position, so read back every joint still lands where FK puts it."""
    import dataclasses

    chain = chain_model(axes=[[0, 0, 1], [0, 1, 0], [1, 0, 0]], lengths=[0.3, 0.2, 0.1])
    offsets = np.zeros((3, 3))
    offsets[0] = [0.05, -0.02, 0.1]
    model = dataclasses.replace(chain, offsets=offsets)
    poses = random_poses(model, 3, np.random.default_rng(5))
    bvh = read_bvh(write_skeleton_bvh(tmp_path / 'offset.bvh', model, poses, fps=10.0))
    positions = bvh.global_positions()
    for f, pose in enumerate(poses):
        fk = forward_kinematics(model, pose)
        assert not np.allclose(fk.pivot_positions[1], fk.pivot_positions[0], atol=0.05)
        for i, name in enumerate(model.frame_names):
            np.testing.assert_allclose(positions[f, bvh.joint_names.index(name)],
                                       fk.pivot_positions[i], atol=2e-5,
                                       err_msg=f'frame {f} joint {name}')
