"""LED identification from the target's geometry: every identity checked against the truth."""

from __future__ import annotations

import dataclasses
import importlib
import itertools

import cv2
import numpy as np
import pytest

from lightpen.camera import Camera
from lightpen.detect import DetectOptions, identify
from lightpen.detect.hypotheses import greedy_assign, target_layout
from lightpen.detect.posefit import ippe_poses, refine_pose
from lightpen.simulate import PoseSpec, preset, simulate_session
from lightpen.simulate.detections import detected_spots
from lightpen.simulate.imperfect import imperfect_spec
from lightpen.target import Target, builtin_target

# Centring noise of these synthetic spots, px (what the detector gives on bright LEDs).
NOISE_PX = 0.02
# An identity is right if the reported point is the LED's own spot: distractors are kept
# 30 px (a spot diameter) from every LED, noise is 0.02 px, so 0.2 px separates the two.
SAME_SPOT_PX = 0.2


def _scene(rng, **changes):
    spec = preset("paper-experiment", rng)
    return simulate_session(dataclasses.replace(spec, **changes), rng)


def _spots(rng, pts, occlude=0.0, n_distractors=0, camera=None):
    """Detected spots: seen LEDs with noise, minus occluded ones, plus distractors of which
    half lie near the bar (the hard case), in random order."""
    size = None if camera is None else (camera.width, camera.height)
    return detected_spots(pts, rng, NOISE_PX, occlude, n_distractors, size)


def _wrong(result, pts) -> int:
    err = np.hypot(*(result.points - pts).T)
    return int(np.sum((result.index >= 0) & ~(err < SAME_SPOT_PX)))


def test_clean_frames_all_identified():
    rng = np.random.default_rng(1)
    for _ in range(3):
        s = _scene(rng)
        cam, tgt = s.spec.camera, s.spec.target
        for pts in s.truth.points:
            P, seen = _spots(rng, pts)
            r = identify(P, tgt, cam)
            if seen[2] and seen[6] and seen.sum() >= 5:  # both LEDs off the bar visible
                assert r.ok, r.reason
                assert r.n_found == seen.sum() and _wrong(r, pts) == 0
                assert r.max_px < 0.1  # residuals at the noise level, 0.02 px
            assert r.pose is None or r.ok


def test_any_in_plane_orientation_and_steep_tilts():
    # gamma all around the circle (the bar upside down, sideways) and tilts up to 50 deg.
    rng = np.random.default_rng(2)
    poses = tuple(PoseSpec(None, float(g), float(b)) for g, b in zip(
        np.linspace(0, 345, 24), np.tile([0.0, 25.0, -40.0, 50.0], 6)))  # fmt: skip
    spec = dataclasses.replace(
        preset("paper-experiment", rng), poses=poses, clip_to_image=False, angle_noise_deg=0.0
    )
    cam = spec.camera
    big = Camera(cam.camera_matrix, cam.dist_coeffs, 8000, 8000)  # room for every orientation
    s = simulate_session(dataclasses.replace(spec, camera=big), rng)
    for pts in s.truth.points:
        P, _ = _spots(rng, pts)
        r = identify(P, s.spec.target, big)
        assert r.ok, r.reason
        assert r.n_found == 8 and _wrong(r, pts) == 0


def test_distractors_and_occlusions_never_give_a_wrong_identity():
    rng = np.random.default_rng(3)
    accepted = total = 0
    for _ in range(4):
        s = _scene(rng)
        cam, tgt = s.spec.camera, s.spec.target
        for pts in s.truth.points:
            P, seen = _spots(rng, pts, occlude=0.15, n_distractors=8, camera=cam)
            r = identify(P, tgt, cam)
            total += 1
            if r.ok:
                accepted += 1
                assert _wrong(r, pts) == 0
                assert r.n_found == int(np.count_nonzero(seen))  # every visible LED found
            else:
                assert r.reason
    # With 15 % occlusion both LEDs off the bar are seen in ~72 % of frames.
    assert accepted > 0.5 * total


def _angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def test_bar_with_one_led_off_it_is_identified_with_every_pose_flip_that_fits():
    # The bar's cross-ratios place its LEDs, the off-line LED's foot on the bar tells LED 3
    # from LED 7 (feet 150 mm apart) and so which end is which; the pose keeps its flip open.
    rng = np.random.default_rng(4)
    accepted = total = 0
    for _ in range(2):
        s = _scene(rng)
        for k, pts in enumerate(s.truth.points):
            if np.isnan(pts).any():
                continue
            for hide in (2, 6):
                p = pts.copy()
                p[hide] = np.nan
                P, seen = _spots(rng, p, n_distractors=4, camera=s.spec.camera)
                r = identify(P, s.spec.target, s.spec.camera)
                total += 1
                if not r.ok:
                    assert "ambiguous" in r.reason  # a distractor where the other LED could be
                    continue
                accepted += 1
                assert r.n_found == 7 and _wrong(r, pts) == 0
                assert r.index[hide] == -1 and r.pose is r.poses[0] and len(r.poses) <= 2
                assert r.note and "off the bar" in r.note
                # One of the poses is the true one: the bar's direction to a small fraction of a
                # degree (0.02 px noise over a 250 mm bar), the turn about the bar to a few
                # degrees (the off-line LED is 5 mm from it: 27 px; 0.02 px there is 0.05 deg
                # face-on, but tens of times more at the pivot session's tilts).
                R = s.truth.rotations[k]
                near = min(r.poses, key=lambda q: _angle_deg(q.R, R))
                assert _angle_deg(near.R, R) < 10.0
                assert np.degrees(np.arccos(min(1.0, near.R[:, 0] @ R[:, 0]))) < 0.2
                assert r.max_px < 0.1
    assert accepted >= 0.9 * total


def test_bar_with_one_led_off_it_and_too_few_bar_leds_is_rejected_with_the_reason():
    rng = np.random.default_rng(4)
    s = _scene(rng)
    pts = s.truth.points[3].copy()
    pts[[6, 1, 4]] = np.nan  # LED 7 and two bar LEDs hidden: 4 bar LEDs and LED 3
    P, _ = _spots(rng, pts)
    r = identify(P, s.spec.target, s.spec.camera)
    assert not r.ok and "off it" in r.reason
    assert np.all(r.index == -1) and np.all(np.isnan(r.points))


def test_without_a_camera_the_paper_bar_is_not_verifiable():
    # A homography has two more degrees of freedom than a pose: the bar's two off-line LEDs are
    # not over-determined, so identities are not reported (with the reason).
    rng = np.random.default_rng(5)
    s = _scene(rng)
    P, _ = _spots(rng, s.truth.points[2])
    r = identify(P, s.spec.target, None)
    assert not r.ok and "camera" in r.reason


def test_general_planar_target_without_camera():
    # Six LEDs in general position: every LED is over-determined by a homography of the others.
    leds = np.array([[0, 0, 0], [120, 10, 0], [60, 90, 0], [-30, 70, 0], [150, 80, 0],
                     [40, 40, 0]], float)  # fmt: skip
    tgt = Target("hexa", leds)
    assert target_layout(tgt).line.size < 4
    rng = np.random.default_rng(6)
    spec = dataclasses.replace(
        preset("paper-experiment", rng),
        target=tgt,
        true_tip=np.zeros(3),
        pivot=np.array([0.0, 0.0, 1500.0]),
        clip_to_image=False,
    )
    s = simulate_session(spec, rng)
    for pts in s.truth.points[::3]:
        P, seen = _spots(rng, pts, occlude=0.1, n_distractors=2, camera=spec.camera)
        r = identify(P, tgt, None)
        if seen.sum() == 6:
            assert r.ok, r.reason
        if r.ok:
            assert _wrong(r, pts) == 0
    # Five LEDs: a homography through them checks 2 coordinates beyond its 8, too few against
    # the many assignments tried (benchmarks/identify_stress.py found wrong identities so);
    # a pose checks 4, enough.
    for pts in s.truth.points[1::4]:
        hidden = pts.copy()
        hidden[2] = np.nan
        P, _ = _spots(rng, hidden, n_distractors=2, camera=spec.camera)
        r = identify(P, tgt, None)
        assert not r.ok and "too few to check" in r.reason and "give the camera" in r.reason
        r = identify(P, tgt, spec.camera)
        assert r.ok and r.n_found == 5 and _wrong(r, pts) == 0


def test_mirror_symmetric_views_are_ambiguous_without_the_facing_rule():
    # Without a camera, the paper's bar has a skew mirror symmetry (x, y) -> (x - 30 y, -y) that
    # swaps LEDs 3 and 7; only the side the LEDs face tells them apart.
    rng = np.random.default_rng(7)
    s = _scene(rng)
    leds = s.spec.target.leds.copy()
    mirrored = leds.copy()
    mirrored[:, 0] -= 30 * leds[:, 1]
    mirrored[:, 1] *= -1
    assert np.allclose(np.sort(mirrored[:, 0]), np.sort(leds[:, 0]))
    P, _ = _spots(rng, s.truth.points[1])
    r = identify(P, s.spec.target, None, DetectOptions(facing="any"))
    assert not r.ok  # ambiguous or not verifiable: never a guess


def test_seed_from_previous_frame():
    rng = np.random.default_rng(8)
    s = _scene(rng)
    cam, tgt = s.spec.camera, s.spec.target
    pts = s.truth.points[5]
    prev = pts + rng.normal(0, 8, pts.shape)  # the LEDs moved by about 10 px since
    P, _ = _spots(rng, pts, n_distractors=4, camera=cam)
    r = identify(P, tgt, cam, seed=prev)
    assert r.ok and r.seeded and _wrong(r, pts) == 0
    # A seed that points at the wrong spots (each LED at its neighbour's place) is not trusted.
    r = identify(P, tgt, cam, seed=np.roll(prev, 1, axis=0))
    assert r.ok and not r.seeded and _wrong(r, pts) == 0
    # Without the search afresh (tracking), the good seed is taken, the wrong one rejected.
    r = identify(P, tgt, cam, seed=prev, search=False)
    assert r.ok and r.seeded and _wrong(r, pts) == 0
    r = identify(P, tgt, cam, seed=np.roll(prev, 1, axis=0), search=False)
    assert not r.ok and "do not fit" in r.reason and r.n_found == 0


def test_lens_distortion_with_camera():
    rng = np.random.default_rng(9)
    spec = preset("paper-experiment", rng)
    cam = spec.camera
    dist = Camera(
        cam.camera_matrix, np.array([-0.3, 0.2, 0.001, -0.001, 0.0]), cam.width, cam.height
    )
    s = simulate_session(dataclasses.replace(spec, camera=dist), rng)
    n_ok = 0
    for pts in s.truth.points:
        P, seen = _spots(rng, pts)
        r = identify(P, spec.target, dist)
        n_ok += r.ok
        if r.ok:
            assert _wrong(r, pts) == 0 and r.max_px < 0.1
    assert n_ok >= 15


@pytest.mark.parametrize("n", [0, 3])
def test_too_few_spots(n):
    r = identify(np.zeros((n, 2)), builtin_target(), None)
    assert not r.ok and ("no LED-like" in r.reason or "at least 4" in r.reason)


def test_non_planar_target_needs_camera():
    tgt = Target("t", np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [0, 0, 50.0]]))
    r = identify(np.random.default_rng(0).random((4, 2)) * 100, tgt, None)
    assert not r.ok and "non-planar" in r.reason


def test_pose_refinement_reaches_opencvs_minimum():
    # refine_pose and OpenCV's Levenberg-Marquardt (run to convergence) minimize the same sum
    # of squares: from IPPE's start, and from a pose 2 deg and 20 mm off (a previous frame's),
    # they must agree to 1e-3 px RMS (refine_pose stops when a step changes the RMS by less
    # than 5e-5 of itself: 1e-5 px here) on points with 0.02 and 0.3 px of noise.
    rng = np.random.default_rng(10)
    s = _scene(rng)
    cam, X = s.spec.camera, s.spec.target.leds
    K = np.diag([1e4, 1e4, 1.0])
    obj = X.reshape(-1, 1, 3)
    f = cam.pixel_scale()
    for noise in (0.02, 0.3):
        for pts in s.truth.points[::4]:
            xn = cam.normalize(pts + noise * rng.standard_normal(pts.shape))
            img = (xn * 1e4).reshape(-1, 1, 2)
            _, rvs, tvs, _ = cv2.solvePnPGeneric(obj, img, K, None, flags=cv2.SOLVEPNP_IPPE)
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
            rv, tv = cv2.solvePnPRefineLM(obj, img, K, None, rvs[0].copy(), tvs[0].copy(), crit)
            P = X @ cv2.Rodrigues(rv)[0].T + tv.ravel()
            best = np.sqrt(np.mean(np.sum((P[:, :2] / P[:, 2:] - xn) ** 2, axis=1))) * f
            R0 = cv2.Rodrigues(rvs[0])[0]
            off = cv2.Rodrigues(np.deg2rad([2.0, -1.0, 1.0]))[0] @ cv2.Rodrigues(rv)[0]
            for R, t in ((R0, tvs[0].ravel()), (off, tv.ravel() + [20.0, -10.0, 15.0])):
                R1, t1, cost = refine_pose(X, xn, R, t)
                assert abs(np.sqrt(cost / len(X)) * f - best) < 1e-3
                assert np.allclose(t1, tv.ravel(), atol=0.05)  # mm, at 1900 mm
    # A start with points behind the camera is refused.
    assert refine_pose(X, xn, np.eye(3), np.array([0.0, 0.0, -100.0])) is None


def test_compiled_ippe_gives_opencvs_two_poses():
    # ippe_poses replaced OpenCV's IPPE (solvePnPGeneric): on the paper's bar (a line of 6
    # LEDs, two 5 mm off it) and on 6 random plane points, at 800-2500 mm in random
    # orientations: without noise both poses are OpenCV's to 1e-9 and the first is the true
    # one (1e-9 in R, 1e-6 mm in t: exact in closed form, to rounding); with 0.05 px of noise
    # (at 6000 px focal length) the same order and the same poses to 1e-3 (the homographies
    # are fitted differently, a difference the refinement removes).
    rng = np.random.default_rng(17)
    bar = builtin_target().leds
    K = np.diag([1e4, 1e4, 1.0])
    n_checked = 0
    for trial in range(120):
        R = cv2.Rodrigues(rng.normal(0.0, 0.6, 3))[0]
        t = np.array([*rng.normal(0.0, 100.0, 2), rng.uniform(800.0, 2500.0)])
        X = bar if trial % 2 else np.column_stack([rng.uniform(-100, 100, (6, 2)), np.zeros(6)])
        P = X @ R.T + t
        if P[:, 2].min() <= 0:
            continue
        xn = P[:, :2] / P[:, 2:]
        Rs, ts, ok = ippe_poses(X, xn)
        assert ok and np.abs(Rs[0] - R).max() < 1e-9 and np.abs(ts[0] - t).max() < 1e-6
        for pts, tol in ((xn, 1e-9), (xn + rng.normal(0.0, 0.05 / 6000, xn.shape), 1e-3)):
            Rs, ts, ok = ippe_poses(X, pts)
            img = (pts * 1e4).reshape(-1, 1, 2)
            _, rvs, tvs, _ = cv2.solvePnPGeneric(X.reshape(-1, 1, 3), img, K, None,
                                                 flags=cv2.SOLVEPNP_IPPE)  # fmt: skip
            for k in range(2):
                assert np.abs(Rs[k] - cv2.Rodrigues(rvs[k])[0]).max() < tol
                assert np.abs(ts[k] - tvs[k].ravel()).max() < tol * 1e3  # mm
        n_checked += 1
    assert n_checked > 100
    # Points on one line, or all but one on a line (the bar's line and one LED off it),
    # determine no homography: refused, as OpenCV gives no pose for them.
    line = np.column_stack([np.linspace(0, 100, 5), np.zeros(5), np.zeros(5)])
    assert not ippe_poses(line, line[:, :2] / 1000 + 0.01)[2]
    assert not ippe_poses(bar[[0, 2, 6]], bar[[0, 2, 6], :2] / 1000 + 0.01)[2]  # 3: a line and one
    for X in (bar[[0, 1, 3, 4, 5, 6]], bar[[0, 3, 5, 2]]):
        P = X @ R.T + t + [0.0, 0.0, 3000.0]
        xn = P[:, :2] / P[:, 2:] + rng.normal(0.0, 1e-5, (len(X), 2))
        img = (xn * 1e4).reshape(-1, 1, 2)
        try:
            n_cv = len(cv2.solvePnPGeneric(X.reshape(-1, 1, 3), img, K, None,
                                           flags=cv2.SOLVEPNP_IPPE)[1])  # fmt: skip
        except cv2.error:
            n_cv = 0
        assert n_cv == 0 and not ippe_poses(X, xn)[2]
    X = bar[[0, 1, 3, 2, 6]]  # two off the line: a homography, the true pose
    P = X @ R.T + t + [0.0, 0.0, 3000.0]
    Rs, ts, ok = ippe_poses(X, P[:, :2] / P[:, 2:])
    assert ok and np.abs(Rs[0] - R).max() < 1e-9


def test_seeding_with_the_last_pose_gives_the_cold_answer():
    rng = np.random.default_rng(13)
    s = _scene(rng)
    cam, tgt = s.spec.camera, s.spec.target
    for k in range(1, 6):
        pts = s.truth.points[k]
        P, _ = _spots(rng, pts, n_distractors=3, camera=cam)
        cold = identify(P, tgt, cam)
        prev = identify(_spots(rng, s.truth.points[k - 1])[0], tgt, cam)
        seeded = identify(P, tgt, cam, seed=pts, seed_pose=prev.pose)
        assert cold.ok and seeded.ok and seeded.seeded and _wrong(seeded, pts) == 0
        assert np.array_equal(seeded.index, cold.index)
        # The same minimum from either start: residuals agree to 1e-4 px.
        assert seeded.rms_px == pytest.approx(cold.rms_px, abs=1e-4)


def test_whole_line_shortcut_gives_the_full_search_answer(monkeypatch):
    # Identification first proposes only the two whole assignments of a line holding exactly
    # the bar's 6 LEDs, and searches in full unless that verifies every LED. Over frames with
    # occlusions (an LED off the bar hidden: the shortcut applies, then falls back), distractors
    # near the bar and, without a camera, facing "any" (the bar's skew mirror symmetry makes a
    # rival of every assignment: ambiguous), both give the same answer: the same spot for every
    # LED, or the same reason.
    # (the package exports a function of the same name)
    ident_module = importlib.import_module("lightpen.detect.identify")
    full = ident_module.bar_hypotheses
    rng = np.random.default_rng(21)
    cases = []
    for occlude, n_distractors, facing, with_camera in (
        (0.0, 0, "+z", True), (0.2, 0, "+z", True), (0.1, 6, "+z", True), (0.0, 2, "any", False)
    ):  # fmt: skip
        s = _scene(rng)
        opt = DetectOptions(facing=facing)
        cam = s.spec.camera if with_camera else None
        for pts in s.truth.points:
            P, _ = _spots(rng, pts, occlude=occlude, n_distractors=n_distractors,
                          camera=s.spec.camera)  # fmt: skip
            cases.append((P, s.spec.target, cam, opt))
    quick = [identify(P, tgt, cam, opt) for P, tgt, cam, opt in cases]
    monkeypatch.setattr(
        ident_module, "bar_hypotheses", lambda *a, whole_lines=False, **k: full(*a, **k)
    )
    slow = [identify(P, tgt, cam, opt) for P, tgt, cam, opt in cases]
    assert sum(r.ok for r in quick) > len(cases) // 2
    assert any(r.reason and r.reason.startswith("ambiguous") for r in quick)
    for a, b in zip(quick, slow):
        assert np.array_equal(a.index, b.index) and a.reason == b.reason


def test_too_many_spots_for_a_target_without_a_line_says_so():
    # Targets without a line of 4 LEDs are searched over every ordered spot quadruple: beyond
    # 12 spots the frame is rejected with that reason, not as "nothing fits".
    leds = np.array([[0, 0, 0], [120, 10, 0], [60, 90, 0], [-30, 70, 0], [150, 80, 0],
                     [40, 40, 0]], float)  # fmt: skip
    rng = np.random.default_rng(22)
    P = np.vstack([leds[:, :2] * 3 + 500, rng.uniform(0, 2000, (7, 2))])
    r = identify(P, Target("hexa", leds), None)
    assert not r.ok and r.reason.startswith("13 LED-like spots: too many")


def _bar_homography(Q, row, p, q, layout, xy, pair):
    """The bar hypothesis' homography (target x, y to image) in plain NumPy: the total
    least-squares line through the row's bar spots, the 1D projective map of the bar onto it
    by linear least squares, then the middle column from the off-line spots p, q."""
    found = np.flatnonzero(row >= 0)
    pts = Q[row[found]]
    C = pts.mean(axis=0)
    u = np.linalg.svd(pts - C)[2][0]
    t, s = (pts - C) @ u, layout.s[found]
    a, b, c = np.linalg.lstsq(np.c_[s, np.ones_like(s), -s * t], t, rcond=None)[0]
    h_s, h_1 = np.r_[c * C + a * u, c], np.r_[C + b * u, 1.0]
    e = (xy[layout.line[-1]] - xy[layout.line[0]]) / np.linalg.norm(
        xy[layout.line[-1]] - xy[layout.line[0]]
    )
    rot = np.array([e, [-e[1], e[0]]])
    rows, rhs = [], []
    for o, spot in zip(pair, (p, q)):
        so, wo = rot @ (xy[o] - xy[layout.line[0]])
        g = h_s * so + h_1
        uu, vv = Q[spot]
        rows += [[0, -wo, wo * vv], [wo, 0, -wo * uu]]
        rhs += [g[1] - vv * g[2], uu * g[2] - g[0]]
    h_w = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    to_bar = np.eye(3)
    to_bar[:2, :2], to_bar[:2, 2] = rot, -rot @ xy[layout.line[0]]
    return np.column_stack([h_s, h_w, h_1]) @ to_bar


def test_bar_homographies_score_as_their_plain_least_squares_fit():
    # The compiled scoring of the homographies of the bar's spots and two off-line spots,
    # against the same model in NumPy (lstsq, SVD) and the plain count, for every ordered pair
    # of free spots on the sides of the bar's image line its off-line LEDs must be on (the
    # others are left out). Normalized coordinates: tol = 1 px / f.
    HY = importlib.import_module("lightpen.detect.hypotheses")
    rng = np.random.default_rng(33)
    s = _scene(rng)
    cam, tgt = s.spec.camera, s.spec.target
    layout = target_layout(tgt)
    xy = tgt.leds[:, :2]
    tol = 1.0 / cam.pixel_scale()
    n_checked = 0
    for pts in s.truth.points[::3]:
        P, _ = _spots(rng, pts, occlude=0.15, n_distractors=4, camera=cam)
        Q = cam.normalize(P)
        lines = [HY.line_maps(Q, m, layout.s, tol, 12) for m in HY.line_sets(Q, tol, 4)]
        if not lines:
            continue
        counts = np.concatenate([c for c, _ in lines])
        on_line = np.vstack([a for _, a in lines])[counts >= counts.max() - 1]
        tab = HY._bar_table(xy, layout, "+z")
        pairs = list(itertools.combinations(layout.off.tolist(), 2))
        assert len(pairs) == 1  # the paper's bar: (e1, e2, p, q) names a hypothesis of a row
        for r, row in enumerate(on_line):
            spots4, got, _ = HY._offline_scores(
                on_line[r : r + 1], Q, tab.general, tab.side1, tab.side2, tab.bar_s,
                tab.off_sw, tab.to_bar, tab.homogeneous, tol, 0.0, 0.0, 1,
            )  # fmt: skip
            got = {tuple(q): int(c) for q, c in zip(spots4.tolist(), got)}
            found = np.flatnonzero(row >= 0)
            e1, e2 = row[found[0]], row[found[-1]]
            free = sorted(set(range(len(Q))) - set(row[row >= 0].tolist()))
            d12 = Q[e2] - Q[e1]
            side = d12[0] * (Q[:, 1] - Q[e1, 1]) - d12[1] * (Q[:, 0] - Q[e1, 0])
            for k, pair in enumerate(pairs):
                for p, q in itertools.permutations(free, 2):
                    sides = (tab.side1[k, found[0], found[-1]], tab.side2[k, found[0], found[-1]])
                    if not (side[p] * sides[0] > 0 and side[q] * sides[1] > 0):
                        assert (e1, e2, p, q) not in got
                        continue
                    H = _bar_homography(Q, row, p, q, layout, xy, pair)
                    w = np.column_stack([xy, np.ones(len(xy))]) @ H.T
                    valid = (w[:, 2] > 0).all() or (w[:, 2] < 0).all()
                    # +z faces the camera: the map's Jacobian determinant is negative.
                    valid &= np.sign(w[0, 2]) * np.linalg.det(H) < 0
                    d = np.hypot(*(w[:, None, :2] / w[:, None, 2:] - Q[None]).transpose(2, 0, 1))
                    want = int((d.min(axis=1) <= tol).sum()) if valid else 0
                    key = (e1, e2, p, q)
                    # A prediction within 1e-6 px of tol may flip.
                    if key in got:
                        assert abs(got[key] - want) <= int(
                            (np.abs(d.min(axis=1) - tol) < 1e-6 * tol).sum()
                        ), (key, got[key], want)
                    else:
                        assert want == 0, key
                    n_checked += 1
    assert n_checked > 100


def test_line_sets_are_the_total_least_squares_lines_through_every_pair():
    # Points with a few lines of 4-7 among scattered ones: every set of >= 4 points that the
    # refitted line through some pair's inliers holds, each once.
    HY = importlib.import_module("lightpen.detect.hypotheses")
    rng = np.random.default_rng(8)
    tol = 0.01
    for _ in range(20):
        pts = [rng.uniform(-1, 1, (rng.integers(0, 8), 2))]
        for _ in range(rng.integers(1, 3)):
            a, b = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
            t = rng.uniform(0, 1, rng.integers(4, 8))[:, None]
            pts.append(a + t * (b - a) + rng.normal(0, tol / 4, (len(t), 2)))
        Q = rng.permutation(np.vstack(pts))
        want = set()
        for i, j in itertools.combinations(range(len(Q)), 2):
            d = (Q[j] - Q[i]) / np.linalg.norm(Q[j] - Q[i])
            inl = np.abs((Q - Q[i]) @ np.array([-d[1], d[0]])) <= tol
            if inl.sum() < 4:
                continue
            c = Q[inl].mean(axis=0)
            normal = np.linalg.svd(Q[inl] - c)[2][1]  # total least squares
            members = np.flatnonzero(np.abs((Q - c) @ normal) <= tol)
            if len(members) >= 4:
                want.add(tuple(members.tolist()))
        got = [tuple(m.tolist()) for m in HY.line_sets(Q, tol, 4)]
        assert len(got) == len(set(got)) and set(got) == want


def test_frames_with_one_led_off_the_bar_reach_the_calibration_and_tighten_its_bound():
    # A third of the frames lose LED 3 or LED 7: identified, they join the ml calibration
    # (whose pivot constraint settles their pose flips), and its bound shrinks.
    from lightpen.calibrate import calibrate
    from lightpen.observations import Frame

    rng = np.random.default_rng(3)
    s = _scene(rng)
    cam, tgt = s.spec.camera, s.spec.target
    whole, every = [], []
    for k, pts in enumerate(s.truth.points):
        p = pts.copy()
        if k % 3 == 0:
            p[2 if k % 2 else 6] = np.nan
        P, _ = _spots(rng, p)
        r = identify(P, tgt, cam)
        assert r.ok, r.reason
        assert _wrong(r, pts) == 0
        frame = Frame(s.truth.names[k], r.points, 1 if k < 11 else 2)
        every.append(frame)
        if r.n_found == 8:
            whole.append(frame)
    assert len(whole) < len(every) == len(s.truth.points)
    a, b = calibrate("ml", cam, tgt, whole), calibrate("ml", cam, tgt, every)
    assert len(b.frames_used) == len(every) and not b.frames_rejected
    assert np.all(b.details["crlb_tip_std"] < 0.9 * a.details["crlb_tip_std"])
    # The tip within 4 of its bound's std on every axis (0.02 px noise, the truth known).
    assert np.all(np.abs(b.tip - s.truth.tip) < 4 * b.details["crlb_tip_std"])


def _general_scene(rng, leds):
    spec = dataclasses.replace(
        preset("paper-experiment", rng),
        target=Target("t", np.asarray(leds, float)),
        true_tip=np.zeros(3),
        pivot=np.array([0.0, 0.0, 1500.0]),
        clip_to_image=False,
    )
    return simulate_session(spec, rng)


def test_spots_on_the_extension_of_a_line_of_three_leds_do_not_hide_the_truth():
    # Five LEDs, three on a line: an extra spot past either end of the triple once made a
    # homography that folds two LEDs onto one spot outscore the truth ("4 LEDs fit").
    rng = np.random.default_rng(11)
    s = _general_scene(rng, [[0, 0, 0], [30, 0, 0], [100, 0, 0], [20, 60, 0], [90, 70, 0]])
    for pts in s.truth.points:
        for frac in (-0.8, -0.3, 1.3, 1.9, 0.55):
            P = np.vstack([pts + NOISE_PX * rng.standard_normal(pts.shape),
                           pts[0] + frac * (pts[2] - pts[0])])  # fmt: skip
            r = identify(P[rng.permutation(len(P))], s.spec.target, s.spec.camera)
            assert r.ok, r.reason
            assert r.n_found == 5 and _wrong(r, pts) == 0


def test_four_led_target_identified_with_the_camera_and_refused_without():
    rng = np.random.default_rng(12)
    s = _general_scene(rng, [[0, 0, 0], [120, 10, 0], [100, 90, 0], [-20, 60, 0]])
    cam, tgt = s.spec.camera, s.spec.target
    n_ok = 0
    for pts in s.truth.points:
        P, _ = _spots(rng, pts, n_distractors=2, camera=cam)
        r = identify(P, tgt, cam)
        n_ok += r.ok
        assert (r.ok and r.n_found == 4 and _wrong(r, pts) == 0) or "ambiguous" in r.reason
        r = identify(P, tgt, None)
        assert not r.ok and "4-LED target" in r.reason and "camera" in r.reason
    assert n_ok >= 0.9 * len(s.truth.points)


def test_symmetric_layouts_say_which_symmetry_and_what_breaks_it():
    rng = np.random.default_rng(13)
    s = _general_scene(rng, [[0, 0, 0], [120, 0, 0], [120, 80, 0], [0, 80, 0]])
    r = identify(s.truth.points[2], s.spec.target, s.spec.camera)
    assert not r.ok and "half turn about (60.0, 40.0) mm" in r.reason
    assert "1<->3, 2<->4" in r.reason and "would break it" in r.reason
    # The suggested LED does break it: with it, the rectangle is identified.
    x, y = (float(v) for v in r.reason.split("e.g. at (")[1].split(")")[0].split(","))
    leds = np.vstack([s.spec.target.leds, [x, y, 0.0]])
    s2 = _general_scene(rng, leds)
    r2 = identify(s2.truth.points[2], s2.spec.target, s2.spec.camera)
    assert r2.ok, r2.reason
    assert _wrong(r2, s2.truth.points[2]) == 0


def test_a_target_seen_from_the_side_its_leds_do_not_face_is_named():
    rng = np.random.default_rng(14)
    s = _scene(rng)
    mirrored = Target("back", s.spec.target.leds * [1.0, -1.0, 1.0])  # its LEDs on its -z side
    r = identify(s.truth.points[3], mirrored, s.spec.camera)
    assert not r.ok and "seen from its -z side" in r.reason and "flip its z axis" in r.reason
    ok = identify(s.truth.points[3], mirrored, s.spec.camera, DetectOptions(facing="-z"))
    assert ok.ok and _wrong(ok, s.truth.points[3]) == 0


def test_leds_clipped_by_the_image_border_are_named():
    # A frame whose right (or bottom) edge cuts LEDs 1-3 away: LEDs 4-8 are too few to be
    # accepted (four bar LEDs and LED 7), and the reason names the LEDs the image lost.
    rng = np.random.default_rng(4)
    s = _scene(rng)
    cam = s.spec.camera
    for pts in s.truth.points:
        for axis in (0, 1):
            gone, kept = pts[:3, axis], pts[3:, axis]
            if gone.min() > kept.max() + 20:
                break
        else:
            continue
        break
    else:
        raise AssertionError("no frame with LEDs 1-3 beyond the others")
    size = [cam.width, cam.height]
    size[axis] = int(0.5 * (gone.min() + kept.max()))
    P, _ = _spots(rng, pts[3:])
    r = identify(P, s.spec.target, cam, frame_size=tuple(size))
    assert not r.ok and "LEDs 1, 2, 3 of the fit" in r.reason and "clipped" in r.reason
    # Inside the camera's own frame they are not outside: not named.
    r = identify(P, s.spec.target, cam)
    assert not r.ok and "clipped" not in r.reason


def test_the_last_pose_picks_the_flip_of_a_bar_with_one_led_off_it():
    # Where both flips fit, the pose nearest the last frame's comes first (sequences).
    rng = np.random.default_rng(6)
    for _ in range(3):
        s = _scene(rng)
        for pts in s.truth.points:
            p = pts.copy()
            p[6] = np.nan
            P, _ = _spots(rng, p)
            r = identify(P, s.spec.target, s.spec.camera)
            if r.ok and r.flip:
                other = r.poses[1]
                again = identify(P, s.spec.target, s.spec.camera, seed_pose=other)
                assert again.ok and again.flip
                assert _angle_deg(again.pose.R, other.R) < 0.1
                assert _angle_deg(again.poses[1].R, r.poses[0].R) < 0.1
                return
    raise AssertionError("no frame with both flips fitting")


def test_compiled_greedy_assignment_equals_the_plain_rule():
    # Closest (LED, spot) pair first while both are free, ties in row-major order, NaN never
    # within: the compiled assignment against the rule written out in Python, on random
    # predictions with near and equal distances.
    rng = np.random.default_rng(21)
    for k in range(400):
        n, m = (int(v) for v in rng.integers(1, 10, 2))
        pred = rng.uniform(0, 10, (n, 2))
        Q = rng.uniform(0, 10, (m, 2))
        if k % 2:
            Q[: min(n, m)] = pred[: min(n, m)] + rng.normal(0, 1.0, (min(n, m), 2))
        if k % 5 == 0:
            pred[0] = np.nan
        if k % 7 == 0 and m > 1:
            Q[1] = Q[0]  # two spots at the same distance from every LED
        tol = float(rng.uniform(0.5, 4.0))
        d2 = ((pred[:, None, :] - Q[None, :, :]) ** 2).sum(axis=2)
        pairs = sorted(
            (d2[i, j], i * m + j, i, j) for i in range(n) for j in range(m) if d2[i, j] <= tol**2
        )
        want = np.full(n, -1)
        used = set()
        for _, _, i, j in pairs:
            if want[i] < 0 and j not in used:
                want[i] = j
                used.add(j)
        np.testing.assert_array_equal(greedy_assign(pred, Q, tol), want)


def test_compiled_verification_steps_equal_their_numpy_formulas():
    # The pose's projection of every LED with its validity (all in front, the side the LEDs
    # face towards the camera), and the residuals of the assigned LEDs with the largest one
    # as NumPy's argmax picks it (the first on a tie, a NaN before any number): against the
    # NumPy steps they replaced, on random poses (some behind the camera or turned away).
    ident = importlib.import_module("lightpen.detect.identify")
    rng = np.random.default_rng(13)
    leds = rng.normal(0.0, 50.0, (8, 3))
    leds[:, 2] = 0.0
    n_valid = 0
    for _ in range(200):
        R = cv2.Rodrigues(rng.normal(0.0, 1.5, 3))[0]
        t = np.array([*rng.normal(0.0, 100.0, 2), rng.uniform(-100.0, 2000.0)])
        P = leds @ R.T + t
        jac = float(R[:, 2] @ P.sum(axis=0))
        for facing, code in (("any", 0), ("+z", 1), ("-z", -1)):
            pred, ok = ident._projected(leds, R, t, code)
            with np.errstate(divide="ignore", invalid="ignore"):
                np.testing.assert_allclose(pred, P[:, :2] / P[:, 2:3], rtol=1e-13, atol=1e-13)
            faces = facing == "any" or (jac < 0 if facing == "+z" else jac > 0)
            assert ok == bool(P[:, 2].min() > 0 and faces)
            n_valid += ok
    assert 0 < n_valid < 600
    for _ in range(200):
        Q = rng.integers(0, 4, (6, 2)).astype(float)  # integers: ties are common
        pred = rng.integers(0, 4, (8, 2)).astype(float)
        if rng.random() < 0.2:
            pred[rng.choice(8, int(rng.integers(1, 3)), replace=False), 0] = np.nan
        assign = rng.integers(-1, 6, 8)
        idx = (assign >= 0).nonzero()[0]
        if len(idx) == 0:
            continue
        d = pred[idx] - Q[assign[idx]]
        r2 = (d * d).sum(axis=1)
        worst, big, total, k = ident._residuals(pred, Q, assign)
        assert worst == idx[int(r2.argmax())] and k == len(idx)
        np.testing.assert_equal([big, total], [r2[r2.argmax()], r2.sum()])


# -- a real layout's error (issue 23) -----------------------------------------------------------


def _real_pen(seed, led_error=0.02):
    """lightpen demo's session ``seed``: the paper's experiment (the bar about 1900 mm away)
    with the LEDs ``led_error`` mm off the target file per coordinate, which declares it
    (led_std), and the camera off by a calibration's error."""
    from lightpen.simulate.imperfect import REALISTIC

    rng = np.random.default_rng(seed)
    spec = imperfect_spec(
        preset("paper-experiment", rng), dataclasses.replace(REALISTIC, led_error_mm=led_error,
                                                             led_height_error_mm=led_error), rng,
    )  # fmt: skip
    return simulate_session(spec, rng)


def test_exact_image_points_of_a_layout_off_by_its_declared_std_are_identified_in_every_frame():
    # Seed 136 of lightpen demo: its real LEDs up to 0.038 mm off the file (0.02 mm std, as
    # declared) put the bar's middle LEDs 3.5-5.3 px off the homography through the bar's end
    # LEDs and the two LEDs off it (that exact 4-point fit magnifies the 0.1-0.2 px image
    # error 35 times), beyond the 3 px match tolerance: before, 4 of its 22 frames were
    # identified from their exact image points. The other seeds: sessions of the same kind.
    for seed in (136, 110, 7):
        s = _real_pen(seed)
        for k, pts in enumerate(s.truth.points):
            r = identify(pts[np.isfinite(pts[:, 0])], s.spec.target, s.spec.camera)
            assert r.ok, (seed, k, r.reason)
            assert r.n_found == np.isfinite(pts[:, 0]).sum() and _wrong(r, pts) == 0
            # the image error of a 0.02 mm layout error at 1900 mm (5.5 px/mm): 0.1-0.2 px
            assert r.max_px < 0.5


def test_a_declared_layout_error_widens_the_tolerances_by_its_image():
    # 0.2 mm off per coordinate at 1900 mm is 1.1 px std in the image: a frame's largest
    # residual is then often over max_residual_px (1 px). Declared, every frame is identified
    # right; the same file without led_std identifies none of every second frame (before,
    # neither did the declared one: none of the 22).
    s = _real_pen(9, led_error=0.2)
    bare = dataclasses.replace(s.spec.target, led_std=None)
    undeclared = 0
    for k, pts in enumerate(s.truth.points):
        P = pts[np.isfinite(pts[:, 0])]
        r = identify(P, s.spec.target, s.spec.camera)
        assert r.ok and _wrong(r, pts) == 0, r.reason
        if k % 2 == 0:
            undeclared += identify(P, bare, s.spec.camera, diagnose=False).ok
    assert undeclared == 0


def _shifted_reflection(s, k):
    """Frame k's exact points and a reflection where LED 7 would be were the bar one LED
    along (the bar's LEDs are 50 mm apart: LED 7 50 mm back towards LED 1)."""
    spec = s.spec
    R, t = s.truth.rotations[k], s.truth.translations[k]
    ghost = spec.real_camera.project((R @ (spec.real_leds[6] - [50.0, 0.0, 0.0]) + t)[None])
    return s.truth.points[k], ghost


def test_a_bar_one_led_along_with_a_reflection_for_an_led_off_it_never_wins():
    # Seed 136's frame g1-05 in lightpen demo: a reflection beside LED 6 lay where LED 7 of
    # the bar shifted by one LED falls; the true assignment failed (test above), and the
    # search for a bar with one LED off it accepted the shifted bar with the reflection as
    # LED 7, every LED 272 px off. Now the truth wins (8 LEDs against 6); with LEDs 3 and 8
    # hidden, the truth and the shifted bar both fit 6 LEDs: refused as ambiguous.
    s = _real_pen(136)
    for k in (0, 5, 13, 17):
        pts, ghost = _shifted_reflection(s, k)
        r = identify(np.vstack([pts, ghost]), s.spec.target, s.spec.camera)
        assert r.ok and r.n_found == 8 and _wrong(r, pts) == 0, r.reason
        hidden = pts.copy()
        hidden[[2, 7]] = np.nan
        spots = np.vstack([hidden[np.isfinite(hidden[:, 0])], ghost])
        r = identify(spots, s.spec.target, s.spec.camera)
        assert not r.ok and r.reason.startswith("ambiguous"), r.reason


def test_the_search_for_one_led_off_the_bar_keeps_fits_of_both_as_rivals(monkeypatch):
    # Should the usual search miss the true assignment (here it is made to propose nothing),
    # the search for a bar seen with one LED off it finds it too (both LEDs off the bar fit
    # its pose) and must rank it, not skip it: before, it skipped it and accepted the bar
    # shifted by one LED with the reflection as LED 7.
    ident_module = importlib.import_module("lightpen.detect.identify")
    monkeypatch.setattr(ident_module, "bar_hypotheses", lambda *a, **k: ([], 6, False))
    s = _real_pen(136)
    for k in (0, 5, 13):
        pts, ghost = _shifted_reflection(s, k)
        r = identify(np.vstack([pts, ghost]), s.spec.target, s.spec.camera)
        assert r.ok and r.n_found == 8 and _wrong(r, pts) == 0, r.reason
        assert r.note is None and len(r.poses) == 1


def test_a_wrong_pose_with_an_led_next_to_the_camera_does_not_widen_the_tolerances():
    # Seed 13 of lightpen demo, frame g1-10: LEDs 7 and 8 beyond the image border, a
    # reflection beside LED 4 (the 7 spots as detected). A fit of the reflection as LED 7
    # turned the bar edge-on with LED 8 2 mm from the camera: the declared 0.02 mm layout
    # error over that depth allowed hundreds of px, and the frame was accepted 90 px off. The
    # layout's part is capped by the spots' own scale (5.5 px/mm here): the frame is
    # identified as it is, one LED off the bar seen, every point right.
    spots = np.array([
        [140.278, 1352.519], [270.156, 1590.897], [400.258, 1829.292], [450.131, 1863.871],
        [465.6, 1891.826], [530.372, 2068.113], [660.88, 2306.458],
    ])  # fmt: skip
    truth = np.array([
        [660.92, 2306.435], [530.362, 2068.053], [450.094, 1863.86], [400.264, 1829.313],
        [270.182, 1590.901], [140.305, 1352.488], [np.nan, np.nan], [np.nan, np.nan],
    ])  # fmt: skip
    s = _real_pen(13)
    r = identify(spots, s.spec.target, s.spec.camera)
    assert r.ok and r.n_found == 6 and r.max_px < 0.5, r.reason
    assert np.nanmax(np.hypot(*(r.points - truth).T)) < 0.2


def _across_bar_px(s, pts, leds):
    """Distances, px, of the image points ``pts`` (K, 2) of ``leds`` from the total
    least-squares line through the bar's image points (every bar LED seen)."""
    line = target_layout(s.spec.target).line
    c = pts[line].mean(axis=0)
    u = np.linalg.svd(pts[line] - c)[2][0]
    return np.abs((pts[leds] - c) @ np.array([-u[1], u[0]]))


def test_a_bar_whose_leds_lie_off_its_line_by_the_declared_error_is_found():
    # A target file 0.3 mm off per coordinate (declared: led_std 0.3) at 1900 mm, 1.6 px std
    # in the image: this session's bar LEDs alternate 0.35-0.63 mm across the bar, and every
    # frame has a bar LED 3.1-3.4 px from the line fitted to the bar's images, beyond the line
    # search's 2 px (line_tol_px): no 4 spots were collinear enough, and before none of the
    # 22 frames was identified ("no line of at least 4 spots matches the spacing of the
    # target's bar"). Widened by the declared std at the spots' scale (5 std: 7-8 px here),
    # the line holds the bar, and not the LEDs off it (5 mm off the bar, 25 px or more).
    s = _real_pen(17, led_error=0.3)
    layout = target_layout(s.spec.target)
    for k, pts in enumerate(s.truth.points):
        assert _across_bar_px(s, pts, layout.line).max() > DetectOptions().line_tol_px
        r = identify(pts[np.isfinite(pts[:, 0])], s.spec.target, s.spec.camera)
        assert r.ok, (k, r.reason)
        assert r.n_found == 8 and _wrong(r, pts) == 0


def test_the_line_search_tolerances_hold_the_bar_and_not_the_leds_off_it():
    from lightpen.detect.hypotheses import line_search_tolerances

    ident_module = importlib.import_module("lightpen.detect.identify")
    s = _real_pen(17, led_error=0.3)
    tgt, cam, options = s.spec.target, s.spec.camera, DetectOptions()
    geo = ident_module._geometry(tgt, cam, options)
    layout = target_layout(tgt)
    undeclared = ident_module._geometry(dataclasses.replace(tgt, led_std=None), cam, options)
    for pts in s.truth.points:
        Q = geo.normalize(pts)
        across, along = line_search_tolerances(
            Q, tgt.leds[:, :2], geo.line_tol, geo.match_tol, geo.line_sig
        )
        # Undeclared: the options' tolerances themselves.
        assert line_search_tolerances(
            Q, tgt.leds[:, :2], geo.line_tol, geo.match_tol, undeclared.line_sig
        ) == (geo.line_tol, geo.match_tol)
        across_px, along_px = across * geo.scale, along * geo.scale
        assert along_px > across_px > 1.5 * _across_bar_px(s, pts, layout.line).max()
        assert across_px < 0.5 * _across_bar_px(s, pts, layout.off).min()


def test_a_shifted_bar_with_a_reflection_never_wins_at_a_large_layout_error():
    # At 0.3 and 0.5 mm declared (7-14 px across the line at 1900 mm), a nearly edge-on LED 7
    # and a reflection where the bar shifted by one LED puts it both fall within the line's
    # tolerance: the line through them matches 5 bar LEDs as well, and those assignments had
    # crowded the shifted bar out of the first 8 lines the search for one LED off the bar
    # tries. With LEDs 3 and 8 hidden the truth and the shifted bar fit 6 LEDs each: the frame
    # must be refused as ambiguous, not given to whichever came first (before: the truth,
    # by the order of the lines; before the line search was widened: refused for want of a
    # line).
    for led_error in (0.3, 0.5):
        s = _real_pen(136, led_error=led_error)
        for k in (0, 5, 13, 17):
            pts, ghost = _shifted_reflection(s, k)
            r = identify(np.vstack([pts, ghost]), s.spec.target, s.spec.camera)
            assert r.ok and r.n_found == 8 and _wrong(r, pts) == 0, (led_error, k, r.reason)
            hidden = pts.copy()
            hidden[[2, 7]] = np.nan
            spots = np.vstack([hidden[np.isfinite(hidden[:, 0])], ghost])
            r = identify(spots, s.spec.target, s.spec.camera)
            assert not r.ok and r.reason.startswith("ambiguous"), (led_error, k, r.reason)


def test_a_reflection_beside_an_led_within_the_layout_error_is_never_taken_for_it():
    # A 0.3 mm layout error (declared) puts an LED's prediction about 2 px off its spot at
    # 1900 mm: a reflection 2.5 px beside the LED can be the nearer of the two. Every
    # hypothesis re-assigns the LEDs to the spots nearest their predictions, so all of them
    # had proposed the reflection, and the truth was never a rival: before, 15 of these 44
    # frames were identified with the reflection for the LED (14 with the widened line
    # search alone; at 0.5 mm, benchmarks/identify_stress.py --layout-error had one such
    # frame). The fit with the other spot passes the residual cap as well: ambiguous. So too
    # with LED 7 hidden (the search for a bar seen with one LED off it; before, 11 of 44).
    s = _real_pen(136, led_error=0.3)
    for hidden in (None, 6):
        for k, pts in list(enumerate(s.truth.points))[::2]:
            seen = pts.copy()
            if hidden is not None:
                seen[hidden] = np.nan
            for i in (0, 2, 4, 5 if hidden else 6):
                ang = 0.7 * k + 1.3 * i
                reflection = pts[i] + 2.5 * np.array([np.cos(ang), np.sin(ang)])
                spots = np.vstack([seen[np.isfinite(seen[:, 0])], reflection])
                r = identify(spots, s.spec.target, s.spec.camera)
                assert not r.ok, (hidden, k, i, _wrong(r, seen))
                assert r.reason.startswith("ambiguous") and f"LED {i + 1}" in r.reason, r.reason
