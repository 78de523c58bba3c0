"""Step ii of the paper: Expectation-Maximization of the blobs on the occupied voxels.

Every voxel ``x_n`` carries its occupancy probability ``w_n`` as a weight. Three E-steps:

- ``'mahalanobis'`` (the paper): each voxel goes to the blob of smallest Mahalanobis distance
  ``d_k^2 = (x - mu_k)^T Sigma_k^{-1} (x - mu_k)``;
- ``'hard'``: each voxel goes to the blob of highest Gaussian density
  ``log N(x | mu_k, Sigma_k) = -(d_k^2 + log det Sigma_k + 3 log 2 pi) / 2`` (classification EM);
- ``'soft'``: responsibilities ``r_nk`` proportional to ``pi_k N(x | mu_k, Sigma_k)``.

Voxels far from every blob are outliers: an outlier class of constant density ``c`` (fixed for one
EM run) takes a voxel in the hard modes when no blob's density beats it (in ``'mahalanobis'``
mode: when ``min_k d_k^2 > gate^2``), and is a mixture component in ``'soft'`` mode. This keeps
a second person, a shadow or noise from dragging the blobs.

M-step (weighted by ``w_n`` and, in soft mode, ``r_nk``): ``mu_k = sum w x / sum w``,
``Sigma_k = sum w (x - mu)(x - mu)^T / sum w``, with the covariance's eigenvalues clipped from below
at ``min_sigma^2`` (the constrained maximum-likelihood estimate, so the likelihood still never
decreases). A blob that gets fewer than ``min_voxels`` voxels keeps its previous estimate (the
issue's rule; it does not lower the likelihood either).

What never decreases
--------------------
``'soft'``: the weighted mixture log-likelihood ``sum_n w_n log(sum_k pi_k N_k(x_n) + pi_0 c)``.
``'hard'``: the weighted classification log-likelihood ``sum_n w_n log N_{z_n}(x_n)`` (``log c``
for outliers). Both are what :class:`EMResult` reports per iteration. The paper's
``'mahalanobis'`` assignment ignores ``log det Sigma``, so it does not maximise either criterion
and carries no such guarantee (its classification log-likelihood is still reported).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from skeleton_ik._kernels import jacobi_eigen

E_STEPS = ('mahalanobis', 'hard', 'soft')
_LOG_2PI_3 = 3.0 * math.log(2.0 * math.pi)


@dataclass(frozen=True)
class EMResult:
    """Outcome of :func:`run_em`.

    Attributes
    ----------
    means : ndarray, shape (K, 3)
        Blob means, m.
    covs : ndarray, shape (K, 3, 3)
        Blob covariances, m^2.
    mix : ndarray, shape (K,)
        Share of the total voxel weight each blob explains (hard: assigned weight; soft: sum of
        ``w r``), in [0, 1].
    counts : ndarray, shape (K,)
        Voxels assigned to each blob in the last E-step (soft: sum of responsibilities).
    updated : ndarray of bool, shape (K,)
        Whether each blob was re-estimated in the last M-step (False: too few voxels).
    labels : ndarray of int, shape (N,)
        Hard modes: blob of each voxel in the last E-step, -1 for outliers. Soft: the blob of
        highest responsibility, -1 where the outlier class has the highest.
    log_likelihoods : ndarray, shape (iterations + 1,)
        The weighted criterion (see the module docstring) before the first and after each
        iteration, evaluated at the E-step of the following iteration.
    iterations : int
    """

    means: np.ndarray
    covs: np.ndarray
    mix: np.ndarray
    counts: np.ndarray
    updated: np.ndarray
    labels: np.ndarray
    log_likelihoods: np.ndarray
    iterations: int
    #: ``run_em(..., final_estep=False)`` when the E-step after the last M-step was left out:
    #: what :func:`finish_em` needs to run it (the mixing weights, the outlier class's weight
    #: and density, the inverse covariances and log-determinants); None otherwise.
    pending: tuple | None = field(default=None, repr=False, compare=False)


@numba.njit(cache=True, inline='always')
def _zero_sums(s0, s1, s2, counts):
    for k in range(s0.shape[0]):
        s0[k] = 0.0
        counts[k] = 0.0
        for a in range(3):
            s1[k, a] = 0.0
            for b in range(3):
                s2[k, a, b] = 0.0


@numba.njit(cache=True, inline='always')
def _mahalanobis2(L, d0, d1, d2):
    """Squared Mahalanobis distance of (d0, d1, d2) under the inverse covariance ``L``."""
    return (L[0, 0] * d0 * d0 + L[1, 1] * d1 * d1 + L[2, 2] * d2 * d2
            + 2.0 * (L[0, 1] * d0 * d1 + L[0, 2] * d0 * d2 + L[1, 2] * d1 * d2))


@numba.njit(cache=True, inline='always')
def _accumulate(s0, s1, s2, k, w, x0, x1, x2):
    """Add a point of weight ``w`` to blob ``k``'s M-step sums (upper triangle of ``s2``)."""
    s0[k] += w
    s1[k, 0] += w * x0
    s1[k, 1] += w * x1
    s1[k, 2] += w * x2
    s2[k, 0, 0] += w * x0 * x0
    s2[k, 0, 1] += w * x0 * x1
    s2[k, 0, 2] += w * x0 * x2
    s2[k, 1, 1] += w * x1 * x1
    s2[k, 1, 2] += w * x1 * x2
    s2[k, 2, 2] += w * x2 * x2


@numba.njit(cache=True, inline='always')
def _symmetrise(s2):
    for k in range(s2.shape[0]):
        s2[k, 1, 0] = s2[k, 0, 1]
        s2[k, 2, 0] = s2[k, 0, 2]
        s2[k, 2, 1] = s2[k, 1, 2]


@numba.njit(cache=True)
def _hard_estep(points, weights, means, inv_covs, logdets, density, log_c, gate2, labels,
                s0, s1, s2, counts):
    """Hard E-step and the M-step sums in one pass; returns the classification log-likelihood."""
    n = points.shape[0]
    k_count = means.shape[0]
    _zero_sums(s0, s1, s2, counts)
    total = 0.0
    for i in range(n):
        x0 = points[i, 0]
        x1 = points[i, 1]
        x2 = points[i, 2]
        best = 1e300
        best_k = -1
        best_d2 = 0.0
        for k in range(k_count):
            d2 = _mahalanobis2(inv_covs[k], x0 - means[k, 0], x1 - means[k, 1],
                               x2 - means[k, 2])
            score = d2 + logdets[k] if density else d2
            if score < best:
                best = score
                best_k = k
                best_d2 = d2
        w = weights[i]
        if density:
            log_n = -0.5 * (best + _LOG_2PI_3)
            if log_n < log_c:
                best_k = -1
                log_n = log_c
        else:
            if best_d2 > gate2:
                best_k = -1
                log_n = log_c
            else:
                log_n = -0.5 * (best_d2 + logdets[best_k] + _LOG_2PI_3)
        labels[i] = best_k
        total += w * log_n
        if best_k >= 0:
            k = best_k
            counts[k] += 1.0
            _accumulate(s0, s1, s2, k, w, x0, x1, x2)
    _symmetrise(s2)
    return total


@numba.njit(cache=True)
def _log_densities(X, Y, Z, means, inv_covs, log_terms, LP):
    """``LP[k, i] = log_terms[k] - d_k^2(x_i) / 2`` for every blob and point (blob by blob
    over the points' coordinate arrays ``X, Y, Z``: a loop the compiler vectorises)."""
    n = X.shape[0]
    for k in range(means.shape[0]):
        m0 = means[k, 0]
        m1 = means[k, 1]
        m2 = means[k, 2]
        L = inv_covs[k]
        a00 = -0.5 * L[0, 0]
        a11 = -0.5 * L[1, 1]
        a22 = -0.5 * L[2, 2]
        a01 = -L[0, 1]
        a02 = -L[0, 2]
        a12 = -L[1, 2]
        c = log_terms[k]
        for i in range(n):
            d0 = X[i] - m0
            d1 = Y[i] - m1
            d2 = Z[i] - m2
            LP[k, i] = c + (a00 * d0 * d0 + a11 * d1 * d1 + a22 * d2 * d2
                            + a01 * d0 * d1 + a02 * d0 * d2 + a12 * d1 * d2)


@numba.njit(cache=True)
def _soft_estep_sums(X, Y, Z, weights, means, inv_covs, log_terms, log_out, LP, s0, s1, s2,
                     counts, s_out, labels):
    """Soft E-step and the weighted M-step sums in one pass; returns the mixture log-likelihood.

    ``X, Y, Z``: the points' coordinates, (N,) each; ``LP`` (K, N): work space.
    ``log_terms[k] = log pi_k - (log det Sigma_k + 3 log 2 pi) / 2``; ``log_out`` is
    ``log pi_0 + log c`` of the outlier class. ``s0, s1, s2`` receive ``sum w r``,
    ``sum w r x`` and ``sum w r x x^T``; ``counts`` the sum of responsibilities; ``s_out`` the
    outlier class's ``sum w r``.
    """
    n = X.shape[0]
    k_count = means.shape[0]
    _zero_sums(s0, s1, s2, counts)
    s_out[0] = 0.0
    _log_densities(X, Y, Z, means, inv_covs, log_terms, LP)
    lp = np.empty(k_count)
    total = 0.0
    for i in range(n):
        top = log_out
        best_k = -1
        for k in range(k_count):
            v = LP[k, i]
            lp[k] = v
            if v > top:
                top = v
                best_k = k
        e_out = math.exp(log_out - top)
        acc = e_out
        for k in range(k_count):
            # exp(-40) < 1e-17: such a blob takes no share of this voxel; the top blob's
            # term is exp(0) = 1 exactly
            if k == best_k:
                lp[k] = 1.0
            elif lp[k] - top > -40.0:
                lp[k] = math.exp(lp[k] - top)
            else:
                lp[k] = 0.0
            acc += lp[k]
        log_sum = top + math.log(acc)
        w = weights[i]
        total += w * log_sum
        labels[i] = best_k
        s_out[0] += w * e_out / acc
        x0 = X[i]
        x1 = Y[i]
        x2 = Z[i]
        for k in range(k_count):
            if lp[k] == 0.0:
                continue
            r = lp[k] / acc
            wr = w * r
            counts[k] += r
            _accumulate(s0, s1, s2, k, wr, x0, x1, x2)
    _symmetrise(s2)
    return total


@numba.njit(cache=True, inline='always')
def _sym_eig3(a00, a01, a02, a11, a12, a22, vals, vecs):
    """Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations.

    ``vals`` (3,) receives the eigenvalues in ascending order, the columns of ``vecs`` (3, 3)
    the unit eigenvectors (orthonormal to round-off). Numba's LAPACK call costs microseconds
    of set-up per matrix; the tracker decomposes a few hundred covariances per frame.
    """
    A = np.empty((3, 3))
    A[0, 0] = a00
    A[0, 1] = a01
    A[0, 2] = a02
    A[1, 0] = a01
    A[1, 1] = a11
    A[1, 2] = a12
    A[2, 0] = a02
    A[2, 1] = a12
    A[2, 2] = a22
    V = np.eye(3)
    jacobi_eigen(A, V)
    d0, d1, d2 = A[0, 0], A[1, 1], A[2, 2]
    # ascending order
    i0, i1, i2 = 0, 1, 2
    if d0 > d1:
        d0, d1 = d1, d0
        i0, i1 = i1, i0
    if d1 > d2:
        d1, d2 = d2, d1
        i1, i2 = i2, i1
    if d0 > d1:
        d0, d1 = d1, d0
        i0, i1 = i1, i0
    vals[0] = d0
    vals[1] = d1
    vals[2] = d2
    for r in range(3):
        vecs[r, 0] = V[r, i0]
        vecs[r, 1] = V[r, i1]
        vecs[r, 2] = V[r, i2]


@numba.njit(cache=True, inline='always')
def _cov_eig3(c, vals, vecs):
    """:func:`_sym_eig3` of the covariance ``c`` (3, 3), symmetrised."""
    _sym_eig3(c[0, 0], 0.5 * (c[0, 1] + c[1, 0]), 0.5 * (c[0, 2] + c[2, 0]), c[1, 1],
              0.5 * (c[1, 2] + c[2, 1]), c[2, 2], vals, vecs)


@numba.njit(cache=True, inline='always')
def _inverse_from_eig3(vals, vecs, inv_k) -> float:
    """The inverse (into ``inv_k``, (3, 3)) and the log-determinant (returned) of the matrix of
    eigenvalues ``vals`` (all > 0) and eigenvectors ``vecs``."""
    for a in range(3):
        for b in range(3):
            inv_k[a, b] = (vecs[a, 0] * vecs[b, 0] / vals[0]
                           + vecs[a, 1] * vecs[b, 1] / vals[1]
                           + vecs[a, 2] * vecs[b, 2] / vals[2])
    return math.log(vals[0]) + math.log(vals[1]) + math.log(vals[2])


@numba.njit(cache=True)
def _inverse_logdet_kernel(covs, inv, logdet):
    """Inverse and log-determinant of every covariance (from its eigen-decomposition);
    returns False if one is not positive definite."""
    vals = np.empty(3)
    vecs = np.empty((3, 3))
    for k in range(covs.shape[0]):
        _cov_eig3(covs[k], vals, vecs)
        if not vals[0] > 0.0:
            return False
        logdet[k] = _inverse_from_eig3(vals, vecs, inv[k])
    return True


@numba.njit(cache=True)
def _m_step_kernel(means, covs, s0, s1, s2, counts, min_voxels, min_sigma, top2, has_top,
                   updated, inv, logdet):
    """M-step from the E-step's sums, in place (see :func:`_m_step`), and the inverse and
    log-determinant of every covariance for the next E-step (eigen-decomposition of the
    clipped covariance: no second factorisation)."""
    vals = np.empty(3)
    vecs = np.empty((3, 3))
    floor2 = min_sigma * min_sigma
    for k in range(means.shape[0]):
        updated[k] = counts[k] >= min_voxels and s0[k] > 0.0
        if updated[k]:
            m0 = s1[k, 0] / s0[k]
            m1 = s1[k, 1] / s0[k]
            m2 = s1[k, 2] / s0[k]
            means[k, 0] = m0
            means[k, 1] = m1
            means[k, 2] = m2
            c00 = s2[k, 0, 0] / s0[k] - m0 * m0
            c01 = s2[k, 0, 1] / s0[k] - m0 * m1
            c02 = s2[k, 0, 2] / s0[k] - m0 * m2
            c11 = s2[k, 1, 1] / s0[k] - m1 * m1
            c12 = s2[k, 1, 2] / s0[k] - m1 * m2
            c22 = s2[k, 2, 2] / s0[k] - m2 * m2
            _sym_eig3(c00, c01, c02, c11, c12, c22, vals, vecs)
            for a in range(3):
                v = max(vals[a], floor2)
                if has_top:
                    v = min(v, top2[k, a])
                vals[a] = v
            for a in range(3):
                for b in range(3):
                    covs[k, a, b] = (vecs[a, 0] * vals[0] * vecs[b, 0]
                                     + vecs[a, 1] * vals[1] * vecs[b, 1]
                                     + vecs[a, 2] * vals[2] * vecs[b, 2])
        else:
            _cov_eig3(covs[k], vals, vecs)
        logdet[k] = _inverse_from_eig3(vals, vecs, inv[k])


@numba.njit(cache=True)
def _em_loop(points, weights, means, covs, inv, logdet, soft, density, iterations, min_voxels,
             min_sigma, top2, has_top, tol_abs, log_c, gate2, final_estep, labels, s0, s1, s2,
             counts, updated, history, mix):
    """The E/M iterations of :func:`run_em` (the loop of the module docstring), in place.

    ``inv``, ``logdet``: of the starting ``covs``. ``history`` (iterations + 1,) receives the
    criterion; returns ``(entries written, M-steps run, whether the E-step after the last
    M-step was left out)``. ``final_estep`` False leaves out the E-step after the last M-step
    (it only evaluates the criterion and the shares; the blobs are the same). ``mix`` (K + 1):
    the soft mode's mixing weights of the blobs and the outlier class, in and out.
    """
    k_count = means.shape[0]
    total_w = 0.0
    for i in range(weights.shape[0]):
        total_w += weights[i]
    p_out = mix[k_count]
    log_terms = np.empty(k_count)
    s_out = np.zeros(1)
    if soft:
        # the coordinates as three arrays, once per run (every E-step reads them)
        X = np.ascontiguousarray(points[:, 0])
        Y = np.ascontiguousarray(points[:, 1])
        Z = np.ascontiguousarray(points[:, 2])
        LP = np.empty((k_count, points.shape[0]))
    n_hist = 0
    m_steps = 0
    left_out = False
    for it in range(1, iterations + 2):
        if it > iterations and not final_estep:
            left_out = True
            break
        if soft:
            for k in range(k_count):
                log_terms[k] = math.log(max(mix[k], 1e-300)) - 0.5 * (logdet[k] + _LOG_2PI_3)
            log_out = math.log(p_out) + log_c if p_out > 0 else -1e300
            crit = _soft_estep_sums(X, Y, Z, weights, means, inv, log_terms, log_out, LP, s0,
                                    s1, s2, counts, s_out, labels)
        else:
            crit = _hard_estep(points, weights, means, inv, logdet, density, log_c, gate2,
                               labels, s0, s1, s2, counts)
        history[n_hist] = crit
        n_hist += 1
        if it > iterations or (n_hist > 1 and history[n_hist - 1] - history[n_hist - 2]
                               <= tol_abs):
            break
        if soft and total_w > 0:
            for k in range(k_count):
                mix[k] = max(s0[k] / total_w, 1e-12)
            p_out = s_out[0] / total_w
        _m_step_kernel(means, covs, s0, s1, s2, counts, min_voxels, min_sigma, top2, has_top,
                       updated, inv, logdet)
        m_steps += 1
    mix[k_count] = p_out
    return n_hist, m_steps, left_out


def _inverse_and_logdet(covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    covs = np.ascontiguousarray(covs, dtype=np.float64)
    inv = np.empty_like(covs)
    logdet = np.empty(covs.shape[0])
    if not _inverse_logdet_kernel(covs, inv, logdet):
        raise ValueError('blob covariances must be positive definite')
    return inv, logdet


def clip_covariances(covs: np.ndarray, min_sigma: float, max_sigmas=None) -> np.ndarray:
    """Covariances with eigenvalues clipped from below at ``min_sigma^2`` (m^2), (K, 3, 3).

    This is the maximum-likelihood covariance under the constraint ``eigenvalues >= min_sigma^2``
    given the sample covariance, so the M-step keeps its guarantee.

    ``max_sigmas`` (K, 3), optional, also bounds the axes from above (m): the smallest
    eigenvalue by the square of the smallest entry of the row, and so on in ascending order.
    This is the tracker's size bound (not in the paper, whose blobs keep the sizes of eq. 18):
    a limb blob cannot swell into the trunk's voxels. With one bound for all three axes it is
    again the constrained maximum-likelihood estimate.
    """
    vals, vecs = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, -1, -2)))
    vals = np.maximum(vals, min_sigma ** 2)
    if max_sigmas is not None:
        top = _top2(max_sigmas, min_sigma)
        vals = np.minimum(vals, top)
    return np.einsum('kij,kj,klj->kil', vecs, vals, vecs)


def _top2(max_sigmas, min_sigma: float) -> np.ndarray:
    """The squared upper bounds of the axes in ascending order (see :func:`clip_covariances`)."""
    return np.sort(np.maximum(np.asarray(max_sigmas, dtype=float), min_sigma), axis=-1) ** 2


def outlier_log_density(covs: np.ndarray, gate: float) -> float:
    """Log density ``log c`` of the outlier class: a blob's density at ``gate`` sigmas.

    The blob is a geometric-mean blob of ``covs`` (median log-determinant), so ``c`` does not
    depend on which blob a voxel is near.
    """
    _, logdet = np.linalg.slogdet(covs)
    return float(-0.5 * (gate ** 2 + np.median(logdet) + _LOG_2PI_3))


def run_em(points, weights, means, covs, e_step: str = 'mahalanobis', iterations: int = 3,
           min_voxels: int = 20, min_sigma: float = 0.01, gate: float = 3.5,
           tol: float = 1e-4, log_c: float | None = None, max_sigmas=None,
           final_estep: bool = True) -> EMResult:
    """Fit the blobs to the weighted voxels (paper step ii).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Occupied voxel centres, world, m.
    weights : ndarray, shape (N,)
        Occupancy probability of each voxel, in [0, 1].
    means : ndarray, shape (K, 3)
        Starting blob means (the realigned blobs of the previous step), m.
    covs : ndarray, shape (K, 3, 3)
        Starting covariances, m^2, positive definite.
    e_step : {'mahalanobis', 'hard', 'soft'}
        See the module docstring; ``'mahalanobis'`` is the paper's.
    iterations : int
        Maximum E/M iterations (>= 1).
    min_voxels : int
        A blob with fewer voxels (soft: sum of responsibilities) keeps its estimate.
    min_sigma : float
        Lower bound of every covariance axis, m (about half a voxel keeps a thin limb alive).
    gate : float
        Outlier gate in Mahalanobis units (see the module docstring).
    tol : float
        Stop when the criterion rises by less than ``tol`` times the total weight.
    log_c : float, optional
        Outlier log density; default :func:`outlier_log_density` of the starting blobs.
    max_sigmas : ndarray, shape (K, 3), optional
        Upper bounds of each blob's axes, m (see :func:`clip_covariances`); default none.
    final_estep : bool
        Evaluate the criterion after the last M-step (one more E-step). False saves that pass
        when only the blobs are wanted: ``means``, ``covs`` and ``updated`` are the same, while
        ``mix``, ``counts``, ``labels`` and the last ``log_likelihoods`` entry are those of the
        last E-step run (before the last M-step).

    Returns
    -------
    EMResult
    """
    if e_step not in E_STEPS:
        raise ValueError(f'e_step must be one of {E_STEPS}, got {e_step!r}')
    if int(iterations) < 1:
        raise ValueError(f'iterations must be >= 1, got {iterations}')
    points = np.ascontiguousarray(points, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    means = np.array(means, dtype=np.float64)
    covs = np.array(covs, dtype=np.float64)
    k_count = means.shape[0]
    if means.shape != (k_count, 3) or covs.shape != (k_count, 3, 3):
        raise ValueError(f'means must be (K, 3) and covs (K, 3, 3), got {means.shape} and '
                         f'{covs.shape}')
    inv, logdet = _inverse_and_logdet(covs)
    if log_c is None:
        log_c = float(-0.5 * (gate ** 2 + np.median(logdet) + _LOG_2PI_3))
    total_w = float(np.sum(weights))
    iterations = int(iterations)
    labels = np.full(points.shape[0], -1, dtype=np.int64)
    s0 = np.zeros(k_count)
    s1 = np.zeros((k_count, 3))
    s2 = np.zeros((k_count, 3, 3))
    counts = np.zeros(k_count)
    updated = np.zeros(k_count, dtype=bool)
    history = np.empty(iterations + 1)
    mix = np.full(k_count + 1, 0.95 / k_count)
    mix[k_count] = 0.05
    top2 = (np.zeros((k_count, 3)) if max_sigmas is None
            else np.ascontiguousarray(_top2(max_sigmas, min_sigma)))
    n_hist, m_steps, left_out = _em_loop(
                      points, weights, means, covs, inv, logdet, e_step == 'soft',
                      e_step == 'hard', iterations, float(min_voxels), float(min_sigma), top2,
                      max_sigmas is not None, tol * max(total_w, 1e-12), float(log_c),
                      gate * gate, bool(final_estep), labels, s0, s1, s2, counts, updated,
                      history, mix)
    share = s0 / total_w if total_w > 0 else np.zeros(k_count)
    return EMResult(means=means, covs=covs, mix=share, counts=counts.copy(), updated=updated,
                    labels=labels, log_likelihoods=history[:n_hist].copy(),
                    iterations=int(m_steps),
                    pending=(e_step, mix, float(log_c), gate, inv, logdet) if left_out else None)


def finish_em(points, weights, em: EMResult) -> EMResult:
    """The E-step that ``run_em(..., final_estep=False)`` left out, run now on the same
    ``points`` and ``weights``: the result equals ``run_em(..., final_estep=True)``'s.

    ``em`` itself when nothing was left out. The fitter uses it when a repeat starts from the
    pose of the one before (its EM would be the same) and only the shares are missing.
    """
    if em.pending is None:
        return em
    e_step, mix, log_c, gate, inv, logdet = em.pending
    points = np.ascontiguousarray(points, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    k_count = em.means.shape[0]
    means = em.means.copy()
    covs = em.covs.copy()
    labels = np.full(points.shape[0], -1, dtype=np.int64)
    s0 = np.zeros(k_count)
    counts = np.zeros(k_count)
    history = np.empty(1)
    # zero iterations: the E-step alone, with the state the last M-step left
    _em_loop(points, weights, means, covs, inv.copy(), logdet.copy(), e_step == 'soft',
             e_step == 'hard', 0, 0.0, 0.0, np.zeros((k_count, 3)), False, 0.0, log_c,
             gate * gate, True, labels, s0, np.zeros((k_count, 3)), np.zeros((k_count, 3, 3)),
             counts, np.zeros(k_count, dtype=bool), history, mix.copy())
    total_w = float(np.sum(weights))
    share = s0 / total_w if total_w > 0 else np.zeros(k_count)
    return EMResult(means=em.means, covs=em.covs, mix=share, counts=counts, updated=em.updated,
                    labels=labels, log_likelihoods=np.append(em.log_likelihoods, history[0]),
                    iterations=em.iterations)


def _m_step(means, covs, s0, s1, s2, counts, min_voxels, min_sigma, max_sigmas) -> np.ndarray:
    """M-step from the E-step's sums, in place: the blobs with at least ``min_voxels`` voxels
    (and some weight) get the weighted mean and covariance, clipped; returns which did.

    The reference of :func:`_m_step_kernel` (which :func:`run_em` runs)."""
    updated = (counts >= min_voxels) & (s0 > 0.0)
    if np.any(updated):
        mu = s1[updated] / s0[updated, None]
        cov = s2[updated] / s0[updated, None, None] - np.einsum('ki,kj->kij', mu, mu)
        means[updated] = mu
        covs[updated] = clip_covariances(
            cov, min_sigma, None if max_sigmas is None else np.asarray(max_sigmas)[updated])
    return updated


def explained_share(points, weights, means, covs, gate: float, min_z: float = -math.inf,
                    min_weight: float = 0.0) -> float:
    """Share of the voxel weight within ``gate`` Mahalanobis units of some blob, in [0, 1].

    The tracker's fit quality: it looks at the voxels, not at the solver's residual. Only the
    voxels at ``z >= min_z`` count (the tracker leaves out a floor layer); 0 when their weight
    is below ``min_weight`` or there are no blobs.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if points.shape[0] == 0 or np.asarray(means).shape[0] == 0:
        return 0.0
    inv, _ = _inverse_and_logdet(np.asarray(covs, dtype=np.float64))
    inside, total = _weight_within_gate(points, weights,
                                        np.ascontiguousarray(means, dtype=np.float64), inv,
                                        float(gate * gate), float(min_z))
    if total <= 0.0 or total < min_weight:
        return 0.0
    return float(inside / total)


@numba.njit(cache=True)
def _weight_within_gate(points, weights, means, inv_covs, gate2, min_z):
    """``(weight of the points within gate2 (squared Mahalanobis units) of some blob, weight
    of all)``, over the points at ``z >= min_z``: a point stops at the first blob that
    explains it."""
    inside = 0.0
    total = 0.0
    for i in range(points.shape[0]):
        x0 = points[i, 0]
        x1 = points[i, 1]
        x2 = points[i, 2]
        if not x2 >= min_z:
            continue
        total += weights[i]
        for k in range(means.shape[0]):
            if _mahalanobis2(inv_covs[k], x0 - means[k, 0], x1 - means[k, 1],
                             x2 - means[k, 2]) <= gate2:
                inside += weights[i]
                break
    return inside, total


def bin_points(points, weights, cell_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge the voxels of each ``cell_m`` cube into one weighted point (a coarser cloud for EM).

    Not in the paper: it runs EM on every occupied voxel. A 4 cm cell holds up to eight 2 cm
    voxels, so EM's cost drops by about that factor while the weighted first moments of every
    cell are kept exactly (the weighted mean of the merged points equals the one of the voxels).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Voxel centres, m.
    weights : ndarray, shape (N,)
        Occupancy weights.
    cell_m : float
        Edge of the merging cells, m (> 0).

    Returns
    -------
    centroids : ndarray, shape (M, 3)
        Weighted mean of the voxels of each non-empty cell, m.
    cell_weights : ndarray, shape (M,)
        Sum of the voxel weights of each cell (can exceed 1).
    counts : ndarray, shape (M,)
        Voxels merged into each cell.
    """
    if not (math.isfinite(cell_m) and cell_m > 0):
        raise ValueError(f'cell_m must be a positive number, got {cell_m!r}')
    points = np.asarray(points, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    points = np.ascontiguousarray(points)
    weights = np.ascontiguousarray(weights)
    lin = np.empty(points.shape[0], dtype=np.int64)
    cells = _cell_indices(points, float(cell_m), lin)
    if cells <= max(16 * points.shape[0], 1 << 18):
        # the cells in ascending order through a dense table (no sort), the sums in the
        # points' order: the same arrays as np.unique and np.bincount
        return _bin_dense(lin, weights, points, cells)
    _, inverse, counts = np.unique(lin, return_inverse=True, return_counts=True)
    m = counts.size
    cw = np.bincount(inverse, weights=weights, minlength=m)
    safe = np.where(cw > 0, cw, 1.0)
    cent = np.empty((m, 3))
    for a in range(3):
        cent[:, a] = np.bincount(inverse, weights=weights * points[:, a], minlength=m) / safe
    return cent, cw, counts.astype(np.float64)


@numba.njit(cache=True)
def _cell_indices(points, cell_m, lin):
    """C-order index of each point's ``cell_m`` cube in the box of the points (``lin``);
    returns the number of cells of that box."""
    lo = np.empty(3)
    for a in range(3):
        lo[a] = points[0, a]
    for i in range(points.shape[0]):
        for a in range(3):
            lo[a] = min(lo[a], points[i, a])
    idx = np.empty((points.shape[0], 3), dtype=np.int64)
    dims = np.zeros(3, dtype=np.int64)
    for i in range(points.shape[0]):
        for a in range(3):
            idx[i, a] = int(math.floor((points[i, a] - lo[a]) / cell_m))
            dims[a] = max(dims[a], idx[i, a] + 1)
    for i in range(points.shape[0]):
        lin[i] = (idx[i, 0] * dims[1] + idx[i, 1]) * dims[2] + idx[i, 2]
    return dims[0] * dims[1] * dims[2]


@numba.njit(cache=True)
def _bin_dense(lin, weights, points, cells):
    """:func:`bin_points` for cell indices ``lin`` below ``cells``."""
    table = np.full(cells, -1, dtype=np.int64)
    for i in range(lin.shape[0]):
        table[lin[i]] = 0
    m = 0
    for c in range(cells):
        if table[c] == 0:
            table[c] = m
            m += 1
    cw = np.zeros(m)
    counts = np.zeros(m)
    sums = np.zeros((m, 3))
    for i in range(lin.shape[0]):
        j = table[lin[i]]
        cw[j] += weights[i]
        counts[j] += 1.0
    for a in range(3):
        for i in range(lin.shape[0]):
            j = table[lin[i]]
            sums[j, a] += weights[i] * points[i, a]
    cent = np.empty((m, 3))
    for j in range(m):
        safe = cw[j] if cw[j] > 0 else 1.0
        for a in range(3):
            cent[j, a] = sums[j, a] / safe
    return cent, cw, counts


def classification_log_likelihood(points, weights, means, covs, log_c: float,
                                  inverse=None) -> float:
    """Weighted classification log-likelihood of fixed blobs (no M-step), nats.

    ``sum_n w_n max(max_k log N_k(x_n), log c)``: the ``'hard'`` criterion of the module
    docstring for blobs that are not re-estimated. The tracker scores pose hypotheses with it
    (blobs realigned to each hypothesis, eqs. 17-18). ``inverse``, optional: the precomputed
    ``(inverse covariances (K, 3, 3), log-determinants (K,))`` (for realigned blobs
    ``R diag(sigma^-2) R^T`` and ``sum log sigma^2``, no matrix inversion needed).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    k_count = np.asarray(means).shape[0]
    if points.shape[0] == 0 or k_count == 0:
        return 0.0
    if inverse is None:
        inv, logdet = _inverse_and_logdet(np.asarray(covs, dtype=np.float64))
    else:
        inv = np.ascontiguousarray(inverse[0], dtype=np.float64)
        logdet = np.ascontiguousarray(inverse[1], dtype=np.float64)
    labels = np.empty(points.shape[0], dtype=np.int64)
    return float(_hard_estep(points, weights, np.ascontiguousarray(means, dtype=np.float64),
                             inv, logdet, True, float(log_c), 0.0, labels, np.zeros(k_count),
                             np.zeros((k_count, 3)), np.zeros((k_count, 3, 3)),
                             np.zeros(k_count)))
