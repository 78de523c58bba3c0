"""Arm hypotheses: a per-limb recovery the paper does not have (``arm_hypotheses``).

An arm that EM pulled into the trunk stays there: its blobs explain trunk voxels well enough,
and the goals they propose keep the arm where it is. Before each frame's fit, each arm's start
angles are therefore scored against a few stock arm poses (:data:`ARM_HYPOTHESES`), and the arm
starts from the best of them.

The score of a pose is the classification log-likelihood of the blobs realigned to it
(eqs. 17, 18; :func:`blob_tracker.em.classification_log_likelihood`): fixed-size blobs, each
voxel counted for the blob or the outlier class that explains it best. One kernel
(:func:`_arm_scores`) scores the start and every hypothesis of an arm: only the arm's blobs
differ between them. Each arm is scored on
its own against the start pose (the other arm as it is), and the winners are combined, so the
result does not depend on which arm is tested first.
"""

from __future__ import annotations

import numba
import numpy as np

from blob_tracker.blobs import BlobLayout, realign
from blob_tracker.em import _LOG_2PI_3, _mahalanobis2, outlier_log_density
from skeleton_ik.fk import forward_kinematics, forward_kinematics_batch
from skeleton_ik.model import SkeletonModel
from skeleton_ik.pose import Pose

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
#: The joints of one arm that a hypothesis sets, in the order of :data:`ARM_HYPOTHESES`.
ARM_JOINTS = ('shoulder_flexion', 'shoulder_abduction', 'shoulder_rotation', 'elbow_flexion')


def best_arms(model: SkeletonModel, layout: BlobLayout, points, weights, pose: Pose,
              gate: float) -> Pose:
    """``pose`` with each arm at its best-scoring angles (see the module docstring).

    Parameters
    ----------
    model : SkeletonModel
    layout : BlobLayout
        The blobs (fixed sizes: their layout sigmas).
    points : ndarray, shape (N, 3)
        The frame's voxels (or the cells EM runs on), world, m.
    weights : ndarray, shape (N,)
        Their weights.
    pose : Pose
        The start pose of the frame.
    gate : float
        Outlier gate, Mahalanobis units (``TrackerParams.gate``).

    Returns
    -------
    Pose
        ``pose`` itself when there are no voxels; else ``pose`` with each arm's four angles
        replaced by the hypothesis that scores better than the start, if one does.
    """
    if points.shape[0] == 0:
        return pose
    fk0 = forward_kinematics(model, pose)
    means, covs = realign(layout, fk0.pivot_positions, fk0.joint_rotations)
    log_c = outlier_log_density(covs, gate)
    angles = np.array(pose.angles)
    scale = model.height_m / 1.75
    # the blobs' fixed sizes: eq. 18 inverted is R diag(sigma^-2) R^T, no matrix inversion
    inv_sig2 = layout.sigmas ** -2.0
    logdets = np.sum(np.log(layout.sigmas ** 2), axis=1)
    frames = layout.joints + 1
    R0 = fk0.joint_rotations[frames]
    inv0 = np.einsum('kij,kj,klj->kil', R0, inv_sig2, R0)
    hypotheses = np.array(ARM_HYPOTHESES)
    h_count = len(hypotheses)
    arms = [[model.joint_index(f'{side}_{j}') for j in ARM_JOINTS] for side in 'lr']
    # every hypothesis of both arms from the start pose (the other arm as it is), one call
    trials = np.tile(np.asarray(pose.angles, dtype=float), (2 * h_count, 1))
    for s, idx in enumerate(arms):
        trials[s * h_count:(s + 1) * h_count, idx] = hypotheses
    batch = forward_kinematics_batch(model, model.clamp(trials), pose.root_translation,
                                     pose.root_rotation)                     # eqs. 11-13
    # eqs. 17, 18 of every hypothesis at once
    R = batch.joint_rotations[:, frames]
    h_means = batch.pivot_positions[:, frames] + np.einsum('hkij,kj->hki', R, layout.attach)
    h_inv = np.einsum('hkij,kj,hklj->hkil', R, inv_sig2, R)
    for s, idx in enumerate(arms):
        # only the voxels within the arm's reach (plus a hand and a margin) can change
        # their blob between the hypotheses: score on them alone (about 3x fewer)
        shoulder = fk0.pivot_positions[idx[0] + 1]
        reach = float(model.lengths[idx[2]] + model.lengths[idx[3]]) + 0.25 * scale
        near = np.sum((points - shoulder) ** 2, axis=1) <= reach * reach
        # the blobs the arm's joints move; the others are the same in every hypothesis
        moving = np.isin(layout.joints, np.concatenate([model.subtree(j) for j in idx]))
        hyp = slice(s * h_count, (s + 1) * h_count)
        scores = np.empty(h_count + 1)
        _arm_scores(np.ascontiguousarray(points[near]), np.ascontiguousarray(weights[near]),
                    np.ascontiguousarray(means), inv0, logdets, moving,
                    np.ascontiguousarray(h_means[hyp]), np.ascontiguousarray(h_inv[hyp]),
                    float(log_c), scores)
        best = scores[0]
        choice = None
        for h in range(h_count):
            if scores[h + 1] > best:
                best, choice = scores[h + 1], h
        if choice is not None:
            angles[idx] = hypotheses[choice]
    return pose.replace(angles=model.clamp(angles))


@numba.njit(cache=True)
def _arm_scores(points, weights, means, inv, logdets, moving, h_means, h_inv, log_c, out):
    """Classification log-likelihood (:func:`blob_tracker.em.classification_log_likelihood`)
    of the start blobs (``out[0]``) and of each hypothesis ``h`` (``out[h + 1]``), whose blobs
    are the start's except the ``moving`` ones (``h_means[h]``, ``h_inv[h]``).

    The best density among the blobs that do not move is found once per voxel.
    """
    k_count = means.shape[0]
    h_count = h_means.shape[0]
    for h in range(h_count + 1):
        out[h] = 0.0
    for i in range(points.shape[0]):
        x0 = points[i, 0]
        x1 = points[i, 1]
        x2 = points[i, 2]
        fixed = 1e300
        start = 1e300
        for k in range(k_count):
            score = _mahalanobis2(inv[k], x0 - means[k, 0], x1 - means[k, 1],
                                  x2 - means[k, 2]) + logdets[k]
            if moving[k]:
                if score < start:
                    start = score
            elif score < fixed:
                fixed = score
        w = weights[i]
        out[0] += w * max(-0.5 * (min(fixed, start) + _LOG_2PI_3), log_c)
        for h in range(h_count):
            best = fixed
            for k in range(k_count):
                if not moving[k]:
                    continue
                score = _mahalanobis2(h_inv[h, k], x0 - h_means[h, k, 0],
                                      x1 - h_means[h, k, 1], x2 - h_means[h, k, 2]) + logdets[k]
                if score < best:
                    best = score
            out[h + 1] += w * max(-0.5 * (best + _LOG_2PI_3), log_c)
