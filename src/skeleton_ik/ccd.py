"""Inverse kinematics by Cyclic-Coordinate Descent (paper section III-C, step iii, eqs. 14-16).

Each iteration visits the joints from the leaves to the root. Joint ``J_i`` rotates about its
world axis ``w_i`` through its pivot; for every goal ``G_{i,j}`` attached to its subtree it
computes the closed-form best angle (eq. 14)

.. math::

    \\Delta\\theta_{i,j} = \\operatorname{atan2}\\big(w_i \\cdot (\\vec P \\wedge \\vec G),\\;
        \\vec G \\cdot \\vec P - (\\vec G \\cdot w_i)(\\vec P \\cdot w_i)\\big)

(``P`` and ``G``: the current point and its goal relative to the pivot; the quadrant-aware
``atan2`` is the exact minimiser, where the paper's plain arctan of the ratio would turn the point
away from its goal when the denominator is negative), combines them (eq. 16)

.. math::

    \\Delta\\theta_i = \\frac{\\sum_j \\lambda_{i,j} \\Delta\\theta_{i,j}}{\\sum_j \\lambda_{i,j}},
    \\qquad \\lambda_{i,j} = \\frac{c_j}{\\text{joints from } J_i \\text{ to the goal's joint}}

(``c_j``: the caller's weight of goal ``j``; ``weighting='uniform'`` drops the joint count),
attenuates it (eq. 15, ``theta_i += eta * dtheta_i``, ``eta = 0.3`` by default) and clamps the
angle to ``[theta-, theta+]``. Goals lying on a joint's axis cannot be moved by it and do not vote.

Rotation matrices rather than quaternions, measured with ``occ-mocap bench-ik`` on this machine
(2 shared cores): one forward-kinematics pass of the 21-joint model takes about 2.0 us with
matrices and 1.5 us with quaternions (a quaternion product is 16 multiplications against 27, and
zero-length bones skip their rotation). But the solver runs that pass once per solve, not per
joint update: after each joint step it rotates the cached points and frames of the joint's
subtree in place, and applying one rotation to many vectors costs 2.1 us per 1000 vectors with a
3x3 matrix against 3.4 us with a quaternion. That inner loop dominates a solve, and the blob
tracker needs the matrices anyway (eq. 17), so matrices are used throughout.

With ``solve_root=True`` the 6-DOF root takes, after each sweep (the root is the last joint from
the leaves), a rigid weighted least-squares step: the Kabsch rotation about the goals' centroid
plus the mean residual, each goal weighted by eq. 16's lambda with the root as the joint,
attenuated by ``root_eta`` (default 1).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from skeleton_ik import _kernels
from skeleton_ik.fk import kernel_arrays
from skeleton_ik.model import ROOT_NAME, SkeletonModel
from skeleton_ik.pose import Pose

WEIGHTINGS = ('inverse_joints', 'uniform')


def _same_inputs(a: tuple, b: tuple) -> bool:
    """Whether two solves' ``(keys, (solve_root, residual_power, stiffness bytes), arrays...)``
    are the same, exactly."""
    return (a[0] == b[0] and a[1] == b[1]
            and all(np.array_equal(x, y) for x, y in zip(a[2:], b[2:], strict=True)))


@dataclass(frozen=True)
class IKResult:
    """Outcome of one :meth:`CCDSolver.solve` call.

    Attributes
    ----------
    pose : Pose
        The best pose found (smallest residual: the worst goal's distance, or the solver's
        ``residual_power`` mean); the start pose if the input was unusable.
    success : bool
        Whether every goal is within ``tol_m`` of its point.
    iterations : int
        CCD sweeps run (0 when the start pose already met the tolerance).
    residual_m : float
        Largest distance between a goal and its point on the skeleton, m (NaN if unusable input).
    reason : str
        ``'converged'``, ``'converged in the mean'`` (a ``residual_power`` mean within
        ``tol_m``, some goal not), ``'max_iterations'``, ``'stalled'`` (no progress for
        ``stall_iterations`` sweeps), ``'no goals'`` or a description of the unusable input.
    residuals_m : ndarray, shape (m,)
        Distance per goal, in the order the goals were given, m.
    """

    pose: Pose
    success: bool
    iterations: int
    residual_m: float
    reason: str
    residuals_m: np.ndarray

    @property
    def angles(self) -> np.ndarray:
        return self.pose.angles


@dataclass(frozen=True)
class _GoalSet:
    frames: np.ndarray
    offsets: np.ndarray
    ptr: np.ndarray
    idx: np.ndarray


class CCDSolver:
    """Cyclic-Coordinate-Descent IK solver for one skeleton model.

    Parameters
    ----------
    model : SkeletonModel
    eta : float
        Attenuation of each joint step, eq. 15, in (0, 1]. The paper's value is 0.3.
    weighting : {'inverse_joints', 'uniform'}
        ``lambda`` of eq. 16: the inverse of the number of joints between the joint and the
        goal's joint (the paper), or 1 for every goal.
    tol_m : float
        Success when every goal is within this distance, m.
    max_iterations : int
        Cap on CCD sweeps per solve.
    stall_iterations : int
        Stop after this many sweeps without the worst residual improving by ``min_improvement_m``.
    min_improvement_m : float
        Progress that counts, m.
    restarts : int
        When the descent stalls above ``tol_m`` (a local minimum, typically a joint pinned at a
        limit), kick the joints that move the unmet goals by a random angle in
        ``[-restart_kick_rad, restart_kick_rad]`` and descend again, at most this many times.
        All sweeps count against ``max_iterations``; the best pose over all attempts is kept.
        ``0`` is the paper's plain CCD.
    restart_kick_rad : float
        Size of a restart kick, rad.
    root_eta : float
        Attenuation of the root step (``solve_root=True``). The root's rigid least-squares step
        is exact for the current posture; attenuating it like the joints lets the limbs absorb
        the root's error instead (measured with ``bench-ik --solve-root``: 86 % success with
        0.3, 94 % with the default 1.0, 300 trials, 200 sweeps).
    seed : int or None
        Seed of the solver's private generator (restart kicks and :meth:`random_pose`).
        Without restarts the solve is deterministic.
    residual_power : float
        What a descent minimises, keeps its best pose by, measures its progress with and
        chooses among its restarts by: 0 (default) the worst goal's distance, the paper's
        stopping test; p > 0 the weighted power mean of the goal distances,
        ``(sum w d^p / sum w)^(1/p)`` (2 the weighted root-mean-square; beyond the paper).
        Where the goals cannot all be met, as the tracker's blob goals never are, the worst
        goal is often one noisy goal, and a restart that moves the whole body to bring it a
        millimetre nearer wins; a mean keeps the pose that fits the goals best together.
        ``tol_m``, ``success`` and ``IKResult.residual_m`` stay the worst goal's either way.
        An attribute: it may change between solves.
    stiffness : array-like, shape (n,), optional
        A pull of each joint toward its zero angle (the model's upright rest pose),
        dimensionless, >= 0; default none. Joint ``i``'s step of eq. 15 becomes
        ``eta (mean_g dtheta_g - s_i theta_i) / (1 + s_i)``, with ``mean_g dtheta_g`` the
        weighted mean of eq. 16: the joint comes to rest where its goals' pull equals ``s_i``
        times its angle (a single goal at angle ``theta_g``: ``theta_g / (1 + s_i)``), so a
        joint the goals hardly constrain stays near rest instead of drifting. Beyond the paper
        (a prior, as in damped CCD); the tracker stiffens the spine
        (``TrackerParams.ccd_spine_stiffness``). The descent still keeps its best pose by the
        goal distances alone. An attribute: it may change between solves.
    """

    def __init__(self, model: SkeletonModel, eta: float = 0.3, weighting: str = 'inverse_joints',
                 tol_m: float = 1e-3, max_iterations: int = 200, stall_iterations: int = 40,
                 min_improvement_m: float = 1e-5, restarts: int = 3,
                 restart_kick_rad: float = 0.5, root_eta: float = 1.0, seed: int | None = None,
                 residual_power: float = 0.0, stiffness=None):
        eta = float(eta)
        if not (0.0 < eta <= 1.0):
            raise ValueError(f'eta must be in (0, 1], got {eta}')
        root_eta = float(root_eta)
        if not (0.0 < root_eta <= 1.0):
            raise ValueError(f'root_eta must be in (0, 1], got {root_eta}')
        self.root_eta = root_eta
        if weighting not in WEIGHTINGS:
            raise ValueError(f'weighting must be one of {WEIGHTINGS}, got {weighting!r}')
        tol_m = float(tol_m)
        if not (math.isfinite(tol_m) and tol_m > 0.0):
            raise ValueError(f'tol_m must be a positive number of metres, got {tol_m}')
        if int(max_iterations) < 1:
            raise ValueError(f'max_iterations must be >= 1, got {max_iterations}')
        if int(stall_iterations) < 1:
            raise ValueError(f'stall_iterations must be >= 1, got {stall_iterations}')
        if not float(min_improvement_m) >= 0.0:
            raise ValueError(f'min_improvement_m must be >= 0, got {min_improvement_m}')
        self.model = model
        self.eta = eta
        self.weighting = weighting
        self.tol_m = tol_m
        self.max_iterations = int(max_iterations)
        self.stall_iterations = int(stall_iterations)
        self.min_improvement_m = float(min_improvement_m)
        if int(restarts) < 0:
            raise ValueError(f'restarts must be >= 0, got {restarts}')
        if not float(restart_kick_rad) >= 0.0:
            raise ValueError(f'restart_kick_rad must be >= 0, got {restart_kick_rad}')
        self.restarts = int(restarts)
        self.restart_kick_rad = float(restart_kick_rad)
        self.residual_power = residual_power
        self.stiffness = np.zeros(model.num_joints) if stiffness is None else stiffness
        self.rng = np.random.default_rng(seed)
        self._k = kernel_arrays(model)
        n = model.num_joints
        subtrees = [model.subtree(j) for j in range(n)]
        self._sub_ptr = np.concatenate([[0], np.cumsum([len(s) for s in subtrees])]
                                       ).astype(np.int64)
        self._sub_idx = (np.concatenate(subtrees) if n else np.zeros(0)).astype(np.int64)
        self._goal_sets: dict = {}
        self._first = None      # (inputs, record) of the last solve's first descent

    def with_limits(self, limits) -> CCDSolver:
        """This solver with the joint limits ``limits`` (n, 2), rad (its model's
        :meth:`~skeleton_ik.model.SkeletonModel.with_limits`): the same settings, and it goes
        on with this solver's generator (the two share it)."""
        other = copy.copy(self)
        other.model = self.model.with_limits(limits)
        other._k = kernel_arrays(other.model)
        other._first = None      # a descent's result depends on the limits
        return other

    @property
    def residual_power(self) -> float:
        """0 (the worst goal) or the exponent of the goal distances' power mean (class
        docstring)."""
        return self._residual_power

    @residual_power.setter
    def residual_power(self, value: float) -> None:
        try:
            power = float(value)
        except (TypeError, ValueError):
            power = math.nan
        if not (math.isfinite(power) and power >= 0.0):
            raise ValueError(f'residual_power must be a finite number >= 0, got {value!r}')
        self._residual_power = power

    @property
    def stiffness(self) -> np.ndarray:
        """Each joint's pull toward its zero angle, shape (n,) (class docstring)."""
        return self._stiffness

    @stiffness.setter
    def stiffness(self, value) -> None:
        n = self.model.num_joints
        try:
            s = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f'stiffness must be {n} numbers, one per joint, got {value!r}'
                             ) from None
        if s.shape != (n,):
            raise ValueError(f'stiffness must have shape ({n},), one value per joint of model '
                             f'"{self.model.name}", got shape {s.shape}')
        bad = np.flatnonzero(~(np.isfinite(s) & (s >= 0.0)))
        if bad.size:
            raise ValueError(f'stiffness of joint "{self.model.joint_names[bad[0]]}" must be a '
                             f'finite number >= 0, got {s[bad[0]]!r}')
        self._stiffness = s

    # --- goals ------------------------------------------------------------------------------
    def _resolve(self, key) -> tuple[int, np.ndarray]:
        """(frame, offset) of a goal key: joint name/index (its end point), keypoint or 'root'."""
        model = self.model
        if isinstance(key, str):
            if key == ROOT_NAME:
                return -1, np.zeros(3)
            if key in model.keypoint_names:
                k = model.keypoint_names.index(key)
                return int(model.keypoint_frames[k]), model.keypoint_offsets[k]
            if key in model.joint_names:
                return model.joint_names.index(key), np.zeros(3)
            raise ValueError(f'goal "{key}" is neither a joint nor a keypoint of model '
                             f'"{model.name}"')
        return model.joint_index(key), np.zeros(3)

    def _goal_set(self, keys: tuple) -> _GoalSet:
        cached = self._goal_sets.get(keys)
        if cached is not None:
            return cached
        model = self.model
        frames = np.empty(len(keys), dtype=np.int64)
        offsets = np.empty((len(keys), 3))
        for g, key in enumerate(keys):
            frames[g], offsets[g] = self._resolve(key)
        per_joint = [[] for _ in range(model.num_joints)]
        for g, f in enumerate(frames):
            j = int(f)
            while j >= 0:          # the goal is in the subtree of every ancestor of its joint
                per_joint[j].append(g)
                j = int(model.parents[j])
        ptr = np.concatenate([[0], np.cumsum([len(p) for p in per_joint])]).astype(np.int64)
        idx = np.array([g for p in per_joint for g in p], dtype=np.int64)
        goal_set = _GoalSet(frames=frames, offsets=offsets, ptr=ptr, idx=idx)
        if len(self._goal_sets) < 256:
            self._goal_sets[keys] = goal_set
        return goal_set

    # --- solving ----------------------------------------------------------------------------
    def solve(self, start_pose: Pose, goals: dict, weights=None, solve_root: bool = False
              ) -> IKResult:
        """Move the skeleton so that the named points reach their goals.

        Parameters
        ----------
        start_pose : Pose
            Where the descent starts; angles are clamped into the limits first.
        goals : dict
            ``{key: (3,) world position, m}``; a key is a joint name or index (the joint's end
            point ``P_i``), a keypoint name (e.g. ``'l_wrist'``) or ``'root'``.
        weights : dict or sequence, optional
            Non-negative weight per goal (same keys, or a sequence in the goals' order);
            default 1. A zero weight ignores the goal.
        solve_root : bool
            Also move the 6-DOF root; otherwise the root stays where ``start_pose`` puts it.

        Returns
        -------
        IKResult
            Never raises for unreachable, non-finite or degenerate goals: ``success`` is False
            and ``reason`` says why. Unknown goal names and wrong shapes (programming errors)
            raise ``ValueError``.
        """
        keys = tuple(goals)
        m = len(keys)
        goal_pos = np.empty((m, 3))
        for g, key in enumerate(keys):
            value = np.asarray(goals[key], dtype=float)
            if value.shape != (3,):
                raise ValueError(f'goal "{key}" must have shape (3,), got {value.shape}')
            goal_pos[g] = value
        return self.solve_arrays(start_pose, keys, goal_pos, self._weights(weights, keys),
                                 solve_root)

    def solve_arrays(self, start_pose: Pose, keys: tuple, positions, weights=None,
                     solve_root: bool = False) -> IKResult:
        """:meth:`solve` with the goals as arrays: ``keys`` (m,) as the dict's keys,
        ``positions`` (m, 3) world, m, ``weights`` (m,) or None (the tracker's goal sets)."""
        model = self.model
        if start_pose.joint_names is not None and start_pose.joint_names != model.joint_names:
            raise ValueError(f'start pose joints do not match model "{model.name}"')
        model.check_angles(start_pose.angles, 'start_pose.angles')
        keys = tuple(keys)
        m = len(keys)
        goal_pos = np.ascontiguousarray(positions, dtype=float)
        if goal_pos.shape != (m, 3):
            raise ValueError(f'goal positions must have shape ({m}, 3), got {goal_pos.shape}')
        w = self._weights(weights, keys)
        goal_set = self._goal_set(keys)
        start = Pose._trusted(start_pose.root_translation, start_pose.root_rotation,
                              model.clamp(start_pose.angles), model.joint_names)
        if not np.all(np.isfinite(goal_pos)):
            bad = keys[int(np.flatnonzero(~np.all(np.isfinite(goal_pos), axis=1))[0])]
            return self._unusable(start, m, f'goal "{bad}" is not finite')
        if not np.all(np.isfinite(w)) or np.any(w < 0.0):
            return self._unusable(start, m, 'weights must be finite and >= 0')
        if m == 0 or not np.any(w > 0.0):
            return IKResult(pose=start, success=True, iterations=0, residual_m=0.0,
                            reason='no goals', residuals_m=np.zeros(m))
        return self._descend(start, keys, goal_set, goal_pos, w, bool(solve_root))

    def _descend(self, start: Pose, keys, goal_set: _GoalSet, goal_pos, w, solve_root
                 ) -> IKResult:
        k = self._k
        n = self.model.num_joints
        # the restart kicks, drawn from the solver's generator before the descent; the
        # generator then moves on by the kicks used only, as if each were drawn on its stall
        kicks = np.zeros((self.restarts, n))
        state = None
        if self.restarts:
            state = self.rng.bit_generator.state
            kicks = self.rng.uniform(-self.restart_kick_rad, self.restart_kick_rad,
                                     (self.restarts, n))
        best_angles = np.empty(n)
        best_t = np.empty(3)
        best_R = np.empty((3, 3))
        residuals = np.empty(len(keys))
        # the first descent (no kick yet) is deterministic: for the same start, goals and
        # weights as the last solve (the tracker's repeat from an unmoved pose) it is reused
        power = self._residual_power
        inputs = (keys, (solve_root, power, self._stiffness.tobytes()), start.root_translation,
                  start.root_rotation, start.angles, goal_pos, w)
        last = self._first
        given = last is not None and _same_inputs(last[0], inputs)
        if given:
            first = last[1]
        else:
            first = (np.zeros(3), np.empty(n), np.empty(3), np.empty((3, 3)))
        total, residual, status, restarts_done = _kernels.ccd_descend(
            k.parents, k.order, k.axes, k.lengths, k.offsets, k.rests, k.has_rest,
            k.limits, k.depth, self._sub_ptr, self._sub_idx, goal_set.frames,
            goal_set.offsets, goal_pos, w, goal_set.ptr, goal_set.idx,
            self._root_weights(goal_set, w), np.array(start.root_translation, dtype=float),
            np.array(start.root_rotation, dtype=float), np.array(start.angles, dtype=float),
            self.eta, self.root_eta, self.weighting == 'inverse_joints', self.tol_m,
            self.max_iterations, self.min_improvement_m, self.stall_iterations, solve_root,
            kicks, best_angles, best_t, best_R, residuals, power, self._stiffness, *first,
            given)
        if not given:
            self._first = (inputs[:2] + tuple(np.array(a) for a in inputs[2:]), first)
        if state is not None and restarts_done < self.restarts:
            self.rng.bit_generator.state = state
            if restarts_done:
                self.rng.uniform(-self.restart_kick_rad, self.restart_kick_rad,
                                 (restarts_done, n))
        remaining = self.max_iterations - total
        pose = Pose._trusted(best_t, best_R, best_angles, self.model.joint_names)
        converged = residual <= self.tol_m
        if power > 0.0:
            # the descent tracked the power mean; success and residual_m stay the worst goal's
            residual = float(np.max(residuals[w > 0.0]))
        success = residual <= self.tol_m
        if success:
            reason = 'converged'
        elif converged:
            reason = 'converged in the mean'
        elif remaining <= 0:
            reason = 'max_iterations'
        else:
            reason = 'stalled'
        if restarts_done:
            reason += f' after {restarts_done} restart{"s" if restarts_done > 1 else ""}'
        return IKResult(pose=pose, success=bool(success), iterations=int(total),
                        residual_m=float(residual), reason=reason, residuals_m=residuals)

    def _root_weights(self, goal_set: _GoalSet, w) -> np.ndarray:
        """Weights of the root step: eq. 16's lambda with the root as the joint (depth 0)."""
        if self.weighting == 'uniform':
            return w
        # root goals (frame -1) are at depth 0; index only the joints' frames (a model of the
        # root alone has no depth to read)
        depth = np.zeros(len(goal_set.frames))
        joint = goal_set.frames >= 0
        depth[joint] = self.model.depth[goal_set.frames[joint]]
        return w / (depth + 1.0)

    def _weights(self, weights, keys) -> np.ndarray:
        m = len(keys)
        if weights is None:
            return np.ones(m)
        if isinstance(weights, dict):
            unknown = [k for k in weights if k not in keys]
            if unknown:
                raise ValueError(f'weights given for goals that are not goals: {unknown}')
            return np.array([float(weights.get(k, 1.0)) for k in keys])
        w = np.asarray(weights, dtype=float)
        if w.shape != (m,):
            raise ValueError(f'weights must be a dict or have shape ({m},), got {w.shape}')
        return np.array(w, dtype=float)

    def _unusable(self, start: Pose, m: int, reason: str) -> IKResult:
        return IKResult(pose=start, success=False, iterations=0, residual_m=math.nan,
                        reason=reason, residuals_m=np.full(m, math.nan))

    def residuals(self, pose: Pose, goal_set: _GoalSet, goal_pos: np.ndarray) -> np.ndarray:
        """Distance of each goal from its point on the skeleton in ``pose``, shape (m,), m."""
        k = self._k
        n = self.model.num_joints
        pos = np.empty((n + 1, 3))
        rot = np.empty((n + 1, 3, 3))
        piv = np.empty((n + 1, 3))
        _kernels.fk_matrix(k.parents, k.order, k.axes, k.lengths, k.offsets, k.rests,
                           k.has_rest, np.ascontiguousarray(pose.root_translation),
                           np.ascontiguousarray(pose.root_rotation),
                           np.ascontiguousarray(pose.angles), pos, rot, piv)
        pts = pos[goal_set.frames + 1] + np.einsum('gij,gj->gi', rot[goal_set.frames + 1],
                                                   goal_set.offsets)
        return np.linalg.norm(pts - goal_pos, axis=1)

    def random_pose(self, root_translation=(0.0, 0.0, 0.0)) -> Pose:
        """A pose with angles uniform within the limits, from the solver's own generator."""
        lo, hi = self.model.limits.T
        return Pose.for_model(self.model, angles=self.rng.uniform(lo, hi),
                              root_translation=root_translation)
