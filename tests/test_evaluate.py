"""Evaluation metrics (MPJPE, per keypoint, PCK, lost frames), frame matching, the plot, and
``occ-mocap eval`` on TRC files built here."""

import json

import numpy as np
import pytest

from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.evaluate import eval_main, evaluate, format_table, match_frames, plot_evaluation
from occ_tools.trc import write_trc

K = len(KEYPOINT_NAMES)


def _truth(frames, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(frames, K, 3)) + np.array([0.0, 0.0, 1.0])


def _offset(points, distances_m, seed=1):
    """Move every point by exactly ``distances_m`` (broadcast to (F, K)) in a random direction."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=points.shape)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return points + d * np.broadcast_to(distances_m, points.shape[:2])[..., None]


def test_known_errors_give_exact_mpjpe_per_keypoint_and_pck():
    gt = _truth(10)
    # keypoint k is off by 10 k + 15 mm in every frame: 15, 25, ..., 155 mm
    expected_mm = 10.0 * np.arange(K) + 15.0
    ev = evaluate(_offset(gt, np.tile(expected_mm / 1e3, (10, 1))), gt)
    # float64 round trip of metre offsets: far below a micrometre
    np.testing.assert_allclose(ev.mpjpe_mm, expected_mm.mean(), atol=1e-6)
    for k, name in enumerate(KEYPOINT_NAMES):
        np.testing.assert_allclose(ev.per_keypoint_mm[name], expected_mm[k], atol=1e-6)
    # 4 of 15 keypoints are within 50 mm (15..45), 9 of 15 within 100 mm (15..95)
    np.testing.assert_allclose(ev.pck50, 4 / 15, atol=1e-12)
    np.testing.assert_allclose(ev.pck100, 9 / 15, atol=1e-12)
    assert ev.lost_frames == 0.0 and ev.frames == 10 and ev.frames_with_output == 10


def test_frames_without_output_are_lost_not_dropped():
    gt = _truth(8)
    pred = _offset(gt, 0.020)
    pred[2] = np.nan                        # no pose in frame 2
    pred = pred[:6]                         # and nothing at all for frames 6, 7
    ev = evaluate(pred, gt)
    assert ev.frames == 8
    assert ev.frames_with_output == 5
    np.testing.assert_allclose(ev.lost_frames, 3 / 8)
    assert list(np.flatnonzero(ev.lost)) == [2, 6, 7]
    # MPJPE only over frames with output, PCK over all frames: missing keypoints are misses
    np.testing.assert_allclose(ev.mpjpe_mm, 20.0, atol=1e-6)
    np.testing.assert_allclose(ev.pck50, 5 / 8, atol=1e-12)
    # a frame the tracker flagged as not tracking is lost even with a pose
    ev2 = evaluate(pred, gt, not_tracking=[False, True, False, False, False, False])
    assert list(np.flatnonzero(ev2.lost)) == [1, 2, 6, 7]
    np.testing.assert_allclose(ev2.mpjpe_mm, 20.0, atol=1e-6)


def test_no_output_at_all():
    gt = _truth(3)
    ev = evaluate(np.full_like(gt, np.nan), gt)
    assert np.isnan(ev.mpjpe_mm) and ev.pck50 == 0.0 and ev.lost_frames == 1.0
    d = ev.to_dict()
    assert d['mpjpe_mm'] is None and d['lost_frames'] == 1.0
    json.dumps(d)                           # JSON-ready (no NaN)


def test_bad_shapes_name_the_argument():
    gt = _truth(3)
    with pytest.raises(ValueError, match='predicted keypoints'):
        evaluate(gt[:, :14], gt)
    with pytest.raises(ValueError, match='ground-truth'):
        evaluate(gt, gt[..., :2])
    with pytest.raises(ValueError, match='4 predicted frames for 3'):
        evaluate(_truth(4), gt)


def test_match_frames_checks_times():
    gt_t = np.arange(10) / 25.0
    np.testing.assert_array_equal(match_frames(1.0 + gt_t[:7], gt_t), np.arange(7))
    with pytest.raises(ValueError, match='do not line up'):
        match_frames(np.arange(10) / 12.5, gt_t)
    with pytest.raises(ValueError, match='11 frames'):
        match_frames(np.arange(11) / 25.0, gt_t)


def test_plot_and_table(tmp_path):
    gt = _truth(12)
    pred = _offset(gt, 0.03)
    pred[4] = np.nan
    ev = evaluate(pred, gt)
    path = plot_evaluation(ev, tmp_path / 'eval.png', title='unit', frame_rate=25.0)
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert not list(tmp_path.glob('*.part'))
    text = format_table(ev)
    assert 'MPJPE' in text and 'l_ankle' in text and 'lost frames   1' in text


def _finished(out, seq, frames=6):
    """What a finished occ-mocap run of ``seq`` leaves beside its outputs."""
    (out / 'summary.json').write_text(json.dumps({'frames_in': frames, 'source': {
        'bag': str(out.parent / 'bag'), 'bag_frames': frames, 'sequence': str(seq)}}))


def test_eval_command_json(tmp_path, capsys):
    seq, out = tmp_path / 'seq', tmp_path / 'out'
    seq.mkdir()
    out.mkdir()
    gt = _truth(6)
    write_trc(seq / 'ground_truth.trc', gt, KEYPOINT_NAMES, data_rate=25.0)
    pred = _offset(gt, 0.040)
    pred[5] = np.nan
    write_trc(out / 'keypoints.trc', pred, KEYPOINT_NAMES, data_rate=25.0,
              times=1.0 + np.arange(6) / 25.0)
    (out / 'frames.csv').write_text(
        'frame,stamp_ns,time_s,state,fit_quality,has_pose,latency_ms\n'
        + ''.join(f'{i},{i},{i / 25:.6f},{"lost" if i == 3 else "tracking"},0.9,1,5.0\n'
                  for i in range(6)))
    _finished(out, seq)
    assert eval_main([str(out), str(seq), '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ('mpjpe_mm', 'pck50', 'pck100', 'lost_frames', 'frames', 'per_keypoint_mm',
                'pa_mpjpe_mm', 'bone_length_error_mm', 'jitter_mm', 'jitter_truth_mm',
                'per_keypoint_bias_mm', 'debiased_mpjpe_mm', 'lag_frames'):
        assert key in result
    assert set(result['per_keypoint_bias_mm']) == set(KEYPOINT_NAMES)
    assert 0.0 <= result['pa_mpjpe_mm'] <= result['mpjpe_mm']
    assert result['frames'] == 6
    # TRC stores 6 decimals (1 um): 40 mm comes back to within a few um
    assert abs(result['mpjpe_mm'] - 40.0) < 0.01
    assert result['pck50'] == pytest.approx(5 / 6) and result['pck100'] == pytest.approx(5 / 6)
    assert result['lost_frames'] == pytest.approx(2 / 6)        # frame 3 (state) and 5 (no pose)
    assert set(result['per_keypoint_mm']) == set(KEYPOINT_NAMES)
    assert (out / 'eval.png').is_file() and (out / 'eval.json').is_file()
    assert 'smoothed' not in result and not (out / 'keypoints_smoothed.trc').exists()
    # --smooth 3 also evaluates the centred mean over 3 frames (the smoother's own test is in
    # test_pose_metrics.py); its first and last frames are the output's own
    assert eval_main([str(out), str(seq), '--json', '--smooth', '3']) == 0
    smoothed = json.loads(capsys.readouterr().out)['smoothed']
    assert smoothed['window'] == 3 and smoothed['frames'] == 6
    assert smoothed['per_keypoint_bias_mm'].keys() == result['per_keypoint_bias_mm'].keys()
    assert (out / 'keypoints_smoothed.trc').is_file()


def test_eval_command_errors(tmp_path, capsys):
    assert eval_main([str(tmp_path / 'nope'), str(tmp_path)]) == 2
    assert 'keypoints.trc not found' in capsys.readouterr().err
    seq, out = tmp_path / 'seq', tmp_path / 'out'
    seq.mkdir()
    out.mkdir()
    write_trc(seq / 'ground_truth.trc', _truth(4), KEYPOINT_NAMES, data_rate=25.0)
    write_trc(out / 'keypoints.trc', _truth(4)[:, :3], KEYPOINT_NAMES[:3], data_rate=25.0)
    assert eval_main([str(out), str(seq)]) == 2
    assert 'no summary.json' in capsys.readouterr().err
    _finished(out, seq, frames=4)
    assert eval_main([str(out), str(seq)]) == 2
    assert 'are not the 15 keypoints' in capsys.readouterr().err


def test_eval_refuses_a_run_of_another_sequence(tmp_path, capsys):
    """OUT from another sequence was scored (115 mm, 30 of 45 frames 'lost') with exit 0."""
    seq, other, out = tmp_path / 'walk', tmp_path / 'dance', tmp_path / 'out'
    for d in (seq, other, out):
        d.mkdir()
    write_trc(seq / 'ground_truth.trc', _truth(6), KEYPOINT_NAMES, data_rate=25.0)
    write_trc(out / 'keypoints.trc', _truth(6), KEYPOINT_NAMES, data_rate=25.0)
    _finished(out, other)
    assert eval_main([str(out), str(seq)]) == 2
    assert 'converted from the sequence' in capsys.readouterr().err
    # a bag of unknown origin: the frame count must agree
    (out / 'summary.json').write_text(json.dumps({'source': {'bag': 'x', 'sequence': None}}))
    assert eval_main([str(out), str(seq)]) == 0
    write_trc(out / 'keypoints.trc', _truth(2), KEYPOINT_NAMES, data_rate=25.0)
    assert eval_main([str(out), str(seq)]) == 2
    assert 'has 2 frames' in capsys.readouterr().err
    assert eval_main([str(out), str(seq), '--partial']) == 0
