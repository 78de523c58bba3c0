"""occ-replay convert on videos: the uu-seated layout and explicit --video options, offsets,
ranges, strides, the three kinds of background, and clear errors naming the file."""

import cv2
import numpy as np
import pytest

from occ_msgs_py import topics
from occ_msgs_py.camera import intrinsics, look_at
from occ_msgs_py.conversions import camera_info_to_model, image_to_rgb
from occ_msgs_py.rig import save_rig
from occ_tools.bagio import read_messages
from occ_tools.replay import main as replay_main

W, H = 64, 48


def _value(cam: int, frame: int) -> int:
    """The grey level of frame ``frame`` of camera ``cam``'s capture video."""
    return 5 * frame + 100 * cam


def _write_video(path, values, fourcc='FFV1'):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 25, (W, H))
    assert w.isOpened(), path
    for v in values:
        img = np.full((H, W, 3), v, np.uint8)
        img[:4, :4] = 255 - v                       # not uniform: a median has work to do
        w.write(img)
    w.release()


def _cameras():
    K = intrinsics(60.0, 60.0, 31.5, 23.5)
    return [look_at((2.0 * np.cos(a), 2.0 * np.sin(a), 1.5), (0, 0, 0.8), K, W, H,
                    name=f'cam{k}') for k, a in enumerate((0.3, 2.0))]


def _write_config(path, cam):
    """OpenCV FileStorage as uu-seated: millimetres, world +z down."""
    A = np.diag([1.0, -1.0, -1.0])
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write('CameraMatrix', cam.K)
    fs.write('DistortionCoeffs', np.zeros((1, 5)))
    fs.write('Rotation', cv2.Rodrigues(cam.world2cam_R @ A)[0])
    fs.write('Translation', (cam.world2cam_t * 1000).reshape(3, 1))
    fs.release()


@pytest.fixture
def recording(tmp_path):
    """Two cameras in the uu-seated layout: 12 capture frames, 9 background frames."""
    root = tmp_path / 'rec'
    for k, cam in enumerate(_cameras()):
        d = root / f'cam{k + 1}'
        d.mkdir(parents=True)
        _write_video(d / 'video.mkv', [_value(k, i) for i in range(12)])
        _write_video(d / 'background.mkv', [200 + k + 0 * j for j in range(9)])
        _write_config(d / 'config.xml', cam)
    return root


def _bag(bag_dir):
    """{topic: [(stamp, mean grey level or model)]} of a converted bag."""
    out = {}
    for topic, stamp, msg in read_messages(bag_dir):
        value = (camera_info_to_model(msg) if topic.endswith('camera_info')
                 else image_to_rgb(msg))
        out.setdefault(topic, []).append((stamp, value))
    return out


def _levels(frames):
    return [int(round(float(np.median(img)))) for _stamp, img in frames]


def test_uu_seated_layout_converts_as_it_is(recording, tmp_path, capsys):
    bag = tmp_path / 'bag'
    assert replay_main(['convert', str(recording), str(bag), '--quiet']) == 0
    err = capsys.readouterr().err
    assert err == ''                                       # --quiet: no notes, no warning
    assert replay_main(['convert', str(recording), str(bag), '--force']) == 0
    err = capsys.readouterr().err
    assert 'cam0 <- cam1' in err and 'turned over' in err and 'warning' not in err
    msgs = _bag(bag)
    for k in range(2):
        assert _levels(msgs[topics.image_topic(k)]) == [_value(k, i) for i in range(12)]
        assert _levels(msgs[topics.background_topic(k)]) == [200 + k] * 9
        model = msgs[topics.camera_info_topic(k)][0][1]
        truth = _cameras()[k]
        np.testing.assert_allclose(model.world2cam_R, truth.world2cam_R, atol=1e-6)
        np.testing.assert_allclose(model.world2cam_t, truth.world2cam_t, atol=1e-6)
        assert (model.width, model.height) == (W, H)
    # stamps: background j at 1 s + j / fps, frame i at 1 s + (9 + 1 + i) / fps (25 fps)
    stamps = [s for s, _ in msgs[topics.image_topic(0)]]
    assert stamps[0] == 1_000_000_000 + 10 * 40_000_000
    assert np.all(np.diff(stamps) == 40_000_000)
    assert [s for s, _ in msgs[topics.image_topic(1)]] == stamps


def test_explicit_videos_with_offset_range_and_stride(recording, tmp_path, capsys):
    rig = tmp_path / 'rig.yaml'
    save_rig(rig, _cameras())
    mp4 = tmp_path / 'cam1.mp4'                 # another container for the second camera
    _write_video(mp4, [_value(1, i) for i in range(12)], fourcc='mp4v')
    bag = tmp_path / 'bag'
    assert replay_main(['convert', str(bag), '--rig', str(rig),
                        '--video', f'cam0={recording / "cam1" / "video.mkv"}',
                        '--video', f'cam1={mp4}', '--offset', 'cam1=2', '--frames', '1:8',
                        '--stride', '3', '--background-frames', '0:3',
                        '--background-count', '2']) == 0
    msgs = _bag(bag)
    # sync frames 1, 4, 7: camera 0 frames 1, 4, 7; camera 1 frames 3, 6, 9 (mp4 is lossy)
    assert _levels(msgs[topics.image_topic(0)]) == [_value(0, i) for i in (1, 4, 7)]
    np.testing.assert_allclose(_levels(msgs[topics.image_topic(1)]),
                               [_value(1, i) for i in (3, 6, 9)], atol=3)
    # 2 background frames spread over capture frames 0:3 -> sync 0 and 2
    assert _levels(msgs[topics.background_topic(0)]) == [_value(0, 0), _value(0, 2)]
    assert 'given as empty' in capsys.readouterr().err


def test_without_background_it_is_estimated_with_a_warning(recording, tmp_path, capsys):
    for p in recording.glob('cam*/background.mkv'):
        p.unlink()
    bag = tmp_path / 'bag'
    assert replay_main(['convert', str(recording), str(bag), '--quiet',
                        '--background-count', '5']) == 0
    err = capsys.readouterr().err
    assert 'warning' in err and 'ESTIMATED' in err and 'median of 5' in err
    msgs = _bag(bag)
    (_, bg), = msgs[topics.background_topic(0)]
    # the median of frames 0, 3, 6, 8, 11 (spread over the 12): level 30, corner 225
    assert int(np.median(bg)) == np.median([_value(0, i) for i in (0, 3, 6, 8, 11)])
    assert bg[0, 0, 0] == 255 - 30


def _fails(args, capsys):
    assert replay_main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'Traceback' not in err, err
    return err


def test_errors_name_the_file_and_leave_no_bag(recording, tmp_path, capsys):
    bag = tmp_path / 'bag'
    _write_video(recording / 'cam2' / 'video.mkv', [_value(1, i) for i in range(10)])
    err = _fails(['convert', str(recording), str(bag)], capsys)
    assert 'cam1/video.mkv: 12 frames' in err and 'cam2/video.mkv has 10' in err
    assert 'offset' in err
    # an offset that explains the difference is accepted
    assert replay_main(['convert', str(recording), str(bag), '--offset', 'cam0=2']) == 0
    assert 'offsets 2, 0' in capsys.readouterr().err
    err = _fails(['convert', str(recording), str(tmp_path / 'b2'), '--frames', '0:11'], capsys)
    assert 'cam2/video.mkv: 10 frames, fewer than --frames 0:11' in err
    (recording / 'cam2' / 'video.mkv').write_text('not a video')
    err = _fails(['convert', str(recording), str(tmp_path / 'b3')], capsys)
    assert 'cam2/video.mkv' in err and ('cannot open' in err or 'no frame' in err)
    rig = tmp_path / 'rig.yaml'
    save_rig(rig, [c.scaled(2.0) for c in _cameras()])
    err = _fails(['convert', str(tmp_path / 'b4'), '--rig', str(rig),
                  '--video', f'cam0={recording / "cam1" / "video.mkv"}',
                  '--video', f'cam1={recording / "cam1" / "video.mkv"}'], capsys)
    assert 'cam1/video.mkv: frames are 64x48, camera cam0 of the rig is 128x96' in err
    err = _fails(['convert', str(tmp_path / 'b5'), '--rig', str(rig),
                  '--video', f'cam0={recording / "cam1" / "video.mkv"}'], capsys)
    assert 'no file for camera cam1' in err
    err = _fails(['convert', str(tmp_path / 'b6'), '--video', 'cam0=x.mkv'], capsys)
    assert '--rig' in err
    err = _fails(['convert', str(recording), str(tmp_path / 'b7'), '--frames', '5'], capsys)
    assert 'START:END' in err
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('b') and p != bag]


def test_uu_seated_converts_as_it_is(uu_dir, tmp_path, capsys):
    bag = tmp_path / 'uu'
    assert replay_main(['convert', str(uu_dir), str(bag), '--frames', '100:102',
                        '--background-count', '2']) == 0
    err = capsys.readouterr().err
    assert 'turned over' in err and 'warning' not in err
    msgs = _bag(bag)
    assert sorted(t for t in msgs if t.endswith('/image_raw') and 'background' not in t) == \
        [topics.image_topic(k) for k in range(4)]
    for k in range(4):
        assert len(msgs[topics.image_topic(k)]) == 2
        assert len(msgs[topics.background_topic(k)]) == 2
        model = msgs[topics.camera_info_topic(k)][0][1]
        assert (model.width, model.height) == (644, 486)
        assert model.has_distortion
        assert 1.4 < model.center_in_world[2] < 2.4          # above the floor, z up
        assert msgs[topics.image_topic(k)][0][1].shape == (486, 644, 3)
