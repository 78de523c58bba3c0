"""Bayesian 3D probabilistic occupancy grid (section III-A of de Bem et al., after Franco & Boyer).

The model
---------
For a voxel ``X`` and a pixel ``p`` of camera ``i``, with a binary silhouette detection ``F``:

- silhouette formation, eqs. 3-6, with ``U(F) = 1/2``, the sampling variable ``S`` and the
  external-cause variable ``R``::

      p(F=1 | G=1) = p(S=0) / 2 + p(S=1) P_D                                        (3), (5)
      p(F=1 | G=0) = p(S=0) / 2 + p(S=1) [p(R=1) P_D + p(R=0) P_FA]                 (4), (6)

- image formation, eqs. 7-8: ``p(I | F=1) = U(I)`` (uniform over colours) and
  ``p(I | F=0) = N(I | mu_p, sigma_p)`` (the YUV background Gaussian of
  :mod:`occ_fusion.background`);
- the pixel sensor, eq. 2: ``p(I | G) = sum_F p(F | G) p(I | F)``;
- the voxel, eq. 1 and Algorithm 1: the product over every camera and every pixel of the
  ``k x k`` window around the voxel's projection (a sum of logs), normalised over ``G``, with
  the voxel prior ``p(G=1)``.

Why it is fast (and equal to the reference)
-------------------------------------------
Eq. 1 for a binary ``G`` is a logistic function of a sum of per-pixel log ratios::

    p(G=1 | I) = sigmoid( logit(prior) + sum_i sum_{p in W_k(X, i)} d_p^i ),
    d_p^i = log p(I_p^i | G=1) - log p(I_p^i | G=0)

and ``d_p^i`` depends only on the pixel, not on the voxel. So per frame the work splits into

1. per image, once: ``d`` for every pixel that some voxel's window reaches (the region of
   interest of :class:`~occ_fusion.lookup.VoxelLookup`; numba: RGB -> YUV and Mahalanobis
   distance in one SIMD pass, then eqs. 2-8 through a table of ``d`` against the image-formation
   log ratio) and its ``k x k`` window sum (``cv2.boxFilter``, unnormalised, zero outside the
   image: pixels outside the image carry no evidence), so the window product of Algorithm 1 costs
   O(1) per pixel instead of O(k^2) per voxel;
2. per voxel: a gather through the voxel -> pixel table computed once per rig and grid
   (:class:`occ_fusion.lookup.VoxelLookup`, -1 where a camera does not see the voxel, which then
   carries no evidence from it), a sum over cameras and a sigmoid (numba, parallel over x slabs,
   the table streamed in C order).

This is the full grid, every voxel evaluated (the node's ``coarse_factor: 1``). The node's
default evaluates coarse 4 cm cells first and the fine voxels only where a cell may be occupied,
computing pixel terms only where a table looks (:mod:`occ_fusion.multires`); the voxels it
evaluates get the same pixel terms, to float32 rounding, and the same sums as here.

Beyond the paper: cast shadows near the floor (``shadow_height``)
-----------------------------------------------------------------
With eq. 8 a floor pixel in the person's cast shadow is far from its background colour, so every
camera reports a silhouette there; the cameras agree only at the shadow itself, on the floor, and
the grid grows phantom volume in the voxels just above it (on the hard synthetic preset, three
quarters of the false positives lie below 10 cm). For voxels whose centre lies below
``shadow_height`` (m) the background hypothesis ``F=0`` therefore also allows the background
under a change of brightness: eq. 8 marginalised over a factor ``alpha`` uniform on
``[shadow_alpha_min, shadow_alpha_max]`` (:meth:`BackgroundModel.log_density_shadow`, after
Horprasert et al.'s brightness distortion). Higher voxels keep eq. 8: a shadow there cannot make
the cameras agree, and brightness is what separates a person dressed close to the background's
chromaticity from it (using the shadow-tolerant term everywhere lost 0.1-0.2 IoU to camouflage).
This keeps the speed design: both terms are per-pixel, computed once per image into two blocks of
the buffer, and the gather reads the second block for the lowest voxel layers.
``shadow_height = 0`` is the paper's model exactly.

Silhouette front end
--------------------
Data that ships silhouettes instead of background frames (the 4D Repository, GrImage) gives a
per-pixel silhouette probability ``s_p = P(F=1 | data)``. It enters exactly where the image
formation term did: ``p(I | F=1) : p(I | F=0) = s : (1 - s)``, so eq. 2 becomes
``p(I | G) ∝ p(F=1 | G) s + p(F=0 | G) (1 - s)``; the background front end is the special case
``s = U / (U + N)``. Both paths then share steps 1-2 above.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numba
import numpy as np

import occ_msgs_py.jit  # noqa: F401  (numba threading layer, before any kernel runs)
from occ_fusion.background import (
    LOG_UNIFORM_YUV,
    RGB2YUV,
    YUV_OFFSET,
    BackgroundModel,
    check_alpha_range,
    check_rgb,
)
from occ_fusion.grid import GridSpec
from occ_fusion.lookup import VoxelLookup
from occ_msgs_py.camera import CameraModel

#: The log-odds is clipped to this before the sigmoid (exp overflows float32 near 88).
_LOGIT_CLIP = 60.0


@dataclasses.dataclass(frozen=True)
class FusionParams:
    """Sensor-model parameters of eqs. 1-8.

    The defaults were chosen by measurement (``python -m occ_tools.tune``, 2 x 4 frames of
    synthetic clean and hard sequences of a motion the benchmark does not use, 8 cameras, 2 cm):
    the best mean IoU of 96 settings x 15 sigma floors was 0.701 (clean 0.856, hard 0.545); these
    values, a refinement of it, give 0.703 (0.858, 0.549) and are one of the few that also work
    with 4 cameras. In words: a detection is weak evidence (``log f1/f0 = 0.63``), a miss strong
    evidence (``log (1-f0)/(1-f1) = 3.9``), and the prior ``logit 0.2 = -1.4`` then asks every
    camera that sees a voxel to agree, softly (a pixel of uncertain colour counts in part), for
    4 to 8 cameras. The window ``k = 1``: at 2 cm a voxel covers about one pixel in these rigs,
    and wider windows dilate thin limbs (k = 3 lost 0.02-0.04 IoU in every setting).

    Parameters
    ----------
    P_D : float
        Detection probability, eq. 5: a pixel whose viewing line holds an occupied voxel reports a
        silhouette with this probability.
    P_FA : float
        False-alarm probability, eq. 6: a pixel whose viewing line is empty reports a silhouette.
    p_S : float
        ``p(S=1)``, eqs. 3-4: probability that a pixel of the window samples the voxel.
    p_R : float
        ``p(R=1)``, eq. 4: probability that another object on the viewing line causes the
        detection when the voxel is empty.
    k : int
        Side of the pixel window of Algorithm 1 (odd, >= 1).
    prior : float
        Voxel prior ``p(G=1)`` in eq. 1 (the paper's tau; 0.5 makes eq. 1 exactly as printed).
    shadow_height : float
        m. Voxels whose centre is below this height use the shadow-tolerant background term
        (module docstring; beyond the paper); 0 = eq. 8 everywhere, as in the paper. Images
        front end only (a silhouette already says what it says).
    shadow_alpha_min, shadow_alpha_max : float
        Range of the brightness factor on the background's RGB that the shadow-tolerant term
        allows (0 < min <= max): a full shadow darkening the floor by 45 % is 0.55, an
        illumination drift of +-6 % is 0.94-1.06.

    The three shadow defaults were chosen by ``python -m occ_tools.tune --shadow`` on the clean
    and hard sequences of cmu_05_16 (4 frames, not a benchmark motion): the height matters
    (hard IoU 0.52 at 0, 0.71 at 6 cm, 0.76 at 10 cm, 0.78 at 14-20 cm with the Y floor 4), the
    range hardly (+-0.003 over alpha_min 0.4-0.7, alpha_max 1.1-1.2); clean is unchanged. The
    height assumes the project's frame: z up, floor at z = 0 (a rig with z down puts every layer
    below it, i.e. the shadow-tolerant term everywhere).
    """

    P_D: float = 0.995
    P_FA: float = 0.5
    p_S: float = 0.99
    p_R: float = 0.05
    k: int = 1
    prior: float = 0.2
    shadow_height: float = 0.14
    shadow_alpha_min: float = 0.5
    shadow_alpha_max: float = 1.1

    def __post_init__(self):
        if not (isinstance(self.shadow_height, (int, float)) and math.isfinite(self.shadow_height)
                and self.shadow_height >= 0.0):
            raise ValueError(f'FusionParams.shadow_height must be >= 0 (m), '
                             f'got {self.shadow_height!r}')
        try:
            check_alpha_range(self.shadow_alpha_min, self.shadow_alpha_max)
        except (TypeError, ValueError):
            raise ValueError(f'FusionParams.shadow_alpha_min/max must satisfy 0 < min <= max, got '
                             f'{self.shadow_alpha_min!r}, {self.shadow_alpha_max!r}') from None
        for name in ('P_D', 'P_FA', 'p_S', 'p_R'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f'FusionParams.{name} must be a probability in [0, 1], '
                                 f'got {value!r}')
        if not (isinstance(self.prior, (int, float)) and 0.0 < self.prior < 1.0):
            raise ValueError(f'FusionParams.prior must be in (0, 1), got {self.prior!r}')
        if not (isinstance(self.k, (int, np.integer)) and self.k >= 1 and self.k % 2 == 1):
            raise ValueError(f'FusionParams.k (window side) must be an odd integer >= 1, '
                             f'got {self.k!r}')
        f1, f0 = silhouette_formation(self)
        for label, f in (('p(F=1|G=1)', f1), ('p(F=1|G=0)', f0)):
            if not 0.0 < f < 1.0:
                raise ValueError(f'FusionParams give {label} = {f}: a pixel would be certain, '
                                 'and one contrary pixel would make eq. 1 undefined; '
                                 'lower p_S or move P_D/P_FA off 0 and 1')

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def silhouette_formation(params: FusionParams) -> tuple[float, float]:
    """Silhouette formation term, eqs. 3-6.

    .. math::
        p(F=1|G=1) = p(S=0)\\,\\mathcal{U}(1) + p(S=1) P_D \\\\
        p(F=1|G=0) = p(S=0)\\,\\mathcal{U}(1) + p(S=1)[p(R=1) P_D + p(R=0) P_{FA}]

    with :math:`\\mathcal{U}(F) = 1/2`.

    Returns
    -------
    f1, f0 : float
        ``p(F=1 | G=1)`` and ``p(F=1 | G=0)``; the ``F=0`` terms are ``1 - f1`` and ``1 - f0``.
    """
    p_s1 = params.p_S
    p_s0 = 1.0 - p_s1
    f1 = p_s0 * 0.5 + p_s1 * params.P_D
    f0 = p_s0 * 0.5 + p_s1 * (params.p_R * params.P_D + (1.0 - params.p_R) * params.P_FA)
    return float(f1), float(f0)


def pixel_log_likelihoods(log_e1, log_e0, params: FusionParams):
    """The pixel sensor model, eq. 2, in logs.

    Parameters
    ----------
    log_e1, log_e0 : array-like
        Image formation terms ``log p(I | F=1)`` (eq. 7) and ``log p(I | F=0)`` (eq. 8).

    Returns
    -------
    log_l1, log_l0 : ndarray
        ``log p(I | G=1)`` and ``log p(I | G=0)``.
    """
    f1, f0 = silhouette_formation(params)
    e1 = np.asarray(log_e1, dtype=np.float64)
    e0 = np.asarray(log_e0, dtype=np.float64)
    with np.errstate(divide='ignore'):
        log_l1 = np.logaddexp(np.log(f1) + e1, np.log1p(-f1) + e0)
        log_l0 = np.logaddexp(np.log(f0) + e1, np.log1p(-f0) + e0)
    return log_l1, log_l0


def silhouette_log_ratio(silhouette_prob, params: FusionParams) -> np.ndarray:
    """``d = log p(I|G=1) - log p(I|G=0)`` for a silhouette probability ``s`` (eq. 2, 3-6).

    .. math::
        d = \\log\\frac{f_1 s + (1 - f_1)(1 - s)}{f_0 s + (1 - f_0)(1 - s)}
    """
    f1, f0 = silhouette_formation(params)
    s = np.asarray(silhouette_prob, dtype=np.float64)
    return np.log(f1 * s + (1 - f1) * (1 - s)) - np.log(f0 * s + (1 - f0) * (1 - s))


# -- numba kernels ---------------------------------------------------------------------------
#
# The per-pixel ratio d of eq. 2 depends on the image only through t = logit s = log U - log N,
# and d(t) = log((1 - f1) + f1 e^t) - log((1 - f0) + f0 e^t) is smooth and saturates
# exponentially in |t|. So the image pass is split in two: a branch-free, SIMD-friendly pass for
# t (colour conversion and Mahalanobis distance, the memory-bound part), then a table lookup with
# linear interpolation for d(t) instead of an exp and two logs per pixel (which cost 3x more).
# Table: t in [-24, 24] with 64 steps per unit; the interpolation error is below h^2/8 max|d''|
# <= 1e-5 and the saturation error beyond the ends below e^-24 (measured against the closed form
# in the tests).

_T_LO = -24.0
_T_HI = 24.0
_T_STEPS = 64


def log_ratio_table(f1: float, f0: float) -> np.ndarray:
    """``d(t)`` of eq. 2 sampled on ``t = _T_LO + j / _T_STEPS``, float32."""
    t = np.arange(int((_T_HI - _T_LO) * _T_STEPS) + 1) / _T_STEPS + _T_LO
    d = (np.logaddexp(np.log(f1) + t, np.log1p(-f1))
         - np.logaddexp(np.log(f0) + t, np.log1p(-f0)))
    return d.astype(np.float32)


@numba.njit(nogil=True, parallel=True, fastmath=True, cache=True)
def _image_logit(rgb, mean, inv_sigma, log_const, m, o, table, t_lo, steps, r0, c0, out):
    """``t = log U(I) - log N(I | mu, sigma)`` per pixel (eqs. 7, 8).

    ``t = log_const + |(M rgb + o - mu) / sigma|^2 / 2`` with ``log_const = log U + sum log
    sigma + 1.5 log 2 pi`` precomputed per pixel when the background is set. ``out`` covers rows
    ``r0:r0 + out.shape[0]`` and columns ``c0:c0 + out.shape[1]`` of the full (C-contiguous)
    arrays: passing the arrays whole rather than sliced keeps numba's contiguous, vectorised
    specialisation (a sliced view compiles to a strided loop 10x slower).
    """
    h, w = out.shape
    m00, m01, m02 = m[0, 0], m[0, 1], m[0, 2]
    m10, m11, m12 = m[1, 0], m[1, 1], m[1, 2]
    m20, m21, m22 = m[2, 0], m[2, 1], m[2, 2]
    o0, o1, o2 = o[0], o[1], o[2]
    half = np.float32(0.5)
    for rr in numba.prange(h):
        r = rr + r0
        for cc in range(w):
            c = cc + c0
            red = np.float32(rgb[r, c, 0])
            green = np.float32(rgb[r, c, 1])
            blue = np.float32(rgb[r, c, 2])
            z0 = (m00 * red + m01 * green + m02 * blue + o0 - mean[r, c, 0]) * inv_sigma[r, c, 0]
            z1 = (m10 * red + m11 * green + m12 * blue + o1 - mean[r, c, 1]) * inv_sigma[r, c, 1]
            z2 = (m20 * red + m21 * green + m22 * blue + o2 - mean[r, c, 2]) * inv_sigma[r, c, 2]
            out[rr, cc] = log_const[r, c] + half * (z0 * z0 + z1 * z1 + z2 * z2)
        # d(t) of eq. 2 row by row: the pass above stays SIMD, and one parallel region per
        # image instead of two (each region costs a barrier, slow when the other core is busy)
        for cc in range(w):
            out[rr, cc] = _lookup(table, out[rr, cc], t_lo, steps)


# log Phi(x) (standard normal CDF) on x = _PHI_LO + j / _PHI_STEPS for the shadow-tolerant term:
# |d^2/dx^2 log Phi| <= 1, so linear interpolation is within h^2/8 = 3e-5; below _PHI_LO the
# pixel is so far from the background's brightness segment that t saturates the d table anyway
# (log Phi(-30) = -454), and above _PHI_HI log Phi is 0 to 1e-15.
_PHI_LO = -30.0
_PHI_HI = 8.0
_PHI_STEPS = 64
#: Below this whitened length of the brightness segment the kernel uses erfc exactly; above it
#: Phi(b) - Phi(a) = Phi(b) Phi(-a) to a relative 1e-9 (the error is Phi(a) Phi(-b) <= Phi(-4)^2).
_SHADOW_WIDE = 8.0


def log_normal_cdf_table() -> np.ndarray:
    """``log Phi(x)`` sampled on ``x = _PHI_LO + j / _PHI_STEPS``, float32."""
    from scipy.special import log_ndtr
    x = np.arange(int((_PHI_HI - _PHI_LO) * _PHI_STEPS) + 1) / _PHI_STEPS + _PHI_LO
    return log_ndtr(x).astype(np.float32)


@numba.njit(inline='always')
def _lookup(table, x, lo, steps):
    top = np.float32(table.size - 1 - 1e-3)
    u = min(max((x - lo) * steps, np.float32(0.0)), top)
    j = int(u)
    f = u - np.float32(j)
    return table[j] + f * (table[j + 1] - table[j])


@numba.njit(nogil=True, parallel=True, fastmath=True, cache=True)
def _image_logit_shadow(rgb, m_hat, m_norm, inv_sigma, log_const, alpha_lo, alpha_hi, m, phi,
                        table, t_lo, steps, r0, c0, out):
    """``t = log U(I) - log p_shadow(I | F=0)`` per pixel (eq. 7 and the shadow-tolerant term).

    Whitened coordinates ``z = (I - o) / sigma = (M rgb) / sigma`` (the YUV offset cancels);
    ``m_hat``, ``m_norm``: direction and length of ``(mu - o) / sigma``; ``log_const = log U +
    log 2 pi + sum log sigma + log(|m| (alpha_hi - alpha_lo))``. Branch-free, for pixels whose
    brightness segment is long in units of sigma (``|m| (alpha_hi - alpha_lo) >= _SHADOW_WIDE``,
    nearly all): ``log(Phi(b) - Phi(a)) = log Phi(b) + log Phi(-a)`` from the table ``phi``.
    :func:`_fix_narrow` then redoes the others exactly.
    """
    h, w = out.shape
    m00, m01, m02 = m[0, 0], m[0, 1], m[0, 2]
    m10, m11, m12 = m[1, 0], m[1, 1], m[1, 2]
    m20, m21, m22 = m[2, 0], m[2, 1], m[2, 2]
    lo32 = np.float32(alpha_lo)
    hi32 = np.float32(alpha_hi)
    phi_lo = np.float32(_PHI_LO)
    phi_steps = np.float32(_PHI_STEPS)
    half = np.float32(0.5)
    for rr in numba.prange(h):
        r = rr + r0
        for cc in range(w):
            c = cc + c0
            red = np.float32(rgb[r, c, 0])
            green = np.float32(rgb[r, c, 1])
            blue = np.float32(rgb[r, c, 2])
            z0 = (m00 * red + m01 * green + m02 * blue) * inv_sigma[r, c, 0]
            z1 = (m10 * red + m11 * green + m12 * blue) * inv_sigma[r, c, 1]
            z2 = (m20 * red + m21 * green + m22 * blue) * inv_sigma[r, c, 2]
            along = z0 * m_hat[r, c, 0] + z1 * m_hat[r, c, 1] + z2 * m_hat[r, c, 2]
            d_perp2 = max(z0 * z0 + z1 * z1 + z2 * z2 - along * along, np.float32(0.0))
            mn = m_norm[r, c]
            cdf = (_lookup(phi, hi32 * mn - along, phi_lo, phi_steps)
                   + _lookup(phi, along - lo32 * mn, phi_lo, phi_steps))
            out[rr, cc] = log_const[r, c] + half * d_perp2 - cdf
        for cc in range(w):
            out[rr, cc] = _lookup(table, out[rr, cc], t_lo, steps)


@numba.njit(nogil=True, cache=True)
def _fix_narrow(rgb, m_hat, m_norm, inv_sigma, log_const, alpha_lo, alpha_hi, m, table, t_lo,
                steps, rows, cols, r0, c0, out):
    """The exact ``t`` at the pixels ``(rows, cols)`` whose brightness segment is short (dark
    backgrounds): erfc in float64 on the side of the tails where it is accurate (as
    :func:`occ_fusion.background.log_normal_cdf_diff`), and the Gaussian limit of eq. 8 for a
    segment of length ~0. ``log_const`` includes ``log(width)`` as for the wide pixels. Writes
    ``d(t)`` (the eq. 2 table applied), like the main kernel."""
    rs2 = 1.0 / math.sqrt(2.0)
    half_log_2pi = 0.5 * math.log(2.0 * math.pi)
    for n in range(rows.size):
        r = rows[n]
        c = cols[n]
        z = np.empty(3)
        for ch in range(3):
            z[ch] = (m[ch, 0] * np.float64(rgb[r, c, 0]) + m[ch, 1] * np.float64(rgb[r, c, 1])
                     + m[ch, 2] * np.float64(rgb[r, c, 2])) * inv_sigma[r, c, ch]
        along = z[0] * m_hat[r, c, 0] + z[1] * m_hat[r, c, 1] + z[2] * m_hat[r, c, 2]
        d_perp2 = max(z[0] * z[0] + z[1] * z[1] + z[2] * z[2] - along * along, 0.0)
        mn = np.float64(m_norm[r, c])
        a = alpha_lo * mn - along
        b = alpha_hi * mn - along
        width = mn * (alpha_hi - alpha_lo)
        if width < 1e-6:
            cdf = -half_log_2pi - 0.125 * (a + b) * (a + b) + math.log(max(width, 1e-300))
        else:
            if a + b > 0.0:
                lo, hi = -b, -a
            else:
                lo, hi = a, b
            cdf = math.log(max(0.5 * (math.erfc(-hi * rs2) - math.erfc(-lo * rs2)), 1e-300))
        t = np.float32(np.float64(log_const[r, c]) + 0.5 * d_perp2 - cdf)
        out[r - r0, c - c0] = _lookup(table, t, t_lo, steps)


@numba.njit(nogil=True, parallel=True, cache=True)
def _silhouette_log_ratio(s, f1, f0, out):
    """d of eq. 2 for a float silhouette probability s (closed form)."""
    h, w = out.shape
    for r in numba.prange(h):
        for c in range(w):
            p = s[r, c]
            out[r, c] = (math.log(f1 * p + (1.0 - f1) * (1.0 - p))
                         - math.log(f0 * p + (1.0 - f0) * (1.0 - p)))


@numba.njit(nogil=True, parallel=True, fastmath=True, cache=True)
def _gather_sum(flat_index, buffer, active, logit_prior, nx, ny, nz, low_layers, shift, out):
    """out[v] = logit_prior + sum over active cameras that see v of buffer[flat_index[v, i]].

    Voxels are visited in C order (threads split the x slabs): the 32 MB table is then read
    as one sequential stream, and a voxel column (iz fastest) projects to a short line of pixels,
    so the buffer reads stay in cache. Measured on the hard sequence (gather of 1 M voxels x 8
    cameras, median of 15, a shared 2-core machine) against the 16^3 bricks of the first
    version: 8-12 ms against 18-19 ms with one thread, 11-15 ms against 19-26 ms with two.
    Voxels of the layers ``iz < low_layers`` read
    ``shift`` further on (the shadow-tolerant block of the buffer).
    """
    m = flat_index.shape[1]
    for ix in numba.prange(nx):
        for iy in range(ny):
            base = (ix * ny + iy) * nz
            for iz in range(nz):
                v = base + iz
                sh = shift if iz < low_layers else 0
                acc = np.float32(logit_prior)
                for i in range(m):
                    j = flat_index[v, i]
                    if j >= 0 and active[i]:
                        acc += buffer[j + sh]
                out[v] = acc


def _sigmoid_in_place(a: np.ndarray) -> np.ndarray:
    # numpy's float32 exp is vectorised; the clip keeps exp finite (float32 overflows near 88).
    np.clip(a, -_LOGIT_CLIP, _LOGIT_CLIP, out=a)
    np.negative(a, out=a)
    np.exp(a, out=a)
    a += 1.0
    np.reciprocal(a, out=a)
    return a


# -- the fusion ------------------------------------------------------------------------------

def background_terms(model: BackgroundModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel constants of eq. 8 for the image pass: ``(mean, 1 / sigma, log_const)``.

    Returns
    -------
    mean, inv_sigma : ndarray, shape (H, W, 3), float32
        YUV mean and reciprocal standard deviation (8-bit units).
    log_const : ndarray, shape (H, W), float32
        ``log U + sum log sigma + 1.5 log 2 pi``: ``t = log_const + |z|^2 / 2``.
    """
    sigma = model.sigma.astype(np.float64)
    log_const = (LOG_UNIFORM_YUV + np.sum(np.log(sigma), axis=-1)
                 + 1.5 * np.log(2.0 * np.pi)).astype(np.float32)
    return (np.ascontiguousarray(model.mean, dtype=np.float32),
            (1.0 / model.sigma).astype(np.float32), log_const)


def shadow_terms(model: BackgroundModel, params: FusionParams) -> tuple:
    """Per-pixel constants of the shadow-tolerant term (:func:`_image_logit_shadow`).

    Returns
    -------
    m_hat : ndarray, shape (H, W, 3), float32
        Direction of ``(mu - o) / sigma``.
    m_norm : ndarray, shape (H, W), float32
        Its length.
    inv_sigma : ndarray, shape (H, W, 3), float32
    log_const : ndarray, shape (H, W), float32
        ``log U + log 2 pi + sum log sigma + log(|m| (alpha_max - alpha_min))``.
    narrow : ndarray, shape (H, W), bool
        Pixels whose brightness segment is shorter than ``_SHADOW_WIDE`` (exact path).
    """
    sigma = model.sigma.astype(np.float64)
    m = (model.mean.astype(np.float64) - YUV_OFFSET) / sigma
    m_norm = np.sqrt(np.sum(m * m, axis=-1))
    m_hat = m / np.where(m_norm > 1e-12, m_norm, np.inf)[..., None]
    width = m_norm * (params.shadow_alpha_max - params.shadow_alpha_min)
    shadow_const = (LOG_UNIFORM_YUV + np.log(2.0 * np.pi) + np.sum(np.log(sigma), axis=-1)
                    + np.log(np.maximum(width, 1e-300)))
    return tuple(np.ascontiguousarray(a, dtype=np.float32)
                 for a in (m_hat, m_norm, 1.0 / sigma, shadow_const)) + (width < _SHADOW_WIDE,)



def shadow_layers(grid: GridSpec, params: FusionParams) -> int:
    """Number of voxel layers ``iz`` whose centre lies below ``params.shadow_height`` (m); none
    when it is 0 (the paper's model, whatever the grid's extent below the floor)."""
    if params.shadow_height <= 0.0:
        return 0
    zs = grid.axis_centers()[2]
    return int(np.count_nonzero(zs < params.shadow_height))


class OccupancyFusion:
    """The occupancy grid of eq. 1 for one rig and one grid.

    Parameters
    ----------
    cameras : list of CameraModel
    grid : GridSpec
    params : FusionParams, optional
    lookup : VoxelLookup, optional
        A table already computed for these cameras and grid (it is the expensive part of the
        construction: about a second per million voxels and camera).
    props : occ_fusion.props.Props, optional
        Static props: voxels inside one hold 0, and a camera whose line of sight to a voxel
        crosses a prop carries no evidence about it (beyond the paper; :mod:`occ_fusion.props`).
    """

    def __init__(self, cameras: list[CameraModel], grid: GridSpec,
                 params: FusionParams | None = None, lookup: VoxelLookup | None = None,
                 props=None):
        self.params = params if params is not None else FusionParams()
        self.grid = grid
        self.cameras = list(cameras)
        if lookup is not None and (lookup.grid is not grid
                                   or len(lookup.cameras) != len(self.cameras)):
            raise ValueError('the lookup table was computed for another grid or rig')
        self.lookup = lookup if lookup is not None else VoxelLookup(self.cameras, grid)
        self.props = props if props is not None and len(props) else None
        self._flat_index = self.lookup.flat_index
        self._inside = None
        if self.props is not None:
            self.props.check_cameras(self.cameras)
            centres = grid.centers()
            self._inside = self.props.inside(centres)
            self._flat_index = self._flat_index.copy()   # the lookup may be shared
            self._flat_index[self.props.hidden_from(self.cameras, centres).T] = -1
        self._f1, self._f0 = silhouette_formation(self.params)
        self._logit_prior = float(np.log(self.params.prior) - np.log1p(-self.params.prior))
        self._backgrounds: list[BackgroundModel | None] = [None] * len(self.cameras)
        self._bg_terms: list[tuple | None] = [None] * len(self.cameras)
        # voxel layers below shadow_height read the shadow-tolerant block of the buffer
        self.shadow_layers = shadow_layers(grid, self.params)
        blocks = 2 if self.shadow_layers > 0 else 1
        self._buffer = np.zeros(blocks * self.lookup.buffer_size, dtype=np.float32)
        # Only pixels within k // 2 of a voxel centre's projection can carry evidence.
        self._rois = self.lookup.regions_of_interest(self.params.k // 2)
        self._scratch = [np.empty((r1 - r0, c1 - c0), dtype=np.float32)
                         for r0, r1, c0, c1 in self._rois]
        self._shadow_rois = (self.lookup.regions_of_interest(self.params.k // 2,
                                                             self.shadow_layers)
                             if self.shadow_layers > 0 else [(0, 0, 0, 0)] * len(self.cameras))
        self._shadow_scratch = [np.empty((r1 - r0, c1 - c0), dtype=np.float32)
                                for r0, r1, c0, c1 in self._shadow_rois]
        self._shadow_terms: list[tuple | None] = [None] * len(self.cameras)
        self._m = RGB2YUV.astype(np.float32)
        self._o = YUV_OFFSET.astype(np.float32)
        self._table = log_ratio_table(self._f1, self._f0)
        self._phi_table = log_normal_cdf_table()
        # uint8 silhouettes take only 256 values: their d is an exact 256-entry table.
        self._u8_table = silhouette_log_ratio(np.arange(256) / 255.0, self.params).astype(
            np.float32)

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    def _camera_name(self, i: int) -> str:
        name = self.cameras[i].name
        return f'camera {i} ({name})' if name else f'camera {i}'

    def set_background(self, cam_index: int, model: BackgroundModel) -> None:
        """Use ``model`` as camera ``cam_index``'s background (eq. 8)."""
        if not 0 <= cam_index < self.num_cameras:
            raise ValueError(f'camera index {cam_index} out of range 0..{self.num_cameras - 1}')
        if model.shape != self.lookup.image_shapes[cam_index]:
            h, w = self.lookup.image_shapes[cam_index]
            raise ValueError(f'{self._camera_name(cam_index)}: background model is '
                             f'{model.shape[1]}x{model.shape[0]}, the camera is {w}x{h}')
        self._backgrounds[cam_index] = model
        self._bg_terms[cam_index] = background_terms(model)
        if self.shadow_layers > 0:
            r0, r1, c0, c1 = self._shadow_rois[cam_index]
            terms = shadow_terms(model, self.params)
            rows, cols = np.nonzero(terms[4][r0:r1, c0:c1])
            self._shadow_terms[cam_index] = terms[:4] + (rows + r0, cols + c0)

    def region_of_interest(self, cam_index: int) -> tuple[int, int, int, int]:
        """``(r0, r1, c0, c1)``: rows and columns of camera ``cam_index`` that carry evidence."""
        return self._rois[cam_index]

    def background(self, cam_index: int) -> BackgroundModel | None:
        return self._backgrounds[cam_index]

    def _check_count(self, items, what: str):
        if len(items) != self.num_cameras:
            raise ValueError(f'expected {self.num_cameras} {what} (one per camera, None for a '
                             f'missing one), got {len(items)}')

    def _window_into_buffer(self, i: int, per_pixel: np.ndarray, shadow: bool = False) -> None:
        r0, r1, c0, c1 = (self._shadow_rois if shadow else self._rois)[i]
        buffer = self._buffer[self.lookup.buffer_size:] if shadow else self._buffer
        dst = self.lookup.camera_view(buffer, i)[r0:r1, c0:c1]
        k = self.params.k
        if k == 1:
            dst[...] = per_pixel
        else:
            cv2.boxFilter(per_pixel, -1, (k, k), dst=dst, normalize=False,
                          borderType=cv2.BORDER_CONSTANT)

    def pixel_log_ratios(self, cam_index: int, image) -> np.ndarray:
        """Per-pixel ``d = log p(I|G=1) - log p(I|G=0)`` (eqs. 2-8) of one image.

        Returns
        -------
        ndarray, shape (r1 - r0, c1 - c0), float32
            ``d`` over the camera's region of interest ``rows r0:r1, cols c0:c1``
            (:meth:`region_of_interest`); a view of an internal buffer, overwritten next call.
        """
        shape = self.lookup.image_shapes[cam_index]
        rgb = check_rgb(image, self._camera_name(cam_index), shape)
        r0, r1, c0, c1 = self._rois[cam_index]
        terms = self._bg_terms[cam_index]
        if terms is None:
            raise ValueError(f'{self._camera_name(cam_index)}: no background model; call '
                             'set_background() first')
        mean, inv_sigma, log_const = terms
        out = self._scratch[cam_index]
        if out.size == 0:
            return out
        _image_logit(np.ascontiguousarray(rgb), mean, inv_sigma, log_const, self._m, self._o,
                     self._table, np.float32(_T_LO), np.float32(_T_STEPS), r0, c0, out)
        return out

    def shadow_log_ratios(self, cam_index: int, image) -> np.ndarray:
        """Per-pixel ``d`` with the shadow-tolerant background term, for the voxel layers below
        ``shadow_height`` (eqs. 2-7 and :meth:`BackgroundModel.log_density_shadow`).

        Returns
        -------
        ndarray, shape (r1 - r0, c1 - c0), float32
            Over :meth:`shadow_region_of_interest` (empty when ``shadow_height`` leaves no voxel
            layer); a view of an internal buffer, overwritten next call.
        """
        shape = self.lookup.image_shapes[cam_index]
        rgb = check_rgb(image, self._camera_name(cam_index), shape)
        r0, r1, c0, c1 = self._shadow_rois[cam_index]
        out = self._shadow_scratch[cam_index]
        if out.size == 0:
            return out
        terms = self._shadow_terms[cam_index]
        if terms is None:
            raise ValueError(f'{self._camera_name(cam_index)}: no background model; call '
                             'set_background() first')
        m_hat, m_norm, inv_sigma, log_const, rows, cols = terms
        rgb = np.ascontiguousarray(rgb)
        lo, hi = float(self.params.shadow_alpha_min), float(self.params.shadow_alpha_max)
        t_lo, steps = np.float32(_T_LO), np.float32(_T_STEPS)
        _image_logit_shadow(rgb, m_hat, m_norm, inv_sigma, log_const, lo, hi, self._m,
                            self._phi_table, self._table, t_lo, steps, r0, c0, out)
        if rows.size:
            _fix_narrow(rgb, m_hat, m_norm, inv_sigma, log_const, lo, hi, RGB2YUV, self._table,
                        t_lo, steps, rows, cols, r0, c0, out)
        return out

    def shadow_region_of_interest(self, cam_index: int) -> tuple[int, int, int, int]:
        """``(r0, r1, c0, c1)`` of the pixels the voxel layers below ``shadow_height`` read."""
        return self._shadow_rois[cam_index]

    def _silhouette_ratios(self, cam_index: int, silhouette) -> np.ndarray:
        shape = self.lookup.image_shapes[cam_index]
        s = np.asarray(silhouette)
        name = self._camera_name(cam_index)
        if s.shape != shape:
            raise ValueError(f'{name}: silhouette must have shape {shape} (H, W), got {s.shape}')
        r0, r1, c0, c1 = self._rois[cam_index]
        s = s[r0:r1, c0:c1]
        out = self._scratch[cam_index]
        if s.size == 0:
            return out
        if s.dtype == np.uint8:
            np.take(self._u8_table, s, out=out)
        elif s.dtype == np.bool_:
            np.take(self._u8_table[[0, 255]], s.view(np.uint8), out=out)
        elif np.issubdtype(s.dtype, np.floating):
            if not (np.all(np.isfinite(s)) and s.min() >= 0.0 and s.max() <= 1.0):
                raise ValueError(f'{name}: silhouette probabilities must lie in [0, 1]')
            _silhouette_log_ratio(np.ascontiguousarray(s, dtype=np.float64), self._f1, self._f0,
                                  out)
        else:
            raise ValueError(f'{name}: silhouette must be float in [0, 1], bool or uint8 0..255, '
                             f'got dtype {s.dtype}')
        return out

    def _fuse_buffer(self, active: np.ndarray, shadow: bool = False) -> np.ndarray:
        p = _sigmoid_in_place(self._fuse_log_odds(active, shadow))
        if self._inside is not None:
            p[self._inside] = 0.0     # inside a prop: not the person
        return p.reshape(self.grid.shape)

    def _fuse_log_odds(self, active: np.ndarray, shadow: bool = False) -> np.ndarray:
        out = np.empty(self.grid.num_voxels, dtype=np.float32)
        nx, ny, nz = self.grid.shape
        _gather_sum(self._flat_index, self._buffer, active, np.float32(self._logit_prior),
                    nx, ny, nz, self.shadow_layers if shadow else 0,
                    self.lookup.buffer_size, out)
        return out

    def fuse(self, images) -> np.ndarray:
        """Occupancy probability from one synchronised set of images (eq. 1, Algorithm 1).

        Parameters
        ----------
        images : list of (ndarray, shape (H, W, 3), uint8 RGB) or None
            One per camera, in the rig's order; None for a camera that is missing (it carries
            no evidence).

        Returns
        -------
        ndarray, shape (nx, ny, nz), float32
            ``p(G_X = 1 | I, B)`` in [0, 1].
        """
        self._check_count(images, 'images')
        active = np.zeros(self.num_cameras, dtype=np.bool_)
        for i, image in enumerate(images):
            if image is None:
                continue
            d = self.pixel_log_ratios(i, image)
            if d.size:
                self._window_into_buffer(i, d)
                active[i] = True
            if self.shadow_layers > 0:
                d = self.shadow_log_ratios(i, image)
                if d.size:
                    self._window_into_buffer(i, d, shadow=True)
        return self._fuse_buffer(active, shadow=True)

    def fuse_silhouettes(self, silhouette_probs) -> np.ndarray:
        """Occupancy probability from per-pixel silhouette probabilities (second front end).

        Parameters
        ----------
        silhouette_probs : list of (ndarray, shape (H, W)) or None
            ``P(F=1)`` per pixel as float in [0, 1], or bool, or uint8 0..255 (255 = silhouette);
            None for a missing camera.

        Returns
        -------
        ndarray, shape (nx, ny, nz), float32
        """
        self._check_count(silhouette_probs, 'silhouettes')
        active = np.zeros(self.num_cameras, dtype=np.bool_)
        for i, s in enumerate(silhouette_probs):
            if s is None:
                continue
            d = self._silhouette_ratios(i, s)
            if d.size:
                self._window_into_buffer(i, d)
                active[i] = True
        return self._fuse_buffer(active)
