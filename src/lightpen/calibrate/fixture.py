"""The light pen on a fixture: each point's session as :mod:`lightpen.tracked.fixture` needs it.

Per session (the frames of one pivot on one fixture point): the joint maximum-likelihood fit
(:func:`lightpen.calibrate.ml.calibrate_ml`'s, its adequacy test at the session's share of the
false-alarm rate) gives the session's pivot tip and its covariance;
every frame's own PnP pose (:func:`lightpen.calibrate.pnp_pivot.frame_poses`, free of the pivot
constraint) gives the mean contact position ``mean_k (R_k p + t_k)`` for any tip p, and the
residuals ``R_k p_ml + t_k - q_ml`` the noise of that mean. The fixture fit, the pivot-only tip
(the sessions' ml tips combined) and their consistency are then the tracker's
(:func:`lightpen.tracked.fixture.calibrate_on_fixture`).

The camera file the sessions share is judged once, on all of them together
(:func:`lightpen.calibrate.adequacy.joint_camera_suspects`): its focal lengths and distortion
against every session's pivot-model residuals, at one false-alarm rate for the fixture's run,
where judged per session their false alarms added up.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..camera import Camera
from ..errors import DegenerateError, LightpenError, ModelError
from ..fixtures import Fixture
from ..observations import Frame
from ..target import Target
from ..tracked.fixture import (
    SLIDE_STEP_MM,
    FixtureResult,
    PointSession,
    calibrate_on_fixture,
    contact_note,
)
from .adequacy import (
    JOINT_CAMERA_SHARE,
    CameraScores,
    joint_camera_message,
    joint_camera_suspects,
)
from .ml import MLOptions
from .ml.estimator import fit_ml, result_of_fit
from .pnp_pivot import frame_poses
from .result import CalibrationResult

__all__ = ["light_pen_session", "calibrate_light_pen_on_fixture", "contact_for"]


def light_pen_session(
    name: str,
    camera: Camera,
    target: Target,
    frames: list[Frame],
    options: MLOptions | None = None,
    source: str | None = None,
) -> tuple[PointSession, CalibrationResult, CameraScores | None]:
    """One fixture point's session from its frames: the ml fit and the frames' free poses.

    Returns
    -------
    session : PointSession
        ``tip``/``tip_cov`` the ml fit's; the means over the frames ml used.
    ml : CalibrationResult
        The session's own calibration.
    scores : CameraScores or None
        With ``options.joint_camera``: the session's part of the joint test of the camera file
        (:func:`lightpen.calibrate.adequacy.joint_camera_suspects`), at the frames each fitting
        the pivot of the others.

    Raises
    ------
    DegenerateError
        The session's ml fit does not determine every axis of the tip, or too few frames.
    """
    opt = options or MLOptions()
    fit = fit_ml(camera, target, frames, opt)
    ml = result_of_fit(camera, target, fit, opt, intrinsics=True)
    ev = fit.evidence
    scores = None
    if opt.joint_camera and ev is not None and ev.camera_scores is not None:
        scores = ev.camera_scores(np.flatnonzero(~ev.flagged))
    if not np.all(ml.observable):
        raise DegenerateError(f"point {name}: the frames do not determine the tip", source)
    names, Rs, ts, _, _ = frame_poses(camera, target, frames)
    keep = np.array([n in set(ml.frames_used) for n in names], dtype=bool)
    R, t = Rs[keep], ts[keep]
    if R.shape[0] < 3:
        raise DegenerateError(f"point {name}: {R.shape[0]} frames with a pose", source)
    res = np.einsum("kij,j->ki", R, ml.tip) + t - ml.pivot
    n = R.shape[0]
    S = res.T @ res / max(n - 2, 1)
    session = PointSession(
        name=name,
        mean_rotation=R.mean(axis=0),
        mean_translation=t.mean(axis=0),
        mean_cov=S / n,
        tip=ml.tip,
        tip_cov=ml.tip_cov,
        rotations=R,
        translations=t,
        residuals=res,
        used=np.ones(n, dtype=bool),
        poses_used=n,
        poses_given=len(frames),
        rms_mm=float(np.sqrt(np.mean(np.sum(res * res, axis=1)))),
        source=source,
    )
    return session, ml, scores


def calibrate_light_pen_on_fixture(
    camera: Camera,
    target: Target,
    fixture: Fixture,
    sessions: dict,
    options: MLOptions | None = None,
    sources: dict | None = None,
    camera_source: str | None = None,
) -> tuple[FixtureResult, dict]:
    """The tip on a fixture from light-pen sessions (module docstring).

    Parameters
    ----------
    camera, target, fixture
    sessions : dict of str to list of Frame
        The frames of each fixture point's session, by point name.
    options : MLOptions, optional
    sources : dict of str to str, optional
        The file of each session, named in errors (a session's own fit refused: its point and
        its file).
    camera_source : str, optional
        The camera file, named by a refusal of it (the sessions' joint test).

    Returns
    -------
    result : FixtureResult
        The stylus's axis from the LED centroid to the tip.
    ml : dict of str to CalibrationResult
        Each session's own calibration.

    Raises
    ------
    ModelError
        A session's own adequacy test (each at its share of ``options.false_alarm``), or the
        joint test of the camera file over every session (at :data:`~lightpen.calibrate.
        adequacy.JOINT_CAMERA_SHARE` of it).
    DegenerateError
        A session does not determine the tip; see :func:`lightpen.tracked.fixture.
        calibrate_on_fixture`.
    """
    sources = sources or {}
    for name in sessions:
        fixture.index(name)
    options = options or MLOptions()
    alarm = options.false_alarm
    # one calibration judged on every session: each at its share of the false-alarm rate, or
    # a 12-point fixture's clean sessions were refused 12 times as often as one session's; the
    # camera file they share judged once, on them all
    options = replace(options, false_alarm=alarm / max(len(sessions), 1), joint_camera=True)
    points, mls, scores = {}, {}, []
    for name, frames in sessions.items():
        try:
            points[name], mls[name], score = light_pen_session(
                name, camera, target, frames, options, sources.get(name)
            )
        except LightpenError as exc:  # the session's own fit: name its point and its file
            if exc.source is not None:
                raise
            raise type(exc)(f"point {name}: {exc.message}", sources.get(name)) from None
        scores += [score] if score is not None else []
    found = [
        s for s in joint_camera_suspects(scores, alarm * JOINT_CAMERA_SHARE)
        if s.significant and s.big
    ]  # fmt: skip
    if found:
        raise ModelError(joint_camera_message(found[0], len(scores)), camera_source)
    result = calibrate_on_fixture(fixture, points, axis_origin=target.leds.mean(axis=0))
    return result, mls


CALIBRATE_HINT = "lightpen calibrate --fixture F.yaml --observations NAME=OBS ..."


def contact_for(
    results: list[CalibrationResult], camera: Camera, target: Target, sessions: list[list[Frame]]
) -> tuple[dict | None, str | None]:
    """What a light-pen result's std assumes of the contact, and a warning for a small tilt.

    Any method, one session or several (``--refine-target``: one tip from them all): the
    along-stylus sensitivity (:func:`lightpen.tracked.fixture.slide_sensitivity`) from the
    used frames' own PnP rotations (:func:`lightpen.calibrate.pnp_pivot.frame_poses`), each
    session's about its own mean, the stylus's axis from the LED centroid to the tip.

    Parameters
    ----------
    results : list of CalibrationResult
        One per session (the tip of the last is the one reported).
    camera, target
    sessions : list of list of Frame

    Returns
    -------
    note : dict or None
        The JSON note (``assumes``, ``tip_per_0.1mm_slide_mm``); None where the tip is not
        determined or no frame has a pose.
    warning : str or None
    """
    tip = results[-1].tip
    if not np.all(np.isfinite(tip)):
        return None, None
    moved = []
    d = tip - target.leds.mean(axis=0)
    d = d / np.linalg.norm(d)
    for result, frames in zip(results, sessions):
        used = set(result.frames_used)
        names, Rs, _, _, _ = frame_poses(camera, target, [f for f in frames if f.name in used])
        if len(names) >= 2:
            moved.append(np.einsum("kij,j->ki", Rs - Rs.mean(axis=0), d))
    if not moved:
        return None, None
    m = np.concatenate(moved)
    tilt = float(np.sqrt(np.mean(np.sum(m * m, axis=1))))
    sensitivity = SLIDE_STEP_MM / tilt if tilt > 0 else np.inf
    return contact_note(sensitivity, CALIBRATE_HINT)
