"""occ-replay rig-import / rig-info: each format written from its definition reads back into the
project's frame (metres, z up); bad files are one clear line naming the file."""

import json

import cv2
import numpy as np
import pytest

from occ_msgs_py.camera import CalibrationError, intrinsics, look_at
from occ_msgs_py.rig import load_rig
from occ_tools.replay import main as replay_main
from occ_tools.rigimport import (
    UP_ROTATIONS,
    convergence_point,
    read_calibrations,
    rig_report,
    to_project_frame,
)

TARGET = np.array([0.3, -0.2, 1.0])
DIST = np.array([-0.12, 0.05, 0.001, -0.0005, 0.01])


@pytest.fixture
def truth():
    """Three cameras in the project's frame looking at TARGET, with distortion."""
    cams = []
    for k, (x, y, z) in enumerate([(3.0, 0.5, 2.0), (-2.5, 2.0, 1.6), (0.2, -3.2, 2.4)]):
        K = intrinsics(500.0 + 20 * k, 505.0 + 20 * k, 320.0 + k, 240.0 - k)
        c = look_at((x, y, z), TARGET, K, 640, 480, name=f'cam{k}')
        cams.append(type(c)(K=c.K, world2cam_R=c.world2cam_R, world2cam_t=c.world2cam_t,
                            width=640, height=480, dist=DIST * (1 + 0.1 * k), name=f'cam{k}'))
    return cams


def _source(cam, up='-z', scale=1000.0):
    """World-to-camera R, t of ``cam`` in a calibration frame whose ``up`` axis is up, scaled."""
    A = UP_ROTATIONS[up]           # source -> project
    return cam.world2cam_R @ A, cam.world2cam_t * scale


def _assert_same(imported, truth, atol=1e-6):
    assert [c.name for c in imported] == [c.name for c in truth]
    for a, b in zip(imported, truth, strict=True):
        np.testing.assert_allclose(a.K, b.K, atol=1e-6)
        np.testing.assert_allclose(a.world2cam_R, b.world2cam_R, atol=atol)
        np.testing.assert_allclose(a.world2cam_t, b.world2cam_t, atol=atol * 10)
        np.testing.assert_allclose(a.dist, b.dist, atol=1e-9)
        assert (a.width, a.height) == (b.width, b.height)


def _write_opencv(path, cam, up='-z', size=True):
    R, t = _source(cam, up)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write('CameraMatrix', cam.K)
    fs.write('DistortionCoeffs', cam.dist.reshape(1, 5))
    fs.write('Rotation', cv2.Rodrigues(R)[0])
    fs.write('Translation', t.reshape(3, 1))
    if size:
        fs.write('image_width', cam.width)
        fs.write('image_height', cam.height)
    fs.release()


@pytest.mark.parametrize('suffix', ['.xml', '.yml'])
def test_opencv_filestorage_mm_z_down_is_turned_over(tmp_path, truth, suffix, capsys):
    paths = []
    for c in truth:
        paths.append(tmp_path / f'{c.name}{suffix}')
        _write_opencv(paths[-1], c)
    out = tmp_path / 'rig.yaml'
    assert replay_main(['rig-import', *map(str, paths), str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'millimetres' in printed and 'turned over' in printed
    assert '180 degrees about x' in printed
    _assert_same(load_rig(out), truth)
    # the file exists now: no silent overwrite
    assert replay_main(['rig-import', *map(str, paths), str(out)]) == 2
    assert 'exists' in capsys.readouterr().err


def test_opencv_without_size_takes_it_from_the_video_beside_it(tmp_path, truth):
    folder = tmp_path / 'camA'
    folder.mkdir()
    _write_opencv(folder / 'config.xml', truth[0], size=False)
    w = cv2.VideoWriter(str(folder / 'video.avi'), cv2.VideoWriter_fourcc(*'MJPG'), 10,
                        (640, 480))
    w.write(np.zeros((480, 640, 3), np.uint8))
    w.release()
    result = to_project_frame(read_calibrations([folder / 'config.xml']), up='-z')
    assert (result.cameras[0].width, result.cameras[0].height) == (640, 480)
    assert any('video.avi' in n for n in result.notes)
    _write_opencv(folder / 'config.xml', truth[0], size=False)
    (folder / 'video.avi').unlink()
    with pytest.raises(CalibrationError, match=r'config\.xml.*--image-size'):
        to_project_frame(read_calibrations([folder / 'config.xml']), up='-z')


def _ros_yaml(cam, name):
    K = ', '.join(f'{v:.10g}' for v in cam.K.reshape(-1))
    D = ', '.join(f'{v:.10g}' for v in cam.dist)
    P = ', '.join(f'{v:.10g}' for v in np.hstack([cam.K, np.zeros((3, 1))]).reshape(-1))
    return (f'image_width: {cam.width}\nimage_height: {cam.height}\ncamera_name: {name}\n'
            f'camera_matrix:\n  rows: 3\n  cols: 3\n  data: [{K}]\n'
            f'distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n'
            f'  data: [{D}]\nrectification_matrix:\n  rows: 3\n  cols: 3\n'
            f'  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\nprojection_matrix:\n  rows: 3\n  cols: 4\n'
            f'  data: [{P}]\n')


def _quat(R):
    """ROS (x, y, z, w) of a rotation matrix."""
    w = np.sqrt(max(0.0, 1 + np.trace(R))) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return x, y, z, w


def _tf(parent, child, R, t):
    x, y, z, w = _quat(R)
    return (f'- header:\n    stamp:\n      sec: 0\n      nanosec: 0\n    frame_id: {parent}\n'
            f'  child_frame_id: {child}\n  transform:\n    translation:\n      x: {float(t[0])!r}\n'
            f'      y: {float(t[1])!r}\n      z: {float(t[2])!r}\n    rotation:\n'
            f'      x: {float(x)!r}\n      y: {float(y)!r}\n'
            f'      z: {float(z)!r}\n      w: {float(w)!r}\n')


def test_ros_ost_yaml_with_tf_static_optical_body_and_chained_frames(tmp_path, truth):
    from occ_tools.rigimport import BODY2OPTICAL

    names = ['left', 'right', 'top']
    paths = []
    for c, n in zip(truth, names, strict=True):
        paths.append(tmp_path / f'ost_{n}.yaml')
        paths[-1].write_text(_ros_yaml(c, n))
    cam2world = [(c.world2cam_R.T, c.center_in_world) for c in truth]
    rig_R, rig_t = UP_ROTATIONS['+y'], np.array([0.5, 0.0, 0.0])   # world -> rig (a chain)
    R2, t2 = cam2world[2]
    body_R = cam2world[1][0] @ BODY2OPTICAL.T                      # a REP 103 body frame
    text = 'transforms:\n' + _tf('world', 'left_optical_frame', *cam2world[0]) \
        + _tf('world', 'right_link', body_R, cam2world[1][1]) \
        + _tf('world', 'rig', rig_R, rig_t) \
        + _tf('rig', 'top_optical', rig_R.T @ R2, rig_R.T @ (t2 - rig_t)) + '---\n'
    (tmp_path / 'tf.yaml').write_text(text)
    cams = read_calibrations([*paths, tmp_path / 'tf.yaml'])
    assert [c.unit for c in cams] == [1.0] * 3
    result = to_project_frame(cams, up='+z')
    _assert_same(result.cameras, truth)
    with pytest.raises(CalibrationError, match=r'ost_left\.yaml.*extrinsics'):
        read_calibrations(paths)
    (tmp_path / 'tf2.yaml').write_text('transforms:\n' + _tf('world', 'x_optical', *cam2world[0]))
    with pytest.raises(CalibrationError, match=r"tf2\.yaml: no transform for camera 'left'"):
        read_calibrations([paths[0], tmp_path / 'tf2.yaml'])


def _toml(cams, up='-z', scale=1000.0, fisheye=False):
    lines = []
    for k, c in enumerate(cams):
        R, t = _source(c, up, scale)
        r = cv2.Rodrigues(R)[0].reshape(-1)
        m = ', '.join('[' + ', '.join(repr(float(v)) for v in row) + ']' for row in c.K)
        lines += [f'[cam_{k + 1}]', f'name = "cam_{k + 1:02d}"', f'size = [ {c.width}.0, '
                  f'{c.height}.0,]', f'matrix = [{m}]',
                  'distortions = [' + ', '.join(repr(float(v)) for v in c.dist) + ']',
                  'rotation = [' + ', '.join(repr(float(v)) for v in r) + ']',
                  'translation = [' + ', '.join(repr(float(v)) for v in t) + ']',
                  f'fisheye = {"true" if fisheye else "false"}', '']
    lines += ['[metadata]', 'adjusted = false', 'error = 0.0']
    return '\n'.join(lines) + '\n'


@pytest.mark.parametrize('up, scale, units', [('-z', 1000.0, 'auto'), ('+y', 1.0, 'auto'),
                                              ('+z', 100.0, 'cm')])
def test_anipose_pose2sim_toml(tmp_path, truth, up, scale, units):
    path = tmp_path / 'Calib.toml'
    path.write_text(_toml(truth, up, scale))
    result = to_project_frame(read_calibrations([path]), units=units)
    _assert_same(result.cameras, truth)
    assert any(f'up: {up}' in n for n in result.notes)


def test_toml_fisheye_and_broken_files_are_clear(tmp_path, truth):
    path = tmp_path / 'Calib.toml'
    path.write_text(_toml(truth, fisheye=True))
    with pytest.raises(CalibrationError, match=r'Calib\.toml: \[cam_1\] is a fisheye'):
        read_calibrations([path])
    path.write_text('[cam_1]\nname = "a"\nmatrix = [[1, 0]\n')
    with pytest.raises(CalibrationError, match=r'Calib\.toml: not valid TOML'):
        read_calibrations([path])
    path.write_text('[cam_1]\nname = "a"\nsize = [640, 480]\nmatrix = [[1, 0, 0]]\n'
                    'rotation = [0, 0, 0]\ntranslation = [0, 0, 1]\n')
    with pytest.raises(CalibrationError, match=r'\[cam_1\] matrix must have 9 numbers'):
        read_calibrations([path])


def _qca(cams, drop=None):
    out = ['<?xml version="1.0"?>', '<calibration source="test.qca" type="regular">',
           '<cameras>']
    for k, c in enumerate(cams):
        R, t = _source(c, '+z', 1000.0)
        M = np.diag([1.0, -1.0, -1.0]) @ R                 # QTM's cameras look along -z
        pos = -R.T @ t
        left, top = 8, 4
        tr = ' '.join(f'{a}="{float(v)!r}"' for a, v in zip('xyz', pos, strict=True))
        tr += ' ' + ' '.join(f'r{i + 1}{j + 1}="{float(M[i, j])!r}"'
                             for i in range(3) for j in range(3))
        d = c.dist * 64
        intr = (f'focallength="4.5" focalLengthU="{c.K[0, 0] * 64:.17g}" '
                f'focalLengthV="{c.K[1, 1] * 64:.17g}" '
                f'centerPointU="{(c.K[0, 2] + left) * 64:.17g}" '
                f'centerPointV="{(c.K[1, 2] + top) * 64:.17g}" skew="0" '
                f'radialDistortion1="{float(d[0])!r}" radialDistortion2="{float(d[1])!r}" '
                f'radialDistortion3="{float(d[4])!r}" tangentalDistortion1="{float(d[2])!r}" '
                f'tangentalDistortion2="{float(d[3])!r}"')
        if drop:
            intr = intr.replace(drop, 'unknown')
        out += [f'<camera active="1" avg-residual="0.4" model="Miqus Video" serial="{100 + k}">',
                f'<fov_video left="{left}" top="{top}" right="{left + c.width - 1}" '
                f'bottom="{top + c.height - 1}"/>', f'<transform {tr}/>',
                f'<intrinsic {intr}/>', '</camera>']
    out += ['<camera active="1" model="Miqus M3" serial="999"><fov_video left="0" top="0" '
            'right="1" bottom="1"/></camera>', '</cameras>', '</calibration>']
    return '\n'.join(out) + '\n'


def test_qualisys_qca_txt(tmp_path, truth):
    path = tmp_path / 'calib.qca.txt'
    path.write_text(_qca(truth))
    cams = read_calibrations([path])
    assert [c.name for c in cams] == ['100', '101', '102']   # the marker camera is left out
    _assert_same(to_project_frame(cams).cameras, truth)
    path.write_text(_qca(truth, drop='focalLengthV'))
    with pytest.raises(CalibrationError, match=r'calib\.qca\.txt: camera 100 lacks attribute '
                                               'focalLengthV'):
        read_calibrations([path])


def test_projection_matrix_txt_needs_a_size(tmp_path, truth, capsys):
    paths = []
    for c in truth:
        R, t = _source(c, '+z', 1.0)
        paths.append(tmp_path / f'{c.name}.txt')
        paths[-1].write_text(' '.join(repr(float(v)) for v in (c.K @ np.hstack([R, t[:, None]])
                                                       ).reshape(-1)))
    out = tmp_path / 'rig.yaml'
    assert replay_main(['rig-import', *map(str, paths), str(out), '--image-size', '640x480',
                        '--up', '+z']) == 0
    rig = load_rig(out)
    for a, b in zip(rig, truth, strict=True):       # no distortion in a 3x4 matrix
        np.testing.assert_allclose(a.projection_matrix / a.projection_matrix[2, 3],
                                   b.projection_matrix / b.projection_matrix[2, 3], atol=1e-6)
    paths[0].write_text('1 2 3')
    assert replay_main(['rig-import', *map(str, paths), str(tmp_path / 'r2.yaml'),
                        '--image-size', '640x480']) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'cam0.txt' in err and '12 numbers' in err


def test_unknown_and_broken_files_name_the_file(tmp_path, capsys):
    bad = tmp_path / 'weird.yaml'
    bad.write_text('hello: 1\n')
    assert replay_main(['rig-import', str(bad), str(tmp_path / 'r.yaml')]) == 2
    err = capsys.readouterr().err
    assert 'weird.yaml' in err and 'unknown YAML calibration' in err
    xml = tmp_path / 'c.xml'
    xml.write_text('<?xml version="1.0"?>\n<opencv_storage>\n<CameraMatrix type_id="opencv-matrix">'
                   '<rows>3</rows><cols>3</cols><dt>d</dt><data>1 0 0 0 1 0 0 0 1</data>'
                   '</CameraMatrix></opencv_storage>\n')
    assert replay_main(['rig-import', str(xml), str(tmp_path / 'r.yaml'), '--image-size',
                        '10x10']) == 2
    err = capsys.readouterr().err
    assert 'c.xml: no Rotation' in err and 'Traceback' not in err
    assert not (tmp_path / 'r.yaml').exists()


def test_rig_info_json_finds_where_the_cameras_look(tmp_path, truth, capsys):
    from occ_msgs_py.rig import save_rig

    save_rig(tmp_path / 'rig.yaml', truth)
    assert replay_main(['rig-info', str(tmp_path / 'rig.yaml'), '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert [c['name'] for c in report['cameras']] == ['cam0', 'cam1', 'cam2']
    for c, cam in zip(report['cameras'], truth, strict=True):
        np.testing.assert_allclose(c['position_m'], cam.center_in_world, atol=1e-4)
        np.testing.assert_allclose(c['optical_axis'], cam.world2cam_R[2], atol=1e-4)
        assert c['image_size'] == [640, 480]
    np.testing.assert_allclose(report['convergence_point_m'], TARGET, atol=1e-4)
    assert replay_main(['rig-info', str(tmp_path / 'rig.yaml')]) == 0
    assert 'convergence point (m): +0.300 -0.200 +1.000' in capsys.readouterr().out
    with pytest.raises(ValueError, match='parallel'):
        convergence_point(truth[:1])


def test_uu_seated_rig_is_turned_over_and_converges_on_the_chair(uu_dir, tmp_path, capsys):
    out = tmp_path / 'uu.yaml'
    assert replay_main(['rig-import', str(uu_dir), str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'turned over' in printed and 'millimetres' in printed
    report = rig_report(load_rig(out))
    heights = [c['position_m'][2] for c in report['cameras']]
    assert all(1.4 < h < 2.4 for h in heights), heights        # above the floor, head height
    p = report['convergence_point_m']
    # the person sits near the origin (tests/test_fusion_real.py: x -0.4..1.1, y -1..0.9)
    assert -0.4 < p[0] < 1.1 and -1.3 < p[1] < 0.9 and 0.5 < p[2] < 2.0, p
    assert all(c['image_size'] == [644, 486] for c in report['cameras'])


def test_uu_seated_capture_volume_holds_the_whole_seated_person(uu_dir, tmp_path):
    """The four Utrecht cameras all stand at y < -0.08 m, the person sits at x -0.18..0.74,
    y -0.80..0.56, z 0..1.82 m (config/uu_seated.yaml): the following grid's capture volume
    holds every point of that box (it once ended at the box of the camera centres, cut the
    person at y -0.08 and the skeleton folded into the lap)."""
    from occ_fusion.follow import capture_volume

    out = tmp_path / 'uu.yaml'
    assert replay_main(['rig-import', str(uu_dir), str(out)]) == 0
    cameras = load_rig(out)
    assert max(c.center_in_world[1] for c in cameras) < 0.0
    grid, mask = capture_volume(cameras, 2.24, 0.08)
    xs, ys, zs = np.meshgrid(np.linspace(-0.18, 0.74, 8), np.linspace(-0.80, 0.56, 8),
                             np.linspace(0.05, 1.8, 8), indexing='ij')
    person = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)
    ijk = grid.index_of(person)
    assert np.all(ijk >= 0), person[np.any(ijk < 0, axis=1)][:3]
    assert mask[ijk[:, 0], ijk[:, 1], ijk[:, 2]].all()
