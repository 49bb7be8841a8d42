"""Every JSON result the command line writes reads back as its typed result (``load``).

Each round trip runs the real command into tmp_path, loads the file and compares every field
with the same computation done in memory on the same input: equal to the last bit (JSON keeps
a float64's repr), NaN where the file has null.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import lightpen
from lightpen.cli import main
from lightpen.errors import InputError
from lightpen.features import FITS, CircleFit, Distance, Fit, distance, load_feature
from lightpen.points_io import read_points_csv, write_points_csv
from lightpen.tracked.poses import read_poses
from lightpen.tracked.robust import PivotPosesResult, robust_pivot

from .pivot_sim import pivot_poses


def _same(a, b, path="") -> None:
    """Field-by-field equality of two results, arrays to the last bit (NaN equal to NaN)."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=path)
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b), path
    else:
        assert a == b, path


# --------------------------------------------------------------------------------- pivot


@pytest.fixture
def pivot_file(tmp_path):
    rng = np.random.default_rng(5)
    R, t, _ = pivot_poses(rng, 60, outlier_fraction=0.2)
    q = Rotation.from_matrix(R).as_quat()
    rows = "\n".join(" ".join(f"{x:.10g}" for x in row) for row in np.hstack([t, q]))
    path = tmp_path / "poses.txt"
    path.write_text("# x y z qx qy qz qw\n" + rows + "\n", encoding="utf-8")
    out = tmp_path / "pivot.json"
    assert main(["pivot", str(path), "--seed", "3", "--out", str(out)]) == 0
    return path, out


def test_the_pivot_result_reads_back(pivot_file, capsys):
    path, out = pivot_file
    back = lightpen.PivotPosesResult.load(out)
    poses = read_poses(path)
    r = robust_pivot(poses.rotations, poses.translations, rng=3, source=str(path))
    assert back.source == str(path) and back.lines == tuple(poses.lines)
    assert back.inliers.sum() < len(poses) and back.noise_cov is not None  # outliers went
    for name in ("tip", "tip_std", "tip_cov", "pivot", "pivot_std", "residuals", "inliers",
                 "mahalanobis", "rms_mm", "method", "trials", "noise_cov", "threshold_mm",
                 "std_inflation", "spread"):  # fmt: skip
        _same(getattr(back, name), getattr(r, name), name)
    _same(back.serial_rho, r.serial_rho)
    _same(back.least_squares_tip, r.least_squares.tip)
    _same(back.least_squares_rms_mm, r.least_squares.rms)
    assert back.warnings == tuple(json.loads(out.read_text())["warnings"])


def test_a_bad_pivot_result_is_named(pivot_file, tmp_path, capsys):
    _, out = pivot_file
    doc = json.loads(out.read_text())
    doc["rms_mm"] = "small"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"bad\.json: a field is not a number"):
        PivotPosesResult.load(bad)
    # the other calibration reader says which reader this file needs, and the reverse
    with pytest.raises(InputError, match=r"pivot\.json: .*read it with PivotPosesResult\.load"):
        lightpen.CalibrationResult.load(out)
    bad.write_text(json.dumps(doc | {"method": "ml"}))
    with pytest.raises(InputError, match=r"bad\.json: a 'ml' calibration, not a pivot-poses"):
        PivotPosesResult.load(bad)


# ------------------------------------------------------------------------------ features


@pytest.fixture(scope="module")
def points_file(tmp_path_factory):
    """12 points near a circle of radius 30 mm on a sphere of radius 50 mm, 0.02 mm noise."""
    rng = np.random.default_rng(8)
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    h = np.where(np.arange(12) % 2 == 0, 40.0, 40.0 + 1e-3)  # nearly one plane: a circle
    pts = np.column_stack([30 * np.cos(a), 30 * np.sin(a), h]) + [5.0, -2.0, 900.0]
    pts[1::3, 2] -= 2 * h[1::3]  # a few on the other cap: a sphere is determined
    pts += rng.normal(0, 0.02, pts.shape)
    covs = np.broadcast_to(0.02**2 * np.eye(3), (12, 3, 3))
    path = tmp_path_factory.mktemp("features") / "points.csv"
    write_points_csv(path, [f"p{k + 1}" for k in range(12)], pts, covs)
    return path


@pytest.mark.parametrize("feature", ["line", "plane", "circle", "sphere", "distance"])
def test_every_feature_reads_back(points_file, feature, tmp_path, capsys):
    out = tmp_path / f"{feature}.json"
    rows = ["--rows", "1-12"] if feature == "circle" else []
    args = ["distance", "2", "5"] if feature == "distance" else [feature]
    assert main(["features", str(points_file), *args, *rows, "--out", str(out)]) == 0
    pts = read_points_csv(points_file)
    if feature == "distance":
        want = distance(pts.points[1], pts.points[4], pts.covariances[1], pts.covariances[4],
                        (pts.names[1], pts.names[4]))  # fmt: skip
        back = Distance.load(out)
    else:
        want = FITS[feature](pts.points, pts.covariances, pts.names)
        back = Fit.load(out)
        _same(type(want).load(out), want)  # the subclass reader takes its own kind
    _same(back, want)
    _same(load_feature(out), want)


def test_a_bad_feature_file_is_named(points_file, tmp_path, capsys):
    out = tmp_path / "sphere.json"
    assert main(["features", str(points_file), "sphere", "--out", str(out)]) == 0
    with pytest.raises(InputError, match=r"sphere\.json: a sphere, not a circle"):
        CircleFit.load(out)
    with pytest.raises(InputError, match=r"sphere\.json: a sphere, not a distance"):
        Distance.load(out)
    doc = json.loads(out.read_text())
    out.write_text(json.dumps(doc | {"cov": [[1, 2], [3, 4]]}))
    with pytest.raises(InputError, match=r"sphere\.json: cov must have shape \(4, 4\)"):
        load_feature(out)
    out.write_text(json.dumps(doc | {"feature": "cone"}))
    with pytest.raises(InputError, match=r"sphere\.json: unknown feature 'cone'"):
        load_feature(out)


# ----------------------------------------------------------------------------- reproduce


def test_the_paper_study_reads_back(tmp_path, capsys):
    from lightpen.fileio import to_jsonable
    from lightpen.simulate.paper_study import PaperStudy

    out = tmp_path / "paper.json"
    assert main(["reproduce", "--runs", "3", "--seed", "4", "--out", str(out)]) == 0
    back = PaperStudy.load(out)
    doc = json.loads(out.read_text())
    # the figures the command computed from its runs, computed again from the runs read back
    # (running the study again in memory would double this test's 6 s)
    assert (back.runs, back.seed, back.n_group1, back.ref8.shape) == (3, 4, 11, (3, 3))
    assert to_jsonable(back.summary()) == {k: doc[k] for k in ("runs", "seed", "images_group1",
                                                               "paper", "ours")}  # fmt: skip
    assert back.to_json() == doc
    del doc["per_run"]
    out.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"paper\.json: missing field 'per_run'"):
        PaperStudy.load(out)


# ------------------------------------------------------------------------------- simulate


def test_the_simulation_truth_reads_back(tmp_path, capsys):
    from lightpen.cli.simulate_command import build_session
    from lightpen.simulate.scene import Truth

    out = tmp_path / "session"
    argv = ["simulate", "--preset", "paper-experiment", "--seed", "2", "--drop-prob", "0.2"]
    assert main([*argv, "--out", str(out)]) == 0
    back = Truth.load(out / "truth.json")
    # the command's session, simulated again in memory from the same preset and seed
    want = build_session("paper-experiment", 2, drop_prob=0.2).truth
    assert np.isnan(want.points).any()  # unseen LEDs: null in the file, NaN read back
    _same(back, want)
    doc = json.loads((out / "truth.json").read_text())
    doc["frames"][0]["target2camera_R"] = [[1, 0], [0, 1]]
    bad = tmp_path / "truth.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"truth\.json: target2camera_R must be numeric"):
        Truth.load(bad)
