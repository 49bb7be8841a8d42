"""A planar target's pose from undistorted normalized image points: IPPE's two poses and their
least-squares refinement.

Identification verifies every hypothesis by a refined pose, many times per frame, so the
refinement must be cheap: :func:`refine_pose` is Levenberg-Marquardt on a small rotation
(applied to the current one) and the translation, with the target's points taken about their
centroid (rotation and translation then decouple: 2-5 steps from IPPE's solution or the last
frame's pose), compiled (:mod:`lightpen.detect._jit`): a 6-parameter fit of 4-8 points costs
more in NumPy and OpenCV calls than in arithmetic (OpenCV's ``solvePnPRefineLM`` minimizes the
same sum of squares but takes 10-15 steps of about 15 us each here; a loop of
``projectPoints`` calls took 60-75 us per pose, a third of a frame's identification).
:func:`ippe_poses` gives the starting poses, IPPE's closed form compiled the same way (OpenCV's
``solvePnPGeneric`` took 40-55 us a call, a fifth of a frame's identification).
"""

from __future__ import annotations

import math

import numpy as np

from ..model.lm import LAMBDA_FACTOR
from ._jit import jit

__all__ = ["ippe_poses", "refine_pose"]


def refine_pose(
    X: np.ndarray,
    xn: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    max_iter: int = 30,
    tol: float = 1e-8,
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Refine a target2camera pose by Levenberg-Marquardt on the reprojection error.

    Gauss-Newton steps while they lower the cost, Marquardt's damping (the normal matrix's
    diagonal times lambda) when they do not.

    Parameters
    ----------
    X : ndarray of shape (K, 3)
        Points in the target frame, K >= 3.
    xn : ndarray of shape (K, 2)
        Their undistorted normalized image points.
    R : ndarray of shape (3, 3)
    t : ndarray of shape (3,)
        Starting pose (all points in front of the camera).
    max_iter : int
        Most cost evaluations.
    tol : float
        Stop when the RMS residual is below this (normalized units: 1e-8 is about 1e-4 px),
        the next Gauss-Newton step would move no point by more than this, or a step lowers the
        cost by less than 1e-4 of itself (the RMS by 5e-5 of itself). A Gauss-Newton step that
        moves no point by more than ``100 tol`` is the last one: taken without the cost
        evaluation that would confirm it.

    Returns
    -------
    (R, t, cost) or None
        The refined pose and its sum of squared residuals (normalized units); None if a point is
        behind the camera at the start or the end.
    """
    X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)
    xn = np.ascontiguousarray(xn, dtype=np.float64).reshape(-1, 2)
    R = np.ascontiguousarray(R, dtype=np.float64)
    t = np.ascontiguousarray(t, dtype=np.float64).reshape(3)
    R2, t2, cost, ok = _refine(X, xn, R, t, int(max_iter), float(tol))
    return (R2, t2, cost) if ok else None


@jit
def _rotation(w):
    """exp([w]x) (3, 3): the rotation by |w| about w (Rodrigues' formula)."""
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    out = np.eye(3)
    if th == 0.0:
        return out
    kx, ky, kz = w[0] / th, w[1] / th, w[2] / th
    c, s = math.cos(th), math.sin(th)
    v = 1.0 - c
    out[0, 0], out[0, 1], out[0, 2] = c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s
    out[1, 0], out[1, 1], out[1, 2] = ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s
    out[2, 0], out[2, 1], out[2, 2] = kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v
    return out


@jit
def _mat3_vec(A, x):
    """A x for a 3 x 3 matrix (written out: numba's ``@`` goes through BLAS with shape checks
    whose error messages cost seconds of compilation on a fresh install; so does an array
    assignment's)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]
    return out


@jit
def _mat3_mat3(A, B):
    """A B for 3 x 3 matrices (written out, as :func:`_mat3_vec`)."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return out


@jit
def _residuals(Xc, xn, R, tv, r, J):
    """Residuals r (2K,) of the pose (R, tv) on the centred points Xc and their Jacobian J
    (2K, 6) for a small rotation w (R -> exp([w]x) R) and a translation step, written in
    place. Returns the cost (inf if a point is not in front of the camera)."""
    cost = 0.0
    for i in range(len(Xc)):
        px = R[0, 0] * Xc[i, 0] + R[0, 1] * Xc[i, 1] + R[0, 2] * Xc[i, 2]
        py = R[1, 0] * Xc[i, 0] + R[1, 1] * Xc[i, 1] + R[1, 2] * Xc[i, 2]
        pz = R[2, 0] * Xc[i, 0] + R[2, 1] * Xc[i, 1] + R[2, 2] * Xc[i, 2]
        x, y, z = px + tv[0], py + tv[1], pz + tv[2]
        if not z > 0.0:
            return np.inf
        u, v = x / z, y / z
        ru, rv = u - xn[i, 0], v - xn[i, 1]
        r[2 * i], r[2 * i + 1] = ru, rv
        cost += ru * ru + rv * rv
        iz = 1.0 / z
        # d(u, v)/dP = [[1/z, 0, -u/z], [0, 1/z, -v/z]]; dP/dw = -[R Xc]x; dP/dt = I. Rows of
        # -[p]x with p = (px, py, pz): (0, pz, -py), (-pz, 0, px), (py, -px, 0).
        a2, b2 = -u * iz, -v * iz
        J[2 * i, 0] = a2 * py
        J[2 * i, 1] = iz * pz - a2 * px
        J[2 * i, 2] = -iz * py
        J[2 * i, 3], J[2 * i, 4], J[2 * i, 5] = iz, 0.0, a2
        J[2 * i + 1, 0] = -iz * pz + b2 * py
        J[2 * i + 1, 1] = -b2 * px
        J[2 * i + 1, 2] = iz * px
        J[2 * i + 1, 3], J[2 * i + 1, 4], J[2 * i + 1, 5] = 0.0, iz, b2
    return cost


@jit
def _solve(M, g, out):
    """Solve M out = g (n x n for g of n: the pose step's 6, the homography's 8) by Gaussian
    elimination with partial pivoting; False if M is singular (a zero pivot)."""
    A = M.copy()
    b = g.copy()
    n = len(g)
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        if not abs(A[p, k]) > 0.0:
            return False
        if p != k:
            for j in range(n):
                A[k, j], A[p, j] = A[p, j], A[k, j]
            b[k], b[p] = b[p], b[k]
        for i in range(k + 1, n):
            f = A[i, k] / A[k, k]
            for j in range(k, n):
                A[i, j] -= f * A[k, j]
            b[i] -= f * b[k]
    for k in range(n - 1, -1, -1):
        acc = b[k]
        for j in range(k + 1, n):
            acc -= A[k, j] * out[j]
        out[k] = acc / A[k, k]
    return True


# The damping policy of this one compiled loop, named here (lightpen.model.lm holds the policy of
# the other LM loops, with the same factor). It differs on purpose: an identification's start is
# IPPE's pose, inside the quadratic basin, so it begins as plain Gauss-Newton (no damping) and
# goes back to it as soon as damping has shrunk below _LAMBDA_BACK_TO_GN; and it stops on a
# relative decrease, the identification needing the pose to 1e-4 px, not to round-off.
_LAMBDA_FIRST = 1e-3  # the first damping, after a Gauss-Newton step that failed
_LAMBDA_BACK_TO_GN = 1e-5  # damping divided below this: plain Gauss-Newton again
_LAMBDA_GIVE_UP = 1e8  # a step damped this much that still raises the cost: at the minimum
_REL_DECREASE = 1e-4  # a step that lowers the cost by less than this share of it is the last


@jit
def _refine(X, xn, R, t, max_iter, tol):
    """:func:`refine_pose`, compiled: (R, t, cost, ok)."""
    K = len(X)
    c = np.zeros(3)
    for i in range(K):
        for j in range(3):
            c[j] += X[i, j]
    c /= K
    Xc = X - c
    tv = t + _mat3_vec(R, c)
    R = R.copy()
    r = np.empty(2 * K)
    J = np.empty((2 * K, 6))
    cost = _residuals(Xc, xn, R, tv, r, J)
    if not cost < np.inf:
        return R, t, cost, False
    r2 = np.empty(2 * K)
    J2 = np.empty((2 * K, 6))
    floor = K * tol * tol
    lam = 0.0
    JTJ = np.empty((6, 6))
    g = np.empty(6)
    M = np.empty((6, 6))
    step = np.empty(6)
    fresh = True
    for _ in range(max_iter):
        if fresh:
            for a in range(6):
                acc = 0.0
                for i in range(2 * K):
                    acc -= J[i, a] * r[i]
                g[a] = acc
                for b in range(a, 6):
                    acc = 0.0
                    for i in range(2 * K):
                        acc += J[i, a] * J[i, b]
                    JTJ[a, b] = acc
                    JTJ[b, a] = acc
            fresh = False
        for a in range(6):  # M = JTJ (a loop, not an array assignment: see _mat3_vec)
            for b in range(6):
                M[a, b] = JTJ[a, b]
        if lam != 0.0:
            for a in range(6):
                M[a, a] *= 1.0 + lam
        ok = _solve(M, g, step)
        if ok and lam == 0.0:
            move = 0.0
            for i in range(2 * K):
                acc = 0.0
                for a in range(6):
                    acc += J[i, a] * step[a]
                move = max(move, abs(acc))
            if move <= tol:
                break  # the Gauss-Newton step would move no point by more than tol: converged
            if move <= 100.0 * tol:
                # So small a step lands on the minimum to second order in its size (1e-12 for
                # 1e-6): taken without evaluating it, its cost the linear model's.
                R = _mat3_mat3(_rotation(step[:3]), R)
                tv = tv + step[3:]
                cost = max(cost - (g * step).sum(), 0.0)
                break
        if ok:
            Rn = _mat3_mat3(_rotation(step[:3]), R)
            tn = tv + step[3:]
            cost2 = _residuals(Xc, xn, Rn, tn, r2, J2)
            if cost2 <= cost:  # False for NaN and inf
                done = cost - cost2 <= _REL_DECREASE * cost or cost2 <= floor
                R, tv, cost = Rn, tn, cost2
                r, r2 = r2, r
                J, J2 = J2, J
                lam = 0.0 if lam < _LAMBDA_BACK_TO_GN else lam / LAMBDA_FACTOR
                fresh = True
                if done:
                    break
                continue
        if lam > _LAMBDA_GIVE_UP:
            break  # no step lowers the cost: at the minimum (to rounding)
        lam = _LAMBDA_FIRST if lam == 0.0 else LAMBDA_FACTOR * lam
    t_out = tv - _mat3_vec(R, c)
    for i in range(K):
        if not X[i, 0] * R[2, 0] + X[i, 1] * R[2, 1] + X[i, 2] * R[2, 2] + t_out[2] > 0.0:
            return R, t_out, cost, False
    return R, t_out, cost, True


def ippe_poses(X: np.ndarray, xn: np.ndarray, refine: bool = False):
    """The two poses of planar points seen at ``xn`` by IPPE (Collins and Bartoli,
    "Infinitesimal Plane-Based Pose Estimation", IJCV 2014), best first.

    Parameters
    ----------
    X : ndarray of shape (K, 3)
        Points in the target frame, on its plane z = 0, K >= 4, not all but one on a line
        (they would determine no homography).
    xn : ndarray of shape (K, 2)
        Their undistorted normalized image points.
    refine : bool
        The best pose refined (:func:`refine_pose`).

    Returns
    -------
    R : ndarray of shape (2, 3, 3)
    t : ndarray of shape (2, 3)
        The poses, the one of smaller reprojection error first.
    ok : bool
        False if the points determine no homography (all but at most one on a line, or a
        singular fit; then R and t are not poses), as OpenCV's IPPE gives no pose there.

    Notes
    -----
    The homography from the plane (points about their centroid) to the image, by linear least
    squares with its last element 1 on points scaled to unit mean distance (the centroid's
    image has a finite depth for points in front of the camera); its Jacobian at the centroid
    gives the two rotations in closed form (the paper's section 4), each rotation's
    translation is the linear least-squares one. Compiled: OpenCV's ``solvePnPGeneric``
    (IPPE) took 40-55 us a call here, a fifth of a frame's identification, mostly in setting
    up its arrays.
    """
    X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)
    xn = np.ascontiguousarray(xn, dtype=np.float64).reshape(-1, 2)
    R9, t, ok = _ippe(X, xn)
    R = R9.reshape(2, 3, 3)
    if ok and refine:
        # (Called from here, not from _ippe: compiled into it, the refinement's code is
        # optimized again with it, seconds more of compilation on a fresh install.)
        R2, t2, _, fit = _refine(X, xn, R[0], t[0], 30, 1e-8)
        if fit:
            R[0], t[0] = R2, t2
    return R, t, ok


@jit
def _line_and_one(X, extent):
    """All the plane points X (K, 3) but at most one on one line (to 1e-9 of ``extent``):
    then they determine no homography (OpenCV's IPPE gives no pose for them either)."""
    K = len(X)
    for i in range(K):
        for j in range(i + 1, K):
            dx, dy = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1]
            limit = 1e-9 * extent * math.sqrt(dx * dx + dy * dy)
            on = 0
            for k in range(K):
                if abs(dx * (X[k, 1] - X[i, 1]) - dy * (X[k, 0] - X[i, 0])) <= limit:
                    on += 1
            if on >= K - 1:
                return True
    return False


@jit
def _ippe(X, xn):
    """:func:`ippe_poses`, compiled: (R (2, 9): the two rotations row by row, t (2, 3), ok)."""
    K = len(X)
    Rs = np.zeros((2, 9))  # (2, 3, 3) row-major: a 3-d array costs numba more to compile
    ts = np.zeros((2, 3))
    mx = my = ux = uy = 0.0
    for i in range(K):
        mx += X[i, 0]
        my += X[i, 1]
        ux += xn[i, 0]
        uy += xn[i, 1]
    mx, my, ux, uy = mx / K, my / K, ux / K, uy / K
    so = si = 0.0
    for i in range(K):
        so += math.sqrt((X[i, 0] - mx) * (X[i, 0] - mx) + (X[i, 1] - my) * (X[i, 1] - my))
        si += math.sqrt((xn[i, 0] - ux) * (xn[i, 0] - ux) + (xn[i, 1] - uy) * (xn[i, 1] - uy))
    if not (so > 0.0 and si > 0.0) or _line_and_one(X, so / K):
        return Rs, ts, False
    so, si = K / so, K / si  # scale to unit mean distance
    # The homography (h22 = 1) from the scaled plane points to the scaled image points: the
    # normal equations of its 8 unknowns.
    M = np.zeros((8, 8))
    g = np.zeros(8)
    row = np.zeros(8)
    for i in range(K):
        a, b = (X[i, 0] - mx) * so, (X[i, 1] - my) * so
        u, v = (xn[i, 0] - ux) * si, (xn[i, 1] - uy) * si
        for e in range(2):
            for k in range(8):
                row[k] = 0.0
            w = u if e == 0 else v
            row[3 * e], row[3 * e + 1], row[3 * e + 2] = a, b, 1.0
            row[6], row[7] = -a * w, -b * w
            for p in range(8):
                g[p] += row[p] * w
                for q in range(8):
                    M[p, q] += row[p] * row[q]
    h = np.empty(8)
    if not _solve(M, g, h):
        return Rs, ts, False
    # Back to the centred plane (x so) and the image (/ si, + the image centroid).
    H = np.empty((3, 3))
    for j in range(3):
        f = so if j < 2 else 1.0
        h0, h1, h2 = h[j], h[3 + j], (h[6 + j] if j < 2 else 1.0)
        H[0, j] = (h0 / si + ux * h2) * f
        H[1, j] = (h1 / si + uy * h2) * f
        H[2, j] = h2 * f
    # The Jacobian of the homography at the centroid (H22 = 1) and its image v.
    j00, j01 = H[0, 0] - H[2, 0] * H[0, 2], H[0, 1] - H[2, 1] * H[0, 2]
    j10, j11 = H[1, 0] - H[2, 0] * H[1, 2], H[1, 1] - H[2, 1] * H[1, 2]
    v0, v1 = H[0, 2], H[1, 2]
    # Rv: the rotation taking the optical axis onto the ray through v.
    Rv = np.zeros((3, 3))
    Rv[0, 0] = Rv[1, 1] = Rv[2, 2] = 1.0
    tn = math.sqrt(v0 * v0 + v1 * v1)
    if tn > 1e-15:
        sn = math.sqrt(tn * tn + 1.0)
        cos_t, sin_t = 1.0 / sn, tn / sn
        kx, ky = v0 / tn, v1 / tn  # [k]x = [[0, 0, kx], [0, 0, ky], [-kx, -ky, 0]]
        Rv[0, 0], Rv[0, 1], Rv[0, 2] = (
            1.0 - (1.0 - cos_t) * kx * kx,
            -(1.0 - cos_t) * kx * ky,
            sin_t * kx,
        )
        Rv[1, 0], Rv[1, 1], Rv[1, 2] = (
            -(1.0 - cos_t) * kx * ky,
            1.0 - (1.0 - cos_t) * ky * ky,
            sin_t * ky,
        )
        Rv[2, 0], Rv[2, 1], Rv[2, 2] = -sin_t * kx, -sin_t * ky, cos_t
    # B = [I, -v] Rv[:, :2]; A = B^-1 J; gamma its largest singular value.
    b00, b01 = Rv[0, 0] - v0 * Rv[2, 0], Rv[0, 1] - v0 * Rv[2, 1]
    b10, b11 = Rv[1, 0] - v1 * Rv[2, 0], Rv[1, 1] - v1 * Rv[2, 1]
    dt = b00 * b11 - b01 * b10
    if not abs(dt) > 0.0:
        return Rs, ts, False
    i00, i01, i10, i11 = b11 / dt, -b01 / dt, -b10 / dt, b00 / dt
    a00, a01 = i00 * j00 + i01 * j10, i00 * j01 + i01 * j11
    a10, a11 = i10 * j00 + i11 * j10, i10 * j01 + i11 * j11
    p00, p01, p11 = a00 * a00 + a01 * a01, a00 * a10 + a01 * a11, a10 * a10 + a11 * a11
    gamma = math.sqrt(0.5 * (p00 + p11 + math.sqrt((p00 - p11) * (p00 - p11) + 4.0 * p01 * p01)))
    if not gamma > 0.0:
        return Rs, ts, False
    r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
    # The third row (b0, b1) and column (c0, c1, a) completing the 2 x 2 block to a rotation.
    h00 = 1.0 - r00 * r00 - r10 * r10
    h01 = -r00 * r01 - r10 * r11
    h11 = 1.0 - r01 * r01 - r11 * r11
    bb0, bb1 = math.sqrt(max(h00, 0.0)), math.sqrt(max(h11, 0.0))
    if h01 < 0.0:
        bb1 = -bb1
    c0 = r10 * bb1 - bb0 * r11
    c1 = bb0 * r01 - r00 * bb1
    aa = r00 * r11 - r10 * r01
    err = np.zeros(2)
    P = np.empty((3, 3))
    for s in range(2):
        sg = 1.0 if s == 0 else -1.0
        P[0, 0], P[0, 1], P[0, 2] = r00, r01, sg * c0
        P[1, 0], P[1, 1], P[1, 2] = r10, r11, sg * c1
        P[2, 0], P[2, 1], P[2, 2] = sg * bb0, sg * bb1, aa
        R = _mat3_mat3(Rv, P)
        # Translation of the centred points: linear least squares of x (P z + tz) = P x + tx
        # and y (P z + tz) = P y + ty.
        n00 = n11 = float(K)
        n02 = n12 = n22 = 0.0
        q0 = q1 = q2 = 0.0
        for i in range(K):
            a, b = X[i, 0] - mx, X[i, 1] - my
            px = R[0, 0] * a + R[0, 1] * b
            py = R[1, 0] * a + R[1, 1] * b
            pz = R[2, 0] * a + R[2, 1] * b
            x, y = xn[i, 0], xn[i, 1]
            n02 -= x
            n12 -= y
            n22 += x * x + y * y
            e0, e1 = x * pz - px, y * pz - py  # rows (1, 0, -x) and (0, 1, -y)
            q0 += e0
            q1 += e1
            q2 -= x * e0 + y * e1
        # Solve [[n00, 0, n02], [0, n11, n12], [n02, n12, n22]] t = q (by elimination).
        d = n22 - n02 * n02 / n00 - n12 * n12 / n11
        if not abs(d) > 0.0:
            return Rs, ts, False
        tz = (q2 - n02 * q0 / n00 - n12 * q1 / n11) / d
        tx = (q0 - n02 * tz) / n00
        ty = (q1 - n12 * tz) / n11
        e = 0.0
        for i in range(K):
            a, b = X[i, 0] - mx, X[i, 1] - my
            zz = R[2, 0] * a + R[2, 1] * b + tz
            du = (R[0, 0] * a + R[0, 1] * b + tx) / zz - xn[i, 0]
            dv = (R[1, 0] * a + R[1, 1] * b + ty) / zz - xn[i, 1]
            e += du * du + dv * dv
        err[s] = e
        for p in range(3):
            for q in range(3):
                Rs[s, 3 * p + q] = R[p, q]
        # Back to the target's origin: t = t_c - R m.
        ts[s, 0] = tx - R[0, 0] * mx - R[0, 1] * my
        ts[s, 1] = ty - R[1, 0] * mx - R[1, 1] * my
        ts[s, 2] = tz - R[2, 0] * mx - R[2, 1] * my
    if err[1] < err[0]:  # best first (False for NaN: the order as computed)
        for p in range(3):
            ts[0, p], ts[1, p] = ts[1, p], ts[0, p]
            for q in range(3):
                Rs[0, 3 * p + q], Rs[1, 3 * p + q] = Rs[1, 3 * p + q], Rs[0, 3 * p + q]
    return Rs, ts, True
