"""Automatic initialisation on a synthetic frame, the saved-pose start, and the joint states."""

import numpy as np
import pytest

from _tracker_scenes import VOXEL_M, sit_body, voxelise, walk_body
from blob_tracker.blobs import default_layout
from blob_tracker.init import estimate_person
from blob_tracker.joint_state import ROOT_JOINT_NAMES, joint_state_to_pose, pose_to_joint_state
from blob_tracker.tracker import Tracker, TrackerParams
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import load_model
from skeleton_ik.pose import Pose

PARAMS = TrackerParams(voxel_size_m=VOXEL_M)


def test_person_estimate_finds_height_and_facing():
    body = walk_body()
    pts = voxelise(body, 0)
    est = estimate_person(pts, np.ones(len(pts)), VOXEL_M)
    assert est is not None and est.mask.all()
    # the body's top minus its lowest point, to a voxel
    assert abs(est.height_m - body.height(0)) <= VOXEL_M
    # facing: the body's forward is the cross product of its lateral (right -> left hip) and up
    kp = body.keypoints[0]
    lateral = kp[9] - kp[12]
    forward = np.cross(lateral, [0, 0, 1.0])
    forward[2] = 0
    forward /= np.linalg.norm(forward)
    assert est.forward @ forward > np.cos(np.radians(30))


def test_automatic_initialisation_on_a_synthetic_frame():
    body = walk_body()
    pts = voxelise(body, 0)
    tracker = Tracker(PARAMS)
    r = tracker.update(pts, np.ones(len(pts)), 0)
    assert r.state == 'tracking' and r.reinitialised
    err = np.linalg.norm(r.keypoints - body.keypoints[0], axis=1)
    # a different body (capsules on BVH joints) under a 21-joint skeleton scaled from the
    # height alone, 3 cm voxels: 6 cm mean and no keypoint off by more than 15 cm
    assert err.mean() < 0.06, err
    assert err.max() < 0.15, err
    assert r.fit_quality > 0.9
    # the skeleton lies inside the occupied volume: every joint within 1.5 voxels of a voxel
    d = np.linalg.norm(r.joint_positions[:, None] - pts[None], axis=-1).min(axis=1)
    assert np.all(d < 1.5 * VOXEL_M * np.sqrt(3)), d
    names = [b.name for b in r.blobs]
    assert 'head' in names and len(r.bones) == 13
    for key in ('em', 'goals', 'ik', 'realign', 'total'):
        assert key in r.timings_ms
    # the next frames track
    for f in (1, 2, 3):
        pts = voxelise(body, f)
        r = tracker.update(pts, np.ones(len(pts)), f)
        assert r.state == 'tracking' and not r.reinitialised
        assert np.linalg.norm(r.keypoints - body.keypoints[f], axis=1).mean() < 0.06


def test_saved_pose_and_blobs_restart_the_track(tmp_path):
    body = walk_body()
    pts = voxelise(body, 0)
    tracker = Tracker(PARAMS)
    first = tracker.update(pts, np.ones(len(pts)), 0)
    tracker.save_initial(tmp_path / 'pose.yaml', tmp_path / 'blobs.yaml')
    again = Tracker(PARAMS)
    again.load_initial(tmp_path / 'pose.yaml', tmp_path / 'blobs.yaml')
    r = again.update(pts, np.ones(len(pts)), 0)
    assert r.state == 'tracking' and r.reinitialised
    np.testing.assert_allclose(again.model.lengths, tracker.model.lengths, atol=1e-12)
    # a refit of the same frame from the saved fit stays within a couple of centimetres
    assert np.linalg.norm(r.keypoints - first.keypoints, axis=1).mean() < 0.03
    with pytest.raises(ValueError, match='cannot read'):
        Tracker(PARAMS).load_initial(tmp_path / 'missing.yaml')


def test_joint_state_round_trip():
    model = load_model()
    rng = np.random.default_rng(4)
    lo, hi = model.limits.T
    from scipy.spatial.transform import Rotation
    for _ in range(10):
        pose = Pose.for_model(model, angles=rng.uniform(lo, hi),
                              root_translation=rng.normal(size=3),
                              root_rotation=Rotation.random(random_state=rng).as_matrix())
        names, positions = pose_to_joint_state(pose, model)
        assert tuple(names[:6]) == ROOT_JOINT_NAMES and len(names) == 27
        order = rng.permutation(len(names))
        back = joint_state_to_pose([names[i] for i in order], [positions[i] for i in order],
                                   model)
        a = forward_kinematics(model, pose).keypoints()
        b = forward_kinematics(model, back).keypoints()
        np.testing.assert_allclose(b, a, atol=1e-9)
    with pytest.raises(ValueError, match='root_yaw'):
        joint_state_to_pose(names[:5] + names[6:], positions[:5] + positions[6:], model)


def test_params_round_trip_and_errors():
    p = TrackerParams(repeats=2, e_step='hard')
    assert TrackerParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match='unknown tracker parameters'):
        TrackerParams.from_dict({'repeat': 2})
    with pytest.raises(ValueError, match='e_step'):
        TrackerParams(e_step='fuzzy')
    with pytest.raises(ValueError, match='lost_threshold'):
        TrackerParams(lost_threshold=1.5)


def test_calibration_rescales_arms_and_thighs_once():
    body = walk_body()
    # the body is voxelised exactly (no fused visual hull fattening the limbs)
    params = TrackerParams(voxel_size_m=0.02, init_raised_arms=False, calibration_frames=3,
                           calibration_spread=False)   # re-scaled on the third frame
    tracker = Tracker(params)
    frames = [voxelise(body, f, voxel_m=0.02) for f in range(5)]
    tracker.update(frames[0], np.ones(len(frames[0])), 0)
    start = tracker.model
    for f in range(1, 5):
        r = tracker.update(frames[f], np.ones(len(frames[f])), f)
        assert r.state == 'tracking'
    model = tracker.model
    assert model is not start
    ratios = {}
    for name in ('l_shoulder_rotation', 'l_elbow_flexion', 'r_shoulder_rotation',
                 'l_hip_rotation', 'r_hip_rotation', 'l_knee_flexion', 'spine_1'):
        j = model.joint_index(name)
        ratios[name] = model.lengths[j] / start.lengths[j]
    # one ratio for the whole arm, one for both thighs; shanks and trunk untouched
    np.testing.assert_allclose(ratios['l_elbow_flexion'], ratios['l_shoulder_rotation'])
    np.testing.assert_allclose(ratios['r_shoulder_rotation'], ratios['l_shoulder_rotation'])
    np.testing.assert_allclose(ratios['r_hip_rotation'], ratios['l_hip_rotation'])
    assert ratios['l_knee_flexion'] == 1.0 and ratios['spine_1'] == 1.0
    assert 0.75 <= ratios['l_shoulder_rotation'] <= 1.25
    # the procedural walk's body has shorter arms than the height-scaled model: calibration
    # brings the arm closer to the true one, and keeps the thigh within 5 % (true 0.44 m)
    kp = body.keypoints[0]
    true_arm = np.linalg.norm(kp[3] - kp[4]) + np.linalg.norm(kp[4] - kp[5])
    arm = [model.joint_index('l_shoulder_rotation'), model.joint_index('l_elbow_flexion')]
    # one scale for the arm chain (shoulder -> wrist): 0.612 -> 0.575 m, true 0.54 m
    assert (abs(model.lengths[arm].sum() - true_arm)
            < 0.6 * abs(start.lengths[arm].sum() - true_arm))
    true_thigh = np.linalg.norm(kp[9] - kp[10])
    j = model.joint_index('l_hip_rotation')
    assert abs(model.lengths[j] - true_thigh) < 0.05 * true_thigh


def test_ankle_goals_stand_on_the_feet_on_the_floor():
    from blob_tracker.init import ankle_goals
    body = walk_body()
    kp = body.keypoints
    frame = 8                       # the feet on the floor
    pts = voxelise(body, frame)
    est = estimate_person(pts, np.ones(len(pts)), VOXEL_M)
    # the tracker computes the goals for every facing it tries; here: the true facing
    forward = np.cross(kp[frame, 9] - kp[frame, 12], [0, 0, 1.0])
    goals = ankle_goals(pts, est, forward)
    assert goals and set(goals) <= {'l_ankle', 'r_ankle'}
    for name, i in (('l_ankle', 11), ('r_ankle', 14)):
        if name not in goals:
            continue
        # above the true ankle to a few centimetres, at 4.5 % of the height
        assert np.linalg.norm(goals[name][:2] - kp[frame, i, :2]) < 0.08, name
        assert goals[name][2] == pytest.approx(est.floor_z + 0.045 * est.height_m)


def test_initialisation_keeps_the_legs_apart_in_a_lunge():
    # a frame of the walk with the legs far apart: left and right legs must not be exchanged
    body = walk_body()
    kp = body.keypoints
    spread = np.linalg.norm(kp[:, 11] - kp[:, 14], axis=1)
    f = int(np.argmax(spread))
    pts = voxelise(body, f)
    for swap in (False, True):
        tracker = Tracker(TrackerParams(**{**PARAMS.to_dict(), 'init_swap_legs': swap}))
        r = tracker.update(pts, np.ones(len(pts)), 0)
        assert r.state == 'tracking'
        if swap:
            err = np.linalg.norm(r.keypoints[[11, 14]] - kp[f, [11, 14]], axis=1)
            assert np.all(err < 0.1), err


def test_calibration_measures_a_too_long_arm_within_ten_percent():
    # the model's arms are made 20 % too long for the subject; after the calibration frames
    # the arm chain (shoulder -> elbow -> wrist) is compared with the body's (the blob means,
    # the removed calibration_arm_method: blob_mean, missed it by more: docs/tracker_parameters.md)
    base = load_model()
    names = [n for n in base.joint_names if n.endswith(('shoulder_rotation', 'elbow_flexion'))]
    longer = base.with_bone_lengths({n: 1.2 * base.lengths[base.joint_index(n)] for n in names})
    body = walk_body()
    kp = body.keypoints
    truth = float(np.mean([np.linalg.norm(kp[:8, a] - kp[:8, b], axis=1).mean()
                           + np.linalg.norm(kp[:8, b] - kp[:8, c], axis=1).mean()
                           for a, b, c in ((3, 4, 5), (6, 7, 8))]))
    params = TrackerParams(**{**PARAMS.to_dict(), 'voxel_size_m': 0.02, 'calibration_frames': 3,
                              'calibration_spread': False})   # re-scaled on the third frame
    tracker = Tracker(params, model=longer)
    for f in range(5):
        pts = voxelise(body, f, voxel_m=0.02)
        tracker.update(pts, np.ones(len(pts)), f)
    assert not tracker.calibrating                  # calibrated
    m = tracker.model
    chain = float(m.lengths[m.joint_index('l_shoulder_rotation')]
                  + m.lengths[m.joint_index('l_elbow_flexion')])
    assert abs(chain - truth) / truth < 0.1, (chain, truth)


def test_spread_calibration_measures_the_same_arm_one_scale_per_frame():
    from blob_tracker.calibration import ARM_SCALES
    body = walk_body()
    frames = [voxelise(body, f) for f in range(16)]
    lengths, swapped_at = {}, {}
    for spread in (False, True):
        params = TrackerParams(**{**PARAMS.to_dict(), 'calibration_frames': 3,
                                  'calibration_spread': spread, 'init_raised_arms': False})
        tracker = Tracker(params)
        for f, pts in enumerate(frames):
            tracker.update(pts, np.ones(len(pts)), f)
            if tracker.subject is not None and spread not in swapped_at:
                swapped_at[spread] = f      # the re-scaled subject installed on this frame
        assert not tracker.calibrating
        lengths[spread] = np.array(tracker.model.lengths)
    # the same stored frames and the same candidates: the same measured arm
    np.testing.assert_allclose(lengths[True], lengths[False])
    # frames 1-3 calibrate; at once: swapped on frame 3; spread: one scale per frame after it
    assert swapped_at[False] == 3
    assert swapped_at[True] == 3 + len(ARM_SCALES)


def test_shoulder_centres_measured_on_the_hull_are_nearer_the_truth():
    # the height-scaled default model's shoulders miss the procedural walker's by 23 mm on
    # average; one upper-arm radius inside the hull's outer surface they miss by 7 mm
    from blob_tracker.calibration import shoulder_centre
    from occ_msgs_py.topics import KEYPOINT_NAMES
    from skeleton_ik.fk import forward_kinematics
    body = walk_body()
    params = TrackerParams(**{**PARAMS.to_dict(), 'voxel_size_m': 0.02, 'calibration_frames': 0})
    tracker = Tracker(params)
    errors = {'model': [], 'hull': []}
    for f in range(0, 12, 2):
        pts = voxelise(body, f, voxel_m=0.02)
        tracker.update(pts, np.ones(len(pts)), f)
        model = tracker.model
        fk = forward_kinematics(model, tracker.pose)
        chest = model.joint_index('spine_3') + 1
        R, P = fk.joint_rotations[chest], fk.joint_positions[chest]
        for side in 'lr':
            centre = shoulder_centre(model, fk, pts, side, 0.02)
            assert centre is not None                     # the walker's arms hang
            truth = body.keypoints[f, KEYPOINT_NAMES.index(f'{side}_shoulder')]
            prior = model.offsets[model.joint_index(f'{side}_shoulder_flexion')]
            errors['hull'].append(np.linalg.norm(P + R @ centre - truth))
            errors['model'].append(np.linalg.norm(P + R @ prior - truth))
    assert np.mean(errors['hull']) < 0.7 * np.mean(errors['model']), errors


def test_the_point_nearest_to_lines_is_where_they_meet_and_the_prior_where_they_say_nothing():
    from blob_tracker.calibration import nearest_point_to_lines
    centre = np.array([-0.05, 0.19, -0.03])
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(6, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    points = centre + rng.uniform(0.05, 0.2, size=(6, 1)) * dirs   # points along each line
    # lines through one point: that point, with the prior there or the pull made negligible
    np.testing.assert_allclose(nearest_point_to_lines(points, dirs, centre, 1.0), centre,
                               atol=1e-12)
    far = nearest_point_to_lines(points, dirs, np.zeros(3), 1e-9)
    np.testing.assert_allclose(far, centre, atol=1e-8)
    # parallel lines (arms hanging straight down, chest x): across them the mean of the
    # lines, along them the prior's coordinate pulled by nothing else
    down = np.tile([1.0, 0.0, 0.0], (4, 1))
    pts = np.array([[0.3, 0.18, -0.02], [0.1, 0.20, -0.02], [0.2, 0.18, -0.04],
                    [0.0, 0.20, -0.04]])
    prior = np.array([-0.02, 0.1, 0.0])
    got = nearest_point_to_lines(pts, down, prior, 1.0)
    assert got[0] == pytest.approx(prior[0])
    # across: (w * prior + sum of the lines) / (w + n)
    np.testing.assert_allclose(got[1:], (prior[1:] + pts[:, 1:].sum(axis=0)) / 5.0)
    with pytest.raises(ValueError, match='3 points but 4 directions'):
        nearest_point_to_lines(pts[:3], down, prior, 1.0)
    with pytest.raises(ValueError, match='prior_weight'):
        nearest_point_to_lines(pts, down, prior, 0.0)


def test_the_calibration_moves_a_shoulder_put_too_far_forward_back_to_the_arm_axes():
    # the model's shoulders 4 cm in front of the default's (the walker's are at its depth):
    # the upper-arm blob axes pull the depth at least 40 % of the way back and the shoulder
    # keypoints' error falls below 0.7 of the model's (30 -> 16 mm); off, the offsets stay
    from blob_tracker.calibration import with_shoulders
    from occ_msgs_py.topics import KEYPOINT_NAMES
    base = load_model()
    j = base.joint_index('l_shoulder_flexion')
    forward = with_shoulders(base, base.offsets[j] + np.array([0.0, 0.0, -0.04]))
    body = walk_body()
    frames = [voxelise(body, f, voxel_m=0.02) for f in range(16)]
    kp = [KEYPOINT_NAMES.index('l_shoulder'), KEYPOINT_NAMES.index('r_shoulder')]
    errors, depth = {}, {}
    for on in (False, True):
        tracker = Tracker(TrackerParams(voxel_size_m=0.02, calibration_frames=3,
                                        calibration_spread=False,
                                        calibration_shoulder_axes=on), model=forward)
        err = []
        for f, pts in enumerate(frames):
            r = tracker.update(pts, np.ones(len(pts)), f)
            assert r.state == 'tracking'
            if f >= 12:                              # calibrated on frame 3
                err.append(np.linalg.norm(r.keypoints[kp] - body.keypoints[f, kp], axis=1))
        assert tracker.subject is not None
        errors[on] = float(np.mean(err))
        offsets = tracker.model.offsets
        depth[on] = offsets[j, 2]
        # both sides alike, the width the model's
        np.testing.assert_allclose(offsets[base.joint_index('r_shoulder_flexion')],
                                   offsets[j] * [1.0, -1.0, 1.0])
        assert offsets[j, 1] == pytest.approx(forward.offsets[j, 1] * tracker.model.height_m
                                              / forward.height_m)
    scale = tracker.model.height_m / forward.height_m
    assert depth[False] == pytest.approx(forward.offsets[j, 2] * scale)
    assert depth[True] > depth[False] + 0.4 * 0.04 * scale, depth
    assert errors[True] < 0.7 * errors[False], errors


def test_automatic_initialisation_on_a_coarse_4_cm_grid():
    """At 4 cm voxels the person-finding cells (cluster_cell_m, 4 cm) were the voxels
    themselves: float32 centres on cell edges fell two to a cell and left gaps, the person
    broke into pieces and the tracker searched for ever. The cells are now at least two
    voxels when they would be no larger than one."""
    import dataclasses

    body = walk_body()
    params = dataclasses.replace(PARAMS, voxel_size_m=0.04)
    tracker = Tracker(params)
    states = []
    for f in range(3):
        # float32, as a PointCloud2 carries them, on a lattice off the origin as the fusion's
        pts = voxelise(body, f, voxel_m=0.04, offset=(0.02, 0.02, 0.0)).astype(np.float32)
        r = tracker.update(pts.astype(np.float64), np.ones(len(pts)), f)
        states.append(r.state)
    assert states == ['tracking'] * 3, states
    assert np.linalg.norm(r.keypoints - body.keypoints[2], axis=1).mean() < 0.10


def _bone_blob(start, direction, length, sigma_along=0.08, sigma_across=0.03):
    """The mean and covariance of a blob half-way along a bone."""
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    cov = sigma_across ** 2 * np.eye(3) + (sigma_along ** 2 - sigma_across ** 2) * np.outer(d, d)
    return np.asarray(start, dtype=float) + 0.5 * length * d, cov


def test_the_elbow_is_where_the_arm_blob_axes_meet_and_only_at_a_bend():
    from blob_tracker.goals import corner_from_axes
    shoulder = np.array([0.1, 0.2, 1.4])
    elbow = shoulder + 0.3 * np.array([0.0, 0.0, -1.0])
    upper = _bone_blob(shoulder, [0.0, 0.0, -1.0], 0.3)
    bent = _bone_blob(elbow, [1.0, 0.0, -0.3], 0.25)
    np.testing.assert_allclose(corner_from_axes(*upper, *bent), elbow, atol=1e-9)
    # a straight (or nearly straight) arm has no corner; axes that miss each other say nothing
    assert corner_from_axes(*upper, *_bone_blob(elbow, [0.1, 0.0, -1.0], 0.25)) is None
    off = _bone_blob(elbow + [0.0, 0.05, 0.0], [1.0, 0.0, -0.3], 0.25)
    assert corner_from_axes(*upper, *off) is None


def test_the_measured_upper_arm_splits_the_searched_arm():
    from blob_tracker.calibration import ELBOW_MIN_MEASURES, SubjectCalibration
    model = load_model().scaled(1.75)
    calibration = SubjectCalibration(TrackerParams(), model, default_layout(model))
    upper = float(model.lengths[model.joint_index('l_shoulder_rotation')])
    calibration._upper_arms = [1.1 * upper] * (ELBOW_MIN_MEASURES - 1)
    assert calibration._arm_split(0.95) is None
    calibration._upper_arms += [1.1 * upper, 5.0]      # the median ignores an outlier
    # the upper arm measured, the forearm the searched ratio
    assert calibration._arm_split(0.95) == {'upper_arm': pytest.approx(1.1), 'forearm': 0.95}
    # each ratio stays within the calibration's bounds
    calibration._upper_arms = [2.0 * upper] * ELBOW_MIN_MEASURES
    assert calibration._arm_split(0.5) == {'upper_arm': 1.25, 'forearm': 0.75}


def test_the_calibration_splits_the_arm_where_the_elbows_bend_and_only_when_asked():
    body = sit_body()                        # the seated motion bends the elbows
    frames = [voxelise(body, f, voxel_m=0.02) for f in range(8)]
    true_upper = float(np.median(np.linalg.norm(body.keypoints[:, 3] - body.keypoints[:, 4],
                                                axis=1)))
    arms = {}
    for on in (False, True):
        tracker = Tracker(TrackerParams(voxel_size_m=0.02, calibration_frames=3,
                                        calibration_elbows=on, calibration_spread=False))
        for f, pts in enumerate(frames):
            assert tracker.update(pts, np.ones(len(pts)), f).state == 'tracking'
        assert tracker._calibration is None          # calibrated
        m = tracker.model
        arms[on] = (m.lengths[m.joint_index('l_shoulder_rotation')],
                    m.lengths[m.joint_index('l_elbow_flexion')])
    # the split moves the upper arm alone (measured within 6 % of the truth: 305 mm against
    # 290; 302 before the tracked frames stiffened the spine) and leaves the forearm at the
    # searched ratio
    assert arms[True][0] != arms[False][0]
    assert arms[True][1] == pytest.approx(arms[False][1])
    assert abs(arms[True][0] - true_upper) < 0.06 * true_upper


def test_the_ankle_is_an_ankle_height_up_the_shanks_column_where_the_foot_stands():
    from blob_tracker.calibration import ankle_on_column
    from blob_tracker.init import ANKLE_HEIGHT_RATIO
    model = load_model().scaled(1.75)
    fk = forward_kinematics(model, Pose.for_model(model, model.zero_angles()))
    knee = fk.pivot_positions[model.joint_index('l_knee_flexion') + 1]   # the shank hangs
    v = 0.02
    floor = -0.88                     # the sole under the heel, 2 cm past the bone's end
    lattice = np.stack(np.meshgrid(np.arange(-0.1, 0.1, v) + v / 2,
                                   np.arange(-0.1, 0.1, v) + v / 2,
                                   np.arange(floor, knee[2], v) + v / 2, indexing='ij'),
                       axis=-1).reshape(-1, 3) + [knee[0], knee[1], 0.0]
    column = lattice[np.linalg.norm(lattice[:, :2] - knee[:2], axis=1) < 0.045]
    ankle = ankle_on_column(model, fk, column, 'l', v)
    np.testing.assert_allclose(ankle, [knee[0], knee[1], floor + ANKLE_HEIGHT_RATIO * 1.75],
                               atol=1e-9)
    # a foot in the air (the lowest voxel is another's), a bent knee, too few voxels: nothing
    assert ankle_on_column(model, fk, np.vstack([column, [[0.3, -0.1, floor - 0.05]]]), 'l',
                           v) is None
    angles = model.zero_angles()
    angles[model.joint_index('l_knee_flexion')] = 0.8
    bent = forward_kinematics(model, Pose.for_model(model, angles))
    assert ankle_on_column(model, bent, column, 'l', v) is None
    assert ankle_on_column(model, fk, column[column[:, 2] < floor + v][:9], 'l', v) is None


def test_the_shank_is_the_median_measure_less_the_knees_move_with_the_thigh():
    from blob_tracker.calibration import SHANK_MIN_MEASURES, SubjectCalibration
    model = load_model().scaled(1.75)
    calibration = SubjectCalibration(TrackerParams(), model, default_layout(model))
    thigh = float(model.lengths[model.joint_index('l_hip_rotation')])
    shank = float(model.lengths[model.joint_index('l_knee_flexion')])
    calibration._shanks = [1.1 * shank] * (SHANK_MIN_MEASURES - 1)
    assert calibration._shank_ratio(1.0) is None
    calibration._shanks += [1.1 * shank, 5.0]          # the median ignores an outlier
    assert calibration._shank_ratio(1.0) == pytest.approx(1.1)
    # a thigh re-scaled by 1.05 lowers the knee by 0.05 thighs: the shank is that much shorter
    assert calibration._shank_ratio(1.05) == pytest.approx(1.1 - 0.05 * thigh / shank)
    calibration._shanks = [3.0 * shank] * SHANK_MIN_MEASURES
    assert calibration._shank_ratio(1.0) == 1.25


def test_the_calibration_measures_the_shanks_of_feet_on_the_floor_and_only_when_asked():
    from occ_msgs_py.topics import KEYPOINT_NAMES
    knee, ankle = KEYPOINT_NAMES.index('l_knee'), KEYPOINT_NAMES.index('l_ankle')
    shanks = {}
    for name, body in (('sit', sit_body()), ('walk', walk_body())):
        true = float(np.median(np.linalg.norm(body.keypoints[:, knee] - body.keypoints[:, ankle],
                                              axis=1)))
        for on in (False, True):
            tracker = Tracker(TrackerParams(voxel_size_m=0.02, calibration_frames=3,
                                            calibration_shanks=on, calibration_spread=False))
            for f in range(8):
                pts = voxelise(body, f, voxel_m=0.02)
                assert tracker.update(pts, np.ones(len(pts)), f).state == 'tracking'
                if f == 0:
                    assert tracker.subject is None       # measuring
            assert tracker._calibration is None          # calibrated
            assert ('shank' in tracker.subject.ratios) == (on and name == 'sit')
            m = tracker.model
            shanks[name, on] = float(m.lengths[m.joint_index('l_knee_flexion')])
        shanks[name, 'truth'] = true
    # seated, the shanks stand on the feet: measured within 2 % of the truth (434 mm against
    # 430), where the height-scaled model's is 450
    assert abs(shanks['sit', True] - shanks['sit', 'truth']) < 0.02 * shanks['sit', 'truth']
    assert abs(shanks['sit', False] - shanks['sit', 'truth']) > 0.03 * shanks['sit', 'truth']
    # the procedural walker walks on its toes: no heel on the floor, the model's shank is kept
    assert shanks['walk', True] == shanks['walk', False]


def test_the_pelvis_keypoint_follows_the_lower_trunk_not_the_roots_tilt():
    """The voxels fix the root's forward tilt plus the lumbar flexion, not how they share it:
    a root tilted forward under a lumbar joint bent back as far leaves every bone where it was,
    and the reported pelvis keypoint stays too (attached to the root it swung 3.6 cm)."""
    import dataclasses

    from scipy.spatial.transform import Rotation

    from blob_tracker.init import PELVIS_KEYPOINT_JOINT, subject_model

    base = load_model()
    model = subject_model(base, 1.6, 0.07, 0.02)
    pelvis = model.keypoint_index('pelvis')
    assert model.joint_names[model.keypoint_frames[pelvis]] == PELVIS_KEYPOINT_JOINT
    rest = forward_kinematics(model, Pose.for_model(model, model.zero_angles()))
    # at rest: 0.07 of the height above the hip mid-point (the root), 0.02 of it behind
    np.testing.assert_allclose(rest.keypoints()[pelvis] - rest.joint_positions[0],
                               [-0.032, 0.0, 0.112], atol=1e-12)
    lumbar = model.joint_index(PELVIS_KEYPOINT_JOINT)
    angles = model.zero_angles()
    angles[lumbar] = -0.3
    tilted = Pose.for_model(model, angles,
                            root_rotation=Rotation.from_rotvec([0.0, 0.3, 0.0]).as_matrix())
    fk = forward_kinematics(model, tilted)
    np.testing.assert_allclose(fk.joint_positions[lumbar + 1:lumbar + 3],
                               rest.joint_positions[lumbar + 1:lumbar + 3], atol=1e-12)
    np.testing.assert_allclose(fk.keypoints()[pelvis], rest.keypoints()[pelvis], atol=1e-12)
    # the whole trunk tilted (the lumbar joint straight): the keypoint tilts with it
    whole = forward_kinematics(model, tilted.replace(angles=model.zero_angles()))
    swung = np.linalg.norm(whole.keypoints()[pelvis] - rest.keypoints()[pelvis])
    assert 0.03 < swung < 0.04
    # a model without that joint keeps the keypoint on the root
    other = dataclasses.replace(base, joint_names=tuple(
        'lumbar' if n == PELVIS_KEYPOINT_JOINT else n for n in base.joint_names))
    plain = subject_model(other, 1.6, 0.07, 0.02)
    assert plain.keypoint_frames[pelvis] == -1
    np.testing.assert_allclose(plain.keypoint_offsets[pelvis], [-0.032, 0.0, 0.112])
