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
    first order in the edge's curvature. Arguments and returns as :func:`fit_gauss`.
    """
    gx, gy = _grid(patch)
    X, Y, Z = gx[valid], gy[valid], patch[valid]
    s0 = max(float(sigma0), 0.3)
    C = _start_cov(moments, s0)
    # A uniform ellipse {A w : |w| <= 1} has second moments A A^T / 4.
    Q = np.linalg.inv(4.0 * C)  # M^T M
    M = np.linalg.cholesky(Q).T  # upper triangular, M^T M = Q
    amp = float(patch.max() - background)
    p0 = np.array([x0, y0, amp, background, np.log(M[0, 0]), M[0, 1], np.log(M[1, 1]), np.log(s0)])

    fun, jac = disc_model(X, Y, Z)
    p, ok = _levenberg_marquardt(fun, jac, p0, max_nfev=50 * len(p0))
    return _checked(p, ok, patch.shape, x0, y0)


def disc_model(X: np.ndarray, Y: np.ndarray, Z: np.ndarray):
    """Residual and analytic Jacobian of :func:`fit_disc`'s model at pixels (X, Y) of values Z.

    Parameters ``p`` = (cx, cy, a, b, log m11, m12, log m22, log s). With u = pixel - c,
    w = M u, rho = |w|, v = M^T w (so that grad rho = v / rho) and G = |v| / rho, the model is
    ``b + a Phi(z)`` with ``z = (1 - rho) / (G s)``; for each of c, m11, m12, m22 the
    derivative of z is ``-(d rho + dist dG) / (G s)``, ``d rho = w . dw / rho``,
    ``dG = v . dv / (|v| rho) - G d rho / rho``, ``dv = dM^T w + M^T dw`` (hand-derived; the
    Jacobian replaces 9 model evaluations per step by one, and is checked against finite
    differences in the tests).

    Returns
    -------
    fun, jac : callable
        ``fun(p)`` of shape (n,), ``jac(p)`` of shape (n, 8).
    """

    cache: dict = {}

    def terms(p):
        key = p.tobytes()
        if key not in cache:  # the solver asks for the Jacobian where it has the residual
            cache.clear()
            cache[key] = _disc_terms(p)
        return cache[key]

    def _disc_terms(p):
        dx, dy = X - p[0], Y - p[1]
        m11, m12, m22 = np.exp(p[4]), p[5], np.exp(p[6])
        wx, wy = m11 * dx + m12 * dy, m22 * dy
        rho = np.sqrt(wx * wx + wy * wy) + 1e-12
        vx, vy = m11 * wx, m12 * wx + m22 * wy
        nv = np.hypot(vx, vy)
        G = nv / rho + 1e-12
        dist = (1.0 - rho) / G
        s = np.exp(p[7])
        z = dist / s
        return dx, dy, m11, m12, m22, wx, wy, rho, vx, vy, nv, G, dist, s, z, np.exp(-0.5 * z * z)

    def fun(p):
        z = terms(p)[-2]
        return p[3] + p[2] * ndtr(z) - Z

    def jac(p):
        dx, dy, m11, m12, m22, wx, wy, rho, vx, vy, nv, G, dist, s, z, gauss = terms(p)
        J = np.empty((len(X), 8))
        J[:, 2] = ndtr(z)
        J[:, 3] = 1.0
        alpha = (-p[2] / np.sqrt(2.0 * np.pi)) * gauss / (G * s)  # d model / d z, over G s
        J[:, 7] = alpha * (G * s) * z  # d z / d log s = -z
        beta = alpha * (1.0 - dist * G / rho) / rho
        # At the ellipse's very centre v = 0 (and the profile is flat there): no gradient.
        gamma = np.divide(alpha * dist, nv * rho, out=np.zeros_like(nv), where=nv > 0)
        # J = beta (w . dw) + gamma (v . dv); the five columns share two factors.
        gvx, gvy = gamma * vx, gamma * vy
        k1 = beta * wx + m11 * gvx + m12 * gvy
        k2 = beta * wy + m22 * gvy
        J[:, 0] = -m11 * k1
        J[:, 1] = -m12 * k1 - m22 * k2
        J[:, 4] = m11 * (dx * k1 + gvx * wx)
        J[:, 5] = dy * k1 + gvy * wx
        J[:, 6] = m22 * (dy * k2 + gvy * wy)
        return J

    return fun, jac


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


def _levenberg_marquardt(fun, jac, p0, max_nfev: int, ftol: float = 1e-8, xtol: float = 1e-8):
    """Minimize ``|fun(p)|^2`` by Levenberg-Marquardt with the analytic Jacobian ``jac``.

    Marquardt's damping of the normal equations' diagonal (the parameters scaled by the
    Jacobian's column norms, as ``least_squares(x_scale="jac")``), and MINPACK's tests:
    converged when a step lowers the cost by less than ``ftol`` of itself or moves the scaled
    parameters by less than ``xtol`` of their norm. Written by hand because SciPy's
    ``least_squares`` costs more per call (input checks, MINPACK's QR of the n x 8 Jacobian)
    than the 4-6 steps of a spot's fit themselves.

    Returns
    -------
    p : ndarray
    converged : bool
    """
    p = np.asarray(p0, dtype=np.float64).copy()
    r = fun(p)
    cost = float(r @ r)
    if not np.isfinite(cost):
        return p, False
    nfev, lam, n = 1, 1e-3, len(p)
    while nfev < max_nfev:
        J = jac(p)
        A = J.T @ J
        g = -(J.T @ r).reshape(n, 1)
        scale = np.sqrt(np.maximum(A.diagonal(), 1e-300))
        while True:
            M = A.copy()
            M.flat[:: n + 1] *= 1.0 + lam
            ok, step = cv2.solve(M, g, flags=cv2.DECOMP_LU)
            step = step.ravel()
            p2 = p + step
            r2 = fun(p2)
            nfev += 1
            cost2 = float(r2 @ r2)
            if ok and cost2 <= cost:  # False for NaN
                small_step = float(np.linalg.norm(scale * step)) <= xtol * float(
                    np.linalg.norm(scale * p2)
                )
                small_gain = cost - cost2 <= ftol * cost
                p, r, cost = p2, r2, cost2
                lam = max(lam / 10.0, 1e-12)
                if small_step or small_gain:
                    return p, True
                break
            lam *= 10.0
            if lam > 1e12 or nfev >= max_nfev:
                return p, lam > 1e12  # no step lowers the cost: at the minimum
    return p, False
