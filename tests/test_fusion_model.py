"""The occupancy grid's equations against hand-computed cases, and the fast path against the
reference implementation of Algorithm 1."""

import math

import numpy as np
import pytest

from occ_fusion.background import (
    LOG_UNIFORM_YUV,
    RGB2YUV,
    YUV_OFFSET,
    BackgroundModel,
    log_normal_cdf_diff,
    rgb_to_yuv,
)
from occ_fusion.fusion import (
    FusionParams,
    OccupancyFusion,
    log_normal_cdf_table,
    log_ratio_table,
    pixel_log_likelihoods,
    shadow_layers,
    silhouette_formation,
    silhouette_log_ratio,
)
from occ_fusion.grid import GridSpec
from occ_fusion.reference import reference_fuse, reference_fuse_silhouettes
from occ_fusion.toy_scene import make_toy_scene
from occ_fusion.visual_hull import VisualHull
from occ_msgs_py.camera import CameraModel, intrinsics, look_at

HAND = FusionParams(P_D=0.8, P_FA=0.1, p_S=0.6, p_R=0.25, k=1, prior=0.3)


def test_silhouette_formation_eqs_3_to_6_by_hand():
    f1, f0 = silhouette_formation(HAND)
    # eq. 3 with eq. 5: 0.4 * 1/2 + 0.6 * 0.8
    assert f1 == pytest.approx(0.68, abs=1e-12)
    # eq. 4 with eqs. 5, 6: 0.4 * 1/2 + 0.6 * (0.25 * 0.8 + 0.75 * 0.1)
    assert f0 == pytest.approx(0.365, abs=1e-12)


def test_image_formation_eqs_7_8_by_hand():
    # eq. 7: uniform over the RGB cube mapped to YUV.
    assert LOG_UNIFORM_YUV == pytest.approx(
        -math.log(256.0 ** 3 * abs(np.linalg.det(RGB2YUV))), abs=1e-12)
    # eq. 8: one pixel, a diagonal Gaussian in YUV.
    mean = np.array([[[100.0, 120.0, 130.0]]])
    sigma = np.array([[[5.0, 2.0, 4.0]]])
    bg = BackgroundModel(mean, sigma)
    yuv = np.array([[[105.0, 118.0, 130.0]]])
    expected = sum(-0.5 * ((x - m) / s) ** 2 - math.log(s * math.sqrt(2 * math.pi))
                   for x, m, s in zip(yuv.ravel(), mean.ravel(), sigma.ravel(), strict=True))
    np.testing.assert_allclose(bg.log_density(yuv), [[expected]], rtol=1e-6)


def test_rgb_to_yuv_known_colours():
    # white -> Y = 255, U = V = 128 (no chroma; BT.601's rounded U row sums to 1e-5, so 0.01).
    yuv = rgb_to_yuv(np.array([[[255, 255, 255], [0, 0, 255]]], dtype=np.uint8))
    np.testing.assert_allclose(yuv[0, 0], [255.0, 128.0, 128.0], atol=0.01)
    assert yuv[0, 1, 1] > 200 and yuv[0, 1, 2] < 128


def test_sensor_model_eq_2_by_hand():
    e1, e0 = math.log(2e-4), math.log(5e-3)
    l1, l0 = pixel_log_likelihoods(e1, e0, HAND)
    assert float(l1) == pytest.approx(math.log(0.68 * 2e-4 + 0.32 * 5e-3), rel=1e-12)
    assert float(l0) == pytest.approx(math.log(0.365 * 2e-4 + 0.635 * 5e-3), rel=1e-12)
    s = 2e-4 / (2e-4 + 5e-3)
    assert float(silhouette_log_ratio(s, HAND)) == pytest.approx(float(l1 - l0), rel=1e-9)


def _two_camera_rig(width=5, height=5):
    """Two cameras 2 m away along -y and +x, both looking at the voxel at (0, 0, 1)."""
    K = intrinsics(10.0, 10.0, (width - 1) / 2, (height - 1) / 2)
    return [look_at((0.0, -2.0, 1.0), (0.0, 0.0, 1.0), K, width, height, name='camA'),
            look_at((2.0, 0.0, 1.0), (0.0, 0.0, 1.0), K, width, height, name='camB')]


def _one_voxel_grid():
    return GridSpec([-0.01, -0.01, 0.99], [0.01, 0.01, 1.01], 0.02)


@pytest.mark.parametrize('k', [1, 3])
def test_eq_1_one_voxel_two_cameras_by_hand(k):
    cams = _two_camera_rig()
    grid = _one_voxel_grid()
    params = FusionParams(P_D=0.8, P_FA=0.1, p_S=0.6, p_R=0.25, k=k, prior=0.3)
    mean = np.full((5, 5, 3), 128.0)
    sigma = np.full((5, 5, 3), 10.0)
    bg = BackgroundModel(mean, sigma)
    # camera A: the centre pixel is far from the background (a silhouette), camera B: on it.
    img_a = np.full((5, 5, 3), 128, dtype=np.uint8)
    img_a[2, 2] = (250, 10, 10)
    img_b = np.full((5, 5, 3), 128, dtype=np.uint8)
    fusion = OccupancyFusion(cams, grid, params)
    fusion.set_background(0, bg)
    fusion.set_background(1, bg)
    got = fusion.fuse([img_a, img_b])

    # By hand: eq. 7, 8 at each pixel of the k x k window in each camera, eq. 2, eq. 1.
    f1, f0 = 0.68, 0.365
    log_u = LOG_UNIFORM_YUV
    log_num, log_alt = math.log(0.3), math.log(0.7)
    for img in (img_a, img_b):
        yuv = rgb_to_yuv(img).astype(np.float64)
        for r in range(2 - k // 2, 3 + k // 2):
            for c in range(2 - k // 2, 3 + k // 2):
                z = (yuv[r, c] - 128.0) / 10.0
                n = math.exp(-0.5 * float(z @ z)) / (10.0 * math.sqrt(2 * math.pi)) ** 3
                u = math.exp(log_u)
                log_num += math.log(f1 * u + (1 - f1) * n)
                log_alt += math.log(f0 * u + (1 - f0) * n)
    expected = 1.0 / (1.0 + math.exp(log_alt - log_num))
    assert got.shape == (1, 1, 1) and got.dtype == np.float32
    # float32 output and float32 window sums: 1e-5 absolute is 100x their rounding here.
    np.testing.assert_allclose(got[0, 0, 0], expected, atol=1e-5)
    np.testing.assert_allclose(reference_fuse(cams, grid, params, [bg, bg], [img_a, img_b]),
                               [[[expected]]], rtol=1e-10)


def test_evidence_moves_probability_the_right_way():
    cams = _two_camera_rig()
    grid = _one_voxel_grid()
    params = FusionParams(k=3)
    fusion = OccupancyFusion(cams, grid, params)
    fs = [np.zeros((5, 5)), np.zeros((5, 5))]
    base = fusion.fuse_silhouettes([None, None])[0, 0, 0]
    assert base == pytest.approx(params.prior, rel=1e-5)   # no evidence: the prior
    previous = fusion.fuse_silhouettes(fs)[0, 0, 0]
    assert previous < params.prior
    rng = np.random.default_rng(3)
    # adding silhouette probability pixel by pixel never lowers the posterior
    for _ in range(30):
        cam = rng.integers(2)
        r, c = rng.integers(1, 4, size=2)
        fs[cam][r, c] = min(1.0, fs[cam][r, c] + rng.uniform(0.1, 0.5))
        p = fusion.fuse_silhouettes(fs)[0, 0, 0]
        assert 0.0 <= p <= 1.0
        assert p >= previous - 1e-6
        previous = p
    assert fusion.fuse_silhouettes([np.ones((5, 5)), np.ones((5, 5))])[0, 0, 0] > 0.99


def _random_rig(rng, n, width, height, with_distortion):
    cams = []
    for i in range(n):
        a = rng.uniform(0, 2 * np.pi)
        center = (2.5 * np.cos(a), 2.5 * np.sin(a), rng.uniform(0.5, 2.0))
        K = intrinsics(rng.uniform(0.8, 1.5) * width, rng.uniform(0.8, 1.5) * width,
                       width / 2 + rng.normal(0, 2), height / 2 + rng.normal(0, 2))
        cam = look_at(center, rng.normal(0, 0.2, 3) + (0, 0, 1.0), K, width, height, f'c{i}')
        if with_distortion:
            cam = CameraModel(cam.K, cam.world2cam_R, cam.world2cam_t, width, height,
                              dist=rng.normal(0, 0.05, 5), name=cam.name)
        cams.append(cam)
    return cams


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_fast_fusion_equals_reference_on_random_data(seed):
    rng = np.random.default_rng(seed)
    width, height = 31, 23
    cams = _random_rig(rng, 4, width, height, with_distortion=seed == 1)
    # a grid larger than what the cameras see: some voxels unseen by some cameras
    grid = GridSpec([-1.0, -1.0, 0.0], [1.0, 1.0, 2.0], 0.125)
    params = FusionParams(P_D=rng.uniform(0.6, 0.99), P_FA=rng.uniform(0.01, 0.4),
                          p_S=rng.uniform(0.3, 0.99), p_R=rng.uniform(0.0, 0.5),
                          k=int(rng.choice([1, 3, 5])), prior=rng.uniform(0.05, 0.6),
                          shadow_height=rng.uniform(0.2, 1.0),
                          shadow_alpha_min=rng.uniform(0.3, 0.8),
                          shadow_alpha_max=rng.uniform(1.0, 1.3))
    bgs = [BackgroundModel(rng.uniform(20, 230, (height, width, 3)),
                           rng.uniform(2, 30, (height, width, 3))) for _ in cams]
    for bg in bgs:   # dark pixels: the shadow term's exact path (short brightness segment)
        bg.mean[rng.uniform(size=(height, width)) < 0.2] = YUV_OFFSET + rng.normal(0, 3, 3)
    images = [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in cams]
    images[seed % 4] = None   # one camera missing
    fusion = OccupancyFusion(cams, grid, params)
    for i, bg in enumerate(bgs):
        fusion.set_background(i, bg)
    got = fusion.fuse(images)
    want = reference_fuse(cams, grid, params, bgs, images)
    assert got.shape == grid.shape
    assert np.all((got >= 0) & (got <= 1))
    # Per-pixel table error <= 1e-5 (test below), float32 sums of <= 4 * 25 terms: the log-odds
    # agree to ~1e-4 and the posterior (slope <= 1/4) to 5e-5.
    np.testing.assert_allclose(got, want, atol=5e-5)
    assert np.ptp(want) > 0.5   # the case is not trivially constant
    assert 0 < shadow_layers(grid, params) < grid.shape[2]   # both terms are exercised

    sils = [None if im is None else rng.uniform(0, 1, (height, width)) for im in images]
    np.testing.assert_allclose(fusion.fuse_silhouettes(sils),
                               reference_fuse_silhouettes(cams, grid, params, sils), atol=5e-5)
    sils8 = [None if im is None else rng.integers(0, 256, (height, width), dtype=np.uint8)
             for im in images]
    np.testing.assert_allclose(fusion.fuse_silhouettes(sils8),
                               reference_fuse_silhouettes(cams, grid, params, sils8), atol=5e-5)


@pytest.mark.parametrize('with_distortion', [False, True])
def test_count_views_is_the_fusions_own_in_view_test_and_the_camera_models(with_distortion):
    """count_views (the cloud's ``cameras`` field) counts, per point, the cameras whose
    pixel_key is not -1 -- the test the fusion's tables use -- and, away from image borders,
    the cameras CameraModel.project puts the point in the image of."""
    from occ_fusion.project import RigArrays, count_views, project_points

    rng = np.random.default_rng(5)
    cams = _random_rig(rng, 5, 160, 120, with_distortion)
    rig = RigArrays(cams)
    # around the cameras' target, beyond the images' edges, and behind some cameras
    points = rng.uniform([-3.0, -3.0, -0.5], [3.0, 3.0, 3.0], size=(4000, 3))
    subset = [0, 2, 3]
    got = count_views(rig, subset, points.astype(np.float32))
    pts32 = points.astype(np.float32).astype(np.float64)
    expect = np.zeros(len(points), int)
    models = np.zeros(len(points), int)
    for i in subset:
        rows = np.empty(len(points), np.int64)
        cols = np.empty(len(points), np.int64)
        project_points(*rig.args(), i, pts32, rows, cols)
        expect += rows >= 0
        models += cams[i].in_image(cams[i].project(pts32)[0])
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, expect)
    assert 0 < np.mean(got == 3) < 1 and np.any(got == 0)     # a mixed set of points
    assert np.mean(got == models) > 0.999
    assert count_views(rig, [], points).tolist() == [0] * len(points)
    with pytest.raises(ValueError, match='outside 0..4'):
        count_views(rig, [5], points)
    with pytest.raises(ValueError, match=r'shape \(n, 3\)'):
        count_views(rig, [0], points[:, :2])


def test_log_ratio_table_matches_closed_form():
    f1, f0 = silhouette_formation(FusionParams())
    table = log_ratio_table(f1, f0)
    rng = np.random.default_rng(7)
    t = rng.uniform(-23.9, 23.9, 2000)
    steps = np.arange(table.size) / 64.0 - 24.0
    interp = np.interp(t, steps, table.astype(np.float64))
    closed = np.log((1 - f1) + f1 * np.exp(t)) - np.log((1 - f0) + f0 * np.exp(t))
    np.testing.assert_allclose(interp, closed, atol=1e-5)


def test_missing_camera_equals_rig_without_it():
    rng = np.random.default_rng(11)
    scene = make_toy_scene(rng, num_cameras=3, width=40, height=30)
    grid = GridSpec([-0.5, -0.5, 0.5], [0.5, 0.5, 1.5], 0.1)
    sils = [s.astype(np.float64) for s in scene.silhouettes()]
    full = OccupancyFusion(scene.cameras, grid)
    part = OccupancyFusion([scene.cameras[0], scene.cameras[2]], grid)
    np.testing.assert_allclose(full.fuse_silhouettes([sils[0], None, sils[2]]),
                               part.fuse_silhouettes([sils[0], sils[2]]), atol=1e-6)
    # bool, uint8 0/255 and float 0/1 silhouettes are the same evidence
    as_bool = [s > 0.5 for s in sils]
    as_u8 = [np.where(s > 0.5, 255, 0).astype(np.uint8) for s in sils]
    np.testing.assert_allclose(full.fuse_silhouettes(as_bool), full.fuse_silhouettes(sils),
                               atol=1e-6)
    np.testing.assert_allclose(full.fuse_silhouettes(as_u8), full.fuse_silhouettes(sils),
                               atol=1e-6)


def test_unseen_voxels_keep_the_prior():
    cams = _two_camera_rig()
    # far behind camera A and outside B's field of view
    grid = GridSpec([-0.1, -5.1, 0.9], [0.1, -4.9, 1.1], 0.2)
    fusion = OccupancyFusion(cams, grid, FusionParams(prior=0.2))
    assert np.all(fusion.lookup.seen_by() == 0)
    got = fusion.fuse_silhouettes([np.ones((5, 5)), np.ones((5, 5))])
    np.testing.assert_allclose(got, 0.2, rtol=1e-5)


def test_bad_inputs_raise_naming_the_camera():
    cams = _two_camera_rig()
    fusion = OccupancyFusion(cams, _one_voxel_grid())
    bg = BackgroundModel(np.full((5, 5, 3), 100.0), np.full((5, 5, 3), 5.0))
    fusion.set_background(0, bg)
    fusion.set_background(1, bg)
    good = np.zeros((5, 5, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match='camB'):
        fusion.fuse([good, np.zeros((6, 5, 3), dtype=np.uint8)])
    with pytest.raises(ValueError, match='camA'):
        fusion.fuse([np.zeros((5, 5), dtype=np.uint8), good])
    with pytest.raises(ValueError, match='camA.*uint8'):
        fusion.fuse([good.astype(np.float32), good])
    with pytest.raises(ValueError, match='expected 2 images'):
        fusion.fuse([good])
    with pytest.raises(ValueError, match='camB'):
        fusion.fuse_silhouettes([np.zeros((5, 5)), np.zeros((4, 5))])
    with pytest.raises(ValueError, match=r'\[0, 1\]'):
        fusion.fuse_silhouettes([np.full((5, 5), 1.5), None])
    with pytest.raises(ValueError, match='background model is 4x5'):
        fusion.set_background(1, BackgroundModel(np.zeros((5, 4, 3)), np.ones((5, 4, 3))))
    fresh = OccupancyFusion(cams, _one_voxel_grid())
    with pytest.raises(ValueError, match='no background model'):
        fresh.fuse([good, good])


@pytest.mark.parametrize('kwargs, word', [
    ({'P_D': 1.2}, 'P_D'), ({'P_FA': -0.1}, 'P_FA'), ({'p_S': 2}, 'p_S'), ({'k': 2}, 'k'),
    ({'k': 0}, 'k'), ({'prior': 0.0}, 'prior'), ({'prior': 1.0}, 'prior'),
    ({'p_S': 1.0, 'P_D': 1.0}, 'certain'),
    # p(F=1|G) = 0 is as certain as 1: f1 = P_D = 0, or f0 = P_FA = 0 with p_R = 0
    ({'p_S': 1.0, 'P_D': 0.0}, 'certain'), ({'p_S': 1.0, 'P_FA': 0.0, 'p_R': 0.0}, 'certain'),
])
def test_params_are_checked(kwargs, word):
    with pytest.raises(ValueError, match=word):
        FusionParams(**kwargs)


def test_toy_scene_fusion_and_visual_hulls():
    rng = np.random.default_rng(5)
    scene = make_toy_scene(rng, num_cameras=6, width=96, height=72,
                           spheres=(((0.0, 0.0, 1.0), 0.3), ((0.0, 0.25, 0.55), 0.15)))
    grid = GridSpec([-0.5, -0.5, 0.3], [0.5, 0.5, 1.4], 0.05)
    truth = scene.contains(grid.centers()).reshape(grid.shape)
    bgs = [BackgroundModel.from_frames(f) for f in scene.background_frames(rng, n=8)]
    fusion = OccupancyFusion(scene.cameras, grid, FusionParams(k=1))
    hull = VisualHull(scene.cameras, grid, lookup=fusion.lookup)
    for i, bg in enumerate(bgs):
        fusion.set_background(i, bg)
        hull.set_background(i, bg)
    images = scene.render(rng)
    prob = fusion.fuse(images)

    def iou(a):
        return np.count_nonzero(a & truth) / np.count_nonzero(a | truth)

    ideal = hull.carve(scene.silhouettes())
    # a voxel whose centre is inside a sphere projects inside every silhouette, up to the
    # rounding to the nearest pixel at the rim: (almost) never carved
    assert np.count_nonzero(ideal[truth]) >= 0.95 * np.count_nonzero(truth)
    assert iou(prob > 0.5) > 0.6
    assert iou(prob > 0.5) > 0.85 * iou(ideal)
    assert iou(hull.from_images(images)) > 0.5


def test_grid_convention_and_round_trip():
    grid = GridSpec([-1.0, 0.0, 0.5], [1.0, 0.5, 1.0], 0.25)
    assert grid.shape == (8, 2, 2)
    centers = grid.centers()
    # C order over (ix, iy, iz): flat index (ix * ny + iy) * nz + iz
    ix, iy, iz = 3, 1, 0
    np.testing.assert_allclose(centers[(ix * 2 + iy) * 2 + iz],
                               [-1.0 + 3.5 * 0.25, 0.0 + 1.5 * 0.25, 0.5 + 0.5 * 0.25])
    np.testing.assert_array_equal(grid.index_of(centers[[5]]), [np.unravel_index(5, grid.shape)])
    again = GridSpec.from_dict(grid.to_dict())
    assert again.shape == grid.shape and np.all(again.min_xyz == grid.min_xyz)
    with pytest.raises(ValueError, match='voxel_size'):
        GridSpec([0, 0, 0], [1, 1, 1], 0.0)
    with pytest.raises(ValueError, match='must exceed'):
        GridSpec([0, 0, 0], [1, -1, 1], 0.1)
    with pytest.raises(ValueError, match='missing'):
        GridSpec.from_dict({'min_xyz': [0, 0, 0]})


def test_background_model_learn_floor_save_load(tmp_path):
    rng = np.random.default_rng(2)
    frames = [rng.integers(100, 104, (6, 7, 3), dtype=np.uint8) for _ in range(5)]
    model = BackgroundModel.from_frames(frames, sigma_floor=(6.0, 3.0, 3.0))
    yuv = np.stack([rgb_to_yuv(f) for f in frames]).astype(np.float64)
    np.testing.assert_allclose(model.mean, yuv.mean(axis=0), atol=1e-3)
    # the spread of 4 grey levels is ~1.1 < every floor: sigma is the floor, channel by channel
    np.testing.assert_allclose(model.sigma[..., 0], 6.0)
    np.testing.assert_allclose(model.sigma[..., 1:], 3.0)
    path = tmp_path / 'bg.npz'
    model.save(path)
    loaded = BackgroundModel.load(path)
    np.testing.assert_array_equal(loaded.mean, model.mean)
    np.testing.assert_array_equal(loaded.sigma, model.sigma)
    np.testing.assert_array_equal(loaded.sigma_floor, [6.0, 3.0, 3.0])
    assert loaded.num_frames == 5
    assert not list(tmp_path.glob('*.part*'))
    np.savez(tmp_path / 'other.npz', x=np.zeros(3))
    with pytest.raises(ValueError, match='other.npz.*not a background model'):
        BackgroundModel.load(tmp_path / 'other.npz')
    with pytest.raises(ValueError, match='background frame 1'):
        BackgroundModel.from_frames([frames[0], frames[1][:5]])
    with pytest.raises(ValueError, match='sigma_floor'):
        BackgroundModel.from_frames(frames, sigma_floor=0.0)


# -- the shadow-tolerant background term (beyond the paper) ------------------------------------

def test_shadow_term_by_hand_against_quadrature():
    from scipy.integrate import quad
    mean = np.array([[[110.0, 120.0, 140.0]]])
    sigma = np.array([[[6.0, 3.0, 4.0]]])
    bg = BackgroundModel(mean, sigma)
    mu_c = mean[0, 0] - YUV_OFFSET
    for alpha_pixel, chroma in ((0.6, 0.0), (1.0, 2.0), (0.3, 0.0), (1.4, 1.0)):
        yuv = YUV_OFFSET + alpha_pixel * mu_c + np.array([0.0, chroma, -chroma])
        # the definition: eq. 8 around o + alpha (mu - o), alpha uniform on [0.5, 1.1]
        def density(alpha, yuv=yuv):
            z = (yuv - YUV_OFFSET - alpha * mu_c) / sigma[0, 0]
            return (math.exp(-0.5 * float(z @ z)) / np.prod(sigma[0, 0])
                    / (2 * math.pi) ** 1.5 / 0.6)
        value, _ = quad(density, 0.5, 1.1, epsabs=0.0, epsrel=1e-11, limit=200,
                        points=[min(max(alpha_pixel, 0.5), 1.1)])
        got = bg.log_density_shadow(yuv[None, None], 0.5, 1.1)[0, 0]
        # quad's relative 1e-11 is 1e-11 in the log; 1e-8 leaves room for its estimate
        assert got == pytest.approx(math.log(value), abs=1e-8)
    # a range of one value is eq. 8 (alpha = 1: the paper's term exactly)
    yuv = rgb_to_yuv(np.array([[[90, 200, 30]]], dtype=np.uint8))
    np.testing.assert_allclose(bg.log_density_shadow(yuv, 1.0, 1.0), bg.log_density(yuv),
                               rtol=1e-12)


@pytest.mark.parametrize('width', [1e-8, 0.5])
def test_shadow_term_of_a_black_background_pixel_against_quadrature(width):
    """A background pixel at the black point (the brightness segment shrinks to a point): below
    a width of 1e-6 sigma the closed form's Phi(b) - Phi(a) is replaced by its limit
    ``width * phi``; at 0.5 sigma the exact difference is used. Both against quadrature of the
    definition, tightly enough that moving the threshold or the limit's formula fails."""
    from scipy.integrate import quad

    sigma = np.array([[[1.0, 1.0, 1.0]]])
    eps = width / 0.6                              # |m| (alpha_max - alpha_min) = width
    # along Y, whose offset is 0: the model's float32 mean keeps eps to 1e-7 relative
    bg = BackgroundModel(YUV_OFFSET + np.array([eps, 0.0, 0.0])[None, None], sigma,
                         sigma_floor=(1e-9,) * 3)
    mu_c = bg.mean[0, 0].astype(np.float64) - YUV_OFFSET
    assert mu_c[0] == pytest.approx(eps, rel=1e-6)
    for yuv_c in (np.array([0.5, -0.3, 0.2]), np.array([2.0, 1.0, 0.0])):
        def density(alpha, yuv_c=yuv_c):
            z = yuv_c - alpha * mu_c
            return math.exp(-0.5 * float(z @ z)) / (2 * math.pi) ** 1.5 / 0.6
        value, _ = quad(density, 0.5, 1.1, epsabs=0.0, epsrel=1e-12, limit=200)
        got = bg.log_density_shadow((YUV_OFFSET + yuv_c)[None, None], 0.5, 1.1)[0, 0]
        assert got == pytest.approx(math.log(value), abs=1e-9)


def test_the_interpolation_tables_span_their_ranges_exactly():
    """log_ratio_table and log_normal_cdf_table: one sample per 1/64 from the low end to the high
    end inclusive (the kernels index them as lo + j / steps and clamp at the last entry)."""
    from scipy.special import log_ndtr

    from occ_fusion import fusion as f

    d = log_ratio_table(0.7, 0.2)
    assert d.shape == (int((f._T_HI - f._T_LO) * f._T_STEPS) + 1,) == (3073,)
    for j in (0, 1536, 3072):
        t = f._T_LO + j / f._T_STEPS
        expect = math.log(0.7 * math.exp(t) + 0.3) - math.log(0.2 * math.exp(t) + 0.8)
        assert d[j] == pytest.approx(expect, abs=1e-6)
    phi = log_normal_cdf_table()
    assert phi.shape == (int((f._PHI_HI - f._PHI_LO) * f._PHI_STEPS) + 1,) == (2433,)
    assert phi[0] == pytest.approx(log_ndtr(-30.0), rel=1e-6)
    assert phi[-1] == pytest.approx(log_ndtr(8.0), abs=1e-9)


def test_a_given_lookup_must_be_of_the_same_grid_and_rig():
    """OccupancyFusion(lookup=...) reuses a table only for the grid and rig it was made for."""
    from occ_fusion.lookup import VoxelLookup

    rng = np.random.default_rng(3)
    cams = _random_rig(rng, 3, 40, 30, with_distortion=False)
    grid = GridSpec([-0.2, -0.2, 0.8], [0.2, 0.2, 1.2], 0.1)
    lookup = VoxelLookup(cams, grid)
    assert OccupancyFusion(cams, grid, lookup=lookup).lookup is lookup
    other = GridSpec([-0.2, -0.2, 0.8], [0.2, 0.2, 1.2], 0.1)      # equal, but another grid
    with pytest.raises(ValueError, match='another grid or rig'):
        OccupancyFusion(cams, other, lookup=lookup)
    with pytest.raises(ValueError, match='another grid or rig'):
        OccupancyFusion(cams[:2], grid, lookup=lookup)


def test_a_background_file_without_its_floor_or_frame_count_loads_with_the_defaults(tmp_path):
    """Files saved before ``sigma_floor`` and ``num_frames`` were stored load with the default
    floor and 0 frames."""
    from occ_fusion.background import DEFAULT_SIGMA_FLOOR

    mean = np.full((2, 3, 3), 100.0, np.float32)
    sigma = np.full((2, 3, 3), 5.0, np.float32)
    np.savez(tmp_path / 'old.npz', mean=mean, sigma=sigma)
    bg = BackgroundModel.load(tmp_path / 'old.npz')
    assert tuple(bg.sigma_floor) == tuple(DEFAULT_SIGMA_FLOOR) and bg.num_frames == 0
    np.savez(tmp_path / 'new.npz', mean=mean, sigma=sigma, sigma_floor=np.array([1.0, 2.0, 3.0]),
             num_frames=7)
    bg = BackgroundModel.load(tmp_path / 'new.npz')
    assert tuple(bg.sigma_floor) == (1.0, 2.0, 3.0) and bg.num_frames == 7


@pytest.mark.parametrize('name', ['P_D', 'P_FA', 'p_S', 'p_R'])
def test_probabilities_at_their_bounds_are_accepted(name):
    """0 and 1 are probabilities: accepted (with the other defaults eq. 2 stays defined); just
    outside them, refused."""
    for value in (0.0, 1.0):
        assert getattr(FusionParams(**{name: value}), name) == value
    for value in (-1e-9, 1.0 + 1e-9):
        with pytest.raises(ValueError, match=f'{name} must be a probability'):
            FusionParams(**{name: value})


def test_log_normal_cdf_diff_in_both_tails():
    from scipy.special import ndtr
    a = np.array([-3.0, -0.5, 0.2, 10.0, -40.0])
    b = np.array([1.0, 0.5, 0.3, 11.0, -39.0])
    got = log_normal_cdf_diff(a, b)
    np.testing.assert_allclose(got[:3], np.log(ndtr(b[:3]) - ndtr(a[:3])), rtol=1e-12)
    # upper tail (a + b > 0): Phi(b) - Phi(a) = Phi(-a) - Phi(-b), both far from 1 (~1e-23)
    assert got[3] == pytest.approx(math.log(ndtr(-10.0) - ndtr(-11.0)), rel=1e-12)
    # lower tail below float64's range: log Phi(-x) = -x^2/2 - log(x sqrt(2 pi))
    # + log(1 - 1/x^2 + 3/x^4 - ...), the next term 15/x^6 ~ 4e-9; Phi(-40)/Phi(-39) ~ e^-39
    assert np.isfinite(got).all()
    assert got[4] == pytest.approx(-0.5 * 39.0 ** 2 - math.log(39.0 * math.sqrt(2 * math.pi))
                                   + math.log(1 - 1 / 39.0 ** 2 + 3 / 39.0 ** 4), abs=1e-7)


def test_log_phi_table_matches_scipy():
    from scipy.special import log_ndtr
    table = log_normal_cdf_table()
    rng = np.random.default_rng(8)
    x = rng.uniform(-29.9, 7.9, 5000)
    steps = np.arange(table.size) / 64.0 - 30.0
    # linear interpolation error h^2/8 max|(log Phi)''| = 3e-5 (h = 1/64, |''| <= 1)
    np.testing.assert_allclose(np.interp(x, steps, table.astype(np.float64)), log_ndtr(x),
                               atol=4e-5)


def _floor_scene():
    """Two cameras looking at one voxel just above the floor, background a grey-green floor."""
    K = intrinsics(10.0, 10.0, 2.0, 2.0)
    cams = [look_at((0.0, -2.0, 1.0), (0.0, 0.0, 0.01), K, 5, 5, name='camA'),
            look_at((2.0, 0.0, 1.0), (0.0, 0.0, 0.01), K, 5, 5, name='camB')]
    grid = GridSpec([-0.01, -0.01, 0.0], [0.01, 0.01, 0.02], 0.02)
    floor_rgb = np.array([140, 150, 120], dtype=np.float64)
    rng = np.random.default_rng(21)
    frames = [np.clip(floor_rgb + rng.normal(0, 2, (5, 5, 3)), 0, 255).astype(np.uint8)
              for _ in range(10)]
    bg = BackgroundModel.from_frames(frames, sigma_floor=(6.0, 3.0, 3.0))
    return cams, grid, floor_rgb, bg


def test_shadowed_background_pixel_stays_background():
    cams, grid, floor_rgb, bg = _floor_scene()
    shadow = np.full((5, 5, 3), np.round(0.6 * floor_rgb), dtype=np.uint8)   # a 40 % shadow
    paper = OccupancyFusion(cams, grid, FusionParams(shadow_height=0.0))
    ours = OccupancyFusion(cams, grid, FusionParams(shadow_height=0.1))
    assert paper.shadow_layers == 0 and ours.shadow_layers == 1
    for f in (paper, ours):
        f.set_background(0, bg)
        f.set_background(1, bg)
    # eq. 8: a shadow is far from the background colour, both cameras say "silhouette" and the
    # voxel rises well above its prior (0.2; two cameras at the weak detection evidence of the
    # defaults give 0.47, eight a phantom voxel)
    r0, _, c0, _ = paper.region_of_interest(0)
    assert paper.pixel_log_ratios(0, shadow)[2 - r0, 2 - c0] > 0
    p_paper = paper.fuse([shadow, shadow])[0, 0, 0]
    assert p_paper > 0.4
    # shadow-tolerant term: the darker floor is background, the voxel drops below its prior
    r0, _, c0, _ = ours.shadow_region_of_interest(0)
    assert ours.shadow_log_ratios(0, shadow)[2 - r0, 2 - c0] < 0
    p_ours = ours.fuse([shadow, shadow])[0, 0, 0]
    assert p_ours < FusionParams().prior
    # the same by the reference
    np.testing.assert_allclose(
        reference_fuse(cams, grid, ours.params, [bg, bg], [shadow, shadow])[0, 0, 0], p_ours,
        atol=5e-5)
    # and a person-coloured pixel (other chromaticity) is still a silhouette for both: the same
    # saturated posterior as the paper's term
    person = np.full((5, 5, 3), (200, 60, 60), dtype=np.uint8)
    assert ours.shadow_log_ratios(0, person)[2 - r0, 2 - c0] > 0.6
    np.testing.assert_allclose(ours.fuse([person, person]), paper.fuse([person, person]),
                               atol=1e-6)
    assert ours.fuse([person, person])[0, 0, 0] == pytest.approx(p_paper, abs=1e-6)


def test_shadow_term_moves_the_right_way():
    cams, grid, floor_rgb, bg = _floor_scene()
    fusion = OccupancyFusion(cams, grid, FusionParams(shadow_height=0.1, shadow_alpha_min=0.5,
                                                      shadow_alpha_max=1.1))
    fusion.set_background(0, bg)
    fusion.set_background(1, bg)
    r0, _, c0, _ = fusion.shadow_region_of_interest(0)

    def d_at(rgb):
        img = np.full((5, 5, 3), np.clip(np.round(rgb), 0, 255), dtype=np.uint8)
        return float(fusion.shadow_log_ratios(0, img)[2 - r0, 2 - c0])

    # inside the brightness range the evidence is about flat, outside it grows with the distance
    inside = [d_at(a * floor_rgb) for a in (0.55, 0.7, 0.85, 1.0)]
    assert max(inside) < 0 and np.ptp(inside) < 0.05
    darker = [d_at(a * floor_rgb) for a in (0.45, 0.35, 0.25)]
    assert inside[0] < darker[0] < darker[1] <= darker[2]
    # moving the chromaticity away from the background raises it monotonically
    chroma = [d_at(0.7 * floor_rgb + np.array([s, -s, 0.0])) for s in (0, 4, 8, 16, 32)]
    assert all(x < y + 1e-6 for x, y in zip(chroma, chroma[1:], strict=False))
    assert chroma[-1] > 0


@pytest.mark.parametrize('kwargs, word', [
    ({'shadow_height': -0.1}, 'shadow_height'), ({'shadow_alpha_min': 0.0}, 'shadow_alpha'),
    ({'shadow_alpha_min': 1.2, 'shadow_alpha_max': 1.1}, 'shadow_alpha'),
])
def test_shadow_params_are_checked(kwargs, word):
    with pytest.raises(ValueError, match=word):
        FusionParams(**kwargs)


def test_background_sigma_is_the_frames_spread_above_a_scalar_floor():
    # a noisy scene (spread ~20 levels) with a small scalar floor: sigma is the population std
    # of the YUV frames (numpy's, independently), the floor only where the scene is flat
    rng = np.random.default_rng(21)
    frames = [rng.integers(60, 130, (4, 5, 3), dtype=np.uint8) for _ in range(6)]
    frames[0][0, 0] = frames[1][0, 0] = frames[2][0, 0] = frames[3][0, 0] = 90
    frames[4][0, 0] = frames[5][0, 0] = 90
    model = BackgroundModel.from_frames(frames, sigma_floor=0.5)
    yuv = np.stack([rgb_to_yuv(f) for f in frames]).astype(np.float64)
    std = yuv.std(axis=0)
    np.testing.assert_allclose(model.sigma[1:], std[1:], rtol=1e-4)
    np.testing.assert_allclose(model.sigma[0, 0], 0.5)     # a flat pixel: the floor
    np.testing.assert_array_equal(model.sigma_floor, [0.5, 0.5, 0.5])
    one = BackgroundModel.from_frames(frames[:1], sigma_floor=2.0)
    np.testing.assert_allclose(one.sigma, 2.0)
    assert one.num_frames == 1
    with pytest.raises(ValueError, match='at least one frame'):
        BackgroundModel.from_frames([])


def test_background_model_rejects_bad_arrays_and_images():
    ok = np.ones((2, 2, 3))
    for mean, sigma, message in ((np.ones((2, 2)), np.ones((2, 2)), 'shape \\(H, W, 3\\)'),
                                 (ok, np.full((2, 2, 3), np.nan), 'NaN or infinity'),
                                 (ok, np.zeros((2, 2, 3)), 'positive everywhere'),
                                 (ok, np.ones((2, 3, 3)), 'differs from mean')):
        with pytest.raises(ValueError, match=message):
            BackgroundModel(mean, sigma)
    with pytest.raises(ValueError, match='background frame 1: expected an image of 5x4 '
                                         r'\(width x height\), got 5x3'):
        BackgroundModel.from_frames([np.zeros((4, 5, 3), np.uint8), np.zeros((3, 5, 3),
                                                                              np.uint8)])
    with pytest.raises(ValueError, match='sigma_floor'):
        BackgroundModel(ok, ok, sigma_floor=[1.0, 2.0])


def test_set_background_checks_the_camera_index_and_size():
    fusion = OccupancyFusion(_two_camera_rig(), _one_voxel_grid(), FusionParams())
    bg = BackgroundModel(np.full((5, 5, 3), 128.0), np.full((5, 5, 3), 10.0))
    for index in (-1, 2):
        with pytest.raises(ValueError, match=f'camera index {index} out of range 0..1'):
            fusion.set_background(index, bg)
    with pytest.raises(ValueError, match='background model is 4x5, the camera is 5x5'):
        fusion.set_background(1, BackgroundModel(np.ones((5, 4, 3)), np.ones((5, 4, 3))))


def test_shadow_layers_are_the_centres_strictly_below_the_height_and_none_at_0():
    """shadow_layers counts the voxel layers whose centre lies *below* shadow_height (a centre
    exactly at the height is not), and gives none for a height of 0 even when the grid reaches
    below the floor (the paper's model). Grid z centres -0.375, -0.125, ..., 0.875 (exact)."""
    grid = GridSpec([-0.5, -0.5, -0.5], [0.5, 0.5, 1.0], 0.25)
    np.testing.assert_array_equal(grid.axis_centers()[2],
                                  [-0.375, -0.125, 0.125, 0.375, 0.625, 0.875])
    for height, layers in ((0.0, 0), (0.1, 2), (0.375, 3), (0.376, 4), (5.0, 6)):
        assert shadow_layers(grid, FusionParams(shadow_height=height)) == layers, height


def test_no_shadow_layer_means_empty_shadow_regions():
    """With shadow_height = 0 no voxel reads the shadow-tolerant block: every camera's
    shadow_region_of_interest is the empty box (0, 0, 0, 0) that VoxelLookup gives for no
    voxel, and shadow_log_ratios is empty (no background needed for it)."""
    cams = _two_camera_rig()
    fusion = OccupancyFusion(cams, _one_voxel_grid(), FusionParams(shadow_height=0.0))
    assert fusion.shadow_layers == 0
    image = np.zeros((5, 5, 3), dtype=np.uint8)
    for i in range(2):
        assert fusion.shadow_region_of_interest(i) == (0, 0, 0, 0)
        assert fusion.shadow_region_of_interest(i) == fusion.lookup.regions_of_interest(0, 0)[i]
        assert fusion.shadow_log_ratios(i, image).size == 0
    # the voxel (at 1 m) has layers below a 2 m height: then the box is the normal one
    high = OccupancyFusion(cams, _one_voxel_grid(), FusionParams(shadow_height=2.0))
    assert high.shadow_layers == 1
    assert high.shadow_region_of_interest(0) == high.region_of_interest(0) != (0, 0, 0, 0)


def test_errors_name_an_unnamed_camera_by_its_index_alone():
    """Error messages name a camera "camera i (name)", or just "camera i" when it has no
    name (no empty parentheses)."""
    K = intrinsics(10.0, 10.0, 2.0, 2.0)
    unnamed = [look_at((0.0, -2.0, 1.0), (0.0, 0.0, 1.0), K, 5, 5),
               look_at((2.0, 0.0, 1.0), (0.0, 0.0, 1.0), K, 5, 5)]
    small = BackgroundModel(np.ones((5, 4, 3)), np.ones((5, 4, 3)))
    for cams, label in ((unnamed, 'camera 1'), (_two_camera_rig(), r'camera 1 \(camB\)')):
        fusion = OccupancyFusion(cams, _one_voxel_grid())
        with pytest.raises(ValueError, match=f'^{label}: background model is 4x5'):
            fusion.set_background(1, small)


def test_shadow_terms_take_the_exact_path_for_segments_shorter_than_the_wide_limit():
    """shadow_terms' last array marks the pixels whose whitened brightness segment
    |m| (alpha_max - alpha_min) is *shorter* than _SHADOW_WIDE (the exact path): a segment of
    exactly that length is not (|m| = 2 _SHADOW_WIDE, a range of 1/2, both exact in binary),
    a slightly shorter one and a black background pixel are."""
    from occ_fusion.fusion import _SHADOW_WIDE, shadow_terms

    sigma = 4.0
    y_at = 2.0 * _SHADOW_WIDE * sigma                # m = (y, 0, 0) / sigma, |m| = 2 WIDE
    mean = np.array([[[y_at, 128.0, 128.0], [y_at - 0.01, 128.0, 128.0],
                      [y_at + 0.01, 128.0, 128.0], [0.0, 128.0, 128.0]]])
    model = BackgroundModel(mean, np.full(mean.shape, sigma))
    params = FusionParams(shadow_alpha_min=0.5, shadow_alpha_max=1.0)
    m_hat, m_norm, inv_sigma, log_const, narrow = shadow_terms(model, params)
    assert float(m_norm[0, 0]) * (1.0 - 0.5) == _SHADOW_WIDE
    assert narrow.tolist() == [[False, True, False, True]]
    np.testing.assert_allclose(m_hat[0, :3], [[1.0, 0.0, 0.0]] * 3, atol=1e-7)
    np.testing.assert_allclose(inv_sigma, 1.0 / sigma)


def test_background_load_errors_name_the_file_once(tmp_path):
    """BackgroundModel.load puts the file's path in front of an error that does not name it
    (a file whose arrays the constructor refuses) and leaves an error that already names it
    as it is (the path once, not twice)."""
    import re

    bad = tmp_path / 'bad.npz'
    np.savez(bad, mean=np.zeros((2, 3)), sigma=np.ones((2, 3)))
    with pytest.raises(ValueError) as err:
        BackgroundModel.load(bad)
    assert re.match(re.escape(f'{bad}: background mean must have shape (H, W, 3)'),
                    str(err.value)), str(err.value)
    other = tmp_path / 'other.npz'
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match='not a background model') as err:
        BackgroundModel.load(other)
    assert str(err.value).count(str(other)) == 1, str(err.value)


def test_a_model_given_as_arrays_was_learned_from_no_frame(tmp_path):
    """num_frames counts the frames a model was learned from: 0 for one built from arrays
    without it (the documented default), also after a save and load; from_frames counts."""
    model = BackgroundModel(np.full((2, 2, 3), 100.0), np.full((2, 2, 3), 5.0))
    assert model.num_frames == 0
    model.save(tmp_path / 'bg.npz')
    assert BackgroundModel.load(tmp_path / 'bg.npz').num_frames == 0
    frames = [np.full((2, 2, 3), 100, np.uint8)] * 3
    assert BackgroundModel.from_frames(frames).num_frames == 3
