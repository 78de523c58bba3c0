"""The automatic start (mechanism (b)): the trials that fit the first skeleton to a frame.

:mod:`blob_tracker.init` finds the person, its height, facing and feet; from them
:func:`automatic_start` fits the skeleton from a few start poses (:class:`InitTrial` each) and
keeps the fit whose skeleton-bound blobs explain the person's voxels best (the hard-assignment
log-likelihood of one E-step, :func:`blob_tracker.em.run_em`):

1. the four quarter turns of the estimated facing, arms hanging (``init_facings``): the
   estimate can be a quarter or half turn off (arms or a fat visual hull widen the shoulder
   band the wrong way);
2. from the best facing, each arm and both arms raised to the side (``init_raised_arms``);
3. the best pose with the legs' angles exchanged (``init_swap_legs``): in a lunge or a crossed
   stance the fit can end with both legs in one leg's voxels;
4. seated (``init_seated``): the model scaled to the height a seated person of this extent has
   (:func:`blob_tracker.init.seated_height_ratio`), from the best facing of the standing fits
   and its half turn in the seated pose with the arms hanging
   (:func:`blob_tracker.init.seated_pose`), then from the best of them with the hands on the
   thighs; it replaces the standing fits when it scores better. It is tried only when the
   standing fits explain less than :data:`SEATED_TRIAL_BELOW` of the voxel weight. A standing
   person's voxels fit a seated skeleton badly (its thighs stick out of the legs' voxels) and a
   seated person's fit a standing one badly.

Every trial fits half of ``init_repeats`` with goals for the ankles above the feet found on the
floor (``init_ankle_goal_weight``). The blob sizes are then measured on the best fit
(``estimate_blob_sizes``), the arms checked (:mod:`blob_tracker.arms`) and the rest of
``init_repeats`` fitted.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from blob_tracker.arms import best_arms
from blob_tracker.blobs import BlobLayout, default_layout, sigmas_in_bone_frames
from blob_tracker.em import explained_share, run_em
from blob_tracker.fit import FitResult, Fitter, FrameVoxels
from blob_tracker.init import (
    PersonEstimate,
    ankle_goals,
    estimate_person,
    seated_height_ratio,
    seated_pose,
    start_pose,
    subject_model,
)
from blob_tracker.silhouette import SilhouetteTerm, Views
from blob_tracker.tracker_params import TrackerParams
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose

#: Shoulder abductions (left, right) of the raised-arm trials, rad (0.25 hangs an arm).
RAISED_ARMS = ((1.5, 0.25), (0.25, 1.5), (1.5, 1.5))
#: The seated trials run only when the standing fits explain less than this share of the
#: person's voxel weight (:func:`blob_tracker.em.explained_share`): measured on the first frame
#: of five standing sequences (walks and dances, clean and hard) 0.88-0.98, of four seated ones
#: (with and without a chair) 0.40-0.69; the seated trials cost about 70 ms.
SEATED_TRIAL_BELOW = 0.8
#: Leg joints exchanged between the sides by the leg-swap trial (left and right use mirrored
#: conventions, so exchanging the angles mirrors the legs).
LEG_JOINTS = ('hip_flexion', 'hip_abduction', 'hip_rotation', 'knee_flexion')


@dataclass(frozen=True, eq=False)
class InitTrial:
    """One fit of the automatic start.

    Attributes
    ----------
    score : float
        Hard-assignment log-likelihood of the fitted blobs on the person's voxels, nats
        (higher is better).
    fit : FitResult
        The fit.
    forward : ndarray, shape (3,)
        The facing it started from (horizontal unit vector, world).
    arms : tuple of float
        The (left, right) shoulder abduction it started from, rad.
    swapped : bool
        True for the leg-swap trial (its ankle goals are exchanged too).
    """

    score: float
    fit: FitResult
    forward: np.ndarray
    arms: tuple
    swapped: bool


@dataclass(frozen=True, eq=False)
class AutomaticStart:
    """What the automatic start gives the tracker.

    Attributes
    ----------
    model : SkeletonModel
        The base model scaled to the subject's height.
    layout : BlobLayout
        Its blobs, sizes measured when ``estimate_blob_sizes``.
    fitter : Fitter
        The fitter to go on tracking with.
    fit : FitResult
        The final fit.
    floor_z : float
        Height of the floor, m.
    seated : bool
        Whether the seated trials won (``init_seated``).
    """

    model: SkeletonModel
    layout: BlobLayout
    fitter: Fitter
    fit: FitResult
    floor_z: float
    seated: bool = False


class _Trials:
    """The fits from the start poses of one frame (module docstring)."""

    def __init__(self, params: TrackerParams, model: SkeletonModel, layout: BlobLayout,
                 estimate: PersonEstimate, points, voxels: FrameVoxels, seated: bool = False):
        self.params = params
        self.seated = seated
        self.model = model
        self.layout = layout
        self.estimate = estimate
        self.points = points
        self.voxels = voxels
        self.repeats = max(1, params.init_repeats // 2)
        #: The fitter of the latest trial: the start's last fit goes on with its solver.
        self.last_fitter: Fitter | None = None

    def ankle_goals(self, forward, swapped: bool = False):
        """Goals ``(frames, positions, weights)`` for the ankles above the feet on the floor
        (``init_ankle_goal_weight``), or None."""
        weight = self.params.init_ankle_goal_weight
        if weight <= 0:
            return None
        found = ankle_goals(self.points, self.estimate, forward)
        if not found:
            return None
        names = [n.replace('ankle', 'knee_flexion') for n in found]
        if swapped:
            names = [{'l': 'r', 'r': 'l'}[n[0]] + n[1:] for n in names]
        return (np.array([self.model.joint_index(n) + 1 for n in names], dtype=np.int64),
                np.array(list(found.values())), np.full(len(found), weight))

    def trial(self, forward, arms, pose: Pose | None = None, swapped: bool = False) -> InitTrial:
        """Fit from ``pose`` (default: the upright start pose facing ``forward``)."""
        if pose is None:
            turned = dataclasses.replace(self.estimate, forward=forward)
            pose = (seated_pose if self.seated else start_pose)(self.model, turned,
                                                                arm_abduction=arms)
        # a fresh fitter per trial: each trial's solver starts from the same seed
        self.last_fitter = Fitter(self.params, self.model, self.layout)
        # the trials use the fitted blobs (the score, the measured sizes), not EM's shares
        fit = self.last_fitter.fit(self.voxels, pose, self.repeats,
                                   fixed_goals=self.ankle_goals(forward, swapped),
                                   final_estep=False)
        score = run_em(self.voxels.points, self.voxels.weights, fit.means, fit.covs,
                       e_step='hard', iterations=1, gate=self.params.gate).log_likelihoods[0]
        return InitTrial(score=score, fit=fit, forward=forward, arms=arms, swapped=swapped)

    def best(self) -> InitTrial:
        """Steps 1-3 of the module docstring (step 4 when seated); the best trial."""
        p = self.params
        best = None
        f = self.estimate.forward
        # seated: the standing fits' best facing (the estimate handed in) and its half turn
        quarters = ((0, 2) if self.seated else range(4)) if p.init_facings else (0,)
        for quarter in quarters:
            c, s = math.cos(quarter * math.pi / 2), math.sin(quarter * math.pi / 2)
            forward = np.array([c * f[0] - s * f[1], s * f[0] + c * f[1], 0.0])
            trial = self.trial(forward, (0.25, 0.25))
            if best is None or trial.score > best.score:
                best = trial
        if self.seated:
            turned = dataclasses.replace(self.estimate, forward=best.forward)
            trial = self.trial(best.forward, best.arms,
                               seated_pose(self.model, turned, lap=True))
            return trial if trial.score > best.score else best
        if p.init_raised_arms:
            for arms in RAISED_ARMS:
                trial = self.trial(best.forward, arms)
                if trial.score > best.score:
                    best = trial
        if p.init_swap_legs:
            model = self.model
            angles = np.array(best.fit.pose.angles)
            for jn in LEG_JOINTS:
                i, k = model.joint_index(f'l_{jn}'), model.joint_index(f'r_{jn}')
                angles[[i, k]] = angles[[k, i]]
            trial = self.trial(best.forward, best.arms,
                               best.fit.pose.replace(angles=model.clamp(angles)), swapped=True)
            if trial.score > best.score:
                best = trial
        return best


def measured_layout(layout: BlobLayout, fit: FitResult) -> BlobLayout:
    """``layout`` with the blob axes measured on ``fit``'s EM blobs (``estimate_blob_sizes``).

    Each updated blob's axes are its EM covariance's standard deviations along its bone frame
    (eq. 18 inverted), clipped to 0.6-1.6 times the layout's; the others keep the layout's.
    """
    R = fit.fk.joint_rotations[layout.joints + 1]
    measured = sigmas_in_bone_frames(fit.em.covs, R)
    prior = layout.sigmas
    sig = np.where(fit.em.updated[:, None], np.clip(measured, 0.6 * prior, 1.6 * prior), prior)
    return layout.replace(sigmas=sig)


def automatic_start(params: TrackerParams, base_model: SkeletonModel, points,
                    weights, views: Views | None = None) -> AutomaticStart | None:
    """Fit the first skeleton to a frame (module docstring); None when no person is found.

    Parameters
    ----------
    params : TrackerParams
    base_model : SkeletonModel
        The model to scale to the subject.
    points : ndarray, shape (N, 3)
        The frame's voxels, world, m.
    weights : ndarray, shape (N,)
        Their occupancy weights.
    views : Views, optional
        The cameras, for the final arm check's silhouette term (``arm_silhouette_weight``).
    """
    p = params
    # a cell larger than a voxel holds a voxel centre wherever the voxels are dense; one no
    # larger (4 cm cells on a 4 cm grid: float32 centres on cell edges fall two to a cell) leaves
    # empty cells that break the person into pieces: then cells of two voxels
    cell = p.cluster_cell_m
    if cell < 1.1 * p.voxel_size_m:
        cell = 2.0 * p.voxel_size_m
    est = estimate_person(points, weights, p.voxel_size_m, cell, p.min_person_height_m)
    if est is None:
        return None
    model = subject_model(base_model, est.height_m, p.pelvis_keypoint_height,
                          p.pelvis_keypoint_back)
    layout = default_layout(model)
    voxels = FrameVoxels.prepare(points[est.mask], weights[est.mask], p)
    trials = _Trials(p, model, layout, est, points, voxels)
    best = trials.best()
    if p.init_seated and explained_share(voxels.points, voxels.weights, best.fit.means,
                                         best.fit.covs, p.gate) < SEATED_TRIAL_BELOW:
        sat = dataclasses.replace(est, height_m=est.height_m / seated_height_ratio(base_model),
                                  forward=best.forward)
        sat_model = subject_model(base_model, sat.height_m, p.pelvis_keypoint_height,
                                  p.pelvis_keypoint_back)
        sat_trials = _Trials(p, sat_model, default_layout(sat_model), sat, points, voxels,
                             seated=True)
        sat_best = sat_trials.best()
        if sat_best.score > best.score:
            est, model, trials, best = sat, sat_model, sat_trials, sat_best
            layout = trials.layout
    fitter = trials.last_fitter
    if p.estimate_blob_sizes and best.fit.em is not None:
        layout = measured_layout(layout, best.fit)
        fitter = fitter.resized(layout)
    pose = best.fit.pose
    if p.arm_hypotheses:
        silhouette = SilhouetteTerm.for_frame(views, points, p.voxel_size_m,
                                              p.arm_silhouette_weight)
        pose = best_arms(model, layout, voxels.em_points, voxels.em_weights, pose, p.gate,
                         p.arm_trunk_clearance_m, silhouette)
    # the start frame reports no EM shares (the tracker publishes zeros on it)
    fit = fitter.fit(voxels, pose, max(1, p.init_repeats - trials.repeats),
                     fixed_goals=trials.ankle_goals(best.forward, best.swapped),
                     final_estep=False)
    return AutomaticStart(model=model, layout=layout, fitter=fitter, fit=fit,
                          floor_z=est.floor_z, seated=trials.seated)
