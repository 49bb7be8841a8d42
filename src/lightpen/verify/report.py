"""The verification's HTML page: the decisions, and the guideline's chart of each error with its
expanded uncertainty against the maximum permissible error."""

from __future__ import annotations

import os

import numpy as np

from ..fileio import atomic_write_text
from ..report.figures import _figure, to_png
from ..report.html import Raw, esc, image, notice, page, paragraph, section, table
from .decision import CONFORMS, DOES_NOT_CONFORM
from .length import LengthTest
from .spat import SpatTest
from .sphere import SphereTest

__all__ = ["verification_report", "write_verification_report", "fig_length_errors"]

_STYLE = Raw(
    "<style>td.conforms { background: #eaf6ec; color: #1e5a2a; font-weight: 600; }"
    "td.fails { background: #fdecea; color: #b3261e; font-weight: 700; }"
    "td.undecided { background: #fff4e5; color: #a14b00; font-weight: 600; }</style>"
)
_CELL = {CONFORMS: "conforms", DOES_NOT_CONFORM: "fails"}


def _decision_cell(d: str | None) -> Raw:
    if d is None:
        return Raw("<td>-</td>")
    return Raw(f'<td class="{_CELL.get(d, "undecided")}">{d}</td>')


def fig_length_errors(test: LengthTest):
    """E per measurement (um) with its U = 2u bar, and the +-MPE lines (VDI/VDE 2634 Part 1)."""
    fig = _figure(8.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(1, len(test.errors) + 1)
    ax.errorbar(x, 1e3 * test.errors, yerr=1e3 * test.expanded, fmt="o", color="C0",
                capsize=3, label="E with U = 2u")  # fmt: skip
    if test.labels is not None:  # the positions' names, each position's repeats apart
        ax.set_xticks(x, test.labels, rotation=90, fontsize=8)
        for k in range(test.artefact.repeats, len(x), test.artefact.repeats):
            ax.axvline(k + 0.5, color="0.85", lw=0.8)
    if test.mpe is not None:
        ax.plot(x, 1e3 * test.mpe, "--", color="C3", label="+-MPE")
        ax.plot(x, -1e3 * test.mpe, "--", color="C3")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("measurement (pair of points, in order)" if test.labels is None
                  else "position and repeat")  # fmt: skip
    ax.set_ylabel("length error E (um)")
    if test.labels is None:
        ax.set_xticks(x)
    ax.legend(loc="best", fontsize=9)
    return fig


def _fig_values(values, expanded, limit, xlabel: str, ylabel: str):
    fig = _figure(8.0, 3.2)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(1, len(values) + 1)
    if expanded is None:
        ax.plot(x, 1e3 * values, "o", color="C0")
    else:
        ax.errorbar(x, 1e3 * values, yerr=1e3 * expanded, fmt="o", color="C0", capsize=3)
    if limit is not None:
        ax.axhline(1e3 * limit, ls="--", color="C3", label="MPE")
        ax.axhline(-1e3 * limit, ls="--", color="C3")
        ax.legend(loc="best", fontsize=9)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return fig


def _rows_table(header, rows) -> Raw:
    out = ["<table>", "<tr>" + "".join(f"<th>{h}</th>" for h in header) + "</tr>"]
    for row in rows:
        cells = [c.html if isinstance(c, Raw) else f'<td class="num">{esc(c)}</td>' for c in row]
        out.append("<tr>" + "".join(cells) + "</tr>")
    return Raw("\n".join(out + ["</table>"]))


def _um(v) -> str:
    return f"{1e3 * float(v):.1f}" if v is not None and np.isfinite(v) else "-"


def _vec(d) -> str:
    return "-" if d is None or not np.all(np.isfinite(d)) else "(" + ", ".join(
        f"{round(float(c), 2) + 0.0:.2f}" for c in d) + ")"  # fmt: skip


def _length(test: LengthTest) -> list:
    rows = []
    n = len(test.pairs)
    nominal = test.artefact.directions(n)
    for k, (pair, m, e, u) in enumerate(zip(test.pairs, test.measured, test.errors, test.u)):
        mpe = None if test.mpe is None else test.mpe[k]
        dec = None if test.decisions is None else test.decisions[k]
        where = [str(k + 1)] if test.labels is None else [str(k + 1), test.labels[k]]
        if nominal is not None:
            where.append(_vec(nominal[k]))
        where.append(_vec(None if test.directions is None else test.directions[k]))
        rows.append(where + [f"{pair[0]}-{pair[1]}", f"{m:.4f}", _um(e), _um(u), _um(2 * u),
                             _um(mpe), _decision_cell(dec)])  # fmt: skip
    head = ["#"] + ([] if test.labels is None else ["position"])
    head += ([] if nominal is None else ["direction (artefact)"]) + ["direction (measured)"]
    head += ["points", "measured (mm)", "E (um)", "u (um)", "U = 2u (um)", "MPE (um)",
             "decision"]  # fmt: skip
    formula = "" if test.mpe_a is None else f"MPE = {test.mpe_a:g} mm + L / {test.mpe_k:g}. "
    return [
        section("Length measurement error", [
            paragraph(f"Artefact {test.artefact.name}: L = {test.artefact.value:.4f} mm, "
                      f"u = {_um(test.artefact.u)} um. {formula}Largest |E| "
                      f"{_um(test.max_error)} um."),
            image(to_png(fig_length_errors(test)), "length errors",
                  "E per measurement with its expanded uncertainty U = 2u; dashed: +-MPE."),
            _rows_table(head, rows),
        ]),
    ]  # fmt: skip


def _sphere(test: SphereTest) -> list:
    b = test.fit.ball
    ball = "none" if b is None else f"{b.diameter:g} mm ball, side {b.side}"
    rows = [
        ["probing form P_F", _um(test.form_error), _um(test.form_u), _um(2 * test.form_u),
         _um(test.mpe_form), _decision_cell(test.form_decision)],
        ["probing size P_S", _um(test.size_error), _um(test.size_u), _um(2 * test.size_u),
         _um(test.mpe_size), _decision_cell(test.size_decision)],
    ]  # fmt: skip
    fig = _fig_values(test.fit.residuals, None, None, "point", "radial residual (um)")
    return [
        section("Probing error (sphere)", [
            paragraph(f"Artefact {test.artefact.name}: D = {test.artefact.value:.4f} mm, "
                      f"u = {_um(test.artefact.u)} um; measured D = {test.fit.diameter:.4f} mm "
                      f"with {len(test.fit.names)} points (ball compensation: {ball})."),
            _rows_table(["error", "value (um)", "u (um)", "U (um)", "MPE (um)", "decision"], rows),
            image(to_png(fig), "radial residuals", "Radial residuals of the Gaussian sphere."),
        ]),
    ]  # fmt: skip


def _spat(test: SpatTest) -> list:
    rows = [["largest deviation", _um(test.max_deviation), _um(test.u), _um(2 * test.u),
             _um(test.mpe), _decision_cell(test.decision)],
            ["range", _um(test.range), "", "", "", Raw("<td></td>")],
            ["2 RMS", _um(test.two_rms), "", "", "", Raw("<td></td>")],
            ["2 RMS the images explain", _um(test.two_rms_expected), "", "", "",
             Raw("<td></td>")]]  # fmt: skip
    fig = _fig_values(test.deviations, None, test.mpe, "frame", "deviation from the mean (um)")
    z = test.inputs_estimate
    about = "" if z is None else (
        " The test is taken about the session's estimate of the declared layout's and "
        f"intrinsics' error (RMS {np.sqrt(np.mean(z**2)):.2g} of their std), the deviations "
        "as measured with the files.")  # fmt: skip
    return [
        section("Single-point articulation", [
            paragraph(f"{len(test.names)} frames; scatter chi2/dof {test.chi2_reduced:.3g} "
                      f"(p = {test.p_value:.2g}).{about}"),
            _rows_table(["quantity", "value (um)", "u (um)", "U (um)", "MPE (um)", "decision"],
                        rows),
            image(to_png(fig), "deviations", "Each frame's tip: distance from the mean."),
        ]),
    ]  # fmt: skip


def verification_report(test, source: str) -> str:
    """The whole page for a :class:`LengthTest`, :class:`SphereTest` or :class:`SpatTest`."""
    doc = test.to_json()
    decision = doc["decision"]
    body: list = [_STYLE]
    if decision is None:
        body.append(notice("No MPE given: errors only, no decision", [], "info"))
    else:
        kind = {CONFORMS: "ok", DOES_NOT_CONFORM: "error"}.get(decision, "warn")
        body.append(notice(f"Decision: {decision}", [
            "ISO 14253-1: conforms when |E| <= MPE - U, does not conform when |E| >= MPE + U, "
            "undecided between; U = 2u."], kind))  # fmt: skip
    if doc["warnings"]:
        body.append(notice("Warnings", list(doc["warnings"]), "warn"))
    if isinstance(test, LengthTest):
        body += _length(test)
    elif isinstance(test, SphereTest):
        body += _sphere(test)
    else:
        body += _spat(test)
    body.append(section("Input", [table(None, [["points or session", source]], "kv")]))
    return page("lightpen verify", body, subtitle="VDI/VDE 2634 Part 1 acceptance test")


def write_verification_report(path: str | os.PathLike, test, source: str) -> None:
    """Write :func:`verification_report` to ``path`` atomically."""
    atomic_write_text(path, verification_report(test, source))
