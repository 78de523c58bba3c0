"""Quality floors end to end: the fusion and the tracker on a short synthetic sequence, measured
against its ground truth, so that a regression of either fails the suite.

The pure classes run as ``occ-mocap devloop`` drives them (``fused_frames`` + ``Tracker``): the
walk of ``occ_tools.synth.procedural_motion``, 15 frames (the tracker measures the subject over
its first 10), eight 320x240 cameras, 3 cm voxels. The whole module takes about 6 s.

Every figure is deterministic (seeded synthesis, deterministic fusion and tracker); each bound
sits a few mm (or one or two keypoints) past the value the code gave when it was written, which
the comment next to it states. Lower a bound when the tracker improves; a bound that fails
means the output moved away from the ground truth.
"""

import numpy as np
import pytest

from blob_tracker.tracker import TrackerParams
from occ_fusion.grid import GridSpec
from occ_tools.bench.fusion import iou, true_occupancy
from occ_tools.devloop import fused_frames, mpjpe_table, run_tracker
from occ_tools.trc import read_trc

FRAMES = 15
VOXEL = 0.03
GRID = GridSpec((-1.0, -1.0, 0.0), (1.0, 1.0, 2.0), VOXEL)


@pytest.fixture(scope='module')
def tracked(tmp_path_factory):
    """The sequence, its fused frames and the tracker's keypoints (frames, 15, 3)."""
    from occ_tools.synth.generate import SynthConfig, generate
    from occ_tools.synth.procedural_motion import write_walk_bvh

    root = tmp_path_factory.mktemp('accuracy')
    motion = write_walk_bvh(root / 'walk.bvh', seconds=2.0, fps=25.0)
    seq_dir = generate(root / 'seq', SynthConfig(motion=motion, cameras=8, frames=FRAMES,
                                                 width=320, height=240, background_frames=3,
                                                 seed=1), progress=lambda msg: None)
    frames, seq = fused_frames(seq_dir, GRID, cache_dir=root / 'cache')
    kps, results, _ = run_tracker(frames, TrackerParams(voxel_size_m=VOXEL), seq.fps or 25.0)
    truth = read_trc(seq_dir / 'ground_truth.trc').in_metres()
    return seq_dir, frames, kps, results, truth


def test_tracked_keypoints_are_near_the_ground_truth(tracked):
    _, _, kps, results, truth = tracked
    assert truth.shape == kps.shape == (FRAMES, 15, 3)
    table = mpjpe_table(kps, truth)
    summary = {k: table[k] for k in ('lost_frames', 'mpjpe_mm', 'pck50', 'pck100')}
    # the tracker starts on the first frame and never loses this clean walk (measured: 0 lost)
    assert all(r.state == 'tracking' for r in results), [r.state for r in results]
    assert table['lost_frames'] == 0, summary
    # measured 34.5 mm over 15 frames x 15 keypoints; 38 mm is 3.5 mm above it
    assert table['mpjpe_mm'] < 38.0, summary
    # measured 223 of 225 keypoints within 100 mm (0.991): two more may miss (0.98)
    assert table['pck100'] >= 0.98, summary
    # measured 181 of 225 within 50 mm (0.804): about 6 more may miss (0.78)
    assert table['pck50'] >= 0.78, summary
    # no frame is far off (measured: worst frame 69 mm, the second; the others 24-42 mm)
    assert max(table['per_frame_mm']) < 75.0, summary


def test_fused_grid_overlaps_the_true_body(tracked):
    from occ_tools.synth.body import load_body

    seq_dir, frames, _, _, _ = tracked
    body = load_body(seq_dir / 'ground_truth_body.npz')
    scores = []
    for f, (points, weights) in enumerate(frames):
        occupied = np.zeros(GRID.shape, dtype=bool)
        idx = np.floor((points[weights > 0.5] - GRID.min_xyz) / VOXEL).astype(int)
        occupied[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        scores.append(iou(occupied, true_occupancy(body, GRID, f)))
    # measured: mean IoU 0.810 against the true volume at 3 cm, frames 0.773-0.829 (eight
    # views leave some phantom volume between the limbs, which caps it below 1)
    assert np.mean(scores) > 0.79, np.round(scores, 3)
    assert min(scores) > 0.75, np.round(scores, 3)


def test_the_spread_over_ccd_seeds_starts_from_the_tracked_seed(tracked):
    import dataclasses

    from occ_tools.devloop import seed_spread
    _, frames, kps, _, truth = tracked
    params = TrackerParams(voxel_size_m=VOXEL)
    first = mpjpe_table(kps, truth)
    spread = seed_spread(frames, truth, params, 25.0, 3, first)
    assert spread['count'] == 3 and spread['ccd_seeds'] == [0, 1, 2]
    assert spread['mpjpe_mm'][0] == first['mpjpe_mm']
    assert spread['min_mm'] <= spread['mean_mm'] <= spread['max_mm']
    assert spread['sd_mm'] == pytest.approx(np.std(spread['mpjpe_mm'], ddof=1))
    # each seed's figure is the tracker's with that seed, and the same seed repeats it
    again, _, _ = run_tracker(frames, dataclasses.replace(params, ccd_seed=2), 25.0)
    third = mpjpe_table(again, truth)
    assert third['mpjpe_mm'] == spread['mpjpe_mm'][2]
    # each keypoint's figure is the mean over the seeds
    second, _, _ = run_tracker(frames, dataclasses.replace(params, ccd_seed=1), 25.0)
    per = [first, mpjpe_table(second, truth), third]
    assert list(spread['per_keypoint_mm']) == list(first['per_keypoint_mm'])
    for k, v in spread['per_keypoint_mm'].items():
        assert v == pytest.approx(np.mean([t['per_keypoint_mm'][k] for t in per]))
    with pytest.raises(ValueError, match='seeds'):
        seed_spread(frames, truth, params, 25.0, 0, first)


def test_the_ccd_seed_seeds_the_solver():
    from blob_tracker.blobs import default_layout
    from blob_tracker.fit import Fitter
    from skeleton_ik.model import load_model

    model = load_model()
    layout = default_layout(model)
    draws = {seed: Fitter(TrackerParams(ccd_seed=seed), model, layout).solver.rng.random(4)
             for seed in (0, 1)}
    assert not np.array_equal(draws[0], draws[1])
    np.testing.assert_array_equal(Fitter(TrackerParams(), model, layout).solver.rng.random(4),
                                  draws[0])
    with pytest.raises(ValueError, match='ccd_seed'):
        TrackerParams(ccd_seed=-1)


def test_with_the_cameras_the_arm_check_also_scores_their_silhouettes(tracked):
    """The same walk tracked with the sequence's cameras (the silhouette term on): it tracks
    as well (measured: 34.5 mm, as without; this walk's arms are never merged), and the arm
    check does the term's work."""
    from occ_tools.seq4d import open_sequence

    seq_dir, frames, _, plain, truth = tracked
    cameras = list(open_sequence(seq_dir).cameras)
    kps, results, tracker = run_tracker(frames, TrackerParams(voxel_size_m=VOXEL), 25.0,
                                        cameras)
    assert tracker.views is not None and tracker.views.count == 8
    table = mpjpe_table(kps, truth)
    assert table['lost_frames'] == 0 and table['mpjpe_mm'] < 38.0, table['mpjpe_mm']
    arms = [np.median([r.timings_ms['arms'] for r in rs[1:]]) for rs in (plain, results)]
    assert arms[1] > arms[0], arms


def test_devloop_says_how_many_cameras_the_silhouettes_have(tracked, tmp_path, capsys):
    import json

    from occ_tools.devloop import main

    seq_dir = tracked[0]
    for extra, count in (([], 8), (['--drop-camera', '3'], 7)):
        assert main([str(seq_dir), '--json', '--frames', '3', '--cache', str(tmp_path),
                     '--grid-min', '-1', '-1', '0', '--grid-max', '1', '1', '2', *extra]) == 0
        assert json.loads(capsys.readouterr().out)['silhouette_cameras'] == count


def test_devloop_refuses_fewer_than_one_seed(capsys):
    from occ_tools.devloop import main
    with pytest.raises(SystemExit) as exc:
        main(['/nonexistent/sequence', '--seeds', '0'])
    assert exc.value.code == 2
    assert '--seeds must be >= 1' in capsys.readouterr().err
