"""A motion model the paper does not have: damped constant velocity in joint space.

The paper starts every frame's EM from the previous frame's pose (no motion model). Here the
start of frame ``t + 1`` can be extrapolated from the poses of frames ``t`` and ``t - 1``::

    q_pred = q_t + damping * (q_t - q_{t-1})          (joint angles, clamped to the limits)
    p_pred = p_t + damping * (p_t - p_{t-1})          (root translation, m)
    R_pred = exp(damping * log(R_t R_{t-1}^T)) R_t    (root rotation, world frame)

``damping`` in [0, 1]: 0 is the paper's behaviour, 1 an undamped constant velocity. The
velocity is per frame, so the model assumes a steady frame rate; a gap in the stamps larger than
``max_gap_frames`` frame periods drops the history (no extrapolation across a jump).

With ``angles=False`` (the tracker's default, ``TrackerParams.motion_angles``) only the root
translation is extrapolated, and the joint angles and the root rotation are the last pose's: a
body's path is smooth, but its limbs swing to and fro, and a constant-velocity angle overshoots
where they turn (devloop over 5 CCD seeds on twelve tuning sequences: 49.57 mm with the angles
and rotation at damping 0.5, 48.04 with no prediction, 46.05 with the root translation alone at
damping 1; ``docs/tracker_parameters.md``).
"""

from __future__ import annotations

from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose
from skeleton_ik.rotations import matrix_from_rotvec, rotvec_from_matrix


class ConstantVelocity:
    """Damped constant-velocity predictor of the next pose.

    Parameters
    ----------
    model : SkeletonModel
        For the joint limits.
    damping : float
        Share of the last frame's velocity carried into the prediction, in [0, 1].
    angles : bool
        Extrapolate the joint angles and the root rotation too (True), or the root translation
        alone (False).
    """

    def __init__(self, model: SkeletonModel, damping: float = 0.5, angles: bool = True):
        if not 0.0 <= float(damping) <= 1.0:
            raise ValueError(f'motion damping must be in [0, 1], got {damping}')
        self.model = model
        self.damping = float(damping)
        self.angles = bool(angles)
        self._last: Pose | None = None
        self._before: Pose | None = None

    def reset(self) -> None:
        self._last = None
        self._before = None

    def observe(self, pose: Pose) -> None:
        """Record the pose tracked in the latest frame."""
        self._before = self._last
        self._last = pose

    def predict(self) -> Pose | None:
        """The extrapolated pose for the next frame (the last pose if only one is known)."""
        if self._last is None:
            return None
        if self._before is None or self.damping == 0.0:
            return self._last
        d = self.damping
        last, before = self._last, self._before
        t = last.root_translation + d * (last.root_translation - before.root_translation)
        if not self.angles:
            return Pose._trusted(t, last.root_rotation, last.angles, last.joint_names)
        angles = self.model.clamp(last.angles + d * (last.angles - before.angles))
        step = rotvec_from_matrix(last.root_rotation @ before.root_rotation.T)
        R = matrix_from_rotvec(d * step) @ last.root_rotation
        # clamped angles, finite, a product of rotations: no checks needed
        return Pose._trusted(t, R, angles, last.joint_names)
