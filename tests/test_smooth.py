"""The offline zero-lag smoother of poses and ``occ-mocap smooth`` on a run's output folder."""

import json

import numpy as np
import pytest

from occ_msgs_py import topics
from occ_tools.keypoint_smoothing import smooth_centred, smooth_poses
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import load_model
from skeleton_ik.pose import Pose

MODEL = load_model().scaled(1.7)


def linear_poses(n, model=MODEL):
    """Joint angles, root translation and root yaw all moving at constant speed: a centred
    mean of it is itself (zero lag)."""
    lo, hi = np.asarray(model.limits).T
    a0 = lo + 0.3 * (hi - lo)
    step = 0.01 * (hi - lo)
    return [Pose.for_model(model, root_translation=[0.02 * i, -0.01 * i, 0.9 + 0.001 * i],
                           root_rotation=[0.0, 0.0, 0.05 * i], angles=a0 + i * step)
            for i in range(n)]


def assert_same_pose(p, q, atol=1e-9):
    np.testing.assert_allclose(p.root_translation, q.root_translation, atol=atol)
    np.testing.assert_allclose(p.root_rotation, q.root_rotation, atol=atol)
    np.testing.assert_allclose(p.angles, q.angles, atol=atol)


def test_a_steady_motion_comes_through_unchanged_and_noise_is_taken_away():
    truth = linear_poses(30)
    for p, q in zip(smooth_poses(truth, 5), truth, strict=True):
        assert_same_pose(p, q, atol=1e-9)
    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation
    noisy = [Pose(p.root_translation + rng.normal(0, 0.01, 3),
                  Rotation.from_rotvec(rng.normal(0, 0.03, 3)).as_matrix() @ p.root_rotation,
                  p.angles + rng.normal(0, 0.05, len(p.angles))) for p in truth]
    smoothed = smooth_poses(noisy, 5)

    def error(poses):
        return np.mean([np.linalg.norm(forward_kinematics(MODEL, p).keypoints()
                                       - forward_kinematics(MODEL, t).keypoints(), axis=1).mean()
                        for p, t in zip(poses, truth, strict=True)])
    assert error(smoothed) < 0.6 * error(noisy)
    # the joint angles stay within the model's limits (a mean of angles within them)
    lo, hi = np.asarray(MODEL.limits).T
    clipped = [Pose(p.root_translation, p.root_rotation, np.clip(p.angles, lo, hi))
               for p in noisy]
    for p in smooth_poses(clipped, 5):
        assert np.all(p.angles >= lo - 1e-12) and np.all(p.angles <= hi + 1e-12)


def test_a_frame_without_a_pose_ends_a_run_and_the_window_shrinks_there():
    poses = linear_poses(9)
    jump = [Pose(p.root_translation + (1.0 if i >= 5 else 0.0), p.root_rotation, p.angles)
            for i, p in enumerate(poses)]
    jump[4] = None
    out = smooth_poses(jump, 5)
    assert out[4] is None
    # the ends of each run are themselves; nothing of the other run leaks in
    assert_same_pose(out[3], jump[3])
    assert_same_pose(out[5], jump[5])
    assert_same_pose(out[0], jump[0])
    assert_same_pose(out[2], jump[2])          # a 5-frame window, shrunk to 3 symmetric
    # the keypoint smoother splits the runs the same way
    kp = np.stack([forward_kinematics(MODEL, p).keypoints() if p else np.full((15, 3), np.nan)
                   for p in jump])
    skp = smooth_centred(kp, 5)
    assert np.isnan(skp[4]).all()
    np.testing.assert_allclose(skp[5], kp[5])
    # window 1 is the identity; an even or non-integer window is an error naming it
    assert smooth_poses(jump, 1) == jump
    for bad in (4, 0, 2.5, True):
        with pytest.raises(ValueError, match='odd number of frames'):
            smooth_poses(jump, bad)
    other = Pose(poses[0].root_translation, poses[0].root_rotation, poses[0].angles[:-1])
    with pytest.raises(ValueError, match='different skeletons'):
        smooth_poses([poses[0], other], 3)


def fake_run(out_dir, poses, axes='zup'):
    """A run folder as ``occ-mocap run`` writes it: frames.csv, keypoints.csv, summary.json and
    output.mcap with /skeleton/model and /joint_states (frames whose pose is None have none)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from blob_tracker.joint_state import pose_to_joint_state
    from blob_tracker.messages import model_yaml
    from occ_msgs_py.conversions import ns_to_stamp
    from occ_tools.bagio import McapWriter
    from occ_tools.pipeline.outputs import write_frames_csv, write_keypoints_csv

    out_dir.mkdir()
    stamps = [1_000_000_000 + 40_000_000 * i for i in range(len(poses))]
    rows = []
    for i, (s, p) in enumerate(zip(stamps, poses, strict=True)):
        kp = forward_kinematics(MODEL, p).keypoints() if p else np.full((15, 3), np.nan)
        rows.append({'frame': i, 'stamp_ns': s, 'time_s': 0.04 * i, 'state': 'tracking',
                     'fit_quality': 1.0, 'has_pose': p is not None, 'latency_ms': 50.0,
                     'keypoints': kp})
    write_frames_csv(out_dir / 'frames.csv', rows)
    write_keypoints_csv(out_dir / 'keypoints.csv', rows)
    (out_dir / 'summary.json').write_text(json.dumps({'trc_axes': axes}))
    mcap = McapWriter(out_dir / 'output.mcap')
    mcap.write(topics.SKELETON_MODEL_TOPIC, String(data=model_yaml(MODEL)), stamps[0])
    for s, p in zip(stamps, poses, strict=True):
        names, positions = pose_to_joint_state(p, MODEL) if p else ([], [])
        msg = JointState(name=names, position=positions)
        msg.header.stamp = ns_to_stamp(s)
        mcap.write(topics.JOINT_STATES_TOPIC, msg, s)
    mcap.close()
    return rows


@pytest.mark.parametrize('axes', ['zup', 'yup'])
def test_smooth_writes_every_motion_file_smoothed(tmp_path, axes, capsys):
    from occ_tools.bvh import read_bvh
    from occ_tools.smooth import SMOOTHED_FILES, main
    from occ_tools.trc import read_trc, zup_to_yup

    rng = np.random.default_rng(8)
    poses = [Pose(p.root_translation, p.root_rotation,
                  p.angles + rng.normal(0, 0.03, len(p.angles))) for p in linear_poses(12)]
    poses[7] = None
    out = tmp_path / 'out'
    rows = fake_run(out, poses, axes)
    assert main([str(out)]) == 0
    assert '11/12 frames with a pose smoothed over 5 frames' in capsys.readouterr().out
    assert all((out / name).is_file() for name in SMOOTHED_FILES)
    want = smooth_centred(np.stack([r['keypoints'] for r in rows]), 5)
    trc = read_trc(out / 'keypoints_smoothed.trc')
    np.testing.assert_allclose(trc.in_metres(), zup_to_yup(want) if axes == 'yup' else want,
                               atol=1e-5)
    from occ_tools.runio import run_keypoints
    assert len(run_keypoints(out)) == 11
    import csv
    with open(out / 'keypoints_smoothed.csv', newline='') as f:
        got = list(csv.DictReader(f))
    assert [r['has_pose'] for r in got] == ['1'] * 7 + ['0'] + ['1'] * 4
    np.testing.assert_allclose(float(got[3]['l_wrist_x']),
                               want[3, topics.KEYPOINT_NAMES.index('l_wrist'), 0], atol=1e-6)
    # the BVH's joints are where forward kinematics puts the smoothed poses'
    bvh = read_bvh(out / 'skeleton_smoothed.bvh')
    assert bvh.num_frames == 12
    wrist = bvh.joint_names.index('l_elbow_flexion_End')
    smoothed = smooth_poses(poses, 5)
    for f in (0, 3, 6, 10):
        np.testing.assert_allclose(bvh.global_positions()[f, wrist],
                                   forward_kinematics(MODEL, smoothed[f]).position(
                                       'l_elbow_flexion'), atol=1e-4)


def test_smooth_names_what_is_wrong_and_writes_nothing(tmp_path, capsys):
    from occ_tools.smooth import SMOOTHED_FILES, main

    assert main([str(tmp_path / 'none')]) == 2
    assert 'frames.csv not found' in capsys.readouterr().err
    out = tmp_path / 'out'
    fake_run(out, linear_poses(4))
    assert main([str(out), '--window', '4']) == 2
    assert '--window must be an odd number of frames' in capsys.readouterr().err
    (out / 'output.mcap').write_bytes(b'not an mcap file')
    assert main([str(out)]) == 2
    assert 'output.mcap: cannot read' in capsys.readouterr().err
    assert not any((out / name).exists() for name in SMOOTHED_FILES)
