"""Spot finding and sub-pixel centring against the renderer's truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares

from lightpen.detect import DetectOptions, FrameRejected, background_stats, find_spots
from lightpen.detect.centroid import (
    _disc_levenberg_marquardt,
    disc_model,
    fit_disc,
    fit_discs,
    grow_rows,
    ring_background,
    spot_moments,
)
from lightpen.simulate.render import RenderOptions, render_frame, render_session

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


def _reference_moments(patch, region, bg):
    """The centroid and clipped second moments of one spot, written out plainly."""
    w = np.where(region, patch - bg, 0.0)
    ys, xs = np.mgrid[0 : patch.shape[0], 0 : patch.shape[1]]
    flux = w.sum()
    x, y = (w * xs).sum() / flux, (w * ys).sum() / flux
    c = np.maximum(w, 0.0)
    s = c.sum()
    return x, y, flux, ((c * (xs - x) ** 2).sum() / s, (c * (xs - x) * (ys - y)).sum() / s,
                        (c * (ys - y) ** 2).sum() / s)  # fmt: skip


def test_spot_moments_equal_the_plain_formulas():
    # Spots of different sizes, 8- and 16-bit, grown by discs of radius 0 to 4: the compiled
    # pass must give what the plain formulas give over the OpenCV dilation of the spot, with
    # the median of the patch's outer ring as background (double precision: 1e-9 px; the
    # background, peak and saturated count exactly).
    rng = np.random.default_rng(21)
    n_checked = 0
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        for (h, w), radius in (((21, 25), 0), ((14, 12), 1), ((30, 30), 3), ((33, 29), 4)):
            img = _blob(_frame(10, (h, w)), w // 2, h // 2, min(h, w) // 4).astype(np.int64)
            img = (img + rng.integers(0, 9, (h, w))).astype(dtype)
            img[h // 2, w // 2] = top  # one saturated pixel
            r = radius + 1
            spot = np.zeros((h, w), bool)
            spot[r : h - r, r : w - r] = img[r : h - r, r : w - r] > 40
            labels = np.where(spot, 3, 0).astype(np.int32)
            labels[0, :4] = 2  # another component in the patch: not part of the spot
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)
            region = cv2.dilate(spot.astype(np.uint8), kernel) > 0
            ring = np.concatenate([img[0], img[-1], img[1:-1, 0], img[1:-1, -1]])
            bg = float(np.median(ring))
            rx, ry, rf, (rxx, rxy, ryy) = _reference_moments(img.astype(float), region, bg)
            lo, hi = grow_rows(kernel)
            x, y, flux, cxx, cxy, cyy, elong, peak, nsat, got_bg = spot_moments(
                img, labels, 3, lo, hi, float(top)
            )
            assert got_bg == bg == ring_background(img)
            assert abs(x - rx) < 1e-9 and abs(y - ry) < 1e-9
            assert flux == pytest.approx(rf, rel=1e-12)
            assert np.allclose([cxx, cxy, cyy], [rxx, rxy, ryy], atol=1e-9)
            eig = np.linalg.eigvalsh([[rxx, rxy], [rxy, ryy]])
            assert elong == pytest.approx(np.sqrt(eig[1] / eig[0]), rel=1e-9)
            assert peak == img[spot].max() == top
            assert nsat == np.count_nonzero(img[spot] >= top) == 1
            n_checked += 1
    assert n_checked == 8


def test_spot_moments_over_spots_of_several_runs_per_row():
    # Rings and a U, their grown runs overlapping and nested (a pixel covered by several grown
    # runs is in the region once), grown by discs of radius 1 to 4: the region is OpenCV's
    # dilation of the spot, pixel for pixel (the flux over it, exact in double precision: the
    # pixels are integers and the background a half-integer).
    rng = np.random.default_rng(4)
    n_checked = 0
    for radius in (1, 2, 4):
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)
        lo, hi = grow_rows(kernel)
        for shape in ("ring", "thin ring", "u"):
            h, w = 40, 44
            spot = np.zeros((h, w), np.uint8)
            if shape == "u":
                spot[8:30, 9:14] = spot[8:30, 28:33] = spot[25:30, 9:33] = 1
            else:
                cv2.circle(spot, (w // 2, h // 2), 12, 1, 5 if shape == "ring" else 1)
            img = (rng.integers(0, 20, (h, w)) + 200 * spot).astype(np.uint8)
            labels = spot.astype(np.int32)
            region = cv2.dilate(spot, kernel) > 0
            ring = np.concatenate([img[0], img[-1], img[1:-1, 0], img[1:-1, -1]])
            bg = float(np.median(ring))
            _, _, flux, *_ = spot_moments(img, labels, 1, lo, hi, 255.0)
            assert flux == (img[region] - bg).sum()
            n_checked += 1
    assert n_checked == 9


def test_spot_moments_without_flux_are_nan():
    # A spot no brighter than its surroundings has no centre: NaN, not a number.
    img = np.full((9, 9), 50, np.uint8)
    labels = np.zeros((9, 9), np.int32)
    labels[3:6, 3:6] = 1
    x, y, flux, cxx, _, _, elong, *_ = spot_moments(
        img, labels, 1, *grow_rows(np.ones((3, 3))), 255.0
    )
    assert flux == 0.0 and np.isnan(x) and np.isnan(y) and np.isnan(cxx) and elong == np.inf


def test_grow_rows_of_a_disc_and_bad_kernels():
    lo, hi = grow_rows(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7)))
    assert lo.tolist() == [0, -2, -3, -3, -3, -2, 0] and hi.tolist() == (-lo).tolist()
    for bad in (np.ones((2, 2)), np.ones((3, 5)), np.array([[1, 0, 1], [1, 1, 1], [0, 1, 0]])):
        with pytest.raises(ValueError):
            grow_rows(bad)


def test_disc_model_jacobian_matches_finite_differences():
    rng = np.random.default_rng(12)
    gy, gx = np.mgrid[0:30, 0:32].astype(float)
    fun, jac = disc_model(gx.ravel(), gy.ravel(), rng.normal(size=gx.size))
    for _ in range(5):
        p = np.array([15.3, 14.2, 100.0, 10.0, np.log(1 / 8), 0.02, np.log(1 / 7), np.log(1.1)])
        p += rng.normal(0, 0.05, 8)
        J, Jn = jac(p), np.empty((gx.size, 8))
        for k in range(8):
            e = np.zeros(8)
            e[k] = 1e-6 * max(1.0, abs(p[k]))
            Jn[:, k] = (fun(p + e) - fun(p - e)) / (2 * e[k])
        # Central differences are good to ~1e-9 of the largest entry here.
        assert np.abs(J - Jn).max() < 1e-7 * np.abs(Jn).max()


@pytest.mark.parametrize("scan_rows", [2, 3, 4])
def test_every_spot_at_least_scan_rows_tall_is_found(scan_rows):
    # Flat noise-free spots 6 px wide and exactly scan_rows tall, at every row offset: each is
    # found, and centred exactly (its centre column is 52.5 or 122.5).
    for offset in range(scan_rows):
        img = np.full((120, 200), 10, np.uint8)
        y0 = 40 + offset
        img[y0 : y0 + scan_rows, 50:56] = 200
        img[y0 + 30 : y0 + 30 + scan_rows, 120:126] = 200
        spots = find_spots(img, DetectOptions(scan_rows=scan_rows, min_area=4, max_elongation=50))
        assert len(spots) == 2, (scan_rows, offset)
        assert np.allclose(np.sort(spots.xy[:, 0]), [52.5, 122.5], atol=1e-9)


def test_spot_reaching_past_its_scanned_rows_is_centred_whole():
    # An LED-like spot with a wide streak in a row the scan skips (row 63, scan_rows 4: rows
    # 60 and 64 are read). The window from the scanned rows cuts the streak: the window is
    # grown and the spot centred whole, exactly as when every row is read.
    img = _blob(_frame(10, (150, 300)), 100, 64, 6)
    img[63, 60:160] = 180
    one = find_spots(img, DetectOptions(scan_rows=1, max_elongation=100))
    four = find_spots(img, DetectOptions(scan_rows=4, max_elongation=100))
    assert len(one) == len(four) == 1
    assert np.allclose(four.xy, one.xy, atol=1e-9) and four.area[0] == one.area[0]


def test_overlapping_tracking_windows_give_each_spot_once(session):
    _, image, pts = render_session(session, RenderOptions(), rng=4)[0]
    full = find_spots(image)
    seen = pts[np.isfinite(pts[:, 0])]
    # Windows of 120 px around every LED overlap their neighbours' (LEDs 20-70 px apart).
    windows = [(x - 60, y - 60, x + 61, y + 61) for x, y in seen]
    near = find_spots(image, search=windows, stats=full.stats)
    assert len(near) == len(seen)
    for p in seen:
        assert np.hypot(*(near.xy - p).T).min() < TOL_PX


def test_disc_fit_reaches_scipys_minimum(session):
    # fit_disc's own Levenberg-Marquardt and SciPy's MINPACK minimize the same sum of squares:
    # the centres agree to 1e-6 px (both stop at relative changes of 1e-8).
    _, image, _ = render_session(session, RenderOptions(), rng=5)[0]
    spots = find_spots(image, DetectOptions(centring="centroid"))
    for x, y in spots.xy[:4]:
        i, j = int(round(y)), int(round(x))
        patch = image[i - 9 : i + 10, j - 9 : j + 10].astype(float)
        gy, gx = np.mgrid[0:19, 0:19].astype(float)
        fun, jac = disc_model(gx.ravel(), gy.ravel(), patch.ravel())
        p0 = np.array([9.0, 9.0, patch.max() - 10, 10.0, np.log(1 / 3.5), 0.0, np.log(1 / 3.5), 0])
        XY1 = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)])[None]
        Z = patch.reshape(1, -1)
        ours, ok = _disc_levenberg_marquardt(XY1, Z, np.ones_like(Z), p0[None], max_nfev=400)
        ref = least_squares(fun, p0, jac=jac, method="lm", x_scale="jac", max_nfev=400)
        assert ok[0] and ref.success
        assert np.hypot(*(ours[0, :2] - ref.x[:2])) < 1e-6


def test_batched_disc_fits_match_one_spot_at_a_time(session):
    # fit_discs fits spots of different sizes (zero-padded patches, padded pixel lists) in one
    # batch; each spot takes the steps it takes alone: only the grouping of its sums differs
    # (relative 1e-16), so the centres agree to 1e-9 px (the fits stop at relative changes of
    # 1e-8, far above that). A spot without valid pixels (all saturated) is no fit, in the
    # batch as alone: it keeps its start and says so.
    _, image, _ = render_session(session, RenderOptions(), rng=6)[0]
    spots = find_spots(image, DetectOptions(centring="centroid"))
    sizes = [17, 21, 25, 19, 23]
    K, hmax = len(sizes), max(sizes)
    P = np.zeros((K, hmax, hmax))
    V = np.zeros((K, hmax, hmax), bool)
    x0, y0, bg, mom = np.empty(K), np.empty(K), np.empty(K), np.empty((K, 3))
    alone = []
    for k, ((x, y), m) in enumerate(zip(spots.xy, sizes)):
        i, j = int(round(y)) - m // 2, int(round(x)) - m // 2
        patch = image[i : i + m, j : j + m].astype(float)
        valid = np.ones((m, m), bool) if k != 3 else np.zeros((m, m), bool)
        x0[k], y0[k] = x - j + 0.3, y - i - 0.2
        bg[k], mom[k] = float(np.median(patch[0])), (12.0, 0.5, 11.0)
        P[k, :m, :m], V[k, :m, :m] = patch, valid
        alone.append(fit_disc(patch, valid, x0[k], y0[k], bg[k], tuple(mom[k])))
    bx, by, bok = fit_discs(P, V, x0, y0, bg, mom, sizes=np.array([sizes, sizes]).T)
    for k, (ax, ay, aok) in enumerate(alone):
        assert bok[k] == aok
        assert np.hypot(bx[k] - ax, by[k] - ay) < 1e-9
    assert not bok[3] and (bx[3], by[3]) == (x0[3], y0[3])
    assert bok.sum() == K - 1


@pytest.mark.parametrize("centring", ["centroid", "disc"])
def test_leds_joined_by_blooming_halos_are_split(centring):
    # Saturated LEDs (3 x full scale) with halos (8 px std, 12 % of full scale at the centre):
    # LEDs 3 and 4, 7 and 8 of the bar (16 px apart here) join above the threshold. Split at
    # half their peak, each part is centred on its own (the other's pixels set to the
    # background), grown by the centring margin: measured errors 0.01-0.05 px (the
    # neighbour's halo is not removed); 0.25 px is far below the 16 px to the neighbour.
    s = small_session(seed=3)
    cam, tgt = s.spec.camera, s.spec.target
    opts = RenderOptions(led_level=3.0)
    rng = np.random.default_rng(4)
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width]
    for k in range(3):
        visible = np.isfinite(s.truth.points[k, :, 0])
        image, pts = render_frame(cam, s.truth.rotations[k], s.truth.translations[k], tgt.leds,
                                  visible, opts, rng)  # fmt: skip
        halo = np.zeros(image.shape)
        for x, y in pts[visible]:
            halo += 0.12 * 255 * np.exp(-0.5 * ((xs - x) ** 2 + (ys - y) ** 2) / 64.0)
        image = np.clip(image + halo, 0, 255).astype(np.uint8)
        spots = find_spots(image, DetectOptions(centring=centring))
        assert len(spots) == visible.sum() > len(_unsplit(image))
        d = np.hypot(*(spots.xy[:, None] - pts[None, visible]).T).min(axis=1)
        assert np.all(d < 0.25), d


def _unsplit(image):
    """The frame's components above the detection threshold (no splitting)."""
    T = background_stats(image, DetectOptions()).threshold
    n, _, st, _ = cv2.connectedComponentsWithStats((image > T).astype(np.uint8), 8)
    return st[1:][st[1:, cv2.CC_STAT_AREA] >= 6]


@pytest.mark.parametrize(
    "dtype, scan_rows, cell", [(np.uint8, 4, 16), (np.uint16, 3, 5), (np.uint8, 1, 7)]
)
def test_compiled_scan_equals_the_plain_band_maxima(dtype, scan_rows, cell):
    # The full-frame scan's bright cells and their counts (one compiled pass) against NumPy:
    # the maximum of every column over bands of 8 scanned rows (the last band shorter),
    # above the threshold, counted per cell of `cell` columns. Frames of odd sizes with spots
    # of every size, a threshold between integers and one on an integer.
    from lightpen.detect.spots import _BAND, _scan_bands, _threshold_int

    rng = np.random.default_rng(8)
    for _ in range(6):
        h, w = (int(v) for v in rng.integers(30, 300, 2))
        img = rng.integers(0, 60, (h, w)).astype(dtype)  # values on both sides of T
        for _ in range(int(rng.integers(1, 15))):
            c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            cv2.circle(img, c, int(rng.integers(0, 6)), int(rng.integers(41, 250)), -1)
        for T in (40.5, 41.0, 100.0):
            view = img[::scan_rows]
            nb = -(-len(view) // _BAND)
            pad = np.zeros((nb * _BAND - len(view), w), dtype)
            band_max = np.vstack([view, pad]).reshape(nb, _BAND, w).max(axis=1)
            bright = band_max > T
            nc = -(-w // cell)
            wide = np.zeros((nb, nc * cell), bool)
            wide[:, :w] = bright
            counts = wide.reshape(nb, nc, cell).sum(axis=2)
            grid, got, total = _scan_bands(img, scan_rows, _threshold_int(T, dtype), _BAND, cell)
            np.testing.assert_array_equal(got, counts)
            np.testing.assert_array_equal(grid, (counts > 0).astype(np.uint8))
            assert total == bright.sum()
