"""Procedural motions written as BVH: the demo's walk (the embedded default), a seated person
and a dancer.

The real motion capture in ../shared/data/motions belongs to others and must not be copied into
the repository, yet ``make demo`` has to run on a machine without it. This module writes small
BVH files of our own. They use the 3ds-Max-friendly CMU joint names (Hips, LeftHip, LeftKnee,
LeftAnkle, Chest, Chest2, lowerneck, Neck, Head, LeftCollar, LeftShoulder, LeftElbow, LeftWrist,
LFingers, ...), metres, Y up, like cmu_131_01.bvh, so they go through the same BVH reader as the
real files.

``walk`` (:func:`walk_angles`, :func:`write_walk_bvh`)
    A person walking on a circle (so that they stay inside a 3 m x 3 m capture space) with leg
    swing, knee flexion, pelvis bob and sway, counter-rotating arm swing and bent elbows.
``sit`` (:func:`sit_angles`, :func:`write_sit_bvh`)
    A person sitting on a chair (:data:`SIT_ROOT_HEIGHT`): hips and knees flexed 90 deg
    (thighs horizontal, shins vertical, feet flat on the floor, the legs still), the trunk
    upright with a slow forward/back and side sway of a few degrees, the head turning and
    nodding slowly, and arms that keep moving: over a :data:`SIT_PERIOD_S` cycle each hand rests
    on its thigh, then the right one reaches forward, the left goes to the face, the left
    gestures out to the side with a waving forearm, the right goes to the face; the poses are
    blended with smoothsteps and small sinusoids ride on top. Render it with
    ``occ-synth ... --set chair=true`` for the chair (:mod:`occ_tools.synth.chair`).
``dance`` (:func:`dance_angles`, :func:`write_dance_bvh`)
    A dancer travelling round a small circle (:data:`DANCE_PERIOD_S` cycle): front kicks, side
    extensions, arabesques, a passe and pirouette, a leaping split, the arms through low,
    rounded, side, overhead and forward poses. Its hips go beyond a walker's range (abduction
    72 deg, extension 58 deg), which the CMU 05_16 dance does too: a sequence of our own for
    choosing the tracker's joint range without the test's dance.

Command line::

    python -m occ_tools.synth.procedural_motion OUT.bvh [--motion walk|sit|dance] [--seconds 8]
        [--fps 60] [--facing DEG]

These are kinematic sketches, not biomechanical models (the walk's feet slide a little), which
is all a tracker test needs: the ground truth is whatever the file says.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from occ_msgs_py.fileio import write_text_atomic
from occ_tools.synth.body import CAPSULES, HEEL_DROP, REFERENCE_LEG_LENGTH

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


def _angle_table(num_frames: int):
    """Zeroed Z, X, Y Euler angles (F, J, 3) of :data:`_JOINTS`, deg, and the setters
    ``put(joint, axis, values)`` and ``add(joint, axis, values)`` of one of their columns."""
    ang = np.zeros((num_frames, len(_JOINTS), 3))    # columns: Z, X, Y rotation (deg)
    idx = {name: i for i, (name, _, _) in enumerate(_JOINTS)}

    def put(name, axis, values):
        ang[:, idx[name], 'ZXY'.index(axis)] = values

    def add(name, axis, values):
        ang[:, idx[name], 'ZXY'.index(axis)] += values

    return ang, put, add


def walk_angles(num_frames: int, fps: float, radius: float = 0.8, speed: float = 0.9,
                cadence_hz: float = 0.9):
    """Root position (F, 3) m and per-joint Z, X, Y Euler angles (F, J, 3) degrees."""
    t = np.arange(num_frames) / fps
    phase = 2 * np.pi * cadence_hz * t           # one gait cycle = two steps
    heading = speed * t / radius                 # angle travelled along the circle (rad)
    ang, put, _ = _angle_table(num_frames)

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



# -- the seated person ----------------------------------------------------------------------------
def _seated_root_height() -> float:
    """Height of the Hips joint (m) that puts the feet on the floor with the shins vertical.

    Thighs (almost) horizontal and shins vertical put the ankle ``hip_drop + knee_drop + shin``
    below the root; the
    rendered foot (:class:`occ_tools.synth.body.Body`) is a capsule from the heel, which is
    ``HEEL_DROP * s`` below the ankle, of radius ``r_foot * s``, where the body scale ``s`` is
    the leg length over ``REFERENCE_LEG_LENGTH``; with the ankle at
    :data:`SIT_ANKLE_FLEXION` the toe tip is as low as the heel, so the sole is flat.
    """
    hip_drop, thigh, shin, sole = _leg_geometry()
    knee_drop = thigh * np.cos(np.radians(SIT_HIP_FLEXION))
    return float(hip_drop + knee_drop + shin + sole)


def _leg_geometry() -> tuple[float, float, float, float]:
    """``(hip_drop, thigh, shin, sole)`` of :data:`_JOINTS`' left leg, m: the hip joint below
    the root, the bone lengths, and the rendered sole below the ankle (the foot capsule from
    the heel, ``HEEL_DROP * s`` below the ankle, of radius ``r_foot * s``, the body scale ``s``
    the leg length over ``REFERENCE_LEG_LENGTH``)."""
    off = {name: np.asarray(o) for name, _, o in _JOINTS}
    thigh, shin = -off['LeftKnee'][1], -off['LeftAnkle'][1]
    scale = float(np.clip((thigh + shin) / REFERENCE_LEG_LENGTH, 0.6, 1.5))
    foot_radius = dict((c[0], c[3]) for c in CAPSULES)['l_foot']
    return -off['LeftHip'][1], thigh, shin, (HEEL_DROP + foot_radius) * scale


#: Hip flexion of the seated pose (deg); the knee flexes as much, so the shin is vertical. Not
#: exactly 90: the ZXY Euler angles of a 90 deg X rotation are gimbal-locked, and the BVH
#: reader's resampling would warn about it. The knees are 4 mm below the hips.
SIT_HIP_FLEXION = 89.5
#: Ankle flexion of the seated pose (deg): the toe tip as low as the heel, the sole flat.
SIT_ANKLE_FLEXION = -5.0
#: Height of the Hips joint (the pelvis keypoint) of the seated person above the floor, m
#: (0.58 m for this skeleton); the hip joints are 0.06 m lower (0.52 m), about on the knees'
#: level, and the thighs' undersides, where the chair's seat goes, at 0.43 m.
SIT_ROOT_HEIGHT = _seated_root_height()
#: The arms' choreography repeats after this many seconds.
SIT_PERIOD_S = 8.0

# Arm poses of the LEFT arm: shoulder (Z, X, Y), elbow X, wrist X rotations in degrees (BVH
# frame: Y up, the person facing +Z, +X to their left; a negative X rotation swings a hanging
# segment forward). The right arm mirrors them (Z and Y negated). Found by fitting elbow and
# wrist targets relative to the root (hand on the thigh, hand 0.5 m in front at chest height,
# hand at the chin, hand out to the side).
_ARM_POSES = {
    'lap': ((5.0, -11.0, -20.0), -62.0, -14.0),       # hand resting on the middle of the thigh
    'reach': ((-19.0, -77.0, -29.0), -8.0, 2.0),      # reaching forward, arm almost straight
    'face': ((-8.0, -60.0, -34.0), -126.0, -6.0),     # hand at the chin / cheek
    'gesture': ((36.0, -22.0, 27.0), -84.0, -2.0),    # out to the side, forearm raised
}
_POSE_NAMES = tuple(_ARM_POSES)
# (time in the cycle s, pose): held between equal neighbours, smoothstep-blended between others.
_ARM_SCHEDULE = {
    'Right': ((0.0, 'lap'), (1.0, 'lap'), (1.8, 'reach'), (2.8, 'reach'), (3.6, 'lap'),
              (4.6, 'lap'), (5.4, 'face'), (6.4, 'face'), (7.2, 'lap'), (8.0, 'lap')),
    'Left': ((0.0, 'lap'), (2.0, 'lap'), (2.8, 'face'), (3.8, 'face'), (4.6, 'gesture'),
             (5.8, 'gesture'), (6.6, 'lap'), (8.0, 'lap')),
}


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _blend_schedule(t, schedule, values, period: float = SIT_PERIOD_S):
    """Per time ``t`` (F,), the smoothstep blend of ``values[pose]`` (C,) along ``schedule``,
    which repeats every ``period`` seconds (its last time is ``period``)."""
    times = np.array([k for k, _ in schedule])
    table = np.array([values[name] for _, name in schedule], dtype=np.float64)   # (K, C)
    tc = np.mod(t, period)
    i = np.clip(np.searchsorted(times, tc, side='right') - 1, 0, len(times) - 2)
    w = _smoothstep((tc - times[i]) / (times[i + 1] - times[i]))[:, None]
    return (1.0 - w) * table[i] + w * table[i + 1]


def sit_angles(num_frames: int, fps: float, facing_deg: float = 0.0):
    """Root position (F, 3) m and per-joint Z, X, Y Euler angles (F, J, 3) degrees of a person
    sitting on a chair, facing ``facing_deg`` about the vertical from the file's +Z."""
    if not np.isfinite(facing_deg):
        raise ValueError(f'facing must be finite, got {facing_deg}')
    t = np.arange(num_frames) / fps
    ang, put, add = _angle_table(num_frames)

    # The root stays put; its rotation turns the whole person (legs included), so the trunk's
    # sway is on the Chest joints and the pelvis keeps still on the seat.
    root = np.tile([0.0, SIT_ROOT_HEIGHT, 0.0], (num_frames, 1))
    put('Hips', 'Y', np.full(num_frames, float(facing_deg)))
    for side in ('Left', 'Right'):
        put(f'{side}Hip', 'X', np.full(num_frames, -SIT_HIP_FLEXION))  # thighs forward
        put(f'{side}Knee', 'X', np.full(num_frames, SIT_HIP_FLEXION))  # shins vertical
        put(f'{side}Ankle', 'X', np.full(num_frames, SIT_ANKLE_FLEXION))

    # Arms: the scheduled poses, plus one-hot weights of each pose to modulate the extras.
    one_hot = {name: np.eye(len(_POSE_NAMES))[k] for k, name in enumerate(_POSE_NAMES)}
    w_reach = np.zeros(num_frames)
    for side, sign, phase in (('Left', 1.0, 0.0), ('Right', -1.0, 1.9)):
        values = {name: np.concatenate([shoulder, [elbow, wrist], one_hot[name]])
                  for name, (shoulder, elbow, wrist) in _ARM_POSES.items()}
        b = _blend_schedule(t, _ARM_SCHEDULE[side], values)
        w = {name: b[:, 5 + k] for k, name in enumerate(_POSE_NAMES)}
        sz, sx, sy, ex, wx = b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4]
        # Always a little alive: slow small shoulder and elbow motion, one-sided (more flexion
        # only) so that a resting hand lifts off its thigh rather than sinking into it.
        sx = sx + 1.5 * (np.sin(2 * np.pi * 0.27 * t + phase) - 1.0)
        ex = ex + 2.5 * (np.sin(2 * np.pi * 0.35 * t + 2.0 * phase) - 1.0)
        # Gesturing: the forearm waves and the upper arm rocks out and in.
        ex = ex + 22.0 * w['gesture'] * np.sin(2 * np.pi * 1.1 * t + phase)
        sz = sz + 8.0 * w['gesture'] * np.sin(2 * np.pi * 0.6 * t + phase)
        # Reaching: the hand sweeps slowly left and right, up and down.
        sy = sy + 12.0 * w['reach'] * np.sin(2 * np.pi * 0.5 * t + phase)
        sx = sx + 6.0 * w['reach'] * np.sin(2 * np.pi * 0.8 * t + phase)
        # At the face: a small rubbing of the chin.
        ex = ex + 5.0 * w['face'] * np.sin(2 * np.pi * 1.4 * t + phase)
        put(f'{side}Shoulder', 'Z', sign * sz)
        put(f'{side}Shoulder', 'X', sx)
        put(f'{side}Shoulder', 'Y', sign * sy)
        put(f'{side}Elbow', 'X', np.minimum(ex, -3.0))   # never hyperextended
        put(f'{side}Wrist', 'X', wx)
        w_reach = np.maximum(w_reach, w['reach'])

    # Trunk: upright, swaying a few degrees forward/back and sideways; leaning into a reach.
    put('Chest', 'X', 2.5 * np.sin(2 * np.pi * t / 6.0) + 6.0 * w_reach)
    put('Chest', 'Z', 2.0 * np.sin(2 * np.pi * t / 8.5 + 0.7))
    put('Chest2', 'Y', 4.0 * np.sin(2 * np.pi * t / 9.0 + 1.0))
    # Head: turning slowly from side to side and nodding a little.
    put('Neck', 'X', np.full(num_frames, 3.0))
    put('Neck', 'Y', 25.0 * np.sin(2 * np.pi * t / 7.0))
    add('Head', 'X', 6.0 * np.sin(2 * np.pi * t / 5.0 + 1.0))
    return root, ang


# -- the dancer ---------------------------------------------------------------------------------
#: The dance's choreography repeats after this many seconds.
DANCE_PERIOD_S = 10.0

# Leg poses of the LEFT leg: hip (Z, X, Y), knee X, ankle X rotations in degrees (BVH frame as
# above; +Z on the left hip lifts the leg out to the left, +Y turns the knee out). The right
# leg mirrors them (Z and Y negated). A dancer's range, beyond a walker's: the side extension
# (72 deg of abduction, turned out 40 deg), the arabesque (58 deg of hip extension) and the
# passe (the foot at the other knee) go past the joint limits of a skeleton made for walking.
# No hip flexion reaches 90 deg: ZXY Euler angles there are gimbal-locked (SIT_HIP_FLEXION).
_LEG_POSES = {
    'stand': ((0.0, 0.0, 0.0), 4.0, 0.0),
    'front': ((4.0, -84.0, 0.0), 6.0, 25.0),       # front kick, the leg straight
    'side': ((72.0, -12.0, 40.0), 6.0, 25.0),      # extension to the side, turned out
    'back': ((6.0, 58.0, 10.0), 10.0, 25.0),       # arabesque, the trunk leaning forward
    'retire': ((30.0, -80.0, 45.0), 120.0, 30.0),  # passe: the foot at the other knee
    'plie': ((8.0, -35.0, 20.0), 70.0, -25.0),     # knees bent, before and after the jump
    'jete_f': ((0.0, -70.0, 0.0), 8.0, 25.0),      # the leaping split: the front leg
    'jete_b': ((0.0, 50.0, 0.0), 25.0, 25.0),      # and the back leg
}
# What a raised LEFT leg does to the rest of the body: the root's shift toward the standing
# leg along the body's left (m), the chest's lean forward (X) and to the right (Z), deg.
_LEG_BODY = {
    'stand': (0.0, 0.0, 0.0), 'front': (-0.07, -8.0, 0.0), 'side': (-0.07, 0.0, 14.0),
    'back': (-0.07, 30.0, 0.0), 'retire': (-0.06, 0.0, 0.0), 'plie': (0.0, 5.0, 0.0),
    'jete_f': (0.0, 6.0, 0.0), 'jete_b': (0.0, 6.0, 0.0),
}
_LEG_SCHEDULE = {
    'Left': ((0.0, 'stand'), (0.4, 'stand'), (1.0, 'front'), (1.4, 'front'), (1.9, 'stand'),
             (2.2, 'side'), (2.6, 'side'), (3.1, 'stand'), (3.4, 'back'), (3.8, 'back'),
             (4.3, 'stand'), (4.5, 'retire'), (4.8, 'retire'), (5.1, 'stand'), (8.6, 'stand'),
             (8.9, 'plie'), (9.1, 'jete_f'), (9.35, 'jete_f'), (9.6, 'plie'), (9.9, 'stand'),
             (10.0, 'stand')),
    'Right': ((0.0, 'stand'), (5.6, 'stand'), (6.0, 'front'), (6.3, 'front'), (6.7, 'stand'),
              (6.9, 'side'), (7.2, 'side'), (7.6, 'stand'), (7.8, 'back'), (8.1, 'back'),
              (8.5, 'stand'), (8.6, 'stand'), (8.9, 'plie'), (9.1, 'jete_b'), (9.35, 'jete_b'),
              (9.6, 'plie'), (9.9, 'stand'), (10.0, 'stand')),
}
# The root's height change over the jump (m); both legs plie at once, so it rides on a
# schedule of its own.
_JUMP = {'ground': (0.0,), 'plie': (-0.14,), 'air': (0.28,)}
_JUMP_SCHEDULE = ((0.0, 'ground'), (8.6, 'ground'), (8.9, 'plie'), (9.1, 'air'), (9.35, 'air'),
                  (9.6, 'plie'), (9.9, 'ground'), (10.0, 'ground'))
# Arm poses of the LEFT arm: shoulder (Z, X, Y), elbow X, deg (the right arm mirrors them).
_DANCE_ARMS = {
    'low': ((12.0, -8.0, 0.0), -12.0),
    'side': ((85.0, -5.0, 0.0), -8.0),             # out to the side, horizontal
    'up': ((160.0, -10.0, 0.0), -12.0),            # overhead
    'front': ((8.0, -80.0, 0.0), -15.0),           # forward at shoulder height
    'round': ((55.0, -45.0, -20.0), -70.0),        # rounded in front of the chest
}
_DANCE_ARM_SCHEDULE = {
    'Left': ((0.0, 'low'), (0.6, 'round'), (1.0, 'side'), (2.0, 'side'), (2.5, 'up'),
             (3.4, 'up'), (3.9, 'front'), (4.6, 'front'), (5.0, 'side'), (6.2, 'side'),
             (6.6, 'round'), (7.4, 'round'), (7.9, 'up'), (8.6, 'up'), (8.9, 'round'),
             (9.2, 'side'), (9.5, 'up'), (9.9, 'low'), (10.0, 'low')),
    'Right': ((0.0, 'low'), (0.8, 'side'), (1.8, 'up'), (2.6, 'up'), (3.0, 'side'),
              (4.2, 'side'), (4.6, 'round'), (5.6, 'round'), (6.0, 'up'), (6.8, 'up'),
              (7.3, 'front'), (8.0, 'front'), (8.6, 'round'), (9.2, 'up'), (9.5, 'side'),
              (9.9, 'low'), (10.0, 'low')),
}


def _standing_root_height(knee_deg: float) -> float:
    """Height of the Hips joint (m) that puts the sole on the floor with the leg straight
    down but for ``knee_deg`` of knee flexion (:func:`_leg_geometry`)."""
    hip_drop, thigh, shin, sole = _leg_geometry()
    leg = float(np.linalg.norm([thigh + shin * np.cos(np.radians(knee_deg)),
                                shin * np.sin(np.radians(knee_deg))]))
    return float(hip_drop + leg + sole)


#: Height of the dancer's Hips joint standing (the standing leg's knee flexed as in 'stand').
DANCE_ROOT_HEIGHT = _standing_root_height(_LEG_POSES['stand'][1])
#: The dancer's turn on the spot (a pirouette on the left leg's passe): start, end (s), deg.
DANCE_SPIN = (4.9, 5.8, 360.0)


def dance_angles(num_frames: int, fps: float, radius: float = 0.45):
    """Root position (F, 3) m and per-joint Z, X, Y Euler angles (F, J, 3) degrees of a dancer:
    over each :data:`DANCE_PERIOD_S` the left leg kicks to the front, extends to the side and
    back (arabesque) and lifts to a passe, the dancer turns a pirouette, the right leg does
    the front, side and back, and a leaping split (jete) ends the cycle; the arms move
    through low, rounded, side, overhead and forward poses, and the dancer travels round a
    circle of ``radius`` m, turning once per cycle."""
    if not (np.isfinite(radius) and radius >= 0.0):
        raise ValueError(f'radius must be >= 0, got {radius}')
    t = np.arange(num_frames) / fps
    ang, put, _ = _angle_table(num_frames)
    period = DANCE_PERIOD_S
    shift = np.zeros(num_frames)
    lean = np.zeros(num_frames)
    roll = np.zeros(num_frames)
    legs = {name: np.array([*hip, knee, ankle, *_LEG_BODY[name]])
            for name, (hip, knee, ankle) in _LEG_POSES.items()}
    for side, sign in (('Left', 1.0), ('Right', -1.0)):
        b = _blend_schedule(t, _LEG_SCHEDULE[side], legs, period)
        put(f'{side}Hip', 'Z', sign * b[:, 0])
        put(f'{side}Hip', 'X', b[:, 1])
        put(f'{side}Hip', 'Y', sign * b[:, 2])
        put(f'{side}Knee', 'X', b[:, 3])
        put(f'{side}Ankle', 'X', b[:, 4])
        shift += sign * b[:, 5]
        lean += b[:, 6]
        roll += sign * b[:, 7]
    arms = {name: np.array([*shoulder, elbow]) for name, (shoulder, elbow) in _DANCE_ARMS.items()}
    for side, sign, phase in (('Left', 1.0, 0.0), ('Right', -1.0, 1.3)):
        b = _blend_schedule(t, _DANCE_ARM_SCHEDULE[side], arms, period)
        put(f'{side}Shoulder', 'Z', sign * (b[:, 0] + 4.0 * np.sin(2 * np.pi * 0.7 * t + phase)))
        put(f'{side}Shoulder', 'X', b[:, 1])
        put(f'{side}Shoulder', 'Y', sign * b[:, 2])
        put(f'{side}Elbow', 'X', np.minimum(b[:, 3] + 6.0 * np.sin(2 * np.pi * 0.9 * t + phase),
                                            -3.0))
    put('Chest', 'X', lean + 2.0 * np.sin(2 * np.pi * t / 4.0))
    put('Chest', 'Z', roll)
    put('Neck', 'X', np.full(num_frames, 4.0))
    put('Neck', 'Y', 20.0 * np.sin(2 * np.pi * t / 6.0 + 0.5))

    # The root travels round the circle and turns once per cycle, plus the pirouette.
    jump = _blend_schedule(t, _JUMP_SCHEDULE, {k: np.array(v) for k, v in _JUMP.items()},
                           period)
    cycle = 2.0 * np.pi * t / period
    s0, s1, turn = DANCE_SPIN
    spin = turn * _smoothstep((np.mod(t, period) - s0) / (s1 - s0))
    heading = np.degrees(cycle) + turn * np.floor(t / period) + spin
    h = np.radians(heading)
    x = radius * np.sin(cycle)
    z = radius * np.cos(cycle) - radius
    # the body's left (+X) in the world after the root's yaw
    left = np.stack([np.cos(h), np.zeros_like(h), -np.sin(h)], axis=1)
    root = np.stack([x, DANCE_ROOT_HEIGHT + jump[:, 0], z], axis=1) + shift[:, None] * left
    put('Hips', 'Y', heading)
    return root, ang


def write_walk_bvh(path, seconds: float = 8.0, fps: float = 60.0, **walk) -> Path:
    """Write the procedural walk to ``path`` (atomically) and return the path."""
    num_frames = _num_frames(seconds, fps)
    root, ang = walk_angles(num_frames, fps, **walk)
    return _write_bvh(path, root, ang, fps)


def write_sit_bvh(path, seconds: float = 8.0, fps: float = 60.0, **sit) -> Path:
    """Write the procedural seated motion (:func:`sit_angles`) to ``path`` and return the path."""
    num_frames = _num_frames(seconds, fps)
    root, ang = sit_angles(num_frames, fps, **sit)
    return _write_bvh(path, root, ang, fps)


def write_dance_bvh(path, seconds: float = 10.0, fps: float = 60.0, **dance) -> Path:
    """Write the procedural dance (:func:`dance_angles`) to ``path`` and return the path."""
    num_frames = _num_frames(seconds, fps)
    root, ang = dance_angles(num_frames, fps, **dance)
    return _write_bvh(path, root, ang, fps)


def _num_frames(seconds: float, fps: float) -> int:
    if not (np.isfinite(seconds) and np.isfinite(fps) and seconds > 0 and fps > 0):
        raise ValueError(f'seconds and fps must be > 0, got {seconds}, {fps}')
    num_frames = int(round(seconds * fps))
    if num_frames < 1:
        raise ValueError(f'{seconds} s at {fps} fps is less than one frame')
    return num_frames


def _write_bvh(path, root, ang, fps: float) -> Path:
    """Write root positions (F, 3) and Z, X, Y angles (F, J, 3) of :data:`_JOINTS` as BVH."""
    num_frames = root.shape[0]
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


MOTIONS = ('walk', 'sit', 'dance')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description='Write a procedural motion as BVH: the walk on a circle (default), a '
                    'person seated on a chair (render it with occ-synth --set chair=true) or a '
                    'dancer (kicks, side and back extensions, a pirouette, a leap).')
    parser.add_argument('out', type=Path)
    parser.add_argument('--motion', choices=MOTIONS, default='walk')
    parser.add_argument('--seconds', type=float, default=8.0)
    parser.add_argument('--fps', type=float, default=60.0)
    parser.add_argument('--facing', type=float, default=None, metavar='DEG',
                        help='sit only: heading of the seated person about the vertical, from '
                             'the BVH +Z axis (deg, default 0)')
    args = parser.parse_args(argv)
    try:
        if args.motion == 'sit':
            facing = 0.0 if args.facing is None else args.facing
            write_sit_bvh(args.out, args.seconds, args.fps, facing_deg=facing)
        elif args.facing is not None:
            parser.error('--facing applies to --motion sit only')
        elif args.motion == 'dance':
            write_dance_bvh(args.out, args.seconds, args.fps)
        else:
            write_walk_bvh(args.out, args.seconds, args.fps)
    except ValueError as exc:
        parser.error(str(exc))
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
