"""Export tracked poses as BVH, the motion format Blender (File > Import > Motion Capture) reads.

Each of the model's frames (the root and the 21 one-degree-of-freedom joints) becomes a BVH joint
placed at its pivot; joints with a bone length get an ``End Site`` at the bone's end when they
have no child. The rest pose (all angles zero, root at the origin, identity rotation) defines the
offsets; each frame stores, per joint, the rotation from its rest orientation to its current one,
relative to its parent's, as ``Zrotation Xrotation Yrotation`` in degrees (BVH's intrinsic order,
``M = Rz Rx Ry``). The root also carries its position.

Units and axes: metres (BVH has none of its own; Blender imports 1 unit = 1 m with scale 1), and
the BVH file is Y up, as Blender and most BVH tools expect: a world point ``(x, y, z)`` (z up)
is written ``(x, z, -y)``; :data:`occ_tools.bvh.BVH_TO_WORLD` is the inverse.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from occ_msgs_py.fileio import write_text_atomic
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose

#: world (z up) -> BVH (y up): (x, y, z) -> (x, z, -y)
WORLD_TO_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
CHANNEL_ORDER = 'ZXY'


def _frames(model: SkeletonModel, pose: Pose):
    fk = forward_kinematics(model, pose)
    return fk.pivot_positions, fk.joint_positions, fk.joint_rotations


def write_skeleton_bvh(path, model: SkeletonModel, poses, fps: float) -> Path:
    """Write ``poses`` (a sequence of :class:`skeleton_ik.pose.Pose`, one per frame) as BVH.

    Parameters
    ----------
    path : path
        Output file, written to a temporary name and renamed when complete.
    model : SkeletonModel
        The skeleton the poses belong to (the subject-scaled one, for tracked output).
    poses : sequence of Pose
        One pose per frame. ``None`` entries (frames without a pose) repeat the previous pose,
        or the rest pose before the first one: BVH has no notion of a missing frame.
    fps : float
        Frame rate (frames per second).
    """
    if not fps > 0:
        raise ValueError(f'fps must be > 0, got {fps}')
    poses = list(poses)
    if not poses:
        raise ValueError('no poses to write')
    n = model.num_joints + 1  # frame 0 is the root
    names = list(model.frame_names)
    parent = np.concatenate([[-1], np.asarray(model.parents) + 1])
    rest = Pose.for_model(model)
    pivot0, end0, rot0 = _frames(model, rest)
    C = WORLD_TO_BVH
    children = {i: [j for j in range(n) if parent[j] == i] for i in range(n)}

    lines = ['HIERARCHY']

    def emit(i, depth):
        pad = '\t' * depth
        offset = pivot0[i] - (pivot0[parent[i]] if parent[i] >= 0 else 0.0)
        lines.append(f'{pad}{"ROOT" if i == 0 else "JOINT"} {names[i]}')
        lines.append(pad + '{')
        lines.append(f'{pad}\tOFFSET ' + ' '.join(f'{v:.6f}' for v in C @ offset))
        if i == 0:
            lines.append(f'{pad}\tCHANNELS 6 Xposition Yposition Zposition '
                         'Zrotation Xrotation Yrotation')
        else:
            lines.append(f'{pad}\tCHANNELS 3 Zrotation Xrotation Yrotation')
        for c in children[i]:
            emit(c, depth + 1)
        if not children[i]:
            tip = C @ (end0[i] - pivot0[i])
            lines.extend([f'{pad}\tEnd Site', pad + '\t{',
                          f'{pad}\t\tOFFSET ' + ' '.join(f'{v:.6f}' for v in tip), pad + '\t}'])
        lines.append(pad + '}')

    emit(0, 0)
    order = []

    def collect(i):
        order.append(i)
        for c in children[i]:
            collect(c)

    collect(0)
    lines += ['MOTION', f'Frames: {len(poses)}', f'Frame Time: {1.0 / fps:.10f}']
    last = rest
    for pose in poses:
        pose = last if pose is None else pose
        last = pose
        pivot, _, rot = _frames(model, pose)
        # rotation from rest to now, in the world, then in BVH axes
        world_delta = rot @ np.transpose(rot0, (0, 2, 1))
        bvh_delta = C @ world_delta @ C.T
        local = np.empty_like(bvh_delta)
        local[0] = bvh_delta[0]
        local[1:] = np.transpose(bvh_delta[parent[1:]], (0, 2, 1)) @ bvh_delta[1:]
        euler = Rotation.from_matrix(local[order]).as_euler(CHANNEL_ORDER, degrees=True)
        values = list(C @ pivot[0]) + list(euler.reshape(-1))
        lines.append(' '.join(f'{v:.6f}' for v in values))
    return write_text_atomic(path, '\n'.join(lines) + '\n')
