"""Static props (occ_fusion.props): the boxes, their geometry, what the fusion does with them."""

import math

import numpy as np
import pytest
import yaml

from occ_fusion.fusion import OccupancyFusion
from occ_fusion.grid import GridSpec
from occ_fusion.multires import CoarseFineFusion
from occ_fusion.props import Props
from occ_msgs_py.camera import intrinsics, look_at


def _props(boxes):
    return Props.from_dict({'props': [{'centre_m': list(c), 'size_m': list(s), 'yaw_rad': y}
                                      for c, s, y in boxes]})


def test_a_props_file_round_trips_and_bad_files_name_the_file_and_entry(tmp_path):
    p = _props([((0.1, -0.2, 0.3), (0.4, 0.5, 0.6), 0.7)])
    path = tmp_path / 'props.yaml'
    path.write_text(yaml.safe_dump(p.to_dict()))
    q = Props.load(path)
    np.testing.assert_allclose(q.centres, p.centres)
    np.testing.assert_allclose(q.sizes, p.sizes)
    np.testing.assert_allclose(q.yaws, p.yaws)
    assert q.names == ('prop0',)
    cases = [
        ('props: 3', 'a list under "props"'),
        ('props:\n- {centre_m: [0, 0], size_m: [1, 1, 1]}', r'props\[0\]: centre_m must be three'),
        ('props:\n- {centre_m: [0, 0, 0], size_m: [1, 0, 1]}', r'props\[0\]: size_m must be pos'),
        ('props:\n- {centre_m: [0, 0, 0], size_m: [1, 1, 1], yaw: 1}', 'unknown keys'),
        ('props:\n- {centre_m: [0, 0, 0], size_m: [1, 1, 1], yaw_rad: x}', 'yaw_rad must be'),
        ('props: [', 'not YAML'),
    ]
    for text, message in cases:
        path.write_text(text)
        with pytest.raises(ValueError, match=message) as info:
            Props.load(path)
        assert str(path) in str(info.value)
    with pytest.raises(ValueError, match='cannot be read'):
        Props.load(tmp_path / 'missing.yaml')


def test_inside_follows_the_yawed_box():
    p = _props([((1.0, 2.0, 0.5), (0.4, 0.2, 1.0), math.pi / 2)])   # x along world y
    inside = p.inside([[1.0, 2.0, 0.5], [1.0, 2.19, 0.5], [1.09, 2.0, 0.99], [1.15, 2.0, 0.5],
                       [1.0, 2.25, 0.5], [1.0, 2.0, 1.01]])
    assert inside.tolist() == [True, True, True, False, False, False]


def test_hidden_agrees_with_sampling_the_segment():
    rng = np.random.default_rng(3)
    p = _props([((0.0, 0.0, 0.5), (0.6, 0.3, 0.4), 0.4), ((0.5, 0.5, 0.2), (0.2, 0.2, 0.4), -1.0)])
    origin = np.array([2.5, -1.5, 2.0])
    points = rng.uniform([-1.0, -1.0, 0.0], [1.5, 1.5, 1.2], size=(3000, 3))
    t = np.linspace(0.0, 1.0, 801)[:-1]        # the point itself excluded
    samples = origin + t[None, :, None] * (points - origin)[:, None, :]
    brute = p.inside(samples.reshape(-1, 3)).reshape(len(points), -1).any(axis=1)
    got = p.hidden(origin, points)
    # sampling misses only segments that graze a box: allow a handful of disagreements
    assert np.count_nonzero(got != brute) <= 3
    assert 100 < np.count_nonzero(got) < 2900
    # axis-parallel segments (a zero direction component) in and out of a slab
    q = _props([((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.0)])
    o = np.array([0.0, 0.0, 3.0])
    assert q.hidden(o, [[0.0, 0.0, -1.0], [1.2, 0.0, -1.0], [0.0, 0.0, 1.0],
                        [0.0, 0.0, 0.2]]).tolist() == [True, False, False, True]


def test_a_camera_inside_a_prop_is_an_error_naming_it():
    p = _props([((0.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.0)])
    K = intrinsics(100.0, 100.0, 40.0, 30.0)
    cams = [look_at([3.0, 0.0, 1.0], [0, 0, 1], K, 80, 60, name='cam1'),
            look_at([0.1, 0.0, 1.2], [1, 0, 1], K, 80, 60, name='cam2')]
    p.check_cameras(cams[:1])
    with pytest.raises(ValueError, match='cam2 inside a prop'):
        p.check_cameras(cams)


# -- the fusion -------------------------------------------------------------------------------
PERSON = ((0.0, 0.0, 0.6), (0.3, 0.3, 0.8), 0.0)
PROP = ((0.45, 0.0, 0.6), (0.06, 0.7, 1.2), 0.0)      # a board between the person and +x
GRID = GridSpec((-0.6, -0.6, 0.0), (0.6, 0.6, 1.2), 0.02)


def _rig(n=6, size=(160, 120)):
    w, h = size
    K = intrinsics(150.0, 150.0, w / 2, h / 2)
    return [look_at([3.0 * math.cos(a), 3.0 * math.sin(a), 1.4], [0.0, 0.0, 0.6], K, w, h,
                    name=f'cam{i}')
            for i, a in enumerate(np.linspace(0, 2 * math.pi, n, endpoint=False))]


def _entry(origin, dirs, centre, size):
    """Distance along each unit ray to a box (axis-aligned), inf where it misses."""
    half = 0.5 * np.asarray(size)
    o = origin - np.asarray(centre)
    with np.errstate(divide='ignore', invalid='ignore'):
        t1 = (-half - o) / dirs
        t2 = (half - o) / dirs
    tn = np.nanmax(np.minimum(t1, t2), axis=1)
    tf = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tn <= tf) & (tf > 0), tn, np.inf)


def _silhouettes(cameras, prop_is_foreground):
    """Per camera: the person where nothing nearer hides them (the board is background), or
    person and board (the board is foreground)."""
    out = []
    for cam in cameras:
        v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
        pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
        d = pix @ np.linalg.inv(cam.K).T @ cam.world2cam_R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        tp = _entry(cam.center_in_world, d, *PERSON[:2])
        tq = _entry(cam.center_in_world, d, *PROP[:2])
        s = np.isfinite(tq) | np.isfinite(tp) if prop_is_foreground else np.isfinite(tp) & (tp < tq)
        out.append((s.reshape(cam.height, cam.width) * 255).astype(np.uint8))
    return out


def _fractions(prob):
    centres = GRID.centers()
    person = _props([PERSON]).inside(centres)
    occ = prob.reshape(-1) > 0.5
    return np.count_nonzero(occ & person) / np.count_nonzero(person), occ


def test_a_prop_in_the_background_hides_the_person_behind_it_only_with_the_props_known():
    cams = _rig()
    sil = _silhouettes(cams, prop_is_foreground=False)
    plain, _ = _fractions(OccupancyFusion(cams, GRID).fuse_silhouettes(sil))
    props = _props([PROP])
    full = OccupancyFusion(cams, GRID, props=props).fuse_silhouettes(sil)
    known, occ = _fractions(full)
    # without the props the cameras behind the board carve the person away
    assert plain < 0.5
    assert known > 0.97
    # and what is occupied is the person's box, give or take the hull of 6 cameras
    near = _props([(PERSON[0], tuple(s + 0.16 for s in PERSON[1]), 0.0)]).inside(GRID.centers())
    assert np.count_nonzero(occ & ~near) < 0.02 * np.count_nonzero(occ)
    # coarse to fine: the same voxels (cell centres decide the coarse pass, so allow a few)
    cf = CoarseFineFusion(cams, GRID, props=props)
    fine = cf.fuse_silhouettes(sil).reshape(-1) > 0.5
    assert np.count_nonzero(fine != occ) <= 0.005 * np.count_nonzero(occ)


def test_voxels_inside_a_foreground_prop_are_zero():
    cams = _rig()
    sil = _silhouettes(cams, prop_is_foreground=True)
    inside = _props([PROP]).inside(GRID.centers())
    plain = OccupancyFusion(cams, GRID).fuse_silhouettes(sil).reshape(-1)
    assert np.mean(plain[inside] > 0.5) > 0.9          # the board is in the hull
    props = _props([PROP])
    for fusion in (OccupancyFusion(cams, GRID, props=props), CoarseFineFusion(cams, GRID,
                                                                             props=props)):
        prob = fusion.fuse_silhouettes(sil).reshape(-1)
        assert np.all(prob[inside] == 0.0)
        person, _ = _fractions(prob)
        assert person > 0.97


# -- prop-background: the props learned into the background ----------------------------------
def test_pixel_rays_go_back_through_their_pixels_with_distortion():
    from occ_tools.prop_background import pixel_rays
    K = intrinsics(300.0, 300.0, 79.5, 59.5)
    cam = look_at([2.0, -1.0, 1.5], [0.0, 0.0, 0.8], K, 160, 120, name='c')
    import dataclasses
    cam = dataclasses.replace(cam, dist=np.array([-0.2, 0.05, 0.001, -0.001, 0.0]))
    rays = pixel_rays(cam)
    pts = cam.center_in_world + 3.0 * rays.reshape(-1, 3)
    px, _ = cam.project(pts)
    v, u = np.mgrid[0:120, 0:160]
    np.testing.assert_allclose(px, np.stack([u.ravel(), v.ravel()], axis=1), atol=0.05)


def _seated_scene():
    """One camera, a box prop (brown) and keypoints of a figure that covers its left half."""
    from occ_msgs_py.topics import KEYPOINT_NAMES
    K = intrinsics(200.0, 200.0, 79.5, 59.5)
    cam = look_at([3.0, 0.0, 1.0], [0.0, 0.0, 0.5], K, 160, 120, name='c')
    props = _props([((0.0, 0.0, 0.5), (0.3, 0.8, 1.0), 0.0)])
    kp = np.zeros((len(KEYPOINT_NAMES), 3))
    kp[:, 1] = -0.3          # every keypoint on a vertical line at y = -0.3, in front
    kp[:, 0] = 0.4
    kp[:, 2] = np.linspace(0.1, 0.9, len(KEYPOINT_NAMES))
    return cam, props, kp


def test_the_learner_takes_the_props_pixels_the_body_leaves_free():
    from occ_tools.prop_background import PropLearner, body_pixels
    cam, props, kp = _seated_scene()
    learner = PropLearner(cam, props, margin=0.0)
    assert 0.1 < learner.mask.mean() < 0.6
    room, chair, person = (40, 120, 60), (140, 90, 50), (200, 180, 170)
    body = body_pixels(cam, kp, 0.0)
    assert body.any() and not body.all()
    assert body_pixels(cam, np.full_like(kp, np.nan)).all()   # no pose: nothing is free
    rng = np.random.default_rng(0)
    for k in range(9):
        img = np.empty((cam.height, cam.width, 3), np.uint8)
        img[:] = room
        img[learner.mask] = chair
        img[body] = person
        if k < 3:      # the pose misses the person for a third of the frames: the median holds
            wrong = np.roll(body, 7, axis=1) & learner.mask
            img[wrong] = person
        img = np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)
        learner.add(img, kp)
    rows, cols, rgb = learner.learned(3)
    covered = body[rows, cols]
    assert not covered.any()                                  # never a pixel of the body
    assert rows.size == np.count_nonzero(learner.mask & ~body)
    assert np.abs(rgb.astype(int) - chair).max() <= 3
    plates = [np.full((cam.height, cam.width, 3), room, np.uint8)] * 4
    model = learner.model(plates)
    from occ_fusion.background import BackgroundModel
    as_chair = BackgroundModel.from_frames([np.full_like(plates[0], chair)]).mean
    as_room = BackgroundModel.from_frames(plates).mean
    np.testing.assert_allclose(model.mean[rows, cols], as_chair[rows, cols], atol=4.0)
    hidden = learner.mask & body                              # the chair behind the person
    np.testing.assert_allclose(model.mean[hidden], as_room[hidden], atol=1e-3)
    assert learner.learned(10)[0].size == 0                   # 9 frames: none free 10 times
    with pytest.raises(ValueError, match='image 80x60'):
        learner.add(np.zeros((60, 80, 3), np.uint8), kp)


def test_the_shipped_props_files_load():
    from pathlib import Path
    files = sorted((Path(__file__).resolve().parents[1] / 'config' / 'props').glob('*.yaml'))
    assert files
    for path in files:
        p = Props.load(path)
        assert len(p) >= 1 and np.all(p.centres[:, 2] - p.sizes[:, 2] / 2 >= -1e-9), path
