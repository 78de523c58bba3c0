"""Fitting the skeleton to one frame: steps ii-iv of section III-C, ``repeats`` times.

From a start pose, :meth:`Fitter.fit` runs::

    blobs       = realigned to the start pose                  (eqs. 17, 18)
    repeat `repeats` times:
        ii   EM of the blobs on the voxels                      (blob_tracker.em)
        iii  goals from the blobs (Algorithm 2)                 (blob_tracker.goals)
             + CCD inverse kinematics, root included            (skeleton_ik.ccd, eqs. 14-16)
        iv   blobs realigned to the bones                       (eqs. 17, 18)

A repeat whose inverse kinematics left the pose as it was (no descent beat its start) hands
the next repeat the same blobs: that repeat's EM and goals would be the same, and are reused
(the solver's next descent still differs by its restart kicks). The output is that of
running every step.

Beyond the paper:

- EM runs on the voxels merged into cells of ``em_cell_m`` (:class:`FrameVoxels`,
  :func:`blob_tracker.em.bin_points`) and bounds every blob's axes by ``max_sigma_scale`` times
  its layout size;
- the hand blobs propose wrist goals (``end_goal_weight``): the hand's EM mean less its offset
  from the wrist, merged with the forearm's proposal by Algorithm 2 step 4;
- the CCD solver's restart kicks come from a seeded generator, which lives as long as the
  :class:`Fitter`: the same input gives the same output;
- :meth:`Fitter.fit_probes` fits from a start and from the same start with one limb elsewhere
  (the tracker's limb probes, ``probe_repeats``), and the fit whose blobs explain the voxels
  best goes on.

The tracker keeps one :class:`Fitter` per subject model; the automatic start and the arm-scale
search of the calibration build their own for the models they try.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import numpy as np

from blob_tracker.blobs import BlobLayout, realign
from blob_tracker.em import (
    EMResult,
    bin_points,
    classification_log_likelihood,
    finish_em,
    outlier_log_density,
    run_em,
)
from blob_tracker.goals import bone_table, compute_goals
from blob_tracker.tracker_params import TrackerParams
from skeleton_ik.ccd import CCDSolver
from skeleton_ik.fk import FKResult, forward_kinematics
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose


class StageTimer:
    """Milliseconds spent per stage of a frame (``TrackResult.timings_ms``)."""

    def __init__(self):
        self.ms: dict[str, float] = {}

    def add(self, key: str, t0: float) -> float:
        """Add the time since ``t0`` (``time.perf_counter()``) to ``key``; returns now."""
        t1 = time.perf_counter()
        self.ms[key] = self.ms.get(key, 0.0) + 1e3 * (t1 - t0)
        return t1


@dataclass(frozen=True, eq=False)
class FrameVoxels:
    """One frame's voxels, and the cloud EM runs on.

    Attributes
    ----------
    points : ndarray, shape (N, 3)
        Voxel centres, world, m.
    weights : ndarray, shape (N,)
        Occupancy weights in [0, 1].
    em_points : ndarray, shape (M, 3)
        The voxels merged into cubes of ``em_cell_m`` (weighted centroids,
        :func:`blob_tracker.em.bin_points`), or the voxels themselves when ``em_cell_m`` is 0
        or there are none, m.
    em_weights : ndarray, shape (M,)
        Their summed weights.
    min_voxels : float
        ``TrackerParams.min_voxels`` scaled by the share of points left (``M / N``).
    """

    points: np.ndarray
    weights: np.ndarray
    em_points: np.ndarray
    em_weights: np.ndarray
    min_voxels: float

    @classmethod
    def prepare(cls, points: np.ndarray, weights: np.ndarray,
                params: TrackerParams) -> FrameVoxels:
        """Merge ``points`` for EM at ``params.em_cell_m`` (once per frame: the arm check and the
        fit share it)."""
        if params.em_cell_m > 0 and points.shape[0]:
            cell_points, cell_weights, _ = bin_points(points, weights, params.em_cell_m)
            min_voxels = params.min_voxels * cell_points.shape[0] / points.shape[0]
            return cls(points, weights, cell_points, cell_weights, min_voxels)
        return cls(points, weights, points, weights, params.min_voxels)


@dataclass(frozen=True, eq=False)
class FitResult:
    """The skeleton fitted to one frame.

    Attributes
    ----------
    pose : Pose
        The fitted pose.
    fk : FKResult
        Its forward kinematics.
    means : ndarray, shape (K, 3)
        The blobs realigned to ``pose`` (eq. 17), m.
    covs : ndarray, shape (K, 3, 3)
        Their covariances (eq. 18), m^2.
    em : EMResult or None
        The last repeat's EM (blob estimates before that repeat's inverse kinematics); None
        only when no repeat ran.
    """

    pose: Pose
    fk: FKResult
    means: np.ndarray
    covs: np.ndarray
    em: EMResult | None


class Fitter:
    """Steps ii-iv for one subject model and blob layout.

    Parameters
    ----------
    params : TrackerParams
    model : SkeletonModel
        The subject's skeleton.
    layout : BlobLayout
        Its blobs.
    """

    def __init__(self, params: TrackerParams, model: SkeletonModel, layout: BlobLayout):
        self.params = params
        self.model = model
        self.layout = layout
        # seeded: the restart kicks are random, and a tracker must give the same output for
        # the same input (the first version used an unseeded solver)
        self.solver = CCDSolver(model, eta=params.eta, max_iterations=params.ccd_iterations,
                                stall_iterations=max(5, params.ccd_iterations // 4),
                                restarts=params.ccd_restarts, seed=params.ccd_seed)
        self._no_stiffness = np.zeros(model.num_joints)
        self._bones = bone_table(model, layout)
        sig = layout.sigmas
        self._axis_blobs = sig[:, 0] >= 1.2 * np.max(sig[:, 1:], axis=1)
        # absorber blobs hang off the end of their bone: (blob, tip frame, offset from the
        # bone's end point to the attachment point, bone frame)
        ends = [k for k in range(layout.num_blobs) if layout.roles[k] == 'absorber'
                and layout.names[k].endswith('hand')]
        self._ends = (np.array(ends, dtype=np.int64),
                      layout.joints[ends] + 1,
                      layout.attach[ends] - np.outer(model.lengths[layout.joints[ends]],
                                                     [1.0, 0.0, 0.0]))

    def resized(self, layout: BlobLayout) -> Fitter:
        """This fitter with the blob sizes of ``layout`` (the same blobs, attachments and solver).

        The automatic start measures the blob sizes on its fit and refits with them. The solver
        goes on with its generator, and which blobs have a usable main axis (Algorithm 2) stays
        decided on the sizes this fitter was built with, as the tracker has always done; the
        re-scaled model of the calibration gets a new fitter.
        """
        other = copy.copy(self)
        other.layout = layout
        return other

    def with_limits(self, limits) -> Fitter:
        """This fitter with the joint limits ``limits`` (n, 2), rad: the same subject, blobs
        and settings, and the solver goes on with its generator (the tracker's
        ``full_range``)."""
        other = copy.copy(self)
        other.solver = self.solver.with_limits(limits)
        other.model = other.solver.model
        return other

    def realigned(self, pose: Pose) -> tuple[FKResult, np.ndarray, np.ndarray]:
        """``(fk, means (K, 3), covs (K, 3, 3))`` of ``pose``: step iv (eqs. 17, 18)."""
        fk = forward_kinematics(self.model, pose)
        means, covs = realign(self.layout, fk.pivot_positions, fk.joint_rotations)
        return fk, means, covs

    def fit(self, voxels: FrameVoxels, pose: Pose, repeats: int,
            timer: StageTimer | None = None, fixed_goals=None,
            final_estep: bool = True, residual_power: float = 0.0,
            stiffness=None) -> FitResult:
        """Steps ii-iv ``repeats`` times from ``pose``.

        Parameters
        ----------
        voxels : FrameVoxels
            The frame (EM runs on ``voxels.em_points``).
        pose : Pose
            Start pose.
        repeats : int
            Steps ii-iv, >= 1.
        timer : StageTimer, optional
            Receives ``'realign'``, ``'em'``, ``'goals'`` and ``'ik'``.
        fixed_goals : tuple, optional
            ``(frames (g,), positions (g, 3) m, weights (g,))`` joined to every repeat's goals
            (the ankle goals of the automatic start).
        final_estep : bool
            False: the last repeat's EM leaves out its last E-step too (``FitResult.em``'s
            shares, counts, labels and criterion are then those before its last M-step; the
            blobs and the pose are the same), for callers that use the fitted blobs only.
        residual_power : float
            What the inverse kinematics minimises (``CCDSolver.residual_power``): 0 the worst
            goal's distance (the automatic start, the calibration's refits and the first
            tracked frames), else the goals' power mean (``TrackerParams.ccd_residual_power``).
        stiffness : ndarray, shape (n,), optional
            Each joint's pull toward its zero angle in the inverse kinematics
            (``CCDSolver.stiffness``): the tracker's spine in a tracked frame
            (``TrackerParams.ccd_spine_stiffness``); default none (the automatic start, the
            calibration's refits).

        Returns
        -------
        FitResult
        """
        p = self.params
        timer = timer if timer is not None else StageTimer()
        t = time.perf_counter()
        fk, means, covs = self.realigned(pose)
        t = timer.add('realign', t)
        em = goals = None
        moved = True
        self.solver.residual_power = residual_power
        self.solver.stiffness = self._no_stiffness if stiffness is None else stiffness
        for r in range(repeats):
            last = r == repeats - 1
            if moved:
                # only the last repeat's shares are reported (FitResult.em): the others leave
                # out the E-step that evaluates them after the last M-step (the blobs are the
                # same)
                em = self._em(voxels, means, covs, final_estep=last and final_estep)
                t = timer.add('em', t)
                goals = compute_goals(self.model, self._bones, fk.joint_positions, em.means,
                                      em.covs, em.updated, axis_blobs=self._axis_blobs,
                                      min_axis_ratio=p.goal_min_axis_ratio,
                                      along_gain=p.goal_along_gain, tol_m=p.goal_tol_m,
                                      max_iterations=p.goal_iterations,
                                      end_goals=self._end_goals(em, fk, fixed_goals))
                t = timer.add('goals', t)
            elif last and final_estep:
                # the pose did not move: this repeat's blobs, EM and goals are the last one's
                # (the same input); only the shares of its left-out E-step are missing
                em = finish_em(voxels.em_points, voxels.em_weights, em)
                t = timer.add('em', t)
            start = pose
            if goals.keys:
                pose = self.solver.solve_arrays(pose, goals.keys, goals.positions,
                                                goals.weights, solve_root=True).pose
            t = timer.add('ik', t)
            moved = not (np.array_equal(pose.angles, start.angles)
                         and np.array_equal(pose.root_translation, start.root_translation)
                         and np.array_equal(pose.root_rotation, start.root_rotation))
            if moved:
                fk, means, covs = self.realigned(pose)
            t = timer.add('realign', t)
        return FitResult(pose=pose, fk=fk, means=means, covs=covs, em=em)

    def fit_probes(self, voxels: FrameVoxels, pose: Pose, probes, repeats: int,
                   probe_repeats: int, timer: StageTimer | None = None,
                   **fit_args) -> tuple[FitResult, int]:
        """:meth:`fit` from ``pose``, or from ``pose`` with one limb at other angles if that
        fit explains the voxels better (the tracker's limb probes, ``probe_repeats``).

        The fit from ``pose`` and the fit from each probe (``pose`` with the probe's joints at
        its angles) run ``min(probe_repeats, repeats)`` repeats; the one whose blobs score
        best goes on for the rest of the ``repeats``. The score is the arm check's
        (:mod:`blob_tracker.arms`): the classification log-likelihood of the fitted blobs over
        the frame's EM points (:func:`blob_tracker.em.classification_log_likelihood`, the
        outlier class at the gate of the layout's median blob).

        Parameters
        ----------
        voxels : FrameVoxels
        pose : Pose
            The frame's start.
        probes : sequence of (ndarray (m,) of int, ndarray (m,))
            Joint indices and their angles, rad, per probe.
        repeats : int
            Steps ii-iv of the frame, >= 1.
        probe_repeats : int
            Repeats before the fits are compared; 0 (or no probes): :meth:`fit` alone.
        timer : StageTimer, optional
            Also receives ``'probes'`` (the scoring).
        **fit_args
            Passed to every :meth:`fit` (``residual_power``, ``stiffness``).

        Returns
        -------
        (FitResult, int)
            The fit, and the probe it went on from (-1: ``pose``).
        """
        probes = list(probes)
        if probe_repeats <= 0 or not probes or voxels.em_points.shape[0] == 0:
            return self.fit(voxels, pose, repeats, timer, **fit_args), -1
        timer = timer if timer is not None else StageTimer()
        first = min(probe_repeats, repeats)
        last = first == repeats
        log_c = None

        def probe(start: Pose) -> tuple[FitResult, float]:
            nonlocal log_c
            fit = self.fit(voxels, start, first, timer, final_estep=last, **fit_args)
            t = time.perf_counter()
            if log_c is None:
                # the arm check's outlier class: the gate of the median blob (the realigned
                # blobs' determinants are the layout's, whatever the pose)
                log_c = outlier_log_density(fit.covs, self.params.gate)
            score = classification_log_likelihood(voxels.em_points, voxels.em_weights,
                                                  fit.means, fit.covs, log_c)
            timer.add('probes', t)
            return fit, score

        best, best_score = probe(pose)
        winner = -1
        for k, (joints, values) in enumerate(probes):
            angles = np.array(pose.angles)
            angles[np.asarray(joints)] = values
            fit, score = probe(Pose._trusted(pose.root_translation, pose.root_rotation,
                                             self.model.clamp(angles), pose.joint_names))
            if score > best_score:
                best, best_score, winner = fit, score, k
        if not last:
            best = self.fit(voxels, best.pose, repeats - first, timer, **fit_args)
        return best, winner

    def _em(self, voxels: FrameVoxels, means, covs, final_estep: bool = True) -> EMResult:
        p = self.params
        return run_em(voxels.em_points, voxels.em_weights, means, covs, e_step=p.e_step,
                      iterations=p.em_iterations, min_voxels=voxels.min_voxels,
                      min_sigma=p.min_sigma_m, gate=p.gate,
                      max_sigmas=None if p.max_sigma_scale <= 0 else
                      p.max_sigma_scale * self.layout.sigmas, final_estep=final_estep)

    def _end_goals(self, em: EMResult, fk: FKResult, fixed_goals):
        """The wrist goals of the hand blobs (``end_goal_weight``) and the fixed goals."""
        p = self.params
        end_goals = None
        if p.end_goal_weight > 0:
            k, f, off = self._ends
            use = em.updated[k]
            R = fk.joint_rotations[f[use]]
            end_goals = (f[use], em.means[k[use]] - np.einsum('kij,kj->ki', R, off[use]),
                         np.full(int(np.sum(use)), p.end_goal_weight))
        if fixed_goals is None:
            return end_goals
        if end_goals is None:
            return fixed_goals
        return tuple(np.concatenate([a, b]) for a, b in zip(end_goals, fixed_goals, strict=True))
