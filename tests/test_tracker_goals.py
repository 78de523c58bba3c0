"""Algorithm 2 goals and the realignment of eqs. 17-18 on hand-built skeletons."""

import math

import numpy as np
import pytest

from blob_tracker.blobs import BlobLayout, default_layout, realign, sigmas_in_bone_frames
from blob_tracker.goals import bone_table, compute_goals
from skeleton_ik.fk import forward_kinematics
from skeleton_ik.model import chain_model, load_model, rotation_about_axis
from skeleton_ik.pose import Pose


def _chain():
    # two bones along x, the first turning about z, the second about z too
    return chain_model([[0, 0, 1], [0, 0, 1]], [0.4, 0.3])


def _layout(model, sig=(0.1, 0.03, 0.02)):
    return BlobLayout(names=('a', 'b'), joints=np.array([0, 1]),
                      attach=np.array([[0.2, 0, 0], [0.15, 0, 0]]),
                      sigmas=np.array([sig, sig]), roles=('bone', 'bone'))


def test_realign_places_the_mean_on_the_bone_and_rotates_the_covariance():
    model = _chain()
    layout = _layout(model)
    pose = Pose.for_model(model, angles=[math.pi / 2, 0.0], root_translation=[1.0, 2.0, 3.0])
    fk = forward_kinematics(model, pose)
    means, covs = realign(layout, fk.pivot_positions, fk.joint_rotations)
    # the first bone now points along +y from (1, 2, 3): eq. 17 puts its blob 0.2 m along it
    np.testing.assert_allclose(means[0], [1.0, 2.2, 3.0], atol=1e-12)
    np.testing.assert_allclose(means[1], [1.0, 2.55, 3.0], atol=1e-12)
    # eq. 18 with the transpose: symmetric, eigenvalues sigma^2, main axis along the bone (y)
    np.testing.assert_allclose(covs[0], covs[0].T, atol=1e-15)
    np.testing.assert_allclose(np.diag(covs[0]), [0.03 ** 2, 0.1 ** 2, 0.02 ** 2], atol=1e-15)
    R = fk.joint_rotations[layout.joints + 1]
    np.testing.assert_allclose(sigmas_in_bone_frames(covs, R), layout.sigmas, atol=1e-12)


def test_goals_stay_put_when_the_blobs_sit_on_the_bones():
    model = _chain()
    layout = _layout(model)
    pose = Pose.for_model(model, angles=[0.3, -0.5])
    fk = forward_kinematics(model, pose)
    means, covs = realign(layout, fk.pivot_positions, fk.joint_rotations)
    goals = compute_goals(model, bone_table(model, layout), fk.joint_positions, means, covs,
                          np.ones(2, bool))
    assert goals.keys == ('root', 'j1', 'j2')
    np.testing.assert_allclose(goals.positions, fk.joint_positions, atol=1e-9)
    assert goals.iterations == 1


def test_goals_follow_a_translated_blob_and_a_turned_axis():
    model = chain_model([[0, 0, 1]], [0.4])
    layout = BlobLayout(names=('a',), joints=np.array([0]), attach=np.array([[0.2, 0, 0]]),
                        sigmas=np.array([[0.1, 0.02, 0.02]]), roles=('bone',))
    fk = forward_kinematics(model, Pose.for_model(model))
    bones = bone_table(model, layout)
    # the blob moved 5 cm sideways (perpendicular to the bone): both goals translate by it
    mean = np.array([[0.2, 0.05, 0.0]])
    cov = np.diag([0.1, 0.02, 0.02])[None] ** 2
    g = compute_goals(model, bones, fk.joint_positions, mean, cov, [True]).as_dict()
    np.testing.assert_allclose(g['root'], [0, 0.05, 0], atol=1e-9)
    np.testing.assert_allclose(g['j1'], [0.4, 0.05, 0], atol=1e-9)
    # the blob's main axis turned by 30 deg about z through its mean: the goals lie on that axis
    # at the bone's length, with the mean at the attachment point (along_gain = 1)
    R = rotation_about_axis([0, 0, 1], math.radians(30))
    cov = R @ cov[0] @ R.T
    mean = np.array([0.2, 0.0, 0.0])
    g = compute_goals(model, bones, fk.joint_positions, mean[None], cov[None], [True],
                      along_gain=1.0).as_dict()
    v = R[:, 0]
    np.testing.assert_allclose(g['root'], mean - 0.2 * v, atol=1e-9)
    np.testing.assert_allclose(g['j1'], mean + 0.2 * v, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(g['j1'] - g['root']), 0.4, atol=1e-12)


def test_goals_of_a_shared_joint_are_merged():
    model = _chain()
    layout = _layout(model)
    fk = forward_kinematics(model, Pose.for_model(model))
    # the first blob moved up 4 cm, the second down 4 cm: the elbow between them stays
    # in the middle, the outer ends follow their blobs
    means = np.array([[0.2, 0.04, 0.0], [0.55, -0.04, 0.0]])
    covs = np.array([np.diag([0.1, 0.03, 0.02]) ** 2] * 2)
    g = compute_goals(model, bone_table(model, layout), fk.joint_positions, means, covs,
                      np.ones(2, bool), max_iterations=1).as_dict()
    np.testing.assert_allclose(g['j1'], [0.4, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(g['root'], [0.0, 0.04, 0.0], atol=1e-9)
    np.testing.assert_allclose(g['j2'], [0.7, -0.04, 0.0], atol=1e-9)


def test_unusable_blobs_give_no_goal_and_round_blobs_do_not_turn_their_bone():
    model = _chain()
    layout = _layout(model)
    fk = forward_kinematics(model, Pose.for_model(model))
    means, covs = realign(layout, fk.pivot_positions, fk.joint_rotations)
    bones = bone_table(model, layout)
    g = compute_goals(model, bones, fk.joint_positions, means, covs, [False, False])
    assert g.keys == ()
    R = rotation_about_axis([0, 0, 1], 1.0)
    covs_turned = np.array([R @ c @ R.T for c in covs])
    g = compute_goals(model, bones, fk.joint_positions, means, covs_turned, [True, True],
                      axis_blobs=[False, False])
    np.testing.assert_allclose(g.positions, fk.joint_positions, atol=1e-9)


def test_default_layout_covers_the_default_model():
    model = load_model()
    layout = default_layout(model)
    bones = bone_table(model, layout)
    assert len(bones.blob_index) == 13
    assert {'l_hand', 'r_foot'} <= set(layout.names)
    fk = forward_kinematics(model, Pose.for_model(model))
    means, covs = realign(layout, fk.pivot_positions, fk.joint_rotations)
    assert np.all(np.linalg.eigvalsh(covs) > 0)
    # standing upright: the head blob is the highest, the feet blobs the lowest
    assert layout.names[int(np.argmax(means[:, 2]))] == 'head'
    assert layout.names[int(np.argmin(means[:, 2]))].endswith('_foot')
    data = layout.to_dict(model)
    again = BlobLayout.from_dict(data, model)
    np.testing.assert_allclose(again.sigmas, layout.sigmas)
    with pytest.raises(ValueError, match='no joint "nope"'):
        BlobLayout.from_dict({'blobs': [{'name': 'x', 'joint': 'nope', 'attach': [0, 0, 0],
                                         'sigmas': [1, 1, 1]}]}, model)


def test_end_goals_are_merged_with_the_bone_proposals_by_weight():
    model = _chain()
    layout = _layout(model)
    fk = forward_kinematics(model, Pose.for_model(model))
    means, covs = realign(layout, fk.pivot_positions, fk.joint_rotations)
    bones = bone_table(model, layout)
    # a hand blob says the chain's end is 6 cm further: with weight 1 against the bone's 1 the
    # merged goal moves half-way there on the first pass
    tip = fk.joint_positions[2] + [0.06, 0.0, 0.0]
    g = compute_goals(model, bones, fk.joint_positions, means, covs, np.ones(2, bool),
                      max_iterations=1, end_goals=([2], [tip], [1.0]))
    np.testing.assert_allclose(g.as_dict()['j2'], fk.joint_positions[2] + [0.03, 0, 0],
                               atol=1e-9)
    assert g.weights[list(g.keys).index('j2')] == pytest.approx(2.0)
    # without usable bone blobs the end goal is the only goal
    g = compute_goals(model, bones, fk.joint_positions, means, covs, [False, False],
                      end_goals=([2], [tip], [0.5]))
    assert g.keys == ('j2',)
    np.testing.assert_allclose(g.positions[0], tip, atol=1e-12)
    # no end goals: exactly the paper's goals
    a = compute_goals(model, bones, fk.joint_positions, means, covs, np.ones(2, bool))
    b = compute_goals(model, bones, fk.joint_positions, means, covs, np.ones(2, bool),
                      end_goals=([], np.zeros((0, 3)), []))
    np.testing.assert_array_equal(a.positions, b.positions)


def test_compute_goals_defaults_are_the_documented_ones():
    import inspect

    defaults = {k: p.default for k, p in inspect.signature(compute_goals).parameters.items()
                if p.default is not inspect.Parameter.empty}
    assert defaults == {'blob_weights': None, 'axis_blobs': None, 'min_axis_ratio': 1.3,
                        'along_gain': 0.5, 'tol_m': 1e-3, 'max_iterations': 10,
                        'end_goals': None}


def test_bone_table_of_a_layout_without_bone_blobs_is_empty():
    model = load_model()
    layout = default_layout(model)
    none = layout.replace(roles=tuple('absorber' for _ in layout.roles))
    table = bone_table(model, none)
    assert [a.shape for a in (table.blob_index, table.base_frame, table.tip_frame,
                              table.lengths, table.alphas)] == [(0,)] * 5


def test_layout_from_dict_names_what_is_wrong():
    model = load_model()
    good = {'name': 'b', 'joint': 'spine_2', 'attach': [0.05, 0, 0], 'sigmas': [0.05, 0.04, 0.03]}
    layout = BlobLayout.from_dict({'blobs': [good]}, model, 'x.yaml')
    assert layout.names == ('b',) and layout.roles == ('bone',)
    assert BlobLayout.from_dict(layout.to_dict(model), model).names == ('b',)
    cases = [([good], r'x\.yaml: expected a mapping with a list under "blobs"'),
             ({'blobs': {'b': good}}, 'expected a mapping with a list'),
             ({'blobs': [dict(good, attach=[0.05, 0.0])]}, 'attach must be 3 finite numbers'),
             ({'blobs': [dict(good, sigmas=[0.05, np.nan, 0.03])]}, 'sigmas must be 3 finite'),
             ({'blobs': [dict(good, sigmas='wide')]}, 'sigmas must be 3 finite')]
    for data, message in cases:
        with pytest.raises(ValueError, match=message):
            BlobLayout.from_dict(data, model, 'x.yaml')


def _goals_scene():
    """Two bones on which every default of compute_goals changes the goals: the first blob
    8 cm along its bone from its attachment point (along_gain, tol_m, max_iterations), the
    second blob's main axis turned 20 deg with sigma_1 / sigma_2 = 5 / 3, between 1.3 and 2.3
    (min_axis_ratio, axis_blobs), the elbow shared by both bones (blob_weights)."""
    model = _chain()
    layout = BlobLayout(names=('a', 'b'), joints=np.array([0, 1]),
                        attach=np.array([[0.2, 0, 0], [0.15, 0, 0]]),
                        sigmas=np.array([[0.1, 0.03, 0.02], [0.05, 0.03, 0.02]]),
                        roles=('bone', 'bone'))
    fk = forward_kinematics(model, Pose.for_model(model))
    means, covs = realign(layout, fk.pivot_positions, fk.joint_rotations)
    means[0] += [0.08, 0.0, 0.0]
    R = rotation_about_axis([0, 0, 1], math.radians(20))
    covs[1] = R @ covs[1] @ R.T
    return model, bone_table(model, layout), fk.joint_positions, means, covs


# (parameter, its documented default, a clearly different value, other arguments that make the
# scene sensitive to the parameter)
_COMPUTE_GOALS_DEFAULTS = [
    ('blob_weights', None, [1.0, 3.0], {}),
    ('blob_weights', [1.0, 1.0], [1.0, 3.0], {}),            # "default 1"
    ('axis_blobs', None, [True, False], {}),
    ('axis_blobs', [True, True], [True, False], {}),         # "default all"
    ('min_axis_ratio', 1.3, 2.0, {}),
    ('along_gain', 0.5, 1.0, {}),
    ('tol_m', 1e-3, 1e-2, {}),
    # tol 0 is never met: exactly max_iterations iterations run
    ('max_iterations', 10, 9, {'tol_m': 0.0}),
    ('end_goals', None, ([2], [[0.8, 0.0, 0.0]], [1.0]), {}),
]


@pytest.mark.parametrize('name, default, other, kwargs', _COMPUTE_GOALS_DEFAULTS,
                         ids=[f'{c[0]}-{i}' for i, c in enumerate(_COMPUTE_GOALS_DEFAULTS)])
def test_compute_goals_default_behaves_as_the_documented_value(name, default, other, kwargs):
    """compute_goals without an argument equals compute_goals with its documented default
    (docstring value, hard-coded here), on a scene where the argument matters: a changed
    default, or mutmut's default mutants (1.3 -> 2.3, 0.5 -> 1.5, 1e-3 -> 1.001, 10 -> 11),
    fail it."""
    model, bones, joints, means, covs = _goals_scene()
    usable = np.ones(2, bool)
    implicit = compute_goals(model, bones, joints, means, covs, usable, **kwargs)
    explicit = compute_goals(model, bones, joints, means, covs, usable, **kwargs,
                             **{name: default})
    assert implicit.keys == explicit.keys and implicit.iterations == explicit.iterations
    np.testing.assert_array_equal(implicit.positions, explicit.positions)
    np.testing.assert_array_equal(implicit.weights, explicit.weights)
    changed = compute_goals(model, bones, joints, means, covs, usable, **kwargs,
                            **{name: other})
    assert (changed.iterations != implicit.iterations
            or changed.positions.shape != implicit.positions.shape
            or not np.array_equal(changed.positions, implicit.positions)), name


def _one_bone_along(d):
    """One 0.4 m bone along x from the origin, its blob's mean ``d`` further along the bone
    than its attachment point (0.2 m), its main axis along the bone (sigma_1 / sigma_2 = 5)."""
    model = chain_model([[0, 0, 1]], [0.4])
    layout = BlobLayout(names=('a',), joints=np.array([0]), attach=np.array([[0.2, 0, 0]]),
                        sigmas=np.array([[0.1, 0.02, 0.02]]), roles=('bone',))
    fk = forward_kinematics(model, Pose.for_model(model))
    mean = np.array([[0.2 + d, 0.0, 0.0]])
    cov = np.diag([0.1, 0.02, 0.02])[None] ** 2
    return model, bone_table(model, layout), fk.joint_positions, mean, cov


# how far the blob lies along its bone from its attachment point, m: chosen so that, with the
# default along_gain and tol_m, the last iteration that does not stop moved the goals by only
# 2 % more than tol_m (a tolerance 2 % looser stops one iteration earlier)
_ALONG_D = 0.0925


@pytest.mark.parametrize('kwargs, iterations', [
    ({}, 8),                                   # the defaults: tol_m stops it
    ({'tol_m': 0.0}, 10),                      # max_iterations (default 10) stops it
    ({'max_iterations': 3}, 3),
    ({'tol_m': 1.2e-3}, 7),                    # a looser tolerance: one iteration fewer
    ({'along_gain': 0.25, 'max_iterations': 20}, 14),
])
def test_goal_iterations_follow_the_closed_form_along_the_bone(kwargs, iterations):
    """Algorithm 2's iterations on one bone whose blob lies d = 9.25 cm along it, against the
    closed form: the axis is the bone's, so each iteration moves both ends along the bone by
    along_gain g times the remaining error, which shrinks by (1 - g): after k iterations the
    bone has moved d (1 - (1 - g)^k), and iteration k moved the goals by
    sqrt(2) g d (1 - g)^(k - 1) (root of the sum of squares over the two ends). It stops at the
    first k where that is below tol_m, or at max_iterations. With g = 0.5, tol 1e-3: iteration
    7 moved 1.022 mm, iteration 8 0.511 mm, so 8; tol 1.2e-3 stops at 7; g = 0.25: iteration
    13 moved 1.036 mm, 14 0.777 mm. Protects the iteration count (off by one in the loop or the
    counter), the stopping test and its tolerance (to 2 %), and the along-bone step."""
    d = _ALONG_D
    model, bones, joints, mean, cov = _one_bone_along(d)
    g = kwargs.get('along_gain', 0.5)
    tol = kwargs.get('tol_m', 1e-3)
    moved = [math.sqrt(2.0) * g * d * (1.0 - g) ** (k - 1) for k in range(1, iterations + 1)]
    # the chosen cases are clear of the stopping threshold (rounding cannot decide them)
    assert all(m > 1.01 * tol for m in moved[:-1])
    assert iterations == kwargs.get('max_iterations', 10) or moved[-1] < 0.99 * tol
    goals = compute_goals(model, bones, joints, mean, cov, [True], **kwargs)
    assert goals.iterations == iterations
    shift = d * (1.0 - (1.0 - g) ** iterations)
    g_dict = goals.as_dict()
    np.testing.assert_allclose(g_dict['root'], [shift, 0.0, 0.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(g_dict['j1'], [0.4 + shift, 0.0, 0.0], rtol=0, atol=1e-12)
    # one iteration more or fewer would move the goals this far (far above 1e-12)
    assert d * g * (1.0 - g) ** iterations > 1e-6


def test_goals_translate_in_one_iteration_and_stop_in_the_next_with_full_along_gain():
    """along_gain = 1 corrects the whole along-bone error at once: the first iteration moves
    the bone by exactly d, the second moves nothing and stops (2 iterations, not 1 or 3)."""
    model, bones, joints, mean, cov = _one_bone_along(0.1)
    goals = compute_goals(model, bones, joints, mean, cov, [True], along_gain=1.0)
    assert goals.iterations == 2
    np.testing.assert_allclose(goals.positions, [[0.1, 0, 0], [0.5, 0, 0]], rtol=0, atol=1e-12)


def _bone_30_degrees_off_its_blob(sigmas):
    """One 0.4 m bone pointing 30 deg off the x axis of its blob (axes ``sigmas`` along x, y,
    z), the blob's mean at the bone's middle: ``(model, bones, joints, mean, cov)``."""
    model = chain_model([[0, 0, 1]], [0.4])
    layout = BlobLayout(names=('a',), joints=np.array([0]), attach=np.array([[0.2, 0, 0]]),
                        sigmas=np.array([sigmas]), roles=('bone',))
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    joints = np.array([[0.0, 0.0, 0.0], [0.4 * c, 0.4 * s, 0.0]])
    mean = np.array([[0.2 * c, 0.2 * s, 0.0]])
    cov = np.diag(sigmas)[None] ** 2
    return model, bone_table(model, layout), joints, mean, cov


def test_a_blob_at_exactly_min_axis_ratio_steers_its_bone():
    """The rule is "below min_axis_ratio the axis is not used": a blob whose sigma_1 / sigma_2
    is exactly the threshold (2, from exact binary sigmas 1/8 and 1/16 m on a diagonal
    covariance) turns its bone onto its axis; a threshold just above it does not."""
    model, bones, joints, mean, cov = _bone_30_degrees_off_its_blob([0.125, 0.0625, 0.03125])
    at = compute_goals(model, bones, joints, mean, cov, [True], min_axis_ratio=2.0).as_dict()
    d = at['j1'] - at['root']
    np.testing.assert_allclose(d / np.linalg.norm(d), [1.0, 0.0, 0.0], atol=1e-9)
    above = compute_goals(model, bones, joints, mean, cov, [True],
                          min_axis_ratio=2.0 + 1e-9).as_dict()
    np.testing.assert_allclose(above['j1'] - above['root'], joints[1], atol=1e-9)


def test_main_axes_kernel_and_numpy_agree_with_a_constructed_covariance():
    """goals' Jacobi kernel (_main_axes, what compute_goals uses) and main_axes (numpy eigh)
    give the axis and the ratio a covariance was built from: R diag(s^2) R^T with known s."""
    from scipy.spatial.transform import Rotation

    from blob_tracker.goals import _main_axes, main_axes

    rng = np.random.default_rng(17)
    R = Rotation.random(50, random_state=3).as_matrix()
    s = np.sort(rng.uniform(0.01, 0.2, (50, 3)), axis=1)      # s3 largest
    s[:5, 2] = s[:5, 1] * 1.0001                                 # nearly round ones too
    covs = np.einsum('kij,kj,klj->kil', R, s ** 2, R)
    expect_axes, expect_ratio = R[:, :, 2], s[:, 2] / s[:, 1]
    axes, ratios = main_axes(covs)
    k_axes, k_ratios = np.empty((50, 3)), np.empty(50)
    _main_axes(covs, k_axes, k_ratios)
    for got_axes, got_ratios in ((axes, ratios), (k_axes, k_ratios)):
        np.testing.assert_allclose(got_ratios, expect_ratio, rtol=1e-9)
        # the axis up to its sign, where the two largest sigmas are not (nearly) equal
        dots = np.abs(np.sum(got_axes[5:] * expect_axes[5:], axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-8)
        np.testing.assert_allclose(np.linalg.norm(got_axes, axis=1), 1.0, atol=1e-12)


def _three_bones():
    """Three 0.3 m bones along x (four FK rows: root, j1, j2, j3), more rows than 3 so that
    per-row arrays cannot be confused with per-coordinate ones."""
    model = chain_model([[0, 0, 1]] * 3, [0.3, 0.3, 0.3])
    layout = BlobLayout(names=('a', 'b', 'c'), joints=np.array([0, 1, 2]),
                        attach=np.array([[0.15, 0, 0]] * 3),
                        sigmas=np.array([[0.1, 0.03, 0.02]] * 3), roles=('bone',) * 3)
    fk = forward_kinematics(model, Pose.for_model(model))
    means, covs = realign(layout, fk.pivot_positions, fk.joint_rotations)
    return model, layout, fk, means, covs


def test_end_goals_alone_are_their_weighted_means_keyed_by_frame_without_iterating():
    """Without a usable bone blob the goals are the end goals only, merged per frame into
    their weighted mean, keyed 'root' for FK row 0 and by joint name for row f (joint f - 1),
    weighted by the sum of their weights, and no Algorithm 2 iteration runs."""
    model, layout, fk, means, covs = _three_bones()
    end = ([3, 0, 3], [[1.0, 0.0, 0.0], [0.0, 0.2, 0.0], [0.7, 0.3, 0.0]], [1.0, 0.5, 3.0])
    g = compute_goals(model, bone_table(model, layout), fk.joint_positions, means, covs,
                      np.zeros(3, bool), end_goals=end)
    assert g.keys == ('root', 'j3')
    assert g.iterations == 0
    np.testing.assert_allclose(g.positions, [[0.0, 0.2, 0.0],
                                             [(1.0 + 3 * 0.7) / 4, 0.9 / 4, 0.0]], atol=1e-12)
    np.testing.assert_allclose(g.weights, [0.5, 4.0], atol=1e-12)


def test_goal_weights_sum_the_blobs_proposing_each_joint_on_a_longer_chain():
    """Every joint's weight is the sum of the weights of the bones that propose it (its
    bone's tip and its child's base): on three bones with blobs sitting on them, the goals
    stay put and the weights are 1, 2, 2, 1, or w_a, w_a + w_b, w_b + w_c, w_c."""
    model, layout, fk, means, covs = _three_bones()
    bones = bone_table(model, layout)
    g = compute_goals(model, bones, fk.joint_positions, means, covs, np.ones(3, bool))
    assert g.keys == ('root', 'j1', 'j2', 'j3')
    np.testing.assert_allclose(g.positions, fk.joint_positions, atol=1e-9)
    np.testing.assert_array_equal(g.weights, [1.0, 2.0, 2.0, 1.0])
    g = compute_goals(model, bones, fk.joint_positions, means, covs, np.ones(3, bool),
                      blob_weights=[1.0, 2.0, 4.0])
    np.testing.assert_array_equal(g.weights, [1.0, 3.0, 6.0, 4.0])


def test_a_blob_on_a_joint_of_length_0_is_refused():
    """bone_table refuses a 'bone' blob on a joint without a bone (length exactly 0, no pivot
    offset either), naming the blob and the joint."""
    model = chain_model([[0, 0, 1], [0, 0, 1]], [0.4, 0.0])
    layout = BlobLayout(names=('a', 'b'), joints=np.array([0, 1]),
                        attach=np.array([[0.2, 0, 0], [0.0, 0, 0]]),
                        sigmas=np.array([[0.1, 0.03, 0.02]] * 2), roles=('bone', 'bone'))
    with pytest.raises(ValueError, match=r'blob "b" is on joint "j2", which has no bone'):
        bone_table(model, layout)
    assert bone_table(model, layout.replace(roles=('bone', 'absorber'))).blob_index.tolist() == [0]


def test_axis_blobs_cannot_make_a_round_blob_steer_its_bone():
    """axis_blobs only removes blobs from those whose axis is used: a blob listed in it whose
    sigma_1 / sigma_2 = 1.2 is below min_axis_ratio (1.3) still leaves its bone's direction
    alone (the bone 30 deg off the blob's x axis, its mean at the bone's middle: the goals do
    not move)."""
    model, bones, joints, mean, cov = _bone_30_degrees_off_its_blob([0.12, 0.1, 0.03])
    g = compute_goals(model, bones, joints, mean, cov, [True], axis_blobs=[True])
    np.testing.assert_allclose(g.positions, joints, atol=1e-9)
    # with a threshold below its ratio the same blob does turn the bone onto x
    g = compute_goals(model, bones, joints, mean, cov, [True], axis_blobs=[True],
                      min_axis_ratio=1.1)
    d = g.positions[1] - g.positions[0]
    np.testing.assert_allclose(d / np.linalg.norm(d), [1.0, 0.0, 0.0], atol=1e-9)
