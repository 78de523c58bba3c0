"""``occ-mocap warm-up`` (``make install`` runs it): compile every numba kernel the nodes and the
demo use, once, into numba's on-disk cache, so that nothing compiles when a node starts.

Why: every kernel is ``@njit(cache=True)``; the first call of a kernel for a signature compiles
it (LLVM, seconds each) and writes the machine code beside the source (``__pycache__/*.nbi``,
``*.nbc``); later processes load it in milliseconds. Without a warm-up the first ``make demo``
of a fresh clone compiled them while the nodes ran: about a minute of "0/50 frames out" before
the first pose.

What it runs: the same calls the nodes make, with the same types, on a tiny synthetic sequence
(the procedural walk, 8 cameras, 160 x 120, a few frames; rendering it compiles the synthesiser's
kernels that ``make demo`` uses too): the fusion node's three fusions (grid_mode follow, fixed
coarse to fine, fixed full grid; images and silhouettes, ``k = 1`` and ``k = 3``), its
``/occupancy/points`` message and the tracker node's reading of it
(:func:`blob_tracker.messages.cloud_to_points`), then the tracker
(:meth:`blob_tracker.tracker.Tracker.update`) on every frame, and the binary visual hull of
``bench-fusion``. ``tests/test_jit_cache.py`` checks that starting the nodes and fusing and
tracking a frame then compiles nothing (numba's per-dispatcher cache-miss counters stay at 0).

Prints the kernels compiled and the time; exits 0. Nothing here needs ROS to run (message
classes only), nor the network.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np


def project_dispatchers() -> dict[str, numba.core.dispatcher.Dispatcher]:
    """Every numba dispatcher defined in an imported module of the project, by qualified name."""
    out = {}
    for name, module in list(sys.modules.items()):
        if module is None or name.split('.')[0] not in (
                'occ_fusion', 'occ_msgs_py', 'skeleton_ik', 'blob_tracker', 'occ_tools'):
            continue
        for attr, value in vars(module).items():
            if (isinstance(value, numba.core.dispatcher.Dispatcher)
                    and getattr(value, '__module__', name) == name):
                out[f'{name}.{attr}'] = value
    return out


def compile_counts() -> tuple[int, int]:
    """``(cache misses, cache hits)`` summed over :func:`project_dispatchers`: a miss is a
    signature compiled in this process (also for a kernel without a cache)."""
    misses = hits = 0
    for d in project_dispatchers().values():
        misses += sum(d.stats.cache_misses.values())
        hits += sum(d.stats.cache_hits.values())
    return misses, hits


def _sequence(root: Path, preset: str, frames: int) -> Path:
    from occ_tools.synth.generate import SynthConfig, generate
    from occ_tools.synth.procedural_motion import write_walk_bvh

    motion = write_walk_bvh(root / 'walk.bvh', seconds=1.0, fps=25.0)
    config = SynthConfig(motion=motion, cameras=8, frames=frames, width=160, height=120,
                         background_frames=3, preset=preset, seed=1)
    return generate(root / preset, config, progress=lambda msg: None)


def _fusions(cameras, config, fusion_params):
    """The fusions the node builds (:func:`occ_fusion.warm.make_fusion`) in its three modes."""
    from occ_fusion.params import grid_spec
    from occ_fusion.warm import make_fusion

    fixed = dataclasses.replace(config, grid_mode='fixed')
    grid = grid_spec(fixed)
    return {
        'follow': make_fusion(dataclasses.replace(config, grid_mode='follow'), fusion_params,
                              cameras, grid),
        'fixed': make_fusion(fixed, fusion_params, cameras, grid),
        'full': make_fusion(dataclasses.replace(fixed, coarse_factor=1), fusion_params,
                            cameras, grid),
    }


def _points(fusion, prob, threshold: float, cams):
    """The node's ``/occupancy/points`` of one frame (:meth:`FusionNode._fuse`), with the
    ``cameras`` field counted for the cameras ``cams``."""
    from occ_fusion.follow import FollowingFusion
    from occ_fusion.multires import CoarseFineFusion
    from occ_fusion.node import points_message
    from occ_fusion.project import RigArrays, count_views

    rig = RigArrays(cams)

    def views(points):
        return count_views(rig, range(len(cams)), points)

    if isinstance(fusion, FollowingFusion):
        return points_message(prob, fusion.box_grid, threshold, 0, fusion.occupied(), views)
    if isinstance(fusion, CoarseFineFusion):
        return points_message(prob, fusion.grid, threshold, 0, fusion.occupied(threshold),
                              views)
    return points_message(prob, fusion.grid.centers(dtype=np.float32), threshold, 0,
                          views=views)


def warm_up(frames: int = 4, progress=print) -> dict:
    """Run every path of the module docstring once; returns what was compiled and the time."""
    from blob_tracker.messages import cloud_to_points
    from blob_tracker.tracker import Tracker, TrackerParams
    from occ_fusion.background import BASELINE_SIGMA_FLOOR, BackgroundModel
    from occ_fusion.fusion import FusionParams
    from occ_fusion.params import FusionNodeConfig
    from occ_fusion.visual_hull import VisualHull
    from occ_msgs_py.conversions import image_to_rgb, numpy_to_image
    from occ_tools.seq4d import open_sequence

    t0 = time.perf_counter()
    config = FusionNodeConfig()
    with tempfile.TemporaryDirectory(prefix='occ-warm-up-') as tmp:
        progress('warm-up: synthesising tiny sequences (clean for the nodes, hard for occ-synth)')
        _sequence(Path(tmp), 'hard', 1)
        seq = open_sequence(_sequence(Path(tmp), 'clean', frames))
        cams = list(seq.cameras)
        # the node's path: images through messages (rgb8), backgrounds learned from them
        images = [[image_to_rgb(numpy_to_image(seq.read_image(i, f), 'rgb8', 0))
                   for i in range(len(cams))] for f in range(seq.num_frames)]
        sils = [[seq.read_silhouette(i, f) for i in range(len(cams))]
                for f in range(seq.num_frames)]
        backgrounds = [BackgroundModel.from_frames(
            [image_to_rgb(numpy_to_image(seq.read_background(i, j), 'rgb8', 0))
             for j in range(seq.num_background_frames)],
            sigma_floor=config.background_sigma_floor) for i in range(len(cams))]
        for k in (1, 3):
            params = dataclasses.replace(FusionParams(), k=k)
            for name, fusion in _fusions(cams, config, params).items():
                if k > 1 and name == 'follow':
                    continue   # the same kernels as fixed coarse to fine
                progress(f'warm-up: fusion {name}, k = {k}')
                for i, bg in enumerate(backgrounds):
                    fusion.set_background(i, bg)
                for f, ims in enumerate(images[:2]):
                    one_missing = [None if i == f else im for i, im in enumerate(ims)]
                    for frame in (ims, one_missing):
                        _points(fusion, fusion.fuse(frame), config.publish_threshold, cams)
                    for s in (sils[f], [s > 0 for s in sils[f]],
                              [s.astype(np.float64) / 255.0 for s in sils[f]]):
                        _points(fusion, fusion.fuse_silhouettes(s), config.publish_threshold,
                                cams)
        progress('warm-up: the tracker on the fused frames')
        tracker = Tracker(TrackerParams())   # the node's defaults
        tracker.set_cameras(cams)            # as the node's, from occupancy/cameras
        fusion = _fusions(cams, config, FusionParams())['follow']
        for i, bg in enumerate(backgrounds):
            fusion.set_background(i, bg)
        for f, ims in enumerate(images * 3):
            msg = _points(fusion, fusion.fuse(ims), config.publish_threshold, cams)
            points, weights = cloud_to_points(msg)
            tracker.update(points, weights, int(f * 4e7))
        progress('warm-up: the visual hull (bench-fusion)')
        hull = VisualHull(cams, _fusions(cams, config, FusionParams())['full'].grid)
        for i, bg in enumerate(backgrounds):
            hull.set_background(i, bg.with_floor(BASELINE_SIGMA_FLOOR))
        hull.from_images(images[0])
        hull.carve([s > 0 for s in sils[0]])
    misses, hits = compile_counts()
    kernels = sum(1 for d in project_dispatchers().values() if d.signatures)
    return {'seconds': time.perf_counter() - t0, 'compiled': misses, 'loaded': hits,
            'kernels': kernels}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='occ-mocap warm-up', description=__doc__.split('\n')[0])
    parser.add_argument('--frames', type=int, default=4, help='frames of the tiny sequences')
    parser.add_argument('--quiet', action='store_true')
    args = parser.parse_args(argv)
    result = warm_up(args.frames, progress=(lambda msg: None) if args.quiet else print)
    print(f'occ-mocap warm-up: {result["kernels"]} kernels ready: {result["compiled"]} '
          f'signatures compiled, {result["loaded"]} loaded from the cache, '
          f'{result["seconds"]:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
