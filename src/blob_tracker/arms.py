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

A forearm inside the trunk is no pose (``arm_trunk_clearance_m``, beyond the paper): where the
hull merges a hanging arm with the hip, the fit can fold the forearm into the trunk's voxels,
which explain it about as well, and the classification score then keeps it there. So a
hypothesis whose forearm passes nearer than the clearance to the trunk's axis (the spine
bones from the root to the base of the neck; the forearm sampled from 30 % of its length to
the wrist, :data:`FOREARM_SAMPLES`) never wins, and a start whose forearm does loses to the
best hypothesis that does not. (In the ground truth of the synthetic walks a forearm stays
0.13-0.23 m from that axis, 5th percentile; where the tracked wrist was more than 15 cm off,
the tracked forearm's median distance was 0.09-0.11 m.)

The check scores poses before any fit, and an arm far from every stock pose loses to a wrong
start that its blobs already explain; after a fit the same score tells them apart. So
:func:`check_arms` also returns each arm's runner-up (the pose that scored second), which the
tracker fits too (``probe_repeats``, :meth:`blob_tracker.fit.Fitter.fit_probes`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from blob_tracker.blobs import BlobLayout, squared_distances_to_segment
from blob_tracker.em import _LOG_2PI_3
from blob_tracker.silhouette import REST_BODY_DILATION, SilhouetteTerm, arm_gains, body_segments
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
#: Where along the forearm (elbow 0, wrist 1) its clearance from the trunk is tested.
FOREARM_SAMPLES = np.linspace(0.3, 1.0, 8)


@dataclass(frozen=True, eq=False)
class ArmCheck:
    """Outcome of :func:`check_arms`.

    Attributes
    ----------
    pose : Pose
        The start pose with each arm at its best-scoring angles.
    runners_up : tuple of (ndarray (4,) or None)
        Per arm (left, right), the :data:`ARM_JOINTS` angles of the pose that scored second
        (the start's own, when a hypothesis won), for the tracker's arm probes
        (``probe_repeats``); None where no other pose qualified (no voxels, or every other
        pose's forearm inside the trunk).
    """

    pose: Pose
    runners_up: tuple

    def probes(self, model: SkeletonModel) -> list:
        """The runners-up as :meth:`blob_tracker.fit.Fitter.fit_probes` takes them: ``(joint
        indices (4,), angles (4,))`` per arm that has one."""
        return [(np.array([model.joint_index(f'{side}_{j}') for j in ARM_JOINTS]), angles)
                for side, angles in zip('lr', self.runners_up, strict=True)
                if angles is not None]


def best_arms(model: SkeletonModel, layout: BlobLayout, points, weights, pose: Pose,
              gate: float, trunk_clearance_m: float = 0.0,
              silhouette: SilhouetteTerm | None = None) -> Pose:
    """``pose`` with each arm at its best-scoring angles (see the module docstring):
    :func:`check_arms`'s pose."""
    return check_arms(model, layout, points, weights, pose, gate, trunk_clearance_m,
                      silhouette).pose


def check_arms(model: SkeletonModel, layout: BlobLayout, points, weights, pose: Pose,
               gate: float, trunk_clearance_m: float = 0.0,
               silhouette: SilhouetteTerm | None = None) -> ArmCheck:
    """Each arm at its best-scoring angles, and the pose that scored second (module docstring).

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
    trunk_clearance_m : float
        ``TrackerParams.arm_trunk_clearance_m`` (0: no test): a forearm nearer than this (for
        a 1.75 m subject; scaled with the height) to the trunk's axis is inside the trunk
        (module docstring).
    silhouette : SilhouetteTerm, optional
        The frame's silhouettes: each arm pose's silhouette gain
        (:func:`blob_tracker.silhouette.arm_gains`), times its weight, is added to its score.

    Returns
    -------
    ArmCheck
        Its pose is ``pose`` itself when there are no voxels; else ``pose`` with each arm's
        four angles replaced by the hypothesis that scores better than the start, if one does.
    """
    if points.shape[0] == 0:
        return ArmCheck(pose, (None, None))
    points = np.ascontiguousarray(points, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    setup = _setup(model, layout)
    fk0 = forward_kinematics(model, pose)
    # the blobs' fixed sizes: eq. 18 inverted is R diag(sigma^-2) R^T, no matrix inversion,
    # and log det Sigma = sum log sigma^2 (outlier_log_density's median of them)
    log_c = float(-0.5 * (gate ** 2 + setup.median_logdet + _LOG_2PI_3))
    means = np.empty((1, layout.num_blobs, 3))
    inv0 = np.empty((1, layout.num_blobs, 3, 3))
    _realigned(fk0.joint_rotations[None], fk0.pivot_positions[None], setup.frames,
               layout.attach, setup.inv_sig2, means, inv0)               # eqs. 17, 18
    angles = np.array(pose.angles)
    hypotheses = setup.hypotheses
    h_count = len(hypotheses)
    # every hypothesis of both arms from the start pose (the other arm as it is), one call
    trials = np.tile(np.asarray(pose.angles, dtype=float), (2 * h_count, 1))
    for s, idx in enumerate(setup.arms):
        trials[s * h_count:(s + 1) * h_count, idx] = hypotheses
    batch = forward_kinematics_batch(model, model.clamp(trials), pose.root_translation,
                                     pose.root_rotation)                     # eqs. 11-13
    h_means = np.empty((2 * h_count, layout.num_blobs, 3))
    h_inv = np.empty((2 * h_count, layout.num_blobs, 3, 3))
    _realigned(batch.joint_rotations, batch.pivot_positions, setup.frames, layout.attach,
               setup.inv_sig2, h_means, h_inv)
    scores = np.empty(h_count + 1)
    check = trunk_clearance_m > 0
    if check:
        # both arms' forearms, the start's and every hypothesis's, in one test
        el, er = setup.forearms
        elbows = np.concatenate([fk0.pivot_positions[[el, er]], batch.pivot_positions[:h_count, el],
                                 batch.pivot_positions[h_count:, er]])
        wrists = np.concatenate([fk0.joint_positions[[el, er]], batch.joint_positions[:h_count, el],
                                 batch.joint_positions[h_count:, er]])
        flags = _forearm_in_trunk(elbows, wrists, fk0.joint_positions[setup.trunk],
                                  trunk_clearance_m * setup.scale)
        inside0 = flags[:2]
        inside = (flags[2:2 + h_count], flags[2 + h_count:])
    runners_up = []
    for s, idx in enumerate(setup.arms):
        # only the voxels within the arm's reach (plus a hand and a margin) can change
        # their blob between the hypotheses: score on them alone (about 3x fewer)
        shoulder = fk0.pivot_positions[idx[0] + 1]
        reach = setup.reach[s]
        hyp = slice(s * h_count, (s + 1) * h_count)
        _arm_scores(points, weights, shoulder, reach * reach, means[0], inv0[0], setup.logdets,
                    setup.moving[s], h_means[hyp], h_inv[hyp], log_c, scores)
        if silhouette is not None and silhouette.weight > 0.0:
            scores += silhouette.weight * _silhouette_gains(model, setup, s, fk0, batch, hyp,
                                                            silhouette)
        if check:
            # a forearm inside the trunk is no pose: the start loses to any hypothesis that is
            # not inside, and no hypothesis inside wins
            if inside0[s] and not np.all(inside[s]):
                scores[0] = -np.inf
            scores[1:][inside[s]] = -np.inf
        best = scores[0]
        choice = None
        for h in range(h_count):
            if scores[h + 1] > best:
                best, choice = scores[h + 1], h
        # the runner-up: the best-scoring pose other than the winner (row 0 is the start)
        rest = scores.copy()
        rest[0 if choice is None else choice + 1] = -np.inf
        second = int(np.argmax(rest))
        if np.isfinite(rest[second]):
            runners_up.append(np.array(pose.angles)[idx] if second == 0
                              else hypotheses[second - 1].copy())
        else:
            runners_up.append(None)
        if choice is not None:
            angles[idx] = hypotheses[choice]
    return ArmCheck(Pose._trusted(pose.root_translation, pose.root_rotation, model.clamp(angles),
                                  pose.joint_names), tuple(runners_up))


def _silhouette_gains(model, setup, s, fk0, batch, hyp, silhouette) -> np.ndarray:
    """(H + 1,) silhouette gains of arm ``s``: the start's, then each hypothesis's (the rest of
    the body as the start has it)."""
    rows = setup.arm_rows[s]
    rest = body_segments(model, fk0.joint_positions, fk0.pivot_positions, setup.rest_rows[s],
                         REST_BODY_DILATION)
    cands = [body_segments(model, fk0.joint_positions, fk0.pivot_positions, rows)]
    cands += [body_segments(model, batch.joint_positions[b], batch.pivot_positions[b], rows)
              for b in range(hyp.start, hyp.stop)]
    return arm_gains(silhouette.views, silhouette.masks, rest, np.stack(cands))


def _forearm_in_trunk(elbows, wrists, trunk, clearance) -> np.ndarray:
    """(B,) True where a sample of the forearm ``elbows`` (B, 3) -> ``wrists`` (B, 3)
    (:data:`FOREARM_SAMPLES`) lies nearer than ``clearance`` to the polyline ``trunk`` (P, 3)."""
    samples = elbows[:, None] + FOREARM_SAMPLES[None, :, None] * (wrists - elbows)[:, None]
    pts = samples.reshape(-1, 3)
    best = np.full(pts.shape[0], np.inf)
    for a, b in zip(trunk[:-1], trunk[1:], strict=True):
        best = np.minimum(best, squared_distances_to_segment(pts, a, b))
    return np.any(best.reshape(samples.shape[:2]) < clearance * clearance, axis=1)


@dataclass(frozen=True, eq=False)
class _Setup:
    arms: tuple            # each arm's joints of ARM_JOINTS
    forearms: tuple        # each arm's FK row of its forearm (elbow_flexion)
    trunk: np.ndarray      # FK rows of the trunk's axis: root, spine_1, spine_2, spine_3
    arm_rows: tuple        # each arm's FK rows (its joints' subtree)
    rest_rows: tuple       # each arm's complement: the FK rows of the rest of the body
    scale: float           # the subject's height over 1.75 m
    reach: tuple           # each arm's reach from the shoulder, m
    moving: tuple          # (K,) bool per arm: the blobs its joints move
    frames: np.ndarray     # (K,) FK row of each blob's bone
    inv_sig2: np.ndarray   # (K, 3) sigma^-2 of the layout
    logdets: np.ndarray    # (K,) sum log sigma^2
    median_logdet: float
    hypotheses: np.ndarray


@lru_cache(maxsize=16)
def _setup(model: SkeletonModel, layout: BlobLayout) -> _Setup:
    """What :func:`best_arms` needs of a model and its blobs (the same every frame)."""
    arms = tuple([model.joint_index(f'{side}_{j}') for j in ARM_JOINTS] for side in 'lr')
    scale = model.height_m / 1.75
    reach = tuple(float(model.lengths[idx[2]] + model.lengths[idx[3]]) + 0.25 * scale
                  for idx in arms)
    # each arm's joints and all below them: the blobs they move, the bones they draw
    subtrees = [np.concatenate([model.subtree(j) for j in idx]) for idx in arms]
    moving = tuple(np.isin(layout.joints, sub) for sub in subtrees)
    logdets = np.sum(np.log(layout.sigmas ** 2), axis=1)
    forearms = tuple(model.joint_index(f'{side}_elbow_flexion') + 1 for side in 'lr')
    trunk = np.array([0] + [model.joint_index(n) + 1 for n in ('spine_1', 'spine_2', 'spine_3')])
    inside = [np.isin(np.arange(model.num_joints), sub) for sub in subtrees]
    arm_rows = tuple((np.flatnonzero(m) + 1).tolist() for m in inside)
    rest_rows = tuple((np.flatnonzero(~m) + 1).tolist() for m in inside)
    return _Setup(arms=arms, forearms=forearms, trunk=trunk, arm_rows=arm_rows,
                  rest_rows=rest_rows, scale=scale, reach=reach,
                  moving=moving,
                  frames=np.ascontiguousarray(layout.joints + 1, dtype=np.int64),
                  inv_sig2=np.ascontiguousarray(layout.sigmas ** -2.0),
                  logdets=logdets, median_logdet=float(np.median(logdets)),
                  hypotheses=np.array(ARM_HYPOTHESES))


@numba.njit(cache=True)
def _realigned(rot, piv, frames, attach, inv_sig2, means, inv):
    """Eqs. 17, 18 of the blobs for ``B`` posed skeletons (``rot`` (B, n + 1, 3, 3), ``piv``
    (B, n + 1, 3)): ``means`` (B, K, 3) and the inverse covariances ``inv`` (B, K, 3, 3),
    ``R diag(sigma^-2) R^T``."""
    for b in range(rot.shape[0]):
        for k in range(frames.shape[0]):
            f = frames[k]
            R = rot[b, f]
            for a in range(3):
                means[b, k, a] = (piv[b, f, a] + R[a, 0] * attach[k, 0] + R[a, 1] * attach[k, 1]
                                  + R[a, 2] * attach[k, 2])
            for a in range(3):
                for c in range(3):
                    inv[b, k, a, c] = (R[a, 0] * inv_sig2[k, 0] * R[c, 0]
                                       + R[a, 1] * inv_sig2[k, 1] * R[c, 1]
                                       + R[a, 2] * inv_sig2[k, 2] * R[c, 2])


@numba.njit(cache=True)
def _fold_min(X, Y, Z, mean, L, logdet, best):
    """``best[i] = min(best[i], d^2(x_i) + logdet)`` for one blob (the arithmetic of
    :func:`blob_tracker.em._mahalanobis2`, over the coordinate arrays: vectorised)."""
    m0 = mean[0]
    m1 = mean[1]
    m2 = mean[2]
    l00 = L[0, 0]
    l11 = L[1, 1]
    l22 = L[2, 2]
    l01 = L[0, 1]
    l02 = L[0, 2]
    l12 = L[1, 2]
    for i in range(X.shape[0]):
        d0 = X[i] - m0
        d1 = Y[i] - m1
        d2 = Z[i] - m2
        score = (l00 * d0 * d0 + l11 * d1 * d1 + l22 * d2 * d2
                 + 2.0 * (l01 * d0 * d1 + l02 * d0 * d2 + l12 * d1 * d2)) + logdet
        if score < best[i]:
            best[i] = score


@numba.njit(cache=True)
def _arm_scores(points, weights, shoulder, reach2, means, inv, logdets, moving, h_means, h_inv,
                log_c, out):
    """Classification log-likelihood (:func:`blob_tracker.em.classification_log_likelihood`)
    of the start blobs (``out[0]``) and of each hypothesis ``h`` (``out[h + 1]``), whose blobs
    are the start's except the ``moving`` ones (``h_means[h]``, ``h_inv[h]``), on the points
    within ``sqrt(reach2)`` of the ``shoulder``.

    The best density among the blobs that do not move is found once per voxel; every blob is
    evaluated over all voxels at once.
    """
    h_count = h_means.shape[0]
    near = np.empty(points.shape[0], dtype=np.int64)
    n = 0
    for i in range(points.shape[0]):
        d = ((points[i, 0] - shoulder[0]) ** 2 + (points[i, 1] - shoulder[1]) ** 2
             + (points[i, 2] - shoulder[2]) ** 2)
        if d <= reach2:
            near[n] = i
            n += 1
    X = np.empty(n)
    Y = np.empty(n)
    Z = np.empty(n)
    W = np.empty(n)
    for j in range(n):
        X[j] = points[near[j], 0]
        Y[j] = points[near[j], 1]
        Z[j] = points[near[j], 2]
        W[j] = weights[near[j]]
    fixed = np.full(n, 1e300)
    for k in range(means.shape[0]):
        if not moving[k]:
            _fold_min(X, Y, Z, means[k], inv[k], logdets[k], fixed)
    best = fixed.copy()
    for h in range(-1, h_count):
        best[:] = fixed
        for k in range(means.shape[0]):
            if moving[k]:
                if h < 0:
                    _fold_min(X, Y, Z, means[k], inv[k], logdets[k], best)
                else:
                    _fold_min(X, Y, Z, h_means[h, k], h_inv[h, k], logdets[k], best)
        total = 0.0
        for i in range(n):
            total += W[i] * max(-0.5 * (best[i] + _LOG_2PI_3), log_c)
        out[h + 1] = total
