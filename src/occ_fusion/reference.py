"""Straightforward reference implementation of Algorithm 1 (the yardstick for the fast fusion).

Written the way a careful first version would be: every frame it projects every voxel centre
into every camera, loops over the cameras and over the ``k x k`` window pixels, evaluates eqs.
2-8 at the pixel found there (the background Gaussian of eq. 8 with full normalisation, the
uniform of eq. 7, the silhouette formation of eqs. 3-6), accumulates ``log p(I | G=1)`` and
``log p(I | G=0)`` separately over cameras and window pixels, and normalises with eq. 1 at the
end (log-sum-exp). It is vectorised over voxels only. Pixels of the window that fall outside the
image, and cameras that do not see the voxel centre, add nothing. Voxels whose centre lies below
``params.shadow_height`` use the shadow-tolerant background density
(:meth:`BackgroundModel.log_density_shadow`, beyond the paper) in place of eq. 8.

It shares no code with :mod:`occ_fusion.fusion` beyond the parameter object, the colour
conversion and the rounding convention of :func:`occ_fusion.lookup.project_to_pixel`, so
agreement between the two is a real check.
"""

from __future__ import annotations

import numpy as np

from occ_fusion.background import LOG_UNIFORM_YUV, BackgroundModel, rgb_to_yuv
from occ_fusion.fusion import FusionParams, pixel_log_likelihoods
from occ_fusion.grid import GridSpec
from occ_fusion.lookup import project_to_pixel
from occ_msgs_py.camera import CameraModel


def _accumulate(cameras, grid, params, per_camera_terms, per_camera_low_terms=None):
    """Sum eq. 2's log terms over cameras and window pixels, then eq. 1.

    ``per_camera_low_terms``: the image-formation terms for voxels whose centre lies below
    ``params.shadow_height`` (the shadow-tolerant background); None: the same terms everywhere.
    """
    centers = grid.centers()
    log_l1 = np.zeros(len(centers))
    log_l0 = np.zeros(len(centers))
    half = params.k // 2
    low = (centers[:, 2] < params.shadow_height) & (params.shadow_height > 0.0)
    if per_camera_low_terms is None:
        per_camera_low_terms = per_camera_terms
    for cam, high_terms, low_terms in zip(cameras, per_camera_terms, per_camera_low_terms,
                                          strict=True):
        if high_terms is None:
            continue
        rows, cols = project_to_pixel(cam, centers)
        seen = rows >= 0
        for dr in range(-half, half + 1):
            for dc in range(-half, half + 1):
                r = rows + dr
                c = cols + dc
                ok = seen & (r >= 0) & (r < cam.height) & (c >= 0) & (c < cam.width)
                for terms, part in ((high_terms, ~low), (low_terms, low)):
                    sel = ok & part
                    log_e1 = terms[0][r[sel], c[sel]]
                    log_e0 = terms[1][r[sel], c[sel]]
                    l1, l0 = pixel_log_likelihoods(log_e1, log_e0, params)  # eq. 2
                    log_l1[sel] += l1
                    log_l0[sel] += l0
    # eq. 1 with the voxel prior, normalised over G in {0, 1}.
    num = np.log(params.prior) + log_l1
    den = np.logaddexp(num, np.log1p(-params.prior) + log_l0)
    return np.exp(num - den).reshape(grid.shape)


def reference_fuse(cameras: list[CameraModel], grid: GridSpec, params: FusionParams,
                   backgrounds: list[BackgroundModel], images) -> np.ndarray:
    """Algorithm 1 from images and background models.

    Parameters
    ----------
    cameras : list of CameraModel
    grid : GridSpec
    params : FusionParams
    backgrounds : list of BackgroundModel
        One per camera.
    images : list of (ndarray (H, W, 3) uint8 RGB) or None

    Returns
    -------
    ndarray, shape (nx, ny, nz), float64
    """
    terms, low_terms = [], []
    for bg, image in zip(backgrounds, images, strict=True):
        if image is None:
            terms.append(None)
            low_terms.append(None)
            continue
        yuv = rgb_to_yuv(image)
        log_e1 = np.full(yuv.shape[:2], LOG_UNIFORM_YUV)        # eq. 7
        log_e0 = bg.log_density(yuv)                             # eq. 8
        terms.append((log_e1, log_e0))
        # below shadow_height: eq. 8 marginalised over the brightness factor (beyond the paper)
        low_terms.append((log_e1, bg.log_density_shadow(yuv, params.shadow_alpha_min,
                                                        params.shadow_alpha_max)))
    return _accumulate(cameras, grid, params, terms, low_terms)


def reference_fuse_silhouettes(cameras: list[CameraModel], grid: GridSpec, params: FusionParams,
                               silhouette_probs) -> np.ndarray:
    """Algorithm 1 from silhouette probabilities ``s`` (image formation ``s : 1 - s``).

    ``silhouette_probs``: list of (H, W) float in [0, 1] or uint8 0..255, or None.
    """
    terms = []
    for s in silhouette_probs:
        if s is None:
            terms.append(None)
            continue
        a = np.asarray(s)
        p = a / 255.0 if a.dtype == np.uint8 else a.astype(np.float64)
        with np.errstate(divide='ignore'):
            terms.append((np.log(p), np.log1p(-p)))
    return _accumulate(cameras, grid, params, terms)
