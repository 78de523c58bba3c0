"""The arm check's silhouette term (blob_tracker.silhouette): the hull's silhouettes, the arm
gains, and the arm check and the tracker with it."""

import numpy as np
import pytest

from _tracker_scenes import VOXEL_M, voxelise, walk_body
from blob_tracker.arms import ARM_HYPOTHESES, ARM_JOINTS, best_arms
from blob_tracker.silhouette import (
    RENDER_FOCAL_PX,
    SilhouetteTerm,
    Views,
    arm_gains,
    body_segments,
    hull_masks,
)
from blob_tracker.startup import automatic_start
from blob_tracker.tracker import Tracker, TrackerParams
from blob_tracker.warm import toy_cameras
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import load_model

PARAMS = TrackerParams(voxel_size_m=VOXEL_M, init_raised_arms=False)


def test_views_render_every_rig_at_one_angular_resolution():
    views = Views.from_cameras(toy_cameras(2) + toy_cameras(1, focal_px=100.0))
    # scaled to RENDER_FOCAL_PX, never above a camera's own resolution
    np.testing.assert_allclose(views.focal, [RENDER_FOCAL_PX, RENDER_FOCAL_PX, 100.0])
    s = RENDER_FOCAL_PX / 485.0
    assert views.shapes[0].tolist() == [round(582 * s), round(780 * s)]
    assert views.shapes[2].tolist() == [582, 780]
    assert views.names == ('cam0', 'cam1', 'cam0') and views.count == 3
    with pytest.raises(ValueError, match='no cameras'):
        Views.from_cameras([])


def test_hull_masks_draw_each_cell_as_its_projected_square():
    cam = toy_cameras(1)[0]
    views = Views.from_cameras([cam])
    centre = np.array([0.0, 0.0, 1.0])
    behind = 2 * cam.center_in_world - centre          # behind the camera: not drawn
    masks = hull_masks(views, np.stack([centre, behind]), 0.02)
    assert masks.shape == (1, *views.shapes[0])
    v, u = np.nonzero(masks[0])
    # the target projects to the principal point, scaled: a 3 x 3 block around it
    s = RENDER_FOCAL_PX / 485.0
    assert sorted(set(u)) == [round(390 * s) + d for d in (-1, 0, 1)]
    assert sorted(set(v)) == [round(291 * s) + d for d in (-1, 0, 1)]
    assert hull_masks(views, np.zeros((0, 3)), 0.02).sum() == 0
    # a cell of 0.4 m: its half-edge projected, 0.2 * RENDER_FOCAL_PX / depth, either side
    r = round(0.2 * RENDER_FOCAL_PX / np.linalg.norm(cam.center_in_world - centre))
    assert r == 6 and hull_masks(views, centre[None], 0.4).sum() == (2 * r + 1) ** 2


def test_arm_gains_count_free_silhouette_pixels_less_those_outside_once_each():
    views = Views.from_cameras(toy_cameras(4))
    # the silhouette: a vertical rod (the trunk) and a horizontal one (an arm) at its side
    z = np.arange(0.6, 1.6, 0.01)
    trunk = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    x = np.arange(0.0, 0.6, 0.01)
    arm = np.stack([x, np.zeros_like(x), np.full_like(x, 1.4)], axis=1)
    masks = hull_masks(views, np.concatenate([trunk, arm]), 0.01)
    rest = np.array([[0.0, 0.0, 0.6, 0.0, 0.0, 1.6, 0.05]])
    on_arm = np.array([[0.05, 0.0, 1.4, 0.55, 0.0, 1.4, 0.02]])
    in_trunk = np.array([[0.0, 0.0, 0.8, 0.0, 0.0, 1.3, 0.02]])
    in_air = np.array([[0.0, 0.0, 2.2, 0.0, 0.0, 2.7, 0.02]])
    gains = arm_gains(views, masks, rest, np.stack([on_arm, in_trunk, in_air]))
    assert gains[0] > 20                  # the arm's pixels, free of the trunk
    assert gains[1] == 0                  # covered by the rest of the body already
    assert gains[2] < -20                 # nothing there
    # a capsule drawn twice counts its pixels once
    twice = arm_gains(views, masks, rest, np.stack([np.concatenate([on_arm, on_arm])]))
    assert twice[0] == gains[0]


def _scene():
    body = walk_body()
    pts = voxelise(body, 0)
    start = automatic_start(PARAMS, load_model(), pts, np.ones(len(pts)))
    return body, pts, start.model, start.layout, start.fit.pose


def test_body_segments_are_the_bones_with_a_length_and_their_radius_hints():
    _, _, model, _, pose = _scene()
    fk = forward_kinematics(model, pose)
    rows = list(range(1, model.num_joints + 1))
    segs = body_segments(model, fk.joint_positions, fk.pivot_positions, rows, 2.0)
    bones = [r for r in rows if model.lengths[r - 1] > 0]
    assert segs.shape == (len(bones), 7)
    np.testing.assert_allclose(np.linalg.norm(segs[:, 3:6] - segs[:, :3], axis=1),
                               model.lengths[np.array(bones) - 1], atol=1e-9)
    np.testing.assert_allclose(segs[:, 6], 2.0 * model.radii[np.array(bones) - 1])


def test_the_silhouettes_raise_an_arm_the_voxels_given_to_the_check_lack():
    """The cameras see an arm raised to the side; the voxels the check scores on have lost it
    (cut out), so on them alone the arm stays down. With the silhouettes it is raised."""
    body, pts, model, layout, pose = _scene()
    left = [model.joint_index(f'l_{j}') for j in ARM_JOINTS]
    raised_h = ARM_HYPOTHESES[5]                     # raised to the side
    angles = np.array(pose.angles)
    angles[left] = raised_h
    raised = pose.replace(angles=model.clamp(angles))
    fk = forward_kinematics(model, raised)
    e = model.joint_index('l_elbow_flexion') + 1
    shoulder, elbow, wrist = (fk.pivot_positions[e - 1], fk.pivot_positions[e],
                              fk.joint_positions[e])
    # the seen body: the voxels without the hanging left arm, with the raised one
    hang = forward_kinematics(model, pose)
    near_hanging = np.zeros(len(pts), bool)
    for a, b in ((hang.pivot_positions[e - 1], hang.pivot_positions[e]),
                 (hang.pivot_positions[e], hang.joint_positions[e])):
        d = pts - a
        t = np.clip(d @ (b - a) / np.sum((b - a) ** 2), 0.0, 1.0)
        near_hanging |= np.linalg.norm(d - t[:, None] * (b - a), axis=1) < 0.07
    seen = [pts[~near_hanging]]
    for a, b in ((shoulder, elbow), (elbow, wrist)):
        seen.append(a + np.linspace(0, 1, 40)[:, None] * (b - a))
    seen = np.concatenate(seen)
    term = SilhouetteTerm.for_frame(Views.from_cameras(toy_cameras(8)), seen, VOXEL_M, 3.0)
    scored = pts[~near_hanging]        # the check's voxels: no arm at all
    without = best_arms(model, layout, scored, np.ones(len(scored)), pose, PARAMS.gate)
    assert tuple(without.angles[left]) != tuple(raised.angles[left])
    with_it = best_arms(model, layout, scored, np.ones(len(scored)), pose, PARAMS.gate,
                        silhouette=term)
    np.testing.assert_allclose(with_it.angles[left], raised.angles[left])
    # weight 0 is the check without it
    off = SilhouetteTerm(term.views, term.masks, 0.0)
    assert tuple(best_arms(model, layout, scored, np.ones(len(scored)), pose, PARAMS.gate,
                           silhouette=off).angles) == tuple(without.angles)


def test_tracker_takes_the_cameras_and_tracks_with_them():
    body = walk_body()
    tracker = Tracker(PARAMS)
    assert tracker.views is None
    tracker.set_cameras(toy_cameras(8))
    assert tracker.views.count == 8
    results = []
    for f in range(3):
        pts = voxelise(body, f)
        results.append(tracker.update(pts, np.ones(len(pts)), f * 40_000_000))
    assert [r.state for r in results] == ['tracking'] * 3
    assert results[-1].timings_ms['arms'] > 0.0
    tracker.set_cameras(None)
    assert tracker.views is None
    # a camera that cannot be rendered is named
    flat = type('Cam', (), {'K': np.zeros((3, 3)), 'width': 10, 'height': 10, 'name': 'cam9',
                            'projection_matrix': np.zeros((3, 4))})()
    with pytest.raises(ValueError, match="camera 'cam9': focal length 0.0 px"):
        tracker.set_cameras([flat])
