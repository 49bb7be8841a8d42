"""The verification report in a real browser (Debian's chromium + chromium-driver): the chart of
E with its U bars and the +-MPE lines renders, the decisions are coloured, and the plotted data
are the test's (read back from the figure's artists)."""

from __future__ import annotations

import numpy as np
import pytest

from lightpen.points_io import PointSet
from lightpen.verify import Artefact, verify_length
from lightpen.verify.report import fig_length_errors, write_verification_report

from .browser import CHROMIUM, DRIVER, headless_chromium


def _raw():
    rng = np.random.default_rng(0)
    a = rng.uniform(-50, 50, (6, 3)) + [0, 0, 1500]
    d = rng.standard_normal((6, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    err = np.array([0.01, -0.02, 0.0, 0.05, -0.2, 0.03])  # mm: one far past the MPE
    b = a + (200.0 + err)[:, None] * d
    P = np.empty((12, 3))
    P[0::2], P[1::2] = a, b
    C = np.broadcast_to(np.diag([1e-4, 1e-4, 4e-4]), (12, 3, 3)).copy()
    return PointSet(tuple(f"p{k + 1}" for k in range(12)), P, C, np.arange(12)), err


def _test():
    pts, err = _raw()
    return verify_length(pts, Artefact("length", "bar", 200.0, 0.001), (0.05, 5000.0)), err


def test_the_chart_plots_each_error_with_its_u_bar_and_the_mpe():
    test, err = _test()
    assert np.allclose(test.errors, err, atol=1e-9)
    assert test.decisions[4] == "does not conform" and test.decision == "does not conform"
    ax = fig_length_errors(test).axes[0]
    bars = ax.containers[0]
    assert np.allclose(bars.lines[0].get_ydata(), 1e3 * err, atol=1e-6)
    lines = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert {round(float(ln.get_ydata()[0]), 6) for ln in lines} == {90.0, -90.0}  # 50 + 200/5


def test_positions_label_the_chart_and_the_table(tmp_path):
    # An artefact file naming its positions (3 of them, 2 repeats each: the 6 pairs): the
    # chart's ticks and the table's rows say which position and repeat, beside the artefact's
    # and the measured direction; a name is escaped; the wrong count warns and numbers only.
    from lightpen.verify import load_artefact
    from lightpen.verify.report import verification_report

    art = tmp_path / "bar.yaml"
    art.write_text("kind: length\nname: bar\nlength: 200\nu: 0.001\npositions:\n"
                   "  - {name: x, direction: [2, 0, 0]}\n  - y\n  - {name: '<d1>'}\n"
                   "repeats: 2\n")  # fmt: skip
    a = load_artefact(art, "length")
    assert a.positions[0][0] == "x" and np.allclose(a.positions[0][1], [1, 0, 0])
    pts, _ = _raw()
    t = verify_length(pts, a, (0.05, 5000.0))
    assert t.labels == ("x-1", "x-2", "y-1", "y-2", "<d1>-1", "<d1>-2")
    assert t.to_json()["positions"] == list(t.labels)
    assert np.allclose(np.linalg.norm(t.directions, axis=1), 1.0)
    ticks = [x.get_text() for x in fig_length_errors(t).axes[0].get_xticklabels()]
    assert ticks == list(t.labels)
    html = verification_report(t, "points.csv")
    assert '<td class="num">y-2</td>' in html and "&lt;d1&gt;-1" in html and "<d1>" not in html
    assert "(1.00, 0.00, 0.00)" in html  # the artefact's direction of x, as a unit vector
    short = verify_length(pts.subset(range(10)), a)
    assert short.labels is None and "they are numbered only" in short.warnings[0]


@pytest.fixture
def browser():
    if not (CHROMIUM and DRIVER):
        pytest.skip("chromium/chromedriver not installed (apt: chromium chromium-driver)")
    with headless_chromium(1200, 1400) as driver:
        yield driver


def test_the_report_renders_in_chromium(browser, tmp_path):
    from selenium.webdriver.common.by import By

    test, _ = _test()
    page = tmp_path / "v.html"
    write_verification_report(page, test, "points.csv")
    browser.get(page.as_uri())
    img = browser.find_element(By.CSS_SELECTOR, "figure img")
    assert browser.execute_script("return arguments[0].naturalWidth", img) == 800
    fails = browser.find_elements(By.CSS_SELECTOR, "td.fails")
    assert [f.text for f in fails] == ["does not conform"]
    colour = browser.execute_script(
        "return getComputedStyle(arguments[0]).backgroundColor", fails[0]
    )
    assert colour == "rgb(253, 236, 234)"
    assert "Decision: does not conform" in browser.find_element(By.TAG_NAME, "body").text
    browser.save_screenshot(str(tmp_path / "verify.png"))


def test_the_alignment_table_is_coloured_by_the_tolerance(browser, tmp_path):
    from selenium.webdriver.common.by import By

    from lightpen.cli import main
    from lightpen.points_io import write_points_csv

    rng = np.random.default_rng(1)
    nominal = rng.uniform(0, 100, (8, 3))
    measured = nominal + [0.0, 0.0, 1500.0] + rng.normal(0, 0.005, (8, 3))
    measured[2, 0] += 0.5  # outside a 0.1 mm tolerance
    names = [f"q{k + 1}" for k in range(8)]
    write_points_csv(
        tmp_path / "m.csv", names, measured, np.broadcast_to(25e-6 * np.eye(3), (8, 3, 3))
    )
    write_points_csv(tmp_path / "n.csv", names, nominal)
    argv = ["align", str(tmp_path / "m.csv"), "--nominal", str(tmp_path / "n.csv"),
            "--tolerance", "0.1", "--fit-points", "1,2,4-8",
            "--report", str(tmp_path / "a.html")]  # fmt: skip
    assert main(argv) == 0
    browser.get((tmp_path / "a.html").as_uri())
    rows = browser.find_elements(By.CSS_SELECTOR, "tr.outside")
    assert [r.find_elements(By.TAG_NAME, "td")[0].text for r in rows] == ["q3"]
    cell = rows[0].find_elements(By.TAG_NAME, "td")[0]
    assert (
        browser.execute_script("return getComputedStyle(arguments[0]).backgroundColor", cell)
        == "rgb(253, 236, 234)"
    )
    assert len(browser.find_elements(By.CSS_SELECTOR, "tr.within")) >= 5
    browser.save_screenshot(str(tmp_path / "align.png"))
