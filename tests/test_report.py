"""The HTML calibration report: embedded figures, the numbers, warnings, rejections, plotted data.

Sessions are the simulator's paper-experiment preset (fixed seeds); results come from the real
calibration methods. Chromium is not needed: the page is checked by parsing it.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import os
import re
import struct

import numpy as np
import pytest

from lightpen.calibrate import calibrate_pivot, calibrate_ref8, calibrate_two_step
from lightpen.observations import Frame
from lightpen.report import (
    calibration_report,
    frame_angles_deg,
    frame_residuals,
    write_calibration_report,
)
from lightpen.report.figures import (
    DPI,
    fig_coverage,
    fig_residuals,
    fig_tilt_slope,
    fig_tip_per_frame,
)
from lightpen.simulate import preset, simulate_session

from .html_checks import embedded_images

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
IMG_RE = re.compile(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"')


@pytest.fixture(scope="module")
def sess():
    return simulate_session(preset("paper-experiment", 7), 8)


@pytest.fixture(scope="module")
def two_step(sess):
    return calibrate_two_step(sess.spec.camera, sess.spec.target, sess.frames)


@pytest.fixture(scope="module")
def two_step_res(sess, two_step):
    return frame_residuals(two_step, sess.spec.camera, sess.spec.target, sess.frames)


@pytest.fixture(scope="module")
def two_step_page(sess, two_step):
    return calibration_report(
        two_step, sess.spec.camera, sess.spec.target, sess.frames, truth=sess.truth
    )


@pytest.fixture(scope="module")
def degraded(sess):
    """The session with a frame of 3 LEDs, a frame whose LEDs are collinear but one, and a frame
    named with HTML and mathtext characters."""
    frames = list(sess.frames)
    f0 = frames[0]
    frames[0] = Frame('g1 <first> & "$k$"', f0.points, f0.group)
    p = frames[3].points.copy()
    p[3:] = np.nan  # LEDs 1-3 seen only
    frames[3] = Frame(frames[3].name, p, frames[3].group)
    p = frames[14].points.copy()
    p[[6, 7]] = np.nan  # LEDs 1-6: all on y = 0 but LED 3 (Table 1)
    frames[14] = Frame(frames[14].name, p, frames[14].group)
    cam, tgt = sess.spec.camera, sess.spec.target
    result = calibrate_two_step(cam, tgt, frames)
    return frames, result, calibration_report(result, cam, tgt, frames)


def pngs(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in IMG_RE.findall(page)]


def png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == PNG_SIGNATURE and png[12:16] == b"IHDR"
    return struct.unpack(">II", png[16:24])


def lines_by_label(ax) -> dict:
    return {ln.get_label(): ln for ln in ax.get_lines()}


# ---- the page


def test_page_embeds_every_figure_as_png(two_step_page):
    images = pngs(two_step_page)
    # Fig. 3, Figs. 6/7, agreement with the pivot, residuals, coverage; sizes are the figure
    # sizes (inches) at DPI
    sizes = [png_size(p) for p in images]
    assert sizes == [
        (10 * DPI, int(3.6 * DPI)),
        (9 * DPI, 4 * DPI),
        (11 * DPI, int(5.4 * DPI)),
        (11 * DPI, int(4.2 * DPI)),
        (12 * DPI, int(3.9 * DPI)),
    ]
    assert all(len(p) > 10_000 for p in images)  # drawn figures, not blank canvases
    assert two_step_page.count("<img ") == 5


def test_ml_page_has_the_papers_figures_and_the_truth(sess):
    """The default method's page: Fig. 3 and Figs. 6/7 from each frame's own pose, the
    agreement of each frame with the common pivot, and the error against the truth."""
    from lightpen.calibrate import calibrate
    from lightpen.report.pose_figures import fig_tip_per_frame_poses, tilt_slope

    cam, tgt = sess.spec.camera, sess.spec.target
    ml = calibrate("ml", cam, tgt, sess.frames)
    res = frame_residuals(ml, cam, tgt, sess.frames)
    page = calibration_report(ml, cam, tgt, sess.frames, truth=sess.truth, residuals=res)
    for ident in ("fig3", "fig67", "agreement", "coverage"):
        assert f'id="{ident}"' in page
    assert len(pngs(page)) == 5 and "true tip (simulation)" in page
    for v in ml.tip - sess.truth.tip:
        assert f"{v:.4f}" in page
    fig = fig_tip_per_frame_poses(res, ml, tgt.tip, sess.truth.pivot)
    for ax in fig.axes:  # the nominal tip (origin) is 19 mm off: its positions scatter by mm;
        # with the calibrated tip what is left is one image's pose noise (0.1 px at 1900 mm:
        # about 0.02 mm across, 0.4-0.7 mm in depth)
        by_gid = {ln.get_gid(): ln for ln in ax.get_lines()}
        before, after = (np.std(by_gid[g].get_ydata()) for g in ("before", "after"))
        assert after < 1.0 and before > 2 * after
    # eq (7) from single images: the slope of T''_y on sin(beta) is the tip's height to within
    # its scatter (11 tilts of 0-30 deg with 0.1 px noise: about 0.15 mm)
    beta, y, slope, _, groups = tilt_slope(res, ml)
    assert set(groups.tolist()) == {2} and abs(slope - ml.tip[2]) < 0.3


def test_page_is_self_contained(two_step_page, degraded):
    for page in (two_step_page, degraded[2]):
        assert embedded_images(page)


def test_page_prints_the_numbers_of_the_result(two_step_page, two_step, sess):
    r = two_step
    for v in r.tip:
        assert f"{v:.4f}" in two_step_page
    for v in r.tip_std:
        assert f"{v:.4f}" in two_step_page
    for lo, hi in r.tip_ci95:
        assert f"{lo:.4f} ... {hi:.4f}" in two_step_page
    for v in r.pivot:
        assert f"{v:.3f}" in two_step_page
    assert f"{r.rms_px:.3f} px" in two_step_page
    for v in sess.truth.tip - r.tip:
        assert f"{-v:.4f}" in two_step_page  # error = tip - truth
    d = r.details
    assert f"{d['dz_eq8']:.4f}" in two_step_page and f"{d['sigma_z_eq9_mm']:.4f}" in two_step_page
    assert "No warnings" in two_step_page and "No frame was rejected" in two_step_page


def test_rejected_frames_and_reasons_appear(degraded):
    frames, result, page = degraded
    assert set(result.frames_rejected) == {frames[3].name, frames[14].name}
    for name, why in result.frames_rejected.items():
        assert html.escape(why) in page
        assert html.escape(name) in page
    # a frame name is escaped everywhere it is printed, never injected as markup
    assert "<first>" not in page
    assert html.escape(frames[0].name, quote=True) in page
    assert len(pngs(page)) == 5


def test_warnings_are_shown_first(sess):
    cam, tgt = sess.spec.camera, sess.spec.target
    r = calibrate_ref8(cam, tgt, sess.frames)  # group 1 only: z is not observable
    assert r.warnings and not r.observable[2]
    page = calibration_report(r, cam, tgt, sess.frames)
    results_at = page.index("<h2>Result</h2>")
    for w in r.warnings:
        assert 0 < page.index(html.escape(w)) < results_at
    assert page.index("Not observable: z of the tip") < results_at
    assert "not observable" in page[results_at:]  # z's cells in the numbers table
    for v in r.tip[:2]:
        assert f"{v:.4f}" in page
    # Ref. [8]: positions per frame, no Figs. 6/7, residuals and coverage
    assert len(pngs(page)) == 3
    assert "the pose it implies" in page  # no implied pose without a z


def test_other_methods_and_missing_details(sess, two_step, two_step_res):
    cam, tgt = sess.spec.camera, sess.spec.target
    r = calibrate_pivot(cam, tgt, sess.frames)
    page = calibration_report(r, cam, tgt, sess.frames)
    # Fig. 3 and Figs. 6/7 from each frame's own pose, agreement, residuals and coverage
    assert len(pngs(page)) == 5 and 'id="fig3"' in page and 'id="agreement"' in page
    assert f"{r.details['pivot_rms_mm']:.4f}" in page
    bare = dataclasses.replace(two_step, method="custom", details={})
    page = calibration_report(bare, cam, tgt, sess.frames)
    assert len(pngs(page)) == 5 and "report: custom" in page
    from lightpen.report.pose_figures import (
        fig_pivot_agreement,
        fig_tilt_slope_poses,
        fig_tip_per_frame_poses,
    )

    res = two_step_res
    unobserved = dataclasses.replace(bare, tip=np.array([np.nan, 0.0, 0.0]))
    # no per-frame tip without every coordinate of the tip
    assert fig_tip_per_frame_poses(res, unobserved, tgt.tip) is None
    assert fig_tilt_slope_poses(res, unobserved) is None
    assert fig_pivot_agreement(res, unobserved) is None


def test_ml_style_details(sess, two_step):
    """A result shaped like the ML estimator's (frame_rms_px, crlb_tip_std) is reported, its
    per-frame RMS plotted as given and its bound drawn next to the std."""
    cam, tgt = sess.spec.camera, sess.spec.target
    names = list(two_step.frames_used)
    frame_rms = {n: 0.05 + 0.001 * i for i, n in enumerate(names[:-1])}  # one frame missing
    crlb = np.array([0.011, 0.0042, 0.0133])
    from lightpen.calibrate import calibrate_ml

    ml = calibrate_ml(cam, tgt, sess.frames).details  # its own bound, no crlb_rule
    details = dataclasses.replace(ml, frame_rms_px=frame_rms, crlb_tip_std=crlb, sigma_px=0.0497)
    r = dataclasses.replace(two_step, method="ml", details=details)
    page = calibration_report(r, cam, tgt, sess.frames)
    assert len(pngs(page)) == 5
    assert "(0.0110, 0.0042, 0.0133)" in page and "0.0497" in page
    res = frame_residuals(r, cam, tgt, sess.frames)
    ax = fig_residuals(res, r).axes[0]
    marks = lines_by_label(ax)["ml's own per-frame RMS"]
    np.testing.assert_array_equal(marks.get_ydata(), list(frame_rms.values()))
    ax3 = fig_coverage(res, r).axes[2]
    std_bars, crlb_bars = ax3.containers
    assert crlb_bars.get_label() == "Cramer-Rao bound"
    np.testing.assert_array_equal([b.get_height() for b in crlb_bars], crlb)
    np.testing.assert_array_equal([b.get_height() for b in std_bars], r.tip_std)


def test_write_calibration_report(tmp_path, sess, two_step):
    path = tmp_path / "sub" / "report.html"
    cam, tgt = sess.spec.camera, sess.spec.target
    path.parent.mkdir()
    path.write_text("old")
    write_calibration_report(path, two_step, cam, tgt, sess.frames)
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    assert len(pngs(text)) == 5
    assert os.listdir(path.parent) == ["report.html"]  # no temporary file left behind


# ---- the figures plot the result's own data


def test_fig3_plots_group1_before_and_after(two_step, sess):
    fig = fig_tip_per_frame(two_step, sess.truth.pivot)
    g1 = two_step.details["group1"]
    k = np.arange(1, len(g1["names"]) + 1)
    for i, ax in enumerate(fig.axes):
        lines = lines_by_label(ax)
        before = lines["before correction"]
        after = next(v for n, v in lines.items() if n.startswith("after correction"))
        np.testing.assert_array_equal(before.get_xdata(), k)
        np.testing.assert_array_equal(before.get_ydata(), g1["T_before"][:, i])
        np.testing.assert_array_equal(after.get_ydata(), g1["T_corrected"][:, i])
        assert f"std {np.std(g1['T_corrected'][:, i], ddof=1):.3f} mm" in after.get_label()
        assert lines["true pivot point"].get_ydata()[0] == sess.truth.pivot[i]


def test_fig67_plots_ty_against_beta_with_the_fitted_slope(two_step):
    g2 = two_step.details["group2"]
    ax = fig_tilt_slope(two_step).axes[0]
    lines = list(ax.get_lines())
    pts, fit, pair = lines
    np.testing.assert_array_equal(pts.get_xdata(), g2["beta_deg"])
    np.testing.assert_array_equal(pts.get_ydata(), g2["T_y"])
    slope, c = g2["slope_intercept"]
    x = np.asarray(fit.get_xdata())
    assert x.min() == g2["beta_deg"].min() and x.max() == g2["beta_deg"].max()
    np.testing.assert_allclose(fit.get_ydata(), slope * np.sin(np.deg2rad(x)) + c, rtol=0, atol=0)
    assert f"dz = {slope:.3f} mm" in fit.get_label()
    names = g2["names"]
    idx = [names.index(n) for n in two_step.details["dz_eq8_frames"]]
    np.testing.assert_array_equal(pair.get_xdata(), g2["beta_deg"][idx])


def test_residual_and_coverage_figures_plot_the_computed_values(two_step, two_step_res, sess):
    res = two_step_res
    ax, ax2 = fig_residuals(res, two_step).axes
    implied, own = ax.containers
    np.testing.assert_array_equal(
        [b.get_height() for b in implied], [f.pivot_rms_px for f in res.fits]
    )
    np.testing.assert_array_equal([b.get_height() for b in own], [f.free_rms_px for f in res.fits])
    assert [t.get_text() for t in ax.get_xticklabels()] == res.names
    scattered = np.concatenate([np.column_stack(ln.get_data()) for ln in ax2.get_lines()[:2]])
    every = np.concatenate([f.pivot_residuals for f in res.fits])
    assert sorted(map(tuple, scattered)) == sorted(map(tuple, every))

    ax1, _, ax3 = fig_coverage(res, two_step, sess.truth.tip).axes
    ang = frame_angles_deg(res.rotations)
    g1 = np.array([f.group == 1 for f in res.fits])
    first = ax1.get_lines()[0]
    np.testing.assert_array_equal(first.get_xdata(), ang["tilt_y"][g1])
    np.testing.assert_array_equal(first.get_ydata(), ang["in_plane"][g1])
    std_bars, err_bars = ax3.containers
    np.testing.assert_array_equal([b.get_height() for b in std_bars], two_step.tip_std)
    np.testing.assert_allclose(
        [b.get_height() for b in err_bars], np.abs(two_step.tip - sess.truth.tip), atol=0
    )


# ---- the residuals and angles themselves, against the simulator's truth


def _overall_rms(res, attr):
    r = np.concatenate([getattr(f, attr) for f in res.fits])
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


def test_implied_pose_residuals_at_the_truth(sess, two_step):
    cam, tgt = sess.spec.camera, sess.spec.target
    at_truth = dataclasses.replace(two_step, tip=sess.truth.tip, pivot=sess.truth.pivot)
    res = frame_residuals(at_truth, cam, tgt, sess.frames)
    assert res.constrained and len(res.fits) == 22 and res.implied_fits
    # 0.05 px per coordinate, 8 LEDs: E|r|^2 = 2 sigma^2 (16 - p) / 16 with p = 3 fitted rotation
    # parameters (implied pose) or 6 (own pose): 0.0637 px and 0.0559 px; 176 points keep the
    # sample RMS within about 10 % (1.96 / sqrt(2 * 176 * 2)), so +-20 % cannot fail by chance.
    assert _overall_rms(res, "pivot_residuals") == pytest.approx(0.0637, rel=0.2)
    assert _overall_rms(res, "free_residuals") == pytest.approx(0.0559, rel=0.2)
    # a tip 0.2 mm off along x cannot sit on the pivot in every rotated frame: > 0.3 px
    off = dataclasses.replace(at_truth, tip=sess.truth.tip + [0.2, 0.0, 0.0])
    res_off = frame_residuals(off, cam, tgt, sess.frames)
    assert _overall_rms(res_off, "pivot_residuals") > 0.3
    # the frames' own poses do not depend on the tip
    assert _overall_rms(res_off, "free_residuals") == _overall_rms(res, "free_residuals")


def test_frame_angles_follow_the_simulated_gamma_and_beta(sess, two_step_res):
    res = two_step_res
    ang = frame_angles_deg(res.rotations)
    g = sess.truth.gamma_deg
    # the simulator's R = R_base Rz(gamma) Ry(beta): in_plane is gamma up to its circular mean,
    # tilt_y is beta. At 0.05 px a frame's in-plane angle is good to ~0.02 deg (0.05 deg
    # tolerance); its tilt near beta = 0 enters the image only through perspective (the
    # foreshortening is second order), measured errors up to 0.15 deg: 0.3 deg tolerance.
    np.testing.assert_allclose(ang["in_plane"], g - g.mean(), atol=0.05)
    np.testing.assert_allclose(ang["tilt_y"], sess.truth.beta_deg, atol=0.3)
    assert res.implied_fits  # the two-step result fits the images: its implied poses are used
