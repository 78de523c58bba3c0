"""EM of the blobs (paper step ii): recovery of known Gaussians, monotone likelihood, the rules."""

import numpy as np
import pytest

from blob_tracker.em import (
    _inverse_and_logdet,
    _m_step,
    _m_step_kernel,
    _top2,
    bin_points,
    classification_log_likelihood,
    clip_covariances,
    explained_share,
    finish_em,
    outlier_log_density,
    run_em,
)


def _random_spd(rng, scale):
    A = rng.normal(size=(3, 3))
    Q, _ = np.linalg.qr(A)
    sig = rng.uniform(0.5, 1.5, size=3) * scale
    return Q @ np.diag(sig ** 2) @ Q.T


def _clouds(rng, k=3, n=3000, spacing=1.0, scale=0.08):
    means = np.array([[i * spacing, (i % 2) * spacing, 0.5 * i] for i in range(k)], float)
    covs = np.array([_random_spd(rng, scale) for _ in range(k)])
    pts = np.concatenate([rng.multivariate_normal(m, c, size=n)
                          for m, c in zip(means, covs, strict=True)])
    return pts, means, covs


@pytest.mark.parametrize('e_step', ['mahalanobis', 'hard', 'soft'])
def test_em_recovers_separated_blobs(e_step):
    rng = np.random.default_rng(5)
    pts, means, covs = _clouds(rng)
    w = rng.uniform(0.5, 1.0, size=len(pts))
    start_means = means + rng.normal(scale=0.05, size=means.shape)
    start_covs = np.array([np.eye(3) * 0.1 ** 2] * len(means))
    res = run_em(pts, w, start_means, start_covs, e_step=e_step, iterations=20, gate=6.0,
                 min_sigma=1e-3)
    # 3000 samples of a blob with sigma <= 0.12 m: the sample mean is within ~3 sigma/sqrt(n)
    # = 7 mm; the covariance within ~10 % (sqrt(2/n) relative, plus the weights' spread).
    np.testing.assert_allclose(res.means, means, atol=0.01)
    np.testing.assert_allclose(res.covs, covs, atol=0.15 * np.max(np.abs(covs)))
    assert np.all(res.updated)
    np.testing.assert_allclose(res.mix.sum(), 1.0, atol=0.02)


@pytest.mark.parametrize('e_step', ['hard', 'soft'])
def test_em_never_lowers_the_weighted_likelihood(e_step):
    rng = np.random.default_rng(11)
    for trial in range(8):
        # overlapping clouds, uniform clutter, random occupancy weights, poor starts
        pts, means, covs = _clouds(rng, k=4, n=400, spacing=0.25, scale=0.1)
        clutter = rng.uniform(-0.5, 1.5, size=(200, 3))
        pts = np.concatenate([pts, clutter])
        w = rng.uniform(0.0, 1.0, size=len(pts))
        start = means + rng.normal(scale=0.15, size=means.shape)
        res = run_em(pts, w, start, np.array([np.eye(3) * 0.05] * 4), e_step=e_step,
                     iterations=25, min_voxels=30, min_sigma=0.02, gate=3.0, tol=0.0)
        ll = res.log_likelihoods
        assert ll.size >= 2, trial
        # float round-off of sums over ~2000 terms of size ~10
        assert np.all(np.diff(ll) >= -1e-9 * np.abs(ll[:-1]).max()), (trial, np.diff(ll))
        assert ll[-1] > ll[0], trial


def test_blob_with_too_few_voxels_keeps_its_estimate():
    rng = np.random.default_rng(2)
    pts = rng.normal(scale=0.05, size=(500, 3))
    far_mean = np.array([5.0, 0.0, 0.0])
    means = np.array([[0.02, 0.0, 0.0], far_mean])
    covs = np.array([np.eye(3) * 0.01, np.eye(3) * 0.003])
    for e_step in ('mahalanobis', 'hard', 'soft'):
        res = run_em(pts, np.ones(len(pts)), means, covs, e_step=e_step, min_voxels=10)
        assert not res.updated[1]
        np.testing.assert_array_equal(res.means[1], far_mean)
        np.testing.assert_array_equal(res.covs[1], covs[1])
        assert res.updated[0]


def test_outliers_do_not_drag_a_blob():
    rng = np.random.default_rng(3)
    blob = rng.normal(scale=0.05, size=(2000, 3))
    second_person = rng.normal(scale=0.05, size=(2000, 3)) + [1.0, 0.0, 0.0]
    pts = np.concatenate([blob, second_person])
    for e_step in ('mahalanobis', 'hard', 'soft'):
        res = run_em(pts, np.ones(len(pts)), np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2,
                     e_step=e_step, iterations=10)
        # the second cloud is 20 sigma away: without the outlier class the mean would be at 0.5
        assert np.linalg.norm(res.means[0]) < 0.01, e_step
        assert 0.4 < res.mix[0] < 0.6


def test_clip_covariances_floors_the_axes():
    covs = np.array([np.diag([1e-6, 0.04, 0.09])])
    out = clip_covariances(covs, 0.01)
    np.testing.assert_allclose(np.linalg.eigvalsh(out[0]), [1e-4, 0.04, 0.09], rtol=1e-9)


def test_explained_share_counts_weight_inside_the_gate():
    pts = np.array([[0.0, 0, 0], [0.1, 0, 0], [2.0, 0, 0]])
    w = np.array([1.0, 0.5, 0.5])
    share = explained_share(pts, w, np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2, gate=3.0)
    np.testing.assert_allclose(share, 1.5 / 2.0)
    assert explained_share(pts[:0], w[:0], np.zeros((1, 3)), np.eye(3)[None], 3.0) == 0.0


def test_em_rejects_bad_arguments():
    with pytest.raises(ValueError, match='e_step'):
        run_em(np.zeros((1, 3)), np.ones(1), np.zeros((1, 3)), np.eye(3)[None], e_step='x')
    with pytest.raises(ValueError, match='iterations'):
        run_em(np.zeros((1, 3)), np.ones(1), np.zeros((1, 3)), np.eye(3)[None], iterations=0)


def test_clip_covariances_bounds_the_axes_from_above():
    rng = np.random.default_rng(7)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    cov = R @ np.diag([0.0004, 0.01, 0.09]) @ R.T
    out = clip_covariances(cov[None], 0.01, max_sigmas=[[0.1, 0.05, 0.03]])
    # sorted bounds 0.03, 0.05, 0.1: the two largest axes are cut, the eigenvectors are kept
    np.testing.assert_allclose(np.linalg.eigvalsh(out[0]), [0.0004, 0.0025, 0.01], rtol=1e-9)
    np.testing.assert_allclose(out[0] @ R[:, 2], 0.01 * R[:, 2], atol=1e-12)


def test_bounded_em_keeps_a_blob_inside_its_size():
    rng = np.random.default_rng(8)
    pts = rng.normal(scale=[0.2, 0.05, 0.05], size=(4000, 3))
    res = run_em(pts, np.ones(len(pts)), np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2,
                 e_step='soft', iterations=10, gate=6.0, max_sigmas=[[0.1, 0.06, 0.06]])
    vals = np.sqrt(np.linalg.eigvalsh(res.covs[0]))
    assert vals[2] <= 0.1 + 1e-9
    # the free axes are estimated as usual (sample sigma 0.05, 4000 draws: within 5 %)
    np.testing.assert_allclose(vals[:2], 0.05, rtol=0.05)


def test_bin_points_keeps_weight_and_weighted_mean():
    rng = np.random.default_rng(9)
    pts = rng.uniform(0.0, 0.5, size=(3000, 3))
    w = rng.uniform(0.1, 1.0, size=3000)
    cent, cw, counts = bin_points(pts, w, 0.04)
    assert cent.shape[0] == cw.shape[0] == counts.shape[0] < 3000
    np.testing.assert_allclose(cw.sum(), w.sum(), rtol=1e-12)
    np.testing.assert_allclose(counts.sum(), 3000)
    np.testing.assert_allclose(cw @ cent / cw.sum(), w @ pts / w.sum(), atol=1e-12)
    # a weighted mean stays inside its own cell: the centroids fall in distinct cells
    cells = np.floor((cent - pts.min(axis=0)) / 0.04).astype(int)
    assert len({tuple(c) for c in cells}) == cent.shape[0]
    assert bin_points(pts[:0], w[:0], 0.04)[0].shape == (0, 3)
    with pytest.raises(ValueError, match='cell_m'):
        bin_points(pts, w, 0.0)


def test_classification_log_likelihood_is_the_hard_criterion():
    rng = np.random.default_rng(10)
    pts = np.concatenate([rng.normal(0.0, 0.05, size=(500, 3)),
                          rng.normal(0.5, 0.05, size=(500, 3))])
    w = rng.uniform(0.5, 1.0, size=1000)
    means = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    covs = np.stack([np.eye(3) * 0.05 ** 2] * 2)
    log_c = outlier_log_density(covs, 3.5)
    ll = classification_log_likelihood(pts, w, means, covs, log_c)
    res = run_em(pts, w, means, covs, e_step='hard', iterations=1, log_c=log_c)
    np.testing.assert_allclose(ll, res.log_likelihoods[0], rtol=1e-12)
    # moving a blob off its cloud lowers it
    assert classification_log_likelihood(pts, w, means + [0.2, 0, 0], covs, log_c) < ll


def _brute_force_logpdf(pts, means, covs):
    """log N(x | mu_k, Sigma_k) of every point under every blob, (N, K), by scipy."""
    from scipy.stats import multivariate_normal

    return np.stack([multivariate_normal(m, c).logpdf(pts) for m, c in zip(means, covs,
                                                                             strict=True)], 1)


def test_hard_criterion_equals_a_brute_force_scipy_sum():
    # Independent of _hard_estep: scipy's Gaussian log densities, the outlier class by hand.
    rng = np.random.default_rng(12)
    pts = np.concatenate([rng.normal(0.0, 0.05, size=(300, 3)),
                          rng.normal(0.4, 0.08, size=(300, 3)),
                          rng.uniform(-1.0, 1.5, size=(100, 3))])
    w = rng.uniform(0.1, 1.0, size=len(pts))
    means = np.array([[0.0, 0.0, 0.0], [0.4, 0.4, 0.4]])
    covs = np.stack([_random_spd(rng, 0.05), _random_spd(rng, 0.08)])
    log_c = -1.0
    expected = np.sum(w * np.maximum(_brute_force_logpdf(pts, means, covs).max(axis=1), log_c))
    ll = classification_log_likelihood(pts, w, means, covs, log_c)
    np.testing.assert_allclose(ll, expected, rtol=1e-10)
    res = run_em(pts, w, means, covs, e_step='hard', iterations=1, log_c=log_c)
    np.testing.assert_allclose(res.log_likelihoods[0], expected, rtol=1e-10)


def test_soft_criterion_equals_a_brute_force_mixture_likelihood():
    # The starting mixture of the soft E-step: 0.95 shared by the blobs, 0.05 for the outliers.
    from scipy.special import logsumexp

    rng = np.random.default_rng(13)
    pts = np.concatenate([rng.normal(0.0, 0.06, size=(300, 3)),
                          rng.normal(0.3, 0.06, size=(300, 3))])
    w = rng.uniform(0.2, 1.0, size=len(pts))
    means = np.array([[0.02, 0.0, 0.0], [0.3, 0.3, 0.25]])
    covs = np.stack([np.eye(3) * 0.06 ** 2, _random_spd(rng, 0.06)])
    log_c = 0.5
    terms = np.column_stack([_brute_force_logpdf(pts, means, covs) + np.log(0.95 / 2),
                             np.full(len(pts), np.log(0.05) + log_c)])
    expected = np.sum(w * logsumexp(terms, axis=1))
    res = run_em(pts, w, means, covs, e_step='soft', iterations=1, log_c=log_c)
    np.testing.assert_allclose(res.log_likelihoods[0], expected, rtol=1e-10)


def test_outlier_density_is_a_blob_density_at_the_gate():
    # closed form: a Gaussian of covariance C at Mahalanobis distance g from its mean
    from scipy.stats import multivariate_normal

    cov = np.diag([0.04, 0.01, 0.0025])
    x = np.array([3.5 * 0.2, 0.0, 0.0])
    expected = multivariate_normal(np.zeros(3), cov).logpdf(x)
    np.testing.assert_allclose(outlier_log_density(np.stack([cov] * 3), 3.5), expected,
                               rtol=1e-12)


def test_m_step_is_the_weighted_sample_mean_and_covariance():
    # numpy's weighted average and biased weighted covariance, against one hard EM step
    rng = np.random.default_rng(14)
    pts = rng.multivariate_normal([0.1, -0.2, 1.0], _random_spd(rng, 0.1), size=400)
    w = rng.uniform(0.0, 1.0, size=400)
    res = run_em(pts, w, np.array([[0.1, -0.2, 1.0]]), np.eye(3)[None] * 0.3 ** 2,
                 e_step='hard', iterations=1, gate=50.0, min_sigma=1e-4, log_c=-1e9)
    assert np.all(res.labels == 0)
    np.testing.assert_allclose(res.means[0], np.average(pts, axis=0, weights=w), atol=1e-12)
    np.testing.assert_allclose(res.covs[0], np.cov(pts.T, aweights=w, bias=True), atol=1e-12)
    np.testing.assert_allclose(res.counts, [400])


@pytest.mark.parametrize('e_step', ['mahalanobis', 'hard'])
def test_a_blob_with_exactly_min_voxels_is_updated(e_step):
    # The rule is "fewer than min_voxels keeps its estimate": exactly min_voxels re-estimates.
    rng = np.random.default_rng(15)
    near = rng.normal(scale=0.05, size=(200, 3))
    far_mean = np.array([3.0, 0.0, 0.0])
    covs = np.array([np.eye(3) * 0.05 ** 2, np.eye(3) * 0.05 ** 2])
    for n_far, updated in ((10, True), (9, False)):
        far = far_mean + rng.normal(scale=0.05, size=(n_far, 3)) + [0.05, 0.0, 0.0]
        pts = np.concatenate([near, far])
        res = run_em(pts, np.ones(len(pts)), np.array([[0.0, 0, 0], far_mean]), covs,
                     e_step=e_step, iterations=1, min_voxels=10, gate=6.0, log_c=-1e9)
        assert res.counts[1] == n_far
        assert res.updated[1] == updated, n_far
        if updated:
            np.testing.assert_allclose(res.means[1], far.mean(axis=0), atol=1e-12)
        else:
            np.testing.assert_array_equal(res.means[1], far_mean)


def test_run_em_defaults_are_the_documented_ones():
    # The tracker passes every argument; other callers rely on the documented defaults.
    import inspect

    defaults = {k: p.default for k, p in inspect.signature(run_em).parameters.items()
                if p.default is not inspect.Parameter.empty}
    assert defaults == {'e_step': 'mahalanobis', 'iterations': 3, 'min_voxels': 20,
                        'min_sigma': 0.01, 'gate': 3.5, 'tol': 1e-4, 'log_c': None,
                        'max_sigmas': None, 'final_estep': True}


@pytest.mark.parametrize('e_step', ['hard', 'soft'])
def test_iterations_count_the_m_steps_and_stop_at_convergence(e_step):
    rng = np.random.default_rng(16)
    pts = rng.normal(scale=0.05, size=(500, 3))
    start = (np.array([[0.03, 0.0, 0.0]]), np.eye(3)[None] * 0.08 ** 2)
    # tol -inf: every iteration runs, and the criterion is evaluated once more after the last
    res = run_em(pts, np.ones(500), *start, e_step=e_step, iterations=3, tol=-np.inf, gate=6.0)
    assert res.iterations == 3 and res.log_likelihoods.shape == (4,)
    # a huge tol: the first rise is too small, EM stops after one M-step
    res = run_em(pts, np.ones(500), *start, e_step=e_step, iterations=3, tol=1e9, gate=6.0)
    assert res.iterations == 1 and res.log_likelihoods.shape == (2,)
    # the default tol (1e-4 of the total weight): one blob on one cloud converges early
    res = run_em(pts, np.ones(500), *start, e_step=e_step, iterations=50, gate=6.0)
    assert res.iterations < 50


@pytest.mark.parametrize('e_step', ['mahalanobis', 'hard', 'soft'])
def test_outliers_are_labelled_minus_one_and_zero_weight_gives_no_share(e_step):
    rng = np.random.default_rng(17)
    pts = np.concatenate([rng.normal(scale=0.05, size=(300, 3)), [[5.0, 5.0, 5.0]]])
    res = run_em(pts, np.ones(301), np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2,
                 e_step=e_step, iterations=2)
    assert res.labels[-1] == -1 and np.mean(res.labels[:-1] == 0) > 0.98  # 3.5 sigma gate
    zero = run_em(pts, np.zeros(301), np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2,
                  e_step=e_step, iterations=2)
    np.testing.assert_array_equal(zero.mix, [0.0])
    # total weight below 1 is still shared out (0.3 voxels' worth here)
    small = run_em(pts[:300], np.full(300, 1e-3), np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2,
                   e_step=e_step, iterations=2, min_voxels=1)
    assert small.mix[0] > 0.9 and small.updated[0]


def test_run_em_rejects_singular_covariances_and_mismatched_shapes():
    with pytest.raises(ValueError, match='positive definite'):
        run_em(np.zeros((5, 3)), np.ones(5), np.zeros((1, 3)), np.zeros((1, 3, 3)))
    with pytest.raises(ValueError, match=r'means must be \(K, 3\) and covs \(K, 3, 3\)'):
        run_em(np.zeros((5, 3)), np.ones(5), np.zeros((2, 3)), np.eye(3)[None] * 0.01)


def test_clip_covariances_uses_the_symmetric_part():
    # a non-symmetric input (rounding in a caller's sums) is first symmetrised
    cov = np.array([[0.04, 0.01, 0.0], [-0.01, 0.02, 0.0], [0.0, 0.0, 0.09]])
    out = clip_covariances(cov[None], 0.001)[0]
    np.testing.assert_allclose(out, 0.5 * (cov + cov.T), atol=1e-12)
    # max_sigmas below min_sigma are raised to it: the axes end up exactly min_sigma
    out = clip_covariances(np.eye(3)[None] * 0.04, 0.05, max_sigmas=[[0.01, 0.02, 0.03]])
    np.testing.assert_allclose(np.linalg.eigvalsh(out[0]), [0.0025] * 3, rtol=1e-9)


def test_explained_share_with_small_weights_and_no_blobs():
    pts = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    w = np.array([0.2, 0.1])       # the total weight is below 1
    share = explained_share(pts, w, np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2, gate=3.0)
    np.testing.assert_allclose(share, 2.0 / 3.0)
    two = explained_share(pts, w, np.array([[0.0, 0, 0], [2.0, 0, 0]]),
                          np.stack([np.eye(3) * 0.05 ** 2] * 2), gate=3.0)
    np.testing.assert_allclose(two, 1.0)
    assert explained_share(pts, w, np.zeros((0, 3)), np.zeros((0, 3, 3)), 3.0) == 0.0


@pytest.mark.parametrize('lo, hi, far', [
    ([0.0, -0.3, 0.2], [0.5, 0.3, 0.9], False),      # z the longest side
    ([0.0, -1.0, 0.2], [0.5, 1.0, 0.5], False),      # y the longest: every index of the table
    # two far voxels (one of weight 0) make the box too large for the dense table: the
    # np.unique path, with weightless cells too
    ([0.0, -0.3, 0.2], [0.5, 0.3, 0.9], True),
])
def test_bin_points_equals_a_brute_force_binning(lo, hi, far):
    """bin_points against a cell-by-cell Python sum, on both of its paths: the weight, count
    and weighted mean of every non-empty cell (mean 0 for a cell of weight 0)."""
    rng = np.random.default_rng(18)
    pts = rng.uniform(lo, hi, size=(2000, 3))
    w = rng.uniform(0.0, 1.0, size=2000)
    w[:50] = 0.0
    if far:
        pts = np.concatenate([pts, [[900.0, 0.0, 0.5], [0.2, 700.0, 0.3]]])
        w = np.append(w, [0.0, 0.7])
    cent, cw, counts = bin_points(pts, w, 0.05)
    cells = {}
    for p, wi, key in zip(pts, w, map(tuple, np.floor((pts - pts.min(0)) / 0.05).astype(int)),
                          strict=True):
        c = cells.setdefault(key, [0.0, np.zeros(3), 0])
        c[0] += wi
        c[1] += wi * p
        c[2] += 1
    assert cent.shape[0] == len(cells)
    expected = sorted((c[0], c[2], *(c[1] / c[0] if c[0] > 0 else np.zeros(3)))
                      for c in cells.values())
    got = sorted(zip(cw, counts, *cent.T, strict=True))
    np.testing.assert_allclose(got, expected, atol=1e-9)
    empty = bin_points(np.zeros((0, 3)), np.zeros(0), 0.05)
    assert [a.shape for a in empty] == [(0, 3), (0,), (0,)]


def test_classification_log_likelihood_edge_cases():
    covs = np.eye(3)[None] * 0.05 ** 2
    assert classification_log_likelihood(np.zeros((0, 3)), np.zeros(0), np.zeros((1, 3)),
                                         covs, -1.0) == 0.0
    assert classification_log_likelihood(np.zeros((4, 3)), np.ones(4), np.zeros((0, 3)),
                                         np.zeros((0, 3, 3)), -1.0) == 0.0
    # one voxel at a blob's mean: log N(mu | mu, sigma^2 I) = -(3 log(2 pi sigma^2)) / 2
    one = classification_log_likelihood(np.zeros((1, 3)), np.ones(1), np.zeros((1, 3)), covs,
                                        -1e9)
    np.testing.assert_allclose(one, -1.5 * np.log(2 * np.pi * 0.05 ** 2), rtol=1e-12)
    # the precomputed inverse gives the same as the covariances
    inv = (np.linalg.inv(covs), np.linalg.slogdet(covs)[1])
    pts = np.random.default_rng(19).normal(scale=0.05, size=(50, 3))
    np.testing.assert_allclose(
        classification_log_likelihood(pts, np.ones(50), np.zeros((1, 3)), None, -8.0, inv),
        classification_log_likelihood(pts, np.ones(50), np.zeros((1, 3)), covs, -8.0),
        rtol=1e-12)


def test_explained_share_gate_is_in_mahalanobis_units():
    # 3.5 sigma from a blob lies outside a 3 sigma gate, whatever the blob's density there
    pts = np.array([[0.0, 0, 0], [3.5 * 0.05, 0, 0], [2.9 * 0.05, 0, 0]])
    share = explained_share(pts, np.ones(3), np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2,
                            gate=3.0)
    np.testing.assert_allclose(share, 2.0 / 3.0)


@pytest.mark.parametrize('e_step', ['mahalanobis', 'hard', 'soft'])
def test_leaving_out_the_final_e_step_keeps_the_blobs_and_finish_em_runs_it(e_step):
    rng = np.random.default_rng(30)
    pts, means, covs = _clouds(rng, k=4, n=300, spacing=0.3, scale=0.1)
    w = rng.uniform(0.2, 1.0, size=len(pts))
    start = means + rng.normal(scale=0.05, size=means.shape)
    kwargs = dict(e_step=e_step, iterations=3, min_voxels=10, min_sigma=0.02, gate=3.0,
                  tol=0.0, max_sigmas=np.full((4, 3), 0.3))
    full = run_em(pts, w, start, covs, **kwargs)
    short = run_em(pts, w, start, covs, final_estep=False, **kwargs)
    assert full.pending is None and short.pending is not None
    for name in ('means', 'covs', 'updated'):
        np.testing.assert_array_equal(getattr(short, name), getattr(full, name))
    assert short.iterations == full.iterations == 3
    assert short.log_likelihoods.size == full.log_likelihoods.size - 1
    done = finish_em(pts, w, short)
    for name in ('means', 'covs', 'updated', 'mix', 'counts', 'labels', 'log_likelihoods'):
        np.testing.assert_array_equal(getattr(done, name), getattr(full, name), err_msg=name)
    assert done.iterations == full.iterations and finish_em(pts, w, full) is full


def test_the_m_step_kernel_is_the_numpy_m_step():
    rng = np.random.default_rng(31)
    k = 6
    pts = rng.normal(scale=0.1, size=(400, 3))
    labels = rng.integers(0, k, size=400)
    w = rng.uniform(0.1, 1.0, size=400)
    s0 = np.bincount(labels, weights=w, minlength=k)
    s1 = np.stack([np.bincount(labels, weights=w * pts[:, a], minlength=k) for a in range(3)], 1)
    s2 = np.einsum('n,ni,nj->nij', w, pts, pts)
    s2 = np.stack([s2[labels == j].sum(0) for j in range(k)])
    counts = np.bincount(labels, minlength=k).astype(float)
    counts[2] = 3.0             # too few voxels: keeps its estimate
    max_sigmas = rng.uniform(0.02, 0.2, size=(k, 3))
    means0 = rng.normal(size=(k, 3))
    covs0 = np.array([np.eye(3) * 0.01] * k)
    m_ref, c_ref = means0.copy(), covs0.copy()
    upd_ref = _m_step(m_ref, c_ref, s0, s1, s2, counts, 10, 0.03, max_sigmas)
    m, c = means0.copy(), covs0.copy()
    upd = np.zeros(k, dtype=bool)
    inv = np.empty((k, 3, 3))
    logdet = np.empty(k)
    _m_step_kernel(m, c, s0, s1, s2, counts, 10.0, 0.03, _top2(max_sigmas, 0.03), True, upd,
                   inv, logdet)
    np.testing.assert_array_equal(upd, upd_ref)
    np.testing.assert_allclose(m, m_ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c, c_ref, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(inv, np.linalg.inv(c_ref), rtol=1e-9)
    np.testing.assert_allclose(logdet, np.linalg.slogdet(c_ref)[1], rtol=1e-12)
    # the inverse of the E-step of any positive definite covariances
    inv2, logdet2 = _inverse_and_logdet(c_ref)
    np.testing.assert_allclose(inv2, np.linalg.inv(c_ref), rtol=1e-9)
    with pytest.raises(ValueError, match='positive definite'):
        _inverse_and_logdet(np.array([np.diag([1.0, 1.0, -1.0])]))


def test_bin_points_dense_table_and_sorted_path_agree():
    rng = np.random.default_rng(32)
    pts = rng.uniform(0.0, 0.4, size=(500, 3))
    w = rng.uniform(0.0, 1.0, size=500)
    # a few far points make the box too large for the dense table: the np.unique path
    far = np.concatenate([pts, [[500.0, 0.0, 0.0], [0.0, 400.0, 300.0]]])
    wf = np.concatenate([w, [0.5, 0.5]])
    for p, ww in ((pts, w), (far, wf)):
        idx = np.floor((p - p.min(axis=0)) / 0.04).astype(np.int64)
        dims = idx.max(axis=0) + 1
        lin = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
        _, inverse, counts = np.unique(lin, return_inverse=True, return_counts=True)
        cw = np.bincount(inverse, weights=ww)
        cent = np.stack([np.bincount(inverse, weights=ww * p[:, a]) for a in range(3)], 1)
        cent /= np.where(cw > 0, cw, 1.0)[:, None]
        got = bin_points(p, ww, 0.04)
        np.testing.assert_array_equal(got[0], cent)
        np.testing.assert_array_equal(got[1], cw)
        np.testing.assert_array_equal(got[2], counts)


def test_explained_share_leaves_out_the_floor_and_a_light_frame():
    pts = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.5], [0.02, 0.0, 0.5], [5.0, 0.0, 0.5]])
    w = np.array([1.0, 1.0, 1.0, 2.0])
    means = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.05]])
    covs = np.array([np.eye(3) * 0.05 ** 2] * 2)
    assert explained_share(pts, w, means, covs, 3.0) == pytest.approx(3.0 / 5.0)
    assert explained_share(pts, w, means, covs, 3.0, min_z=0.1) == pytest.approx(2.0 / 4.0)
    assert explained_share(pts, w, means, covs, 3.0, min_z=0.1, min_weight=4.5) == 0.0


def _defaults_scene():
    """A frame on which every default of :func:`run_em` changes the result: a flat cloud (its
    thin axis, 3 mm, is below min_sigma), a second blob of exactly 20 voxels (min_voxels), a
    start far enough off that EM needs iterations, voxels beyond 3.5 sigma (the gate)."""
    rng = np.random.default_rng(40)
    flat = rng.normal(scale=[0.06, 0.04, 0.003], size=(400, 3))
    small = np.array([1.0, 0.0, 0.0]) + rng.normal(scale=0.03, size=(20, 3))
    pts = np.concatenate([flat, small])
    w = rng.uniform(0.3, 1.0, size=len(pts))
    means = np.array([[0.03, 0.02, 0.0], [1.02, 0.0, 0.0]])
    covs = np.array([np.eye(3) * 0.08 ** 2, np.eye(3) * 0.04 ** 2])
    return pts, w, means, covs


def _em_fields(res):
    return {'means': res.means, 'covs': res.covs, 'mix': res.mix, 'counts': res.counts,
            'updated': res.updated, 'labels': res.labels,
            'log_likelihoods': res.log_likelihoods, 'iterations': np.array(res.iterations),
            'pending': np.array(res.pending is None)}


def _em_equal(a, b) -> bool:
    fa, fb = _em_fields(a), _em_fields(b)
    return all(fa[k].shape == fb[k].shape and np.array_equal(fa[k], fb[k]) for k in fa)


# (parameter, its documented default, a clearly different value, other arguments that make the
# scene sensitive to the parameter)
_RUN_EM_DEFAULTS = [
    ('e_step', 'mahalanobis', 'hard', {}),
    # tol -inf: every iteration runs, so one more or one fewer shows
    ('iterations', 3, 2, {'tol': -np.inf}),
    ('min_voxels', 20, 21, {}),
    ('min_sigma', 0.01, 0.02, {}),
    ('gate', 3.5, 4.5, {}),
    # the default tol stops this scene after 3 M-steps; 50 lets tol alone decide
    ('tol', 1e-4, 1.0, {'iterations': 50}),
    ('log_c', None, -50.0, {}),
    ('max_sigmas', None, np.full((2, 3), 0.03), {}),
    # tol -inf: EM does not stop on its own before the last iteration (after which the
    # criterion was evaluated anyway)
    ('final_estep', True, False, {'tol': -np.inf}),
]


@pytest.mark.parametrize('name, default, other, kwargs', _RUN_EM_DEFAULTS,
                         ids=[c[0] for c in _RUN_EM_DEFAULTS])
def test_run_em_default_behaves_as_the_documented_value(name, default, other, kwargs):
    """run_em without an argument equals run_em with its documented default (README/docstring
    value, hard-coded here), on a scene where the argument matters: a changed default in the
    code, or mutmut's default mutants (which inspect.signature does not see), fail it."""
    pts, w, means, covs = _defaults_scene()
    implicit = run_em(pts, w, means, covs, **kwargs)
    explicit = run_em(pts, w, means, covs, **kwargs, **{name: default})
    for key, value in _em_fields(implicit).items():
        np.testing.assert_array_equal(value, _em_fields(explicit)[key], err_msg=key)
    # the scene is sensitive to the parameter: another value gives another result
    assert not _em_equal(implicit, run_em(pts, w, means, covs, **kwargs, **{name: other})), name


def test_run_em_default_outlier_density_is_the_gates_blob_density():
    """The default log_c is outlier_log_density(starting covs, gate) (docstring): with the
    default gate 3.5 and with another gate, passing that value explicitly gives the same
    criterion; a wrong default (another gate, another blob) would not."""
    pts, w, means, covs = _defaults_scene()
    for kwargs in ({'e_step': 'hard'}, {'e_step': 'hard', 'gate': 2.5}):
        implicit = run_em(pts, w, means, covs, **kwargs)
        log_c = outlier_log_density(covs, kwargs.get('gate', 3.5))
        explicit = run_em(pts, w, means, covs, log_c=log_c, **kwargs)
        np.testing.assert_allclose(implicit.log_likelihoods, explicit.log_likelihoods,
                                   rtol=1e-12)
        np.testing.assert_array_equal(implicit.labels, explicit.labels)
        shifted = run_em(pts, w, means, covs, log_c=log_c + 1.0, **kwargs)
        assert not np.allclose(shifted.log_likelihoods, implicit.log_likelihoods, rtol=1e-12)


def _explained_share_scene():
    # voxels below z = 0 (some inside the blob, one outside the gate) and a total weight of
    # 0.75 (exact in binary), below 1: both defaults matter here
    pts = np.array([[0.0, 0.0, -0.02], [0.0, 0.0, 0.02], [0.0, 0.0, -0.5], [0.03, 0.0, 0.0]])
    w = np.array([0.125, 0.25, 0.25, 0.125])
    return pts, w, np.zeros((1, 3)), np.eye(3)[None] * 0.05 ** 2


def test_explained_share_defaults_behave_as_documented():
    """explained_share's defaults: min_z = -inf (every voxel counts, also below z = 0) and
    min_weight = 0 (any positive weight gives a share): calling it without them equals passing
    those values; min_z = 0 or min_weight = 1 change the share on this scene. Kills mutmut's
    -inf -> +inf and 0.0 -> 1.0 default mutants. A weight exactly min_weight is not "below"
    it: it still gives the share."""
    pts, w, means, covs = _explained_share_scene()
    implicit = explained_share(pts, w, means, covs, 3.0)
    # 3 of the 4 voxels (weight 0.5 of 0.75) lie within 3 sigma of the blob
    assert implicit == pytest.approx(0.5 / 0.75, rel=1e-12)
    assert explained_share(pts, w, means, covs, 3.0, min_z=-np.inf) == implicit
    assert explained_share(pts, w, means, covs, 3.0, min_weight=0.0) == implicit
    # only z >= 0: 2 voxels, both inside
    assert explained_share(pts, w, means, covs, 3.0, min_z=0.0) == pytest.approx(1.0)
    assert explained_share(pts, w, means, covs, 3.0, min_weight=1.0) == 0.0
    assert explained_share(pts, w, means, covs, 3.0, min_weight=0.75) == implicit


@pytest.mark.parametrize('e_step', ['mahalanobis', 'hard', 'soft'])
def test_scaling_the_weights_scales_only_the_criterion(e_step):
    """EM is invariant to a common factor of the weights: the M-step is a weighted mean, the
    shares are shares, and the stopping rule is relative to the total weight ("tol times the
    total weight", so also for a total below 1). Scaling by 2^-20 (exact in binary) gives the
    same blobs, iterations, labels and shares, and the criterion times 2^-20 -- for run_em and
    for run_em(final_estep=False) + finish_em. Guards the total weight in the tolerance (a
    floor of 1 instead of 1e-12 would stop the light run early) and finish_em's shares for a
    total weight below 1."""
    pts, w, means, covs = _defaults_scene()
    scale = 2.0 ** -20
    assert w.sum() * scale < 1e-3
    ref = run_em(pts, w, means, covs, e_step=e_step, iterations=50)
    assert 1 < ref.iterations < 50          # stopped by tol, not by the iteration cap
    light = run_em(pts, w * scale, means, covs, e_step=e_step, iterations=50)
    # as many iterations as ref ran: the E-step after the last M-step is the one left out
    short = run_em(pts, w * scale, means, covs, e_step=e_step, iterations=ref.iterations,
                   final_estep=False)
    assert short.pending is not None
    done = finish_em(pts, w * scale, short)
    for res in (light, done):
        assert res.iterations == ref.iterations
        for name in ('means', 'covs', 'updated', 'labels', 'counts', 'mix'):
            np.testing.assert_array_equal(getattr(res, name), getattr(ref, name), err_msg=name)
        np.testing.assert_array_equal(res.log_likelihoods, ref.log_likelihoods * scale)
    if e_step != 'soft':
        # the hard shares: the assigned weight of each blob over the total
        expected = [w[ref.labels == k].sum() / w.sum() for k in range(len(means))]
        np.testing.assert_allclose(done.mix, expected, rtol=1e-12)


@pytest.mark.parametrize('e_step', ['mahalanobis', 'hard', 'soft'])
def test_shares_are_zero_without_any_weight(e_step):
    """Voxels all of weight 0 (an empty occupancy): no blob explains any weight, so every
    share is 0 (not 0/0), in run_em and in finish_em; the labels are still the E-step's."""
    pts, w, means, covs = _defaults_scene()
    zero = np.zeros_like(w)
    # tol -inf: all iterations run (a flat criterion would stop EM before the last one)
    full = run_em(pts, zero, means, covs, e_step=e_step, tol=-np.inf)
    short = run_em(pts, zero, means, covs, e_step=e_step, tol=-np.inf, final_estep=False)
    assert short.pending is not None
    done = finish_em(pts, zero, short)
    for res in (full, done):
        np.testing.assert_array_equal(res.mix, np.zeros(len(means)))
        np.testing.assert_array_equal(res.means, means)    # no weight: nothing re-estimated
    np.testing.assert_array_equal(done.labels, full.labels)
    assert np.any(full.labels >= 0)


@pytest.mark.parametrize('e_step', ['mahalanobis', 'hard', 'soft'])
def test_pending_mixture_weights_are_the_blobs_and_the_outlier_class(e_step):
    """What run_em(final_estep=False) leaves for finish_em: the mixing weights of the K blobs
    and of the outlier class (K + 1 numbers, a mixture's weights: they sum to 1), the outlier
    density and gate given, and the inverse and log-determinant of the final covariances."""
    pts, w, means, covs = _defaults_scene()
    # tol -inf: EM runs to the last iteration, whose E-step is the one left out
    short = run_em(pts, w, means, covs, e_step=e_step, log_c=-3.0, gate=4.0, tol=-np.inf,
                   final_estep=False)
    step, mix, log_c, gate, inv, logdet = short.pending
    assert (step, log_c, gate) == (e_step, -3.0, 4.0)
    assert mix.shape == (len(means) + 1,)
    np.testing.assert_allclose(mix.sum(), 1.0, rtol=1e-9)
    if e_step != 'soft':
        # only the soft mode re-estimates them: the starting 0.95 / K and 0.05
        np.testing.assert_allclose(mix, [0.95 / 2, 0.95 / 2, 0.05], rtol=1e-15)
    np.testing.assert_allclose(inv, np.linalg.inv(short.covs), rtol=1e-9)
    np.testing.assert_allclose(logdet, np.linalg.slogdet(short.covs)[1], rtol=1e-12)


def test_numpy_m_step_rule_at_its_boundaries():
    """The reference M-step (_m_step) and its kernel on hand-made sums: a blob of exactly
    min_voxels voxels and a total weight below 1 is re-estimated (mean s1/s0, covariance
    s2/s0 - mu mu^T); one of min_voxels voxels but no weight at all, and one of
    min_voxels - 1 voxels, keep their estimates; without upper bounds (max_sigmas None)."""
    mu = np.array([0.1, 0.2, 0.3])
    cov = np.array([[0.01, 0.002, 0.0], [0.002, 0.02, 0.001], [0.0, 0.001, 0.03]])
    s0 = np.array([0.5, 0.0, 2.0])
    s1 = s0[:, None] * mu
    s2 = s0[:, None, None] * (cov + np.outer(mu, mu))
    counts = np.array([20.0, 20.0, 19.0])
    means0 = np.zeros((3, 3))
    covs0 = np.stack([np.eye(3) * 0.04] * 3)
    m, c = means0.copy(), covs0.copy()
    upd = _m_step(m, c, s0, s1, s2, counts, 20, 0.01, None)
    np.testing.assert_array_equal(upd, [True, False, False])
    np.testing.assert_allclose(m[0], mu, rtol=1e-14)
    np.testing.assert_allclose(c[0], cov, atol=1e-15)
    np.testing.assert_array_equal(m[1:], means0[1:])
    np.testing.assert_array_equal(c[1:], covs0[1:])
    mk, ck = means0.copy(), covs0.copy()
    updk = np.zeros(3, dtype=bool)
    _m_step_kernel(mk, ck, s0, s1, s2, counts, 20.0, 0.01, np.zeros((3, 3)), False, updk,
                   np.empty((3, 3, 3)), np.empty(3))
    np.testing.assert_array_equal(updk, upd)
    np.testing.assert_allclose(mk, m, atol=1e-15)
    np.testing.assert_allclose(ck, c, atol=1e-15)


def test_clip_covariances_takes_one_row_of_bounds_for_every_blob():
    """max_sigmas as one row (3,) bounds every blob alike (numpy broadcasting): the same as
    the row repeated for each blob, sorted ascending before it is applied."""
    rng = np.random.default_rng(41)
    covs = np.stack([_random_spd(rng, 0.2) for _ in range(3)])
    row = [0.3, 0.1, 0.15]
    np.testing.assert_array_equal(clip_covariances(covs, 0.01, row),
                                  clip_covariances(covs, 0.01, np.tile(row, (3, 1))))
    vals = np.linalg.eigvalsh(clip_covariances(np.stack([np.eye(3)] * 2), 0.01, row))
    np.testing.assert_allclose(vals, [[0.01, 0.0225, 0.09]] * 2, rtol=1e-9)


def test_one_voxel_and_empty_inputs_given_as_lists():
    """A single voxel is a cloud like any other: bin_points makes it one cell (its centre, its
    weight, count 1), explained_share counts it (share 1 inside the gate, 0 outside). No
    voxels or no blobs given as empty lists: bin_points returns empty arrays,
    explained_share and classification_log_likelihood 0. Zero total weight (all voxels
    weightless or below min_z) gives a share of 0, not 0/0."""
    one = np.array([[0.3, -0.2, 1.1]])
    cent, cw, counts = bin_points(one, [0.25], 0.05)
    np.testing.assert_array_equal(cent, one)
    np.testing.assert_array_equal(cw, [0.25])
    np.testing.assert_array_equal(counts, [1.0])
    blob = (one + [0.01, 0.0, 0.0], np.eye(3)[None] * 0.05 ** 2)
    assert explained_share(one, [0.25], *blob, gate=3.0) == 1.0
    assert explained_share(one, [0.25], one + [1.0, 0.0, 0.0], blob[1], gate=3.0) == 0.0
    assert [a.shape for a in bin_points([], [], 0.05)] == [(0, 3), (0,), (0,)]
    assert explained_share([], [], *blob, gate=3.0) == 0.0
    assert explained_share(one, [0.25], [], [], gate=3.0) == 0.0
    assert classification_log_likelihood([], [], *blob, log_c=-1.0) == 0.0
    assert explained_share(one, [0.0], *blob, gate=3.0) == 0.0
    assert explained_share(one, [0.25], *blob, gate=3.0, min_z=2.0) == 0.0


def test_bin_points_paths_agree_for_signed_weights():
    """bin_points' two paths (the dense cell table, and np.unique when the box is too large)
    give the same arrays for any weights: here weights +-0.5 (exact), so that some cells sum
    to exactly 0 and some below 0 (their centroid is sum w x, the divisor taken as 1). One far
    voxel of weight 0 forces the np.unique path; it adds the last cell (largest x index) and
    leaves the others' cells and order unchanged."""
    rng = np.random.default_rng(42)
    pts = rng.uniform(0.0, 0.2, size=(400, 3))
    w = rng.choice([-0.5, 0.5], size=400)
    dense = bin_points(pts, w, 0.05)
    assert np.any(dense[1] == 0.0) and np.any(dense[1] < 0.0)
    # the box with the far voxel: 10^5 cells along x, 1.6e6 in all, above the dense table's
    # bound (2^18 cells for this few voxels)
    far = bin_points(np.concatenate([pts, [[5000.0, 0.1, 0.1]]]), np.append(w, 0.0), 0.05)
    for a, b in zip(dense, far, strict=True):
        np.testing.assert_array_equal(a, b[:-1])
    np.testing.assert_array_equal(far[0][-1], [0.0, 0.0, 0.0])   # weight 0: no mean, 0
    np.testing.assert_array_equal([far[1][-1], far[2][-1]], [0.0, 1.0])
