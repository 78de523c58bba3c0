"""The procedural motions go through the same BVH reader as the real CMU files. The demo's walk
is a plausible walk: adult height, inside the capture space, legs and arms in counter-phase; the
dance goes beyond a walker's hip range, with a pirouette and a leap."""

import numpy as np

from occ_tools.bvh import canonical_positions, read_bvh, skeleton_scheme
from occ_tools.synth.procedural_motion import (
    DANCE_PERIOD_S,
    DANCE_SPIN,
    write_dance_bvh,
    write_walk_bvh,
)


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


def _thigh_angles(j, side):
    """Per frame the thigh's flexion (forward +) and abduction (outward +), rad, in the frame
    of the hips (the hip line and the world's vertical)."""
    lat = j['l_hip'] - j['r_hip']
    lat[:, 2] = 0.0
    lat /= np.linalg.norm(lat, axis=1, keepdims=True)
    up = np.array([0.0, 0.0, 1.0])
    fwd = np.cross(lat, up)
    th = j[f'{side}_knee'] - j[f'{side}_hip']
    th /= np.linalg.norm(th, axis=1, keepdims=True)
    out = 1.0 if side == 'l' else -1.0
    flexion = np.arctan2(np.sum(th * fwd, axis=1), -th[:, 2])
    abduction = np.arcsin(np.clip(out * np.sum(th * lat, axis=1), -1.0, 1.0))
    return flexion, abduction


def test_procedural_dance_goes_beyond_a_walkers_range(tmp_path):
    path = write_dance_bvh(tmp_path / 'dance.bvh', seconds=DANCE_PERIOD_S, fps=50.0)
    bvh = read_bvh(path)
    assert skeleton_scheme(bvh.joint_names) == 'cmu-3dsmax'
    assert bvh.num_frames == 500
    j = canonical_positions(bvh)
    pelvis = j['hips']
    assert np.all(np.abs(pelvis[:, :2]) < 1.2)                  # inside the capture space
    assert np.ptp(pelvis[:, 0]) > 0.6                            # and it travels
    for side in 'lr':
        flexion, abduction = _thigh_angles(j, side)
        # a front kick, a side extension and an arabesque of each leg: past the hip range of
        # a skeleton made for walking (flexion -0.5..2.1, abduction -0.5..0.8 rad)
        assert flexion.max() > 1.3, side
        assert abduction.max() > 1.0, side
        assert flexion.min() < -0.8, side
    ankle_z = np.stack([j['l_ankle'][:, 2], j['r_ankle'][:, 2]])
    t = np.arange(bvh.num_frames) / 50.0
    # a foot on the floor (the sole ~8 cm below the ankle) but around the leap, both feet off
    # in it
    assert np.all(ankle_z.min(axis=0)[(t < 8.9) | (t > 9.6)] < 0.10)
    assert np.all(ankle_z.min(axis=0)[(t > 9.15) & (t < 9.35)] > 0.5)
    # the pirouette: a whole extra turn of the hip line within DANCE_SPIN
    lat = j['l_hip'] - j['r_hip']
    yaw = np.unwrap(np.arctan2(lat[:, 1], lat[:, 0]))
    s0, s1, _ = DANCE_SPIN
    spin = (t >= s0) & (t <= s1)
    turned = abs(yaw[spin][-1] - yaw[spin][0])
    assert turned > np.radians(360.0)
