"""The tracker on awkward grids: empty, two people, a jump; and on malformed input."""

import numpy as np
import pytest

from _tracker_scenes import VOXEL_M, dance_body, voxelise, walk_body
from blob_tracker.tracker import Tracker, TrackerParams

PARAMS = TrackerParams(voxel_size_m=VOXEL_M, init_raised_arms=False)


def test_empty_grid_is_searching():
    tracker = Tracker(PARAMS)
    for stamp in range(3):
        r = tracker.update(np.zeros((0, 3)), np.zeros(0), stamp)
        assert r.state == 'searching' and r.pose is None and r.keypoints is None
        assert r.fit_quality == 0.0
    # a speck is not a person either
    r = tracker.update(np.array([[0.0, 0.0, 1.0]]), np.array([0.9]), 4)
    assert r.state == 'searching'


def test_two_people_track_one_of_them():
    body = walk_body()
    a = voxelise(body, 0)
    b = voxelise(body, 5, offset=(1.2, 0.0, 0.0))
    b = b[: int(0.8 * len(b))]          # the second person is partly hidden: lighter
    pts = np.concatenate([a, b])
    tracker = Tracker(PARAMS)
    for f in range(3):
        r = tracker.update(pts, np.ones(len(pts)), f)
        assert r.state == 'tracking'
        # the heavier person is the one tracked; the other one's voxels are outside the crop
        err = np.linalg.norm(r.keypoints - body.keypoints[0], axis=1).mean()
        assert err < 0.06, err
        assert r.fit_quality > 0.9


def test_a_jumping_grid_is_lost_then_found_again():
    body = walk_body()
    tracker = Tracker(PARAMS.__class__(**{**PARAMS.to_dict(), 'lost_frames': 2}))
    pts = voxelise(body, 0)
    assert tracker.update(pts, np.ones(len(pts)), 0).state == 'tracking'
    jumped = voxelise(body, 1, offset=(1.5, 0.5, 0.0))
    states = []
    for f in range(1, 6):
        r = tracker.update(jumped, np.ones(len(jumped)), f)
        states.append((r.state, r.reinitialised, r.fit_quality))
    # the first frame after the jump fits badly; the second declares the loss and
    # re-initialises on the spot
    assert states[0][2] < 0.9 and not states[0][1]
    assert states[1][:2] == ('tracking', True)
    assert all(s == 'tracking' and not re for s, re, _ in states[2:])
    err = np.linalg.norm(r.keypoints - (body.keypoints[1] + [1.5, 0.5, 0.0]), axis=1).mean()
    assert err < 0.06


def test_a_vanished_person_is_lost_until_found():
    body = walk_body()
    tracker = Tracker(PARAMS)
    pts = voxelise(body, 0)
    assert tracker.update(pts, np.ones(len(pts)), 0).state == 'tracking'
    states = [tracker.update(np.zeros((0, 3)), np.zeros(0), f).state for f in range(1, 5)]
    assert states[-1] == 'lost' and 'searching' not in states
    r = tracker.update(pts, np.ones(len(pts)), 5)
    assert r.state == 'tracking' and r.reinitialised


def test_malformed_input_raises_naming_it():
    tracker = Tracker(PARAMS)
    with pytest.raises(ValueError, match='points'):
        tracker.update(np.zeros((4, 2)), np.ones(4), 0)
    with pytest.raises(ValueError, match='weights'):
        tracker.update(np.zeros((4, 3)), np.ones(3), 0)
    with pytest.raises(ValueError, match='weights'):
        tracker.update(np.zeros((2, 3)), np.array([0.5, 1.5]), 0)
    with pytest.raises(ValueError, match='NaN'):
        tracker.update(np.full((2, 3), np.nan), np.ones(2), 0)


def test_arm_hypotheses_recover_a_folded_arm():
    body = walk_body()
    pts = voxelise(body, 0)
    w = np.ones(len(pts))
    wrist = 5                                   # l_wrist in KEYPOINT_NAMES
    errors = {}
    for on in (False, True):
        params = TrackerParams(**{**PARAMS.to_dict(), 'arm_hypotheses': on, 'repeats': 2,
                                  'motion_model': False})
        tracker = Tracker(params)
        assert tracker.update(pts, w, 0).state == 'tracking'
        # fold the left arm up against the chest, as EM does when a hull merges arm and trunk
        model = tracker.model
        angles = np.array(tracker.pose.angles)
        for name, value in (('l_shoulder_flexion', 0.3), ('l_shoulder_abduction', -0.3),
                            ('l_elbow_flexion', 2.5)):
            angles[model.joint_index(name)] = value
        tracker.pose = tracker.pose.replace(angles=angles)
        r = tracker.update(pts, w, 1)
        errors[on] = np.linalg.norm(r.keypoints[wrist] - body.keypoints[0, wrist])
    # the hanging hypothesis wins the classification likelihood and the fit starts from it
    assert errors[True] < 0.08, errors
    assert errors[True] < 0.5 * errors[False], errors


def test_a_shadow_on_the_floor_does_not_count_against_the_fit():
    body = walk_body()
    pts = voxelise(body, 0)
    # a 1.2 m x 0.6 m shadow, two voxels thick, on the floor beside the feet
    xs = np.arange(-0.6, 0.6, VOXEL_M)
    ys = np.arange(0.3, 0.9, VOXEL_M)
    zs = np.array([0.5, 1.5]) * VOXEL_M
    shadow = np.stack(np.meshgrid(xs, ys, zs, indexing='ij'), axis=-1).reshape(-1, 3)
    frame = np.concatenate([pts, shadow])
    w = np.ones(len(frame))
    quality = {}
    for floor in (0.0, 0.1):
        params = TrackerParams(**{**PARAMS.to_dict(), 'quality_floor_m': floor})
        tracker = Tracker(params)
        tracker.update(pts, np.ones(len(pts)), 0)
        quality[floor] = tracker.update(frame, w, 1).fit_quality
    # the shadow is about a third of the voxels near the body: counted, it reads as a bad fit
    assert quality[0.0] < 0.9 < quality[0.1], quality


def test_the_tracker_is_deterministic():
    body = walk_body()
    frames = [voxelise(body, f) for f in (0, 2, 4)]
    runs = []
    for _ in range(2):
        tracker = Tracker(PARAMS)
        runs.append([tracker.update(p, np.ones(len(p)), f).keypoints
                     for f, p in enumerate(frames)])
    # same input, same output (the CCD solver's restart kicks come from a seeded generator)
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)


def test_hand_goals_pull_the_wrists_of_a_too_long_arm_to_the_hands():
    # a model whose forearms are 25 % too long for the subject: the forearm blobs alone leave
    # the wrists past the hands; the hand blobs' wrist goals pull them back
    from skeleton_ik.model import load_model
    base = load_model()
    longer = base.with_bone_lengths({
        n: 1.25 * base.lengths[base.joint_index(n)] for n in ('l_elbow_flexion',
                                                              'r_elbow_flexion')})
    body = walk_body()
    wrists = [5, 8]                             # l_wrist, r_wrist in KEYPOINT_NAMES
    err = {}
    for weight in (0.0, 0.5, 2.0):
        # 2 cm voxels, as the fusion's default: at 3 cm a hand has too few voxels for its blob
        params = TrackerParams(**{**PARAMS.to_dict(), 'end_goal_weight': weight,
                                  'calibration_frames': 0, 'voxel_size_m': 0.02})
        tracker = Tracker(params, model=longer)
        e = []
        for f in range(0, 6, 2):
            pts = voxelise(body, f, voxel_m=0.02)
            r = tracker.update(pts, np.ones(len(pts)), f)
            assert r.state == 'tracking'
            e.append(np.linalg.norm(r.keypoints[wrists] - body.keypoints[f, wrists], axis=1))
        err[weight] = float(np.mean(e))
    # the effect grows with the weight (at the default 0.5 it is small: the forearm blob's own
    # proposal for the wrist weighs twice as much)
    assert err[0.5] <= err[0.0] and err[2.0] < 0.9 * err[0.0], err


def test_paper_method_runs_the_papers_choices():
    from blob_tracker.tracker_params import PAPER_CHOICES
    # method: paper overrides the fields it names, whatever they say
    tracker = Tracker(TrackerParams(voxel_size_m=VOXEL_M, init_raised_arms=False,
                                    method='paper', e_step='soft', motion_model=True))
    for name, value in PAPER_CHOICES.items():
        assert getattr(tracker.params, name) == value, name
    assert Tracker(PARAMS).params == PARAMS               # the default method changes nothing
    with pytest.raises(ValueError, match='method'):
        TrackerParams(method='magic')
    body = walk_body()
    for f in range(4):
        pts = voxelise(body, 2 * f)
        r = tracker.update(pts, np.ones(len(pts)), f)
        assert r.state == 'tracking'
        # none of the additions ran: no arm check, no calibration, no cell merging
        assert not {'arms', 'calib'} & set(r.timings_ms)
        err = np.linalg.norm(r.keypoints - body.keypoints[2 * f], axis=1).mean()
        assert err < 0.08, err
    assert not tracker.calibrating


def test_the_motion_model_extrapolates_the_root_translation_alone_by_default():
    from blob_tracker.motion import ConstantVelocity
    from skeleton_ik.model import load_model, rotation_about_axis
    from skeleton_ik.pose import Pose

    model = load_model()
    knee = model.joint_index('l_knee_flexion')
    a0, a1 = model.zero_angles(), model.zero_angles()
    a0[knee], a1[knee] = 0.2, 0.5
    before = Pose.for_model(model, angles=a0, root_translation=[0.0, 0.0, 1.0])
    last = Pose.for_model(model, angles=a1, root_translation=[0.04, 0.0, 1.0],
                          root_rotation=rotation_about_axis([0, 0, 1], 0.1))
    params = TrackerParams()
    assert params.motion_model and not params.motion_angles and params.motion_damping == 1.0
    root_only = ConstantVelocity(model, params.motion_damping, params.motion_angles)
    full = ConstantVelocity(model, 0.5, angles=True)
    for cv in (root_only, full):
        cv.observe(before)
        cv.observe(last)
    p = root_only.predict()
    np.testing.assert_allclose(p.root_translation, [0.08, 0.0, 1.0])
    np.testing.assert_array_equal(p.angles, last.angles)
    np.testing.assert_array_equal(p.root_rotation, last.root_rotation)
    # with the angles, half the last step of each (damping 0.5), the rotation too
    q = full.predict()
    np.testing.assert_allclose(q.root_translation, [0.06, 0.0, 1.0])
    assert q.angles[knee] == pytest.approx(0.65)
    np.testing.assert_allclose(q.root_rotation, rotation_about_axis([0, 0, 1], 0.15),
                               atol=1e-12)


def test_tracked_frames_stiffen_the_spine_and_the_start_does_not(monkeypatch):
    """``ccd_spine_stiffness`` pulls the three spine joints (and no other) of a tracked frame's
    inverse kinematics toward upright, from its first frame on and after the calibration's
    re-scaled model; the automatic start's fits have none; 0 and ``method: paper`` none."""
    from blob_tracker import fit as fit_module
    from blob_tracker.tracker import SPINE_JOINTS

    calls = []          # the stiffness of each fit, and whether the frame's own fit ran it
    real = fit_module.Fitter.fit
    real_probes = fit_module.Fitter.fit_probes
    in_frame = [False]

    def spy(self, *args, **kwargs):
        result = real(self, *args, **kwargs)
        calls.append((np.array(self.solver.stiffness), in_frame[0]))
        return result

    def spy_probes(self, *args, **kwargs):
        in_frame[0] = True
        try:
            return real_probes(self, *args, **kwargs)
        finally:
            in_frame[0] = False

    monkeypatch.setattr(fit_module.Fitter, 'fit', spy)
    monkeypatch.setattr(fit_module.Fitter, 'fit_probes', spy_probes)
    body = walk_body()
    for params, value in ((TrackerParams(voxel_size_m=VOXEL_M, ccd_spine_stiffness=0.7), 0.7),
                          (TrackerParams(voxel_size_m=VOXEL_M, ccd_spine_stiffness=0.0), 0.0),
                          (TrackerParams(voxel_size_m=VOXEL_M, method='paper'), 0.0)):
        tracker = Tracker(params)
        for f in range(params.calibration_frames + 12):   # the search spreads over 9
            pts = voxelise(body, f)
            calls.clear()
            r = tracker.update(pts, np.ones(len(pts)), f)
            assert r.state == 'tracking'
            if r.reinitialised:
                assert calls and all(not c.any() for c, _ in calls)
                continue
            model = tracker.model
            expected = np.zeros(model.num_joints)
            expected[[model.joint_index(j) for j in SPINE_JOINTS]] = value
            # the frame's own fits (the limb probes' too); the calibration's refits (on the
            # frames of its search) none
            own = [c for c, frame in calls if frame]
            assert calls[0][1] and own
            for c in own:
                np.testing.assert_array_equal(c, expected)
            assert all(not c.any() for c, frame in calls if not frame)
        assert tracker.params.calibration_frames == 0 or tracker.subject is not None


def test_tracked_frames_minimise_the_goals_power_mean_after_the_first_ones(monkeypatch,
                                                                          tmp_path):
    """The inverse kinematics of the automatic start and of the first WORST_GOAL_FRAMES tracked
    frames after it minimises the worst goal's distance; later frames the power mean of
    ``ccd_residual_power``; a new start (automatic or a loaded pose with its measured subject)
    counts again; ``method: paper`` keeps the worst goal."""
    from blob_tracker import fit as fit_module
    from blob_tracker.tracker import WORST_GOAL_FRAMES

    powers = []
    real = fit_module.Fitter.fit

    def spy(self, *args, **kwargs):
        result = real(self, *args, **kwargs)
        powers.append((kwargs.get('residual_power', 0.0), self.solver.residual_power))
        return result

    monkeypatch.setattr(fit_module.Fitter, 'fit', spy)
    body = walk_body()
    for params, later in ((TrackerParams(voxel_size_m=VOXEL_M, calibration_frames=0,
                                         ccd_residual_power=3.0), 3.0),
                          (TrackerParams(voxel_size_m=VOXEL_M, method='paper'), 0.0)):
        tracker = Tracker(params)
        for _start in range(2):
            tracked = []
            for f in range(WORST_GOAL_FRAMES + 3):
                pts = voxelise(body, f)
                powers.clear()
                r = tracker.update(pts, np.ones(len(pts)), f)
                assert r.state == 'tracking'
                if not r.reinitialised:
                    # the frame's fit is the tracker's last one; the solver ran with its power
                    asked, used = powers[-1]
                    assert asked == used
                    tracked.append(asked)
                else:
                    # the start's fits (trials and final) all minimise the worst goal
                    assert {p for p, _ in powers} == {0.0}
            assert tracked == [0.0] * WORST_GOAL_FRAMES + [later] * 2, tracked
            tracker.reset()
    # a saved pose and blob file (no calibration to come) start the count again as well
    tracker = Tracker(TrackerParams(voxel_size_m=VOXEL_M, calibration_frames=0,
                                    ccd_residual_power=3.0))
    for f in range(WORST_GOAL_FRAMES + 2):
        pts = voxelise(body, f)
        tracker.update(pts, np.ones(len(pts)), f)
    tracker.save_initial(tmp_path / 'pose.yaml', tmp_path / 'blobs.yaml')
    tracker.load_initial(tmp_path / 'pose.yaml', tmp_path / 'blobs.yaml')
    tracked = []
    for f in range(WORST_GOAL_FRAMES + 2, 2 * WORST_GOAL_FRAMES + 4):
        pts = voxelise(body, f)
        powers.clear()
        r = tracker.update(pts, np.ones(len(pts)), f)
        # the first frame from a loaded pose reports the (re)start, and tracks from it
        assert r.state == 'tracking' and r.reinitialised == (not tracked)
        tracked.append(powers[-1][1])
    assert tracked == [0.0] * WORST_GOAL_FRAMES + [3.0] * 2, tracked


def test_tracked_frames_fit_each_limb_probe_and_go_on_from_the_best(monkeypatch):
    """``probe_repeats``: each tracked frame is fitted from the arm check's pose and from each
    arm's runner-up (with ``probe_legs`` each leg straightened too) for that many repeats, then
    one fit goes on for the rest; 0 and ``method: paper`` fit once, ``repeats`` repeats."""
    from blob_tracker import fit as fit_module

    frame_fits = []
    real = fit_module.Fitter.fit_probes

    def spy(self, voxels, pose, probes, repeats, probe_repeats, *args, **kwargs):
        inner = []
        fit = fit_module.Fitter.fit

        def counting(this, v, start, count, *a, **k):
            inner.append(count)
            return fit(this, v, start, count, *a, **k)

        monkeypatch.setattr(fit_module.Fitter, 'fit', counting)
        try:
            return real(self, voxels, pose, probes, repeats, probe_repeats, *args, **kwargs)
        finally:
            monkeypatch.setattr(fit_module.Fitter, 'fit', fit)
            frame_fits.append((len(probes), inner))

    monkeypatch.setattr(fit_module.Fitter, 'fit_probes', spy)
    body = walk_body()
    cases = ((TrackerParams(voxel_size_m=VOXEL_M), 2, [2, 2, 2, 2]),
             (TrackerParams(voxel_size_m=VOXEL_M, probe_legs=True), 4, [2] * 6),
             (TrackerParams(voxel_size_m=VOXEL_M, probe_repeats=3, repeats=3), 2, [3, 3, 3]),
             (TrackerParams(voxel_size_m=VOXEL_M, probe_repeats=0), 2, [4]),
             (TrackerParams(voxel_size_m=VOXEL_M, method='paper'), 0, [4]))
    for params, probes, fits in cases:
        tracker = Tracker(params)
        frame_fits.clear()
        for f in range(4):
            pts = voxelise(body, f)
            assert tracker.update(pts, np.ones(len(pts)), f).state == 'tracking'
        assert len(frame_fits) == 3                 # frame 0 is the automatic start
        for count, inner in frame_fits:
            assert count == probes and inner == fits, (params, count, inner)


def test_the_hips_open_to_their_whole_range_after_the_first_tracked_frames(monkeypatch,
                                                                          tmp_path):
    """full_range: the automatic start and the first FULL_RANGE_FRAMES tracked frames fit in
    the model's start_limits, later frames in its whole limits (the calibration's re-scaled
    model too); a new start counts again; full_range false and method paper never open; a
    loaded pose opens at once."""
    from blob_tracker import fit as fit_module
    from blob_tracker.tracker import FULL_RANGE_FRAMES
    from skeleton_ik.model import load_model

    model = load_model()
    j = model.joint_index('l_hip_abduction')
    narrow, whole = float(model.start_limits[j, 1]), float(model.limits[j, 1])
    assert narrow < whole
    ranges = []
    real = fit_module.Fitter.fit

    def spy(self, *args, **kwargs):
        ranges.append(float(self.solver.model.limits[j, 1]))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(fit_module.Fitter, 'fit', spy)
    body = walk_body()

    def track(tracker, frames):
        """Per tracked frame the upper limit its fit had; the starts' fits checked."""
        seen = []
        for f in frames:
            pts = voxelise(body, f)
            ranges.clear()
            r = tracker.update(pts, np.ones(len(pts)), f)
            assert r.state == 'tracking'
            if r.reinitialised and not tracker.start_kind == 'loaded':
                assert set(ranges) == {narrow}          # the start's trials and final fit
            else:
                seen.append(ranges[0])      # the frame's own fit (the calibration's come after)
        return seen

    later = 6
    params = TrackerParams(voxel_size_m=VOXEL_M, init_raised_arms=False, calibration_frames=3)
    tracker = Tracker(params)
    assert track(tracker, range(FULL_RANGE_FRAMES + later + 1)) == (
        [narrow] * FULL_RANGE_FRAMES + [whole] * later)
    assert tracker.subject is not None                  # the calibration ended ...
    assert tracker.model.limits[j, 1] == whole          # ... and kept the whole range
    np.testing.assert_array_equal(tracker.model.start_limits, model.start_limits)
    tracker.reset()
    assert track(tracker, range(FULL_RANGE_FRAMES + 3)) == (
        [narrow] * FULL_RANGE_FRAMES + [whole] * 2)
    for other in (dict(full_range=False), dict(method='paper')):
        tracker = Tracker(TrackerParams(voxel_size_m=VOXEL_M, init_raised_arms=False, **other))
        assert track(tracker, range(FULL_RANGE_FRAMES + 3)) == [narrow] * (FULL_RANGE_FRAMES + 2)
        assert tracker.model.limits[j, 1] == narrow
    # a saved pose and blob file: no automatic start to guard against, the whole range at once
    tracker = Tracker(params)
    track(tracker, range(FULL_RANGE_FRAMES + 2))
    tracker.save_initial(tmp_path / 'pose.yaml', tmp_path / 'blobs.yaml')
    tracker.load_initial(tmp_path / 'pose.yaml', tmp_path / 'blobs.yaml')
    assert track(tracker, range(FULL_RANGE_FRAMES + 2, FULL_RANGE_FRAMES + 5)) == [whole] * 3


def test_a_dancers_side_extension_is_followed_past_a_walkers_hip_range():
    """The procedural dance's left leg out to the side (72 deg of abduction, frames 55-65):
    in the start range the thigh stops at 0.8 rad; full_range follows it."""
    body = dance_body()
    errors, abduction = {}, {}
    for full in (True, False):
        tracker = Tracker(TrackerParams(voxel_size_m=VOXEL_M, init_raised_arms=False,
                                        full_range=full))
        j = tracker.base_model.joint_index('l_hip_abduction')
        err, ab = [], []
        for f in range(65):
            pts = voxelise(body, f)
            r = tracker.update(pts, np.ones(len(pts)), f)
            assert r.state == 'tracking'
            if f >= 58:
                err.append(np.linalg.norm(r.keypoints - body.keypoints[f], axis=1).mean())
                ab.append(tracker.pose.angles[j])
        errors[full], abduction[full] = 1e3 * np.mean(err), np.array(ab)
    assert np.all(abduction[False] <= 0.8 + 1e-9)
    assert np.all(abduction[True] > 0.9), abduction[True]
    assert errors[True] < errors[False] - 5.0, errors
