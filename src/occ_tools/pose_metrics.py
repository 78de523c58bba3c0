"""Pose-sequence metrics of the field, beyond MPJPE: pure numpy, shared by eval and the devloop.

Every function takes keypoint sequences of shape ``(F, 15, 3)`` in metres, in the order of
:data:`occ_msgs_py.topics.KEYPOINT_NAMES`, with NaN rows for frames without output, and returns
millimetres (or frames). The definitions:

- **PA-MPJPE** (:func:`procrustes_errors`): each frame's predicted keypoints are first aligned to
  the truth by the similarity transform (rotation, translation and scale) that minimises the
  squared error (Umeyama's closed form, by SVD), then the per-joint distances are averaged. It
  measures the pose alone, without the global position, orientation and size.
- **Bone-length error** (:func:`bone_lengths`): the distance between the two keypoints of each
  segment of :data:`SEGMENTS` (the 14 bones of the keypoint skeleton and the shoulder and hip
  widths), compared frame by frame with the truth's: the mean absolute difference, and per
  segment the mean signed difference (positive: the estimate is too long).
- **Jitter** (:func:`jitter`): the mean norm of the second difference
  ``x[t+1] - 2 x[t] + x[t-1]`` over the keypoints and the frame triples where all three frames
  have output; the truth's jitter over the same triples is the motion's own (mm per frame^2).
- **Bias in the body frame** (:func:`body_frame_bias`): each keypoint's error expressed in the
  truth's body frame of its frame (origin the true pelvis, x forward, y left (the right hip to
  the left hip), z up (towards the neck, made orthogonal to y)), averaged over the frames: a
  constant placement error of the skeleton, as opposed to tracking. The error left once each
  keypoint's bias is removed is the debiased MPJPE.
- **Lag** (:func:`lag_frames`): the shift of the estimate against the truth that maximises the
  cross-correlation of their keypoint velocities (mean removed per keypoint and axis), refined to
  a fraction of a frame by a parabola through the peak; positive when the estimate trails.
"""

from __future__ import annotations

import numpy as np

from occ_msgs_py.topics import KEYPOINT_NAMES

_K = {name: i for i, name in enumerate(KEYPOINT_NAMES)}

#: Segments of the keypoint skeleton: (name, keypoint, keypoint).
SEGMENTS = (
    ('spine', 'pelvis', 'neck'),
    ('neck_head', 'neck', 'head'),
    ('l_clavicle', 'neck', 'l_shoulder'),
    ('l_upper_arm', 'l_shoulder', 'l_elbow'),
    ('l_forearm', 'l_elbow', 'l_wrist'),
    ('r_clavicle', 'neck', 'r_shoulder'),
    ('r_upper_arm', 'r_shoulder', 'r_elbow'),
    ('r_forearm', 'r_elbow', 'r_wrist'),
    ('l_pelvis', 'pelvis', 'l_hip'),
    ('l_thigh', 'l_hip', 'l_knee'),
    ('l_shank', 'l_knee', 'l_ankle'),
    ('r_pelvis', 'pelvis', 'r_hip'),
    ('r_thigh', 'r_hip', 'r_knee'),
    ('r_shank', 'r_knee', 'r_ankle'),
    ('shoulder_width', 'l_shoulder', 'r_shoulder'),
    ('hip_width', 'l_hip', 'r_hip'),
)


def _frames_with_both(pred, truth) -> np.ndarray:
    """Mask (F,) of the frames where every keypoint of both sequences is finite."""
    return np.all(np.isfinite(pred), axis=(1, 2)) & np.all(np.isfinite(truth), axis=(1, 2))


def similarity_align(source, target) -> np.ndarray:
    """``source`` moved by the similarity transform that best fits it to ``target``.

    Parameters
    ----------
    source, target : array-like, shape (..., n, 3)
        Point sets in correspondence (any leading axes: one alignment per set).

    Returns
    -------
    ndarray, shape (..., n, 3)
        ``s R source + t`` with the rotation ``R`` (det +1), scale ``s`` > 0 and translation
        ``t`` that minimise the sum of squared distances to ``target`` (Umeyama 1991):

    .. math::

        U D V^T = \\operatorname{svd}(T_c^T S_c),\\quad R = U\\,\\operatorname{diag}(1, 1,
        \\det U V^T)\\,V^T,\\quad s = \\operatorname{tr}(D E) / \\lVert S_c \\rVert^2
    """
    src = np.asarray(source, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    mu_s = src.mean(axis=-2, keepdims=True)
    mu_t = tgt.mean(axis=-2, keepdims=True)
    s_c, t_c = src - mu_s, tgt - mu_t
    cov = np.einsum('...ni,...nj->...ij', t_c, s_c)
    U, D, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U @ Vt))
    sign = np.where(sign == 0, 1.0, sign)
    E = np.ones(D.shape)
    E[..., 2] = sign
    R = np.einsum('...ij,...j,...jk->...ik', U, E, Vt)
    var = np.sum(s_c ** 2, axis=(-2, -1))
    scale = np.sum(D * E, axis=-1) / np.where(var > 0, var, 1.0)
    return scale[..., None, None] * np.einsum('...ij,...nj->...ni', R, s_c) + mu_t


def procrustes_errors(pred, truth) -> np.ndarray:
    """Per-frame Procrustes-aligned errors, mm, shape (F, 15); NaN rows where a frame lacks
    output or truth (module docstring, PA-MPJPE)."""
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    out = np.full(pred.shape[:2], np.nan)
    ok = _frames_with_both(pred, truth)
    if np.any(ok):
        aligned = similarity_align(pred[ok], truth[ok])
        out[ok] = 1e3 * np.linalg.norm(aligned - truth[ok], axis=-1)
    return out


def segment_lengths(keypoints) -> np.ndarray:
    """Length of each segment of :data:`SEGMENTS` per frame, m, shape (F, len(SEGMENTS))."""
    kp = np.asarray(keypoints, dtype=np.float64)
    a = kp[:, [_K[s[1]] for s in SEGMENTS]]
    b = kp[:, [_K[s[2]] for s in SEGMENTS]]
    return np.linalg.norm(b - a, axis=-1)


def bone_lengths(pred, truth) -> dict:
    """Bone-length errors (module docstring), mm.

    Returns
    -------
    dict
        ``'mean_abs_mm'``: the mean over segments and frames of ``|l_pred - l_truth|``;
        ``'per_segment_mm'``: segment name -> mean signed ``l_pred - l_truth``;
        ``'per_segment_abs_mm'``: segment name -> mean absolute difference. NaN without frames.
    """
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    ok = _frames_with_both(pred, truth)
    names = [s[0] for s in SEGMENTS]
    if not np.any(ok):
        nan = {n: float('nan') for n in names}
        return {'mean_abs_mm': float('nan'), 'per_segment_mm': nan,
                'per_segment_abs_mm': dict(nan)}
    diff = 1e3 * (segment_lengths(pred[ok]) - segment_lengths(truth[ok]))
    return {'mean_abs_mm': float(np.mean(np.abs(diff))),
            'per_segment_mm': {n: float(v) for n, v in zip(names, diff.mean(axis=0),
                                                           strict=True)},
            'per_segment_abs_mm': {n: float(v) for n, v in
                                   zip(names, np.abs(diff).mean(axis=0), strict=True)}}


def jitter(pred, truth) -> tuple[float, float]:
    """``(jitter of pred, jitter of truth)``, mm per frame^2, over the same frame triples
    (module docstring); NaN when no three consecutive frames have output."""
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    ok = _frames_with_both(pred, truth)
    triple = ok[:-2] & ok[1:-1] & ok[2:]
    if pred.shape[0] < 3 or not np.any(triple):
        return float('nan'), float('nan')

    def second(x):
        acc = x[2:] - 2.0 * x[1:-1] + x[:-2]
        return 1e3 * float(np.mean(np.linalg.norm(acc[triple], axis=-1)))

    return second(pred), second(truth)


def body_frames(truth) -> np.ndarray:
    """Rotation (F, 3, 3) of the truth's body frame per frame, columns x forward, y left, z up
    in the world (module docstring); NaN where the truth is missing."""
    kp = np.asarray(truth, dtype=np.float64)
    y = kp[:, _K['l_hip']] - kp[:, _K['r_hip']]
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    up = kp[:, _K['neck']] - kp[:, _K['pelvis']]
    z = up - np.sum(up * y, axis=-1, keepdims=True) * y
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def body_frame_bias(pred, truth) -> tuple[np.ndarray, float]:
    """``(bias (15, 3) mm, debiased MPJPE mm)``: each keypoint's mean error in the truth's body
    frame (x forward, y left, z up), and the MPJPE once each keypoint's bias is removed."""
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    ok = _frames_with_both(pred, truth)
    if not np.any(ok):
        return np.full((len(KEYPOINT_NAMES), 3), np.nan), float('nan')
    R = body_frames(truth[ok])
    local = 1e3 * np.einsum('fji,fkj->fki', R, pred[ok] - truth[ok])
    bias = local.mean(axis=0)
    return bias, float(np.mean(np.linalg.norm(local - bias, axis=-1)))


def lag_frames(pred, truth, max_shift: int = 5) -> float:
    """Lag of ``pred`` behind ``truth`` in frames (module docstring); NaN when too short.

    Only runs of frames where both have output are used; a shift ``s`` compares the estimate's
    velocity at ``t`` with the truth's at ``t - s``.
    """
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    ok = _frames_with_both(pred, truth)
    pair = ok[1:] & ok[:-1]
    if np.count_nonzero(pair) < 4 * max_shift + 4:
        return float('nan')
    vp = np.where(pair[:, None, None], np.diff(pred, axis=0), np.nan)
    vt = np.where(pair[:, None, None], np.diff(truth, axis=0), np.nan)
    vp = vp - np.nanmean(vp, axis=0)
    vt = vt - np.nanmean(vt, axis=0)
    n = vp.shape[0]
    shifts = np.arange(-max_shift, max_shift + 1)
    corr = np.full(shifts.size, -np.inf)
    for i, s in enumerate(shifts):
        a = vp[max(s, 0):n + min(s, 0)]
        b = vt[max(-s, 0):n - max(s, 0)]
        prod = np.sum(a * b, axis=-1)
        norm = np.sqrt(np.nansum(a * a) * np.nansum(b * b))
        good = np.isfinite(prod)
        if np.any(good) and norm > 0:
            corr[i] = np.sum(prod[good]) / norm
    i = int(np.argmax(corr))
    lag = float(shifts[i])
    if 0 < i < shifts.size - 1 and np.all(np.isfinite(corr[i - 1:i + 2])):
        a, b, c = corr[i - 1], corr[i], corr[i + 1]
        curve = a - 2.0 * b + c
        if curve < 0:
            lag += float(np.clip(0.5 * (a - c) / curve, -0.5, 0.5))
    return lag


def sequence_metrics(pred, truth) -> dict:
    """Every metric of the module docstring as JSON-ready numbers (mm, frames).

    Keys: ``pa_mpjpe_mm``, ``bone_length_error_mm``, ``bone_length_bias_mm`` (segment -> mean
    signed mm), ``jitter_mm``, ``jitter_truth_mm``, ``jitter_ratio``, ``lag_frames``,
    ``per_keypoint_bias_mm`` (keypoint -> [x forward, y left, z up] mm), ``debiased_mpjpe_mm``.
    """
    pa = procrustes_errors(pred, truth)
    bones = bone_lengths(pred, truth)
    jit, jit_truth = jitter(pred, truth)
    bias, debiased = body_frame_bias(pred, truth)

    def num(x):
        return None if not np.isfinite(x) else round(float(x), 4)

    return {
        'pa_mpjpe_mm': num(np.nanmean(pa)) if np.any(np.isfinite(pa)) else None,
        'bone_length_error_mm': num(bones['mean_abs_mm']),
        'bone_length_bias_mm': {k: num(v) for k, v in bones['per_segment_mm'].items()},
        'jitter_mm': num(jit),
        'jitter_truth_mm': num(jit_truth),
        'jitter_ratio': num(jit / jit_truth) if np.isfinite(jit) and jit_truth > 0 else None,
        'lag_frames': num(lag_frames(pred, truth)),
        'per_keypoint_bias_mm': {name: [num(v) for v in bias[k]]
                                 for k, name in enumerate(KEYPOINT_NAMES)},
        'debiased_mpjpe_mm': num(debiased),
    }
