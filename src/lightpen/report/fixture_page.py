"""The fixture calibration's report: one self-contained HTML page for ``lightpen pivot --fixture
... --report`` and ``lightpen calibrate --fixture ... --report``.

What a user needs to judge a tip calibrated on a fixture (:mod:`lightpen.tracked.fixture`): the
verdict of the consistency test (its Mahalanobis distance on 3 degrees of freedom, and how far and
which way the pivot-only tip is off), the three tips (the result, the fixture's, the pivot-only)
with their 95 % ellipses on two planes through the stylus's axis, the fixture's residual at each
point against the std it was expected to have, each session's own pivot tip along the stylus, and
the budget with what each std includes (the pivot-only one assumes a contact that holds still).
"""

from __future__ import annotations

import os

import numpy as np
from matplotlib.figure import Figure

from .. import __version__
from ..fileio import atomic_write_text
from ..fixtures import Fixture
from ..stats import chi2_ppf
from ..tracked.fixture import (
    CONSISTENCY_CHI2,
    CONSISTENCY_LEVEL,
    SLIDE_STEP_MM,
    UNBALANCED,
    FixtureResult,
    slide_sensitivity_along,
)
from . import html as H
from .figures import _figure, to_png
from .html import fmt_num

__all__ = [
    "stylus_basis",
    "expected_residual_std",
    "fig_fixture_tips",
    "fig_fixture_residuals",
    "fixture_report",
    "write_fixture_report",
]

ELLIPSE_LEVEL = 0.95
_Z95 = 1.959963984540054
_TIPS = (  # what the tips figure draws, in its legend's order (the result last, on top)
    ("fixture", "C0", "s", "fixture tip"),
    ("pivot", "C3", "^", "pivot-only tip"),
    ("result", "k", "o", "result"),
)


def stylus_basis(axis: np.ndarray) -> np.ndarray:
    """The stylus's axis and two directions across it, marker frame.

    Parameters
    ----------
    axis : ndarray of shape (3,)
        Unit, from the marker (or the LED centroid) towards the tip.

    Returns
    -------
    ndarray of shape (3, 3)
        Rows: along (the axis), across 1 (the marker frame's coordinate axis most across the
        stylus, made perpendicular), across 2 (along x across 1).
    """
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    e1 = e - (e @ a) * a
    e1 /= np.linalg.norm(e1)
    return np.array([a, e1, np.cross(a, e1)])


def _tips(result: FixtureResult) -> dict:
    return {
        "result": (result.tip, result.tip_cov),
        "fixture": (result.fixture.tip, result.fixture.tip_cov),
        "pivot": (result.pivot_tip, result.pivot_cov),
    }


def _ellipse(cov2: np.ndarray, k: float, n: int = 121) -> np.ndarray:
    """Points (n, 2) of the ellipse ``x^T cov2^-1 x = k^2``."""
    w, v = np.linalg.eigh(0.5 * (cov2 + cov2.T))
    s = np.linspace(0.0, 2.0 * np.pi, n)
    circle = np.stack([np.cos(s), np.sin(s)], axis=1)
    return k * (circle * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def fig_fixture_tips(result: FixtureResult, truth_tip=None, frame: str = "marker") -> Figure:
    """The three tips with their 95 % ellipses, on two planes through the stylus's axis.

    Parameters
    ----------
    result : FixtureResult
    truth_tip : ndarray of shape (3,), optional
        A simulation's true tip (a star).
    frame : str
        The name of the tip's frame (``marker``, ``target``), for the axis labels.

    Returns
    -------
    Figure
        Two panels, across 1 and across 2 (:func:`stylus_basis`) against along the stylus, mm
        from the result's tip; each tip a point (gid ``<name>-<panel>``) with its ellipse
        (``<name>-ellipse-<panel>``): the marginal 95 % region of its covariance on the plane.
    """
    B = stylus_basis(result.axis)
    k = float(np.sqrt(chi2_ppf(ELLIPSE_LEVEL, 2)))
    tips = _tips(result)
    fig = _figure(11.0, 5.0)
    axes = fig.subplots(1, 2)
    for panel, (ax, j) in enumerate(zip(axes, (1, 2))):
        P = B[[j, 0]]  # horizontal across, vertical along
        for name, color, marker, label in _TIPS:
            tip, cov = tips[name]
            c = P @ (tip - result.tip)
            ring = c + _ellipse(P @ cov @ P.T, k)
            ax.plot(ring[:, 0], ring[:, 1], color=color, lw=1.2, gid=f"{name}-ellipse-{panel}")
            ax.plot(*c, ls="none", marker=marker, color=color, ms=4 if name == "result" else 8,
                    label=label, gid=f"{name}-{panel}", zorder=3)  # fmt: skip
        if truth_tip is not None:
            c = P @ (np.asarray(truth_tip, dtype=np.float64) - result.tip)
            ax.plot(*c, ls="none", marker="*", color="C2", ms=12, label="true tip",
                    gid=f"truth-{panel}")  # fmt: skip
        vec = ", ".join(f"{v:.2f}" for v in B[j])
        ax.set_xlabel(f"across the stylus {j}: ({vec}) in the {frame} frame (mm)")
        ax.set_ylabel("along the stylus, + towards the tip (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, fontsize=8,
                   frameon=False)  # fmt: skip
    return fig


def expected_residual_std(result: FixtureResult, fixture: Fixture) -> np.ndarray:
    """The std each of the fixture's residuals was expected to have, mm.

    A point's residual per coordinate: its mean contact's pose noise (the session's
    ``mean_cov``, the serial correlation in) and the fixture's std; a distance's: the two mean
    contacts' noise along the distance and the distance's std. Before the fit's own degrees of
    freedom (which make the residuals a little smaller) and before any Birge ratio.

    Returns
    -------
    ndarray of shape (N, 3) (a points fixture) or (M,) (distances)
    """
    f = result.fixture
    sessions = result.sessions
    if fixture.kind == "points":
        own = fixture.point_std
        s2 = own**2 if own is not None else np.full(len(sessions), f.fixture_std**2)
        return np.sqrt(np.array([np.diag(s.mean_cov) for s in sessions]) + s2[:, None])
    m = np.array([s.contact(f.tip) for s in sessions])
    lengths = fixture.length_std
    out = []
    for k, (i, j) in enumerate(np.asarray(fixture.pairs)):
        u = (m[i] - m[j]) / np.linalg.norm(m[i] - m[j])
        s2 = lengths[k] ** 2 if lengths is not None else f.fixture_std**2
        out.append(u @ (sessions[i].mean_cov + sessions[j].mean_cov) @ u + s2)
    return np.sqrt(np.array(out))


def fig_fixture_residuals(result: FixtureResult, fixture: Fixture) -> Figure:
    """The fixture's residual at each point (or distance), mm, with its expected 2 std.

    Returns
    -------
    Figure
        A points fixture: the residual vector's three coordinates per point (bars labelled
        ``x``, ``y``, ``z``), pose frame; a distances fixture: the signed residual per distance
        (``residual``). Each with its expected +/- 2 std (:func:`expected_residual_std`; error
        bars labelled ``_expected-x`` ..., or ``_expected``).
    """
    f = result.fixture
    std = expected_residual_std(result, fixture)
    labels = list(f.residuals)
    k = np.arange(len(labels), dtype=float)
    fig = _figure(11.0, 3.8)
    ax = fig.subplots()
    if f.residual_vectors is not None:
        vec = np.array([f.residual_vectors[n] for n in labels])
        width = 0.26
        for c in range(3):
            x = k + (c - 1) * width
            ax.bar(x, vec[:, c], width, color=f"C{c}", label="xyz"[c])
            ax.errorbar(x, np.zeros_like(x), yerr=2.0 * std[:, c], fmt="none", ecolor="0.45",
                        capsize=3, lw=1, label=f"_expected-{'xyz'[c]}")  # fmt: skip
    else:
        r = np.array([f.residuals[n] for n in labels])
        ax.bar(k, r, 0.5, color="C0", label="residual")
        ax.errorbar(k, np.zeros_like(k), yerr=2.0 * std, fmt="none", ecolor="0.45", capsize=4,
                    lw=1, label="_expected")  # fmt: skip
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(k, [n.replace("$", r"\$") for n in labels])
    ax.set_ylabel("residual (mm)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=3, fontsize=8, frameon=False)
    return fig


def _vec(v, digits: int = 4) -> list:
    return [fmt_num(x, digits) for x in v]


def _result_rows(result: FixtureResult, truth_tip) -> list:
    f = result.fixture
    total = result.tip_std_total
    rows = [
        ["tip (the result)", *_vec(result.tip), "mm"],
        ["total std", *_vec(total), "mm"],
        [
            "95 % interval (total)",
            *[
                f"{fmt_num(t - _Z95 * s)} ... {fmt_num(t + _Z95 * s)}"
                for t, s in zip(result.tip, total)
            ],
            "mm",
        ],  # fmt: skip
        ["fixture tip", *_vec(f.tip), "mm"],
        ["fixture tip std", *_vec(np.sqrt(np.diag(f.tip_cov))), "mm"],
        ["pivot-only tip", *_vec(result.pivot_tip), "mm"],
        ["pivot-only std (contact held still)", *_vec(np.sqrt(np.diag(result.pivot_cov))), "mm"],
    ]
    if truth_tip is not None:
        err = result.tip - truth_tip
        rows += [
            ["true tip (simulation)", *_vec(truth_tip), "mm"],
            ["error = tip - truth", *_vec(err), "mm"],
            ["error / total std", *_vec(err / total, 2), ""],
        ]
    return rows


def _cross_text(cross: np.ndarray) -> str:
    if not np.any(cross):
        return "zero: the frames' errors are independent (a session's mean and tip do not covary)"
    return (
        "both tips come from the same poses: their covariance (largest |entry| "
        f"{np.max(np.abs(cross)):.2g} mm^2) is in the test"
    )


def _consistency_blocks(result: FixtureResult, frame: str) -> list:
    """The verdict (boxed) and the test's numbers."""
    C = result.fixture.tip_cov + result.pivot_cov - result.cross_cov - result.cross_cov.T
    std_along = float(np.sqrt(result.axis @ C @ result.axis))
    d = result.pivot_tip - result.fixture.tip
    direction = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else d
    title = "Consistent" if result.consistent else "Inconsistent"
    box = H.notice(
        f"{title}: fixture and pivot-only tips", [result.verdict],
        kind="ok" if result.consistent else "error",
    )  # fmt: skip
    way = "farther out" if result.along_mm > 0 else "shorter"
    rows = [
        ["Mahalanobis distance", f"{np.sqrt(result.chi2):.2f} std (chi-square {result.chi2:.2f})"],
        ["degrees of freedom", "3 (the tip's three coordinates)"],
        [
            "threshold",
            f"chi-square {CONSISTENCY_CHI2:.2f} ({100 * CONSISTENCY_LEVEL:g} % level; "
            f"Mahalanobis {np.sqrt(CONSISTENCY_CHI2):.2f})",
        ],
        ["verdict", "consistent" if result.consistent else "inconsistent"],
        [
            "pivot-only minus fixture, along the stylus",
            f"{result.along_mm:+.3f} mm ({way}; {abs(result.along_mm) / std_along:.1f} std of "
            "the difference along it)",
        ],
        ["across the stylus", f"{result.across_mm:.3f} mm"],
        [
            "direction the pivot's tip is off",
            "(" + ", ".join(f"{v:.2f}" for v in direction) + f") in the {frame} frame; "
            f"{abs(float(direction @ result.axis)):.2f} of it along the stylus",
        ],
        [
            "smallest offset found 95 % of the time",
            f"{result.detectable_along_mm:.3f} mm along the stylus",
        ],
        ["cross-covariance", _cross_text(result.cross_cov)],
    ]
    return [box, H.table(None, rows, cls="kv")]


def _budget_blocks(result: FixtureResult, fixture: Fixture) -> list:
    """The fixture tip's budget, both tips' std and what each includes."""
    f = result.fixture
    birge = float(np.sqrt(f.birge))
    own = "estimated from its residuals" if f.fixture_std_estimated else "declared in the file"
    rows = [
        ["fixture tip: pose noise", "the sessions' mean contacts (serial correlation in)",
         *_vec(np.sqrt(np.diag(f.budget["pose noise"])))],
        ["fixture tip: the fixture's std", f"{1000 * f.fixture_std:.1f} um ({own})",
         *_vec(np.sqrt(np.diag(f.budget["fixture"])))],
        *([["fixture tip: slide over poses left out", "the contact's slide, where sessions "
            "left poses out (their mean contact is then off)",
            *_vec(np.sqrt(np.diag(f.budget[UNBALANCED])))]] if UNBALANCED in f.budget else []),
        ["fixture tip: total", "widened x" + f"{birge:.2f}" + (
            " (its residuals scatter more than declared: the Birge ratio)" if birge > 1 else
            " (its residuals within their declared scatter)"),
         *_vec(np.sqrt(np.diag(f.tip_cov)))],
        ["pivot-only tip", "the sessions' pivot tips combined; the contact held still",
         *_vec(np.sqrt(np.diag(result.pivot_cov)))],
        ["result", "combined" if result.consistent else "the fixture's tip alone",
         *_vec(result.tip_std_total)],
    ]  # fmt: skip
    sens = [slide_sensitivity_along(s.rotations, result.axis) for s in result.sessions]
    low, high = f"{min(sens):.2f}", f"{max(sens):.2f}"
    span = low if low == high else f"{low}-{high}"
    text = (
        "The fixture's tip comes from each point's mean contact: a contact that slides about its "
        "mean while the stylus turns does not bias it (where poses at one end of the turn were "
        "left out, the mean of the rest is off: the part 'slide over poses left out', where a "
        "slide is found), and its std holds the pose noise of those means and the fixture's own "
        "std. The pivot-only std assumes a contact that holds still: "
        f"at these sessions' tilt, {SLIDE_STEP_MM:g} mm of slide moves a session's pivot tip "
        f"{span} mm along the stylus, unseen in its residuals and its std (the consistency test "
        "above is what sees it)."
    )
    return [
        H.table(["std (mm)", "includes", "x", "y", "z"], rows, num_cols=(2, 3, 4)),
        H.paragraph(text),
    ]


def _residual_blocks(result: FixtureResult, fixture: Fixture) -> list:
    """The residuals' figure, their table and the sessions' table."""
    f = result.fixture
    std = expected_residual_std(result, fixture)
    cap = (
        "The fixture's residual at each "
        + ("point: its mean contact minus where the fitted fixture pose puts the point, per "
           "coordinate of the pose source's frame" if fixture.kind == "points" else
           "distance: the mean contacts' distance minus the fixture's")
        + " (mm); whiskers: +/- 2 of the std it was expected to have (the mean contact's pose "
        "noise and the fixture's std). A point far beyond its whiskers is a wrong point or a "
        "point touched in the wrong place."
    )  # fmt: skip
    blocks = [H.image(to_png(fig_fixture_residuals(result, fixture)), "fixture residuals", cap)]
    if f.residual_vectors is not None:
        rows = [
            [n, fmt_num(f.residuals[n], 3), *_vec(f.residual_vectors[n], 3),
             fmt_num(float(np.sqrt(np.sum(std[i] ** 2))), 3)]
            for i, n in enumerate(fixture.names)
        ]  # fmt: skip
        head = ["point", "|residual| mm", "x mm", "y mm", "z mm", "expected rms |r| mm"]
    else:
        rows = [[n, fmt_num(f.residuals[n], 3), fmt_num(s, 3)] for n, s in zip(f.residuals, std)]
        head = ["distance", "residual mm", "expected std mm"]
    blocks.append(H.table(head, rows, num_cols=tuple(range(1, len(head)))))
    summary = f"RMS {f.rms_mm:.3f} mm; chi-square {f.chi2:.1f} on {f.dof} degrees of freedom"
    if f.length is not None:
        summary += f"; common length {f.length:.3f} mm"
    blocks.append(H.paragraph(summary, cls="caption"))
    return blocks


def _session_rows(result: FixtureResult, what: dict) -> list:
    rows = []
    for s in result.sessions:
        along = float((s.tip - result.fixture.tip) @ result.axis)
        rows.append([
            s.name, str(what.get(s.name, s.source or "")), str(s.poses_used),
            fmt_num(s.rms_mm, 3), f"{along:+.3f}",
            fmt_num(slide_sensitivity_along(s.rotations, result.axis), 2),
        ])  # fmt: skip
    return rows


def fixture_report(
    result: FixtureResult, fixture: Fixture, *, what: dict | None = None,
    source: str = "tracker poses", frame: str = "marker", truth_tip=None,
    warnings: tuple = (),
) -> str:  # fmt: skip
    """The HTML page of a calibration on a fixture.

    Parameters
    ----------
    result : FixtureResult
    fixture : Fixture
    what : dict of str to str, optional
        Each point's session as the summary describes it (its file, its poses or frames).
    source : str
        The pose source (``tracker poses``, ``light-pen frames``), for the title.
    frame : str
        The tip's frame (``marker``, ``target``).
    truth_tip : ndarray of shape (3,), optional
        A simulation's true tip: error rows and a star in the figure.
    warnings : tuple of str
        Shown first (the result's and the command's).

    Returns
    -------
    str
        A self-contained HTML document (figures embedded as PNG data URIs, inline CSS, no
        scripts, no network references).
    """
    truth = None if truth_tip is None else np.asarray(truth_tip, dtype=np.float64).reshape(3)
    body = []
    if warnings:
        body.append(H.notice(f"Warnings ({len(warnings)})", list(warnings)))
    body.append(H.section("Consistency", _consistency_blocks(result, frame), "consistency"))
    tips_cap = (
        f"The result, the fixture's tip and the pivot-only tip, mm from the result, with their "
        f"{100 * ELLIPSE_LEVEL:g} % ellipses (each covariance's marginal on the plane), on two "
        "planes through the stylus's axis. A contact that slides as the stylus turns moves the "
        "pivot-only tip along the stylus; the fixture's tip does not move."
    )
    body.append(H.section("Result", [
        H.table(["", "x", "y", "z", "unit"], _result_rows(result, truth), num_cols=(1, 2, 3)),
        H.image(to_png(fig_fixture_tips(result, truth, frame)), "the tips and their ellipses",
                tips_cap),
    ], "numbers"))  # fmt: skip
    body.append(H.section("Uncertainty budget and what it includes",
                          _budget_blocks(result, fixture), "budget"))  # fmt: skip
    body.append(H.section("Fixture residuals", _residual_blocks(result, fixture), "residuals"))
    sessions = H.table(
        ["point", "session", "poses used", "pivot rms mm", "own pivot tip along the stylus, "
         "from the fixture's mm", f"tip per {SLIDE_STEP_MM:g} mm slide mm"],
        _session_rows(result, what or {}), num_cols=(2, 3, 4, 5),
    )  # fmt: skip
    body.append(H.section("Sessions", [sessions], "sessions"))
    subtitle = (
        f"fixture {fixture.name} ({len(fixture.names)} points, {fixture.kind}); "
        f"{len(result.sessions)} sessions of {source}"
    )
    footer = (
        f"lightpen {__version__}. Units: mm. Tips in the {frame} frame; residuals in the pose "
        "source's frame. 95 % interval: tip -/+ 1.96 std (normal approximation)."
    )
    return H.page("Tip calibration on a fixture", body, subtitle=subtitle, footer=footer)


def write_fixture_report(path: str | os.PathLike, result: FixtureResult, fixture: Fixture,
                         **kwargs) -> None:  # fmt: skip
    """Write :func:`fixture_report` to ``path`` atomically (UTF-8)."""
    atomic_write_text(path, fixture_report(result, fixture, **kwargs))
