"""The image renderer: geometry of the LED discs, photometry, noise, files."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from lightpen.errors import InputError
from lightpen.simulate.render import (
    RenderOptions,
    led_ellipses,
    render_camera,
    render_session,
    spot_expected,
    write_session_images,
)

from .render_scenes import HEIGHT, WIDTH, clear_of_border, small_session


@pytest.fixture(scope="module")
def session():
    return small_session(seed=3)


def test_spot_expected_is_centred_and_holds_the_ellipse_area():
    # Noise-free spot of a uniform unit-radiance ellipse: its centroid must be the ellipse centre
    # (exact to ~1e-5 px with the anti-aliased edge; 1e-4 px is 40x below the centring
    # precision of the brightest spots rendered here) and its sum the ellipse area, plus about
    # pi * aa^2 that a Gaussian edge of std aa = 1/4 px adds (0.1 % here): 0.3 % tolerance.
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:70, 0:70]
    for _ in range(10):
        A = rng.uniform(-4, 4, (2, 2)) + np.diag(rng.uniform(5, 12, 2))
        c = 35 + rng.uniform(-0.5, 0.5, 2)
        sigma = rng.uniform(0.5, 2.0)
        p = spot_expected(c, A, sigma, 4, 0, 0, 70, 70)
        assert np.isclose(p.sum(), np.pi * abs(np.linalg.det(A)), rtol=3e-3)
        assert abs((p * x).sum() / p.sum() - c[0]) < 1e-4
        assert abs((p * y).sum() / p.sum() - c[1]) < 1e-4
        assert p.max() <= 1.0 + 1e-6


def test_led_ellipse_is_the_exact_perspective_image_of_the_disc(session):
    cam, tr, leds = session.spec.camera, session.truth, session.spec.target.leds
    k = len(tr.names) - 1  # the most tilted frame
    R, t = tr.rotations[k], tr.translations[k]
    points, centres, maps, cos_view = led_ellipses(cam, R, t, leds, 2.5)
    assert np.allclose(points, cam.project(leds @ R.T + t), atol=1e-9)
    assert np.all(cos_view > 0.8)  # seen from the front, tilted by up to about 30 deg
    w = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    for i in range(len(leds)):
        rim = leds[i] + 2.5 * (np.outer(np.cos(w), [1, 0, 0]) + np.outer(np.sin(w), [0, 1, 0]))
        uv = cam.project(rim @ R.T + t)
        rho = np.linalg.norm((uv - centres[i]) @ np.linalg.inv(maps[i]).T, axis=1)
        assert np.allclose(rho, 1.0, atol=1e-9)
    # The ellipse centre is not the image of the disc centre: the offset grows with the tilt
    # (about f r^2 sin(2 tilt) / (2 Z^2) = 1800 * 6.25 * 0.87 / (2 * 1200^2) = 0.003 px here).
    offset = np.hypot(*(centres - points).T)
    assert np.all(offset > 5e-4) and np.all(offset < 0.01)


def test_render_shapes_types_and_truth(session):
    frames = render_session(session, RenderOptions(), rng=1)
    assert [f[0] for f in frames] == list(session.truth.names)
    for (_, image, pts), truth in zip(frames, session.truth.points):
        assert image.shape == (HEIGHT, WIDTH) and image.dtype == np.uint8
        seen = np.isfinite(truth[:, 0])
        assert np.array_equal(np.isfinite(pts[:, 0]), seen)
        assert np.allclose(pts[seen], truth[seen])
    sixteen = render_session(session, RenderOptions(bit_depth=16), rng=1)
    assert sixteen[0][1].dtype == np.uint16


def test_background_and_noise_levels_follow_the_options(session):
    # 16-bit: gain 65535 / 10000 DN/e-. Background 300 e- (+-1 % gradient), read noise 10 e-:
    # std sqrt(300 + 100) = 20 e- = 131 DN. 40 x 40 px corners hold no spot; 1600 px give
    # the mean to 0.1 % and the std to 2 %: 5 % tolerances.
    opt = RenderOptions(bit_depth=16, background_gradient=(0.0, 0.0))
    _, image, _ = render_session(session, opt, rng=2)[0]
    patch = image[:40, :40].astype(float)
    assert patch.mean() == pytest.approx(300 * opt.gain, rel=0.05)
    assert patch.std() == pytest.approx(20 * opt.gain, rel=0.05)
    # A gradient of 0.01 full scale from left to right edge: 100 e- = 655 DN.
    grad = RenderOptions(bit_depth=16, background_gradient=(0.01, 0.0))
    _, image, _ = render_session(session, grad, rng=2)[0]
    left, right = image[:40, :40].mean(), image[:40, -40:].mean()
    assert right - left == pytest.approx(100 * (WIDTH - 40) / (WIDTH - 1) * opt.gain, rel=0.05)


def test_saturation_and_flux(session):
    bright = RenderOptions(led_level=3.0)
    _, image, pts = render_session(session, bright, rng=3)[0]
    u, v = np.rint(pts[np.isfinite(pts[:, 0])]).astype(int).T
    assert np.all(image[v, u] == 255)
    # Unsaturated: the summed background-subtracted flux of an LED spot is its flat-top level
    # times its image area (pi * |det A|), within shot noise (~0.3 %) and 8-bit rounding: 3 %.
    opt = RenderOptions(bit_depth=16, background_gradient=(0.0, 0.0), read_noise_e=0.0)
    _, image, pts = render_session(session, opt, rng=4)[0]
    tr = session.truth
    _, centres, maps, cos_view = led_ellipses(
        session.spec.camera, tr.rotations[0], tr.translations[0], session.spec.target.leds, 2.5
    )
    x, y = np.rint(centres[4]).astype(int)
    win = image[y - 12 : y + 13, x - 12 : x + 13].astype(float) - 300 * opt.gain
    area = np.pi * abs(np.linalg.det(maps[4]))
    assert win.sum() == pytest.approx(opt.led_level * opt.full_well * opt.gain * area, rel=0.03)


def test_randomness_only_from_rng(session):
    opt = RenderOptions(reflections=2, second_lights=1, hot_pixels=5, occlude_prob=0.3)
    a = render_session(session, opt, rng=7)
    b = render_session(session, opt, rng=7)
    c = render_session(session, opt, rng=8)
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(a, b))
    assert not all(np.array_equal(x[1], y[1]) for x, y in zip(a, c))


def test_occlusion_removes_leds_from_image_and_truth(session):
    opt = RenderOptions(occlude_prob=0.5, background=0.0, read_noise_e=0.0)
    frames = render_session(session, opt, rng=5)
    hidden = 0
    for k, (_, image, pts) in enumerate(frames):
        _, centres, _, _ = led_ellipses(
            session.spec.camera,
            session.truth.rotations[k],
            session.truth.translations[k],
            session.spec.target.leds,
            2.5,
        )
        for i in range(8):
            x, y = np.rint(centres[i]).astype(int)
            if not (0 <= x < WIDTH and 0 <= y < HEIGHT):
                continue
            drawn = np.isfinite(pts[i, 0])
            hidden += not drawn
            assert (image[y, x] > 100) == drawn  # flat top 0.6 x 255 where drawn, 0 if not
    assert hidden > 5


def test_distractors_add_spots_away_from_the_leds(session):
    plain = RenderOptions(background=0.0, read_noise_e=0.0)
    busy = RenderOptions(background=0.0, read_noise_e=0.0, reflections=3, second_lights=2)
    for (_, a, _), (_, b, _) in zip(
        render_session(session, plain, 9), render_session(session, busy, 9)
    ):
        na, _ = cv2.connectedComponents((a > 20).astype(np.uint8))
        nb, _ = cv2.connectedComponents((b > 20).astype(np.uint8))
        assert nb - na == 5  # each distractor is a separate spot


def test_render_size_scales_the_camera(session):
    opt = RenderOptions(size=(256, 360))
    cam = render_camera(session.spec.camera, opt.size)
    assert (cam.width, cam.height) == (256, 360)
    _, image, pts = render_session(session, opt, rng=1)[0]
    full = session.truth.points[0]
    seen = np.isfinite(full[:, 0])
    assert image.shape == (360, 256)
    assert np.allclose(pts[seen], (full[seen] + 0.5) * 0.5 - 0.5, atol=1e-9)


def test_write_session_images(tmp_path, session):
    paths = write_session_images(session, tmp_path, RenderOptions(bit_depth=16), rng=1, fmt="tif")
    assert len(paths) == len(session.frames)
    assert sorted(p.name for p in (tmp_path / "group1").iterdir()) == [
        f"g1-0{k}.tif" for k in range(4)
    ]
    img = cv2.imread(str(tmp_path / "group2" / "g2-03.tif"), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.shape == (HEIGHT, WIDTH)
    doc = json.loads((tmp_path / "images-truth.json").read_text())
    rec = {f["name"]: f for f in doc["frames"]}["g2-03"]
    assert rec["file"] == "group2/g2-03.tif" and rec["group"] == 2
    assert (tmp_path / "images-camera.yaml").exists()
    paths = write_session_images(session, tmp_path / "png", rng=1)
    assert cv2.imread(paths[0], cv2.IMREAD_UNCHANGED).dtype == np.uint8


def test_clear_of_border_helper(session):
    assert clear_of_border(session, 0, RenderOptions()).sum() >= 6


def test_bad_options():
    with pytest.raises(InputError, match="bit_depth"):
        RenderOptions(bit_depth=12)
    with pytest.raises(InputError, match="occlude_prob"):
        RenderOptions(occlude_prob=2)
    with pytest.raises(InputError, match="format"):
        write_session_images(small_session(), "/nonexistent", fmt="jpg")
