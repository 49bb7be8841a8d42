"""The fixture calibration's HTML page (``pivot --fixture ... --report``, ``calibrate --fixture ...
--report``): its numbers are the result JSON's, its figures plot the tips, their ellipses and the
residuals they say, and it renders in a real browser."""

from __future__ import annotations

import json

import numpy as np
import pytest

import lightpen.cli as cli
from lightpen.simulate.fixture import FIXTURE_PRESETS, fixture_preset, simulate_tracker_fixture
from lightpen.stats import chi2_ppf
from lightpen.tracked.fixture import calibrate_on_fixture, session_from_poses

from .browser import CHROMIUM, DRIVER, headless_chromium
from .html_checks import embedded_images
from .pivot_sim import write_pose_file

pytest.importorskip("matplotlib")


def _tracker(fixture_name="plate", slide=1.0, seed=3):
    fixture = fixture_preset(fixture_name)
    sessions, truth = simulate_tracker_fixture(fixture, seed, slide_mm_per_rad=slide)
    points = {n: session_from_poses(n, R, t, rng=0, trials=100) for n, (R, t) in sessions.items()}
    return fixture, calibrate_on_fixture(fixture, points), truth


def _pivot_command(tmp_path, fixture_name="plate", slide=1.0, seed=3):
    """``simulate --fixture`` files (the fixture, truth.json, a pose file a point) and the
    ``pivot --fixture`` arguments that calibrate them."""
    fixture = fixture_preset(fixture_name)
    sessions, truth = simulate_tracker_fixture(fixture, seed, slide_mm_per_rad=slide)
    path = tmp_path / "fixture.yaml"
    path.write_text(FIXTURE_PRESETS[fixture_name], encoding="utf-8")
    (tmp_path / "truth.json").write_text(json.dumps(truth.to_json()), encoding="utf-8")
    args = ["pivot", "--fixture", str(path), "--trials", "100"]
    for name, (R, t) in sessions.items():
        args.append(f"{name}={write_pose_file(tmp_path / f'{name}.txt', R, t)}")
    return args, truth


def test_pivot_fixture_report_shows_the_result_json(tmp_path, capsys):
    """Every figure the issue asks of the page, as the JSON has it: each point's residual, both
    tips, the verdict with its Mahalanobis distance and dof, the direction, the budget, the
    contact note; and the simulation's truth from the truth.json beside the fixture."""
    args, truth = _pivot_command(tmp_path)
    out, report = tmp_path / "r.json", tmp_path / "r.html"
    assert cli.main([*args, "--out", str(out), "--report", str(report)]) == 0
    assert f"wrote {out}, {report}" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    page = report.read_text(encoding="utf-8")
    assert len(embedded_images(page)) == 2  # the tips and the residuals
    c = doc["consistency"]
    assert c["verdict"] == "inconsistent" and "Inconsistent: fixture and pivot-only tips" in page
    assert f"{c['mahalanobis']:.2f} std (chi-square {c['chi2']:.2f})" in page
    assert "3 (the tip&#x27;s three coordinates)" in page
    assert f"{c['along_stylus_mm']:+.3f} mm (shorter" in page
    for name, r in doc["fixture"]["residuals"].items():
        assert f'<td>{name}</td>\n<td class="num">{r:.3f}</td>' in page.replace("><", ">\n<")
    for key in ("tip", "tip_std_total"):
        assert all(f"{v:.4f}" in page for v in doc[key])
    assert all(f"{v:.4f}" in page for v in doc["pivot_only"]["tip"])
    assert all(f"{v:.4f}" in page for v in doc["pivot_only"]["tip_std"])
    for part, std in doc["tip_std_budget"].items():
        assert all(f"{v:.4f}" in page for v in std), part
    sens = doc["pivot_only"]["tip_per_0.1mm_slide_mm"]
    assert f"moves a session&#x27;s pivot tip {min(sens.values()):.2f}" in page
    assert "assumes a contact that holds still" in page
    assert all(f"{v:.4f}" in page for v in truth.tip)  # the true tip's row


def test_the_tips_figure_plots_each_tip_and_its_95_percent_ellipse():
    from lightpen.report.fixture_page import fig_fixture_tips, stylus_basis

    fixture, result, truth = _tracker()
    fig = fig_fixture_tips(result, truth.tip)
    B = stylus_basis(result.axis)
    assert np.allclose(B @ B.T, np.eye(3)) and np.allclose(B[0], result.axis)
    k2 = float(chi2_ppf(0.95, 2))
    tips = {
        "result": (result.tip, result.tip_cov),
        "fixture": (result.fixture.tip, result.fixture.tip_cov),
        "pivot": (result.pivot_tip, result.pivot_cov),
        "truth": (truth.tip, None),
    }
    for panel, ax in enumerate(fig.axes):
        lines = {line.get_gid(): line for line in ax.get_lines()}
        P = B[[panel + 1, 0]]
        for name, (tip, cov) in tips.items():
            centre = P @ (tip - result.tip)
            point = lines[f"{name}-{panel}"]
            assert np.allclose([point.get_xdata()[0], point.get_ydata()[0]], centre)
            if cov is None:
                continue
            ring = np.column_stack(lines[f"{name}-ellipse-{panel}"].get_data()) - centre
            m2 = np.einsum("ki,ij,kj->k", ring, np.linalg.inv(P @ cov @ P.T), ring)
            assert np.allclose(m2, k2)
    # along the stylus (the vertical), the pivot-only tip is where the verdict says: the slide
    pivot = fig.axes[0].get_lines()
    y = {line.get_gid(): line.get_ydata()[0] for line in pivot if "ellipse" not in line.get_gid()}
    assert y["pivot-0"] - y["fixture-0"] == pytest.approx(result.along_mm)
    assert -1.3 < result.along_mm < -0.7


@pytest.mark.parametrize("fixture_name", ["plate", "scale-bar"])
def test_the_residuals_figure_has_each_residual_and_its_expected_std(fixture_name):
    from lightpen.report.fixture_page import expected_residual_std, fig_fixture_residuals

    fixture, result, _ = _tracker(fixture_name, slide=0.0)
    std = expected_residual_std(result, fixture)
    ax = fig_fixture_residuals(result, fixture).axes[0]
    f = result.fixture
    bars = {c.get_label(): [p.get_height() for p in c.patches] for c in ax.containers
            if not c.get_label().startswith("_")}  # fmt: skip
    if fixture.kind == "points":
        vec = np.array([f.residual_vectors[n] for n in fixture.names])
        for c, axis in enumerate("xyz"):
            assert np.allclose(bars[axis], vec[:, c])
        # each point's expected std per coordinate: its mean contact's pose noise and the
        # plate's declared 10 um
        mean_var = np.array([np.diag(s.mean_cov) for s in result.sessions])
        assert np.allclose(std, np.sqrt(mean_var + 0.01**2))
    else:
        assert np.allclose(bars["residual"], list(f.residuals.values()))
        assert std.shape == (6,) and np.all(std >= 0.005)  # at least the bar's declared std
    # the whiskers are +/- 2 of those std
    whiskers = [c for c in ax.containers if c.get_label().startswith("_expected")]
    segments = np.concatenate([w.lines[2][0].get_segments() for w in whiskers])
    half = np.sort(np.abs(segments[:, 1, 1] - segments[:, 0, 1]) / 2.0)
    assert np.allclose(half, np.sort(2.0 * std.reshape(-1)))


def test_light_pen_fixture_report_and_its_slide_figure(tmp_path):
    """``calibrate --fixture ... --report``, refused before; the sensitivity of each session is
    about the stylus's axis from the LED centroid (before: from the target frame's origin)."""
    from lightpen.calibrate.pnp_pivot import frame_poses
    from lightpen.camera import save_camera
    from lightpen.observations import save_observations
    from lightpen.simulate.fixture import simulate_light_pen_fixture
    from lightpen.target import save_target
    from lightpen.tracked.fixture import slide_sensitivity

    fixture = fixture_preset("plate")
    camera, target, sessions, truth = simulate_light_pen_fixture(
        fixture, 5, slide_mm_per_rad=1.0, n_frames=16
    )
    save_camera(camera, tmp_path / "camera.yaml")
    save_target(target, tmp_path / "target.yaml")
    (tmp_path / "plate.yaml").write_text(FIXTURE_PRESETS["plate"], encoding="utf-8")
    args = ["calibrate", "--camera", str(tmp_path / "camera.yaml")]
    args += ["--target", str(tmp_path / "target.yaml"), "--fixture", str(tmp_path / "plate.yaml")]
    for name, frames in sessions.items():
        save_observations(frames, tmp_path / f"{name}.json")
        args += ["--observations", f"{name}={tmp_path / f'{name}.json'}"]
    out, report = tmp_path / "r.json", tmp_path / "r.html"
    assert cli.main([*args, "--out", str(out), "--report", str(report)]) == 0
    doc = json.loads(out.read_text())
    page = report.read_text(encoding="utf-8")
    assert len(embedded_images(page)) == 2 and "8 sessions" not in page
    assert "4 sessions of light-pen frames" in page and "in the target frame" in page
    assert doc["consistency"]["verdict"] == "inconsistent" and "rms 0.0" in page
    centroid = target.leds.mean(axis=0)
    for s in doc["sessions"]:
        assert doc["sessions_from"][s["point"]]["frames_used"] == 16  # every frame's pose
        _, R, _, _, _ = frame_poses(camera, target, sessions[s["point"]])
        expected = slide_sensitivity(R, np.array(doc["tip"]), centroid)
        got = doc["pivot_only"]["tip_per_0.1mm_slide_mm"][s["point"]]
        assert got == pytest.approx(expected, rel=0.02)
        # the axis from the target's origin (near the tip) is another direction: 10 % off or more
        assert abs(slide_sensitivity(R, np.array(doc["tip"]), None) / got - 1.0) > 0.1


@pytest.fixture
def browser():
    if not (CHROMIUM and DRIVER):
        pytest.skip("chromium/chromedriver not installed (apt: chromium chromium-driver)")
    with headless_chromium(1200, 1400) as driver:
        yield driver


def test_the_fixture_report_renders_in_chromium(browser, tmp_path):
    from selenium.webdriver.common.by import By

    from lightpen.report.fixture_page import write_fixture_report

    fixture, result, truth = _tracker()
    page = tmp_path / "f.html"
    write_fixture_report(page, result, fixture, truth_tip=truth.tip, warnings=result.warnings)
    browser.get(page.as_uri())
    images = browser.find_elements(By.CSS_SELECTOR, "figure img")
    widths = [browser.execute_script("return arguments[0].naturalWidth", i) for i in images]
    assert widths == [1100, 1100]
    shown = [browser.execute_script("return arguments[0].clientWidth", i) for i in images]
    assert all(0 < w <= 1100 for w in shown)
    box = browser.find_element(By.CSS_SELECTOR, "#consistency .notice")
    colour = browser.execute_script("return getComputedStyle(arguments[0]).backgroundColor", box)
    assert colour == "rgb(253, 236, 234)"  # the error box: inconsistent
    body = browser.find_element(By.TAG_NAME, "body").text
    assert "Inconsistent: fixture and pivot-only tips" in body
    assert all(n in body for n in fixture.names)
    # nothing wider than the window: no horizontal scroll
    assert browser.execute_script("return document.documentElement.scrollWidth") <= 1200
    browser.save_screenshot(str(tmp_path / "fixture.png"))
