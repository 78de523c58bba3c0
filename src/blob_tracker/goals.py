"""Step iii, first phase: goal positions of the joints from the blobs (the paper's Algorithm 2).

Each ``'bone'`` blob is a virtual spring on its bone: the blob's mean pulls the bone's attachment
point and the blob's main axis pulls the bone's direction. The joints are the bones' end points
(base: the end point of the parent frame, tip: the bone's own end point), shared between a bone
and its children. Algorithm 2, for every bone, with the current goals of its base ``B`` and tip
``T``, its blob's mean ``mu`` and main axis ``v`` (oriented like ``T - B``) and its length ``l``:

1. the tip goal turns about the base onto the blob axis: ``T = B + l v``;
2. base and tip translate together by the part of ``mu - (B + alpha v)`` perpendicular to the
   bone (the projection error of the mean onto the bone), plus ``along_gain`` times the part along
   it (``alpha``: the blob's attachment point along the bone);
3. the base goal turns about the tip onto the blob axis: ``B = T - l v`` (with one axis per blob
   this keeps the bone on the axis after step 2);
4. the goals that several bones propose for one joint (a bone's tip, its children's bases) are
   merged into their weighted mean;

repeated while the goals still move (sum of squared displacements at least ``tol_m^2``), at most
``max_iterations`` times. A blob whose covariance is nearly isotropic in the plane of its two
largest axes (``ratio < min_axis_ratio``) has no reliable main axis: its bone keeps its current
direction and only translates; so does a blob the layout does not make longer along its bone
than across it (the caller's ``axis_blobs``). A blob that EM could not update (too few voxels)
gives no goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from blob_tracker.blobs import BlobLayout
from blob_tracker.em import _cov_eig3
from skeleton_ik.model import ROOT_NAME, SkeletonModel


@dataclass(frozen=True)
class GoalSet:
    """Goals for the CCD solver.

    Attributes
    ----------
    keys : tuple of str
        Goal keys of :meth:`skeleton_ik.ccd.CCDSolver.solve`: joint names (their end points) or
        ``'root'``.
    positions : ndarray, shape (m, 3)
        Goal positions, world, m.
    weights : ndarray, shape (m,)
        Sum of the weights of the blobs that proposed each goal.
    iterations : int
        Algorithm 2 iterations run.
    """

    keys: tuple
    positions: np.ndarray
    weights: np.ndarray
    iterations: int

    def as_dict(self) -> dict:
        return {k: p for k, p in zip(self.keys, self.positions, strict=True)}


@dataclass(frozen=True)
class BoneTable:
    """The bones that carry ``'bone'`` blobs, as frame rows of the forward-kinematics arrays."""

    blob_index: np.ndarray   # (b,) blob of each bone
    base_frame: np.ndarray   # (b,) FK row of the bone's base (its parent's end point)
    tip_frame: np.ndarray    # (b,) FK row of the bone's tip (its own end point)
    lengths: np.ndarray      # (b,) bone lengths, m
    alphas: np.ndarray       # (b,) attachment point along the bone, m


def bone_table(model: SkeletonModel, layout: BlobLayout) -> BoneTable:
    """Bones of the ``'bone'`` blobs; ValueError names a blob on a bone it cannot pull.

    A bone's base must be its parent's end point (zero pivot offset), which holds for every bone
    with a length in the default model (the offsets sit on zero-length shoulder and hip joints).
    """
    rows = []
    for k in np.flatnonzero(layout.is_bone):
        j = int(layout.joints[k])
        name = layout.names[k]
        if model.lengths[j] <= 0.0:
            raise ValueError(f'blob "{name}" is on joint "{model.joint_names[j]}", which has no '
                             'bone (length 0)')
        if np.any(model.offsets[j] != 0.0):
            raise ValueError(f'blob "{name}": joint "{model.joint_names[j]}" has a pivot offset; '
                             'its base is not a joint end point')
        rows.append((k, model.parents[j] + 1, j + 1, model.lengths[j], layout.attach[k, 0]))
    if not rows:
        z = np.zeros(0, dtype=np.int64)
        return BoneTable(z, z, z, np.zeros(0), np.zeros(0))
    a = list(zip(*rows, strict=True))
    return BoneTable(blob_index=np.array(a[0], dtype=np.int64),
                     base_frame=np.array(a[1], dtype=np.int64),
                     tip_frame=np.array(a[2], dtype=np.int64), lengths=np.array(a[3], float),
                     alphas=np.array(a[4], float))


def main_axes(covs) -> tuple[np.ndarray, np.ndarray]:
    """Unit main axis of each covariance and the ratio of its two largest standard deviations.

    Returns
    -------
    axes : ndarray, shape (K, 3)
    ratios : ndarray, shape (K,)
        ``sigma_1 / sigma_2`` (>= 1).
    """
    vals, vecs = np.linalg.eigh(np.asarray(covs))
    vals = np.maximum(vals, 1e-18)
    return vecs[..., :, 2], np.sqrt(vals[..., 2] / vals[..., 1])


@numba.njit(cache=True)
def _main_axes(covs, axes, ratios):
    """:func:`main_axes` in a kernel (Jacobi eigen-decomposition, the same axes up to sign)."""
    vals = np.empty(3)
    vecs = np.empty((3, 3))
    for k in range(covs.shape[0]):
        c = covs[k]
        _cov_eig3(c, vals, vecs)
        for a in range(3):
            axes[k, a] = vecs[a, 2]
        ratios[k] = math.sqrt(max(vals[2], 1e-18) / max(vals[1], 1e-18))


@numba.njit(cache=True)
def _algorithm2(goals, base_f, tip_f, lengths, alphas, w, mu, axes, use_axis, end_f, end_p,
                end_w, frames, along_gain, tol_m, max_iterations, wsum):
    """Steps 1-4 of Algorithm 2 repeated (see :func:`compute_goals`), in place on ``goals``;
    ``wsum`` receives the merged weight of every frame; returns the iterations run.

    The arithmetic of the former numpy version, bone by bone (the merge of step 4 sums the
    bases, then the tips, then the fixed goals, in the same order).
    """
    b_count = base_f.shape[0]
    n = goals.shape[0]
    Bs = np.empty((b_count, 3))
    Ts = np.empty((b_count, 3))
    acc = np.empty((n, 3))
    wsum[:] = 0.0
    for b in range(b_count):
        wsum[base_f[b]] += w[b]
    for b in range(b_count):
        wsum[tip_f[b]] += w[b]
    for e in range(end_f.shape[0]):
        wsum[end_f[e]] += end_w[e]
    iterations = 0
    for _ in range(max_iterations):
        iterations += 1
        for b in range(b_count):
            B0 = goals[base_f[b], 0]
            B1 = goals[base_f[b], 1]
            B2 = goals[base_f[b], 2]
            d0 = goals[tip_f[b], 0] - B0
            d1 = goals[tip_f[b], 1] - B1
            d2 = goals[tip_f[b], 2] - B2
            norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if norm > 1e-9:
                c0 = d0 / norm
                c1 = d1 / norm
                c2 = d2 / norm
            else:
                c0, c1, c2 = axes[b, 0], axes[b, 1], axes[b, 2]
            if use_axis[b]:
                sign = -1.0 if axes[b, 0] * c0 + axes[b, 1] * c1 + axes[b, 2] * c2 < 0.0 else 1.0
                v0, v1, v2 = axes[b, 0] * sign, axes[b, 1] * sign, axes[b, 2] * sign
            else:
                v0, v1, v2 = c0, c1, c2
            # 1. the tip turns about the base onto the blob axis
            length = lengths[b]
            T0 = B0 + length * v0
            T1 = B1 + length * v1
            T2 = B2 + length * v2
            # 2. translate by the projection error of the mean onto the bone (and part of the
            #    along-bone error of the attachment point)
            a = alphas[b]
            e0 = mu[b, 0] - (B0 + a * v0)
            e1 = mu[b, 1] - (B1 + a * v1)
            e2 = mu[b, 2] - (B2 + a * v2)
            along = e0 * v0 + e1 * v1 + e2 * v2
            s0 = e0 - along * v0 + along_gain * along * v0
            s1 = e1 - along * v1 + along_gain * along * v1
            s2 = e2 - along * v2 + along_gain * along * v2
            T0 += s0
            T1 += s1
            T2 += s2
            # 3. the base turns about the tip onto the blob axis
            Bs[b, 0] = T0 - length * v0
            Bs[b, 1] = T1 - length * v1
            Bs[b, 2] = T2 - length * v2
            Ts[b, 0] = T0
            Ts[b, 1] = T1
            Ts[b, 2] = T2
        # 4. merge the proposals for each joint (a bone's tip, its children's bases)
        acc[:, :] = 0.0
        for b in range(b_count):
            f = base_f[b]
            for k in range(3):
                acc[f, k] += w[b] * Bs[b, k]
        for b in range(b_count):
            f = tip_f[b]
            for k in range(3):
                acc[f, k] += w[b] * Ts[b, k]
        for e in range(end_f.shape[0]):
            f = end_f[e]
            for k in range(3):
                acc[f, k] += end_w[e] * end_p[e, k]
        moved = 0.0
        for i in range(frames.shape[0]):
            f = frames[i]
            for k in range(3):
                new = acc[f, k] / wsum[f]
                d = new - goals[f, k]
                moved += d * d
                goals[f, k] = new
        if moved < tol_m * tol_m:
            break
    return iterations


def compute_goals(model: SkeletonModel, bones: BoneTable, joint_positions, means, covs,
                  usable, blob_weights=None, axis_blobs=None, min_axis_ratio: float = 1.3,
                  along_gain: float = 0.5, tol_m: float = 1e-3, max_iterations: int = 10,
                  end_goals=None) -> GoalSet:
    """Algorithm 2: goal positions of the joints from the blobs (see the module docstring).

    Parameters
    ----------
    model : SkeletonModel
    bones : BoneTable
        From :func:`bone_table`.
    joint_positions : ndarray, shape (n + 1, 3)
        Current end points of every frame (``FKResult.joint_positions``), m: the starting goals.
    means : ndarray, shape (K, 3)
        Blob means after EM, m.
    covs : ndarray, shape (K, 3, 3)
        Blob covariances after EM, m^2.
    usable : ndarray of bool, shape (K,)
        Blobs that EM re-estimated from enough voxels.
    blob_weights : ndarray, shape (K,), optional
        Merge weight of each blob (default 1).
    axis_blobs : ndarray of bool, shape (K,), optional
        Blobs whose main axis may steer their bone (default all). Blobs that are not longer
        along their bone than across it (pelvis, chest, head) should be left out: their largest
        axis is lateral, and following it would lay the spine on its side.
    min_axis_ratio : float
        Below this ``sigma_1 / sigma_2`` a blob's axis is not used (step 1 and 3 skipped).
    along_gain : float
        Share of the along-bone error of step 2 that is corrected, in [0, 1].
    tol_m : float
        Stop when the goals moved by less than this (root of the sum of squares), m.
    max_iterations : int
    end_goals : tuple (frames (a,), positions (a, 3), weights (a,)), optional
        Fixed proposals for the end points of some frames, merged in step 4 with the bones'
        proposals: the goals the tracker derives from the ``'absorber'`` blobs (a hand blob's
        mean, less its offset from the wrist, is a goal for the wrist). Not in the paper.

    Returns
    -------
    GoalSet
        Only the joints some usable blob proposed a goal for.
    """
    pos = np.asarray(joint_positions, dtype=float)
    active = np.asarray(usable, dtype=bool)[bones.blob_index]
    if end_goals is not None and len(end_goals[0]):
        end_f = np.asarray(end_goals[0], dtype=np.int64)
        end_p = np.asarray(end_goals[1], dtype=float)
        end_w = np.asarray(end_goals[2], dtype=float)
    else:
        end_f, end_p, end_w = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0)
    if not np.any(active):
        frames = np.unique(end_f)
        acc = np.zeros_like(pos)
        wsum = np.zeros(pos.shape[0])
        np.add.at(acc, end_f, end_w[:, None] * end_p)
        np.add.at(wsum, end_f, end_w)
        keys = tuple(ROOT_NAME if f == 0 else model.joint_names[f - 1] for f in frames)
        return GoalSet(keys=keys, positions=acc[frames] / wsum[frames, None],
                       weights=wsum[frames], iterations=0)
    bi = bones.blob_index[active]
    base_f = bones.base_frame[active]
    tip_f = bones.tip_frame[active]
    lengths = bones.lengths[active]
    alphas = bones.alphas[active]
    w = np.ones(bi.size) if blob_weights is None else np.asarray(blob_weights, float)[bi]
    mu = np.asarray(means, dtype=float)[bi]
    axes = np.empty((bi.size, 3))
    ratios = np.empty(bi.size)
    _main_axes(np.ascontiguousarray(np.asarray(covs, dtype=float)[bi]), axes, ratios)
    use_axis = ratios >= min_axis_ratio
    if axis_blobs is not None:
        use_axis &= np.asarray(axis_blobs, dtype=bool)[bi]
    frames = np.unique(np.concatenate([base_f, tip_f, end_f]))
    goals = np.ascontiguousarray(pos.copy())
    wsum = np.zeros(goals.shape[0])
    iterations = _algorithm2(goals, base_f, tip_f, lengths, alphas, w, mu,
                             axes, use_axis,
                             end_f, end_p, end_w, frames, float(along_gain), float(tol_m),
                             int(max_iterations), wsum)
    keys = tuple(ROOT_NAME if f == 0 else model.joint_names[f - 1] for f in frames)
    return GoalSet(keys=keys, positions=goals[frames], weights=wsum[frames],
                   iterations=iterations)


#: A corner (a bent elbow or knee) is where the main axes of its two bones' blobs meet, when
#: they do at more than about 37 deg (the cosine of their angle below this) ...
CORNER_AXES_COS = 0.8
#: ... and pass within this of each other, m.
CORNER_AXES_GAP_M = 0.03


def corner_from_axes(upper_mean, upper_cov, fore_mean, fore_cov) -> np.ndarray | None:
    r"""Where the main axes of the blobs of two bones meet (a bent elbow or knee), world, m.

    Parameters
    ----------
    upper_mean, fore_mean : array-like, shape (3,)
        The EM means of the blobs of the upper bone (upper arm, thigh) and of the lower one
        (forearm, shank), m.
    upper_cov, fore_cov : array-like, shape (3, 3)
        Their EM covariances, m^2 (the main axis is the eigenvector of the largest eigenvalue).

    Returns
    -------
    ndarray, shape (3,) or None
        The mid-point of the two axis lines' closest approach; None where the axes are within
        about 37 deg of parallel (:data:`CORNER_AXES_COS`: a straight limb has no corner) or pass
        further than :data:`CORNER_AXES_GAP_M` apart.

    .. math:: \min_{s, t} \| (m_u + s\,a_u) - (m_f + t\,a_f) \|
    """
    mu = np.asarray(upper_mean, dtype=float)
    mf = np.asarray(fore_mean, dtype=float)
    (au, af), _ = main_axes(np.stack([upper_cov, fore_cov]).astype(float))
    b = float(au @ af)
    if abs(b) >= CORNER_AXES_COS:
        return None
    w = mu - mf
    d, e = float(au @ w), float(af @ w)
    den = 1.0 - b * b
    su = (b * e - d) / den
    tf = (e - b * d) / den
    pu, pf = mu + su * au, mf + tf * af
    if np.linalg.norm(pu - pf) > CORNER_AXES_GAP_M:
        return None
    return 0.5 * (pu + pf)
