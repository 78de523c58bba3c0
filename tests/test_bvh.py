"""BVH reader: both CMU naming schemes, units, hand-computed FK, resampling, errors."""

import numpy as np
import pytest

from occ_tools.bvh import (
    BVH_TO_WORLD,
    BvhError,
    canonical_positions,
    read_bvh,
    skeleton_scheme,
)
from occ_tools.synth.body import Body

MOTIONS = {'cmu_131_01.bvh': 'cmu-3dsmax', 'cmu_05_04.bvh': 'cmu-asf',
           'cmu_05_16.bvh': 'cmu-asf'}

TINY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Knee
  {
    OFFSET 0 -1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -2 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 0 0 0
1 2 3 90 0 0 0 90 0
"""


@pytest.mark.parametrize('fname', sorted(MOTIONS))
def test_cmu_files_read_with_both_schemes(motions_dir, fname):
    bvh = read_bvh(motions_dir / fname)
    assert skeleton_scheme(bvh.joint_names) == MOTIONS[fname]
    # 31 joints with channels + 7 End Sites in both CMU releases.
    assert len(bvh.joints) == 38
    assert sum(1 for j in bvh.joints if j.channels) == 31
    assert bvh.fps == pytest.approx(120.0, rel=1e-3)
    joints = canonical_positions(bvh)
    # Y up in the file -> Z up in the world: the head is above the pelvis, the ankles below.
    assert np.median(joints['head'][:, 2] - joints['hips'][:, 2]) > 0.3
    assert np.median(joints['hips'][:, 2] - joints['l_ankle'][:, 2]) > 0.6
    # Units plausible: the volumetric body's standing height (90th percentile over the clip).
    body = Body.from_joints(joints, bvh.fps)
    heights = [body.height(f) for f in range(0, body.num_frames, 10)]
    assert 1.5 <= np.percentile(heights, 90) <= 2.0
    assert 0.7 <= np.median(joints['hips'][:, 2] - body.lowest_point()) <= 1.1


def test_scale_multiplies_lengths(motions_dir):
    a = read_bvh(motions_dir / 'cmu_05_04.bvh').frames(0, 20)
    b = read_bvh(motions_dir / 'cmu_05_04.bvh', scale=0.5).frames(0, 20)
    np.testing.assert_allclose(b.global_positions(), 0.5 * a.global_positions(), atol=1e-12)


def test_fk_hand_computed(tmp_path):
    path = tmp_path / 'tiny.bvh'
    path.write_text(TINY)
    bvh = read_bvh(path, scale=2.0)
    assert bvh.joint_names == ['Hips', 'Knee', 'Knee_End']
    assert bvh.joints[1].rotation_order == 'ZXY'
    p = bvh.global_positions(world=False)
    # Frame 0: no rotation; root at (1, 2, 3) * 2, bones straight down (file -y), scaled by 2.
    np.testing.assert_allclose(p[0], [[2, 4, 6], [2, 2, 6], [2, -2, 6]], atol=1e-12)
    # Frame 1: root Rz(90) maps file -y to +x: knee at root + (2, 0, 0). The knee's Rx(90) maps
    # -y to -z, which Rz(90) leaves alone: end at knee + (0, 0, -4).
    np.testing.assert_allclose(p[1], [[2, 4, 6], [4, 4, 6], [4, 4, 2]], atol=1e-12)
    np.testing.assert_allclose(bvh.global_positions()[1], p[1] @ BVH_TO_WORLD.T, atol=1e-12)
    np.testing.assert_allclose(BVH_TO_WORLD @ [0, 1, 0], [0, 0, 1])
    assert np.linalg.det(BVH_TO_WORLD) == pytest.approx(1.0)


def test_resample_matches_source_frames_and_keeps_bones(motions_dir):
    bvh = read_bvh(motions_dir / 'cmu_131_01.bvh').frames(0, 241)
    # 120 -> 24 fps: output frame i lies on source frame 5 i (the file's frame time is
    # 0.008333 s, not exactly 1/120: 2 ms of drift over the clip, < 1 mm of walking).
    r = bvh.resampled(bvh.fps / 5.0)
    assert r.num_frames == 49
    np.testing.assert_allclose(r.global_positions(), bvh.global_positions()[::5], atol=1e-3)
    # 25 fps: off-grid times; slerp keeps every bone length exact.
    r25 = bvh.resampled(25.0)
    assert r25.fps == pytest.approx(25.0)
    assert r25.num_frames == int(np.floor((bvh.num_frames - 1) * bvh.frame_time * 25)) + 1
    pos = r25.global_positions()
    for k, j in enumerate(r25.joints):
        if j.parent >= 0:
            length = np.linalg.norm(pos[:, k] - pos[:, j.parent], axis=-1)
            np.testing.assert_allclose(length, np.linalg.norm(j.offset), atol=1e-9)
    # Root positions are linear interpolants of the source.
    t = np.arange(r25.num_frames) / 25.0
    src_t = np.arange(bvh.num_frames) * bvh.frame_time
    np.testing.assert_allclose(pos[:, 0, 0], np.interp(t, src_t, bvh.global_positions()[:, 0, 0]),
                               atol=1e-9)
    with pytest.raises(ValueError, match='fps'):
        bvh.resampled(0.0)


@pytest.mark.parametrize('mutate, match', [
    (lambda s: s.replace('MOTION', 'MOTON'), r'tiny\.bvh:\d+: no MOTION'),
    (lambda s: s.replace('OFFSET 0 -1 0', 'OFFSET 0 x 0'), r'tiny\.bvh:8: expected a number'),
    (lambda s: s.replace('Xrotation Yrotation\n', 'Xrotation Wrotation\n'),
     r'tiny\.bvh:9: joint Knee: unknown channel "Wrotation"'),
    (lambda s: s.replace('1 2 3 90 0 0 0 90 0', '1 2 3 90 0 0 0 90'),
     r'tiny\.bvh:20: expected 9 channel values, got 8'),
    (lambda s: s.replace('Frames: 2', 'Frames: 3'), r'tiny\.bvh:\d+: header says 3 frames'),
    (lambda s: s.replace('Frame Time: 0.5', 'Frame Time: 0'), r'tiny\.bvh:18: frame time'),
    (lambda s: s.replace('  }\n}\nMOTION', '  }\nMOTION'), r'tiny\.bvh:\d+: unexpected end'),
    (lambda s: s.replace('1 2 3 0 0 0', '1 2 nan 0 0 0'), r'tiny\.bvh:19: .*NaN'),
])
def test_malformed_files_name_file_and_line(tmp_path, mutate, match):
    path = tmp_path / 'tiny.bvh'
    path.write_text(mutate(TINY))
    with pytest.raises(BvhError, match=match):
        read_bvh(path)


def test_unknown_skeleton_names_missing_joints(tmp_path):
    path = tmp_path / 'tiny.bvh'
    path.write_text(TINY)
    with pytest.raises(ValueError, match=r'tiny\.bvh: joint names match no known skeleton'):
        canonical_positions(read_bvh(path))
    with pytest.raises(ValueError, match='scale'):
        read_bvh(path, scale=-1.0)
