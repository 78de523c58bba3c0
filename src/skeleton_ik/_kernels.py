"""Numba inner loops of forward kinematics and CCD (private; the public API is fk.py / ccd.py).

Frame convention: frame 0 is the root, frame ``j + 1`` is joint ``j``; ``parents[j] + 1`` is the
frame of joint ``j``'s parent. Arrays are float64 and C-contiguous.

Two representations of forward kinematics live here so that they can be timed against each other
(``occ-mocap bench-ik`` prints both): 3x3 rotation matrices and unit quaternions (w, x, y, z).
The solver uses matrices; see :mod:`skeleton_ik.ccd` for the measured reason.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Goals whose current point and goal both lie within this distance (m) of a joint's axis
# cannot be moved by that joint: they do not vote in its eq. 16 average.
AXIS_EPS_M = 1e-6


@njit(cache=True, inline='always')
def _axis_angle_matrix(ax, ay, az, angle, out):
    c = math.cos(angle)
    s = math.sin(angle)
    t = 1.0 - c
    out[0, 0] = c + ax * ax * t
    out[0, 1] = ax * ay * t - az * s
    out[0, 2] = ax * az * t + ay * s
    out[1, 0] = ay * ax * t + az * s
    out[1, 1] = c + ay * ay * t
    out[1, 2] = ay * az * t - ax * s
    out[2, 0] = az * ax * t - ay * s
    out[2, 1] = az * ay * t + ax * s
    out[2, 2] = c + az * az * t


@njit(cache=True)
def fk_matrix(parents, order, axes, lengths, offsets, rests, has_rest, root_t, root_R, angles,
              pos, rot, piv):
    """Forward kinematics with rotation matrices (eqs. 11-13), results written in place.

    ``pos``, ``piv`` (n + 1, 3) and ``rot`` (n + 1, 3, 3) receive every frame's end point, pivot
    and global rotation; each frame reuses its parent's stored result (the paper's cached
    intermediate calculations), so one pose costs one 3x3 product per joint.
    """
    local = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for k in range(3):
        pos[0, k] = root_t[k]
        piv[0, k] = root_t[k]
        for m in range(3):
            rot[0, k, m] = root_R[k, m]
    for idx in range(order.shape[0]):
        j = order[idx]
        f = j + 1
        p = parents[j] + 1
        # pivot = P_parent + R_parent @ offset (most offsets are zero: skip the product)
        ox, oy, oz = offsets[j, 0], offsets[j, 1], offsets[j, 2]
        if ox != 0.0 or oy != 0.0 or oz != 0.0:
            for k in range(3):
                piv[f, k] = pos[p, k] + rot[p, k, 0] * ox + rot[p, k, 1] * oy + rot[p, k, 2] * oz
        else:
            for k in range(3):
                piv[f, k] = pos[p, k]
        _axis_angle_matrix(axes[j, 0], axes[j, 1], axes[j, 2], angles[j], local)
        if has_rest[j]:
            for k in range(3):
                for m in range(3):
                    tmp[k, m] = (local[k, 0] * rests[j, 0, m] + local[k, 1] * rests[j, 1, m]
                                 + local[k, 2] * rests[j, 2, m])
            for k in range(3):
                for m in range(3):
                    local[k, m] = tmp[k, m]
        # eq. 12: R_i = R_{i-1} r_i
        for k in range(3):
            for m in range(3):
                rot[f, k, m] = (rot[p, k, 0] * local[0, m] + rot[p, k, 1] * local[1, m]
                                + rot[p, k, 2] * local[2, m])
        # eq. 11: P_i = pivot_i + R_i t_i with t_i = [l_i, 0, 0]
        length = lengths[j]
        if length != 0.0:
            for k in range(3):
                pos[f, k] = piv[f, k] + rot[f, k, 0] * length
        else:
            for k in range(3):
                pos[f, k] = piv[f, k]


@njit(cache=True)
def fk_matrix_batch(parents, order, axes, lengths, offsets, rests, has_rest, root_t, root_R,
                    angles, pos, rot, piv):
    """:func:`fk_matrix` for ``B`` poses: ``root_t`` (B, 3), ``root_R`` (B, 3, 3), ``angles``
    (B, n); ``pos``, ``piv`` (B, n + 1, 3) and ``rot`` (B, n + 1, 3, 3) receive the results.

    The same arithmetic as one :func:`fk_matrix` call per pose, so each pose's frames equal the
    single-pose kernel's bit for bit.
    """
    for b in range(angles.shape[0]):
        fk_matrix(parents, order, axes, lengths, offsets, rests, has_rest, root_t[b], root_R[b],
                  angles[b], pos[b], rot[b], piv[b])


@njit(cache=True, inline='always')
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True, inline='always')
def _qrotate(q0, q1, q2, q3, vx, vy, vz):
    # v' = v + 2 q_w (q_v x v) + 2 q_v x (q_v x v)
    tx = 2.0 * (q2 * vz - q3 * vy)
    ty = 2.0 * (q3 * vx - q1 * vz)
    tz = 2.0 * (q1 * vy - q2 * vx)
    return (vx + q0 * tx + (q2 * tz - q3 * ty),
            vy + q0 * ty + (q3 * tx - q1 * tz),
            vz + q0 * tz + (q1 * ty - q2 * tx))


@njit(cache=True)
def fk_quaternion(parents, order, axes, lengths, offsets, rest_quats, has_rest, root_t,
                  root_q, angles, pos, quat, piv):
    """Forward kinematics with unit quaternions (w, x, y, z); same outputs as :func:`fk_matrix`
    except ``quat`` (n + 1, 4) in place of the rotation matrices. Zero-length bones and zero
    offsets skip their vector rotation, the saving the paper names for quaternions."""
    for k in range(3):
        pos[0, k] = root_t[k]
        piv[0, k] = root_t[k]
    for k in range(4):
        quat[0, k] = root_q[k]
    for idx in range(order.shape[0]):
        j = order[idx]
        f = j + 1
        p = parents[j] + 1
        p0, p1, p2, p3 = quat[p, 0], quat[p, 1], quat[p, 2], quat[p, 3]
        ox, oy, oz = offsets[j, 0], offsets[j, 1], offsets[j, 2]
        if ox != 0.0 or oy != 0.0 or oz != 0.0:
            rx, ry, rz = _qrotate(p0, p1, p2, p3, ox, oy, oz)
            piv[f, 0] = pos[p, 0] + rx
            piv[f, 1] = pos[p, 1] + ry
            piv[f, 2] = pos[p, 2] + rz
        else:
            piv[f, 0] = pos[p, 0]
            piv[f, 1] = pos[p, 1]
            piv[f, 2] = pos[p, 2]
        half = 0.5 * angles[j]
        s = math.sin(half)
        l0, l1, l2, l3 = math.cos(half), axes[j, 0] * s, axes[j, 1] * s, axes[j, 2] * s
        if has_rest[j]:
            l0, l1, l2, l3 = _qmul(l0, l1, l2, l3, rest_quats[j, 0], rest_quats[j, 1],
                                   rest_quats[j, 2], rest_quats[j, 3])
        q0, q1, q2, q3 = _qmul(p0, p1, p2, p3, l0, l1, l2, l3)
        quat[f, 0] = q0
        quat[f, 1] = q1
        quat[f, 2] = q2
        quat[f, 3] = q3
        length = lengths[j]
        if length != 0.0:
            rx, ry, rz = _qrotate(q0, q1, q2, q3, length, 0.0, 0.0)
            pos[f, 0] = piv[f, 0] + rx
            pos[f, 1] = piv[f, 1] + ry
            pos[f, 2] = piv[f, 2] + rz
        else:
            pos[f, 0] = piv[f, 0]
            pos[f, 1] = piv[f, 1]
            pos[f, 2] = piv[f, 2]


@njit(cache=True, inline='always')
def ccd_step_angle(bx, by, bz, ax, ay, az, px, py, pz, gx, gy, gz):
    """Eq. 14: the rotation about axis ``a`` through ``b`` that best aligns point ``p`` to ``g``.

    With ``P = p - b`` and ``G = g - b``, ``dtheta = atan2(a . (P x G), G . P - (G . a)(P . a))``.
    The quadrant-aware ``atan2`` is the exact minimiser of ``|rot(a, dtheta) P - G|`` over
    ``(-pi, pi]``; the paper's plain arctan of the ratio picks the maximiser whenever the
    denominator is negative. Returns ``(dtheta, movable)``; ``movable`` is False when ``P`` or
    ``G`` lies on the axis (within ``AXIS_EPS_M``), where every angle is equally good.
    """
    Px = px - bx
    Py = py - by
    Pz = pz - bz
    Gx = gx - bx
    Gy = gy - by
    Gz = gz - bz
    pa = Px * ax + Py * ay + Pz * az
    ga = Gx * ax + Gy * ay + Gz * az
    # squared distances from the axis
    p_perp2 = Px * Px + Py * Py + Pz * Pz - pa * pa
    g_perp2 = Gx * Gx + Gy * Gy + Gz * Gz - ga * ga
    if p_perp2 < AXIS_EPS_M * AXIS_EPS_M or g_perp2 < AXIS_EPS_M * AXIS_EPS_M:
        return 0.0, False
    cx = Py * Gz - Pz * Gy
    cy = Pz * Gx - Px * Gz
    cz = Px * Gy - Py * Gx
    num = ax * cx + ay * cy + az * cz
    den = Gx * Px + Gy * Py + Gz * Pz - ga * pa
    return math.atan2(num, den), True


@njit(cache=True)
def rotate_vectors_matrix(R, v, out):
    """``out[i] = R @ v[i]`` for (n, 3) vectors (timed against the quaternion form)."""
    for i in range(v.shape[0]):
        x, y, z = v[i, 0], v[i, 1], v[i, 2]
        out[i, 0] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z
        out[i, 1] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z
        out[i, 2] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z


@njit(cache=True)
def rotate_vectors_quaternion(q, v, out):
    """``out[i] = q v[i] q*`` for (n, 3) vectors, q = (w, x, y, z)."""
    for i in range(v.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _qrotate(q[0], q[1], q[2], q[3], v[i, 0], v[i, 1],
                                                   v[i, 2])


@njit(cache=True)
def _goal_points(goal_frames, goal_offsets, pos, rot, out):
    for g in range(goal_frames.shape[0]):
        f = goal_frames[g] + 1
        for k in range(3):
            out[g, k] = (pos[f, k] + rot[f, k, 0] * goal_offsets[g, 0]
                         + rot[f, k, 1] * goal_offsets[g, 1] + rot[f, k, 2] * goal_offsets[g, 2])


@njit(cache=True)
def _max_residual(points, goals, weights):
    worst = 0.0
    for g in range(points.shape[0]):
        if weights[g] <= 0.0:
            continue
        d = math.sqrt((points[g, 0] - goals[g, 0]) ** 2 + (points[g, 1] - goals[g, 1]) ** 2
                      + (points[g, 2] - goals[g, 2]) ** 2)
        if d > worst:
            worst = d
    return worst


@njit(cache=True)
def _residual(points, goals, weights, power):
    """The residual a descent minimises: the worst goal's distance (``power`` 0, the paper's
    stopping test) or the weighted power mean of the goal distances,
    ``(sum w d^p / sum w)^(1/p)`` (``power`` p > 0; 2 the weighted root-mean-square). Goals of
    weight 0 do not count."""
    if power <= 0.0:
        return _max_residual(points, goals, weights)
    acc = 0.0
    total = 0.0
    for g in range(points.shape[0]):
        w = weights[g]
        if w <= 0.0:
            continue
        d2 = ((points[g, 0] - goals[g, 0]) ** 2 + (points[g, 1] - goals[g, 1]) ** 2
              + (points[g, 2] - goals[g, 2]) ** 2)
        if power == 2.0:
            acc += w * d2
        elif power == 4.0:
            acc += w * d2 * d2
        else:
            acc += w * d2 ** (0.5 * power)
        total += w
    if total <= 0.0:
        return 0.0
    return (acc / total) ** (1.0 / power)


@njit(cache=True, inline='always')
def jacobi_eigen(A, V):
    """Cyclic Jacobi rotations of the symmetric n x n ``A`` until it is diagonal to round-off
    (at most 50 sweeps), in place: its diagonal ends as the eigenvalues, and ``V`` (pass the
    identity) as the unit eigenvectors (columns). Also the tracker's 3x3 covariances
    (blob_tracker.em): numba's LAPACK call costs microseconds of set-up per matrix."""
    n = A.shape[0]
    for _sweep in range(50):
        off = 0.0
        diag = 0.0
        for p in range(n):
            diag += A[p, p] * A[p, p]
            for r in range(p + 1, n):
                off += A[p, r] * A[p, r]
        if off <= 1e-36 * diag or off == 0.0:
            break
        for p in range(n - 1):
            for r in range(p + 1, n):
                apr = A[p, r]
                if apr == 0.0:
                    continue
                theta = (A[r, r] - A[p, p]) / (2.0 * apr)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta
                                                                               + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):
                    akp = A[k, p]
                    akr = A[k, r]
                    A[k, p] = c * akp - s * akr
                    A[k, r] = s * akp + c * akr
                for k in range(n):
                    apk = A[p, k]
                    ark = A[r, k]
                    A[p, k] = c * apk - s * ark
                    A[r, k] = s * apk + c * ark
                for k in range(n):
                    vkp = V[k, p]
                    vkr = V[k, r]
                    V[k, p] = c * vkp - s * vkr
                    V[k, r] = s * vkp + c * vkr


@njit(cache=True, inline='always')
def _largest_eigvec4(N, q):
    """Unit eigenvector of the largest eigenvalue of the symmetric 4x4 ``N`` (destroyed), by
    cyclic Jacobi rotations, into ``q``."""
    V = np.eye(4)
    jacobi_eigen(N, V)
    best = 0
    for p in range(1, 4):
        if N[p, p] > N[best, best]:
            best = p
    for k in range(4):
        q[k] = V[k, best]


@njit(cache=True)
def _root_step(goal_points, goals, weights, root_t, root_R, eta, pos, rot, piv):
    """Weighted least-squares rigid step of the root (Kabsch about the root), attenuated by eta.

    Rotation: the R minimising sum w |R (p - c) - (g - c)|^2 about the weighted centroid c of
    the current points, scaled to eta times its angle; translation: eta times the weighted mean
    residual after that rotation. Updates ``root_t`` and ``root_R`` in place, and applies the
    same rigid motion to every frame's end point, pivot and rotation (``pos``, ``piv``,
    ``rot``: the skeleton moves rigidly, no new forward pass).

    The rotation is Horn's closed form (the unit quaternion of the largest eigenvalue of the
    4x4 matrix built from the weighted cross-covariance): the same minimiser as the SVD of
    Kabsch, a proper rotation by construction, and no LAPACK call per sweep.
    """
    m = goal_points.shape[0]
    wsum = 0.0
    cp0 = cp1 = cp2 = 0.0
    cg0 = cg1 = cg2 = 0.0
    for g in range(m):
        w = weights[g]
        if w <= 0.0:
            continue
        wsum += w
        cp0 += w * goal_points[g, 0]
        cp1 += w * goal_points[g, 1]
        cp2 += w * goal_points[g, 2]
        cg0 += w * goals[g, 0]
        cg1 += w * goals[g, 1]
        cg2 += w * goals[g, 2]
    if wsum <= 0.0:
        return
    cp0 /= wsum
    cp1 /= wsum
    cp2 /= wsum
    cg0 /= wsum
    cg1 /= wsum
    cg2 /= wsum
    sxx = sxy = sxz = syx = syy = syz = szx = szy = szz = 0.0
    for g in range(m):
        w = weights[g]
        if w <= 0.0:
            continue
        p0 = goal_points[g, 0] - cp0
        p1 = goal_points[g, 1] - cp1
        p2 = goal_points[g, 2] - cp2
        q0 = goals[g, 0] - cg0
        q1 = goals[g, 1] - cg1
        q2 = goals[g, 2] - cg2
        sxx += w * p0 * q0
        sxy += w * p0 * q1
        sxz += w * p0 * q2
        syx += w * p1 * q0
        syy += w * p1 * q1
        syz += w * p1 * q2
        szx += w * p2 * q0
        szy += w * p2 * q1
        szz += w * p2 * q2
    N = np.empty((4, 4))
    N[0, 0] = sxx + syy + szz
    N[0, 1] = syz - szy
    N[0, 2] = szx - sxz
    N[0, 3] = sxy - syx
    N[1, 1] = sxx - syy - szz
    N[1, 2] = sxy + syx
    N[1, 3] = szx + sxz
    N[2, 2] = -sxx + syy - szz
    N[2, 3] = syz + szy
    N[3, 3] = -sxx - syy + szz
    for a in range(4):
        for b in range(a):
            N[a, b] = N[b, a]
    q = np.empty(4)
    _largest_eigvec4(N, q)
    if q[0] < 0.0:
        for a in range(4):
            q[a] = -q[a]
    vnorm = math.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    R_step = np.eye(3)
    if vnorm > 1e-12:
        # attenuate: the same axis, eta times the angle
        angle = 2.0 * math.atan2(vnorm, q[0])
        _axis_angle_matrix(q[1] / vnorm, q[2] / vnorm, q[3] / vnorm, eta * angle, R_step)
    # rotate the whole body about cp, then translate: new point = cp + R_step (p - cp) + dt
    d0 = eta * (cg0 - cp0)
    d1 = eta * (cg1 - cp1)
    d2 = eta * (cg2 - cp2)
    _rigid_point(R_step, cp0, cp1, cp2, d0, d1, d2, root_t)
    _rigid_rotation(R_step, root_R)
    for f in range(pos.shape[0]):
        _rigid_point(R_step, cp0, cp1, cp2, d0, d1, d2, pos[f])
        _rigid_point(R_step, cp0, cp1, cp2, d0, d1, d2, piv[f])
        _rigid_rotation(R_step, rot[f])


@njit(cache=True, inline='always')
def _rigid_point(R, c0, c1, c2, d0, d1, d2, x):
    """``x = c + R (x - c) + d`` in place."""
    v0 = x[0] - c0
    v1 = x[1] - c1
    v2 = x[2] - c2
    x[0] = c0 + R[0, 0] * v0 + R[0, 1] * v1 + R[0, 2] * v2 + d0
    x[1] = c1 + R[1, 0] * v0 + R[1, 1] * v1 + R[1, 2] * v2 + d1
    x[2] = c2 + R[2, 0] * v0 + R[2, 1] * v1 + R[2, 2] * v2 + d2


@njit(cache=True, inline='always')
def _rigid_rotation(R, M):
    """``M = R M`` in place (3x3)."""
    for c in range(3):
        r0 = M[0, c]
        r1 = M[1, c]
        r2 = M[2, c]
        M[0, c] = R[0, 0] * r0 + R[0, 1] * r1 + R[0, 2] * r2
        M[1, c] = R[1, 0] * r0 + R[1, 1] * r1 + R[1, 2] * r2
        M[2, c] = R[2, 0] * r0 + R[2, 1] * r1 + R[2, 2] * r2


@njit(cache=True)
def ccd_solve(parents, order, axes, lengths, offsets, rests, has_rest, limits, depth,
              sub_ptr, sub_idx, goal_frames, goal_offsets, goals, weights, goal_ptr, goal_idx,
              root_weights, root_t, root_R, angles, eta, root_eta, inverse_joints, tol_m,
              max_iterations, min_improvement_m, stall_iterations, solve_root, best_angles,
              best_root_t, best_root_R, power, stiffness):
    """Cyclic-Coordinate Descent (section III-C step iii, eqs. 14-16) in place on ``angles``.

    One iteration sweeps the joints from the leaves to the root (reverse topological order).
    Joint ``i`` computes eq. 14 for every goal attached to its subtree (``goal_ptr/goal_idx``,
    CSR), averages them with eq. 16 (``lambda = 1 / (depth(goal joint) - depth(i) + 1)``, the
    number of joints from ``i`` to the goal's joint, times the caller's weight; uniform when
    ``inverse_joints`` is False), attenuates by ``eta`` (eq. 15) and clamps to the limits. Its
    subtree (``sub_ptr/sub_idx``) is then rotated rigidly about the joint axis, so the cached
    positions stay current without a new forward pass (the round-off this accumulates is about
    1e-16 per update, 1e-13 m after thousands of updates; the caller recomputes the final
    residuals by a fresh forward pass). The root, if solved, takes a rigid weighted
    least-squares step last (weights ``root_weights``, attenuation ``root_eta``), which moves
    the cached frames rigidly as well.

    The residual the descent tracks (its best pose, its progress and its convergence against
    ``tol_m``) is :func:`_residual` with ``power``: the worst goal's distance (0) or the
    weighted power mean of the goal distances. ``stiffness`` (n,) pulls each joint toward its
    zero angle: its averaged step becomes ``(step - s theta) / (1 + s)`` before eq. 15's
    attenuation (``CCDSolver``'s ``stiffness``; zeros: the paper's step).

    Returns ``(iterations, best_residual, status)`` with status 0 converged, 1 iteration cap,
    2 stalled. The best pose seen (smallest residual) is left in ``best_*``.
    """
    n = angles.shape[0]
    m = goals.shape[0]
    pos = np.empty((n + 1, 3))
    rot = np.empty((n + 1, 3, 3))
    piv = np.empty((n + 1, 3))
    pts = np.empty((m, 3))
    R_step = np.empty((3, 3))
    fk_matrix(parents, order, axes, lengths, offsets, rests, has_rest, root_t, root_R, angles,
              pos, rot, piv)
    _goal_points(goal_frames, goal_offsets, pos, rot, pts)
    best = _residual(pts, goals, weights, power)
    best_angles[:] = angles
    best_root_t[:] = root_t
    best_root_R[:, :] = root_R
    if best <= tol_m:
        return 0, best, 0
    last_progress = best
    since_progress = 0
    # eq. 16's lambda of every (joint, goal) pair of the CSR, and which goals sit off their
    # frame's end point: the same for every sweep
    lams = np.empty(goal_idx.shape[0])
    for i in range(n):
        for gg in range(goal_ptr[i], goal_ptr[i + 1]):
            g = goal_idx[gg]
            lam = weights[g]
            if inverse_joints:
                lam = lam / (depth[goal_frames[g]] - depth[i] + 1)
            lams[gg] = lam
    off_goal = np.empty(m, dtype=np.bool_)
    for g in range(m):
        off_goal[g] = (goal_offsets[g, 0] != 0.0 or goal_offsets[g, 1] != 0.0
                       or goal_offsets[g, 2] != 0.0)
    for it in range(1, max_iterations + 1):
        for idx in range(n - 1, -1, -1):
            i = order[idx]
            g0 = goal_ptr[i]
            g1 = goal_ptr[i + 1]
            if g0 == g1:
                continue
            p = parents[i] + 1
            f = i + 1
            bx, by, bz = piv[f, 0], piv[f, 1], piv[f, 2]
            # the joint axis in the world: R_parent @ w_i
            ax = rot[p, 0, 0] * axes[i, 0] + rot[p, 0, 1] * axes[i, 1] + rot[p, 0, 2] * axes[i, 2]
            ay = rot[p, 1, 0] * axes[i, 0] + rot[p, 1, 1] * axes[i, 1] + rot[p, 1, 2] * axes[i, 2]
            az = rot[p, 2, 0] * axes[i, 0] + rot[p, 2, 1] * axes[i, 1] + rot[p, 2, 2] * axes[i, 2]
            num = 0.0
            den = 0.0
            for gg in range(g0, g1):
                g = goal_idx[gg]
                gf = goal_frames[g] + 1
                if off_goal[g]:
                    off = goal_offsets[g]
                    px = pos[gf, 0] + rot[gf, 0, 0] * off[0] + rot[gf, 0, 1] * off[1] \
                        + rot[gf, 0, 2] * off[2]
                    py = pos[gf, 1] + rot[gf, 1, 0] * off[0] + rot[gf, 1, 1] * off[1] \
                        + rot[gf, 1, 2] * off[2]
                    pz = pos[gf, 2] + rot[gf, 2, 0] * off[0] + rot[gf, 2, 1] * off[1] \
                        + rot[gf, 2, 2] * off[2]
                else:
                    px = pos[gf, 0]
                    py = pos[gf, 1]
                    pz = pos[gf, 2]
                dtheta, movable = ccd_step_angle(bx, by, bz, ax, ay, az, px, py, pz,
                                                 goals[g, 0], goals[g, 1], goals[g, 2])
                if not movable:
                    continue
                lam = lams[gg]
                num += lam * dtheta       # eq. 16
                den += lam
            if den <= 0.0:
                continue
            if stiffness[i] > 0.0:
                # the pull toward the zero angle, beyond the paper (CCDSolver's stiffness)
                step = (num / den - stiffness[i] * angles[i]) / (1.0 + stiffness[i])
                new = angles[i] + eta * step
            else:
                new = angles[i] + eta * num / den      # eq. 15
            if new < limits[i, 0]:
                new = limits[i, 0]
            elif new > limits[i, 1]:
                new = limits[i, 1]
            delta = new - angles[i]
            angles[i] = new
            if delta == 0.0:
                continue
            _axis_angle_matrix(ax, ay, az, delta, R_step)
            for ss in range(sub_ptr[i], sub_ptr[i + 1]):
                k = sub_idx[ss] + 1
                for frame_pt in range(2):
                    arr = pos if frame_pt == 0 else piv
                    vx = arr[k, 0] - bx
                    vy = arr[k, 1] - by
                    vz = arr[k, 2] - bz
                    arr[k, 0] = bx + R_step[0, 0] * vx + R_step[0, 1] * vy + R_step[0, 2] * vz
                    arr[k, 1] = by + R_step[1, 0] * vx + R_step[1, 1] * vy + R_step[1, 2] * vz
                    arr[k, 2] = bz + R_step[2, 0] * vx + R_step[2, 1] * vy + R_step[2, 2] * vz
                for c in range(3):
                    r0 = rot[k, 0, c]
                    r1 = rot[k, 1, c]
                    r2 = rot[k, 2, c]
                    rot[k, 0, c] = R_step[0, 0] * r0 + R_step[0, 1] * r1 + R_step[0, 2] * r2
                    rot[k, 1, c] = R_step[1, 0] * r0 + R_step[1, 1] * r1 + R_step[1, 2] * r2
                    rot[k, 2, c] = R_step[2, 0] * r0 + R_step[2, 1] * r1 + R_step[2, 2] * r2
        if solve_root:
            _goal_points(goal_frames, goal_offsets, pos, rot, pts)
            _root_step(pts, goals, root_weights, root_t, root_R, root_eta, pos, rot, piv)
        _goal_points(goal_frames, goal_offsets, pos, rot, pts)
        res = _residual(pts, goals, weights, power)
        if res < best:
            best = res
            best_angles[:] = angles
            best_root_t[:] = root_t
            best_root_R[:, :] = root_R
        if best <= tol_m:
            return it, best, 0
        if last_progress - best > min_improvement_m:
            last_progress = best
            since_progress = 0
        else:
            since_progress += 1
            if since_progress >= stall_iterations:
                return it, best, 2
    return max_iterations, best, 1


@njit(cache=True)
def ccd_descend(parents, order, axes, lengths, offsets, rests, has_rest, limits, depth,
                sub_ptr, sub_idx, goal_frames, goal_offsets, goals, weights, goal_ptr, goal_idx,
                root_weights, root_t, root_R, angles, eta, root_eta, inverse_joints, tol_m,
                max_iterations, min_improvement_m, stall_iterations, solve_root, kicks,
                best_angles, best_root_t, best_root_R, residuals, power, stiffness, first,
                first_angles, first_root_t, first_root_R, first_given):
    """:func:`ccd_solve` with the restarts of :meth:`skeleton_ik.ccd.CCDSolver.solve`.

    When a descent stalls above ``tol_m``, the joints that move an unmet goal (its joint and
    every ancestor) are kicked by the next row of ``kicks`` (``(restarts, n)``, rad) from the
    best pose so far, clamped to the limits, and the descent goes on from there; all sweeps
    count against ``max_iterations``. The best pose over all attempts (smallest residual, as
    :func:`ccd_solve` measures it with ``power``), clamped, is left in ``best_*`` and the
    distance of each goal from its point in that pose in ``residuals``.

    The first descent (from the start pose, before any kick) is recorded in ``first``
    ``(sweeps, residual, status)`` and ``first_*`` (its best pose); with ``first_given`` it is
    not run again but taken from them (the caller's same start and goals as the solve that
    recorded it: the descent is deterministic).

    Returns ``(sweeps, best residual, status of the last descent, restarts run)``.
    """
    n = angles.shape[0]
    m = goals.shape[0]
    cur = angles.copy()
    cur_t = root_t.copy()
    cur_R = root_R.copy()
    run_angles = np.empty(n)
    run_t = np.empty(3)
    run_R = np.empty((3, 3))
    keep = np.inf
    pos = np.empty((n + 1, 3))
    rot = np.empty((n + 1, 3, 3))
    piv = np.empty((n + 1, 3))
    pts = np.empty((m, 3))
    movers = np.zeros(n, dtype=np.bool_)
    remaining = max_iterations
    total = 0
    done = 0
    status = 0
    while True:
        if done == 0 and first_given:
            its, res, status = int(first[0]), first[1], int(first[2])
            run_angles[:] = first_angles
            run_t[:] = first_root_t
            run_R[:, :] = first_root_R
        else:
            its, res, status = ccd_solve(parents, order, axes, lengths, offsets, rests,
                                         has_rest, limits, depth, sub_ptr, sub_idx,
                                         goal_frames, goal_offsets, goals, weights, goal_ptr,
                                         goal_idx, root_weights, cur_t, cur_R, cur, eta,
                                         root_eta, inverse_joints, tol_m, remaining,
                                         min_improvement_m, stall_iterations, solve_root,
                                         run_angles, run_t, run_R, power, stiffness)
            if done == 0:
                first[0] = its
                first[1] = res
                first[2] = status
                first_angles[:] = run_angles
                first_root_t[:] = run_t
                first_root_R[:, :] = run_R
        total += its
        remaining -= its
        if res < keep:
            keep = res
            best_angles[:] = run_angles
            best_root_t[:] = run_t
            best_root_R[:, :] = run_R
        if status != 2 or done >= kicks.shape[0] or remaining <= 0:
            break
        # stalled in a local minimum (typically a joint pinned at a limit): kick the joints
        # that move an unmet goal and descend again from there, keeping the best pose
        fk_matrix(parents, order, axes, lengths, offsets, rests, has_rest, best_root_t,
                  best_root_R, best_angles, pos, rot, piv)
        _goal_points(goal_frames, goal_offsets, pos, rot, pts)
        movers[:] = False
        for g in range(m):
            d = math.sqrt((pts[g, 0] - goals[g, 0]) ** 2 + (pts[g, 1] - goals[g, 1]) ** 2
                          + (pts[g, 2] - goals[g, 2]) ** 2)
            if d > tol_m and weights[g] > 0.0:
                j = goal_frames[g]
                while j >= 0:
                    movers[j] = True
                    j = parents[j]
        for j in range(n):
            a = best_angles[j] + kicks[done, j] if movers[j] else best_angles[j]
            cur[j] = min(max(a, limits[j, 0]), limits[j, 1])
        cur_t[:] = best_root_t
        cur_R[:, :] = best_root_R
        done += 1
    # limits are enforced inside the loop; clamping only removes any last-ulp excursion
    for j in range(n):
        best_angles[j] = min(max(best_angles[j], limits[j, 0]), limits[j, 1])
    fk_matrix(parents, order, axes, lengths, offsets, rests, has_rest, best_root_t, best_root_R,
              best_angles, pos, rot, piv)
    _goal_points(goal_frames, goal_offsets, pos, rot, pts)
    for g in range(m):
        residuals[g] = math.sqrt((pts[g, 0] - goals[g, 0]) ** 2 + (pts[g, 1] - goals[g, 1]) ** 2
                                 + (pts[g, 2] - goals[g, 2]) ** 2)
    return total, keep, status, done
