"""BVH motion-capture files: reader, vectorised forward kinematics, resampling.

A BVH file has a HIERARCHY (joints with an ``OFFSET`` from their parent and ``CHANNELS``) and a
MOTION block (one line of channel values per frame). Rotation channels are Euler angles in
degrees applied in the order they are listed, each about the joint's *rotated* axes (intrinsic):
``Zrotation Yrotation Xrotation`` means ``R = Rz(a) Ry(b) Rx(c)``, scipy's ``'ZYX'`` sequence.

World frame
-----------
BVH files are Y up. Our world is Z up (REP 103), so every position is converted with the proper
rotation of +90 deg about x, :data:`BVH_TO_WORLD`::

    (x, y, z)_bvh  ->  (x, -z, y)_world

which maps the file's up axis (+y) onto +z and keeps a right-handed frame. Lengths are multiplied
by ``scale`` (metres per file unit) on reading.

Joint names
-----------
End Sites become joints named ``<parent>_End``. :func:`skeleton_scheme` recognises both CMU naming
schemes (3ds-Max-friendly: ``LeftHip LeftKnee LeftAnkle LeftCollar LeftShoulder LeftElbow ...``;
ASF-derived: ``LeftUpLeg LeftLeg LeftFoot LeftShoulder LeftArm LeftForeArm ...``) and maps them to
one set of canonical names (:data:`CANONICAL_JOINTS`). Note that ``LeftShoulder`` is the upper-arm
joint in the first scheme and the collar bone in the second.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

#: Rotation from the BVH file frame (Y up) to the world frame (Z up): +90 deg about x.
BVH_TO_WORLD = np.array([[1.0, 0.0, 0.0],
                         [0.0, 0.0, -1.0],
                         [0.0, 1.0, 0.0]])

_ROT_CHANNELS = {'Xrotation': 'X', 'Yrotation': 'Y', 'Zrotation': 'Z'}
_POS_CHANNELS = {'Xposition': 0, 'Yposition': 1, 'Zposition': 2}

#: Canonical joint names used by the synthetic body, and their names in both CMU schemes.
CANONICAL_JOINTS = (
    'hips', 'spine', 'chest', 'neck_base', 'neck', 'head', 'head_top',
    'l_collar', 'l_shoulder', 'l_elbow', 'l_wrist', 'l_hand_tip',
    'r_collar', 'r_shoulder', 'r_elbow', 'r_wrist', 'r_hand_tip',
    'l_hip', 'l_knee', 'l_ankle', 'l_toe', 'l_toe_tip',
    'r_hip', 'r_knee', 'r_ankle', 'r_toe', 'r_toe_tip',
)

_SCHEMES = {
    'cmu-3dsmax': {
        'hips': 'Hips', 'spine': 'Chest', 'chest': 'Chest2', 'neck_base': 'lowerneck',
        'neck': 'Neck', 'head': 'Head', 'head_top': 'Head_End',
        'l_collar': 'LeftCollar', 'l_shoulder': 'LeftShoulder', 'l_elbow': 'LeftElbow',
        'l_wrist': 'LeftWrist', 'l_hand_tip': 'LFingers_End',
        'r_collar': 'RightCollar', 'r_shoulder': 'RightShoulder', 'r_elbow': 'RightElbow',
        'r_wrist': 'RightWrist', 'r_hand_tip': 'RFingers_End',
        'l_hip': 'LeftHip', 'l_knee': 'LeftKnee', 'l_ankle': 'LeftAnkle', 'l_toe': 'LeftToe',
        'l_toe_tip': 'LeftToe_End',
        'r_hip': 'RightHip', 'r_knee': 'RightKnee', 'r_ankle': 'RightAnkle', 'r_toe': 'RightToe',
        'r_toe_tip': 'RightToe_End',
    },
    'cmu-asf': {
        'hips': 'Hips', 'spine': 'Spine', 'chest': 'Spine1', 'neck_base': 'Neck',
        'neck': 'Neck1', 'head': 'Head', 'head_top': 'Head_End',
        'l_collar': 'LeftShoulder', 'l_shoulder': 'LeftArm', 'l_elbow': 'LeftForeArm',
        'l_wrist': 'LeftHand', 'l_hand_tip': 'LeftHandIndex1_End',
        'r_collar': 'RightShoulder', 'r_shoulder': 'RightArm', 'r_elbow': 'RightForeArm',
        'r_wrist': 'RightHand', 'r_hand_tip': 'RightHandIndex1_End',
        'l_hip': 'LeftUpLeg', 'l_knee': 'LeftLeg', 'l_ankle': 'LeftFoot', 'l_toe': 'LeftToeBase',
        'l_toe_tip': 'LeftToeBase_End',
        'r_hip': 'RightUpLeg', 'r_knee': 'RightLeg', 'r_ankle': 'RightFoot',
        'r_toe': 'RightToeBase', 'r_toe_tip': 'RightToeBase_End',
    },
}


class BvhError(ValueError):
    """A malformed BVH file; the message names the file and the line."""


@dataclasses.dataclass
class BvhJoint:
    """One joint of the hierarchy (End Sites are joints without channels)."""

    name: str
    parent: int
    offset: np.ndarray            # (3,), file frame, metres after scaling
    channels: tuple[str, ...]     # channel names in file order
    channel_start: int            # column of the first channel in the motion array

    @property
    def rotation_order(self) -> str:
        """Intrinsic Euler sequence of the rotation channels, e.g. ``'ZYX'`` ('' for none)."""
        return ''.join(_ROT_CHANNELS[c] for c in self.channels if c in _ROT_CHANNELS)


@dataclasses.dataclass
class Bvh:
    """A BVH file in memory.

    Attributes
    ----------
    joints : list of BvhJoint
        In file order (a parent always precedes its children).
    motion : ndarray, shape (num_frames, num_channels)
        Channel values; positions already multiplied by ``scale`` (metres), angles in degrees.
    frame_time : float
        Seconds per frame.
    source : str
        File the data came from (for messages).
    """

    joints: list[BvhJoint]
    motion: np.ndarray
    frame_time: float
    source: str = ''

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    def joint_index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise ValueError(f'{self.source}: no joint named "{name}"')

    # -- kinematics ---------------------------------------------------------------------------
    def local_transforms(self):
        """Per-joint local rotations and translations.

        Returns
        -------
        rotations : list of scipy Rotation, each of length num_frames (None for no rotation)
        translations : ndarray, shape (num_frames, num_joints, 3)
            Offset plus position channels, file frame, metres.
        """
        F = self.num_frames
        trans = np.empty((F, len(self.joints), 3))
        rots = []
        for k, j in enumerate(self.joints):
            trans[:, k] = j.offset
            rot_cols, order = [], ''
            for c, name in enumerate(j.channels):
                col = j.channel_start + c
                if name in _POS_CHANNELS:
                    trans[:, k, _POS_CHANNELS[name]] += self.motion[:, col]
                else:
                    rot_cols.append(col)
                    order += _ROT_CHANNELS[name]
            if rot_cols:
                rots.append(Rotation.from_euler(order, self.motion[:, rot_cols], degrees=True))
            else:
                rots.append(None)
        return rots, trans

    def global_positions(self, world: bool = True) -> np.ndarray:
        """Forward kinematics: every joint's global position in every frame.

        .. math::
            R^g_j = R^g_{p(j)} R^l_j, \\qquad p^g_j = p^g_{p(j)} + R^g_{p(j)} (o_j + c_j)

        with ``o_j`` the OFFSET and ``c_j`` the position channels of joint ``j``.

        Parameters
        ----------
        world : bool
            Convert to the Z-up world frame with :data:`BVH_TO_WORLD` (else the file frame).

        Returns
        -------
        ndarray, shape (num_frames, num_joints, 3)
            Metres.
        """
        rots, trans = self.local_transforms()
        F, J = self.num_frames, len(self.joints)
        glob_R = np.empty((F, J, 3, 3))
        glob_p = np.empty((F, J, 3))
        eye = np.broadcast_to(np.eye(3), (F, 3, 3))
        for k, j in enumerate(self.joints):
            local_R = rots[k].as_matrix().reshape(F, 3, 3) if rots[k] is not None else eye
            if j.parent < 0:
                glob_p[:, k] = trans[:, k]
                glob_R[:, k] = local_R
            else:
                pR = glob_R[:, j.parent]
                glob_p[:, k] = glob_p[:, j.parent] + np.einsum('fij,fj->fi', pR, trans[:, k])
                glob_R[:, k] = pR @ local_R
        if world:
            glob_p = glob_p @ BVH_TO_WORLD.T
        return glob_p

    # -- resampling ---------------------------------------------------------------------------
    def resampled(self, fps: float) -> Bvh:
        """The same motion at another frame rate.

        Rotations are interpolated by slerp per joint (bone lengths stay exact), positions
        linearly; output frame ``i`` is at time ``i / fps`` and the clip ends at or before the
        input's last frame time.
        """
        if not np.isfinite(fps) or fps <= 0:
            raise ValueError(f'fps must be positive, got {fps}')
        F = self.num_frames
        t_in = np.arange(F) * self.frame_time
        n_out = int(np.floor(t_in[-1] * fps + 1e-9)) + 1
        t_out = np.minimum(np.arange(n_out) / fps, t_in[-1])
        out = np.empty((n_out, self.motion.shape[1]))
        for j in self.joints:
            rot_cols, order = [], ''
            for c, name in enumerate(j.channels):
                col = j.channel_start + c
                if name in _POS_CHANNELS:
                    out[:, col] = np.interp(t_out, t_in, self.motion[:, col])
                else:
                    rot_cols.append(col)
                    order += _ROT_CHANNELS[name]
            if not rot_cols:
                continue
            if F == 1:
                out[:, rot_cols] = self.motion[0, rot_cols]
                continue
            rots = Rotation.from_euler(order, self.motion[:, rot_cols], degrees=True)
            out[:, rot_cols] = Slerp(t_in, rots)(t_out).as_euler(order, degrees=True)
        return Bvh(joints=self.joints, motion=out, frame_time=1.0 / fps, source=self.source)

    def frames(self, start: int, stop: int | None = None) -> Bvh:
        """A sub-clip ``motion[start:stop]``."""
        return Bvh(joints=self.joints, motion=self.motion[start:stop].copy(),
                   frame_time=self.frame_time, source=self.source)


# -- skeleton naming ------------------------------------------------------------------------------
def skeleton_scheme(joint_names) -> str:
    """Name of the CMU naming scheme of these joints: ``'cmu-3dsmax'`` or ``'cmu-asf'``.

    Raises
    ------
    ValueError
        Neither scheme's joints are all present (lists what is missing).
    """
    names = set(joint_names)
    best, best_missing = None, None
    for scheme, table in _SCHEMES.items():
        missing = sorted(v for v in table.values() if v not in names)
        if not missing:
            return scheme
        if best_missing is None or len(missing) < len(best_missing):
            best, best_missing = scheme, missing
    raise ValueError(
        f'joint names match no known skeleton (closest: {best}, missing '
        f'{", ".join(best_missing)})')


def canonical_positions(bvh: Bvh, positions=None) -> dict[str, np.ndarray]:
    """Global positions of the canonical joints (:data:`CANONICAL_JOINTS`).

    Parameters
    ----------
    bvh : Bvh
    positions : ndarray, shape (num_frames, num_joints, 3), optional
        Output of :meth:`Bvh.global_positions` (computed when omitted).

    Returns
    -------
    dict mapping canonical name to ndarray, shape (num_frames, 3), metres, world frame.
    """
    try:
        scheme = skeleton_scheme(bvh.joint_names)
    except ValueError as exc:
        raise ValueError(f'{bvh.source}: {exc}') from None
    if positions is None:
        positions = bvh.global_positions()
    table = _SCHEMES[scheme]
    return {c: positions[:, bvh.joint_index(table[c])] for c in CANONICAL_JOINTS}


# -- reading ------------------------------------------------------------------------------------
class _Tokens:
    def __init__(self, text: str, source: str):
        self.items = []
        for lineno, line in enumerate(text.splitlines(), start=1):
            for tok in line.split():
                self.items.append((tok, lineno))
        self.pos = 0
        self.source = source

    def error(self, msg: str, lineno=None) -> BvhError:
        if lineno is None:
            lineno = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return BvhError(f'{self.source}:{lineno}: {msg}')

    def peek(self):
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def next(self, what: str):
        if self.pos >= len(self.items):
            last = self.items[-1][1] if self.items else 1
            raise BvhError(f'{self.source}:{last}: unexpected end of file, expected {what}')
        tok, line = self.items[self.pos]
        self.pos += 1
        return tok, line

    def expect(self, word: str):
        tok, line = self.next(f'"{word}"')
        if tok != word:
            raise BvhError(f'{self.source}:{line}: expected "{word}", got "{tok}"')
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise BvhError(f'{self.source}:{line}: expected a number for {what}, got "{tok}"') \
                from None
        if not np.isfinite(value):
            raise BvhError(f'{self.source}:{line}: {what} is not finite ({tok})')
        return value

    def integer(self, what: str) -> int:
        tok, line = self.next(what)
        try:
            return int(tok)
        except ValueError:
            raise BvhError(f'{self.source}:{line}: expected an integer for {what}, got "{tok}"') \
                from None


def _parse_joint(tk: _Tokens, name: str, parent: int, joints: list, scale: float,
                 nchan: list) -> None:
    tk.expect('{')
    tk.expect('OFFSET')
    offset = np.array([tk.number(f'OFFSET of {name}') for _ in range(3)]) * scale
    index = len(joints)
    channels: tuple[str, ...] = ()
    if tk.peek() == 'CHANNELS':
        tk.next('CHANNELS')
        n = tk.integer(f'channel count of {name}')
        if n < 0 or n > 6:
            raise tk.error(f'joint {name}: channel count must be 0..6, got {n}')
        chans = []
        for _ in range(n):
            tok, line = tk.next(f'a channel name of {name}')
            if tok not in _ROT_CHANNELS and tok not in _POS_CHANNELS:
                raise BvhError(f'{tk.source}:{line}: joint {name}: unknown channel "{tok}"')
            if tok in chans:
                raise BvhError(f'{tk.source}:{line}: joint {name}: channel "{tok}" repeated')
            chans.append(tok)
        channels = tuple(chans)
    joints.append(BvhJoint(name=name, parent=parent, offset=offset, channels=channels,
                           channel_start=nchan[0]))
    nchan[0] += len(channels)
    names = {j.name for j in joints[:-1]}
    if name in names:
        raise tk.error(f'joint name "{name}" appears twice')
    while True:
        tok, line = tk.next('JOINT, End Site or "}"')
        if tok == '}':
            return
        if tok == 'JOINT':
            child, _ = tk.next('a joint name')
            _parse_joint(tk, child, index, joints, scale, nchan)
        elif tok == 'End':
            tk.expect('Site')
            tk.expect('{')
            tk.expect('OFFSET')
            end_offset = np.array([tk.number(f'End Site OFFSET of {name}')
                                   for _ in range(3)]) * scale
            tk.expect('}')
            joints.append(BvhJoint(name=f'{name}_End', parent=index, offset=end_offset,
                                   channels=(), channel_start=nchan[0]))
        else:
            raise BvhError(f'{tk.source}:{line}: joint {name}: expected JOINT, End Site or "}}", '
                           f'got "{tok}"')


def read_bvh(path: os.PathLike | str, scale: float = 1.0) -> Bvh:
    """Read a BVH file.

    Parameters
    ----------
    path : path-like
    scale : float
        Metres per file unit (the CMU files in shared/data are in metres: 1; the ASF-derived CMU
        release uses 0.056444).

    Raises
    ------
    BvhError
        A malformed file; the message names the file and line.
    """
    path = Path(path)
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f'scale must be positive, got {scale}')
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise BvhError(f'{path}: cannot read ({exc})') from None
    lines = text.splitlines()
    motion_line = next((i for i, ln in enumerate(lines) if ln.strip() == 'MOTION'), None)
    if motion_line is None:
        raise BvhError(f'{path}:{len(lines)}: no MOTION section')
    tk = _Tokens('\n'.join(lines[:motion_line]), str(path))
    tk.expect('HIERARCHY')
    tk.expect('ROOT')
    root, _ = tk.next('the root joint name')
    joints: list[BvhJoint] = []
    nchan = [0]
    _parse_joint(tk, root, -1, joints, scale, nchan)
    if tk.peek() is not None:
        raise tk.error(f'unexpected "{tk.peek()}" after the hierarchy (only one ROOT supported)')
    # MOTION header: "Frames: N" and "Frame Time: dt".
    header = []
    i = motion_line + 1
    while len(header) < 2 and i < len(lines):
        if lines[i].strip():
            header.append((i + 1, lines[i].strip()))
        i += 1
    if len(header) < 2:
        raise BvhError(f'{path}:{len(lines)}: MOTION needs "Frames:" and "Frame Time:" lines')
    (ln_f, frames_line), (ln_t, time_line) = header
    if not frames_line.startswith('Frames:'):
        raise BvhError(f'{path}:{ln_f}: expected "Frames: N", got "{frames_line}"')
    if not time_line.startswith('Frame Time:'):
        raise BvhError(f'{path}:{ln_t}: expected "Frame Time: seconds", got "{time_line}"')
    try:
        num_frames = int(frames_line.split(':', 1)[1])
    except ValueError:
        raise BvhError(f'{path}:{ln_f}: bad frame count "{frames_line}"') from None
    try:
        frame_time = float(time_line.split(':', 1)[1])
    except ValueError:
        raise BvhError(f'{path}:{ln_t}: bad frame time "{time_line}"') from None
    if num_frames < 1:
        raise BvhError(f'{path}:{ln_f}: frame count must be >= 1, got {num_frames}')
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise BvhError(f'{path}:{ln_t}: frame time must be positive, got {frame_time}')
    data_lines = [(k + 1, lines[k]) for k in range(i, len(lines)) if lines[k].strip()]
    if len(data_lines) != num_frames:
        where = data_lines[-1][0] if data_lines else ln_t
        raise BvhError(f'{path}:{where}: header says {num_frames} frames, file has '
                       f'{len(data_lines)} motion lines')
    C = nchan[0]
    motion = np.empty((num_frames, C))
    for f, (lineno, line) in enumerate(data_lines):
        parts = line.split()
        if len(parts) != C:
            raise BvhError(f'{path}:{lineno}: expected {C} channel values, got {len(parts)}')
        try:
            motion[f] = [float(x) for x in parts]
        except ValueError:
            raise BvhError(f'{path}:{lineno}: motion line holds a non-number') from None
        if not np.all(np.isfinite(motion[f])):
            raise BvhError(f'{path}:{lineno}: motion line holds NaN or infinity')
    for j in joints:
        for c, name in enumerate(j.channels):
            if name in _POS_CHANNELS:
                motion[:, j.channel_start + c] *= scale
    return Bvh(joints=joints, motion=motion, frame_time=frame_time, source=str(path))
