"""bench-fusion end to end on a tiny synthetic sequence: it runs and reports sane figures (the
figures themselves are measured and printed by the benchmark, never asserted as speeds)."""

import json
from pathlib import Path

import numpy as np
import pytest

from occ_fusion.grid import GridSpec
from occ_tools.bench.fusion import main, true_occupancy


@pytest.fixture(scope='module')
def tiny_sequence(tmp_path_factory) -> Path:
    from occ_tools.synth.generate import SynthConfig, generate
    from occ_tools.synth.procedural_motion import write_walk_bvh

    root = tmp_path_factory.mktemp('bench')
    motion = write_walk_bvh(root / 'walk.bvh', seconds=1.0, fps=25.0)
    config = SynthConfig(motion=motion, cameras=4, frames=2, width=160, height=120,
                         background_frames=3)
    return generate(root / 'seq', config, progress=lambda msg: None)


def test_bench_json_has_every_figure(tiny_sequence, capsys):
    assert main([str(tiny_sequence), '--voxel', '0.05', '--frames', '2', '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ('fps', 'reference_fps', 'visual_hull_fps', 'iou', 'visual_hull_iou',
                'ideal_visual_hull_iou', 'voxels', 'cameras'):
        assert key in result
    assert result['voxels'] == 40 * 40 * 40 and result['cameras'] == 4
    assert result['frames'] == 2
    for key in ('fps', 'reference_fps', 'visual_hull_fps'):
        assert result[key] > 0
    for key in ('iou', 'visual_hull_iou', 'ideal_visual_hull_iou'):
        assert 0.0 <= result[key] <= 1.0
    # the ideal hull of a person seen by 4 cameras at 5 cm overlaps the body substantially
    assert result['ideal_visual_hull_iou'] > 0.3
    # Our fusion thresholded at 0.5 against the true body: it matches the ideal visual hull (the
    # true silhouettes carved) of this clean sequence (measured: both 0.507, ratio 1.000). A
    # pixel term that loses the person, or a sensor model that lets background leak in, falls
    # below it. The floor leaves 2 % of the ideal hull for float rounding across builds.
    assert result['iou'] >= 0.98 * result['ideal_visual_hull_iou'], result
    assert result['iou'] > 0.49, result
    # the reference computes the same grid (float32 sums against float64)
    assert result['reference_max_abs_diff'] < 1e-3
    assert set(result['profile']) == {'pixel_terms_ms', 'window_sums_ms', 'gather_sigmoid_ms',
                                      'coarse_pass_ms', 'refine_ms', 'fine_pass_ms',
                                      'refined_cells_mean', 'evaluated_voxels_mean'}
    # ours is coarse to fine; the full grid beside it, on the same side of the threshold nearly
    # everywhere (a few voxels at most per frame)
    assert result['coarse_factor'] == 2 and result['full_grid_fps'] > 0
    assert abs(result['iou'] - result['full_grid_iou']) < 0.02
    assert result['full_grid_reference_max_abs_diff'] < 1e-3
    assert 0 < result['profile']['evaluated_voxels_mean'] < result['voxels']


def test_bench_full_grid_as_ours_and_the_following_grid(tiny_sequence, capsys):
    assert main([str(tiny_sequence), '--voxel', '0.1', '--frames', '2', '--coarse-factor', '1',
                 '--follow', '--search-period', '2', '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert result['full_grid_mismatch_voxels'] == 0 and 'coarse_pass_ms' not in result['profile']
    follow = result['follow']
    assert follow['mean_ms'] > 0 and follow['volume_m3'] > 1.0 and follow['search_period'] == 2


def test_bench_table_and_bad_arguments(tiny_sequence, capsys):
    assert main([str(tiny_sequence), '--voxel', '0.1', '--frames', '1', '--threads', '1']) == 0
    out = capsys.readouterr().out
    assert 'occupancy grid (ours)' in out and 'ideal visual hull' in out
    assert main([str(tiny_sequence), '--voxel', '-1']) == 2
    assert 'voxel_size' in capsys.readouterr().err
    assert main([str(tiny_sequence.parent / 'missing')]) == 2


def test_true_occupancy_matches_contains_everywhere(tiny_sequence):
    from occ_tools.synth.body import load_body

    body = load_body(tiny_sequence / 'ground_truth_body.npz')
    grid = GridSpec((-1, -1, 0), (1, 1, 2), 0.1)
    fast = true_occupancy(body, grid, 1)
    full = body.contains(grid.centers(), 1).reshape(grid.shape)
    np.testing.assert_array_equal(fast, full)
    assert full.any()
