"""skeleton_ik.ccd: eq. 14 against brute force, eq. 16 weighting, reaching FK targets, limits."""

import math

import numpy as np
import pytest

from occ_msgs_py.topics import KEYPOINT_NAMES
from skeleton_ik._kernels import ccd_step_angle
from skeleton_ik.ccd import CCDSolver
from skeleton_ik.fk import forward_kinematics, forward_kinematics_batch
from skeleton_ik.model import chain_model, load_model, rotation_about_axis
from skeleton_ik.pose import Pose


@pytest.fixture(scope='module')
def model():
    return load_model()


def within_limits(model, angles):
    return bool(np.all(angles >= model.limits[:, 0]) and np.all(angles <= model.limits[:, 1]))


def test_eq14_matches_a_brute_force_search_over_the_angle():
    rng = np.random.default_rng(14)
    grid = np.linspace(-math.pi, math.pi, 400001)     # 1.6e-5 rad steps
    for _ in range(40):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        pivot, p, g = rng.normal(size=(3, 3))
        dtheta, movable = ccd_step_angle(*pivot, *axis, *p, *g)
        assert movable
        # distance from the goal of p rotated about the axis through the pivot, for every angle
        v = p - pivot
        v_par = axis * (v @ axis)
        v_perp = v - v_par
        rotated = (pivot + v_par + np.cos(grid)[:, None] * v_perp
                   + np.sin(grid)[:, None] * np.cross(axis, v_perp))
        dist = np.linalg.norm(rotated - g, axis=1)
        best = grid[np.argmin(dist)]
        # the two angles agree to the grid step (modulo 2 pi at the ends of the grid)
        diff = (dtheta - best + math.pi) % (2 * math.pi) - math.pi
        assert abs(diff) < 2e-5
        # and eq. 14's angle is at least as good as the best grid angle
        ours = pivot + rotation_about_axis(axis, dtheta) @ v
        assert np.linalg.norm(ours - g) <= dist.min() + 1e-9


def test_eq14_ignores_points_on_the_axis():
    dtheta, movable = ccd_step_angle(0, 0, 0, 0, 0, 1, 0, 0, 2.0, 1, 0, 0)
    assert not movable and dtheta == 0.0


@pytest.mark.parametrize('eta, weighting, expected', [
    # goals at +0.4 rad (own tip, lambda 1) and +0.2 rad (child's tip, lambda 1/2)
    (1.0, 'inverse_joints', (1.0 * 0.4 + 0.5 * 0.2) / 1.5),
    (1.0, 'uniform', (0.4 + 0.2) / 2),
    (0.3, 'inverse_joints', 0.3 * (1.0 * 0.4 + 0.5 * 0.2) / 1.5),
])
def test_one_sweep_combines_child_goals_with_eq15_and_eq16(eta, weighting, expected):
    # joint 2 is locked at 0 by its limits, so joint 1 sees two goals on one rigid straight bar
    chain = chain_model(axes=[[0, 0, 1], [0, 0, 1]], lengths=[1.0, 1.0],
                        limits=[[-3, 3], [0, 0]])
    solver = CCDSolver(chain, eta=eta, weighting=weighting, max_iterations=1, restarts=0,
                       tol_m=1e-9)
    goals = {'j1': [math.cos(0.4), math.sin(0.4), 0.0],
             'j2': [2 * math.cos(0.2), 2 * math.sin(0.2), 0.0]}
    result = solver.solve(Pose.for_model(chain), goals)
    assert result.iterations == 1
    np.testing.assert_allclose(result.angles, [expected, 0.0], atol=1e-12)


def test_ik_reaches_fk_targets_of_a_three_link_chain():
    chain = chain_model(axes=[[0, 0, 1], [0, 1, 0], [0, 1, 0]], lengths=[0.4, 0.3, 0.2],
                        limits=[[-2, 2], [-2, 2], [0, 2.5]])
    solver = CCDSolver(chain, tol_m=1e-3, max_iterations=500, seed=1)
    rng = np.random.default_rng(21)
    for _ in range(20):
        truth = rng.uniform(chain.limits[:, 0], chain.limits[:, 1])
        target = forward_kinematics(chain, Pose.for_model(chain, truth)).position('j3')
        start = chain.clamp(truth + rng.uniform(-0.5, 0.5, 3))
        result = solver.solve(Pose.for_model(chain, start), {'j3': target})
        assert result.success, result.reason
        assert result.residual_m <= 1e-3
        reached = forward_kinematics(chain, result.pose).position('j3')
        assert np.linalg.norm(reached - target) <= 1e-3
        assert within_limits(chain, result.angles)


def test_ik_reaches_fk_keypoints_of_the_default_model(model):
    """Residuals, not angles: IK is not unique. Start within 30 degrees per joint."""
    rng = np.random.default_rng(4)
    n = 40
    truth = rng.uniform(model.limits[:, 0], model.limits[:, 1], size=(n, model.num_joints))
    start = model.clamp(truth + rng.uniform(-np.pi / 6, np.pi / 6, size=truth.shape))
    targets = forward_kinematics_batch(model, truth, [0.3, -0.2, 1.0]).keypoints()
    solver = CCDSolver(model, seed=4)
    reached = 0
    for i in range(n):
        goals = dict(zip(KEYPOINT_NAMES, targets[i], strict=True))
        result = solver.solve(Pose.for_model(model, start[i], [0.3, -0.2, 1.0]), goals)
        assert within_limits(model, result.angles)
        # the reported residual is the worst goal of the returned pose, recomputed by FK
        kp = forward_kinematics(model, result.pose).keypoints()
        worst = np.max(np.linalg.norm(kp - targets[i], axis=1))
        np.testing.assert_allclose(result.residual_m, worst, atol=1e-9)
        np.testing.assert_allclose(result.residuals_m, np.linalg.norm(kp - targets[i], axis=1),
                                   atol=1e-9)
        assert result.success == (result.residual_m <= solver.tol_m)
        reached += worst < 0.005
    # bench-ik measures about 96 % over 500 trials; 40 trials at 90 % leave room for chance
    assert reached >= 0.9 * n


def test_limits_are_never_violated_even_when_goals_ask_for_it(model):
    rng = np.random.default_rng(8)
    solver = CCDSolver(model, max_iterations=60, seed=8)
    for _ in range(15):
        # goals scattered around the body: mostly unreachable within the limits
        goals = {name: rng.normal([0, 0, 1], 0.6) for name in KEYPOINT_NAMES[1:]}
        result = solver.solve(Pose.for_model(model, root_translation=[0, 0, 1]), goals)
        assert within_limits(model, result.angles)
        assert not result.success and result.reason
        assert np.isfinite(result.residual_m)


def test_unreachable_goal_reports_instead_of_raising():
    chain = chain_model(axes=[[0, 0, 1], [0, 0, 1]], lengths=[1.0, 1.0])
    solver = CCDSolver(chain, max_iterations=300, seed=0)
    result = solver.solve(Pose.for_model(chain, [0.5, 1.0]), {'j2': [3.0, 0.0, 0.0]})
    assert not result.success
    assert result.reason.startswith(('stalled', 'max_iterations'))
    # the best it can do is stretch towards the goal: 1 m short
    np.testing.assert_allclose(result.residual_m, 1.0, atol=1e-3)


def test_unusable_goals_report_and_bad_names_raise(model):
    solver = CCDSolver(model)
    start = Pose.for_model(model)
    result = solver.solve(start, {'l_wrist': [np.nan, 0.0, 1.0]})
    assert not result.success and 'l_wrist' in result.reason
    np.testing.assert_array_equal(result.angles, start.angles)
    result = solver.solve(start, {'l_wrist': [0, 0, 1]}, weights={'l_wrist': -1.0})
    assert not result.success and 'weights' in result.reason
    assert solver.solve(start, {}).reason == 'no goals'
    with pytest.raises(ValueError, match='"l_wing" is neither a joint nor a keypoint'):
        solver.solve(start, {'l_wing': [0, 0, 1]})
    with pytest.raises(ValueError, match=r'goal "head" must have shape \(3,\)'):
        solver.solve(start, {'head': [0, 1]})
    with pytest.raises(ValueError, match='eta'):
        CCDSolver(model, eta=0.0)
    with pytest.raises(ValueError, match='weighting'):
        CCDSolver(model, weighting='cubic')


def test_goals_by_joint_name_and_index_and_zero_weights(model):
    rng = np.random.default_rng(12)
    truth = rng.uniform(model.limits[:, 0], model.limits[:, 1])
    fk = forward_kinematics(model, Pose.for_model(model, truth))
    wrist = model.joint_index('l_elbow_flexion')
    goals = {wrist: fk.position('l_elbow_flexion'), 'l_shoulder_rotation':
             fk.position('l_shoulder_rotation'), 'r_wrist': [5.0, 5.0, 5.0]}
    start = Pose.for_model(model, model.clamp(truth + 0.3))
    result = CCDSolver(model, seed=0).solve(start, goals, weights=[1.0, 1.0, 0.0])
    assert result.success, result.reason
    assert result.residuals_m[2] > 1.0          # the ignored goal stays far away


def test_solve_root_recovers_a_moved_and_turned_body(model):
    rng = np.random.default_rng(31)
    solver = CCDSolver(model, max_iterations=400, seed=31)
    reached = 0
    for _ in range(10):
        truth = rng.uniform(model.limits[:, 0], model.limits[:, 1])
        true_R = rotation_about_axis([0, 0, 1], rng.uniform(-np.pi, np.pi))
        targets = forward_kinematics(model, Pose.for_model(model, truth, [0, 0, 1], true_R)
                                     ).keypoints()
        axis = rng.normal(size=3)
        start_R = rotation_about_axis(axis / np.linalg.norm(axis), np.radians(8)) @ true_R
        start = Pose.for_model(model, model.clamp(truth + rng.uniform(-0.17, 0.17, 21)),
                               rng.uniform(-0.04, 0.04, 3) + [0, 0, 1], start_R)
        result = solver.solve(start, dict(zip(KEYPOINT_NAMES, targets, strict=True)),
                              solve_root=True)
        R = result.pose.root_rotation
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        reached += result.residual_m < 0.005
        # without solve_root the root does not move
        fixed = solver.solve(start, dict(zip(KEYPOINT_NAMES, targets, strict=True)))
        np.testing.assert_array_equal(fixed.pose.root_translation, start.root_translation)
    assert reached >= 8


def test_solver_defaults_are_the_documented_ones(model):
    import inspect

    defaults = {k: p.default for k, p in inspect.signature(CCDSolver).parameters.items()
                if p.default is not inspect.Parameter.empty}
    assert defaults == {'eta': 0.3, 'weighting': 'inverse_joints', 'tol_m': 1e-3,
                        'max_iterations': 200, 'stall_iterations': 40,
                        'min_improvement_m': 1e-5, 'restarts': 3, 'restart_kick_rad': 0.5,
                        'root_eta': 1.0, 'seed': None, 'residual_power': 0.0,
                        'stiffness': None}


def test_solver_uses_the_documented_defaults_when_none_are_given(model):
    """What a solver built without arguments does, not what its signature says (a default
    changed in the code -- or by a mutation tool -- is caught here): its settings, and a solve
    with a fixed seed equal to one with every default passed explicitly."""
    plain = CCDSolver(model, seed=4)
    assert (plain.eta, plain.weighting, plain.tol_m, plain.max_iterations,
            plain.stall_iterations, plain.min_improvement_m, plain.restarts,
            plain.restart_kick_rad, plain.root_eta) == (
        0.3, 'inverse_joints', 1e-3, 200, 40, 1e-5, 3, 0.5, 1.0)
    explicit = CCDSolver(model, eta=0.3, weighting='inverse_joints', tol_m=1e-3,
                         max_iterations=200, stall_iterations=40, min_improvement_m=1e-5,
                         restarts=3, restart_kick_rad=0.5, root_eta=1.0, seed=4)
    rng = np.random.default_rng(8)
    target = Pose.for_model(model, model.clamp(rng.uniform(-0.6, 0.6, model.num_joints)),
                            root_translation=[0.2, 0.1, 0.9])
    goals = dict(zip(KEYPOINT_NAMES, forward_kinematics(model, target).keypoints(),
                     strict=True))
    start = Pose.for_model(model, np.zeros(model.num_joints), root_translation=[0.0, 0.0, 0.9])
    a = plain.solve(start, goals, solve_root=True)
    b = explicit.solve(start, goals, solve_root=True)
    np.testing.assert_array_equal(a.pose.angles, b.pose.angles)
    assert (a.iterations, a.residual_m, a.reason) == (b.iterations, b.residual_m, b.reason)
    # the input is sensitive to the settings: another eta takes another path
    c = CCDSolver(model, eta=0.6, seed=4).solve(start, goals, solve_root=True)
    assert c.iterations != a.iterations or not np.array_equal(c.pose.angles, a.pose.angles)


def test_the_restart_count_is_said_in_words(model):
    """IKResult.reason names the restarts it took, plural from two on."""
    solver = CCDSolver(model, tol_m=1e-9, max_iterations=200, stall_iterations=2,
                       min_improvement_m=0.05, restarts=2, seed=1)
    rng = np.random.default_rng(3)
    goals = {'l_wrist': rng.normal([0.0, 0.0, 5.0], 0.1)}     # out of reach: never converges
    start = Pose.for_model(model, np.zeros(model.num_joints), root_translation=[0.0, 0.0, 0.9])
    result = solver.solve(start, goals)
    assert not result.success
    assert result.reason.endswith('after 2 restarts'), result.reason
    one = CCDSolver(model, tol_m=1e-9, max_iterations=200, stall_iterations=2,
                    min_improvement_m=0.05, restarts=1, seed=1).solve(start, goals)
    assert one.reason.endswith('after 1 restart'), one.reason


def test_root_step_weights_are_eq16s_lambda_with_the_root_at_depth_0(model):
    """The root step weighs each goal by w / (joints between the root and its frame + 1):
    1 for a goal on the root itself, 1/2 for one on a first joint, and so on (counted here from
    the model's parents, not its depth table); uniform weighting keeps w."""
    solver = CCDSolver(model)
    keys = ('root', 'pelvis', 'spine_1', 'l_wrist', 'r_ankle', 'head')
    goal_set = solver._goal_set(keys)
    w = np.array([1.0, 2.0, 0.5, 1.0, 3.0, 1.5])

    def joints_above(frame):
        n = 0
        while frame >= 0:
            n += 1
            frame = int(model.parents[frame])
        return n

    expect = w / np.array([joints_above(int(f)) + 1 for f in goal_set.frames])
    np.testing.assert_allclose(solver._root_weights(goal_set, w), expect, rtol=1e-15)
    assert expect[0] == 1.0 and expect[2] == 0.25      # root (depth 0), spine_1 (depth 1)
    uniform = CCDSolver(model, weighting='uniform')
    np.testing.assert_array_equal(uniform._root_weights(uniform._goal_set(keys), w), w)


def test_the_generator_moves_on_by_the_restart_kicks_used_only(model):
    """Restart kicks are drawn before the descent; the solver's generator is then left as if
    only the kicks used had been drawn: none after a solve that converged, all after one that
    used every restart."""
    n = model.num_joints
    rng = np.random.default_rng(8)
    target = Pose.for_model(model, model.clamp(rng.uniform(-0.3, 0.3, n)),
                            root_translation=[0.0, 0.0, 0.9])
    goals = dict(zip(KEYPOINT_NAMES, forward_kinematics(model, target).keypoints(),
                     strict=True))
    solver = CCDSolver(model, seed=7)
    result = solver.solve(target, goals)              # starts at the answer: no restart
    assert result.success and 'restart' not in result.reason
    assert solver.rng.uniform() == np.random.default_rng(7).uniform()
    solver = CCDSolver(model, seed=7, tol_m=1e-9, max_iterations=400, stall_iterations=2,
                       min_improvement_m=0.05, restarts=3, restart_kick_rad=0.4)
    far = {'l_wrist': np.array([0.0, 0.0, 5.0])}       # out of reach: every restart used
    result = solver.solve(target, far)
    assert result.reason.endswith('after 3 restarts'), result.reason
    fresh = np.random.default_rng(7)
    fresh.uniform(-0.4, 0.4, (3, n))
    assert solver.rng.uniform() == fresh.uniform()


def test_keypoints_with_an_offset_are_reached_where_fk_puts_them():
    """A model whose keypoints sit off their joints' end points (every keypoint of the default
    model has a zero offset): CCD's residuals and goals use the offsets, so goals from FK of a
    pose are reached (to tol_m from most starts near the pose, within 15 mm from all), and the
    residual is measured on FK's keypoints, offsets included."""
    import dataclasses

    base = load_model()
    rng = np.random.default_rng(21)
    # markers on the skin: a few keypoints a few cm off their joints
    offsets = np.zeros_like(base.keypoint_offsets)
    for name in ('head', 'l_elbow', 'l_wrist', 'r_ankle'):
        offsets[base.keypoint_names.index(name)] = rng.uniform(-0.05, 0.05, 3)
    model = dataclasses.replace(base, keypoint_offsets=offsets)
    target = Pose.for_model(model, model.clamp(rng.uniform(-0.5, 0.5, model.num_joints)),
                            root_translation=[0.1, -0.1, 0.95])
    fk = forward_kinematics(model, target)
    plain_fk = forward_kinematics(base, target)
    moved = np.linalg.norm(fk.keypoints() - plain_fk.keypoints(), axis=1)
    assert np.count_nonzero(moved > 1e-3) == 4
    goals = dict(zip(KEYPOINT_NAMES, fk.keypoints(), strict=True))
    solver = CCDSolver(model, seed=2)
    reached = 0
    for k in range(8):
        start = Pose.for_model(model, model.clamp(
            target.angles + np.random.default_rng(k).normal(0, 0.15, model.num_joints)),
            root_translation=target.root_translation, root_rotation=target.root_rotation)
        result = solver.solve(start, goals)
        got = forward_kinematics(model, result.pose).keypoints()
        # residual_m: the largest goal distance, measured on FK's keypoints (offsets and all)
        distances = np.linalg.norm(got - fk.keypoints(), axis=1)
        assert result.residual_m == pytest.approx(np.max(distances), rel=1e-6, abs=1e-9)
        np.testing.assert_allclose(result.residuals_m, distances, atol=1e-9)
        reached += result.success
        start_error = np.max(np.linalg.norm(
            forward_kinematics(model, start).keypoints() - fk.keypoints(), axis=1))
        assert result.residual_m < min(0.015, start_error / 5)
    # off-joint points converge less often than end points (measured: 3 of 8 to tol_m, the
    # others within 3-10 mm; without offsets all 8)
    assert reached >= 3


@pytest.mark.parametrize('kwargs, message', [
    (dict(eta=1.5), 'eta must be in'), (dict(root_eta=0.0), 'root_eta must be in'),
    (dict(root_eta=1.5), 'root_eta must be in'), (dict(tol_m=math.nan), 'tol_m'),
    (dict(tol_m=0.0), 'tol_m'), (dict(max_iterations=0), 'max_iterations'),
    (dict(stall_iterations=0), 'stall_iterations'), (dict(min_improvement_m=-1e-6), 'min_impr'),
    (dict(restarts=-1), 'restarts'), (dict(restart_kick_rad=-0.1), 'restart_kick_rad'),
])
def test_solver_settings_out_of_range_are_refused(model, kwargs, message):
    with pytest.raises(ValueError, match=message):
        CCDSolver(model, **kwargs)


def test_solver_settings_at_the_edges_of_their_range_are_accepted(model):
    solver = CCDSolver(model, eta=1.0, root_eta=1.0, stall_iterations=1, min_improvement_m=0.0,
                       restarts=0, restart_kick_rad=0.0)
    assert (solver.eta, solver.root_eta, solver.stall_iterations) == (1.0, 1.0, 1)


def test_no_goal_to_reach_is_an_immediate_success(model):
    solver = CCDSolver(model)
    start = Pose.for_model(model)
    for goals, weights in (({}, None), ({'l_wrist': [0.0, 0.0, 1.0]}, [0.0])):
        result = solver.solve(start, goals, weights=weights)
        assert (result.success, result.iterations, result.residual_m, result.reason) == (
            True, 0, 0.0, 'no goals')
    result = solver.solve(start, {'l_wrist': [np.inf, 0.0, 1.0]})
    assert (result.success, result.iterations) == (False, 0) and math.isnan(result.residual_m)
    other = Pose.for_model(chain_model(axes=[[0, 0, 1]], lengths=[1.0]), [0.0])
    with pytest.raises(ValueError, match='start pose joints do not match'):
        solver.solve(other, {'l_wrist': [0.0, 0.0, 1.0]})


def test_restarts_are_counted_and_share_the_iteration_budget():
    # the unreachable goal stalls every descent: each restart is one more, all within budget
    chain = chain_model(axes=[[0, 0, 1], [0, 0, 1]], lengths=[1.0, 1.0])
    start = Pose.for_model(chain, [0.5, 1.0])
    goal = {'j2': [3.0, 0.0, 0.0]}
    none = CCDSolver(chain, max_iterations=1000, restarts=0, seed=0).solve(start, goal)
    assert none.reason == 'stalled'
    one = CCDSolver(chain, max_iterations=1000, restarts=1, seed=0).solve(start, goal)
    assert one.reason == 'stalled after 1 restart'
    assert none.iterations < one.iterations <= 1000
    three = CCDSolver(chain, max_iterations=1000, restarts=3, seed=0).solve(start, goal)
    assert three.reason == 'stalled after 3 restarts' and three.iterations > one.iterations
    # many restarts, few iterations: the budget ends the search
    short = CCDSolver(chain, max_iterations=60, stall_iterations=5, restarts=100, seed=0)
    result = short.solve(start, goal)
    assert result.reason.startswith('max_iterations after ') and result.iterations == 60


def test_dict_weights_default_to_one_for_the_goals_they_omit(model):
    rng = np.random.default_rng(13)
    truth = rng.uniform(model.limits[:, 0], model.limits[:, 1])
    fk = forward_kinematics(model, Pose.for_model(model, truth))
    goals = {'l_wrist': fk.keypoint_positions(['l_wrist'])[0] + [0.3, 0.0, 0.0],
             'r_wrist': fk.keypoint_positions(['r_wrist'])[0] + [0.0, 0.3, 0.0]}
    start = Pose.for_model(model, model.clamp(truth + 0.2))
    a = CCDSolver(model, max_iterations=30, seed=0).solve(start, goals, weights={'l_wrist': 2.0})
    b = CCDSolver(model, max_iterations=30, seed=0).solve(start, goals, weights=[2.0, 1.0])
    np.testing.assert_array_equal(a.angles, b.angles)
    c = CCDSolver(model, max_iterations=30, seed=0).solve(start, goals, weights=[2.0, 2.0])
    assert not np.array_equal(a.angles, c.angles)


def test_the_generator_moves_on_by_the_kicks_used_only():
    # the kicks are drawn before the descent; the generator is set back so that the next
    # draw is the one a kick drawn at each stall would have left
    chain = chain_model(axes=[[0, 0, 1], [0, 0, 1]], lengths=[1.0, 1.0])
    start = Pose.for_model(chain, [0.5, 1.0])
    goal = {'j2': [3.0, 0.0, 0.0]}
    for restarts, max_iterations in ((3, 1000), (100, 60), (0, 100)):
        solver = CCDSolver(chain, max_iterations=max_iterations, stall_iterations=5,
                           restarts=restarts, seed=4)
        result = solver.solve(start, goal)
        used = int(result.reason.split(' after ')[1].split()[0]) if ' after ' in result.reason \
            else 0
        reference = np.random.default_rng(4)
        if used:
            reference.uniform(-0.5, 0.5, (used, chain.num_joints))
        assert solver.rng.uniform() == reference.uniform(), (restarts, used)


def test_solve_arrays_is_solve_and_a_repeated_solve_is_the_same(model):
    rng = np.random.default_rng(21)
    truth = rng.uniform(model.limits[:, 0], model.limits[:, 1])
    fk = forward_kinematics(model, Pose.for_model(model, truth))
    names = ['l_wrist', 'r_wrist', 'l_ankle', 'head_top']
    names = [n for n in names if n in model.keypoint_names]
    positions = fk.keypoint_positions(names) + rng.normal(scale=0.05, size=(len(names), 3))
    start = Pose.for_model(model, model.clamp(truth + 0.3))
    weights = rng.uniform(0.5, 2.0, len(names))
    a = CCDSolver(model, max_iterations=40, seed=3)
    b = CCDSolver(model, max_iterations=40, seed=3)
    first = a.solve(start, dict(zip(names, positions, strict=True)), weights=weights,
                    solve_root=True)
    same = b.solve_arrays(start, tuple(names), positions, weights, solve_root=True)
    np.testing.assert_array_equal(first.angles, same.angles)
    assert first.reason == same.reason
    # the second solve of the same goals from the same start reuses its first descent; a
    # solver that forgot it descends again: the same pose, the same generator afterwards
    again = a.solve_arrays(start, tuple(names), positions, weights, solve_root=True)
    b._first = None
    fresh = b.solve_arrays(start, tuple(names), positions, weights, solve_root=True)
    np.testing.assert_array_equal(again.angles, fresh.angles)
    np.testing.assert_array_equal(again.pose.root_rotation, fresh.pose.root_rotation)
    assert again.iterations == fresh.iterations and a.rng.uniform() == b.rng.uniform()
    with pytest.raises(ValueError, match='shape'):
        a.solve_arrays(start, tuple(names), positions[:, :2])


def test_residuals_are_each_goals_distance_from_its_point_in_the_pose():
    """CCDSolver.residuals: per goal, the distance from the goal to its point on the skeleton
    in a pose (a joint's end point, a keypoint with its offset, the root), against forward
    kinematics."""
    import dataclasses

    base = load_model()
    offsets = np.zeros_like(base.keypoint_offsets)
    offsets[base.keypoint_names.index('l_wrist')] = [0.02, -0.03, 0.01]
    model = dataclasses.replace(base, keypoint_offsets=offsets)
    rng = np.random.default_rng(30)
    pose = Pose.for_model(model, model.clamp(rng.uniform(-0.5, 0.5, model.num_joints)),
                          root_translation=[0.3, 0.1, 0.9])
    fk = forward_kinematics(model, pose)
    solver = CCDSolver(model)
    keys = ('l_wrist', 'head', 'spine_3', 'root')
    points = np.array([fk.keypoint_positions(['l_wrist'])[0], fk.keypoint_positions(['head'])[0],
                       fk.position('spine_3'), pose.root_translation])
    goals = points + rng.normal(0, 0.05, (4, 3))
    got = solver.residuals(pose, solver._goal_set(keys), goals)
    np.testing.assert_allclose(got, np.linalg.norm(goals - points, axis=1), rtol=1e-12)


def test_a_repeated_solve_reuses_its_first_descent_and_only_then(monkeypatch):
    """The first descent of a solve with the same keys, solve_root, start pose, goal positions
    and weights as the last solve is taken from its record, not run again (the kernel is told
    so by its last argument, ``first_given``); any of them changed, it is run again. Goals of
    other keys at the same positions are another problem: the answer is a fresh solver's."""
    from skeleton_ik import _kernels

    given = []
    real = _kernels.ccd_descend

    def spy(*args):
        given.append(bool(args[-1]))
        return real(*args)

    monkeypatch.setattr(_kernels, 'ccd_descend', spy)
    chain = chain_model(axes=[[0, 0, 1], [0, 1, 0], [0, 1, 0]], lengths=[0.4, 0.3, 0.2])
    start = Pose.for_model(chain, [0.2, -0.3, 0.4])
    keys = ('j3', 'j2')
    positions = np.array([[0.3, 0.4, 0.2], [0.2, 0.3, 0.1]])
    weights = np.array([1.0, 0.5])
    solver = CCDSolver(chain, max_iterations=30, restarts=0)
    first = solver.solve_arrays(start, keys, positions, weights)
    again = solver.solve_arrays(start, keys, positions, weights)
    assert given == [False, True]
    np.testing.assert_array_equal(again.angles, first.angles)
    assert (again.iterations, again.residual_m, again.reason) == (
        first.iterations, first.residual_m, first.reason)
    moved = Pose.for_model(chain, [0.2, -0.3, 0.4], root_translation=[0.0, 0.0, 0.1])
    changes = [
        (start, ('j2', 'j3'), positions, weights, False),    # other keys, same arrays
        (start, keys, positions, weights, True),             # solve_root
        (moved, keys, positions, weights, False),            # root translation
        (Pose.for_model(chain, [0.2, -0.3, 0.5]), keys, positions, weights, False),
        (start, keys, positions + [0.0, 0.0, 0.01], weights, False),
        (start, keys, positions, weights * 2.0, False),
    ]
    for pose, k, p, w, root in changes:
        solver.solve_arrays(start, keys, positions, weights)     # the record to compare with
        given.clear()
        got = solver.solve_arrays(pose, k, p, w, solve_root=root)
        assert given == [False], (k, root)
        want = CCDSolver(chain, max_iterations=30, restarts=0).solve_arrays(pose, k, p, w,
                                                                            solve_root=root)
        np.testing.assert_array_equal(got.angles, want.angles)
        np.testing.assert_array_equal(got.pose.root_translation, want.pose.root_translation)
        assert got.iterations == want.iterations


def test_solve_arrays_leaves_the_root_where_the_start_puts_it_by_default(model):
    """solve_arrays' solve_root defaults to False, as solve's: goals a rigid shift away from the
    start's keypoints (which moving the root would meet) leave the root untouched."""
    start = Pose.for_model(model, root_translation=[0.1, 0.0, 0.9])
    keys = ('l_wrist', 'r_wrist', 'head', 'l_ankle', 'r_ankle')
    positions = (forward_kinematics(model, start).keypoint_positions(keys)
                 + [0.05, -0.04, 0.03])
    plain = CCDSolver(model, max_iterations=20, seed=0).solve_arrays(start, keys, positions)
    np.testing.assert_array_equal(plain.pose.root_translation, start.root_translation)
    np.testing.assert_array_equal(plain.pose.root_rotation, start.root_rotation)
    fixed = CCDSolver(model, max_iterations=20, seed=0).solve_arrays(start, keys, positions,
                                                                     solve_root=False)
    np.testing.assert_array_equal(plain.angles, fixed.angles)
    rooted = CCDSolver(model, max_iterations=20, seed=0).solve_arrays(start, keys, positions,
                                                                      solve_root=True)
    assert not np.array_equal(rooted.pose.root_translation, start.root_translation)


@pytest.mark.parametrize('tol', [0.5, 0.25])
def test_a_goal_exactly_tol_m_away_is_met(tol):
    """``success``: every goal *within* tol_m, the bound included. A one-bone chain along x
    whose end (1, 0, 0) is exactly ``tol`` short of its goal (distances exact in binary)."""
    chain = chain_model(axes=[[0, 0, 1]], lengths=[1.0])
    solver = CCDSolver(chain, tol_m=tol)
    result = solver.solve(Pose.for_model(chain), {'j1': [1.0 + tol, 0.0, 0.0]})
    assert result.residual_m == tol
    assert (result.success, result.reason, result.iterations) == (True, 'converged', 0)
    farther = solver.solve(Pose.for_model(chain), {'j1': [1.0 + 2 * tol, 0.0, 0.0]})
    assert not farther.success
    assert farther.residual_m == pytest.approx(2 * tol, rel=1e-12)


def test_a_stall_one_sweep_before_the_cap_is_a_stall_and_at_the_cap_the_cap():
    """reason: 'stalled' when the descent stops with sweeps of the budget left (one is
    enough), 'max_iterations' when it used them all."""
    chain = chain_model(axes=[[0, 0, 1], [0, 0, 1]], lengths=[1.0, 1.0])
    start = Pose.for_model(chain, [0.5, 1.0])
    goal = {'j2': [3.0, 0.0, 0.0]}          # out of reach: the descent stalls
    free = CCDSolver(chain, max_iterations=1000, stall_iterations=5, restarts=0).solve(start,
                                                                                       goal)
    assert free.reason == 'stalled'
    sweeps = free.iterations
    spare = CCDSolver(chain, max_iterations=sweeps + 1, stall_iterations=5, restarts=0)
    result = spare.solve(start, goal)
    assert (result.reason, result.iterations) == ('stalled', sweeps)
    capped = CCDSolver(chain, max_iterations=sweeps, stall_iterations=5, restarts=0)
    result = capped.solve(start, goal)
    assert (result.reason, result.iterations) == ('max_iterations', sweeps)


def test_a_model_of_the_root_alone_is_solved_by_moving_the_root():
    """A model without joints (only the 6-DOF root) builds a solver; with solve_root the root
    goes to its goal, without it the root stays and the goal is reported unmet."""
    empty = chain_model(axes=np.zeros((0, 3)), lengths=[])
    assert empty.num_joints == 0
    start = Pose.for_model(empty, root_translation=[0.0, 0.0, 1.0])
    # the default weighting's root weights once indexed the (empty) depth table with the
    # root goal's frame -1: an IndexError
    for solver in (CCDSolver(empty, restarts=0),
                   CCDSolver(empty, weighting='uniform', restarts=0)):
        result = solver.solve(start, {'root': [0.3, -0.2, 1.1]}, solve_root=True)
        assert result.success
        np.testing.assert_allclose(result.pose.root_translation, [0.3, -0.2, 1.1], atol=1e-12)
        stay = solver.solve(start, {'root': [0.3, -0.2, 1.1]})
        assert not stay.success
        np.testing.assert_allclose(stay.residual_m, math.sqrt(0.14), rtol=1e-12)
        np.testing.assert_array_equal(stay.pose.root_translation, [0.0, 0.0, 1.0])


def _kernels_as_plain_python(monkeypatch):
    """Swap the FK and CCD kernels for their plain-Python bodies (``py_func``), where numpy
    checks every index: a buffer too small for what a kernel writes or reads raises IndexError
    instead of corrupting memory unseen (the compiled kernels check none)."""
    from skeleton_ik import _kernels

    for name in ('fk_matrix', 'ccd_solve', 'ccd_descend', '_goal_points', '_max_residual',
                 '_residual'):
        monkeypatch.setattr(_kernels, name, getattr(_kernels, name).py_func)


def test_a_solve_with_the_kernels_bounds_checked_equals_the_compiled_one(monkeypatch):
    """The arrays CCDSolver hands the kernels (each joint's subtree table, the goal tables, the
    records of the first descent) cover every index the kernels use: a solve with restarts
    and the root step, run with the kernels as plain Python, gives the compiled solve's
    answer."""
    chain = chain_model(axes=[[0, 0, 1], [0, 1, 0], [0, 1, 0], [1, 0, 0]],
                        lengths=[0.4, 0.3, 0.2, 0.1], limits=[[-2, 2]] * 4)
    start = Pose.for_model(chain, [0.3, -0.2, 0.4, 0.1], root_translation=[0.0, 0.0, 0.5])
    goals = {'j4': [0.3, 0.3, 0.9], 'j2': [0.2, 0.2, 0.8], 'root': [0.05, 0.0, 0.5]}

    def solve():
        solver = CCDSolver(chain, max_iterations=25, stall_iterations=3, restarts=2,
                           tol_m=1e-6, seed=5)
        worst = solver.solve(start, goals, solve_root=True), solver.solve(start, goals)
        solver.residual_power = 4.0
        return worst + (solver.solve(start, goals, solve_root=True),)

    with monkeypatch.context() as patch:
        _kernels_as_plain_python(patch)
        plain = solve()
    compiled = solve()
    for a, b in zip(plain, compiled, strict=True):
        np.testing.assert_allclose(a.angles, b.angles, atol=1e-9)
        np.testing.assert_allclose(a.pose.root_translation, b.pose.root_translation, atol=1e-9)
        assert (a.iterations, a.reason) == (b.iterations, b.reason)


def test_residuals_of_every_joint_with_the_kernel_bounds_checked(monkeypatch):
    """CCDSolver.residuals for a goal on every joint (the last ones in file order included) and
    every keypoint, against forward kinematics, with the FK kernel run as plain Python: the
    buffers residuals gives the kernel hold every frame it writes."""
    model = load_model()
    rng = np.random.default_rng(40)
    pose = Pose.for_model(model, model.clamp(rng.uniform(-0.5, 0.5, model.num_joints)),
                          root_translation=[0.2, -0.1, 0.9])
    keys = tuple(model.joint_names) + tuple(model.keypoint_names) + ('root',)
    solver = CCDSolver(model)
    goal_set = solver._goal_set(keys)
    goals = np.zeros((len(keys), 3)) + [0.1, 0.2, 1.0] + rng.normal(0, 0.3, (len(keys), 3))
    with monkeypatch.context() as patch:
        _kernels_as_plain_python(patch)
        got = solver.residuals(pose, goal_set, goals)
    fk = forward_kinematics(model, pose)
    points = np.concatenate([fk.joint_positions[1:], fk.keypoint_positions(),
                             fk.joint_positions[:1]])
    np.testing.assert_allclose(got, np.linalg.norm(goals - points, axis=1), rtol=1e-12)


def test_residual_is_the_worst_goal_or_the_weighted_power_mean():
    """_residual: power 0 the worst goal's distance, p > 0 (sum w d^p / sum w)^(1/p); goals of
    weight 0 count in neither."""
    from skeleton_ik import _kernels

    points = np.zeros((4, 3))
    goals = np.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.4], [5.0, 0.0, 0.0]])
    w = np.array([1.0, 1.0, 2.0, 0.0])
    d = np.array([0.1, 0.2, 0.4])
    assert _kernels._residual(points, goals, w, 0.0) == pytest.approx(0.4)
    for p in (1.0, 2.0, 3.0, 4.0):
        want = (np.sum(w[:3] * d ** p) / np.sum(w[:3])) ** (1.0 / p)
        assert _kernels._residual(points, goals, w, p) == pytest.approx(want, rel=1e-12)
        assert _kernels._residual.py_func(points, goals, w, p) == pytest.approx(want, rel=1e-12)
    assert _kernels._residual(points, goals, np.zeros(4), 2.0) == 0.0


def test_residual_power_must_be_a_finite_number_not_below_zero(model):
    for bad in (-1.0, math.inf, math.nan, 'two'):
        with pytest.raises(ValueError, match='residual_power'):
            CCDSolver(model, residual_power=bad)
    solver = CCDSolver(model)
    with pytest.raises(ValueError, match='residual_power'):
        solver.residual_power = -0.5
    solver.residual_power = 2
    assert solver.residual_power == 2.0


def test_the_residual_power_decides_which_pose_of_the_descent_is_kept():
    """Goals that cannot all be met: one planar link, its tip pulled by three goals on one side
    and by one on the other. From angle 0 the descent turns towards the mean of the goals'
    angles (eq. 16, equal weights). On the way the worst goal's distance grows, so the worst
    criterion keeps the start; the root-mean-square shrinks, so power 2 keeps the last pose.
    ``residual_m`` is the worst goal's distance either way."""
    chain = chain_model(axes=[[0, 0, 1]], lengths=[1.0], limits=[[-3.0, 3.0]])
    start = Pose.for_model(chain, [0.0])
    keys = ('j1', 'j1', 'j1', 'j1')
    goal_angles = np.array([0.5, 0.55, 0.6, -1.2])
    goals = np.stack([np.cos(goal_angles), np.sin(goal_angles), np.zeros(4)], axis=1)

    def dist(angle):
        return np.linalg.norm([np.cos(angle), np.sin(angle), 0.0] - goals, axis=1)

    got = {}
    for power in (0.0, 2.0):
        solver = CCDSolver(chain, restarts=0, max_iterations=200, stall_iterations=20,
                           residual_power=power)
        result = solver.solve_arrays(start, keys, goals)
        assert result.iterations > 0 and not result.success
        assert result.residual_m == pytest.approx(dist(result.angles[0]).max(), rel=1e-9)
        got[power] = result.angles[0]
    assert got[0.0] == 0.0
    assert got[2.0] == pytest.approx(goal_angles.mean(), abs=1e-3)
    rms = [np.sqrt(np.mean(dist(a) ** 2)) for a in (0.0, got[2.0])]
    assert rms[1] < rms[0] - 0.01
    assert dist(got[2.0]).max() > dist(0.0).max() + 0.05


def test_the_first_descent_is_not_reused_across_residual_powers(model):
    """The record of the last solve's first descent (reused when the tracker's repeat asks the
    same again) belongs to its residual power: asked the same with another power, the solver
    descends again."""
    rng = np.random.default_rng(3)
    start = Pose.for_model(model, model.clamp(rng.uniform(-0.3, 0.3, model.num_joints)),
                           root_translation=[0.0, 0.0, 1.0])
    targets = forward_kinematics(model, Pose.for_model(model, model.clamp(
        rng.uniform(-0.6, 0.6, model.num_joints)), root_translation=[0.05, 0.0, 1.0])
    ).keypoint_positions() + rng.normal(0.0, 0.03, (len(KEYPOINT_NAMES), 3))
    goals = dict(zip(KEYPOINT_NAMES, targets, strict=True))
    a = CCDSolver(model, restarts=0, seed=1)
    a.solve(start, goals, solve_root=True)
    a.residual_power = 2.0
    again = a.solve(start, goals, solve_root=True)
    fresh = CCDSolver(model, restarts=0, seed=1, residual_power=2.0).solve(
        start, goals, solve_root=True)
    np.testing.assert_array_equal(again.angles, fresh.angles)
    assert again.iterations == fresh.iterations


def test_stiffness_must_be_one_finite_number_not_below_zero_per_joint(model):
    n = model.num_joints
    with pytest.raises(ValueError, match=rf'shape \({n},\)'):
        CCDSolver(model, stiffness=np.zeros(n - 1))
    solver = CCDSolver(model)
    np.testing.assert_array_equal(solver.stiffness, np.zeros(n))
    for bad in (-1.0, math.inf, math.nan):
        values = np.zeros(n)
        values[2] = bad
        with pytest.raises(ValueError, match=f'joint "{model.joint_names[2]}"'):
            solver.stiffness = values
    with pytest.raises(ValueError, match='stiffness'):
        solver.stiffness = ['stiff'] * n
    solver.stiffness = [0.5] * n
    np.testing.assert_array_equal(solver.stiffness, np.full(n, 0.5))


@pytest.mark.parametrize('stiffness', [0.0, 0.5, 1.0, 3.0])
def test_a_stiff_joint_comes_to_rest_where_its_goal_pulls_as_hard_as_its_stiffness(stiffness):
    """One planar link, one goal at angle theta_g: each step turns the link by
    ``eta (theta_g - theta - s theta) / (1 + s)``, so it comes to rest at
    ``theta_g / (1 + s)`` (0: on the goal, the paper's CCD)."""
    chain = chain_model(axes=[[0, 0, 1]], lengths=[1.0], limits=[[-3.0, 3.0]])
    goal_angle = 0.9
    goal = np.array([[np.cos(goal_angle), np.sin(goal_angle), 0.0]])
    solver = CCDSolver(chain, restarts=0, max_iterations=400, stall_iterations=50,
                       min_improvement_m=0.0, tol_m=1e-9, stiffness=[stiffness])
    result = solver.solve_arrays(Pose.for_model(chain, [0.0]), ('j1',), goal)
    assert result.angles[0] == pytest.approx(goal_angle / (1.0 + stiffness), abs=1e-6)
    assert result.success == (stiffness == 0.0)


def test_stiffness_pulls_only_the_joints_it_names(model):
    """Goals from a pose with the spine bent: a stiff spine_2 comes out nearer upright than a
    free one, and a solve with zero stiffness is the solve without any."""
    rng = np.random.default_rng(7)
    angles = model.clamp(rng.uniform(-0.3, 0.3, model.num_joints))
    lateral = model.joint_index('spine_2')
    angles[lateral] = 0.5
    truth = Pose.for_model(model, angles, root_translation=[0.0, 0.0, 1.0])
    goals = dict(zip(KEYPOINT_NAMES, forward_kinematics(model, truth).keypoint_positions(),
                     strict=True))
    start = Pose.for_model(model, model.zero_angles(), root_translation=[0.0, 0.0, 1.0])
    free = CCDSolver(model, restarts=0).solve(start, goals, solve_root=True)
    zero = CCDSolver(model, restarts=0, stiffness=np.zeros(model.num_joints)).solve(
        start, goals, solve_root=True)
    np.testing.assert_array_equal(free.angles, zero.angles)
    stiff = np.zeros(model.num_joints)
    stiff[lateral] = 2.0
    held = CCDSolver(model, restarts=0, stiffness=stiff).solve(start, goals, solve_root=True)
    assert abs(held.angles[lateral]) < abs(free.angles[lateral]) - 0.1


def test_the_first_descent_is_not_reused_across_stiffnesses(model):
    """Like the residual power, the stiffness belongs to the record of the first descent."""
    rng = np.random.default_rng(5)
    start = Pose.for_model(model, model.clamp(rng.uniform(-0.3, 0.3, model.num_joints)),
                           root_translation=[0.0, 0.0, 1.0])
    targets = forward_kinematics(model, Pose.for_model(model, model.clamp(
        rng.uniform(-0.6, 0.6, model.num_joints)), root_translation=[0.05, 0.0, 1.0])
    ).keypoint_positions()
    goals = dict(zip(KEYPOINT_NAMES, targets, strict=True))
    stiff = np.full(model.num_joints, 1.0)
    a = CCDSolver(model, restarts=0, seed=1)
    a.solve(start, goals, solve_root=True)
    a.stiffness = stiff
    again = a.solve(start, goals, solve_root=True)
    fresh = CCDSolver(model, restarts=0, seed=1, stiffness=stiff).solve(
        start, goals, solve_root=True)
    np.testing.assert_array_equal(again.angles, fresh.angles)
    assert again.iterations == fresh.iterations


def test_a_solver_with_other_limits_reaches_what_they_allow_and_shares_its_generator():
    # one joint limited to [-0.3, 0.3]: a goal at 1.0 rad is out of reach until it is widened
    chain = chain_model(axes=[[0, 0, 1]], lengths=[1.0], limits=[[-0.3, 0.3]])
    goal = {'j1': [math.cos(1.0), math.sin(1.0), 0.0]}
    narrow = CCDSolver(chain, max_iterations=200, restarts=2, seed=3)
    start = Pose.for_model(chain, [0.0])
    assert abs(narrow.solve(start, goal).angles[0] - 0.3) < 1e-9
    wide = narrow.with_limits([[-1.5, 1.5]])
    np.testing.assert_array_equal(wide.model.limits, [[-1.5, 1.5]])
    np.testing.assert_array_equal(narrow.model.limits, [[-0.3, 0.3]])   # unchanged
    result = wide.solve(start, goal)
    assert result.success and abs(result.angles[0] - 1.0) < 1e-3
    # the same settings, and the one generator goes on for both
    assert (wide.eta, wide.restarts, wide.max_iterations) == (narrow.eta, 2, 200)
    assert wide.rng is narrow.rng
    # the first descent of the narrow solve is not reused with the other limits
    assert abs(narrow.solve(start, goal).angles[0] - 0.3) < 1e-9
    assert abs(wide.solve(start, goal).angles[0] - 1.0) < 1e-3
