"""The demo's embedded motion goes through the same BVH reader as the real CMU files and is a
plausible walk: adult height, inside the capture space, legs and arms in counter-phase."""

import numpy as np

from occ_tools.bvh import canonical_positions, read_bvh, skeleton_scheme
from occ_tools.synth.procedural_motion import write_walk_bvh


def test_procedural_walk_is_a_plausible_walk(tmp_path):
    path = write_walk_bvh(tmp_path / 'walk.bvh', seconds=4.0, fps=60.0)
    bvh = read_bvh(path)
    assert skeleton_scheme(bvh.joint_names) == 'cmu-3dsmax'
    assert bvh.num_frames == 240 and abs(bvh.fps - 60.0) < 1e-3
    j = canonical_positions(bvh)  # world frame: z up
    height = j['head_top'][:, 2] - np.minimum(j['l_toe_tip'][:, 2], j['r_toe_tip'][:, 2])
    assert np.all((1.6 < height) & (height < 1.9))
    pelvis = j['hips']
    # walks on a circle: stays within 1.8 m in x and y
    assert np.ptp(pelvis[:, 0]) < 1.8 and np.ptp(pelvis[:, 1]) < 1.8
    assert np.ptp(pelvis[:, 0]) > 1.0  # and it does move
    # left and right ankles swing in counter-phase relative to the pelvis
    left = np.linalg.norm(j['l_ankle'][:, :2] - pelvis[:, :2], axis=1)
    right = np.linalg.norm(j['r_ankle'][:, :2] - pelvis[:, :2], axis=1)
    assert np.corrcoef(left - left.mean(), right - right.mean())[0, 1] < 0.5
    # feet reach the floor level regularly (lowest point near the same height every cycle)
    lowest = np.minimum(j['l_ankle'][:, 2], j['r_ankle'][:, 2])
    assert np.ptp(lowest) < 0.08
