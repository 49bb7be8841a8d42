"""The tip's uncertainty budget: declared input uncertainties propagated through the fit.

The images determine the tip up to their noise (the fit's own covariance). What they cannot
determine enters as declared standard uncertainties, propagated to the tip by GUM's law of
propagation with the sensitivities of the least-squares estimate (implicit function theorem):
for inputs b that the model holds fixed, d(theta)/d(b) = -(J^T J)^-1 J^T J_b, reduced onto the
shared unknowns by the same Schur complement as the fit. Sources:

- **LED layout** (the target file's ``led_std``): each LED coordinate an independent input,
  propagated here where the layout is held (``measure``). ``calibrate`` fits the layout's shape
  with the images under that std instead (:mod:`lightpen.calibrate.ml.layout_prior`), and its
  share is then the prior's part of that fit's covariance; without a declared std,
  ``--refine-target``'s layout is free and not a source.
- **camera intrinsics** (the camera file's ``intrinsics_std``): fx, fy, cx, cy and the distortion
  coefficients as independent inputs (their correlations are not in the file, and are ignored).
  ``calibrate``'s ml fits them with the images under that std
  (:mod:`lightpen.calibrate.ml.intrinsics_prior`), and propagates their posterior covariance.
- **pivot play**: the tip's seat in the cone moves between frames by ``pivot_play_mm`` (std per
  axis, independent from frame to frame).

Each source's covariance of the tip is reported beside the image-noise part; the total is their
sum (the sources are independent).

The image-noise part is fitted from the residuals, which hold what the declared inputs cause
too. A systematic input (the layout, the intrinsics) is one draw shared by every frame: what it
adds to one session's residuals is far from its average (the paper's bar has 24 LED
coordinates: one sample of 24), so subtracting the average leaves the image noise over- or
underestimated session by session. The residuals it can cause span a known subspace, the
columns of (I - H) J_b, so the image noise is fitted from the residuals orthogonal to it
instead, with the degrees of freedom that leaves: unbiased whatever this session's layout error
is. The pivot play, new in every frame, averages out over the frames and is subtracted on
average.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..geometry import similarity_directions
from .bundle import Linearization, normal_blocks

__all__ = [
    "BudgetItem",
    "Budget",
    "tip_budget",
    "budget_details",
    "net_of_inputs",
    "with_fitted_layout",
    "std_words",
    "INTRINSIC_NAMES",
]

INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


@dataclass(frozen=True)
class BudgetItem:
    """One source of the tip's uncertainty.

    Parameters
    ----------
    source : str
    input_std : str
        The declared input uncertainty, in words and units.
    cov : ndarray of shape (3, 3)
        Its contribution to the tip's covariance, target frame, mm^2.
    expected_ssr_px2 : float
        What it adds, on average, to the fit's sum of squared residuals, px^2.
    systematic : bool
        One draw shared by every frame (the layout, the intrinsics): the image-noise part is
        fitted from the residuals its subspace leaves (:class:`Budget`), not net of its average.
    sensitivity : ndarray of shape (3, m) or None
        For a systematic input: the tip's response to each of its m unit-variance components
        (``cov = sensitivity @ sensitivity.T``); two fits sharing the input's draw covary by
        ``S_1 @ S_2.T``.
    """

    source: str
    input_std: str
    cov: np.ndarray
    expected_ssr_px2: float = 0.0
    systematic: bool = False
    sensitivity: np.ndarray | None = None

    @property
    def std(self) -> np.ndarray:
        """ndarray of shape (3,): contribution per axis, mm."""
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))


@dataclass(frozen=True)
class Budget:
    """The tip's uncertainty budget: the image-noise part first, then each declared input.

    Parameters
    ----------
    items : tuple of BudgetItem
    ssr_px2 : float
        The fit's weighted sum of squared residuals at the estimate, px^2.
    systematic_ssr_px2 : float
        The part of it inside the subspace the systematic inputs can cause, px^2.
    systematic_rank : int
        That subspace's dimension (degrees of freedom it takes from the image noise).
    systematic_gram : tuple
        ``(G, u)`` of that subspace (:func:`_input_gram`), to pool fits sharing the inputs'
        draw; empty without systematic inputs.
    """

    items: tuple
    ssr_px2: float = 0.0
    systematic_ssr_px2: float = 0.0
    systematic_rank: int = 0
    systematic_gram: tuple = ()

    @property
    def cov_total(self) -> np.ndarray:
        return sum((it.cov for it in self.items), np.zeros((3, 3)))

    @property
    def std_total(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov_total), 0.0, None))

    def to_json(self) -> list:
        return [
            {"source": it.source, "input_std": it.input_std, "tip_std": it.std} for it in self.items
        ]


def _projector(blk, T: np.ndarray, prior=None) -> tuple[np.ndarray, np.ndarray]:
    """T (T^T S T)^+ T^T: the shared unknowns' response to a unit gradient, in the gauge
    (``prior``: information added to S, in its units)."""
    Ainv = np.linalg.pinv(blk.A, hermitian=True)
    S = blk.C.sum(axis=0) - np.einsum("kai,kab,kbj->ij", blk.B, Ainv, blk.B)
    if prior is not None:
        S = S + prior
    Sr = T.T @ S @ T
    return T @ np.linalg.pinv(Sr, hermitian=True, rcond=1e-12) @ T.T, Ainv


def _reduced_gradient(lin: Linearization, w: np.ndarray, J_b: np.ndarray, blk, Ainv):
    """Per frame, b_x,k - B_k^T A_k^-1 b_rot,k for the input Jacobian J_b (K, N, 2, nb)."""
    K = J_b.shape[0]
    nb = J_b.shape[-1]
    n = lin.J_pq.shape[-1]
    WJb = (w[..., None, None] * J_b).reshape(K, -1, nb)
    b_rot = np.einsum("kma,kmb->kab", lin.J_rot.reshape(K, -1, 3), WJb)
    b_x = np.einsum("kma,kmb->kab", lin.J_pq.reshape(K, -1, n), WJb)
    return b_x - np.einsum("kai,kab,kbc->kic", blk.B, Ainv, b_rot)


def _expected_ssr(lin, w, J_b, blk, Ainv, P_T, var_b, per_frame: bool = False) -> float:
    """E[SSR] that inputs with independent variances ``var_b`` add to the fit's residuals.

    The residuals are (I - H) J_b db; with H the hat matrix (an orthogonal projector),
    E|r|^2 = tr(Var(b) J_b^T (I - H) J_b), and J_b^T H J_b is taken through the arrow-shaped
    inverse (:func:`_input_gram`). ``per_frame``: each frame's inputs are its own (pivot
    play), so g is taken frame by frame.
    """
    if per_frame:
        Jb, b_rot, g = _input_parts(lin, w, J_b, blk, Ainv)
        diag = np.einsum("kmb,kmb->b", Jb, Jb) - np.einsum("kab,kac,kcb->b", b_rot, Ainv, b_rot)
        diag = diag - np.einsum("kab,ac,kcb->b", g, P_T, g)
    else:
        diag = np.diag(_input_gram(lin, w, J_b, blk, Ainv, P_T)[0])
    v = np.where(np.isfinite(var_b), var_b, 0.0)
    return float(np.sum(v * np.clip(diag, 0.0, None)))


def _input_parts(lin, w, J_b, blk, Ainv):
    """sqrt(w) J_b flattened per frame (K, 2N, nb), b_rot (K, 3, nb) and g (K, n, nb)."""
    K, nb = J_b.shape[0], J_b.shape[-1]
    n = lin.J_pq.shape[-1]
    sw = np.sqrt(w)[..., None, None]
    Jb = (sw * J_b).reshape(K, -1, nb)
    b_rot = np.einsum("kma,kmb->kab", (sw * lin.J_rot).reshape(K, -1, 3), Jb)
    b_x = np.einsum("kma,kmb->kab", (sw * lin.J_pq).reshape(K, -1, n), Jb)
    g = b_x - np.einsum("kai,kab,kbc->kic", blk.B, Ainv, b_rot)
    return Jb, b_rot, g


def _input_gram(lin, w, J_b, blk, Ainv, P_T):
    """G = R^T R and u = R^T r for R = (I - H) sqrt(W) J_b, the residuals inputs b cause.

    Returns
    -------
    G : ndarray of shape (nb, nb)
        J_b^T (I - H) J_b: sum_k (Jb_k^T Jb_k - b_rot,k^T A_k^-1 b_rot,k) - g^T P_T g.
    u : ndarray of shape (nb,)
        R^T sqrt(W) r = J_b^T (I - H) sqrt(W) r: the residuals' components along the inputs'.
        H is not dropped (as if r were orthogonal to the model's columns): a fit stopped a
        little short of its optimum leaves r a component along them, which J_b^T r would
        carry into the subspace's weakest directions (a focal length against the depth),
        where u^T G^+ u then exceeds the whole SSR; with the same R in G and u it is a
        projection of r, never more than |r|^2.
    """
    nb = J_b.shape[-1]
    r = np.where(w[..., None] > 0, lin.residuals, 0.0)[..., None]
    # r as one more column of J_b: its block of the Gram matrix is R^T r
    Jb, b_rot, g = _input_parts(lin, w, np.concatenate([J_b, r], axis=-1), blk, Ainv)
    g = g.sum(axis=0)
    G = np.einsum("kma,kmb->ab", Jb, Jb) - np.einsum("kab,kac,kcd->bd", b_rot, Ainv, b_rot)
    G = G - g.T @ P_T @ g
    return 0.5 * (G[:nb, :nb] + G[:nb, :nb].T), G[:nb, nb]


def _systematic_part(G: np.ndarray, u: np.ndarray) -> tuple[float, int]:
    """u^T G^+ u and the rank of G: the SSR inside the inputs' residual subspace, its dimension.

    Directions the fit absorbs (a shift or turn of the whole layout) have G ~ 0 and are not
    counted; the threshold is relative to G's largest eigenvalue.
    """
    if G.size == 0:
        return 0.0, 0
    # scale each input to unit response first: fx in px and k1 unitless differ by 1e6
    d = np.sqrt(np.clip(np.diag(G), 0.0, None))
    keep = d > 0
    if not np.any(keep):
        return 0.0, 0
    Gs = G[np.ix_(keep, keep)] / np.outer(d[keep], d[keep])
    us = u[keep] / d[keep]
    ev, V = np.linalg.eigh(Gs)
    good = ev > 1e-9 * ev.max()
    c = V[:, good].T @ us
    return float(np.sum(c**2 / ev[good])), int(good.sum())


def _intrinsics_jacobian(camera: Camera, P: np.ndarray, n: int) -> np.ndarray:
    """d(u, v)/d(fx, fy, cx, cy, k1, ...) at camera-frame points P (K, N, 3): (K, N, 2, n).

    The pixels are linear in fx, fy, cx and cy (u = fx xd + s yd + cx, v = fy yd + cy at the
    distorted normalised point (xd, yd)): those columns are exact from one projection; the
    distortion coefficients' by central differences.
    """
    J = np.zeros(P.shape[:-1] + (2, n))
    K0 = camera.camera_matrix
    uv = camera.project(P)
    yd = (uv[..., 1] - K0[1, 2]) / K0[1, 1]
    xd = (uv[..., 0] - K0[0, 2] - K0[0, 1] * yd) / K0[0, 0]
    for j, (du, dv) in enumerate([(xd, 0.0), (0.0, yd), (1.0, 0.0), (0.0, 1.0)][:n]):
        J[..., 0, j], J[..., 1, j] = du, dv
    d0 = camera.dist_coeffs if camera.dist_coeffs.size else np.zeros(5)
    for j in range(4, n):
        h = 1e-6
        d1, d2 = d0.copy(), d0.copy()
        d1[j - 4] += h
        d2[j - 4] -= h
        c1 = Camera(K0, d1, camera.width, camera.height)
        c2 = Camera(K0, d2, camera.width, camera.height)
        J[..., j] = (c1.project(P) - c2.project(P)) / (2 * h)
    return J


def tip_budget(
    camera: Camera,
    lin: Linearization,
    weights: np.ndarray,
    T: np.ndarray,
    tip_cols: slice,
    noise_cov: np.ndarray,
    camera_points: np.ndarray,
    layout_is_input: bool = True,
    led_std: np.ndarray | None = None,
    pivot_jacobian: np.ndarray | None = None,
    pivot_play_mm: float = 0.0,
    noise_label: str = "fitted from the residuals",
    leds: np.ndarray | None = None,
    led_jacobian: np.ndarray | None = None,
    prior_information: np.ndarray | None = None,
    intrinsics: tuple | None = None,
) -> Budget:
    """The tip's uncertainty budget at a finished fit.

    Parameters
    ----------
    camera : Camera
        With ``intrinsics_std`` where declared.
    lin : Linearization
        At the estimate; ``J_pq`` over every shared unknown (K, N, 2, n).
    weights : ndarray of shape (K, N)
        1 for the points in the fit.
    T : ndarray of shape (n, m)
        Free directions of the shared unknowns.
    tip_cols : slice
        The tip's three columns among the shared unknowns.
    noise_cov : ndarray of shape (3, 3)
        The image-noise part (the fit's own covariance of the tip).
    camera_points : ndarray of shape (K, N, 3)
        Each point in the camera frame at the estimate, mm.
    layout_is_input : bool
        The layout is a known input (not refined): its Jacobian is minus the tip's, point by
        point (the model sees X_i - p), which is what is used.
    led_std : ndarray of shape (N, 3), optional
        Declared std of each LED coordinate, mm.
    pivot_jacobian : ndarray of shape (K, N, 2, 3), optional
        d(residual)/d(the frame's pivot point), whose frame-to-frame jitter is the pivot play.
    pivot_play_mm : float
    noise_label : str
    leds : ndarray of shape (N, 3), optional
        The layout (to tell its shape from its frame).
    led_jacobian : ndarray of shape (K, N, 2, 3), optional
        d(residual of point (k, i))/d(X_i); default minus the ``tip_cols`` Jacobian (right when
        the tip is among the unknowns: the model sees X_i - p).
    prior_information : ndarray of shape (n, n), optional
        Information on the shared unknowns besides the images' (the layout's prior when it is
        fitted under the target file's std), in the units of ``J^T J``.
    intrinsics : tuple (index, cov, words), optional
        The intrinsics fitted with the images (:mod:`lightpen.calibrate.ml.intrinsics_prior`):
        their indices into :data:`INTRINSIC_NAMES`, posterior covariance and the budget
        line's words; propagated in place of the camera's ``intrinsics_std``.

    Returns
    -------
    Budget
    """
    w = np.asarray(weights, dtype=np.float64)
    blk = normal_blocks(lin, w)
    P_T, Ainv = _projector(blk, T, prior_information)
    items = [BudgetItem("image noise", noise_label, np.asarray(noise_cov, dtype=np.float64))]
    K, N = w.shape
    systematic = []  # the columns of J_b of the inputs shared by every frame
    if layout_is_input and led_std is not None and np.any(led_std > 0):
        J_b = np.zeros((K, N, 2, 3 * N))
        JX = -lin.J_pq[..., tip_cols] if led_jacobian is None else led_jacobian
        for i in range(N):
            J_b[:, i, :, 3 * i : 3 * i + 3] = JX[:, i]
        g = _reduced_gradient(lin, w, J_b, blk, Ainv).sum(axis=0)
        G = -(P_T @ g)[tip_cols]  # (3, 3N)
        s = np.ravel(led_std)
        # A shift, turn or scale of the whole layout is the choice of the target frame, not an
        # error of the file (the tip moves with it, the measured points do not): only the
        # layout's shape is uncertain, so the gauge part of the declared errors is projected
        # out (it causes no residual either, so the expected SSR below is unaffected).
        fin = np.isfinite(s)
        Gq = G @ _shape_projector(leds) if leds is not None else G
        Gs = np.where(fin, Gq * np.where(fin, s, 0.0), np.where(G == 0.0, 0.0, np.inf))
        e = _expected_ssr(lin, w, J_b, blk, Ainv, P_T, s**2)
        words = std_words(led_std, "mm per LED coordinate")
        items.append(BudgetItem("LED layout", words, Gs @ Gs.T, e, True, Gs))
        systematic.append(J_b[..., fin & (s > 0)])
    std_i = camera.intrinsics_std
    if intrinsics is not None:  # fitted with the images: their posterior covariance
        index, cov_i, words = intrinsics
        n = int(np.max(index)) + 1
        ev, V = np.linalg.eigh(0.5 * (cov_i + cov_i.T))
        L = V * np.sqrt(np.clip(ev, 0.0, None))  # cov_i = L L^T: unit-variance components
        J_b = _intrinsics_jacobian(camera, camera_points, n)[..., index] @ L
        g = _reduced_gradient(lin, w, J_b, blk, Ainv).sum(axis=0)
        G = -(P_T @ g)[tip_cols]
        e = _expected_ssr(lin, w, J_b, blk, Ainv, P_T, np.ones(len(index)))
        items.append(BudgetItem("camera intrinsics", words, G @ G.T, e, True, G))
        systematic.append(J_b)
    elif std_i is not None and np.any(std_i > 0):
        n = min(std_i.size, 4 + max(camera.dist_coeffs.size, 0), len(INTRINSIC_NAMES))
        J_b = _intrinsics_jacobian(camera, camera_points, n)
        g = _reduced_gradient(lin, w, J_b, blk, Ainv).sum(axis=0)
        G = -(P_T @ g)[tip_cols] * std_i[:n]
        e = _expected_ssr(lin, w, J_b, blk, Ainv, P_T, std_i[:n] ** 2)
        named = ", ".join(  # fx, fy, cx, cy in px; the distortion coefficients have no unit
            f"{INTRINSIC_NAMES[j]} {std_i[j]:.3g}" + (" px" if j < 4 else "")
            for j in range(n)
            if std_i[j]
        )
        words = f"std {named}"
        items.append(BudgetItem("camera intrinsics", words, G @ G.T, e, True, G))
        systematic.append(J_b[..., np.isfinite(std_i[:n]) & (std_i[:n] > 0)])
    if pivot_play_mm > 0 and pivot_jacobian is not None:
        J_b = pivot_jacobian
        g = _reduced_gradient(lin, w, J_b, blk, Ainv)  # (K, n, 3)
        G = -np.einsum("ij,kjb->kib", P_T, g)[:, tip_cols]  # (K, 3, 3)
        cov = pivot_play_mm**2 * np.einsum("kab,kcb->ac", G, G)
        var = np.full(3, pivot_play_mm**2)
        e = _expected_ssr(lin, w, J_b, blk, Ainv, P_T, var, per_frame=True)
        words = f"{pivot_play_mm:g} mm per axis, frame to frame"
        items.append(BudgetItem("pivot play", words, cov, e))
    ssr = float(np.sum(w[..., None] * lin.residuals**2))
    if not systematic:
        return Budget(tuple(items), ssr)
    G, u = _input_gram(lin, w, np.concatenate(systematic, axis=-1), blk, Ainv, P_T)
    part, rank = _systematic_part(G, u)
    return Budget(tuple(items), ssr, part, rank, (G, u))


def net_of_inputs(budget: Budget, ssr_px2: float, dof: int) -> tuple[Budget, float, str | None]:
    """The budget with its image-noise part fitted net of what the declared inputs explain.

    The fitted noise sigma^2 = SSR / dof holds the residuals that the declared inputs cause
    too; counting them again in the total would overstate it. The image-noise variance is
    refitted as (SSR - SSR_sys - sum E[SSR_frame inputs]) / (dof - rank_sys): SSR_sys is the
    part of this fit's residuals inside the subspace the systematic inputs (layout, intrinsics)
    can cause, whatever their error is in this session, and rank_sys its dimension; inputs new
    in every frame (pivot play) are taken at their average. The image-noise part is scaled by
    f, that variance over sigma^2 (floored at 0.05, with a warning when the declared inputs
    would on average cause more residuals than the frames have: they are then overstated).

    Parameters
    ----------
    budget : Budget
        From :func:`tip_budget` (its image-noise part at the fit's sigma).
    ssr_px2 : float
        The fit's SSR, sigma^2 * dof, px^2.
    dof : int
        The fit's degrees of freedom.

    Returns
    -------
    budget : Budget
    f : float
        The variance factor applied to the image-noise part.
    warning : str or None
    """
    expected = sum(it.expected_ssr_px2 for it in budget.items[1:])
    if expected <= 0 or ssr_px2 <= 0:
        return budget, 1.0, None
    # the fractions are taken of the budget's own SSR (the same residuals as its subspace)
    total = budget.ssr_px2 if budget.ssr_px2 > 0 else ssr_px2
    per_frame = sum(it.expected_ssr_px2 for it in budget.items[1:] if not it.systematic)
    left = dof - budget.systematic_rank
    if left > 0:
        f = (1.0 - (budget.systematic_ssr_px2 + per_frame) / total) * dof / left
    else:  # too few residuals to set the subspace aside: net of the average
        f = 1.0 - expected / total
    warning = None
    if expected / total > 0.95 or f < 0.05:
        warning = (
            f"the declared input uncertainties would cause {expected / total:.1f}x the "
            "residuals these frames have: they are likely overstated"
        )
    f = max(f, 0.05)
    noise = budget.items[0]
    scaled = BudgetItem(
        noise.source,
        noise.input_std + f" (net of the declared inputs: x{np.sqrt(f):.2f})",
        noise.cov * f,
    )
    items = (scaled,) + tuple(budget.items[1:])
    return (
        Budget(items, budget.ssr_px2, budget.systematic_ssr_px2, budget.systematic_rank),
        f,
        warning,
    )


def with_fitted_layout(budget: Budget, led_std: np.ndarray, cov: np.ndarray) -> Budget:
    """The budget with the layout's share of a fit that fitted the layout under the target
    file's std (:mod:`lightpen.calibrate.ml.layout_prior`), after the image noise.

    Parameters
    ----------
    budget : Budget
        From :func:`tip_budget` with ``layout_is_input=False``.
    led_std : ndarray of shape (N, 3)
        The file's declared std, mm.
    cov : ndarray of shape (3, 3)
        The prior's part of the tip's covariance, mm^2.
    """
    words = std_words(led_std, "mm per LED coordinate") + ", fitted with the images"
    item = BudgetItem("LED layout", words, np.asarray(cov, dtype=np.float64))
    items = (budget.items[0], item) + tuple(budget.items[1:])
    return Budget(items, budget.ssr_px2, budget.systematic_ssr_px2, budget.systematic_rank)


def budget_details(budget: Budget, observable: np.ndarray) -> dict:
    """The result JSON's ``tip_cov_total``, ``tip_std_total`` and ``budget`` entries.

    Axes that are not observable (``observable`` False) keep an infinite total.
    """
    cov = budget.cov_total.copy()
    bad = ~np.asarray(observable, dtype=bool)
    cov[bad, :] = np.inf
    cov[:, bad] = np.inf
    return {
        "tip_cov_total": cov,
        "tip_std_total": np.sqrt(np.diag(cov)),
        "budget": budget.to_json(),
    }


def _shape_projector(leds: np.ndarray) -> np.ndarray:
    """Projector (3N, 3N) that removes a layout change's shift, rotation and scale (linearised)."""
    G = similarity_directions(leds)
    return np.eye(G.shape[0]) - G @ np.linalg.pinv(G.T @ G) @ G.T


def std_words(std: np.ndarray, unit: str) -> str:
    """A declared std in words: one value, or the range of the finite ones and how many are
    unknown (inf), e.g. "0.02 mm per LED coordinate, 8 unknown"."""
    s = np.asarray(std, dtype=np.float64)
    finite = s[np.isfinite(s)]
    unknown = s.size - finite.size
    if not finite.size:
        return f"unknown (inf) {unit}"
    if np.allclose(finite, finite.flat[0]):
        words = f"{finite.flat[0]:g} {unit}"
    else:
        words = f"{float(finite.min()):g}-{float(finite.max()):g} {unit}"
    return words + (f", {unknown} unknown (inf)" if unknown else "")
