"""Recording the pipeline's outputs: the in-process recorder node.

The file is an :class:`occ_tools.bagio.McapWriter` (``ros2msg`` schemas, ``cdr`` channels, zstd
chunks, renamed into place when complete), so ``output.mcap`` opens in Foxglove, ``ros2 bag``
(as a single-file bag) and the ``mcap`` library, and a crashed run never leaves a file under
the final name.

:class:`OutputRecorder` subscribes *raw* (no deserialisation on the hot path) to every output
topic and to ``/clock``, writes each message to the MCAP file and keeps what the offline run's
summary needs, keyed by the frame stamp:

Wall times are DDS *source timestamps*: the publisher's system clock when it published the
message (rclpy's ``MessageInfo``), so they do not depend on when this process's executor got
round to the callback. All processes run on one machine, one clock.

- ``log_time`` of a recorded message is its header stamp (the capture stamp of the frame it
  belongs to; for a MarkerArray, its first marker's, else the frame being played), so
  ``output.mcap`` lines up with the input bag in Foxglove; ``publish_time`` is its source
  timestamp (wall ns since the epoch).
- ``clock_wall_ns[stamp]``: when the player published its ``/clock`` tick for ``stamp``, just
  before the first message of the frame: when the frame entered the pipeline.
- ``joint_wall_ns[stamp]``: when the tracker published that frame's ``/joint_states`` (its last
  output of a frame); ``joint_has_pose[stamp]``: whether it carried a pose.
- ``keypoints[stamp]``: (15, 3) m from ``/skeleton/keypoints`` (NaN rows when absent);
  ``tracker_diag[stamp]`` / ``fusion_diag[stamp]``: the diagnostics key-value pairs.
"""

from __future__ import annotations

import struct
import time

import yaml

from blob_tracker.joint_state import joint_state_to_pose
from blob_tracker.messages import keypoints_from_message
from occ_msgs_py import topics
from occ_msgs_py.conversions import stamp_to_ns
from occ_msgs_py.node_util import latched_qos, reliable_qos, sensor_qos, subscription_events
from occ_tools.bagio import McapWriter, cdr_byte_order, header_stamp_ns, message_class
from occ_tools.pipeline.tf import TF_TOPIC, TF_TYPE, skeleton_transforms, tf_message_cdr
from skeleton_ik.model import model_from_dict

#: Every output topic of the pipeline and its type. ``/occupancy/grid`` (the full grid, megabytes
#: a frame) is left out unless asked for.
OUTPUT_TOPICS = {
    topics.OCCUPANCY_POINTS_TOPIC: 'sensor_msgs/msg/PointCloud2',
    topics.FUSION_DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
    topics.JOINT_STATES_TOPIC: 'sensor_msgs/msg/JointState',
    topics.SKELETON_MARKERS_TOPIC: 'visualization_msgs/msg/MarkerArray',
    topics.KEYPOINTS_TOPIC: 'sensor_msgs/msg/PointCloud2',
    topics.TRACKER_DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
}
GRID_TOPICS = {topics.OCCUPANCY_GRID_TOPIC: 'sensor_msgs/msg/PointCloud2'}
#: Recorded without deserialising (:func:`_raw_stamp_and_points`): only their stamps are needed.
RAW_TOPICS = {topics.OCCUPANCY_POINTS_TOPIC: 'sensor_msgs/msg/PointCloud2',
              topics.OCCUPANCY_GRID_TOPIC: 'sensor_msgs/msg/PointCloud2',
              topics.SKELETON_MARKERS_TOPIC: 'visualization_msgs/msg/MarkerArray'}
#: Latched topics (transient local): recorded with a matching QoS so late joining works.
LATCHED_TOPICS = {topics.SKELETON_MODEL_TOPIC: 'std_msgs/msg/String',
                  topics.ROBOT_DESCRIPTION_TOPIC: 'std_msgs/msg/String',
                  topics.OCCUPANCY_GRID_INFO_TOPIC: 'nav_msgs/msg/MapMetaData'}


def _source_ns(info) -> int:
    """The DDS source timestamp of a received message (ns), else the time now."""
    t = info.get('source_timestamp') if isinstance(info, dict) else None
    return int(t) if t else time.time_ns()


class OutputRecorder:
    """Records the pipeline's outputs from inside a ROS context (see the module docstring).

    Parameters
    ----------
    node : rclpy.node.Node
        The node to subscribe with (its context must be initialised).
    mcap : occ_tools.bagio.McapWriter or None
        Where to write; None records only the summary data.
    topics_to_record : dict, optional
        ``{topic: msgtype}``; default :data:`OUTPUT_TOPICS`.
    listen_only : sequence of str
        sensor_msgs/Image topics to subscribe to (best effort, raw) without recording, so that a
        player waiting for subscribers on every image topic starts; dropped with the first
        cloud (:meth:`stop_listening`).
    """

    def __init__(self, node, mcap: McapWriter | None, topics_to_record=None, listen_only=()):
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Image

        self.node = node
        self.mcap = mcap
        self.topics = dict(OUTPUT_TOPICS if topics_to_record is None else topics_to_record)
        self.clock_wall_ns: dict[int, int] = {}
        self.joint_wall_ns: dict[int, int] = {}
        self.joint_has_pose: dict[int, bool] = {}
        self.joint_states: dict[int, tuple[list[str], list[float]]] = {}
        self.model_yaml: str | None = None
        self.keypoints: dict = {}
        self.tracker_diag: dict[int, dict] = {}
        self.fusion_diag: dict[int, dict] = {}
        self.points_count: dict[int, int] = {}
        self.latest_clock_ns = 0
        self.first_wall_ns = None
        self.last_wall_ns = None
        self.received: dict[str, int] = {}
        self._model = None
        if mcap is not None:
            mcap.add_topic(TF_TOPIC, TF_TYPE)
        reliable = reliable_qos(100)
        latched = latched_qos()
        self._classes = {}
        for topic, msgtype in {**self.topics, **LATCHED_TOPICS}.items():
            try:
                cls = message_class(msgtype)
            except ValueError:
                continue        # e.g. nav_msgs missing: that optional topic is not recorded
            self._classes[topic] = cls
            if mcap is not None:
                mcap.add_topic(topic, msgtype)
            qos = latched if topic in LATCHED_TOPICS else reliable
            # one QoS warning each, no other event handlers (node_util.publisher_events)
            node.create_subscription(cls, topic,
                                     lambda data, info, t=topic: self._on_raw(t, data, info),
                                     qos, raw=True,
                                     event_callbacks=subscription_events(node, topic))
        # the background topics' listeners go once the capture frames come (stop_listening)
        self._listeners = [node.create_subscription(Image, topic, lambda _data: None,
                                                    sensor_qos(1), raw=True,
                                                    event_callbacks=subscription_events())
                           for topic in listen_only]
        node.create_subscription(Clock, topics.CLOCK_TOPIC, self._on_clock, reliable_qos(1000),
                                 event_callbacks=subscription_events(node, topics.CLOCK_TOPIC))

    # -- callbacks ----------------------------------------------------------------------------
    def _on_clock(self, msg, info) -> None:
        t = stamp_to_ns(msg.clock)
        self.clock_wall_ns.setdefault(t, _source_ns(info))
        self.latest_clock_ns = max(self.latest_clock_ns, t)

    def stop_listening(self) -> None:
        """Drop the ``listen_only`` subscriptions (called with the first cloud: the player
        sends the background frames before any capture frame). Every subscription costs the
        executor work on every message it takes."""
        for sub in self._listeners:
            self.node.destroy_subscription(sub)
        self._listeners = []

    def _on_raw(self, topic: str, data: bytes, info) -> None:
        from rclpy.serialization import deserialize_message

        wall = _source_ns(info)
        self.received[topic] = self.received.get(topic, 0) + 1
        if topic in RAW_TOPICS:       # only the stamp (and a cloud's size) is needed: no copy
            stamp, points = _raw_stamp_and_points(RAW_TOPICS[topic], data, self.latest_clock_ns)
            if topic == topics.OCCUPANCY_POINTS_TOPIC:
                self.points_count[stamp] = points
                self.stop_listening()
            if self.mcap is not None:
                self.mcap.write_raw(topic, data, stamp, wall)
            return
        msg = deserialize_message(data, self._classes[topic])
        stamp = self._message_stamp(topic, msg)
        if topic == topics.JOINT_STATES_TOPIC:
            self.joint_wall_ns.setdefault(stamp, wall)
            self.joint_has_pose[stamp] = len(msg.position) > 0
            self.joint_states[stamp] = (list(msg.name), list(msg.position))
            self.first_wall_ns = self.first_wall_ns or wall
            self.last_wall_ns = wall
            if self.mcap is not None and msg.position:
                self._write_tf(list(msg.name), list(msg.position), stamp, wall)
        elif topic == topics.SKELETON_MODEL_TOPIC:
            self.model_yaml = msg.data
            self._model = None
        elif topic == topics.KEYPOINTS_TOPIC:
            self.keypoints[stamp] = keypoints_from_message(msg)
        elif topic == topics.TRACKER_DIAGNOSTICS_TOPIC:
            self.tracker_diag[stamp] = _diag_values(msg)
        elif topic == topics.FUSION_DIAGNOSTICS_TOPIC:
            self.fusion_diag[stamp] = _diag_values(msg)
        if self.mcap is not None:
            self.mcap.write_raw(topic, data, stamp, wall)

    def _write_tf(self, names, positions, stamp: int, wall: int) -> None:
        """``/tf``: the links of the subject's URDF at this frame (see :mod:`.tf`)."""
        if self.model_yaml is None:
            return
        if self._model is None:
            self._model = model_from_dict(yaml.safe_load(self.model_yaml),
                                          source=topics.SKELETON_MODEL_TOPIC)
        pose = joint_state_to_pose(names, positions, self._model)
        self.mcap.write_raw(TF_TOPIC, tf_message_cdr(skeleton_transforms(self._model, pose),
                                                     stamp), stamp, wall)

    def _message_stamp(self, topic: str, msg) -> int:
        header = getattr(msg, 'header', None)
        if header is not None:
            return stamp_to_ns(header.stamp)
        markers = getattr(msg, 'markers', None)
        if markers:
            return stamp_to_ns(markers[0].header.stamp)
        return self.latest_clock_ns


def _raw_stamp_and_points(msgtype: str, data, clock_ns: int) -> tuple[int, int]:
    """``(stamp ns, points)`` from the CDR bytes of a PointCloud2 (its header stamp, ``height *
    width``) or a MarkerArray (its first marker's stamp, else ``clock_ns``; points 0), read in
    place: deserialising a frame's markers and cloud into rclpy objects only to read a stamp
    cost the recorder about 1.5 ms a frame (the markers 1.3 ms)."""
    order = cdr_byte_order(data, 8)
    if msgtype == 'visualization_msgs/msg/MarkerArray':
        (count,) = struct.unpack_from(order + 'I', data, 4)
        return (header_stamp_ns(data, offset=4) if count else clock_ns), 0
    stamp = header_stamp_ns(data)
    (name_len,) = struct.unpack_from(order + 'I', data, 12)   # header.frame_id, NUL included
    at = 16 + name_len
    at += -(at - 4) % 4
    height, width = struct.unpack_from(order + 'II', data, at)
    return stamp, int(height) * int(width)


def _diag_values(msg) -> dict:
    """All key-value pairs of a DiagnosticArray, ``status name/key`` when several statuses."""
    out = {}
    for status in msg.status:
        for kv in status.values:
            key = kv.key if len(msg.status) == 1 else f'{status.name}/{kv.key}'
            out[key] = kv.value
        out.setdefault('_message', status.message)
    return out
