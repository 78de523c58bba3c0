"""A procedural walking motion written as BVH: the demo's embedded default.

The real motion capture in ../shared/data/motions belongs to others and must not be copied into
the repository, yet ``make demo`` has to run on a machine without it. This module writes a small
BVH file of our own: a person walking on a circle (so that they stay inside a 3 m x 3 m capture
space) with leg swing, knee flexion, pelvis bob and sway, counter-rotating arm swing and bent
elbows. It uses the 3ds-Max-friendly CMU joint names (Hips, LeftHip, LeftKnee, LeftAnkle, Chest,
Chest2, lowerneck, Neck, Head, LeftCollar, LeftShoulder, LeftElbow, LeftWrist, LFingers, ...),
metres, Y up, like cmu_131_01.bvh, so it
goes through the same BVH reader as the real files.

It is a kinematic sketch, not a biomechanical gait model (feet slide a little), which is all a
tracker test needs: the ground truth is whatever the file says.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from occ_msgs_py.fileio import write_text_atomic

# (name, parent, offset in metres in the parent's frame, Y up, person facing +Z)
_JOINTS = [
    ('Hips', None, (0.0, 0.0, 0.0)),
    ('LeftHip', 'Hips', (0.09, -0.06, 0.0)),
    ('LeftKnee', 'LeftHip', (0.0, -0.44, 0.0)),
    ('LeftAnkle', 'LeftKnee', (0.0, -0.43, 0.0)),
    ('LeftToe', 'LeftAnkle', (0.0, -0.06, 0.13)),
    ('RightHip', 'Hips', (-0.09, -0.06, 0.0)),
    ('RightKnee', 'RightHip', (0.0, -0.44, 0.0)),
    ('RightAnkle', 'RightKnee', (0.0, -0.43, 0.0)),
    ('RightToe', 'RightAnkle', (0.0, -0.06, 0.13)),
    ('Chest', 'Hips', (0.0, 0.12, 0.0)),
    ('Chest2', 'Chest', (0.0, 0.14, 0.0)),
    ('lowerneck', 'Chest2', (0.0, 0.18, 0.0)),
    ('Neck', 'lowerneck', (0.0, 0.04, 0.0)),
    ('Head', 'Neck', (0.0, 0.10, 0.01)),
    ('LeftCollar', 'Chest2', (0.0, 0.18, 0.0)),
    ('LeftShoulder', 'LeftCollar', (0.18, 0.0, 0.0)),
    ('LeftElbow', 'LeftShoulder', (0.0, -0.29, 0.0)),
    ('LeftWrist', 'LeftElbow', (0.0, -0.25, 0.0)),
    ('LFingers', 'LeftWrist', (0.0, -0.08, 0.0)),
    ('RightCollar', 'Chest2', (0.0, 0.18, 0.0)),
    ('RightShoulder', 'RightCollar', (-0.18, 0.0, 0.0)),
    ('RightElbow', 'RightShoulder', (0.0, -0.29, 0.0)),
    ('RightWrist', 'RightElbow', (0.0, -0.25, 0.0)),
    ('RFingers', 'RightWrist', (0.0, -0.08, 0.0)),
]
_END_SITES = {'LeftToe': (0.0, 0.0, 0.06), 'RightToe': (0.0, 0.0, 0.06),
              'Head': (0.0, 0.15, 0.0), 'LFingers': (0.0, -0.06, 0.0),
              'RFingers': (0.0, -0.06, 0.0)}
_ROTATION_ORDER = 'Zrotation Xrotation Yrotation'


def walk_angles(num_frames: int, fps: float, radius: float = 0.8, speed: float = 0.9,
                cadence_hz: float = 0.9):
    """Root position (F, 3) m and per-joint Z, X, Y Euler angles (F, J, 3) degrees."""
    t = np.arange(num_frames) / fps
    phase = 2 * np.pi * cadence_hz * t           # one gait cycle = two steps
    heading = speed * t / radius                 # angle travelled along the circle (rad)
    n = len(_JOINTS)
    ang = np.zeros((num_frames, n, 3))           # columns: Z, X, Y rotation (deg)
    idx = {name: i for i, (name, _, _) in enumerate(_JOINTS)}

    def put(name, axis, values):
        ang[:, idx[name], 'ZXY'.index(axis)] = values

    # Root: along the circle, facing the direction of travel (BVH yaw about +Y).
    x = radius * np.sin(heading)
    z = radius * np.cos(heading) - radius
    # Pelvis bob (twice per cycle) and sway (once per cycle).
    y = 0.97 + 0.02 * np.cos(2 * phase)
    root = np.stack([x, y, z], axis=1)
    put('Hips', 'Z', 3.0 * np.sin(phase))
    put('Hips', 'Y', np.degrees(heading) + 90.0 + 5.0 * np.sin(phase))
    for side, sign in (('Left', 1.0), ('Right', -1.0)):
        p = phase if side == 'Left' else phase + np.pi
        # Hip flexion: thigh forward is a negative X rotation with the person facing +Z.
        put(f'{side}Hip', 'X', -22.0 * np.sin(p) - 5.0)
        # Knee: flexed in swing (a bump after toe-off), nearly straight in stance.
        swing = np.clip(np.sin(p + 0.9), 0.0, None)
        put(f'{side}Knee', 'X', 8.0 + 55.0 * swing ** 1.5)
        put(f'{side}Ankle', 'X', -8.0 * np.sin(p + 0.5))
        # Arms swing against the leg of the same side; elbows bent.
        put(f'{side}Shoulder', 'X', 18.0 * np.sin(p))
        put(f'{side}Shoulder', 'Z', sign * 8.0)
        put(f'{side}Elbow', 'X', -20.0 + 12.0 * np.sin(p))
    put('Chest', 'Y', -6.0 * np.sin(phase))
    put('Neck', 'X', 5.0)
    return root, ang


def write_walk_bvh(path, seconds: float = 8.0, fps: float = 60.0, **walk) -> Path:
    """Write the procedural walk to ``path`` (atomically) and return the path."""
    if seconds <= 0 or fps <= 0:
        raise ValueError(f'seconds and fps must be > 0, got {seconds}, {fps}')
    num_frames = int(round(seconds * fps))
    root, ang = walk_angles(num_frames, fps, **walk)
    children = {}
    for name, parent, _ in _JOINTS:
        children.setdefault(parent, []).append(name)
    offsets = {name: off for name, _, off in _JOINTS}
    lines = ['HIERARCHY']

    def emit(name, depth):
        pad = '\t' * depth
        kind = 'ROOT' if depth == 0 else 'JOINT'
        lines.append(f'{pad}{kind} {name}')
        lines.append(f'{pad}{{')
        lines.append(f'{pad}\tOFFSET ' + ' '.join(f'{v:.6f}' for v in offsets[name]))
        if depth == 0:
            lines.append(f'{pad}\tCHANNELS 6 Xposition Yposition Zposition {_ROTATION_ORDER}')
        else:
            lines.append(f'{pad}\tCHANNELS 3 {_ROTATION_ORDER}')
        for child in children.get(name, []):
            emit(child, depth + 1)
        if name in _END_SITES:
            lines.append(f'{pad}\tEnd Site')
            lines.append(f'{pad}\t{{')
            lines.append(f'{pad}\t\tOFFSET ' + ' '.join(f'{v:.6f}' for v in _END_SITES[name]))
            lines.append(f'{pad}\t}}')
        lines.append(f'{pad}}}')

    emit('Hips', 0)
    order = []

    def collect(name):
        order.append(name)
        for child in children.get(name, []):
            collect(child)

    collect('Hips')
    idx = {name: i for i, (name, _, _) in enumerate(_JOINTS)}
    lines += ['MOTION', f'Frames: {num_frames}', f'Frame Time: {1.0 / fps:.10f}']
    for f in range(num_frames):
        values = list(root[f])
        for name in order:
            values += list(ang[f, idx[name]])
        lines.append(' '.join(f'{v:.5f}' for v in values))
    return write_text_atomic(path, '\n'.join(lines) + '\n')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description='Write the procedural walking motion as BVH.')
    parser.add_argument('out', type=Path)
    parser.add_argument('--seconds', type=float, default=8.0)
    parser.add_argument('--fps', type=float, default=60.0)
    args = parser.parse_args(argv)
    write_walk_bvh(args.out, args.seconds, args.fps)
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
