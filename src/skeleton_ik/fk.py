"""Forward kinematics of a :class:`~skeleton_ik.model.SkeletonModel` (paper eqs. 11-13).

.. math::

    P_i = P_{i-1} + R_i t_i, \\qquad R_i = R_{i-1} r_i                   (11, 12)

    P_i = P_0 + R_0 r_1 (t_1 + r_2 (t_2 + \\dots + r_{i-1} (t_{i-1} + r_i t_i)))   (13)

with ``t_i = [l_i, 0, 0]`` (the bone runs along the first local axis) and, in this project's
model, a fixed pivot offset and rest rotation per joint (see :mod:`skeleton_ik.model`).

Frames: row 0 of every array is the root, row ``j + 1`` is joint ``j``
(:attr:`SkeletonModel.frame_names`). Each frame's transform is computed once from its parent's
stored transform (the paper's cached intermediate calculations).

Rotation matrices, not quaternions: ``occ-mocap bench-ik`` times both kernels of
:mod:`skeleton_ik._kernels`; the matrix kernel is the one used (see :mod:`skeleton_ik.ccd`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from skeleton_ik import _kernels
from skeleton_ik.model import SkeletonModel, check_rotation_matrix
from skeleton_ik.pose import Pose
from skeleton_ik.rotations import quaternion_from_matrix


@dataclass(frozen=True)
class KernelArrays:
    """The model's arrays in the contiguous layout the numba kernels take."""

    parents: np.ndarray
    order: np.ndarray
    axes: np.ndarray
    lengths: np.ndarray
    offsets: np.ndarray
    rests: np.ndarray
    rest_quats: np.ndarray
    has_rest: np.ndarray
    limits: np.ndarray
    depth: np.ndarray


def _matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix, w >= 0."""
    return np.array(quaternion_from_matrix(R))


def kernel_arrays(model: SkeletonModel) -> KernelArrays:
    """Contiguous float64/int64 copies of the model arrays (cached per model object)."""
    return _kernel_arrays_cached(model)


@lru_cache(maxsize=64)
def _kernel_arrays_cached(model: SkeletonModel) -> KernelArrays:
    rests = np.ascontiguousarray(model.rest_rotations, dtype=np.float64)
    has_rest = np.array([not np.array_equal(r, np.eye(3)) for r in rests], dtype=np.bool_)
    rest_quats = np.array([_matrix_to_quaternion(r) for r in rests]).reshape(-1, 4)
    return KernelArrays(
        parents=np.ascontiguousarray(model.parents, dtype=np.int64),
        order=np.ascontiguousarray(model.order, dtype=np.int64),
        axes=np.ascontiguousarray(model.axes, dtype=np.float64),
        lengths=np.ascontiguousarray(model.lengths, dtype=np.float64),
        offsets=np.ascontiguousarray(model.offsets, dtype=np.float64),
        rests=rests, rest_quats=np.ascontiguousarray(rest_quats), has_rest=has_rest,
        limits=np.ascontiguousarray(model.limits, dtype=np.float64),
        depth=np.ascontiguousarray(model.depth, dtype=np.int64))


@dataclass(frozen=True)
class BoneSegments:
    """The non-zero-length bones of a posed skeleton.

    Attributes
    ----------
    joint_indices : ndarray of int, shape (m,)
        The joint each bone belongs to.
    names : tuple of str
        Joint names of the bones.
    start, end : ndarray, shape (m, 3)
        Pivot and end point of each bone in the world, m.
    rotations : ndarray, shape (m, 3, 3)
        Global rotation of each bone's joint; the first column is the unit bone direction
        ``(end - start) / length``, so a point at ``offset`` along the bone is
        ``start + rotations @ [offset, 0, 0]`` (paper eq. 17).
    lengths, radii : ndarray, shape (m,)
        Bone lengths and the model's radius hints, m.
    """

    joint_indices: np.ndarray
    names: tuple
    start: np.ndarray
    end: np.ndarray
    rotations: np.ndarray
    lengths: np.ndarray
    radii: np.ndarray


@dataclass(frozen=True)
class FKResult:
    """Forward kinematics of one pose.

    Attributes
    ----------
    model : SkeletonModel
    joint_positions : ndarray, shape (n + 1, 3)
        Global position of the root (row 0) and of each joint's end point ``P_i`` (row ``j + 1``,
        eq. 11), m. For a zero-length joint the end point is its pivot.
    joint_rotations : ndarray, shape (n + 1, 3, 3)
        Global rotation ``R_i`` of the root and of each joint frame (eq. 12), orthonormal.
    pivot_positions : ndarray, shape (n + 1, 3)
        Point each joint rotates about (``P_parent + R_parent @ offset``), m; row 0 is the root.
    """

    model: SkeletonModel
    joint_positions: np.ndarray
    joint_rotations: np.ndarray
    pivot_positions: np.ndarray

    def frame_index(self, name) -> int:
        """Row of ``name`` ('root' or a joint name) in the arrays."""
        return 0 if name == 'root' else self.model.joint_index(name) + 1

    def position(self, name) -> np.ndarray:
        """End point of joint ``name`` (or the root position), shape (3,), m."""
        return self.joint_positions[self.frame_index(name)]

    def rotation(self, name) -> np.ndarray:
        """Global rotation of joint ``name`` (or the root), shape (3, 3)."""
        return self.joint_rotations[self.frame_index(name)]

    def bone_segments(self) -> BoneSegments:
        """Start, end, rotation, length and radius hint of every non-zero-length bone."""
        model = self.model
        idx = np.flatnonzero(model.lengths > 0.0)
        return BoneSegments(
            joint_indices=idx, names=tuple(model.joint_names[i] for i in idx),
            start=self.pivot_positions[idx + 1].copy(), end=self.joint_positions[idx + 1].copy(),
            rotations=self.joint_rotations[idx + 1].copy(), lengths=model.lengths[idx].copy(),
            radii=model.radii[idx].copy())

    def keypoint_positions(self, names=None) -> np.ndarray:
        """Positions of the model's keypoints (all, in file order, or those named), (k, 3), m."""
        model = self.model
        idx = (np.arange(len(model.keypoint_names)) if names is None
               else np.array([model.keypoint_index(n) for n in names], dtype=np.int64))
        return _keypoints(model, self.joint_positions, self.joint_rotations, idx)

    def keypoints(self) -> np.ndarray:
        """The 15 keypoints in the order of ``occ_msgs_py.topics.KEYPOINT_NAMES``, (15, 3), m."""
        idx = self.model.standard_keypoint_indices()
        return _keypoints(self.model, self.joint_positions, self.joint_rotations, idx)


def _keypoints(model, positions, rotations, idx) -> np.ndarray:
    frames = model.keypoint_frames[idx] + 1
    offsets = model.keypoint_offsets[idx]
    return positions[..., frames, :] + np.einsum('...kij,kj->...ki', rotations[..., frames, :, :],
                                                 offsets)


def _check_pose(model: SkeletonModel, pose: Pose) -> None:
    if pose.joint_names is not None and pose.joint_names != model.joint_names:
        raise ValueError(f'pose joints do not match model "{model.name}" '
                         f'(a pose of another model?)')
    model.check_angles(pose.angles, 'pose angles')


def forward_kinematics(model: SkeletonModel, pose: Pose) -> FKResult:
    """Global positions and rotations of every frame for one pose (eqs. 11-13).

    Parameters
    ----------
    model : SkeletonModel
    pose : Pose
        Angles are used as given (limits are not enforced here).

    Returns
    -------
    FKResult
    """
    _check_pose(model, pose)
    k = kernel_arrays(model)
    n = model.num_joints
    pos = np.empty((n + 1, 3))
    rot = np.empty((n + 1, 3, 3))
    piv = np.empty((n + 1, 3))
    _kernels.fk_matrix(k.parents, k.order, k.axes, k.lengths, k.offsets, k.rests, k.has_rest,
                       np.ascontiguousarray(pose.root_translation),
                       np.ascontiguousarray(pose.root_rotation),
                       np.ascontiguousarray(pose.angles), pos, rot, piv)
    return FKResult(model=model, joint_positions=pos, joint_rotations=rot, pivot_positions=piv)


def forward_kinematics_quaternion(model: SkeletonModel, pose: Pose):
    """The quaternion kernel: ``(joint_positions (n+1, 3), quaternions (n+1, 4) w,x,y,z)``.

    Same frames as :func:`forward_kinematics`; kept to measure the representations against each
    other and as a cross-check in the tests.
    """
    _check_pose(model, pose)
    k = kernel_arrays(model)
    n = model.num_joints
    pos = np.empty((n + 1, 3))
    quat = np.empty((n + 1, 4))
    piv = np.empty((n + 1, 3))
    _kernels.fk_quaternion(k.parents, k.order, k.axes, k.lengths, k.offsets, k.rest_quats,
                           k.has_rest, np.ascontiguousarray(pose.root_translation),
                           _matrix_to_quaternion(pose.root_rotation),
                           np.ascontiguousarray(pose.angles), pos, quat, piv)
    return pos, quat


@dataclass(frozen=True)
class BatchFKResult:
    """Forward kinematics of ``B`` poses.

    Attributes
    ----------
    joint_positions : ndarray, shape (B, n + 1, 3)
    joint_rotations : ndarray, shape (B, n + 1, 3, 3)
    pivot_positions : ndarray, shape (B, n + 1, 3)
    """

    model: SkeletonModel
    joint_positions: np.ndarray
    joint_rotations: np.ndarray
    pivot_positions: np.ndarray

    def keypoints(self) -> np.ndarray:
        """The 15 standard keypoints of each pose, shape (B, 15, 3), m."""
        idx = self.model.standard_keypoint_indices()
        return _keypoints(self.model, self.joint_positions, self.joint_rotations, idx)

    def keypoint_positions(self, names=None) -> np.ndarray:
        model = self.model
        idx = (np.arange(len(model.keypoint_names)) if names is None
               else np.array([model.keypoint_index(n) for n in names], dtype=np.int64))
        return _keypoints(model, self.joint_positions, self.joint_rotations, idx)


def forward_kinematics_batch(model: SkeletonModel, angles, root_translations=None,
                             root_rotations=None) -> BatchFKResult:
    """Forward kinematics of many poses at once (eqs. 11-13), one compiled loop over the batch.

    Each pose's frames equal those of :func:`forward_kinematics` for that pose bit for bit (the
    same kernel), without building a :class:`Pose` per pose; the angles are used as given
    (limits are not enforced here). Seven poses cost about as much as seven single-pose kernel
    calls (tens of microseconds; a numpy vectorisation over the batch took 20 times longer).

    Parameters
    ----------
    model : SkeletonModel
    angles : array-like, shape (B, n)
        Joint angles, rad.
    root_translations : array-like, shape (B, 3) or (3,), optional
        Root positions, m; default the origin.
    root_rotations : array-like, shape (B, 3, 3) or (3, 3), optional
        Root rotations; default the identity.

    Returns
    -------
    BatchFKResult
    """
    n = model.num_joints
    angles = np.asarray(angles, dtype=float)
    if angles.ndim != 2 or angles.shape[1] != n:
        raise ValueError(f'angles must have shape (B, {n}), got {angles.shape}')
    if not np.all(np.isfinite(angles)):
        raise ValueError('angles has non-finite values')
    B = angles.shape[0]
    t0 = np.zeros(3) if root_translations is None else np.asarray(root_translations, float)
    t0 = np.broadcast_to(t0, (B, 3)) if t0.shape in ((3,), (B, 3)) else None
    if t0 is None:
        raise ValueError(f'root_translations must have shape (3,) or ({B}, 3)')
    R0 = np.eye(3) if root_rotations is None else np.asarray(root_rotations, float)
    if R0.shape == (3, 3):
        check_rotation_matrix(R0, 'root_rotations')
        R0 = np.broadcast_to(R0, (B, 3, 3))
    elif R0.shape == (B, 3, 3):
        err = np.max(np.abs(R0 @ np.swapaxes(R0, -1, -2) - np.eye(3)), initial=0.0)
        if err > 1e-6:
            raise ValueError(f'root_rotations are not rotation matrices (|R R^T - I| = {err:.2e})')
    else:
        raise ValueError(f'root_rotations must have shape (3, 3) or ({B}, 3, 3)')
    k = kernel_arrays(model)
    pos = np.empty((B, n + 1, 3))
    rot = np.empty((B, n + 1, 3, 3))
    piv = np.empty((B, n + 1, 3))
    _kernels.fk_matrix_batch(k.parents, k.order, k.axes, k.lengths, k.offsets, k.rests,
                             k.has_rest, np.ascontiguousarray(t0), np.ascontiguousarray(R0),
                             np.ascontiguousarray(angles), pos, rot, piv)
    return BatchFKResult(model=model, joint_positions=pos, joint_rotations=rot,
                         pivot_positions=piv)
