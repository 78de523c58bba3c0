"""occ-mocap consistency and overlay on a small bag made here: a stick figure whose bones are
the foreground of camera 0 and of nothing in camera 1."""

import json

import cv2
import numpy as np
import pytest

from occ_fusion.props import Props
from occ_msgs_py import topics
from occ_msgs_py.camera import intrinsics, look_at
from occ_msgs_py.conversions import model_to_camera_info, numpy_to_image
from occ_tools.bagio import AtomicBagWriter
from occ_tools.cli import main as mocap_main
from occ_tools.pipeline.outputs import write_keypoints_csv
from occ_tools.runio import BONES, bone_samples

W, H = 160, 120
START, PERIOD = 1_000_000_000, 40_000_000
BACKGROUND = (40, 90, 60)
PERSON = (230, 200, 180)


def _stick_figure():
    kp = np.zeros((15, 3))
    names = topics.KEYPOINT_NAMES
    spots = {'pelvis': (0, 0, 1.0), 'neck': (0, 0, 1.5), 'head': (0, 0, 1.7),
             'l_shoulder': (0.2, 0, 1.45), 'l_elbow': (0.3, 0, 1.2), 'l_wrist': (0.35, 0, 0.95),
             'r_shoulder': (-0.2, 0, 1.45), 'r_elbow': (-0.3, 0, 1.2),
             'r_wrist': (-0.35, 0, 0.95), 'l_hip': (0.1, 0, 0.95), 'l_knee': (0.12, 0, 0.5),
             'l_ankle': (0.12, 0, 0.08), 'r_hip': (-0.1, 0, 0.95), 'r_knee': (-0.12, 0, 0.5),
             'r_ankle': (-0.12, 0, 0.08)}
    for n, p in spots.items():
        kp[names.index(n)] = p
    return kp


def _cameras():
    K = intrinsics(110.0, 110.0, 79.5, 59.5)
    return [look_at((0.3, -3.0, 1.2), (0, 0, 0.9), K, W, H, name='cam0'),
            look_at((3.0, 0.4, 1.3), (0, 0, 0.9), K, W, H, name='cam1')]


def _render(cam, kp, person: bool):
    img = np.empty((H, W, 3), np.uint8)
    img[:] = BACKGROUND
    rng = np.random.default_rng(0)
    img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    if person:
        px, _ = cam.project(bone_samples(kp, 40))
        for line in px:
            cv2.polylines(img, [np.rint(line).astype(np.int32).reshape(-1, 1, 2)], False,
                          PERSON, 5)
    return img


@pytest.fixture
def run(tmp_path):
    """A bag (2 cameras, 5 background + 3 capture frames; only camera 0 sees the figure) and an
    occ-mocap run output whose skeleton is the figure, lost in frame 1."""
    cams, kp = _cameras(), _stick_figure()
    bag = tmp_path / 'bag'
    stamps = [START + (5 + 1 + i) * PERIOD for i in range(3)]
    with AtomicBagWriter(bag) as w:
        for c, cam in enumerate(cams):
            w.write(topics.camera_info_topic(c), model_to_camera_info(cam, START - PERIOD),
                    START - PERIOD)
        for j in range(5):
            for c, cam in enumerate(cams):
                w.write(topics.background_topic(c),
                        numpy_to_image(_render(cam, kp, False), 'rgb8', START + j * PERIOD),
                        START + j * PERIOD)
        for s in stamps:
            for c, cam in enumerate(cams):
                w.write(topics.image_topic(c), numpy_to_image(_render(cam, kp, c == 0), 'rgb8',
                                                              s), s)
    out = tmp_path / 'out'
    out.mkdir()
    rows = [{'frame': i, 'time_s': i * 0.04, 'stamp_ns': s, 'has_pose': i != 1,
             'keypoints': kp if i != 1 else np.full((15, 3), np.nan)}
            for i, s in enumerate(stamps)]
    write_keypoints_csv(out / 'keypoints.csv', rows)
    return out, bag, kp


def test_consistency_is_one_where_the_figure_is_seen_and_zero_where_not(run, capsys):
    out, bag, _kp = run
    assert mocap_main(['consistency', str(out), str(bag), '--json']) == 0
    r = json.loads(capsys.readouterr().out)
    assert r['frames'] == 3 and r['frames_with_pose'] == 2 and r['frames_without_pose'] == 1
    assert r['cameras']['cam0']['inside_fraction'] >= 0.98
    assert r['cameras']['cam1']['inside_fraction'] <= 0.02
    n0, n1 = (r['cameras'][c]['samples_in_image'] for c in ('cam0', 'cam1'))
    assert n0 == n1 == 2 * len(BONES) * 11
    assert r['inside_fraction'] == pytest.approx(0.5, abs=0.02)
    assert set(r['bones']) == {b[0] for b in BONES}
    assert 'background model' in r['foreground']


def test_a_skeleton_beside_the_person_is_outside(run, capsys):
    out, bag, kp = run
    rows = [{'frame': 0, 'time_s': 0.0, 'stamp_ns': START + 6 * PERIOD, 'has_pose': True,
             'keypoints': kp + [0.0, 0.0, 0.9]}]      # floating 0.9 m above the figure
    write_keypoints_csv(out / 'keypoints.csv', rows)
    assert mocap_main(['consistency', str(out), str(bag)]) == 0
    text = capsys.readouterr().out
    frac = float(text.split('inside_fraction: ')[1].split()[0])
    assert frac < 0.3


def test_consistency_errors_are_one_line(tmp_path, run, capsys):
    out, bag, _kp = run
    assert mocap_main(['consistency', str(tmp_path), str(bag)]) == 2
    err = capsys.readouterr().err
    assert 'keypoints.trc not found' in err and err.count('\n') == 1


def test_overlay_png_grid_video_and_single_camera(run, tmp_path, capsys):
    out, bag, kp = run
    assert mocap_main(['overlay', str(out), str(bag), '--frame', '0', '--png',
                       str(tmp_path / 'one.png'), '--scale', '1']) == 0
    grid = cv2.imread(str(tmp_path / 'one.png'))
    assert grid.shape == (H, 2 * W, 3)                      # 2 cameras side by side
    cam = _cameras()[0]
    pelvis_neck = bone_samples(kp, 5)[0]
    (u, v), = np.rint(cam.project(pelvis_neck[2:3])[0]).astype(int)
    def near(u, v, colour):
        return (grid[v - 1:v + 2, u - 1:u + 2] == colour).all(axis=-1).any()

    assert near(u, v, (255, 255, 255))                      # the trunk is drawn white
    l_forearm = bone_samples(kp, 5)[4]
    (u, v), = np.rint(cam.project(l_forearm[2:3])[0]).astype(int)
    assert near(u, v, (0, 140, 255))                        # the left arm orange (BGR)
    assert np.abs(grid[H - 5, W // 2].astype(int) - BACKGROUND[::-1]).max() < 8
    # all frames into a video: 3 frames, the lost one included
    assert mocap_main(['overlay', str(out), str(bag), '--video', str(tmp_path / 'o.mp4')]) == 0
    cap = cv2.VideoCapture(str(tmp_path / 'o.mp4'))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 3
    assert mocap_main(['overlay', str(out), str(bag), '--camera', '1']) == 0
    files = sorted((out / 'overlay').glob('frame_*.png'))
    assert [f.name for f in files] == [f'frame_{i:06d}.png' for i in range(3)]
    assert cv2.imread(str(files[0])).shape == (H, W, 3)
    capsys.readouterr()
    assert mocap_main(['overlay', str(out), str(bag), '--png', str(tmp_path / 'x.png')]) == 2
    assert 'one frame' in capsys.readouterr().err
    assert mocap_main(['overlay', str(out), str(bag), '--frames', '2:9']) == 2
    assert 'the bag has 3 frames' in capsys.readouterr().err
    assert not list(tmp_path.rglob('*.part*'))


def test_overlay_draws_the_props_edges(run, tmp_path, capsys):
    out, bag, _ = run
    props = tmp_path / 'props.yaml'
    props.write_text('props:\n- {name: stool, centre_m: [0.6, 0.5, 0.25], '
                     'size_m: [0.3, 0.3, 0.5]}\n')
    assert mocap_main(['overlay', str(out), str(bag), '--frame', '0', '--camera', '0', '--png',
                       str(tmp_path / 'p.png'), '--props', str(props)]) == 0
    img = cv2.imread(str(tmp_path / 'p.png'))
    # green where the line is (anti-aliased: blended with the background at its edges)
    g = img.astype(int)
    green = (g[..., 1] - np.maximum(g[..., 0], g[..., 2]) > 60)
    cam = _cameras()[0]
    corners = Props.load(props).corners(0)
    px = np.rint(cam.project(corners)[0]).astype(int)
    assert all(green[v - 2:v + 3, u - 2:u + 3].any() for u, v in px)
    # nowhere far from the box's projection
    rows, cols = np.nonzero(green)
    assert cols.min() >= px[:, 0].min() - 3 and cols.max() <= px[:, 0].max() + 3
    assert rows.min() >= px[:, 1].min() - 3 and rows.max() <= px[:, 1].max() + 3
    props.write_text('props: 1\n')
    assert mocap_main(['overlay', str(out), str(bag), '--frame', '0', '--props',
                       str(props)]) == 2
    assert f'props file {props}' in capsys.readouterr().err



def test_prop_background_writes_a_model_per_camera_and_refuses_bad_input(run, tmp_path, capsys):
    from occ_fusion.background import BackgroundModel
    out, bag, _ = run
    props = tmp_path / 'props.yaml'
    props.write_text('props:\n- {name: stool, centre_m: [0.6, 0.5, 0.25], '
                     'size_m: [0.3, 0.3, 0.5]}\n')
    dest = tmp_path / 'bg'
    args = ['prop-background', str(out), str(bag), '--props', str(props), '--out', str(dest)]
    assert mocap_main(args) == 0
    assert 'prop pixels' in capsys.readouterr().err
    models = sorted(dest.iterdir())
    assert [m.name for m in models] == ['cam0.npz', 'cam1.npz']
    assert BackgroundModel.load(models[0]).mean.shape[:2] == (H, W)
    assert mocap_main(args) == 2
    assert 'exists and is not empty' in capsys.readouterr().err
    assert mocap_main(args + ['--force', '--sigma-floor', '6', '4', '4']) == 0
    assert not list(tmp_path.glob('*.part'))
    np.testing.assert_allclose(BackgroundModel.load(models[0]).sigma_floor, [6.0, 4.0, 4.0])
    assert mocap_main(args + ['--force', '--sigma-floor', '0']) == 2
    assert '--sigma-floor' in capsys.readouterr().err
    props.write_text('props: 1\n')
    assert mocap_main(args + ['--force']) == 2
    assert f'props file {props}' in capsys.readouterr().err
    props.write_text('props:\n- {centre_m: [0.6, 0.5, 0.25], size_m: [0.3, 0.3, 0.5]}\n')
    empty = tmp_path / 'empty_run'
    empty.mkdir()
    assert mocap_main(['prop-background', str(empty), str(bag), '--props', str(props),
                       '--out', str(tmp_path / 'bg2')]) == 2
    err = capsys.readouterr().err
    assert str(empty) in err and 'occ-mocap run output' in err
    assert not (tmp_path / 'bg2').exists()


def test_consistency_counts_the_skeleton_inside_the_props(run, tmp_path, capsys):
    out, bag, kp = run
    props = tmp_path / 'props.yaml'
    # a box around the lower legs (knees at z 0.5, ankles at 0.08): the shanks are inside
    props.write_text('props:\n- {name: block, centre_m: [0.0, 0.0, 0.25], '
                     'size_m: [0.6, 0.4, 0.5]}\n')
    assert mocap_main(['consistency', str(out), str(bag), '--json', '--props', str(props)]) == 0
    r = json.loads(capsys.readouterr().out)
    shanks = r['bones_in_props']
    assert shanks['l_knee-l_ankle'] > 0.9 and shanks['r_knee-r_ankle'] > 0.9
    assert shanks['pelvis-neck'] == 0.0
    assert 0.05 < r['in_props_fraction'] < 0.3
    props.write_text('props:\n- {centre_m: [2.0, 2.0, 0.25], size_m: [0.6, 0.4, 0.5]}\n')
    assert mocap_main(['consistency', str(out), str(bag), '--props', str(props)]) == 0
    assert 'in_props_fraction: 0.0 of the bone samples' in capsys.readouterr().out
    assert mocap_main(['consistency', str(out), str(bag), '--json']) == 0
    assert 'in_props_fraction' not in json.loads(capsys.readouterr().out)
