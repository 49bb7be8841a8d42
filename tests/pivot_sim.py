"""Simulated tracker pivot recordings with a known tip and pivot (shared by the pivot tests)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

TRUE_TIP = np.array([-17.8, 1.1, -156.9])  # marker frame, mm (a pointer like LSQRRecipes')
TRUE_PIVOT = np.array([146.9, -63.0, -1042.1])  # tracker frame, mm
BASE = Rotation.from_euler("xyz", [170.0, 10.0, 40.0], degrees=True)  # marker2tracker at rest


def pivot_rotations(rng, n, amplitude_deg=25.0, axes="xy", smooth=False):
    """Rotations (N, 3, 3) about the pivot: tilts about the marker's x and/or y axes.

    Random (uniform within +/- amplitude) or, with ``smooth``, a slow Lissajous sweep as a hand
    makes it (consecutive poses differ by about a degree), always with a free spin about z.
    """
    if smooth:
        s = np.linspace(0.0, 2.0 * np.pi, n)
        angles = np.stack(
            [np.sin(2 * s), np.sin(3 * s + 0.5), 0.5 * np.sin(s)], axis=1
        ) * np.radians(amplitude_deg)
    else:
        angles = rng.uniform(-1, 1, size=(n, 3)) * np.radians(amplitude_deg)
    for i, name in enumerate("xyz"):
        if name not in axes and name != "z":
            angles[:, i] = 0.0
    local = Rotation.from_euler("xyz", angles)
    return (BASE * local).as_matrix()


def pivot_poses(rng, n, noise_mm=0.25, outlier_fraction=0.0, rho=0.0, kind="slip", **kwargs):
    """Poses (R, t) with X_tracker = R X_marker + t and R tip + t = pivot + noise.

    noise_mm : per-axis Gaussian std of the tip in the tracker frame.
    rho : AR(1) coefficient of that noise along the recording (stationary std stays noise_mm).
    outlier_fraction : share of outlier poses, of ``kind`` "slip" (the tip slipped 5-40 mm in a
        random direction) or "free" (the pointer lifted and moved anywhere: random rotation,
        translation anywhere within 200 mm). Their sorted indices are returned as well.
    """
    R = pivot_rotations(rng, n, **kwargs)
    white = rng.normal(0.0, noise_mm, size=(n, 3))
    noise = np.empty_like(white)
    noise[0] = white[0]
    for k in range(1, n):
        noise[k] = rho * noise[k - 1] + np.sqrt(1.0 - rho**2) * white[k]
    t = TRUE_PIVOT - np.einsum("kij,j->ki", R, TRUE_TIP) + noise
    n_out = int(round(outlier_fraction * n))
    bad = np.sort(rng.choice(n, size=n_out, replace=False))
    if kind == "slip":
        direction = rng.normal(size=(n_out, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        t[bad] += direction * rng.uniform(5.0, 40.0, size=(n_out, 1))
    else:
        R[bad] = Rotation.random(n_out, random_state=rng).as_matrix()
        t[bad] = t[bad].mean(axis=0) + rng.uniform(-200.0, 200.0, size=(n_out, 3))
    return R, t, bad


def write_pose_file(path, R: np.ndarray, t: np.ndarray) -> str:
    """A tracker pose file (rows x y z qx qy qz qw) of the poses (R (K, 3, 3), t (K, 3) mm)
    at ``path``; its path as a string."""
    q = Rotation.from_matrix(R).as_quat()
    rows = "\n".join(" ".join(f"{x:.10g}" for x in row) for row in np.hstack([t, q]))
    path.write_text(rows + "\n", encoding="utf-8")
    return str(path)
