"""Spot finding and sub-pixel centring against the renderer's truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lightpen.detect import DetectOptions, FrameRejected, background_stats, find_spots
from lightpen.simulate.render import RenderOptions, render_session

from .render_scenes import clear_of_border, small_session

# Tolerance on every LED centre, px. Spots of these scenes are 7.5 px discs with a flat top of
# 6000 e- (flux ~2.6e5 e-): shot noise alone gives a centroid std of about (r / 2) / sqrt(flux)
# = 0.004 px per axis, background and read noise in the window about as much again, and the
# perspective offset of a disc's image from the image of its centre (the saved truth) is below
# 0.004 px here. Measured RMS error: 0.009 px. 0.05 px is over 5 standard deviations.
TOL_PX = 0.05


@pytest.fixture(scope="module")
def session():
    return small_session(seed=3)


def _check_centres(session, frames, options, render_opt):
    n_checked = 0
    for k, (_, image, pts) in enumerate(frames):
        spots = find_spots(image, options)
        want = clear_of_border(session, k, render_opt) & np.isfinite(pts[:, 0])
        for i in np.flatnonzero(want):
            d = np.hypot(*(spots.xy - pts[i]).T)
            assert d.min() < TOL_PX, (k, i, d.min())
            n_checked += 1
    return n_checked


@pytest.mark.parametrize("bit_depth", [8, 16])
@pytest.mark.parametrize("centring", ["centroid", "disc"])
def test_every_led_found_and_centred(session, bit_depth, centring):
    ro = RenderOptions(bit_depth=bit_depth)
    frames = render_session(session, ro, rng=1)
    assert _check_centres(session, frames, DetectOptions(centring=centring), ro) >= 60


def test_gauss_fit_with_distractors(session):
    ro = RenderOptions(reflections=3, second_lights=2, hot_pixels=30)
    frames = render_session(session, ro, rng=2)[:3]
    assert _check_centres(session, frames, DetectOptions(centring="gauss"), ro) >= 20


def test_quality_record_and_filters(session):
    ro = RenderOptions(hot_pixels=40, led_level=0.6)
    _, image, pts = render_session(session, ro, rng=3)[0]
    spots = find_spots(image, DetectOptions())
    n_led = int(np.isfinite(pts[:, 0]).sum())
    assert len(spots) == n_led  # hot pixels are never spots
    assert np.all(spots.area >= 20) and np.all(spots.saturated == 0)
    assert np.all(spots.elongation < 1.5)  # face-on discs
    assert np.all((spots.peak > 100) & (spots.peak < 255))
    assert np.all(spots.flux > 0) and np.all(spots.fit_ok)
    assert spots.stats.threshold > spots.stats.level
    bright = find_spots(render_session(session, RenderOptions(led_level=2.0), rng=3)[0][1])
    assert np.all(bright.saturated > 0)


def _frame(value=10, shape=(200, 300)):
    rng = np.random.default_rng(0)
    return np.clip(rng.normal(value, 1.5, shape), 0, 255).astype(np.uint8)


def _blob(img, x, y, r, level=200, sigma=1.0):
    layer = np.zeros(img.shape, np.float32)
    cv2.circle(layer, (x, y), r, level, -1, lineType=cv2.LINE_AA)
    layer = cv2.GaussianBlur(layer, (0, 0), sigma)
    return np.clip(img + layer, 0, 255).astype(np.uint8)


def test_shapes_that_cannot_be_leds_are_dropped():
    img = _frame(shape=(400, 600))
    img = _blob(img, 60, 60, 5)  # an LED-like spot: kept
    cv2.line(img, (150, 40), (260, 60), 200, 3)  # a streak: too elongated
    img = _blob(img, 400, 250, 30)  # glare: too large for max_area below
    img[20, 20] = 255  # hot pixel: too small
    img[396:400, 100:106] = 200  # a spot cut by the image border (4 rows: scan_rows)
    spots = find_spots(img, DetectOptions(max_area=2000))
    assert len(spots) == 1 and np.allclose(spots.xy[0], (60, 60), atol=0.05)
    assert spots.dropped.get("too elongated") == 1
    assert spots.dropped.get("too large") == 1
    assert spots.dropped.get("cut by the image border") == 1


def test_frame_without_leds_has_no_spots():
    spots = find_spots(_frame())
    assert len(spots) == 0 and spots.xy.shape == (0, 2)


def test_noise_free_frame_uses_the_minimum_contrast():
    img = np.full((100, 100), 10, np.uint8)
    img = _blob(img, 50, 50, 4)
    stats = background_stats(img, DetectOptions())
    assert stats.noise < 1e-9
    assert stats.threshold == pytest.approx(10 + DetectOptions().min_contrast)
    spots = find_spots(img)
    assert len(spots) == 1 and np.allclose(spots.xy[0], (50, 50), atol=0.02)


def test_saturated_and_overexposed_frames_are_rejected():
    with pytest.raises(FrameRejected, match="saturated"):
        find_spots(np.full((100, 120), 255, np.uint8))
    with pytest.raises(FrameRejected, match="background too bright"):
        find_spots(np.full((100, 120), 253, np.uint8))
    stripes = _frame()
    stripes[::4] = 250  # a quarter of the rows over the threshold, not saturated
    with pytest.raises(FrameRejected, match="over-exposed"):
        find_spots(stripes)


def test_background_statistics_with_a_gradient():
    # 16-bit frame, noise std 40 DN, background ramp of 2000 DN across the frame: the noise
    # estimate (deviations from each tile's median) must not see the ramp. MAD from ~16000
    # samples: 2 % std; 10 % tolerance.
    rng = np.random.default_rng(5)
    ramp = np.linspace(1000, 3000, 640)[None, :] * np.ones((480, 1))
    img = np.clip(ramp + rng.normal(0, 40, (480, 640)), 0, 65535).astype(np.uint16)
    stats = background_stats(img, DetectOptions())
    assert stats.noise == pytest.approx(40, rel=0.1)
    assert stats.level == pytest.approx(3000, abs=10)  # the plane at the bright edge
    assert stats.saturation == 65535


def test_tracking_windows_find_the_same_spots(session):
    _, image, pts = render_session(session, RenderOptions(second_lights=2), rng=4)[0]
    full = find_spots(image)
    seen = pts[np.isfinite(pts[:, 0])]
    windows = [(x - 20, y - 20, x + 21, y + 21) for x, y in seen]
    near = find_spots(image, search=windows, stats=full.stats)
    assert len(near) == len(seen) < len(full)
    for p in seen:
        assert np.hypot(*(near.xy - p).T).min() < TOL_PX
