"""The hierarchical skeleton: joints, parents, axes, bone lengths, limits and keypoints.

Section III-B of de Bem et al. (the paper in ../shared/seed/): a 6-DOF root at the pelvis and
joints of one rotational degree of freedom each. Joint ``J_i`` rotates by ``theta_i`` about a
fixed axis ``w_i`` given in its parent's frame, then translates the bone length ``l_i`` along its
own first (x) axis (eqs. 11-13)::

    pivot_i = P_parent + R_parent @ offset_i
    R_i     = R_parent @ rot(w_i, theta_i) @ C_i          (eq. 12, r_i = rot(w_i, theta_i) C_i)
    P_i     = pivot_i + R_i @ [l_i, 0, 0]                 (eq. 11)

``offset_i`` (a fixed translation in the parent's frame, zero for most joints) lets a limb branch
off the trunk; ``C_i`` (``rest_rotation``, a constant rotation, identity for most joints) lets a
bone point somewhere else than along its parent's bone when all angles are zero. The paper's
model is the special case of zero offsets and identity rest rotations.

The file format is documented in ``models/default_adult.yaml``, which ships as the default model
(21 joints: spine 3, neck 2, shoulders 3 + 3, elbows 1 + 1, hips 3 + 3, knees 1 + 1).

Frames
------
Forward kinematics returns one frame per joint plus the root. Frame index 0 is the root and frame
``j + 1`` is joint ``j``; :attr:`SkeletonModel.parents` uses ``-1`` for "the root". Keypoints are
attached to a frame: the end point ``P`` of that frame (the root position for the root) plus a
fixed offset in that frame.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from occ_msgs_py.fileio import read_yaml, write_text_atomic
from occ_msgs_py.topics import KEYPOINT_NAMES
from skeleton_ik.rotations import matrix_from_rotvec

ROOT_NAME = 'root'
DEFAULT_MODEL_PATH = Path(__file__).resolve().parent / 'models' / 'default_adult.yaml'

_JOINT_KEYS = {'name', 'parent', 'axis', 'length', 'limits', 'start_limits', 'offset',
               'rest_rotation', 'radius'}
_AXIS_MIN_NORM = 1e-9


def rotation_about_axis(axis, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` about the unit vector ``axis`` (Rodrigues' formula).

    Parameters
    ----------
    axis : array-like, shape (3,)
        Unit rotation axis.
    angle : float
        Angle in rad, right-handed about ``axis``.

    Returns
    -------
    R : ndarray, shape (3, 3)

    .. math:: R = I + \\sin\\theta [w]_\\times + (1 - \\cos\\theta) [w]_\\times^2
    """
    x, y, z = (float(v) for v in axis)
    c = math.cos(angle)
    s = math.sin(angle)
    t = 1.0 - c
    return np.array([
        [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
    ])


def rotation_from_vector(rotvec) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis times angle, rad), shape (3,) -> (3, 3): the
    checked entry of :func:`skeleton_ik.rotations.matrix_from_rotvec` for files and callers.

    Raises
    ------
    ValueError
        ``rotvec`` is not 3 finite numbers.
    """
    rotvec = np.asarray(rotvec, dtype=float)
    if rotvec.shape != (3,) or not np.all(np.isfinite(rotvec)):
        raise ValueError(f'a rotation vector must be 3 finite numbers, got {rotvec.tolist()}')
    return matrix_from_rotvec(rotvec)


def check_rotation_matrix(R, name: str = 'rotation', tol: float = 1e-6) -> np.ndarray:
    """Coerce ``R`` to a float64 (3, 3) rotation matrix or raise ``ValueError`` naming ``name``.

    ``tol`` bounds ``max |R R^T - I|`` and ``|det R - 1|``.
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f'{name} must have shape (3, 3), got {R.shape}')
    if not np.all(np.isfinite(R)):
        raise ValueError(f'{name} has non-finite entries')
    err = np.max(np.abs(R @ R.T - np.eye(3)))
    if err > tol or abs(np.linalg.det(R) - 1.0) > tol:
        raise ValueError(f'{name} is not a rotation matrix (|R R^T - I| = {err:.2e})')
    return R


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=a.dtype, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class SkeletonModel:
    """An immutable kinematic skeleton (arrays are read-only).

    Attributes
    ----------
    name : str
        Model name (from the file).
    height_m : float
        Nominal standing height of the subject, m; :meth:`scaled` scales relative to it.
    joint_names : tuple of str
        The joints, in angle-vector order (the file's order).
    parents : ndarray of int, shape (n,)
        Parent joint index of each joint, ``-1`` for the root.
    axes : ndarray, shape (n, 3)
        Unit rotation axis of each joint in its parent's frame.
    lengths : ndarray, shape (n,)
        Bone length of each joint, m (translation along the joint's own x axis, eq. 11).
    offsets : ndarray, shape (n, 3)
        Fixed translation from the parent's end point to the joint's pivot, parent's frame, m.
    rest_rotations : ndarray, shape (n, 3, 3)
        Constant rotation ``C_i`` applied after the joint rotation: ``r_i = rot(w_i, theta_i) C_i``.
    limits : ndarray, shape (n, 2)
        ``[theta_min, theta_max]`` of each joint, rad.
    radii : ndarray, shape (n,)
        Radius hint of the body segment around each bone, m (0 where the file gives none).
    keypoint_names : tuple of str
        Names of the keypoints the model defines.
    keypoint_frames : ndarray of int, shape (k,)
        Joint index each keypoint is attached to, ``-1`` for the root.
    keypoint_offsets : ndarray, shape (k, 3)
        Offset of each keypoint from its frame's end point, in that frame, m.
    source : str
        Where the model came from (file path), for messages.
    start_limits : ndarray, shape (n, 2)
        The range of each joint a tracker's automatic start keeps to, within ``limits``, rad
        (the file's optional ``start_limits``; default: ``limits``). The default model's hips
        reach a dancer's range, but a start that may use it finds wrong poses that explain
        the voxels well (a leg turned out and folded), so it starts in a walker's
        (``blob_tracker``'s ``full_range``).
    """

    name: str
    height_m: float
    joint_names: tuple
    parents: np.ndarray
    axes: np.ndarray
    lengths: np.ndarray
    offsets: np.ndarray
    rest_rotations: np.ndarray
    limits: np.ndarray
    radii: np.ndarray
    keypoint_names: tuple = ()
    keypoint_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    keypoint_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    source: str = '<memory>'
    start_limits: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.joint_names)
        source = self.source
        arrays = {
            'parents': (np.asarray(self.parents, dtype=np.int64), (n,)),
            'axes': (np.asarray(self.axes, dtype=float), (n, 3)),
            'lengths': (np.asarray(self.lengths, dtype=float), (n,)),
            'offsets': (np.asarray(self.offsets, dtype=float), (n, 3)),
            'rest_rotations': (np.asarray(self.rest_rotations, dtype=float), (n, 3, 3)),
            'limits': (np.asarray(self.limits, dtype=float), (n, 2)),
            'radii': (np.asarray(self.radii, dtype=float), (n,)),
        }
        if self.start_limits is None:
            object.__setattr__(self, 'start_limits', arrays['limits'][0])
        arrays['start_limits'] = (np.asarray(self.start_limits, dtype=float), (n, 2))
        k = len(self.keypoint_names)
        arrays['keypoint_frames'] = (np.asarray(self.keypoint_frames, dtype=np.int64), (k,))
        arrays['keypoint_offsets'] = (np.asarray(self.keypoint_offsets, dtype=float), (k, 3))
        for attr, (value, shape) in arrays.items():
            if value.shape != shape:
                raise ValueError(f'{source}: {attr} must have shape {shape}, got {value.shape}')
            if value.dtype.kind == 'f' and not np.all(np.isfinite(value)):
                raise ValueError(f'{source}: {attr} has non-finite values')
            object.__setattr__(self, attr, _frozen(value))
        object.__setattr__(self, 'joint_names', tuple(str(s) for s in self.joint_names))
        object.__setattr__(self, 'keypoint_names', tuple(str(s) for s in self.keypoint_names))
        object.__setattr__(self, 'height_m', float(self.height_m))
        if len(set(self.joint_names)) != n:
            raise ValueError(f'{source}: joint names are not unique')
        if ROOT_NAME in self.joint_names:
            raise ValueError(f'{source}: "{ROOT_NAME}" is reserved and cannot name a joint')
        for i, jname in enumerate(self.joint_names):
            _check_joint(source, jname, self.axes[i], self.lengths[i], self.limits[i],
                         self.radii[i], self.rest_rotations[i])
            _check_start_limits(source, jname, self.limits[i], self.start_limits[i])
        if not (self.height_m > 0.0):
            raise ValueError(f'{source}: height_m must be > 0, got {self.height_m}')
        order, depth = _topological_order(source, self.joint_names, self.parents)
        object.__setattr__(self, 'order', _frozen(order))
        object.__setattr__(self, 'depth', _frozen(depth))
        for kname, frame in zip(self.keypoint_names, self.keypoint_frames, strict=True):
            if not -1 <= frame < n:
                raise ValueError(f'{source}: keypoint "{kname}" is attached to frame {frame}, '
                                 f'which is not -1 (root) or a joint index < {n}')
        if len(set(self.keypoint_names)) != k:
            raise ValueError(f'{source}: keypoint names are not unique')
        clash = set(self.keypoint_names) & (set(self.joint_names) | {ROOT_NAME})
        if clash:
            raise ValueError(f'{source}: keypoint names {sorted(clash)} clash with joint names')

    # order and depth are derived in __post_init__; declared here for readers and type checkers.
    order: np.ndarray = field(init=False, repr=False)
    """Joint indices in topological order (every parent before its children), shape (n,)."""
    depth: np.ndarray = field(init=False, repr=False)
    """Number of joints from the root to each joint, inclusive (root children: 1), shape (n,)."""

    # --- names and indices ------------------------------------------------------------------
    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def frame_names(self) -> tuple:
        """``('root', *joint_names)``: the rows of the forward-kinematics arrays."""
        return (ROOT_NAME, *self.joint_names)

    def joint_index(self, name) -> int:
        """Index of a joint given its name or index; ``ValueError`` names an unknown joint."""
        if isinstance(name, (int, np.integer)) and not isinstance(name, bool):
            if not 0 <= int(name) < self.num_joints:
                raise ValueError(f'joint index {name} out of range [0, {self.num_joints})')
            return int(name)
        try:
            return self.joint_names.index(str(name))
        except ValueError:
            raise ValueError(f'model "{self.name}" has no joint "{name}"') from None

    def keypoint_index(self, name: str) -> int:
        try:
            return self.keypoint_names.index(str(name))
        except ValueError:
            raise ValueError(f'model "{self.name}" has no keypoint "{name}"') from None

    def children(self, joint: int) -> np.ndarray:
        """Indices of the joints whose parent is ``joint`` (``-1``: children of the root)."""
        return np.flatnonzero(self.parents == joint)

    def subtree(self, joint: int) -> np.ndarray:
        """``joint`` and all its descendants, in topological order."""
        inside = np.zeros(self.num_joints, dtype=bool)
        inside[joint] = True
        for j in self.order:
            if self.parents[j] >= 0 and inside[self.parents[j]]:
                inside[j] = True
        return np.array([j for j in self.order if inside[j]], dtype=np.int64)

    # --- poses ------------------------------------------------------------------------------
    def zero_angles(self) -> np.ndarray:
        """All joint angles zero, clamped into the limits, shape (n,), rad."""
        return np.clip(np.zeros(self.num_joints), self.limits[:, 0], self.limits[:, 1])

    def clamp(self, angles) -> np.ndarray:
        """Angles clamped to the joint limits, shape (..., n), rad."""
        angles = np.asarray(angles, dtype=float)
        return np.clip(angles, self.limits[:, 0], self.limits[:, 1])

    def start_range(self) -> SkeletonModel:
        """This model with its ``limits`` narrowed to ``start_limits`` (which it keeps)."""
        return self._replace(limits=self.start_limits)

    def with_limits(self, limits) -> SkeletonModel:
        """This model with the joint limits ``limits`` (n, 2), rad; ``ValueError`` where its
        ``start_limits`` are not within them."""
        return self._replace(limits=np.asarray(limits, dtype=float))

    def check_angles(self, angles, name: str = 'angles') -> np.ndarray:
        """Coerce to float64 shape (n,) or raise ``ValueError`` naming the problem."""
        angles = np.asarray(angles, dtype=float)
        if angles.shape != (self.num_joints,):
            raise ValueError(f'{name} must have shape ({self.num_joints},) for model '
                             f'"{self.name}", got {angles.shape}')
        if not np.all(np.isfinite(angles)):
            bad = self.joint_names[int(np.flatnonzero(~np.isfinite(angles))[0])]
            raise ValueError(f'{name}: joint "{bad}" is not finite')
        return angles

    def check_within_limits(self, angles, name: str = 'angles', tol: float = 1e-9) -> None:
        """Raise ``ValueError`` naming the first joint whose angle lies outside its limits."""
        angles = self.check_angles(angles, name)
        low = angles < self.limits[:, 0] - tol
        high = angles > self.limits[:, 1] + tol
        bad = np.flatnonzero(low | high)
        if bad.size:
            i = int(bad[0])
            lo, hi = self.limits[i]
            raise ValueError(f'{name}: joint "{self.joint_names[i]}" angle {angles[i]:.6g} rad '
                             f'is outside its limits [{lo:.6g}, {hi:.6g}]')

    # --- subject fitting --------------------------------------------------------------------
    def scaled(self, height_m: float) -> SkeletonModel:
        """The model scaled uniformly to a subject of standing height ``height_m`` (m).

        Bone lengths, offsets, keypoint offsets and radius hints scale by
        ``height_m / self.height_m``; angles and limits are unchanged.
        """
        height_m = float(height_m)
        if not (math.isfinite(height_m) and height_m > 0.0):
            raise ValueError(f'height_m must be a finite positive number, got {height_m}')
        s = height_m / self.height_m
        return self._replace(height_m=height_m, lengths=self.lengths * s,
                             offsets=self.offsets * s, radii=self.radii * s,
                             keypoint_offsets=self.keypoint_offsets * s)

    def with_bone_lengths(self, lengths: dict) -> SkeletonModel:
        """The model with some bone lengths replaced (subject fitting), ``{joint: length_m}``.

        Raises ``ValueError`` naming an unknown joint or a negative / non-finite length.
        ``height_m`` is kept as the nominal height.
        """
        new = np.array(self.lengths, dtype=float)
        for jname, value in dict(lengths).items():
            i = self.joint_index(jname)
            value = float(value)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'joint "{self.joint_names[i]}": bone length must be finite '
                                 f'and >= 0, got {value}')
            new[i] = value
        return self._replace(lengths=new)

    def _replace(self, **changes) -> SkeletonModel:
        fields = dict(
            name=self.name, height_m=self.height_m, joint_names=self.joint_names,
            parents=self.parents, axes=self.axes, lengths=self.lengths, offsets=self.offsets,
            rest_rotations=self.rest_rotations, limits=self.limits, radii=self.radii,
            keypoint_names=self.keypoint_names, keypoint_frames=self.keypoint_frames,
            keypoint_offsets=self.keypoint_offsets, source=self.source,
            start_limits=self.start_limits)
        fields.update(changes)
        return SkeletonModel(**fields)

    # --- serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The model as plain data in the file format (inverse of :func:`model_from_dict`)."""
        joints = []
        for i, jname in enumerate(self.joint_names):
            entry = {
                'name': jname,
                'parent': ROOT_NAME if self.parents[i] < 0 else self.joint_names[self.parents[i]],
                'axis': [float(v) for v in self.axes[i]],
                'length': float(self.lengths[i]),
                'limits': [float(v) for v in self.limits[i]],
            }
            if np.any(self.start_limits[i] != self.limits[i]):
                entry['start_limits'] = [float(v) for v in self.start_limits[i]]
            if np.any(self.offsets[i] != 0.0):
                entry['offset'] = [float(v) for v in self.offsets[i]]
            rotvec = _rotation_to_vector(self.rest_rotations[i])
            if np.any(rotvec != 0.0):
                entry['rest_rotation'] = [float(v) for v in rotvec]
            if self.radii[i] > 0.0:
                entry['radius'] = float(self.radii[i])
            joints.append(entry)
        keypoints = {}
        for kname, frame, off in zip(self.keypoint_names, self.keypoint_frames,
                                     self.keypoint_offsets, strict=True):
            entry = {'joint': ROOT_NAME if frame < 0 else self.joint_names[frame]}
            if np.any(off != 0.0):
                entry['offset'] = [float(v) for v in off]
            keypoints[kname] = entry
        return {'name': self.name, 'height_m': self.height_m, 'joints': joints,
                'keypoints': keypoints}

    def has_standard_keypoints(self) -> bool:
        """Whether the model defines all 15 ``occ_msgs_py.topics.KEYPOINT_NAMES``."""
        return set(KEYPOINT_NAMES) <= set(self.keypoint_names)

    def standard_keypoint_indices(self) -> np.ndarray:
        """Indices into :attr:`keypoint_names` in the order of ``KEYPOINT_NAMES``, shape (15,)."""
        missing = [k for k in KEYPOINT_NAMES if k not in self.keypoint_names]
        if missing:
            raise ValueError(f'model "{self.name}" lacks the keypoints {missing}')
        return np.array([self.keypoint_names.index(k) for k in KEYPOINT_NAMES], dtype=np.int64)


def _rotation_to_vector(R: np.ndarray) -> np.ndarray:
    if np.allclose(R, np.eye(3), atol=0.0, rtol=0.0):
        return np.zeros(3)
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_rotvec()


def _check_joint(source, jname, axis, length, limits, radius, rest) -> None:
    where = f'{source}: joint "{jname}"'
    norm = float(np.linalg.norm(axis))
    if not norm > _AXIS_MIN_NORM:
        raise ValueError(f'{where}: axis {list(axis)} is zero')
    if abs(norm - 1.0) > 1e-9:
        raise ValueError(f'{where}: axis must be a unit vector (norm {norm:.6g})')
    if not length >= 0.0:
        raise ValueError(f'{where}: length must be >= 0, got {length}')
    lo, hi = limits
    if lo > hi:
        raise ValueError(f'{where}: limits [{lo}, {hi}] have theta- > theta+')
    if not radius >= 0.0:
        raise ValueError(f'{where}: radius must be >= 0, got {radius}')
    check_rotation_matrix(rest, name=f'{where}: rest_rotation')


def _check_start_limits(source, jname, limits, start) -> None:
    lo, hi = start
    if lo > hi:
        raise ValueError(f'{source}: joint "{jname}": start_limits [{lo}, {hi}] have '
                         'theta- > theta+')
    if lo < limits[0] or hi > limits[1]:
        raise ValueError(f'{source}: joint "{jname}": start_limits [{lo}, {hi}] are not within '
                         f'its limits [{limits[0]}, {limits[1]}]')


def _topological_order(source, names, parents) -> tuple[np.ndarray, np.ndarray]:
    n = len(names)
    for i, p in enumerate(parents):
        if not -1 <= p < n:
            raise ValueError(f'{source}: joint "{names[i]}" has parent index {p} out of range')
        if p == i:
            raise ValueError(f'{source}: joint "{names[i]}" is its own parent (cycle)')
    depth = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        path = []
        j = i
        while j >= 0 and depth[j] < 0:
            if j in path:
                cycle = ' -> '.join(names[k] for k in path[path.index(j):] + [j])
                raise ValueError(f'{source}: joint "{names[j]}" is in a parent cycle: {cycle}')
            path.append(j)
            j = parents[j]
        base = 0 if j < 0 else depth[j]
        for k in reversed(path):
            base += 1
            depth[k] = base
    order = np.array(sorted(range(n), key=lambda j: (depth[j], j)), dtype=np.int64)
    return order, depth


def _vector3(source, where, value, key) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{source}: {where}: {key} must be 3 numbers, got {value!r}') from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f'{source}: {where}: {key} must be 3 finite numbers, got {value!r}')
    return v


def _number(source, where, value, key) -> float:
    if isinstance(value, bool):
        raise ValueError(f'{source}: {where}: {key} must be a number, got {value!r}')
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{source}: {where}: {key} must be a number, got {value!r}') from None
    if not math.isfinite(v):
        raise ValueError(f'{source}: {where}: {key} must be finite, got {value!r}')
    return v


def _limit_pair(source, where, entry, key) -> list[float]:
    """``entry[key]`` as ``[theta-, theta+]`` (two numbers), or ``ValueError`` naming it."""
    lim = entry[key]
    if not isinstance(lim, (list, tuple)) or len(lim) != 2:
        raise ValueError(f'{source}: {where}: {key} must be [theta-, theta+], got {lim!r}')
    return [_number(source, where, v, key) for v in lim]


def model_from_dict(data, source: str = '<dict>') -> SkeletonModel:
    """Build a :class:`SkeletonModel` from parsed file data; ``ValueError`` names source + joint.

    Axes are normalised here (a file may give ``[0, 2, 0]``), a zero axis is an error.
    """
    if not isinstance(data, dict):
        raise ValueError(f'{source}: expected a mapping at the top level')
    entries = data.get('joints')
    if not isinstance(entries, list) or not entries:
        raise ValueError(f'{source}: expected a non-empty list under "joints"')
    height = _number(source, 'model', data.get('height_m', 1.0), 'height_m')
    names: list[str] = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or 'name' not in entry:
            raise ValueError(f'{source}: joint #{i} must be a mapping with a "name"')
        jname = str(entry['name'])
        if jname in names:
            raise ValueError(f'{source}: joint "{jname}" appears twice')
        if jname == ROOT_NAME:
            raise ValueError(f'{source}: joint #{i}: "{ROOT_NAME}" is reserved for the root')
        names.append(jname)
    n = len(names)
    parents = np.empty(n, dtype=np.int64)
    axes = np.empty((n, 3))
    lengths = np.empty(n)
    offsets = np.zeros((n, 3))
    rests = np.empty((n, 3, 3))
    limits = np.empty((n, 2))
    start_limits = np.empty((n, 2))
    radii = np.zeros(n)
    for i, entry in enumerate(entries):
        where = f'joint "{names[i]}"'
        unknown = set(entry) - _JOINT_KEYS
        if unknown:
            raise ValueError(f'{source}: {where}: unknown keys {sorted(unknown)}')
        missing = [k for k in ('parent', 'axis', 'length', 'limits') if k not in entry]
        if missing:
            raise ValueError(f'{source}: {where}: missing {", ".join(missing)}')
        parent = str(entry['parent'])
        if parent == ROOT_NAME:
            parents[i] = -1
        elif parent in names:
            parents[i] = names.index(parent)
        else:
            raise ValueError(f'{source}: {where}: unknown parent "{parent}"')
        axis = _vector3(source, where, entry['axis'], 'axis')
        norm = float(np.linalg.norm(axis))
        if not norm > _AXIS_MIN_NORM:
            raise ValueError(f'{source}: {where}: axis {list(entry["axis"])} is zero')
        axes[i] = axis / norm
        lengths[i] = _number(source, where, entry['length'], 'length')
        limits[i] = _limit_pair(source, where, entry, 'limits')
        start_limits[i] = (_limit_pair(source, where, entry, 'start_limits')
                           if 'start_limits' in entry else limits[i])
        if 'offset' in entry:
            offsets[i] = _vector3(source, where, entry['offset'], 'offset')
        rests[i] = rotation_from_vector(
            _vector3(source, where, entry.get('rest_rotation', [0, 0, 0]), 'rest_rotation'))
        if 'radius' in entry:
            radii[i] = _number(source, where, entry['radius'], 'radius')
    kp = data.get('keypoints', {}) or {}
    if not isinstance(kp, dict):
        raise ValueError(f'{source}: "keypoints" must be a mapping name -> {{joint, offset}}')
    kp_names, kp_frames, kp_offsets = [], [], []
    for kname, entry in kp.items():
        where = f'keypoint "{kname}"'
        if not isinstance(entry, dict) or 'joint' not in entry:
            raise ValueError(f'{source}: {where} must be a mapping with a "joint"')
        unknown = set(entry) - {'joint', 'offset'}
        if unknown:
            raise ValueError(f'{source}: {where}: unknown keys {sorted(unknown)}')
        jname = str(entry['joint'])
        if jname == ROOT_NAME:
            frame = -1
        elif jname in names:
            frame = names.index(jname)
        else:
            raise ValueError(f'{source}: {where}: unknown joint "{jname}"')
        kp_names.append(str(kname))
        kp_frames.append(frame)
        kp_offsets.append(_vector3(source, where, entry.get('offset', [0, 0, 0]), 'offset'))
    return SkeletonModel(
        name=str(data.get('name', Path(str(source)).stem)), height_m=height,
        joint_names=tuple(names), parents=parents, axes=axes, lengths=lengths, offsets=offsets,
        rest_rotations=rests, limits=limits, radii=radii, keypoint_names=tuple(kp_names),
        keypoint_frames=np.array(kp_frames, dtype=np.int64),
        keypoint_offsets=np.array(kp_offsets, dtype=float).reshape(-1, 3), source=str(source),
        start_limits=start_limits)


def load_model(path: os.PathLike | str | None = None) -> SkeletonModel:
    """Read a skeleton model file (YAML); ``None`` loads the default adult model.

    Raises
    ------
    ValueError
        Naming the file and the joint for a malformed model: unknown parent, parent cycle,
        ``theta- > theta+``, zero axis, missing keys, non-numeric values.
    """
    path = DEFAULT_MODEL_PATH if path is None else Path(path)
    return model_from_dict(read_yaml(path, 'skeleton model'), source=str(path))


def save_model(path: os.PathLike | str, model: SkeletonModel) -> None:
    """Write ``model`` as YAML (to a temporary name, then renamed)."""
    header = ('# occ_mocap skeleton model (metres, radians). Format: see\n'
              '# skeleton_ik/models/default_adult.yaml.\n')
    write_text_atomic(path, header + yaml.safe_dump(model.to_dict(), sort_keys=False,
                                                    default_flow_style=None))


def chain_model(axes, lengths, limits=None, name: str = 'chain') -> SkeletonModel:
    """A serial chain (each joint the child of the previous one), for tests and examples.

    Parameters
    ----------
    axes : array-like, shape (n, 3)
        Rotation axes, each in its parent's frame (normalised here).
    lengths : array-like, shape (n,)
        Bone lengths, m.
    limits : array-like, shape (n, 2), optional
        Joint limits, rad; default ``[-pi, pi]``.
    """
    axes = np.asarray(axes, dtype=float).reshape(-1, 3)
    n = axes.shape[0]
    norms = np.linalg.norm(axes, axis=1, keepdims=True)
    if np.any(norms <= _AXIS_MIN_NORM):
        raise ValueError(f'chain_model: axis of joint {int(np.argmin(norms))} is zero')
    if limits is None:
        limits = np.tile([-math.pi, math.pi], (n, 1))
    return SkeletonModel(
        name=name, height_m=1.0, joint_names=tuple(f'j{i + 1}' for i in range(n)),
        parents=np.arange(n) - 1, axes=axes / norms, lengths=lengths, offsets=np.zeros((n, 3)),
        rest_rotations=np.tile(np.eye(3), (n, 1, 1)), limits=limits, radii=np.zeros(n),
        source=f'<{name}>')
