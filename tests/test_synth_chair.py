"""A seated person on a chair: the procedural seated motion and occ-synth's ``chair`` option.

The seated BVH loads with the project's reader and is a plausible sitting pose (feet on the floor,
thighs horizontal, shins vertical, trunk upright, arms moving between the lap and away from the
body). With ``chair=true`` the chair stands in the capture frames but not in the background
plates, hides the body where it is in front of it (those pixels are not silhouette) and is hidden
by the body where the body is in front; with ``chair=false`` nothing changes. Sequences are small
(4 cameras, 160x120, 2 frames) and need no real data.
"""

import hashlib
from pathlib import Path

import numpy as np
import pytest
import yaml

from occ_fusion.props import Props
from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.bvh import canonical_positions, read_bvh, skeleton_scheme
from occ_tools.seq4d import open_sequence
from occ_tools.synth import cli, procedural_motion
from occ_tools.synth.body import load_body
from occ_tools.synth.chair import place_chair
from occ_tools.synth.generate import SynthConfig, generate, placed_body
from occ_tools.synth.render import Renderer, RenderOptions
from occ_tools.synth.rig import default_rig

W, H, CAMS, FRAMES, FACING = 160, 120, 4, 2, 30.0
KP = KEYPOINT_NAMES.index


@pytest.fixture(scope='module')
def sit_bvh(tmp_path_factory):
    d = tmp_path_factory.mktemp('sit')
    return procedural_motion.write_sit_bvh(d / 'sit.bvh', seconds=8.0, fps=25.0,
                                           facing_deg=FACING)


def _config(motion, **options):
    opts = None if options.get('absent') else RenderOptions(
        **{k: v for k, v in options.items() if k != 'absent'})
    return SynthConfig(motion=motion, cameras=CAMS, frames=FRAMES, width=W, height=H, seed=3,
                       background_frames=2, options=opts)


@pytest.fixture(scope='module')
def seqs(sit_bvh, tmp_path_factory):
    """The same seated clip with the chair, with chair=false and with the option absent."""
    root = tmp_path_factory.mktemp('seqs')
    out = {}
    for name, opts in (('chair', dict(chair=True)), ('no_chair', dict(chair=False)),
                       ('absent', dict(absent=True)),
                       ('chair_bg', dict(chair=True, chair_in_background=True))):
        out[name] = open_sequence(generate(root / name, _config(sit_bvh, **opts),
                                           progress=lambda m: None))
    return out


def _chair_renderer(seq) -> Renderer:
    """A renderer with the chair of ``seq``, placed again from its ground-truth body."""
    chair = place_chair(load_body(seq.body_path), 0)
    return Renderer(seq.cameras, RenderOptions(chair=True), 3, chair=chair)


def _digest(root: Path, pattern: str) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob(pattern)) if p.is_file()}


def _angle_from(v, axis):
    """Angle (deg) of vectors (..., 3) from the unit ``axis``, sign-blind."""
    c = np.abs(v @ np.asarray(axis)) / np.linalg.norm(v, axis=-1)
    return np.degrees(np.arccos(np.clip(c, 0.0, 1.0)))


def _segment_distance(p, a, b):
    """Distance (F,) of points p (F, 3) from segments a-b (F, 3)."""
    ab = b - a
    h = np.clip(np.sum((p - a) * ab, -1) / np.sum(ab * ab, -1), 0.0, 1.0)
    return np.linalg.norm(p - (a + h[:, None] * ab), axis=-1)


# -- the seated motion ----------------------------------------------------------------------------
def test_seated_bvh_is_a_seated_pose(sit_bvh):
    bvh = read_bvh(sit_bvh)
    assert skeleton_scheme(bvh.joint_names) == 'cmu-3dsmax'
    assert bvh.num_frames == 200 and abs(bvh.fps - 25.0) < 1e-3
    canonical_positions(bvh)
    body, offset, _ = placed_body(SynthConfig(motion=sit_bvh))
    kp = body.keypoints
    # The file itself puts the feet on the floor (placement hardly moves it), and they stay.
    assert abs(offset[2]) < 0.02
    feet = [body.capsule_names.index(n) for n in ('l_foot', 'r_foot')]
    low = (np.minimum(body.capsule_a[:, feet, 2], body.capsule_b[:, feet, 2])
           - body.capsule_radius[feet])
    assert np.all(np.abs(low) < 0.02)
    # Seat height: the hip joints about on the knees' level, half a metre up.
    for side in 'lr':
        hip, knee, ankle = (kp[:, KP(f'{side}_{j}')] for j in ('hip', 'knee', 'ankle'))
        assert np.all((0.45 < hip[:, 2]) & (hip[:, 2] < 0.56))
        assert _angle_from(knee - hip, [0, 0, 1])[0] > 85.0      # thigh horizontal
        assert _angle_from(ankle - knee, [0, 0, 1])[0] < 5.0     # shin vertical
        # the legs stay put over the clip
        assert np.ptp(knee, axis=0).max() < 0.005 and np.ptp(ankle, axis=0).max() < 0.005
    pelvis = kp[:, KP('pelvis')]
    assert np.ptp(pelvis, axis=0).max() < 1e-6
    # Facing: the thighs point along the requested heading (BVH +Z is world -y).
    thigh = kp[0, KP('l_knee')] - kp[0, KP('l_hip')]
    a = np.radians(FACING)
    np.testing.assert_allclose(thigh[:2] / np.linalg.norm(thigh[:2]),
                               [np.sin(a), -np.cos(a)], atol=0.01)
    # Trunk upright, swaying a few degrees.
    trunk = _angle_from(kp[:, KP('neck')] - pelvis, [0, 0, 1])
    assert trunk.max() < 10.0 and np.ptp(trunk) > 1.0


def test_seated_arms_move_between_lap_and_away(sit_bvh):
    body, _, _ = placed_body(SynthConfig(motion=sit_bvh))
    kp = body.keypoints
    pelvis, neck = kp[:, KP('pelvis')], kp[:, KP('neck')]
    for side in 'lr':
        wrist = kp[:, KP(f'{side}_wrist')]
        assert np.linalg.norm(wrist - wrist[0], axis=1).max() > 0.3
        assert np.linalg.norm(np.diff(wrist, axis=0), axis=1).sum() > 1.0
        thigh = _segment_distance(wrist, kp[:, KP(f'{side}_hip')], kp[:, KP(f'{side}_knee')])
        trunk = _segment_distance(wrist, pelvis, neck)
        on_lap = thigh < 0.2          # the thigh radius is 0.08 m, the forearm 0.04 m
        away = (thigh > 0.25) & (trunk > 0.3)
        assert on_lap[0] and on_lap.mean() > 0.25, side
        assert away.mean() > 0.1, side
        # Smooth: no wrist faster than 1.5 m/s.
        assert np.linalg.norm(np.diff(wrist, axis=0), axis=1).max() * 25.0 < 1.5
        elbow = kp[:, KP(f'{side}_elbow')]
        upper, fore = kp[:, KP(f'{side}_shoulder')] - elbow, wrist - elbow
        inner = np.degrees(np.arccos(np.clip(np.sum(upper * fore, -1) / (
            np.linalg.norm(upper, axis=1) * np.linalg.norm(fore, axis=1)), -1.0, 1.0)))
        assert np.ptp(inner) > 60.0     # the elbow flexes and extends


def test_procedural_motion_command_line(tmp_path, capsys):
    assert procedural_motion.main([str(tmp_path / 's.bvh'), '--motion', 'sit',
                                   '--seconds', '2', '--fps', '30']) == 0
    assert read_bvh(tmp_path / 's.bvh').num_frames == 60
    # The default is still the walk, byte for byte what write_walk_bvh writes.
    assert procedural_motion.main([str(tmp_path / 'w.bvh'), '--seconds', '2']) == 0
    procedural_motion.write_walk_bvh(tmp_path / 'w2.bvh', seconds=2.0)
    assert (tmp_path / 'w.bvh').read_bytes() == (tmp_path / 'w2.bvh').read_bytes()
    for bad, match in ((['--motion', 'fly'], 'invalid choice'),
                       (['--facing', '10'], '--facing applies to --motion sit only'),
                       (['--motion', 'sit', '--seconds', '0'], 'must be > 0')):
        with pytest.raises(SystemExit):
            procedural_motion.main([str(tmp_path / 'x.bvh'), *bad])
        assert match in capsys.readouterr().err
    assert not (tmp_path / 'x.bvh').exists()


# -- the chair ------------------------------------------------------------------------------------
def test_chair_metadata_and_geometry(seqs):
    meta = yaml.safe_load((seqs['chair'].root / 'sequence.yaml').read_text())
    assert meta['render_options']['chair'] is True
    assert yaml.safe_load((seqs['no_chair'].root / 'sequence.yaml').read_text())['chair'] is None
    chair = meta['chair']
    boxes = {b['name']: b for b in chair['boxes']}
    assert sorted(boxes) == ['back_rest', 'leg_back_left', 'leg_back_right', 'leg_front_left',
                             'leg_front_right', 'seat']
    body = load_body(seqs['chair'].body_path)
    kp = body.keypoints[0]
    thighs = [body.capsule_names.index(n) for n in ('l_thigh', 'r_thigh')]
    thigh_low = np.min(np.minimum(body.capsule_a[0, thighs, 2], body.capsule_b[0, thighs, 2])
                       - body.capsule_radius[thighs])
    seat = np.array(boxes['seat']['corners_m'])
    np.testing.assert_allclose(sorted(boxes['seat']['size_m']), [0.04, 0.45, 0.45], atol=1e-9)
    assert -0.01 < seat[:, 2].max() - thigh_low < 0.0          # just under the thighs
    for name in boxes:
        if name.startswith('leg_'):
            legs = np.array(boxes[name]['corners_m'])
            assert legs[:, 2].min() == pytest.approx(0.0, abs=1e-9)
            assert legs[:, 2].max() == pytest.approx(seat[:, 2].min(), abs=1e-6)
            np.testing.assert_allclose(sorted(boxes[name]['size_m'])[:2], [0.035, 0.035])
    back = np.array(boxes['back_rest']['corners_m'])
    assert 0.85 <= back[:, 2].max() <= 0.9
    fwd = np.array(chair['forward'])
    a = np.radians(FACING)
    np.testing.assert_allclose(fwd, [np.sin(a), -np.cos(a), 0.0], atol=0.01)
    pelvis = kp[KP('pelvis')]
    # The back rest is behind the pelvis, the seat's front edge behind the knees.
    assert ((back - pelvis) @ fwd).max() < -0.1
    assert ((seat - pelvis) @ fwd).max() < ((kp[KP('l_knee')] - pelvis) @ fwd)
    # The seat is centred on the person sideways.
    left = np.cross([0, 0, 1], fwd)
    assert abs(np.mean((seat - pelvis) @ left)) < 0.01


def test_the_chair_is_written_as_props_the_fusion_reads(seqs):
    props = Props.load(seqs['chair'].root / 'props.yaml')
    assert not (seqs['no_chair'].root / 'props.yaml').exists()
    boxes = {b['name']: b for b in yaml.safe_load(
        (seqs['chair'].root / 'sequence.yaml').read_text())['chair']['boxes']}
    assert props.names == ('seat', 'back_rest')
    # every corner of every chair box is inside the props (faces included, rounding allowed)
    for box in boxes.values():
        corners = np.array(box['corners_m'])
        centre = corners.mean(axis=0)
        assert np.all(props.inside(centre + 0.999 * (corners - centre))), box['name']
    # the seat block stands on the floor and ends at the seat's top
    seat = np.array(boxes['seat']['corners_m'])
    assert props.centres[0, 2] - props.sizes[0, 2] / 2 == pytest.approx(0.0, abs=1e-6)
    assert props.centres[0, 2] + props.sizes[0, 2] / 2 == pytest.approx(seat[:, 2].max(), abs=1e-6)


def test_chair_only_in_capture_frames(seqs):
    chair, no_chair = seqs['chair'], seqs['no_chair']
    # Background plates are of the empty room: identical with and without the chair.
    assert (_digest(chair.root / 'Background', '*.png')
            == _digest(no_chair.root / 'Background', '*.png'))
    renderer = _chair_renderer(chair)
    seen = 0
    for c in range(CAMS):
        visible = renderer.chair_views[c].depth < renderer.views[c].depth
        silh = chair.read_silhouette(c, 0) == 255
        shown = visible & ~silh
        img = chair.read_image(c, 0).astype(int)
        ref = no_chair.read_image(c, 0).astype(int)
        bg = chair.read_background(c, 0).astype(int)
        # The chair's pixels differ from the background plate, ...
        if shown.sum() > 15:
            seen += 1
            assert np.abs(img[shown] - bg[shown]).sum(-1).mean() > 40
            # ... and are wood brown (R > G > B), not body colours.
            r, g, b = img[shown].mean(0)
            assert r > g + 20 > b + 40
        # Nothing else changes: every other pixel is as without the chair.
        differs = np.any(img != ref, axis=-1)
        assert not np.any(differs & ~shown)
    assert seen == CAMS


def test_chair_in_background_puts_it_in_the_plates_and_keeps_the_capture(seqs):
    """chair_in_background: the background plates show the chair (a background recorded with
    the chair in place); the capture frames are those of chair=true."""
    chair, chair_bg, no_chair = seqs['chair'], seqs['chair_bg'], seqs['no_chair']
    frames = _digest(chair.root / chair.name, '*.png')
    assert frames and frames == _digest(chair_bg.root / chair_bg.name, '*.png')
    renderer = _chair_renderer(chair)
    for c in range(CAMS):
        visible = renderer.chair_views[c].depth < renderer.views[c].depth
        with_chair = chair_bg.read_background(c, 0).astype(int)
        empty = no_chair.read_background(c, 0).astype(int)
        assert np.abs(with_chair[visible] - empty[visible]).sum(-1).mean() > 40
        assert np.array_equal(with_chair[~visible], empty[~visible])
    with pytest.raises(ValueError, match='needs chair=true'):
        RenderOptions(chair_in_background=True)


def test_chair_occludes_the_body_and_the_body_the_chair(seqs):
    chair, no_chair = seqs['chair'], seqs['no_chair']
    renderer = _chair_renderer(chair)
    ch = renderer.chair
    seat = ch.box('seat').centre
    facing = [float((cam.center_in_world - seat) @ ch.forward) for cam in chair.cameras]
    behind, front = int(np.argmin(facing)), int(np.argmax(facing))
    assert facing[behind] < -1.0 and facing[front] > 1.0
    for c in range(CAMS):
        with_chair = chair.read_silhouette(c, 0) == 255
        without = no_chair.read_silhouette(c, 0) == 255
        assert not np.any(with_chair & ~without)          # the chair only takes pixels away
        hidden = without & ~with_chair
        # where the body is hidden, the chair is nearer than the body
        assert np.all(renderer.chair_views[c].mask[hidden])
    # Seen from behind, the back rest hides the lower back: many fewer silhouette pixels.
    hidden = (np.sum(no_chair.read_silhouette(behind, 0) == 255)
              - np.sum(chair.read_silhouette(behind, 0) == 255))
    assert hidden > 0.1 * np.sum(no_chair.read_silhouette(behind, 0) == 255)
    # Seen from the front, the person hides part of the chair (the body wins the depth test).
    mask = renderer.chair_views[front].mask
    assert np.sum(mask & (chair.read_silhouette(front, 0) == 255)) > 20
    # The true volume is the person alone: it does not change with the chair.
    np.testing.assert_array_equal(np.load(chair.body_path)['keypoints'],
                                  np.load(no_chair.body_path)['keypoints'])


def test_chair_false_renders_as_before(seqs):
    """chair=false (and the option absent) render byte-identical images and silhouettes."""
    a = _digest(seqs['no_chair'].root, '*.png')
    b = _digest(seqs['absent'].root, '*.png')
    assert len(a) == CAMS * (FRAMES + FRAMES + 2) and a == b
    # Without a chair the renderer's capture views are the empty room itself.
    r = Renderer(default_rig(1, 32, 24), RenderOptions(), 0)
    assert r.capture_views is r.views and r.chair_views is None


def test_bad_chair_values_are_reported(tmp_path, capsys):
    walk = procedural_motion.write_walk_bvh(tmp_path / 'walk.bvh', seconds=1.0, fps=25.0)
    args = [str(tmp_path / 'seq'), '--motion', str(walk), '--cameras', '1', '--frames', '1',
            '--width', '32', '--height', '24', '--background-frames', '0']
    assert cli.main(args + ['--set', 'chair=maybe']) == 2
    assert '--set chair: expected true/false, got "maybe"' in capsys.readouterr().err
    # A chair needs a seated person.
    assert cli.main(args + ['--set', 'chair=true']) == 2
    err = capsys.readouterr().err
    assert 'chair=true needs a person seated at the first frame' in err and '--motion sit' in err
    assert not (tmp_path / 'seq').exists()
    with pytest.raises(ValueError, match='chair must be true or false'):
        RenderOptions(chair='yes')
    cams = default_rig(1, 32, 24)
    with pytest.raises(ValueError, match='needs the chair'):
        Renderer(cams, RenderOptions(chair=True), 0)
