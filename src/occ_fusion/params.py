"""Configuration of the fusion node ``occ-fusion``: every parameter, its default, range and meaning.

Pure (no rclpy): :class:`FusionNodeConfig` is the frozen dataclass the node reads its ROS
parameters into (:func:`occ_msgs_py.node_util.read_dataclass`); the sensor-model parameters are
:class:`occ_fusion.fusion.FusionParams`, declared under the ``fusion.`` prefix with the
descriptions and ranges of :data:`FUSION_PARAM_META`. ``config/occ_mocap.yaml`` shows them all.

Per-camera topics
-----------------
``image_topics`` names the cameras (``/cam3/image_raw`` is camera ``cam3``: the first name of
the topic's namespace, or ``camI`` for a topic without one). Its siblings default to the same
namespace: ``/cam3/camera_info``, ``/cam3/background/image_raw``, ``/cam3/silhouette``.

Background source (``background_file``)
---------------------------------------
- ``''``: learn from the background topics, the first ``background_frames`` frames per camera;
- a path holding ``{name}`` or ``{index}`` (``bg/{name}.npz``): one
  :class:`~occ_fusion.background.BackgroundModel` file per camera, the placeholder filled with the
  camera's name (``cam3``) or index (``3``);
- a directory: ``<directory>/<name>.npz`` per camera (what ``background_save_dir`` writes).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from occ_fusion.background import DEFAULT_SIGMA_FLOOR, check_sigma_floor
from occ_fusion.fusion import FusionParams
from occ_fusion.grid import GridSpec
from occ_msgs_py.node_util import ParamMeta, dataclass_parameters, param_field
from occ_msgs_py.topics import default_image_topics

NODE_NAME = 'occ_fusion'
FUSION_PREFIX = 'fusion'
INPUT_MODES = ('images', 'silhouettes')
IMAGE_TRANSPORTS = ('raw', 'compressed')
GRID_MODES = ('follow', 'fixed')


def camera_namespace_of(topic: str) -> str:
    """``/cam3/image_raw`` -> ``/cam3``; ``/image_raw`` -> ``''``."""
    return topic.rstrip('/').rsplit('/', 1)[0]


def sibling_topic(topic: str, leaf: str) -> str:
    """The topic ``leaf`` in the namespace of ``topic`` (``/cam3/image_raw``, ``camera_info`` ->
    ``/cam3/camera_info``), as image_transport pairs an image with its camera_info."""
    return f'{camera_namespace_of(topic)}/{leaf}'


def camera_name_of(topic: str, index: int) -> str:
    """Camera name for ``topic``: the first element of its namespace, else ``cam<index>``."""
    parts = [p for p in camera_namespace_of(topic).split('/') if p]
    return parts[0] if parts else f'cam{index}'


def _derive(leaf):
    return lambda values: tuple(sibling_topic(t, leaf) for t in values['image_topics'])


@dataclasses.dataclass(frozen=True)
class FusionNodeConfig:
    """Parameters of the fusion node (read once at start; see the module docstring)."""

    image_topics: tuple[str, ...] = param_field(
        tuple(default_image_topics()),
        description='sensor_msgs/Image topics, one per camera; they name the cameras and their '
                    'order (/cam3/image_raw is cam3)',
        constraints='at least one, no duplicates')
    camera_info_topics: tuple[str, ...] = param_field(
        (), description='sensor_msgs/CameraInfo topics (world-to-pixel P, see topics.py), one per '
                        'image topic; default: camera_info beside each image topic',
        derive=_derive('camera_info'), constraints='same length as image_topics')
    background_topics: tuple[str, ...] = param_field(
        (), description='empty-scene image topics to learn the background from; default: '
                        'background/image_raw beside each image topic',
        derive=_derive('background/image_raw'), constraints='same length as image_topics')
    silhouette_topics: tuple[str, ...] = param_field(
        (), description='mono8 silhouette topics (255 = foreground) used when input_mode is '
                        'silhouettes; default: silhouette beside each image topic',
        derive=_derive('silhouette'), constraints='same length as image_topics')
    input_mode: str = param_field(
        'images', description='images: fuse colour images against the background model; '
                              'silhouettes: fuse the silhouette topics (no background needed)',
        constraints='images or silhouettes')
    image_transport: str = param_field(
        'raw', description='raw: sensor_msgs/Image on each image topic (rgb8, bgr8, mono8, '
                           'yuv422/UYVY, yuv422_yuy2/YUYV, bayer_*8); compressed: '
                           'sensor_msgs/CompressedImage (jpeg, png) on <image topic>/compressed, '
                           "as image_transport's compressed plugin publishes it",
        constraints='raw or compressed')
    reliable_images: bool = param_field(
        False, description='subscribe to images reliably (offline: occ-replay play --reliable); '
                           'a reliable subscriber does not match best-effort publishers such as '
                           'camera drivers')
    background_frames: int = param_field(
        20, description='frames per camera the background model is learned from', range=(1, 10000))
    background_sigma_floor: tuple[float, ...] = param_field(
        tuple(float(v) for v in DEFAULT_SIGMA_FLOOR),
        description='lower bound of the background sigma, Y, U, V (8-bit intensity units)',
        constraints='1 or 3 positive values')
    background_file: str = param_field(
        '', description="'' = learn from background_topics; else saved models: a path with "
                        '{name} or {index} (one .npz per camera) or a directory of <name>.npz')
    background_save_dir: str = param_field(
        '', description="'' = do not save; else write each learned model to <dir>/<name>.npz")
    rig_file: str = param_field(
        '', description="'' = cameras from CameraInfo (extrinsics in P); else a rig YAML "
                        '(occ_msgs_py.rig) whose cameras are matched by name; camera_info is '
                        'then not needed')
    props_file: str = param_field(
        '', description="'' = none; else a YAML file of static props (a chair, a stool: boxes "
                        'in world m, occ_fusion.props): voxels inside one are not the person, '
                        'and a prop hides what is behind it (a camera carries no evidence there)')
    grid_mode: str = param_field(
        'follow', description='follow: the capture volume, fine only in a box that follows the '
                              'person (occ_fusion.follow); fixed: the box grid_min..grid_max',
        constraints='follow or fixed')
    grid_min: tuple[float, ...] = param_field(
        (-1.0, -1.0, 0.0), description='grid_mode fixed: grid box min corner x, y, z in world (m)',
        constraints='3 values, each below grid_max')
    grid_max: tuple[float, ...] = param_field(
        (1.0, 1.0, 2.0), description='grid_mode fixed: grid box max corner x, y, z in world (m); '
                                     'snapped to a whole number of voxels',
        constraints='3 values')
    voxel_size: float = param_field(
        0.02, description='voxel edge (m)', range=(0.001, 1.0))
    coarse_factor: int = param_field(
        2, description='voxels per coarse cell edge of the coarse-to-fine fusion '
                       '(occ_fusion.multires); 1 = every voxel of the fixed grid (exact, slower)',
        range=(1, 8), constraints='>= 2 in grid_mode follow')
    refine_threshold: float = param_field(
        0.5, description='coarse probability from which a cell and its neighbours get fine '
                         'voxels; the other voxels read 0', range=(0.01, 0.99))
    follow_box_size: tuple[float, ...] = param_field(
        (2.0, 2.0), description='grid_mode follow: x, y extent of the fine box (m; it spans the '
                                'volume height)', constraints='2 positive values')
    follow_height: float = param_field(
        2.2, description='grid_mode follow: top of the capture volume (m; the floor is z = 0)',
        range=(0.1, 10.0))
    follow_min_cameras: int = param_field(
        0, description='grid_mode follow: cameras that must see a cell of the capture volume; '
                       '0 = all', range=(0, 256))
    follow_search_period: int = param_field(
        5, description='grid_mode follow: frames between two searches of the whole volume '
                       '(8 cm cells); also every frame while the box holds nobody',
        range=(1, 1000))
    follow_min_voxels: int = param_field(
        200, description='grid_mode follow: voxels above 0.5 that make the box hold a person',
        range=(1, 1000000))
    follow_step: float = param_field(
        0.1, description="grid_mode follow: move of the person's centre (m) after which the box "
                         'is recentred on them', range=(0.0, 10.0))
    sync_slop: float = param_field(
        0.0, description='largest stamp spread inside a synchronised set (s); 0 = exact stamps',
        range=(0.0, 10.0), constraints='below half the frame period')
    sync_queue_size: int = param_field(
        10, description='images kept per camera while waiting for the others', range=(1, 1000))
    skip_stale: bool = param_field(
        True, description='true (live): a frame set that finds the fusion queue full pushes '
                          'out the oldest waiting one, skipped and counted (sets_skipped), so '
                          'the node fuses the newest; false (lossless, with a paced player): '
                          'the images wait for room, every set is fused in order')
    work_queue_size: int = param_field(
        1, description='complete frame sets waiting for the fusion, which runs on a thread of '
                       'its own (see skip_stale); 0 = fuse in the image callback',
        range=(0, 100))
    pace_topic: str = param_field(
        '', description="'' = fuse the newest set whenever one is ready; else a "
                        'sensor_msgs/JointState topic whose header stamp says which frame the '
                        'consumer finished (joint_states: the tracker): while pace_window fused '
                        'sets are unanswered there the fusion waits (up to pace_timeout), and the '
                        'sets that come meanwhile are skipped and counted, so live the fusion '
                        'does not fuse frames the tracker would skip. No publisher on it: no '
                        'waiting')
    pace_window: int = param_field(
        2, description='fused sets that may wait for an answer on pace_topic', range=(1, 100))
    pace_timeout: float = param_field(
        1.0, description='longest wait for an answer on pace_topic (s, wall time)',
        range=(0.01, 60.0))
    camera_timeout: float = param_field(
        1.0, description='silence, in stamp time and in wall time, after which a camera is '
                         'fused without (s)',
        range=(0.001, 3600.0))
    min_cameras: int = param_field(
        0, description='a frame set is fused only with images of at least this many cameras, '
                       'and the node starts only with this many usable cameras; 0 = half the '
                       'cameras, rounded up', range=(0, 1000))
    watch_calibration: bool = param_field(
        False, description="keep each camera_info subscription after its camera's first "
                           'calibration, to warn when the calibration changes (the first one '
                           'is kept either way; a driver sends camera_info with every image, '
                           'and each costs the node a callback: off, the subscriptions go)')
    start_grace: float = param_field(
        10.0, description='wall-clock seconds of capture images after which a camera still '
                          'without a usable camera_info or any background frame is left out '
                          '(named in a warning) and the others start', range=(0.1, 3600.0))
    warm_start: bool = param_field(
        True, description='at start, on the fusion thread before the fusion is built, fuse a toy '
                          'scene with a throwaway fusion of this grid_mode and input_mode (about '
                          '0.5 s), so that the first frame set does not wait for the compiled '
                          'kernels to load (occ_fusion.warm)')
    publish_threshold: float = param_field(
        0.5, description='voxels with probability above this go to /occupancy/points',
        range=(0.0, 1.0))
    publish_grid: bool = param_field(
        True, description='publish the full grid on /occupancy/grid (4 bytes per voxel)')
    publish_tf: bool = param_field(
        True, description='publish /tf_static once set up: the optical frame (camN_optical) in '
                          'world of every fused camera the rig file or P placed (needs '
                          'tf2_msgs)')


#: Descriptions and ranges of the ``fusion.*`` parameters (FusionParams' own defaults).
FUSION_PARAM_META = {
    'P_D': ParamMeta('detection probability P_D of eq. 5', (0.0, 1.0)),
    'P_FA': ParamMeta('false-alarm probability P_FA of eq. 6', (0.0, 1.0)),
    'p_S': ParamMeta('p(S=1) of eqs. 3-4: a window pixel samples the voxel', (0.0, 1.0)),
    'p_R': ParamMeta('p(R=1) of eq. 4: another object on the viewing line causes the '
                     'detection', (0.0, 1.0)),
    'k': ParamMeta('side of the k x k pixel window of Algorithm 1 (pixels, odd)', (1, 31, 2)),
    'prior': ParamMeta('voxel prior p(G=1) of eq. 1', (1e-6, 1.0 - 1e-6)),
    'shadow_height': ParamMeta('m: voxels below it allow a shadowed background (0 = eq. 8)',
                               (0.0, 10.0)),
    'shadow_alpha_min': ParamMeta('darkest brightness factor of the shadowed background',
                                  (1e-3, 10.0)),
    'shadow_alpha_max': ParamMeta('brightest brightness factor of the shadowed background',
                                  (1e-3, 10.0)),
}


def parameter_table() -> list[tuple[str, str, object]]:
    """Every parameter of the node: ``(name, type name, default)``; array defaults that follow
    ``image_topics`` are derived from its default."""
    rows = []
    values = {}
    for name, field, type_name, default, meta in dataclass_parameters(FusionNodeConfig):
        if meta.derive is not None and default == ():
            default = meta.derive(values)
        values[field] = default
        rows.append((name, type_name, default))
    for name, _, type_name, default, _ in dataclass_parameters(FusionParams, FUSION_PREFIX,
                                                              FUSION_PARAM_META):
        rows.append((name, type_name, default))
    return rows


@dataclasses.dataclass(frozen=True)
class CameraTopics:
    """One camera's name and topics."""


    index: int
    name: str
    image: str
    camera_info: str
    background: str
    silhouette: str
    input_topic: str  # what the node fuses: the image topic, or the silhouette topic


def _check_list(config: FusionNodeConfig, name: str, n: int) -> tuple[str, ...]:
    values = getattr(config, name)
    if len(values) != n:
        raise ValueError(f'parameter {name} has {len(values)} topics, image_topics has {n}: '
                         'give one per camera (or leave it empty for the default)')
    return values


def resolve_cameras(config: FusionNodeConfig) -> list[CameraTopics]:
    """The cameras of ``config`` with their topics (derived defaults filled in).

    Raises ValueError naming the parameter for an empty or duplicated ``image_topics``, sibling
    lists of another length, duplicate camera names, or an unknown ``input_mode``.
    """
    images = config.image_topics
    if not images:
        raise ValueError('parameter image_topics is empty: give one image topic per camera')
    if len(set(images)) != len(images):
        raise ValueError(f'parameter image_topics names a topic twice: {list(images)}')
    if config.image_transport not in IMAGE_TRANSPORTS:
        raise ValueError(f'parameter image_transport must be one of {IMAGE_TRANSPORTS}, '
                         f'got {config.image_transport!r}')
    if config.input_mode not in INPUT_MODES:
        raise ValueError(f'parameter input_mode must be one of {INPUT_MODES}, '
                         f'got {config.input_mode!r}')
    n = len(images)
    lists = {}
    for name, leaf in (('camera_info_topics', 'camera_info'),
                       ('background_topics', 'background/image_raw'),
                       ('silhouette_topics', 'silhouette')):
        given = getattr(config, name)
        lists[name] = (_check_list(config, name, n) if given
                       else tuple(sibling_topic(t, leaf) for t in images))
    names = [camera_name_of(t, i) for i, t in enumerate(images)]
    if len(set(names)) != n:
        raise ValueError(f'parameter image_topics gives cameras the same name: {names} '
                         '(put each camera in its own namespace)')
    out = []
    for i in range(n):
        cam = CameraTopics(index=i, name=names[i], image=images[i],
                           camera_info=lists['camera_info_topics'][i],
                           background=lists['background_topics'][i],
                           silhouette=lists['silhouette_topics'][i],
                           input_topic=(images[i] if config.input_mode == 'images'
                                   else lists['silhouette_topics'][i]))
        out.append(cam)
    return out


def grid_spec(config: FusionNodeConfig) -> GridSpec:
    """The grid of ``config``; ValueError naming grid_min/grid_max/voxel_size when bad."""
    try:
        return GridSpec(config.grid_min, config.grid_max, config.voxel_size)
    except ValueError as exc:
        raise ValueError(f'parameters grid_min/grid_max/voxel_size: {exc}') from None


def background_paths(config: FusionNodeConfig, cameras: list[CameraTopics]) -> list[Path] | None:
    """Per camera, the background file to load; None when the background is learned.

    Raises ValueError naming ``background_file`` when a file is missing.
    """
    spec = config.background_file
    if not spec:
        return None
    if '{name}' in spec or '{index}' in spec:
        paths = [Path(spec.format(name=c.name, index=c.index)) for c in cameras]
    elif Path(spec).is_dir():
        paths = [Path(spec) / f'{c.name}.npz' for c in cameras]
    else:
        raise ValueError(f'parameter background_file={spec!r} is neither a directory nor a path '
                         'with {name} or {index} (one .npz per camera)')
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise ValueError(f'parameter background_file={spec!r}: no such file: '
                         f'{", ".join(missing)}')
    return paths


def follow_params(config: FusionNodeConfig):
    """The :class:`~occ_fusion.follow.FollowParams` of ``config``."""
    from occ_fusion.follow import FollowParams

    return FollowParams(voxel_size=config.voxel_size, factor=config.coarse_factor,
                        refine_threshold=config.refine_threshold, height=config.follow_height,
                        min_cameras=config.follow_min_cameras,
                        box_size=tuple(config.follow_box_size),
                        search_period=config.follow_search_period,
                        min_voxels=config.follow_min_voxels, follow_step=config.follow_step,
                        threshold=config.publish_threshold)


def check_config(config: FusionNodeConfig) -> tuple[list[CameraTopics], GridSpec]:
    """Validate everything that does not need a camera; return the cameras and the grid (in
    grid_mode follow the grid is found from the cameras later; this one is unused)."""
    cameras = resolve_cameras(config)
    grid = grid_spec(config)
    if config.grid_mode not in GRID_MODES:
        raise ValueError(f'parameter grid_mode must be one of {GRID_MODES}, '
                         f'got {config.grid_mode!r}')
    if config.grid_mode == 'follow':
        if config.coarse_factor < 2:
            raise ValueError('parameter coarse_factor must be >= 2 in grid_mode follow, got '
                             f'{config.coarse_factor}')
        if len(config.follow_box_size) != 2 or min(config.follow_box_size) <= 0:
            raise ValueError('parameter follow_box_size needs 2 positive values (x, y, m), got '
                             f'{list(config.follow_box_size)}')
        if config.follow_min_cameras > len(cameras):
            raise ValueError(f'parameter follow_min_cameras={config.follow_min_cameras} exceeds '
                             f'the {len(cameras)} cameras')
    if config.props_file and not os.path.isfile(config.props_file):
        raise ValueError(f'parameter props_file={config.props_file!r}: no such file')
    if config.rig_file and not os.path.isfile(config.rig_file):
        raise ValueError(f'parameter rig_file={config.rig_file!r}: no such file')
    background_paths(config, cameras)
    if config.min_cameras > len(cameras):
        raise ValueError(f'parameter min_cameras={config.min_cameras} exceeds the '
                         f'{len(cameras)} cameras of image_topics')
    try:
        check_sigma_floor(config.background_sigma_floor)
    except ValueError as exc:
        raise ValueError(f'parameter background_sigma_floor: {exc}') from None
    return cameras, grid
