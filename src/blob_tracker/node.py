"""``blob-tracker``: the ROS 2 node around :class:`blob_tracker.tracker.Tracker`.

Glue only: it turns the fusion node's occupied voxels into numpy arrays, calls
``Tracker.update`` and turns the :class:`~blob_tracker.tracker.TrackResult` back into messages.
Every output of a frame carries the input cloud's ``header.stamp`` (the images' capture stamp)
and its frame (``world``).

Subscribes
----------
``/occupancy/points`` (``input_topic``; sensor_msgs/PointCloud2)
    Occupied voxel centres ``x, y, z`` (float32, m) and, when present, ``probability`` (float32
    in [0, 1]): the weight of each voxel in EM. A cloud without a probability field weighs every
    point 1. With a ``cameras`` field (uint8, how many fused cameras see each voxel: the fusion
    node's), a grid none of whose voxels ``min_cameras`` cameras see is refused, not tracked:
    state ``refused`` in the diagnostics, counted as ``grids_too_few_cameras``, and a "no
    person" joint state; the tracker keeps its state, as for a frame that never came. Reliable
    by default (offline runs must not drop); ``input_reliable: false`` makes it
    best effort for live use. The callback only hands the cloud to the tracking thread
    (:class:`occ_msgs_py.worker.NewestWork`); at most ``work_queue_size`` clouds wait, and when
    the fusion publishes faster than the tracker tracks, a new cloud pushes out the oldest
    waiting one, which is skipped and counted (``frames_skipped`` in the diagnostics, a
    throttled warning): live, the tracker works on the newest grid, never behind a queue.
    Every cloud received is tracked (``frames``) or skipped. With ``skip_stale: false``
    (lossless, a paced player) the callback waits for room instead: every cloud, in order.
``/occupancy/cameras`` (``cameras_topic``; std_msgs/String, reliable, transient local)
    The cameras the grid was fused from, as a rig file's YAML (the fusion node publishes it
    once set up): from the next cloud on, the arm check renders the grid's silhouettes in them
    (``tracker.arm_silhouette_weight``, :mod:`blob_tracker.silhouette`); ``silhouette_cameras``
    in the diagnostics counts them. Until it comes (or with ``cameras_topic`` empty) the arm
    check goes without; a message that is no rig is logged as an error and changes nothing.

Publishes (one message of each per input cloud, in this order)
--------------------------------------------------------------
``/skeleton/keypoints`` (sensor_msgs/PointCloud2)
    The 15 keypoints of :data:`occ_msgs_py.topics.KEYPOINT_NAMES`, in that order, world frame,
    m: fields ``x, y, z`` (float32) and ``keypoint`` (uint8, the index into KEYPOINT_NAMES, so a
    consumer that filters points still knows which is which). A PointCloud2 rather than a
    MarkerArray or a PoseArray because it is the standard message for "N named 3D points" that
    every viewer (RViz, Foxglove) draws and that stays a flat float array for numpy. Width 0
    when there is no pose (no person yet).
``/skeleton/markers`` (visualization_msgs/MarkerArray)
    Namespace ``bones`` id 0 (LINE_LIST, one segment per non-zero-length bone), ``joints`` id 0
    (SPHERE_LIST at the joint end points and the root), ``blobs`` id ``i`` (one SPHERE per
    blob, scaled and oriented by its covariance's eigen-decomposition: semi-axes
    ``marker_sigma`` standard deviations along the eigenvectors). Ids are stable, so viewers
    update in place. On the frame where the tracker (re)initialised, the array starts with a
    DELETEALL marker; when the person is lost (no pose) one DELETEALL clears the view.
``/skeleton/diagnostics`` (diagnostic_msgs/DiagnosticArray)
    One status ``blob_tracker: tracking`` with level OK (tracking), WARN (searching, lost) or
    ERROR (the tracker raised: a bug, logged with its traceback); message = the state; values:
    ``state``, ``fit_quality``, ``reinitialised``, ``points``, ``frames``, ``frames_lost``,
    ``frames_skipped``, ``grids_too_few_cameras``, ``grid_cameras`` (the most fused cameras
    that see a voxel of the last grid; ``unknown`` without a ``cameras`` field),
    ``reinitialisations``, ``node_ms`` (callback wall time) and ``<stage>_ms`` for every entry
    of ``TrackResult.timings_ms`` (``em_ms``, ``goals_ms``, ``ik_ms``, ``realign_ms``,
    ``total_ms``...).
``/joint_states`` (sensor_msgs/JointState), published last
    The root as six virtual joints ``root_x``, ``root_y``, ``root_z`` (m, world) and
    ``root_roll``, ``root_pitch``, ``root_yaw`` (rad, fixed-axis XYZ, REP 103), then the model's
    joint angles (rad), through the tracker's causal pose filter (``tracker.pose_filter``,
    ``tracker.filter_space``, :mod:`blob_tracker.smoothing`; the keypoints and bones are those
    of this pose):
    :func:`blob_tracker.joint_state.joint_state_to_pose` rebuilds the full pose from this one
    message (with the model of ``/skeleton/model``). With no pose, a
    JointState with empty ``name`` and ``position`` says "frame processed, no person" --
    published last so that a player pacing on ``/joint_states`` (``occ-replay play
    --pace-topic``) knows every output of the frame is out.
``/skeleton/model`` (std_msgs/String, reliable, transient local)
    The skeleton model in use (skeleton_ik YAML, the subject's estimated bone lengths after
    automatic initialisation), republished when it changes: with the joint states it gives the
    keypoints and bones (``forward_kinematics``).
``/robot_description`` (std_msgs/String, reliable, transient local)
    The same subject as a URDF (:mod:`blob_tracker.robot_model`), republished with the model:
    its joints are the names of ``/joint_states`` (the six root joints as a floating chain from
    ``world``), so robot_state_publisher, RViz's RobotModel and Foxglove's URDF display show
    the tracked skeleton with the calibrated dimensions.
``/tf`` (tf2_msgs/TFMessage, reliable, depth 100; ``publish_tf``, when tf2_msgs imports)
    Per frame with a pose, before the joint states: the world pose of every link of that URDF
    (``root`` and one ``<joint>_link`` per joint; the virtual root chain left out), stamped with
    the frame, so a TF viewer shows the skeleton without robot_state_publisher.

Parameters
----------
See :mod:`blob_tracker.params` and the ``blob_tracker`` section of ``config/occ_mocap.yaml``:
``ros2 run``-style ``--ros-args --params-file config/occ_mocap.yaml``.
"""

from __future__ import annotations

import sys
import time
import traceback

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from blob_tracker.messages import (
    cloud_to_occupancy,
    diagnostics_message,
    joint_state_message,
    keypoints_message,
    markers_cdr,
    model_yaml,
)
from blob_tracker.params import (
    NODE_NAME,
    TRACKER_PREFIX,
    TrackerNodeConfig,
    tracker_param_meta,
    tracker_params_from_values,
)
from blob_tracker.robot_model import link_poses, model_to_urdf
from blob_tracker.silhouette import Views
from blob_tracker.tracker import Tracker, TrackerParams
from blob_tracker.warm import warm_start
from occ_msgs_py import tf, topics
from occ_msgs_py.camera import CalibrationError
from occ_msgs_py.conversions import stamp_to_ns
from occ_msgs_py.node_util import (
    LogThrottle,
    declare_dataclass,
    finish,
    init_ros,
    latched_qos,
    publisher_events,
    read_dataclass,
    reliable_qos,
    sensor_qos,
    spin,
    subscription_events,
    unknown_parameters,
)
from occ_msgs_py.rig import rig_from_dict
from occ_msgs_py.worker import NewestWork
from skeleton_ik.model import load_model

#: Errors of a bad parameter or file at start-up: one line on stderr and exit code 2.
STARTUP_ERRORS = (ValueError, OSError, ParameterException)


class BlobTrackerNode(Node):
    """Occupancy points in, skeleton out (see the module docstring). ``kwargs`` go to
    :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config: TrackerNodeConfig = read_dataclass(self, TrackerNodeConfig)
        values = declare_dataclass(self, TrackerParams, TRACKER_PREFIX,
                                   tracker_param_meta(TrackerParams))
        self.tracker_params: TrackerParams = tracker_params_from_values(values, TrackerParams)
        for line in unknown_parameters(self):
            self.get_logger().warning(line)
        cfg = self.config
        self.tracker = self._make_tracker(cfg)
        if cfg.warm_start:
            # before the publishers and the subscription: a paced player waits for our
            # joint_states publisher, so no cloud comes while this runs
            warm = warm_start(self.tracker_params, self.tracker.base_model)
            self.get_logger().info(f'warm start: kernels loaded, {warm["frames"]} frames of a '
                                   f'synthetic person tracked in {warm["seconds"]:.2f} s')
        reliable = reliable_qos(cfg.queue_depth)
        input_qos = reliable if cfg.input_reliable else sensor_qos(cfg.queue_depth)
        # relative names: they resolve in the node's namespace (two rigs side by side)
        rel = topics.relative
        # no event handlers: rclpy's executor walks them all on every message
        # (node_util.publisher_events)
        ev = {'event_callbacks': publisher_events()}
        self.keypoints_pub = self.create_publisher(PointCloud2, rel(topics.KEYPOINTS_TOPIC),
                                                   reliable, **ev)
        self.markers_pub = (self.create_publisher(MarkerArray,
                                                  rel(topics.SKELETON_MARKERS_TOPIC), reliable,
                                                  **ev)
                            if cfg.publish_markers else None)
        self.diag_pub = self.create_publisher(DiagnosticArray,
                                              rel(topics.TRACKER_DIAGNOSTICS_TOPIC), reliable,
                                              **ev)
        self.joint_pub = self.create_publisher(JointState, rel(topics.JOINT_STATES_TOPIC),
                                               reliable, **ev)
        self.model_pub = self.create_publisher(String, rel(topics.SKELETON_MODEL_TOPIC),
                                               latched_qos(), **ev)
        self.tf_pub = None
        if cfg.publish_tf and tf.TFMessage is not None:
            self.tf_pub = self.create_publisher(tf.TFMessage, tf.TF_TOPIC, tf.tf_qos(), **ev)
        elif cfg.publish_tf:
            self.get_logger().info(f'no {tf.TF_TOPIC} for the skeleton: {tf.UNAVAILABLE}')
        self.description_pub = self.create_publisher(String, rel(topics.ROBOT_DESCRIPTION_TOPIC),
                                                     latched_qos(), **ev)
        self.throttle = LogThrottle(5.0)
        self.counters = {'frames': 0, 'frames_lost': 0, 'reinitialisations': 0,
                         'bad_inputs': 0, 'grids_too_few_cameras': 0, 'grid_cameras': 'none',
                         'silhouette_cameras': 0}
        # Tracking runs on a thread of its own: the callback only hands the cloud over, so the
        # next cloud the tracker works on is the newest (a full queue skips its oldest, counted).
        self._work = NewestWork(self.on_points, size=cfg.work_queue_size, name='blob_tracker',
                                on_error=self._work_failed)
        self._block = not cfg.skip_stale
        self.subscription = self.create_subscription(
            PointCloud2, cfg.input_topic, self._take, input_qos,
            event_callbacks=subscription_events(self, cfg.input_topic))
        self.cameras_subscription = (self.create_subscription(
            String, cfg.cameras_topic, self._on_cameras, latched_qos(),
            event_callbacks=subscription_events(self, cfg.cameras_topic))
            if cfg.cameras_topic else None)
        self._markers_shown = False
        self._published_model = None
        self._last_state = None
        self._logged_subject = None         # the calibrated subject last logged
        self._publish_model()
        self.get_logger().info(
            f'tracking {self.subscription.topic_name} -> {self.joint_pub.topic_name}, '
            f'{self.keypoints_pub.topic_name}, {self.diag_pub.topic_name}'
            + (f', {self.markers_pub.topic_name}' if self.markers_pub else ''))

    def _make_tracker(self, cfg: TrackerNodeConfig) -> Tracker:
        """The tracker with ``model_file``'s model and, with ``pose_file``, its initial pose."""
        model = load_model(cfg.model_file) if cfg.model_file else None
        tracker = Tracker(self.tracker_params, model=model)
        if cfg.pose_file:
            tracker.load_initial(cfg.pose_file, cfg.blob_file or None)
            self.get_logger().info(f'initial pose from {cfg.pose_file}'
                                   + (f' and blobs from {cfg.blob_file}'
                                      if cfg.blob_file else ''))
        elif cfg.blob_file:
            raise ValueError('parameter blob_file needs pose_file as well')
        return tracker

    def _current_model(self):
        return getattr(self.tracker, 'model', None)

    def _publish_model(self):
        model = self._current_model()
        if model is None or model is self._published_model:
            return
        self.model_pub.publish(String(data=model_yaml(model)))
        self.description_pub.publish(String(data=model_to_urdf(model)))
        self._published_model = model

    def _on_cameras(self, msg: String) -> None:
        """The fused cameras (a rig file's YAML): the arm check renders the grid's silhouettes
        in them from the next frame on. A message that is no rig is said, and the cameras in
        use (or none) are kept."""
        topic = self.cameras_subscription.topic_name
        try:
            views = Views.from_cameras(rig_from_dict(yaml.safe_load(msg.data), source=topic))
        except (yaml.YAMLError, CalibrationError, ValueError) as exc:
            self.get_logger().error(f'{topic}: {exc}; the arm check keeps '
                                    + (f'the {self.tracker.views.count} cameras it had'
                                       if self.tracker.views is not None else 'going without'))
            return
        # one attribute, read once per frame by the tracking thread
        self.tracker.views = views
        self.counters['silhouette_cameras'] = views.count
        self.get_logger().info(f'{topic}: the arm check renders the silhouettes of '
                               f'{views.count} cameras ({", ".join(views.names)})')

    def _take(self, msg: PointCloud2) -> None:
        before = self._work.skipped
        self._work.put(msg, block=self._block)
        skipped = self._work.skipped
        if skipped > before:
            if self.throttle.ready('skipped'):
                self.get_logger().warning(
                    f'tracker slower than its input: skipping the older clouds, tracking the '
                    f'newest ({skipped} skipped so far; frames_skipped in the diagnostics)')

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until every queued cloud is tracked; False on timeout."""
        return self._work.wait_idle(timeout)

    def _work_failed(self, exc: BaseException) -> None:
        if self.context.ok():
            self.get_logger().error('tracking a cloud failed:\n'
                                    + ''.join(traceback.format_exception(exc)))

    def destroy_node(self):
        self._work.close()
        return super().destroy_node()

    def on_points(self, msg: PointCloud2):
        """One cloud's whole work: track, then publish every output (the worker calls it;
        a test may call it directly)."""
        t0 = time.perf_counter()
        stamp = msg.header.stamp
        frame_id = msg.header.frame_id or self.config.frame_id
        try:
            points, weights, views = cloud_to_occupancy(msg, self.config.min_probability)
        except ValueError as exc:
            self.counters['bad_inputs'] += 1
            if self.throttle.ready('input'):
                self.get_logger().error(f'{self.config.input_topic}: {exc} (frame skipped)')
            self._publish_failure(stamp, frame_id, t0, f'bad input: {exc}')
            return
        if views is not None and views.size:
            seen = int(views.max())
            self.counters['grid_cameras'] = seen
            if seen < self.config.min_cameras:
                self._refuse(stamp, frame_id, t0, seen)
                return
        else:
            self.counters['grid_cameras'] = 'unknown' if views is None else 'empty'
        try:
            result = self.tracker.update(points, weights, stamp_to_ns(stamp))
        except Exception as exc:  # a bug in the tracker: say it loudly, keep the node up
            self.get_logger().error(f'Tracker.update raised on frame '
                                    f'{stamp_to_ns(stamp) / 1e9:.3f} s:\n'
                                    + traceback.format_exc())
            self._publish_failure(stamp, frame_id, t0, repr(exc))
            return
        self._count(result, stamp)
        self._publish_model()
        self.keypoints_pub.publish(keypoints_message(
            result.keypoints if result.pose is not None else None, stamp, frame_id))
        if self.markers_pub is not None:
            self._publish_markers(result, stamp, frame_id)
        if self.tf_pub is not None and result.pose is not None:
            # CDR written directly and published raw, as the markers (0.1 against 0.4 ms)
            self.tf_pub.publish(tf.tf_message_cdr(
                [(frame_id, link, t, R) for link, (t, R)
                 in link_poses(self._current_model(), result.pose).items()],
                stamp_to_ns(stamp)))
        self.diag_pub.publish(diagnostics_message(result, stamp, self._counts(t0)))
        self.joint_pub.publish(joint_state_message(result.pose, self._current_model(), stamp,
                                                   frame_id))

    def _refuse(self, stamp, frame_id: str, t0: float, seen: int):
        """A grid from too few cameras: not tracked (the tracker's state is kept, as for a
        frame that never came), said in the diagnostics, and "no person" joint states."""
        self.counters['grids_too_few_cameras'] += 1
        why = (f'no voxel is seen by more than {seen} fused camera{"s" * (seen != 1)}, fewer '
               f'than min_cameras {self.config.min_cameras}')
        if self.throttle.ready('too few'):
            self.get_logger().warning(
                f'{self.subscription.topic_name}: grid at {stamp_to_ns(stamp) / 1e9:.3f} s '
                f'refused: {why} ({self.counters["grids_too_few_cameras"]} so far)')
        self.diag_pub.publish(diagnostics_message(None, stamp, self._counts(t0), refused=why))
        self.joint_pub.publish(joint_state_message(None, None, stamp, frame_id))

    def _publish_failure(self, stamp, frame_id: str, t0: float, error: str):
        """A frame without a result: the error in diagnostics, then "no person" joint states."""
        self.diag_pub.publish(diagnostics_message(None, stamp, self._counts(t0), error=error))
        self.joint_pub.publish(joint_state_message(None, None, stamp, frame_id))

    def _count(self, result, stamp):
        """Update the counters and log a change of state."""
        self.counters['frames'] += 1
        if result.state != 'tracking':
            self.counters['frames_lost'] += 1
        if result.reinitialised:
            self.counters['reinitialisations'] += 1
            model = self.tracker.model
            if model is not None:
                self.get_logger().info(
                    f'start ({self.tracker.start_kind}): a subject {model.height_m:.2f} m tall, '
                    f'at {stamp_to_ns(stamp) / 1e9:.3f} s')
        subject = self.tracker.subject
        if subject is not None and subject is not self._logged_subject:
            self._logged_subject = subject
            self.get_logger().info(
                f'subject calibrated at {stamp_to_ns(stamp) / 1e9:.3f} s: '
                + ', '.join(f'{limb.replace("_", " ")} x{ratio:.2f}'
                            for limb, ratio in subject.ratios.items())
                + ' (against the height-scaled model)')
        if result.state != self._last_state:
            self.get_logger().info(f'state {self._last_state} -> {result.state} at '
                                   f'{stamp_to_ns(stamp) / 1e9:.3f} s')
            self._last_state = result.state

    def _publish_markers(self, result, stamp, frame_id: str):
        """Markers of a pose; a DELETEALL first on reinitialisation, or alone when the person
        that was shown is lost; nothing while there is no one to show."""
        has_pose = result.pose is not None
        clear = bool(result.reinitialised) or (self._markers_shown and not has_pose)
        if has_pose or clear:
            cfg = self.config
            # the bytes of markers_message, written directly: 0.3 against 1.0 ms a frame
            self.markers_pub.publish(markers_cdr(
                result, stamp, frame_id, clear, cfg.marker_sigma, cfg.bone_width,
                cfg.joint_diameter))
        self._markers_shown = has_pose

    def _counts(self, t0: float) -> dict:
        return {**self.counters, 'frames_skipped': self._work.skipped,
                'node_ms': (time.perf_counter() - t0) * 1e3}


def main(args=None) -> int:
    try:
        init_ros(args)
    except ValueError as exc:
        print(f'blob-tracker: {exc}', file=sys.stderr)
        return 2
    try:
        # the executor before the node, not rclpy.spin's global one made on its first call: a
        # SIGINT just after the node's start-up line (tests/test_ros_workspace.py) could land
        # inside that executor's construction and leave it half-built (its destructors failed
        # at exit; now and then the process died of SIGSEGV there)
        executor = SingleThreadedExecutor()
        node = BlobTrackerNode()
    except BaseException as exc:  # nothing to spin: shut down, then say why
        rclpy.try_shutdown()
        if isinstance(exc, KeyboardInterrupt):
            return 0
        if isinstance(exc, STARTUP_ERRORS):
            # bad parameters or files: one clear line (a bug keeps its traceback)
            print(f'blob-tracker: {exc}', file=sys.stderr)
            return 2
        raise
    try:
        spin(node, executor)   # wakes to see a SIGINT (node_util.spin)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        finish(node, executor)
    return 0


if __name__ == '__main__':
    sys.exit(main())
