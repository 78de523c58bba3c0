"""numpy <-> message conversions: round trips, step padding, and every bad-input case."""

import array

import numpy as np
import pytest
from sensor_msgs.msg import Image

from occ_msgs_py import camera as cam
from occ_msgs_py import conversions as conv


@pytest.mark.parametrize('encoding, shape', [('rgb8', (5, 7, 3)), ('bgr8', (5, 7, 3)),
                                             ('mono8', (5, 7))])
def test_image_round_trip(encoding, shape):
    a = np.random.default_rng(1).integers(0, 256, size=shape, dtype=np.uint8)
    msg = conv.numpy_to_image(a, encoding, stamp=1_500_000_123, frame_id='cam0_optical')
    assert msg.step == 7 * (3 if len(shape) == 3 else 1)
    assert conv.stamp_to_ns(msg.header.stamp) == 1_500_000_123
    np.testing.assert_array_equal(conv.image_to_numpy(msg), a)


def test_image_decode_is_a_view():
    a = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    msg = conv.numpy_to_image(a, 'rgb8')
    view = conv.image_to_numpy(msg)
    assert not view.flags.owndata


def test_rgb_from_bgr_and_mono():
    rgb = np.random.default_rng(2).integers(0, 256, size=(4, 6, 3), dtype=np.uint8)
    bgr_msg = conv.numpy_to_image(np.ascontiguousarray(rgb[..., ::-1]), 'bgr8')
    np.testing.assert_array_equal(conv.image_to_rgb(bgr_msg), rgb)
    mono = rgb[..., 0].copy()
    np.testing.assert_array_equal(conv.image_to_rgb(conv.numpy_to_image(mono, 'mono8')),
                                  np.repeat(mono[..., None], 3, axis=2))


def test_step_padding_is_dropped():
    a = np.random.default_rng(3).integers(0, 256, size=(3, 4, 3), dtype=np.uint8)
    padded = np.zeros((3, 16), dtype=np.uint8)
    padded[:, :12] = a.reshape(3, 12)
    msg = Image(height=3, width=4, encoding='rgb8', step=16)
    msg.data = array.array('B', padded.tobytes())
    np.testing.assert_array_equal(conv.image_to_numpy(msg), a)


def test_bad_images():
    msg = Image(height=2, width=2, encoding='nv12', step=4)
    msg.data = array.array('B', bytes(8))
    with pytest.raises(ValueError, match='unsupported image encoding "nv12"'):
        conv.image_to_numpy(msg)
    msg = Image(height=2, width=2, encoding='rgb8', step=6)
    msg.data = array.array('B', bytes(11))
    with pytest.raises(ValueError, match='11 bytes, expected height\\*step = 2\\*6 = 12'):
        conv.image_to_numpy(msg)
    msg = Image(height=2, width=2, encoding='rgb8', step=5)
    msg.data = array.array('B', bytes(10))
    with pytest.raises(ValueError, match='step 5 is smaller'):
        conv.image_to_numpy(msg)
    with pytest.raises(ValueError, match='needs shape'):
        conv.numpy_to_image(np.zeros((2, 2), np.uint8), 'rgb8')
    with pytest.raises(ValueError, match='dtype'):
        conv.numpy_to_image(np.zeros((2, 2, 3), np.float32), 'rgb8')


def test_camera_info_round_trip_carries_extrinsics():
    c = cam.look_at([2.0, -3.0, 2.2], [0, 0, 1], cam.intrinsics(650, 640, 390, 291), 780, 582,
                    name='cam3')
    c = cam.CameraModel(K=c.K, world2cam_R=c.world2cam_R, world2cam_t=c.world2cam_t,
                        width=780, height=582, dist=[-0.2, 0.05, 0.001, 0.0, 0.0], name='cam3')
    msg = conv.model_to_camera_info(c, stamp=42)
    assert msg.header.frame_id == 'world' and msg.distortion_model == 'plumb_bob'
    back = conv.camera_info_to_model(msg, name='cam3')
    np.testing.assert_allclose(back.K, c.K, atol=1e-9)
    np.testing.assert_allclose(back.world2cam_R, c.world2cam_R, atol=1e-9)
    np.testing.assert_allclose(back.world2cam_t, c.world2cam_t, atol=1e-9)
    np.testing.assert_allclose(back.dist, c.dist)


def test_bad_camera_info():
    c = cam.look_at([2.0, -3.0, 2.2], [0, 0, 1], cam.intrinsics(650, 640, 390, 291), 780, 582)
    msg = conv.model_to_camera_info(c)
    msg.k = np.zeros(9)
    with pytest.raises(cam.CalibrationError, match='cam5: K is singular'):
        conv.camera_info_to_model(msg, name='cam5')
    msg = conv.model_to_camera_info(c)
    msg.p = np.arange(12, dtype=float)
    with pytest.raises(cam.CalibrationError, match='not \\[R | t\\]'):
        conv.camera_info_to_model(msg, name='cam5')


def test_pointcloud2_round_trip():
    rng = np.random.default_rng(4)
    xyz = rng.normal(size=(100, 3)).astype(np.float32)
    p = rng.uniform(size=100).astype(np.float32)
    msg = conv.array_to_pointcloud2(xyz, stamp=7, probability=p)
    assert [f.name for f in msg.fields] == ['x', 'y', 'z', 'probability']
    assert msg.point_step == 16 and msg.width == 100
    cloud = conv.pointcloud2_to_array(msg)
    np.testing.assert_array_equal(cloud['probability'], p)
    np.testing.assert_array_equal(conv.pointcloud2_xyz(msg), xyz.astype(np.float64))
    empty = conv.array_to_pointcloud2(np.zeros((0, 3)), probability=np.zeros(0, np.float32))
    assert conv.pointcloud2_to_array(empty).shape == (0,)


def test_bad_pointclouds():
    with pytest.raises(ValueError, match='shape \\(N, 3\\)'):
        conv.array_to_pointcloud2(np.zeros((4, 2)))
    with pytest.raises(ValueError, match='field "probability" must have shape \\(4,\\)'):
        conv.array_to_pointcloud2(np.zeros((4, 3)), probability=np.zeros(3))
    msg = conv.array_to_pointcloud2(np.zeros((4, 3)))
    msg.data = array.array('B', bytes(40))
    with pytest.raises(ValueError, match='40 bytes'):
        conv.pointcloud2_to_array(msg)


def test_stamps():
    assert conv.stamp_to_ns(conv.ns_to_stamp(12_345_678_901)) == 12_345_678_901
    with pytest.raises(ValueError):
        conv.ns_to_stamp(-1)
    t = conv.ns_to_stamp(7)
    assert conv.as_stamp(t) is t
    assert conv.stamp_to_ns(conv.as_stamp(12_345_678_901)) == 12_345_678_901
    assert conv.stamp_to_ns(conv.as_stamp(None)) == 0


def _raw_image(encoding, height, width, data: bytes, bigendian: bool, step=None) -> Image:
    msg = Image(height=height, width=width, encoding=encoding, is_bigendian=int(bigendian),
                step=step if step is not None else len(data) // height)
    msg.data = array.array('B', data)
    return msg


@pytest.mark.parametrize('bigendian', [False, True])
def test_mono16_decodes_hand_packed_bytes(bigendian):
    # 2x3 pixels packed by struct, not by numpy: the byte order is the message's is_bigendian
    import struct

    values = [0, 1, 256, 513, 40000, 65535]
    data = struct.pack(('>' if bigendian else '<') + '6H', *values)
    a = conv.image_to_numpy(_raw_image('mono16', 2, 3, data, bigendian))
    assert a.shape == (2, 3)
    assert a.tolist() == [[0, 1, 256], [513, 40000, 65535]]


@pytest.mark.parametrize('bigendian', [False, True])
def test_32fc1_decodes_hand_packed_bytes_with_row_padding(bigendian):
    import struct

    order = '>' if bigendian else '<'
    rows = [[0.5, -2.25], [1e-3, 3.0e4]]
    # step 12: each row of two floats is followed by 4 bytes of padding
    data = b''.join(struct.pack(order + '2f', *r) + b'\xff' * 4 for r in rows)
    a = conv.image_to_numpy(_raw_image('32FC1', 2, 2, data, bigendian, step=12))
    np.testing.assert_array_equal(a, np.array(rows, dtype=np.float32))


def test_encoding_writes_the_documented_byte_layout():
    # rgb8: row-major, R G B per pixel; mono16: little-endian (is_bigendian 0), step in bytes
    rgb = np.array([[[1, 2, 3], [4, 5, 6]]], dtype=np.uint8)
    msg = conv.numpy_to_image(rgb, 'rgb8')
    assert (msg.height, msg.width, msg.step, msg.is_bigendian) == (1, 2, 6, 0)
    assert bytes(msg.data) == bytes([1, 2, 3, 4, 5, 6])
    msg = conv.numpy_to_image(np.array([[1, 258]], dtype=np.uint16), 'mono16')
    assert (msg.step, bytes(msg.data)) == (4, b'\x01\x00\x02\x01')
    msg = conv.numpy_to_image(np.array([[1.0]], dtype=np.float32)[..., None], '32FC1')
    assert (msg.height, msg.width, msg.step, bytes(msg.data)) == (1, 1, 4, b'\x00\x00\x80\x3f')


def test_thin_and_empty_images_keep_their_shape_and_pixels():
    for shape in ((1, 4), (4, 1), (1, 1, 3), (3, 1, 3)):
        enc = 'rgb8' if len(shape) == 3 else 'mono8'
        a = np.arange(1, 1 + np.prod(shape), dtype=np.uint8).reshape(shape)
        np.testing.assert_array_equal(conv.image_to_numpy(conv.numpy_to_image(a, enc)), a)
    for enc, shape in (('rgb8', (0, 5, 3)), ('mono8', (0, 5)), ('mono8', (3, 0))):
        msg = Image(height=shape[0], width=shape[1], encoding=enc,
                    step=shape[1] * (3 if enc == 'rgb8' else 1))
        assert conv.image_to_numpy(msg).shape == shape


def test_a_single_channel_array_with_a_channel_axis_is_accepted_for_mono():
    a = np.arange(6, dtype=np.uint8).reshape(2, 3, 1)
    msg = conv.numpy_to_image(a, 'mono8')
    assert (msg.height, msg.width, msg.step) == (2, 3, 3)
    np.testing.assert_array_equal(conv.image_to_numpy(msg), a[..., 0])


def test_shape_errors_say_the_shape_the_encoding_needs():
    with pytest.raises(ValueError, match=r'rgb8 needs shape \(H, W, 3\), got \(2, 2\)'):
        conv.numpy_to_image(np.zeros((2, 2), np.uint8), 'rgb8')
    with pytest.raises(ValueError, match=r'mono8 needs shape \(H, W\), got \(2, 2, 3\)'):
        conv.numpy_to_image(np.zeros((2, 2, 3), np.uint8), 'mono8')
    # a 16-bit row of 4 pixels takes 8 bytes: a step of 7 is too small
    msg = _raw_image('mono16', 2, 4, bytes(14), False, step=7)
    with pytest.raises(ValueError, match='step 7 is smaller than width\\*bytes per pixel = 8'):
        conv.image_to_numpy(msg)


def test_stamps_split_into_integer_seconds_and_nanoseconds():
    t = conv.ns_to_stamp(12_345_678_901)
    assert (t.sec, t.nanosec) == (12, 345_678_901) and isinstance(t.sec, int)
    t = conv.ns_to_stamp(1_999_999_999 * 1_000_000_000 + 5)   # near the int32 seconds limit
    assert (t.sec, t.nanosec) == (1_999_999_999, 5)
    t = conv.ns_to_stamp(0)
    assert (t.sec, t.nanosec) == (0, 0)


def _camera(dist=None):
    c = cam.look_at([2.0, -3.0, 2.2], [0, 0, 1], cam.intrinsics(650, 640, 390, 291), 780, 582)
    if dist is not None:
        c = cam.CameraModel(K=c.K, world2cam_R=c.world2cam_R, world2cam_t=c.world2cam_t,
                            width=780, height=582, dist=dist)
    return c


def test_camera_info_fields_and_the_distortion_models_accepted():
    msg = conv.model_to_camera_info(_camera())
    np.testing.assert_array_equal(msg.r, np.eye(3).reshape(-1))
    assert len(msg.k) == 9 and len(msg.p) == 12
    # no distortion model and no coefficients: a plain pinhole
    msg.distortion_model = ''
    msg.d = array.array('d')
    back = conv.camera_info_to_model(msg)
    assert not back.has_distortion
    # plumb_bob with four coefficients (k1 k2 p1 p2)
    msg = conv.model_to_camera_info(_camera())
    msg.d = array.array('d', [-0.1, 0.01, 1e-3, 0.0])
    np.testing.assert_allclose(conv.camera_info_to_model(msg).dist[:4], [-0.1, 0.01, 1e-3, 0.0])
    msg.distortion_model = 'equidistant'
    with pytest.raises(cam.CalibrationError, match='unsupported distortion model "equidistant"'):
        conv.camera_info_to_model(msg)


def test_camera_info_of_a_normalised_camera_and_bad_projections():
    # K with focal lengths below 1 (normalised image coordinates) is still a camera
    c = cam.look_at([2.0, -3.0, 2.2], [0, 0, 1], cam.intrinsics(0.8, 0.8, 0.5, 0.4), 780, 582)
    back = conv.camera_info_to_model(conv.model_to_camera_info(c))
    np.testing.assert_allclose(back.projection_matrix, c.projection_matrix, atol=1e-12)
    msg = conv.model_to_camera_info(_camera())
    p = np.asarray(msg.p).reshape(3, 4).copy()
    p[1, 3] = np.nan
    msg.p = p.reshape(-1)
    with pytest.raises(cam.CalibrationError, match='K or P contains NaN'):
        conv.camera_info_to_model(msg)
    # K [1.5 R | t]: not a rotation, by far more than rounding
    c = _camera()
    msg.p = (c.K @ np.c_[1.5 * c.world2cam_R, c.world2cam_t]).reshape(-1)
    with pytest.raises(cam.CalibrationError, match='not \\[R | t\\]'):
        conv.camera_info_to_model(msg)


def test_pointcloud2_edge_cases():
    one = conv.array_to_pointcloud2([[1.0, 2.0, 3.0]], probability=np.ones(1, np.float32))
    assert one.is_dense and one.width == 1
    np.testing.assert_array_equal(conv.pointcloud2_xyz(one), [[1.0, 2.0, 3.0]])
    only = conv.array_to_pointcloud2(None, intensity=np.arange(3, dtype=np.uint16))
    assert [f.name for f in only.fields] == ['intensity']
    np.testing.assert_array_equal(conv.pointcloud2_to_array(only)['intensity'], [0, 1, 2])
    # a field of count 2 is a sub-array of each point
    from sensor_msgs.msg import PointCloud2, PointField

    msg = PointCloud2(height=1, width=2, point_step=8, row_step=16, is_bigendian=False)
    msg.fields = [PointField(name='uv', offset=0, datatype=PointField.FLOAT32, count=2)]
    msg.data = array.array('B', np.array([1, 2, 3, 4], np.float32).tobytes())
    np.testing.assert_array_equal(conv.pointcloud2_to_array(msg)['uv'], [[1, 2], [3, 4]])
    cloud = conv.array_to_pointcloud2(np.zeros((4, 3)))
    cloud.row_step = 40
    with pytest.raises(ValueError, match='row_step 40 != point_step\\*width 48'):
        conv.pointcloud2_to_array(cloud)
    cloud = conv.array_to_pointcloud2(np.zeros((4, 3)))
    cloud.data = array.array('B', bytes(40))
    with pytest.raises(ValueError, match='expected height\\*width\\*point_step = 48'):
        conv.pointcloud2_to_array(cloud)


def test_a_drivers_camera_info_and_its_frames_pose_give_the_camera():
    c = cam.look_at([3.0, 0.0, 2.0], [0.0, 0.0, 1.0], cam.intrinsics(500, 500, 320, 240),
                    640, 480)
    info = conv.model_to_camera_info(c)
    info.header.frame_id = 'cam0_optical_frame'
    info.p = [500.0, 0, 320, 0, 0, 500, 240, 0, 0, 0, 1, 0]   # a driver's K'[I|0]
    R_world = c.world2cam_R.T
    model = conv.driver_camera_info_to_model(info, c.center_in_world, R_world, name='cam0')
    np.testing.assert_allclose(model.world2cam_R, c.world2cam_R, atol=1e-12)
    np.testing.assert_allclose(model.world2cam_t, c.world2cam_t, atol=1e-12)
    p = np.array([[0.2, 0.1, 1.2]])
    np.testing.assert_allclose(model.project(p)[0], c.project(p)[0], atol=1e-9)
    # the driver's distortion is kept, its P is not read
    info.d = [0.1, -0.02, 0.001, 0.002, 0.0]
    info.p = [0.0] * 12
    distorted = conv.driver_camera_info_to_model(info, c.center_in_world, R_world, name='cam0')
    np.testing.assert_allclose(distorted.dist, [0.1, -0.02, 0.001, 0.002, 0.0])
    assert (distorted.width, distorted.height, distorted.name) == (640, 480, 'cam0')
    for bad, why in ((dict(R_world=np.eye(3) * np.nan), 'not a finite'),
                     (dict(t_world=[0.0, 1.0]), 'not a finite')):
        args = dict(t_world=c.center_in_world, R_world=R_world) | bad
        with pytest.raises(cam.CalibrationError, match=why):
            conv.driver_camera_info_to_model(info, args['t_world'], args['R_world'],
                                             name='cam0')
    info.k = [0.0] * 9
    with pytest.raises(cam.CalibrationError, match='K is singular'):
        conv.driver_camera_info_to_model(info, c.center_in_world, R_world, name='cam0')


#: channels of each encoding, from its definition (REP 104 / sensor_msgs image_encodings)
CHANNELS = {'rgb8': 3, 'bgr8': 3, 'mono8': 1, 'mono16': 1, '32FC1': 1, 'yuv422': 2, 'uyvy': 2,
            'yuv422_yuy2': 2, 'yuyv': 2, 'bayer_rggb8': 1, 'bayer_bggr8': 1, 'bayer_gbrg8': 1,
            'bayer_grbg8': 1}


@pytest.mark.parametrize('encoding', sorted(CHANNELS))
def test_empty_images_of_every_encoding_keep_the_channel_axis(encoding):
    """An image without rows (or without columns) decodes to the empty array of the shape the
    encoding gives a full one: (H, W, C) for several channels -- packed YUV's two included --,
    (H, W) for one."""
    ch = CHANNELS[encoding]
    itemsize = np.dtype(conv.IMAGE_ENCODINGS[encoding][1]).itemsize
    assert set(CHANNELS) == set(conv.IMAGE_ENCODINGS)
    for h, w in ((0, 4), (3, 0)):
        msg = Image(height=h, width=w, encoding=encoding, step=w * ch * itemsize)
        a = conv.image_to_numpy(msg)
        assert a.shape == ((h, w, ch) if ch > 1 else (h, w)), (h, w)
        # and the encoder writes the same message from that array (it raised a memoryview
        # TypeError on a zero in the shape)
        back = conv.numpy_to_image(a, encoding)
        assert (back.height, back.width, back.step, len(back.data)) == (h, w, msg.step, 0)


def test_packed_yuv_arrays_need_two_channels():
    """numpy_to_image refuses an (H, W, 3) array for a two-channel (packed 4:2:2) encoding, and
    says the shape it needs."""
    for enc in ('yuv422', 'uyvy', 'yuv422_yuy2', 'yuyv'):
        with pytest.raises(ValueError,
                           match=rf'^encoding {enc} needs shape \(H, W, 2\), got \(2, 4, 3\)$'):
            conv.numpy_to_image(np.zeros((2, 4, 3), np.uint8), enc)


def test_camera_info_errors_name_the_camera():
    """driver_camera_info_to_model's errors start with the camera's name, or 'camera_info' when
    it has none."""
    info = conv.model_to_camera_info(_camera())
    info.k = [0.0] * 9
    for name, prefix in (('cam4', 'cam4'), ('', 'camera_info')):
        with pytest.raises(cam.CalibrationError, match=f'^{prefix}: K is singular'):
            conv.driver_camera_info_to_model(info, [0.0, 0.0, 0.0], np.eye(3), name=name)
        with pytest.raises(cam.CalibrationError, match=f'^{prefix}: the pose of'):
            conv.driver_camera_info_to_model(conv.model_to_camera_info(_camera()), [0.0, 1.0],
                                             np.eye(3), name=name)
