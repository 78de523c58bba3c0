"""A pose of the skeleton (6-DOF root + one angle per joint) and its file format.

The root rotation is kept as a 3x3 rotation matrix (``root_frame -> world``): forward kinematics
and the solver use it directly, with no conversion per call and no angle wrap-around. The pose
file stores it as a rotation vector (axis times angle, rad), which a person can edit without
breaking orthonormality. Saving and reloading a pose is the paper's "the defined pose is saved
and can be reused" initialisation (section III-C, step i).

File format (YAML, metres, radians)::

    model: default_adult
    root_translation: [x, y, z]
    root_rotation_vector: [rx, ry, rz]
    joint_angles:
      spine_1: 0.0
      ...
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from occ_msgs_py.fileio import read_yaml, write_text_atomic
from skeleton_ik.model import SkeletonModel, check_rotation_matrix, rotation_from_vector


def rotation_to_vector(R) -> np.ndarray:
    """Rotation vector (axis times angle, rad), shape (3,), of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()


@dataclass(frozen=True, eq=False)
class Pose:
    """Root placement and joint angles of a skeleton.

    Attributes
    ----------
    root_translation : ndarray, shape (3,)
        Position of the root (pelvis) in the world frame, m.
    root_rotation : ndarray, shape (3, 3)
        Rotation of the root frame into the world frame (``root2world``), a rotation matrix.
    angles : ndarray, shape (n,)
        Joint angles in the model's joint order, rad (``n = 21`` for the default model).
    joint_names : tuple of str or None
        The joint names the angles belong to; set by :func:`load_pose` and
        :meth:`SkeletonModel`-aware helpers, used by :func:`save_pose`.
    """

    root_translation: np.ndarray
    root_rotation: np.ndarray
    angles: np.ndarray
    joint_names: tuple | None = field(default=None)

    def __post_init__(self):
        t = np.asarray(self.root_translation, dtype=float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f'root_translation must be 3 finite numbers, got {t.shape}')
        R = np.asarray(self.root_rotation, dtype=float)
        if R.shape == (3,):
            R = rotation_from_vector(R)
        R = check_rotation_matrix(R, 'root_rotation')
        a = np.asarray(self.angles, dtype=float)
        if a.ndim != 1 or not np.all(np.isfinite(a)):
            raise ValueError(f'angles must be a finite 1-D array, got shape {a.shape}')
        names = self.joint_names
        if names is not None:
            names = tuple(str(s) for s in names)
            if len(names) != a.shape[0]:
                raise ValueError(f'{len(names)} joint names for {a.shape[0]} angles')
        for attr, value in (('root_translation', t), ('root_rotation', R), ('angles', a)):
            value = np.array(value, copy=True)
            value.setflags(write=False)
            object.__setattr__(self, attr, value)
        object.__setattr__(self, 'joint_names', names)

    @classmethod
    def _trusted(cls, root_translation, root_rotation, angles, joint_names) -> Pose:
        """Build without the checks, for arrays the solver has just produced (float64, right
        shapes, orthonormal). Not for user input."""
        pose = object.__new__(cls)
        for attr, value in (('root_translation', root_translation),
                            ('root_rotation', root_rotation), ('angles', angles)):
            value = np.array(value, dtype=float, copy=True)
            value.setflags(write=False)
            object.__setattr__(pose, attr, value)
        object.__setattr__(pose, 'joint_names', joint_names)
        return pose

    @classmethod
    def for_model(cls, model: SkeletonModel, angles=None, root_translation=(0.0, 0.0, 0.0),
                  root_rotation=None) -> Pose:
        """A pose of ``model``; angles default to zero (clamped into the limits)."""
        angles = model.zero_angles() if angles is None else model.check_angles(angles)
        return cls(root_translation=root_translation,
                   root_rotation=np.eye(3) if root_rotation is None else root_rotation,
                   angles=angles, joint_names=model.joint_names)

    def replace(self, **changes) -> Pose:
        fields = dict(root_translation=self.root_translation, root_rotation=self.root_rotation,
                      angles=self.angles, joint_names=self.joint_names)
        fields.update(changes)
        return Pose(**fields)


def pose_to_dict(pose: Pose, model: SkeletonModel | None = None) -> dict:
    names = _names_for(pose, model)
    return {
        'model': model.name if model is not None else None,
        'root_translation': [float(v) for v in pose.root_translation],
        'root_rotation_vector': [float(v) for v in rotation_to_vector(pose.root_rotation)],
        'joint_angles': {n: float(a) for n, a in zip(names, pose.angles, strict=True)},
    }


def _names_for(pose: Pose, model: SkeletonModel | None) -> tuple:
    if model is not None:
        model.check_angles(pose.angles, 'pose angles')
        if pose.joint_names is not None and pose.joint_names != model.joint_names:
            raise ValueError(f'pose joints {pose.joint_names} do not match model '
                             f'"{model.name}"')
        return model.joint_names
    if pose.joint_names is None:
        raise ValueError('save_pose needs joint names: build the pose with Pose.for_model, '
                         'give joint_names, or pass the model')
    return pose.joint_names


def save_pose(path: os.PathLike | str, pose: Pose, model: SkeletonModel | None = None) -> None:
    """Write ``pose`` as YAML with its joint names (temporary name, then renamed).

    The names come from ``model`` when given (which also checks the angle count), else from
    ``pose.joint_names``.
    """
    path = Path(path)
    data = pose_to_dict(pose, model)
    if data['model'] is None:
        del data['model']
    header = ('# occ_mocap skeleton pose: root translation (m), root rotation vector (rad,\n'
              '# root frame to world), joint angles (rad).\n')
    write_text_atomic(path, header + yaml.safe_dump(data, sort_keys=False,
                                                    default_flow_style=None))


def pose_from_dict(data, model: SkeletonModel | None = None, source: str = '<dict>') -> Pose:
    if not isinstance(data, dict):
        raise ValueError(f'{source}: expected a mapping at the top level')
    for key in ('root_translation', 'root_rotation_vector', 'joint_angles'):
        if key not in data:
            raise ValueError(f'{source}: missing "{key}"')
    angles_in = data['joint_angles']
    if not isinstance(angles_in, dict) or not angles_in:
        raise ValueError(f'{source}: "joint_angles" must be a mapping joint name -> angle (rad)')
    try:
        t = np.asarray(data['root_translation'], dtype=float)
        rv = np.asarray(data['root_rotation_vector'], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{source}: root_translation and root_rotation_vector must be numbers'
                         ) from None
    if t.shape != (3,) or rv.shape != (3,):
        raise ValueError(f'{source}: root_translation and root_rotation_vector need 3 numbers')
    values = {}
    for jname, value in angles_in.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise ValueError(f'{source}: joint "{jname}": angle must be a finite number, '
                             f'got {value!r}')
        values[str(jname)] = float(value)
    if model is None:
        names = tuple(values)
    else:
        names = model.joint_names
        missing = [n for n in names if n not in values]
        extra = [n for n in values if n not in names]
        if missing or extra:
            raise ValueError(f'{source}: pose joints do not match model "{model.name}": '
                             f'missing {missing}, unknown {extra} (a pose of another model?)')
    angles = np.array([values[n] for n in names])
    if model is not None:
        model.check_within_limits(angles, name=source)
    try:
        return Pose(root_translation=t, root_rotation=rotation_from_vector(rv), angles=angles,
                    joint_names=names)
    except ValueError as exc:
        raise ValueError(f'{source}: {exc}') from None


def load_pose(path: os.PathLike | str, model: SkeletonModel | None = None) -> Pose:
    """Read a pose file; with ``model``, check it holds exactly that model's joints.

    Angles are matched by joint name, so the file's order does not matter. ``ValueError``
    names the file and the missing/unknown joints or the joint outside its limits.
    """
    return pose_from_dict(read_yaml(path, 'pose'), model=model, source=str(path))
