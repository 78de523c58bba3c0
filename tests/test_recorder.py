"""The offline recorder reads stamps and cloud sizes from the raw CDR of the clouds and
markers (no deserialisation on its hot path): the same values as the deserialised messages."""

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message
from visualization_msgs.msg import Marker, MarkerArray

from occ_msgs_py import topics
from occ_msgs_py.conversions import array_to_pointcloud2, stamp_to_ns
from occ_tools.pipeline.recorder import OutputRecorder, _raw_stamp_and_points


class _Node:
    def create_subscription(self, *args, **kwargs):
        return None


@pytest.mark.parametrize('frame_id', ['', 'w', 'wo', 'wor', 'world', 'a_longer_frame'])
@pytest.mark.parametrize('points', [0, 1, 37])
def test_cloud_stamp_and_size_read_in_place(frame_id, points):
    msg = array_to_pointcloud2(np.zeros((points, 3)), stamp=12_345_678_901, frame_id=frame_id)
    assert _raw_stamp_and_points('sensor_msgs/msg/PointCloud2', serialize_message(msg),
                                 0) == (12_345_678_901, points)


def test_marker_array_stamp_is_its_first_markers_else_the_clock():
    markers = MarkerArray(markers=[Marker(), Marker()])
    markers.markers[0].header.stamp = Time(sec=3, nanosec=5)
    markers.markers[1].header.stamp = Time(sec=9, nanosec=0)
    kind = 'visualization_msgs/msg/MarkerArray'
    assert _raw_stamp_and_points(kind, serialize_message(markers), 77) == (3_000_000_005, 0)
    assert _raw_stamp_and_points(kind, serialize_message(MarkerArray()), 77) == (77, 0)


def test_recorder_counts_points_under_the_clouds_stamp():
    rec = OutputRecorder(_Node(), None)
    msg = array_to_pointcloud2(np.zeros((5, 3)), stamp=2_000_000_000)
    rec._on_raw(topics.OCCUPANCY_POINTS_TOPIC, serialize_message(msg), {})
    assert rec.points_count == {stamp_to_ns(msg.header.stamp): 5}
    assert rec.received == {topics.OCCUPANCY_POINTS_TOPIC: 1}
