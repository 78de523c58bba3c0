"""The fusion node end to end: in-process ROS graph (private context and domain), a short bag
played by occ-replay, camera dropout, bad images, parameters; plus the params file.

A toy scene (occ_fusion.toy_scene: a sphere of 0.3 m at (0, 0, 1) seen by three 160x120
cameras) keeps every test fast; the grid is 1.2 m wide at 10 cm (12^3 voxels).
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from occ_fusion.params import NODE_NAME, FusionNodeConfig, check_config, parameter_table
from occ_fusion.toy_scene import make_toy_scene

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
PERIOD_NS = 100_000_000
T0_NS = 2_000_000_000
GRID = {'grid_mode': 'fixed', 'grid_min': [-0.6, -0.6, 0.4], 'grid_max': [0.6, 0.6, 1.6],
        'voxel_size': 0.1}


# -- the params file (pure) ------------------------------------------------------------------------
def _flatten(d, prefix=''):
    out = {}
    for k, v in d.items():
        name = f'{prefix}.{k}' if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, name))
        else:
            out[name] = v
    return out


def test_params_file_lists_every_parameter_with_its_default():
    data = yaml.safe_load((ROOT / 'config' / 'occ_mocap.yaml').read_text())
    params = _flatten(data[NODE_NAME]['ros__parameters'])
    table = {name: (type_name, default) for name, type_name, default in parameter_table()}
    assert set(params) == set(table)
    for name, (type_name, default) in table.items():
        value = params[name]
        assert (tuple(value) if isinstance(value, list) else value) == default, name
        if type_name in ('DOUBLE', 'DOUBLE_ARRAY'):  # ROS refuses 1 for a double
            assert all(isinstance(v, float) for v in np.atleast_1d(value)), name
    config = FusionNodeConfig(**{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in params.items() if not k.startswith('fusion.')})
    cameras, grid = check_config(config)
    assert [c.name for c in cameras] == [f'cam{i}' for i in range(8)]
    assert grid.shape == (100, 100, 100)


@pytest.mark.parametrize('config', sorted((ROOT / 'config').glob('*.yaml')), ids=lambda p: p.name)
def test_every_params_file_names_only_parameters_the_fusion_node_has(config):
    """ROS ignores a parameter the node never declares (the node warns of each): every
    params file of the project names only declared ones."""
    section = yaml.safe_load(config.read_text()).get(NODE_NAME)
    assert section is not None, f'{config.name}: no {NODE_NAME} section'
    declared = {name for name, _t, _d in parameter_table()}
    assert set(_flatten(section['ros__parameters'])) - declared == set()


def test_config_checks_name_the_parameter(tmp_path):
    with pytest.raises(ValueError, match='camera_info_topics'):
        check_config(FusionNodeConfig(image_topics=('/a/image_raw', '/b/image_raw'),
                                      camera_info_topics=('/a/camera_info',)))
    with pytest.raises(ValueError, match='image_topics gives cameras the same name'):
        check_config(FusionNodeConfig(image_topics=('/a/left/image_raw', '/a/right/image_raw')))
    with pytest.raises(ValueError, match='input_mode'):
        check_config(FusionNodeConfig(input_mode='depth'))
    with pytest.raises(ValueError, match='grid_min/grid_max/voxel_size'):
        check_config(FusionNodeConfig(grid_min=(0.0, 0.0, 0.0), grid_max=(1.0, 1.0, 0.0)))
    with pytest.raises(ValueError, match='background_file.*no such file'):
        check_config(FusionNodeConfig(background_file=str(tmp_path / '{name}.npz')))
    with pytest.raises(ValueError, match='rig_file'):
        check_config(FusionNodeConfig(rig_file=str(tmp_path / 'rig.yaml')))
    with pytest.raises(ValueError, match='props_file=.*no such file'):
        check_config(FusionNodeConfig(props_file=str(tmp_path / 'props.yaml')))
    cams, _ = check_config(FusionNodeConfig(image_topics=('/left/image_raw', '/image_raw'),
                                            input_mode='silhouettes'))
    assert [(c.name, c.camera_info, c.input_topic) for c in cams] == [
        ('left', '/left/camera_info', '/left/silhouette'), ('cam1', '/camera_info', '/silhouette')]


# -- in-process ROS harness ------------------------------------------------------------------------
@pytest.fixture
def scene():
    rng = np.random.default_rng(11)
    return make_toy_scene(rng, num_cameras=3, width=160, height=120), rng


@pytest.fixture
def context(ros_domain_id):
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


CONFIDENT_FUSION = {'fusion.P_D': 0.9, 'fusion.P_FA': 0.05, 'fusion.p_S': 0.9, 'fusion.p_R': 0.1,
                    'fusion.k': 3, 'fusion.prior': 0.1}


def overrides(**extra):
    from rclpy.parameter import Parameter

    # Three cameras see the toy scene: the default sensor model is tuned for 4-8 cameras (a
    # voxel all three agree on scores only ~0.63), so these tests use a confident one.
    # work_queue_size 16: a camera's timeout releases several sets at once, and these tests
    # check what is fused, not what is skipped (test_a_slow_fusion_skips_... does that).
    values = {'image_topics': [f'/cam{i}/image_raw' for i in range(3)], 'background_frames': 3,
              'camera_timeout': 0.25, 'work_queue_size': 16, **GRID, **CONFIDENT_FUSION,
              **extra}
    return [Parameter(k, value=v) for k, v in values.items()]


class Harness:
    """The node under test, a feeder node publishing like a camera rig, and probes of the
    outputs, spun by one executor. Every wait is bounded by a monotonic deadline."""

    def __init__(self, context, scene, **params):
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import MapMetaData
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2

        from occ_fusion.node import FusionNode
        from occ_msgs_py import topics
        from occ_msgs_py.node_util import latched_qos, reliable_qos

        self.scene, self.rng = scene
        self.node = FusionNode(context=context, parameter_overrides=overrides(**params))
        self.feeder = __import__('rclpy').create_node('feeder', context=context)
        n = len(self.scene.cameras)
        self.info_pubs = [self.feeder.create_publisher(CameraInfo, topics.camera_info_topic(i),
                                                       latched_qos()) for i in range(n)]
        self.bg_pubs = [self.feeder.create_publisher(Image, topics.background_topic(i),
                                                     reliable_qos(20)) for i in range(n)]
        self.image_pubs = [self.feeder.create_publisher(Image, topics.image_topic(i),
                                                        reliable_qos(20)) for i in range(n)]
        self.points, self.grids, self.diags, self.infos = [], [], [], []
        self.coarse_points = []
        self.feeder.create_subscription(PointCloud2, topics.OCCUPANCY_POINTS_TOPIC,
                                        self.points.append, reliable_qos(50))
        self.feeder.create_subscription(PointCloud2, topics.OCCUPANCY_COARSE_POINTS_TOPIC,
                                        self.coarse_points.append, reliable_qos(50))
        self.feeder.create_subscription(PointCloud2, topics.OCCUPANCY_GRID_TOPIC,
                                        self.grids.append, reliable_qos(50))
        self.feeder.create_subscription(DiagnosticArray, topics.FUSION_DIAGNOSTICS_TOPIC,
                                        self.diags.append, reliable_qos(50))
        self.feeder.create_subscription(MapMetaData, topics.OCCUPANCY_GRID_INFO_TOPIC,
                                        self.infos.append, latched_qos())
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.feeder)
        self.published = 0
        # the images' arrival clock advances a frame period per frame, as from a rig in real
        # time (the harness itself publishes as fast as it can)
        self.wall_ns = 0
        self.node.wall_clock_ns = lambda: self.wall_ns

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.feeder.destroy_node()

    def wait(self, predicate, timeout=10.0, what='condition'):
        from occ_msgs_py.node_util import wait_for

        assert wait_for(predicate, timeout, self.executor), f'timed out waiting for {what}'

    def start(self):
        """Calibration and background; returns once the node is ready."""
        from occ_msgs_py.conversions import model_to_camera_info, numpy_to_image

        pubs = self.info_pubs + self.bg_pubs + self.image_pubs
        self.wait(lambda: all(p.get_subscription_count() > 0 for p in pubs), what='discovery')
        for i, cam in enumerate(self.scene.cameras):
            self.info_pubs[i].publish(model_to_camera_info(cam, stamp=T0_NS - PERIOD_NS))
        for j, frames in enumerate(zip(*self.scene.background_frames(self.rng, n=3),
                                       strict=True)):
            for i, frame in enumerate(frames):
                self.bg_pubs[i].publish(numpy_to_image(frame, 'rgb8', T0_NS - 10 * PERIOD_NS
                                                       + j * PERIOD_NS))
        self.wait(lambda: self.node.ready, what='the node to be ready')
        if self.node.grid_info_pub is not None:
            self.wait(lambda: self.infos, what='grid_info')

    def publish_frame(self, frame: int, cameras=None, images=None, settle=True):
        """Publish one frame on ``cameras`` (default all) and spin until the node took them
        and (``settle``) its fusion thread has fused what they completed."""
        from occ_msgs_py.conversions import numpy_to_image

        images = images if images is not None else self.scene.render(self.rng)
        cameras = range(len(self.scene.cameras)) if cameras is None else cameras
        self.wall_ns = frame * PERIOD_NS
        for i in cameras:
            img = images[i]
            msg = img if not isinstance(img, np.ndarray) else numpy_to_image(
                img, 'rgb8', T0_NS + frame * PERIOD_NS)
            self.image_pubs[i].publish(msg)
            self.published += 1
        node = self.node
        self.wait(lambda: sum(node.sync.received) + sum(node.rejected) == self.published,
                  what=f'frame {frame} to reach the node')
        if settle:
            assert node.wait_idle(20), f'frame {frame}: the fusion thread did not finish'
        for _ in range(3):  # let the outputs of this frame reach the probes
            self.executor.spin_once(timeout_sec=0.01)

    def stamps(self, msgs):
        from occ_msgs_py.conversions import stamp_to_ns

        return [stamp_to_ns(m.header.stamp) for m in msgs]

    def diag_values(self, i=-1):
        return {kv.key: kv.value for kv in self.diags[i].status[0].values}


@pytest.fixture
def harness(context, scene, request):
    h = Harness(context, scene, **getattr(request, 'param', {}))
    yield h
    h.close()


def _inside_outside(harness, prob, grid):
    centers = grid.centers()
    inside = harness.scene.contains(centers)
    far = np.linalg.norm(centers - np.array([0.0, 0.0, 1.0]), axis=1) > 0.55
    flat = prob.reshape(-1)
    return flat[inside], flat[far]


@pytest.mark.ros
def test_node_fuses_a_set_and_publishes_it_with_the_images_stamp(harness):
    from occ_fusion.node import grid_from_messages
    from occ_msgs_py.conversions import pointcloud2_to_array

    harness.start()
    harness.publish_frame(0)
    harness.publish_frame(1)
    harness.wait(lambda: len(harness.grids) >= 2 and len(harness.points) >= 2, what='grids')
    assert harness.stamps(harness.grids) == [T0_NS, T0_NS + PERIOD_NS]
    assert harness.stamps(harness.points) == [T0_NS, T0_NS + PERIOD_NS]
    assert harness.grids[0].header.frame_id == 'world'
    prob, grid = grid_from_messages(harness.grids[-1], harness.infos[0])
    assert grid.shape == (12, 12, 12)
    np.testing.assert_allclose(grid.min_xyz, GRID['grid_min'], atol=1e-12)
    assert grid.voxel_size == GRID['voxel_size']
    assert np.all((prob >= 0) & (prob <= 1))
    inside, far = _inside_outside(harness, prob, grid)
    assert inside.min() > 0.9  # every voxel of the sphere is found
    assert np.mean(far > 0.5) < 0.2  # three cameras leave some phantom volume, not much
    # /occupancy/points: exactly the voxels above publish_threshold, at their centres
    pts = pointcloud2_to_array(harness.points[-1])
    assert pts.dtype.names == ('x', 'y', 'z', 'probability', 'cameras')
    above = prob.reshape(-1) > 0.5
    assert len(pts) == int(above.sum())
    xyz = np.stack([pts['x'], pts['y'], pts['z']], 1)
    np.testing.assert_allclose(xyz, grid.centers()[above], atol=1e-6)  # float32 of metres
    # cameras: how many cameras see each voxel, as CameraModel.project and in_image say
    seen = sum(cam.in_image(cam.project(xyz.astype(np.float64))[0]).astype(int)
               for cam in harness.scene.cameras)
    assert pts['cameras'].dtype == np.uint8
    np.testing.assert_array_equal(pts['cameras'], seen)
    assert pts['cameras'].max() == 3
    values = harness.diag_values()
    assert values['state'] == 'running'
    assert values['cameras_fused'] == 'cam0,cam1,cam2' and values['cameras_absent'] == ''
    assert int(values['occupied_voxels']) == len(pts)


@pytest.mark.ros
def test_a_failed_warm_start_is_said_and_the_node_still_fuses(context, scene, monkeypatch,
                                                               capfd):
    """The warm start only saves the first frame set's kernel loading: when it fails, a warning
    names the error and the node builds its fusion and fuses as without it."""
    import occ_fusion.node

    def broken(config, params):
        raise RuntimeError('no toy today')

    monkeypatch.setattr(occ_fusion.node, 'warm_start', broken)
    h = Harness(context, scene)
    try:
        h.start()
        h.publish_frame(0)
        h.wait(lambda: h.points, what='a cloud')
    finally:
        h.close()
    err = capfd.readouterr().err
    assert 'warm start failed (RuntimeError: no toy today)' in err, err[-2000:]


@pytest.mark.ros
@pytest.mark.parametrize('watch', [False, True])
def test_a_calibrated_camera_stops_taking_camera_info_unless_watched(context, scene, watch,
                                                                     capfd):
    """Once a camera has its calibration its camera_info subscriptions go (a driver's
    camera_info with every image costs the executor a callback each), unless
    watch_calibration, which warns when the calibration changes; the first one is kept either
    way. Our publishers carry no event handlers and the subscriptions only those we use."""
    from occ_msgs_py.conversions import model_to_camera_info

    h = Harness(context, scene, watch_calibration=watch)
    try:
        h.start()
        info_subs = [s for s in h.node.subscriptions if s.topic_name.endswith('/camera_info')]
        assert len(info_subs) == (6 if watch else 0)      # two per camera while watched
        ours = [p for p in h.node.publishers if p.topic_name not in ('/rosout',
                                                                      '/parameter_events')]
        assert len(ours) >= 4 and all(p.event_handlers == [] for p in ours)
        images = [s for s in h.node.subscriptions if s.topic_name.endswith('/image_raw')]
        assert len(images) == 3 and all(len(s.event_handlers) == 2 for s in images)  # QoS, lost
        first = h.node._models[0]
        moved = model_to_camera_info(scene[0].cameras[0], stamp=T0_NS)
        moved.p[3] += 10.0
        h.info_pubs[0].publish(moved)
        h.publish_frame(0)
        h.wait(lambda: h.points, what='a cloud')
        assert h.node._models[0] is first
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            h.executor.spin_once(timeout_sec=0.01)
        said = 'calibration changed' in capfd.readouterr().err
        assert said == watch
    finally:
        h.close()


@pytest.mark.ros
def test_the_cameras_go_out_on_tf_static_once_set_up(harness):
    """/tf_static (latched, as tf2's static broadcaster): every camera's optical frame in world,
    at its centre, looking along its z; a subscriber that comes later still gets it."""
    from occ_msgs_py import tf as live_tf

    if live_tf.TFMessage is None:
        pytest.skip(live_tf.UNAVAILABLE)
    got = []
    harness.start()
    harness.feeder.create_subscription(live_tf.TFMessage, live_tf.TF_STATIC_TOPIC, got.append,
                                       live_tf.tf_static_qos())
    harness.wait(lambda: got, what='/tf_static')
    (msg,) = got
    frames = {t.child_frame_id: t for t in msg.transforms}
    assert set(frames) == {'cam0_optical', 'cam1_optical', 'cam2_optical'}
    for i, cam in enumerate(harness.scene.cameras):
        t = frames[f'cam{i}_optical']
        assert t.header.frame_id == 'world'
        v = t.transform.translation
        np.testing.assert_allclose([v.x, v.y, v.z], cam.center_in_world, atol=1e-9)
        q = t.transform.rotation
        from scipy.spatial.transform import Rotation

        R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        np.testing.assert_allclose(R, cam.world2cam_R.T, atol=1e-9)


@pytest.mark.ros
def test_the_fused_cameras_go_out_as_a_rig_once_set_up(harness):
    """/occupancy/cameras (latched): the rig file's YAML of the fused cameras, in the fusion's
    order, for the tracker's silhouettes; a subscriber that comes later still gets it."""
    from std_msgs.msg import String

    from occ_msgs_py import topics
    from occ_msgs_py.node_util import latched_qos
    from occ_msgs_py.rig import rig_from_dict

    got = []
    harness.start()
    harness.feeder.create_subscription(String, topics.OCCUPANCY_CAMERAS_TOPIC, got.append,
                                       latched_qos())
    harness.wait(lambda: got, what=topics.OCCUPANCY_CAMERAS_TOPIC)
    (msg,) = got
    cameras = rig_from_dict(yaml.safe_load(msg.data))
    assert [c.name for c in cameras] == [c.name for c in harness.scene.cameras]
    for back, cam in zip(cameras, harness.scene.cameras, strict=True):
        np.testing.assert_allclose(back.projection_matrix, cam.projection_matrix, atol=1e-9)
        assert (back.width, back.height) == (cam.width, cam.height)


@pytest.mark.ros
@pytest.mark.parametrize('harness', [{'work_queue_size': 1}], indirect=True)
def test_a_slow_fusion_skips_the_older_sets_fuses_the_newest_and_counts_every_frame(harness):
    import threading

    harness.start()
    node = harness.node
    release = threading.Event()
    fuse = node.fusion.fuse

    def slow_fuse(items):          # the fusion of frame 0 takes until released
        assert release.wait(20)
        return fuse(items)

    node.fusion.fuse = slow_fuse
    try:    # released whatever happens: a fusion thread left blocked outlives the node
        harness.publish_frame(0, settle=False)
        harness.wait(lambda: node._work.waiting == 0, what='frame 0 taken by the fusion thread')
        for f in range(1, 6):           # frames 1-5 arrive while frame 0 is fused
            harness.publish_frame(f, settle=False)
        harness.publish_frame(6, cameras=(0, 1), settle=False)   # frame 6: cam2's image lost
        harness.publish_frame(7, settle=False)
        assert node._work.waiting == 1  # one set waits, however many came: the newest
    finally:
        release.set()
    harness.wait(lambda: len(harness.points) == 2, what='the two fused sets')
    assert node.wait_idle(10)
    harness.wait(lambda: int(harness.diag_values()['sets_fused']) == 2, what='diagnostics')
    # frame 0 (being fused) and the newest, frame 7; 1-5 skipped, 6 incomplete
    assert harness.stamps(harness.points) == [T0_NS, T0_NS + 7 * PERIOD_NS]
    values = harness.diag_values()
    assert int(values['sets_skipped']) == 5
    assert int(values['frames_incomplete']) == 1
    assert int(values['sets_waiting']) == 0
    counted = sum(int(values[k]) for k in ('sets_fused', 'sets_skipped', 'frames_incomplete',
                                           'sets_too_few_cameras', 'sets_waiting'))
    assert counted == 8


@pytest.mark.ros
@pytest.mark.parametrize('harness', [{'work_queue_size': 1, 'pace_topic': 'joint_states',
                                      'pace_window': 1, 'pace_timeout': 30.0}], indirect=True)
def test_with_a_pace_topic_the_fusion_waits_for_the_answer_and_fuses_the_newest(harness):
    from sensor_msgs.msg import JointState

    from occ_msgs_py.conversions import ns_to_stamp

    answers = harness.feeder.create_publisher(JointState, '/joint_states', 10)
    node = harness.node
    harness.start()
    harness.wait(lambda: node._pace_sub.get_publisher_count() > 0, what='the answer topic')
    harness.publish_frame(0, settle=False)
    harness.wait(lambda: len(harness.points) == 1, what='frame 0 fused')
    for f in range(1, 4):           # no answer to frame 0 yet: these wait, the newest kept
        harness.publish_frame(f, settle=False)
    harness.wait(lambda: node._work.waiting == 1 and node._work.skipped == 2,
                 what='frames 1 and 2 skipped, 3 waiting')
    assert len(harness.points) == 1
    msg = JointState()
    msg.header.stamp = ns_to_stamp(T0_NS)       # the tracker finished frame 0
    answers.publish(msg)
    harness.wait(lambda: len(harness.points) == 2, what='frame 3 fused after the answer')
    assert harness.stamps(harness.points) == [T0_NS, T0_NS + 3 * PERIOD_NS]
    assert node._work.gate_timeouts == 0


FOLLOW = {'grid_mode': 'follow', 'voxel_size': 0.05, 'follow_box_size': [1.0, 1.0],
          'follow_height': 2.0, 'follow_min_voxels': 20, 'follow_search_period': 2}


@pytest.mark.ros
@pytest.mark.parametrize('harness', [FOLLOW], indirect=True)
def test_follow_mode_publishes_the_box_around_the_person_and_the_search_cells(harness):
    from occ_msgs_py.conversions import pointcloud2_to_array

    harness.start()
    for f in range(3):
        harness.publish_frame(f)
    harness.wait(lambda: len(harness.points) == 3 and len(harness.coarse_points) >= 2,
                 what='points and coarse points')
    assert harness.grids == [] and harness.infos == []   # fixed grid mode only
    pts = pointcloud2_to_array(harness.points[-1])
    xyz = np.stack([pts['x'], pts['y'], pts['z']], 1).astype(np.float64)
    assert len(pts) > 200
    # the sphere's voxels, and the phantom volume three cameras leave around it
    assert np.mean(harness.scene.contains(xyz)) > 0.5
    assert np.all(np.abs(xyz - [0.0, 0.0, 1.0]).max(axis=1) < 0.8)
    values = harness.diag_values()
    assert values['grid_mode'] == 'follow'
    box_min = np.array(values['box_min'].split(','), dtype=float)
    box_max = np.array(values['box_max'].split(','), dtype=float)
    np.testing.assert_allclose(box_max[:2] - box_min[:2], 1.0, atol=0.11)
    # the box holds the sphere (radius 0.3 m at the origin), its edge included: the box snaps to
    # whole 0.1 m coarse cells, and where the noise puts the person's centre decides whether an
    # edge lands on the sphere's (a clean clone gave box_min -0.3, -0.8)
    assert np.all(box_min[:2] <= -0.3 + 1e-6) and np.all(box_max[:2] >= 0.3 - 1e-6)
    assert int(values['refined_cells']) > 0
    # search frames (0 and 2): 0.2 m cells over the capture volume, at least the sphere's
    coarse = pointcloud2_to_array(harness.coarse_points[-1])
    cxyz = np.stack([coarse['x'], coarse['y'], coarse['z']], 1)
    assert len(coarse) > 0 and np.all(coarse['probability'] > 0.5)
    assert np.min(np.linalg.norm(cxyz - [0.0, 0.0, 1.0], axis=1)) < 0.2


@pytest.mark.ros
def test_camera_dropout_fuses_the_others_and_takes_it_back(harness):
    harness.start()
    for f in range(3):
        harness.publish_frame(f)
    for f in range(3, 9):  # cam2 stops
        harness.publish_frame(f, cameras=(0, 1))
    assert harness.node.sync.active == (True, True, False)
    for f in range(9, 12):  # cam2 returns
        harness.publish_frame(f)
    harness.wait(lambda: len(harness.grids) == 12 and sum(
        d.status[0].values[0].value == 'running' for d in harness.diags) == 12,
        what='12 grids and their diagnostics')
    assert harness.stamps(harness.grids) == [T0_NS + f * PERIOD_NS for f in range(12)]
    assert harness.node.dropout_events == 1 and harness.node.return_events == 1  # said once
    by_stamp = {}
    for d in harness.diags:
        values = {kv.key: kv.value for kv in d.status[0].values}
        if values['state'] == 'running':
            by_stamp[harness.stamps([d])[0]] = values
    fused = [by_stamp[T0_NS + f * PERIOD_NS]['cameras_fused'] for f in range(12)]
    # Frames 3-4 waited for cam2 until its timeout (0.25 s of stamps), then went out without it;
    # frame 9 went out before cam2's first image back arrived (it came last), which took it back.
    assert fused == ['cam0,cam1,cam2'] * 3 + ['cam0,cam1'] * 7 + ['cam0,cam1,cam2'] * 2
    assert by_stamp[T0_NS + 5 * PERIOD_NS]['cameras_absent'] == 'cam2'
    assert by_stamp[T0_NS + 11 * PERIOD_NS]['cameras_absent'] == ''
    # The sets really were fused from two views: with the voxel prior of 0.1, two cameras give
    # less evidence than three, so fewer voxels pass 0.5 -- but the sphere's centre still does.
    occupied = [int(by_stamp[T0_NS + f * PERIOD_NS]['occupied_voxels']) for f in range(12)]
    assert max(occupied[3:10]) < min(occupied[:3] + occupied[10:])
    from occ_msgs_py.conversions import pointcloud2_to_array, pointcloud2_xyz

    for cloud in harness.points[3:10]:
        xyz = pointcloud2_xyz(cloud)
        assert np.min(np.linalg.norm(xyz - [0.0, 0.0, 1.0], axis=1)) < 0.1
    # the clouds say from how many cameras: cam2's absence is in every voxel's count
    views = [int(pointcloud2_to_array(c)['cameras'].max()) for c in harness.points]
    assert views == [3] * 3 + [2] * 7 + [3] * 2


@pytest.mark.ros
def test_bad_images_are_rejected_with_the_topic_named_and_fusion_goes_on(harness, capfd):
    from occ_msgs_py.conversions import numpy_to_image

    harness.start()
    good = harness.scene.render(harness.rng)
    small = numpy_to_image(np.zeros((30, 40, 3), np.uint8), 'rgb8', T0_NS)
    odd = numpy_to_image(np.zeros((120, 160), np.uint16), 'mono16', T0_NS)
    truncated = numpy_to_image(good[1], 'rgb8', T0_NS)
    truncated.height = 121  # data no longer height * step
    for bad in (small, odd, truncated):
        harness.publish_frame(0, cameras=(1,), images=[None, bad, None])
    harness.publish_frame(0, cameras=(0, 2), images=good)
    assert harness.node.rejected == [0, 3, 0]
    # each kind of problem is said, not only the first one of the camera
    err = capfd.readouterr().err
    assert '40x30, the camera is 160x120' in err
    assert 'cannot convert encoding "mono16"' in err
    assert 'expected height*step' in err
    harness.publish_frame(1)
    harness.wait(lambda: harness.grids, what='a grid')
    assert harness.stamps(harness.grids) == [T0_NS + PERIOD_NS]  # frame 0 lacked cam1
    assert harness.diag_values()['rejected_images'] == '3'


@pytest.mark.ros
@pytest.mark.parametrize('harness', [{'input_mode': 'silhouettes'}], indirect=True)
def test_silhouette_input(harness):
    from sensor_msgs.msg import Image

    from occ_fusion.node import grid_from_messages
    from occ_msgs_py import topics
    from occ_msgs_py.conversions import model_to_camera_info, numpy_to_image
    from occ_msgs_py.node_util import reliable_qos

    harness.image_pubs = [harness.feeder.create_publisher(Image, topics.silhouette_topic(i),
                                                          reliable_qos(20)) for i in range(3)]
    harness.wait(lambda: all(p.get_subscription_count() > 0
                             for p in harness.image_pubs + harness.info_pubs), what='discovery')
    for i, cam in enumerate(harness.scene.cameras):
        harness.info_pubs[i].publish(model_to_camera_info(cam))
    harness.wait(lambda: harness.node.ready, what='ready without a background')
    sil = [numpy_to_image(s.astype(np.uint8) * 255, 'mono8', T0_NS)
           for s in harness.scene.silhouettes()]
    harness.publish_frame(0, images=sil)
    harness.wait(lambda: harness.grids and harness.infos, what='a grid')
    prob, grid = grid_from_messages(harness.grids[0], harness.infos[0])
    inside, far = _inside_outside(harness, prob, grid)
    assert inside.min() > 0.9 and np.mean(far > 0.5) < 0.2


@pytest.mark.ros
def test_out_of_range_and_mistyped_parameters_are_refused(context):
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    from occ_fusion.node import FusionNode

    for bad, exc in (({'publish_threshold': 1.5}, InvalidParameterValueException),
                     ({'fusion.k': 4}, InvalidParameterValueException),
                     ({'voxel_size': 1}, InvalidParameterTypeException)):
        with pytest.raises(exc, match=next(iter(bad)).split('.')[-1]):
            FusionNode(context=context, parameter_overrides=overrides(**bad))
    with pytest.raises(ValueError, match='background_topics'):
        FusionNode(context=context, parameter_overrides=overrides(background_topics=['/x']))


@pytest.mark.ros
def test_grid_messages_round_trip():
    from occ_fusion.grid import GridSpec
    from occ_fusion.node import grid_from_messages, grid_info_message, grid_message

    rng = np.random.default_rng(3)
    grid = GridSpec([-1.0, -0.5, 0.0], [1.0, 0.5, 1.8], 0.02)
    prob = rng.random(grid.shape, dtype=np.float32)
    back, spec = grid_from_messages(grid_message(prob, 5), grid_info_message(grid))
    np.testing.assert_array_equal(back, prob)  # lossless
    assert spec.shape == grid.shape and spec.voxel_size == grid.voxel_size
    np.testing.assert_allclose(spec.min_xyz, grid.min_xyz, atol=0)
    np.testing.assert_allclose(spec.max_xyz, grid.max_xyz, atol=1e-12)


# -- a short bag, played by occ-replay in another process ------------------------------------------
def write_toy_bag(bag_dir, scene, rng, frames=4, background=3, first_ns=T0_NS):
    from occ_msgs_py import topics
    from occ_msgs_py.conversions import model_to_camera_info, numpy_to_image
    from occ_tools.bagio import AtomicBagWriter

    stamps = [first_ns + f * PERIOD_NS for f in range(frames)]
    with AtomicBagWriter(bag_dir) as bag:
        for i in range(len(scene.cameras)):
            bag.add_topic(topics.camera_info_topic(i), 'sensor_msgs/msg/CameraInfo')
            bag.add_topic(topics.background_topic(i), 'sensor_msgs/msg/Image')
            bag.add_topic(topics.image_topic(i), 'sensor_msgs/msg/Image')
        for i, cam in enumerate(scene.cameras):
            bag.write(topics.camera_info_topic(i), model_to_camera_info(cam, T0_NS // 2),
                      T0_NS // 2)
        for j, frames_j in enumerate(zip(*scene.background_frames(rng, n=background),
                                         strict=True)):
            # Half a second after the first message: the player's publishers and the node's
            # subscriptions have matched both ways by then (a publisher seeing its subscriber
            # does not mean the subscriber already accepts its samples).
            t = T0_NS // 2 + 5 * PERIOD_NS + j * PERIOD_NS
            for i, frame in enumerate(frames_j):
                bag.write(topics.background_topic(i), numpy_to_image(frame, 'rgb8', t), t)
        for t in stamps:
            for i, img in enumerate(scene.render(rng)):
                bag.write(topics.image_topic(i), numpy_to_image(img, 'rgb8', t), t)
    return stamps


@pytest.mark.ros
def test_node_end_to_end_on_a_short_bag(tmp_path, context, scene, ros_domain_id):
    from occ_fusion.node import grid_from_messages

    bag = tmp_path / 'toy'
    stamps = write_toy_bag(bag, *scene)
    h = Harness(context, scene)
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    proc = subprocess.Popen(
        [str(VENV_BIN / 'occ-replay'), 'play', str(bag), '--wait-subscribers', '10',
         '--reliable'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        h.wait(lambda: proc.poll() is not None, timeout=40, what='occ-replay to finish')
        out = proc.communicate(timeout=5)[0]
        assert proc.returncode == 0, out
        h.wait(lambda: len(h.grids) == len(stamps), timeout=5, what=f'every grid ({out})')
        assert h.stamps(h.grids) == stamps
        prob, grid = grid_from_messages(h.grids[-1], h.infos[0])
        inside, far = _inside_outside(h, prob, grid)
        assert inside.min() > 0.9 and np.mean(far > 0.5) < 0.2
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        h.close()


@pytest.mark.ros
def test_a_node_started_after_the_player_still_gets_calibration_and_every_background_frame(
        tmp_path, context, scene, ros_domain_id):
    """Start order does not matter: camera_info and the background frames are latched by the
    player (transient local, a history of every background frame), so a fusion node that starts
    once they have gone out learns its backgrounds from all of them and fuses what follows."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image

    from occ_msgs_py import topics
    from occ_msgs_py.node_util import sensor_qos, wait_for

    bag = tmp_path / 'toy'
    # 20 s of capture frames: the player (and with it the latched camera_info and background
    # frames) must outlive the late node's start, which under load (a fresh clone's first run,
    # DDS discovery, the kernels loaded) took more than the 4 s of 40 frames; the test ends
    # as soon as a grid is out (the player is killed then)
    stamps = write_toy_bag(bag, *scene, frames=200, background=3)
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    proc = subprocess.Popen(
        [str(VENV_BIN / 'occ-replay'), 'play', str(bag), '--wait-subscribers', '0'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    h = None
    try:
        # a probe sees the capture frames start: every background frame has gone out by then
        probe = rclpy.create_node('probe', context=context)
        seen = []
        probe.create_subscription(Image, topics.image_topic(0), seen.append, sensor_qos())
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(probe)
        assert wait_for(lambda: seen, 20.0, executor), 'the player published no capture frame'
        executor.shutdown()
        probe.destroy_node()
        h = Harness(context, scene)
        h.wait(lambda: h.node.ready, timeout=15, what='the late node to be ready')
        assert [h.node._backgrounds[i].num_frames for i in range(3)] == [3, 3, 3]
        h.wait(lambda: h.grids, timeout=15, what='a grid from the frames after the start')
        assert set(h.stamps(h.grids)) <= set(stamps)
        assert h.stamps(h.grids)[0] > stamps[0]
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
        if h is not None:
            h.close()


@pytest.mark.ros
@pytest.mark.parametrize('harness', [{'image_transport': 'compressed'}], indirect=True)
def test_compressed_images_from_a_driver_are_fused_like_raw_ones(harness):
    """image_transport: compressed reads sensor_msgs/CompressedImage on <topic>/compressed; a
    lossless PNG gives the very grid the raw images give."""
    import cv2
    from sensor_msgs.msg import CompressedImage

    from occ_fusion.node import grid_from_messages
    from occ_msgs_py import topics
    from occ_msgs_py.conversions import ns_to_stamp
    from occ_msgs_py.node_util import reliable_qos

    h = harness
    h.image_pubs = [h.feeder.create_publisher(CompressedImage,
                                              topics.image_topic(i) + '/compressed',
                                              reliable_qos(20)) for i in range(3)]
    h.start()
    images = h.scene.render(h.rng)
    msgs = []
    for img in images:
        ok, png = cv2.imencode('.png', img[..., ::-1])
        assert ok
        msgs.append(CompressedImage(format='rgb8; png compressed bgr8', data=png.tobytes()))
        msgs[-1].header.stamp = ns_to_stamp(T0_NS)
    h.publish_frame(0, images=msgs)
    h.wait(lambda: h.grids, what='a grid from compressed images')
    assert h.stamps(h.grids) == [T0_NS]
    prob, grid = grid_from_messages(h.grids[-1], h.infos[0])
    fused = h.node.fusion.fuse(images)
    np.testing.assert_allclose(prob, fused, atol=1e-6)
    inside, far = _inside_outside(h, prob, grid)
    assert inside.min() > 0.9 and np.mean(far > 0.5) < 0.2


# -- real cameras: camera_info QoS, extrinsics, a camera that cannot be used ----------------------
def _start_with_infos(h, infos, extra_spin=0.0):
    """Calibration (``infos[i]`` per camera, None = none) and background, as Harness.start."""
    from occ_msgs_py.conversions import numpy_to_image

    pubs = h.info_pubs + h.bg_pubs + h.image_pubs
    h.wait(lambda: all(p.get_subscription_count() > 0 for p in pubs), what='discovery')
    for i, info in enumerate(infos):
        if info is not None:
            h.info_pubs[i].publish(info)
    for j, frames in enumerate(zip(*h.scene.background_frames(h.rng, n=3), strict=True)):
        for i, frame in enumerate(frames):
            h.bg_pubs[i].publish(numpy_to_image(frame, 'rgb8', T0_NS - 10 * PERIOD_NS
                                                + j * PERIOD_NS))


@pytest.mark.ros
@pytest.mark.parametrize('qos_name', ['reliable_qos', 'sensor_qos', 'latched_qos'])
def test_camera_info_from_any_publisher_qos_is_accepted(context, scene, qos_name):
    """A driver's camera_info publisher may be reliable, best effort or transient local: the
    node's subscriptions match all three (today's reliable + transient-local one refused two)."""
    from sensor_msgs.msg import CameraInfo

    from occ_msgs_py import node_util, topics
    from occ_msgs_py.conversions import model_to_camera_info

    h = Harness(context, scene)
    try:
        qos = getattr(node_util, qos_name)()
        h.info_pubs = [h.feeder.create_publisher(CameraInfo, topics.camera_info_topic(i), qos)
                       for i in range(3)]
        _start_with_infos(h, [model_to_camera_info(c, stamp=T0_NS - PERIOD_NS)
                              for c in scene[0].cameras])
        h.wait(lambda: h.node.ready, what=f'the node to accept {qos_name} camera_info')
        assert not h.node._excluded
    finally:
        h.close()


@pytest.mark.ros
@pytest.mark.parametrize('harness', [{'start_grace': 0.5}], indirect=True)
def test_a_camera_without_a_pose_or_with_a_bad_calibration_is_left_out(harness):
    """cam1's camera_info is a driver's (P = K'[I|0] in its optical frame: no pose in the
    world), cam2's has a zero K: both are named and left out, and -- with min_cameras 1 -- cam0
    still gives grids (one bad camera_info no longer stops the rig)."""
    from occ_msgs_py.conversions import model_to_camera_info

    h = harness
    cams = h.scene.cameras
    infos = [model_to_camera_info(c, stamp=T0_NS - PERIOD_NS) for c in cams]
    infos[1].header.frame_id = 'cam1_optical_frame'
    infos[2].k = [0.0] * 9
    _start_with_infos(h, infos)
    assert h.node.min_cameras == 2          # half of 3, rounded up
    from occ_msgs_py.conversions import numpy_to_image

    for frame in range(15):                 # capture images run; after start_grace cam2 goes
        for i, img in enumerate(h.scene.render(h.rng)):
            h.image_pubs[i].publish(numpy_to_image(img, 'rgb8', T0_NS + frame * PERIOD_NS))
        end = time.monotonic() + 0.1
        while time.monotonic() < end:
            h.executor.spin_once(timeout_sec=0.01)
    h.wait(lambda: set(h.node._excluded) == {1, 2}, what='cam1 and cam2 left out')
    h.wait(lambda: h.diags and h.diag_values()['cameras_excluded'] == 'cam1,cam2',
           what='the waiting diagnostics')
    assert not h.node.ready                 # one usable camera < min_cameras 2: still waiting
    assert set(h.node._excluded) == {1, 2}
    assert 'not the fixed frame' in h.node._excluded[1], h.node._excluded[1]
    assert 'K is singular' in h.node._excluded[2]
    values = h.diag_values()
    assert values['state'] == 'waiting' and 'min_cameras' in h.diags[-1].status[0].message


@pytest.mark.ros
@pytest.mark.parametrize('harness', [{'start_grace': 1.0, 'min_cameras': 2}], indirect=True)
def test_drivers_cameras_are_placed_by_the_rigs_tf_static(harness):
    """Camera drivers: camera_info in each camera's optical frame, P = K'[I|0], and the rig's
    /tf_static (world -> rig -> camN_link -> camN_optical_frame, as a URDF and
    robot_state_publisher give it). cam0 and cam1 are placed by it exactly; cam2's frame is
    not on /tf_static, so after start_grace it is left out, saying which frames were heard."""
    from scipy.spatial.transform import Rotation

    from occ_msgs_py import tf as live_tf
    from occ_msgs_py.conversions import model_to_camera_info, numpy_to_image

    if live_tf.TFMessage is None:
        pytest.skip(live_tf.UNAVAILABLE)
    h = harness
    cams = h.scene.cameras
    infos, transforms = [], []
    rig_t, rig_R = np.array([0.5, -0.2, 0.0]), Rotation.from_euler('z', 0.7).as_matrix()
    transforms.append(('world', 'rig', rig_t, rig_R))
    optical = Rotation.from_euler('xyz', [-np.pi / 2, 0, -np.pi / 2]).as_matrix()
    for i, c in enumerate(cams):
        info = model_to_camera_info(c, stamp=T0_NS - PERIOD_NS)
        info.header.frame_id = f'cam{i}_optical_frame'
        K = c.K
        info.p = [K[0, 0], K[0, 1], K[0, 2], 0.0, 0.0, K[1, 1], K[1, 2], 0.0, 0.0, 0.0, 1.0,
                  0.0]
        infos.append(info)
        # the camera's optical frame in world, split into rig -> link -> optical
        R_wc, t_wc = c.world2cam_R.T, c.center_in_world
        R_link = R_wc @ optical.T                       # link: x forward, z up (REP 103)
        R_rl, t_rl = rig_R.T @ R_link, rig_R.T @ (t_wc - rig_t)
        if i < 2:
            transforms += [('rig', f'cam{i}_link', t_rl, R_rl),
                           (f'cam{i}_link', f'cam{i}_optical_frame', np.zeros(3), optical)]
    pub = h.feeder.create_publisher(live_tf.TFMessage, live_tf.TF_STATIC_TOPIC,
                                    live_tf.tf_static_qos())
    pub.publish(live_tf.transforms_message(transforms, T0_NS))
    _start_with_infos(h, infos)
    h.wait(lambda: h.node._models[0] is not None and h.node._models[1] is not None,
           what='cam0 and cam1 placed by /tf_static')
    for i in (0, 1):
        np.testing.assert_allclose(h.node._models[i].world2cam_R, cams[i].world2cam_R,
                                   atol=1e-9)
        np.testing.assert_allclose(h.node._models[i].world2cam_t, cams[i].world2cam_t,
                                   atol=1e-9)
    assert h.node._models[2] is None
    for frame in range(20):                 # capture images; after start_grace cam2 goes
        for i, img in enumerate(h.scene.render(h.rng)):
            h.image_pubs[i].publish(numpy_to_image(img, 'rgb8', T0_NS + frame * PERIOD_NS))
        end = time.monotonic() + 0.1
        while time.monotonic() < end:
            h.executor.spin_once(timeout_sec=0.01)
    h.wait(lambda: 2 in h.node._excluded, what='cam2 left out')
    why = h.node._excluded[2]
    assert "'cam2_optical_frame'" in why and 'cam1_optical_frame' in why, why
    h.wait(lambda: h.node.ready and h.points, what='grids from cam0 and cam1')


@pytest.mark.ros
@pytest.mark.parametrize('harness', [{'start_grace': 0.5, 'min_cameras': 2}], indirect=True)
def test_the_good_cameras_start_without_the_bad_one_and_small_sets_are_not_fused(harness):
    from occ_msgs_py.conversions import model_to_camera_info

    h = harness
    infos = [model_to_camera_info(c, stamp=T0_NS - PERIOD_NS) for c in h.scene.cameras]
    infos[2].k = [float('nan')] * 9
    _start_with_infos(h, infos)
    frame = 0
    while not h.node.ready and frame < 60:
        h.publish_frame(frame)
        frame += 1
    assert h.node.ready and set(h.node._excluded) == {2}
    assert h.node._fused_cams == [0, 1]
    h.wait(lambda: h.grids and h.diag_values()['state'] == 'running',
           what='grids from the two good cameras and their diagnostics')
    values = h.diag_values()
    assert values['cameras_fused'] == 'cam0,cam1' and values['cameras_excluded'] == 'cam2'
    # cam1 goes silent past camera_timeout (0.25 s): the sets of cam0 alone (1 < min_cameras 2)
    # are dropped and counted, not fused into a wrong person
    alone = [frame + 5 + k for k in range(6)]
    for f in alone:
        h.publish_frame(f, cameras=[0])
    assert h.node.too_few_cameras >= 3
    assert not set(h.stamps(h.grids)) & {T0_NS + f * PERIOD_NS for f in alone}
    h.wait(lambda: h.diag_values()['sets_too_few_cameras'] == str(h.node.too_few_cameras),
           what='the count in the diagnostics')


@pytest.mark.ros
def test_two_rigs_in_two_namespaces_do_not_cross(tmp_path, context, scene, ros_domain_id):
    """Topics resolve in the node's namespace: a player and a fusion node in /lab1, another
    pair in /lab2, side by side in one domain; each grid carries its own bag's stamps only."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2

    from occ_fusion.node import FusionNode
    from occ_msgs_py.conversions import stamp_to_ns
    from occ_msgs_py.node_util import reliable_qos

    firsts = {'/lab1': T0_NS, '/lab2': T0_NS + 100 * PERIOD_NS}
    relative = {'image_topics': [f'cam{i}/image_raw' for i in range(3)]}
    nodes, grids, procs = {}, {ns: [] for ns in firsts}, []
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id))
    stamps = {}
    try:
        for ns, first in firsts.items():
            bag = tmp_path / ns.strip('/')
            stamps[ns] = write_toy_bag(bag, *scene, frames=3, first_ns=first)
            nodes[ns] = FusionNode(context=context, namespace=ns,
                                   parameter_overrides=overrides(**relative))
            executor.add_node(nodes[ns])
            probe.create_subscription(
                PointCloud2, f'{ns}/occupancy/grid',
                lambda m, ns=ns: grids[ns].append(stamp_to_ns(m.header.stamp)), reliable_qos(50))
        executor.add_node(probe)
        for ns in firsts:
            procs.append(subprocess.Popen(
                [str(VENV_BIN / 'occ-replay'), 'play', str(tmp_path / ns.strip('/')),
                 '--reliable', '--wait-subscribers', '20', '--ros-args', '-r', f'__ns:={ns}'],
                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not all(
                len(grids[ns]) == len(stamps[ns]) for ns in firsts):
            executor.spin_once(timeout_sec=0.05)
        outs = [p.communicate(timeout=30)[0] for p in procs]
        assert nodes['/lab1'].points_pub.topic_name == '/lab1/occupancy/points'
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        executor.shutdown()
        for node in nodes.values():
            node.destroy_node()
        probe.destroy_node()
    for ns in firsts:
        assert grids[ns] == stamps[ns], (ns, grids, outs)


@pytest.mark.parametrize('command,code', [('occ-fusion', 1), ('blob-tracker', 2)])
def test_a_missing_or_broken_params_file_is_one_line(tmp_path, command, code):
    """rcl's 13-line RCLError traceback becomes one line naming the file (no ROS started)."""
    for path, text in ((tmp_path / 'missing.yaml', None), (tmp_path / 'bad.yaml', ': [\n')):
        if text is not None:
            path.write_text(text)
        proc = subprocess.run([str(VENV_BIN / command), '--ros-args', '--params-file',
                               str(path)], capture_output=True, text=True, timeout=60)
        assert proc.returncode == code
        err = proc.stderr.strip()
        assert len(err.splitlines()) == 1 and str(path) in err and 'Traceback' not in err, err


@pytest.mark.ros
def test_node_on_sim_time_reports_waiting_in_sim_time_and_stamps_outputs_with_the_images(
        context, scene):
    """``-p use_sim_time:=true`` with a /clock publisher (as occ-replay plays a bag): the node's
    diagnostics while it waits carry /clock's time, not the wall clock's, and its outputs keep
    the images' stamps."""
    from rosgraph_msgs.msg import Clock

    from occ_msgs_py import topics
    from occ_msgs_py.conversions import ns_to_stamp
    from occ_msgs_py.node_util import reliable_qos

    sim0 = 500_000_000_000      # 500 s: far from both the image stamps and the wall clock
    h = Harness(context, scene, use_sim_time=True)
    try:
        assert h.node.get_parameter('use_sim_time').value is True
        clock_pub = h.feeder.create_publisher(Clock, topics.CLOCK_TOPIC, reliable_qos(10))
        h.wait(lambda: clock_pub.get_subscription_count() > 0, what='the node to hear /clock')
        sent = []

        def tick():
            # 0.1 s of sim time per spin: the node's 2 s waiting report comes after 20 ticks
            sent.append(sim0 + len(sent) * 100_000_000)
            clock_pub.publish(Clock(clock=ns_to_stamp(sent[-1])))
            return any(h.diag_values(i)['state'] == 'waiting' for i in range(len(h.diags)))

        h.wait(tick, what='a waiting diagnostics')
        waiting = [d for i, d in enumerate(h.diags) if h.diag_values(i)['state'] == 'waiting']
        stamp = h.stamps(waiting)[0]
        assert sim0 <= stamp <= sent[-1], (stamp, sim0, sent[-1])
        assert sim0 <= h.node.get_clock().now().nanoseconds <= sent[-1]
        h.start()
        h.publish_frame(0)
        h.wait(lambda: h.grids, what='a grid')
        assert h.stamps(h.grids) == [T0_NS]
        running = [d for i, d in enumerate(h.diags) if h.diag_values(i)['state'] == 'running']
        assert h.stamps(running) == [T0_NS]
    finally:
        h.close()
