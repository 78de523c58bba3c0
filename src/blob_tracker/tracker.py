"""The tracking algorithm of section III-C (steps i-iv), with what the paper leaves out.

Per frame (:meth:`Tracker.update`)::

    start pose  = motion-model prediction (or the last pose)
    blobs       = realigned to the start pose                  (eqs. 17, 18)
    arms        = each arm's best stock pose, if it explains the voxels better
    repeat `repeats` times:
        ii   EM of the blobs on the voxels near the skeleton    (blob_tracker.em)
        iii  goals from the blobs (Algorithm 2)                 (blob_tracker.goals)
             + CCD inverse kinematics, root included            (skeleton_ik.ccd, eqs. 14-16)
        iv   blobs realigned to the bones                       (eqs. 17, 18)
    fit quality = share of the voxel weight near the skeleton that the blobs explain

Beyond the paper (each switchable in :class:`TrackerParams`; ``docs/tracker_parameters.md``
gives the measured gain):

- EM runs on the voxels merged into 4 cm cells (``em_cell_m``, :func:`blob_tracker.em.bin_points`)
  and bounds every blob's axes by a multiple of its layout size (``max_sigma_scale``);
- before each frame's fit, each arm is scored against a few stock arm poses and starts from the
  best (``arm_hypotheses``, classification log-likelihood of the realigned blobs);
- the first ``calibration_frames`` frames after an automatic start measure the upper-arm and
  thigh lengths from the EM means, and the model is re-scaled once (subject dimensions);
- the start of a frame is the damped constant-velocity prediction (``motion_model``);
- the fit quality ignores a floor layer where shadows fuse into occupancy (``quality_floor_m``);
- the CCD solver's restart kicks come from a seeded generator: same input, same output.

Initialisation is the paper's saved pose and blob file (:meth:`Tracker.load_initial`, mechanism
(a)) or automatic (:mod:`blob_tracker.init`, mechanism (b)) on the first frame with a person.
When the fit quality stays below ``lost_threshold`` for ``lost_frames`` frames the track is
declared lost and re-initialised automatically on that frame (``reinitialised`` is True); the
frame reports ``'lost'`` when no person is found, and so do the next ones until one is.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from blob_tracker.blobs import (
    Blob,
    BlobLayout,
    check_points,
    default_layout,
    realign,
    sigmas_in_bone_frames,
)
from blob_tracker.em import (
    EMResult,
    bin_points,
    classification_log_likelihood,
    explained_share,
    outlier_log_density,
    run_em,
)
from blob_tracker.goals import bone_table, compute_goals
from blob_tracker.init import ankle_goals, estimate_person, start_pose
from blob_tracker.motion import ConstantVelocity
from blob_tracker.tracker_params import TrackerParams
from occ_msgs_py.fileio import read_yaml, write_text_atomic
from skeleton_ik import _kernels
from skeleton_ik.ccd import CCDSolver
from skeleton_ik.fk import FKResult, forward_kinematics, kernel_arrays
from skeleton_ik.model import SkeletonModel, load_model
from skeleton_ik.pose import Pose, load_pose, save_pose

__all__ = ['STATES', 'TrackResult', 'Tracker', 'TrackerParams', 'subject_model']

STATES = ('searching', 'tracking', 'lost')

#: Arm hypotheses of the per-arm check (``arm_hypotheses``): (shoulder flexion, abduction,
#: rotation, elbow flexion), rad: hanging, hanging with the elbow bent, reaching forward and
#: down, forward horizontal, swung back, raised to the side, hand in front of the chest or face.
ARM_HYPOTHESES = (
    (0.0, 0.2, 0.0, 0.15),
    (0.2, 0.2, 0.0, 1.3),
    (1.2, 0.2, 0.0, 0.3),
    (1.6, 0.1, 0.0, 0.1),
    (-0.5, 0.2, 0.0, 0.3),
    (0.0, 1.5, 0.0, 0.15),
    (0.6, 0.3, 0.3, 2.0),
)
#: Arm scales tried by the calibration's arm search, relative to the height-scaled model's arms.
ARM_SCALES = np.round(np.arange(0.75, 1.1501, 0.05), 2)
#: At most this many of the calibration frames (evenly spaced) are refitted per arm scale.
CALIBRATION_SEARCH_FRAMES = 5
#: Steps ii-iv per refit of the search (the tracking default is 4).
CALIBRATION_SEARCH_REPEATS = 2
_ARM_JOINTS = ('shoulder_flexion', 'shoulder_abduction', 'shoulder_rotation', 'elbow_flexion')
#: Leg joints exchanged between the sides by the initialisation's leg-swap trial (left and
#: right use mirrored conventions, so exchanging the angles mirrors the legs).
_LEG_JOINTS = ('hip_flexion', 'hip_abduction', 'hip_rotation', 'knee_flexion')


@dataclass(frozen=True, eq=False)
class TrackResult:
    """What the tracker reports for one frame.

    Attributes
    ----------
    stamp_ns : int
        The grid's stamp, ns.
    state : str
        ``'searching'`` (no person yet), ``'tracking'``, ``'lost'`` (re-initialising).
    pose : Pose or None
        Root and joint angles (None unless tracking).
    keypoints : ndarray, shape (15, 3) or None
        ``occ_msgs_py.topics.KEYPOINT_NAMES`` order, world, m.
    joint_positions : ndarray, shape (J + 1, 3) or None
        Root and every joint's end point, m (for drawing bones).
    bones : list of (ndarray (3,), ndarray (3,)) or None
        Start and end of every bone with a length, m.
    blobs : list of Blob or None
        The blobs realigned to the final pose (ellipsoid markers).
    fit_quality : float
        Share of the occupancy weight near the skeleton explained by the blobs, [0, 1].
    reinitialised : bool
        True on a frame where the model was (re)initialised.
    timings_ms : dict of str to float
        ``'em'``, ``'goals'``, ``'ik'``, ``'realign'``, ``'init'``, ``'total'``, ms.
    """

    stamp_ns: int
    state: str
    pose: Pose | None = None
    keypoints: np.ndarray | None = None
    joint_positions: np.ndarray | None = None
    bones: list | None = None
    blobs: list | None = None
    fit_quality: float = 0.0
    reinitialised: bool = False
    timings_ms: dict = field(default_factory=dict)


def subject_model(base: SkeletonModel, height_m: float, pelvis_keypoint_height: float,
                  pelvis_keypoint_back: float = 0.0) -> SkeletonModel:
    """The base model scaled to a subject of ``height_m``, pelvis keypoint moved (see params).

    The offsets are in the root frame (x forward, y left, z up at the start pose).
    """
    model = base.scaled(height_m)
    if 'pelvis' in model.keypoint_names and (pelvis_keypoint_height > 0
                                             or pelvis_keypoint_back > 0):
        k = model.keypoint_index('pelvis')
        offsets = np.array(model.keypoint_offsets)
        if model.keypoint_frames[k] == -1:
            offsets[k] = [-pelvis_keypoint_back * height_m, 0.0,
                          pelvis_keypoint_height * height_m]
            model = dataclasses.replace(model, keypoint_offsets=offsets)
    return model


def _drain(generator):
    """Run a generator to its end; its return value."""
    try:
        while True:
            next(generator)
    except StopIteration as stop:
        return stop.value


class _Timer:
    def __init__(self):
        self.ms: dict[str, float] = {}

    def add(self, key: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.ms[key] = self.ms.get(key, 0.0) + 1e3 * (t1 - t0)
        return t1


class Tracker:
    """Frame-by-frame tracker of one person in an occupancy grid.

    Parameters
    ----------
    params : TrackerParams, optional
    model : SkeletonModel, optional
        The skeleton; None loads the default adult model. Automatic initialisation scales it to
        the subject.
    """

    def __init__(self, params: TrackerParams | None = None, model: SkeletonModel | None = None):
        self.params = params if params is not None else TrackerParams()
        self.base_model = model if model is not None else load_model()
        self.state = 'searching'
        self.model: SkeletonModel | None = None
        self.layout: BlobLayout | None = None
        self.pose: Pose | None = None
        self._solver: CCDSolver | None = None
        self._bones = None
        self._motion: ConstantVelocity | None = None
        self._bad_frames = 0
        self._pending: tuple | None = None
        self._floor_z = 0.0
        self._binned = None

    # --- set-up -----------------------------------------------------------------------------
    def _install(self, model: SkeletonModel, layout: BlobLayout, pose: Pose) -> None:
        p = self.params
        self.model = model
        self.layout = layout
        self.pose = pose
        # seeded: the restart kicks are random, and a tracker must give the same output for
        # the same input (the first version used an unseeded solver)
        self._solver = CCDSolver(model, eta=p.eta, max_iterations=p.ccd_iterations,
                                 stall_iterations=max(5, p.ccd_iterations // 4),
                                 restarts=p.ccd_restarts, seed=0)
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
        self._motion = ConstantVelocity(model, p.motion_damping)
        self._motion.observe(pose)
        self._bad_frames = 0
        self._calib = {'arm': [], 'thigh': [], 'frames': []}

    def load_initial(self, pose_file: os.PathLike | str, blob_file: os.PathLike | str | None
                     = None) -> None:
        """The paper's initialisation (a): a saved pose and, optionally, a blob file.

        The blob file (written by :meth:`save_initial`) also holds the subject's bone lengths, so
        the pose is read against the subject's model; without it the default blobs of the base
        model are used. The next :meth:`update` tracks from this pose (no automatic start).
        """
        model = self.base_model
        layout = None
        if blob_file is not None:
            path = Path(blob_file)
            data = read_yaml(path, 'blob file')
            if not isinstance(data, dict):
                raise ValueError(f'{path}: expected a mapping at the top level')
            if 'height_m' in data:
                model = model.scaled(float(data['height_m']))
            if 'lengths' in data:
                if not isinstance(data['lengths'], dict):
                    raise ValueError(f'{path}: "lengths" must map joint names to metres')
                try:
                    model = model.with_bone_lengths(data['lengths'])
                except ValueError as exc:
                    raise ValueError(f'{path}: {exc}') from None
            model = subject_model(model, model.height_m, self.params.pelvis_keypoint_height,
                                  self.params.pelvis_keypoint_back)
            layout = BlobLayout.from_dict(data, model, source=str(path))
        pose = load_pose(pose_file, model)
        measured = blob_file is not None and 'lengths' in data
        if layout is None:
            layout = default_layout(model)
        self._install(model, layout, pose)
        if measured:
            self._calib = None          # the blob file holds the subject's bone lengths
        self.state = 'tracking'
        self._pending = ('loaded',)

    def save_initial(self, pose_file: os.PathLike | str, blob_file: os.PathLike | str) -> None:
        """Write the pose and blobs (and the subject's dimensions) for :meth:`load_initial`."""
        if self.pose is None or self.model is None or self.layout is None:
            raise ValueError('nothing to save: the tracker has no pose yet')
        save_pose(pose_file, self.pose, self.model)
        data = {'height_m': self.model.height_m,
                'lengths': {n: float(v) for n, v in zip(self.model.joint_names,
                                                         self.model.lengths, strict=True)}}
        data.update(self.layout.to_dict(self.model))
        write_text_atomic(blob_file,
                          '# occ_mocap blob file: subject height and bone lengths (m), blobs '
                          '(attach point in the bone frame, axis sigmas, m)\n'
                          + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))

    def reset(self) -> None:
        """Forget the person: the next frame initialises automatically."""
        self.state = 'searching'
        self.model = self.layout = self.pose = None
        self._pending = None

    # --- the fit ----------------------------------------------------------------------------
    def _em(self, points, weights, means, covs, min_voxels=None) -> EMResult:
        p = self.params
        return run_em(points, weights, means, covs, e_step=p.e_step, iterations=p.em_iterations,
                      min_voxels=p.min_voxels if min_voxels is None else min_voxels,
                      min_sigma=p.min_sigma_m, gate=p.gate,
                      max_sigmas=None if p.max_sigma_scale <= 0 else
                      p.max_sigma_scale * self.layout.sigmas)

    def _fit(self, points, weights, pose: Pose, repeats: int, timer: _Timer, fixed_goals=None):
        """Steps ii-iv ``repeats`` times from ``pose``; returns (pose, fk, means, covs, em).

        ``fixed_goals`` ``(frames, positions, weights)`` join every repeat's goals (the ankle
        goals of the automatic initialisation).
        """
        p = self.params
        t = time.perf_counter()
        fk = forward_kinematics(self.model, pose)
        means, covs = realign(self.layout, fk.pivot_positions, fk.joint_rotations)
        t = timer.add('realign', t)
        min_voxels = p.min_voxels
        if p.em_cell_m > 0 and points.shape[0]:
            n = points.shape[0]
            points, weights = self._bin(points, weights)
            min_voxels = p.min_voxels * points.shape[0] / n
            t = timer.add('bin', t)
        em = None
        for _ in range(repeats):
            em = self._em(points, weights, means, covs, min_voxels)
            t = timer.add('em', t)
            end_goals = None
            if p.end_goal_weight > 0:
                k, f, off = self._ends
                use = em.updated[k]
                R = fk.joint_rotations[f[use]]
                end_goals = (f[use], em.means[k[use]] - np.einsum('kij,kj->ki', R, off[use]),
                             np.full(int(np.sum(use)), p.end_goal_weight))
            if fixed_goals is not None:
                end_goals = fixed_goals if end_goals is None else tuple(
                    np.concatenate([a, b]) for a, b in zip(end_goals, fixed_goals, strict=True))
            goals = compute_goals(self.model, self._bones, fk.joint_positions, em.means,
                                  em.covs, em.updated, axis_blobs=self._axis_blobs,
                                  min_axis_ratio=p.goal_min_axis_ratio,
                                  along_gain=p.goal_along_gain, tol_m=p.goal_tol_m,
                                  max_iterations=p.goal_iterations, end_goals=end_goals)
            t = timer.add('goals', t)
            if goals.keys:
                ik = self._solver.solve(pose, goals.as_dict(), weights=goals.weights,
                                        solve_root=True)
                pose = ik.pose
            t = timer.add('ik', t)
            fk = forward_kinematics(self.model, pose)
            means, covs = realign(self.layout, fk.pivot_positions, fk.joint_rotations)
            t = timer.add('realign', t)
        return pose, fk, means, covs, em

    _CALIBRATION = (
        ('arm', 'upper_arm', 'shoulder_rotation', ('shoulder_rotation', 'elbow_flexion')),
        ('thigh', 'thigh', 'hip_rotation', ('hip_rotation',)),
    )

    @classmethod
    def _rescaled(cls, model: SkeletonModel, layout: BlobLayout, ratios: dict):
        """``(model, layout)`` with the limbs of ``_CALIBRATION`` scaled by ``ratios[key]``.

        The bone blobs stretch with their bone (attachment point and along-bone sigma); an
        absorber past a bone's end (a hand) moves with the end. Returns the new lengths too.
        """
        lengths = {}
        sigmas = np.array(layout.sigmas)
        attach = np.array(layout.attach)
        for key, _blob, _joint, joints in cls._CALIBRATION:
            if key not in ratios:
                continue
            ratio = float(ratios[key])
            for side in 'lr':
                for jn in joints:
                    j = model.joint_index(f'{side}_{jn}')
                    lengths[model.joint_names[j]] = ratio * model.lengths[j]
                    for k in np.flatnonzero(layout.joints == j):
                        if layout.roles[k] == 'bone':
                            sigmas[k, 0] *= ratio
                            attach[k, 0] *= ratio
                        else:        # an absorber past the bone's end moves with the end
                            attach[k, 0] += (ratio - 1.0) * model.lengths[j]
        return (model.with_bone_lengths(lengths), layout.replace(sigmas=sigmas, attach=attach),
                lengths)

    def _arm_search(self, frames):
        """The arm scale whose fits explain the calibration frames best.

        A generator: each ``next()`` evaluates one candidate of ``ARM_SCALES``; the last one
        returns the measured ratio (``StopIteration.value``), so that the search can run one
        scale per tracked frame (``calibration_spread``) or all at once (:func:`_drain`).

        Each candidate scales both arms (upper arm and forearm); up to
        ``CALIBRATION_SEARCH_FRAMES`` of the stored frames (evenly spaced) are fitted again from
        their tracked poses (steps ii-iv, ``CALIBRATION_SEARCH_REPEATS`` times) with the scaled
        model, and the classification log-likelihood of the realigned blobs (fixed sizes, the
        score of the arm hypotheses) is summed over the frames. The best candidate, refined by a
        parabola through it and its neighbours, is the measured ratio. Unlike the blob means,
        fixed-size blobs cannot stretch along a straight arm to hide a wrong length: an arm too
        long puts its forearm and hand blobs in empty space or bent out of the arm's voxels, one
        too short leaves the hand's voxels to the outlier class.
        """
        p = self.params
        if len(frames) > CALIBRATION_SEARCH_FRAMES:
            pick = np.linspace(0, len(frames) - 1, CALIBRATION_SEARCH_FRAMES).round().astype(int)
            frames = [frames[i] for i in pick]
        model0, layout0 = self.model, self.layout
        scores = []
        for n, scale in enumerate(ARM_SCALES):
            if n:
                yield
            model, layout, _ = self._rescaled(model0, layout0, {'arm': scale})
            probe = Tracker(self.params, self.base_model)
            probe._install(model, layout, frames[0][2])
            total = 0.0
            for points, weights, pose in frames:
                probe._binned = None
                _, _, means, covs, _ = probe._fit(points, weights, pose,
                                                  CALIBRATION_SEARCH_REPEATS, _Timer())
                bp, bw = probe._bin(points, weights) if p.em_cell_m > 0 else (points, weights)
                total += classification_log_likelihood(bp, bw, means, covs,
                                                       outlier_log_density(covs, p.gate))
            scores.append(total)
        i = int(np.argmax(scores))
        best = float(ARM_SCALES[i])
        if 0 < i < len(ARM_SCALES) - 1:
            a, b, c = scores[i - 1], scores[i], scores[i + 1]
            curve = a - 2.0 * b + c
            if curve < 0:
                step = float(ARM_SCALES[i + 1] - ARM_SCALES[i])
                best += step * float(np.clip(0.5 * (a - c) / curve, -0.5, 0.5))
        return best

    def _calibrate(self, fk: FKResult, em: EMResult, points, weights) -> None:
        """Subject calibration (``calibration_frames``): collect, then re-scale the limbs once.

        Thighs: a blob's mean sits half-way along its bone (eq. 17 with ``alpha = l / 2``), so
        twice the distance from the bone's pivot to the EM mean measures the subject's bone
        (the thigh's pivot hangs on the pelvis, which the trunk blobs place well). Arms: the scale
        search of :meth:`_arm_search` (the blob means cannot see a wrong length on a straight
        arm); the forearm follows the upper arm.
        """
        p = self.params
        if p.calibration_frames <= 0:
            self._calib = None
            return
        search = self._calib.get('search')
        if search is not None:          # the arm search, one scale per frame
            try:
                next(search)
            except StopIteration as stop:
                self._finish_calibration(self._calib['ratios'], stop.value)
            return
        model, layout = self.model, self.layout
        for key, blob, joint, _ in self._CALIBRATION:
            for side in 'lr':
                k = layout.names.index(f'{side}_{blob}')
                j = model.joint_index(f'{side}_{joint}')
                if em.updated[k] and model.lengths[j] > 0:
                    d = np.linalg.norm(em.means[k] - fk.pivot_positions[j + 1])
                    self._calib[key].append(2.0 * d / model.lengths[j])
        self._calib['frames'].append((points, weights, self.pose))
        if min(len(self._calib[key]) for key, *_ in self._CALIBRATION) < 2 * p.calibration_frames:
            return
        ratios = {key: float(np.median(self._calib[key])) for key, *_ in self._CALIBRATION}
        search = self._arm_search(self._calib['frames'])
        if p.calibration_spread:
            self._calib['search'], self._calib['ratios'] = search, ratios
            return
        self._finish_calibration(ratios, _drain(search))

    def _finish_calibration(self, ratios: dict, arm: float) -> None:
        """Re-scale the model once with the measured ratios (``arm``: the arm's)."""
        ratios = dict(ratios, arm=arm)
        ratios = {k: float(np.clip(v, 0.75, 1.25)) for k, v in ratios.items()}
        new_model, new_layout, _ = self._rescaled(self.model, self.layout, ratios)
        self._install(new_model, new_layout, self.pose)
        self._calib = None

    def _quality(self, points, weights, means, covs) -> float:
        """Fit quality: explained share of the weight above the floor layer (see params)."""
        p = self.params
        if p.quality_floor_m > 0 and points.shape[0]:
            keep = points[:, 2] >= self._floor_z + p.quality_floor_m
            points, weights = points[keep], weights[keep]
        if not weights.size or np.sum(weights) < p.min_voxels:
            return 0.0
        return explained_share(points, weights, means, covs, p.gate)

    def _bin(self, points, weights):
        """``bin_points`` at ``em_cell_m``, computed once per voxel array (the arm check and the
        fit of a frame share it)."""
        cached = self._binned
        if cached is not None and cached[0] is points and cached[1] is weights:
            return cached[2], cached[3]
        bp, bw, _ = bin_points(points, weights, self.params.em_cell_m)
        self._binned = (points, weights, bp, bw)
        return bp, bw

    def _check_arms(self, points, weights, pose: Pose) -> Pose:
        """Per-arm hypothesis test (``arm_hypotheses``): the pose with each arm at its best."""
        p = self.params
        if points.shape[0] == 0:
            return pose
        if p.em_cell_m > 0:
            points, weights = self._bin(points, weights)
        model = self.model
        fk0 = forward_kinematics(model, pose)
        means, covs = realign(self.layout, fk0.pivot_positions, fk0.joint_rotations)
        log_c = outlier_log_density(covs, p.gate)
        # each arm is scored on its own against the start pose (the other arm as it is), and the
        # winners are combined: the result does not depend on which arm is tested first
        angles = np.array(pose.angles)
        scale = model.height_m / 1.75
        k = kernel_arrays(model)
        n = model.num_joints
        pos, rot, piv = np.empty((n + 1, 3)), np.empty((n + 1, 3, 3)), np.empty((n + 1, 3))
        root_t = np.ascontiguousarray(pose.root_translation, dtype=float)
        root_R = np.ascontiguousarray(pose.root_rotation, dtype=float)
        inv_sig2 = self.layout.sigmas ** -2.0
        logdets = np.sum(np.log(self.layout.sigmas ** 2), axis=1)
        for side in 'lr':
            idx = [model.joint_index(f'{side}_{j}') for j in _ARM_JOINTS]
            # only the voxels within the arm's reach (plus a hand and a margin) can change
            # their blob between the hypotheses: score on them alone (about 3x fewer)
            shoulder = fk0.pivot_positions[idx[0] + 1]
            reach = float(model.lengths[idx[2]] + model.lengths[idx[3]]) + 0.25 * scale
            near = np.sum((points - shoulder) ** 2, axis=1) <= reach * reach
            pts, w = points[near], weights[near]
            best = classification_log_likelihood(pts, w, means, covs, log_c)
            choice = None
            for hyp in ARM_HYPOTHESES:
                trial_angles = np.array(pose.angles)
                trial_angles[idx] = hyp
                # forward kinematics (eqs. 11-13) straight from skeleton_ik's kernel: a Pose per
                # hypothesis would re-validate the root rotation every time
                _kernels.fk_matrix(k.parents, k.order, k.axes, k.lengths, k.offsets, k.rests,
                                   k.has_rest, root_t, root_R, model.clamp(trial_angles),
                                   pos, rot, piv)
                m, _ = realign(self.layout, piv, rot)
                R = rot[self.layout.joints + 1]
                inv = np.einsum('kij,kj,klj->kil', R, inv_sig2, R)      # eq. 18 inverted
                score = classification_log_likelihood(pts, w, m, None, log_c, (inv, logdets))
                if score > best:
                    best, choice = score, hyp
            if choice is not None:
                angles[idx] = choice
        return pose.replace(angles=model.clamp(angles))

    def _initialise(self, points, weights, timer: _Timer) -> bool:
        """Automatic initialisation (mechanism (b), :mod:`blob_tracker.init`)."""
        p = self.params
        t = time.perf_counter()
        est = estimate_person(points, weights, p.voxel_size_m, p.cluster_cell_m,
                              p.min_person_height_m)
        if est is None:
            timer.add('init', t)
            return False
        model = subject_model(self.base_model, est.height_m, p.pelvis_keypoint_height,
                              p.pelvis_keypoint_back)
        layout = default_layout(model)
        self._floor_z = est.floor_z
        pts, w = points[est.mask], weights[est.mask]
        sub = _Timer()
        half = max(1, p.init_repeats // 2)
        # The facing estimate can be a quarter or half turn off (arms or a fat visual hull widen
        # the shoulder band the wrong way): fit from the four quarter turns and keep the fit
        # whose skeleton-bound blobs explain the voxels best (hard-assignment log-likelihood).
        def feet(forward, swapped=False):
            # the ankles stand on the feet found on the floor (init_ankle_goal_weight)
            if p.init_ankle_goal_weight <= 0:
                return None
            found = ankle_goals(points, est, forward)
            if not found:
                return None
            names = [n.replace('ankle', 'knee_flexion') for n in found]
            if swapped:
                names = [{'l': 'r', 'r': 'l'}[n[0]] + n[1:] for n in names]
            return (np.array([model.joint_index(n) + 1 for n in names], dtype=np.int64),
                    np.array(list(found.values())),
                    np.full(len(found), p.init_ankle_goal_weight))

        def attempt(forward, arms, pose=None, swapped=False):
            turned = dataclasses.replace(est, forward=forward)
            if pose is None:
                pose = start_pose(model, turned, arm_abduction=arms)
            self._install(model, layout, pose)
            fit = self._fit(pts, w, self.pose, half, sub, feet(forward, swapped))
            _, _, means, covs, _ = fit
            score = run_em(pts, w, means, covs, e_step='hard', iterations=1,
                           gate=p.gate).log_likelihoods[0]
            return score, fit, forward, arms, swapped

        best = None
        f = est.forward
        for quarter in range(4 if p.init_facings else 1):
            c, s_ = math.cos(quarter * math.pi / 2), math.sin(quarter * math.pi / 2)
            forward = np.array([c * f[0] - s_ * f[1], s_ * f[0] + c * f[1], 0.0])
            trial = attempt(forward, (0.25, 0.25))
            if best is None or trial[0] > best[0]:
                best = trial
        if p.init_raised_arms:
            for arms in ((1.5, 0.25), (0.25, 1.5), (1.5, 1.5)):
                trial = attempt(best[2], arms)
                if trial[0] > best[0]:
                    best = trial
        if p.init_swap_legs:
            # a lunge or a crossed stance: the fit can end with the legs exchanged, both
            # legs in a leg's voxels; try the fitted pose with the legs' angles exchanged
            angles = np.array(best[1][0].angles)
            for jn in _LEG_JOINTS:
                i, k = model.joint_index(f'l_{jn}'), model.joint_index(f'r_{jn}')
                angles[[i, k]] = angles[[k, i]]
            trial = attempt(best[2], best[3], best[1][0].replace(angles=model.clamp(angles)),
                            swapped=True)
            if trial[0] > best[0]:
                best = trial
        pose, fk, means, covs, em = best[1]
        self.pose = pose
        if p.estimate_blob_sizes and em is not None:
            R = fk.joint_rotations[layout.joints + 1]
            measured = sigmas_in_bone_frames(em.covs, R)
            prior = layout.sigmas
            sig = np.where(em.updated[:, None], np.clip(measured, 0.6 * prior, 1.6 * prior),
                           prior)
            self.layout = layout = layout.replace(sigmas=sig)
        if p.arm_hypotheses:
            pose = self._check_arms(pts, w, pose)
        pose, fk, means, covs, em = self._fit(pts, w, pose, max(1, p.init_repeats - half), sub,
                                              feet(best[2], best[4]))
        self.pose = pose
        self._motion.reset()
        self._motion.observe(pose)
        timer.add('init', t)
        return True

    def _crop(self, points, weights, fk: FKResult):
        if points.shape[0] == 0:
            return points, weights
        m = self.params.crop_margin_m
        lo = fk.joint_positions.min(axis=0) - m
        hi = fk.joint_positions.max(axis=0) + m
        keep = np.all((points >= lo) & (points <= hi), axis=1)
        return points[keep], weights[keep]

    # --- per frame --------------------------------------------------------------------------
    def update(self, points, weights, stamp_ns: int) -> TrackResult:
        """Track one frame.

        Parameters
        ----------
        points : array-like, shape (N, 3)
            Occupied voxel centres, world, m (N may be 0).
        weights : array-like, shape (N,)
            Occupancy probabilities in [0, 1].
        stamp_ns : int
            The grid's stamp, ns.

        Returns
        -------
        TrackResult
            Never raises on data (an empty or odd grid gives ``'searching'`` / ``'lost'``);
            malformed arrays (wrong shapes, NaN, weights outside [0, 1]) raise ``ValueError``.
        """
        t_start = time.perf_counter()
        timer = _Timer()
        self._binned = None
        points, weights = check_points(points, weights)
        keep = weights >= self.params.occupancy_threshold
        points, weights = points[keep], weights[keep]
        reinit = False
        if self._pending is not None:
            reinit = True
            self._pending = None
        if self.pose is None:
            if not self._initialise(points, weights, timer):
                state = 'searching' if self.state == 'searching' else 'lost'
                self.state = state
                return self._result(stamp_ns, state, None, None, None, 0.0, False, timer,
                                    t_start)
            reinit = True
            self.state = 'tracking'
            fk = forward_kinematics(self.model, self.pose)
            means, covs = realign(self.layout, fk.pivot_positions, fk.joint_rotations)
            mix = None
            crop_p, crop_w = self._crop(points, weights, fk)
        else:
            start = self.pose
            if self.params.motion_model:
                start = self._motion.predict() or self.pose
            fk0 = forward_kinematics(self.model, start)
            crop_p, crop_w = self._crop(points, weights, fk0)
            if self.params.arm_hypotheses:
                t = time.perf_counter()
                start = self._check_arms(crop_p, crop_w, start)
                timer.add('arms', t)
            pose, fk, means, covs, em = self._fit(crop_p, crop_w, start, self.params.repeats,
                                                  timer)
            mix = em.mix if em is not None else None
            self.pose = pose
            self._motion.observe(pose)
            if self._calib is not None and em is not None:
                t = time.perf_counter()
                self._calibrate(fk, em, crop_p, crop_w)
                timer.add('calib', t)
        t = time.perf_counter()
        quality = self._quality(crop_p, crop_w, means, covs)
        timer.add('quality', t)
        state = 'tracking'
        if quality < self.params.lost_threshold:
            self._bad_frames += 1
            if self._bad_frames >= self.params.lost_frames:
                # lost: re-initialise on this very frame; report 'lost' only if that fails
                self.state = 'lost'
                self.pose = None
                if not self._initialise(points, weights, timer):
                    return self._result(stamp_ns, 'lost', None, None, None, quality, reinit,
                                        timer, t_start)
                self.state = 'tracking'
                fk = forward_kinematics(self.model, self.pose)
                means, covs = realign(self.layout, fk.pivot_positions, fk.joint_rotations)
                crop_p, crop_w = self._crop(points, weights, fk)
                quality = self._quality(crop_p, crop_w, means, covs)
                return self._result(stamp_ns, 'tracking', fk, means, covs, quality, True,
                                    timer, t_start)
        else:
            self._bad_frames = 0
        return self._result(stamp_ns, state, fk, means, covs, quality, reinit, timer, t_start,
                             mix)

    def _result(self, stamp_ns, state, fk, means, covs, quality, reinit, timer, t_start,
                mix=None) -> TrackResult:
        timer.ms['total'] = 1e3 * (time.perf_counter() - t_start)
        for key in ('em', 'goals', 'ik', 'realign', 'init', 'quality'):
            timer.ms.setdefault(key, 0.0)
        if fk is None:
            return TrackResult(stamp_ns=int(stamp_ns), state=state, fit_quality=float(quality),
                               reinitialised=bool(reinit), timings_ms=dict(timer.ms))
        segs = fk.bone_segments()
        bones = [(s.copy(), e.copy()) for s, e in zip(segs.start, segs.end, strict=True)]
        if mix is None:
            mix = np.zeros(self.layout.num_blobs)
        blobs = [Blob(name=n, mean=m.copy(), cov=c.copy(), weight=float(x))
                 for n, m, c, x in zip(self.layout.names, means, covs, mix, strict=True)]
        return TrackResult(stamp_ns=int(stamp_ns), state=state, pose=self.pose,
                           keypoints=fk.keypoints(), joint_positions=fk.joint_positions.copy(),
                           bones=bones, blobs=blobs, fit_quality=float(quality),
                           reinitialised=bool(reinit), timings_ms=dict(timer.ms))
