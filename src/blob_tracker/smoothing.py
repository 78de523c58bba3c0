"""A temporal model for the published pose: a constant-velocity (alpha-beta) filter.

Not in the paper, which fits every frame on its own. The tracker's fit of a frame is a noisy
measurement ``z_t`` of the pose; this filter keeps an estimate ``x_t`` and a per-frame velocity
``v_t`` of the pose vector (root translation m, root rotation as a rotation vector in the
world, joint angles rad) and, each frame::

    x_pred = x_{t-1} + v_{t-1}                   (predict: constant velocity)
    r      = z_t - x_pred                        (innovation; rotation: log(R_z R_pred^T))
    x_t    = x_pred + alpha r                    (the published pose)
    v_t    = v_{t-1} + beta r                    (per frame)

the steady state of a Kalman filter with a constant-velocity model (Kalata 1984): for a pose
that moves at constant velocity it has no lag, and ``alpha`` in (0, 1] trades noise for
responsiveness (1: the measurement itself). The rotation is filtered in the tangent space of
the predicted rotation, so a subject turning around is no special case. Causal: each output
uses only the frames up to it. The joint angles are clamped to the model's limits.

:meth:`PoseFilter.predict` is the filter's own constant-velocity prediction of the next pose.
The tracker does not start its fits from it: the next frame starts from the fit through
:mod:`blob_tracker.motion` (``motion_model``), and the filter only shapes what is published
(feeding the filter back into the fits measured worse: ``docs/tracker_parameters.md``).
"""

from __future__ import annotations

import numpy as np

from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose
from skeleton_ik.rotations import matrix_from_rotvec, rotvec_from_matrix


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
        if not 0.0 < float(alpha) <= 1.0:
            raise ValueError(f'filter alpha must be in (0, 1], got {alpha}')
        if not 0.0 <= float(beta) <= 1.0:
            raise ValueError(f'filter beta must be in [0, 1], got {beta}')
        self.model = model
        self.alpha = float(alpha)
        self.beta = float(beta)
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
