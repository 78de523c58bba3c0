"""Configuration of the tracker node ``blob-tracker``: every parameter, its default and meaning.

Pure (no rclpy): :class:`TrackerNodeConfig` is the frozen dataclass the node reads its own ROS
parameters into (:func:`occ_msgs_py.node_util.read_dataclass`); the algorithm's parameters are
:class:`blob_tracker.tracker_params.TrackerParams`, declared under the ``tracker.`` prefix, with
the descriptions and ranges of its fields' metadata (:func:`tracker_param_meta`); the
measurements behind their defaults are in ``docs/tracker_parameters.md``.
``config/occ_mocap.yaml`` (section ``blob_tracker``) lists them all; :func:`default_yaml_section`
writes that section from the code, so the two cannot drift.
"""

from __future__ import annotations

import dataclasses

from occ_msgs_py.node_util import ParamMeta, dataclass_parameters, param_field
from occ_msgs_py.topics import (
    OCCUPANCY_CAMERAS_TOPIC,
    OCCUPANCY_POINTS_TOPIC,
    WORLD_FRAME,
    relative,
)

NODE_NAME = 'blob_tracker'
TRACKER_PREFIX = 'tracker'


@dataclasses.dataclass(frozen=True)
class TrackerNodeConfig:
    """Parameters of the tracker node (read once at start; see the module docstring)."""

    input_topic: str = param_field(
        relative(OCCUPANCY_POINTS_TOPIC),
        description='sensor_msgs/PointCloud2 of occupied voxel centres (x, y, z float32, world '
                    'frame, m) with an optional "probability" field in [0, 1] used as weight')
    cameras_topic: str = param_field(
        relative(OCCUPANCY_CAMERAS_TOPIC),
        description='std_msgs/String (reliable, transient local) holding the rig YAML of the '
                    "cameras the grid was fused from (the fusion node's): the arm check "
                    'renders their silhouettes of the grid (tracker.arm_silhouette_weight); '
                    'until it comes, or empty, the arm check goes without them')
    input_reliable: bool = param_field(
        True, description='subscribe reliable (offline runs: no drop) instead of best effort '
                          '(live: never block the fusion node; matches any publisher)')
    queue_depth: int = param_field(
        10, description='subscription queue depth (messages)', range=(1, 1000))
    skip_stale: bool = param_field(
        True, description='true (live): a cloud that finds the tracker queue full pushes out '
                          'the oldest waiting one, skipped and counted (frames_skipped), so '
                          'the tracker works on the newest grid; false (lossless, with a paced '
                          'player): the cloud waits for room, every cloud is tracked in order')
    work_queue_size: int = param_field(
        1, description='clouds waiting for the tracker, which runs on a thread of its own (see '
                       'skip_stale); 0 = track in the subscription callback', range=(0, 100))
    min_probability: float = param_field(
        0.0, description='voxels whose probability is below this are dropped before tracking '
                         '(0 keeps all that the fusion node published)', range=(0.0, 1.0))
    min_cameras: int = param_field(
        2, description='a grid none of whose voxels this many fused cameras see (the "cameras" '
                       'field of the cloud) is refused, not tracked: one or two views make a '
                       'wrong person (a cone, a wedge), not a thinner one; counted as '
                       'grids_too_few_cameras. A cloud without that field is tracked as it is',
        range=(1, 255))
    warm_start: bool = param_field(
        True, description='at start, before subscribing, track a synthetic person with a '
                          'throwaway tracker (about 1 s), so that the first real frame does '
                          'not wait for the compiled kernels to load (blob_tracker.warm)')
    model_file: str = param_field(
        '', description='skeleton model YAML (skeleton_ik format); empty: the default adult model')
    pose_file: str = param_field(
        '', description="initial pose YAML (skeleton_ik.pose format), the paper's mechanism (a); "
                        'empty: automatic initialisation from the first frames')
    blob_file: str = param_field(
        '', description='initial blob file written by the tracker, used with pose_file; empty: '
                        "blobs from the model's radius hints")
    frame_id: str = param_field(
        WORLD_FRAME, description="frame of the outputs when the input has none (the input's "
                                 'frame_id is kept otherwise)')
    publish_tf: bool = param_field(
        True, description='publish /tf per posed frame: the world pose of every link of the '
                          "subject's URDF (/robot_description), stamped with the frame (needs "
                          'tf2_msgs)')
    publish_markers: bool = param_field(
        True, description='publish /skeleton/markers (bones, joints, blob ellipsoids)')
    marker_sigma: float = param_field(
        2.0, description='blob ellipsoid semi-axes in standard deviations of the blob',
        range=(0.1, 10.0))
    bone_width: float = param_field(
        0.02, description='line width of the bones in the markers, m', range=(0.001, 0.5))
    joint_diameter: float = param_field(
        0.04, description='sphere diameter of the joints in the markers, m', range=(0.001, 0.5))


# -- the algorithm's parameters -------------------------------------------------------------------
def tracker_param_meta(cls=None) -> dict[str, ParamMeta]:
    """ROS descriptions and ranges of :class:`~blob_tracker.tracker_params.TrackerParams` fields.

    Read from each field's ``metadata`` (``description``, ``range``, ``constraints``,
    :func:`occ_msgs_py.node_util.param_field`); a field without a description is named.
    """
    if cls is None:
        from blob_tracker.tracker_params import TrackerParams as cls
    meta = {}
    for f in dataclasses.fields(cls):
        md = f.metadata or {}
        meta[f.name] = ParamMeta(description=md.get('description') or f'{cls.__name__}.{f.name}',
                                 range=md.get('range'), constraints=md.get('constraints', ''))
    return meta


def tracker_params_from_values(values: dict, cls=None):
    """A ``TrackerParams`` from declared parameter values (``{field: value}``)."""
    if cls is None:
        from blob_tracker.tracker_params import TrackerParams as cls
    if hasattr(cls, 'from_dict'):
        return cls.from_dict(dict(values))
    return cls(**values)


def all_parameters(tracker_cls=None) -> list[tuple]:
    """``[(parameter name, field, type name, default, ParamMeta)]`` for the node's own
    parameters followed by the tracker's (``tracker.`` prefix), in declaration order."""
    if tracker_cls is None:
        from blob_tracker.tracker_params import TrackerParams as tracker_cls
    return (dataclass_parameters(TrackerNodeConfig)
            + dataclass_parameters(tracker_cls, TRACKER_PREFIX, tracker_param_meta(tracker_cls)))


def default_yaml_section(tracker_cls=None) -> dict:
    """The ``blob_tracker`` section of the params file with every default, as plain data:
    ``{'blob_tracker': {'ros__parameters': {..., 'tracker': {...}}}}``."""
    params: dict = {}
    for name, _field, _type, default, _meta in all_parameters(tracker_cls):
        value = list(default) if isinstance(default, tuple) else default
        node = params
        *parents, leaf = name.split('.')
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return {NODE_NAME: {'ros__parameters': params}}


def flatten_section(section: dict, prefix: str = '') -> dict:
    """``{'a': {'b': 1}}`` -> ``{'a.b': 1}`` (how ROS reads nested YAML parameter names)."""
    out = {}
    for key, value in section.items():
        name = f'{prefix}.{key}' if prefix else str(key)
        if isinstance(value, dict):
            out.update(flatten_section(value, name))
        else:
            out[name] = value
    return out
