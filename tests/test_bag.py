"""Bags: atomic MCAP writing, reading back with rosbags and mcap, info, and playback onto topics
received by a subscriber in another process."""

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zstandard

from occ_msgs_py import camera as cam
from occ_msgs_py import conversions as conv
from occ_msgs_py import topics
from occ_tools.bagio import AtomicBagWriter, BagExistsError, bag_info, read_messages
from occ_tools.replay import format_info

VENV_BIN = Path(sys.executable).parent


@contextlib.contextmanager
def probe_node(ros_domain_id, name='probe'):
    """``(node, executor)`` in a context of its own, shut down on leaving."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def write_small_bag(bag_dir, cameras=3, frames=4, overwrite=False):
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(frames, cameras, 12, 16, 3), dtype=np.uint8)
    c = cam.look_at([3, 0, 2], [0, 0, 1], cam.intrinsics(20, 20, 7.5, 5.5), 16, 12)
    with AtomicBagWriter(bag_dir, overwrite=overwrite) as bag:
        for i in range(frames):
            stamp = 1_000_000_000 + i * 40_000_000
            for k in range(cameras):
                bag.write(topics.camera_info_topic(k), conv.model_to_camera_info(c, stamp), stamp)
                bag.write(topics.image_topic(k), conv.numpy_to_image(images[i, k], 'rgb8', stamp),
                          stamp)
    return images


def test_write_read_round_trip(tmp_path):
    bag = tmp_path / 'small'
    images = write_small_bag(bag)
    assert not list(tmp_path.glob('*.part-*'))
    got = {}
    for _topic, t, msg in read_messages(bag, topics=[topics.image_topic(1)]):
        assert conv.stamp_to_ns(msg.header.stamp) == t
        got[t] = conv.image_to_numpy(msg).copy()
    assert len(got) == 4
    for i, t in enumerate(sorted(got)):
        np.testing.assert_array_equal(got[t], images[i, 1])
    info = bag_info(bag)
    assert info.storage == 'mcap'
    assert {t.name: t.count for t in info.topics}[topics.image_topic(2)] == 4
    text = format_info(bag)
    assert 'cameras:   3' in text and 'frames:    4' in text


def test_bag_opens_with_mcap_library(tmp_path):
    from mcap.reader import make_reader

    bag = tmp_path / 'small'
    write_small_bag(bag, cameras=1, frames=2)
    (mcap_file,) = bag.glob('*.mcap')
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas['sensor_msgs/msg/Image'].encoding == 'ros2msg'
        assert all(ch.message_encoding == 'cdr' for ch in summary.channels.values())
        # chunk compression is on
        assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
        assert sum(1 for _ in reader.iter_messages()) == 4


def test_refuses_overwrite_and_interrupted_write_leaves_nothing(tmp_path):
    bag = tmp_path / 'small'
    write_small_bag(bag, cameras=1, frames=1)
    with pytest.raises(BagExistsError, match='--force'):
        AtomicBagWriter(bag)
    before = sorted(p.name for p in bag.iterdir())
    with pytest.raises(RuntimeError):
        with AtomicBagWriter(bag, overwrite=True) as w:
            w.write(topics.image_topic(0), conv.numpy_to_image(np.zeros((2, 2, 3), np.uint8),
                                                               'rgb8'), 5)
            raise RuntimeError('interrupted')
    assert sorted(p.name for p in bag.iterdir()) == before
    assert not list(tmp_path.glob('*.part-*'))
    # and --force replaces it once the new one is complete
    write_small_bag(bag, cameras=2, frames=1, overwrite=True)
    assert len(bag_info(bag).topics) == 4


def test_info_reads_a_single_mcap_file(tmp_path):
    from occ_tools.bagio import McapWriter
    from occ_tools.replay import main

    path = tmp_path / 'output.mcap'
    with McapWriter(path) as mcap:
        for i in range(3):
            stamp = 2_000_000_000 + i * 40_000_000
            mcap.write(topics.image_topic(0),
                       conv.numpy_to_image(np.zeros((4, 6, 3), np.uint8), 'rgb8', stamp), stamp)
    info = bag_info(path)
    assert info.message_count == 3 and info.storage.startswith('mcap')
    assert [(t.name, t.msgtype, t.count) for t in info.topics] == [
        (topics.image_topic(0), 'sensor_msgs/msg/Image', 3)]
    assert (info.start_ns, info.end_ns) == (2_000_000_000, 2_080_000_000)
    assert main(['info', str(path)]) == 0
    # a truncated file is one clear error
    (tmp_path / 'cut.mcap').write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match='cut.mcap'):
        bag_info(tmp_path / 'cut.mcap')
    assert main(['info', str(tmp_path / 'cut.mcap')]) == 2


def test_info_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match='no such bag'):
        bag_info(tmp_path / 'missing')
    with pytest.raises(ValueError, match='not a rosbag2 directory'):
        bag_info(tmp_path)


@pytest.mark.ros
def test_play_publishes_to_a_subscriber_in_another_process(tmp_path, ros_domain_id):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image

    bag = tmp_path / 'small'
    images = write_small_bag(bag, cameras=3, frames=4)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node('probe', context=context)
    received, infos, clocks = {}, [], []
    for k in range(3):
        node.create_subscription(
            Image, topics.image_topic(k),
            lambda m, k=k: received.setdefault(k, []).append(
                (conv.stamp_to_ns(m.header.stamp), conv.image_to_numpy(m).copy())),
            qos_profile_sensor_data)
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(CameraInfo, topics.camera_info_topic(0), infos.append, latched)
    node.create_subscription(Clock, '/clock', clocks.append, 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    proc = subprocess.Popen([str(VENV_BIN / 'occ-replay'), 'play', str(bag), '--rate', '0.5',
                             '--wait-subscribers', '10', '--reliable'], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.05)
        out = proc.communicate(timeout=10)[0]
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    # every camera got every frame, in order, pixels intact, stamps shared across cameras
    for k in range(3):
        stamps = [s for s, _ in received.get(k, [])]
        assert stamps == [1_000_000_000 + i * 40_000_000 for i in range(4)], out
        for i, (_, img) in enumerate(received[k]):
            np.testing.assert_array_equal(img, images[i, k])
    assert infos and clocks
    assert max(conv.stamp_to_ns(c.clock) for c in clocks) == 1_120_000_000
    # /clock: once per frame (the camera_info and images of a frame share one stamp), rising,
    # every frame's stamp; a first one may go out before our subscription has matched.
    frame_stamps = [1_000_000_000 + i * 40_000_000 for i in range(4)]
    clock_stamps = [conv.stamp_to_ns(c.clock) for c in clocks]
    assert len(clock_stamps) >= 3, clock_stamps
    assert clock_stamps == frame_stamps[-len(clock_stamps):], clock_stamps


@pytest.mark.ros
@pytest.mark.parametrize('window', [1, 2])
def test_paced_play_waits_for_the_pipeline(tmp_path, ros_domain_id, window):
    """With --pace-topic the player keeps at most --pace-window frames in flight: with 1 it
    sends frame i+1 only after an output stamped i arrived."""
    import json

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, JointState
    from std_msgs.msg import Header

    bag = tmp_path / 'small'
    write_small_bag(bag, cameras=2, frames=5)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node('slow_pipeline', context=context)
    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    out = node.create_publisher(JointState, '/joint_states', reliable)
    seen, queue = [], []
    # A slow pipeline: it answers each frame 0.3 s late. A player that did not wait would have
    # sent all five frames before the first answer.
    # the player waits for a subscriber on every image topic: give cam1 one too
    node.create_subscription(Image, topics.image_topic(1), lambda _m: None, reliable)
    node.create_subscription(Image, topics.image_topic(0),
                             lambda m: (seen.append(conv.stamp_to_ns(m.header.stamp)),
                                        queue.append((time.monotonic() + 0.3, m.header.stamp))),
                             reliable)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    proc = subprocess.Popen([str(VENV_BIN / 'occ-replay'), 'play', str(bag), '--reliable',
                             '--wait-subscribers', '10', '--pace-topic', '/joint_states',
                             '--pace-timeout', '5', '--pace-window', str(window)], env=env,
                            stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    outstanding = []
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.02)
            outstanding.append(len(seen) - sum(1 for q in queue if q[0] is None))
            for i, (due, stamp) in enumerate(queue):
                if due is not None and time.monotonic() >= due:
                    out.publish(JointState(header=Header(stamp=stamp)))
                    queue[i] = (None, stamp)
        text = proc.communicate(timeout=10)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert proc.returncode == 0, text
    stats = json.loads(text.strip().splitlines()[-1])
    assert stats['frames'] == 5 and stats['paced'] == 5 and stats['timed_out'] == 0, text
    assert len(seen) == 5
    # never more than `window` frames in flight, and a window of 2 is used
    assert max(outstanding) == window


def test_shift_header_stamp_moves_only_the_stamp():
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    from occ_tools.bagio import shift_header_stamp, starts_with_header

    msg = conv.numpy_to_image(np.arange(24, dtype=np.uint8).reshape(2, 4, 3), 'rgb8',
                              1_999_999_999)
    msg.header.frame_id = 'cam0'
    shifted = deserialize_message(shift_header_stamp(serialize_message(msg), 2_500_000_001),
                                  Image)
    assert conv.stamp_to_ns(shifted.header.stamp) == 4_500_000_000
    assert shifted.header.frame_id == 'cam0' and bytes(shifted.data) == bytes(msg.data)
    assert starts_with_header('sensor_msgs/msg/Image')
    assert starts_with_header('sensor_msgs/msg/CameraInfo')
    assert not starts_with_header('rosgraph_msgs/msg/Clock')
    with pytest.raises(ValueError, match='negative'):
        shift_header_stamp(serialize_message(msg), -3_000_000_000)


@pytest.mark.ros
def test_loop_stamps_every_pass_after_the_last(tmp_path, ros_domain_id):
    """--loop feeds a pipeline more than once: pass k + 1 is stamped one bag span plus one
    frame period after pass k (a node drops stamps that do not advance)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image

    from occ_msgs_py.node_util import reliable_qos

    bag = tmp_path / 'small'
    write_small_bag(bag, cameras=1, frames=3)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node('probe', context=context)
    stamps = []
    node.create_subscription(Image, topics.image_topic(0),
                             lambda m: stamps.append(conv.stamp_to_ns(m.header.stamp)),
                             reliable_qos(100))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    proc = subprocess.Popen([str(VENV_BIN / 'occ-replay'), 'play', str(bag), '--loop',
                             '--rate', '2', '--reliable', '--wait-subscribers', '10'], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(stamps) < 9 and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
    finally:
        proc.terminate()
        out = proc.communicate(timeout=10)[0]
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert len(stamps) >= 9, out
    first = [1_000_000_000 + i * 40_000_000 for i in range(3)]
    shift = 80_000_000 + 40_000_000      # span of the bag + one frame period
    assert stamps[:9] == first + [s + shift for s in first] + [s + 2 * shift for s in first]


@pytest.mark.ros
def test_unplug_holds_back_a_cameras_frames_for_a_while_across_loop_passes(tmp_path,
                                                                           ros_domain_id):
    """--unplug cam1:0.04:0.2: the frames of cam1 from 40 ms to 200 ms of playback are not sent
    (over the loop's passes), cam0's all are; the player says how many it held back."""
    from sensor_msgs.msg import Image

    from occ_msgs_py.node_util import reliable_qos

    bag = tmp_path / 'small'
    write_small_bag(bag, cameras=2, frames=3)
    with probe_node(ros_domain_id) as (node, executor):
        stamps = {0: [], 1: []}
        for index in stamps:
            node.create_subscription(
                Image, topics.image_topic(index),
                lambda m, index=index: stamps[index].append(conv.stamp_to_ns(m.header.stamp)),
                reliable_qos(100))
        env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
        proc = subprocess.Popen([str(VENV_BIN / 'occ-replay'), 'play', str(bag), '--loop',
                                 '--rate', '2', '--reliable', '--wait-subscribers', '10',
                                 '--unplug', 'cam1:0.04:0.2'], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and len(stamps[0]) < 9 and proc.poll() is None:
                executor.spin_once(timeout_sec=0.05)
            for _ in range(10):
                executor.spin_once(timeout_sec=0.02)
        finally:
            proc.send_signal(2)
            out = proc.communicate(timeout=10)[0]
    shift = 120_000_000
    sent = [1_000_000_000 + k * shift + i * 40_000_000 for k in range(3) for i in range(3)]
    assert stamps[0][:9] == sent, out
    # elapsed 0, 40, 80 | 120, 160, 200 | 240, ...: 40 to 160 ms held back
    held = {sent[1], sent[2], sent[3], sent[4]}
    assert [s for s in stamps[1] if s <= sent[8]] == [s for s in sent if s not in held], out


def test_unplug_arguments_are_checked():
    from occ_tools.replay import parse_unplug

    assert parse_unplug('cam3:10:15') == (3, 10.0, 15.0)
    assert parse_unplug('2:0:0.5') == (2, 0.0, 0.5)
    for bad, why in (('cam3:10', 'CAM:FROM:TO'), ('left:1:2', 'not camN'),
                     ('cam1:a:2', 'seconds'), ('cam1:5:2', 'FROM < TO'),
                     ('cam1:1:inf', 'finite')):
        with pytest.raises(ValueError, match=why):
            parse_unplug(bad)


def test_unplug_of_a_camera_the_bag_lacks_is_refused_before_playing(tmp_path, capsys):
    from occ_tools.replay import main

    bag = tmp_path / 'small'
    write_small_bag(bag, cameras=2, frames=2)
    assert main(['play', str(bag), '--unplug', 'cam5:0:1']) != 0
    err = capsys.readouterr().err
    assert 'no camera cam5' in err and 'cam0, cam1' in err


def test_a_truncated_bag_is_one_clear_error_and_recover_salvages_its_complete_chunks(tmp_path):
    from occ_tools.bagio import BagReadError, read_raw, recover
    from occ_tools.replay import main

    bag = tmp_path / 'small'
    rng = np.random.default_rng(1)
    with AtomicBagWriter(bag) as w:      # noisy images: each ~1 MB chunk holds about 4 frames
        for i in range(40):
            img = rng.integers(0, 256, size=(240, 320, 3), dtype=np.uint8)
            w.write(topics.image_topic(0), conv.numpy_to_image(img, 'rgb8', 10 + i), 10 + i)
    (data,) = bag.glob('*.mcap')
    raw = data.read_bytes()
    data.write_bytes(raw[:len(raw) // 2])         # killed half-way through
    with pytest.raises(BagReadError, match='occ-replay recover'):
        list(read_raw(bag))
    assert main(['info', str(bag)]) == 2
    result = recover(bag, tmp_path / 'rescued')
    assert result['error'] is not None
    assert 0 < result['messages'] < 40
    got = [t for _, t, _ in read_messages(tmp_path / 'rescued')]
    assert got == list(range(10, 10 + result['messages']))   # the first ones, whole, in order
    assert bag_info(tmp_path / 'rescued').message_count == result['messages']
    # a complete bag recovers whole
    full = tmp_path / 'full'
    write_small_bag(full, cameras=1, frames=3)
    assert recover(full, tmp_path / 'full2') == {
        'messages': 6, 'topics': {topics.camera_info_topic(0): 3, topics.image_topic(0): 3},
        'error': None, 'source': str(next(full.glob('*.mcap')))}


def test_a_killed_writer_leaves_no_part_folder_behind_for_long(tmp_path):
    bag = tmp_path / 'small'
    dead = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, check=True).stdout.strip()
    orphan = tmp_path / f'small.part-{dead}'
    orphan.mkdir()
    (orphan / 'small_0.mcap').write_bytes(b'half a bag')
    write_small_bag(bag, cameras=1, frames=1)
    assert not orphan.exists() and bag_info(bag).message_count == 2


@pytest.mark.ros
def test_nothing_of_the_first_capture_frame_goes_out_before_the_fusion_is_ready(tmp_path,
                                                                               ros_domain_id):
    """--wait-ready: the calibration and the backgrounds go out, then the player waits for the
    fusion node's ready status before the first capture frame -- its camera_info and /clock
    tick included, which come before its images (a tick sent before the wait made the first
    frame's latency count the node's set-up)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image

    from occ_msgs_py.node_util import latched_qos, reliable_qos
    from occ_tools.bagio import bag_info
    from occ_tools.replay import first_capture_stamp

    bag = tmp_path / 'small'
    c = cam.look_at([3, 0, 2], [0, 0, 1], cam.intrinsics(20, 20, 7.5, 5.5), 16, 12)
    img = np.zeros((12, 16, 3), np.uint8)
    with AtomicBagWriter(bag) as w:
        w.write(topics.camera_info_topic(0), conv.model_to_camera_info(c, 900_000_000),
                900_000_000)
        w.write(topics.background_topic(0), conv.numpy_to_image(img, 'rgb8', 950_000_000),
                950_000_000)
        for i in range(3):
            stamp = 1_000_000_000 + i * 40_000_000
            w.write(topics.camera_info_topic(0), conv.model_to_camera_info(c, stamp), stamp)
            w.write(topics.image_topic(0), conv.numpy_to_image(img, 'rgb8', stamp), stamp)
    assert first_capture_stamp(bag, bag_info(bag)) == 1_000_000_000
    with probe_node(ros_domain_id, 'fake_fusion') as (node, executor):
        arrivals = []            # (what, stamp ns, monotonic time)
        for msg_type, topic, what, stamp_of, qos in (
                (Clock, topics.CLOCK_TOPIC, 'clock', lambda m: m.clock, reliable_qos(100)),
                (CameraInfo, topics.camera_info_topic(0), 'info', lambda m: m.header.stamp,
                 latched_qos()),
                (Image, topics.image_topic(0), 'image', lambda m: m.header.stamp,
                 reliable_qos(100))):
            node.create_subscription(msg_type, topic, lambda m, what=what, stamp_of=stamp_of:
                                     arrivals.append((what, conv.stamp_to_ns(stamp_of(m)),
                                                      time.monotonic())), qos)
        diag = node.create_publisher(DiagnosticArray, topics.FUSION_DIAGNOSTICS_TOPIC,
                                     reliable_qos(10))

        def status(state):
            msg = DiagnosticArray()
            msg.status = [DiagnosticStatus(values=[KeyValue(key='state', value=state)])]
            diag.publish(msg)

        env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
        proc = subprocess.Popen([str(VENV_BIN / 'occ-replay'), 'play', str(bag), '--reliable',
                                 '--wait-subscribers', '10', '--wait-ready', '20'], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            start = time.monotonic()
            ready_at = None
            while time.monotonic() - start < 30 and proc.poll() is None:
                executor.spin_once(timeout_sec=0.02)
                if ready_at is None:
                    status('waiting')
                    calibrated = [a[2] for a in arrivals
                                  if a[0] == 'info' and a[1] == 900_000_000]
                    # "set up" 1.5 s after the calibration came
                    if calibrated and time.monotonic() - calibrated[0] > 1.5:
                        ready_at = time.monotonic()
                        status('ready')
            for _ in range(20):
                executor.spin_once(timeout_sec=0.02)
            out = proc.communicate(timeout=10)[0]
        finally:
            if proc.poll() is None:
                proc.kill()
    assert ready_at is not None, (arrivals, out)
    capture = [a for a in arrivals if a[1] >= 1_000_000_000]
    assert {a[0] for a in capture} == {'clock', 'info', 'image'}, (arrivals, out)
    early = [a for a in capture if a[2] < ready_at]
    assert not early, (early, out)
    # the calibration went out before the wait (the node needs it to get ready)
    assert min(a[2] for a in arrivals if a[0] == 'info' and a[1] == 900_000_000) < ready_at


def test_zstd_chunks_are_read_in_one_call_with_the_same_bytes_and_checks(tmp_path, monkeypatch):
    from backports import zstd
    from rosbags.rosbag2 import storage_mcap

    from occ_tools import bagio

    assert bagio.FAST_ZSTD and storage_mcap.DECOMPRESSORS['zstd'] is bagio._zstd_chunk
    bag = tmp_path / 'small'
    write_small_bag(bag, cameras=2, frames=3)
    fast = list(bagio.read_raw(bag))
    with monkeypatch.context() as m:       # rosbags' own decompressor
        m.setitem(storage_mcap.DECOMPRESSORS, 'zstd', lambda data, _size: zstd.decompress(data))
        own = list(bagio.read_raw(bag))
    assert len(fast) == 12 and fast == own
    # a frame without its content size decompresses into the chunk record's size
    payload = bytes(range(256)) * 50
    bare = zstandard.ZstdCompressor(write_content_size=False).compress(payload)
    assert bagio._zstd_chunk(bare, len(payload)) == payload
    # a chunk of two zstd frames (valid zstd) comes out whole, through rosbags' own path
    two = zstandard.ZstdCompressor().compress(payload) + zstandard.ZstdCompressor().compress(
        b'xyz' * 500)
    assert bagio._zstd_chunk(two, len(payload) + 1500) == payload + b'xyz' * 500
    # a damaged chunk is still one clear error naming the bag (rosbags checks the CRC)
    (data,) = bag.glob('*.mcap')
    raw = bytearray(data.read_bytes())
    at = raw.find(zstandard.FRAME_HEADER) + 40
    raw[at:at + 8] = b'\xff' * 8
    data.write_bytes(bytes(raw))
    with pytest.raises(bagio.BagReadError, match=str(bag)):
        list(bagio.read_raw(bag))


def test_the_player_reads_a_stamps_messages_before_handing_on_the_first():
    """The player waits for the nodes before it sends a frame set: the whole set is read (and
    decompressed) before its first message is handed on, and nothing is lost, reordered or
    held beyond the caps."""
    from occ_tools import replay

    read = []

    def source():
        for t in (1, 1, 1, 2, 3, 3):
            read.append(t)
            yield (f'/t{len(read)}', 'x/msg/Y', t, b'ab')

    it = replay._read_ahead(source())
    assert next(it)[2] == 1 and read == [1, 1, 1, 2]        # all of stamp 1, and one more
    rest = list(it)
    assert [m[2] for m in rest] == [1, 1, 2, 3, 3]
    assert [m[0] for m in rest] == ['/t2', '/t3', '/t4', '/t5', '/t6']

    many = [('/a', 'x/msg/Y', 5, b'') for _ in range(replay.READ_AHEAD_MESSAGES + 3)]
    read.clear()
    counted = (read.append(1) or m for m in many)
    it = replay._read_ahead(counted)
    next(it)
    assert len(read) == replay.READ_AHEAD_MESSAGES + 1     # a cap on one stamp's messages
    assert len(list(it)) == len(many) - 1
    assert list(replay._read_ahead(iter([]))) == []
