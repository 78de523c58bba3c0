"""The synthetic ground truth agrees with what the cameras see.

A small hard sequence (3 cameras, 160x120, 3 frames, every effect on): each keypoint lies in the
true silhouette of every camera that sees it, every voxel inside the body projects into every
silhouette, and the projected voxels cover the silhouettes (so they are not too large either).
"""

import cv2
import numpy as np
import pytest
import yaml

from occ_msgs_py.camera import read_projection_txt
from occ_msgs_py.rig import load_rig
from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.seq4d import open_sequence
from occ_tools.synth.body import Body, load_body
from occ_tools.synth.generate import SynthConfig, generate
from occ_tools.synth.render import PRESETS
from occ_tools.trc import read_trc

W, H, CAMS, FRAMES = 160, 120, 3, 3


@pytest.fixture(scope='module')
def hard_seq(tmp_path_factory, motions_dir_module):
    out = tmp_path_factory.mktemp('synth') / 'hard'
    config = SynthConfig(motion=motions_dir_module / 'cmu_05_04.bvh', cameras=CAMS,
                         frames=FRAMES, width=W, height=H, seed=5, preset='hard',
                         background_frames=2, start_frame=40)
    generate(out, config, progress=lambda msg: None)
    return open_sequence(out)


@pytest.fixture(scope='module')
def motions_dir_module():
    from conftest import SHARED_DATA

    d = SHARED_DATA / 'motions'
    if not d.is_dir():
        pytest.skip(f'real data {d} is absent (see ../shared/data/README.md)')
    return d


def _dilate(mask, px):
    k = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return cv2.dilate(mask, k)


def test_layout_and_metadata(hard_seq):
    seq = hard_seq
    root = seq.root
    assert seq.layout == 'occ-synth' and seq.name == 'cmu_05_04'
    assert [c.name for c in seq.cameras] == ['cam0', 'cam1', 'cam2']
    assert seq.num_frames == FRAMES and seq.num_background_frames == 2 and seq.fps == 25.0
    meta = yaml.safe_load((root / 'sequence.yaml').read_text())
    assert meta['preset'] == 'hard' and meta['seed'] == 5 and meta['frames'] == FRAMES
    assert meta['effects']['shadow'] == {'enabled': True, 'level': PRESETS['hard'].shadow_level}
    assert (root / 'cmu_05_04' / 'SilhouettesPictures' / 'cam-002' / 'silh_000002.png').is_file()
    # setup/camNN.txt and rig.yaml describe the same cameras.
    rig = load_rig(root / 'rig.yaml')
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1.5, -1.5, 0.0], [1.5, 1.5, 2.0], size=(50, 3))
    for i, cam in enumerate(rig):
        txt = read_projection_txt(root / 'setup' / f'cam{i:02d}.txt', W, H)
        np.testing.assert_allclose(txt.project(pts)[0], cam.project(pts)[0], atol=1e-6)
    # The images are RGB of the right size; the silhouettes binary and non-empty.
    img = seq.read_image(1, 2)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    for c in range(CAMS):
        silh = seq.read_silhouette(c, 0)
        assert set(np.unique(silh)) == {0, 255}


def test_placement_centred_on_floor(hard_seq):
    body = load_body(hard_seq.body_path)
    assert body.num_frames == FRAMES
    pelvis = body.keypoints[:, KEYPOINT_NAMES.index('pelvis'), :2]
    np.testing.assert_allclose(0.5 * (pelvis.min(0) + pelvis.max(0)), 0.0, atol=1e-9)
    feet = [body.capsule_names.index(n) for n in ('l_foot', 'r_foot')]
    low = (np.minimum(body.capsule_a[:, feet, 2], body.capsule_b[:, feet, 2])
           - body.capsule_radius[feet]).min()
    assert low == pytest.approx(0.0, abs=1e-9)
    trc = read_trc(hard_seq.ground_truth_path)
    assert trc.marker_names == list(KEYPOINT_NAMES) and trc.data_rate == 25.0
    np.testing.assert_allclose(trc.positions, body.keypoints, atol=1e-6)


def test_keypoints_project_inside_true_silhouettes(hard_seq):
    body = load_body(hard_seq.body_path)
    seen = 0
    for f in range(FRAMES):
        assert body.contains(body.keypoints[f], f).all()
        for c, cam in enumerate(hard_seq.cameras):
            silh = _dilate(hard_seq.read_silhouette(c, f), 2)
            pix, _ = cam.project(body.keypoints[f])
            inside = cam.in_image(pix)
            for k in np.flatnonzero(inside):
                u, v = np.round(pix[k]).astype(int)
                assert silh[v, u] == 255, (f'{KEYPOINT_NAMES[k]} of frame {f} projects outside '
                                           f'the silhouette of {cam.name}')
                seen += 1
    assert seen >= 0.9 * FRAMES * CAMS * len(KEYPOINT_NAMES)


def test_contains_agrees_with_silhouettes(hard_seq):
    body = load_body(hard_seq.body_path)
    voxel = 0.02
    for f in range(FRAMES):
        lo, hi = body.bounds(f)
        axes = [np.arange(a, b, voxel) + 0.5 * voxel for a, b in zip(lo, hi, strict=True)]
        grid = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
        inside = grid[body.contains(grid, f)]
        assert inside.shape[0] > 1000
        for c, cam in enumerate(hard_seq.cameras):
            silh = hard_seq.read_silhouette(c, f)
            pix, _ = cam.project(inside)
            ok = cam.in_image(pix)
            uv = np.round(pix[ok]).astype(int)
            # Inside voxels -> inside the silhouette (1 px for rounding at the boundary).
            hit = _dilate(silh, 1)[uv[:, 1], uv[:, 0]]
            assert np.all(hit == 255), f'frame {f} {cam.name}: {np.sum(hit == 0)} voxels outside'
            # And the projected voxels cover the silhouette: it is not larger than the body.
            cover = np.zeros_like(silh)
            cover[uv[:, 1], uv[:, 0]] = 255
            covered = _dilate(cover, 1)[silh == 255] == 255
            assert covered.mean() > 0.97, f'frame {f} {cam.name}: silhouette larger than body'


def test_body_round_trip_and_errors(hard_seq, tmp_path):
    body = load_body(hard_seq.body_path)
    body.save(tmp_path / 'b.npz')
    again = Body.load(tmp_path / 'b.npz')
    np.testing.assert_array_equal(again.capsule_a, body.capsule_a)
    np.testing.assert_array_equal(again.ellipsoid_axes, body.ellipsoid_axes)
    assert again.capsule_names == body.capsule_names
    # A point far away and the origin below the floor are outside; the pelvis is inside.
    pts = np.array([[10.0, 0.0, 1.0], [0.0, 0.0, -0.5], body.keypoints[0, 0]])
    np.testing.assert_array_equal(body.contains(pts, 0), [False, False, True])
    with pytest.raises(ValueError, match='shape'):
        body.contains(np.zeros(3), 0)
    with pytest.raises(ValueError, match='frame 3 out of range'):
        body.contains(pts, 3)
    (tmp_path / 'bad.npz').write_bytes(b'not an npz')
    with pytest.raises(ValueError, match=r'bad\.npz'):
        Body.load(tmp_path / 'bad.npz')


def test_shadow_is_not_silhouette(motions_dir_module, tmp_path):
    """Switching the shadow on darkens the floor near the feet but leaves silhouettes alone."""
    base = dict(motion=motions_dir_module / 'cmu_131_01.bvh', cameras=2, frames=1, width=W,
                height=H, seed=1, background_frames=0, start_frame=60)
    off = PRESETS['clean'].__class__(noise=False)
    on = PRESETS['clean'].__class__(noise=False, shadow=True, shadow_level=0.6)
    a = open_sequence(generate(tmp_path / 'a', SynthConfig(options=off, **base),
                               progress=lambda m: None))
    b = open_sequence(generate(tmp_path / 'b', SynthConfig(options=on, **base),
                               progress=lambda m: None))
    for c in range(2):
        np.testing.assert_array_equal(a.read_silhouette(c, 0), b.read_silhouette(c, 0))
        ia = a.read_image(c, 0).astype(int)
        ib = b.read_image(c, 0).astype(int)
        body = a.read_silhouette(c, 0) == 255
        np.testing.assert_array_equal(ia[body], ib[body])
        darker = (ia - ib).sum(-1)
        assert darker.min() >= 0 and np.sum(darker > 10) > 20
