"""Are the uncertainties that ``lightpen.features`` reports honest? Reported std against scatter.

For each feature, ``--trials`` sets of points are sampled on a known shape at 1.5 m (the camera
frame of a light pen) with Gaussian noise, and fitted. Printed, per parameter: the RMS error over
the trials, the RMS of the reported std, and their ratio (1 = honest; the ratio's own standard
error is about 1/sqrt(2 trials)). Two noise cases:

* ``iso``: isotropic 0.05 mm per axis, no covariances given (uncertainty from the residuals);
* ``cov``: anisotropic (depth 4x worse, correlated with x), each point's covariance scaled by a
  random factor 0.5-4 and given to the fit (weighted fit, uncertainty from the covariances,
  inflated by chi2/dof when that exceeds 1); the ``gain`` column is the RMS error of the
  unweighted fit of the same points over that of the weighted one.

Run: ``.venv/bin/python benchmarks/features_uncertainty.py [--trials 1000] [--seed 0]``.
"""

from __future__ import annotations

import argparse

import numpy as np

from lightpen import features as F

CENTRE = np.array([40.0, -25.0, 1500.0])
SIGMA = 0.05
ANISO = np.array(
    [[0.03**2, 0, 0.5 * 0.03 * 0.12], [0, 0.03**2, 0], [0.5 * 0.03 * 0.12, 0, 0.12**2]]
)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


LINE_DIR = _unit([1.0, 0.4, 0.2])
NORMAL = _unit([0.2, -0.3, -1.0])
E1, E2 = F._basis(NORMAL)


def _angle(a, b):
    return float(np.degrees(np.arccos(min(1.0, abs(float(a @ b))))))


def shapes(rng):
    s = np.linspace(-100, 100, 20)
    uv = rng.uniform(-100, 100, (30, 2))
    a = np.linspace(0, np.radians(240), 10)
    k = np.arange(25) + 0.5
    z, phi = k / 25, np.pi * (1 + 5**0.5) * k
    hemi = np.column_stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), -z])
    return {
        "line": (
            F.fit_line,
            CENTRE + s[:, None] * LINE_DIR,
            {"direction deg": lambda f: _angle(f.direction, LINE_DIR)},
            {"direction deg": lambda f: f.direction_std_deg},
        ),
        "plane": (
            F.fit_plane,
            CENTRE + uv[:, :1] * E1 + uv[:, 1:] * E2,
            {
                "normal deg": lambda f: _angle(f.normal, NORMAL),
                "offset mm": lambda f: (f.point - CENTRE) @ NORMAL,
            },
            {"normal deg": lambda f: f.normal_std_deg, "offset mm": lambda f: f.offset_std},
        ),
        "circle": (
            F.fit_circle,
            CENTRE + 50 * (np.cos(a)[:, None] * E1 + np.sin(a)[:, None] * E2),
            {
                "radius mm": lambda f: f.radius - 50,
                "centre x mm": lambda f: f.centre[0] - CENTRE[0],
                "normal deg": lambda f: _angle(f.normal, NORMAL),
            },
            {
                "radius mm": lambda f: f.radius_std,
                "centre x mm": lambda f: f.centre_std[0],
                "normal deg": lambda f: f.normal_std_deg,
            },
        ),
        "sphere": (
            F.fit_sphere,
            CENTRE + 25 * hemi,
            {
                "radius mm": lambda f: f.radius - 25,
                "centre z mm": lambda f: f.centre[2] - CENTRE[2],
            },
            {"radius mm": lambda f: f.radius_std, "centre z mm": lambda f: f.centre_std[2]},
        ),
    }


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    print(f"{args.trials} trials per case; ratio = RMS error / RMS reported std")
    print(f"{'feature':8} {'parameter':14} {'case':5} {'rms error':>11} {'rms std':>11} "
          f"{'ratio':>6} {'gain':>6}")  # fmt: skip
    for name, (fit, exact, errors, stds) in shapes(rng).items():
        n = len(exact)
        for case in ("iso", "cov"):
            if case == "iso":
                covs = np.broadcast_to(SIGMA**2 * np.eye(3), (n, 3, 3))
                given = None
            else:
                covs = ANISO * rng.uniform(0.5, 4.0, n)[:, None, None] ** 2
                given = covs
            L = np.linalg.cholesky(covs)
            fits, plain = [], []
            for _ in range(args.trials):
                pts = exact + np.einsum("nij,nj->ni", L, rng.standard_normal((n, 3)))
                fits.append(fit(pts, given))
                if case == "cov":
                    plain.append(fit(pts))
            for key in errors:
                err = _rms([errors[key](f) for f in fits])
                std = _rms([stds[key](f) for f in fits])
                gain = f"{_rms([errors[key](f) for f in plain]) / err:6.2f}" if plain else "     -"
                print(f"{name:8} {key:14} {case:5} {err:11.5f} {std:11.5f} {err / std:6.3f} {gain}")


if __name__ == "__main__":
    main()
