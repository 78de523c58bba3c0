"""The metrics of the field (occ_tools.pose_metrics), each on a hand-made case with a known
answer: PA-MPJPE, bone-length error, jitter, the bias in the body frame and the lag."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.evaluate import evaluate
from occ_tools.pose_metrics import (
    SEGMENTS,
    body_frame_bias,
    body_frames,
    bone_lengths,
    jitter,
    lag_frames,
    procrustes_errors,
    similarity_align,
)

K = len(KEYPOINT_NAMES)
KP = {n: i for i, n in enumerate(KEYPOINT_NAMES)}


def _person(frames, seed=0):
    """A person-like keypoint set (x forward, y left, z up) walking along +x while turning."""
    rng = np.random.default_rng(seed)
    rest = {
        'pelvis': (0, 0, 1.0), 'neck': (0, 0, 1.5), 'head': (0, 0, 1.65),
        'l_shoulder': (0, 0.18, 1.45), 'l_elbow': (0, 0.2, 1.17), 'l_wrist': (0.05, 0.2, 0.93),
        'r_shoulder': (0, -0.18, 1.45), 'r_elbow': (0, -0.2, 1.17),
        'r_wrist': (0.05, -0.2, 0.93), 'l_hip': (0, 0.09, 0.95), 'l_knee': (0.02, 0.1, 0.52),
        'l_ankle': (0, 0.1, 0.08), 'r_hip': (0, -0.09, 0.95), 'r_knee': (0.02, -0.1, 0.52),
        'r_ankle': (0, -0.1, 0.08)}
    local = np.array([rest[n] for n in KEYPOINT_NAMES]) + rng.normal(0, 0.01, (K, 3))
    yaw = np.linspace(0.0, 1.5, frames)
    R = Rotation.from_euler('z', yaw[:, None]).as_matrix()
    t = np.stack([np.linspace(0, 1.2, frames), np.zeros(frames), np.zeros(frames)], axis=1)
    return np.einsum('fij,kj->fki', R, local) + t[:, None], R


def test_procrustes_removes_a_similarity_and_nothing_better_exists():
    truth, _ = _person(6)
    R = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    moved = 1.2 * truth @ R.T + np.array([0.5, -0.3, 0.2])
    np.testing.assert_allclose(procrustes_errors(moved, truth), 0.0, atol=1e-9)
    # with noise the alignment is optimal: no perturbed similarity fits better
    rng = np.random.default_rng(3)
    noisy = moved + rng.normal(0, 0.02, moved.shape)
    aligned = similarity_align(noisy[0], truth[0])
    best = np.sum((aligned - truth[0]) ** 2)
    for _ in range(200):
        dR = Rotation.from_rotvec(rng.normal(0, 0.02, 3)).as_matrix()
        other = (1 + rng.normal(0, 0.01)) * aligned @ dR.T + rng.normal(0, 0.005, 3)
        assert np.sum((other - truth[0]) ** 2) >= best - 1e-12
    # a mirror image is not a rotation: it keeps an error
    mirrored = truth * np.array([1.0, -1.0, 1.0])
    assert np.nanmean(procrustes_errors(mirrored, truth)) > 10.0
    # frames without output stay NaN
    noisy[2] = np.nan
    pa = procrustes_errors(noisy, truth)
    assert np.all(np.isnan(pa[2])) and np.all(np.isfinite(pa[[0, 1, 3]]))


def test_bone_length_error_of_one_stretched_forearm():
    truth, _ = _person(5)
    pred = truth.copy()
    forearm = truth[:, KP['l_wrist']] - truth[:, KP['l_elbow']]
    pred[:, KP['l_wrist']] += 0.030 * forearm / np.linalg.norm(forearm, axis=1, keepdims=True)
    bones = bone_lengths(pred, truth)
    assert bones['per_segment_mm']['l_forearm'] == pytest.approx(30.0, abs=1e-6)
    others = [v for k, v in bones['per_segment_mm'].items() if k != 'l_forearm']
    np.testing.assert_allclose(others, 0.0, atol=1e-9)
    assert bones['mean_abs_mm'] == pytest.approx(30.0 / len(SEGMENTS), abs=1e-6)


def test_jitter_of_an_alternating_error_and_of_a_parabola():
    frames = 12
    t = np.arange(frames, dtype=float)
    truth = np.zeros((frames, K, 3))
    truth[:, :, 0] = 0.001 * t[:, None] ** 2           # second difference 2 mm everywhere
    pred = truth.copy()
    pred[:, :, 1] += 0.005 * (-1.0) ** t[:, None]      # +-5 mm: second difference 20 mm
    jit, jit_truth = jitter(pred, truth)
    assert jit_truth == pytest.approx(2.0, abs=1e-9)
    assert jit == pytest.approx(np.hypot(2.0, 20.0), abs=1e-9)
    # only triples of frames with output count: a gap removes three triples, same answer
    pred[5] = np.nan
    assert jitter(pred, truth)[0] == pytest.approx(np.hypot(2.0, 20.0), abs=1e-9)


def test_bias_in_the_body_frame_follows_the_turning_body():
    truth, R = _person(30)
    frames = body_frames(truth)
    # the body frame is the turning person's: x forward (world +x turned by the yaw)
    np.testing.assert_allclose(frames[:, :, 0], R[:, :, 0], atol=0.05)
    pred = truth.copy()
    offset = np.array([0.010, 0.0, -0.020])             # head 10 mm forward, 20 mm low
    pred[:, KP['head']] += np.einsum('fij,j->fi', frames, offset)
    bias, debiased = body_frame_bias(pred, truth)
    np.testing.assert_allclose(bias[KP['head']], [10.0, 0.0, -20.0], atol=1e-9)
    np.testing.assert_allclose(np.delete(bias, KP['head'], axis=0), 0.0, atol=1e-9)
    assert debiased == pytest.approx(0.0, abs=1e-9)
    # the same offset in the world frame is no constant bias of the turning body
    world = truth.copy()
    world[:, KP['head']] += [0.030, 0.0, 0.0]
    head = np.linalg.norm(body_frame_bias(world, truth)[0][KP['head']])
    # the mean of 30 mm turned by yaws spread over [0, 1.5] rad: 30 sin(0.75) / 0.75
    assert head == pytest.approx(30.0 * np.sin(0.75) / 0.75, abs=0.3)
    assert body_frame_bias(world, truth)[1] > 0.5


def test_lag_of_a_delayed_estimate():
    frames = 120
    t = np.arange(frames + 10) / 25.0
    base = np.zeros((frames + 10, K, 3))
    for k in range(K):
        base[:, k, 0] = 0.3 * np.sin(2 * np.pi * (0.6 + 0.05 * k) * t + k)
        base[:, k, 1] = 0.2 * np.sin(2 * np.pi * 1.3 * t + 0.5 * k)
        base[:, k, 2] = 0.1 * np.sin(2 * np.pi * 0.9 * t - k)
    truth = base[10:]
    assert lag_frames(truth, truth) == pytest.approx(0.0, abs=1e-9)
    delayed = base[8:-2]                                # pred[t] = truth[t - 2]
    assert lag_frames(delayed, truth) == pytest.approx(2.0, abs=0.15)
    early = np.concatenate([base[11:], base[-1:]])      # pred[t] = truth[t + 1]
    assert lag_frames(early, truth) == pytest.approx(-1.0, abs=0.15)


def test_evaluate_carries_the_sequence_metrics():
    truth, _ = _person(20)
    pred = truth + 0.02
    ev = evaluate(pred, truth)
    d = ev.to_dict()
    # a pure translation: 34.6 mm MPJPE, nothing after the alignment, every keypoint the same
    # world offset (its z part is the same in the body frame, 20 mm up)
    assert d['mpjpe_mm'] == pytest.approx(20.0 * np.sqrt(3), abs=1e-6)
    assert d['pa_mpjpe_mm'] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose([b[2] for b in d['per_keypoint_bias_mm'].values()], 20.0,
                               atol=0.5)
    assert d['bone_length_error_mm'] == pytest.approx(0.0, abs=1e-6)
    assert d['jitter_ratio'] == pytest.approx(1.0, abs=1e-6)


def test_centred_smoother_has_no_lag_and_keeps_lost_frames():
    from occ_tools.keypoint_smoothing import smooth_centred
    frames = 40
    t = np.arange(frames, dtype=float)
    truth = np.zeros((frames, K, 3))
    truth[:, :, 0] = 0.01 * t[:, None]                   # a ramp: a centred mean keeps it exactly
    noisy = truth.copy()
    noisy[:, :, 1] = 0.005 * (-1.0) ** t[:, None]        # +-5 mm alternating
    noisy[17] = np.nan
    out = smooth_centred(noisy, 5)
    assert np.all(np.isnan(out[17]))
    np.testing.assert_allclose(out[[0, 16, 18, 39], :, 0], truth[[0, 16, 18, 39], :, 0],
                               atol=1e-12)               # run ends: the frame itself
    np.testing.assert_allclose(out[:, :, 0][np.isfinite(out[:, :, 0])],
                               truth[:, :, 0][np.isfinite(out[:, :, 0])], atol=1e-12)
    # inside a run the alternating error averages to 1/5 of itself
    np.testing.assert_allclose(np.abs(out[5:15, :, 1]), 0.001, atol=1e-12)
    wave = np.zeros((frames, K, 3))
    wave[:, :, 2] = np.sin(2 * np.pi * t / 25.0)[:, None]
    assert lag_frames(smooth_centred(wave, 5), wave) == pytest.approx(0.0, abs=0.01)
    with pytest.raises(ValueError, match='odd'):
        smooth_centred(noisy, 4)
