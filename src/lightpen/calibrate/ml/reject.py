"""Rejection and readmission of points and frames, by standardized residuals against the
fitted noise (thresholds from chi^2 quantiles at a session-wide false-rejection rate)."""

from __future__ import annotations

import numpy as np

from ...stats import chi2_isf
from .options import MLOptions
from .solver import _fit_stats, _refine_rotations, _State


def _layout_variance(camera, st: _State, idx: np.ndarray) -> np.ndarray | float:
    """Per point of the frames ``idx``, the variance per image coordinate (px^2) that the
    target file's declared ``led_std`` lets its LED's image have beyond the noise (0 where
    none is declared): a real LED twice its declared 0.02 mm off its file moves its image by
    0.2 px at 1900 mm, four times a 0.05 px centring noise, and was rejected as an outlier in
    every frame (then refused as an LED off its file) before the layout was fitted under that
    std."""
    if st.led_tol is None:
        return 0.0
    P = np.einsum("kij,nj->kni", st.R[idx], st.leds - st.p) + st.q
    f = 0.5 * (camera.camera_matrix[0, 0] + camera.camera_matrix[1, 1])
    return (f * st.led_tol[None, :] / np.maximum(P[..., 2], 1e-9)) ** 2


def _classify(camera, st: _State, sigma: float, opt: MLOptions, deleted=None):
    """Outlier tests at the current fit, for every active frame.

    Returns
    -------
    idx : ndarray of shape (K,)
        The active frames.
    s : ndarray of shape (K, N)
        Residual lengths, px.
    z : ndarray of shape (K, N)
        Standardized residual lengths, in sigma.
    flagged : ndarray of shape (K, N)
        Points that fail the point test.
    reasons : list of str or None
        Why a frame fails as a whole (None if it passes).
    """
    sigma = max(sigma, opt.sigma_floor_px)
    idx, s, ok, h, e = _fit_stats(camera, st, deleted)
    n_k = ok.sum(axis=1)
    K, M = idx.size, int(ok.sum())
    alpha = opt.false_rejection_rate
    var = sigma * sigma + _layout_variance(camera, st, idx)
    z2 = e / var
    t_point = opt.point_threshold**2 if opt.point_threshold else chi2_isf(alpha / M, 2)
    flagged = ok & (z2 > t_point)
    keep = ok & ~flagged
    n_keep = keep.sum(axis=1)
    dof = np.maximum(np.sum(np.where(keep, 2.0 - h, 0.0), axis=1), 1.0)
    if opt.frame_threshold:
        t_frames = np.full(K, opt.frame_threshold)
    else:
        t_frames = np.sqrt(chi2_isf(alpha / K, dof) / dof)
    ssr = np.sum(np.where(keep, s * s, 0.0), axis=1)
    # (each point weighed as the point test weighs it: the frames of a realistic pen at 1900 mm
    # fit at 0.11-0.2 px, the images of LEDs 0.02 mm off their file, where a robust noise
    # estimate of 0.07 px rejected 21 of 22 frames as slipped)
    ratios = np.sqrt(np.sum(np.where(keep, s * s / var, 0.0), axis=1) / dof)
    layout = "" if st.led_tol is None else " with the declared layout's share"
    reasons = []
    for r in range(K):
        nf = int(flagged[r].sum())
        reason = None
        if nf > n_k[r] / 3.0:
            reason = (
                f"{nf} of {n_k[r]} LEDs off by more than {np.sqrt(t_point):.1f} sigma "
                f"(sigma = {sigma:.3g} px): the tip slipped in the cone or the frame is corrupt"
            )
        elif n_keep[r] < 4:
            reason = "fewer than 4 LEDs left after rejecting outlier points"
        elif ratios[r] > t_frames[r] and nf == 0:
            # (a frame that loses points now is tested whole only after the refit: an
            # outlier point pulls its rotation and inflates the other residuals)
            rms = np.sqrt(ssr[r] / n_keep[r])
            reason = (
                f"residual RMS {rms:.3g} px is {ratios[r]:.1f} sigma (sigma = {sigma:.3g} px"
                f"{layout}, limit {t_frames[r]:.1f}): the tip slipped in the cone or the frame "
                "is corrupt"
            )
        reasons.append(reason)
    return idx, s, np.sqrt(z2), flagged, reasons


def _point_record(st: _State, k: int, i: int | np.integer, s: float, z: float) -> dict:
    return {"frame": st.names[k], "led": int(i) + 1, "residual_px": s, "residual_sigma": z}


def _reject(camera, st: _State, sigma: float, opt: MLOptions, rejected: dict, points: dict):
    """One rejection pass at the current fit; returns True if anything was rejected."""
    if not opt.reject:
        return False
    idx, s, z, flagged, reasons = _classify(camera, st, sigma, opt)
    changed = False
    for r, k in enumerate(idx):
        if reasons[r] is not None:
            st.active[k] = False
            rejected[st.names[k]] = reasons[r]
            changed = True
            continue
        for i in np.flatnonzero(flagged[r]):
            st.mask[k, i] = False
            points[(k, i)] = _point_record(st, k, i, float(s[r, i]), float(z[r, i]))
            changed = True
    return changed


def _readmit(camera, st: _State, sigma: float, opt, rejected: dict, points: dict, frames, pts):
    """Retest what the robust phase rejected against the final least-squares fit.

    The robust phase's noise estimate comes from an M-estimator fit and runs a few per cent
    low; its rejections are provisional. A rejected frame gets its rotation refitted with
    (p, q) held and is tested as if it were in the fit; a rejected point is tested at its
    prediction. What passes is put back. Returns the number of frames and points put back.
    """
    frames = [k for k in frames if not st.active[k]]
    if frames:
        st.R[frames], _ = _refine_rotations(
            camera, st.leds, st.p, st.q, st.R[frames], st.uv[frames], st.mask[frames]
        )
        st.active[frames] = True
    deleted = np.zeros_like(st.mask)
    for k, i in pts:
        st.mask[k, i] = True
        deleted[k, i] = st.active[k] and k not in frames
    idx, s, z, flagged, reasons = _classify(camera, st, sigma, opt, deleted)
    back = 0
    cand_frames, cand_pts = set(frames), set(pts)
    for r, k in enumerate(idx):
        if k in cand_frames:
            if reasons[r] is not None:
                st.active[k] = False
                rejected[st.names[k]] = reasons[r]
                continue
            del rejected[st.names[k]]
            back += 1
            for i in np.flatnonzero(flagged[r]):
                st.mask[k, i] = False
                points[(k, i)] = _point_record(st, k, i, float(s[r, i]), float(z[r, i]))
            continue
        for i in range(st.mask.shape[1]):
            if (k, i) not in cand_pts:
                continue
            if flagged[r, i]:
                st.mask[k, i] = False
                points[(k, i)] = _point_record(st, k, i, float(s[r, i]), float(z[r, i]))
            else:
                del points[(k, i)]
                back += 1
    for k, i in pts:  # points of frames that stay out
        if not st.active[k]:
            st.mask[k, i] = False
    return back
