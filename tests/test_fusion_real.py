"""The occupancy grid on real data (skipped when ../shared/data is absent)."""

import numpy as np
import pytest
import scipy.ndimage as ndi

from occ_fusion.background import BackgroundModel
from occ_fusion.fusion import FusionParams, OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.visual_hull import VisualHull


def _largest_component_fraction(occupied: np.ndarray) -> float:
    labels, n = ndi.label(occupied)
    if n == 0:
        return 0.0
    return float(np.bincount(labels.ravel())[1:].max() / occupied.sum())


def test_grimage_dancer_is_a_plausible_person(grimage_dir):
    from occ_tools.figures.fusion import load_dancer

    cameras, _, silhouettes = load_dancer(grimage_dir)
    assert len(cameras) == 8
    grid = GridSpec((-0.7, -2.3, 0.0), (1.3, -0.3, 2.0), 0.03)
    fusion = OccupancyFusion(cameras, grid)
    prob = fusion.fuse_silhouettes(silhouettes)
    assert prob.dtype == np.float32 and np.all((prob >= 0) & (prob <= 1))
    occupied = prob > 0.5
    volume = occupied.sum() * grid.voxel_volume
    # a dancer in a dress, seen by 8 cameras: a body is ~0.07 m^3, the hull adds the dress and
    # what no camera carves
    assert 0.04 < volume < 0.2, volume
    pts = grid.centers().reshape(grid.shape + (3,))[occupied]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    assert lo[2] < 0.1                      # stands on the floor
    assert 1.4 < hi[2] - lo[2] < 2.0        # a person's height (m)
    assert np.all(hi[:2] - lo[:2] < 1.6)    # arms spread at most
    # one body, not phantoms (the stray pole seen by two views is carved by the others)
    assert _largest_component_fraction(occupied) > 0.95
    # the model agrees with carving on the same silhouettes: with binary silhouettes and the
    # default parameters (a miss outweighs all detections) it is a soft visual hull
    hull = VisualHull(cameras, grid, lookup=fusion.lookup).carve(silhouettes)
    agree = np.count_nonzero(hull == occupied) / occupied.size
    assert agree > 0.999


def _video_frames(path, count, step=1, start=0):
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames, k = [], 0
    try:
        while len(frames) < count:
            ok, bgr = cap.read()
            if not ok:
                break
            if k >= start and (k - start) % step == 0:
                frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            k += 1
    finally:
        cap.release()
    if len(frames) < count:
        pytest.fail(f'{path}: could read only {len(frames)} of {count} frames')
    return frames


# shadow_height 0: the paper's eq. 8; the default (0.14 m) in this z-down rig puts every layer
# below it, so the shadow-tolerant term is used everywhere: both must find the person and chair.
@pytest.mark.parametrize('shadow_height', [0.0, FusionParams().shadow_height])
def test_uu_seated_person_and_chair_and_little_else(uu_dir, shadow_height):
    from occ_msgs_py.camera import read_opencv_xml

    names = ['cam1', 'cam2', 'cam3', 'cam4']
    cameras = [read_opencv_xml(uu_dir / n / 'config.xml', 644, 486, name=n) for n in names]
    assert all(c.has_distortion for c in cameras)   # CameraModel.project applies it
    # world +Z points down in this rig: the floor is z = 0, the room is z < 0
    grid = GridSpec((-1.5, -1.5, -2.0), (1.5, 1.5, 0.1), 0.05)
    fusion = OccupancyFusion(cameras, grid, FusionParams(shadow_height=shadow_height))
    assert fusion.shadow_layers == (0 if shadow_height == 0.0 else grid.shape[2])
    for i, n in enumerate(names):
        fusion.set_background(i, BackgroundModel.from_frames(
            _video_frames(uu_dir / n / 'background.avi', 20, step=6)))
    centers = grid.centers().reshape(grid.shape + (3,))
    # the chair region: the person sits near the world origin, legs forward along +y
    chair = ((centers[..., 0] > -0.4) & (centers[..., 0] < 1.1)
             & (centers[..., 1] > -0.9) & (centers[..., 1] < 1.0))
    for start in (60, 300):
        images = [_video_frames(uu_dir / n / 'video.avi', 1, start=start)[0] for n in names]
        occupied = fusion.fuse(images) > 0.5
        inside = np.count_nonzero(occupied & chair) * grid.voxel_volume
        outside = np.count_nonzero(occupied & ~chair) * grid.voxel_volume
        # a seated person and a chair, seen by four cameras (the hull is fat): 0.15-1 m^3
        assert 0.15 < inside < 1.0, inside
        assert outside < 0.02, outside
        pts = centers[occupied & chair]
        assert pts[:, 2].max() > -0.2          # reaches the floor (chair legs, feet)
        assert -2.0 < pts[:, 2].min() < -1.2   # a seated head (horse mask) 1.2-2 m up
        assert _largest_component_fraction(occupied) > 0.9
