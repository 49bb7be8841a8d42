"""Why a sliding contact moved the light pen's fixture tip: the frames a session leaves out.

Each seed simulates one light-pen phantom session set twice, with the same noise, with a fixed
contact and with a 1 mm/rad slide about the contact's mean over the whole motion
(:func:`lightpen.simulate.fixture.simulate_light_pen_fixture`, a lean drawn from 10-25 deg as
``fixture_honesty.py`` draws it), and calibrates both. Printed per seed: the frames left out (the
LEDs out of the image at one end of the tilt), the fixture tip's shift along the stylus from the
fixed to the sliding contact in std of the fixed one's, and the shift the frames left out predict:
``s (mean_used u - mean_all u)`` per session (``u`` the stylus's axis, from the true poses)
through the fit's gain (``FixtureFit.mean_gain``); and the part of the sliding result's std that
holds it (the budget's ``slide over the poses left out``).

Run: ``.venv/bin/python benchmarks/fixture_left_out.py [--seeds 6]`` (one core, about 10 s a seed).
"""

from __future__ import annotations

import argparse

import numpy as np

from lightpen.calibrate.fixture import calibrate_light_pen_on_fixture
from lightpen.simulate.fixture import fixture_preset, simulate_light_pen_fixture
from lightpen.tracked.fixture import UNBALANCED


def one_seed(seed: int) -> str:
    fixture = fixture_preset("phantom")
    lean = float(np.random.default_rng(seed).uniform(10.0, 25.0))
    fits = []
    for slide in (0.0, 1.0):
        camera, target, frames, truth = simulate_light_pen_fixture(
            fixture, seed, slide_mm_per_rad=slide, lean_deg=lean
        )
        fits.append(calibrate_light_pen_on_fixture(camera, target, fixture, frames))
    (fixed, _), (slid, mls) = fits
    shift = []
    for name in fixture.names:
        R = truth.poses[name][0]
        u = np.einsum("kij,j->ki", R, truth.axis)
        used = set(mls[name].frames_used)
        keep = np.array([f"{name}-{k:02d}" in used for k in range(len(R))])
        shift.append(u[keep].mean(axis=0) - u.mean(axis=0))
    axis = fixed.axis
    std = float(np.sqrt(axis @ fixed.fixture.tip_cov @ axis))
    predicted = float((slid.fixture.mean_gain @ np.concatenate(shift)) @ axis) / std
    observed = float((slid.fixture.tip - fixed.fixture.tip) @ axis) / std
    part = slid.fixture.budget.get(UNBALANCED)
    part_std = float(np.sqrt(axis @ part @ axis)) / std if part is not None else 0.0
    left = sum(len(frames[n]) - len(m.frames_used) for n, m in mls.items())
    return f"{seed:>4} {lean:6.1f} {left:>5}  {observed:+9.3f} {predicted:+10.3f}  {part_std:9.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    args = ap.parse_args()
    print("seed   lean  left  shift/std  predicted  part/std")
    for seed in range(args.seeds):
        print(one_seed(seed))


if __name__ == "__main__":
    main()
