"""The appearance model: one 3D Gaussian blob per rigid body part, attached to a bone.

Section III-B of de Bem et al. (the paper in ../shared/seed/). A blob is a Gaussian with mean
``mu`` (eq. 9) and covariance ``Sigma`` (eq. 10). Each blob is attached to the bone of one joint of
the skeleton at a fixed point of the bone's frame and keeps fixed axis lengths in that frame.
Realigning the blobs with the posed skeleton (step iv) is

.. math::

    \\mu' = P + R \\, a                                                         (17)

    \\Sigma' = R \\, \\operatorname{diag}(\\sigma_x^2, \\sigma_y^2, \\sigma_z^2) \\, R^T      (18)

with ``P`` the pivot (base) of the bone, ``R`` the bone frame's global rotation (its first column is
the bone direction) and ``a`` the attachment point in the bone frame. The paper's ``a`` is
``(alpha, 0, 0)``, a point on the bone; the layout here allows a point off the bone too (hands
and feet hang off the end of the forearm and shank). Eq. 18 as printed omits the final ``R^T``;
a covariance rotated into the world needs it.

Blob roles
----------
``'bone'`` blobs pull their bone toward them (Algorithm 2 goals, :mod:`blob_tracker.goals`).
``'absorber'`` blobs (hands, feet: parts the 21-joint skeleton has no bone for) only take their
voxels away from the forearm and shank blobs, whose axes would otherwise bend toward them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from skeleton_ik.model import SkeletonModel

BLOB_ROLES = ('bone', 'absorber')


@dataclass(frozen=True, eq=False)
class Blob:
    """One Gaussian blob in the world, as the tracker reports it (for ellipsoid markers).

    Attributes
    ----------
    name : str
        Body part (``'l_forearm'``, ...).
    mean : ndarray, shape (3,)
        Mean in the world frame, m (eq. 9).
    cov : ndarray, shape (3, 3)
        Covariance in the world frame, m^2 (eq. 10), symmetric positive definite.
    weight : float
        Share of the frame's occupancy weight the blob explains, in [0, 1].
    """

    name: str
    mean: np.ndarray
    cov: np.ndarray
    weight: float


@dataclass(frozen=True, eq=False)
class BlobLayout:
    """Where the blobs hang on the skeleton and how big they are.

    Attributes
    ----------
    names : tuple of str
        One name per blob.
    joints : ndarray of int, shape (K,)
        Index of the joint whose bone frame carries each blob.
    attach : ndarray, shape (K, 3)
        Attachment point in that bone frame, from the bone's pivot, m (eq. 17's ``(alpha, 0, 0)``
        generalised to a point off the bone).
    sigmas : ndarray, shape (K, 3)
        Standard deviations along the bone frame's axes, m (eq. 18); x is along the bone.
    roles : tuple of str
        ``'bone'`` or ``'absorber'`` per blob (see the module docstring).
    """

    names: tuple
    joints: np.ndarray
    attach: np.ndarray
    sigmas: np.ndarray
    roles: tuple

    def __post_init__(self):
        k = len(self.names)
        joints = np.asarray(self.joints, dtype=np.int64)
        attach = np.asarray(self.attach, dtype=float)
        sigmas = np.asarray(self.sigmas, dtype=float)
        if joints.shape != (k,) or attach.shape != (k, 3) or sigmas.shape != (k, 3):
            raise ValueError(f'BlobLayout: {k} names need joints ({k},), attach ({k}, 3) and '
                             f'sigmas ({k}, 3); got {joints.shape}, {attach.shape}, '
                             f'{sigmas.shape}')
        if len(self.roles) != k:
            raise ValueError(f'BlobLayout: {k} names but {len(self.roles)} roles')
        for name, role, s in zip(self.names, self.roles, sigmas, strict=True):
            if role not in BLOB_ROLES:
                raise ValueError(f'blob "{name}": role must be one of {BLOB_ROLES}, got {role!r}')
            if not np.all(np.isfinite(s)) or np.any(s <= 0.0):
                raise ValueError(f'blob "{name}": sigmas must be positive, got {s.tolist()}')
        if len(set(self.names)) != k:
            raise ValueError('BlobLayout: blob names are not unique')
        for attr, value in (('joints', joints), ('attach', attach), ('sigmas', sigmas)):
            value = np.array(value, copy=True)
            value.setflags(write=False)
            object.__setattr__(self, attr, value)
        object.__setattr__(self, 'names', tuple(str(n) for n in self.names))
        object.__setattr__(self, 'roles', tuple(str(r) for r in self.roles))

    @property
    def num_blobs(self) -> int:
        return len(self.names)

    @property
    def is_bone(self) -> np.ndarray:
        """Mask of the ``'bone'`` blobs, shape (K,)."""
        return np.array([r == 'bone' for r in self.roles])

    def replace(self, **changes) -> BlobLayout:
        fields = dict(names=self.names, joints=self.joints, attach=self.attach,
                      sigmas=self.sigmas, roles=self.roles)
        fields.update(changes)
        return BlobLayout(**fields)

    def to_dict(self, model: SkeletonModel) -> dict:
        """Plain data (the blob file format of :meth:`.tracker.Tracker.save_initial`)."""
        return {'blobs': [
            {'name': n, 'joint': model.joint_names[int(j)], 'role': r,
             'attach': [float(v) for v in a], 'sigmas': [float(v) for v in s]}
            for n, j, r, a, s in zip(self.names, self.joints, self.roles, self.attach,
                                     self.sigmas, strict=True)]}

    @classmethod
    def from_dict(cls, data, model: SkeletonModel, source: str = '<dict>') -> BlobLayout:
        if not isinstance(data, dict) or not isinstance(data.get('blobs'), list):
            raise ValueError(f'{source}: expected a mapping with a list under "blobs"')
        names, joints, attach, sigmas, roles = [], [], [], [], []
        for i, entry in enumerate(data['blobs']):
            if not isinstance(entry, dict):
                raise ValueError(f'{source}: blob #{i} must be a mapping')
            missing = [k for k in ('name', 'joint', 'attach', 'sigmas') if k not in entry]
            if missing:
                raise ValueError(f'{source}: blob #{i}: missing {", ".join(missing)}')
            name = str(entry['name'])
            try:
                joints.append(model.joint_index(str(entry['joint'])))
            except ValueError as exc:
                raise ValueError(f'{source}: blob "{name}": {exc}') from None
            for key, out in (('attach', attach), ('sigmas', sigmas)):
                try:
                    v = np.asarray(entry[key], dtype=float)
                except (TypeError, ValueError):
                    v = np.zeros(0)
                if v.shape != (3,) or not np.all(np.isfinite(v)):
                    raise ValueError(f'{source}: blob "{name}": {key} must be 3 finite numbers, '
                                     f'got {entry[key]!r}')
                out.append(v)
            names.append(name)
            roles.append(str(entry.get('role', 'bone')))
        try:
            return cls(names=tuple(names), joints=np.array(joints, dtype=np.int64),
                       attach=np.array(attach).reshape(-1, 3),
                       sigmas=np.array(sigmas).reshape(-1, 3), roles=tuple(roles))
        except ValueError as exc:
            raise ValueError(f'{source}: {exc}') from None


#: Bone joint of each blob of the default layout, its name, and the cross-section shape:
#: (blob name, joint, lateral/sagittal ratio of the cross-section axes y : z).
_BONE_BLOBS = (
    ('pelvis', 'spine_1', (1.25, 0.85)),
    ('abdomen', 'spine_2', (1.15, 0.80)),
    ('chest', 'spine_3', (1.15, 0.75)),
    ('neck', 'neck_flexion', (1.0, 1.0)),
    ('head', 'neck_lateral', (0.80, 0.95)),
    ('l_upper_arm', 'l_shoulder_rotation', (1.0, 1.0)),
    ('l_forearm', 'l_elbow_flexion', (1.0, 1.0)),
    ('r_upper_arm', 'r_shoulder_rotation', (1.0, 1.0)),
    ('r_forearm', 'r_elbow_flexion', (1.0, 1.0)),
    ('l_thigh', 'l_hip_rotation', (1.0, 1.0)),
    ('l_shank', 'l_knee_flexion', (1.0, 1.0)),
    ('r_thigh', 'r_hip_rotation', (1.0, 1.0)),
    ('r_shank', 'r_knee_flexion', (1.0, 1.0)),
)


def default_layout(model: SkeletonModel, with_absorbers: bool = True) -> BlobLayout:
    """The default blobs of a 21-joint model (``skeleton_ik`` default adult or a scaled copy).

    One blob per bone with a length, centred on it (``alpha = l / 2``), with the standard
    deviation of a uniform rod along the bone (``l / sqrt(12)``) and of a uniform disc of the
    model's radius hint across it (``r / 2``). With ``with_absorbers``, hands and feet get
    absorber blobs just past the end of the forearms and shanks (the feet forward, along the
    shank frame's z axis).

    Raises
    ------
    ValueError
        The model lacks a joint of the layout (name it).
    """
    scale = model.height_m / 1.75
    names, joints, attach, sigmas, roles = [], [], [], [], []
    for name, jname, (ry, rz) in _BONE_BLOBS:
        j = model.joint_index(jname)
        length = float(model.lengths[j])
        radius = float(model.radii[j]) if model.radii[j] > 0 else 0.05 * scale
        names.append(name)
        joints.append(j)
        attach.append([0.5 * length, 0.0, 0.0])
        sigmas.append([max(length / math.sqrt(12.0), 0.4 * radius), 0.5 * radius * ry,
                       0.5 * radius * rz])
        roles.append('bone')
    if with_absorbers:
        for side in 'lr':
            j = model.joint_index(f'{side}_elbow_flexion')
            length = float(model.lengths[j])
            names.append(f'{side}_hand')
            joints.append(j)
            attach.append([length + 0.08 * scale, 0.0, 0.0])
            sigmas.append([0.045 * scale, 0.02 * scale, 0.03 * scale])
            roles.append('absorber')
            j = model.joint_index(f'{side}_knee_flexion')
            length = float(model.lengths[j])
            names.append(f'{side}_foot')
            joints.append(j)
            attach.append([length + 0.03 * scale, 0.0, 0.07 * scale])
            sigmas.append([0.03 * scale, 0.03 * scale, 0.06 * scale])
            roles.append('absorber')
    return BlobLayout(names=tuple(names), joints=np.array(joints, dtype=np.int64),
                      attach=np.array(attach), sigmas=np.array(sigmas), roles=tuple(roles))


def realign(layout: BlobLayout, pivots, rotations) -> tuple[np.ndarray, np.ndarray]:
    """Blob means and covariances for a posed skeleton (step iv, eqs. 17 and 18).

    Parameters
    ----------
    layout : BlobLayout
    pivots : ndarray, shape (n + 1, 3)
        Pivot of every frame (row 0 the root, row ``j + 1`` joint ``j``), world, m
        (``FKResult.pivot_positions``).
    rotations : ndarray, shape (n + 1, 3, 3)
        Global rotation of every frame (``FKResult.joint_rotations``).

    Returns
    -------
    means : ndarray, shape (K, 3)
        ``P + R a`` (eq. 17), m.
    covs : ndarray, shape (K, 3, 3)
        ``R diag(sigma^2) R^T`` (eq. 18 with its missing transpose), m^2.
    """
    k_count = layout.num_blobs
    means = np.empty((k_count, 3))
    covs = np.empty((k_count, 3, 3))
    _realign(np.ascontiguousarray(rotations, dtype=np.float64),
             np.ascontiguousarray(pivots, dtype=np.float64), layout.joints,
             np.ascontiguousarray(layout.attach, dtype=np.float64),
             np.ascontiguousarray(layout.sigmas, dtype=np.float64), means, covs)
    return means, covs


@numba.njit(cache=True)
def _realign(rot, piv, joints, attach, sigmas, means, covs):
    """:func:`realign` (eqs. 17, 18), blob by blob."""
    for k in range(joints.shape[0]):
        f = joints[k] + 1
        R = rot[f]
        s0 = sigmas[k, 0] * sigmas[k, 0]
        s1 = sigmas[k, 1] * sigmas[k, 1]
        s2 = sigmas[k, 2] * sigmas[k, 2]
        for a in range(3):
            means[k, a] = piv[f, a] + (R[a, 0] * attach[k, 0] + R[a, 1] * attach[k, 1]
                                       + R[a, 2] * attach[k, 2])
        for a in range(3):
            for c in range(3):
                covs[k, a, c] = R[a, 0] * s0 * R[c, 0] + R[a, 1] * s1 * R[c, 1] \
                    + R[a, 2] * s2 * R[c, 2]


def sigmas_in_bone_frames(covs, rotations_of_blobs) -> np.ndarray:
    """Standard deviations of world covariances along their bone frames' axes, (K, 3), m.

    The inverse of eq. 18 for the diagonal: ``sqrt(diag(R^T Sigma R))``.
    """
    R = np.asarray(rotations_of_blobs)
    local = np.einsum('kji,kjl,klm->kim', R, np.asarray(covs), R)
    return np.sqrt(np.maximum(np.einsum('kii->ki', local), 0.0))


def check_points(points, weights) -> tuple[np.ndarray, np.ndarray]:
    """Coerce voxel centres (N, 3) and occupancy weights (N,) or raise ValueError naming them.

    Non-finite points are a programming error (the grid gives finite centres); weights must lie
    in [0, 1].
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        if p.size == 0:
            return np.zeros((0, 3)), np.zeros(0)
        raise ValueError(f'points must have shape (N, 3), got {p.shape}')
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (p.shape[0],):
        raise ValueError(f'weights must have shape ({p.shape[0]},) like points, got {w.shape}')
    if not np.all(np.isfinite(p)):
        raise ValueError('points contain NaN or infinity')
    if w.size and not (np.all(np.isfinite(w)) and w.min() >= 0.0 and w.max() <= 1.0):
        raise ValueError('weights must be occupancy probabilities in [0, 1]')
    return np.ascontiguousarray(p), np.ascontiguousarray(w)


def squared_distances_to_segment(points, a, b) -> np.ndarray:
    """Squared distance of each of ``points`` (N, 3) to the segment ``a``-``b`` (each (3,)),
    m^2 (a segment of no length is its point)."""
    ab = b - a
    t = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.sum((points - (a + t[:, None] * ab)) ** 2, axis=1)


def in_box(points, lo, hi) -> np.ndarray:
    """Which of ``points`` (N, 3) lie in the box ``[lo, hi]`` (each (3,)), bounds included."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    keep = np.empty(points.shape[0], dtype=np.bool_)
    _in_box(points, np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64), keep)
    return keep


@numba.njit(cache=True)
def _in_box(points, lo, hi, keep):
    for i in range(points.shape[0]):
        keep[i] = (lo[0] <= points[i, 0] <= hi[0] and lo[1] <= points[i, 1] <= hi[1]
                   and lo[2] <= points[i, 2] <= hi[2])
