"""Synthetic frames for the tracker tests: the procedural walk's (or seated person's, or dancer's)
volumetric body, voxelised exactly; and tiny synthetic sequences of the walk
(:func:`walk_sequence`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from occ_tools.bvh import canonical_positions, read_bvh
from occ_tools.synth.body import Body
from occ_tools.synth.procedural_motion import write_dance_bvh, write_sit_bvh, write_walk_bvh

VOXEL_M = 0.03


@lru_cache(maxsize=1)
def walk_body(tmp_root: str = '/tmp') -> Body:
    """The procedural walk (2 s at 25 fps) as a volumetric body, feet on the floor."""
    import tempfile
    with tempfile.TemporaryDirectory(dir=tmp_root) as d:
        path = write_walk_bvh(f'{d}/walk.bvh', seconds=2.0, fps=25.0)
        bvh = read_bvh(path)
        body = Body.from_joints(canonical_positions(bvh), bvh.fps)
    return body.translated([0.0, 0.0, -float(body.lowest_point().min())])


@lru_cache(maxsize=1)
def sit_body(tmp_root: str = '/tmp') -> Body:
    """The procedural seated motion (1 s at 25 fps, no chair), feet on the floor."""
    import tempfile
    with tempfile.TemporaryDirectory(dir=tmp_root) as d:
        bvh = read_bvh(write_sit_bvh(f'{d}/sit.bvh', seconds=1.0, fps=25.0, facing_deg=30.0))
        body = Body.from_joints(canonical_positions(bvh), bvh.fps)
    return body.translated([0.0, 0.0, -float(body.lowest_point().min())])


@lru_cache(maxsize=1)
def dance_body(tmp_root: str = '/tmp') -> Body:
    """The procedural dance's first 3 s at 25 fps (the left leg's front kick and side
    extension), feet on the floor."""
    import tempfile
    with tempfile.TemporaryDirectory(dir=tmp_root) as d:
        bvh = read_bvh(write_dance_bvh(f'{d}/dance.bvh', seconds=3.0, fps=25.0))
        body = Body.from_joints(canonical_positions(bvh), bvh.fps)
    return body.translated([0.0, 0.0, -float(body.lowest_point().min())])


def walk_sequence(root, **config):
    """A sequence (4D Repository layout, ground truth) of the procedural walk (1 s at 25 fps)
    synthesised into ``root/seq``; ``config``: :class:`occ_tools.synth.generate.SynthConfig`
    fields (cameras, frames, width, height, ...)."""
    from pathlib import Path

    from occ_tools.synth.generate import SynthConfig, generate

    root = Path(root)
    motion = write_walk_bvh(root / 'walk.bvh', seconds=1.0, fps=25.0)
    return generate(root / 'seq', SynthConfig(motion=motion, **config),
                    progress=lambda msg: None)


def voxelise(body: Body, frame: int, voxel_m: float = VOXEL_M, offset=(0.0, 0.0, 0.0)):
    """Centres (N, 3) of the voxels of a ``voxel_m`` grid whose centre lies inside the body."""
    lo, hi = body.bounds(frame)
    lo = np.floor(lo / voxel_m) * voxel_m
    hi = np.ceil(hi / voxel_m) * voxel_m
    axes = [np.arange(lo[i] + 0.5 * voxel_m, hi[i], voxel_m) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
    return grid[body.contains(grid, frame)] + np.asarray(offset)
