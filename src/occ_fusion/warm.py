"""A warm start for the fusion node: its compiled kernels loaded before the first frame set.

numba loads a cached kernel on its first call, and the fusion's first frame set calls about ten
of them: 70 ms for that set in ``grid_mode: follow`` (CMU walk, 8 x 780x582, one core), against
10 ms for the next, and 60 ms of the 70 were spent loading kernels (cProfile: numba's
``load_overload``). In the pipeline the first set's fusion took 87 ms, and the set after it
queued behind. :func:`warm_start` fuses two frames of a toy scene
(:func:`occ_fusion.toy_scene.make_toy_scene`: four 160x120 cameras on a ring, two spheres for a
person) with a throwaway fusion of the node's kind and parameters (:func:`make_fusion`), so
that the node's own fusion finds every kernel loaded. The node does it on its fusion thread,
before it builds its own fusion (parameter ``warm_start``); nothing of the throwaway fusion is
kept. A kernel is compiled or
loaded once per type signature (array dtypes, dimensions, layout), not per rig, so the toy's
small images load what the real ones need.
"""

from __future__ import annotations

import time

import numpy as np

from occ_fusion.background import BackgroundModel
from occ_fusion.follow import FollowingFusion
from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.multires import CoarseFineFusion
from occ_fusion.params import FusionNodeConfig, follow_params
from occ_fusion.project import RigArrays, count_views
from occ_fusion.toy_scene import make_toy_scene
from occ_msgs_py.conversions import image_to_numpy, image_to_rgb, numpy_to_image

#: The toy person: a trunk and a head-sized sphere above it, standing at the ring's centre
#: (centres m, radii m).
TOY_PERSON = (((0.0, 0.0, 0.9), 0.35), ((0.0, 0.0, 1.45), 0.15))
#: The fixed grid of the toy (grid_mode fixed), around the toy person.
TOY_GRID = ((-0.6, -0.6, 0.0), (0.6, 0.6, 1.7))


def make_fusion(config: FusionNodeConfig, params: FusionParams, models, grid: GridSpec,
                props=None):
    """The fusion of ``config``'s ``grid_mode`` and ``coarse_factor`` for the cameras
    ``models`` (``grid``: the box of ``grid_mode: fixed``; unused in ``follow``)."""
    if config.grid_mode == 'follow':
        return FollowingFusion(models, params, follow_params(config), props=props)
    if config.coarse_factor == 1:
        return OccupancyFusion(models, grid, params, props=props)
    return CoarseFineFusion(models, grid, params, config.coarse_factor, config.refine_threshold,
                            props=props)


def _occupied_centres(fusion, prob: np.ndarray, threshold: float) -> np.ndarray:
    """Centres (n, 3) of the voxels of ``prob`` above ``threshold`` (the fusion's box or
    grid)."""
    grid = fusion.box_grid if isinstance(fusion, FollowingFusion) else fusion.grid
    ijk = np.argwhere(prob > threshold)
    return grid.min_xyz + (ijk + 0.5) * grid.voxel_size


def warm_start(config: FusionNodeConfig, params: FusionParams, frames: int = 2) -> dict:
    """Fuse ``frames`` frames of the toy scene with a throwaway fusion of ``config``'s kind,
    input mode and ``params``, and count the views of its occupied voxels (the node's cloud
    does); returns ``{'seconds', 'voxels'}`` (the last frame's voxels above 0.5: 0 would mean
    the kernels of the fine pass never ran)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    # as many cameras as the capture volume asks to see each cell (follow_min_cameras)
    scene = make_toy_scene(rng, num_cameras=max(4, config.follow_min_cameras), width=160,
                           height=120, spheres=TOY_PERSON)
    grid = GridSpec(TOY_GRID[0], TOY_GRID[1], config.voxel_size)
    fusion = make_fusion(config, params, scene.cameras, grid)
    silhouettes = config.input_mode == 'silhouettes'
    # the arrays as the node has them: taken from messages (their dtype, layout and flags make
    # the kernels' signatures), the backgrounds learned with the node's sigma floor
    if not silhouettes:
        for i, shots in enumerate(scene.background_frames(rng, n=5)):
            fusion.set_background(i, BackgroundModel.from_frames(
                [image_to_rgb(numpy_to_image(s, 'rgb8')) for s in shots],
                sigma_floor=config.background_sigma_floor))
    prob = None
    for _ in range(frames):
        if silhouettes:
            prob = fusion.fuse_silhouettes(
                [image_to_numpy(numpy_to_image(np.where(s, 255, 0).astype(np.uint8), 'mono8'))
                 for s in scene.silhouettes()])
        else:
            prob = fusion.fuse([image_to_rgb(numpy_to_image(im, 'rgb8'))
                                for im in scene.render(rng)])
    # 0.5, not publish_threshold: the count is the check that the fine pass ran, and the
    # kernels are the same whatever the threshold
    centres = _occupied_centres(fusion, prob, 0.5)
    count_views(RigArrays(scene.cameras), range(len(scene.cameras)), centres)
    return {'seconds': time.perf_counter() - t0, 'voxels': int(centres.shape[0])}
