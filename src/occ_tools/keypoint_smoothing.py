"""An offline, zero-lag smoother of keypoint trajectories (not for live use: it looks ahead).

:func:`smooth_centred` replaces every keypoint of a frame by the mean of the same keypoint over
the ``window`` frames centred on it. A centred window has no lag (its phase response is zero);
within ``window // 2`` frames of the start or end of a run of frames with output (a lost frame
ends a run) the window shrinks symmetrically, down to the frame itself. Used by ``occ-mocap
eval --smooth`` (which also writes the smoothed keypoints) and reported by the devloop; the live
tracker's temporal model is the causal :mod:`blob_tracker.smoothing`.

Window 5 was chosen on the tuning sequences of issue 10 (docs/tracker_parameters.md): against
the mean over 3 frames and quadratic or cubic Savitzky-Golay windows of 5 to 9 frames it gave
the lowest MPJPE on four of the five.
"""

from __future__ import annotations

import numpy as np

DEFAULT_WINDOW = 5


def smooth_centred(keypoints, window: int = DEFAULT_WINDOW) -> np.ndarray:
    """Centred moving average of each keypoint over ``window`` frames (module docstring).

    Parameters
    ----------
    keypoints : array-like, shape (F, K, 3)
        m; NaN rows for frames without output (they stay NaN and split the runs).
    window : int
        Odd number of frames >= 1 (1 returns a copy).

    Returns
    -------
    ndarray, shape (F, K, 3)
    """
    if isinstance(window, bool) or int(window) != window or window < 1 or window % 2 == 0:
        raise ValueError(f'the smoothing window must be an odd number of frames >= 1, got '
                         f'{window!r}')
    kp = np.asarray(keypoints, dtype=np.float64)
    out = kp.copy()
    half = int(window) // 2
    ok = np.all(np.isfinite(kp), axis=(1, 2))
    idx = np.flatnonzero(ok)
    if half == 0 or idx.size == 0:
        return out
    for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
        a, b = int(run[0]), int(run[-1])
        csum = np.concatenate([np.zeros((1,) + kp.shape[1:]), np.cumsum(kp[a:b + 1], axis=0)])
        for i in range(a, b + 1):
            h = min(half, i - a, b - i)
            lo, hi = i - h - a, i + h - a + 1
            out[i] = (csum[hi] - csum[lo]) / (hi - lo)
    return out
