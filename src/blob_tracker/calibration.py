"""Subject calibration: the limbs measured over the first tracked frames, the model re-scaled once.

Not in the paper. A start scales the default skeleton to the subject's height alone; the first
``calibration_frames`` tracked frames then measure the thighs and the arms, and the model and
its blobs are re-scaled once (:class:`SubjectCalibration`):

- **thighs**: a blob's mean sits half-way along its bone (eq. 17 with ``alpha = l / 2``), so
  twice the distance from the bone's pivot to the EM mean measures the subject's bone (the
  thigh's pivot hangs on the pelvis, which the trunk blobs place well); the median over both
  sides and the frames is the measured ratio;
- **arms** (upper arm and forearm, one scale): that measure cannot see a wrong length on a
  straight arm (the blob slides along the voxel tube wherever the model puts it), so the arms
  are measured by a search over :data:`ARM_SCALES` (:func:`arm_scale_search`): the scale whose
  refits of the stored frames give the best classification log-likelihood of fixed-size blobs.
  Fixed-size blobs cannot stretch along a straight arm to hide a wrong length: an arm too long
  puts its forearm and hand blobs in empty space or bent out of the arm's voxels, one too short
  leaves the hand's voxels to the outlier class.

- **shoulders** (with ``calibration_shoulders``; the joint centres, both sides alike): the
  blobs cannot place them (the chest blob is wider than the shoulders, and the likelihood
  prefers them narrow), the hull can. In the chest frame (``spine_3``'s), in every calibration
  frame where an upper arm hangs (:func:`shoulder_centre`), the joint centre is one upper-arm
  radius (the model's radius hint) inside the hull's outer surface: inside its lateral extent
  at the shoulder's height, and below its top above the shoulder. The median over the frames
  and the sides replaces the model's shoulder offsets before the arm search (the arm's length
  depends on where it hangs).

- **the shoulders' height and depth** (with ``calibration_shoulder_axes``, default on; the
  joint centres, both sides alike): a bone blob lies along its bone (the paper's Section III-C:
  the biggest axis of the blob, eq. 10, gives the bone's orientation), so the main axis of an
  upper-arm blob's EM estimate is a line through the shoulder joint centre. In the
  chest frame, over the calibration frames and both sides (the right mirrored), the point
  nearest to every such line in the least-squares sense, pulled toward the model's shoulder
  with the weight of one line in every direction (:func:`nearest_point_to_lines`), gives the
  shoulder's height and depth; its width stays the model's (or the hull's, with
  ``calibration_shoulders``), for the blob axes put it 9-45 mm inside the true one: the hull
  fills the gap between a hanging arm and the trunk, and the blob's axis leans in with it. The
  subjects' shoulders differ most in height and depth (CMU 05 sits 50 mm below the base of the
  neck and 25 mm in front of it, CMU 131 15 mm and 5 mm; the model's, 18 mm and 0), and a
  wrong shoulder takes the elbow with it (``docs/tracker_parameters.md``).

- **the split of the arm** (with ``calibration_elbows``, default on; both sides alike): the
  search scales the upper arm and the forearm together, and the fitted elbow sits where the
  model's split of the arm puts it. Where the elbow is bent, the hull shows it: the main axes
  of the upper-arm and forearm blobs' EM estimates meet there
  (:func:`blob_tracker.goals.corner_from_axes`: at more than about 37 deg, within 3 cm of each
  other). In every calibration frame where they do, the upper arm is the distance from the
  fitted shoulder to their closest approach; with at least :data:`ELBOW_MIN_MEASURES`
  measurements its median is the upper arm, and the forearm keeps the searched arm's ratio.
  (Giving the forearm the rest of the searched chain instead measured worse:
  ``docs/tracker_parameters.md``.)

- **shanks** (with ``calibration_shanks``, default on; both sides alike): the model has no
  foot, and the shank blob cannot say where the ankle is in the voxel column that runs on
  through the heel. But where a foot stands on the floor, the column along the shank's line
  ends under the heel, and the ankle joint centre is an ankle height
  (:data:`blob_tracker.init.ANKLE_HEIGHT_RATIO` of the subject's height) above that
  (:func:`ankle_on_column`). In every calibration frame where a shank points within 32 deg
  of straight down and its column's lowest voxel is within :data:`FOOT_ON_FLOOR_M` of the
  frame's lowest, the shank is the distance from the fitted knee to that ankle, less what the
  knee moves down when the thigh is re-scaled (exact for a straight leg). With at least
  :data:`SHANK_MIN_MEASURES` measurements the median is the shank. A foot in the air is not
  measured: a pointed foot runs on along the shank's line.

Every ratio is clipped to [0.75, 1.25]. The search costs 0.3-0.9 s on the frame that ends the
calibration, or one scale per frame over the next frames (``calibration_spread``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from blob_tracker.blobs import BlobLayout
from blob_tracker.em import classification_log_likelihood, outlier_log_density
from blob_tracker.fit import FitResult, Fitter, FrameVoxels
from blob_tracker.goals import corner_from_axes, main_axes
from blob_tracker.init import ANKLE_HEIGHT_RATIO
from blob_tracker.tracker_params import TrackerParams
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose

#: Arm scales tried by the calibration's arm search, relative to the height-scaled model's arms.
ARM_SCALES = np.round(np.arange(0.75, 1.1501, 0.05), 2)
#: At most this many of the calibration frames (evenly spaced) are refitted per arm scale.
CALIBRATION_SEARCH_FRAMES = 5
#: Steps ii-iv per refit of the search (the tracking default is 4).
CALIBRATION_SEARCH_REPEATS = 2
#: The measured limbs: (key, blob measured, joint of its bone, joints re-scaled per side).
LIMBS = (
    ('arm', 'upper_arm', 'shoulder_rotation', ('shoulder_rotation', 'elbow_flexion')),
    ('thigh', 'thigh', 'hip_rotation', ('hip_rotation',)),
)
#: Every re-scaled limb: key to the joints re-scaled per side (the split of the arm into its
#: two bones replaces ``'arm'`` where it is measured).
SCALED_JOINTS = {key: joints for key, _blob, _joint, joints in LIMBS} | {
    'upper_arm': ('shoulder_rotation',), 'forearm': ('elbow_flexion',),
    'shank': ('knee_flexion',)}
#: Fewest measurements (frames x sides) for the arm's split to be measured.
ELBOW_MIN_MEASURES = 4
#: A shank is measured when its bone points within 32 deg of straight down (the cosine).
SHANK_DOWN_COS = float(np.cos(np.radians(32.0)))
#: The shank's voxel column: the voxels within this many of its radius hints of its line, past
#: the middle of the bone.
SHANK_COLUMN_RADII = 1.6
#: The foot stands on the floor when its column's lowest voxel is within this of the frame's
#: lowest voxel, m.
FOOT_ON_FLOOR_M = 0.03
#: Fewest measurements (frames x sides) for the shanks to be re-scaled.
SHANK_MIN_MEASURES = 4
#: Bounds of every measured ratio.
RATIO_RANGE = (0.75, 1.25)
#: An upper arm hangs when its bone points within about 37 deg of the chest frame's down axis
#: (the cosine): only then is the hull's lateral extent at the shoulder the arm's outer side.
HANGING_COS = 0.8
#: Half-thickness of the slabs of hull voxels the shoulder is measured in, m: along the spine
#: and across the arm; and the depth (chest z) of the slab.
SHOULDER_SLAB_M = 0.03
SHOULDER_DEPTH_M = 0.09
#: Fewest measurements (frames x sides) for the shoulders to be moved.
SHOULDER_MIN_MEASURES = 4
#: Fewest upper-arm blob axes (frames x sides) for the shoulders' height and depth to be moved
#: (``calibration_shoulder_axes``).
SHOULDER_AXES_MIN_LINES = 4
#: The pull of the model's shoulder on the point nearest to the upper-arm axes: the weight of
#: one line in every direction (:func:`nearest_point_to_lines`; 0.3 and 3 measured the same).
SHOULDER_AXES_PRIOR_WEIGHT = 1.0


@dataclass(frozen=True, eq=False)
class CalibratedSubject:
    """The re-scaled subject.

    Attributes
    ----------
    model : SkeletonModel
        The model with the limbs of :data:`LIMBS` re-scaled.
    layout : BlobLayout
        Its blobs (the bone blobs stretched with their bones).
    ratios : dict of str to float
        The applied ratio of each limb (``'arm'`` or, where the elbows were measured,
        ``'upper_arm'`` and ``'forearm'``; ``'thigh'``; ``'shank'`` where the shanks were
        measured), clipped to :data:`RATIO_RANGE`.
    shoulder : ndarray, shape (3,) or None
        The left shoulder's measured offset in the chest frame (the right one mirrors it), m;
        None when neither measure of the shoulders ran (too few upper-arm blob axes, too few
        frames with a hanging arm, or both off: the model's are kept).
    """

    model: SkeletonModel
    layout: BlobLayout
    ratios: dict
    shoulder: np.ndarray | None = None


def shoulder_centre(model: SkeletonModel, fk, points, side: str,
                    voxel_size_m: float) -> np.ndarray | None:
    r"""One side's shoulder joint centre measured on the hull, chest frame, m (module docstring).

    Parameters
    ----------
    model : SkeletonModel
    fk : FKResult
        The frame's fit.
    points : ndarray, shape (N, 3)
        The frame's occupied voxel centres, world, m.
    side : str
        ``'l'`` or ``'r'``.
    voxel_size_m : float
        Voxel edge, m (centres lie half a voxel inside the hull's surface).

    Returns
    -------
    ndarray, shape (3,) or None
        ``(x up, y left, z back)`` from the end of ``spine_3`` (where the model's shoulder
        offsets start), or None when the upper arm does not hang or the slabs hold too few
        voxels.

    .. math:: y_s = P_{98}(|y|) + v / 2 - r_{arm}\ \text{(at the shoulder's height)},\quad
              x_s = P_{98}(x) + v / 2 - r_{arm}\ \text{(above it)}
    """
    chest = model.joint_index('spine_3') + 1
    R, P = fk.joint_rotations[chest], fk.joint_positions[chest]
    arm = model.joint_index(f'{side}_shoulder_rotation')
    if (R.T @ fk.joint_rotations[arm + 1][:, 0])[0] > -HANGING_COS:
        return None
    local = (np.asarray(points) - P) @ R
    sign = 1.0 if side == 'l' else -1.0
    prior = model.offsets[model.joint_index(f'{side}_shoulder_flexion')]
    radius = float(model.radii[arm])
    lateral = sign * local[:, 1]
    in_depth = np.abs(local[:, 2] - prior[2]) < SHOULDER_DEPTH_M
    slab = in_depth & (np.abs(local[:, 0] - prior[0]) < SHOULDER_SLAB_M) & (lateral > 0.05)
    if np.count_nonzero(slab) < 10:
        return None
    y = float(np.percentile(lateral[slab], 98)) + 0.5 * voxel_size_m - radius
    column = in_depth & (np.abs(lateral - y) < SHOULDER_SLAB_M) \
        & (local[:, 0] > prior[0] - 0.1) & (local[:, 0] < prior[0] + 0.15)
    if np.count_nonzero(column) < 10:
        return None
    x = float(np.percentile(local[column, 0], 98)) + 0.5 * voxel_size_m - radius
    near = (np.abs(lateral - y) < SHOULDER_SLAB_M) & (np.abs(local[:, 0] - x) < SHOULDER_SLAB_M)
    z = float(np.median(local[near, 2])) if np.count_nonzero(near) >= 5 else float(prior[2])
    return np.array([x, sign * y, z])


def ankle_on_column(model: SkeletonModel, fk, points, side: str,
                    voxel_size_m: float) -> np.ndarray | None:
    r"""One side's ankle joint centre on the shank's voxel column, world, m (module docstring).

    Parameters
    ----------
    model : SkeletonModel
    fk : FKResult
        The frame's fit.
    points : ndarray, shape (N, 3)
        The frame's occupied voxel centres, world, m (the lowest stands for the floor).
    side : str
        ``'l'`` or ``'r'``.
    voxel_size_m : float
        Voxel edge, m (centres lie half a voxel inside the hull's surface).

    Returns
    -------
    ndarray, shape (3,) or None
        The point of the fitted shank's line an ankle height short of its column's end; None
        when the shank does not point down, its column holds fewer than 10 voxels, or its foot
        is off the floor.

    .. math:: A = K + (\max_{i \in C} (p_i - K) \cdot d + v / 2 - h_{ankle})\, d
    """
    j = model.joint_index(f'{side}_knee_flexion')
    knee, d = fk.pivot_positions[j + 1], fk.joint_rotations[j + 1][:, 0]
    if d[2] > -SHANK_DOWN_COS:
        return None
    pts = np.asarray(points, dtype=float)
    rel = pts - knee
    t = rel @ d
    across = np.linalg.norm(rel - t[:, None] * d, axis=1)
    column = (across < SHANK_COLUMN_RADII * float(model.radii[j])) \
        & (t > 0.5 * float(model.lengths[j]))
    if np.count_nonzero(column) < 10:
        return None
    if pts[column, 2].min() > pts[:, 2].min() + FOOT_ON_FLOOR_M:
        return None
    end = float(t[column].max()) + 0.5 * voxel_size_m
    return knee + (end - ANKLE_HEIGHT_RATIO * model.height_m) * d


def side_mirror(side: str) -> np.ndarray:
    """The chest-frame reflection (x up, y left, z back) between ``side`` and the left side:
    ones for ``'l'``, the lateral axis flipped for ``'r'`` (its own inverse)."""
    return np.array([1.0, 1.0 if side == 'l' else -1.0, 1.0])


def nearest_point_to_lines(points, directions, prior, prior_weight: float) -> np.ndarray:
    r"""The point nearest to a set of lines in the least-squares sense, pulled toward ``prior``.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
        A point on each line.
    directions : ndarray, shape (n, 3)
        Each line's direction (unit vectors).
    prior : ndarray, shape (3,)
        Where the point stays along directions the lines do not fix (lines all parallel).
    prior_weight : float
        The pull of ``prior``, as many lines' worth in every direction (> 0).

    Returns
    -------
    ndarray, shape (3,)

    .. math:: c = \Big(w I + \sum_i (I - d_i d_i^T)\Big)^{-1}
              \Big(w\, c_0 + \sum_i (I - d_i d_i^T)\, p_i\Big)
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    if p.shape != d.shape:
        raise ValueError(f'nearest_point_to_lines: {len(p)} points but {len(d)} directions')
    if not prior_weight > 0:
        raise ValueError(f'nearest_point_to_lines: prior_weight must be > 0, got {prior_weight}')
    prior = np.asarray(prior, dtype=float)
    projectors = np.eye(3) - d[:, :, None] * d[:, None, :]          # (n, 3, 3)
    a = prior_weight * np.eye(3) + projectors.sum(axis=0)
    b = prior_weight * prior + np.einsum('nij,nj->i', projectors, p)
    return np.linalg.solve(a, b)


def upper_arm_axis(model: SkeletonModel, fk, em, layout: BlobLayout, side: str):
    """``(point, direction)`` of one side's upper-arm blob's main axis in the chest frame
    (``spine_3``'s), the right side mirrored onto the left; None where EM did not update the
    blob (module docstring, ``calibration_shoulder_axes``)."""
    k = layout.names.index(f'{side}_upper_arm')
    if not em.updated[k]:
        return None
    chest = model.joint_index('spine_3') + 1
    R, P = fk.joint_rotations[chest], fk.joint_positions[chest]
    mirror = side_mirror(side)
    (axis,), _ = main_axes(em.covs[k][None])
    return (R.T @ (em.means[k] - P)) * mirror, (R.T @ axis) * mirror


def with_shoulders(model: SkeletonModel, left_offset) -> SkeletonModel:
    """``model`` with the left shoulder's offset (chest frame, m) and the mirrored right one."""
    offsets = np.array(model.offsets)
    left = np.asarray(left_offset, dtype=float)
    offsets[model.joint_index('l_shoulder_flexion')] = left
    offsets[model.joint_index('r_shoulder_flexion')] = left * side_mirror('r')
    return model._replace(offsets=offsets)


def rescaled_limbs(model: SkeletonModel, layout: BlobLayout,
                   ratios: dict) -> tuple[SkeletonModel, BlobLayout]:
    """``(model, layout)`` with the limbs of :data:`SCALED_JOINTS` scaled by ``ratios[key]``.

    The bone blobs stretch with their bone (attachment point and along-bone sigma); an absorber
    past a bone's end (a hand) moves with the end. Limbs missing from ``ratios`` are unchanged.
    """
    lengths = {}
    sigmas = np.array(layout.sigmas)
    attach = np.array(layout.attach)
    for key, joints in SCALED_JOINTS.items():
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
    return model.with_bone_lengths(lengths), layout.replace(sigmas=sigmas, attach=attach)


def arm_scale_search(params: TrackerParams, model: SkeletonModel, layout: BlobLayout,
                     frames: list[tuple[FrameVoxels, Pose]]):
    """The arm scale whose fits explain the calibration frames best (module docstring).

    A generator: each ``next()`` evaluates one candidate of :data:`ARM_SCALES`; the last one
    returns the measured ratio (``StopIteration.value``), so that the search can run one scale
    per tracked frame (``calibration_spread``) or all at once (:func:`drain`).

    Each candidate scales both arms (upper arm and forearm); up to
    :data:`CALIBRATION_SEARCH_FRAMES` of ``frames`` (evenly spaced) are fitted again from their
    tracked poses (steps ii-iv, :data:`CALIBRATION_SEARCH_REPEATS` times) by a fitter of the
    scaled model, and the classification log-likelihood of the realigned blobs (fixed sizes,
    the score of the arm hypotheses) is summed over the frames. The best candidate, refined by
    a parabola through it and its neighbours, is the measured ratio.
    """
    if len(frames) > CALIBRATION_SEARCH_FRAMES:
        pick = np.linspace(0, len(frames) - 1, CALIBRATION_SEARCH_FRAMES).round().astype(int)
        frames = [frames[i] for i in pick]
    scores = []
    for n, scale in enumerate(ARM_SCALES):
        if n:
            yield
        fitter = Fitter(params, *rescaled_limbs(model, layout, {'arm': scale}))
        total = 0.0
        for voxels, pose in frames:
            # the score is of the realigned blobs: EM's last shares are not needed
            fit = fitter.fit(voxels, pose, CALIBRATION_SEARCH_REPEATS, final_estep=False)
            total += classification_log_likelihood(voxels.em_points, voxels.em_weights,
                                                   fit.means, fit.covs,
                                                   outlier_log_density(fit.covs, params.gate))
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


def drain(generator):
    """Run a generator to its end; its return value."""
    try:
        while True:
            next(generator)
    except StopIteration as stop:
        return stop.value


class SubjectCalibration:
    """Measures one subject over its first tracked frames (module docstring).

    Parameters
    ----------
    params : TrackerParams
        ``calibration_frames`` (> 0) and ``calibration_spread``; the rest for the search's fits.
    model : SkeletonModel
        The height-scaled model being tracked.
    layout : BlobLayout
        Its blobs.
    """

    def __init__(self, params: TrackerParams, model: SkeletonModel, layout: BlobLayout):
        self.params = params
        self.model = model
        self.layout = layout
        self._measured: dict[str, list[float]] = {key: [] for key, *_ in LIMBS}
        self._upper_arms: list[float] = []       # measured by the blob axes, m
        self._shanks: list[float] = []           # fitted knee to the column's ankle, m
        self._frames: list[tuple[FrameVoxels, Pose]] = []
        self._shoulders: list[np.ndarray] = []      # left-side offsets (right ones mirrored)
        self._arm_axes: list[tuple] = []            # (point, direction), left side, chest frame
        self._search = None
        self._thigh: float | None = None
        self._shoulder: np.ndarray | None = None

    def observe(self, fit: FitResult, voxels: FrameVoxels) -> CalibratedSubject | None:
        """Take one tracked frame; the re-scaled subject on the frame that ends the calibration.

        Parameters
        ----------
        fit : FitResult
            The frame's fit (its ``em`` must not be None).
        voxels : FrameVoxels
            The voxels it was fitted to (stored for the arm search).

        Returns
        -------
        CalibratedSubject or None
            None while measuring or searching.
        """
        if self._search is not None:        # the arm search, one scale per frame
            try:
                next(self._search)
            except StopIteration as stop:
                return self._finish(stop.value)
            return None
        model, layout, em = self.model, self.layout, fit.em
        for key, blob, joint, _ in LIMBS:
            for side in 'lr':
                k = layout.names.index(f'{side}_{blob}')
                j = model.joint_index(f'{side}_{joint}')
                if em.updated[k] and model.lengths[j] > 0:
                    d = np.linalg.norm(em.means[k] - fit.fk.pivot_positions[j + 1])
                    self._measured[key].append(2.0 * d / model.lengths[j])
        for side in ('lr' if self.params.calibration_elbows else ''):
            ku = layout.names.index(f'{side}_upper_arm')
            kf = layout.names.index(f'{side}_forearm')
            if em.updated[ku] and em.updated[kf]:
                elbow = corner_from_axes(em.means[ku], em.covs[ku], em.means[kf], em.covs[kf])
                if elbow is not None:
                    j = model.joint_index(f'{side}_shoulder_rotation')
                    self._upper_arms.append(
                        float(np.linalg.norm(elbow - fit.fk.pivot_positions[j + 1])))
        for side in ('lr' if self.params.calibration_shanks else ''):
            ankle = ankle_on_column(model, fit.fk, voxels.points, side, self.params.voxel_size_m)
            if ankle is not None:
                knee = fit.fk.pivot_positions[model.joint_index(f'{side}_knee_flexion') + 1]
                self._shanks.append(float(np.linalg.norm(ankle - knee)))
        for side in ('lr' if self.params.calibration_shoulders else ''):
            centre = shoulder_centre(model, fit.fk, voxels.points, side,
                                     self.params.voxel_size_m)
            if centre is not None:
                self._shoulders.append(centre * side_mirror(side))
        for side in ('lr' if self.params.calibration_shoulder_axes else ''):
            axis = upper_arm_axis(model, fit.fk, em, layout, side)
            if axis is not None:
                self._arm_axes.append(axis)
        self._frames.append((voxels, fit.pose))
        # the arms' blob means are not the arms' measure, but the search waits for as many
        # frames with the upper-arm blobs seen as with the thigh blobs
        if min(len(v) for v in self._measured.values()) < 2 * self.params.calibration_frames:
            return None
        self._thigh = float(np.median(self._measured['thigh']))
        if len(self._shoulders) >= SHOULDER_MIN_MEASURES:
            self._shoulder = np.median(self._shoulders, axis=0)
            self.model = model = with_shoulders(model, self._shoulder)
        if len(self._arm_axes) >= SHOULDER_AXES_MIN_LINES:
            prior = np.array(model.offsets[model.joint_index('l_shoulder_flexion')])
            axes = np.array(self._arm_axes)                  # (n, 2, 3): point, direction
            nearest = nearest_point_to_lines(axes[:, 0], axes[:, 1], prior,
                                             SHOULDER_AXES_PRIOR_WEIGHT)
            # the height (chest x) and depth (chest z); the width stays (module docstring)
            self._shoulder = np.array([nearest[0], prior[1], nearest[2]])
            self.model = model = with_shoulders(model, self._shoulder)
        search = arm_scale_search(self.params, model, layout, self._frames)
        if self.params.calibration_spread:
            self._search = search
            return None
        return self._finish(drain(search))

    def _finish(self, arm: float) -> CalibratedSubject:
        ratios = {key: float(np.clip(v, *RATIO_RANGE))
                  for key, v in (('arm', arm), ('thigh', self._thigh))}
        shank = self._shank_ratio(ratios['thigh'])
        if shank is not None:
            ratios['shank'] = shank
        split = self._arm_split(ratios['arm'])
        if split is not None:
            del ratios['arm']
            ratios.update(split)
        model, layout = rescaled_limbs(self.model, self.layout, ratios)
        return CalibratedSubject(model=model, layout=layout, ratios=ratios,
                                 shoulder=self._shoulder)

    def _arm_split(self, arm_ratio: float) -> dict | None:
        """``{'upper_arm': ratio, 'forearm': ratio}`` (module docstring): the measured upper arm
        over the model's, and the searched ``arm_ratio`` for the forearm, each clipped to
        :data:`RATIO_RANGE`; None with fewer than :data:`ELBOW_MIN_MEASURES` measurements."""
        if len(self._upper_arms) < ELBOW_MIN_MEASURES:
            return None
        upper = float(self.model.lengths[self.model.joint_index('l_shoulder_rotation')])
        return {'upper_arm': float(np.clip(np.median(self._upper_arms) / upper, *RATIO_RANGE)),
                'forearm': float(np.clip(arm_ratio, *RATIO_RANGE))}

    def _shank_ratio(self, thigh_ratio: float) -> float | None:
        """The measured shank over the model's (module docstring), clipped to
        :data:`RATIO_RANGE`: the median knee-to-ankle distance less what the knee moves down
        with ``thigh_ratio``; None with fewer than :data:`SHANK_MIN_MEASURES` measurements."""
        if len(self._shanks) < SHANK_MIN_MEASURES:
            return None
        lengths = self.model.lengths
        thigh = float(lengths[self.model.joint_index('l_hip_rotation')])
        shank = float(np.median(self._shanks)) - (thigh_ratio - 1.0) * thigh
        return float(np.clip(shank / float(lengths[self.model.joint_index('l_knee_flexion')]),
                             *RATIO_RANGE))
