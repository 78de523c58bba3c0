"""Per-pixel Gaussian background model in YUV (the colour model of eq. 8 of the paper).

Each pixel ``p`` of a camera gets a mean ``mu_p`` and a standard deviation ``sigma_p`` per YUV
channel (diagonal covariance), estimated from ``N`` frames of the empty scene. ``sigma`` is
floored (``sigma_floor``, in 8-bit intensity units): a rendered or very clean background has a
near-zero spread, and without a floor every pixel of a new frame would be far from it in units of
sigma and look like foreground.

Colour space: BT.601 YUV on 0..255 RGB, ``Y = 0.299 R + 0.587 G + 0.114 B``,
``U = 0.492 (B - Y) + 128``, ``V = 0.877 (R - Y) + 128``, a linear map computed in float32 (no
8-bit rounding), so the fast fusion and the reference see exactly the same numbers.

Beyond the paper: a shadow- and illumination-tolerant background density
------------------------------------------------------------------------
Eq. 8 is a Gaussian around one colour ``mu``. A cast shadow or a change of illumination scales
the light the background reflects: in RGB the pixel becomes ``alpha * rgb`` (the brightness
distortion of Horprasert, Harwood and Davis, "A statistical approach for real-time robust
background subtraction and shadow detection", ICCV FRAME-RATE workshop 1999), which in this YUV
is ``o + alpha (mu - o)`` with ``o = (0, 128, 128)``. :meth:`BackgroundModel.log_density_shadow`
marginalises eq. 8 over ``alpha`` uniform on ``[alpha_min, alpha_max]``; in whitened
coordinates ``z = (I - o) / sigma``, ``m = (mu - o) / sigma`` the integral is closed-form::

    p(I | F=0) = (2 pi)^-1 / (prod sigma) / (|m| (alpha_max - alpha_min))
                 * exp(-d_perp^2 / 2) * [Phi(b) - Phi(a)]
    alpha* = z.m / |m|^2,  d_perp^2 = |z|^2 - |m|^2 alpha*^2,
    a = |m| (alpha_min - alpha*),  b = |m| (alpha_max - alpha*)

(``Phi`` the standard normal CDF): a colour on the segment of darker/brighter versions of the
background keeps the chromatic part of eq. 8 (``d_perp``) and pays only the spread of the
brightness range. ``alpha_min = alpha_max = 1`` is eq. 8 exactly.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.special import log_ndtr

#: RGB (0..255) -> YUV, rows Y, U, V (BT.601, analogue scaling), applied as ``yuv = rgb @ M.T + o``.
RGB2YUV = np.array([[0.299, 0.587, 0.114],
                    [-0.14713, -0.28886, 0.436],
                    [0.615, -0.51499, -0.10001]], dtype=np.float64)
YUV_OFFSET = np.array([0.0, 128.0, 128.0])

#: log of the uniform colour density of eq. 7: uniform over the 256^3 RGB cube, mapped to YUV
#: (density divided by |det RGB2YUV|), per YUV unit^3.
LOG_UNIFORM_YUV = float(-3.0 * np.log(256.0) - np.log(abs(np.linalg.det(RGB2YUV))))

#: Default floor (Y, U, V), 8-bit units; chosen by measurement. First pass (paper's eq. 8 only):
#: (6, 3, 3), the best of Y in 4, 6, 10, 16, 24 x U, V in 3, 4, 6 for both the fusion and the
#: visual hull (``python -m occ_tools.tune``), kept as :data:`BASELINE_SIGMA_FLOOR`. With the
#: shadow-tolerant term near the floor the brightness cue no longer has to absorb shadows, and a
#: lower Y floor keeps more of a camouflaged person: (4, 3, 3) is the best of Y in 4, 6, 10
#: (``python -m occ_tools.tune --shadow``, and on every benchmark sequence, clean unchanged).
DEFAULT_SIGMA_FLOOR = (4.0, 3.0, 3.0)
#: The floor at which the paper's eq. 8 term and the binary visual hull are best (first sweep).
BASELINE_SIGMA_FLOOR = (6.0, 3.0, 3.0)


def check_alpha_range(alpha_min, alpha_max) -> tuple[float, float]:
    """``(alpha_min, alpha_max)`` as floats; ValueError unless ``0 < alpha_min <= alpha_max``."""
    lo, hi = float(alpha_min), float(alpha_max)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo <= hi):
        raise ValueError(f'brightness range must satisfy 0 < alpha_min <= alpha_max, '
                         f'got alpha_min={alpha_min!r}, alpha_max={alpha_max!r}')
    return lo, hi


def log_normal_cdf_diff(a, b) -> np.ndarray:
    """``log(Phi(b) - Phi(a))`` for ``a <= b``, accurate in both tails (float64).

    Where ``a + b > 0`` it uses ``Phi(b) - Phi(a) = Phi(-a) - Phi(-b)``, so the larger term is
    never within rounding of 1.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    flip = (a + b) > 0
    hi = np.where(flip, -a, b)
    lo = np.where(flip, -b, a)
    lhi = log_ndtr(hi)
    with np.errstate(divide='ignore'):
        return lhi + np.log1p(-np.exp(np.minimum(log_ndtr(lo) - lhi, 0.0)))


def check_sigma_floor(sigma_floor) -> np.ndarray:
    """The floor as a (3,) float64 array (Y, U, V); ValueError unless positive and finite."""
    f = np.asarray(sigma_floor, dtype=np.float64).reshape(-1)
    if f.size == 1:
        f = np.repeat(f, 3)
    if f.size != 3 or not (np.all(np.isfinite(f)) and np.all(f > 0)):
        raise ValueError(f'sigma_floor must be one positive value or three (Y, U, V), '
                         f'got {sigma_floor!r}')
    return f


def check_rgb(image, name: str = 'image', shape: tuple[int, int] | None = None) -> np.ndarray:
    """Raise ValueError unless ``image`` is an (H, W, 3) uint8 RGB array (of ``shape`` if given)."""
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f'{name}: expected an (H, W, 3) RGB image, got shape {a.shape}')
    if a.dtype != np.uint8:
        raise ValueError(f'{name}: expected uint8 RGB, got dtype {a.dtype}')
    if shape is not None and a.shape[:2] != tuple(shape):
        raise ValueError(f'{name}: expected an image of {shape[1]}x{shape[0]} (width x height), '
                         f'got {a.shape[1]}x{a.shape[0]}')
    return a


def rgb_to_yuv(image) -> np.ndarray:
    """BT.601 YUV of an RGB image.

    Parameters
    ----------
    image : array-like, shape (H, W, 3), uint8 or float
        RGB, 0..255.

    Returns
    -------
    ndarray, shape (H, W, 3), float32
    """
    a = np.asarray(image, dtype=np.float32)
    return (a @ RGB2YUV.T.astype(np.float32) + YUV_OFFSET.astype(np.float32)).astype(np.float32)


class BackgroundModel:
    """Gaussian colour model of the empty scene for one camera.

    Parameters
    ----------
    mean : ndarray, shape (H, W, 3)
        YUV mean per pixel.
    sigma : ndarray, shape (H, W, 3)
        YUV standard deviation per pixel (already floored), > 0.
    sigma_floor : float or sequence of 3 floats
        The floor that was applied (recorded for the file), Y, U, V.
    num_frames : int
        How many frames the model was learned from.
    """

    def __init__(self, mean, sigma, sigma_floor: float = DEFAULT_SIGMA_FLOOR, num_frames: int = 0):
        mean = np.ascontiguousarray(mean, dtype=np.float32)
        sigma = np.ascontiguousarray(sigma, dtype=np.float32)
        if mean.ndim != 3 or mean.shape[2] != 3:
            raise ValueError(f'background mean must have shape (H, W, 3), got {mean.shape}')
        if sigma.shape != mean.shape:
            raise ValueError(f'background sigma shape {sigma.shape} differs from mean {mean.shape}')
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(sigma))):
            raise ValueError('background mean/sigma contain NaN or infinity')
        if np.any(sigma <= 0):
            raise ValueError('background sigma must be positive everywhere')
        self.mean = mean
        self.sigma = sigma
        self.sigma_floor = check_sigma_floor(sigma_floor)
        self.num_frames = int(num_frames)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.mean.shape[0], self.mean.shape[1]

    @classmethod
    def from_frames(cls, frames, sigma_floor: float = DEFAULT_SIGMA_FLOOR) -> BackgroundModel:
        """Learn the model from frames of the empty scene.

        Parameters
        ----------
        frames : iterable of ndarray, shape (H, W, 3), uint8
            RGB frames, all the same size (at least one).
        sigma_floor : float or sequence of 3 floats
            Lower bound on sigma, 8-bit intensity units (> 0), for all channels or per Y, U, V.
        """
        floor = check_sigma_floor(sigma_floor)
        total = total_sq = None
        n = 0
        for i, frame in enumerate(frames):
            yuv = rgb_to_yuv(check_rgb(frame, f'background frame {i}',
                                       None if total is None else total.shape[:2]))
            y = yuv.astype(np.float64)
            if total is None:
                total = np.zeros_like(y)
                total_sq = np.zeros_like(y)
            total += y
            total_sq += y * y
            n += 1
        if n == 0:
            raise ValueError('a background model needs at least one frame')
        mean = total / n
        var = np.maximum(total_sq / n - mean * mean, 0.0)
        model = cls(mean, np.maximum(np.sqrt(var), 1e-3), sigma_floor=floor, num_frames=n)
        return model.with_floor(floor)

    def with_floor(self, sigma_floor) -> BackgroundModel:
        """The same model with sigma raised to at least ``sigma_floor`` (Y, U, V or one value).

        Raising is all a floor can do: sigma already at or above it is unchanged (so the floor
        of a model learned with a higher one cannot be lowered afterwards).
        """
        floor = check_sigma_floor(sigma_floor)
        return BackgroundModel(self.mean, np.maximum(self.sigma, floor.astype(np.float32)),
                               sigma_floor=floor, num_frames=self.num_frames)

    def log_density(self, yuv) -> np.ndarray:
        """``log N(I | mu, sigma)`` of eq. 8 per pixel, shape (H, W), for a YUV image (H, W, 3)."""
        z = (np.asarray(yuv, dtype=np.float64) - self.mean) / self.sigma
        return (-0.5 * np.sum(z * z, axis=-1) - np.sum(np.log(self.sigma.astype(np.float64)), -1)
                - 1.5 * np.log(2.0 * np.pi))

    def log_density_shadow(self, yuv, alpha_min: float, alpha_max: float) -> np.ndarray:
        """Eq. 8 marginalised over a brightness factor, shape (H, W) (see the module docstring).

        .. math::
            p(I \\mid F=0) = \\frac{1}{\\alpha_{max} - \\alpha_{min}}
            \\int_{\\alpha_{min}}^{\\alpha_{max}}
            \\mathcal{N}(I \\mid o + \\alpha (\\mu - o), \\sigma)\\, d\\alpha

        Parameters
        ----------
        yuv : array-like, shape (H, W, 3)
        alpha_min, alpha_max : float
            Range of the factor on the background's RGB (``0 < alpha_min <= alpha_max``;
            shadow darkening below 1, brighter illumination above). Equal values: eq. 8 with the
            mean ``o + alpha (mu - o)``.

        Returns
        -------
        ndarray, shape (H, W), float64
            ``log p(I | F=0)`` per pixel (a density over YUV).
        """
        lo, hi = check_alpha_range(alpha_min, alpha_max)
        sigma = self.sigma.astype(np.float64)
        z = (np.asarray(yuv, dtype=np.float64) - YUV_OFFSET) / sigma
        m = (self.mean.astype(np.float64) - YUV_OFFSET) / sigma
        log_norm = -np.sum(np.log(sigma), axis=-1)
        if hi == lo:
            r = z - lo * m
            return -0.5 * np.sum(r * r, -1) + log_norm - 1.5 * np.log(2.0 * np.pi)
        m_norm = np.maximum(np.sqrt(np.sum(m * m, axis=-1)), 1e-12)
        along = np.sum(z * m, axis=-1) / m_norm          # |m| alpha*
        d_perp2 = np.maximum(np.sum(z * z, axis=-1) - along * along, 0.0)
        a = lo * m_norm - along
        b = hi * m_norm - along
        width = m_norm * (hi - lo)
        # Phi(b) - Phi(a) -> width * phi((a + b) / 2) as width -> 0 (a black background pixel)
        small = width < 1e-6
        with np.errstate(divide='ignore', invalid='ignore'):
            cdf = np.where(small, -0.5 * np.log(2.0 * np.pi) - 0.125 * (a + b) ** 2,
                           log_normal_cdf_diff(a, b) - np.log(np.where(small, 1.0, width)))
        return -np.log(2.0 * np.pi) + log_norm - 0.5 * d_perp2 + cdf

    def squared_distance(self, yuv) -> np.ndarray:
        """Squared Mahalanobis distance to the mean, shape (H, W)."""
        z = (np.asarray(yuv, dtype=np.float32) - self.mean) / self.sigma
        return np.sum(z * z, axis=-1)

    def save(self, path: os.PathLike | str) -> None:
        """Write an ``.npz`` (to a temporary name, then renamed)."""
        path = Path(path)
        tmp = path.with_name(path.name + '.part.npz')
        np.savez_compressed(tmp, mean=self.mean, sigma=self.sigma,
                            sigma_floor=self.sigma_floor,
                            num_frames=np.int64(self.num_frames))
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: os.PathLike | str) -> BackgroundModel:
        """Read a model written by :meth:`save`; ValueError naming the file if it is not one."""
        path = Path(path)
        try:
            with np.load(path) as z:
                missing = [k for k in ('mean', 'sigma') if k not in z.files]
                if missing:
                    raise ValueError(f'{path}: not a background model (missing {missing})')
                return cls(z['mean'], z['sigma'], z['sigma_floor'] if 'sigma_floor' in
                           z.files else DEFAULT_SIGMA_FLOOR,
                           int(z['num_frames']) if 'num_frames' in z.files else 0)
        except (OSError, EOFError) as exc:
            raise ValueError(f'{path}: cannot read background model ({exc})') from None
        except ValueError as exc:
            if str(path) in str(exc):
                raise
            raise ValueError(f'{path}: {exc}') from None
