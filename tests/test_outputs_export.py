"""What occ-mocap run writes for other tools: TRC (z up or OpenSim's y up), CSV, C3D."""

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest

from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.pipeline.outputs import write_c3d, write_outputs


def _recorder(keypoints_per_frame, stamps):
    """The tables write_outputs reads, for frames with keypoints or None (no pose)."""
    has = {s: kp is not None for s, kp in zip(stamps, keypoints_per_frame, strict=True)}
    return SimpleNamespace(
        tracker_diag={s: {'state': 'tracking' if has[s] else 'searching'} for s in stamps},
        fusion_diag={}, joint_wall_ns={s: s + 50_000_000 for s in stamps},
        clock_wall_ns={s: s for s in stamps}, joint_has_pose=has,
        keypoints={s: kp for s, kp in zip(stamps, keypoints_per_frame, strict=True)
                   if kp is not None},
        points_count={}, received={}, model_yaml=None, joint_states={})


@pytest.fixture
def three_frames():
    rng = np.random.default_rng(4)
    kp = [rng.uniform(-1, 2, size=(len(KEYPOINT_NAMES), 3)) for _ in range(3)]
    kp[1] = None                               # a lost frame
    kp[2][-1] = np.nan                         # the last keypoint missing
    stamps = [1_000_000_000 + k * 20_000_000 for k in range(3)]   # 50 fps
    return kp, stamps


@pytest.mark.parametrize('axes', ['zup', 'yup'])
def test_trc_csv_c3d_agree_and_keep_lost_frames(tmp_path, three_frames, axes):
    import ezc3d

    from occ_tools.evaluate import trc_axes
    from occ_tools.trc import read_trc, yup_to_zup

    kp, stamps = three_frames
    summary = write_outputs(tmp_path, stamps, _recorder(kp, stamps), 1.0, {}, trc_axes=axes)
    assert summary['trc_axes'] == axes == trc_axes(tmp_path)
    truth = np.stack([k if k is not None else np.full((15, 3), np.nan) for k in kp])
    trc = read_trc(tmp_path / 'keypoints.trc')
    assert trc.data_rate == pytest.approx(50.0)
    world = yup_to_zup(trc.positions) if axes == 'yup' else trc.positions
    np.testing.assert_allclose(world, truth, atol=5e-7)
    if axes == 'yup':   # up is Y: the z of the world is the second coordinate
        np.testing.assert_allclose(trc.positions[0, :, 1], truth[0, :, 2], atol=5e-7)
    # every data row has every column (OpenSim refuses short rows)
    for line in (tmp_path / 'keypoints.trc').read_text().splitlines()[6:]:
        assert len(line.rstrip('\t').split('\t')) == 2 + 3 * 15
    with open(tmp_path / 'keypoints.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    assert [int(r['has_pose']) for r in rows] == [1, 0, 1]
    assert float(rows[0]['l_ankle_z']) == pytest.approx(truth[0, 11, 2], abs=5e-7)
    assert rows[1]['pelvis_x'] == 'NaN' and rows[2]['r_ankle_y'] == 'NaN'
    table = np.array([[float(r[f'{n}_{a}']) for n in KEYPOINT_NAMES for a in 'xyz']
                      for r in rows]).reshape(3, 15, 3)
    np.testing.assert_allclose(table, truth, atol=5e-7)
    c3d = ezc3d.c3d(str(tmp_path / 'keypoints.c3d'))
    assert list(c3d['parameters']['POINT']['LABELS']['value']) == list(KEYPOINT_NAMES)
    assert c3d['parameters']['POINT']['UNITS']['value'] == ['m']
    assert c3d['header']['points']['frame_rate'] == pytest.approx(50.0)
    points = c3d['data']['points'][:3].transpose(2, 1, 0)          # (frames, markers, 3)
    np.testing.assert_allclose(points, truth, atol=1e-5)            # float32 in the file
    assert json.loads((tmp_path / 'summary.json').read_text())['frames_out'] == 2
    assert not list(tmp_path.glob('*.part*'))


def test_eval_turns_a_yup_trc_back(tmp_path, three_frames):
    from occ_tools.evaluate import evaluate_run
    from occ_tools.trc import write_trc

    kp, stamps = three_frames
    kp[2][-1] = kp[0][-1]                      # a whole pose in frame 2
    out, seq = tmp_path / 'out', tmp_path / 'seq'
    out.mkdir()
    seq.mkdir()
    truth = np.stack([k if k is not None else np.full((15, 3), 0.5) for k in kp])
    write_trc(seq / 'ground_truth.trc', truth, KEYPOINT_NAMES, 50.0)
    write_outputs(out, stamps, _recorder(kp, stamps), 1.0, {}, trc_axes='yup')
    ev, _, _ = evaluate_run(out, seq)
    # frames 0 and 2 are exact (up to the 6 decimals), frame 1 is lost
    assert ev.mpjpe_mm < 0.01
    assert ev.lost_frames == pytest.approx(1 / 3)


def test_c3d_rejects_a_wrong_shape(tmp_path):
    with pytest.raises(ValueError, match='shape'):
        write_c3d(tmp_path / 'x.c3d', np.zeros((2, 3)), ['a'], 50.0)
