"""The coarse-to-fine grid (occ_fusion.multires) against the full grid and the reference
Algorithm 1, and the projection kernel against CameraModel.project."""

import numpy as np
import pytest

from occ_fusion.background import BackgroundModel
from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.lookup import project_to_pixel
from occ_fusion.multires import CoarseFineFusion, camera_order
from occ_fusion.project import LOW_BIT, RigArrays, pitch_shift, project_lattice
from occ_fusion.reference import reference_fuse
from occ_fusion.toy_scene import make_toy_scene
from occ_msgs_py.camera import CameraModel, intrinsics, look_at


def _rig(rng, n, width, height, distortion=False):
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + rng.normal(0, 0.1)
        center = (2.5 * np.cos(a), 2.5 * np.sin(a), rng.uniform(0.5, 2.0))
        K = intrinsics(rng.uniform(0.8, 1.5) * width, rng.uniform(0.8, 1.5) * width,
                       width / 2, height / 2)
        cam = look_at(center, rng.normal(0, 0.2, 3) + (0, 0, 1.0), K, width, height, f'c{i}')
        if distortion:
            cam = CameraModel(cam.K, cam.world2cam_R, cam.world2cam_t, width, height,
                              dist=rng.normal(0, 0.05, 5), name=cam.name)
        cams.append(cam)
    return cams


@pytest.mark.parametrize('distortion', [False, True])
def test_projection_kernel_equals_camera_model_project(distortion):
    rng = np.random.default_rng(3)
    cams = _rig(rng, 3, 64, 48, distortion)
    grid = GridSpec([-1.3, -1.2, -0.1], [1.1, 1.3, 2.2], 0.05)   # beyond what the cameras see
    rig = RigArrays(cams)
    keys = np.empty((3, grid.num_voxels, 1), dtype=np.int32)
    project_lattice(*rig.args(), grid.min_xyz, grid.voxel_size,
                    np.arange(grid.num_voxels, dtype=np.int64), np.array(grid.shape), 1, 4, keys)
    low = (np.arange(grid.num_voxels) % grid.shape[2]) < 4
    for i, cam in enumerate(cams):
        pixels, _ = cam.project(grid.centers())
        seen = cam.in_image(pixels)
        u, v = np.where(seen[:, None], pixels, 0.0).T
        cols, rows = np.floor(u + 0.5).astype(np.int64), np.floor(v + 0.5).astype(np.int64)
        want = np.where(seen, (rows << pitch_shift(cam.width)) | cols, -1)
        want = np.where((want >= 0) & low, want | LOW_BIT, want)
        # numpy's batched product may round a centre that lies on a pixel border the other way
        tie = np.any(np.abs(np.abs((pixels + 0.5) % 1.0 - 0.5) - 0.5) < 1e-9, axis=1)
        np.testing.assert_array_equal(keys[i, ~tie, 0], want[~tie])
        assert 0 < np.count_nonzero(want >= 0) < want.size
        rows_pp, cols_pp = project_to_pixel(cam, grid.centers())   # the same kernel
        key = keys[i, :, 0]
        np.testing.assert_array_equal(
            np.where(rows_pp >= 0, (rows_pp << pitch_shift(cam.width)) | cols_pp, -1),
            np.where(key < 0, -1, key & (LOW_BIT - 1)))


def _random_case(rng, shadow_height, k):
    """Random rig, sensor model and backgrounds; images equal to the background but for a
    random-coloured rectangle per camera (so that most cells are empty) and noise."""
    width, height = 47, 35
    cams = _rig(rng, 4, width, height, distortion=True)
    params = FusionParams(P_D=rng.uniform(0.8, 0.99), P_FA=rng.uniform(0.01, 0.4),
                          p_S=rng.uniform(0.5, 0.99), p_R=rng.uniform(0.0, 0.3), k=k,
                          prior=rng.uniform(0.05, 0.4), shadow_height=shadow_height)
    bgs, images = [], []
    for _ in cams:
        base = rng.uniform(30, 220, (height, width, 3))
        base[rng.uniform(size=(height, width)) < 0.15] = rng.uniform(0, 12, 3)  # dark: exact path
        frames = [np.clip(base + rng.normal(0, 3, base.shape), 0, 255).astype(np.uint8)
                  for _ in range(5)]
        bgs.append(BackgroundModel.from_frames(frames))
        image = np.clip(base + rng.normal(0, 3, base.shape), 0, 255).astype(np.uint8)
        r, c = rng.integers(5, height - 15), rng.integers(5, width - 15)
        image[r:r + 12, c:c + 9] = rng.integers(0, 256, (12, 9, 3))
        images.append(image)
    return cams, params, bgs, images


@pytest.mark.parametrize('seed,k,shadow_height', [(0, 1, 0.6), (1, 3, 0.6), (2, 1, 0.0)])
def test_evaluated_voxels_equal_the_full_grid_and_the_reference(seed, k, shadow_height):
    rng = np.random.default_rng(seed)
    cams, params, bgs, images = _random_case(rng, shadow_height, k)
    images[seed % 4] = None   # a missing camera
    grid = GridSpec([-1.0, -1.0, 0.0], [1.0, 1.0, 1.9375], 0.0625)   # odd nz: a partial cell
    full = OccupancyFusion(cams, grid, params)
    cf = CoarseFineFusion(cams, grid, params, refine_threshold=0.5)
    for i, bg in enumerate(bgs):
        full.set_background(i, bg)
        cf.set_background(i, bg)
    want = full.fuse(images)
    got = cf.fuse(images)
    assert got.shape == grid.shape
    evaluated = got > 0
    assert evaluated.any() and not evaluated.all()
    np.testing.assert_allclose(got[evaluated], want[evaluated], atol=1e-5)
    ref = reference_fuse(cams, grid, params, bgs, images)
    np.testing.assert_allclose(got[evaluated], ref[evaluated], atol=5e-5)
    # the same on the second frame: cells refined before keep their tables, the others are 0
    images2 = [None if im is None else np.roll(im, 3, axis=1) for im in images]
    want2 = full.fuse(images2)
    got2 = cf.fuse(images2)
    np.testing.assert_allclose(got2[got2 > 0], want2[got2 > 0], atol=1e-5)
    assert np.all(got2[~(got2 > 0)] == 0.0)


def test_silhouettes_and_the_toy_scene_match_the_full_grid_above_the_threshold():
    rng = np.random.default_rng(5)
    scene = make_toy_scene(rng, num_cameras=4, width=120, height=90)
    grid = GridSpec([-0.8, -0.8, 0.0], [0.8, 0.8, 2.0], 0.04)
    full = OccupancyFusion(scene.cameras, grid)
    cf = CoarseFineFusion(scene.cameras, grid)
    sils = scene.silhouettes()
    want = full.fuse_silhouettes(sils)
    got = cf.fuse_silhouettes(sils).copy()
    assert np.count_nonzero(want > 0.5) > 100
    np.testing.assert_array_equal(got > 0.5, want > 0.5)
    idx = cf.occupied(0.5)
    np.testing.assert_array_equal(idx, np.flatnonzero(want.reshape(-1) > 0.5))
    # fine tables forgotten when more cells were refined than the box holds: the same result
    cf._slot_limit = lambda: 10
    again = cf.fuse_silhouettes(sils)
    assert cf.table_resets == 1
    np.testing.assert_array_equal(again, got)
    del cf._slot_limit
    # a box of the lattice: the same voxels, fewer of them
    cf.set_box([5, 5, 0], [15, 15, 25])
    part = cf.fuse_silhouettes(sils)
    assert part.shape == (20, 20, 50) and cf.box_grid.shape == (20, 20, 50)
    np.testing.assert_array_equal(part > 0.5, want[10:30, 10:30, :] > 0.5)


def test_camera_order_puts_the_most_different_views_first():
    rng = np.random.default_rng(0)
    cams = _rig(rng, 8, 32, 24)
    order = camera_order(cams)
    assert sorted(order) == list(range(8)) and order[0] == 0
    axes = np.array([c.world2cam_R[2] for c in cams])
    # the second camera looks across the first (a ring: about 90 degrees, not the opposite one)
    assert abs(axes[order[1]] @ axes[0]) < 0.5
