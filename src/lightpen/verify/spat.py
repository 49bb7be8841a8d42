"""The single-point articulation test (ASME B89.4.22, ISO 10360-12): the probe held in a cone,
the pen turned about it: a pivot session, each frame's tip measured in the camera frame.

With the tips ``x_k`` (k = 1..n) and their mean ``m``, the deviations ``d_k = |x_k - m|`` give
the largest deviation ``max_deviation`` (compared with ``--mpe``), the ``range`` (the largest
distance between two tips) and ``two_rms = 2 sqrt(sum d_k^2 / (n - 1))``. What the images
explain: ``two_rms_expected = 2 sqrt(mean_k trace C_k)`` from each frame's covariance (image
noise under the session's pooled pixel noise, and the declared inputs), and the scatter's
chi-square ``sum r_k^T C_k^-1 r_k`` about the weighted mean over ``3 (n - 1)`` degrees of freedom
with its p-value: a small p says that the tip moves more than
the images allow (a tip calibration that errs, a probe that bends or a loose stylus), which is
what this test is for. The frames' joint covariance counts the declared layout and intrinsics
once for the session (frames k, l covary by S_k S_l^T) and the pooled noise with the dof its
subspace leaves, the p-value from F(3 (n - 1), those dof). ``u(max_deviation)`` is the RMS std
per axis of the deviations from the mean (:data:`U_INCLUDES`).

:func:`verify_spat_session` measures the session itself and, where the files declare those
inputs, takes the test (not the deviations, which are the files' measurement) about the
session's estimate of their error (:mod:`.spat_inputs`): the tips respond to a real pen's
error beyond their linearisation about the files' values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import pdist

from ..errors import InputError
from ..measuring import measure_observations
from ..model.budget import _systematic_part
from ..stats import f_sf
from .decision import COVERAGE, decide
from .spat_inputs import relinearised

__all__ = ["SpatTest", "verify_spat", "verify_spat_session", "U_INCLUDES"]

#: What ``u`` (and ``two_rms_expected``) include.
U_INCLUDES = (
    "image noise (the session's pooled pixel noise, net of the declared inputs' residuals) and "
    "the declared LED layout and camera intrinsics, one draw shared by all frames; what moves "
    "every frame's tip alike cancels in the deviations; the calibrated tip's own uncertainty "
    "is not included (a tip error is what the test detects)"
)


@dataclass(frozen=True)
class SpatTest:
    """The articulation test's result (mm).

    Parameters
    ----------
    names : tuple of str
        The frames used.
    tips : ndarray of shape (n, 3)
    mean : ndarray of shape (3,)
    deviations : ndarray of shape (n,)
    max_deviation, range, two_rms, two_rms_expected : float
    chi2_reduced, p_value : float
    u : float
        Standard uncertainty given to ``max_deviation``.
    mpe : float or None
    decision : str or None
    rejected : dict of str to str
        Frames without a tip.
    warnings : tuple of str
    inputs_estimate : ndarray of shape (m,) or None
        The declared inputs' error (in units of their std) that the test was taken about
        (:func:`verify_spat_session`); None: about the files' values.
    """

    names: tuple
    tips: np.ndarray
    mean: np.ndarray
    deviations: np.ndarray
    max_deviation: float
    range: float
    two_rms: float
    two_rms_expected: float
    chi2_reduced: float
    p_value: float
    u: float
    mpe: float | None
    decision: str | None
    rejected: dict
    warnings: tuple = ()
    inputs_estimate: np.ndarray | None = None

    def to_json(self) -> dict:
        return {
            "test": "spat",
            "frames": list(self.names),
            "mean": self.mean,
            "deviations": self.deviations,
            "max_deviation": self.max_deviation,
            "range": self.range,
            "two_rms": self.two_rms,
            "two_rms_expected": self.two_rms_expected,
            "chi2_reduced": self.chi2_reduced,
            "p_value": self.p_value,
            "errors": [self.max_deviation],
            "u": [self.u],
            "u_includes": U_INCLUDES,
            "U": [COVERAGE * self.u],
            "mpe": [self.mpe],
            "decisions": [self.decision],
            "decision": self.decision,
            "max_error": self.max_deviation,
            "frames_rejected": self.rejected,
            "warnings": list(self.warnings),
            "inputs_estimate_std": self.inputs_estimate,
        }


def verify_spat_session(frames, camera, target, mpe: float | None = None) -> SpatTest:
    """The articulation test of a pivot session's frames, measured with ``camera`` and
    ``target``; where they declare ``intrinsics_std`` or ``led_std``, the test is taken about
    the session's estimate of those inputs' error (module docstring).

    Parameters
    ----------
    frames : iterable of Frame
        The session's observations.
    camera : Camera
    target : Target
        With the calibrated tip.
    mpe : float, optional
        Maximum permissible ``max_deviation``, mm.
    """
    frames = list(frames)
    measured = list(measure_observations(frames, camera, target))
    again, z = relinearised(frames, camera, target, measured, lambda ok: _joint_covariance(ok)[1])
    return verify_spat(measured, mpe, None if again is None else (again, z))


def _scatter_test(ok, z) -> tuple[float, float, np.ndarray]:
    """chi2, its noise dof and the frames' joint covariance S (3n, 3n); the tips taken less
    their response to ``z`` (the inputs' error they were measured at, None: 0)."""
    X = np.array([f.tip.tip_in_camera for f in ok])
    S, _, dof_noise = _joint_covariance(ok)
    n = len(X)
    x = X.ravel()
    if z is not None:  # measured at inputs moved by z: the prior of their error is still 0
        sens = np.concatenate([f.tip.input_sensitivity for f in ok], axis=0)
        x = x - np.where(np.isfinite(sens), sens, 0.0) @ z
    W = np.linalg.inv(S)
    H = np.kron(np.ones((n, 1)), np.eye(3))
    rg = x - H @ np.linalg.solve(H.T @ W @ H, H.T @ W @ x)
    return float(rg @ W @ rg), dof_noise, S


def verify_spat(measurements, mpe: float | None = None, at_inputs=None) -> SpatTest:
    """The articulation test of a pivot session's measured frames.

    Parameters
    ----------
    measurements : iterable of FrameMeasurement
        E.g. :func:`lightpen.measuring.measure_observations` of the session.
    mpe : float, optional
        Maximum permissible ``max_deviation``, mm.
    at_inputs : (list of FrameMeasurement, ndarray), optional
        The frames measured again with the declared inputs moved by the estimate of their
        error (in std) and that estimate: the test is taken about it
        (:func:`verify_spat_session`); the deviations stay ``measurements``'.

    Raises
    ------
    InputError
        Fewer than 3 frames with a tip.
    """
    frames = list(measurements)
    ok = [f for f in frames if f.ok]
    rejected = {f.name: str(f.reason) for f in frames if not f.ok}
    if len(ok) < 3:
        raise InputError(f"{len(ok)} frames with a tip: the articulation test needs 3 or more")
    X = np.array([f.tip.tip_in_camera for f in ok])
    ok_test, z = ok, None
    if at_inputs is not None:
        again = [f for f in at_inputs[0] if f.ok]
        if len(again) >= 3:
            ok_test, z = again, np.asarray(at_inputs[1], dtype=np.float64)
    chi2, dof_noise, S = _scatter_test(ok_test, z)
    dof = 3 * (len(ok_test) - 1)
    n = len(X)
    m = X.mean(axis=0)
    r = X - m
    d = np.linalg.norm(r, axis=1)
    two_rms = 2.0 * float(np.sqrt(np.sum(d**2) / (n - 1)))
    # the deviations from the mean: the centred covariance, where what moves every frame alike
    # cancels
    if S.shape[0] != 3 * n:  # the test's frames are not these: the deviations' own
        S = _joint_covariance(ok)[0]
    Pc = np.kron(np.eye(n) - 1.0 / n, np.eye(3))
    D = Pc @ S @ Pc
    expected = 2.0 * float(np.sqrt(np.trace(D) / (n - 1)))
    # the noise is the pooled estimate, not known: chi2 / dof over it is F(dof, its dof)
    p = float(f_sf(chi2 / dof, dof, dof_noise))
    u = float(np.sqrt(np.trace(D) / (3.0 * n)))
    warnings = []
    if p < 1e-3:
        warnings.append(
            f"the tips scatter {two_rms / expected:.2g} x what the images explain (chi2/dof "
            f"{chi2 / dof:.3g}, {f'p = {p:.1g}' if p >= 1e-15 else 'p < 1e-15'}): the tip "
            "calibration, the probe or its seat errs"
        )
    dec = None if mpe is None else decide(float(d.max()), u, float(mpe))
    return SpatTest(tuple(f.name for f in ok), X, m, d, float(d.max()), float(pdist(X).max()),
                    two_rms, expected, chi2 / dof, p, u, mpe, dec, rejected,
                    tuple(warnings), z)  # fmt: skip


def _joint_covariance(ok) -> tuple[np.ndarray, float, float]:
    """The frames' tips' joint covariance (3n, 3n), the pooled pixel variance and its dof.

    Image noise: each frame's covariance for unit pixel noise under the session's pooled
    variance (a frame's own sigma rests on 2 n_leds - 6 residuals: too few to weigh it by),
    fitted from the residuals that the declared inputs' subspace (one draw for the whole
    session, all frames' subspaces pooled) leaves, over the dof it leaves (floored at 5 %
    of the residuals). The declared layout and
    intrinsics are one draw for the whole session: frames k and l covary by S_k S_l^T.
    """
    dofs = np.array([2.0 * f.tip.n_leds - 6.0 for f in ok])
    ssr = np.array([f.tip.sigma_px**2 for f in ok]) * dofs
    part, rank = 0.0, 0
    grams = [f.tip.input_gram for f in ok]
    if all(grams) and len({g[1].shape for g in grams}) == 1:
        G = np.sum([g[0] for g in grams], axis=0)
        part, rank = _systematic_part(G, np.sum([g[1] for g in grams], axis=0))
    dof_noise = float(np.sum(dofs) - rank)
    s2 = float(max(np.sum(ssr) - part, 0.05 * np.sum(ssr)) / dof_noise)
    n = len(ok)
    S = np.zeros((3 * n, 3 * n))
    for k, f in enumerate(ok):
        S[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = f.tip.cov / f.tip.sigma_px**2 * s2
    G = [f.tip.input_sensitivity for f in ok]
    if len({g.shape for g in G}) == 1 and G[0].size:
        Gs = np.concatenate(G, axis=0)
        Gs = np.where(np.isfinite(Gs), Gs, 0.0)
        S += Gs @ Gs.T
    else:  # inputs declared differently frame to frame: counted per frame
        for k, f in enumerate(ok):
            S[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] += f.tip.cov_inputs
    return S, s2, dof_noise
