"""The intrinsics' posterior weighs the images by their own noise (issue 23)."""

import numpy as np

import lightpen.calibrate.ml.estimator as estimator
import lightpen.calibrate.ml.intrinsics_prior as ip
from lightpen.calibrate.ml import calibrate_ml
from lightpen.simulate import preset, simulate_session
from lightpen.simulate.imperfect import REALISTIC, imperfect_spec

from .wrong_sessions import wrong_focal


def _realistic(i: int):
    # benchmarks/wrong_files.py's clean table: the realistic pen's session i (0-based), as
    # wrong_sessions.clean draws it, with the spec kept for its truth
    child = np.random.SeedSequence([0, 7, len("realistic")]).spawn(i + 1)[i]
    rng = np.random.default_rng(child)
    spec = imperfect_spec(preset("paper-experiment", rng), REALISTIC, rng)
    return spec, simulate_session(spec, rng)


def test_the_aspect_posterior_is_the_images_information_at_their_noise(monkeypatch):
    # A realistic pen at 1900 mm: centring noise 0.05 px, its LEDs 0.02 mm off their file,
    # which moves their images by about 0.1 px. The intrinsics' Gauss-Newton step weighed the
    # images by the fit's sigma at the file's layout, 0.124 px: the images' information on the
    # pixels' aspect (fx - fy) was understated 6x, its posterior std 1.76 px where the images
    # at their noise give 0.76 px, and the aspect's share of x (its largest) 2.4x too wide
    # (realistic ml's x RMS error / total std 0.57 on 75 sessions). Weighed by the noise net of
    # what the layout and intrinsics can cause, the posterior is the one at the simulator's
    # noise (to its 5 % sampling error on ~400 residuals), and the fitted aspect is within 3 of
    # it of the real camera's.
    spec, s = _realistic(0)
    noise = spec.pixel_noise
    seen = {}

    def spy(camera, st, sigma, opt, led_std=None, start=None):
        seen.setdefault("args", (camera, st, led_std))
        out = ip.fit_intrinsics(camera, st, sigma, opt, led_std, start)
        seen["fit"] = out[0]
        return out

    monkeypatch.setattr(estimator, "fit_intrinsics", spy)
    calibrate_ml(spec.camera, spec.target, s.frames)
    fit = seen["fit"]
    camera, st, led_std = seen["args"]
    a = np.array([1.0, -1.0, 0.0, 0.0])
    assert list(fit.index[:4]) == [0, 1, 2, 3]
    lam = 1.0 / fit.prior_std**2
    _, cov_true = ip._step(
        fit.camera, st, fit.index, fit.offset, lam, noise, int(fit.index.max()) + 1, led_std
    )
    std_fit = np.sqrt(a @ fit.cov[:4, :4] @ a)
    std_true = np.sqrt(a @ cov_true[:4, :4] @ a)
    assert abs(std_fit / std_true - 1.0) < 0.15, (std_fit, std_true)
    K, Kt = camera.camera_matrix, spec.true_camera.camera_matrix
    drawn = (Kt[0, 0] - K[0, 0]) - (Kt[1, 1] - K[1, 1])
    assert abs(a @ fit.offset[:4] - drawn) < 3.0 * std_fit


def test_what_the_file_focal_length_rejected_is_retested_at_the_fitted_one(monkeypatch):
    # benchmarks/wrong_files.py --focal: the paper's experiment (1900 mm) with the camera
    # file's fx and fy 2 % off, declared as their std; session 6 of the table. At the file's
    # values the rejection rounds took three of LED 8's points in group 2 (4.4-6.3 sigma) for
    # outliers: they show the focal length most. The intrinsics fitted without them stayed
    # 3.6 posterior std (66 px) short of the real camera's, and the tip's z was 3.6 total std
    # off, exit 0. Retested at the fitted camera they fit and are put back.
    child = np.random.SeedSequence([0, 11, 200]).spawn(10)[6]
    w = wrong_focal(np.random.default_rng(child), "paper-experiment", 0.02, 0.02)
    seen = {}

    def spy(*args, **kw):
        out = ip.fit_intrinsics(*args, **kw)
        seen["fit"] = out[0]
        return out

    monkeypatch.setattr(estimator, "fit_intrinsics", spy)
    r = calibrate_ml(w.camera, w.target, w.frames)
    fit = seen["fit"]
    fx = w.camera.camera_matrix[0, 0]
    true_offset = fx / 1.02 - fx  # the real camera's fx minus the file's, px
    assert len(r.details.rejected_points) <= 1
    assert abs(fit.offset[0] - true_offset) < 3.0 * fit.std[0], (fit.offset, fit.std)
    std = np.asarray(r.details["tip_std_total"])
    assert np.all(np.abs(r.tip - w.tip) < 3.0 * std), (r.tip - w.tip) / std
