"""The tracker's parts on their own: the frame's voxels, one fit, the arm check, the calibration."""

import numpy as np
import pytest

from _tracker_scenes import VOXEL_M, voxelise, walk_body
from blob_tracker.arms import ARM_HYPOTHESES, ARM_JOINTS, best_arms
from blob_tracker.blobs import default_layout
from blob_tracker.calibration import rescaled_limbs
from blob_tracker.fit import Fitter, FrameVoxels
from blob_tracker.startup import automatic_start
from blob_tracker.tracker import TrackerParams
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import load_model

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
    stock = []
    for hyp in ARM_HYPOTHESES:
        trial = np.array(folded.angles)
        trial[left] = hyp
        stock.append(tuple(model.clamp(trial)[left]))
    assert tuple(fixed.angles[left]) in stock
    # the wrist back near the body's (the fold put it on the chest)
    wrist = 5                                   # l_wrist in KEYPOINT_NAMES
    err = {name: np.linalg.norm(forward_kinematics(model, p).keypoints()[wrist]
                                - body.keypoints[0, wrist]) for name, p in
           (('folded', folded), ('fixed', fixed))}
    assert err['fixed'] < 0.5 * err['folded'], err
    # the root is never touched; no voxels, no change
    np.testing.assert_array_equal(fixed.root_translation, folded.root_translation)
    assert best_arms(model, layout, np.zeros((0, 3)), np.zeros(0), folded, 3.5) is folded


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
