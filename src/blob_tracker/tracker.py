"""The tracking algorithm of section III-C (steps i-iv), with what the paper leaves out.

Per frame (:meth:`Tracker.update`)::

    start pose  = motion-model prediction (or the last pose)
    arms        = each arm's best stock pose, if it explains the voxels better (blob_tracker.arms)
    fit         = steps ii-iv `repeats` times                   (blob_tracker.fit)
                  (and from each limb probe: the best fit goes on, Fitter.fit_probes)
        blobs realigned to the start pose                       (eqs. 17, 18)
        ii   EM of the blobs on the voxels near the skeleton    (blob_tracker.em)
        iii  goals from the blobs (Algorithm 2)                 (blob_tracker.goals)
             + CCD inverse kinematics, root included            (skeleton_ik.ccd, eqs. 14-16)
        iv   blobs realigned to the bones                       (eqs. 17, 18)
    fit quality = share of the voxel weight near the skeleton that the blobs explain

Beyond the paper (each switchable in :class:`TrackerParams`, all off with ``method: paper``;
``docs/tracker_parameters.md`` gives the measured gain):

- EM runs on the voxels merged into 4 cm cells (``em_cell_m``, :func:`blob_tracker.em.bin_points`)
  and bounds every blob's axes by a multiple of its layout size (``max_sigma_scale``);
- before each frame's fit, each arm is scored against a few stock arm poses and starts from the
  best (``arm_hypotheses``, classification log-likelihood of the realigned blobs); a forearm
  inside the trunk never wins (``arm_trunk_clearance_m``); given the cameras
  (:meth:`Tracker.set_cameras`), each arm pose's score also counts the silhouette pixels it
  explains (``arm_silhouette_weight``, :mod:`blob_tracker.silhouette`);
- limb probes: the frame is also fitted from each arm's runner-up of that check (and with
  ``probe_legs`` from each leg with its knee straight; where the legs cross, both uncrossed:
  ``probe_crossed_legs``), and the fit whose blobs explain the voxels best goes on
  (``probe_repeats``, :meth:`blob_tracker.fit.Fitter.fit_probes`);
- the first ``calibration_frames`` frames after a start measure the arm (and where an elbow
  bends, its upper arm: ``calibration_elbows``), the thighs and, where a foot stands on the
  floor, the shanks (``calibration_shanks``), and the shoulders' height and depth where the
  upper-arm blob axes meet (``calibration_shoulder_axes``), and the model is re-scaled once
  (subject dimensions, :mod:`blob_tracker.calibration`; :attr:`Tracker.subject`);
- the start of a frame is the damped constant-velocity prediction (``motion_model``);
- the published pose is the fitted poses' causal alpha-beta filter, of their keypoints
  (``pose_filter``, ``filter_space``, :mod:`blob_tracker.smoothing`); the fit goes on from the
  fit;
- the fit quality ignores a floor layer where shadows fuse into occupancy (``quality_floor_m``);
- the CCD solver's restart kicks come from a seeded generator: same input, same output.

Initialisation is the paper's saved pose and blob file (:meth:`Tracker.load_initial`, mechanism
(a)) or automatic (:mod:`blob_tracker.init` and :mod:`blob_tracker.startup`, mechanism (b)) on
the first frame with a person. When the fit quality stays below ``lost_threshold`` for
``lost_frames`` frames the track is declared lost and re-initialised automatically on that frame
(``reinitialised`` is True); the frame reports ``'lost'`` when no person is found, and so do the
next ones until one is.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from blob_tracker.arms import ARM_HYPOTHESES, ArmCheck, check_arms
from blob_tracker.blobs import Blob, BlobLayout, check_points, default_layout, in_box
from blob_tracker.calibration import ARM_SCALES, CalibratedSubject, SubjectCalibration
from blob_tracker.em import explained_share
from blob_tracker.fit import FitResult, Fitter, FrameVoxels, StageTimer
from blob_tracker.init import subject_model
from blob_tracker.motion import ConstantVelocity
from blob_tracker.silhouette import SilhouetteTerm, Views
from blob_tracker.smoothing import KeypointFilter, PoseFilter, make_filter
from blob_tracker.startup import automatic_start
from blob_tracker.tracker_params import TrackerParams
from occ_msgs_py.fileio import read_yaml, write_text_atomic
from skeleton_ik.fk import FKResult, forward_kinematics
from skeleton_ik.model import SkeletonModel, load_model
from skeleton_ik.pose import Pose, load_pose, save_pose

__all__ = ['ARM_HYPOTHESES', 'ARM_SCALES', 'STATES', 'TrackResult', 'Tracker', 'TrackerParams',
           'subject_model']

STATES = ('searching', 'tracking', 'lost')
#: Tracked frames after each start whose inverse kinematics minimises the worst goal's distance
#: whatever ``ccd_residual_power`` says. A mean of the goal distances holds a pose where it is:
#: it steadies the track, and it also keeps a start that is wrong (the body turned a quarter,
#: a leg swapped) where the worst goal would have pulled it out within a few frames (measured
#: in docs/tracker_parameters.md, ``ccd_residual_power``).
WORST_GOAL_FRAMES = 10
#: Tracked frames after an automatic start that keep to the model's ``start_limits`` (a
#: walker's hips) before ``full_range`` lets the joints use their whole ``limits`` (a dancer's).
#: As with the worst goal, the narrower range makes a wrong start fit badly, so that it is
#: declared lost and started again; in the whole range a wrong start (a leg turned out and
#: folded) explains the voxels well enough to be kept (docs/tracker_parameters.md,
#: ``full_range``).
FULL_RANGE_FRAMES = WORST_GOAL_FRAMES
#: The joints ``ccd_spine_stiffness`` pulls toward upright in a tracked frame: the lumbar
#: flexion, the lateral bend and the axial twist. The root's roll, pitch and yaw and these three
#: are nearly interchangeable for the blobs (a pelvis rolled 20 deg with the spine bent back the
#: other way fits the grid about as well as an upright one), so without a pull the pelvis drifts
#: where the blob competition at the hips pushes it (docs/tracker_parameters.md,
#: ``ccd_spine_stiffness``). Not in the automatic start, whose choice among its trial poses it
#: upset (flipped starts), nor in the calibration's refits.
SPINE_JOINTS = ('spine_1', 'spine_2', 'spine_3')
#: The joints of one leg a leg probe sets (``probe_legs``), and the knee flexion it sets, rad:
#: the start's hip angles with the knee straight (a flexed knee the fit cannot leave is the
#: legs' lock-in: on CMU 131_01 a knee folded 90 deg after a kick, the foot at hip height, for
#: the last 50 frames, whatever the seed).
LEG_JOINTS = ('hip_flexion', 'hip_abduction', 'hip_rotation', 'knee_flexion')
STRAIGHT_KNEE_RAD = 0.05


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
        Root and joint angles (None unless tracking): the published pose, i.e. the frame's fit
        through the pose filter when ``pose_filter`` is on (:attr:`Tracker.pose` is the fit).
    keypoints : ndarray, shape (15, 3) or None
        ``occ_msgs_py.topics.KEYPOINT_NAMES`` order, world, m, of ``pose``.
    joint_positions : ndarray, shape (J + 1, 3) or None
        Root and every joint's end point of ``pose``, m (for drawing bones).
    bones : list of (ndarray (3,), ndarray (3,)) or None
        Start and end of every bone with a length, m, of ``pose``.
    blobs : list of Blob or None
        The blobs realigned to the frame's fit (ellipsoid markers).
    fit_quality : float
        Share of the occupancy weight near the skeleton explained by the blobs, [0, 1].
    reinitialised : bool
        True on a frame where the model was (re)initialised.
    timings_ms : dict of str to float
        ``'em'``, ``'goals'``, ``'ik'``, ``'realign'``, ``'init'``, ``'quality'``, ``'total'``
        and, on frames where they ran, ``'bin'``, ``'arms'``, ``'probes'`` (the limb probes'
        scoring; their fits are in ``'em'``, ``'goals'`` and ``'ik'``), ``'calib'``, ms.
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


def straight_leg_probes(model: SkeletonModel, pose: Pose) -> list:
    """Each leg of ``pose`` with its knee straight (:data:`STRAIGHT_KNEE_RAD`), as
    :meth:`blob_tracker.fit.Fitter.fit_probes` takes its probes."""
    probes = []
    for side in 'lr':
        joints = np.array([model.joint_index(f'{side}_{j}') for j in LEG_JOINTS])
        angles = np.array(pose.angles)[joints]
        angles[-1] = STRAIGHT_KNEE_RAD
        probes.append((joints, angles))
    return probes


#: Both hips adducted beyond this, rad (toward the other leg: each thigh crosses under the
#: body), are crossed legs (``probe_crossed_legs``). A walker's hips adduct 5-10 deg; the wrong
#: starts that kept both legs 300-500 mm off for a whole sequence had both at their limit (0.5).
CROSSED_ADDUCTION_RAD = 0.35
#: The joints of each leg the crossed legs' probe sets, and their angles, rad: the hip's
#: abduction and rotation at zero, the knee straight (the hip's flexion stays). With the knees
#: as they were, one of the three wrong starts stayed wrong (``td2`` seed 9: its legs bent).
UNCROSSED_LEG = (('hip_abduction', 0.0), ('hip_rotation', 0.0),
                 ('knee_flexion', STRAIGHT_KNEE_RAD))


def crossed_leg_probes(model: SkeletonModel, pose: Pose) -> list:
    """Where both legs of ``pose`` cross (both hips adducted beyond
    :data:`CROSSED_ADDUCTION_RAD`), one probe with both legs uncrossed (:data:`UNCROSSED_LEG`),
    as :meth:`blob_tracker.fit.Fitter.fit_probes` takes its probes; else none."""
    angles = np.asarray(pose.angles)
    if not all(angles[model.joint_index(f'{side}_hip_abduction')] < -CROSSED_ADDUCTION_RAD
               for side in 'lr'):
        return []
    joints = np.array([model.joint_index(f'{side}_{j}') for side in 'lr'
                       for j, _ in UNCROSSED_LEG])
    return [(joints, np.array([a for _side in 'lr' for _, a in UNCROSSED_LEG]))]


class Tracker:
    """Frame-by-frame tracker of one person in an occupancy grid.

    Parameters
    ----------
    params : TrackerParams, optional
    model : SkeletonModel, optional
        The skeleton; None loads the default adult model. Automatic initialisation scales it to
        the subject.

    Attributes
    ----------
    state : str
        One of :data:`STATES`, as reported by the latest frame.
    model : SkeletonModel or None
        The subject's skeleton (None before the first start).
    layout : BlobLayout or None
        Its blobs.
    pose : Pose or None
        The latest fitted pose (None while searching or lost); the next frame starts from it.
    """

    def __init__(self, params: TrackerParams | None = None, model: SkeletonModel | None = None):
        # method: paper replaces the additions' fields by the paper's choices, once, here
        self.params = (params if params is not None else TrackerParams()).resolved()
        self.base_model = model if model is not None else load_model()
        self.state = 'searching'
        self.model: SkeletonModel | None = None
        self.layout: BlobLayout | None = None
        self.pose: Pose | None = None
        self._fitter: Fitter | None = None
        self._motion: ConstantVelocity | None = None
        self._calibration: SubjectCalibration | None = None
        self._filter: KeypointFilter | PoseFilter | None = None
        self._published: Pose | None = None
        self._bad_frames = 0
        self._tracked = 0           # frames tracked since the last start (WORST_GOAL_FRAMES)
        self._open = False          # whether the joints have their whole range (full_range)
        self._stiffness: np.ndarray | None = None     # per joint, set by _install
        self._loaded = False
        self._floor_z = 0.0
        #: The cameras' views for the arm check's silhouette term (:meth:`set_cameras`; None:
        #: the term is off).
        self.views: Views | None = None
        #: How the track last started: ``'standing'`` or ``'seated'`` (the automatic start's
        #: winning trials, ``init_seated``), ``'loaded'`` (``load_initial``), '' before any.
        self.start_kind = ''
        #: The last calibration's re-scaled subject (its ``ratios``: each measured limb against
        #: the height-scaled model); None before the calibration of this track ends.
        self.subject: CalibratedSubject | None = None

    @property
    def calibrating(self) -> bool:
        """True while the subject calibration measures or searches (``calibration_frames``)."""
        return self._calibration is not None

    # --- set-up -----------------------------------------------------------------------------
    def set_cameras(self, cameras) -> None:
        """The cameras whose images the grid was fused from (``CameraModel``-like, see
        :mod:`blob_tracker.silhouette`), for the arm check's silhouette term
        (``arm_silhouette_weight``); empty or None turns it off. ValueError names a camera
        that cannot be rendered."""
        cameras = list(cameras or [])
        self.views = Views.from_cameras(cameras) if cameras else None

    def _install(self, model: SkeletonModel, layout: BlobLayout, pose: Pose,
                 fitter: Fitter | None = None, calibrate: bool = True,
                 keep_filter: bool = False, open_range: bool = False) -> None:
        """Track ``model`` and ``layout`` from ``pose`` (a new fitter unless one is given); the
        published pose starts again from ``pose`` unless ``keep_filter`` (the calibration's
        re-scaled model of the same subject). A new start keeps to the model's
        ``start_limits`` until :meth:`_open_range`, or opens the range at once with
        ``open_range`` (and ``full_range``); the calibration's model gets the range the track
        has."""
        p = self.params
        if not keep_filter:
            self._open = open_range and p.full_range
        limits = self.base_model.limits if self._open else model.start_limits
        model = model.with_limits(limits)
        if fitter is not None and not np.array_equal(fitter.model.limits, limits):
            fitter = fitter.with_limits(limits)
        self.model = model
        self.layout = layout
        self.pose = pose
        self._fitter = fitter if fitter is not None else Fitter(p, model, layout)
        self._stiffness = np.zeros(model.num_joints)
        if p.ccd_spine_stiffness > 0.0:
            self._stiffness[[model.joint_index(j) for j in SPINE_JOINTS]] = p.ccd_spine_stiffness
        self._motion = ConstantVelocity(model, p.motion_damping, p.motion_angles)
        self._motion.observe(pose)
        if keep_filter and self._filter is not None:
            self._filter.model = model
        else:
            self._filter = make_filter(p.filter_space, model, p.filter_alpha, p.filter_beta)
            self._published = self._filter.update(pose)
            self._tracked = 0       # a new start (the automatic one or a loaded pose)
        self._bad_frames = 0
        if calibrate:
            self.subject = None
        self._calibration = (SubjectCalibration(p, model, layout)
                             if calibrate and p.calibration_frames > 0 else None)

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
        if not self.params.full_range:
            model = model.start_range()     # the pose is checked against the range tracked in
        pose = load_pose(pose_file, model)
        measured = blob_file is not None and 'lengths' in data
        if layout is None:
            layout = default_layout(model)
        # a blob file with bone lengths holds the subject's dimensions: no calibration; a given
        # pose needs no start range (full_range)
        self._install(model, layout, pose, calibrate=not measured, open_range=True)
        self.state = 'tracking'
        self._loaded = True
        self.start_kind = 'loaded'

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
        self._loaded = False

    def _start(self, points, weights, timer: StageTimer) -> FitResult | None:
        """Automatic initialisation (mechanism (b), :mod:`blob_tracker.startup`); its fit."""
        t = time.perf_counter()
        start = automatic_start(self.params, self.base_model.start_range(), points, weights,
                                self.views)
        if start is not None:
            self._floor_z = start.floor_z
            self.start_kind = 'seated' if start.seated else 'standing'
            self._install(start.model, start.layout, start.fit.pose, start.fitter)
        timer.add('init', t)
        return None if start is None else start.fit

    def _open_range(self) -> None:
        """Let the joints use the model's whole range (``full_range``, after
        :data:`FULL_RANGE_FRAMES`): the same subject, fitter and solver generator."""
        limits = self.base_model.limits
        self._open = True
        self.model = self.model.with_limits(limits)
        self._fitter = self._fitter.with_limits(limits)
        self._motion.model = self.model
        self._filter.model = self.model
        if self._calibration is not None:
            self._calibration.model = self._calibration.model.with_limits(limits)

    def _crop(self, points, weights, fk: FKResult):
        """The voxels within ``crop_margin_m`` of the box around ``fk``'s skeleton."""
        if points.shape[0] == 0:
            return points, weights
        m = self.params.crop_margin_m
        lo = fk.joint_positions.min(axis=0) - m
        hi = fk.joint_positions.max(axis=0) + m
        keep = in_box(points, lo, hi)
        return points[keep], weights[keep]

    def _quality(self, points, weights, means, covs) -> float:
        """Fit quality: explained share of the weight above the floor layer (see params)."""
        p = self.params
        floor = (self._floor_z + p.quality_floor_m if p.quality_floor_m > 0 and points.shape[0]
                 else -np.inf)
        return explained_share(points, weights, means, covs, p.gate, min_z=floor,
                               min_weight=p.min_voxels)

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
        timer = StageTimer()
        points, weights = check_points(points, weights)
        keep = weights >= self.params.occupancy_threshold
        points, weights = points[keep], weights[keep]
        reinit, self._loaded = self._loaded, False
        if self.pose is None:
            fit = self._start(points, weights, timer)
            if fit is None:
                self.state = 'searching' if self.state == 'searching' else 'lost'
                return self._result(stamp_ns, self.state, None, 0.0, False, timer, t_start)
            reinit = True
            self.state = 'tracking'
            crop_p, crop_w = self._crop(points, weights, fit.fk)
            mix = None
        else:
            fit, crop_p, crop_w = self._track(points, weights, timer)
            mix = fit.em.mix if fit.em is not None else None
        t = time.perf_counter()
        quality = self._quality(crop_p, crop_w, fit.means, fit.covs)
        timer.add('quality', t)
        if quality < self.params.lost_threshold:
            self._bad_frames += 1
            if self._bad_frames >= self.params.lost_frames:
                # lost: re-initialise on this very frame; report 'lost' only if that fails
                self.state = 'lost'
                self.pose = None
                fit = self._start(points, weights, timer)
                if fit is None:
                    return self._result(stamp_ns, 'lost', None, quality, reinit, timer, t_start)
                self.state = 'tracking'
                crop_p, crop_w = self._crop(points, weights, fit.fk)
                quality = self._quality(crop_p, crop_w, fit.means, fit.covs)
                return self._result(stamp_ns, 'tracking', fit, quality, True, timer, t_start)
        else:
            self._bad_frames = 0
        return self._result(stamp_ns, 'tracking', fit, quality, reinit, timer, t_start, mix)

    def _track(self, points, weights, timer: StageTimer):
        """One tracked frame: ``(fit, cropped points, their weights)`` (module docstring)."""
        p = self.params
        if p.full_range and not self._open and self._tracked >= FULL_RANGE_FRAMES:
            self._open_range()
        start = self.pose
        if p.motion_model:
            predicted = self._motion.predict()
            if predicted is not None:
                start = predicted
        crop_p, crop_w = self._crop(points, weights, forward_kinematics(self.model, start))
        t = time.perf_counter()
        voxels = FrameVoxels.prepare(crop_p, crop_w, p)
        t = timer.add('bin', t)
        if p.arm_hypotheses:
            # the whole frame's voxels (the crop could cut a silhouette short); self.views read
            # once: a node may set it from another thread
            silhouette = SilhouetteTerm.for_frame(self.views, points, p.voxel_size_m,
                                                  p.arm_silhouette_weight)
            check = check_arms(self.model, self.layout, voxels.em_points, voxels.em_weights,
                               start, p.gate, p.arm_trunk_clearance_m, silhouette)
            timer.add('arms', t)
        else:
            check = ArmCheck(start, (None, None))
        self._tracked += 1
        power = p.ccd_residual_power if self._tracked > WORST_GOAL_FRAMES else 0.0
        probes = check.probes(self.model)
        if p.probe_legs:
            probes += straight_leg_probes(self.model, check.pose)
        if p.probe_crossed_legs:
            probes += crossed_leg_probes(self.model, check.pose)
        fit, _ = self._fitter.fit_probes(voxels, check.pose, probes, p.repeats,
                                         p.probe_repeats, timer, residual_power=power,
                                         stiffness=self._stiffness)
        self.pose = fit.pose
        self._motion.observe(fit.pose)
        self._published = self._filter.update(fit.pose)
        if self._calibration is not None and fit.em is not None:
            t = time.perf_counter()
            subject = self._calibration.observe(fit, voxels)
            if subject is not None:
                self._install(subject.model, subject.layout, self.pose, calibrate=False,
                              keep_filter=True)
                self.subject = subject
            timer.add('calib', t)
        return fit, crop_p, crop_w

    def _result(self, stamp_ns, state, fit: FitResult | None, quality, reinit, timer, t_start,
                mix=None) -> TrackResult:
        timer.ms['total'] = 1e3 * (time.perf_counter() - t_start)
        for key in ('em', 'goals', 'ik', 'realign', 'init', 'quality'):
            timer.ms.setdefault(key, 0.0)
        if fit is None:
            return TrackResult(stamp_ns=int(stamp_ns), state=state, fit_quality=float(quality),
                               reinitialised=bool(reinit), timings_ms=dict(timer.ms))
        fk = fit.fk
        pose = self.pose
        if self.params.pose_filter:
            pose = self._published
            fk = forward_kinematics(self.model, pose)
        segs = fk.bone_segments()
        bones = [(s.copy(), e.copy()) for s, e in zip(segs.start, segs.end, strict=True)]
        if mix is None:
            mix = np.zeros(self.layout.num_blobs)
        blobs = [Blob(name=n, mean=m.copy(), cov=c.copy(), weight=float(x))
                 for n, m, c, x in zip(self.layout.names, fit.means, fit.covs, mix, strict=True)]
        return TrackResult(stamp_ns=int(stamp_ns), state=state, pose=pose,
                           keypoints=fk.keypoints(), joint_positions=fk.joint_positions.copy(),
                           bones=bones, blobs=blobs, fit_quality=float(quality),
                           reinitialised=bool(reinit), timings_ms=dict(timer.ms))
