"""A temporal model for the published pose: constant-velocity (alpha-beta) filters.

Not in the paper, which fits every frame on its own. The tracker's fit of a frame is a noisy
measurement ``z_t``; a filter keeps an estimate ``x_t`` and a per-frame velocity ``v_t`` and,
each frame::

    x_pred = x_{t-1} + v_{t-1}                   (predict: constant velocity)
    r      = z_t - x_pred                        (innovation)
    x_t    = x_pred + alpha r                    (the published estimate)
    v_t    = v_{t-1} + beta r                    (per frame)

the steady state of a Kalman filter with a constant-velocity model (Kalata 1984): for a
measurement that moves at constant velocity it has no lag, and ``alpha`` in (0, 1] trades noise
for responsiveness (1: the measurement itself). Causal: each output uses only the frames up to
it. Two filters, by what ``x`` is (``filter_space``):

- :class:`KeypointFilter` (``'keypoints'``, the default): ``x`` is the model's keypoints in the
  world, and the published pose is the frame's fit moved onto the filtered keypoints by a few
  sweeps of CCD (the root included). The fit's noise is partly in joints that make up for each
  other (the root's pitch and the lumbar flexion, the root's yaw and the spine's twist: the
  keypoints hardly move while the angles do), and a filter of each angle on its own breaks
  that: filtering the root's rotation alone made the keypoints' jitter worse than no filter
  (``docs/tracker_parameters.md``). The keypoints are what the voxels fix.
- :class:`PoseFilter` (``'joints'``, the previous version): ``x`` is the pose vector (root
  translation m, root rotation as a rotation vector in the world, joint angles rad); the
  rotation is filtered in the tangent space of the predicted rotation, so a subject turning
  around is no special case, and the joint angles are clamped to the model's limits.

:meth:`PoseFilter.predict` is that filter's own constant-velocity prediction of the next pose.
The tracker does not start its fits from either filter: the next frame starts from the fit
through :mod:`blob_tracker.motion` (``motion_model``), and the filter only shapes what is
published (feeding the filter back into the fits measured worse: ``docs/tracker_parameters.md``).
"""

from __future__ import annotations

import numpy as np

from skeleton_ik.ccd import CCDSolver
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose
from skeleton_ik.rotations import matrix_from_rotvec, rotvec_from_matrix

#: The spaces a published pose can be filtered in (``TrackerParams.filter_space``).
FILTER_SPACES = ('keypoints', 'joints')
#: The CCD solve that moves a fit onto its filtered keypoints (:class:`KeypointFilter`): most
#: sweeps, the attenuation of eq. 15 (1: each joint's whole step; the goals are millimetres
#: away), the exponent of the goal distances' power mean it minimises, and its tolerance, m.
#: On the seventeen tuning sequences 20 sweeps at eta 1 and 60 at eta 0.5 measured the same.
PROJECTION_SWEEPS = 20
PROJECTION_ETA = 1.0
PROJECTION_POWER = 2.0
PROJECTION_TOL_M = 1e-4


def _check_gains(alpha, beta) -> tuple[float, float]:
    if not 0.0 < float(alpha) <= 1.0:
        raise ValueError(f'filter alpha must be in (0, 1], got {alpha}')
    if not 0.0 <= float(beta) <= 1.0:
        raise ValueError(f'filter beta must be in [0, 1], got {beta}')
    return float(alpha), float(beta)


def make_filter(space: str, model: SkeletonModel, alpha: float, beta: float):
    """The pose filter of ``space`` (:data:`FILTER_SPACES`); ValueError names a bad one."""
    if space == 'keypoints':
        return KeypointFilter(model, alpha, beta)
    if space == 'joints':
        return PoseFilter(model, alpha, beta)
    raise ValueError(f'filter space must be one of {FILTER_SPACES}, got {space!r}')


class PoseFilter:
    """Alpha-beta filter of a pose sequence (see the module docstring).

    Parameters
    ----------
    model : SkeletonModel
        For the joint limits.
    alpha : float
        Position gain, in (0, 1] (1: no filtering).
    beta : float
        Velocity gain per frame, in [0, 1] (0: the velocity never changes from zero).
    """

    def __init__(self, model: SkeletonModel, alpha: float, beta: float):
        self.alpha, self.beta = _check_gains(alpha, beta)
        self.model = model
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next :meth:`update` returns its measurement."""
        self._t = self._R = self._q = None
        self._vt = self._vr = self._vq = None

    def predict(self) -> Pose | None:
        """The constant-velocity prediction of the next frame's pose (None before any)."""
        if self._t is None:
            return None
        R = matrix_from_rotvec(self._vr) @ self._R
        return Pose._trusted(self._t + self._vt, R, self.model.clamp(self._q + self._vq),
                             self.model.joint_names)

    def update(self, measured: Pose) -> Pose:
        """Take the frame's fitted pose; the filtered pose of that frame.

        .. math:: x_t = x_{pred} + \\alpha (z_t - x_{pred}),\\quad
                  v_t = v_{t-1} + \\beta (z_t - x_{pred})
        """
        t = np.asarray(measured.root_translation, dtype=float)
        R = np.asarray(measured.root_rotation, dtype=float)
        q = np.asarray(measured.angles, dtype=float)
        if self._t is None:
            self._t, self._R, self._q = t.copy(), R.copy(), q.copy()
            self._vt, self._vr, self._vq = np.zeros(3), np.zeros(3), np.zeros(q.size)
            return measured
        a, b = self.alpha, self.beta
        t_pred = self._t + self._vt
        R_pred = matrix_from_rotvec(self._vr) @ self._R
        q_pred = self._q + self._vq
        r_t = t - t_pred
        r_r = rotvec_from_matrix(R @ R_pred.T)
        r_q = q - q_pred
        self._t = t_pred + a * r_t
        self._R = matrix_from_rotvec(a * r_r) @ R_pred
        self._q = self.model.clamp(q_pred + a * r_q)
        self._vt = self._vt + b * r_t
        self._vr = self._vr + b * r_r
        self._vq = self._vq + b * r_q
        return Pose._trusted(self._t, self._R, self._q, measured.joint_names)


class KeypointFilter:
    """Alpha-beta filter of the model's keypoints, the fit moved onto them (module docstring).

    Parameters
    ----------
    model : SkeletonModel
        The model being tracked (its keypoints, lengths and limits); it may be replaced between
        frames (the calibration's re-scaled subject, the opened joint range).
    alpha : float
        Position gain, in (0, 1] (1: no filtering).
    beta : float
        Velocity gain per frame, in [0, 1].
    """

    def __init__(self, model: SkeletonModel, alpha: float, beta: float):
        self.alpha, self.beta = _check_gains(alpha, beta)
        self._model = None
        self.model = model
        self.reset()

    @property
    def model(self) -> SkeletonModel:
        return self._model

    @model.setter
    def model(self, model: SkeletonModel) -> None:
        if model is not self._model:
            self._model = model
            self._keys = tuple(model.keypoint_names)
            self._solver = CCDSolver(model, eta=PROJECTION_ETA, tol_m=PROJECTION_TOL_M,
                                     max_iterations=PROJECTION_SWEEPS, restarts=0,
                                     residual_power=PROJECTION_POWER)

    def reset(self) -> None:
        """Forget the history: the next :meth:`update` returns its measurement."""
        self._x = self._v = None

    def update(self, measured: Pose) -> Pose:
        """Take the frame's fitted pose; the published pose of that frame: ``measured`` moved
        (CCD from it, the root included) onto the filtered keypoints

        .. math:: x_t = x_{pred} + \\alpha (z_t - x_{pred}),\\quad
                  v_t = v_{t-1} + \\beta (z_t - x_{pred})

        with ``z_t`` the keypoints of ``measured``.
        """
        z = forward_kinematics(self._model, measured).keypoints()
        if self._x is None:
            self._x, self._v = z, np.zeros_like(z)
            return measured
        predicted = self._x + self._v
        r = z - predicted
        self._x = predicted + self.alpha * r
        self._v = self._v + self.beta * r
        return self._solver.solve_arrays(measured, self._keys, self._x, None,
                                         solve_root=True).pose
