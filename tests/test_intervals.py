"""ml's 95 % interval of the tip: the profile likelihood (``tip_interval95``).

The profile interval's ends are checked against an independent constrained fit (SciPy's
least_squares over every other unknown with the tip coordinate held at the end): there the sum
of squared residuals must have risen by t^2 sigma^2. Coverage itself is measured over
thousands of sessions by ``benchmarks/interval_coverage.py``, not here.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy import special
from scipy.optimize import least_squares

from lightpen.calibrate.ml import calibrate_ml
from lightpen.calibrate.ml.estimator import fit_ml
from lightpen.calibrate.ml.intervals import NONLINEARITY
from lightpen.calibrate.ml.layout_prior import _shape_basis, fit_layout_prior, shape_information
from lightpen.calibrate.ml.options import MLOptions
from lightpen.calibrate.result import CalibrationResult
from lightpen.geometry import matrix_to_rotvec, rotvec_to_matrix
from lightpen.report.calibration_page import _numbers
from lightpen.simulate.imperfect import (
    REALISTIC,
    Imperfections,
    imperfect_files,
    imperfect_spec,
    perturbed_layout,
)
from lightpen.simulate.scene import PoseSpec, preset, simulate_session


def _far_session(noise: float, seed: int, frames: int = 11, drop: float = 0.08):
    """The paper's bar at 1900 mm with few frames and LEDs missing: a nonlinear fit."""
    spec = preset("paper-experiment", rng=seed)
    g1 = [PoseSpec(1, float(g), 0.0) for g in np.linspace(-28, 28, frames)]
    g2 = [PoseSpec(2, 0.0, float(b)) for b in np.linspace(0, 30, frames)]
    spec = dataclasses.replace(spec, poses=tuple(g1 + g2), pixel_noise=noise, drop_prob=drop)
    return spec, simulate_session(spec, seed)


def _real_far_session(entropy, index: int, imperfections):
    """Session ``index`` of ``benchmarks/method_honesty.py``'s far setup drawn from
    ``SeedSequence(entropy)``: the paper's bar at 1900 mm, 0.15 px, 8 % of the LEDs missing, a
    real pen off its files by ``imperfections`` (declared)."""
    rng = np.random.default_rng(np.random.SeedSequence(entropy).spawn(index + 1)[index])
    spec = preset("paper-experiment", rng)
    spec = dataclasses.replace(spec, pixel_noise=0.15, drop_prob=0.08)
    spec = imperfect_spec(spec, imperfections, rng)
    return spec, simulate_session(spec, rng)


def _held_rise(camera, fit, axis: int, value: float, led_std=None) -> float:
    """The objective's least value with tip[axis] held at ``value``, minus its least value
    free (SciPy's least_squares over the other tip coordinates, the pivot, every rotation and,
    with ``led_std``, the layout's shape under its prior), in units of sigma^2."""
    st = fit.st
    uv, seen, R0 = st.uv[st.active], st.mask[st.active], st.R[st.active]
    leds0, sigma, K = st.leds, fit.sigma, int(st.active.sum())
    if led_std is None:
        basis, root, sig = np.zeros((leds0.size, 0)), np.zeros((0, 0)), sigma
    else:
        prior = fit_layout_prior(camera, st, led_std, fit.sigma, fit.dof, MLOptions())
        basis = _shape_basis(leds0, np.ravel(led_std) == 0)
        root = np.linalg.cholesky(basis.T @ shape_information(leds0, led_std) @ basis).T
        sig, R0 = prior.sigma, prior.st.R[st.active]
        st = prior.st
    nz = basis.shape[1]

    def residuals(x, held):
        p = np.empty(3)
        free = [j for j in range(3) if j != axis] if held is not None else [0, 1, 2]
        p[free] = x[: len(free)]
        if held is not None:
            p[axis] = held
        x = x[len(free) :]
        q, z, rv = x[:3], x[3 : 3 + nz], x[3 + nz :]
        X = leds0 + (basis @ z).reshape(leds0.shape)
        P = np.einsum("kij,nj->kni", rotvec_to_matrix(rv.reshape(K, 3)), X - p) + q
        return np.concatenate([((camera.project(P) - uv)[seen]).ravel() / sig, root @ z])

    z0 = basis.T @ np.ravel(st.leds - leds0)
    rest = np.concatenate([st.q, z0, matrix_to_rotvec(R0).ravel()])

    def least(held):
        free = [j for j in range(3) if j != axis] if held is not None else [0, 1, 2]
        x0 = np.concatenate([st.p[free], rest])
        fit_ = least_squares(residuals, x0, args=(held,), method="lm", xtol=1e-12, ftol=1e-12)
        return float(np.sum(fit_.fun**2))

    return least(value) - least(None)


@pytest.fixture(scope="module")
def nonlinear():
    # 0.4 px at 1900 mm on 11 + 11 frames with LEDs missing: the x interval is visibly
    # asymmetric (its ends' factors differ from 1 by several %)
    spec, s = _far_session(0.4, seed=3)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    return spec, s, r


def test_the_interval_is_in_the_result_and_its_json(nonlinear):
    _, _, r = nonlinear
    iv = np.asarray(r.details.tip_interval95)
    assert iv.shape == (3, 2)
    assert np.all(iv[:, 0] < r.tip) and np.all(r.tip < iv[:, 1])
    back = CalibrationResult.from_json(json.loads(json.dumps(r.to_json())))
    np.testing.assert_allclose(back.details.tip_interval95, iv)
    html = str(_numbers(r, None)[0])
    assert "95 % interval (profile likelihood, every source)" in html


def test_each_end_is_where_the_held_fit_rises_by_t_squared(nonlinear):
    # Independent of the module's own solver: SciPy's Levenberg-Marquardt with the tip
    # coordinate held at each end refits the pivot, the other two coordinates and every
    # rotation; the rise of its SSR over sigma^2 must be Student's t^2 (3.9 here) to 2 %
    # (the ends are found to 1 % of the half-width: 2 % of the rise).
    spec, s, r = nonlinear
    d = r.details
    assert {b["source"] for b in d.budget} <= {"image noise", NONLINEARITY}
    fit = fit_ml(spec.camera, spec.target, s.frames, MLOptions())
    assert list(fit.st.names[k] for k in np.flatnonzero(fit.st.active)) == list(r.frames_used)
    level = special.stdtrit(d.dof, 0.975) ** 2
    for axis in range(3):
        for end in np.asarray(d.tip_interval95)[axis]:
            rise = _held_rise(spec.camera, fit, axis, end)
            assert rise == pytest.approx(level, rel=0.02), (axis, end)


def test_the_fit_is_nonlinear_here_and_linear_at_low_noise(nonlinear):
    # At 0.4 px on 11 + 11 frames the profile's x ends are off the linearised ones by several
    # %; at 0.005 px (80x less) the same frames are linear to the ends' 1 % precision.
    _, _, r = nonlinear
    f = np.asarray(r.details.tip_interval_factor)
    assert np.max(np.abs(f - 1.0)) > 0.03
    spec, s = _far_session(0.005, seed=3)
    quiet = calibrate_ml(spec.camera, spec.target, s.frames)
    np.testing.assert_allclose(quiet.details.tip_interval_factor, 1.0, atol=0.015)
    assert [b["source"] for b in quiet.details["budget"]] == ["image noise"]


def test_a_declared_layout_is_profiled_under_its_prior():
    # with led_std declared the objective holds the layout's shape under its prior: each end
    # is where that objective, refitted with the tip coordinate held (SciPy, the shape among
    # the unknowns), has risen by t^2 (to 2 %); only the layout's prior is in the budget
    spec, s = _far_session(0.15, seed=4)
    real = perturbed_layout(spec.target.leds, 0.02, rng=4)
    target = dataclasses.replace(spec.target, led_std=0.02)
    spec = dataclasses.replace(spec, true_leds=real, target=target)
    s = simulate_session(spec, 4)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    d = r.details
    assert {b["source"] for b in d.budget} <= {"image noise", "LED layout", NONLINEARITY}
    fit = fit_ml(spec.camera, spec.target, s.frames, MLOptions())
    level = special.stdtrit(d.dof, 0.975) ** 2
    for axis in range(3):
        for end in np.asarray(d.tip_interval95)[axis]:
            rise = _held_rise(spec.camera, fit, axis, end, target.led_std)
            assert rise == pytest.approx(level, rel=0.02), (axis, end)


def test_declared_intrinsics_are_profiled_where_the_tip_answers_them_nonlinearly():
    """Far from the camera the tip's x answers the pixels' aspect nonlinearly: the interval
    profiles the intrinsics under the camera file's std, and reaches the truth.

    The paper's bar at 1900 mm (0.15 px, 8 % of the LEDs missing), the camera's fx and fy
    0.03 % off (about 3 px), declared. The fitted aspect is 5.5 px from the real one, 2.5 of its
    posterior std; between them the tip's x moves 0.26 mm where the linear response says 0.11.
    With the intrinsics held at their fitted values the interval's upper end stopped 0.14 mm
    short of the truth (the total std 0.069 mm, the truth 4.2 of it off).
    """
    imp = dataclasses.replace(
        REALISTIC, led_error_mm=0.0, led_height_error_mm=0.0, centre_error_px=0.0
    )
    spec, s = _real_far_session([6, 42], 1, imp)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    lo, hi = np.asarray(r.details.tip_interval95)[0]
    truth = s.truth.tip[0]
    assert r.tip[0] - truth < -0.2  # the session as described: x 0.29 mm low
    assert lo < truth < hi, (lo, truth, hi)
    # asymmetric: the upper end (toward the real aspect's tip) is the stretched one
    assert hi - r.tip[0] > 1.5 * (r.tip[0] - lo)
    assert any(b["source"] == NONLINEARITY for b in r.details.budget)


def test_a_lower_optimum_found_on_a_profile_restarts_the_fit():
    """The likelihood can hold the fit in a valley above another optimum; the profile finds the
    lower one and the fit restarts from it.

    A real pen on the paper's bar at 1900 mm (0.15 px, 8 % of the LEDs missing; the layout
    0.02 mm and the intrinsics a calibration's error off, both declared): the intrinsics' fit
    converged with the aspect 0.6 px from the file where the camera's is 8.6 px off, and the
    tip's x 0.35 mm from the truth, 4.1 total std. Held at the truth's x, the profile's refit
    reached an objective 8 chi-square units lower.
    """
    spec, s = _real_far_session([0, 2], 153, REALISTIC)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    err = np.abs(r.tip - s.truth.tip) / np.asarray(r.details.tip_std_total)
    assert np.all(err < 2.5), err
    lo, hi = np.asarray(r.details.tip_interval95).T
    assert np.all((lo < s.truth.tip) & (s.truth.tip < hi))
    assert not any("several optima" in w for w in r.warnings)


def test_a_fit_still_not_at_its_optimum_gets_the_linearised_interval_and_says_so(monkeypatch):
    """With no restart left, a lower objective found on a profile is not hidden: the interval
    is the linearised one (factor 1 at both ends) and the result warns of several optima."""
    import lightpen.calibrate.ml.estimator as estimator
    from lightpen.calibrate.ml.intervals import NOT_OPTIMAL

    monkeypatch.setattr(estimator, "_RESTARTS", 0)
    spec, s = _real_far_session([0, 2], 153, REALISTIC)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    assert NOT_OPTIMAL in r.warnings
    np.testing.assert_allclose(np.asarray(r.details.tip_interval_factor), 1.0)
    assert not any(b["source"] == NONLINEARITY for b in r.details.budget)


def _exact_camera_declared(index: int):
    """Session ``index`` of 200 from ``SeedSequence(0)``: the paper's bar at 1900 mm, 0.15 px,
    8 % of the LEDs missing, the layout 0.02 mm off (declared), the camera exactly its file's
    but the file declaring a calibration's std (0.03 % in fx and fy, 1 px in cx and cy)."""
    rng = np.random.default_rng(np.random.SeedSequence(0).spawn(200)[index])
    spec = preset("paper-experiment", rng)
    spec = dataclasses.replace(spec, pixel_noise=0.15, drop_prob=0.08)
    true_leds = perturbed_layout(spec.target.leds, 0.02, rng=rng)
    K = spec.camera.camera_matrix
    std = np.array([K[0, 0] * 3e-4, K[1, 1] * 3e-4, 1.0, 1.0, 0.0])
    spec = dataclasses.replace(
        spec,
        true_leds=true_leds,
        target=dataclasses.replace(spec.target, led_std=0.02),
        camera=dataclasses.replace(spec.camera, intrinsics_std=std),
        true_camera=spec.camera,
    )
    return spec, simulate_session(spec, rng)


def test_two_optima_of_a_fold_in_the_aspect_are_both_in_the_interval():
    """On the bar at 1900 mm the pixels' aspect turns several frames about the bar's axis
    together, between two optima of their rotations that coexist over a range of the aspect (a
    fold): the tip's x jumps by several std there, and the interval holds both optima.

    Session 9: the fit takes the aspect 6.3 px from the file's (2 of its prior std), where the
    data fit 3.8 chi-square units better than near the file's aspect, and x is 0.33 mm low
    (5.3 total std before). With the camera held at the file, x is 0.03 mm from the truth: the
    other optimum. Profiling the intrinsics, the interval's upper end stopped 0.2 mm below the
    truth; the marginal over the aspect reaches the other optimum's tip.
    """
    spec, s = _exact_camera_declared(9)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    assert r.tip[0] - s.truth.tip[0] < -0.25  # the session as described
    held = calibrate_ml(
        dataclasses.replace(spec.camera, intrinsics_std=None), spec.target, s.frames
    )
    assert abs(held.tip[0] - s.truth.tip[0]) < 0.1
    lo, hi = np.asarray(r.details.tip_interval95)[0]
    assert lo < r.tip[0] and hi > held.tip[0], (lo, r.tip[0], hi, held.tip[0])
    # the total std follows the interval: the truth no longer 5 std off
    assert abs(r.tip[0] - s.truth.tip[0]) / r.details.tip_std_total[0] < 3.5


def test_an_optimum_nearly_as_low_as_the_fit_s_is_kept_in_the_interval_not_restarted_from():
    """Session 40: a profile finds an optimum 0.3 chi-square units below the fit's, in the other
    valley of the fold; restarting from it, the intrinsics' fit went back to the first (three
    times, then the linearised interval with a warning of several optima, the truth outside
    it). Two optima that close are one valley to the data: the interval holds both."""
    from lightpen.calibrate.ml.intervals import NOT_OPTIMAL

    spec, s = _exact_camera_declared(40)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    assert NOT_OPTIMAL not in r.warnings
    lo, hi = np.asarray(r.details.tip_interval95).T
    assert np.all((lo < s.truth.tip) & (s.truth.tip < hi)), (lo - s.truth.tip, hi - s.truth.tip)


def test_the_mixture_s_ends_are_a_component_s_and_span_two_apart():
    from lightpen.calibrate.ml.intrinsics_marginal import _mixture_ends

    p_lo = float(special.ndtr(-1.96))
    one = _mixture_ends(np.array([1.0]), np.array([1.0]), np.array([0.1]), np.array([0.3]), p_lo)
    np.testing.assert_allclose(one, (1.0 - 0.196, 1.0 + 0.588), rtol=1e-6)
    m, s = np.array([0.0, 10.0]), np.full(2, 1.0)
    lo, hi = _mixture_ends(m, np.full(2, 0.5), s, s, p_lo)
    assert lo < -1.5 and hi > 11.5  # each component's own 2.5 % (-2.24, 12.24) tail or so


def _far_real_session(index: int):
    """Session ``index`` of ``benchmarks/interval_coverage.py --setup far-real``: the paper's bar
    at 1900 mm, 0.15 px, 8 % of the LEDs missing, the layout 0.02 mm off and the camera a
    calibration's error off its file (0.03 % in fx and fy, 1 px in cx and cy), both declared."""
    rng = np.random.default_rng(np.random.SeedSequence(0).spawn(index + 1)[index])
    spec = preset("paper-experiment", rng)
    spec = dataclasses.replace(spec, pixel_noise=0.15, drop_prob=0.08)
    true_leds = perturbed_layout(spec.target.leds, 0.02, rng=rng)
    spec = dataclasses.replace(
        spec, true_leds=true_leds, target=dataclasses.replace(spec.target, led_std=0.02)
    )
    error = Imperfections(focal_error=3e-4, centre_error_px=1.0)
    _, camera, _, true_camera = imperfect_files(spec.target, spec.camera, error, rng)
    spec = dataclasses.replace(spec, camera=camera, true_camera=true_camera)
    return spec, simulate_session(spec, rng)


def test_the_tip_is_the_optimum_the_interval_is_centred_on():
    """With the intrinsics declared, the fit reaches them and the layout's shape one after the
    other and stops short of their joint optimum, which the interval profiles. Session 123 of
    the far-real setup: the fit's x was 0.26 mm low (2.0 total std) and the interval, centred on
    it, ended 0.04 mm short of the truth; the joint optimum's x is 0.13 mm low (1.0 total std),
    and the interval about it holds the truth."""
    spec, s = _far_real_session(123)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    err = (r.tip - s.truth.tip) / np.asarray(r.details.tip_std_total)
    assert abs(err[0]) < 1.5, err  # 2.0 before
    lo, hi = np.asarray(r.details.tip_interval95).T
    assert np.all((lo < s.truth.tip) & (s.truth.tip < hi)), (lo - s.truth.tip, hi - s.truth.tip)
    # the interval is about the reported tip (its ends on either side of it)
    assert np.all((lo < r.tip) & (r.tip < hi))
