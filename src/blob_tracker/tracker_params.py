"""Every parameter of the tracker: what it does, its unit and its range.

Each field carries its description and, where it has two bounds, its range as metadata
(:func:`occ_msgs_py.node_util.param_field`): the tracker node declares them under the
``tracker.`` prefix (:mod:`blob_tracker.params`), so ``ros2 param describe`` shows them, and
``config/occ_mocap.yaml`` lists them. Why each default is what it is (the measurements, the
sequences) is in ``docs/tracker_parameters.md``, with the options removed for bringing no gain.

Pure: ``occ_msgs_py.node_util`` imports rclpy only when a node declares the parameters.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from blob_tracker.em import E_STEPS
from blob_tracker.smoothing import FILTER_SPACES
from occ_msgs_py.node_util import param_field

_UNIT = (0.0, 1.0)

#: The tracking methods (``TrackerParams.method``).
METHODS = ('default', 'paper')
#: What ``method: paper`` sets, whatever the fields say: the paper's choices of section III-C
#: (its Mahalanobis E-step on every voxel, free blob axes, plain CCD, the previous pose as the
#: start of a frame, blobs that only pull their own bone) and none of the additions. The
#: automatic start stays (the paper's is by hand; a saved pose is mechanism (a), ``pose_file``),
#: and so do the loss detection and the reported keypoints' placement.
PAPER_CHOICES = {
    'e_step': 'mahalanobis', 'em_cell_m': 0.0, 'max_sigma_scale': 0.0, 'ccd_restarts': 0,
    'end_goal_weight': 0.0, 'arm_hypotheses': False, 'motion_model': False,
    'calibration_frames': 0, 'pose_filter': False, 'ccd_residual_power': 0.0,
    'ccd_spine_stiffness': 0.0, 'probe_repeats': 0, 'probe_crossed_legs': False,
    'full_range': False,
}


@dataclass(frozen=True)
class TrackerParams:
    """Every parameter of the tracker; defaults measured on the synthetic sequences.

    Each field's ``metadata['description']`` says what it does, its unit and its range
    (``dataclasses.fields(TrackerParams)``); the measurements are in
    ``docs/tracker_parameters.md``. Invalid values raise ``ValueError`` naming the field.
    """

    method: str = param_field(
        'default', description="'default' (this project's tracker) or 'paper' (the paper's "
        'choices of section III-C, none of the additions: blob_tracker.tracker_params.'
        'PAPER_CHOICES overrides the fields it names).', constraints='one of default, paper')
    # -- EM (step ii) ------------------------------------------------------------------------
    e_step: str = param_field(
        'soft', description="EM assignment of the voxels to the blobs: 'mahalanobis' (the "
        "paper: smallest Mahalanobis distance), 'hard' (highest density) or 'soft' "
        '(responsibilities).', constraints='one of mahalanobis, hard, soft')
    em_iterations: int = param_field(
        3, description='EM iterations per repeat of steps ii-iv (integer >= 1).')
    repeats: int = param_field(
        4, description='Steps ii-iv (EM, goals and inverse kinematics, realignment) per frame '
        '(integer >= 1).')
    # -- inverse kinematics (step iii) -------------------------------------------------------
    eta: float = param_field(
        0.3, description='CCD attenuation coefficient of eq. 15, in (0, 1]; 0.3 is the '
        "paper's.", range=_UNIT)
    ccd_iterations: int = param_field(
        60, description='Most CCD sweeps per inverse-kinematics solve (integer >= 1).')
    ccd_restarts: int = param_field(
        3, description='Random restarts of a stalled CCD solve, from a seeded generator '
        "(integer >= 0; 0 is the paper's plain CCD).")
    ccd_seed: int = param_field(
        0, description="Seed of the CCD solver's restart kicks (integer >= 0): the same seed, "
        'the same output; another seed shows how much a result owes to them '
        '(occ-mocap devloop --seeds).')
    ccd_residual_power: float = param_field(
        2.0, description="Exponent of the goal distances' power mean that a tracked frame's "
        "CCD minimises (>= 0; 2 the RMS; 0 the worst goal, the paper's, as in the first 10 "
        'frames after a start); lower, a steadier pose.')
    ccd_spine_stiffness: float = param_field(
        1.0, description="Pull of the spine's three joints toward upright in a tracked "
        "frame's CCD, against the goals' (>= 0, dimensionless; 0 none, the paper's): keeps the "
        'pelvis from rolling and pitching where the blobs hardly say.')
    # -- the blobs and the voxels ------------------------------------------------------------
    min_voxels: int = param_field(
        15, description='A blob with fewer voxels keeps its previous estimate in EM (voxels, '
        'integer >= 0; scaled by the share of points left by em_cell_m).')
    min_sigma_m: float = param_field(
        0.012, description='Lower bound of every blob axis (standard deviation) in EM, m (> 0).')
    gate: float = param_field(
        3.5, description='Outlier gate of EM and of the fit quality: a voxel farther than this '
        'from every blob is an outlier, Mahalanobis units (> 0).')
    occupancy_threshold: float = param_field(
        0.5, description='Voxels with a lower occupancy probability are ignored, in [0, 1).',
        range=_UNIT)
    voxel_size_m: float = param_field(
        0.02, description="Edge of the grid's voxels, m (> 0); keep it equal to the fusion "
        "node's voxel_size.")
    crop_margin_m: float = param_field(
        0.3, description='While tracking, the voxels farther than this outside the box around '
        'the predicted skeleton are ignored, m (>= 0).')
    em_cell_m: float = param_field(
        0.04, description='EM runs on the voxels merged into cubes of this edge (weighted '
        'centroids), m (>= 0); 0 runs it on every voxel, as the paper does.')
    max_sigma_scale: float = param_field(
        1.5, description="EM bounds every blob's axes by this multiple of its layout size, so "
        'that a limb blob cannot swell into the trunk (>= 0; 0 leaves them free).')
    # -- goals (Algorithm 2, step iii) -------------------------------------------------------
    goal_min_axis_ratio: float = param_field(
        1.3, description="Algorithm 2 uses a blob's main axis only when the ratio of its two "
        'largest axes is at least this (> 0).')
    goal_along_gain: float = param_field(
        0.5, description='Share of the along-bone error that Algorithm 2 step 2 corrects, in '
        '[0, 1].', range=_UNIT)
    goal_tol_m: float = param_field(
        0.001, description='Algorithm 2 stops when the goals move less than this, m (> 0).')
    goal_iterations: int = param_field(
        10, description='Most Algorithm 2 iterations (integer >= 1).')
    end_goal_weight: float = param_field(
        0.5, description="Weight of the wrist goals that the hand blobs propose (the hand's EM "
        "mean less its offset from the wrist) against a blob's 1 (>= 0; 0: the hands only "
        'absorb voxels, as in the paper).')
    # -- per frame, beyond the paper ---------------------------------------------------------
    arm_hypotheses: bool = param_field(
        True, description='Before each fit, score each arm against stock arm poses '
        '(classification log-likelihood of the realigned blobs) and start it from the best.')
    arm_trunk_clearance_m: float = param_field(
        0.08, description='The arm check never keeps a forearm that passes nearer than this to '
        "the trunk's axis (the spine bones), m for a 1.75 m subject, scaled with the height "
        '(>= 0; 0: no test). Needs arm_hypotheses.')
    arm_silhouette_weight: float = param_field(
        3.0, description='Arm check: weight (nats per render pixel) of the silhouette pixels '
        'an arm pose explains, in the cameras of occupancy/cameras (blob_tracker.silhouette; '
        '>= 0; 0: off).')
    probe_repeats: int = param_field(
        2, description="Limb probes: also fit from each arm's runner-up of the arm check (and "
        'each leg straightened: probe_legs) for this many repeats; the fit that explains the '
        'voxels best goes on (integer >= 0; 0: off; about 1.5x the tracker time).')
    probe_legs: bool = param_field(
        False, description="Limb probes also fit from each leg with its knee straight (the "
        "start's hip angles): a folded knee is unfolded, for 1.3x the tracker time of arm "
        'probes alone. Needs probe_repeats > 0.')
    probe_crossed_legs: bool = param_field(
        True, description='Limb probes also fit, where both hips are adducted beyond 0.35 rad '
        "(the legs crossed: a wrong start), the pose with both hips' abduction and rotation at "
        'zero and the knees straight. Needs probe_repeats > 0.')
    full_range: bool = param_field(
        True, description="After a start's first 10 tracked frames the joints may use the "
        "model's whole range (limits: a dancer's hips); the automatic start and those frames "
        "keep to its start_limits. false: start_limits throughout.")
    motion_model: bool = param_field(
        True, description='Start each frame from the damped constant-velocity prediction '
        '(of the root translation alone unless motion_angles) instead of the last pose.')
    motion_damping: float = param_field(
        1.0, description="Share of the last frame's velocity carried into the prediction, in "
        '[0, 1] (0: the last pose).', range=_UNIT)
    motion_angles: bool = param_field(
        False, description='The prediction extrapolates the joint angles and the root rotation '
        'too (true; use motion_damping 0.5), or the root translation alone (false): limbs swing '
        'to and fro, and a constant-velocity angle overshoots where they turn.')
    # -- the published pose (blob_tracker.smoothing) -------------------------------------------
    pose_filter: bool = param_field(
        True, description='Publish the pose through a causal constant-velocity (alpha-beta) '
        "filter of the fitted poses instead of each frame's fit (the fit itself, and the next "
        "frame's start, are unchanged).")
    filter_space: str = param_field(
        'keypoints', description="What the pose filter smooths: 'keypoints' (the fit's "
        "keypoints in the world, the fit then moved onto them by CCD) or 'joints' (the root "
        "and each joint angle on its own: the previous version).",
        constraints='one of keypoints, joints')
    filter_alpha: float = param_field(
        0.8, description='Position gain of the pose filter, in (0, 1] (1: the fit itself).',
        range=_UNIT)
    filter_beta: float = param_field(
        0.4, description='Velocity gain of the pose filter per frame, in [0, 1].', range=_UNIT)
    # -- loss ---------------------------------------------------------------------------------
    lost_threshold: float = param_field(
        0.9, description='A frame whose fit quality (share of the voxel weight near the '
        'skeleton that the blobs explain) is below this is badly fitted, in [0, 1].',
        range=_UNIT)
    lost_frames: int = param_field(
        2, description='Badly fitted frames in a row that declare the track lost; that frame '
        're-initialises (integer >= 1).')
    quality_floor_m: float = param_field(
        0.1, description='The fit quality ignores the voxels less than this above the floor, '
        'where shadows fuse into occupancy, m (>= 0; 0 counts every voxel).')
    # -- subject calibration -----------------------------------------------------------------
    calibration_frames: int = param_field(
        10, description='After a start, tracked frames over which the thighs and arms are '
        'measured before the model is re-scaled once (integer >= 0; 0: no calibration).')
    calibration_shoulders: bool = param_field(
        False, description='The calibration also measures the shoulder joint centres on the hull '
        '(one upper-arm radius inside its outer surface, in frames where an arm hangs).')
    calibration_shoulder_axes: bool = param_field(
        True, description="The calibration also moves the shoulder joint centres' height and "
        'depth to the point nearest the upper-arm blob axes (chest frame, least squares); the '
        "width stays the model's.")
    calibration_elbows: bool = param_field(
        True, description='The calibration also splits the arm: where an elbow is bent, the '
        'upper arm reaches from the shoulder to where the upper-arm and forearm blob axes meet; '
        "the forearm keeps the arm search's ratio.")
    calibration_shanks: bool = param_field(
        True, description='The calibration also measures the shanks: where a foot stands on the '
        "floor under a shank pointing down, the ankle is an ankle height up the shank's line "
        'from the end of its voxel column.')
    calibration_spread: bool = param_field(
        True, description="Run the calibration's arm search one arm scale per frame over nine "
        'frames (15-30 ms each) instead of all on one frame (a 0.1-0.9 s stall, dropped '
        'frames live); false suits offline runs (docs/tracker_parameters.md).')
    # -- automatic initialisation ------------------------------------------------------------
    init_repeats: int = param_field(
        30, description='Steps ii-iv run on the initialisation frame (integer >= 1).')
    min_person_height_m: float = param_field(
        0.8, description='Automatic initialisation ignores clusters shorter than this, m (> 0).')
    cluster_cell_m: float = param_field(
        0.04, description='Cell of the connectivity analysis that finds the person, m (> 0); '
        'one under 1.1 voxel_size_m is replaced by two voxels.')
    estimate_blob_sizes: bool = param_field(
        True, description='At initialisation, measure the blob axes on the fitted voxels '
        "(within 0.6-1.6 times the model's) and refit with them.")
    init_facings: bool = param_field(
        True, description='Automatic initialisation also fits from three quarter turns of the '
        'estimated facing and keeps the best fit.')
    init_raised_arms: bool = param_field(
        True, description='Automatic initialisation also tries each arm raised to the side and '
        'keeps what fits best.')
    init_ankle_goal_weight: float = param_field(
        1.5, description='Automatic initialisation pulls the ankles above the feet found on the '
        "floor, with this weight against a blob's 1 (>= 0; 0: off).")
    init_swap_legs: bool = param_field(
        True, description='Automatic initialisation also fits from the best pose with the legs '
        'exchanged and keeps the better fit.')
    init_seated: bool = param_field(
        True, description='Automatic initialisation also fits a seated pose (hips and knees '
        'bent a quarter turn, the height from the seated extent) and keeps it where it fits '
        'better than the standing ones.')
    # -- reported keypoints ------------------------------------------------------------------
    pelvis_keypoint_height: float = param_field(
        0.07, description='Height of the reported pelvis keypoint above the hip-joint line, '
        "share of the subject's height (>= 0).")
    pelvis_keypoint_back: float = param_field(
        0.02, description='Distance of the reported pelvis keypoint behind the hip-joint line, '
        "share of the subject's height (>= 0); the fit is unchanged.")

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f'TrackerParams.method must be one of {METHODS}, got '
                             f'{self.method!r}')
        if self.e_step not in E_STEPS:
            raise ValueError(f'TrackerParams.e_step must be one of {E_STEPS}, got '
                             f'{self.e_step!r}')
        if self.filter_space not in FILTER_SPACES:
            raise ValueError(f'TrackerParams.filter_space must be one of {FILTER_SPACES}, got '
                             f'{self.filter_space!r}')
        for name in ('em_iterations', 'repeats', 'ccd_iterations', 'goal_iterations',
                     'lost_frames', 'init_repeats'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f'TrackerParams.{name} must be an integer >= 1, got {value!r}')
        for name in ('min_voxels', 'calibration_frames', 'ccd_restarts', 'ccd_seed',
                     'probe_repeats'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f'TrackerParams.{name} must be an integer >= 0, got {value!r}')
        positive = ('min_sigma_m', 'gate', 'voxel_size_m', 'goal_min_axis_ratio', 'goal_tol_m',
                    'min_person_height_m', 'cluster_cell_m')
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool)
                    and math.isfinite(value) and value > 0):
                raise ValueError(f'TrackerParams.{name} must be a positive number, '
                                 f'got {value!r}')
        unit = ('goal_along_gain', 'motion_damping', 'lost_threshold', 'filter_beta')
        for name in unit:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f'TrackerParams.{name} must be in [0, 1], got {value!r}')
        for name in ('eta', 'filter_alpha'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 < value <= 1.0):
                raise ValueError(f'TrackerParams.{name} must be in (0, 1], got {value!r}')
        if not (isinstance(self.occupancy_threshold, (int, float))
                and 0.0 <= self.occupancy_threshold < 1.0):
            raise ValueError('TrackerParams.occupancy_threshold must be in [0, 1), got '
                             f'{self.occupancy_threshold!r}')
        for name in ('crop_margin_m', 'end_goal_weight', 'init_ankle_goal_weight',
                     'arm_trunk_clearance_m', 'arm_silhouette_weight',
                     'pelvis_keypoint_height', 'pelvis_keypoint_back', 'em_cell_m',
                     'max_sigma_scale', 'quality_floor_m', 'ccd_residual_power',
                     'ccd_spine_stiffness'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f'TrackerParams.{name} must be a number >= 0, got {value!r}')
        for name in ('motion_model', 'motion_angles', 'arm_hypotheses', 'calibration_spread',
                     'pose_filter', 'probe_legs', 'probe_crossed_legs', 'full_range',
                     'calibration_shoulders', 'calibration_shoulder_axes',
                     'calibration_elbows', 'calibration_shanks',
                     'estimate_blob_sizes', 'init_facings', 'init_swap_legs', 'init_raised_arms',
                     'init_seated'):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f'TrackerParams.{name} must be true or false, '
                                 f'got {getattr(self, name)!r}')

    def resolved(self) -> TrackerParams:
        """The parameters the tracker runs with: ``method: paper`` applies
        :data:`PAPER_CHOICES` over the fields; ``'default'`` returns ``self``."""
        if self.method == 'paper':
            return dataclasses.replace(self, **PAPER_CHOICES)
        return self

    def to_dict(self) -> dict:
        """``{field: value}`` (plain data, for YAML)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict | None) -> TrackerParams:
        """Build from a mapping (e.g. a YAML section); ValueError names an unknown key."""
        data = dict(data or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f'unknown tracker parameters {unknown}; known: {sorted(known)}')
        return cls(**data)
