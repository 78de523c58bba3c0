"""Fuzzing of every reader that takes a user's file or message (hypothesis).

Each test starts from a valid input written by the project's own writer (or built to its
message definition), mutates it -- truncation, a span of random bytes, a line dropped or
doubled, a number replaced by garbage -- and feeds it to the reader. The reader must either
return (the mutation may be harmless) or raise a ``ValueError`` (``CalibrationError`` and
``UnicodeDecodeError`` are ones) whose message is one line: never an ``IndexError``,
``KeyError``, ``TypeError`` or other traceback a user cannot act on. The number of cases each
test runs is its ``max_examples`` (hypothesis prints the statistics with
``pytest --hypothesis-show-statistics``).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

CASES = 150
FILE_SETTINGS = settings(max_examples=CASES, deadline=None, derandomize=True,
                         suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                HealthCheck.too_slow])
GARBAGE = ('nan', 'inf', '-', 'x', '1e999', '', '[', '{', '"', ':', '0', '-1', '1e-300', '9' * 30)


@st.composite
def mutations(draw, data: bytes):
    """A mutated copy of ``data``."""
    kind = draw(st.sampled_from(['truncate', 'bytes', 'drop_line', 'double_line', 'number']))
    if kind == 'truncate':
        return data[:draw(st.integers(0, max(0, len(data) - 1)))]
    if kind == 'bytes':
        at = draw(st.integers(0, max(0, len(data) - 1)))
        junk = draw(st.binary(min_size=1, max_size=16))
        return data[:at] + junk + data[at + len(junk):]
    lines = data.split(b'\n')
    if kind in ('drop_line', 'double_line'):
        k = draw(st.integers(0, len(lines) - 1))
        lines = lines[:k] + ([lines[k]] * 2 if kind == 'double_line' else []) + lines[k + 1:]
        return b'\n'.join(lines)
    numbers = list(re.finditer(rb'-?\d+(\.\d+)?(e-?\d+)?', data))
    if not numbers:
        return data
    m = numbers[draw(st.integers(0, len(numbers) - 1))]
    return data[:m.start()] + draw(st.sampled_from(GARBAGE)).encode() + data[m.end():]


def expect_clear(call):
    """Run ``call``; a failure must be a one-line ValueError."""
    try:
        call()
    except ValueError as exc:
        text = str(exc)
        assert text and '\n' not in text.strip(), repr(text)


# -- files ----------------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def valid_files(tmp_path_factory):
    from occ_msgs_py import camera as cam
    from occ_msgs_py.rig import save_rig
    from occ_msgs_py.topics import KEYPOINT_NAMES
    from occ_tools.synth.procedural_motion import write_walk_bvh
    from occ_tools.trc import write_trc
    from skeleton_ik.model import load_model, save_model
    from skeleton_ik.pose import Pose, save_pose

    d = tmp_path_factory.mktemp('valid')
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(4, len(KEYPOINT_NAMES), 3))
    positions[2, 3] = np.nan
    write_trc(d / 'k.trc', positions, KEYPOINT_NAMES, data_rate=25.0)
    write_walk_bvh(d / 'walk.bvh', seconds=0.2, fps=25.0)
    cams = [cam.look_at([3 * np.cos(a), 3 * np.sin(a), 2.0], [0, 0, 1],
                        cam.intrinsics(500, 500, 320, 240), 640, 480, name=f'cam{i}')
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 3, endpoint=False))]
    save_rig(d / 'rig.yaml', cams)
    model = load_model()
    save_model(d / 'model.yaml', model)
    save_pose(d / 'pose.yaml', Pose(root_translation=[0, 0, 1], root_rotation=np.eye(3),
                                    angles=model.zero_angles(), joint_names=model.joint_names),
              model)
    import cv2

    fs = cv2.FileStorage(str(d / 'config.xml'), cv2.FILE_STORAGE_WRITE)
    fs.write('CameraMatrix', cams[0].K)
    fs.write('DistortionCoeffs', np.array([[0.01, -0.02, 0.0, 0.0, 0.001]]))
    fs.write('Rotation', cv2.Rodrigues(cams[0].world2cam_R)[0])
    fs.write('Translation', (cams[0].world2cam_t * 1000).reshape(3, 1))
    fs.release()
    return {p.name: p.read_bytes() for p in d.iterdir()}


def _readers():
    from occ_msgs_py.rig import load_rig
    from occ_tools.bvh import read_bvh
    from occ_tools.rigimport import read_opencv_storage
    from occ_tools.trc import read_trc
    from skeleton_ik.model import load_model
    from skeleton_ik.pose import load_pose

    return {'k.trc': read_trc, 'walk.bvh': read_bvh, 'rig.yaml': load_rig,
            'model.yaml': load_model, 'pose.yaml': load_pose, 'config.xml': read_opencv_storage}


@pytest.mark.parametrize('name', ['k.trc', 'walk.bvh', 'rig.yaml', 'model.yaml', 'pose.yaml',
                                  'config.xml'])
@FILE_SETTINGS
@given(data=st.data())
def test_file_readers_fail_clearly_on_mutated_files(valid_files, tmp_path, name, data):
    mutated = data.draw(mutations(valid_files[name]))
    path = tmp_path / name
    path.write_bytes(mutated)
    expect_clear(lambda: _readers()[name](path))


# -- messages -------------------------------------------------------------------------------------
ENCODINGS = ['rgb8', 'bgr8', 'mono8', 'mono16', '32FC1', 'yuv422', 'yuv422_yuy2', 'bayer_rggb8',
             'nv21', '', 'rgb8\x00']


@settings(max_examples=400, deadline=None, derandomize=True)
@given(h=st.integers(-2, 9), w=st.integers(-2, 9), step=st.integers(-5, 40),
       encoding=st.sampled_from(ENCODINGS), bigendian=st.integers(0, 1),
       size=st.integers(0, 400))
def test_image_decoding_fails_clearly(h, w, step, encoding, bigendian, size):
    from sensor_msgs.msg import Image

    from occ_msgs_py import conversions as conv

    try:
        msg = Image(height=max(h, 0), width=max(w, 0), step=max(step, 0), encoding=encoding,
                    is_bigendian=bigendian, data=bytes(size))
    except (AssertionError, ValueError):     # rclpy refuses the field itself
        return
    out = []
    expect_clear(lambda: out.append(conv.image_to_rgb(msg)))
    if out:
        assert out[0].shape == (msg.height, msg.width, 3) and out[0].dtype == np.uint8


@settings(max_examples=400, deadline=None, derandomize=True)
@given(k=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=9,
                  max_size=9),
       p=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=12,
                  max_size=12),
       d=st.lists(st.floats(-1, 1), max_size=8),
       model=st.sampled_from(['plumb_bob', 'rational_polynomial', 'equidistant', '']),
       w=st.integers(0, 5000), h=st.integers(0, 5000))
def test_camera_info_decoding_fails_clearly(k, p, d, model, w, h):
    from sensor_msgs.msg import CameraInfo

    from occ_msgs_py import conversions as conv

    msg = CameraInfo(width=w, height=h, distortion_model=model, d=d, k=k, p=p)
    expect_clear(lambda: conv.camera_info_to_model(msg, name='cam0'))


@settings(max_examples=400, deadline=None, derandomize=True)
@given(fields=st.lists(st.tuples(st.sampled_from(['x', 'y', 'z', 'probability', 'other']),
                                 st.integers(0, 40), st.integers(0, 9), st.integers(0, 3)),
                       max_size=5),
       point_step=st.integers(0, 40), width=st.integers(0, 6), height=st.integers(0, 3),
       row_step=st.integers(0, 200), size=st.integers(0, 300), bigendian=st.booleans())
def test_pointcloud_decoding_fails_clearly(fields, point_step, width, height, row_step, size,
                                           bigendian):
    from sensor_msgs.msg import PointCloud2, PointField

    from blob_tracker.messages import cloud_to_points
    from occ_msgs_py import conversions as conv

    msg = PointCloud2(height=height, width=width, point_step=point_step, row_step=row_step,
                      is_bigendian=bigendian, data=bytes(size),
                      fields=[PointField(name=n, offset=o, datatype=t, count=c)
                              for n, o, t, c in fields])
    expect_clear(lambda: conv.pointcloud2_to_array(msg))
    expect_clear(lambda: cloud_to_points(msg))


# -- bags -----------------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def valid_bag(tmp_path_factory):
    from occ_msgs_py import conversions as conv
    from occ_msgs_py import topics
    from occ_tools.bagio import AtomicBagWriter

    bag = tmp_path_factory.mktemp('bag') / 'b'
    with AtomicBagWriter(bag) as w:
        for i in range(6):
            img = np.full((8, 10, 3), i, np.uint8)
            w.write(topics.image_topic(0), conv.numpy_to_image(img, 'rgb8', 10 + i), 10 + i)
    return {p.name: p.read_bytes() for p in bag.iterdir()}


@settings(max_examples=CASES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), which=st.sampled_from(['mcap', 'metadata.yaml']))
def test_bag_reading_fails_clearly_on_a_mutated_bag(valid_bag, tmp_path_factory, data, which):
    from occ_tools.bagio import bag_info, read_messages

    bag = tmp_path_factory.mktemp('mutated') / 'b'
    bag.mkdir()
    for name, content in valid_bag.items():
        target = name.endswith('.mcap') if which == 'mcap' else name == which
        (bag / name).write_bytes(data.draw(mutations(content)) if target else content)
    expect_clear(lambda: bag_info(bag))
    expect_clear(lambda: list(read_messages(bag)))
