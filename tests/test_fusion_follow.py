"""The grid that follows the person (occ_fusion.follow): the capture volume, a box that follows
a moving object, a jump to an object the search finds, the same voxels as the full grid."""

import numpy as np
import pytest

from occ_fusion.background import BackgroundModel
from occ_fusion.follow import FollowingFusion, FollowParams, capture_volume
from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.toy_scene import ToyScene, make_toy_scene
from occ_msgs_py.camera import intrinsics, look_at

# six cameras that agree about a voxel are sure of it; fewer leave a soft, wide hull
PARAMS = FusionParams(P_D=0.9, P_FA=0.05, p_S=0.9, p_R=0.1, prior=0.1)


@pytest.fixture(scope='module')
def scene():
    rng = np.random.default_rng(2)
    return make_toy_scene(rng, num_cameras=6, width=160, height=120, radius=3.5,
                          height_of_cameras=2.0), rng


def _moved(scene, center, radius=0.25):
    return ToyScene(cameras=scene.cameras, spheres=[(np.asarray(center, float), radius)],
                    backgrounds=scene.backgrounds)


def _fusion(scene, rng, **follow):
    ff = FollowingFusion(scene.cameras, PARAMS,
                         FollowParams(voxel_size=0.05, box_size=(1.0, 1.0), height=2.0,
                                      min_voxels=20, search_period=1000, **follow))
    for i, frames in enumerate(scene.background_frames(rng, n=5)):
        ff.set_background(i, BackgroundModel.from_frames(frames))
    return ff


def _centres(grid, index):
    ijk = np.stack(np.unravel_index(index, grid.shape), axis=1)
    return grid.min_xyz + (ijk + 0.5) * grid.voxel_size


def test_capture_volume_is_what_every_camera_sees(scene):
    scene, _ = scene
    grid, mask = capture_volume(scene.cameras, 2.0, 0.2)
    assert grid.min_xyz[2] == 0.0 and grid.max_xyz[2] == pytest.approx(2.0)
    assert mask.shape == grid.shape and mask.any()
    # the centre of the ring is seen by all six; the cameras themselves are outside
    assert mask[grid.index_of([[0.0, 0.0, 1.0]])[0].tolist()[0],
                grid.index_of([[0.0, 0.0, 1.0]])[0].tolist()[1], 5]
    assert np.all(np.abs(grid.min_xyz[:2]) < 3.5) and np.all(np.abs(grid.max_xyz[:2]) < 3.5)
    with pytest.raises(ValueError, match='min_cameras'):
        capture_volume(scene.cameras, 2.0, 0.2, min_cameras=7)


def test_capture_volume_of_cameras_on_one_side_reaches_past_them():
    """Four cameras on an arc, all at y <= -3 m, looking at a person 1 m past the arc's
    centre line (y = +1), as in the Utrecht rig: the volume holds the person (the box of the
    camera centres ended at the last camera's y and cut the person in two) but not the cone
    the cameras share out to the horizon (no farther from where they look than the farthest
    camera stands)."""
    K = intrinsics(250.0, 250.0, 160.0, 120.0)
    target = np.array([0.0, 1.0, 1.0])
    cams = [look_at([4.0 * np.sin(a), 1.0 - 4.0 * np.cos(a), 2.0], target, K, 320, 240,
                    name=f'cam{i}') for i, a in enumerate(np.radians([-45, -15, 15, 45]))]
    assert max(c.center_in_world[1] for c in cams) < -1.8
    grid, mask = capture_volume(cams, 2.0, 0.1)
    for p in ([0.0, 1.0, 1.0], [0.0, 1.3, 0.5], [0.0, 0.7, 1.7]):    # the person, head to foot
        assert np.all(grid.index_of([p])[0] >= 0), p
        assert mask[tuple(grid.index_of([p])[0])], p
    # every camera stands 4 m from the target (in the floor plane): nothing farther than
    # that from it, but for the 0.4 m cells of the footprint search (two of them at most)
    assert 1.0 - 4.0 - 0.8 <= grid.min_xyz[1] and grid.max_xyz[1] <= 1.0 + 4.0 + 0.8
    assert -4.0 - 0.8 <= grid.min_xyz[0] and grid.max_xyz[0] <= 4.0 + 0.8


def test_capture_volume_of_parallel_cameras_reaches_the_person_in_front():
    """Three cameras side by side on a wall, looking the same way (their axes never meet): the
    volume is what they see together, and holds a person 3 m in front of the wall."""
    K = intrinsics(250.0, 250.0, 160.0, 120.0)
    cams = [look_at([x, 0.0, 2.0], [x, 5.0, 1.0], K, 320, 240, name=f'cam{i}')
            for i, x in enumerate((-0.5, 0.0, 0.5))]
    grid, mask = capture_volume(cams, 2.0, 0.1, extent=8.0)
    for p in ([0.0, 3.0, 1.0], [0.0, 3.0, 0.3], [0.2, 3.5, 1.6]):
        ijk = grid.index_of([p])[0]
        assert np.all(ijk >= 0) and mask[tuple(ijk)], p
    assert grid.max_xyz[1] <= 8.0 + 0.8


def test_the_box_follows_the_object_and_keeps_the_full_grids_voxels(scene):
    scene, rng = scene
    ff = _fusion(scene, rng)
    full = OccupancyFusion(scene.cameras, GridSpec([-1.5, -1.5, 0.0], [1.5, 1.5, 2.0], 0.05),
                           PARAMS)
    for i, frames in enumerate(scene.background_frames(rng, n=5)):
        full.set_background(i, BackgroundModel.from_frames(frames))
    for step in range(8):
        center = (0.1 * step, 0.05 * step, 1.0)
        moved = _moved(scene, center)
        images = moved.render(rng)
        ff.fuse(images)
        grid, index = ff.box_grid, ff.occupied()
        assert index.size > 20
        pts = _centres(grid, index)
        assert np.mean(moved.contains(pts)) > 0.5
        assert np.linalg.norm(pts.mean(axis=0) - center) < 0.15
        # the box holds the object and lies on the full grid's lattice: the same voxels
        want = full.fuse(images)
        want_pts = full.grid.centers()[want.reshape(-1) > 0.5]
        inside = np.all((want_pts >= grid.min_xyz) & (want_pts < grid.max_xyz), axis=1)
        got = {tuple(v) for v in np.floor(pts / 0.05).astype(int)}
        assert got == {tuple(v) for v in np.floor(want_pts[inside] / 0.05).astype(int)}
    # the object moved 0.7 m in x: the box came along
    assert ff.box_grid.min_xyz[0] > -0.5 + 0.2 and ff.jumps == 0
    # a box that moved after its frame still gives that frame's voxels
    assert ff.occupied(0.9).size <= ff.occupied().size


def test_an_object_that_appears_elsewhere_is_found_in_the_same_frame(scene):
    scene, rng = scene
    ff = _fusion(scene, rng)
    ff.fuse(_moved(scene, (0.0, 0.0, 1.0)).render(rng))
    far = (-0.9, 0.9, 0.8)
    ff.fuse(_moved(scene, far).render(rng))   # outside the 1 m box: the box is empty, search
    assert ff.searched and ff.jumps == 1
    pts = _centres(ff.box_grid, ff.occupied())
    assert pts.shape[0] > 20 and np.linalg.norm(pts.mean(axis=0) - far) < 0.15
    centres, p = ff.search_cells()
    assert np.all(p > 0.5) and np.min(np.linalg.norm(centres - far, axis=1)) < 0.25
