"""Sub-pixel centre of one spot: weighted centroid, or a fitted spot model.

All functions work on a small patch (uint8, uint16 or float64, background not yet removed) in
the patch's own pixel coordinates (x = column, y = row; origin at the centre of the patch's
top-left pixel).

* :func:`batch_moments`: background-subtracted intensity-weighted centroid over a region (the
  spot's above-threshold pixels grown by a margin that holds the PSF tails), its flux and
  second moments, for all the spots of a frame at once. Centroid weights are not clipped at
  zero, so background noise does not bias it.
* :func:`fit_gauss`: least-squares fit of an elliptical Gaussian plus a constant background.
* :func:`fit_disc`: least-squares fit of a uniform ellipse with a Gaussian-blurred edge (an LED
  disc seen at an angle, blurred by the lens) plus a constant background.

The fits are the maximum-likelihood centre under read-noise-limited (constant variance) noise,
with saturated pixels left out (a clipped pixel only says "at least this bright"). They are
written with SciPy's ``least_squares``: no library fits these spot models.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.special import ndtr

__all__ = [
    "ring_background",
    "batch_moments",
    "fit_gauss",
    "fit_disc",
    "fit_discs",
    "disc_model",
]


def ring_background(patch: np.ndarray) -> float:
    """Median of the patch's outermost ring of pixels (the local background level)."""
    ring = np.concatenate([patch[0], patch[-1], patch[1:-1, 0], patch[1:-1, -1]])
    ring.sort()
    n = len(ring)
    return 0.5 * (float(ring[(n - 1) // 2]) + float(ring[n // 2]))


_POWERS: dict = {}


def _powers(n: int) -> np.ndarray:
    """Pixel coordinates 0 .. n - 1 and their powers, shape (n, 3): columns 1, i, i^2."""
    if n not in _POWERS:
        i = np.arange(n, dtype=np.float64)
        _POWERS[n] = np.stack([np.ones(n), i, i * i], axis=1)
    return _POWERS[n]


def batch_moments(
    patches: np.ndarray, regions: np.ndarray, background: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Background-subtracted centroid, flux and second moments of many spots at once.

    Parameters
    ----------
    patches : ndarray of shape (K, h, w)
        float64 or integer pixel values, one spot per patch (zero-padded to a common size);
        any strides (a transposed view of patches laid side by side will do).
    regions : ndarray of shape (K, h, w), uint8 (0 or 1) or bool
        Pixels that take part (none in the padding).
    background : ndarray of shape (K,)

    Returns
    -------
    x, y : ndarray of shape (K,)
        Centroids with weights ``patch - background`` (not clipped at zero, so background noise
        does not bias them), patch pixels; NaN where the flux is not positive.
    flux : ndarray of shape (K,)
        Background-subtracted sums over the regions.
    cxx, cxy, cyy : ndarray of shape (K,)
        Second central moments about (x, y) with weights clipped at zero, px^2; NaN where the
        flux is not positive.

    Notes
    -----
    Each set of weights is read once, by a matrix product with the columns 1, x (and x^2): it
    gives the row sums of ``w x^a``; a second, small product with 1, y (and y^2) gives every
    sum ``w x^a y^b`` of a spot. Integer pixels less a half-integer background (a median) are
    exact in float64, and so are these sums in any order of summation: the centres do not
    depend on how the sums are grouped.
    """
    K, h, w = patches.shape
    X, Y = _powers(w), _powers(h)
    W = patches - background[:, None, None]  # float64
    W *= regions
    M = np.swapaxes(W @ X[:, :2], 1, 2) @ Y[:, :2]  # (K, 2, 2): [a, b] = sum W x^a y^b
    flux = M[:, 0, 0]
    # NaN instead of a non-positive flux: NaN centres without a division warning (cheaper
    # than silencing it with np.errstate on these few values).
    f = np.where(flux > 0, flux, np.nan)
    x, y = M[:, 1, 0] / f, M[:, 0, 1] / f
    np.maximum(W, 0.0, out=W)
    M = np.swapaxes(W @ X, 1, 2) @ Y  # (K, 3, 3), clipped weights
    s = np.where(flux > 0, M[:, 0, 0], np.nan)  # clipped sum >= flux: positive where it is
    mx, my = M[:, 1, 0] / s, M[:, 0, 1] / s
    # Central moments about (x, y), not about the clipped weights' own centroid.
    cxx = M[:, 2, 0] / s - 2.0 * x * mx + x * x
    cyy = M[:, 0, 2] / s - 2.0 * y * my + y * y
    cxy = M[:, 1, 1] / s - x * my - y * mx + x * y
    return x, y, flux, cxx, cxy, cyy


def _grid(patch):
    h, w = patch.shape
    gy, gx = np.mgrid[0:h, 0:w]
    return gx.astype(np.float64), gy.astype(np.float64)


def fit_gauss(
    patch: np.ndarray,
    valid: np.ndarray,
    x0: float,
    y0: float,
    background: float,
    moments: tuple[float, float, float],
) -> tuple[float, float, bool]:
    """Fit ``b + a exp(-|L (p - c)|^2 / 2)`` (L lower triangular) to the valid pixels.

    Parameters
    ----------
    patch : ndarray of shape (h, w)
    valid : ndarray of shape (h, w), bool
        Pixels used (not saturated).
    x0, y0, background : float
        Starting centre and background.
    moments : tuple of float
        Starting second moments (cxx, cxy, cyy), px^2.

    Returns
    -------
    x, y : float
        Fitted centre (the start if the fit fails).
    ok : bool
        The fit converged to a centre within the patch.
    """
    gx, gy = _grid(patch)
    X, Y, Z = gx[valid], gy[valid], patch[valid]
    C = _start_cov(moments, 0.0)
    L = np.linalg.cholesky(np.linalg.inv(C))
    amp = float(patch.max() - background)
    p0 = np.array([x0, y0, amp, background, np.log(L[0, 0]), L[1, 0], np.log(L[1, 1])])

    def model(p):
        dx, dy = X - p[0], Y - p[1]
        l11, l21, l22 = np.exp(p[4]), p[5], np.exp(p[6])
        u, v = l11 * dx, l21 * dx + l22 * dy
        return p[3] + p[2] * np.exp(-0.5 * (u * u + v * v))

    return _solve(lambda p: model(p) - Z, p0, patch.shape, x0, y0)


def fit_disc(
    patch: np.ndarray,
    valid: np.ndarray,
    x0: float,
    y0: float,
    background: float,
    moments: tuple[float, float, float],
    sigma0: float = 1.0,
) -> tuple[float, float, bool]:
    """Fit a uniform ellipse with a Gaussian-blurred edge plus a constant background.

    The model is ``b + a Phi((1 - rho) / |grad rho| / s)`` with ``rho = |M (p - c)|``,
    M upper triangular (the ellipse ``rho <= 1``), Phi the normal CDF and ``s`` the edge blur
    (PSF and pixel integration together): the straight-edge profile of a blurred disc, exact to
    first order in the edge's curvature. Arguments and returns as :func:`fit_gauss`; one spot
    of :func:`fit_discs`.
    """
    x, y, ok = fit_discs(
        patch[None],
        valid[None],
        np.array([x0], dtype=np.float64),
        np.array([y0], dtype=np.float64),
        np.array([background], dtype=np.float64),
        np.array([moments], dtype=np.float64),
        sigma0,
    )
    return float(x[0]), float(y[0]), bool(ok[0])


def fit_discs(
    patches: np.ndarray,
    valid: np.ndarray,
    x0: np.ndarray,
    y0: np.ndarray,
    background: np.ndarray,
    moments: np.ndarray,
    sigma0: float = 1.0,
    sizes: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`fit_disc` for many spots at once: one Levenberg-Marquardt over all of them.

    Each spot takes the steps it would take alone (its own damping, acceptance and
    convergence); only the sums of its normal equations may be grouped differently.

    Parameters
    ----------
    patches : ndarray of shape (K, h, w)
        float64 or integer pixel values, one spot per patch (padded to a common size); any
        strides.
    valid : ndarray of shape (K, h, w), bool
        Pixels used (not saturated; none in the padding).
    x0, y0, background : ndarray of shape (K,)
        Starting centres and backgrounds.
    moments : ndarray of shape (K, 3)
        Starting second moments (cxx, cxy, cyy), px^2.
    sigma0 : float
        Starting edge blur, px.
    sizes : ndarray of shape (K, 2), optional
        Each patch's own (h, w) within the padded size (default: all (h, w)); a fitted centre
        outside it counts as a failed fit.

    Returns
    -------
    x, y : ndarray of shape (K,)
        Fitted centres (the start where the fit fails).
    ok : ndarray of shape (K,), bool
        The fit converged to a centre within the patch.
    """
    K, h, w = patches.shape
    x0 = np.asarray(x0, dtype=np.float64)
    y0 = np.asarray(y0, dtype=np.float64)
    if K == 0:
        return x0.copy(), y0.copy(), np.zeros(0, bool)
    bg = np.asarray(background, dtype=np.float64)
    s0 = max(float(sigma0), 0.3)
    # Starting ellipse from the second moments less the blur's (as fit_gauss, spot by spot).
    mom = np.asarray(moments, dtype=np.float64)
    C = np.stack([mom[:, 0], mom[:, 1], mom[:, 1], mom[:, 2]], axis=1).reshape(K, 2, 2)
    C = C - s0 * s0 * np.eye(2)
    evals, evecs = np.linalg.eigh(C)
    C = (evecs * np.maximum(evals, 0.25)[:, None, :]) @ evecs.transpose(0, 2, 1)
    # A uniform ellipse {A w : |w| <= 1} has second moments A A^T / 4.
    L = np.linalg.cholesky(np.linalg.inv(4.0 * C))  # M = L^T upper triangular, M^T M = Q
    amp = patches.max(axis=(1, 2)).astype(np.float64) - bg
    p0 = np.column_stack(
        [x0, y0, amp, bg, np.log(L[:, 0, 0]), L[:, 1, 0], np.log(L[:, 1, 1]),
         np.full(K, np.log(s0))]
    )  # fmt: skip
    # The valid pixels of each spot in row-major order, padded to a common count (the padding
    # repeats the spot's first pixel, with weight 0).
    k, py, px = np.nonzero(valid)
    counts = np.bincount(k, minlength=K)
    n = max(int(counts.max()), 1)
    starts = np.cumsum(counts) - counts
    rank = np.arange(len(k)) - np.repeat(starts, counts)
    first = np.minimum(starts, max(len(k) - 1, 0))
    XY1 = np.ones((K, 3, n))
    Z = np.zeros((K, n))
    W = np.zeros((K, n))
    if len(k):
        has, f = counts > 0, first[counts > 0]
        XY1[has, 0] = px[f][:, None]
        XY1[has, 1] = py[f][:, None]
        Z[has] = patches[k[f], py[f], px[f]][:, None]
        XY1[k, 0, rank] = px
        XY1[k, 1, rank] = py
        Z[k, rank] = patches[k, py, px]
        W[k, rank] = 1.0
    p, converged = _disc_levenberg_marquardt(XY1, Z, W, p0, max_nfev=50 * 8)
    if sizes is None:
        sizes = np.tile([h, w], (K, 1))
    x, y = p[:, 0], p[:, 1]
    ok = (
        converged
        & np.isfinite(p).all(axis=1)
        & (x >= 0) & (x <= sizes[:, 1] - 1) & (y >= 0) & (y <= sizes[:, 0] - 1)
    )  # fmt: skip
    return np.where(ok, x, x0), np.where(ok, y, y0), ok


def disc_model(X: np.ndarray, Y: np.ndarray, Z: np.ndarray):
    """Residual and analytic Jacobian of :func:`fit_disc`'s model at pixels (X, Y) of values Z.

    Parameters ``p`` = (cx, cy, a, b, log m11, m12, log m22, log s). With u = pixel - c,
    w = M u, rho = |w|, v = M^T w (so that grad rho = v / rho) and G = |v| / rho, the model is
    ``b + a Phi(z)`` with ``z = (1 - rho) / (G s)``; for each of c, m11, m12, m22 the
    derivative of z is ``-(d rho + dist dG) / (G s)``, ``d rho = w . dw / rho``,
    ``dG = v . dv / (|v| rho) - G d rho / rho``, ``dv = dM^T w + M^T dw`` (hand-derived; the
    Jacobian replaces 9 model evaluations per step by one, and is checked against finite
    differences in the tests). One spot of what :func:`fit_discs` evaluates.

    Returns
    -------
    fun, jac : callable
        ``fun(p)`` of shape (n,), ``jac(p)`` of shape (n, 8).
    """
    XY1 = np.stack([X, Y, np.ones(len(X))])[None].astype(np.float64)
    Zb = np.asarray(Z, dtype=np.float64)[None]
    W = np.ones_like(Zb)

    def fun(p):
        return _disc_residual(np.asarray(p, dtype=np.float64)[None], XY1, Zb, W)[0][0]

    def jac(p):
        p = np.asarray(p, dtype=np.float64)[None]
        _, terms = _disc_residual(p, XY1, Zb, W)
        with np.errstate(divide="ignore", invalid="ignore"):  # |v| = 0: set to 0 below
            J = _disc_jacobian(terms, W)[:, 0]
        return (J * _disc_scale(p)[0][:, None]).T

    return fun, jac


_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def _disc_residual(
    p: np.ndarray, XY1: np.ndarray, Z: np.ndarray, W: np.ndarray, T: np.ndarray | None = None
):
    """Residuals of K spots' disc models, shape (K, n) (zero where ``W`` is), and the terms
    their Jacobian reuses.

    ``p`` (K, 8) as :func:`disc_model`; ``XY1`` (K, 3, n): each spot's pixel columns, rows and
    ones; ``Z``, ``W`` (K, n): pixel values and weights (1, or 0 in the padding); ``T`` (6, K,
    n): room for the six terms linear in the pixel position (u, w = M u and v = M^T w), all
    from one matrix product with ``XY1``. Each term is a contiguous (K, n) block (NumPy is
    twice as fast on those as on rows of a (K, 6, n) array). The normal CDF is computed once,
    for the residual and the Jacobian.
    """
    K, n = Z.shape
    cx, cy = p[:, 0], p[:, 1]
    m11, m12, m22 = np.exp(p[:, 4]), p[:, 5], np.exp(p[:, 6])
    one, zero = np.ones(K), np.zeros(K)
    ox, oy = m11 * cx + m12 * cy, m22 * cy  # w = M (pixel) - (ox, oy)
    q12, q22 = m11 * m12, m12 * m12 + m22 * m22  # M^T M = [[m11^2, q12], [q12, q22]]
    B = np.stack(
        [one, zero, -cx,
         zero, one, -cy,
         m11, m12, -ox,
         zero, m22, -oy,
         m11 * m11, q12, -m11 * ox,
         q12, q22, -(m12 * ox + m22 * oy)],
        axis=1,
    ).reshape(K, 6, 3)  # fmt: skip
    if T is None:
        T = np.empty((6, K, n))
    np.matmul(B, XY1, out=T.transpose(1, 0, 2))  # ux, uy, wx, wy, vx, vy
    rho = np.multiply(T[2], T[2])
    rho += np.square(T[3])
    np.sqrt(rho, out=rho)
    rho += 1e-12
    nv = np.multiply(T[4], T[4])
    nv += np.square(T[5])
    np.sqrt(nv, out=nv)  # |v|
    G = np.divide(nv, rho)
    G += 1e-12
    dist = np.subtract(1.0, rho)
    dist /= G
    z = dist / np.exp(p[:, 7:8])
    phi = ndtr(z)
    r = phi * p[:, 2:3]
    r += p[:, 3:4]
    r -= Z
    r *= W
    return r, (T, rho, nv, G, dist, z, phi, m11, m12, m22)


def _disc_scale(p: np.ndarray) -> np.ndarray:
    """Factors, shape (K, 8), turning :func:`_disc_jacobian`'s rows into the Jacobian's."""
    c = -p[:, 2] * _INV_SQRT_2PI  # d model / d z = c gauss
    m11, m22, s = np.exp(p[:, 4]), np.exp(p[:, 6]), np.exp(p[:, 7])
    cs, one = c / s, np.ones(len(p))
    return np.stack([cs, cs, one, one, cs * m11, cs, cs * m22, c], axis=1)


def _disc_jacobian(terms, W: np.ndarray, J: np.ndarray | None = None) -> np.ndarray:
    """The disc models' Jacobians (see :func:`disc_model`) up to a factor per row and spot
    (:func:`_disc_scale`), shape (8, K, n) (written in ``J`` if given): a contiguous (K, n)
    block per parameter, zero in the padding.

    Spot-wide factors (amplitude, blur, m11, m22) are left to the 8 x 8 normal equations, and
    the sums over per-pixel terms with per-spot coefficients are done by a small matrix
    product: fewer passes over the pixels.
    """
    T, rho, nv, G, dist, z, phi, m11, m12, m22 = terms
    K, n = rho.shape
    if J is None:
        J = np.empty((8, K, n))
    q = np.multiply(z, z)
    q *= -0.5
    np.exp(q, out=q)
    q *= W  # gauss, zero in the padding
    np.multiply(q, z, out=J[7])
    np.multiply(phi, W, out=J[2])
    J[3] = W
    q /= G  # alpha (up to the spot's factor)
    # beta = alpha (1 - dist G / rho) / rho = alpha (2 rho - 1) / rho^2, as dist G = 1 - rho.
    inv = np.reciprocal(rho)
    beta = np.subtract(2.0, inv)
    beta *= inv
    beta *= q
    # gamma = alpha dist / (|v| rho); at the ellipse's very centre v = 0 (and the profile is
    # flat there): no gradient.
    gamma = np.multiply(q, dist)
    gamma /= np.multiply(nv, rho, out=inv)
    if not nv.all():
        gamma[nv == 0] = 0.0
    R = np.empty((4, K, n))
    np.multiply(beta, T[2], out=R[0])  # beta w
    np.multiply(beta, T[3], out=R[1])
    np.multiply(gamma, T[4], out=R[2])  # gamma v
    np.multiply(gamma, T[5], out=R[3])
    # k = beta w + M gamma v; d/dc = -M^T k.
    zero, one = np.zeros(K), np.ones(K)
    q12, q22 = m11 * m12, m12 * m12 + m22 * m22
    Ck = np.stack(
        [-m11, zero, -m11 * m11, -q12,
         -m12, -m22, -q12, -q22,
         one, zero, m11, m12,
         zero, one, zero, m22],
        axis=1,
    ).reshape(K, 4, 4)  # fmt: skip
    Rk = R.transpose(1, 0, 2)
    np.matmul(Ck[:, :2], Rk, out=J[:2].transpose(1, 0, 2))  # d/dcx, d/dcy
    k = np.empty((2, K, n))
    np.matmul(Ck[:, 2:], Rk, out=k.transpose(1, 0, 2))
    # d/dm11 = m11 (ux k1 + gamma vx wx), d/dm12 = uy k1 + gamma vy wx,
    # d/dm22 = m22 (uy k2 + gamma vy wy); m11 and m22 left to the scale.
    tmp = np.multiply(R[2], T[2])
    np.multiply(T[0], k[0], out=J[4])
    J[4] += tmp
    np.multiply(R[3], T[2], out=tmp)
    np.multiply(T[1], k[0], out=J[5])
    J[5] += tmp
    np.multiply(R[3], T[3], out=tmp)
    np.multiply(T[1], k[1], out=J[6])
    J[6] += tmp
    return J


def _disc_levenberg_marquardt(
    XY1: np.ndarray,
    Z: np.ndarray,
    W: np.ndarray,
    p0: np.ndarray,
    max_nfev: int,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimize each spot's ``|r|^2`` (:func:`_disc_residual`) by Levenberg-Marquardt with the
    analytic Jacobian, all spots at once.

    Marquardt's damping of the normal equations' diagonal (the parameters scaled by the
    Jacobian's column norms, as ``least_squares(x_scale="jac")``), and MINPACK's tests:
    converged when a step lowers the cost by less than ``ftol`` of itself or moves the scaled
    parameters by less than ``xtol`` of their norm. Each spot has its own damping, accepts or
    rejects its own steps and stops on its own, as it would alone; a round evaluates one trial
    step of every spot still going, and the Jacobians of those whose step was accepted.
    Written by hand because SciPy's ``least_squares`` has no batched mode and costs more per
    call (input checks, MINPACK's QR of the n x 8 Jacobian) than a spot's whole fit.

    Parameters
    ----------
    XY1 : ndarray of shape (K, 3, n)
    Z, W : ndarray of shape (K, n)
        As :func:`_disc_residual`.
    p0 : ndarray of shape (K, 8)
    max_nfev : int
        Residual evaluations allowed per spot.

    Returns
    -------
    p : ndarray of shape (K, 8)
    converged : ndarray of shape (K,), bool
    """
    K, n = Z.shape
    p_out = np.array(p0, dtype=np.float64)
    converged = np.zeros(K, bool)
    T_all, J_all = np.empty((6, K, n)), np.empty((8, K, n))  # reused by every round
    diag = np.arange(8)
    with np.errstate(all="ignore"):  # non-finite trial steps are rejected by their cost
        r, terms = _disc_residual(p_out, XY1, Z, W, T_all)
        cost = np.einsum("kn,kn->k", r, r)
        live = np.flatnonzero(np.isfinite(cost))  # the others fail at their start
        p = p_out[live]
        if len(live) < K:
            XY1, Z, W, r, cost = XY1[live], Z[live], W[live], r[live], cost[live]
            terms = _disc_residual(p, XY1, Z, W, T_all[:, : len(live)])[1]
        Kl = len(live)
        need = np.ones(Kl, bool)  # spots needing the Jacobian at p
        A, g, scale = np.empty((Kl, 8, 8)), np.empty((Kl, 8, 1)), np.empty((Kl, 8))
        nfev, lam = np.ones(Kl, int), np.full(Kl, 1e-3)
        while len(live):
            if need.any():
                if need.all():
                    pn, rn = p, r
                    Jn = _disc_jacobian(terms, W, J_all[:, : len(live)])
                else:  # after a rejected step (rare): the others only
                    pn, rn = p[need], r[need]
                    tn = tuple(t[:, need] if t.ndim == 3 else t[need] for t in terms)
                    Jn = _disc_jacobian(tn, W[need])
                D = _disc_scale(pn)
                Jk = Jn.transpose(1, 0, 2)
                An = Jk @ Jn.transpose(1, 2, 0)
                An *= D[:, :, None]
                An *= D[:, None, :]
                gn = Jk @ rn[:, :, None]
                gn *= -D[:, :, None]
                A[need], g[need] = An, gn
                scale[need] = np.sqrt(np.maximum(An[:, diag, diag], 1e-300))
            M = A.copy()
            M[:, diag, diag] *= 1.0 + lam[:, None]
            step, solved = _solve_normal(M, g)
            p2 = p + step
            r2, terms2 = _disc_residual(p2, XY1, Z, W, T_all[:, : len(live)])
            nfev += 1
            cost2 = np.einsum("kn,kn->k", r2, r2)
            accept = solved & (cost2 <= cost)  # False for NaN
            small_step = np.linalg.norm(scale * step, axis=1) <= xtol * np.linalg.norm(
                scale * p2, axis=1
            )
            small_gain = cost - cost2 <= ftol * cost
            lam = np.where(accept, np.maximum(lam / 10.0, 1e-12), lam * 10.0)
            # Stopped: converged (a small step or gain), no step lowers the cost (at the
            # minimum: converged), or out of evaluations (not converged).
            done_conv = (accept & (small_step | small_gain)) | (~accept & (lam > 1e12))
            done = done_conv | (nfev >= max_nfev)
            p = np.where(accept[:, None], p2, p)
            cost = np.where(accept, cost2, cost)
            # The residuals and terms are needed only where the step was accepted (for the
            # Jacobian there); a rejected spot keeps its normal equations.
            r, terms, need = r2, terms2, accept
            if done.any():
                p_out[live[done]] = p[done]
                converged[live[done]] = done_conv[done]
                keep = ~done
                live = live[keep]
                if not len(live):
                    break
                XY1, Z, W, r, p, cost = XY1[keep], Z[keep], W[keep], r[keep], p[keep], cost[keep]
                A, g, scale, nfev, lam = A[keep], g[keep], scale[keep], nfev[keep], lam[keep]
                need = need[keep]
                if need.any():  # the kept spots' terms, moved to the front of the buffers
                    terms = tuple(_front(t, keep, T_all) if t.ndim == 3 else t[keep] for t in terms)
    return p_out, converged


def _front(T: np.ndarray, keep: np.ndarray, buf: np.ndarray) -> np.ndarray:
    """``T[:, keep]`` (T a view of ``buf``'s first spots) written back at the front of
    ``buf``."""
    m = int(keep.sum())
    buf[:, :m] = T[:, keep]
    return buf[:, :m]


def _solve_normal(M: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steps ``M^-1 g`` of K 8 x 8 systems, shape (K, 8), and whether each was solved; a
    singular batch falls back to OpenCV's LU spot by spot (which flags the singular ones)."""
    try:
        return np.linalg.solve(M, g)[:, :, 0], np.ones(len(M), bool)
    except np.linalg.LinAlgError:
        step, solved = np.zeros((len(M), 8)), np.zeros(len(M), bool)
        for i in range(len(M)):
            ok, x = cv2.solve(M[i], g[i], flags=cv2.DECOMP_LU)
            step[i], solved[i] = x.ravel(), ok
        return step, solved


def _start_cov(moments, blur: float) -> np.ndarray:
    cxx, cxy, cyy = moments
    C = np.array([[cxx, cxy], [cxy, cyy]]) - blur * blur * np.eye(2)
    evals, evecs = np.linalg.eigh(C)
    evals = np.maximum(evals, 0.25)
    return evecs @ np.diag(evals) @ evecs.T


def _solve(residual, p0, shape, x0, y0):
    try:
        res = least_squares(residual, p0, method="lm", x_scale="jac", max_nfev=50 * len(p0))
    except (ValueError, np.linalg.LinAlgError):
        return x0, y0, False
    return _checked(res.x, bool(res.success), shape, x0, y0)


def _checked(p, ok: bool, shape, x0, y0) -> tuple[float, float, bool]:
    """The fitted centre if the fit converged to a finite centre within the patch, else the
    start (x0, y0) and False."""
    x, y = float(p[0]), float(p[1])
    h, w = shape
    ok = ok and bool(np.all(np.isfinite(p))) and 0 <= x <= w - 1 and 0 <= y <= h - 1
    return (x, y, True) if ok else (x0, y0, False)
