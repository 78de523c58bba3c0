"""Automatic initialisation (the paper's step i is manual; this goes past it).

From one frame's occupied voxels, with no hand adjustment:

1. **Find the person**: the occupied voxels are binned into cells of ``cell_m`` (default 4 cm),
   the cells are labelled into 26-connected components and the component with the largest
   occupancy weight wins, provided it is at least ``min_height_m`` tall (a person, not a
   speck or a shadow).
2. **Subject size**: the height ``H`` is the component's vertical extent (top of the head to the
   soles); the skeleton is the default model scaled to ``H`` (``SkeletonModel.scaled``).
3. **Facing direction**: the lateral axis is the main horizontal axis of the voxels at shoulder
   height (0.70-0.82 ``H``), where the shoulders make the body widest; front and back are told
   apart by the feet, which reach forward of the ankles: the centroid of the voxels below
   0.045 ``H`` lies in front of the centroid of the shins (0.10-0.22 ``H``).
4. **Start pose**: upright, facing that way, root (pelvis) above the centroid of the voxels at hip
   height, legs straight and a little apart, arms hanging a little away from the trunk. The
   tracker fits (steps ii-iv) from the four quarter turns of that facing with the arms
   hanging, keeps the best (hard-assignment log-likelihood of the skeleton-bound blobs), then
   tries each arm raised to the side from that facing and keeps a raised arm where it fits
   better; it finally measures the blob sizes from the fitted voxels and refits (these trials
   are :mod:`blob_tracker.startup`).

Supported starting poses: a person standing upright (walking, standing, the start of most
dances) with the arms anywhere from hanging down to a T pose, feet visible on the floor; and a
person sitting upright with the feet on the floor (:func:`seated_pose`: hips and knees bent a
quarter turn, the height from the seated extent, :func:`seated_height_ratio`; the start tries it
beside the standing poses and keeps what fits better). A chair joins the person's component
(it touches them) and no blob explains it: it pulls the blobs (see the README's seated
figures). Not supported: lying, crouching, or a handstand (the vertical extent is not the
height and neither pose is right). When the feet cannot tell front from back (both feet
hidden, or a component shorter than the feet band), the facing is taken as the one that makes
the torso's depth axis point away from the centroid of the arms' voxels below the shoulders,
which is a guess; tracking then corrects a wrong guess only if the motion makes it obvious.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose

#: The joint the reported pelvis keypoint is attached to (:func:`subject_model`): the lumbar
#: joint at the base of the trunk, whose frame follows the trunk's voxels.
PELVIS_KEYPOINT_JOINT = 'spine_1'
#: Height of the ankle joint centre above the soles, as a fraction of the standing height
#: (anthropometric): where the start puts the ankles, and the top of the feet band.
ANKLE_HEIGHT_RATIO = 0.045


@dataclass(frozen=True)
class PersonEstimate:
    """What one frame tells about the subject.

    Attributes
    ----------
    mask : ndarray of bool, shape (N,)
        The voxels of the person's component.
    height_m : float
        Standing height, m.
    floor_z : float
        Height of the soles (lowest voxel's bottom face), m.
    forward : ndarray, shape (3,)
        Unit facing direction (horizontal), world.
    center_xy : ndarray, shape (2,)
        Horizontal position of the hip-height voxels' centroid, m.
    facing_from_feet : bool
        Whether the feet decided front from back (else the arm-side fallback guessed).
    """

    mask: np.ndarray
    height_m: float
    floor_z: float
    forward: np.ndarray
    center_xy: np.ndarray
    facing_from_feet: bool


def person_component(points, weights, cell_m: float = 0.04, min_height_m: float = 0.8,
                     min_weight: float = 50.0) -> np.ndarray | None:
    """Mask (N,) of the voxels of the heaviest connected cluster, or None if none is a person.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Occupied voxel centres, m.
    weights : ndarray, shape (N,)
        Occupancy probabilities.
    cell_m : float
        Cell size for the connectivity, m: voxels closer than about a cell are connected.
    min_height_m : float
        A component shorter than this is not a person.
    min_weight : float
        Nor is one with less total occupancy weight (about a voxel count).
    """
    if points.shape[0] == 0:
        return None
    lo = points.min(axis=0)
    idx = np.floor((points - lo) / cell_m).astype(np.int64)
    shape = idx.max(axis=0) + 1
    if np.prod(shape) > 64_000_000:
        # Far-apart clusters would need a huge dense array: keep the cells near the weighted
        # median (the bulk of the occupancy), which is where a person would be.
        centre = np.median(points, axis=0)
        keep = np.all(np.abs(points - centre) < 2.5, axis=1)
        sub = person_component(points[keep], weights[keep], cell_m, min_height_m, min_weight)
        if sub is None:
            return None
        out = np.zeros(points.shape[0], dtype=bool)
        out[np.flatnonzero(keep)[sub]] = True
        return out
    occ = np.zeros(tuple(shape), dtype=bool)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    labels, count = ndimage.label(occ, structure=np.ones((3, 3, 3), dtype=bool))
    if count == 0:
        return None
    point_labels = labels[idx[:, 0], idx[:, 1], idx[:, 2]]
    mass = np.bincount(point_labels, weights=weights, minlength=count + 1)
    mass[0] = 0.0
    for label in np.argsort(mass)[::-1]:
        if label == 0 or mass[label] < min_weight:
            return None
        mask = point_labels == label
        z = points[mask, 2]
        if z.max() - z.min() >= min_height_m:
            return mask
    return None


def _band(points, z0, h, lo, hi):
    z = points[:, 2] - z0
    return points[(z >= lo * h) & (z <= hi * h)]


def estimate_person(points, weights, voxel_size_m: float, cell_m: float = 0.04,
                    min_height_m: float = 0.8) -> PersonEstimate | None:
    """Steps 1-3 of the module docstring; None when no person-like cluster is found."""
    mask = person_component(points, weights, cell_m, min_height_m)
    if mask is None:
        return None
    p = points[mask]
    floor_z = float(p[:, 2].min() - 0.5 * voxel_size_m)
    height = float(p[:, 2].max() + 0.5 * voxel_size_m - floor_z)
    shoulders = _band(p, floor_z, height, 0.70, 0.82)
    if shoulders.shape[0] < 3:
        shoulders = p
    xy = shoulders[:, :2] - shoulders[:, :2].mean(axis=0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    lateral = vecs[:, 1]
    forward = np.array([-lateral[1], lateral[0]])
    feet = _band(p, floor_z, height, 0.0, ANKLE_HEIGHT_RATIO)
    shins = _band(p, floor_z, height, 0.10, 0.22)
    from_feet = feet.shape[0] >= 5 and shins.shape[0] >= 5
    if from_feet:
        lead = float((feet[:, :2].mean(axis=0) - shins[:, :2].mean(axis=0)) @ forward)
        from_feet = abs(lead) > 0.25 * voxel_size_m
    if from_feet:
        sign = 1.0 if lead > 0 else -1.0
    else:
        arms = _band(p, floor_z, height, 0.45, 0.70)
        trunk = shoulders[:, :2].mean(axis=0)
        lead = float((arms[:, :2].mean(axis=0) - trunk) @ forward) if arms.shape[0] else 0.0
        sign = 1.0 if lead >= 0 else -1.0
    forward = sign * forward
    hips = _band(p, floor_z, height, 0.45, 0.58)
    center = (hips if hips.shape[0] else p)[:, :2].mean(axis=0)
    return PersonEstimate(mask=mask, height_m=height, floor_z=floor_z,
                          forward=np.array([forward[0], forward[1], 0.0]), center_xy=center,
                          facing_from_feet=bool(from_feet))


def ankle_goals(points, estimate: PersonEstimate, forward) -> dict:
    """Where the ankles of a person standing on the floor are, from the feet's voxels.

    The voxels of the person's lowest 4.5 % (the anthropometric ankle height: soles and feet)
    are split into a left and a right foot by their side of the hip centre across ``forward``
    (the facing being tried); each foot with at least 5 voxels gives its ankle: above its
    centroid, 4.5 % of the height above the floor, set back from the centroid by 3 % of the
    height (the foot reaches forward of the ankle). Returns ``{'l_ankle': xyz, 'r_ankle': xyz}``
    for the feet found (a raised foot gives none; the voxels of a single planted foot that
    cross the hip centre line give each ankle a goal on its side's part of that foot).
    """
    p = np.asarray(points)[estimate.mask]
    h = estimate.height_m
    feet = _band(p, estimate.floor_z, h, 0.0, ANKLE_HEIGHT_RATIO)
    f = np.asarray(forward, dtype=float)[:2]
    f = f / np.linalg.norm(f)
    left = np.array([-f[1], f[0]])
    side = (feet[:, :2] - estimate.center_xy) @ left
    found = {}
    for name, sel in (('l_ankle', side > 0.0), ('r_ankle', side <= 0.0)):
        if np.count_nonzero(sel) >= 5:
            found[name] = sel
    out = {}
    for name, sel in found.items():
        xy = feet[sel, :2].mean(axis=0) - 0.03 * h * f
        out[name] = np.array([xy[0], xy[1], estimate.floor_z + ANKLE_HEIGHT_RATIO * h])
    return out


def start_pose(model: SkeletonModel, estimate: PersonEstimate, arm_abduction=(0.25, 0.25),
               leg_abduction: float = 0.05) -> Pose:
    """Step 4: the upright start pose of a model already scaled to the subject.

    ``arm_abduction`` is the (left, right) shoulder abduction, rad: 0.25 hangs an arm a little
    away from the trunk, about 1.5 raises it to the side (T pose).

    The root is placed so that the straight legs end an ankle height (4.5 % of the height, the
    anthropometric ankle height) above the floor.
    """
    f = estimate.forward / np.linalg.norm(estimate.forward)
    up = np.array([0.0, 0.0, 1.0])
    left = np.cross(up, f)
    R = np.column_stack([f, left, up])
    angles = model.zero_angles()
    for name, value in (('l_shoulder_abduction', arm_abduction[0]),
                        ('r_shoulder_abduction', arm_abduction[1]),
                        ('l_hip_abduction', leg_abduction), ('r_hip_abduction', leg_abduction),
                        ('l_elbow_flexion', 0.15), ('r_elbow_flexion', 0.15)):
        if name in model.joint_names:
            angles[model.joint_index(name)] = value
    angles = model.clamp(angles)
    leg = 0.0
    for name in ('l_hip_rotation', 'l_knee_flexion'):
        if name in model.joint_names:
            leg += float(model.lengths[model.joint_index(name)])
    hip_drop = 0.0
    if 'l_hip_flexion' in model.joint_names:
        hip_drop = -float(model.offsets[model.joint_index('l_hip_flexion')][2])
    z = (estimate.floor_z + ANKLE_HEIGHT_RATIO * estimate.height_m + leg * np.cos(leg_abduction)
         + hip_drop)
    t = np.array([estimate.center_xy[0], estimate.center_xy[1], z])
    return Pose.for_model(model, angles=angles, root_translation=t, root_rotation=R)


#: Hip and knee flexion of the seated start, rad: thighs forward, shins down.
SEATED_FLEXION = 0.5 * np.pi


#: The seated start's arms with the hands on the thighs: shoulder flexion and abduction, elbow
#: flexion, rad.
LAP_ARMS = (0.3, 0.08, 1.3)


def _seated_angles(model: SkeletonModel, arm_abduction=(0.25, 0.25),
                   lap: bool = False) -> np.ndarray:
    if lap:
        flexion, abduction, elbow = LAP_ARMS
        abductions = (abduction, abduction)
    else:
        flexion, elbow = 0.0, 0.15
        abductions = arm_abduction
    angles = model.zero_angles()
    for name, value in (('l_shoulder_abduction', abductions[0]),
                        ('r_shoulder_abduction', abductions[1]),
                        ('l_shoulder_flexion', flexion), ('r_shoulder_flexion', flexion),
                        ('l_elbow_flexion', elbow), ('r_elbow_flexion', elbow),
                        ('l_hip_flexion', SEATED_FLEXION), ('r_hip_flexion', SEATED_FLEXION),
                        ('l_knee_flexion', SEATED_FLEXION), ('r_knee_flexion', SEATED_FLEXION)):
        if name in model.joint_names:
            angles[model.joint_index(name)] = value
    return model.clamp(angles)


def _keypoint_z(model: SkeletonModel, angles, name: str) -> float:
    """Height of keypoint ``name`` above the root in the upright pose with ``angles``."""
    pose = Pose.for_model(model, angles=angles, root_translation=np.zeros(3),
                          root_rotation=np.eye(3))
    return float(forward_kinematics(model, pose).keypoints()[model.keypoint_index(name)][2])


def seated_height_ratio(model: SkeletonModel) -> float:
    """The seated extent (soles to the top of the head, :func:`seated_pose`) over the standing
    height, for ``model`` (any scale: the ratio is the model's proportions'): the standing start
    pose's gap between the head keypoint and the top (the height) is kept, and the root drops
    from straight legs to a knee's height above the ankles."""
    if not {'head', 'l_ankle'} <= set(model.keypoint_names):
        raise ValueError(f'model "{model.name}" has no head or l_ankle keypoint for a seated '
                         'start')
    h = model.height_m
    stand = model.clamp(model.zero_angles())
    sit = _seated_angles(model)
    head_stand = _keypoint_z(model, stand, 'head') - _keypoint_z(model, stand, 'l_ankle')
    head_sit = _keypoint_z(model, sit, 'head') - _keypoint_z(model, sit, 'l_ankle')
    top_gap = h - ANKLE_HEIGHT_RATIO * h - head_stand    # head keypoint to the top, standing
    return (ANKLE_HEIGHT_RATIO * h + head_sit + top_gap) / h


def seated_pose(model: SkeletonModel, estimate: PersonEstimate,
                arm_abduction=(0.25, 0.25), lap: bool = False) -> Pose:
    """The seated start pose of a model already scaled to the subject: facing
    ``estimate.forward``, thighs forward and shins down (:data:`SEATED_FLEXION`), the trunk
    upright, the arms hanging (``arm_abduction`` as :func:`start_pose`'s) or, with ``lap``, the
    hands on the thighs (:data:`LAP_ARMS`: a hanging arm beside a chair's seat is where the
    seat's voxels are); the hips above ``estimate.center_xy`` (the voxels at hip height
    of the seated extent: the lower trunk) and the ankles an ankle height (4.5 % of the height)
    above the floor."""
    f = estimate.forward / np.linalg.norm(estimate.forward)
    up = np.array([0.0, 0.0, 1.0])
    R = np.column_stack([f, np.cross(up, f), up])
    angles = _seated_angles(model, arm_abduction, lap)
    z = (estimate.floor_z + ANKLE_HEIGHT_RATIO * estimate.height_m
         - _keypoint_z(model, angles, 'l_ankle'))
    t = np.array([estimate.center_xy[0], estimate.center_xy[1], z])
    return Pose.for_model(model, angles=angles, root_translation=t, root_rotation=R)


def subject_model(base: SkeletonModel, height_m: float, pelvis_keypoint_height: float,
                  pelvis_keypoint_back: float = 0.0) -> SkeletonModel:
    """Step 2: the base model scaled to a subject of ``height_m``, pelvis keypoint moved.

    The skeleton's root is the mid-point of the hip joints; motion-capture conventions (CMU's
    ``Hips``, the ground truth of the synthetic sequences) put the pelvis marker higher and
    further back: the reported ``pelvis`` keypoint sits ``pelvis_keypoint_height`` times the
    height above the hip line and ``pelvis_keypoint_back`` times it behind (root frame: x
    forward, y left, z up at the start pose). Only the keypoint moves; the fit is unchanged.

    It is attached to the lower trunk (:data:`PELVIS_KEYPOINT_JOINT`, where the model has it),
    not to the root: the voxels fix the sum of the root's forward tilt and the lumbar flexion
    above it (and of the root's tilt and the hips' flexion below), not how the two share it,
    so the root's own tilt wanders from frame to frame, and a keypoint fixed to the root swings
    with it (sd 13-33 mm on the tuning sequences). On the lower trunk it follows the direction
    that the trunk's voxels give (``docs/tracker_parameters.md``, ``pelvis_keypoint_height``).
    """
    model = base.scaled(height_m)
    if 'pelvis' in model.keypoint_names and (pelvis_keypoint_height > 0
                                             or pelvis_keypoint_back > 0):
        k = model.keypoint_index('pelvis')
        if model.keypoint_frames[k] == -1:
            at_rest = np.array([-pelvis_keypoint_back * height_m, 0.0,
                                pelvis_keypoint_height * height_m])
            model = _keypoint_on_joint(model, k, at_rest, PELVIS_KEYPOINT_JOINT)
    return model


def _keypoint_on_joint(model: SkeletonModel, k: int, at_rest, joint: str) -> SkeletonModel:
    """``model`` with keypoint ``k`` at ``at_rest`` (root frame, m) in the rest pose (all angles
    zero), attached to ``joint``'s frame; to the root where the model has no such joint."""
    offsets = np.array(model.keypoint_offsets)
    frames = np.array(model.keypoint_frames)
    if joint not in model.joint_names:
        offsets[k] = at_rest
    else:
        j = model.joint_index(joint)
        fk = forward_kinematics(model, Pose.for_model(model, model.zero_angles()))
        R, end = fk.joint_rotations[j + 1], fk.joint_positions[j + 1]
        offsets[k] = R.T @ (fk.joint_positions[0] + at_rest - end)
        frames[k] = j
    return dataclasses.replace(model, keypoint_offsets=offsets, keypoint_frames=frames)
