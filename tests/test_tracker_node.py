"""The tracker node: message building (pure), parameters and the params file, and the node end
to end in another process on a short bag of occupancy clouds."""

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from blob_tracker.blobs import Blob
from blob_tracker.messages import (
    cloud_to_points,
    diagnostics_message,
    diagnostics_values,
    ellipsoid_axes,
    joint_state_message,
    keypoints_from_message,
    keypoints_message,
    markers_cdr,
    markers_message,
)
from blob_tracker.params import (
    NODE_NAME,
    TrackerNodeConfig,
    all_parameters,
    flatten_section,
    tracker_param_meta,
)
from blob_tracker.tracker import TrackerParams, TrackResult
from occ_msgs_py import conversions as conv
from occ_msgs_py import topics

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
K = len(topics.KEYPOINT_NAMES)


@contextlib.contextmanager
def tracker_node(ros_domain_id, **params):
    """A BlobTrackerNode in a context of its own (``params`` as parameter overrides), shut
    down on leaving."""
    import rclpy
    from rclpy.parameter import Parameter

    from blob_tracker.node import BlobTrackerNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = None
    try:
        node = BlobTrackerNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def _rotation(seed):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=seed).as_matrix()


def _result(reinitialised=False, with_pose=True, seed=0):
    """A TrackResult of the default model in a random pose, with three blobs."""
    from skeleton_ik.fk import forward_kinematics
    from skeleton_ik.model import load_model
    from skeleton_ik.pose import Pose

    rng = np.random.default_rng(seed)
    model = load_model()
    if not with_pose:
        return model, TrackResult(stamp_ns=5, state='lost', fit_quality=0.2,
                                  reinitialised=reinitialised, timings_ms={'total': 1.0})
    angles = model.clamp(rng.uniform(-0.4, 0.4, model.num_joints))
    pose = Pose.for_model(model, angles, root_translation=[0.3, -0.2, 0.95],
                          root_rotation=_rotation(seed))
    fk = forward_kinematics(model, pose)
    segs = fk.bone_segments()
    blobs = [Blob(name=f'part{i}', mean=rng.normal(size=3),
                  cov=_rotation(seed + i) @ np.diag(rng.uniform(0.01, 0.2, 3) ** 2)
                  @ _rotation(seed + i).T, weight=0.3) for i in range(3)]
    return model, TrackResult(
        stamp_ns=5, state='tracking', pose=pose, keypoints=fk.keypoints(),
        joint_positions=fk.joint_positions, bones=list(zip(segs.start, segs.end, strict=True)),
        blobs=blobs, fit_quality=0.93, reinitialised=reinitialised,
        timings_ms={'em': 1.5, 'ik': 2.25, 'total': 4.0})


# -- pure message building --------------------------------------------------------------------
def test_ellipsoid_axes_rebuild_the_covariance():
    rng = np.random.default_rng(3)
    for seed in range(20):
        R = _rotation(seed)
        s = rng.uniform(0.01, 0.3, 3)
        cov = R @ np.diag(s ** 2) @ R.T
        scale, q = ellipsoid_axes(cov, sigma=2.0)
        from scipy.spatial.transform import Rotation

        Rq = Rotation.from_quat(q).as_matrix()
        np.testing.assert_allclose(np.linalg.det(Rq), 1.0, atol=1e-9)
        # the marker's local axes carry (scale / 2 sigma)^2 as variances: the same covariance
        rebuilt = Rq @ np.diag((scale / 4.0) ** 2) @ Rq.T
        np.testing.assert_allclose(rebuilt, cov, atol=1e-12)
        np.testing.assert_allclose(np.sort(scale), np.sort(4.0 * s), rtol=1e-9)
    with pytest.raises(ValueError, match='covariance'):
        ellipsoid_axes(np.eye(2))


def test_keypoints_cloud_round_trip():
    rng = np.random.default_rng(1)
    kp = rng.normal(size=(K, 3))
    msg = keypoints_message(kp, 1_500_000_000, 'world')
    assert [f.name for f in msg.fields] == ['x', 'y', 'z', 'keypoint']
    assert msg.width == K and msg.header.frame_id == 'world'
    assert conv.stamp_to_ns(msg.header.stamp) == 1_500_000_000
    # float32 transport: 1e-7 relative
    np.testing.assert_allclose(keypoints_from_message(msg), kp, rtol=1e-6, atol=1e-7)
    empty = keypoints_message(None, 7, 'world')
    assert empty.width == 0 and np.all(np.isnan(keypoints_from_message(empty)))
    with pytest.raises(ValueError, match='keypoints must have shape'):
        keypoints_message(kp[:3], 7, 'world')


def test_cloud_to_points_weights_and_errors():
    rng = np.random.default_rng(2)
    xyz = rng.uniform(-1, 1, size=(50, 3))
    p = rng.uniform(0, 1, size=50).astype(np.float32)
    pts, w = cloud_to_points(conv.array_to_pointcloud2(xyz, probability=p))
    np.testing.assert_allclose(pts, xyz, atol=1e-6)            # float32 positions
    np.testing.assert_array_equal(w, p.astype(np.float64))
    pts, w = cloud_to_points(conv.array_to_pointcloud2(xyz, probability=p), 0.5)
    assert w.size == int(np.sum(p >= 0.5)) and np.all(w >= 0.5)
    _, w = cloud_to_points(conv.array_to_pointcloud2(xyz))
    np.testing.assert_array_equal(w, np.ones(50))
    with pytest.raises(ValueError, match='probability'):
        cloud_to_points(conv.array_to_pointcloud2(xyz, probability=p + 1.5))
    with pytest.raises(ValueError, match='"z"'):
        cloud_to_points(conv.array_to_pointcloud2(None, x=p, y=p))
    empty_pts, empty_w = cloud_to_points(conv.array_to_pointcloud2(np.zeros((0, 3)),
                                                                   probability=p[:0]))
    assert empty_pts.shape == (0, 3) and empty_w.shape == (0,)


def test_warm_start_tracks_a_synthetic_person_and_keeps_nothing():
    """The node's warm start: a throwaway tracker finds the synthetic person standing on the
    floor, tracks it through the limb calibration, and the node's own tracker is untouched."""
    from blob_tracker.calibration import ARM_SCALES
    from blob_tracker.tracker import Tracker, TrackerParams
    from blob_tracker.warm import synthetic_person, warm_start
    from skeleton_ik.model import load_model

    model = load_model()
    person = synthetic_person(model, 0.02)
    lo, hi = person.min(axis=0), person.max(axis=0)
    assert 0.0 < lo[2] < 0.05 and 1.6 < hi[2] < 1.85          # feet on the floor, 1.75 m model
    assert hi[1] - lo[1] > 0.6                                   # arms away from the body
    params = TrackerParams()
    node_tracker = Tracker(params, model=model)
    result = warm_start(params, model)
    assert result['state'] == 'tracking'
    # through the calibration's end, its arm search one scale a frame (the default)
    assert params.calibration_spread
    assert result['frames'] == params.calibration_frames + 4 + len(ARM_SCALES)
    assert not result['calibrating']
    assert node_tracker.state == 'searching' and node_tracker.model is None


def test_markers_ids_namespaces_and_deleteall():
    from visualization_msgs.msg import Marker

    _, result = _result(reinitialised=True)
    msg = markers_message(result, 5, 'world', clear=True)
    assert msg.markers[0].action == Marker.DELETEALL
    body = msg.markers[1:]
    assert [(m.ns, m.id, m.type) for m in body] == (
        [('bones', 0, Marker.LINE_LIST), ('joints', 0, Marker.SPHERE_LIST)]
        + [('blobs', i, Marker.SPHERE) for i in range(3)])
    assert len(body[0].points) == 2 * len(result.bones)
    assert len(body[1].points) == result.joint_positions.shape[0]
    np.testing.assert_allclose([body[2].pose.position.x, body[2].pose.position.y,
                                body[2].pose.position.z], result.blobs[0].mean)
    assert all(m.header.frame_id == 'world' for m in msg.markers)
    # the next frame: same ids, no DELETEALL
    again = markers_message(result, 6, 'world', clear=False)
    assert [(m.ns, m.id) for m in again.markers] == [(m.ns, m.id) for m in body]
    # no pose: only the DELETEALL
    _, lost = _result(with_pose=False)
    cleared = markers_message(lost, 7, 'world', clear=True)
    assert [m.action for m in cleared.markers] == [Marker.DELETEALL]


@pytest.mark.parametrize('case', ['posed', 'posed_cleared', 'lost_cleared', 'lost'])
def test_markers_cdr_is_the_markers_message(case):
    """The node publishes markers_cdr's bytes: rclpy reads them back as the message that
    markers_message builds (every field, strings of every length modulo 4 in the names)."""
    import dataclasses

    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    _, result = _result(with_pose=case.startswith('posed'))
    result = dataclasses.replace(result, blobs=[dataclasses.replace(blob, name='b' * k)
                                                for k, blob in enumerate(result.blobs or ())])
    clear = case.endswith('cleared')
    args = (result, 1_234_567_891, 'world', clear, 2.5, 0.03, 0.05)
    expected = deserialize_message(serialize_message(markers_message(*args)), MarkerArray)
    got = deserialize_message(markers_cdr(*args), MarkerArray)
    assert got == expected
    assert len(got.markers) == {'posed': 5, 'posed_cleared': 6, 'lost_cleared': 1,
                                'lost': 0}[case]


def test_joint_state_rebuilds_the_pose():
    from blob_tracker.joint_state import ROOT_JOINT_NAMES, joint_state_to_pose
    from skeleton_ik.fk import forward_kinematics

    model, result = _result()
    msg = joint_state_message(result.pose, model, 5, 'world')
    assert list(msg.name[:6]) == list(ROOT_JOINT_NAMES)
    assert len(msg.name) == model.num_joints + 6 == len(msg.position)
    pose = joint_state_to_pose(list(msg.name), list(msg.position), model)
    # angles pass through as float64; the root through Euler angles: ~1e-12 m
    np.testing.assert_allclose(forward_kinematics(model, pose).keypoints(), result.keypoints,
                               atol=1e-9)
    empty = joint_state_message(None, model, 5, 'world')
    assert list(empty.name) == [] and list(empty.position) == []


def test_diagnostics_levels_and_values():
    from diagnostic_msgs.msg import DiagnosticStatus

    _, result = _result()
    msg = diagnostics_message(result, 5, {'frames': 3, 'node_ms': 1.25})
    (status,) = msg.status
    assert status.level == DiagnosticStatus.OK and status.message == 'tracking'
    values = diagnostics_values(msg)
    assert values['state'] == 'tracking' and float(values['fit_quality']) == pytest.approx(0.93)
    assert float(values['em_ms']) == pytest.approx(1.5) and values['frames'] == '3'
    _, lost = _result(with_pose=False)
    assert diagnostics_message(lost, 5, {}).status[0].level == DiagnosticStatus.WARN
    err = diagnostics_message(None, 5, {}, error='boom')
    assert err.status[0].level == DiagnosticStatus.ERROR and 'boom' in err.status[0].message


# -- parameters and the params file -----------------------------------------------------------
def test_params_file_section_matches_the_code():
    section = yaml.safe_load((ROOT / 'config' / 'occ_mocap.yaml').read_text())[NODE_NAME]
    in_file = flatten_section(section['ros__parameters'])
    declared = {name: (type_name, default) for name, _f, type_name, default, _m
                in all_parameters()}
    assert set(in_file) == set(declared)
    py_types = {'BOOL': bool, 'INTEGER': int, 'DOUBLE': float, 'STRING': str}
    for name, value in in_file.items():
        type_name, default = declared[name]
        # ROS parameters are typed: 1 for a double is refused at start-up
        assert type(value) is py_types[type_name], name
        assert value == default, f'{name}: file {value!r}, code default {default!r}'
    tracker = {k.split('.', 1)[1]: v for k, v in in_file.items() if k.startswith('tracker.')}
    assert TrackerParams.from_dict(tracker) == TrackerParams()


@pytest.mark.parametrize('config', sorted((ROOT / 'config').glob('*.yaml')), ids=lambda p: p.name)
def test_every_params_file_names_only_parameters_the_tracker_has(config):
    """ROS ignores a parameter the node never declares: a params file still naming one that
    was removed (uu_seated.yaml had five) or misspelt keeps the default without a word."""
    section = yaml.safe_load(config.read_text()).get(NODE_NAME)
    assert section is not None, f'{config.name}: no {NODE_NAME} section'
    declared = {name for name, *_ in all_parameters()}
    assert set(flatten_section(section['ros__parameters'])) - declared == set()


@pytest.mark.ros
def test_parameters_the_node_does_not_have_are_named_with_the_closest_one(ros_domain_id):
    """The node warns of every parameter it was given and does not have (ROS itself says
    nothing), with the declared name closest to it; the declared ones are not named."""
    import rclpy
    from rclpy.parameter import Parameter

    from blob_tracker.node import BlobTrackerNode as cls
    from occ_msgs_py.node_util import unknown_parameters

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        node = cls(context=context, parameter_overrides=[
            Parameter('tracker.lost_treshold', value=0.5), Parameter('marker_sigma', value=3.0),
            Parameter('frobnicate', value=True), Parameter('warm_start', value=False)])
        try:
            assert unknown_parameters(node) == [
                'parameter "frobnicate" is not a parameter of blob_tracker: ignored',
                'parameter "tracker.lost_treshold" is not a parameter of blob_tracker: ignored '
                '(did you mean "tracker.lost_threshold"?)']
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_every_tracker_parameter_has_a_description():
    meta = tracker_param_meta(TrackerParams)
    assert set(meta) == set(TrackerParams.__dataclass_fields__)
    for name, m in meta.items():
        # what it does, its unit and range in a sentence or two; the measurements are in
        # docs/tracker_parameters.md
        assert m.description != f'TrackerParams.{name}', f'TrackerParams.{name} has no description'
        assert 40 < len(m.description) < 240, (name, m.description)
        assert 'Default' not in m.description, name
    assert 'CCD' in meta['eta'].description and meta['eta'].range == (0.0, 1.0)
    documented = (ROOT / 'docs' / 'tracker_parameters.md').read_text()
    for name in ('e_step', 'em_cell_m', 'end_goal_weight', 'quality_floor_m', 'keep_subject'):
        assert f'`{name}`' in documented, name
    for _name, _f, _t, _d, m in all_parameters():
        assert m.description


# -- ROS --------------------------------------------------------------------------------------
@pytest.mark.ros
def test_node_declares_typed_read_only_parameters(ros_domain_id):
    import rclpy
    from rclpy.exceptions import InvalidParameterTypeException
    from rclpy.parameter import Parameter

    from blob_tracker.node import BlobTrackerNode as cls

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        node = cls(context=context, parameter_overrides=[
            Parameter('tracker.em_iterations', value=4), Parameter('marker_sigma', value=3.0)])
        try:
            assert node.tracker_params.em_iterations == 4
            assert node.config.marker_sigma == 3.0
            assert node.config == TrackerNodeConfig(marker_sigma=3.0)
            desc = node.describe_parameter('tracker.eta')
            assert desc.read_only and 'CCD' in desc.description
            assert node.describe_parameter('marker_sigma').floating_point_range
        finally:
            node.destroy_node()
        with pytest.raises(InvalidParameterTypeException, match='tracker.eta'):
            cls(context=context, parameter_overrides=[Parameter('tracker.eta', value=1)])
        with pytest.raises(ValueError, match='e_step'):
            cls(context=context, parameter_overrides=[Parameter('tracker.e_step', value='x')])
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.ros
def test_node_on_sim_time_stamps_every_output_with_the_input(ros_domain_id):
    """``-p use_sim_time:=true`` with a /clock far from the data's stamps: the node follows
    /clock, and its joint states, keypoints and diagnostics carry the cloud's stamp."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState, PointCloud2

    from blob_tracker.node import BlobTrackerNode
    from occ_msgs_py.node_util import reliable_qos, wait_for

    sim_ns, data_ns = 700_000_000_000, 3_000_000_000
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = probe = executor = None
    try:
        node = BlobTrackerNode(context=context,
                               parameter_overrides=[Parameter('use_sim_time', value=True)])
        probe = rclpy.create_node('sim_time_probe', context=context)
        clock_pub = probe.create_publisher(Clock, topics.CLOCK_TOPIC, reliable_qos(10))
        cloud_pub = probe.create_publisher(PointCloud2, topics.OCCUPANCY_POINTS_TOPIC,
                                           reliable_qos(10))
        got = {'joints': [], 'keypoints': [], 'diags': []}
        probe.create_subscription(JointState, topics.JOINT_STATES_TOPIC, got['joints'].append,
                                  reliable_qos(10))
        probe.create_subscription(PointCloud2, topics.KEYPOINTS_TOPIC, got['keypoints'].append,
                                  reliable_qos(10))
        probe.create_subscription(DiagnosticArray, topics.TRACKER_DIAGNOSTICS_TOPIC,
                                  got['diags'].append, reliable_qos(10))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.add_node(probe)
        assert wait_for(lambda: clock_pub.get_subscription_count() > 0
                        and cloud_pub.get_subscription_count() > 0, 10.0, executor)

        def clock_reached():
            clock_pub.publish(Clock(clock=conv.ns_to_stamp(sim_ns)))
            return node.get_clock().now().nanoseconds == sim_ns

        assert wait_for(clock_reached, 10.0, executor), node.get_clock().now()
        # a small ball of voxels: no person to start on, so the frame is processed and the
        # outputs say so (an empty joint state), stamped all the same
        pts = np.random.default_rng(0).normal([0.0, 0.0, 1.0], 0.05, size=(200, 3))
        cloud_pub.publish(conv.array_to_pointcloud2(pts, data_ns,
                                                    probability=np.ones(200, np.float32)))
        assert wait_for(lambda: got['joints'] and got['diags'], 30.0, executor)
        for msg in got['joints'] + got['keypoints'] + got['diags']:
            assert conv.stamp_to_ns(msg.header.stamp) == data_ns
    finally:
        if executor is not None:
            executor.shutdown()
        for n in (node, probe):
            if n is not None:
                n.destroy_node()
        rclpy.try_shutdown(context=context)


def _record_outputs(node, hold=None):
    """Record what ``node`` tracks and publishes: ``(stamps tracked, joint states,
    diagnostics)``; with ``hold`` (an Event) the first tracked cloud waits for it (a slow
    tracker)."""
    update = node.tracker.update
    stamps, joints, diags = [], [], []

    def recording_update(points, weights, stamp_ns):
        stamps.append(stamp_ns)
        if hold is not None and len(stamps) == 1:
            assert hold.wait(20)
        return update(points, weights, stamp_ns)

    node.tracker.update = recording_update
    node.joint_pub.publish = joints.append
    node.diag_pub.publish = diags.append
    return stamps, joints, diags


def _blob_of_points():
    """200 points of a 5 cm blob 1 m up (seeded)."""
    return np.random.default_rng(0).normal([0.0, 0.0, 1.0], 0.05, size=(200, 3))

@pytest.mark.ros
def test_a_slow_tracker_skips_the_older_clouds_and_tracks_the_newest(ros_domain_id):
    """Clouds that come while the tracker is busy: one waits (work_queue_size 1), the newest;
    the others are skipped and counted, and every cloud is tracked or counted."""
    import threading

    import rclpy

    from blob_tracker.node import BlobTrackerNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = None
    release = threading.Event()
    try:
        node = BlobTrackerNode(context=context)
        stamps, joints, diags = _record_outputs(node, hold=release)
        pts = _blob_of_points()
        clouds = [conv.array_to_pointcloud2(pts, 1_000_000_000 + k * 40_000_000,
                                            probability=np.ones(200, np.float32))
                  for k in range(6)]
        node._take(clouds[0])
        deadline = time.monotonic() + 10
        while not stamps and time.monotonic() < deadline:
            time.sleep(0.01)
        for cloud in clouds[1:]:          # arrive while cloud 0 is tracked
            node._take(cloud)
        release.set()
        assert node.wait_idle(30)
        assert stamps == [1_000_000_000, 1_200_000_000]     # cloud 0, then the newest
        assert [conv.stamp_to_ns(j.header.stamp) for j in joints] == stamps
        values = {kv.key: kv.value for kv in diags[-1].status[0].values}
        assert float(values['frames_skipped']) == 4 and float(values['frames']) == 2
    finally:
        release.set()     # a tracking thread left blocked would outlive the node
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.ros
def test_a_grid_from_too_few_cameras_is_refused_and_counted(ros_domain_id):
    """Under overload a set can lose most of its images; a grid whose voxels one camera sees is
    a cone, not a person. The tracker reads the fusion's ``cameras`` field: below min_cameras
    the grid is refused (not tracked, state refused, counted, "no person" out); at or above it,
    and without the field (another publisher), it is tracked."""
    from diagnostic_msgs.msg import DiagnosticStatus

    with tracker_node(ros_domain_id, min_cameras=3, work_queue_size=0) as node:
        tracked, joints, diags = _record_outputs(node)
        pts = _blob_of_points()
        ones = np.ones(200, np.float32)
        views = np.full(200, 1, np.uint8)
        views[:20] = 2          # the most any voxel has: 2 cameras
        clouds = [conv.array_to_pointcloud2(pts, 1_000_000_000, probability=ones,
                                            cameras=views),
                  conv.array_to_pointcloud2(pts, 1_040_000_000, probability=ones,
                                            cameras=views + 1),
                  conv.array_to_pointcloud2(pts, 1_080_000_000, probability=ones)]
        for cloud in clouds:
            node.on_points(cloud)
        assert tracked == [1_040_000_000, 1_080_000_000]
        # every cloud gets its joint state (processed), the refused one "no person"
        assert [conv.stamp_to_ns(j.header.stamp) for j in joints] == [
            1_000_000_000, 1_040_000_000, 1_080_000_000]
        assert joints[0].name == [] and joints[0].position.tolist() == []
        first = {kv.key: kv.value for kv in diags[0].status[0].values}
        assert first['state'] == 'refused' and first['grid_cameras'] == '2'
        assert first['grids_too_few_cameras'] == '1' and first['frames'] == '0'
        assert 'fewer than min_cameras 3' in diags[0].status[0].message
        assert diags[0].status[0].level == DiagnosticStatus.WARN
        second = {kv.key: kv.value for kv in diags[1].status[0].values}
        assert second['state'] != 'refused' and second['grid_cameras'] == '3'
        last = {kv.key: kv.value for kv in diags[2].status[0].values}
        assert last['grid_cameras'] == 'unknown' and last['grids_too_few_cameras'] == '1'
        assert last['frames'] == '2'
        # a signed field is not a camera count
        node.on_points(conv.array_to_pointcloud2(pts, 1_120_000_000, probability=ones,
                                                 cameras=views.astype(np.int16)))
        assert 'unsigned' in diags[-1].status[0].message and len(tracked) == 2


@pytest.mark.ros
def test_each_posed_frame_goes_out_on_tf_as_the_urdfs_links(ros_domain_id):
    """/tf per frame with a pose, stamped with the cloud: the links of /robot_description at
    their world poses (link_poses); nothing on a frame without a pose."""
    from scipy.spatial.transform import Rotation

    from blob_tracker.robot_model import link_poses
    from occ_msgs_py import tf as live_tf

    if live_tf.TFMessage is None:
        pytest.skip(live_tf.UNAVAILABLE)
    with tracker_node(ros_domain_id) as node:
        model, posed = _result()
        _, lost = _result(with_pose=False)
        results = iter([posed, lost])
        node.tracker.update = lambda points, weights, stamp_ns: next(results)
        node.tracker.model = model
        sent = []
        node.tf_pub.publish = sent.append
        pts = np.random.default_rng(0).normal([0.0, 0.0, 1.0], 0.05, size=(50, 3))
        for k in range(2):
            node.on_points(conv.array_to_pointcloud2(pts, 2_000_000_000 + k * 40_000_000))
        (raw,) = sent                # the CDR bytes, published raw
        from rclpy.serialization import deserialize_message

        msg = deserialize_message(raw, live_tf.TFMessage)
        links = link_poses(model, posed.pose)
        assert {t.child_frame_id for t in msg.transforms} == set(links)
        for t in msg.transforms:
            assert t.header.frame_id == 'world'
            assert conv.stamp_to_ns(t.header.stamp) == 2_000_000_000
            pos, R = links[t.child_frame_id]
            v, q = t.transform.translation, t.transform.rotation
            np.testing.assert_allclose([v.x, v.y, v.z], pos, atol=1e-12)
            np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), R,
                                       atol=1e-9)
        assert node.tf_pub.topic_name == '/tf'


@pytest.mark.ros
def test_the_fused_cameras_from_their_topic_reach_the_arm_check(ros_domain_id):
    """A rig on occupancy/cameras (latched, published before or after the node starts) gives
    the tracker its views and the diagnostics their count; one that is no rig is an error
    that names the topic and keeps the cameras in use."""
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from blob_tracker.warm import toy_cameras
    from occ_msgs_py.node_util import latched_qos, wait_for
    from occ_msgs_py.rig import rig_to_yaml

    cams = toy_cameras(3)
    with tracker_node(ros_domain_id, work_queue_size=0) as node:
        assert node.tracker.views is None
        assert node.cameras_subscription.qos_profile.durability == latched_qos().durability
        pub = node.create_publisher(String, topics.OCCUPANCY_CAMERAS_TOPIC, latched_qos())
        pub.publish(String(data=rig_to_yaml(cams)))
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        try:
            assert wait_for(lambda: node.tracker.views is not None, 10.0, executor)
            assert node.tracker.views.names == ('cam0', 'cam1', 'cam2')
            _, _, diags = _record_outputs(node)
            node.on_points(conv.array_to_pointcloud2(_blob_of_points(), 1_000_000_000))
            values = {kv.key: kv.value for kv in diags[-1].status[0].values}
            assert values['silhouette_cameras'] == '3'
            errors = []
            node.get_logger().error = errors.append
            node._on_cameras(String(data='cameras: [{name: x}]'))
            assert len(errors) == 1 and '/occupancy/cameras' in errors[0]
            assert 'lacks' in errors[0] and 'keeps the 3 cameras' in errors[0]
            assert node.tracker.views.count == 3
        finally:
            executor.shutdown()
            node.destroy_publisher(pub)


@pytest.mark.ros
def test_node_qos(ros_domain_id):
    """Outputs reliable keep last ``queue_depth``, the model latched, the input reliable or,
    with ``input_reliable: false``, best effort volatile (as the node built them by hand)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from blob_tracker.node import BlobTrackerNode

    def profile(depth, reliability, durability=DurabilityPolicy.VOLATILE):
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                          durability=durability)

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        for input_reliable in (True, False):
            node = BlobTrackerNode(context=context, parameter_overrides=[
                Parameter('queue_depth', value=7),
                Parameter('input_reliable', value=input_reliable)])
            try:
                reliable = profile(7, ReliabilityPolicy.RELIABLE)
                for pub in (node.keypoints_pub, node.markers_pub, node.diag_pub, node.joint_pub):
                    assert pub.qos_profile == reliable, pub.topic_name
                assert node.model_pub.qos_profile == profile(
                    1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
                assert node.subscription.qos_profile == (
                    reliable if input_reliable else profile(7, ReliabilityPolicy.BEST_EFFORT))
            finally:
                node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.ros
def test_bad_parameter_is_one_line_and_exit_2(ros_domain_id):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    run = subprocess.run([str(VENV_BIN / 'blob-tracker'), '--ros-args', '-p', 'blob_file:=b.npz'],
                         env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines()[-1] == (
        'blob-tracker: parameter blob_file needs pose_file as well')
    assert 'Traceback' not in run.stderr


# -- end to end: bag -> player process -> node process -> this test's subscriber --------------
FRAMES = 10
VOXEL_M = 0.03
START_NS = 1_000_000_000
PERIOD_NS = 40_000_000


def _voxelise(body, frame, voxel):
    """Centres of the voxels of a grid aligned to ``voxel`` that lie inside the body."""
    lo, hi = body.bounds(frame)
    g0 = np.floor((lo - 2 * voxel) / voxel) * voxel
    axes = [np.arange(g0[k] + voxel / 2, hi[k] + 2 * voxel, voxel) for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
    return centres[body.contains(centres, frame)]


def write_points_bag(bag_dir, motion, frames=FRAMES, voxel=VOXEL_M, seed=0):
    """A bag of /occupancy/points clouds of the synthetic body driven by ``motion`` (BVH), as
    the fusion node would publish them, and the ground-truth keypoints (frames, 15, 3)."""
    from std_msgs.msg import String

    from occ_tools.bagio import AtomicBagWriter
    from occ_tools.synth.generate import SynthConfig, placed_body

    rng = np.random.default_rng(seed)
    body, _, _ = placed_body(SynthConfig(motion=Path(motion), frames=frames))
    clouds = []
    with AtomicBagWriter(bag_dir) as bag:
        # The player paces itself on the bag's first message: a lead-in 0.5 s (bag time) before
        # the first cloud gives DDS time to match the node's subscription.
        bag.write('/lead_in', String(data='lead-in'), START_NS - 500_000_000)
        for f in range(frames):
            pts = _voxelise(body, f, voxel)
            prob = rng.uniform(0.6, 1.0, size=len(pts)).astype(np.float32)
            stamp = START_NS + f * PERIOD_NS
            bag.write(topics.OCCUPANCY_POINTS_TOPIC,
                      conv.array_to_pointcloud2(pts, stamp, probability=prob), stamp)
            clouds.append((pts.astype(np.float32).astype(np.float64), prob.astype(np.float64)))
    return body.keypoints, clouds


@pytest.mark.ros
def test_node_in_another_process_tracks_a_short_bag(tmp_path, ros_domain_id):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState, PointCloud2
    from std_msgs.msg import String

    from blob_tracker.joint_state import joint_state_to_pose
    from occ_tools.synth.procedural_motion import write_walk_bvh
    from skeleton_ik.fk import forward_kinematics
    from skeleton_ik.model import model_from_dict

    bag = tmp_path / 'points'
    motion = write_walk_bvh(tmp_path / 'walk.bvh', seconds=1.0, fps=25.0)
    truth, _ = write_points_bag(bag, motion)
    stamps = [START_NS + f * PERIOD_NS for f in range(FRAMES)]
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    probe = rclpy.create_node('tracker_probe', context=context)
    joints, keypoints, models = {}, {}, []
    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    probe.create_subscription(JointState, topics.JOINT_STATES_TOPIC,
                              lambda m: joints.setdefault(conv.stamp_to_ns(m.header.stamp),
                                                          []).append(m), reliable)
    probe.create_subscription(PointCloud2, topics.KEYPOINTS_TOPIC,
                              lambda m: keypoints.setdefault(conv.stamp_to_ns(m.header.stamp),
                                                             keypoints_from_message(m)),
                              reliable)
    probe.create_subscription(String, topics.SKELETON_MODEL_TOPIC, lambda m: models.append(m.data),
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL))
    descriptions = []
    probe.create_subscription(String, topics.ROBOT_DESCRIPTION_TOPIC,
                              lambda m: descriptions.append(m.data),
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    node = subprocess.Popen(
        [str(VENV_BIN / 'blob-tracker'), '--ros-args', '--params-file',
         str(ROOT / 'config' / 'occ_mocap.yaml'), '-p', f'tracker.voxel_size_m:={VOXEL_M}',
         # every frame's outputs are checked: lossless (the live default skips to the newest
         # cloud while the start stalls)
         '-p', 'skip_stale:=false'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    player = None
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and node.poll() is None and not (
                probe.count_publishers(topics.JOINT_STATES_TOPIC)
                and probe.count_subscribers(topics.OCCUPANCY_POINTS_TOPIC)):
            executor.spin_once(timeout_sec=0.05)
        assert node.poll() is None, node.communicate()[0]
        # a quarter of real time (160 ms between clouds), once the tracker's subscription has
        # matched (on a loaded machine discovery is slow: the first clouds were lost), and
        # paced on the joint states (the initialisation can stall the tracker longer than the
        # 10 clouds of its queue take to arrive)
        player = subprocess.Popen([str(VENV_BIN / 'occ-replay'), 'play', str(bag),
                                   '--rate', '0.25', '--wait-subscribers', '30',
                                   '--pace-topic', topics.JOINT_STATES_TOPIC,
                                   '--pace-timeout', '60'], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 90     # includes the tracker's JIT compilation
        while time.monotonic() < deadline and node.poll() is None and not all(
                s in joints and s in keypoints for s in stamps):
            executor.spin_once(timeout_sec=0.05)
        assert player.wait(timeout=30) == 0, player.communicate()[0]
    finally:
        for proc in (player, node):
            if proc is not None and proc.poll() is None:
                proc.send_signal(2)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
        log = node.communicate()[0]
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    assert node.returncode == 0, log
    # one joint state and one keypoints cloud per frame, none dropped, none doubled
    assert sorted(joints) == stamps, log
    assert all(len(v) == 1 for v in joints.values())
    assert sorted(keypoints) == stamps
    assert models, 'no skeleton model on ' + topics.SKELETON_MODEL_TOPIC
    model = model_from_dict(yaml.safe_load(models[-1]))
    # the URDF of the subject follows the calibrated model, joint for joint of /joint_states
    import xml.etree.ElementTree as ET

    from blob_tracker.joint_state import ROOT_JOINT_NAMES
    from blob_tracker.robot_model import link_name

    assert descriptions, 'no URDF on ' + topics.ROBOT_DESCRIPTION_TOPIC
    robot = ET.fromstring(descriptions[-1])
    assert sorted(j.get('name') for j in robot.findall('joint')) == sorted(
        [*ROOT_JOINT_NAMES, *model.joint_names])
    bones = {link.get('name'): float(link.find('visual/geometry/cylinder').get('length'))
             for link in robot.findall('link') if link.find('visual') is not None}
    for j, name in enumerate(model.joint_names):
        if model.lengths[j] > 0:
            assert abs(bones[link_name(name)] - model.lengths[j]) < 1e-5
    errors = []
    for f, s in enumerate(stamps):
        msg = joints[s][0]
        if not msg.name:
            errors.append(np.inf)       # no pose: counts against "nearly every frame"
            continue
        pose = joint_state_to_pose(list(msg.name), list(msg.position), model)
        rebuilt = forward_kinematics(model, pose).keypoints()
        # the joint states alone give the published keypoints (float32 transport: 1e-6 m)
        np.testing.assert_allclose(rebuilt, keypoints[s], atol=1e-5)
        errors.append(float(np.linalg.norm(rebuilt - truth[f], axis=1).mean()))
    errors = np.array(errors)
    # Tolerance: 0.12 m mean keypoint error per frame on 3 cm voxels, about twice what the
    # tracker gives here in-process. The model is another skeleton than the ground-truth body
    # (whose keypoints are BVH joint centres), and this test checks the node's plumbing, not
    # the tracker's accuracy (occ-mocap eval measures that).
    assert np.sum(errors < 0.12) >= FRAMES - 1, f'per-frame errors (m): {np.round(errors, 3)}'


def test_finish_outlasts_a_keyboard_interrupt_that_comes_late(monkeypatch):
    """A SIGINT's KeyboardInterrupt that reaches a node's main() after spin returned (rclpy
    shut the context down first) must not escape the clean-up: finish() ignores SIGINT (again,
    when the interrupt lands while it does so) and then destroys the node and shuts down."""
    import signal

    import rclpy

    from occ_msgs_py import node_util

    calls = []

    class Node:
        def destroy_node(self):
            calls.append('destroy')

    real = signal.signal
    previous = signal.getsignal(signal.SIGINT)
    late = ['pending']

    def setting(sig, handler):
        if late:
            late.pop()
            raise KeyboardInterrupt          # the late one, landing right here
        calls.append(('ignore', sig, handler))
        return real(sig, handler)

    monkeypatch.setattr(signal, 'signal', setting)
    monkeypatch.setattr(rclpy, 'try_shutdown', lambda: calls.append('shutdown'))
    try:
        node_util.finish(Node())
        assert calls == [('ignore', signal.SIGINT, signal.SIG_IGN), 'destroy', 'shutdown']
        calls.clear()
        node_util.finish(None)                # no node: only the shutdown
        assert calls == [('ignore', signal.SIGINT, signal.SIG_IGN), 'shutdown']
    finally:
        real(signal.SIGINT, previous)
