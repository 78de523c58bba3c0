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

Every ratio is clipped to [0.75, 1.25]. The search costs 0.3-0.9 s on the frame that ends the
calibration, or one scale per frame over the next frames (``calibration_spread``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from blob_tracker.blobs import BlobLayout
from blob_tracker.em import classification_log_likelihood, outlier_log_density
from blob_tracker.fit import FitResult, Fitter, FrameVoxels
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
#: Bounds of every measured ratio.
RATIO_RANGE = (0.75, 1.25)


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
        The applied ratio of each limb (``'arm'``, ``'thigh'``), clipped to :data:`RATIO_RANGE`.
    """

    model: SkeletonModel
    layout: BlobLayout
    ratios: dict


def rescaled_limbs(model: SkeletonModel, layout: BlobLayout,
                   ratios: dict) -> tuple[SkeletonModel, BlobLayout]:
    """``(model, layout)`` with the limbs of :data:`LIMBS` scaled by ``ratios[key]``.

    The bone blobs stretch with their bone (attachment point and along-bone sigma); an absorber
    past a bone's end (a hand) moves with the end. Limbs missing from ``ratios`` are unchanged.
    """
    lengths = {}
    sigmas = np.array(layout.sigmas)
    attach = np.array(layout.attach)
    for key, _blob, _joint, joints in LIMBS:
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
            fit = fitter.fit(voxels, pose, CALIBRATION_SEARCH_REPEATS)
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
        self._frames: list[tuple[FrameVoxels, Pose]] = []
        self._search = None
        self._thigh: float | None = None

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
        self._frames.append((voxels, fit.pose))
        # the arms' blob means are not the arms' measure, but the search waits for as many
        # frames with the upper-arm blobs seen as with the thigh blobs
        if min(len(v) for v in self._measured.values()) < 2 * self.params.calibration_frames:
            return None
        self._thigh = float(np.median(self._measured['thigh']))
        search = arm_scale_search(self.params, model, layout, self._frames)
        if self.params.calibration_spread:
            self._search = search
            return None
        return self._finish(drain(search))

    def _finish(self, arm: float) -> CalibratedSubject:
        ratios = {key: float(np.clip(v, *RATIO_RANGE))
                  for key, v in (('arm', arm), ('thigh', self._thigh))}
        model, layout = rescaled_limbs(self.model, self.layout, ratios)
        return CalibratedSubject(model=model, layout=layout, ratios=ratios)
