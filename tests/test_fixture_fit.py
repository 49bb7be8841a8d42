"""The fixture fit's kinds against simulated truth: distances of unknown length, a stylus that
leaned the same way at every point."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lightpen.errors import DegenerateError
from lightpen.fixtures import parse_fixture
from lightpen.simulate.fixture import fixture_preset, simulate_tracker_fixture
from lightpen.tracked.fixture import calibrate_on_fixture, session_from_poses

BAR = "invariant: true\ndistances: [[A1, B1], [A2, B2], [A3, B3], [A4, B4], [A5, B5], [A6, B6]]\n"


def _calibrate(fixture, seed, **kwargs):
    sessions, truth = simulate_tracker_fixture(fixture, seed, **kwargs)
    points = {n: session_from_poses(n, R, t, robust=False) for n, (R, t) in sessions.items()}
    return calibrate_on_fixture(fixture, points), truth


@pytest.mark.parametrize("slide, consistent", [(0.0, True), (1.0, False)])
def test_scale_bar_of_unknown_length(slide, consistent):
    """Six positions of a 120 mm bar whose length the file does not give: the length is fitted
    (to its std) and a 1 mm/rad slide found, the pivot-only tip 1 mm short along the stylus."""
    result, truth = _calibrate(parse_fixture(BAR, "bar.yaml"), 2, slide_mm_per_rad=slide)
    assert result.consistent == consistent
    f = result.fixture
    assert f.length == pytest.approx(120.0, abs=0.2) and f.fixture_std_estimated
    assert np.all(np.abs(result.tip - truth.tip) < 4.0 * result.tip_std_total)
    assert result.along_mm == pytest.approx(-slide, abs=0.6)


def test_same_lean_at_every_point_is_degenerate():
    with pytest.raises(DegenerateError, match="leaned the same way at every point"):
        _calibrate(fixture_preset("plate"), 1, lean_deg=0.0)


def test_ar1_pivot_covariances_against_monte_carlo():
    """The least-squares pivot's tip and the session's mean contact under AR(1) noise (lag-1
    0.9, as a tracker's): their covariances from ``ar1_pivot`` against 3000 draws of the noise
    on one session's rotations (the cross term is what the consistency test and the
    combination use; zero for white noise, not for serially correlated poses)."""
    from scipy.spatial.transform import Rotation

    from lightpen.simulate.fixture import _ar1
    from lightpen.tracked.fixture import ar1_pivot

    rng = np.random.default_rng(3)
    # a swing whose ends lean the same way (the mean contact then covaries with the tip: the
    # ends' noise counts less in the mean than in the pivot's sums)
    s = np.linspace(0.0, 1.0, 60)
    w = np.column_stack([0.3 * (4.0 * (s - 0.5) ** 2), 0.2 * np.sin(2 * np.pi * s), 0.0 * s])
    R = Rotation.from_rotvec(w).as_matrix()
    dR = R - R.mean(axis=0)
    M = np.einsum("kji,kjl->il", dR, dR)
    draws = []
    for _ in range(3000):
        e = _ar1(rng, 60, 0.1, 0.9)
        dp = -np.linalg.solve(M, np.einsum("kji,kj->i", dR, e))
        draws.append(np.concatenate([e.mean(axis=0), dp]))
    mc = np.cov(np.array(draws).T)
    tip_cov, cross = ar1_pivot(R, np.arange(60), 0.01 * np.eye(3), 0.9)
    scale = np.sqrt(np.outer(np.diag(mc)[:3], np.diag(mc)[3:]))
    # each entry to 0.1 of the scale of the pair's stds (3000 draws: the Monte Carlo's own
    # error on a correlation is about 0.02), the tip's variances to 10 %
    np.testing.assert_allclose(cross / scale, mc[:3, 3:] / scale, atol=0.1)
    np.testing.assert_allclose(np.diag(tip_cov), np.diag(mc)[3:], rtol=0.1)
    assert np.max(np.abs(mc[:3, 3:] / scale)) > 0.15  # the term is not negligible here


def test_scale_bar_session_sees_the_tip_along_the_stylus():
    """The simulated bar's protocol (the stylus leaning along the bar, outward at both cones):
    the test finds an along-stylus offset under 0.5 mm 95 % of the time, so a 1 mm/rad slide
    is found (with the leans spread round the points instead it was about 1.2 mm)."""
    fixture = fixture_preset("scale-bar")
    for seed in (1, 2, 3):
        sessions, _ = simulate_tracker_fixture(fixture, seed, lean_deg=15.0)
        points = {n: session_from_poses(n, R, t, robust=False) for n, (R, t) in sessions.items()}
        result = calibrate_on_fixture(fixture, points)
        assert result.detectable_along_mm < 0.5 and result.consistent


@pytest.mark.parametrize("name", ["plate", "scale-bar"])
def test_a_slide_about_the_mean_leaves_the_fixture_tip_as_it_was(name):
    """The same poses' noise with and without a 1 mm/rad slide: the fixture's tip and its
    covariance are the same (the slide is a pivot 1 mm shorter along the stylus, whose mean
    contacts are where the fixture says), so the fixture's coverage is one figure for fixed and
    sliding contacts; the pivot-only tip moves by the slide."""
    fixture = fixture_preset(name)
    fits = []
    for slide in (0.0, 1.0):
        sessions, truth = simulate_tracker_fixture(fixture, 17, slide_mm_per_rad=slide)
        points = {
            n: session_from_poses(n, R, t, rng=0, trials=100) for n, (R, t) in sessions.items()
        }
        fits.append(calibrate_on_fixture(fixture, points))
    fixed, slid = fits
    std = np.sqrt(np.diag(fixed.fixture.tip_cov))
    assert np.all(np.abs(slid.fixture.tip - fixed.fixture.tip) < 1e-6 * std)
    assert np.allclose(slid.fixture.tip_cov, fixed.fixture.tip_cov, rtol=1e-6)
    shift = (slid.pivot_tip - fixed.pivot_tip) @ truth.axis
    assert shift == pytest.approx(-1.0, abs=1e-6)


def test_light_pen_fixture_tip_does_not_see_the_slide():
    """As with a tracker: the same images' noise with and without the slide give one fixture
    tip (within a thousandth of its std: the LEDs sit up to 0.3 mm elsewhere, the frames' PnP
    noise barely changes), and the pivot-only tip 1 mm shorter."""
    from lightpen.calibrate.fixture import calibrate_light_pen_on_fixture
    from lightpen.simulate.fixture import simulate_light_pen_fixture

    fixture = fixture_preset("plate")
    fits = []
    for slide in (0.0, 1.0):
        camera, target, frames, truth = simulate_light_pen_fixture(
            fixture, 17, slide_mm_per_rad=slide, n_frames=12
        )
        fits.append(calibrate_light_pen_on_fixture(camera, target, fixture, frames)[0])
    fixed, slid = fits
    std = np.sqrt(np.diag(fixed.fixture.tip_cov))
    assert np.all(np.abs(slid.fixture.tip - fixed.fixture.tip) < 0.01 * std)
    assert np.allclose(slid.fixture.tip_cov, fixed.fixture.tip_cov, rtol=0.02)
    assert (slid.pivot_tip - fixed.pivot_tip) @ fixed.axis == pytest.approx(-1.0, abs=0.01)


def test_a_slide_over_poses_left_out_is_in_the_fixture_std():
    """Each session's poses at one end of its tilt left out (the pen out of view there): with
    a 1 mm/rad slide the mean contact of the poses used is off the contact's mean over the whole
    motion, which moves the fixture's tip; its std holds that part (the budget's "slide over
    the poses left out"), and the result warns. The same poses with a fixed contact: no part."""
    from lightpen.tracked.fixture import UNBALANCED

    fixture = fixture_preset("plate")
    fits, errors = [], []
    for slide in (0.0, 1.0):
        sessions, truth = simulate_tracker_fixture(fixture, 23, slide_mm_per_rad=slide)
        points = {}
        for n, (R, t) in sessions.items():
            u = np.einsum("kij,j->ki", R, truth.axis)
            lean = u.mean(axis=0)
            side = np.cross(lean, [0.0, 0.0, 1.0])
            keep = (u - lean) @ side < 0.6 * np.max((u - lean) @ side)  # one end left out
            points[n] = session_from_poses(n, R[keep], t[keep], rng=0, trials=100)
            points[n] = replace(points[n], poses_given=len(R))
        fits.append(calibrate_on_fixture(fixture, points))
        errors.append(fits[-1].fixture.tip - truth.tip)
    fixed, slid = fits
    assert fixed.consistent and UNBALANCED not in fixed.fixture.budget
    assert not slid.consistent and UNBALANCED in slid.fixture.budget
    axis = slid.axis
    part = float(np.sqrt(axis @ slid.fixture.budget[UNBALANCED] @ axis))
    # the slide's shift of the tip along the stylus (same noise: the difference of the two)
    shift = abs(float((errors[1] - errors[0]) @ axis))
    assert 0.3 * shift < part < 3.0 * shift and shift > 0.02
    assert any("left poses out" in w for w in slid.warnings)
