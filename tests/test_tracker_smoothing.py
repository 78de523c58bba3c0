"""The pose filters (blob_tracker.smoothing): no lag at constant velocity, less noise, turns
through a half turn (the joint-space filter); the keypoint filter's published pose is the fit
moved onto the filtered keypoints; the tracker publishes the filtered pose consistently."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from _tracker_scenes import VOXEL_M, voxelise, walk_body
from blob_tracker.smoothing import KeypointFilter, PoseFilter, make_filter
from blob_tracker.tracker import Tracker, TrackerParams
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import load_model
from skeleton_ik.pose import Pose

MODEL = load_model()


def _pose(t, yaw, angles):
    return Pose.for_model(MODEL, angles=MODEL.clamp(angles), root_translation=t,
                          root_rotation=Rotation.from_euler('z', yaw).as_matrix())


def test_constant_velocity_is_followed_without_lag_even_through_a_half_turn():
    f = PoseFilter(MODEL, alpha=0.5, beta=0.2)
    base = MODEL.clamp(np.full(MODEL.num_joints, 0.3))
    for i in range(80):
        # 2 cm, 0.1 rad and 0.01 rad per frame: the yaw crosses pi (a subject turning round)
        measured = _pose([0.02 * i, 0.0, 1.0], 2.0 + 0.1 * i, base + 0.01 * i * (base > 0))
        out = f.update(measured)
    np.testing.assert_allclose(out.root_translation, measured.root_translation, atol=1e-6)
    np.testing.assert_allclose(out.root_rotation, measured.root_rotation, atol=1e-6)
    np.testing.assert_allclose(out.angles, measured.angles, atol=1e-6)
    # and the prediction is the next frame of that motion
    nxt = f.predict()
    np.testing.assert_allclose(nxt.root_translation, [0.02 * 80, 0.0, 1.0], atol=1e-6)


def test_noise_on_a_still_pose_is_reduced():
    rng = np.random.default_rng(4)
    f = PoseFilter(MODEL, alpha=0.8, beta=0.4)
    raw, out = [], []
    for _ in range(2000):
        t = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.01, 3)
        p = f.update(_pose(t, 0.0, np.full(MODEL.num_joints, 0.5)))
        raw.append(t)
        out.append(p.root_translation)
    raw, out = np.array(raw[50:]), np.array(out[50:])
    # the alpha-beta filter's white-noise variance gain (2 a^2 + 2 b - 3 a b) / (a (4 - 2 a - b))
    # (Kalata 1984) is 0.70 at these gains; 5850 samples estimate it to within a few per cent
    gain = np.var(out, axis=0) / np.var(raw, axis=0)
    np.testing.assert_allclose(gain, 0.70, atol=0.07)
    second = np.linalg.norm(np.diff(out, 2, axis=0), axis=1).mean()
    assert second < 0.75 * np.linalg.norm(np.diff(raw, 2, axis=0), axis=1).mean()


def test_gains_are_checked():
    for cls in (PoseFilter, KeypointFilter):
        with pytest.raises(ValueError, match='alpha'):
            cls(MODEL, alpha=0.0, beta=0.1)
        with pytest.raises(ValueError, match='beta'):
            cls(MODEL, alpha=0.5, beta=1.5)
    with pytest.raises(ValueError, match='filter_alpha'):
        TrackerParams(filter_alpha=0.0)
    with pytest.raises(ValueError, match="filter_space must be one of .*'angles'"):
        TrackerParams(filter_space='angles')
    with pytest.raises(ValueError, match='filter space'):
        make_filter('angles', MODEL, 0.8, 0.4)
    assert isinstance(make_filter('joints', MODEL, 0.8, 0.4), PoseFilter)
    assert isinstance(make_filter('keypoints', MODEL, 0.8, 0.4), KeypointFilter)


def _keypoints(pose, model=MODEL):
    return forward_kinematics(model, pose).keypoints()


def test_keypoint_filter_follows_constant_velocity_without_lag():
    f = KeypointFilter(MODEL, alpha=0.5, beta=0.2)
    angles = MODEL.clamp(np.full(MODEL.num_joints, 0.3))
    first = _pose([0.0, 0.0, 1.0], 0.7, angles)
    assert f.update(first) is first          # the first frame publishes its measurement
    for i in range(1, 60):
        measured = _pose([0.02 * i, -0.01 * i, 1.0], 0.7, angles)     # 2.2 cm a frame
        out = f.update(measured)
    np.testing.assert_allclose(_keypoints(out), _keypoints(measured), atol=1e-6)
    np.testing.assert_allclose(out.angles, measured.angles, atol=1e-6)
    f.reset()
    still = _pose([0.0, 0.0, 1.0], 0.0, angles)
    assert f.update(still) is still


def test_keypoint_filter_reduces_noise_and_publishes_the_filtered_keypoints():
    rng = np.random.default_rng(7)
    truth = _pose([0.0, 0.0, 1.0], 0.3, MODEL.clamp(np.full(MODEL.num_joints, 0.4)))
    clean = _keypoints(truth)
    f = KeypointFilter(MODEL, alpha=0.8, beta=0.4)
    raw_err, out_err, raw_k, out_k, reach = [], [], [], [], []
    for _ in range(300):
        angles = MODEL.clamp(truth.angles + rng.normal(0, 0.03, MODEL.num_joints))
        noisy = Pose.for_model(MODEL, angles=angles, root_rotation=truth.root_rotation,
                               root_translation=truth.root_translation + rng.normal(0, 0.005, 3))
        out = f.update(noisy)
        raw_k.append(_keypoints(noisy))
        out_k.append(_keypoints(out))
        raw_err.append(np.linalg.norm(raw_k[-1] - clean, axis=1).mean())
        out_err.append(np.linalg.norm(out_k[-1] - clean, axis=1).mean())
        # the published pose sits on the filtered keypoints, to the projection's residual
        reach.append(np.linalg.norm(out_k[-1] - f._x, axis=1).mean())
    raw_k, out_k = np.array(raw_k[20:]), np.array(out_k[20:])
    assert np.mean(out_err[20:]) < 0.9 * np.mean(raw_err[20:])
    jitter = [np.linalg.norm(np.diff(k, 2, axis=0), axis=-1).mean() for k in (raw_k, out_k)]
    assert jitter[1] < 0.75 * jitter[0]
    assert np.mean(reach[20:]) < 0.2 * np.mean(raw_err[20:])
    MODEL.check_within_limits(out.angles, 'the published angles')


def test_keypoint_filter_takes_a_new_model_between_frames():
    f = KeypointFilter(MODEL, alpha=0.8, beta=0.4)
    pose = _pose([0.0, 0.0, 1.0], 0.0, MODEL.clamp(np.full(MODEL.num_joints, 0.2)))
    f.update(pose)
    longer = MODEL.with_bone_lengths({'l_elbow_flexion': 1.2 * MODEL.lengths[
        MODEL.joint_index('l_elbow_flexion')]})
    f.model = longer
    out = f.update(pose)
    # the filtered keypoints still remember the old forearm; the pose stays in the limits
    longer.check_within_limits(out.angles, 'the published angles')
    for _ in range(40):
        out = f.update(pose)
    np.testing.assert_allclose(_keypoints(out, longer), _keypoints(pose, longer), atol=2e-3)


def test_the_tracker_publishes_the_filtered_pose_and_its_keypoints():
    body = walk_body()
    frames = [voxelise(body, f) for f in (0, 1, 2, 3)]
    params = TrackerParams(voxel_size_m=VOXEL_M, init_raised_arms=False,
                           calibration_frames=0)
    on, off = Tracker(params), Tracker(TrackerParams(**{**params.to_dict(),
                                                        'pose_filter': False}))
    for f, pts in enumerate(frames):
        a = on.update(pts, np.ones(len(pts)), f)
        b = off.update(pts, np.ones(len(pts)), f)
        # the fit is the same either way; only what is published differs
        np.testing.assert_allclose(on.pose.angles, off.pose.angles, atol=1e-9)
        assert b.pose is off.pose
        np.testing.assert_allclose(a.keypoints, forward_kinematics(on.model, a.pose).keypoints(),
                                   atol=1e-12)
        if f == 0:          # the start frame publishes its fit
            np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-12)
    assert not np.allclose(a.keypoints, b.keypoints)
