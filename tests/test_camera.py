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
    # the margin shrinks both axes: v in [0.5, 1.5) and u in [0.5, 2.5) with margin 1
    assert c.in_image(np.array([[1.0, 0.4], [1.0, 0.6], [1.0, 1.49], [1.0, 1.5], [2.49, 1.0],
                                [2.5, 1.0]]), margin=1.0).tolist() == [
        False, True, True, False, True, False]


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


def test_camera_model_accepts_its_full_range_of_valid_input():
    # normalised focal lengths (< 1), cy = 0, a 1x1 image, K given up to scale, 0 or 4
    # distortion coefficients (padded to k1 k2 p1 p2 k3)
    K = cam.intrinsics(0.8, 0.7, 0.5, 0.0)
    c = simple_camera(K=2.0 * K, width=1, height=1, dist=[])
    np.testing.assert_allclose(c.K, K, atol=1e-15)
    assert c.image_shape == (1, 1) and not c.has_distortion
    c = simple_camera(dist=[0.1, -0.2, 0.003, 0.004])
    np.testing.assert_array_equal(c.dist, [0.1, -0.2, 0.003, 0.004, 0.0])
    assert c.has_distortion
    # the stored arrays are read-only: a model is a value
    with pytest.raises(ValueError, match='read-only'):
        c.K[0, 0] = 1.0


@pytest.mark.parametrize('kwargs, message', [
    (dict(K=[[1.0, 0, 0], [0, 0, 1], [0, 1, 0]]), r'^K is singular'),     # K[2, 2] = 0, det -1
    (dict(K=cam.intrinsics(-500.0, 400.0, 320.0, 240.0)),
     r'^focal lengths must be positive, got fx=-500.0, fy=400.0$'),
    (dict(K=cam.intrinsics(500.0, -400.0, 320.0, 240.0)),
     r'^focal lengths must be positive, got fx=500.0, fy=-400.0$'),
    (dict(K=[[0.0, 1, 0], [1, 1, 0], [0, 0, 1]]), r'^focal lengths must be positive, got fx=0.0'),
    (dict(K=[[1.0, 0, 0], [0, 0, 1], [0, 1, 1]]), r'fy=0.0$'),
    (dict(world2cam_R=1.2 * np.eye(3)), r'^rotation is not a proper rotation'),
    (dict(height=0), r'^image size must be positive, got 640x0'),
    (dict(dist=np.zeros(6)), 'distortion must have 0, 4 or 5 coefficients'),
])
def test_camera_model_rejects_each_bad_value_with_its_own_message(kwargs, message):
    with pytest.raises(CalibrationError, match=message):
        simple_camera(name='', **kwargs)


def test_projection_depth_limit_and_the_scaled_camera():
    c = simple_camera()
    # a point at depth exactly min_depth is behind; one 0.5 m in front of the camera is seen
    px, depth = c.project([[0.0, 0.0, -1.5], [0.1, 0.0, -1.5]], min_depth=0.5)
    assert np.isnan(px).all() and np.isnan(depth).all()
    px, depth = c.project([[0.0, 0.0, -1.5]])
    np.testing.assert_allclose(px, [[320.0, 240.0]])
    np.testing.assert_allclose(depth, [0.5])
    # an image resized by 1/2: pixel centres map as (p + 0.5) / 2 - 0.5, sizes are rounded
    pts = np.random.default_rng(4).uniform(-0.5, 0.5, size=(20, 3))
    half = c.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    np.testing.assert_allclose(half.project(pts)[0], (c.project(pts)[0] + 0.5) * 0.5 - 0.5,
                               atol=1e-9)
    assert simple_camera(width=641, height=481).scaled(0.5).image_shape == (240, 320)


def test_look_at_close_up_and_its_errors():
    K = cam.intrinsics(600, 600, 389.5, 290.5)
    c = cam.look_at([0.5, 0.0, 1.0], [0.0, 0.0, 1.0], K, 780, 582)   # 0.5 m from the target
    np.testing.assert_allclose(c.project([[0.0, 0.0, 1.0]])[0], [[389.5, 290.5]], atol=1e-9)
    with pytest.raises(ValueError, match='coincide'):
        cam.look_at([1.0, 0.0, 1.0], [1.0, 0.0, 1.0], K, 780, 582)
    with pytest.raises(ValueError, match='parallel to the up vector'):
        cam.look_at([0.0, 0.0, 3.0], [0.0, 0.0, 1.0], K, 780, 582)


def _projection(M, t3):
    return np.c_[np.asarray(M, dtype=float), [0.0, 0.0, t3]]


def test_projection_matrix_singularity_test_is_relative_to_its_scale():
    # entries of ~1000: det 1e-6 is singular (below 1e-12 * 1000^3) ...
    with pytest.raises(CalibrationError, match='singular'):
        cam.from_projection_matrix(_projection(np.diag([1e3, 1e3, 1e-12]), 1e-12), 4, 4)
    # ... det 0.01 is not (a camera of focal length 1e11)
    c = cam.from_projection_matrix(_projection(np.diag([1e3, 1e3, 1e-8]), 2e-8), 4, 4)
    np.testing.assert_allclose(c.world2cam_t, [0.0, 0.0, 2.0])
    # small entries: the threshold is 1e-12 itself; det 1.5e-12 passes, depth 0.5 m is in front
    c = cam.from_projection_matrix(_projection(np.diag([1e-4, 1e-4, 1.5e-4]), 0.75e-4), 4, 4)
    np.testing.assert_allclose(c.world2cam_t, [0.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(c.world2cam_R, np.eye(3), atol=1e-12)
    # the world origin exactly on the image plane (depth 0) cannot be in view
    with pytest.raises(CalibrationError, match='behind the camera'):
        cam.from_projection_matrix(_projection(np.eye(3), 0.0), 4, 4)


def test_camera_names_come_from_the_file(tmp_path):
    P = simple_camera().projection_matrix
    assert cam.from_projection_matrix(P, 640, 480, source=tmp_path / 'cam07.txt').name == 'cam07'
    assert cam.from_projection_matrix(P, 640, 480, name='left').name == 'left'
    assert cam.from_projection_matrix(P, 640, 480).name == ''
    f = tmp_path / 'cam03.txt'
    f.write_text(' '.join(map(str, P.reshape(-1))))
    assert cam.read_projection_txt(f, 640, 480).name == 'cam03'
    assert cam.read_projection_txt(f, 640, 480, name='x').name == 'x'


def test_grimage_reader_on_hand_written_files(tmp_path):
    P = simple_camera().projection_matrix
    numbers = ' '.join(map(str, P.reshape(-1)))
    f = tmp_path / 'cam05.xml'
    for text in (f'<camera>{numbers}</camera>', f'<rig><camera>{numbers}</camera></rig>'):
        f.write_text(text)
        c = cam.read_grimage_xml(f, 640, 480)
        assert c.name == 'cam05'
        np.testing.assert_allclose(c.projection_matrix, P, atol=1e-9)
    for text in ('<rig><other/></rig>', '<camera>  </camera>', '<rig><camera/></rig>'):
        f.write_text(text)
        with pytest.raises(CalibrationError, match='cam05.xml: no <camera> element'):
            cam.read_grimage_xml(f, 640, 480)


def _write_opencv(path, **mats):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in mats.items():
        fs.write(key, np.asarray(value, dtype=np.float64))
    fs.release()


def test_opencv_reader_on_hand_written_files(tmp_path):
    rvec = np.array([0.2, -0.1, 0.3])
    R, _ = cv2.Rodrigues(rvec)
    K = cam.intrinsics(500.0, 510.0, 320.0, 240.0)
    dist = np.array([[-0.2, 0.05, 1e-3, -1e-3, 0.01]])
    f = tmp_path / 'cam2' / 'config.xml'
    f.parent.mkdir()
    for rotation in (rvec.reshape(3, 1), R):
        _write_opencv(f, CameraMatrix=K, DistortionCoeffs=dist, Rotation=rotation,
                      Translation=[[100.0], [-200.0], [3000.0]])
        c = cam.read_opencv_xml(f, 640, 480)
        assert c.name == 'cam2'
        np.testing.assert_allclose(c.world2cam_R, R, atol=1e-12)
        np.testing.assert_allclose(c.world2cam_t, [0.1, -0.2, 3.0])       # mm -> m
        np.testing.assert_allclose(c.dist, dist[0])
        np.testing.assert_allclose(c.K, K)
    c = cam.read_opencv_xml(f, 640, 480, name='n', translation_unit=1.0)
    assert c.name == 'n'
    np.testing.assert_allclose(c.world2cam_t, [100.0, -200.0, 3000.0])
    cases = [(dict(CameraMatrix=np.eye(3, 4)), 'CameraMatrix must be 3x3'),
             (dict(Rotation=[[np.nan], [0.0], [0.0]]), 'Rotation contains NaN'),
             (dict(Rotation=np.eye(2)), 'Rotation must be a Rodrigues 3-vector or 3x3')]
    for bad, message in cases:
        mats = dict(CameraMatrix=K, DistortionCoeffs=dist, Rotation=R,
                    Translation=[[0.0], [0.0], [3000.0]])
        mats.update(bad)
        _write_opencv(f, **mats)
        with pytest.raises(CalibrationError, match=message):
            cam.read_opencv_xml(f, 640, 480)


@pytest.mark.parametrize('ext', ['yml', 'xml'])
def test_opencv_storage_files_written_by_opencv_itself_read_back(tmp_path, ext):
    """read_opencv_storage (our parser: OpenCV's aborts the process on some malformed files)
    against files that cv2.FileStorage writes: every matrix and number as OpenCV wrote it."""
    import cv2

    rng = np.random.default_rng(12)
    K = np.array([[612.5, 0.0, 390.25], [0.0, 611.75, 291.5], [0.0, 0.0, 1.0]])
    dist = rng.normal(0, 0.1, (1, 5))
    R = cam.look_at([3, 1, 2], [0, 0, 1], K, 780, 582).world2cam_R
    t = rng.normal(0, 1, (3, 1))
    path = str(tmp_path / f'calib.{ext}')
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    for name, value in (('CameraMatrix', K), ('DistortionCoeffs', dist), ('Rotation', R),
                        ('Translation', t)):
        fs.write(name, value)
    fs.write('image_Width', 780)
    fs.write('image_Height', 582)
    fs.write('square_size', 0.025)
    fs.release()
    entries = cam.read_opencv_storage(path)
    for name, value in (('CameraMatrix', K), ('DistortionCoeffs', dist), ('Rotation', R),
                        ('Translation', t)):
        assert entries[name].shape == value.shape, name
        np.testing.assert_allclose(entries[name], value, rtol=1e-15, atol=0, err_msg=name)
    assert entries['image_Width'] == 780 and entries['image_Height'] == 582
    assert entries['square_size'] == pytest.approx(0.025, rel=1e-15)


@pytest.mark.parametrize('k22, ok', [(1e-12, True), (0.999e-12, False)])
def test_camera_model_singularity_bound_on_k22_is_strict(k22, ok):
    """K is taken up to scale down to K[2, 2] = 1e-12 itself (the bound is strict): such a K
    (det 1, not singular) is divided by K[2, 2]; anything smaller is refused as singular."""
    K = np.diag([1e6, 1e6, k22])
    if ok:
        c = simple_camera(K=K)
        np.testing.assert_allclose(c.K, np.diag([1e6 / k22, 1e6 / k22, 1.0]), rtol=1e-15)
    else:
        with pytest.raises(CalibrationError, match='K is singular'):
            simple_camera(K=K)


def test_look_at_bounds_on_distance_and_up_are_strict():
    """look_at refuses a target closer than 1e-9 m and an up vector whose cross product with
    the viewing direction is shorter than 1e-9; exactly 1e-9 (the bound is strict) still gives
    the camera: looking along +x from the origin with up +z, the image x axis is -y."""
    K = cam.intrinsics(600, 600, 389.5, 290.5)
    # the inputs sit on the bounds: |(1e-9, 0, 0)| and |(1, 0, 0) x (0, 0, 1e-9)| are 1e-9
    assert np.linalg.norm([1e-9, 0.0, 0.0]) == 1e-9
    assert np.linalg.norm(np.cross([1.0, 0.0, 0.0], [0.0, 0.0, 1e-9])) == 1e-9
    c = cam.look_at([0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], K, 780, 582)
    np.testing.assert_allclose(c.world2cam_R, [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-15)
    c = cam.look_at([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], K, 780, 582, up=(0.0, 0.0, 1e-9))
    np.testing.assert_allclose(c.world2cam_R, [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-15)
    with pytest.raises(ValueError, match='coincide'):
        cam.look_at([0.0, 0.0, 0.0], [0.999e-9, 0.0, 0.0], K, 780, 582)
    with pytest.raises(ValueError, match='parallel to the up vector'):
        cam.look_at([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], K, 780, 582, up=(0.0, 0.0, 0.999e-9))


def test_projection_matrix_exactly_at_the_singularity_bound_is_accepted():
    """The singularity test of from_projection_matrix is strict: a left block whose |det| equals
    1e-12 * max|M|^3 exactly (diag(8, 8, 8e-12): the bound 1e-12 * 512) is a camera, here of
    focal length 1e12 at depth 1 m; a little less is singular."""
    M = np.diag([8.0, 8.0, 8e-12])
    assert abs(np.linalg.det(M)) == 1e-12 * 8.0 ** 3      # the input sits on the bound
    c = cam.from_projection_matrix(_projection(M, 8e-12), 4, 4)
    np.testing.assert_allclose(c.K, np.diag([1e12, 1e12, 1.0]), rtol=1e-12)
    np.testing.assert_allclose(c.world2cam_t, [0.0, 0.0, 1.0], rtol=1e-12)
    with pytest.raises(CalibrationError, match='singular'):
        cam.from_projection_matrix(_projection(np.diag([8.0, 8.0, 7.9e-12]), 8e-12), 4, 4)


def test_grimage_reader_keeps_a_given_name(tmp_path):
    """read_grimage_xml names the camera after its file only when no name is given."""
    f = tmp_path / 'cam05.xml'
    f.write_text('<camera>' + ' '.join(map(str, simple_camera().projection_matrix.reshape(-1)))
                 + '</camera>')
    assert cam.read_grimage_xml(f, 640, 480, name='left').name == 'left'
    assert cam.read_grimage_xml(f, 640, 480).name == 'cam05'


def test_opencv_storage_errors_name_the_file_and_the_problem(tmp_path):
    """read_opencv_storage's CalibrationErrors: an unreadable path gives the OS's reason once
    (os.strerror, not the exception's repr); a storage without entries, XML or YAML, is no
    calibration; a matrix whose data does not hold rows * cols numbers, or with a negative
    size (also next to a zero one: -1 x 0 holds 0 numbers), or whose data is not a sequence
    (a quoted "123" is not the numbers 1, 2, 3) is refused with the size it claims."""
    import errno
    import os
    import re

    with pytest.raises(CalibrationError) as info:
        cam.read_opencv_storage(tmp_path)
    assert str(info.value) == f'{tmp_path}: cannot read ({os.strerror(errno.EISDIR)})'
    f = tmp_path / 'calib.yml'
    for text in ('<?xml version="1.0"?>\n<opencv_storage>\n</opencv_storage>\n',
                 '%YAML:1.0\n---\n{}\n'):
        f.write_text(text)
        with pytest.raises(CalibrationError, match='calib.yml: not an OpenCV FileStorage file '
                                                   r'\(no entries\)'):
            cam.read_opencv_storage(f)

    def xml(rows, cols, data):
        return ('<?xml version="1.0"?>\n<opencv_storage>\n<M type_id="opencv-matrix">'
                f'<rows>{rows}</rows><cols>{cols}</cols><dt>d</dt><data>{data}</data></M>\n'
                '</opencv_storage>\n')

    def yml(rows, cols, data):
        return (f'%YAML:1.0\n---\nM: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n'
                f'   dt: d\n   data: {data}\n')

    cases = [(xml(2, 2, '1 2 3'), r'2x2 holds 3 numbers'),
             (yml(2, 2, '[1, 2, 3]'), r'2x2 holds 3 numbers'),
             (xml(-1, 0, ''), r'-1x0 holds 0 numbers'),
             (yml(0, -1, '[]'), r'0x-1 holds 0 numbers'),
             (yml(-2, -3, '[1, 2, 3, 4, 5, 6]'), r'-2x-3 holds 6 numbers'),
             (yml(1, 3, '"123"'), r'1x3 holds 0 numbers')]
    for text, message in cases:
        f.write_text(text)
        with pytest.raises(CalibrationError,
                           match=f'^{re.escape(str(f))}: an opencv-matrix of {message}$'):
            cam.read_opencv_storage(f)


@pytest.mark.parametrize('ext', ['yml', 'xml'])
def test_opencv_storage_reads_empty_matrices_and_numbers_as_opencv_writes_them(tmp_path, ext):
    """Matrices with no rows or no columns, as cv2.FileStorage writes them (0x0, 0x3, 2x0:
    ``data: []``), read back as empty arrays of that shape; a 1x1 matrix stays a (1, 1) array;
    a number is a float whatever its YAML type, any other text is kept as text."""
    import cv2

    path = tmp_path / f'calib.{ext}'
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for name, shape in (('E', (0, 0)), ('A', (0, 3)), ('B', (2, 0))):
        fs.write(name, np.zeros(shape))
    fs.write('One', np.array([[2.5]]))
    fs.write('n', 780)
    fs.write('word', 'abc')
    fs.release()
    entries = cam.read_opencv_storage(path)
    for name, shape in (('E', (0, 0)), ('A', (0, 3)), ('B', (2, 0))):
        assert isinstance(entries[name], np.ndarray) and entries[name].shape == shape, name
    assert isinstance(entries['One'], np.ndarray) and entries['One'].tolist() == [[2.5]]
    assert type(entries['n']) is float and entries['n'] == 780.0
    assert entries['word'] == 'abc'


def test_opencv_yaml_converts_only_number_and_text_scalars(tmp_path):
    """In YAML, numbers and text are the scalars read_opencv_storage converts (a quoted "0.25"
    is the number 0.25, an int a float); values of other YAML types -- a list, a date, a
    !!binary blob whose bytes spell a number -- are kept as PyYAML built them."""
    import datetime

    f = tmp_path / 'calib.yml'
    f.write_text('%YAML:1.0\n---\nq: "0.25"\nn: 3\nlist: [1, 2]\nday: 2020-01-02\n'
                 'blob: !!binary MTIz\n')         # base64 of b'123'
    entries = cam.read_opencv_storage(f)
    assert type(entries['q']) is float and entries['q'] == 0.25
    assert type(entries['n']) is float and entries['n'] == 3.0
    assert entries['list'] == [1, 2]
    assert entries['day'] == datetime.date(2020, 1, 2)
    assert entries['blob'] == b'123'
