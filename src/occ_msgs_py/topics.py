"""Every topic name, frame id and message convention of the pipeline, in one place.

Units follow REP 103: metres, radians, seconds; the fixed frame is ``world`` (z up, floor at
z = 0 for our synthetic rigs). Camera frames follow the optical convention of REP 103
(x right, y down, z forward) and are named ``camN_optical``.

How extrinsics travel
---------------------
There is no tf2_msgs wheel, so a bag carries each camera's pose in its ``sensor_msgs/CameraInfo``:
``P`` is the full 3x4 world-to-pixel projection matrix ``K [R | t]`` of the *undistorted* camera
(``R``, ``t`` map world points to the camera frame), and the message's ``header.frame_id`` is
``world`` to say so. ``K`` and ``D`` carry the intrinsics and OpenCV plumb-bob distortion as usual,
and ``R`` (the rectification rotation, unused by monocular cameras) is the identity.
:func:`occ_msgs_py.conversions.camera_info_to_model` recovers ``R`` and ``t`` as
``K^-1 P``. A ROS camera driver publishes ``P = K [I | 0]``; that bag would need the extrinsics
from a rig file instead (``rig_file`` parameter of the fusion node).

Background frames
-----------------
Empty-scene frames for the background model travel on ``/camN/background/image_raw`` with the
same stamps scheme (they are recorded before the first capture frame), so a bag is
self-contained: replaying it is all the fusion node needs.
"""

from __future__ import annotations

WORLD_FRAME = 'world'
DEFAULT_NUM_CAMERAS = 8

CLOCK_TOPIC = '/clock'

# Outputs of the fusion node, all stamped with the images' capture stamp, frame ``world``:
# - OCCUPANCY_POINTS_TOPIC: sensor_msgs/PointCloud2, float32 fields x, y, z (voxel centre, m) and
#   probability, for the voxels above the node's ``publish_threshold`` (what RViz/Foxglove show and
#   what the tracker consumes).
# - OCCUPANCY_GRID_TOPIC: the full grid, lossless: sensor_msgs/PointCloud2 with one float32 field
#   ``probability``, height 1, width nx*ny*nz, in the grid's C order (index [ix, iy, iz] along x, y,
#   z; see occ_fusion.grid).
# - OCCUPANCY_GRID_INFO_TOPIC: its geometry, latched (transient local): nav_msgs/MapMetaData with
#   resolution = voxel size (m), width = nx, height = ny, origin = the grid's min corner;
#   nz = grid width / (nx * ny).
# - OCCUPANCY_COARSE_POINTS_TOPIC (grid_mode follow only): the search cells (8 cm by default)
#   above 0.5 anywhere in the capture volume, same fields as OCCUPANCY_POINTS_TOPIC, on the frames
#   that search.
# OCCUPANCY_GRID_TOPIC and OCCUPANCY_GRID_INFO_TOPIC are published in grid_mode fixed only (the
# following box moves; its corners are in the diagnostics).
OCCUPANCY_POINTS_TOPIC = '/occupancy/points'
OCCUPANCY_COARSE_POINTS_TOPIC = '/occupancy/coarse_points'
OCCUPANCY_GRID_TOPIC = '/occupancy/grid'
OCCUPANCY_GRID_INFO_TOPIC = '/occupancy/grid_info'
FUSION_DIAGNOSTICS_TOPIC = '/occupancy/diagnostics'
# The cameras the fusion node fuses (std_msgs/String holding a rig file's YAML,
# occ_msgs_py.rig), reliable + transient local, published once it is set up: the tracker
# renders their silhouettes of the grid for its arm check.
OCCUPANCY_CAMERAS_TOPIC = '/occupancy/cameras'

# Outputs of the tracker node.
JOINT_STATES_TOPIC = '/joint_states'
SKELETON_MARKERS_TOPIC = '/skeleton/markers'
KEYPOINTS_TOPIC = '/skeleton/keypoints'
TRACKER_DIAGNOSTICS_TOPIC = '/skeleton/diagnostics'
# The skeleton model in use (std_msgs/String holding the model YAML), latched: automatic
# initialisation estimates the subject's bone lengths, and rebuilding keypoints from
# /joint_states needs them.
SKELETON_MODEL_TOPIC = '/skeleton/model'
# The same subject as a URDF (std_msgs/String, reliable + transient local), whose joints are the
# names of /joint_states: robot_state_publisher, RViz's RobotModel and Foxglove show it.
ROBOT_DESCRIPTION_TOPIC = '/robot_description'

# The 15 keypoints, in this order everywhere (ground truth TRC, tracker output, evaluation).
KEYPOINT_NAMES = (
    'pelvis', 'neck', 'head',
    'l_shoulder', 'l_elbow', 'l_wrist',
    'r_shoulder', 'r_elbow', 'r_wrist',
    'l_hip', 'l_knee', 'l_ankle',
    'r_hip', 'r_knee', 'r_ankle',
)


def camera_name(index: int) -> str:
    """Name of camera ``index`` (0-based): ``camN``."""
    if index < 0:
        raise ValueError(f'camera index must be >= 0, got {index}')
    return f'cam{index}'


def camera_index(topic: str) -> int | None:
    """The camera index of a per-camera topic (``/cam3/camera_info`` -> 3), else None."""
    head = topic.lstrip('/').split('/', 1)[0]
    if head.startswith('cam') and head[3:].isdigit() and '/' in topic.lstrip('/'):
        return int(head[3:])
    return None


def camera_namespace(index: int) -> str:
    return '/' + camera_name(index)


def image_topic(index: int) -> str:
    """``/camN/image_raw`` (sensor_msgs/Image)."""
    return camera_namespace(index) + '/image_raw'


def camera_info_topic(index: int) -> str:
    """``/camN/camera_info`` (sensor_msgs/CameraInfo, world-to-pixel ``P``; see module doc)."""
    return camera_namespace(index) + '/camera_info'


def background_topic(index: int) -> str:
    """``/camN/background/image_raw``: frames of the empty scene, before the capture."""
    return camera_namespace(index) + '/background/image_raw'


def is_background_topic(name: str) -> bool:
    """Whether ``name`` is a camera's background topic (``.../background/image_raw``)."""
    return name.endswith('/background/image_raw')


def silhouette_topic(index: int) -> str:
    """``/camN/silhouette`` (mono8, 255 = foreground) for data that ships silhouettes."""
    return camera_namespace(index) + '/silhouette'


def optical_frame(index: int) -> str:
    return camera_name(index) + '_optical'


#: Topics that stay absolute whatever the namespace: time and transforms are one per graph.
GLOBAL_TOPICS = (CLOCK_TOPIC, '/tf', '/tf_static')


def relative(name: str) -> str:
    """The name a node uses for a topic: relative, so that it resolves in the node's namespace
    (``--ros-args -r __ns:=/lab1`` moves ``/occupancy/points`` to ``/lab1/occupancy/points``);
    in the root namespace it is the absolute name of this module. :data:`GLOBAL_TOPICS` stay
    absolute."""
    return name if name in GLOBAL_TOPICS else name.lstrip('/')


def default_image_topics(num_cameras: int = DEFAULT_NUM_CAMERAS) -> list[str]:
    """``cam0/image_raw`` ...: relative, so that the cameras follow the node's namespace."""
    return [relative(image_topic(i)) for i in range(num_cameras)]
