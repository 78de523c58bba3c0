"""A warm start for the tracker node: its compiled kernels loaded before the first real frame.

numba loads a cached kernel on its first call (about 30 ms each), and the tracker's modules
import lazily: the first tracked frame of a fresh process paid about half a second for it, on
top of the automatic start's own work, and every frame queued behind it (``occ-mocap run`` on an
8-camera bag: the first frame's latency about 1 s). :func:`warm_start` runs a throwaway
:class:`~blob_tracker.tracker.Tracker` with the node's parameters on a synthetic person
(:func:`synthetic_person`: the model standing, its bones thickened to their radius hints and
voxelised, seen by :func:`toy_cameras` for the arm check's silhouettes) through the automatic
start, tracking and the limb calibration, so that the node's own tracker finds every kernel
loaded. The node does it before it subscribes (parameter
``warm_start``); nothing of the throwaway tracker is kept.
"""

from __future__ import annotations

import time

import numpy as np

from blob_tracker.blobs import squared_distances_to_segment
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose

#: Radius (m) of a bone without a radius hint in the model.
DEFAULT_RADIUS_M = 0.05


def synthetic_person(model: SkeletonModel, voxel_m: float, pose: Pose | None = None,
                     x_offset_m: float = 0.0) -> np.ndarray:
    """Centres (N, 3) of the ``voxel_m`` voxels within their bone's radius of the model's bone
    segments in ``pose`` (default: standing, arms 0.4 rad from the body, feet on the floor
    z = 0), shifted by ``x_offset_m`` along x."""
    if pose is None:
        angles = model.zero_angles()
        for name, value in (('l_shoulder_abduction', 0.4), ('r_shoulder_abduction', 0.4)):
            if name in model.joint_names:
                angles[model.joint_names.index(name)] = value
        pose = Pose.for_model(model, model.clamp(angles))
        lowest = forward_kinematics(model, pose).joint_positions[:, 2].min()
        pose = Pose.for_model(model, pose.angles, root_translation=(0.0, 0.0, -lowest + 0.04))
    fk = forward_kinematics(model, pose)
    segs = fk.bone_segments()
    starts, ends = np.asarray(segs.start), np.asarray(segs.end)
    r = np.where(np.asarray(segs.radii) > 0, segs.radii, DEFAULT_RADIUS_M)
    lo = np.minimum(starts, ends).min(axis=0) - r.max()
    hi = np.maximum(starts, ends).max(axis=0) + r.max()
    axes = [np.arange(np.floor(lo[i] / voxel_m) * voxel_m + 0.5 * voxel_m, hi[i], voxel_m)
            for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
    inside = np.zeros(len(grid), dtype=bool)
    for a, b, radius in zip(starts, ends, r, strict=True):
        inside |= squared_distances_to_segment(grid, a, b) <= radius * radius
    points = grid[inside & (grid[:, 2] > 0.0)]
    return points + np.array([x_offset_m, 0.0, 0.0])


def toy_cameras(count: int = 4, focal_px: float = 485.0):
    """``count`` 780x582 cameras (focal length ``focal_px``) on a 4 m circle around the
    synthetic person, 1.5 m up, looking at its middle (0, 0, 1) m."""
    from occ_msgs_py.camera import intrinsics, look_at

    K = intrinsics(focal_px, focal_px, 390.0, 291.0)
    return [look_at([4.0 * np.cos(a), 4.0 * np.sin(a), 1.5], [0.0, 0.0, 1.0], K, 780, 582,
                    name=f'cam{i}')
            for i, a in enumerate(np.linspace(0.0, 2.0 * np.pi, count, endpoint=False))]


def warm_start(params, model: SkeletonModel | None = None, frames: int | None = None) -> dict:
    """Run a throwaway tracker over a synthetic person walking along x for ``frames`` frames
    (default: through the limb calibration, its arm search spread over frames included);
    returns ``{'seconds', 'state', 'frames', 'calibrating'}``."""
    from blob_tracker.calibration import ARM_SCALES
    from blob_tracker.tracker import Tracker

    t0 = time.perf_counter()
    tracker = Tracker(params, model=model)
    tracker.set_cameras(toy_cameras())      # the arm check's silhouette kernels too
    model = tracker.base_model
    if frames is None:
        frames = int(getattr(params, 'calibration_frames', 0)) + 4
        if getattr(params, 'calibration_spread', False):
            frames += len(ARM_SCALES)           # one arm scale a frame after the measuring
    person = synthetic_person(model, float(params.voxel_size_m))
    weights = np.ones(len(person))
    state = 'none'
    for f in range(frames):
        points = person + np.array([0.01 * f, 0.0, 0.0])         # walking 25 cm/s
        result = tracker.update(points, weights, 1_000_000_000 + f * 40_000_000)
        state = result.state
    return {'seconds': time.perf_counter() - t0, 'state': state, 'frames': frames,
            'calibrating': tracker.calibrating}
