"""The fusion node's warm start (occ_fusion.warm): after it, a fusion of the node's kind on
another rig fuses its first frame set without loading or compiling a kernel.

Each check runs in a fresh interpreter, where no kernel is loaded yet, and counts numba's
per-dispatcher cache hits (a signature loaded from the on-disk cache) and misses (compiled):
both must stay as the warm start left them through the real rig's first frame set and its
cloud. It fails when the toy scene does not take a path, or an array layout, that a real frame
takes (a kernel of its own signature then loads on the first real frame, 5-10 ms each).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = r"""
import dataclasses, json, sys
import numpy as np

from occ_fusion.fusion import FusionParams
from occ_fusion.params import FusionNodeConfig, grid_spec
from occ_fusion.background import BackgroundModel
from occ_fusion.follow import FollowingFusion
from occ_fusion.project import RigArrays, count_views
from occ_fusion.warm import make_fusion, warm_start
from occ_msgs_py.conversions import image_to_numpy, image_to_rgb, numpy_to_image
from occ_tools.seq4d import open_sequence
from occ_tools.warmup import compile_counts

seq = open_sequence(sys.argv[1])
config = FusionNodeConfig(**json.loads(sys.argv[2]))
params = FusionParams()
before = compile_counts()
warm = warm_start(config, params)
after_warm = compile_counts()
cams = list(seq.cameras)
fusion = make_fusion(config, params, cams, grid_spec(config))
silhouettes = config.input_mode == 'silhouettes'
if not silhouettes:
    for i in range(len(cams)):
        fusion.set_background(i, BackgroundModel.from_frames(
            [image_to_rgb(numpy_to_image(seq.read_background(i, j), 'rgb8'))
             for j in range(seq.num_background_frames)],
            sigma_floor=config.background_sigma_floor))
if silhouettes:
    prob = fusion.fuse_silhouettes([image_to_numpy(numpy_to_image(seq.read_silhouette(i, 0),
                                                                  'mono8'))
                                    for i in range(len(cams))])
else:
    prob = fusion.fuse([image_to_rgb(numpy_to_image(seq.read_image(i, 0), 'rgb8'))
                        for i in range(len(cams))])
grid = fusion.box_grid if isinstance(fusion, FollowingFusion) else fusion.grid
centres = grid.min_xyz + (np.argwhere(prob > 0.5) + 0.5) * grid.voxel_size
count_views(RigArrays(cams), range(len(cams)), centres)
after_frame = compile_counts()
print(json.dumps({'before': before, 'after_warm': after_warm, 'after_frame': after_frame,
                  'warm_voxels': warm['voxels'], 'voxels': int(centres.shape[0])}))
"""


@pytest.fixture(scope='module')
def sequence(tmp_path_factory) -> Path:
    from _tracker_scenes import walk_sequence

    return walk_sequence(tmp_path_factory.mktemp('warm'), cameras=6, frames=1, width=200,
                         height=150, background_frames=3, seed=5)


@pytest.mark.parametrize('config', [
    {},                                                     # the default: grid_mode follow
    {'grid_mode': 'fixed', 'grid_min': (-1.0, -1.0, 0.0), 'grid_max': (1.0, 1.0, 2.0)},
    {'input_mode': 'silhouettes'},
], ids=['follow', 'fixed', 'silhouettes'])
def test_after_the_warm_start_a_first_frame_loads_no_kernel(sequence, config):
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    out = subprocess.run([sys.executable, '-c', SCRIPT, str(sequence), json.dumps(config)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    # the toy person was fused (the fine pass ran) and so was the real one
    assert r['warm_voxels'] > 1000 and r['voxels'] > 1000, r
    # the warm start loaded (or compiled) the kernels: a fresh interpreter had none
    assert sum(r['after_warm']) > sum(r['before']), r
    assert r['after_frame'] == r['after_warm'], (
        f'the first real frame set loaded or compiled kernels the warm start had not: '
        f'(misses, hits) {r["after_warm"]} -> {r["after_frame"]}')
