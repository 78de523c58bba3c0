"""``occ-replay``: multi-camera recordings (image sequences, videos) to MCAP bags, playback,
and calibration import.

Subcommands
-----------
``occ-replay convert SEQ_DIR BAG_DIR [--force] [--silhouettes auto|yes|no] [--fps F]``
``occ-replay convert BAG_DIR --rig RIG.yaml --video CAM=PATH ... [--background-video CAM=PATH
...] [--offset CAM=N ...] [--frames START:END] [--stride N] [--background-frames START:END]
[--background-count N]``
    ``SEQ_DIR`` is an image sequence (:mod:`occ_tools.seq4d`) or a video recording in the
    ``camN/video.<ext>`` layout (:mod:`occ_tools.videoseq`, which also defines the video
    options).
    A rosbag2 directory with one chunked MCAP file (uncompressed by default, ``--compression``)
    holding, per camera ``N``:
    ``/camN/image_raw`` (sensor_msgs/Image, rgb8) for every capture frame, every camera of a frame
    sharing one stamp; ``/camN/camera_info`` (sensor_msgs/CameraInfo, extrinsics in ``P``, see
    :mod:`occ_msgs_py.topics`) once before the background frames and again with every frame;
    ``/camN/background/image_raw`` for the empty-scene frames, stamped before the first capture
    frame; and ``/camN/silhouette`` (mono8, 255 = foreground) when the sequence ships silhouettes
    and no background frames (real 4D Repository data), or when ``--silhouettes yes``.
    Stamps: background frame ``j`` at ``1 s + j / fps``; capture frame ``i`` at
    ``1 s + (num_background + 1 + i) / fps``.
``occ-replay info BAG``
    Topics, types, counts, duration, cameras, size; ``BAG`` is a bag directory or one ``.mcap``
    file (such as ``occ-mocap run``'s ``output.mcap``).
``occ-replay recover BAG [OUT_DIR] [--force]``
    Salvages the complete chunks of a truncated or corrupt bag (a recording that was killed)
    into a new bag, as ``mcap recover`` does; ``info`` and ``play`` name such a bag and point
    here.
``occ-replay rig-import CALIB... OUT_RIG.yaml [--format F] [--units U] [--up AXIS]
[--floor-height M] [--image-size WxH] [--force]``
    The rig file from OpenCV, ROS, Anipose/Pose2Sim/FreeMoCap, Qualisys or 3x4-matrix
    calibrations, converted to metres, z up, floor at z = 0 (:mod:`occ_tools.rigimport`).
``occ-replay rig-info RIG.yaml [--json]``
    Every camera's position (m), viewing direction and image size, and the point the cameras
    look at together (``cameras: [{name, position_m, optical_axis, image_size, ...}]``,
    ``convergence_point_m``).
``occ-replay play BAG_DIR [--rate R | --fast] [--loop] [--wait-subscribers S] [--wait-ready S]
[--reliable] [--unplug CAM:FROM:TO] [--pace-topic TOPIC [--pace-type TYPE] [--pace-timeout S]]
[--ros-args ...]``
    Waits (up to ``S`` = 30 s by default, with a progress line) until every image topic has a
    subscriber, then publishes every topic with its recorded timing (scaled by ``R``) or as fast
    as possible, and ``/clock`` (rosgraph_msgs/Clock) so nodes can run on sim time. Before the
    first capture frame, when a fusion node is there but still setting up (``--wait-ready``, 30 s
    by default), it waits for its ``ready`` status (``/occupancy/diagnostics``): the calibration
    and the background frames are out by then, and frames played during its set-up would be
    lost to it; the capture frames' timing starts after the wait. Capture images
    go out with sensor-data QoS (best effort, keep last 5; ``--reliable`` for offline pipelines
    that must not drop); camera_info and the background frames reliable and transient local, so
    a node started after the player still gets the calibration and every background frame.
    ``--pace-topic`` makes playback wait, after each capture frame, for the pipeline's output with
    that frame's stamp (offline runs: the player never outruns the pipeline). ``--unplug
    cam3:10:15`` holds back camera cam3's frames from 10 to 15 s of playback, as if it were
    unplugged (robustness tests; repeatable).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.qos import ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from occ_msgs_py import topics
from occ_msgs_py.conversions import model_to_camera_info, ns_to_stamp, numpy_to_image, stamp_to_ns
from occ_msgs_py.node_util import (
    latched_qos,
    lossless_qos,
    publisher_events,
    reliable_qos,
    sensor_qos,
    subscription_events,
)
from occ_msgs_py.topics import is_background_topic
from occ_tools.bagio import (
    COMPRESSIONS,
    FRAMES_KEY,
    SEQUENCE_KEY,
    AtomicBagWriter,
    BagExistsError,
    bag_info,
    message_class,
    read_raw,
    recover,
    shift_header_stamp,
    starts_with_header,
)
from occ_tools.rigimport import (
    FORMATS,
    UP_ROTATIONS,
    format_rig_report,
    import_rig,
    load_rig_any,
    parse_size,
    rig_report,
)
from occ_tools.seq4d import open_sequence
from occ_tools.videoseq import (
    DEFAULT_BACKGROUND_COUNT,
    FrameRange,
    VideoSequence,
    is_video_dir,
    open_video_dir,
    open_videos,
)

START_NS = 1_000_000_000
#: Seconds the player waits for the background topics' subscribers once every frame topic has
#: one (a fusion node subscribes to both at start; one with background_file to none).
BACKGROUND_MATCH_S = 3.0
#: Default of ``play --wait-subscribers``, s.
WAIT_SUBSCRIBERS_S = 30.0
#: Default of ``play --wait-ready``, s.
WAIT_READY_S = 30.0
#: The message types of a camera's capture frames (what ``play --unplug`` holds back).
FRAME_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage')


# -- convert --------------------------------------------------------------------------------------
class Progress:
    """One stderr line per second: ``label i/N (rate/s, ETA s)``."""

    def __init__(self, label: str, total: int, enabled: bool = True, interval: float = 1.0):
        self.label, self.total = label, total
        self.enabled = enabled
        self.interval = interval
        self.start = self.last = time.monotonic()

    def update(self, done: int) -> None:
        now = time.monotonic()
        if not self.enabled or (now - self.last < self.interval and done < self.total):
            return
        self.last = now
        rate = done / max(now - self.start, 1e-9)
        eta = (self.total - done) / rate if rate > 0 else float('inf')
        print(f'{self.label}: {done}/{self.total} ({rate:.1f}/s, ETA {eta:.0f} s)',
              file=sys.stderr, flush=True)


@dataclasses.dataclass
class VideoOptions:
    """What ``occ-replay convert`` takes for video input (:mod:`occ_tools.videoseq`).

    ``videos`` / ``backgrounds`` map camera names of ``rig`` to files (explicit input); for a
    directory in the uu-seated layout they stay None and ``rig`` optionally replaces the
    per-camera calibrations. ``offsets`` map bag camera names (``cam0``..) to frame offsets.
    """

    videos: dict | None = None
    backgrounds: dict | None = None
    rig: Path | None = None
    offsets: dict | None = None
    frames: FrameRange | None = None
    stride: int = 1
    background_frames: FrameRange | None = None
    background_count: int = DEFAULT_BACKGROUND_COUNT

    def is_default(self) -> bool:
        return self == VideoOptions()

    def sequence_options(self) -> dict:
        return {'offsets': self.offsets, 'frames': self.frames, 'stride': self.stride,
                'background_frames': self.background_frames,
                'background_count': self.background_count}


def open_source(seq_dir, video: VideoOptions | None = None):
    """The sequence to convert: a :class:`~occ_tools.videoseq.VideoSequence` for video input
    (``video.videos`` given, or a directory of ``camN/video.<ext>``), else an image sequence
    (:func:`occ_tools.seq4d.open_sequence`)."""
    video = video or VideoOptions()
    if video.videos:
        if video.rig is None:
            raise ValueError('--video needs --rig RIG.yaml (occ-replay rig-import makes one)')
        return open_videos(video.videos, video.rig, backgrounds=video.backgrounds,
                           **video.sequence_options())
    if seq_dir is None:
        raise ValueError('give a sequence directory, or --video CAM=PATH per camera with --rig')
    if video.backgrounds:
        raise ValueError('--background-video goes with --video (a directory in the camN/ '
                         'layout finds camN/background.<ext> itself)')
    if is_video_dir(seq_dir):
        return open_video_dir(seq_dir, rig=video.rig, **video.sequence_options())
    if not video.is_default():
        raise ValueError(f'{seq_dir}: an image sequence; --rig, --offset, --frames, --stride '
                         'and the background options are for video input')
    return open_sequence(seq_dir)


def _image_sets(seq, with_silh: bool, pool):
    """``(background sets, frame sets)`` iterators of an image sequence, decoded in ``pool``
    one frame set ahead."""
    n_cams = seq.num_cameras

    def load_background(j):
        return [seq.read_background(c, j) for c in range(n_cams)]

    def load_frame(i):
        return ([seq.read_image(c, i) for c in range(n_cams)],
                [seq.read_silhouette(c, i) for c in range(n_cams)] if with_silh else None)

    return (_prefetch(pool, load_background, range(seq.num_background_frames)),
            _prefetch(pool, load_frame, range(seq.num_frames)))


def convert(seq_dir, bag_dir, force: bool = False, silhouettes: str = 'auto',
            fps: float | None = None, quiet: bool = False, video: VideoOptions | None = None,
            log=None, compression: str = 'none') -> dict:
    """Convert a sequence (images or videos, :func:`open_source`) to a bag; returns a summary
    (frames, cameras, bytes, seconds, notes). ``log`` (default: stderr) receives the notes of
    the video reader, only its warnings when ``quiet``. ``compression`` (MCAP chunks,
    :data:`occ_tools.bagio.COMPRESSIONS`): ``none`` (the default, as ``ros2 bag record``'s)
    read back at the cost of a copy; ``lz4`` 0.8 of its size, read in about twice its CPU (the
    decompression); ``zstd`` the smallest, half of it (to keep or send a recording), read in
    three times its CPU. The player shares the machine with the nodes, so the bag that plays
    cheapest is the default."""
    t_start = time.monotonic()
    seq = open_source(seq_dir, video)
    notes = list(getattr(seq, 'notes', []))
    for note in notes:
        if not quiet or note.startswith('warning'):
            (log or (lambda m: print(f'occ-replay: {m}', file=sys.stderr, flush=True)))(note)
    rate = fps or seq.fps or 25.0
    if rate <= 0:
        raise ValueError(f'--fps must be > 0, got {rate}')
    n_cams = len(seq.cameras)
    n_frames = seq.num_frames
    n_bg = seq.num_background_frames
    if silhouettes not in ('auto', 'yes', 'no'):
        raise ValueError(f'--silhouettes must be auto, yes or no, got {silhouettes}')
    with_silh = silhouettes == 'yes' or (silhouettes == 'auto' and n_bg == 0)
    if with_silh and not seq.has_silhouettes:
        if silhouettes == 'yes':
            raise ValueError(f'{seq_dir}: --silhouettes yes, but the sequence has no silhouettes')
        with_silh = False
    period_ns = int(round(1e9 / rate))
    progress = Progress(f'convert {Path(seq_dir or bag_dir).name}', n_bg + n_frames,
                        enabled=not quiet)
    infos = [model_to_camera_info(c) for c in seq.cameras]
    source = {FRAMES_KEY: n_frames}
    if seq_dir is not None:
        source[SEQUENCE_KEY] = str(Path(seq_dir).resolve())
    with AtomicBagWriter(bag_dir, overwrite=force, custom_data=source,
                         compression=compression) as bag, \
            ThreadPoolExecutor(max_workers=2) as pool:
        for c in range(n_cams):
            bag.add_topic(topics.camera_info_topic(c), 'sensor_msgs/msg/CameraInfo')
            bag.add_topic(topics.image_topic(c), 'sensor_msgs/msg/Image')
            if n_bg:
                bag.add_topic(topics.background_topic(c), 'sensor_msgs/msg/Image')
            if with_silh:
                bag.add_topic(topics.silhouette_topic(c), 'sensor_msgs/msg/Image')
        for c, info in enumerate(infos):
            info.header.stamp = ns_to_stamp(START_NS - period_ns // 2)
            bag.write(topics.camera_info_topic(c), info, START_NS - period_ns // 2)
        # Decoding (cv2 releases the GIL) runs in threads one frame set ahead, while this
        # thread serialises and compresses (with zstd, decoding and compressing each take about
        # half the time).
        if isinstance(seq, VideoSequence):
            background_sets, frame_sets = seq.iter_backgrounds(), seq.iter_frames()
        else:
            background_sets, frame_sets = _image_sets(seq, with_silh, pool)
        j = -1
        for j, pixels in enumerate(background_sets):
            stamp = START_NS + j * period_ns
            for c in range(n_cams):
                img = numpy_to_image(pixels[c], 'rgb8', stamp, topics.optical_frame(c))
                bag.write(topics.background_topic(c), img, stamp)
            progress.update(j + 1)
        if j + 1 != n_bg:  # pragma: no cover - the readers raise before this
            raise ValueError(f'{seq_dir}: {j + 1} background frame sets, expected {n_bg}')
        for i, (pixels, silhs) in enumerate(frame_sets):
            stamp = START_NS + (n_bg + 1 + i) * period_ns
            for c in range(n_cams):
                infos[c].header.stamp = ns_to_stamp(stamp)
                bag.write(topics.camera_info_topic(c), infos[c], stamp)
                img = numpy_to_image(pixels[c], 'rgb8', stamp, topics.optical_frame(c))
                bag.write(topics.image_topic(c), img, stamp)
                if silhs is not None:
                    silh = np.ascontiguousarray(silhs[c], dtype=np.uint8)
                    bag.write(topics.silhouette_topic(c),
                              numpy_to_image(silh, 'mono8', stamp, topics.optical_frame(c)),
                              stamp)
            progress.update(n_bg + i + 1)
    elapsed = time.monotonic() - t_start
    size = sum(p.stat().st_size for p in Path(bag_dir).iterdir() if p.is_file())
    return {'frames': n_frames, 'background_frames': n_bg, 'cameras': n_cams,
            'silhouettes': with_silh, 'bytes': size, 'seconds': elapsed,
            'bytes_per_frame': size / max(n_frames + n_bg, 1),
            'frames_per_second': (n_frames + n_bg) / max(elapsed, 1e-9), 'notes': notes}


def _prefetch(pool, load, indices, ahead: int = 2):
    """Yield ``load(i)`` for each index, keeping ``ahead`` loads running in ``pool``."""
    indices = list(indices)
    futures = [pool.submit(load, i) for i in indices[:ahead]]
    for k in range(len(indices)):
        result = futures[k].result()
        if k + ahead < len(indices):
            futures.append(pool.submit(load, indices[k + ahead]))
        futures[k] = None
        yield result


# -- info -----------------------------------------------------------------------------------------
def format_info(bag_dir) -> str:
    info = bag_info(bag_dir)
    cams = sorted({i for t in info.topics if (i := topics.camera_index(t.name)) is not None})
    frames = max((t.count for t in info.topics if t.name.endswith('/image_raw')
                  and not is_background_topic(t.name)), default=0)
    lines = [
        f'bag:       {info.path}',
        f'storage:   {info.storage}, {info.size_bytes / 1e6:.1f} MB',
        f'duration:  {info.duration_s:.3f} s '
        f'({info.start_ns / 1e9:.3f} .. {info.end_ns / 1e9:.3f})',
        f'messages:  {info.message_count}',
        f'cameras:   {len(cams)} ({", ".join(f"cam{c}" for c in cams)})',
        f'frames:    {frames}',
        'topics:',
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    for t in info.topics:
        lines.append(f'  {t.name:<{width}}  {t.msgtype:<28} {t.count:>6}')
    return '\n'.join(lines)


# -- play -----------------------------------------------------------------------------------------
#: :func:`_read_ahead` holds at most this many messages or bytes of one stamp
READ_AHEAD_MESSAGES = 64
READ_AHEAD_BYTES = 64 * 1024 * 1024


def _read_ahead(messages):
    """``(topic, msgtype, t_ns, data)`` as ``messages`` gives them, each stamp's messages read
    (decompressed) before the first of them is handed on, up to :data:`READ_AHEAD_MESSAGES` /
    :data:`READ_AHEAD_BYTES`. A paced player waits for the nodes' output before it sends a
    frame set: reading the set before that wait, not between its images, takes the
    decompression out of the frame's latency. Unpaced (live) the images keep their spacing: in
    one of five live runs that read ahead, the lagging best-effort fusion lost 9 images, which
    no run without it had shown (the cause not established, the risk not taken)."""
    group, size = [], 0
    for item in messages:
        if group and (item[2] != group[0][2] or len(group) >= READ_AHEAD_MESSAGES
                      or size >= READ_AHEAD_BYTES):
            yield from group
            group, size = [], 0
        group.append(item)
        size += len(item[3])
    yield from group


class Player:
    """Publishes a bag's messages on their topics, with ``/clock``, from an rclpy node.

    Publishers: camera_info latched (reliable, transient local); background frames latched too,
    with a history of every background frame of the topic, so that a node that starts after the
    player still learns its background from all of them; capture images best effort
    (``sensor_qos``) or, with ``reliable``, reliable keep-all (a slow subscriber slows the player
    down instead of losing frames); everything else reliable, depth 10.

    With ``pace_topic``, playback is as fast as the pipeline: after each capture frame set (the
    messages sharing the stamp of a ``/camN/image_raw`` message) it waits until a message with a
    header stamp at or after that stamp arrives on ``pace_topic`` (type ``pace_type``), or
    ``pace_timeout`` seconds pass. ``pace_window`` frames may be in flight at once (1: strictly
    one after the other; 2 lets the player read and send the next frame set while the pipeline
    works on the current one). :attr:`stats` counts ``frames``, ``paced`` and ``timed_out``.
    """

    def __init__(self, node, bag_dir, rate: float = 1.0, fast: bool = False,
                 reliable: bool = False, pace_topic: str | None = None,
                 pace_type: str = 'sensor_msgs/msg/JointState', pace_timeout: float = 10.0,
                 pace_window: int = 1, log=print, wait_ready: float = 0.0,
                 unplug: list[tuple[int, float, float]] = ()):
        if not fast and not rate > 0:
            raise ValueError(f'--rate must be > 0, got {rate}')
        if pace_window < 1:
            raise ValueError(f'--pace-window must be >= 1, got {pace_window}')
        self.node = node
        self.bag_dir = bag_dir
        self.info = bag_info(bag_dir)
        check_unplug(unplug, self.info)
        #: (camera index, from, to): seconds of playback (bag time since the first capture
        #: frame, counted on over --loop passes) during which that camera's frames are not sent
        self.unplug = [(cam, int(a * 1e9), int(b * 1e9)) for cam, a, b in unplug]
        self._first_capture_ns = first_capture_stamp(bag_dir, self.info)
        self.rate = rate
        self.fast = fast or bool(pace_topic)
        self.pace_topic = pace_topic
        self.pace_timeout = pace_timeout
        self.pace_window = pace_window
        self.wait_ready = wait_ready
        self.log = log
        self.published = 0
        self.stats = {'frames': 0, 'paced': 0, 'timed_out': 0, 'unplugged_images': 0}
        self._latest_output_ns = -1
        self._has_header: dict[str, bool] = {}
        images = lossless_qos() if reliable else sensor_qos()
        self.pubs = {}
        for t in self.info.topics:
            if t.msgtype == 'sensor_msgs/msg/CameraInfo':
                qos = latched_qos()
            elif is_background_topic(t.name):
                qos = latched_qos(max(1, t.count))
            elif t.msgtype == 'sensor_msgs/msg/Image':
                qos = images
            else:
                qos = reliable_qos()
            # relative: --ros-args -r __ns:=/lab1 plays the bag into that namespace; no event
            # handlers (the executor walks them all on every message it takes)
            self.pubs[t.name] = node.create_publisher(message_class(t.msgtype),
                                                      topics.relative(t.name), qos,
                                                      event_callbacks=publisher_events())
        self.clock_pub = node.create_publisher(Clock, topics.CLOCK_TOPIC, reliable_qos(),
                                               event_callbacks=publisher_events())
        if pace_topic:
            node.create_subscription(message_class(pace_type), pace_topic, self._on_output,
                                     reliable_qos(50),
                                     event_callbacks=subscription_events(node, pace_topic))
        self._fusion_state = None
        self._status_sub = None
        if wait_ready > 0:
            from diagnostic_msgs.msg import DiagnosticArray

            diag = topics.relative(topics.FUSION_DIAGNOSTICS_TOPIC)
            self._status_sub = node.create_subscription(
                DiagnosticArray, diag, self._on_fusion_status, reliable_qos(10),
                event_callbacks=subscription_events(node, diag))

    def _on_fusion_status(self, msg) -> None:
        for status in msg.status:
            for kv in status.values:
                if kv.key == 'state':
                    self._fusion_state = kv.value

    def wait_for_fusion(self) -> None:
        """Before the first capture frame: while a fusion node is there and not yet set up
        (it has the calibration and backgrounds sent so far, and builds its tables), wait for
        its ``ready`` status, up to ``wait_ready`` s, saying so every 2 s; frames sent before
        would be lost to it."""
        diag = topics.relative(topics.FUSION_DIAGNOSTICS_TOPIC)
        if not self.wait_ready > 0 or self.node.count_publishers(diag) == 0:
            self._drop_status_sub()
            return
        start = time.monotonic()
        next_report = start + 2.0
        while (self._fusion_state not in ('ready', 'running') and rclpy.ok()
               and time.monotonic() - start < self.wait_ready):
            rclpy.spin_once(self.node, timeout_sec=0.05)
            if time.monotonic() >= next_report:
                self.log(f'occ-replay: waiting for the fusion node to be ready (state '
                         f'{self._fusion_state or "unknown"}, {time.monotonic() - start:.0f} of '
                         f'{self.wait_ready:.0f} s; --wait-ready 0 plays on at once)')
                next_report += 2.0
        waited = time.monotonic() - start
        if self._fusion_state in ('ready', 'running'):
            if waited > 0.5:
                self.log(f'occ-replay: the fusion node is ready after {waited:.1f} s; playing '
                         'the capture frames')
        else:
            self.log(f'occ-replay: the fusion node is not ready after {waited:.0f} s; playing '
                     'anyway (it keeps the newest frames and counts the others)')
        self.stats['waited_ready_s'] = round(waited, 3)
        self._drop_status_sub()

    def _drop_status_sub(self) -> None:
        """The fusion's status is read only before the first capture frame; its subscription
        would cost a callback per frame after it."""
        if self._status_sub is not None:
            self.node.destroy_subscription(self._status_sub)
            self._status_sub = None

    def _on_output(self, msg) -> None:
        self._latest_output_ns = max(self._latest_output_ns, stamp_to_ns(msg.header.stamp))

    def frame_publishers(self) -> list:
        """The publishers of the frames: the capture images, or in a bag without images
        (occupancy clouds, the tracker's input) the clouds."""
        info = self.info
        return [self.pubs[t.name] for t in info.topics if t.msgtype == 'sensor_msgs/msg/Image'
                and not is_background_topic(t.name)] or [
            self.pubs[t.name] for t in info.topics if t.msgtype == 'sensor_msgs/msg/PointCloud2']

    def background_publishers(self) -> list:
        return [self.pubs[t.name] for t in self.info.topics if is_background_topic(t.name)]

    def wait_for_subscribers(self, timeout_s: float, progress_s: float = 2.0) -> bool:
        """Wait up to ``timeout_s`` for a subscriber on every frame topic, saying every
        ``progress_s`` how many have one; True when all have.

        Then, briefly (``BACKGROUND_MATCH_S``), for the background topics' subscribers, so that
        the background frames go out only once a fusion node listens (one that loads its models
        from ``background_file`` does not subscribe to them: the player goes on without), and,
        when pacing, for the pace topic's publisher (the pipeline's first answer is lost until
        our subscription has matched it).
        """
        start = time.monotonic()
        deadline = start + timeout_s
        frame_pubs = self.frame_publishers()
        next_report = start + progress_s

        def matched(pubs):
            return sum(p.get_subscription_count() > 0 for p in pubs)

        while time.monotonic() < deadline and matched(frame_pubs) < len(frame_pubs):
            if time.monotonic() >= next_report:
                self.log(f'occ-replay: waiting for subscribers: {matched(frame_pubs)} of '
                         f'{len(frame_pubs)} frame topics have one '
                         f'({time.monotonic() - start:.0f} of {timeout_s:.0f} s; '
                         '--wait-subscribers 0 plays at once)')
                next_report += progress_s
            time.sleep(0.05)
        missing = [p.topic_name for p in frame_pubs if p.get_subscription_count() == 0]
        if missing:
            self.log(f'occ-replay: no subscriber after {timeout_s:.0f} s on '
                     f'{", ".join(missing)}; playing anyway')
        else:
            bg_pubs = self.background_publishers()
            bg_deadline = min(deadline, time.monotonic() + BACKGROUND_MATCH_S)
            while time.monotonic() < bg_deadline and matched(bg_pubs) < len(bg_pubs):
                time.sleep(0.05)
        while self.pace_topic and time.monotonic() < deadline \
                and self.node.count_publishers(self.pace_topic) == 0:
            rclpy.spin_once(self.node, timeout_sec=0.05)
        # Matching is seen on our side first; give the other side a moment to match too.
        time.sleep(0.3)
        return not missing

    def _wait_for_output(self, frame_ns: int) -> None:
        self.stats['frames'] += 1
        deadline = time.monotonic() + self.pace_timeout
        while self._latest_output_ns < frame_ns and time.monotonic() < deadline and rclpy.ok():
            rclpy.spin_once(self.node, timeout_sec=0.01)
        if self._latest_output_ns >= frame_ns:
            self.stats['paced'] += 1
        else:
            self.stats['timed_out'] += 1
            self.log(f'occ-replay: no {self.pace_topic} for frame {frame_ns / 1e9:.3f} s after '
                     f'{self.pace_timeout} s; going on')

    def loop_shift_ns(self) -> int:
        """How far each pass of ``--loop`` moves the stamps: the bag's span plus one frame
        period, so that pass ``k + 1`` continues pass ``k`` in time (nodes drop a stamp that
        does not advance as late)."""
        info = self.info
        frames = max((t.count for t in info.topics if t.msgtype == 'sensor_msgs/msg/Image'
                      and not is_background_topic(t.name)), default=0)
        span = info.end_ns - info.start_ns
        period = span // max(1, frames - 1) if frames > 1 else 40_000_000
        return span + max(1, period)

    def play_once(self, shift_ns: int = 0) -> bool:
        """One pass through the bag, every stamp (header and ``/clock``) moved by ``shift_ns``;
        False when ROS shut down during it."""
        wall0 = time.monotonic()
        bag0 = None
        last_clock = None
        current_frame = None
        in_flight = deque()  # frame stamps sent whose output has not been waited for
        first_pass = not shift_ns
        messages = read_raw(self.bag_dir)
        if self.pace_topic:     # paced: the set is read while the player waits for the nodes
            messages = _read_ahead(messages)
        for topic, msgtype, t_ns, data in messages:
            if not rclpy.ok():
                return False
            # the first message of the first capture frame (its camera_info comes before its
            # images): nothing of that frame, /clock included, goes out before the wait
            if first_pass and (t_ns >= self._first_capture_ns if self._first_capture_ns
                               is not None else msgtype in FRAME_TYPES
                               and not is_background_topic(topic)):
                first_pass = False
                self.wait_for_fusion()
                wall0, bag0 = time.monotonic(), None   # the frames' timing starts here
            if shift_ns:
                t_ns += shift_ns
                if self._has_header.setdefault(msgtype, starts_with_header(msgtype)):
                    data = shift_header_stamp(data, shift_ns)
            if current_frame is not None and t_ns != current_frame:
                in_flight.append(current_frame)
                current_frame = None
                while len(in_flight) >= self.pace_window:
                    self._wait_for_output(in_flight.popleft())
            if bag0 is None:
                bag0 = t_ns
            if not self.fast:
                delay = wall0 + (t_ns - bag0) / 1e9 / self.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if t_ns != last_clock:
                self.clock_pub.publish(Clock(clock=ns_to_stamp(t_ns)))
                last_clock = t_ns
            if self.unplug and self._unplugged(topic, msgtype, t_ns):
                self.stats['unplugged_images'] += 1
                continue
            self.pubs[topic].publish(data)
            self.published += 1
            if self.pace_topic and topic.endswith('/image_raw') and not is_background_topic(topic):
                current_frame = t_ns
        if current_frame is not None:
            in_flight.append(current_frame)
        while in_flight:
            self._wait_for_output(in_flight.popleft())
        return True

    def _unplugged(self, topic: str, msgtype: str, t_ns: int) -> bool:
        """Whether this message is a capture frame of a camera unplugged at ``t_ns``
        (``--unplug``): its images (raw, compressed, silhouettes); never its camera_info or
        background frames, which a driver sent before."""
        if msgtype not in FRAME_TYPES or is_background_topic(topic):
            return False
        cam = topics.camera_index(topic)
        elapsed = t_ns - self._first_capture_ns    # a capture frame: the bag has one
        return any(cam == c and a <= elapsed < b for c, a, b in self.unplug)

    def flush(self, timeout_s: float = 10.0) -> None:
        """Reliable samples still in flight are lost if the writer goes away: wait until every
        subscriber acknowledged them (bounded), then give best-effort ones a moment too."""
        for pub in self.pubs.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(Duration(seconds=timeout_s))
        time.sleep(0.2)


def play(bag_dir, rate: float = 1.0, fast: bool = False, loop: bool = False,
         wait_subscribers: float = WAIT_SUBSCRIBERS_S, reliable: bool = False, args=None,
         pace_topic: str | None = None, pace_type: str = 'sensor_msgs/msg/JointState',
         pace_timeout: float = 10.0, pace_window: int = 1, stats: dict | None = None,
         log=print, wait_ready: float = 0.0, unplug=()) -> int:
    """Publish a bag onto ROS topics (a :class:`Player` in a node of its own); returns the
    number of messages published. ``stats`` (a dict) receives the player's pacing counts."""
    if not fast and not rate > 0:
        raise ValueError(f'--rate must be > 0, got {rate}')
    if pace_window < 1:
        raise ValueError(f'--pace-window must be >= 1, got {pace_window}')
    info = bag_info(bag_dir)    # a missing or malformed bag is an error before ROS starts
    check_unplug(unplug, info)
    rclpy.init(args=args)
    node = rclpy.create_node('occ_replay')
    player = None
    try:
        player = Player(node, bag_dir, rate=rate, fast=fast, reliable=reliable,
                        pace_topic=pace_topic, pace_type=pace_type, pace_timeout=pace_timeout,
                        pace_window=pace_window, log=log, wait_ready=wait_ready,
                        unplug=unplug)
        if wait_subscribers > 0:
            player.wait_for_subscribers(wait_subscribers)
        passes = 0
        while player.play_once(passes * player.loop_shift_ns()) and loop:
            passes += 1
        if rclpy.ok():
            player.flush()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if stats is not None and player is not None:
            stats.update(player.stats)
        node.destroy_node()
        rclpy.try_shutdown()
    return player.published if player is not None else 0


def first_capture_stamp(bag_dir, info) -> int | None:
    """The log time of the bag's first capture image (of any camera; backgrounds aside), or
    None in a bag without one. Reads the first message of the image topics only."""
    names = [t.name for t in info.topics
             if t.msgtype in FRAME_TYPES and not is_background_topic(t.name)]
    if not names:
        return None
    messages = read_raw(bag_dir, names)
    try:
        for _topic, _type, t_ns, _data in messages:
            return t_ns          # in log-time order: the first of them all
    finally:
        messages.close()
    return None


def check_unplug(unplug, info) -> None:
    """ValueError naming a camera of ``--unplug`` that the bag does not have."""
    cams = {topics.camera_index(t.name) for t in info.topics} - {None}
    for cam, _start, _end in unplug:
        if cam not in cams:
            raise ValueError(f'--unplug: the bag has no camera {topics.camera_name(cam)} (it '
                             f'has {", ".join(topics.camera_name(c) for c in sorted(cams))})')


# -- command line ---------------------------------------------------------------------------------
def parse_unplug(item: str) -> tuple[int, float, float]:
    """``--unplug CAM:FROM:TO`` (``cam3:10:15`` or ``3:10:15``; seconds) -> ``(3, 10.0, 15.0)``;
    ValueError saying what is wrong."""
    parts = item.split(':')
    if len(parts) != 3:
        raise ValueError(f'--unplug {item!r}: expected CAM:FROM:TO (e.g. cam3:10:15, seconds)')
    cam, start, end = parts
    index = topics.camera_index(f'/{cam}/x') if cam.startswith('cam') else (
        int(cam) if cam.isdigit() else None)
    if index is None:
        raise ValueError(f'--unplug {item!r}: camera {cam!r} is not camN or N')
    try:
        a, b = float(start), float(end)
    except ValueError:
        raise ValueError(f'--unplug {item!r}: FROM and TO must be seconds') from None
    if not (0.0 <= a < b) or not math.isfinite(b):
        raise ValueError(f'--unplug {item!r}: need 0 <= FROM < TO (finite seconds)')
    return index, a, b


def _pairs(items, flag: str, cast=str) -> dict | None:
    """``['cam0=a.mp4', ...]`` -> ``{'cam0': 'a.mp4'}``; ValueError naming the flag."""
    if not items:
        return None
    out = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep or not key or not value:
            raise ValueError(f'{flag} {item!r}: expected CAM=VALUE')
        if key in out:
            raise ValueError(f'{flag}: camera {key} given twice')
        try:
            out[key] = cast(value)
        except ValueError:
            raise ValueError(f'{flag} {item!r}: {value!r} is not valid') from None
    return out


def video_options(args) -> VideoOptions:
    return VideoOptions(
        videos=_pairs(args.video, '--video', Path),
        backgrounds=_pairs(args.background_video, '--background-video', Path),
        rig=args.rig, offsets=_pairs(args.offset, '--offset', int),
        frames=FrameRange.parse(args.frames) if args.frames else None, stride=args.stride,
        background_frames=FrameRange.parse(args.background_frames, '--background-frames')
        if args.background_frames else None, background_count=args.background_count)


def _convert_paths(args) -> tuple[Path | None, Path]:
    if args.video and args.seq_dir is not None:
        raise ValueError('with --video give only BAG_DIR (the videos name the input)')
    if not args.video and args.seq_dir is None:
        raise ValueError('convert needs SEQ_DIR BAG_DIR (or BAG_DIR with --video CAM=PATH ...)')
    return args.seq_dir, args.bag_dir


def rig_import_description() -> str:
    from occ_tools import rigimport

    doc = rigimport.__doc__
    return ("Write the project's rig file (metres, z up, floor at z = 0) from calibration "
            'files, and print what was converted.\n\n' + doc[doc.index('Formats'):].strip())


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='occ-replay', description='Convert multi-camera sequences to MCAP bags and play them.')
    sub = parser.add_subparsers(dest='command', required=True)
    c = sub.add_parser(
        'convert', help='image sequence or per-camera videos -> rosbag2 (MCAP)',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="""Convert a multi-camera recording into a bag (a rosbag2 directory, one MCAP
file).

Input, one of:
  SEQ_DIR BAG_DIR        an image sequence (occ-synth, INRIA 4D Repository, GrImage flat
                         layout), or a video recording in the uu-seated layout: SEQ_DIR/camN/
                         video.<ext> (avi, mp4, mkv: anything OpenCV reads), optional
                         camN/background.<ext>, camN/config.xml (any calibration rig-import
                         reads) unless --rig is given; cameras become cam0.. in camN order
  BAG_DIR --rig RIG.yaml --video cam0=PATH --video cam1=PATH ...
                         one video per camera of the rig file (optional --background-video
                         cam0=PATH ... for the empty scene)

Videos are synchronised by frame index: sync frame i is frame i + offset of each camera.
Backgrounds: background videos; else --background-frames START:END (capture frames of the
empty scene); else ESTIMATED (per-pixel median over the capture, with a warning: a person who
sits still becomes background).""",
        epilog="""examples:
  occ-replay convert ../shared/data/uu-seated bags/uu_seated
  occ-replay convert bags/take1 --rig rig.yaml --video cam0=a.mp4 --video cam1=b.mp4 \\
      --offset cam1=3 --frames 100:600 --stride 2 --background-frames 0:50""")
    c.add_argument('seq_dir', type=Path, nargs='?', default=None,
                   help='the recording (left out with --video)')
    c.add_argument('bag_dir', type=Path, help='the bag directory to write')
    c.add_argument('--force', action='store_true', help='overwrite an existing bag')
    c.add_argument('--compression', choices=COMPRESSIONS, default='none',
                   help="MCAP chunk compression: none (default, as ros2 bag record's: played "
                        'back at the cost of a copy, leaving the CPU to the nodes on the same '
                        'machine), lz4 (0.8 of the size, about twice the CPU to play) or zstd '
                        '(half the size: to keep or send a recording; three times the CPU)')
    c.add_argument('--silhouettes', choices=('auto', 'yes', 'no'), default='auto',
                   help='write /camN/silhouette (auto: when the sequence has no background)')
    c.add_argument('--fps', type=float, default=None,
                   help="frame rate when the sequence does not say (default: the video's, "
                        'divided by --stride; else 25)')
    c.add_argument('--quiet', action='store_true',
                   help='no progress lines, no notes on the input (warnings still)')
    v = c.add_argument_group('video input')
    v.add_argument('--video', action='append', default=[], metavar='CAM=PATH',
                   help='the video of rig camera CAM (repeat for every camera)')
    v.add_argument('--background-video', action='append', default=[], metavar='CAM=PATH',
                   help='a video of the empty scene for rig camera CAM (repeat)')
    v.add_argument('--rig', type=Path, default=None, metavar='RIG.yaml',
                   help='the rig file (occ-replay rig-import); for a camN/ directory it '
                        'replaces camN/config.xml')
    v.add_argument('--offset', action='append', default=[], metavar='CAM=N',
                   help='frame N of camera CAM (bag name cam0..) is sync frame 0 (repeat)')
    v.add_argument('--frames', default=None, metavar='START:END',
                   help='sync frames to convert, END excluded (default: all the cameras share)')
    v.add_argument('--stride', type=int, default=1, metavar='N', help='keep every Nth frame')
    v.add_argument('--background-frames', default=None, metavar='START:END',
                   help='capture frames (sync index) that show the empty scene')
    v.add_argument('--background-count', type=int, default=DEFAULT_BACKGROUND_COUNT,
                   metavar='N', help='background frames per camera, spread evenly over the '
                                     f'source (default {DEFAULT_BACKGROUND_COUNT}, the fusion '
                                     "node's background_frames)")
    r = sub.add_parser('rig-import', help='calibration files of other tools -> rig file',
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description=rig_import_description())
    r.add_argument('calibs', nargs='+', type=Path, metavar='CALIB',
                   help='calibration files (or a directory of camN/config.xml)')
    r.add_argument('out', type=Path, metavar='OUT_RIG.yaml', help='the rig file to write')
    r.add_argument('--format', choices=FORMATS, default='auto',
                   help='format of every CALIB (default: detected per file)')
    r.add_argument('--units', choices=('auto', 'm', 'cm', 'mm'), default='auto',
                   help='length unit of formats that do not define one (default: guessed)')
    r.add_argument('--up', choices=('auto', *UP_ROTATIONS), default='auto',
                   help='the calibration axis pointing up (default: from the cameras)')
    r.add_argument('--floor-height', type=float, default=0.0, metavar='M',
                   help='height of the floor (m, along up) in the calibration; moved to z = 0')
    r.add_argument('--image-size', default=None, metavar='WxH',
                   help='image size for files that do not hold one')
    r.add_argument('--force', action='store_true', help='overwrite OUT_RIG.yaml')
    ri = sub.add_parser('rig-info', help='camera positions, viewing directions, convergence')
    ri.add_argument('rig', type=Path, metavar='RIG.yaml')
    ri.add_argument('--json', action='store_true', help='print JSON')
    i = sub.add_parser('info', help='topics, types, counts, duration, cameras')
    i.add_argument('bag_dir', type=Path, metavar='BAG',
                   help="a bag directory or one .mcap file (e.g. occ-mocap run's output.mcap)")
    r = sub.add_parser('recover', help='salvage the complete chunks of a truncated bag')
    r.add_argument('bag_dir', type=Path, metavar='BAG', help='a bag directory or one .mcap file')
    r.add_argument('out_dir', type=Path, nargs='?', default=None,
                   help='the recovered bag (default: BAG.recovered)')
    r.add_argument('--force', action='store_true', help='overwrite an existing OUT_DIR')
    p = sub.add_parser('play', help='publish a bag on ROS topics with /clock')
    p.add_argument('bag_dir', type=Path)
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    p.add_argument('--fast', action='store_true', help='as fast as possible')
    p.add_argument('--loop', action='store_true',
                   help='play the bag again and again, each pass stamped after the last (the '
                        "stamps move by the bag's span plus one frame period)")
    p.add_argument('--wait-subscribers', type=float, default=WAIT_SUBSCRIBERS_S, metavar='S',
                   help='wait up to S seconds (default %(default)s) for a subscriber on every '
                        'image topic (on every PointCloud2 topic in a bag without images), '
                        'so that nodes started at the same time miss nothing; 0 plays at once')
    p.add_argument('--wait-ready', type=float, default=WAIT_READY_S, metavar='S',
                   help='before the first capture frame, wait up to S seconds (default '
                        '%(default)s) for a fusion node that is setting up (it has the '
                        'calibration and backgrounds, and builds its tables) to say it is '
                        'ready, so that no frame is lost to its start; 0 plays on at once')
    p.add_argument('--reliable', action='store_true',
                   help='reliable QoS for images (offline pipelines that must not drop)')
    p.add_argument('--unplug', action='append', default=[], metavar='CAM:FROM:TO',
                   help='do not send the frames of camera CAM (camN or N) from FROM to TO '
                        'seconds of playback (bag time since the first capture frame, counted '
                        'on over --loop passes), as if it were unplugged; repeatable')
    p.add_argument('--pace-topic', default=None, metavar='TOPIC',
                   help='after each frame, wait for a message stamped with it on TOPIC')
    p.add_argument('--pace-type', default='sensor_msgs/msg/JointState',
                   help='message type of --pace-topic (default sensor_msgs/msg/JointState)')
    p.add_argument('--pace-timeout', type=float, default=10.0, metavar='S',
                   help='seconds to wait for the pace topic per frame (default 10)')
    p.add_argument('--pace-window', type=int, default=1, metavar='N',
                   help='frames in flight at once with --pace-topic (default 1)')
    return parser


def main(argv=None) -> int:
    argv = sys.argv if argv is None else ['occ-replay', *argv]
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    try:
        if args.command == 'convert':
            seq_dir, bag_dir = _convert_paths(args)
            s = convert(seq_dir, bag_dir, force=args.force, silhouettes=args.silhouettes,
                        fps=args.fps, quiet=args.quiet, video=video_options(args),
                        compression=args.compression)
            print(f'wrote {bag_dir}: {s["frames"]} frames + {s["background_frames"]} '
                  f'background x {s["cameras"]} cameras, {s["bytes"] / 1e6:.1f} MB '
                  f'({s["bytes_per_frame"] / 1e6:.2f} MB per frame set) in {s["seconds"]:.1f} s '
                  f'({s["frames_per_second"]:.1f} frame sets/s)')
        elif args.command == 'rig-import':
            calibs, out = args.calibs, args.out
            result = import_rig(calibs, out, fmt=args.format, units=args.units, up=args.up,
                                floor_height=args.floor_height,
                                image_size=parse_size(args.image_size) if args.image_size
                                else None, force=args.force)
            for note in result.notes:
                print(note)
            print(f'wrote {out}: {len(result.cameras)} cameras (check with occ-replay rig-info '
                  f'{out})')
        elif args.command == 'rig-info':
            report = rig_report(load_rig_any(args.rig))
            print(json.dumps(report, indent=2) if args.json
                  else format_rig_report(report, args.rig))
        elif args.command == 'info':
            print(format_info(args.bag_dir))
        elif args.command == 'recover':
            out = args.out_dir or args.bag_dir.with_name(args.bag_dir.name + '.recovered')
            r = recover(args.bag_dir, out, overwrite=args.force)
            print(f'recovered {r["messages"]} messages ({len(r["topics"])} topics) from '
                  f'{r["source"]} into {out}'
                  + (f'; reading stopped at: {r["error"]}' if r['error'] else
                     '; the file read to its end'))
        elif args.command == 'play':
            stats = {}
            n = play(args.bag_dir, rate=args.rate, fast=args.fast, loop=args.loop,
                     wait_subscribers=args.wait_subscribers, reliable=args.reliable, args=argv,
                     pace_topic=args.pace_topic, pace_type=args.pace_type,
                     pace_timeout=args.pace_timeout, pace_window=args.pace_window,
                     stats=stats, wait_ready=args.wait_ready,
                     unplug=[parse_unplug(u) for u in args.unplug])
            print(f'published {n} messages from {args.bag_dir}'
                  + (f'; {stats.get("unplugged_images", 0)} images of unplugged cameras held '
                     'back' if args.unplug else ''))
            if args.pace_topic:
                print(json.dumps({'published': n, **stats}))
    except BrokenPipeError:
        # the reader of our output went away (occ-replay info | head): no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except BagExistsError as exc:
        print(f'occ-replay: {exc}', file=sys.stderr)
        return 1
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f'occ-replay: {exc}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
