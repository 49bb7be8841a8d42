"""Is the session what its files say? The adequacy test every calibration method passes.

A pivot session is explained by two nested models: every frame's own free pose (6 unknowns per
frame, fitted from its own starts to convergence) and the pivot model (3 per frame and 6 shared,
:mod:`lightpen.model.bundle`). The test runs on every frame before any is rejected, and reads
the pattern of the misfit to name its likely cause:

1. **The files against each frame alone.** A point that no pose of its frame fits is an outlier;
   an LED that is one in most frames is that LED of the target file. The free poses' residuals
   are then tested for what a wrong file leaves in every frame: a score test, per candidate
   (the camera file's distortion, its focal length, the target file's LED heights, each LED's
   position), of the share of the residuals that the candidate's few parameters would explain,
   against the image noise and the std the file declares (``led_std``, ``intrinsics_std``).
   The most significant candidate beyond its declared std is the cause.
2. **Noise.** Free poses that fit their LEDs worse than LED centring can (``max_noise_px``, 0.5
   px by default) refuse the session.
3. **The pivot constraint.** Each frame's excess of the pivot model's residuals over its free
   pose's, in units of the noise, is chi^2(3) under the pivot model. Frames beyond its quantile
   at 1 - 0.01 / K do not fit the pivot of the others. A few scattered ones are slips (the
   methods may reject them); a quarter of the session or more, or a cluster (one group, a run
   of consecutive frames, the most tilted frames) is a misfit of the model: the session is
   refused, and the refusal says where the tip moved (two runs of frames that each fit a pivot
   of their own), or that the misfit grows with the tilt (the target's layout), or that the
   frames share no pivot at all (not a pivot session).
4. **The frames together.** When every frame fits the pivot of the others, the pivot model's
   residuals of them all are scored, as in 1, for the camera file's focal length and
   distortion, the LEDs' heights, and a tip of their own for the frames after the group
   boundary (a tip knocked along an axis one group barely sees): a focal length off is
   absorbed by each free pose's distance, not by the pivot the frames share.

This module holds the diagnosis, on arrays; :mod:`lightpen.calibrate.ml.adequacy` gathers the
evidence from a joint fit and runs it for every method.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2, spearmanr

from ..errors import InputError, ModelError
from ..stats import chi2_isf

__all__ = [
    "MAX_NOISE_PX",
    "CAMERA_CAUSES",
    "JOINT_CAMERA_SHARE",
    "CameraScores",
    "Evidence",
    "Suspect",
    "check_max_noise",
    "diagnose",
    "check_rejections",
    "clusters",
    "joint_camera_message",
    "joint_camera_suspects",
    "pivot_message",
    "quiet_misfit",
    "suspect_scores",
]

MAX_NOISE_PX = 0.5
"""Default bound on the image noise LED centring can give, px (``--max-noise`` raises it)."""

FALSE_ALARM = 0.01
"""Chance that a clean session has a frame flagged, and (separately) a file suspected."""

LED_OUTLIER_SHARE = 0.5
"""An LED that no free pose fits in at least this share of its frames is off in the file."""

TILT_RHO = 0.6
"""Rank correlation of the frames' excess with their viewing angle that blames the layout."""

SUSPECT_SHARE = 0.1
CAMERA_CAUSES = ("distortion", "focal", "aspect")  # the suspects of the camera file
"""A file suspect must explain at least this share of the free poses' residuals."""


SHARED_SLOT = {"aspect": "focal"}
"""Candidates tested in another's share of the false-alarm rate: fx and fy's aspect and their
common focal length are the two parts of one question, the camera file's focal lengths.
Counted apart, the aspect's test lowered every other's level, and a cross session whose focal
length is 3 % off (benchmarks/wrong_files.py) went from refused (p = 2.1e-3 against 2.5e-3)
to a tip far off with exit 0."""


def check_max_noise(value: float, flag: str = "--max-noise") -> float:
    """``max_noise_px`` validated: a finite number of px > 0 (InputError naming ``flag``)."""
    if not (np.isfinite(value) and 0 < value <= 100):
        raise InputError(f"must be a number of px in (0, 100], got {value!r}", flag)
    return float(value)


@dataclass(frozen=True)
class Suspect:
    """A part of a file that would explain a systematic share of the free poses' residuals.

    Parameters
    ----------
    cause : str
        ``distortion``, ``focal``, ``heights`` or ``led`` (then ``led`` is its number).
    share : float
        Share of the free poses' residual sum of squares it explains.
    log_p : float
        Log of the chance of so large a share under the declared std.
    size : float
        Its estimated correction: mm (layout), relative (focal), px at the image corner
        (distortion).
    led : int
        1-based LED number for ``led``; 0 otherwise.
    explained : float
        The residuals' sum of squares it explains, in units of the noise variance.
    dof : int
        Its number of parameters.
    significant : bool
        Beyond the false-alarm rate, the least share and the least size that counts.
    big : bool
        At least the least size that counts, and no more than a linear correction can name.
    """

    cause: str
    share: float
    log_p: float
    size: float
    led: int = 0
    explained: float = 0.0
    dof: int = 1
    significant: bool = True
    big: bool = True


@dataclass(frozen=True)
class Evidence:
    """What the free poses and the pivot fit say about a session (every frame, none rejected).

    Parameters
    ----------
    names : list of str
        The frames, in the order given.
    groups : list
        Each frame's group (1, 2 or None).
    view_deg : ndarray of shape (K,)
        Each frame's viewing angle: between the target's normal and the line of sight, deg.
    sigma_free : float
        Image noise of the free poses, robust (px).
    n_points : int
        Points in the free poses' fit (outliers left out).
    excess : ndarray of shape (K,)
        Per frame, pivot-fit SSR minus free-pose SSR over sigma_free^2 (chi^2(3) if it fits).
    led_outliers : ndarray of shape (N, 2)
        Per LED, the frames where no free pose fits it and the frames where it is seen.
    suspects : list of Suspect
        File parts that explain the free poses' residuals beyond their declared std, the most
        significant first.
    target_name, camera_name : str
        How the messages name the files.
    split_fit : callable or None
        ``split_fit(index) -> excess`` refits the pivot model on a subset of frames (indices into
        ``names``) and returns their excess, for finding where the tip moved.
    split_score : callable or None
        ``split_score(index) -> float``: a cheap misfit of one pivot for a subset of frames (the
        algebraic pivot on their free poses), to rank the places where the tip may have moved.
    pivot_suspects : callable or None
        ``pivot_suspects(index) -> list of Suspect``: the camera file's parts and the LEDs'
        heights scored against the pivot model's residuals of the frames ``index`` (not only
        against their free poses': a focal length off mimics each frame's distance, which a
        free pose absorbs, but not the pivot the frames share).
    false_alarm : float
        The chance that a clean session has a frame flagged, and (separately) a file suspected:
        :data:`FALSE_ALARM`, lower where several sessions are judged as one (a fixture's).
    camera_scores : callable or None
        ``camera_scores(index) -> CameraScores``: the pieces of the camera file's score test
        against the pivot model's residuals of the frames ``index``, for a joint test of
        several sessions (:func:`joint_camera_suspects`).
    deferred : tuple of str
        Causes of :data:`CAMERA_CAUSES` that this session's quiet test leaves to a joint test
        of the sessions that share its camera (a fixture's): not judged here.
    """

    names: list
    groups: list
    view_deg: np.ndarray
    sigma_free: float
    n_points: int
    excess: np.ndarray
    led_outliers: np.ndarray
    suspects: list = field(default_factory=list)
    target_name: str = "the target file"
    camera_name: str = "the camera file"
    split_fit: Callable | None = None
    split_score: Callable | None = None
    pivot_suspects: Callable | None = None
    false_alarm: float = FALSE_ALARM
    camera_scores: Callable | None = None
    deferred: tuple = ()

    @property
    def threshold(self) -> float:
        """The chi^2(3) quantile at 1 - false_alarm / K beyond which a frame does not fit."""
        return float(chi2_isf(self.false_alarm / max(len(self.names), 1), 3))

    @property
    def flagged(self) -> np.ndarray:
        """ndarray of shape (K,), bool: frames that do not fit the pivot of the others."""
        return self.excess > self.threshold


def _frames(names: list, index) -> str:
    index = list(index)
    shown = ", ".join(names[k] for k in index[:4])
    return shown + (f" and {len(index) - 4} more" if len(index) > 4 else "")


def clusters(ev: Evidence, index: np.ndarray) -> str:
    """How the frames ``index`` (sorted) cluster, in words, or "" if they are scattered.

    A cluster: 3 or more frames that are all of one group and at least half of it; a run of 3 or
    more consecutive frames; or 3 or more frames that are the session's most tilted.
    """
    index = np.sort(np.asarray(index, dtype=int))
    n = index.size
    if n < 3:
        return ""
    groups = [ev.groups[k] for k in index]
    if groups[0] is not None and all(g == groups[0] for g in groups):
        size = sum(g == groups[0] for g in ev.groups)
        if n * 2 >= size:
            return f"{n} of the {size} frames of group {groups[0]}"
    runs = np.split(index, np.flatnonzero(np.diff(index) != 1) + 1)
    longest = max(runs, key=len)
    if len(longest) >= 3:
        return f"a run of {len(longest)} consecutive frames ({_frames(ev.names, longest)})"
    order = np.argsort(-ev.view_deg, kind="stable")
    if set(order[:n].tolist()) == set(index.tolist()):
        return f"the {n} most tilted frames"
    return ""


def _led_message(ev: Evidence) -> str | None:
    bad, seen = ev.led_outliers[:, 0], ev.led_outliers[:, 1]
    share = np.where(seen > 0, bad / np.maximum(seen, 1), 0.0)
    worst = int(np.argmax(share))
    if bad[worst] >= 3 and share[worst] >= LED_OUTLIER_SHARE:
        return (
            f"LED {worst + 1} does not fit {ev.target_name}'s layout in {int(bad[worst])} of "
            f"{int(seen[worst])} frames, the others do: LED {worst + 1}'s coordinates in the "
            "file are wrong (or another spot is taken for it in every frame); check them, or "
            "calibrate the layout with --refine-target"
        )
    return None


def _suspect_message(ev: Evidence, s: Suspect) -> str:
    head = f"the frames' residuals are systematic ({100 * s.share:.0f} % of them"
    if s.cause == "distortion":
        return (
            f"{head} grow toward the image border as a wrong lens distortion would, about "
            f"{s.size:.2g} px at the corner): {ev.camera_name}'s distortion coefficients do not "
            "describe this lens (their sign, or a camera calibrated with another lens or "
            "resolution); recalibrate the camera"
        )
    if s.cause == "focal":
        return (
            f"{head} are those of a focal length {100 * s.size:+.2g} % off): "
            f"{ev.camera_name}'s camera_matrix does not describe this camera (another lens, "
            "zoom or resolution?); recalibrate the camera"
        )
    if s.cause == "aspect":
        return (
            f"{head} are those of fx and fy {100 * s.size:.2g} % off in opposite ways, the "
            f"pixels' aspect): {ev.camera_name}'s camera_matrix does not describe this camera "
            "to the accuracy it declares (intrinsics_std); recalibrate the camera, or declare "
            "its calibration's std"
        )
    if s.cause == "led":
        return (
            f"{head} fit LED {s.led} moved by about {s.size:.2g} mm): LED {s.led}'s coordinates "
            f"in {ev.target_name} are wrong; check them, or calibrate the layout with "
            "--refine-target"
        )
    return (
        f"{head} grow with the tilt as LED heights {s.size:.2g} mm off the file's would): "
        f"the tilted frames do not fit {ev.target_name}'s LED layout; check the file (the "
        "LEDs' z), or calibrate the layout with --refine-target"
    )


PART_ALARM = 1e-3
"""Chance that a part of a clean session (the frames before or after a cut) does not fit one
pivot: the parts of a session whose tip moved must each fit theirs."""


def _tip_moved(ev: Evidence) -> str | None:
    """Two runs of frames (in the order given) that each fit a pivot of their own."""
    split_fit, split_score = ev.split_fit, ev.split_score
    if split_fit is None:
        return None
    K = len(ev.names)
    g = ev.groups
    tried: dict = {}

    def total(c: int) -> float:  # the two parts' excess; tried[c] says whether each fits
        if c not in tried:
            ea, eb = split_fit(np.arange(c)), split_fit(np.arange(c, K))
            fits = bool(
                ea.sum() <= chi2_isf(PART_ALARM, max(3 * c - 6, 1))
                and eb.sum() <= chi2_isf(PART_ALARM, max(3 * (K - c) - 6, 1))
            )
            tried[c] = (float(ea.sum() + eb.sum()), fits)
        return tried[c][0]

    between = [k for k in range(3, K - 2) if g[k] != g[k - 1]]
    for c in between:
        total(c)
    if not any(tried[c][1] for c in between) and split_score is not None and K >= 8:
        cuts = range(4, K - 3)  # ranked by the cheap score; the best two refitted
        score = {c: split_score(np.arange(c)) + split_score(np.arange(c, K)) for c in cuts}
        for c in sorted(score, key=lambda c: score[c])[:2]:
            total(c)
    good = [c for c, (_, fits) in tried.items() if fits]
    if not good:
        return None
    c = min(good, key=total)
    where = f"between frames {ev.names[c - 1]!r} and {ev.names[c]!r}"
    if g[c - 1] != g[c] and g[c - 1] is not None and g[c] is not None:
        where = f"between group {g[c - 1]} and group {g[c]} ({where})"
    return (
        f"the tip moved {where}: the {c} frames before and the {K - c} after each fit a pivot "
        "of their own, not one together (a knocked or loose probe, or the tip lifted out of "
        "the cone); take the session again"
    )


MOVE_ALARM = 1e-3
"""Chance that a clean session is said, in the frames together, to have a tip of its own after
the group boundary. Stricter than :data:`FALSE_ALARM`: the move's score has weakly determined
directions (y in the tilts, z in the in-plane rotations), and on 40 clean sessions of the
paper's experiment (tests/test_fuzz_runs.py) 2 scored below 0.005, where a chi^2 gives 0.2."""

MISFIT_SHARE = 0.5
"""A cause named from the pivot model's residuals of a refused session explains at least this
share of the frames' excess over their free poses (beyond the noise's)."""


def group_boundary(groups: list, index) -> int | None:
    """The position in ``index`` of the first frame after the first change of group with 3
    frames or more each side (both groups given), or None."""
    g = [groups[k] for k in index]
    for c in range(3, len(g) - 2):
        if g[c] != g[c - 1] and g[c] is not None and g[c - 1] is not None:
            return c
    return None


def _pivot_cause(ev: Evidence, index: np.ndarray, quiet: bool) -> Suspect | None:
    """The cause the pivot model's residuals of the frames ``index`` point to, or None.

    ``quiet``: the frames each fit the pivot of the others, and a cause must be significant
    beyond the noise and the declared std; otherwise (a session refused for its misfit) it must
    explain :data:`MISFIT_SHARE` of the misfit and be at least the least size that counts."""
    if ev.pivot_suspects is None or len(index) < 5:
        return None
    found = ev.pivot_suspects(np.asarray(index, dtype=int))
    if quiet:
        move = np.log(MOVE_ALARM * ev.false_alarm / FALSE_ALARM)
        found = [
            x for x in found
            if x.significant and x.big and (x.cause != "moved" or x.log_p < move)
            and x.cause not in ev.deferred
        ]  # fmt: skip
    else:
        misfit = float(np.sum(ev.excess[index])) - (3 * len(index) - 6)
        found = [x for x in found if x.big and x.explained >= MISFIT_SHARE * misfit > 0]
    found = _simplest_first(found)
    return found[0] if found else None


def _pivot_suspect_message(ev: Evidence, s: Suspect) -> str:
    if s.cause == "focal":
        return (
            "the frames fit one pivot only with a focal length about "
            f"{100 * s.size:.2g} % off {ev.camera_name}'s: its camera_matrix does not describe "
            "this camera (another lens, zoom or resolution?); recalibrate the camera"
        )
    return _suspect_message(ev, s)


def _quiet_move_message(ev: Evidence, keep: np.ndarray, s: Suspect) -> str:
    c = group_boundary(ev.groups, keep) or 0  # (the candidate exists only where there is one)
    a, b = keep[c - 1], keep[c]
    return (
        f"the tip moved between group {ev.groups[a]} and group {ev.groups[b]} (between frames "
        f"{ev.names[a]!r} and {ev.names[b]!r}, by about {s.size:.2g} mm): the {c} frames "
        f"before and the {len(keep) - c} after fit a tip of their own better than one "
        "together (a knocked or loose probe, or the tip lifted out of the cone); take the "
        "session again"
    )


def pivot_message(ev: Evidence, index: np.ndarray, how: str) -> str:
    cause = _pivot_cause(ev, np.arange(len(ev.names)), quiet=False)
    if cause is not None and cause.cause != "moved":
        return _pivot_suspect_message(ev, cause)
    moved = _tip_moved(ev)
    if moved:
        return moved
    rho = spearmanr(ev.excess, ev.view_deg)[0] if np.ptp(ev.view_deg) > 0 else 0.0
    n, K = index.size, len(ev.names)
    order = np.argsort(-ev.view_deg, kind="stable")
    among_tilted = n > 0 and set(index.tolist()) <= set(order[: max(2 * n, n + 2)].tolist())
    if (np.isfinite(rho) and rho > TILT_RHO) or (among_tilted and n * 2 <= K):
        return (
            f"the misfit grows with the tilt ({n} of {K} frames{', ' + how if how else ''} do "
            "not fit the pivot of the others, the most tilted): the tilted frames do not fit "
            f"{ev.target_name}'s LED layout (the LEDs' heights?) or {ev.camera_name}'s focal "
            "length; check both, or calibrate the layout with --refine-target"
        )
    how = f"{how}; " if how else ""
    return (
        f"the frames do not share one pivot point: {n} of {K} frames ({how}"
        f"{_frames(ev.names, index)}) do not fit the pivot of the others, each fitting its own "
        f"pose to {ev.sigma_free:.2g} px: is this a pivot session (not a measuring run), and "
        "did the tip stay in the cone?"
    )


def quiet_misfit(ev: Evidence, keep: np.ndarray) -> str | None:
    """What the frames ``keep`` (each fitting the pivot of the others) say together: a tip
    that moved between the groups, or a file part, that the pivot model's residuals point to
    beyond the noise and the declared std. The refusal's line, or None."""
    cause = _pivot_cause(ev, keep, quiet=True)
    if cause is None:
        return None
    if cause.cause == "moved":
        return _quiet_move_message(ev, np.asarray(keep, dtype=int), cause)
    return _pivot_suspect_message(ev, cause)


def diagnose(ev: Evidence, max_noise_px: float = MAX_NOISE_PX) -> np.ndarray:
    """Refuse a session its files or the pivot model cannot explain; return the slips.

    Parameters
    ----------
    ev : Evidence
    max_noise_px : float
        The largest image noise accepted, px.

    Returns
    -------
    ndarray of int
        The frames (indices into ``ev.names``) that do not fit the pivot of the others and that
        are few and scattered: slips, which a method may reject.

    Raises
    ------
    ModelError
        With one line naming the likely cause.
    """
    led = _led_message(ev)
    if led:
        raise ModelError(led)
    if ev.suspects:
        first = ev.suspects[0]
        text = _suspect_message(ev, first)
        camera = set(CAMERA_CAUSES)
        other = [s for s in ev.suspects[1:] if (s.cause in camera) != (first.cause in camera)]
        if other and other[0].share >= 0.8 * first.share:
            text += "; or " + _suspect_message(ev, other[0]).split("): ", 1)[1]
        raise ModelError(text)
    if ev.sigma_free > max_noise_px:
        raise ModelError(
            f"the frames' own poses fit their LEDs to only {ev.sigma_free:.2g} px, more than "
            f"LED centring gives (at most {max_noise_px:g} px; --max-noise raises the bound): "
            f"check {ev.camera_name}, {ev.target_name} and the detections"
        )
    flagged = np.flatnonzero(ev.flagged)
    K = len(ev.names)
    how = "" if flagged.size * 4 >= 3 * K else clusters(ev, flagged)
    if flagged.size * 4 >= K or how:
        raise ModelError(pivot_message(ev, flagged, how))
    quiet = quiet_misfit(ev, np.flatnonzero(~ev.flagged))
    if quiet:
        raise ModelError(quiet)
    return flagged


def check_rejections(ev: Evidence, rejected: list, led_points: np.ndarray | None = None) -> None:
    """Refuse when what a method rejected is a misfit, not outliers.

    Rejected frames that are a quarter of the session or more, or that cluster
    (:func:`clusters`), are refused with the diagnosis; so is an LED rejected as an outlier
    point in most of the frames that see it (that LED of the target file).

    Parameters
    ----------
    ev : Evidence
    rejected : list of str
        Names of the frames rejected as slipped.
    led_points : ndarray of shape (N, 2), optional
        Per LED, the frames where its point was rejected and the frames where it is seen.

    Raises
    ------
    ModelError
    """
    if led_points is not None:
        led = _led_message(dataclasses.replace(ev, led_outliers=np.asarray(led_points)))
        if led:
            raise ModelError(led)
    pos = {n: k for k, n in enumerate(ev.names)}
    index = np.array(sorted(pos[n] for n in rejected if n in pos), dtype=int)
    K = len(ev.names)
    how = "" if index.size * 4 >= 3 * K else clusters(ev, index)
    if index.size and (index.size * 4 >= K or how):
        raise ModelError(pivot_message(ev, index, how))


def suspect_scores(
    A: np.ndarray | None,
    r: np.ndarray,
    w: np.ndarray,
    candidates: dict,
    sigma: float,
    sources: tuple | None = None,
    project: Callable | None = None,
    min_share: float = SUSPECT_SHARE,
    keep_all: bool = False,
    false_alarm: float = FALSE_ALARM,
) -> list[Suspect]:
    """Score test of each candidate file part against the free poses' residuals.

    Under the null hypothesis the residuals are the image noise plus what the files' declared
    std (``sources``) allow: the sources enter as nuisance parameters J_s held to 0 by their
    std S (the generalised least squares of the residuals' covariance
    sigma^2 I + J_s S J_s^T), so that a candidate's score is net of what they can explain
    where they can explain it, and at the noise alone elsewhere. With Q the projector out of
    the model's and the sources' columns (the latter ridge-regularised by sigma^2 S^-1),
    b = C^T Q r and G = C^T Q C, b^T G^-1 b / sigma^2 is chi^2 with the candidate's number
    of parameters.

    Parameters
    ----------
    A : ndarray of shape (K, N, 2, 6)
        Each frame's pose Jacobian (rotation, translation) at its free pose.
    r : ndarray of shape (K, N, 2)
        The free poses' residuals, px.
    w : ndarray of shape (K, N)
        1 for the points in the fit.
    candidates : dict of str to (C, size_of, led, floor[, ceiling])
        Per candidate: its Jacobian C of shape (K, N, 2, m), the size of a correction (callable
        on the (m,) correction), its LED number (0 if none) and the smallest size that counts
        (a file is not blamed for less than a real pen's tolerances: a layout's hundredths of a
        millimetre are the ``led_std`` a file declares, or ``--refine-target``'s job); and
        optionally the largest size a linear correction can name (``big`` is False beyond).
    sigma : float
        Image noise, px.
    sources : tuple (J_s, std) or None
        The declared uncertain inputs: their Jacobian of shape (K, N, 2, S) and their std of
        shape (S,) (inf: not known at all).
    project : callable or None
        ``project(X, Y)`` -> X^T W (I - P) Y summed over the frames, for another model than the
        free poses (``A`` is then not used): the pivot model's, whose per-frame rotations and
        shared tip and pivot are projected out.
    min_share : float
        The least share of the residuals' sum of squares a suspect must explain.
    keep_all : bool
        Return every candidate scored (``significant`` says which pass), not only those that
        pass.
    false_alarm : float
        The chance that a clean session has a file suspected, shared by the candidates.

    Returns
    -------
    list of Suspect
        Those beyond the false-alarm rate and explaining at least ``SUSPECT_SHARE`` of the
        residuals, the most significant first.
    """

    Af = np.zeros((0, 0, 2, 0)) if A is None else np.asarray(A, dtype=np.float64)

    def free(X, Y):  # sum over frames of X^T (I - P_A) Y, weighted
        XtY = np.einsum("knia,kn,knib->kab", X, w, Y)
        AtX = np.einsum("knia,kn,knib->kab", Af, w, X)
        AtY = np.einsum("knia,kn,knib->kab", Af, w, Y)
        return np.sum(XtY - np.swapaxes(AtX, 1, 2) @ Ai @ AtY, axis=0)

    if project is None:
        Ai = np.linalg.pinv(np.einsum("knia,kn,knib->kab", Af, w, Af), hermitian=True)
    proj = free if project is None else project
    total = float(np.sum(w * np.sum(r * r, axis=-1)))
    n_tests = max(len({SHARED_SLOT.get(name, name) for name in candidates}), 1)
    ridge = None  # the declared inputs as nuisance parameters held by their std
    if sources is not None:
        var_s = np.minimum(np.asarray(sources[1], dtype=np.float64), 1e3) ** 2
        if np.any(var_s > 0):
            Z = sources[0][..., var_s > 0]
            H = proj(Z, Z) + sigma**2 * np.diag(1.0 / var_s[var_s > 0])
            ridge = (Z, np.linalg.pinv(H, hermitian=True), proj(Z, r[..., None])[:, 0])
    out = []
    for name, (C, size_of, led, floor, *ceiling) in candidates.items():
        G = proj(C, C)
        b = proj(C, r[..., None])[:, 0]
        ev, V = np.linalg.eigh(G)
        good = ev > 1e-9 * max(ev.max(), 1e-300)
        if not good.any():
            continue
        bg = V[:, good].T @ b
        explained = float(np.sum(bg * bg / ev[good]))  # at the image noise alone
        if ridge is not None:  # net of what the declared inputs can explain
            CZ = proj(C, ridge[0])
            G = G - CZ @ ridge[1] @ CZ.T
            b = b - CZ @ ridge[1] @ ridge[2]
        test = _score_test(G, b, sigma**2)
        if test is None:
            continue
        stat, dof, theta = test
        log_p = float(chi2.logsf(stat, dof))
        size = size_of(theta)
        significant = bool(
            log_p < np.log(false_alarm / n_tests)
            and explained >= min_share * total
            and size >= floor
        )
        if significant or keep_all:
            out.append(
                Suspect(
                    name.split(" ")[0], explained / total, log_p, size, led,
                    explained / sigma**2, dof, significant,
                    floor <= size <= (ceiling[0] if ceiling else np.inf),
                )
            )  # fmt: skip
    return _simplest_first(out)


JOINT_CAMERA_SHARE = 0.5
"""The camera file's share of a fixture's false-alarm rate in its joint test: its two of a
session's four suspect slots against the pivot model (the focal lengths, the distortion; the
LEDs' heights, a moved tip), whose others stay with each session at its share."""


@dataclass(frozen=True)
class CameraScores:
    """One session's pieces of the camera file's score test against the pivot model, for a
    joint test of several sessions that share the camera and the target
    (:func:`joint_camera_suspects`). All in units of the session's noise variance.

    With Q the projector out of the pivot model's Jacobian, C the candidates' Jacobians
    (stacked), Z the declared inputs' (the layout's tolerance, the intrinsics' std) and r the
    residuals: ``info = C^T Q C``, ``score = C^T Q r``, ``cross = C^T Q Z``,
    ``nuisance_info = Z^T Q Z``, ``nuisance_score = Z^T Q r``.

    Parameters
    ----------
    columns : dict of str to slice
        Each candidate's columns in the stacked vectors (``focal``, ``aspect``,
        ``distortion``).
    info : ndarray of shape (m, m)
    score : ndarray of shape (m,)
    cross : ndarray of shape (m, S)
    nuisance_info : ndarray of shape (S, S)
    nuisance_score : ndarray of shape (S,)
    nuisance_var : ndarray of shape (S,)
        The declared inputs' variances (shared by the sessions: one pen, one camera).
    sizes : dict of str to (callable, float, float)
        Per candidate: the size of a correction, the least size that counts and the largest a
        linear correction can name (as :func:`suspect_scores`'s candidates).
    """

    columns: dict
    info: np.ndarray
    score: np.ndarray
    cross: np.ndarray
    nuisance_info: np.ndarray
    nuisance_score: np.ndarray
    nuisance_var: np.ndarray
    sizes: dict


def joint_camera_suspects(
    scores: list[CameraScores], false_alarm: float = FALSE_ALARM * JOINT_CAMERA_SHARE
) -> list[Suspect]:
    """The camera file's parts scored against the pivot model's residuals of several sessions
    at once: one test of the camera they share, at one false-alarm rate for them all.

    The sessions are independent: their informations and scores add; the declared inputs are
    the same pen's and the same camera's in every session, held once by their std. Per
    candidate, with ``G = info - cross H^-1 cross^T``, ``b = score - cross H^-1
    nuisance_score`` (sums over sessions, ``H = nuisance_info + diag(1 / nuisance_var)``),
    ``b^T G^-1 b`` is chi^2 with the candidate's number of parameters.

    Parameters
    ----------
    scores : list of CameraScores
        One per session.
    false_alarm : float
        The chance that clean sessions have their camera suspected, shared by the candidates.

    Returns
    -------
    list of Suspect
        Every candidate scored (``significant`` and ``big`` say which count), the most
        significant first; ``share`` and ``explained`` are 0 (not defined over sessions).

    Notes
    -----
    The least sizes that count are a session's, except the focal length's (a session's test
    blames it only from 0.5 % off): a fixture's tip is the mean contacts' geometry, whose scale
    the focal length sets. A plate of four cones at 1930 mm whose camera file is 0.4 % off in
    focal length gave a fixture tip 6-9 of its std off along the stylus, where the four
    sessions' joint test had p = 4e-9 and an estimate of 0.38 %; the declared inputs (the
    layout's tolerance, the intrinsics' std) are in the test's null hypothesis already. A
    distortion under the least size (1 px at the image corner) moved that plate's fixture tip
    by less than 2 of its std (k1 0.01 and 0.02 off), and a clean simulated phantom was
    refused for 0.07 px without it.
    """
    if not scores:
        return []
    keys = ("info", "score", "cross", "nuisance_info", "nuisance_score")
    total = {k: np.sum([getattr(s, k) for s in scores], axis=0) for k in keys}
    first = scores[0]
    H = total["nuisance_info"] + np.diag(1.0 / first.nuisance_var)
    Hi = np.linalg.pinv(H, hermitian=True)
    n_tests = max(len({SHARED_SLOT.get(name, name) for name in first.columns}), 1)
    out = []
    for name, cols in first.columns.items():
        X = total["cross"][cols]
        G = total["info"][cols, cols] - X @ Hi @ X.T
        b = total["score"][cols] - X @ Hi @ total["nuisance_score"]
        test = _score_test(G, b)
        if test is None:
            continue
        stat, dof, theta = test
        log_p = float(chi2.logsf(stat, dof))
        size_of, floor, ceiling = first.sizes[name]
        floor = 0.0 if name == "focal" else floor
        size = size_of(theta)
        significant = bool(log_p < np.log(false_alarm / n_tests) and size >= floor)
        out.append(Suspect(name, 0.0, log_p, size, 0, 0.0, dof, significant,
                           floor <= size <= ceiling))  # fmt: skip
    return sorted(out, key=lambda s: s.log_p)


def joint_camera_message(s: Suspect, n_sessions: int, camera_name: str = "the camera file") -> str:
    """The refusal's line for a camera part that :func:`joint_camera_suspects` found."""
    if s.cause == "focal":
        what = f"a focal length about {100 * s.size:.2g} % off {camera_name}'s"
        why = "its camera_matrix does not describe this camera (another lens, zoom or resolution?)"
    elif s.cause == "aspect":
        what = f"fx and fy {100 * s.size:.2g} % off {camera_name}'s in opposite ways (the aspect)"
        why = (
            "its camera_matrix does not describe this camera to the accuracy it declares "
            "(intrinsics_std)"
        )
    else:
        what = f"a lens distortion about {s.size:.2g} px at the image corner off {camera_name}'s"
        why = (
            "its distortion coefficients do not describe this lens (their sign, or a camera "
            "calibrated with another lens or resolution)"
        )
    return (
        f"the {n_sessions} sessions together (one camera) fit their pivots only with {what}: "
        f"{why}; recalibrate the camera"
    )


def _score_test(G: np.ndarray, b: np.ndarray, scale: float = 1.0):
    """The score statistic ``b^T G^+ b / scale`` over the well-determined directions of the
    information ``G`` (m, m), its degrees of freedom and the correction ``-G^+ b`` (m,), or None
    where ``G`` determines no direction."""
    ev, V = np.linalg.eigh(0.5 * (G + G.T))
    good = ev > 1e-9 * max(ev.max(), 1e-300)
    if not good.any():
        return None
    Vg, eg = V[:, good], ev[good]
    bg = Vg.T @ b
    return float(np.sum(bg * bg / eg)) / scale, int(good.sum()), -(Vg @ (bg / eg))


def _simplest_first(suspects: list) -> list:
    """The suspects ordered by significance, except that one with fewer parameters goes first
    when the one that explains most explains not significantly more (chi^2 of the difference
    at 1e-3): a focal length (1 parameter) before the LED heights (N) that mimic it."""
    out = sorted(suspects, key=lambda s: s.log_p)
    if not out:
        return out
    most = max(out, key=lambda s: s.explained)
    for s in sorted(out, key=lambda s: s.dof):
        extra = max(most.dof - s.dof, 1)
        if s.explained >= most.explained - chi2_isf(1e-3, extra):
            return [s] + [x for x in out if x is not s]
    return out
