"""``lightpen verify``: ISO 14253-1 decisions, the length, probing and articulation tests on
simulated runs with their truth, the report in a real browser, and bad input.

Tolerances: the length errors are compared with the points' own distances to 1e-9 mm (the same
arithmetic); a simulated error must lie within 4 of its u (an honest u misses that 6e-5 of the
time per value); a camera 1 % off in focal length moves a 200 mm bar in depth by 2 mm, far past
an MPE of 0.3 mm that the right camera keeps (its worst U is about 0.3 mm at 1.6 m).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from lightpen.camera import Camera, load_camera, save_camera
from lightpen.cli import main
from lightpen.points_io import read_points_csv
from lightpen.verify import CONFORMS, DOES_NOT_CONFORM, UNDECIDED, decide, overall


def test_decisions_follow_iso_14253_1():
    # binary-exact numbers, so that the bounds are hit exactly: MPE - U = 0.5, MPE + U = 1.0
    assert decide(0.25, 0.125, 0.75) == CONFORMS
    assert decide(-0.5, 0.125, 0.75) == CONFORMS  # on MPE - U
    assert decide(0.5 + 1e-9, 0.125, 0.75) == UNDECIDED
    assert decide(1.0, 0.125, 0.75) == DOES_NOT_CONFORM  # on MPE + U
    assert decide(-(1.0 - 1e-9), 0.125, 0.75) == UNDECIDED
    assert decide(0.0, np.nan, 0.75) == UNDECIDED
    assert overall([CONFORMS, UNDECIDED]) == UNDECIDED
    assert overall([CONFORMS, CONFORMS]) == CONFORMS
    assert overall([UNDECIDED, DOES_NOT_CONFORM]) == DOES_NOT_CONFORM


def _run(folder, kind, seed=1, camera=None):
    assert main(["simulate", "--measure", kind, "--out", str(folder), "--seed", str(seed)]) == 0
    cam = camera or folder / "camera.yaml"
    argv = ["measure", "--camera", str(cam), "--target", str(folder / "target.yaml"),
            "--observations", str(folder / "observations.json"),
            "--points", str(folder / "points.csv"), "--window", "0"]  # fmt: skip
    assert main(argv) == 0
    return folder / "points.csv"


@pytest.fixture(scope="module")
def bar(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("bar"), "bar")


def test_length_errors_are_the_points_distances_and_honest(bar, tmp_path):
    out = tmp_path / "v.json"
    argv = ["verify", "length", str(bar), "--artefact", str(bar.parent / "artefact.yaml"),
            "--mpe", "0.3", "inf", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    pts = read_points_csv(bar).points
    own = np.linalg.norm(pts[1::2] - pts[0::2], axis=1) - 200.0
    assert len(doc["errors"]) == 21
    assert np.allclose(doc["errors"], own, atol=1e-9)
    assert np.all(np.abs(own) < 4 * np.array(doc["u"]))
    assert doc["mpe"] == [0.3] * 21 and doc["decision"] != DOES_NOT_CONFORM
    assert doc["max_error"] == pytest.approx(np.max(np.abs(own)))
    assert set(doc["decisions"]) <= {CONFORMS, UNDECIDED}
    # simulate's artefact file names the guideline's 7 positions, each measured 3 times
    assert doc["positions"][:4] == ["x-1", "x-2", "x-3", "y-1"] and doc["positions"][-1] == "d4-3"
    assert np.allclose(doc["directions"][6], [0, 0, 1], atol=0.01)  # z-1 along the depth


def test_a_focal_length_1_percent_off_does_not_conform(bar, tmp_path):
    cam = load_camera(bar.parent / "camera.yaml")
    K = cam.camera_matrix.copy()
    K[0, 0] *= 1.01
    K[1, 1] *= 1.01
    wrong = tmp_path / "camera.yaml"
    save_camera(Camera(K, cam.dist_coeffs, cam.width, cam.height), wrong)
    folder = tmp_path / "run"
    shutil.copytree(bar.parent, folder, ignore=shutil.ignore_patterns("points.csv"))
    argv = ["measure", "--camera", str(wrong), "--target", str(folder / "target.yaml"),
            "--observations", str(folder / "observations.json"),
            "--points", str(folder / "points.csv"), "--window", "0",
            "--motion-mm", "5"]  # fmt: skip
    # (the wrong camera makes the tip wander as the pen pivots: moves under 5 mm are kept still)
    assert main(argv) == 0
    out = tmp_path / "v.json"
    argv = ["verify", "length", str(folder / "points.csv"), "--artefact",
            str(folder / "artefact.yaml"), "--mpe", "0.3", "inf", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    assert doc["decision"] == DOES_NOT_CONFORM
    assert doc["max_error"] > 1.0  # the bar along the line of sight: 1 % of 200 mm


def test_sphere_probing_error_is_honest(tmp_path):
    pts = _run(tmp_path / "s", "sphere", seed=2)
    out = tmp_path / "v.json"
    argv = ["verify", "sphere", str(pts), "--artefact", str(pts.parent / "artefact.yaml"),
            "--mpe-form", "1", "--mpe-size", "0.5", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    assert abs(doc["size_error"]) < 4 * doc["size_u"]
    assert doc["ball_compensation"]["side"] == "outside"
    assert doc["form_error"] == pytest.approx(np.ptp(doc["residuals"]))
    assert doc["decisions"] == [CONFORMS, CONFORMS] and doc["decision"] == CONFORMS


def test_spat_of_a_pivot_session(tmp_path, capsys):
    assert main(["simulate", "--preset", "paper-simulation", "--out", str(tmp_path / "p"),
                 "--seed", "4"]) == 0  # fmt: skip
    folder = tmp_path / "p"
    true_tip = json.loads((folder / "truth.json").read_text())["tip"]
    text = (folder / "target.yaml").read_text()
    for name, tip in (("cal.yaml", true_tip), ("off.yaml", np.add(true_tip, [0.5, 0, 0]).tolist())):
        (folder / name).write_text(text.replace("tip: [0.0, 0.0, 0.0]", f"tip: {list(tip)}"))
    docs = []
    for name in ("cal.yaml", "off.yaml"):
        out = tmp_path / f"{name}.json"
        argv = ["verify", "spat", str(folder / "observations.json"), "--camera",
                str(folder / "camera.yaml"), "--target", str(folder / name),
                "--out", str(out)]  # fmt: skip
        assert main(argv) == 0
        docs.append(json.loads(out.read_text()))
    good, off = docs
    # the true tip: the scatter is what the images explain (chi-square test at 1e-3)
    assert good["p_value"] > 1e-3 and not good["warnings"]
    # a tip 0.5 mm off turns with the pen: the scatter exceeds the images and is named
    assert off["p_value"] < 1e-3 and off["chi2_reduced"] > 5 * good["chi2_reduced"]
    assert "the tip calibration" in off["warnings"][0]


def test_bad_input_is_one_line_and_status_2(bar, tmp_path, capsys):
    art = bar.parent / "artefact.yaml"
    odd = tmp_path / "odd.csv"
    odd.write_text("\n".join(bar.read_text().splitlines()[:4]) + "\n")
    assert main(["verify", "length", str(odd), "--artefact", str(art)]) == 2
    err = capsys.readouterr().err
    assert "3 points: the length test takes pairs" in err and len(err.splitlines()) == 1
    sph = tmp_path / "s.yaml"
    sph.write_text("kind: sphere\nname: s\ndiameter: 25\nu: 0.001\n")
    assert main(["verify", "length", str(bar), "--artefact", str(sph)]) == 2
    assert "a sphere artefact, not a length" in capsys.readouterr().err
    bad = tmp_path / "b.yaml"
    bad.write_text("kind: length\nlength: -1\nu: 0\n")
    assert main(["verify", "length", str(bar), "--artefact", str(bad)]) == 2
    assert "length must be > 0" in capsys.readouterr().err


def test_spat_is_honest_on_realistic_pens():
    # 5 pivot sessions of a realistic pen (layout 0.02 mm and camera off their files by their
    # declared std), the true tip: the scatter's p-values are uniform, their mean 0.5 with a
    # standard error of sqrt(1/12/5) = 0.13; 3.5 of it is 0.45. Before, the declared inputs
    # were counted frame by frame and the layout's residuals as image noise: p near 1 every
    # time (a test that could not reject). None under 1e-3 (0.5 % of the time for 5 honest
    # p-values). The rejection rate over 200 sessions is benchmarks/verify_honesty.py's.
    from lightpen.simulate import preset, simulate_session
    from lightpen.simulate.imperfect import REALISTIC, imperfect_spec
    from lightpen.verify import verify_spat_session

    rng = np.random.default_rng(7)
    p = []
    for _ in range(5):
        spec = imperfect_spec(preset("paper-simulation", rng), REALISTIC, rng)
        session = simulate_session(spec, rng)
        target = spec.target.with_tip(spec.true_tip)
        p.append(verify_spat_session(session.frames, spec.camera, target).p_value)
    p = np.array(p)
    assert abs(p.mean() - 0.5) < 0.45
    assert np.all(p > 1e-3)


def test_spat_noise_is_not_taken_by_the_inputs_weak_directions():
    # Two realistic sessions (seed 12, sessions 8 and 31) whose frames stop a little short of
    # their optimum: J_b^T r carried that into the inputs' weakest directions (the focal
    # length against the depth), the "systematic" part of the residuals exceeded their whole
    # SSR, the pooled noise fell to its floor (0.4 of the simulated 0.05 px) and the true tip
    # was rejected (chi2/dof 2.2-2.3, p < 1e-6). With R^T r, the part is a projection of the
    # residuals: the noise is 0.05 px within 4 of its 10 % se, and the test passes.
    from lightpen.measuring import measure_observations
    from lightpen.simulate import preset, simulate_session
    from lightpen.simulate.imperfect import REALISTIC, imperfect_spec
    from lightpen.verify import verify_spat
    from lightpen.verify.spat import _joint_covariance

    rng = np.random.default_rng(12)
    for s in range(32):
        spec = imperfect_spec(preset("paper-simulation", rng), REALISTIC, rng)
        session = simulate_session(spec, rng)
        if s not in (8, 31):
            continue
        target = spec.target.with_tip(spec.true_tip)
        ok = [f for f in measure_observations(session.frames, spec.camera, target) if f.ok]
        s2 = _joint_covariance(ok)[1]
        assert abs(np.sqrt(s2) / 0.05 - 1.0) < 0.2  # the pixel noise's se: sqrt(1 / (2 199))
        assert verify_spat(ok).p_value > 1e-3


def test_spat_is_taken_about_the_sessions_estimate_of_the_inputs():
    # A realistic session (seed 31, session 3) whose tips respond to the layout and camera
    # errors beyond their linearisation about the files' values: taken there the true tip is
    # rejected (chi2/dof 1.66, p = 0.005); about the session's estimate of those errors (from
    # its image residuals) it passes, and the estimate is some std of the declared inputs.
    # The deviations reported are the files' measurement either way.
    from lightpen.measuring import measure_observations
    from lightpen.simulate import preset, simulate_session
    from lightpen.simulate.imperfect import REALISTIC, imperfect_spec
    from lightpen.verify import verify_spat, verify_spat_session

    rng = np.random.default_rng(31)
    for _ in range(4):
        spec = imperfect_spec(preset("paper-simulation", rng), REALISTIC, rng)
        session = simulate_session(spec, rng)
    target = spec.target.with_tip(spec.true_tip)
    files = verify_spat(measure_observations(session.frames, spec.camera, target))
    about = verify_spat_session(session.frames, spec.camera, target)
    assert files.p_value < 0.01 and about.p_value > 0.2
    np.testing.assert_array_equal(about.tips, files.tips)
    z = about.inputs_estimate
    assert z is not None and 0.5 < np.sqrt(np.mean(z**2)) < 2.0  # unit-variance components
    assert files.inputs_estimate is None
