"""``occ-mocap bench-ik``: how well and how fast CCD reaches FK-generated keypoint targets.

For each trial: draw a pose uniformly within the joint limits (seeded), compute its 15 keypoints
by forward kinematics, perturb every joint angle of that pose by up to ``--perturb-deg``
(uniform, clamped to the limits) to get the start pose, and solve for the keypoints. A trial
succeeds when every goal is within 5 mm. Prints the success rate, median and 95th-percentile
worst-goal residual, iterations and wall-clock milliseconds per solve (JIT compilation excluded),
and the time of one forward-kinematics pass with the matrix and the quaternion kernels.

``--compare`` also runs the variants the paper argues about (eta = 1, uniform lambda) and plain
CCD without restarts, on the same trials.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from occ_msgs_py.topics import KEYPOINT_NAMES
from skeleton_ik import _kernels
from skeleton_ik.ccd import WEIGHTINGS, CCDSolver
from skeleton_ik.fk import _matrix_to_quaternion, forward_kinematics_batch, kernel_arrays
from skeleton_ik.model import load_model, rotation_about_axis
from skeleton_ik.pose import Pose

SUCCESS_RESIDUAL_M = 0.005


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='occ-mocap bench-ik',
        description='Benchmark the CCD inverse kinematics on FK-generated keypoint targets.')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--trials', type=int, default=500, help='number of random poses (default 500)')
    p.add_argument('--eta', type=float, default=0.3, help='attenuation of eq. 15 (default 0.3)')
    p.add_argument('--weighting', choices=WEIGHTINGS, default='inverse_joints',
                   help='lambda of eq. 16 (default inverse_joints)')
    p.add_argument('--seed', type=int, default=0, help='seed of the poses and the solver')
    p.add_argument('--perturb-deg', type=float, default=30.0,
                   help='start pose: each angle within this many degrees of the truth (30)')
    p.add_argument('--max-iterations', type=int, default=200, help='CCD sweep cap (200)')
    p.add_argument('--tol-mm', type=float, default=1.0, help='solver tolerance, mm (1)')
    p.add_argument('--restarts', type=int, default=3, help='restarts after a stall (3)')
    p.add_argument('--solve-root', action='store_true',
                   help='also perturb (5 cm, 10 deg) and solve the 6-DOF root')
    p.add_argument('--model', default=None, help='skeleton model file (default adult)')
    p.add_argument('--compare', action='store_true',
                   help='also run eta = 1, uniform weighting and no restarts on the same trials')
    return p


def _trials(model, n: int, perturb_rad: float, solve_root: bool, rng):
    lo, hi = model.limits.T
    truth = rng.uniform(lo, hi, size=(n, model.num_joints))
    start = model.clamp(truth + rng.uniform(-perturb_rad, perturb_rad, size=truth.shape))
    yaw = rng.uniform(-np.pi, np.pi, n)
    root_R = np.array([rotation_about_axis([0.0, 0.0, 1.0], a) for a in yaw])
    root_t = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.full(n, 1.0)])
    start_t = root_t.copy()
    start_R = root_R.copy()
    if solve_root:
        start_t = root_t + rng.uniform(-0.05, 0.05, (n, 3))
        for i in range(n):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            start_R[i] = rotation_about_axis(axis, rng.uniform(0, np.radians(10))) @ root_R[i]
    targets = forward_kinematics_batch(model, truth, root_t, root_R).keypoints()
    return truth, start, start_t, start_R, targets


def run_benchmark(model, trials, *, eta, weighting, restarts, max_iterations, tol_m, seed,
                  solve_root) -> dict:
    """Solve every trial; return the figures (see the module doc)."""
    truth, start, start_t, start_R, targets = trials
    solver = CCDSolver(model, eta=eta, weighting=weighting, tol_m=tol_m,
                       max_iterations=max_iterations, restarts=restarts, seed=seed)
    n = len(truth)
    # one solve before timing: JIT compilation (or loading the cache) is not the solver's cost
    solver.solve(Pose.for_model(model, start[0], start_t[0], start_R[0]),
                 dict(zip(KEYPOINT_NAMES, targets[0], strict=True)), solve_root=solve_root)
    residuals = np.empty(n)
    iterations = np.empty(n, dtype=np.int64)
    ms = np.empty(n)
    limit_violations = 0
    for i in range(n):
        pose = Pose.for_model(model, start[i], start_t[i], start_R[i])
        goals = dict(zip(KEYPOINT_NAMES, targets[i], strict=True))
        t0 = time.perf_counter()
        result = solver.solve(pose, goals, solve_root=solve_root)
        ms[i] = (time.perf_counter() - t0) * 1e3
        residuals[i] = result.residual_m
        iterations[i] = result.iterations
        a = result.pose.angles
        limit_violations += int(np.any((a < model.limits[:, 0]) | (a > model.limits[:, 1])))
    return {
        'eta': eta, 'weighting': weighting, 'restarts': restarts, 'solve_root': solve_root,
        'trials': n,
        'success_rate': float(np.mean(residuals < SUCCESS_RESIDUAL_M)),
        'median_residual_mm': float(np.median(residuals) * 1e3),
        'p95_residual_mm': float(np.percentile(residuals, 95) * 1e3),
        'max_residual_mm': float(np.max(residuals) * 1e3),
        'median_iterations': float(np.median(iterations)),
        'p95_iterations': float(np.percentile(iterations, 95)),
        'ms_per_solve': float(np.mean(ms)),
        'median_ms_per_solve': float(np.median(ms)),
        'p95_ms_per_solve': float(np.percentile(ms, 95)),
        'limit_violations': limit_violations,
    }


def time_fk(model, repeats: int = 20000) -> dict:
    """Microseconds per single-pose FK pass with each kernel (rotation matrices, quaternions)."""
    k = kernel_arrays(model)
    n = model.num_joints
    rng = np.random.default_rng(1)
    angles = rng.uniform(model.limits[:, 0], model.limits[:, 1])
    t = np.array([0.0, 0.0, 1.0])
    R = np.eye(3)
    q = _matrix_to_quaternion(R)
    pos = np.empty((n + 1, 3))
    piv = np.empty((n + 1, 3))
    rot = np.empty((n + 1, 3, 3))
    quat = np.empty((n + 1, 4))

    def run_matrix():
        _kernels.fk_matrix(k.parents, k.order, k.axes, k.lengths, k.offsets, k.rests,
                           k.has_rest, t, R, angles, pos, rot, piv)

    def run_quaternion():
        _kernels.fk_quaternion(k.parents, k.order, k.axes, k.lengths, k.offsets,
                               k.rest_quats, k.has_rest, t, q, angles, pos, quat, piv)

    out = {}
    for name, fn in (('fk_matrix_us', run_matrix), ('fk_quaternion_us', run_quaternion)):
        fn()
        best = np.inf
        for _ in range(5):   # best of 5 blocks: the least disturbed by other processes
            t0 = time.perf_counter()
            for _ in range(repeats // 5):
                fn()
            best = min(best, (time.perf_counter() - t0) / (repeats // 5))
        out[name] = best * 1e6
    vectors = rng.normal(size=(1000, 3))
    rotated = np.empty_like(vectors)
    for name, fn in (('rotate_1000_matrix_us',
                      lambda: _kernels.rotate_vectors_matrix(R, vectors, rotated)),
                     ('rotate_1000_quaternion_us',
                      lambda: _kernels.rotate_vectors_quaternion(q, vectors, rotated))):
        fn()
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(200):
                fn()
            best = min(best, (time.perf_counter() - t0) / 200)
        out[name] = best * 1e6
    angles_b = rng.uniform(model.limits[:, 0], model.limits[:, 1], size=(1000, n))
    forward_kinematics_batch(model, angles_b)
    t0 = time.perf_counter()
    forward_kinematics_batch(model, angles_b)
    out['fk_batch_us_per_pose'] = (time.perf_counter() - t0) / 1000 * 1e6
    # the key's earlier name, kept for scripts that read it (the batch is no longer numpy)
    out['fk_batch_numpy_us_per_pose'] = out['fk_batch_us_per_pose']
    return out


def _line(r: dict) -> str:
    return (f"eta={r['eta']:<4g} weighting={r['weighting']:<14s} restarts={r['restarts']}  "
            f"success {100 * r['success_rate']:5.1f} %  residual median "
            f"{r['median_residual_mm']:.2f} mm, p95 {r['p95_residual_mm']:.2f} mm  "
            f"iterations median {r['median_iterations']:.0f}  {r['ms_per_solve']:.3f} ms/solve")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.trials < 1:
        print('occ-mocap bench-ik: --trials must be >= 1', file=sys.stderr)
        return 2
    try:
        model = load_model(args.model)
        model.standard_keypoint_indices()
        settings = dict(eta=args.eta, weighting=args.weighting, restarts=args.restarts,
                        max_iterations=args.max_iterations, tol_m=args.tol_mm * 1e-3,
                        seed=args.seed, solve_root=args.solve_root)
        # validates the settings before anything is drawn
        CCDSolver(model, eta=args.eta, weighting=args.weighting, tol_m=settings['tol_m'],
                  max_iterations=args.max_iterations, restarts=args.restarts)
    except ValueError as exc:
        print(f'occ-mocap bench-ik: {exc}', file=sys.stderr)
        return 2
    rng = np.random.default_rng(args.seed)
    trials = _trials(model, args.trials, np.radians(args.perturb_deg), args.solve_root, rng)
    result = run_benchmark(model, trials, **settings)
    result.update(perturb_deg=args.perturb_deg, seed=args.seed, model=model.name,
                  num_joints=model.num_joints, tol_mm=args.tol_mm,
                  max_iterations=args.max_iterations)
    result.update(time_fk(model))
    variants = []
    if args.compare:
        for change in ({'eta': 1.0}, {'weighting': 'uniform'}, {'restarts': 0},
                       {'eta': 1.0, 'restarts': 0}, {'weighting': 'uniform', 'restarts': 0}):
            variants.append(run_benchmark(model, trials, **{**settings, **change}))
        result['variants'] = variants
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"bench-ik: model {model.name} ({model.num_joints} joints), {args.trials} trials, "
          f"seed {args.seed}, start within {args.perturb_deg:g} deg per joint"
          f"{', root solved' if args.solve_root else ', root known'}; success = every keypoint "
          f"within {SUCCESS_RESIDUAL_M * 1e3:g} mm")
    for r in [result, *variants]:
        print('  ' + _line(r))
    print(f"  p95 {result['p95_ms_per_solve']:.3f} ms/solve, median iterations "
          f"{result['median_iterations']:.0f} (p95 {result['p95_iterations']:.0f}), "
          f"limit violations {result['limit_violations']}")
    print(f"  forward kinematics, one pose: matrices {result['fk_matrix_us']:.2f} us, quaternions "
          f"{result['fk_quaternion_us']:.2f} us; batched "
          f"{result['fk_batch_us_per_pose']:.2f} us/pose")
    print(f"  rotating 1000 vectors: matrix {result['rotate_1000_matrix_us']:.2f} us, quaternion "
          f"{result['rotate_1000_quaternion_us']:.2f} us")
    return 0


if __name__ == '__main__':
    sys.exit(main())
