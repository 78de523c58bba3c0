"""The tracker's parts on their own: the frame's voxels, one fit, the arm check, the calibration."""

import dataclasses
import math

import numpy as np
import pytest

from _tracker_scenes import VOXEL_M, sit_body, voxelise, walk_body
from blob_tracker.arms import ARM_HYPOTHESES, ARM_JOINTS, best_arms, check_arms
from blob_tracker.blobs import BlobLayout, default_layout, realign
from blob_tracker.calibration import rescaled_limbs
from blob_tracker.fit import Fitter, FrameVoxels
from blob_tracker.init import seated_height_ratio
from blob_tracker.startup import automatic_start
from blob_tracker.tracker import (
    CROSSED_ADDUCTION_RAD,
    STRAIGHT_KNEE_RAD,
    Tracker,
    TrackerParams,
    crossed_leg_probes,
    straight_leg_probes,
)
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import load_model, model_from_dict
from skeleton_ik.pose import Pose

PARAMS = TrackerParams(voxel_size_m=VOXEL_M, init_raised_arms=False)


def test_frame_voxels_merge_the_cells_and_scale_min_voxels():
    pts = voxelise(walk_body(), 0, voxel_m=0.02)
    w = np.full(len(pts), 0.8)
    voxels = FrameVoxels.prepare(pts, w, PARAMS)
    m = voxels.em_points.shape[0]
    assert 0 < m < len(pts)
    np.testing.assert_allclose(voxels.em_weights.sum(), w.sum())
    assert voxels.min_voxels == PARAMS.min_voxels * m / len(pts)
    # 0 runs EM on every voxel; so does an empty frame
    every = FrameVoxels.prepare(pts, w, TrackerParams(em_cell_m=0.0))
    assert every.em_points is pts and every.min_voxels == PARAMS.min_voxels
    empty = FrameVoxels.prepare(np.zeros((0, 3)), np.zeros(0), PARAMS)
    assert empty.em_points.shape == (0, 3)


def test_the_start_and_a_refit_explain_the_frame():
    body = walk_body()
    pts = voxelise(body, 0)
    start = automatic_start(PARAMS, load_model(), pts, np.ones(len(pts)))
    assert start is not None and start.fitter.layout is start.layout
    err = np.linalg.norm(start.fit.fk.keypoints() - body.keypoints[0], axis=1)
    assert err.mean() < 0.06, err
    # a fresh fitter refits the same frame from the start's pose and stays on it
    fitter = Fitter(PARAMS, start.model, start.layout)
    voxels = FrameVoxels.prepare(pts, np.ones(len(pts)), PARAMS)
    again = fitter.fit(voxels, start.fit.pose, 2)
    assert again.em is not None and again.means.shape == (start.layout.num_blobs, 3)
    moved = np.linalg.norm(again.fk.keypoints() - start.fit.fk.keypoints(), axis=1)
    assert moved.mean() < 0.02, moved
    assert automatic_start(PARAMS, load_model(), np.zeros((0, 3)), np.zeros(0)) is None


def _flexion(start, name):
    return start.fit.pose.angles[start.model.joint_index(name)]


def test_a_seated_person_starts_seated_and_a_standing_one_standing():
    """The seated trial (init_seated) wins on a seated body, hips and knees bent, its height
    from the seated extent; on the walk the standing start stays; off, a seated body gets the
    standing start's wrong height."""
    body = sit_body()
    pts = voxelise(body, 0)
    start = automatic_start(PARAMS, load_model(), pts, np.ones(len(pts)))
    assert start.seated
    for side in 'lr':
        assert abs(_flexion(start, f'{side}_hip_flexion') - math.pi / 2) < 0.35
        assert abs(_flexion(start, f'{side}_knee_flexion') - math.pi / 2) < 0.35
    err = np.linalg.norm(start.fit.fk.keypoints() - body.keypoints[0], axis=1)
    assert err.mean() < 0.06, err
    truth_h = walk_body().height(0)          # the same procedural subject, standing
    assert abs(start.model.height_m - truth_h) < 0.1 * truth_h
    standing = automatic_start(dataclasses.replace(PARAMS, init_seated=False), load_model(),
                               pts, np.ones(len(pts)))
    assert standing.model.height_m < 0.85 * truth_h      # the seated extent taken as height
    assert not standing.seated
    walk = walk_body()
    wpts = voxelise(walk, 0)
    both = automatic_start(PARAMS, load_model(), wpts, np.ones(len(wpts)))
    assert not both.seated
    assert abs(both.model.height_m - walk.height(0)) < 0.05 * walk.height(0)
    tracker = Tracker(PARAMS)
    assert tracker.start_kind == ''
    tracker.update(pts, np.ones(len(pts)), 0)
    assert tracker.start_kind == 'seated'
    tracker.update(wpts, np.ones(len(wpts)), 1)
    tracker.reset()
    tracker.update(wpts, np.ones(len(wpts)), 2)
    assert tracker.start_kind == 'standing'
    assert max(_flexion(both, 'l_knee_flexion'), _flexion(both, 'r_knee_flexion')) < 0.8


def test_seated_height_ratio_is_the_models_proportion():
    model = load_model()
    ratio = seated_height_ratio(model)
    assert 0.7 < ratio < 0.8              # anthropometric seated extent: about 3/4 of the height
    assert seated_height_ratio(model.scaled(1.4)) == pytest.approx(ratio)


def _stock_arms(model, pose, arm):
    """The angles of the joints ``arm`` in each of :data:`ARM_HYPOTHESES` from ``pose``
    (clamped into the limits), as tuples."""
    stock = []
    for hyp in ARM_HYPOTHESES:
        trial = np.array(pose.angles)
        trial[arm] = hyp
        stock.append(tuple(model.clamp(trial)[arm]))
    return stock


def test_best_arms_puts_a_folded_arm_back_to_a_stock_pose():
    body = walk_body()
    pts = voxelise(body, 0)
    start = automatic_start(PARAMS, load_model(), pts, np.ones(len(pts)))
    model, layout, pose = start.model, start.layout, start.fit.pose
    angles = np.array(pose.angles)
    left = [model.joint_index(f'l_{j}') for j in ARM_JOINTS]
    angles[left] = (0.3, -0.3, 0.0, 2.5)                 # folded against the chest
    folded = pose.replace(angles=model.clamp(angles))
    fixed = best_arms(model, layout, pts, np.ones(len(pts)), folded, PARAMS.gate)
    assert tuple(fixed.angles[left]) in _stock_arms(model, folded, left)
    # the wrist back near the body's (the fold put it on the chest)
    wrist = 5                                   # l_wrist in KEYPOINT_NAMES
    err = {name: np.linalg.norm(forward_kinematics(model, p).keypoints()[wrist]
                                - body.keypoints[0, wrist]) for name, p in
           (('folded', folded), ('fixed', fixed))}
    assert err['fixed'] < 0.5 * err['folded'], err
    # the root is never touched; no voxels, no change
    np.testing.assert_array_equal(fixed.root_translation, folded.root_translation)
    assert best_arms(model, layout, np.zeros((0, 3)), np.zeros(0), folded, 3.5) is folded


def test_best_arms_never_keeps_a_forearm_inside_the_trunk():
    from blob_tracker.arms import _forearm_in_trunk, _setup
    body = walk_body()
    pts = voxelise(body, 0)
    start = automatic_start(PARAMS, load_model(), pts, np.ones(len(pts)))
    model, layout, pose = start.model, start.layout, start.fit.pose
    setup = _setup(model, layout)
    left = [model.joint_index(f'l_{j}') for j in ARM_JOINTS]

    def inside(p):
        fk = forward_kinematics(model, p)
        e = setup.forearms[0]
        return bool(_forearm_in_trunk(fk.pivot_positions[None, e], fk.joint_positions[None, e],
                                      fk.joint_positions[setup.trunk],
                                      PARAMS.arm_trunk_clearance_m * setup.scale)[0])

    angles = np.array(pose.angles)
    angles[left] = (0.0, 0.0, 1.4, 2.0)     # turned in, bent: the forearm across the belly
    folded = pose.replace(angles=model.clamp(angles))
    assert inside(folded) and not inside(pose)
    # without the hanging forearm's and hand's voxels the classification score keeps the
    # forearm in the trunk's voxels; the clearance puts the arm back to a stock pose outside
    elbow, wrist = body.keypoints[0, 4], body.keypoints[0, 5]
    d = pts - elbow
    t = np.clip(d @ (wrist - elbow) / np.sum((wrist - elbow) ** 2), 0.0, 1.6)
    rest = pts[np.linalg.norm(d - t[:, None] * (wrist - elbow), axis=1) > 0.07]
    kept = best_arms(model, layout, rest, np.ones(len(rest)), folded, PARAMS.gate, 0.0)
    assert inside(kept)
    fixed = best_arms(model, layout, rest, np.ones(len(rest)), folded, PARAMS.gate,
                      PARAMS.arm_trunk_clearance_m)
    assert not inside(fixed)
    assert tuple(fixed.angles[left]) in _stock_arms(model, folded, left)


def _started(frame: int, params: TrackerParams = PARAMS):
    """The walk's voxels at ``frame`` and the automatic start on them: ``(body, points, model,
    layout, pose)``."""
    body = walk_body()
    pts = voxelise(body, frame)
    start = automatic_start(params, load_model(), pts, np.ones(len(pts)))
    return body, pts, start.model, start.layout, start.fit.pose


def test_check_arms_names_each_arms_runner_up():
    body, pts, model, layout, pose = _started(0)
    left = [model.joint_index(f'l_{j}') for j in ARM_JOINTS]
    angles = np.array(pose.angles)
    angles[left] = (0.3, -0.3, 0.0, 2.5)                 # folded against the chest
    folded = pose.replace(angles=model.clamp(angles))
    check = check_arms(model, layout, pts, np.ones(len(pts)), folded, PARAMS.gate,
                       PARAMS.arm_trunk_clearance_m)
    # the same pose as best_arms, and a runner-up per arm
    np.testing.assert_array_equal(check.pose.angles,
                                  best_arms(model, layout, pts, np.ones(len(pts)), folded,
                                            PARAMS.gate, PARAMS.arm_trunk_clearance_m).angles)
    assert len(check.runners_up) == 2 and all(r is not None for r in check.runners_up)
    # the left arm's winner is a stock pose; its runner-up is another stock pose or the start
    won = tuple(check.pose.angles[left])
    second = tuple(model.clamp(_with(folded, left, check.runners_up[0]))[left])
    assert won in _stock_arms(model, folded, left) and second != won
    assert second in _stock_arms(model, folded, left) + [tuple(folded.angles[left])]
    # as the limb probes take them: each arm's joints and angles
    probes = check.probes(model)
    assert [list(j) for j, _ in probes] == [left, [model.joint_index(f'r_{j}')
                                                  for j in ARM_JOINTS]]
    np.testing.assert_array_equal(probes[0][1], check.runners_up[0])
    # no voxels: the start, and nothing to probe
    empty = check_arms(model, layout, np.zeros((0, 3)), np.zeros(0), folded, PARAMS.gate)
    assert empty.pose is folded and empty.runners_up == (None, None)
    assert empty.probes(model) == []


def _with(pose, joints, values):
    angles = np.array(pose.angles)
    angles[joints] = values
    return angles


def test_a_leg_probe_unfolds_a_knee_the_plain_fit_keeps_folded():
    body, pts, model, layout, pose = _started(10)
    voxels = FrameVoxels.prepare(pts, np.ones(len(pts)), PARAMS)
    knee = model.joint_index('l_knee_flexion')
    folded = pose.replace(angles=model.clamp(_with(pose, [knee], [2.0])))
    probes = straight_leg_probes(model, folded)
    # each leg's hip angles as the start has them, the knee straight
    for (joints, angles), side in zip(probes, 'lr', strict=True):
        assert [model.joint_names[j] for j in joints] == [
            f'{side}_hip_flexion', f'{side}_hip_abduction', f'{side}_hip_rotation',
            f'{side}_knee_flexion']
        np.testing.assert_array_equal(angles[:3], folded.angles[joints[:3]])
        assert angles[3] == STRAIGHT_KNEE_RAD
    ankle = 11                                       # l_ankle in KEYPOINT_NAMES

    def ankle_error(fit):
        return float(np.linalg.norm(fit.fk.keypoints()[ankle] - body.keypoints[10, ankle]))

    plain = Fitter(PARAMS, model, layout).fit(voxels, folded, PARAMS.repeats)
    probed, winner = Fitter(PARAMS, model, layout).fit_probes(
        voxels, folded, probes, PARAMS.repeats, PARAMS.probe_repeats)
    assert ankle_error(plain) > 0.3                  # the fold stays: the foot up behind
    assert winner == 0 and ankle_error(probed) < 0.08, (ankle_error(probed), winner)


def test_crossed_legs_are_probed_uncrossed():
    body, pts, model, layout, pose = _started(10)
    voxels = FrameVoxels.prepare(pts, np.ones(len(pts)), PARAMS)
    joints = [model.joint_index(f'{side}_{n}') for side in 'lr'
              for n in ('hip_abduction', 'hip_rotation', 'knee_flexion')]
    # a wrong start's legs: both hips adducted to the limit, turned in, the knees bent
    crossed = pose.replace(angles=model.clamp(_with(pose, joints, [-0.5, 0.6, 0.8] * 2)))
    assert crossed_leg_probes(model, pose) == []                # the start's legs do not cross
    one = pose.replace(angles=model.clamp(_with(pose, joints[:1], [-0.5])))
    assert crossed_leg_probes(model, one) == []                 # one adducted hip is no cross
    (probe,) = crossed_leg_probes(model, crossed)
    assert [model.joint_names[j] for j in probe[0]] == [
        'l_hip_abduction', 'l_hip_rotation', 'l_knee_flexion',
        'r_hip_abduction', 'r_hip_rotation', 'r_knee_flexion']
    np.testing.assert_array_equal(probe[1], [0.0, 0.0, STRAIGHT_KNEE_RAD] * 2)
    assert CROSSED_ADDUCTION_RAD < 0.5
    knees = [10, 13]                                 # l_knee, r_knee in KEYPOINT_NAMES

    def knee_error(fit):
        return float(np.linalg.norm(fit.fk.keypoints()[knees] - body.keypoints[10, knees],
                                    axis=1).max())

    plain = Fitter(PARAMS, model, layout).fit(voxels, crossed, PARAMS.repeats)
    probed, winner = Fitter(PARAMS, model, layout).fit_probes(
        voxels, crossed, [probe], PARAMS.repeats, PARAMS.probe_repeats)
    # on these clean voxels the plain fit uncrosses the legs in part (knees 58 mm off); the
    # probe's fit, uncrossed from the start, wins and lands within 30 mm
    assert winner == 0, winner
    assert knee_error(probed) < 0.75 * knee_error(plain), (knee_error(probed), knee_error(plain))
    assert knee_error(probed) < 0.04


def test_fit_probes_is_the_plain_fit_without_probes_and_the_winners_fit_with():
    # no restart kicks: two fitters given the same starts give the same fits
    params = dataclasses.replace(PARAMS, ccd_restarts=0)
    _, pts, model, layout, pose = _started(10, params)
    voxels = FrameVoxels.prepare(pts, np.ones(len(pts)), params)
    knee = model.joint_index('l_knee_flexion')
    folded = pose.replace(angles=model.clamp(_with(pose, [knee], [2.0])))
    probes = straight_leg_probes(model, folded)
    plain = Fitter(params, model, layout).fit(voxels, folded, 4)
    for k, listed in ((0, probes), (2, [])):
        fit, winner = Fitter(params, model, layout).fit_probes(voxels, folded, listed, 4, k)
        assert winner == -1
        np.testing.assert_array_equal(fit.pose.angles, plain.pose.angles)
    # two repeats from each start, then the rest from the winner's: the same as fitting the
    # winner's start alone (the first two repeats, then two more)
    fit, winner = Fitter(params, model, layout).fit_probes(voxels, folded, probes, 4, 2)
    assert winner == 0
    joints, angles = probes[0]
    alone = Fitter(params, model, layout)
    half = alone.fit(voxels, folded.replace(angles=model.clamp(_with(folded, joints, angles))),
                     2)
    rest = alone.fit(voxels, half.pose, 2)
    np.testing.assert_array_equal(fit.pose.angles, rest.pose.angles)
    np.testing.assert_array_equal(fit.pose.root_translation, rest.pose.root_translation)
    # a probe count above the repeats compares the finished fits
    whole, _ = Fitter(params, model, layout).fit_probes(voxels, folded, probes, 4, 9)
    np.testing.assert_array_equal(whole.pose.angles, Fitter(params, model, layout).fit(
        voxels, folded.replace(angles=model.clamp(_with(folded, joints, angles))),
        4).pose.angles)


def test_rescaled_limbs_stretch_the_bone_blobs_and_move_the_hands():
    model = load_model()
    layout = default_layout(model)
    longer, stretched = rescaled_limbs(model, layout, {'arm': 1.2})
    for name in ('l_shoulder_rotation', 'r_elbow_flexion'):
        j = model.joint_index(name)
        np.testing.assert_allclose(longer.lengths[j], 1.2 * model.lengths[j])
    j = model.joint_index('l_hip_rotation')
    assert longer.lengths[j] == model.lengths[j]
    # the hand blob stays at the same place past the (longer) forearm's end
    k = layout.names.index('l_hand')
    e = model.joint_index('l_elbow_flexion')
    assert layout.joints[k] == e
    np.testing.assert_allclose(stretched.attach[k, 0] - longer.lengths[e],
                               layout.attach[k, 0] - model.lengths[e])
    k = layout.names.index('l_upper_arm')
    np.testing.assert_allclose(stretched.sigmas[k, 0], 1.2 * layout.sigmas[k, 0])
    np.testing.assert_allclose(stretched.attach[k, 0], 1.2 * layout.attach[k, 0])
    # a limb left out of the ratios is unchanged
    same, kept = rescaled_limbs(model, layout, {})
    np.testing.assert_array_equal(same.lengths, model.lengths)
    np.testing.assert_array_equal(kept.sigmas, layout.sigmas)


def test_check_points_coerces_or_names_what_is_wrong():
    from blob_tracker.blobs import check_points

    p, w = check_points([[0.0, 1.0, 2.0]], [[0.5]])
    assert p.shape == (1, 3) and w.shape == (1,) and p.flags.c_contiguous
    for empty in ([], np.zeros((0, 3)), np.zeros((0,))):
        p, w = check_points(empty, [])
        assert p.shape == (0, 3) and w.shape == (0,)
    p, w = check_points(np.zeros((0, 3)), np.zeros(0))
    assert p.shape == (0, 3) and w.shape == (0,)
    # weights exactly 0 and 1 are probabilities
    check_points(np.zeros((2, 3)), [0.0, 1.0])
    cases = [((np.zeros((4, 2)), np.ones(4)), r'points must have shape \(N, 3\), got \(4, 2\)'),
             ((np.zeros((2, 2, 3)), np.ones(2)), r'points must have shape \(N, 3\)'),
             ((np.zeros((3,)), np.ones(1)), r'points must have shape \(N, 3\)'),
             ((np.zeros((4, 3)), np.ones(3)), r'weights must have shape \(4,\) like points, got '
                                              r'\(3,\)'),
             ((np.full((2, 3), np.nan), np.ones(2)), 'NaN or infinity'),
             ((np.zeros((2, 3)), [0.5, 1.5]), r'in \[0, 1\]'),
             ((np.zeros((2, 3)), [-0.1, 0.5]), r'in \[0, 1\]'),
             ((np.zeros((2, 3)), [np.nan, 0.5]), r'in \[0, 1\]')]
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            check_points(*args)


def test_arm_scores_are_the_classification_log_likelihood_of_each_hypothesis():
    # the kernel evaluates the unmoved blobs once per voxel: the same scores as scoring every
    # hypothesis's blobs on their own
    from blob_tracker.arms import _arm_scores
    from blob_tracker.em import classification_log_likelihood

    rng = np.random.default_rng(40)
    k, h = 7, 4
    pts = rng.uniform(-0.5, 0.5, size=(300, 3))
    w = rng.uniform(0.1, 1.0, size=300)
    sig = rng.uniform(0.05, 0.2, size=(k, 3))
    means = rng.uniform(-0.4, 0.4, size=(k, 3))
    inv = np.array([np.diag(s ** -2.0) for s in sig])
    logdets = np.sum(np.log(sig ** 2), axis=1)
    moving = np.array([False, True, True, False, False, True, False])
    h_means = np.repeat(means[None], h, axis=0)
    h_means[:, moving] += rng.normal(scale=0.2, size=(h, int(moving.sum()), 3))
    h_inv = np.repeat(inv[None], h, axis=0)
    log_c = -2.0
    scores = np.empty(h + 1)
    shoulder = np.array([0.1, 0.0, 0.0])
    _arm_scores(pts, w, shoulder, 0.4 ** 2, means, inv, logdets, moving, h_means, h_inv, log_c,
                scores)
    near = np.sum((pts - shoulder) ** 2, axis=1) <= 0.4 ** 2
    assert 0 < near.sum() < len(pts)
    expect = [classification_log_likelihood(pts[near], w[near], m, None, log_c, (i, logdets))
              for m, i in [(means, inv)] + list(zip(h_means, h_inv, strict=True))]
    np.testing.assert_allclose(scores, expect, rtol=1e-12)


def _two_blobs(**changes):
    fields = dict(names=('a', 'b'), joints=np.array([0, 1]), attach=np.zeros((2, 3)),
                  sigmas=np.full((2, 3), 0.05), roles=('bone', 'absorber'))
    fields.update(changes)
    return BlobLayout(**fields)


def test_blob_layout_names_each_wrong_shape_and_size():
    """BlobLayout's checks, one fault at a time (so that each condition of the shape test
    counts on its own, not only together): the message names the sizes expected and got, the
    roles, the blob and its sigmas. Sigma 0 is refused (positive means > 0), a sigma of 0.5 m
    is valid (no bound at 1 m), NaN and infinity are refused although NaN <= 0 is False."""
    _two_blobs()
    _two_blobs(sigmas=np.full((2, 3), 0.5), joints=[0.0, 1.0], attach=[[0, 0, 0]] * 2)
    need = r'BlobLayout: 2 names need joints \(2,\), attach \(2, 3\) and sigmas \(2, 3\); got '
    cases = [
        (dict(joints=np.array([0, 1, 2])), need + r'\(3,\), \(2, 3\), \(2, 3\)$'),
        (dict(joints=np.array([[0, 1]])), need + r'\(1, 2\), \(2, 3\), \(2, 3\)$'),
        (dict(attach=np.zeros((2, 2))), need + r'\(2,\), \(2, 2\), \(2, 3\)$'),
        (dict(attach=np.zeros((3, 3))), need + r'\(2,\), \(3, 3\), \(2, 3\)$'),
        (dict(sigmas=np.full(6, 0.05)), need + r'\(2,\), \(2, 3\), \(6,\)$'),
        (dict(sigmas=np.full((2, 4), 0.05)), need + r'\(2,\), \(2, 3\), \(2, 4\)$'),
        (dict(roles=('bone',)), r'^BlobLayout: 2 names but 1 roles$'),
        (dict(roles=('bone', 'bone', 'bone')), r'^BlobLayout: 2 names but 3 roles$'),
        (dict(roles=('bone', 'hand')),
         r"""^blob "b": role must be one of \('bone', 'absorber'\), got 'hand'$"""),
        (dict(sigmas=np.array([[0.05, 0.0, 0.05], [0.05] * 3])),
         r'^blob "a": sigmas must be positive, got \[0\.05, 0\.0, 0\.05\]$'),
        (dict(sigmas=np.array([[0.05] * 3, [0.05, 0.05, -0.01]])),
         r'^blob "b": sigmas must be positive, got \[0\.05, 0\.05, -0\.01\]$'),
        (dict(sigmas=np.array([[0.05] * 3, [np.nan, 0.05, 0.05]])),
         r'^blob "b": sigmas must be positive, got \[nan, 0\.05, 0\.05\]$'),
        (dict(sigmas=np.array([[0.05, np.inf, 0.05], [0.05] * 3])),
         r'^blob "a": sigmas must be positive, got \[0\.05, inf, 0\.05\]$'),
        (dict(names=('a', 'a')), r'^BlobLayout: blob names are not unique$'),
    ]
    for changes, message in cases:
        with pytest.raises(ValueError, match=message):
            _two_blobs(**changes)


def test_blob_layout_keeps_read_only_copies():
    """The layout's arrays are its own read-only copies: changing the caller's arrays after
    construction changes nothing in the layout, the caller's arrays stay writable, and writing
    into the layout's arrays raises. Names and roles become tuples of str."""
    joints = np.array([0, 1], dtype=np.int64)
    attach = np.array([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0]])
    sigmas = np.full((2, 3), 0.05)
    layout = _two_blobs(names=['a', np.str_('b')], joints=joints, attach=attach,
                        sigmas=sigmas, roles=['bone', 'absorber'])
    joints[0] = 5
    attach[0, 0] = 9.0
    sigmas[1, 2] = 7.0
    np.testing.assert_array_equal(layout.joints, [0, 1])
    np.testing.assert_array_equal(layout.attach, [[0.1, 0.0, 0.0], [0.2, 0.0, 0.0]])
    np.testing.assert_array_equal(layout.sigmas, np.full((2, 3), 0.05))
    assert joints.flags.writeable and attach.flags.writeable and sigmas.flags.writeable
    for name in ('joints', 'attach', 'sigmas'):
        value = getattr(layout, name)
        assert not value.flags.writeable, name
        with pytest.raises(ValueError, match='read-only'):
            value[0] = 1
    assert layout.joints.dtype == np.int64
    assert layout.names == ('a', 'b') and type(layout.names[1]) is str
    assert layout.roles == ('bone', 'absorber') and isinstance(layout.roles, tuple)


# A default adult of H = 1.75 m. Cross-section sizes of the body parts (m), breadth (lateral,
# the bone frame's y) and depth (front to back, z), from Winter's anthropometric figure where it
# gives one (hip width 0.191 H, chest width 0.174 H, foot breadth 0.055 H) and common adult
# measurements elsewhere; the ranges are wide (about +-15 %). A blob of a uniformly filled
# elliptic cross-section of semi-axis a has sigma a / 2, so sigma = breadth / 4.
_BREADTH_DEPTH_M = {
    'pelvis': ((0.29, 0.38), (0.18, 0.26)),
    'abdomen': ((0.26, 0.34), (0.18, 0.26)),
    'chest': ((0.28, 0.36), (0.19, 0.27)),
    'neck': ((0.09, 0.14), (0.09, 0.14)),
    'head': ((0.14, 0.17), (0.18, 0.21)),
    'upper_arm': ((0.08, 0.12), (0.08, 0.12)),
    'forearm': ((0.06, 0.10), (0.06, 0.10)),
    'thigh': ((0.13, 0.18), (0.13, 0.18)),
    'shank': ((0.09, 0.12), (0.09, 0.12)),
}


def _rest(model):
    layout = default_layout(model)
    fk = forward_kinematics(model, Pose.for_model(model))
    means, covs = realign(layout, fk.pivot_positions, fk.joint_rotations)
    return layout, fk, means, covs


def test_default_bone_blobs_sit_on_their_bones_and_have_human_sizes():
    """default_layout's tuning constants against the body: every bone blob's mean lies on its
    bone at the middle, between the joint ends (at rest and in a bent pose, from forward
    kinematics, not from the layout); along the bone a limb blob has the standard deviation of
    a uniform rod of the bone's length (l / sqrt 12), a trunk or head blob at least that and at
    most half the bone (it stays within its segment); across the bone breadth and depth match
    a human's (table above), the trunk wider than deep, the head longer than wide and about as
    tall as wide. A changed size constant, cross-section ratio or attachment fails it."""
    model = load_model()
    layout, fk, rest_means, _ = _rest(model)
    angles = model.clamp(np.random.default_rng(41).uniform(-1.0, 1.0, model.num_joints))
    bent = forward_kinematics(model, Pose.for_model(model, angles=angles))
    bent_means, _ = realign(layout, bent.pivot_positions, bent.joint_rotations)
    for f, means in ((fk, rest_means), (bent, bent_means)):
        for k in np.flatnonzero(layout.is_bone):
            frame = layout.joints[k] + 1
            base, tip = f.pivot_positions[frame], f.joint_positions[frame]
            np.testing.assert_allclose(means[k], 0.5 * (base + tip), rtol=0, atol=1e-12,
                                       err_msg=layout.names[k])
    for k in np.flatnonzero(layout.is_bone):
        name = layout.names[k]
        part = name[2:] if name[:2] in ('l_', 'r_') else name
        length = model.lengths[layout.joints[k]]
        sx, sy, sz = layout.sigmas[k]
        rod = length / math.sqrt(12.0)
        if part in ('upper_arm', 'forearm', 'thigh', 'shank', 'neck'):
            assert sx == pytest.approx(rod, rel=1e-12), name
        else:
            assert rod - 1e-12 <= sx <= 0.5 * length, name
        (b_lo, b_hi), (d_lo, d_hi) = _BREADTH_DEPTH_M[part]
        assert b_lo <= 4.0 * sy <= b_hi, (name, 4.0 * sy)
        assert d_lo <= 4.0 * sz <= d_hi, (name, 4.0 * sz)
        if part in ('pelvis', 'abdomen', 'chest'):
            assert sy > sz, name
    head = layout.sigmas[layout.names.index('head')]
    assert head[2] > head[1] and 0.8 <= head[0] / head[1] <= 1.25


def test_default_hand_and_foot_blobs_hang_where_hands_and_feet_are():
    """The absorber blobs' constants against a standing adult (1.75 m; Winter: hand length
    0.108 H, foot length 0.152 H, ankle height 0.039 H, foot breadth 0.055 H): a hand's centre
    lies straight below its wrist by a third to two thirds of the hand length; a foot's
    centre lies below its ankle but above the ground, forward of the ankle by a fifth to two
    fifths of the foot length, not sideways; the sizes are those of a hand (longer than wide,
    thinner across the palm) and a foot (longest forward). A changed offset or size fails it,
    and so does a wrong reference height (1.75 m) of the scale."""
    model = load_model()
    H = model.height_m
    assert H == 1.75
    layout, fk, means, _ = _rest(model)
    for side in 'lr':
        wrist = fk.joint_positions[model.joint_index(f'{side}_elbow_flexion') + 1]
        ankle = fk.joint_positions[model.joint_index(f'{side}_knee_flexion') + 1]
        hand = layout.names.index(f'{side}_hand')
        foot = layout.names.index(f'{side}_foot')
        below = wrist - means[hand]
        np.testing.assert_allclose(below[:2], 0.0, atol=1e-12)
        assert 0.108 * H / 3 <= below[2] <= 2 * 0.108 * H / 3, below
        drop = ankle[2] - means[foot][2]
        assert 0.0 < drop < 0.039 * H, drop
        forward = means[foot][0] - ankle[0]
        assert 0.152 * H / 5 <= forward <= 2 * 0.152 * H / 5, forward
        assert means[foot][1] == pytest.approx(ankle[1], abs=1e-12)
        # bone frame of the forearm and shank: x along the limb, y lateral, z forward
        along, across, front = layout.sigmas[hand]
        assert 0.035 <= along <= 0.06 and 0.01 <= across < front <= 0.04 and front < along
        up, lateral, forward_sigma = layout.sigmas[foot]
        assert 0.015 <= up <= 0.04 and 0.02 <= lateral <= 0.04
        # the foot's breadth as a uniform width: sigma = 0.055 H / sqrt(12) = 2.8 cm
        assert lateral == pytest.approx(0.055 * H / math.sqrt(12.0), rel=0.15)
        assert 0.05 <= forward_sigma <= 0.085 and forward_sigma > max(up, lateral)


def test_default_layout_is_left_right_symmetric():
    """The default model is left/right symmetric at rest: every left blob is the mirror image
    (y -> -y) of its right blob in the world, mean and covariance, and in the layout the
    mirrored blobs carry mirrored attachments (y negated) and equal sizes. A constant changed
    on one side only (a limb's cross-section ratio) fails it."""
    model = load_model()
    layout, _, means, covs = _rest(model)
    M = np.diag([1.0, -1.0, 1.0])
    pairs = [(layout.names.index(n), layout.names.index('r_' + n[2:]))
             for n in layout.names if n.startswith('l_')]
    assert len(pairs) == 6
    for left, right in pairs:
        np.testing.assert_allclose(means[left], M @ means[right], rtol=0, atol=1e-12)
        np.testing.assert_allclose(covs[left], M @ covs[right] @ M, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(layout.attach[left], layout.attach[right] * [1, -1, 1])
        np.testing.assert_array_equal(layout.sigmas[left], layout.sigmas[right])
        assert layout.roles[left] == layout.roles[right]
    # the trunk blobs lie on the midline
    for k, name in enumerate(layout.names):
        if name[:2] not in ('l_', 'r_'):
            assert means[k][1] == pytest.approx(0.0, abs=1e-12), name


def test_default_layout_scales_with_the_subject_and_fills_in_missing_radii():
    """A subject of another height gets the same layout scaled by height / 1.75 m, the
    absorbers' constant offsets and sizes included; a model without radius hints gets 5 cm
    (scaled) for every bone blob's cross-section, a limb's radius, not 0 (which BlobLayout
    refuses) nor the hint of another part."""
    model = load_model()
    base = default_layout(model)
    s = 1.5 / 1.75
    small = default_layout(model.scaled(1.5))
    np.testing.assert_allclose(small.attach, base.attach * s, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(small.sigmas, base.sigmas * s, rtol=1e-12)
    data = model.to_dict()
    for entry in data['joints']:
        entry.pop('radius', None)
    unhinted = model_from_dict(data)
    assert np.all(unhinted.radii == 0.0)
    for height in (1.75, 1.5):
        bare = unhinted.scaled(height)
        layout = default_layout(bare)
        r = 0.05 * height / 1.75
        hinted = default_layout(model.scaled(height))
        for k in np.flatnonzero(layout.is_bone):
            # the cross-section is the hinted one with the hint replaced by r
            hint = model.radii[layout.joints[k]] * height / 1.75
            np.testing.assert_allclose(layout.sigmas[k, 1:], hinted.sigmas[k, 1:] * r / hint,
                                       rtol=1e-12, err_msg=layout.names[k])
            rod = bare.lengths[layout.joints[k]] / math.sqrt(12.0)
            assert layout.sigmas[k, 0] >= rod * (1.0 - 1e-12), layout.names[k]


def test_in_box_is_the_points_inside_the_closed_box():
    """blobs.in_box (the kernel the tracker crops its cloud with) against numpy's comparison,
    corners included (a point on a face is inside)."""
    from blob_tracker.blobs import in_box

    rng = np.random.default_rng(9)
    points = rng.uniform(-1.0, 1.0, (2000, 3))
    lo, hi = np.array([-0.3, -0.5, 0.0]), np.array([0.4, 0.2, 0.7])
    points[:6] = [lo, hi, [lo[0], 0.0, 0.3], [hi[0], 0.0, 0.3], [0.0, lo[1] - 1e-9, 0.3],
                  [0.0, 0.0, hi[2] + 1e-9]]
    expect = np.all((points >= lo) & (points <= hi), axis=1)
    got = in_box(points, lo, hi)
    np.testing.assert_array_equal(got, expect)
    assert got[:6].tolist() == [True, True, True, True, False, False]


@pytest.mark.parametrize('n', [0, 1, 2, 4])
def test_in_box_gives_one_flag_per_point_of_a_small_cloud(n):
    """in_box returns an (N,) mask for N points, also when N is not 3 (the coordinates per
    point): none, one, two or four points, against numpy's comparison."""
    from blob_tracker.blobs import in_box

    points = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.0, -2.0, 0.0]])[:n]
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    got = in_box(points, lo, hi)
    assert got.shape == (n,)
    np.testing.assert_array_equal(got, np.all((points >= lo) & (points <= hi), axis=1))
