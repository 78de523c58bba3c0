"""``occ-fusion``: the Bayesian occupancy grid (occ_fusion.fusion) as a ROS 2 node.

Glue only: messages -> numpy -> :class:`occ_fusion.fusion.OccupancyFusion` -> messages. Parameters
are in :mod:`occ_fusion.params` (and ``config/occ_mocap.yaml``); topic names in
:mod:`occ_msgs_py.topics`.

Inputs
------
- ``image_topics`` (sensor_msgs/Image rgb8, bgr8, mono8, yuv422 (UYVY), yuv422_yuy2 (YUYV) or
  bayer_*8, demosaiced; best effort, so reliable publishers match too), or with
  ``image_transport: compressed`` sensor_msgs/CompressedImage (jpeg, png) on
  ``<image topic>/compressed``, or with ``input_mode: silhouettes`` the mono8
  ``silhouette_topics``;
- ``camera_info_topics`` (sensor_msgs/CameraInfo), unless ``rig_file`` gives the cameras:
  subscribed best effort + volatile, which every publisher matches (reliable, best effort,
  transient local), and reliable + transient local for a latched publisher's last message;
  both subscriptions of a camera go once it has its calibration, which is kept for the node's
  life (``watch_calibration: true`` keeps them, to warn when a calibration changes).
  The pose comes, in this order, from ``rig_file``; from ``/tf_static`` (tf2_msgs/TFMessage,
  reliable + transient local, when tf2_msgs imports) for a camera_info in a frame other than
  ``world`` -- a driver's, whose ``P`` is ``K' [I | 0]`` in the camera's optical frame: its
  ``K`` and ``D`` and the pose of ``header.frame_id`` in ``world`` through the chain of static
  transforms (:class:`occ_msgs_py.tf.StaticTransforms`); from ``P`` when ``header.frame_id``
  is the fixed frame ``world`` (the project's own bags: ``P = K [R | t]``). A camera whose
  pose is still unknown ``start_grace`` s after the capture images began is left out with a
  warning naming it and what is missing (``occ-replay rig-import`` writes a rig file);
- ``background_topics``: the first ``background_frames`` empty-scene frames per camera are the
  background model (or ``background_file`` loads saved ones). If a camera's capture images have
  run for ``camera_timeout`` of stamp time (or 10 s of wall time) and fewer frames came (a bag
  played fast over best effort loses some), its model is learned from those it has, with a
  warning. With ``reliable_images`` every image subscription is reliable (offline runs with
  ``occ-replay play --reliable``: nothing dropped, but best-effort publishers do not match).

At start the node's fusion thread first fuses a toy scene with a throwaway fusion of its kind
(``warm_start``, :mod:`occ_fusion.warm`), and builds the real fusion after it: the first real
frame set finds the compiled kernels loaded. The node waits, and says what it waits for every
few seconds (log and diagnostics), until it has every camera's calibration and background;
``start_grace`` seconds after the first capture images it starts without the cameras that
still have no usable calibration or no background frame at all (each named in a warning and
in ``cameras_excluded``), provided ``min_cameras`` are left; the newest ``sync_queue_size``
images per camera that arrive meanwhile are kept and fused once it is ready (an executor may
serve the image topic before background frames still queued on another). Then it synchronises
the images by stamp (:class:`occ_fusion.sync.StampSynchronizer`, exact or within
``sync_slop``) and fuses each set.

Live: the newest frame set, the others counted
----------------------------------------------
The image callbacks only convert and synchronise; complete sets are fused on a thread of the
node's own (:class:`occ_msgs_py.worker.NewestWork`; the compiled kernels release the GIL), so
the executor keeps taking images while a set is fused. At most ``work_queue_size`` sets wait;
when the input is faster than the fusion, a new set pushes out the oldest waiting one: the node
fuses the newest set and counts the one it skipped (``sets_skipped``), never a queue that grows.
With ``pace_topic`` (e.g. ``joint_states``: the tracker's answers; off by default) the fusion
thread also waits while ``pace_window`` of its published sets have no answer there (up to
``pace_timeout``; not at all when nothing publishes on it): live, the fusion then fuses only
frames the tracker will take. Measured live on 8 cameras at 12.5 and 25 fps it did not pose
more frames than without (80 and 96 against 93 and 86 of 110 at 12.5 fps, 44 against 41 at
25 fps; the spread between runs is as large), with a higher p95 latency: hence off.
With ``skip_stale: false`` (the lossless recipe: reliable images and a paced player) the
callback waits for room instead and nothing is skipped. Every frame the node receives is
accounted for in the diagnostics: ``sets_fused`` + ``sets_skipped`` + ``sets_too_few_cameras``
+ ``frames_incomplete`` (an image of it never came in time, or was dropped while the node was
starting) + ``sets_waiting``.

Grid (``grid_mode``)
--------------------
- ``follow`` (default): the capture volume, the cells from the floor to ``follow_height`` that
  every camera sees (``follow_min_cameras``), found from the calibration; 2 cm voxels
  (``voxel_size``) only in a box of ``follow_box_size`` (x, y; the whole height) that follows the
  person, fused coarse to fine; the whole volume searched at 8 cm every
  ``follow_search_period`` frames and whenever the box holds nobody (:mod:`occ_fusion.follow`).
- ``fixed``: the box ``grid_min`` .. ``grid_max``, coarse to fine (``coarse_factor`` 2,
  :mod:`occ_fusion.multires`) or every voxel (``coarse_factor`` 1: the full grid, exact).

Coarse to fine, a voxel whose 4 cm cell and the cells around it score below
``refine_threshold`` is not evaluated and reads 0; every other voxel is eq. 1 exactly as in the
full grid.

Outputs (frame ``world``, stamped with the set's stamp: the newest image stamp in it)
-------------------------------------------------------------------------------------------
- ``/occupancy/points`` (sensor_msgs/PointCloud2): float32 fields ``x, y, z, probability``, one
  point per voxel centre (``voxel_size`` voxels) whose probability is above
  ``publish_threshold`` (RViz, Foxglove, the tracker): in grid_mode follow, those of the box
  only; and ``cameras`` (uint8): how many of the cameras whose images were fused in this set
  see the voxel (its centre projects into their image). The tracker refuses a grid whose
  voxels no ``min_cameras`` cameras see; a viewer coloured by it shows the rig's coverage.
- ``/occupancy/coarse_points`` (grid_mode follow; sensor_msgs/PointCloud2, same fields): the
  centres of the search cells (edge ``2 * coarse_factor * voxel_size``, 8 cm) above 0.5 in the
  capture volume, on the frames that search.
- ``/occupancy/grid`` (grid_mode fixed only; sensor_msgs/PointCloud2): the whole grid: one
  float32 field ``probability``, ``height = 1``, ``width = nx * ny * nz``, voxels in the grid
  convention's C order (flat index ``(ix * ny + iy) * nz + iz``, see :mod:`occ_fusion.grid`);
  lossless with ``coarse_factor`` 1, else 0 at the voxels not evaluated. Its geometry is
- ``/occupancy/grid_info`` (grid_mode fixed only; nav_msgs/MapMetaData, reliable + transient
  local, published once): ``resolution`` = voxel edge (m, float32: read it back with 7
  significant digits), ``width`` = nx, ``height`` = ny, ``origin.position`` = the grid's min
  *corner* (not a voxel centre), identity orientation; ``nz = grid.width / (nx * ny)``.
  :func:`grid_from_messages` decodes the pair.
- ``/occupancy/cameras`` (std_msgs/String, reliable + transient local), once set up: the
  fused cameras as a rig file's YAML (:mod:`occ_msgs_py.rig`; K, world2cam_R/t, size, name),
  in the fusion's camera order. The tracker renders the grid's silhouettes in them (its arm
  check, ``tracker.arm_silhouette_weight``).
- ``/tf_static`` (tf2_msgs/TFMessage, reliable + transient local; ``publish_tf``, when
  tf2_msgs imports), once set up: the optical frame ``camN_optical`` (x right, y down, z
  forward) in ``world`` of every fused camera that the rig file or ``P`` placed (one placed by
  ``/tf_static`` is on it already): RViz and Foxglove show the rig.
- ``/occupancy/diagnostics`` (diagnostic_msgs/DiagnosticArray), per fused set, every 2 s while
  waiting (``state: waiting``), and once set up ``state: ready``, repeated every 2 s of wall
  time until the first set is fused (``occ-replay play`` waits for it): ``state``,
  ``cameras_active``, ``cameras_absent``, ``cameras_fused``,
  ``cameras_excluded``, ``min_cameras``, ``sets_too_few_cameras``, ``sets_skipped``,
  ``sets_waiting``, ``frames_incomplete``, image drop counts by reason,
  rejected images, fusion time (ms), occupied voxels, ``grid_mode``, ``refined_cells`` and in
  grid_mode follow ``box_min``, ``box_max`` (the box's corners, m), ``searched``, ``box_jumps``
  (times the box jumped to a person the search found).

A frame set with images of fewer than ``min_cameras`` cameras (default: half the cameras,
rounded up) is not fused: under overload or with cameras gone a grid from one or two views is
a wrong person, not a thinner one. It is counted (``sets_too_few_cameras``) and said.

Dropout and bad input
---------------------
A camera whose stamps fall ``camera_timeout`` behind the newest stamp of the others, and that
has sent nothing for ``camera_timeout`` of wall time either, is fused without (said once: a
warning and ``cameras_absent``) and taken back with its first fresh image (said once too). Both
clocks: a bag replayed slowly behaves as in real time (stamp time decides), and under a flood
(many times real time) a camera whose images the middleware dropped for a moment is not taken
for dead (its frames are counted ``frames_incomplete`` instead). An image of the
wrong size or encoding is rejected with a warning naming its topic (at most one per topic every
5 s, with the count of those held back) and counts as no image at all.
"""

from __future__ import annotations

import math
import re
import sys
import time
import traceback
from collections import deque
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose
from nav_msgs.msg import MapMetaData
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_msgs.msg import String

from occ_fusion.background import BackgroundModel
from occ_fusion.follow import FollowingFusion
from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.multires import CoarseFineFusion
from occ_fusion.params import (
    FUSION_PARAM_META,
    FUSION_PREFIX,
    NODE_NAME,
    FusionNodeConfig,
    background_paths,
    check_config,
)
from occ_fusion.project import RigArrays, count_views
from occ_fusion.props import Props
from occ_fusion.sync import StampSynchronizer, seconds_to_ns
from occ_fusion.warm import make_fusion, warm_start
from occ_msgs_py import tf, topics
from occ_msgs_py.camera import CalibrationError
from occ_msgs_py.conversions import (
    array_to_pointcloud2,
    camera_info_to_model,
    driver_camera_info_to_model,
    image_to_numpy,
    message_to_rgb,
    ns_to_stamp,
    pointcloud2_to_array,
    stamp_to_ns,
)
from occ_msgs_py.jit import PARALLEL_LOCK
from occ_msgs_py.node_util import (
    LogThrottle,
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
from occ_msgs_py.rig import load_rig, rig_to_yaml
from occ_msgs_py.worker import NewestWork

#: Topic of the grid geometry (the consumer's key to /occupancy/grid).
WARN_PERIOD_S = 5.0


# -- grid <-> messages (pure functions, also for consumers of /occupancy/grid) ---------------------
def grid_info_message(grid: GridSpec, stamp_ns: int = 0) -> MapMetaData:
    """The ``/occupancy/grid_info`` message of ``grid`` (see the module docstring)."""
    nx, ny, _ = grid.shape
    info = MapMetaData()
    info.map_load_time = ns_to_stamp(stamp_ns)
    info.resolution = float(grid.voxel_size)
    info.width, info.height = nx, ny
    info.origin = Pose()
    info.origin.position.x, info.origin.position.y, info.origin.position.z = (
        float(v) for v in grid.min_xyz)
    info.origin.orientation.w = 1.0
    return info


def grid_message(prob: np.ndarray, stamp_ns: int) -> PointCloud2:
    """``/occupancy/grid``: every voxel's probability, float32, C order of (nx, ny, nz)."""
    flat = np.ascontiguousarray(prob, dtype=np.float32).reshape(-1)
    return array_to_pointcloud2(None, stamp=stamp_ns, frame_id=topics.WORLD_FRAME,
                                probability=flat)


def points_message(prob: np.ndarray, centers: np.ndarray, threshold: float,
                   stamp_ns: int, index: np.ndarray | None = None,
                   views=None) -> PointCloud2:
    """``/occupancy/points``: voxel centres (float32, m) with probability above ``threshold``.

    ``centers`` is :meth:`GridSpec.centers` of ``prob``'s grid, shape (nx*ny*nz, 3), or a
    GridSpec (centres computed for the points only). ``index``: the flat indices of those voxels
    when the caller has them (:meth:`CoarseFineFusion.occupied`), ascending. ``views``: a
    function of the points (n, 3) giving the ``cameras`` field (uint8: how many of the set's
    fused cameras see each voxel, :func:`occ_fusion.project.count_views`).
    """
    flat = prob.reshape(-1)
    idx = np.flatnonzero(flat > threshold) if index is None else index
    if isinstance(centers, GridSpec):
        ijk = np.stack(np.unravel_index(idx, centers.shape), axis=1)
        points = (centers.min_xyz + (ijk + 0.5) * centers.voxel_size).astype(np.float32)
    else:
        points = centers[idx]
    extra = {} if views is None else {'cameras': views(points)}
    return array_to_pointcloud2(points, stamp=stamp_ns, frame_id=topics.WORLD_FRAME,
                                probability=flat[idx].astype(np.float32, copy=False), **extra)


def grid_from_messages(cloud: PointCloud2, info: MapMetaData) -> tuple[np.ndarray, GridSpec]:
    """Decode ``/occupancy/grid`` with its ``/occupancy/grid_info``.

    Returns
    -------
    prob : ndarray, shape (nx, ny, nz), float32
    grid : GridSpec

    Raises ValueError when the cloud has no ``probability`` field or its size is not a multiple
    of ``width * height`` of the info.
    """
    a = pointcloud2_to_array(cloud)
    if a.dtype.names is None or 'probability' not in a.dtype.names:
        raise ValueError('occupancy grid cloud has no "probability" field')
    nx, ny = int(info.width), int(info.height)
    if nx <= 0 or ny <= 0 or a.size % (nx * ny) != 0:
        raise ValueError(f'occupancy grid has {a.size} voxels, not a multiple of grid_info '
                         f'width*height = {nx}*{ny}')
    nz = a.size // (nx * ny)
    voxel = float(f'{info.resolution:.7g}')  # MapMetaData.resolution is float32
    lo = np.array([info.origin.position.x, info.origin.position.y, info.origin.position.z])
    grid = GridSpec(lo, lo + np.array([nx, ny, nz]) * voxel, voxel)
    return np.array(a['probability'], dtype=np.float32).reshape(nx, ny, nz), grid


# -- the node -------------------------------------------------------------------------------------
class FusionNode(Node):
    """The fusion node (see the module docstring). ``kwargs`` go to :class:`rclpy.node.Node`
    (``context``, ``parameter_overrides``, ...)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.config: FusionNodeConfig = read_dataclass(self, FusionNodeConfig)
        self.fusion_params: FusionParams = read_dataclass(self, FusionParams, FUSION_PREFIX,
                                                          FUSION_PARAM_META)
        for line in unknown_parameters(self):
            self.get_logger().warning(line)
        self.cameras, self.grid = check_config(self.config)
        cfg = self.config
        n = len(self.cameras)
        self._silhouettes = cfg.input_mode == 'silhouettes'
        self._models = [None] * n
        self._info_p = [None] * n
        if cfg.rig_file:
            self._models = self._models_from_rig(cfg.rig_file)
        self.props = None
        if cfg.props_file:
            try:
                self.props = Props.load(cfg.props_file)
            except ValueError as exc:
                raise ValueError(f'parameter props_file: {exc}') from None
        self._backgrounds: list[BackgroundModel | None] = [None] * n
        self._bg_frames: list[list] = [[] for _ in range(n)]
        self._learn_background = not self._silhouettes and not cfg.background_file
        if not self._silhouettes and cfg.background_file:
            for i, path in enumerate(background_paths(cfg, self.cameras)):
                self._backgrounds[i] = BackgroundModel.load(path)
        self.fusion: OccupancyFusion | None = None
        self._centers = None
        self._timeout_ns = seconds_to_ns(cfg.camera_timeout)
        self.sync = StampSynchronizer(n, slop_ns=seconds_to_ns(cfg.sync_slop),
                                      queue_size=cfg.sync_queue_size, timeout_ns=self._timeout_ns,
                                      wall_timeout_ns=self._timeout_ns)
        #: the arrival clock of the images (ns; the tests give one of their own)
        self.wall_clock_ns = time.monotonic_ns
        self._pending = [deque(maxlen=cfg.sync_queue_size) for _ in range(n)]
        self._first_capture_ns: list[int | None] = [None] * n
        self._first_capture_wall: list[float | None] = [None] * n
        self._bg_stamps: list[set] = [set() for _ in range(n)]
        self._newest_input_ns: int | None = None
        # Cameras left out of the fusion (no pose, no usable calibration or background in time),
        # with the reason; the fusion's own camera order is _fused_cams.
        self._excluded: dict[int, str] = {}
        self._fused_cams: list[int] = []
        self._info_problem: list[str | None] = [None] * n
        self.min_cameras = cfg.min_cameras or math.ceil(n / 2)
        self.too_few_cameras = 0
        # Counters the diagnostics and the tests read.
        self.rejected = [0] * n
        self.not_ready = [0] * n
        self.lost = [0] * n
        self.sets_fused = 0
        self.dropout_events = 0
        self.return_events = 0
        self.last_fused: tuple[int, ...] = ()
        self._fusion_ms: list[float] = []
        self._throttle = LogThrottle(WARN_PERIOD_S)
        self._reported_drops = 0
        # Complete sets are fused on a thread of their own: the image callbacks only feed the
        # synchroniser, so the executor keeps taking images while a set is fused and the newest
        # set is the next one fused (a full queue skips its oldest set, counted).
        # pacing on the consumer (pace_topic): stamps of the clouds published, newest answer
        self._published_ns: deque = deque(maxlen=100)
        self._answered_ns = -1
        self._pace_sub = None
        if cfg.pace_topic:
            from sensor_msgs.msg import JointState

            self._pace_sub = self.create_subscription(
                JointState, cfg.pace_topic, self._on_answer, reliable_qos(10),
                event_callbacks=subscription_events(self, cfg.pace_topic))
        self._work = NewestWork(self._work_item, size=cfg.work_queue_size, name='occ_fusion',
                                on_error=self._work_failed,
                                gate=self._consumer_ready if cfg.pace_topic else None,
                                gate_timeout=cfg.pace_timeout)
        self._block = not cfg.skip_stale
        if cfg.warm_start:
            # the first work item, on the thread every fusion kernel runs on; the fusion is
            # built after it, so the node is ready with its kernels loaded
            self._work.put(self._warm_start, block=True)
        self._building = False
        self._replay_due = False
        # the fusion thread wakes the executor through this once the fusion is built: the
        # images kept meanwhile are fed at once, not with the next image (a paced player waits
        # for their output before it sends another) nor by a timer (on sim time a paused
        # player stops the clock)
        self._ready_guard = self.create_guard_condition(self._on_ready)
        self._ready_timer = None

        # relative names: they resolve in the node's namespace (two rigs side by side)
        rel = topics.relative
        self._follow = cfg.grid_mode == 'follow'
        # no event handlers on our publishers, few on the subscriptions: rclpy's executor walks
        # all of them on every message (node_util.publisher_events)
        pub_events = publisher_events()
        self.points_pub = self.create_publisher(PointCloud2, rel(topics.OCCUPANCY_POINTS_TOPIC),
                                                reliable_qos(2), event_callbacks=pub_events)
        self.coarse_pub = (self.create_publisher(PointCloud2,
                                                 rel(topics.OCCUPANCY_COARSE_POINTS_TOPIC),
                                                 reliable_qos(2), event_callbacks=pub_events)
                           if self._follow else None)
        self.grid_pub = (self.create_publisher(PointCloud2, rel(topics.OCCUPANCY_GRID_TOPIC),
                                               reliable_qos(2), event_callbacks=pub_events)
                         if cfg.publish_grid and not self._follow else None)
        self.grid_info_pub = (self.create_publisher(MapMetaData,
                                                    rel(topics.OCCUPANCY_GRID_INFO_TOPIC),
                                                    latched_qos(), event_callbacks=pub_events)
                              if not self._follow else None)
        self.diag_pub = self.create_publisher(
            DiagnosticArray, rel(topics.FUSION_DIAGNOSTICS_TOPIC), reliable_qos(10),
            event_callbacks=pub_events)
        self.cameras_pub = self.create_publisher(String, rel(topics.OCCUPANCY_CAMERAS_TOPIC),
                                                 latched_qos(), event_callbacks=pub_events)
        self.tf_static_pub = None
        if cfg.publish_tf and tf.TFMessage is not None:
            self.tf_static_pub = self.create_publisher(tf.TFMessage, tf.TF_STATIC_TOPIC,
                                                       tf.tf_static_qos(),
                                                       event_callbacks=pub_events)
        elif cfg.publish_tf:
            self.get_logger().info(f'no {tf.TF_STATIC_TOPIC} for the cameras: {tf.UNAVAILABLE}')
        image_qos = (reliable_qos if cfg.reliable_images else sensor_qos)
        self._bg_subs: list[list] = [[] for _ in range(n)]
        self._info_subs: list[list] = [[] for _ in range(n)]
        for cam in self.cameras:
            i = cam.index
            compressed = cfg.image_transport == 'compressed' and not self._silhouettes
            image_topic = cam.input_topic + '/compressed' if compressed else cam.input_topic
            self.create_subscription(CompressedImage if compressed else Image, image_topic,
                                     lambda msg, i=i: self._on_image(i, msg),
                                     image_qos(max(5, cfg.sync_queue_size)),
                                     event_callbacks=subscription_events(
                                         self, image_topic,
                                         message_lost=lambda event, i=i: self._on_lost(i, event)))
            if not cfg.rig_file:
                # Best effort + volatile matches every driver's publisher (reliable, best
                # effort, transient local); the latched twin also gets a transient-local
                # publisher's last message from before this node started. Both go once the
                # camera has its calibration (unless watch_calibration).
                for qos in (sensor_qos(5), latched_qos()):
                    self._info_subs[i].append(self.create_subscription(
                        CameraInfo, cam.camera_info,
                        lambda msg, i=i: self._on_camera_info(i, msg), qos,
                        event_callbacks=subscription_events()))
            if self._learn_background:
                # Best effort (reliable with reliable_images) matches every publisher but loses
                # frames in a burst (a bag played fast); the latched twin (reliable, transient
                # local) gets them all from a latched publisher such as occ-replay's, even those
                # published before this node started, and keeps quiet about the others.
                # Duplicates are told apart by stamp.
                depth = max(5, cfg.background_frames)
                qos_list = [reliable_qos if cfg.reliable_images else sensor_qos, latched_qos]
                for qos in qos_list:
                    self._bg_subs[i].append(self.create_subscription(
                        Image, cam.background, lambda msg, i=i: self._on_background(i, msg),
                        qos(depth), event_callbacks=subscription_events()))
        self._wait_timer = self.create_timer(2.0, self._report_waiting)
        sync = 'exact stamps' if cfg.sync_slop == 0 else f'slop {cfg.sync_slop} s'
        grid = (f'grid following the person ({cfg.voxel_size} m voxels in a '
                f'{cfg.follow_box_size[0]} x {cfg.follow_box_size[1]} m box)' if self._follow
                else str(self.grid))
        self.get_logger().info(
            f'{n} cameras ({", ".join(c.name for c in self.cameras)}), {grid}, '
            f'input {cfg.input_mode}, sync {sync}, camera_timeout {cfg.camera_timeout} s')
        # A driver's camera_info is in its optical frame: the rig's /tf_static places it.
        self._tf_static = tf.StaticTransforms()
        self._tf_waiting: dict[int, CameraInfo] = {}
        self._pose_from_tf: set[int] = set()
        if not cfg.rig_file and tf.TFMessage is not None:
            self.create_subscription(tf.TFMessage, tf.TF_STATIC_TOPIC, self._on_tf_static,
                                     tf.tf_static_qos(),
                                     event_callbacks=subscription_events(self,
                                                                         tf.TF_STATIC_TOPIC))
        self._try_build()     # rig_file and background_file may give everything at once

    # -- set-up ------------------------------------------------------------------------------
    def _models_from_rig(self, path):
        rig = {c.name: c for c in load_rig(path)}
        missing = [c.name for c in self.cameras if c.name not in rig]
        if missing:
            raise ValueError(f'parameter rig_file={path!r}: no camera named '
                             f'{", ".join(missing)} (the rig has {", ".join(rig)})')
        return [rig[c.name] for c in self.cameras]

    @property
    def ready(self) -> bool:
        return self.fusion is not None

    def _missing(self) -> list[str]:
        """What the node still waits for, one entry per kind (empty when it has everything)."""
        out = []
        usable = [c for c in self.cameras if c.index not in self._excluded]
        if len(usable) < self.min_cameras:
            out.append(f'{self.min_cameras} usable cameras (min_cameras): '
                       f'{len(usable)} of {len(self.cameras)} left, '
                       + '; '.join(f'{self.cameras[i].name} left out: {why}'
                                   for i, why in sorted(self._excluded.items())))
        infos = [c.camera_info + (f' ({self._info_problem[c.index]})'
                                  if self._info_problem[c.index] else '')
                 for c in usable if self._models[c.index] is None]
        if infos:
            out.append('camera_info on ' + ', '.join(infos))
        if not self._silhouettes:
            bgs = [f'{c.name} {len(self._bg_frames[c.index])}/{self.config.background_frames}'
                   for c in usable if self._backgrounds[c.index] is None]
            if bgs:
                out.append(f'background frames ({self.cameras[0].background}, ...): '
                           + ', '.join(bgs))
        return out

    def _try_build(self) -> None:
        """Once nothing is missing, build the fusion on the fusion thread (seconds for a big
        rig: meanwhile the executor keeps taking images, the newest of which are fused once it
        is ready)."""
        if self.fusion is not None or self._building or self._missing():
            return
        used = [c.index for c in self.cameras if c.index not in self._excluded]
        self._building = True
        self._work.put(lambda: self._build(used), block=True)

    def _warm_start(self) -> None:
        try:
            warm = warm_start(self.config, self.fusion_params)
        except Exception as exc:  # noqa: BLE001 -- said; only the first set's time depends on it
            self.get_logger().warning(f'warm start failed ({type(exc).__name__}: {exc}): the '
                                      'first frame set will load the compiled kernels')
            return
        self.get_logger().info(f'warm start: kernels loaded, a toy scene fused in '
                               f'{warm["seconds"]:.2f} s')

    def _build(self, used: list[int]) -> None:
        try:
            self._build_and_start(used)
        finally:
            self._building = False

    def _build_and_start(self, used: list[int]) -> None:
        n = len(used)
        t0 = time.perf_counter()
        try:
            fusion = self._build_fusion(used)
        except ValueError as exc:
            self.get_logger().error(f'cannot build the fusion: {exc}')
            return
        for k, i in enumerate(used):
            if self._backgrounds[i] is None:
                continue
            try:
                fusion.set_background(k, self._backgrounds[i])
            except ValueError as exc:
                # A learned model is learned again; a loaded one cannot be fixed from here.
                self.get_logger().error(f'{self.cameras[i].background}: {exc}')
                if self._learn_background:
                    self._backgrounds[i] = None
                return
        if isinstance(fusion, OccupancyFusion):
            self._centers = self.grid.centers(dtype=np.float32)
        self._fused_cams = used
        self._view_rig = RigArrays([self._models[i] for i in used])
        self._replay_due = True
        self.fusion = fusion     # last: the image callbacks now replay the pending images
        self._ready_guard.trigger()
        self._say_ready()
        self.cameras_pub.publish(String(data=rig_to_yaml([self._models[i] for i in used])))
        # the cameras placed by the rig file or by P (those placed by /tf_static are on it)
        ours = {i: self._models[i] for i in used if i not in self._pose_from_tf}
        if self.tf_static_pub is not None and ours:
            self.tf_static_pub.publish(tf.transforms_message(tf.camera_transforms(ours),
                                                             self.get_clock().now().to_msg()))
        if self.grid_info_pub is not None:
            self.grid_info_pub.publish(grid_info_message(self.grid))
        where = (f'a {fusion.box_grid.shape} box following the person in the capture volume '
                 f'{fusion.volume.min_xyz.round(2).tolist()} .. '
                 f'{fusion.volume.max_xyz.round(2).tolist()} m' if self._follow
                 else f'{self.grid.shape} voxels')
        self.get_logger().info(
            f'ready after {time.perf_counter() - t0:.1f} s of set-up: fusing {n} cameras into '
            f'{where}'
            + (f' with {len(self.props)} props ({", ".join(self.props.names)}: not the person, '
               'and hiding what is behind them)' if self.props is not None else '')
            + f'; publishing {self.points_pub.topic_name}'
            + (f' and {self.grid_pub.topic_name}' if self.grid_pub else '')
            + (f' and {self.coarse_pub.topic_name}' if self.coarse_pub else ''))

    def _build_fusion(self, used: list[int]):
        """The fusion of ``grid_mode`` and ``coarse_factor`` for the cameras ``used`` (indices;
        the fusion's own camera order)."""
        cfg = self.config
        models = [self._models[i] for i in used]
        if self._follow:
            self.get_logger().info('finding the capture volume and its coarse tables')
        else:
            self.get_logger().info(f'building the voxel lookup: {self.grid.num_voxels} voxels x '
                                   f'{len(models)} cameras')
        return make_fusion(cfg, self.fusion_params, models, self.grid, props=self.props)

    def _report_waiting(self) -> None:
        if self.ready:
            if self._replay_due:
                self._replay_pending()
            self._wait_timer.cancel()
            return
        for i in range(len(self.cameras)):
            self._finish_background_early(i)
            if self.ready:
                return
        self._leave_out_late_cameras()
        if self.ready:
            return
        missing = self._missing()
        if missing and self._throttle.ready('waiting'):
            self.get_logger().info('waiting for ' + '; '.join(missing))
        # Stamped with the data's time (the newest input stamp), else the node's clock: on sim
        # time (use_sim_time) that is /clock, and before the first /clock there is no time to
        # stamp with, so nothing is published (the log says it all the same).
        stamp_ns = self._newest_input_ns
        if stamp_ns is None:
            now = self.get_clock().now().nanoseconds
            stamp_ns = now if now > 0 else None
        if stamp_ns is not None:
            self._publish_diagnostics(stamp_ns, state='waiting',
                                      detail='waiting for ' + '; '.join(missing))

    def _exclude(self, i: int, reason: str) -> None:
        """Leave camera ``i`` out of the fusion (said once, with the reason)."""
        if i in self._excluded or self.fusion is not None or self._building:
            return
        self._excluded[i] = reason
        self.sync.set_active(i, False)
        self.get_logger().warning(f'{self.cameras[i].name}: {reason}; it is not fused')
        self._try_build()

    def _leave_out_late_cameras(self) -> None:
        """``start_grace`` s after the first capture images, start without the cameras that
        still have no usable calibration or not one background frame."""
        firsts = [t for t in self._first_capture_wall if t is not None]
        if not firsts or time.monotonic() - min(firsts) < self.config.start_grace:
            return
        grace = self.config.start_grace
        for cam in self.cameras:
            i = cam.index
            if i in self._excluded:
                continue
            if self._models[i] is None:
                why = self._info_problem[i] or f'nothing on {cam.camera_info}'
                self._exclude(i, f'no usable camera_info after {grace:g} s of capture images '
                                 f'({why})')
            elif (self._learn_background and self._backgrounds[i] is None
                  and not self._bg_frames[i]):
                self._exclude(i, f'no background frame on {cam.background} after {grace:g} s '
                                 'of capture images')

    # -- callbacks ---------------------------------------------------------------------------
    def _warn(self, key: str, text: str) -> None:
        if self._throttle.ready(key):
            held = self._throttle.take_suppressed(key)
            self.get_logger().warning(text + (f' ({held} more since the last warning)'
                                              if held else ''))

    def _reject(self, i: int, topic: str, reason: str) -> None:
        self.rejected[i] += 1
        # throttled per topic and kind of reason (numbers aside): a second, different problem
        # on the same camera is said too
        kind = re.sub(r'\d+', '#', reason)
        self._warn(f'{topic} {kind}', f'{topic}: image rejected: {reason}')

    def _on_lost(self, i: int, event) -> None:
        self.lost[i] += int(event.total_count_change)
        self._warn(f'lost {i}', f'{self.cameras[i].input_topic}: the middleware lost '
                                f'{self.lost[i]} messages so far (fusion too slow, or network)')

    def _saw(self, stamp_ns: int) -> None:
        if stamp_ns > 0 and (self._newest_input_ns is None or stamp_ns > self._newest_input_ns):
            self._newest_input_ns = stamp_ns

    def _on_camera_info(self, i: int, msg: CameraInfo) -> None:
        self._saw(stamp_to_ns(msg.header.stamp))
        if i in self._excluded:
            return
        frame = msg.header.frame_id
        if self._info_p[i] is None and frame != topics.WORLD_FRAME:
            # A driver's P is K'[I|0] in the camera's own optical frame: no pose in the world;
            # the rig's /tf_static may place that frame.
            if tf.TFMessage is None:
                self._exclude(i, f'{self.cameras[i].camera_info} is in frame {frame!r}, not the '
                                 f'fixed frame {topics.WORLD_FRAME!r}, so its P holds no pose, '
                                 f'and /tf_static cannot be read ({tf.UNAVAILABLE}); give the '
                                 'camera poses in rig_file (occ-replay rig-import writes one)')
                return
            self._tf_waiting[i] = msg
            self._pose_from_tf_static(i)
            return
        p = tuple(msg.p)
        if self._info_p[i] is not None:
            if p != self._info_p[i] and self._throttle.ready(f'info changed {i}'):
                self.get_logger().warning(f'{self.cameras[i].camera_info}: calibration changed; '
                                          'keeping the first one (restart the node to use it)')
            return
        try:
            model = camera_info_to_model(msg, name=self.cameras[i].name)
        except (CalibrationError, ValueError) as exc:
            self._info_problem[i] = str(exc)
            self._warn(self.cameras[i].camera_info, f'{self.cameras[i].camera_info}: {exc}')
            return
        self._info_p[i] = p
        self._models[i] = model
        self.get_logger().info(f'{self.cameras[i].camera_info}: {model.width}x{model.height}')
        self._calibrated(i)
        self._try_build()

    def _calibrated(self, i: int) -> None:
        """Camera ``i`` has its calibration, kept for the node's life: unless
        ``watch_calibration``, its camera_info subscriptions go (each message a driver sends
        with every image would cost the executor a callback; see ``watch_calibration``)."""
        if not self.config.watch_calibration:
            self._unsubscribe(self._info_subs, i)

    def _unsubscribe(self, subs: list[list], i: int) -> None:
        """Destroy camera ``i``'s subscriptions in ``subs`` (``_info_subs`` or ``_bg_subs``):
        each one costs the executor work on every message the node takes."""
        for sub in subs[i]:
            self.destroy_subscription(sub)
        subs[i] = []

    def _on_tf_static(self, msg) -> None:
        for problem in self._tf_static.add_message(msg):
            self._warn(f'tf {problem}', f'{tf.TF_STATIC_TOPIC}: {problem}; left out')
        for i in list(self._tf_waiting):
            self._pose_from_tf_static(i)

    def _pose_from_tf_static(self, i: int) -> None:
        """Camera ``i``'s model from its driver's camera_info and the pose of its frame in
        ``world`` through ``/tf_static``; until that is known, the reason it is not."""
        msg = self._tf_waiting[i]
        cam = self.cameras[i]
        frame = msg.header.frame_id
        try:
            t, R = self._tf_static.lookup(topics.WORLD_FRAME, frame)
        except LookupError as exc:
            self._info_problem[i] = (f'{cam.camera_info} is in frame {frame!r}, not the fixed '
                                     f'frame {topics.WORLD_FRAME!r}, and {exc}; publish the '
                                     'camera poses on /tf_static or give them in rig_file')
            return
        try:
            model = driver_camera_info_to_model(msg, t, R, name=cam.name)
        except (CalibrationError, ValueError) as exc:
            del self._tf_waiting[i]
            self._exclude(i, str(exc))
            return
        del self._tf_waiting[i]
        self._info_p[i] = tuple(msg.p)
        self._models[i] = model
        self._pose_from_tf.add(i)
        self._calibrated(i)
        self.get_logger().info(f'{cam.camera_info}: {model.width}x{model.height}, placed by '
                               f'{tf.TF_STATIC_TOPIC} ({topics.WORLD_FRAME} -> {frame}: centre '
                               f'{np.round(t, 3).tolist()} m)')
        self._try_build()

    def _to_rgb(self, i: int, topic: str, msg):
        try:
            rgb = message_to_rgb(msg)
        except ValueError as exc:
            self._reject(i, topic, str(exc))
            return None
        model = self._models[i]
        if model is not None and rgb.shape[:2] != model.image_shape:
            self._reject(i, topic, f'{rgb.shape[1]}x{rgb.shape[0]}, the camera is '
                                   f'{model.width}x{model.height}')
            return None
        return rgb

    def _on_background(self, i: int, msg: Image) -> None:
        if self._backgrounds[i] is not None or self.fusion is not None:
            return
        rgb = self._to_rgb(i, self.cameras[i].background, msg)
        if rgb is None:
            return
        stamp = stamp_to_ns(msg.header.stamp)
        self._saw(stamp)
        if stamp in self._bg_stamps[i]:
            return  # the same frame through the other subscription
        self._bg_stamps[i].add(stamp)
        frames = self._bg_frames[i]
        if frames and frames[0].shape != rgb.shape:
            self._reject(i, self.cameras[i].background,
                         f'{rgb.shape[1]}x{rgb.shape[0]}, earlier frames were '
                         f'{frames[0].shape[1]}x{frames[0].shape[0]}')
            return
        frames.append(np.array(rgb))
        if len(frames) >= self.config.background_frames:
            self._finish_background(i)

    def _finish_background(self, i: int) -> None:
        cam = self.cameras[i]
        frames = self._bg_frames[i]
        model = BackgroundModel.from_frames(frames, sigma_floor=self.config.background_sigma_floor)
        self._bg_frames[i] = []
        self._backgrounds[i] = model
        self._unsubscribe(self._bg_subs, i)
        self.get_logger().info(f'{cam.name}: background learned from {model.num_frames} frames '
                               f'of {cam.background}')
        if self.config.background_save_dir:
            path = Path(self.config.background_save_dir) / f'{cam.name}.npz'
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                model.save(path)
            except OSError as exc:
                self.get_logger().error(f'cannot save the background to {path}: {exc}')
        self._try_build()

    def _on_image(self, i: int, msg: Image) -> None:
        if self.fusion is not None:
            if self._replay_due:
                self._replay_pending()
            self._process_image(i, msg)
            return
        # Not ready: keep the newest images (the executor may serve this topic before the
        # background frames still queued on another), fused once the node is ready.
        pending = self._pending[i]
        if len(pending) == pending.maxlen:
            self.not_ready[i] += 1
            self.sync.frame_dropped(stamp_to_ns(pending[0].header.stamp))
        pending.append(msg)
        stamp = stamp_to_ns(msg.header.stamp)
        self._saw(stamp)
        if self._first_capture_ns[i] is None:
            self._first_capture_ns[i] = stamp
            self._first_capture_wall[i] = time.monotonic()
        self._finish_background_early(i, stamp)

    def _finish_background_early(self, i: int, stamp_ns: int | None = None) -> None:
        """Learn camera ``i``'s background from the frames it has once its capture images have
        run for ``camera_timeout`` of stamp time, or for ``start_grace`` of wall time (a
        paced player that waits for our output advances the stamps only as fast as we answer;
        the grace is long because frames still queued behind a busy executor must get in)."""
        if (not self._learn_background or self._backgrounds[i] is not None
                or self._first_capture_ns[i] is None):
            return
        ran_stamp = stamp_ns is not None and (stamp_ns - self._first_capture_ns[i]
                                              > self._timeout_ns)
        ran_wall = time.monotonic() - self._first_capture_wall[i] > max(
            self.config.start_grace, self.config.camera_timeout)
        if not (ran_stamp or ran_wall):
            return
        cam = self.cameras[i]
        if not self._bg_frames[i]:
            self._warn(f'no background {i}',
                       f'{cam.name}: capture images arrive but no background frame came on '
                       f'{cam.background}; play the bag reliably (occ-replay --reliable) or '
                       'set background_file')
            return
        self.get_logger().warning(
            f'{cam.name}: capture images for {self.config.camera_timeout} s but only '
            f'{len(self._bg_frames[i])} of {self.config.background_frames} background frames; '
            'learning from those')
        self._finish_background(i)

    def _replay_pending(self) -> None:
        """Feed the images kept while the node was starting (executor thread only), oldest
        first; live, the fusion then skips to the newest set, counted."""
        self._replay_due = False
        queued = sorted(((stamp_to_ns(m.header.stamp), i, m)
                         for i, q in enumerate(self._pending) for m in q), key=lambda e: e[:2])
        for q in self._pending:
            q.clear()
        for _, i, msg in queued:
            self._process_image(i, msg)

    def _process_image(self, i: int, msg: Image) -> None:
        cam = self.cameras[i]
        if i in self._excluded:      # counted by the synchroniser as an inactive input's image
            self.sync.add(i, stamp_to_ns(msg.header.stamp), None)
            return
        if self._silhouettes:
            try:
                data = image_to_numpy(msg)
            except ValueError as exc:
                self._reject(i, cam.input_topic, str(exc))
                return
            if msg.encoding != 'mono8':
                self._reject(i, cam.input_topic, f'silhouettes must be mono8, got {msg.encoding}')
                return
            model = self._models[i]
            if data.shape != model.image_shape:
                self._reject(i, cam.input_topic, f'{data.shape[1]}x{data.shape[0]}, the camera '
                                                 f'is {model.width}x{model.height}')
                return
        else:
            data = self._to_rgb(i, cam.input_topic, msg)
            if data is None:
                return
        update = self.sync.add(i, stamp_to_ns(msg.header.stamp), data,
                               wall_ns=self.wall_clock_ns())
        for j in update.came_back:
            self.return_events += 1
            self.get_logger().info(f'{self.cameras[j].name} is back: fusing '
                                   f'{sum(self.sync.active)} of {len(self.cameras)} cameras')
        for j in update.went_absent:
            self.dropout_events += 1
            self.get_logger().warning(
                f'{self.cameras[j].name}: no image on {self.cameras[j].input_topic} for more '
                f'than {self.config.camera_timeout} s (stamp time): fusing the '
                f'{sum(self.sync.active)} other cameras until it returns')
        for synced in update.sets:
            self._queue_set(synced)
        self._report_drops()

    def _queue_set(self, synced) -> None:
        """Hand a complete set to the fusion thread: live (``skip_stale``) a full queue
        skips its oldest set; else wait for room (lossless)."""
        before = self._work.skipped
        self._work.put(synced, block=self._block)
        if self._work.skipped > before:
            self._warn('skipped', f'fusion slower than the input: skipping the older frame '
                                  f'sets, fusing the newest ({self._work.skipped} skipped so '
                                  'far; sets_skipped in the diagnostics)')

    def _on_answer(self, msg) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp > self._answered_ns:
            self._answered_ns = stamp
            self._work.poke()

    def _consumer_ready(self) -> bool:
        """The fusion thread's gate with ``pace_topic``: fewer than ``pace_window`` fused sets
        unanswered, or nobody answering at all (no publisher on the topic)."""
        if self.fusion is None or not self.context.ok():
            return True      # building the fusion is not held back; nor is a node shutting down
        unanswered = sum(1 for s in self._published_ns if s > self._answered_ns)
        if unanswered < self.config.pace_window:
            return True
        return self._pace_sub.get_publisher_count() == 0

    def _on_ready(self) -> None:
        if self._replay_due:
            self._replay_pending()
        if self._ready_timer is None and not self.sets_fused:
            # "ready" every 2 s of wall time until the first set is fused: a player started
            # after the node became ready sees it too (the waiting timer runs on the node's
            # clock, which a paused player stops on sim time)
            self._ready_timer = self.create_timer(2.0, self._say_ready,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _say_ready(self) -> None:
        """A diagnostics status with ``state`` ``ready``: built, no set fused yet (what
        ``occ-replay play`` waits for before the capture frames)."""
        if self.sets_fused:
            if self._ready_timer is not None:
                self._ready_timer.cancel()
            return
        stamp_ns = self._newest_input_ns
        if stamp_ns is None:
            now = self.get_clock().now().nanoseconds
            stamp_ns = now if now > 0 else 0
        self._publish_diagnostics(stamp_ns, state='ready')

    def _work_item(self, item) -> None:
        """The fusion thread's work: building the fusion (a callable) or fusing a set; under
        the process's parallel-kernel lock (two fusion nodes in one process would otherwise
        launch parallel kernels at once, which numba's workqueue layer does not survive)."""
        with PARALLEL_LOCK:
            if callable(item):
                item()
            else:
                self._fuse(item)

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until every queued set is fused (tests, and a caller feeding the callbacks
        directly); False on timeout."""
        return self._work.wait_idle(timeout)

    def _work_failed(self, exc: BaseException) -> None:
        if not self.context.ok():
            return     # shutting down: a publish after the context went away
        self.get_logger().error('fusing a frame set failed:\n' + ''.join(
            traceback.format_exception(exc)))

    def destroy_node(self):
        self._work.close()
        return super().destroy_node()

    def _report_drops(self) -> None:
        drops = self.sync.drops
        total = sum(drops.values())
        if total > self._reported_drops and self._throttle.ready('sync drops'):
            self._reported_drops = total
            per_cam = ', '.join(f'{c.name} {sum(self.sync.drops_by_input[c.index].values())}'
                                for c in self.cameras
                                if sum(self.sync.drops_by_input[c.index].values()))
            reasons = ', '.join(f'{k} {v}' for k, v in drops.items() if v)
            self.get_logger().info(f'synchroniser dropped {total} images so far ({reasons}; '
                                   f'{per_cam})')

    def _fuse(self, synced) -> None:
        items = [synced.items[i] for i in self._fused_cams]
        present = sum(item is not None for item in items)
        if present < self.min_cameras:
            # a set with too few images makes a wrong person, not a thinner one: drop it
            self.too_few_cameras += 1
            self._warn('too few', f'frame set at {synced.stamp_ns / 1e9:.3f} s has images of '
                                  f'{present} cameras, fewer than min_cameras '
                                  f'{self.min_cameras}: not fused ({self.too_few_cameras} so far)')
            self._publish_diagnostics(synced.stamp_ns, state='running')
            return
        t0 = time.perf_counter()
        try:
            if self._silhouettes:
                prob = self.fusion.fuse_silhouettes(items)
            else:
                prob = self.fusion.fuse(items)
        except ValueError as exc:  # the checks above make this a bug, not bad input
            self.get_logger().error(f'fusion failed for the set at {synced.stamp_ns} ns: {exc}')
            return
        ms = (time.perf_counter() - t0) * 1e3
        self._fusion_ms = (self._fusion_ms + [ms])[-100:]
        self.sets_fused += 1
        self.last_fused = synced.present
        stamp = synced.stamp_ns
        threshold = self.config.publish_threshold
        fusion = self.fusion
        seen_by = [k for k, item in enumerate(items) if item is not None]

        def views(points):
            return count_views(self._view_rig, seen_by, points)

        extra = {'grid_mode': self.config.grid_mode}
        if isinstance(fusion, FollowingFusion):
            grid = fusion.box_grid
            index = fusion.occupied()
            points = points_message(prob, grid, threshold, stamp, index, views)
            extra.update(refined_cells=fusion.fine.refined_cells, searched=fusion.searched,
                         box_jumps=fusion.jumps,
                         box_min=','.join(f'{v:.3f}' for v in grid.min_xyz),
                         box_max=','.join(f'{v:.3f}' for v in grid.max_xyz))
            if fusion.searched:
                centres, p = fusion.search_cells()
                self.coarse_pub.publish(array_to_pointcloud2(
                    centres.astype(np.float32), stamp=stamp, frame_id=topics.WORLD_FRAME,
                    probability=p))
        elif isinstance(fusion, CoarseFineFusion):
            points = points_message(prob, self.grid, threshold, stamp,
                                    fusion.occupied(threshold), views)
            extra['refined_cells'] = fusion.refined_cells
        else:
            points = points_message(prob, self._centers, threshold, stamp, views=views)
        self._published_ns.append(stamp)
        self.points_pub.publish(points)
        if self.grid_pub is not None:
            self.grid_pub.publish(grid_message(prob, stamp))
        self._publish_diagnostics(stamp, state='running', occupied=int(points.width),
                                  fused=synced.present, fusion_ms=ms, extra=extra)

    # -- diagnostics -------------------------------------------------------------------------
    def _publish_diagnostics(self, stamp_ns: int, state: str, detail: str = '',
                             occupied: int | None = None, fused=(), fusion_ms=None,
                             extra: dict | None = None) -> None:
        names = [c.name for c in self.cameras]
        active = [n for n, a in zip(names, self.sync.active, strict=True) if a]
        absent = [n for k, (n, a) in enumerate(zip(names, self.sync.active, strict=True))
                  if not a and k not in self._excluded]
        drops = self.sync.drops
        status = DiagnosticStatus()
        status.name = f'{NODE_NAME}: occupancy fusion'
        status.hardware_id = NODE_NAME
        if state == 'waiting':
            status.level = DiagnosticStatus.WARN
            status.message = detail
        elif absent or self._excluded:
            status.level = DiagnosticStatus.WARN
            gone = [f'{n} absent' for n in absent] + [
                f'{self.cameras[i].name} left out' for i in sorted(self._excluded)]
            status.message = f'fusing {len(active)} of {len(names)} cameras ({", ".join(gone)})'
        else:
            status.level = DiagnosticStatus.OK
            status.message = f'fusing {len(names)} cameras'
        values = {
            'state': state,
            'cameras_active': ','.join(active),
            'cameras_absent': ','.join(absent),
            'cameras_fused': ','.join(names[i] for i in fused),
            'sets_fused': self.sets_fused,
            'dropout_events': self.dropout_events,
            'rejected_images': sum(self.rejected),
            'not_ready_images': sum(self.not_ready),
            'cameras_excluded': ','.join(self.cameras[i].name for i in sorted(self._excluded)),
            'min_cameras': self.min_cameras,
            'sets_too_few_cameras': self.too_few_cameras,
            'sets_skipped': self._work.skipped,
            'sets_waiting': self._work.waiting,
            'frames_incomplete': self.sync.frames_incomplete,
            'lost_by_middleware': sum(self.lost),
            **{f'sync_drops_{k}': v for k, v in drops.items()},
            'voxels': (self.fusion.box_grid.num_voxels if isinstance(self.fusion, FollowingFusion)
                       else self.grid.num_voxels),
            **(extra or {}),
        }
        if occupied is not None:
            values['occupied_voxels'] = occupied
        if fusion_ms is not None:
            values['fusion_ms'] = f'{fusion_ms:.2f}'
            values['fusion_ms_mean_last_100'] = f'{np.mean(self._fusion_ms):.2f}'
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = ns_to_stamp(stamp_ns) if stamp_ns >= 0 else Time()
        msg.header.frame_id = topics.WORLD_FRAME
        msg.status = [status]
        self.diag_pub.publish(msg)


def main(args=None):
    try:
        init_ros(args)
    except ValueError as exc:
        print(f'occ-fusion: {exc}', file=sys.stderr)
        return 1
    node = executor = None
    try:
        # the executor before the node (blob_tracker.node.main says why)
        executor = SingleThreadedExecutor()
        node = FusionNode()
        spin(node, executor)   # wakes to see a SIGINT (node_util.spin)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:
        # A bad parameter or file: say which, without a traceback.
        print(f'occ-fusion: {exc}', file=sys.stderr)
        return 1
    finally:
        finish(node, executor)
    return 0


if __name__ == '__main__':
    sys.exit(main())
