"""Camera model: projection against hand-computed values and OpenCV, readers, bad calibration."""

import cv2
import numpy as np
import pytest

from occ_msgs_py import camera as cam
from occ_msgs_py.camera import CalibrationError, CameraModel
from occ_msgs_py.rig import load_rig, save_rig


def simple_camera(**kw):
    args = dict(K=cam.intrinsics(500.0, 400.0, 320.0, 240.0), world2cam_R=np.eye(3),
                world2cam_t=[0.0, 0.0, 2.0], width=640, height=480, name='c')
    args.update(kw)
    return CameraModel(**args)


def test_projection_hand_computed():
    c = simple_camera()
    # A point 1 m right, 0.5 m down of the axis at depth 2 + 2 = 4 m:
    # u = 500 * 1/4 + 320 = 445, v = 400 * 0.5/4 + 240 = 290.
    px, depth = c.project([[1.0, 0.5, 2.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(px, [[445.0, 290.0], [320.0, 240.0]], atol=1e-12)
    np.testing.assert_allclose(depth, [4.0, 2.0])
    np.testing.assert_allclose(c.center_in_world, [0.0, 0.0, -2.0])


def test_points_behind_camera_are_nan():
    c = simple_camera()
    px, depth = c.project([[0.0, 0.0, -3.0], [0.0, 0.0, -2.0], [0.1, 0.0, 1.0]])
    assert np.isnan(px[0]).all() and np.isnan(depth[0])
    assert np.isnan(px[1]).all()
    assert np.isfinite(px[2]).all()
    assert not c.in_image(px[:1])[0]


def test_projection_matches_opencv_with_distortion():
    rng = np.random.default_rng(7)
    rvec = np.array([0.3, -0.2, 0.1])
    R, _ = cv2.Rodrigues(rvec)
    t = np.array([0.1, -0.2, 3.0])
    dist = np.array([-0.3, 0.12, 1e-3, -2e-3, -0.02])
    K = cam.intrinsics(700.0, 690.0, 390.0, 290.0)
    c = CameraModel(K=K, world2cam_R=R, world2cam_t=t, width=780, height=582, dist=dist)
    pts = rng.uniform(-0.8, 0.8, size=(500, 3))
    ours, _ = c.project(pts)
    ref, _ = cv2.projectPoints(pts, rvec, t, K, dist)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6)


def test_batched_projection_equals_one_by_one():
    c = simple_camera()
    pts = np.random.default_rng(3).normal(size=(4, 5, 3))
    batched, _ = c.project(pts)
    for idx in np.ndindex(4, 5):
        single, _ = c.project(pts[idx])
        np.testing.assert_array_equal(batched[idx], single)


def test_batched_projection_matches_opencv_and_the_homogeneous_matrix():
    # Independent references for a (4, 5, 3) batch: OpenCV with distortion (its projectPoints
    # ignores a skew term), and without distortion the homogeneous P = K [R | t]
    # (u = (P X)_0 / (P X)_2), skew included.
    rng = np.random.default_rng(8)
    rvec = np.array([-0.2, 0.4, 0.05])
    R, _ = cv2.Rodrigues(rvec)
    t = np.array([-0.1, 0.2, 3.5])
    K = cam.intrinsics(640.0, 660.0, 380.0, 300.0)
    pts = rng.uniform(-0.7, 0.7, size=(4, 5, 3))
    dist = np.array([0.1, -0.05, 2e-3, -1e-3, 0.01])
    c = CameraModel(K=K, world2cam_R=R, world2cam_t=t, width=780, height=582, dist=dist)
    ours, depth = c.project(pts)
    assert ours.shape == (4, 5, 2) and depth.shape == (4, 5)
    ref, _ = cv2.projectPoints(pts.reshape(-1, 3), rvec, t, K, dist)
    np.testing.assert_allclose(ours, ref.reshape(4, 5, 2), atol=1e-6)
    np.testing.assert_allclose(depth, (pts @ R.T + t)[..., 2], atol=1e-12)
    K = cam.intrinsics(640.0, 660.0, 380.0, 300.0, skew=1.5)
    plain = CameraModel(K=K, world2cam_R=R, world2cam_t=t, width=780, height=582)
    h = np.concatenate([pts, np.ones((4, 5, 1))], axis=-1) @ (K @ np.c_[R, t]).T
    np.testing.assert_allclose(plain.project(pts)[0], h[..., :2] / h[..., 2:], atol=1e-9)


def test_in_image_bounds_are_the_outer_pixel_edges():
    # pixel centres at 0..W-1, so the image spans [-0.5, W - 0.5) x [-0.5, H - 0.5)
    c = simple_camera(width=4, height=3)
    px = np.array([[-0.5, 0.0], [-0.51, 0.0], [3.49, 0.0], [3.5, 0.0], [0.0, -0.5],
                   [0.0, 2.49], [0.0, 2.5], [np.nan, 1.0]])
    assert c.in_image(px).tolist() == [True, False, True, False, True, True, False, False]
    assert c.in_image(np.array([[0.4, 1.0], [0.6, 1.0]]), margin=1.0).tolist() == [False, True]


def test_projection_matrix_round_trip():
    c = cam.look_at([3.0, -2.0, 2.5], [0.0, 0.0, 1.0], cam.intrinsics(650, 655, 390, 291),
                    780, 582, name='x')
    for scale in (1.0, -3.7, 1e-3):
        back = cam.from_projection_matrix(scale * c.projection_matrix, 780, 582)
        np.testing.assert_allclose(back.K, c.K, atol=1e-9)
        np.testing.assert_allclose(back.world2cam_R, c.world2cam_R, atol=1e-9)
        np.testing.assert_allclose(back.world2cam_t, c.world2cam_t, atol=1e-9)


def test_look_at_puts_target_at_image_centre_upright():
    K = cam.intrinsics(600, 600, 389.5, 290.5)
    c = cam.look_at([4.0, 0.0, 2.0], [0.0, 0.0, 1.0], K, 780, 582)
    (u, v), = c.project([[0.0, 0.0, 1.0]])[0]
    assert abs(u - 389.5) < 1e-9 and abs(v - 290.5) < 1e-9
    # a point above the target is higher in the image (smaller v)
    (_, v_up), = c.project([[0.0, 0.0, 1.5]])[0]
    assert v_up < v


@pytest.mark.parametrize('numbers, message', [
    ('1 2 3', '12 numbers, got 3'),
    ('1 0 0 0 0 1 0 0 0 0 0 0', 'singular'),
    ('nan 0 0 0 0 1 0 0 0 0 1 1', 'NaN'),
    # camera at z = +5 looking up the +z axis: the world origin is behind it
    ('500 0 320 -1600 0 500 240 -1200 0 0 1 -5', 'behind the camera'),
])
def test_bad_projection_files(tmp_path, numbers, message):
    f = tmp_path / 'cam03.txt'
    f.write_text(numbers)
    with pytest.raises(CalibrationError, match=message) as info:
        cam.read_projection_txt(f, 640, 480)
    assert 'cam03.txt' in str(info.value)


def test_bad_camera_models():
    with pytest.raises(CalibrationError, match='rotation'):
        simple_camera(world2cam_R=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(CalibrationError, match='NaN'):
        simple_camera(world2cam_t=[0.0, np.nan, 1.0])
    with pytest.raises(CalibrationError, match='singular'):
        simple_camera(K=np.zeros((3, 3)))
    with pytest.raises(CalibrationError, match='distortion'):
        simple_camera(dist=[0.1, 0.2, 0.3])
    with pytest.raises(CalibrationError, match='image size'):
        simple_camera(width=0)


def test_grimage_reader_on_real_files(grimage_dir):
    cams = [cam.read_grimage_xml(grimage_dir / f'cam{i:02d}.xml', 780, 582) for i in range(8)]
    for i, c in enumerate(cams):
        numbers = (grimage_dir / f'cam{i:02d}.xml').read_text()
        numbers = numbers.split('<camera>')[1].split('</camera>')[0]
        P = np.array(numbers.split(), dtype=float).reshape(3, 4)
        X = np.array([[0.0, 0.0, 0.9], [0.3, -0.2, 1.5]])
        h = np.c_[X, np.ones(2)] @ P.T
        px, depth = c.project(X)
        np.testing.assert_allclose(px, h[:, :2] / h[:, 2:], atol=1e-6)
        assert np.all(depth > 0)
        # cameras stand 1-4 m above the floor, up to 6 m from the centre of the platform
        centre = c.center_in_world
        assert 1.0 < centre[2] < 4.5
        assert 0.5 < np.hypot(centre[0], centre[1]) < 6.0  # cam06 looks down from above
        # the platform centre at hip height is in every image
        assert c.in_image(c.project([[0.0, 0.0, 1.0]])[0])[0]


def test_grimage_reader_errors(tmp_path):
    f = tmp_path / 'cam09.xml'
    f.write_text('<camera>1 2</camera>')
    with pytest.raises(CalibrationError, match='cam09.xml.*12 numbers'):
        cam.read_grimage_xml(f, 780, 582)
    f.write_text('<notxml')
    with pytest.raises(CalibrationError, match='cam09.xml'):
        cam.read_grimage_xml(f, 780, 582)


def test_opencv_reader_on_real_files(uu_dir):
    for i in range(1, 5):
        c = cam.read_opencv_xml(uu_dir / f'cam{i}' / 'config.xml', 644, 486)
        assert c.has_distortion
        # World +Z points down in this rig: camera centres at z of about -1.7 m
        assert -2.5 < c.center_in_world[2] < -1.2
        # the checkerboard origin is in view
        assert c.in_image(c.project([[0.0, 0.0, 0.0]])[0])[0]


def test_opencv_reader_errors(tmp_path):
    f = tmp_path / 'config.xml'
    with pytest.raises(CalibrationError, match='no such file'):
        cam.read_opencv_xml(f, 644, 486)
    f.write_text('<?xml version="1.0"?>\n<opencv_storage>\n<CameraMatrix type_id="opencv-matrix">'
                 '<rows>3</rows><cols>3</cols><dt>d</dt><data>1 0 0 0 1 0 0 0 1</data>'
                 '</CameraMatrix>\n</opencv_storage>\n')
    with pytest.raises(CalibrationError, match='config.xml: missing DistortionCoeffs'):
        cam.read_opencv_xml(f, 644, 486)


def test_rig_round_trip_and_errors(tmp_path):
    cams = [cam.look_at([3 * np.cos(a), 3 * np.sin(a), 2.5], [0, 0, 1],
                        cam.intrinsics(600, 600, 390, 291), 780, 582, name=f'cam{i}')
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 4, endpoint=False))]
    f = tmp_path / 'rig.yaml'
    save_rig(f, cams)
    back = load_rig(f)
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(cams, back, strict=True):
        np.testing.assert_allclose(a.projection_matrix, b.projection_matrix, atol=1e-9)
    text = f.read_text().replace('name: cam2', 'name: cam1')
    f.write_text(text)
    with pytest.raises(CalibrationError, match='rig.yaml.*cam1.*twice'):
        load_rig(f)
    f.write_text('cameras:\n  - name: cam0\n    width: 10\n')
    with pytest.raises(CalibrationError, match='rig.yaml: camera #0 lacks'):
        load_rig(f)
