"""No start-up stall: after ``make install`` (``occ-mocap warm-up``) starting the nodes and fusing
and tracking a first frame compiles no numba kernel: every kernel loads from the on-disk cache.

The check runs in a fresh interpreter and counts numba's per-dispatcher cache misses (a miss is
a signature compiled in that process, cached or not). It fails when the warm-up does not cover
a signature the nodes use, or when the caches are missing or stale (a source edited since the
last warm-up: run ``make install`` or ``occ-mocap warm-up``). It runs before the other tests
(conftest.py): they compile kernels into the same caches and could hide a gap of the warm-up.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = r"""
import json, sys
import numpy as np
import rclpy
from rclpy.parameter import Parameter

from occ_msgs_py.conversions import model_to_camera_info, numpy_to_image
from occ_tools.seq4d import open_sequence
from occ_tools.warmup import compile_counts, project_dispatchers

seq = open_sequence(sys.argv[1])
ctx = rclpy.Context()
rclpy.init(context=ctx, domain_id=int(sys.argv[2]))
from blob_tracker.node import BlobTrackerNode
from occ_fusion.node import FusionNode

n = seq.num_cameras
fusion = FusionNode(context=ctx, parameter_overrides=[
    Parameter('image_topics', value=[f'/cam{i}/image_raw' for i in range(n)]),
    Parameter('background_frames', value=seq.num_background_frames)])
tracker = BlobTrackerNode(context=ctx)
clouds = []
fusion.points_pub.publish = clouds.append
rigs = []
fusion.cameras_pub.publish = rigs.append
period = 40_000_000
for i, cam in enumerate(seq.cameras):
    fusion._on_camera_info(i, model_to_camera_info(cam, stamp=0))
for j in range(seq.num_background_frames):
    for i in range(n):
        fusion._on_background(i, numpy_to_image(seq.read_background(i, j), 'rgb8',
                                                (1 + j) * period))
# the fusion is built on the node's fusion thread: wait for it, or (on a loaded machine) the
# first set arrives while it is being built, waits, and the second one replaces it (live mode
# fuses the newest set): one cloud instead of two
assert fusion.wait_idle(60) and fusion.ready
start = (2 + seq.num_background_frames) * period
for f in range(seq.num_frames):
    for i in range(n):
        fusion._on_image(i, numpy_to_image(seq.read_image(i, f), 'rgb8', start + f * period))
    assert fusion.wait_idle(60)   # the set is fused on the node's fusion thread
tracker._on_cameras(rigs[-1])   # as occupancy/cameras brings it: the arm check's silhouettes
assert tracker.tracker.views is not None
for cloud in clouds:
    tracker.on_points(cloud)
misses, hits = compile_counts()
compiled = sorted(name for name, d in project_dispatchers().items()
                  if sum(d.stats.cache_misses.values()))
print(json.dumps({'misses': misses, 'hits': hits, 'compiled': compiled, 'clouds': len(clouds),
                  'points': [int(c.width) for c in clouds], 'ready': fusion.ready}))
fusion.destroy_node()
tracker.destroy_node()
rclpy.try_shutdown(context=ctx)
"""


@pytest.fixture(scope='module')
def sequence(tmp_path_factory) -> Path:
    from _tracker_scenes import walk_sequence

    return walk_sequence(tmp_path_factory.mktemp('jit'), cameras=8, frames=2, width=160,
                         height=120, background_frames=3, seed=4)


@pytest.mark.ros
@pytest.mark.jit_cache
def test_starting_the_nodes_and_a_first_frame_compile_nothing(sequence, ros_domain_id):
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    out = subprocess.run([sys.executable, '-c', SCRIPT, str(sequence), str(ros_domain_id)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result['ready'] and result['clouds'] == 2 and min(result['points']) > 100, result
    assert result['hits'] > 0   # the kernels ran, from the cache
    assert result['misses'] == 0, (
        f'numba compiled {result["compiled"]} while the nodes started: the warm-up does not '
        'cover them or the caches are stale (run make install or occ-mocap warm-up)')
