"""An offline, zero-lag smoother of keypoint and pose trajectories (not for live use: it looks
ahead).

:func:`smooth_centred` replaces every keypoint of a frame by the mean of the same keypoint over
the ``window`` frames centred on it. A centred window has no lag (its phase response is zero);
within ``window // 2`` frames of the start or end of a run of frames with output (a lost frame
ends a run) the window shrinks symmetrically, down to the frame itself. Used by ``occ-mocap
eval --smooth`` and ``occ-mocap smooth`` (which write the smoothed keypoints) and reported by
the devloop; the live tracker's temporal model is the causal :mod:`blob_tracker.smoothing`.

:func:`smooth_poses` does the same to skeleton poses, over the same windows: the mean of each
joint angle and of the root translation, and the mean rotation of the root
(``scipy.spatial.transform.Rotation.mean``, the chordal L2 mean). Joint angles within their
limits average to an angle within them. ``occ-mocap smooth`` writes the BVH from it.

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
    half = check_window(window) // 2
    kp = np.asarray(keypoints, dtype=np.float64)
    out = kp.copy()
    ok = np.all(np.isfinite(kp), axis=(1, 2))
    if half == 0:
        return out
    for a, b in _runs(ok):
        csum = np.concatenate([np.zeros((1,) + kp.shape[1:]), np.cumsum(kp[a:b + 1], axis=0)])
        for i in range(a, b + 1):
            h = min(half, i - a, b - i)
            lo, hi = i - h - a, i + h - a + 1
            out[i] = (csum[hi] - csum[lo]) / (hi - lo)
    return out


def smooth_poses(poses, window: int = DEFAULT_WINDOW) -> list:
    """Centred mean of each :class:`skeleton_ik.pose.Pose` over ``window`` frames (module
    docstring).

    Parameters
    ----------
    poses : sequence of Pose or None
        One per frame, all of one model; None for frames without a pose (they stay None and
        split the runs, as NaN keypoints do in :func:`smooth_centred`).
    window : int
        Odd number of frames >= 1 (1 returns the poses as they are).

    Returns
    -------
    list of Pose or None
    """
    from scipy.spatial.transform import Rotation

    from skeleton_ik.pose import Pose

    half = check_window(window) // 2
    poses = list(poses)
    out = list(poses)
    if half == 0:
        return out
    for a, b in _runs(np.array([p is not None for p in poses], dtype=bool)):
        run = poses[a:b + 1]
        if len({len(p.angles) for p in run}) != 1:
            raise ValueError('poses of different skeletons cannot be smoothed together')
        angles = np.stack([np.asarray(p.angles, dtype=np.float64) for p in run])
        trans = np.stack([np.asarray(p.root_translation, dtype=np.float64) for p in run])
        rots = Rotation.from_matrix(np.stack([p.root_rotation for p in run]))
        for i in range(a, b + 1):
            h = min(half, i - a, b - i)
            lo, hi = i - h - a, i + h - a + 1
            out[i] = Pose(trans[lo:hi].mean(axis=0), rots[lo:hi].mean().as_matrix(),
                          angles[lo:hi].mean(axis=0), joint_names=poses[i].joint_names)
    return out


def check_window(window, what: str = 'the smoothing window') -> int:
    """``window`` as an int; ``ValueError`` naming ``what`` (a flag, say) unless it is an odd
    number of frames >= 1."""
    if isinstance(window, bool) or int(window) != window or window < 1 or window % 2 == 0:
        raise ValueError(f'{what} must be an odd number of frames >= 1, got {window!r}')
    return int(window)


def _runs(ok) -> list[tuple[int, int]]:
    """``(first, last)`` frame of every run of consecutive True in ``ok``."""
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return []
    return [(int(r[0]), int(r[-1])) for r in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)]
