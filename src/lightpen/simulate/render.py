"""Rendered camera frames of a simulated session: LEDs as blurred discs on a noisy sensor.

The image model, in electrons (e-) per pixel before quantization:

* every visible LED is an emitting disc of diameter ``led_diameter_mm`` in the target plane
  (normal = the target's z axis). Its image is the disc pushed through the local affine map of
  the projection at the LED centre (the 2 x 3 Jacobian of :meth:`Camera.project`, lens distortion
  included): an ellipse foreshortened by the tilt. Its radiance is uniform (Lambertian), times
  ``cos(view angle) ** beam_exponent`` for LEDs with a narrow beam;
* the sharp image is blurred by a Gaussian point-spread function (std ``psf_sigma_px``) and
  integrated over each pixel's square area, both on a ``supersample`` x finer grid with an
  anti-aliased disc edge, inside a small window around each LED only (never the whole frame);
* a background ``background`` (fraction of full scale) with a linear gradient;
* shot noise (Poisson) and Gaussian read noise; conversion to digital numbers with
  ``gain = (2**bit_depth - 1) / full_well``, rounding and clipping: pixels over full scale
  saturate.

**Which centre is "true".** The image of a disc under perspective is an ellipse whose centre
is not the image of the disc's centre: it sits about ``f r^2 sin(2 tilt) / (2 Z^2)`` px away
along the tilt (0.008 px for a 2.5 mm radius at 1900 mm and 30 deg, comparable to the centring
precision of a bright LED). The renderer draws that exact ellipse (:func:`led_ellipses`), but the
point it saves for each LED is the projection of the LED's centre, :meth:`Camera.project` of
``R @ led + t``, because that is what the pose model needs. A perfect spot centre is therefore
off the saved truth by that physical offset; tests allow for it.

Shot noise is drawn exactly (Poisson) in the LED and distractor windows; outside them, where
the expected count is the smooth background, it is drawn from its normal approximation with the
same mean and variance (``exact_poisson=True`` draws Poisson everywhere, 5-10x slower on a full
frame). All randomness comes from the ``rng`` argument.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtr

from ..camera import Camera, save_camera
from ..errors import InputError
from ..fileio import write_image, write_json
from ..model.led_image import disc_images, emitting_centres
from .scene import Session

__all__ = [
    "RenderOptions",
    "render_session",
    "render_frame",
    "render_camera",
    "write_session_images",
    "leds_outside_image",
    "leds_dropped",
    "led_ellipses",
    "spot_expected",
    "electrons_to_dn",
    "IMAGE_FORMATS",
]

IMAGE_FORMATS = ("png", "tif", "tiff")


@dataclass(frozen=True)
class RenderOptions:
    """How frames are rendered. Levels are fractions of the sensor's full scale.

    Parameters
    ----------
    bit_depth : int
        8 or 16 (stored as uint8 / uint16, full scale ``2**bit_depth - 1``).
    size : tuple of int (width, height) or None
        Frame size; None keeps the scene camera's. Another size renders the same view at another
        resolution (the camera matrix scaled, see :func:`render_camera`).
    led_diameter_mm : float
        Diameter of each LED's emitting disc.
    led_level : float
        Flat-top signal of a face-on LED, fraction of full scale (above 1 saturates).
    led_level_spread : float
        Relative std of the LEDs' brightness (drawn per LED per frame).
    beam_exponent : float
        Radiance falls as ``cos(view angle) ** beam_exponent`` (0: Lambertian).
    psf_sigma_px : float
        Std of the Gaussian point-spread function, px.
    supersample : int
        Sub-samples per pixel side for the pixel integration.
    background : float
        Background level at the image centre, fraction of full scale.
    background_gradient : tuple of float (gx, gy)
        Background change from the left to the right edge and from the top to the bottom edge.
    full_well : float
        Electrons at full scale.
    read_noise_e : float
        Read-noise std, electrons.
    exact_poisson : bool
        Draw Poisson shot noise on the whole frame, not only near the spots.
    occlude_prob : float
        Probability that each LED is hidden in a frame (on top of the scene's own unseen LEDs).
    reflections : int
        Per frame: dim LED-like ghosts beside random LEDs (20-50 % of the LED's level, 0.6-1
        of its size, 0-3 radii clear of it).
    second_lights : int
        Per frame: LED-like lights of 0.6-1.5 LED diameters anywhere in the frame.
    hot_pixels : int
        Per frame: single pixels at 50-100 % of full scale.
    prnu : float
        Pixel response non-uniformity: relative std of each pixel's gain (a fixed pattern of
        the sensor, the same in every frame of a session).
    led_depth_mm : float
        A real LED's apparent emitting centre moves with the viewing angle (its die lies under
        a window): the spot is drawn about the LED centre moved by this times sin(view angle)
        towards the camera, in the LED plane
        (:func:`lightpen.model.led_image.emitting_centres`). The saved truth stays the LED
        centre; the target file's ``led_depth`` declares this to detection.
    centre_jitter_px : float
        Std (px, per image axis) of a random displacement of each drawn spot, per LED and frame:
        what non-uniform emission and the optics add to the centring error of real LED images
        (about 0.02-0.05 px, the paper assumes 0.05 px), beyond the photon noise rendered here.
    """

    bit_depth: int = 8
    size: tuple | None = None
    led_diameter_mm: float = 5.0
    led_level: float = 0.6
    led_level_spread: float = 0.0
    beam_exponent: float = 0.0
    psf_sigma_px: float = 1.0
    supersample: int = 4
    background: float = 0.03
    background_gradient: tuple = (0.01, 0.0)
    full_well: float = 10000.0
    read_noise_e: float = 10.0
    exact_poisson: bool = False
    occlude_prob: float = 0.0
    reflections: int = 0
    second_lights: int = 0
    hot_pixels: int = 0
    prnu: float = 0.0
    led_depth_mm: float = 0.0
    centre_jitter_px: float = 0.0

    def __post_init__(self):
        if self.bit_depth not in (8, 16):
            raise InputError(f"bit_depth must be 8 or 16, got {self.bit_depth!r}", "render")
        positive = ("led_diameter_mm", "psf_sigma_px", "full_well")
        for name in positive:
            if not float(getattr(self, name)) > 0:
                raise InputError(f"{name} must be positive", "render")
        for name in (
            "led_level", "led_level_spread", "beam_exponent", "background", "prnu",
            "led_depth_mm", "centre_jitter_px",
        ):  # fmt: skip
            if not float(getattr(self, name)) >= 0:
                raise InputError(f"{name} must be >= 0", "render")
        if not 0 <= self.occlude_prob <= 1:
            raise InputError("occlude_prob must be between 0 and 1", "render")
        if int(self.supersample) < 1:
            raise InputError("supersample must be >= 1", "render")
        for name in ("reflections", "second_lights", "hot_pixels"):
            if int(getattr(self, name)) < 0:
                raise InputError(f"{name} must be >= 0", "render")
        if self.size is not None and (len(self.size) != 2 or min(self.size) < 8):
            raise InputError("size must be (width, height), at least 8 x 8", "render")

    @property
    def max_dn(self) -> int:
        return (1 << self.bit_depth) - 1

    @property
    def gain(self) -> float:
        """Digital numbers per electron."""
        return self.max_dn / self.full_well


def render_camera(camera: Camera, size: tuple | None) -> Camera:
    """The camera of frames rendered at ``size``: same view, pixel grid scaled.

    Pixel centres map as ``u' = s_x (u + 0.5) - 0.5`` (origin at the centre of the top-left
    pixel), so the focal lengths and the principal point scale by the size ratio; distortion
    (in normalized coordinates) is unchanged.
    """
    if size is None or (int(size[0]), int(size[1])) == (camera.width, camera.height):
        return camera
    w, h = int(size[0]), int(size[1])
    sx, sy = w / camera.width, h / camera.height
    K = camera.camera_matrix.copy()
    S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return Camera(S @ K, camera.dist_coeffs, w, h)


def led_ellipses(
    camera: Camera, R: np.ndarray, t: np.ndarray, leds: np.ndarray, radius_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact perspective image of each LED disc: :func:`lightpen.model.led_image.disc_images`.

    Returns (points, centres, maps, cos_view): the projected LED centres (the saved truth), the
    image ellipses' centres, their maps from the unit disc and the view cosines.
    """
    return disc_images(camera, R, t, leds, radius_mm)


def spot_expected(
    centre: np.ndarray,
    ellipse_map: np.ndarray,
    psf_sigma: float,
    supersample: int,
    x0: int,
    y0: int,
    width: int,
    height: int,
) -> np.ndarray:
    """Expected image of a uniform unit-radiance ellipse, blurred and pixel-integrated.

    Parameters
    ----------
    centre : ndarray of shape (2,)
        Ellipse centre, px (full-frame coordinates).
    ellipse_map : ndarray of shape (2, 2)
        Local affine map ``A`` of the unit disc (see :func:`led_ellipses`).
    psf_sigma : float
        Gaussian PSF std, px.
    supersample : int
    x0, y0 : int
        Full-frame coordinates of the window's top-left pixel.
    width, height : int
        Window size, px.

    Returns
    -------
    ndarray of shape (height, width)
        Mean unit radiance over each pixel (1 inside a large disc, 0 far outside).
    """
    s = int(supersample)
    A = np.asarray(ellipse_map, dtype=np.float64)
    M = np.linalg.inv(A)
    # Sub-sample centres of pixel (x, y): x - 0.5 + (j + 0.5) / s; relative to the ellipse centre.
    fx = x0 - 0.5 + (np.arange(width * s) + 0.5) / s - centre[0]
    fy = y0 - 0.5 + (np.arange(height * s) + 0.5) / s - centre[1]
    gx, gy = np.meshgrid(fx, fy)
    wx = M[0, 0] * gx + M[0, 1] * gy
    wy = M[1, 0] * gx + M[1, 1] * gy
    rho = np.sqrt(wx * wx + wy * wy)
    # Anti-aliased edge: signed distance to the ellipse ~ (rho - 1) / |grad rho| (px), through a
    # Gaussian edge profile of std ``aa`` (px). That is a blur by a Gaussian of std ``aa``, so the
    # remaining PSF blur is sqrt(psf_sigma**2 - aa**2); unlike a hard or linear-ramp edge it has no
    # orientation-dependent aliasing on the sub-sample grid (which biased centres by 1e-3 px).
    grx = (M[0, 0] * wx + M[1, 0] * wy) / np.maximum(rho, 1e-12)
    gry = (M[0, 1] * wx + M[1, 1] * wy) / np.maximum(rho, 1e-12)
    dist = (rho - 1.0) / np.maximum(np.hypot(grx, gry), 1e-12)
    aa = min(1.0 / s, 0.7 * psf_sigma)
    cover = ndtr(-dist / aa).astype(np.float32)
    sig = np.sqrt(max(psf_sigma**2 - aa**2, 0.0)) * s
    if sig > 0.05:
        k = 2 * int(np.ceil(4.0 * sig)) + 1
        blurred = cv2.GaussianBlur(cover, (k, k), sig, sigmaY=sig, borderType=cv2.BORDER_CONSTANT)
    else:
        blurred = cover
    return blurred.reshape(height, s, width, s).mean(axis=(1, 3), dtype=np.float64)


def _spot_window(centre, A, sigma, width, height):
    """Integer window (x0, y0, x1, y1) holding the ellipse plus 4 PSF stds, clipped to the frame."""
    half = np.sqrt((A * A).sum(axis=1)) + 4.0 * sigma + 2.0  # bounding box of the ellipse
    x0 = max(int(np.floor(centre[0] - half[0])), 0)
    y0 = max(int(np.floor(centre[1] - half[1])), 0)
    x1 = min(int(np.ceil(centre[0] + half[0])) + 1, width)
    y1 = min(int(np.ceil(centre[1] + half[1])) + 1, height)
    return x0, y0, x1, y1


def electrons_to_dn(electrons: np.ndarray, options: RenderOptions) -> np.ndarray:
    """Quantize electrons to the frame's digital numbers: gain, rounding, saturation."""
    dn = np.asarray(electrons, dtype=np.float32) * np.float32(options.gain)
    dn += np.float32(0.5)  # round half up by truncation, after clipping to [0, full scale]
    np.clip(dn, 0, options.max_dn, out=dn)
    return dn.astype(np.uint8 if options.bit_depth == 8 else np.uint16)


def _background(options: RenderOptions, width: int, height: int) -> np.ndarray:
    fw = options.full_well
    gx, gy = options.background_gradient
    col = (options.background + gx * (np.arange(width) / max(width - 1, 1) - 0.5)) * fw
    row = gy * (np.arange(height) / max(height - 1, 1) - 0.5) * fw
    return np.maximum(np.add.outer(row.astype(np.float32), col.astype(np.float32)), 0.0)


def render_frame(
    camera: Camera,
    R: np.ndarray,
    t: np.ndarray,
    leds: np.ndarray,
    visible: np.ndarray,
    options: RenderOptions,
    rng,
    gain_map: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render one frame of the target at pose (R, t).

    Parameters
    ----------
    camera : Camera
        Camera of the frame (its size is the frame size).
    R : ndarray of shape (3, 3)
    t : ndarray of shape (3,)
        target2camera pose.
    leds : ndarray of shape (N, 3)
        LED centres, target frame, mm.
    visible : ndarray of shape (N,), bool
        LEDs to draw (the others are occluded).
    options : RenderOptions
    rng : Generator
    gain_map : ndarray of shape (height, width), optional
        Each pixel's relative gain (the sensor's PRNU pattern, :func:`prnu_map`).

    Returns
    -------
    image : ndarray of shape (height, width), uint8 or uint16
    points : ndarray of shape (N, 2)
        Projection of the centre of every drawn LED, px; NaN for LEDs not drawn (occluded, behind
        the camera, facing away, or centred outside the frame).
    """
    rng = np.random.default_rng(rng)
    W, H = camera.width, camera.height
    fw = options.full_well
    uv, centres, maps, cos_view = led_ellipses(camera, R, t, leds, 0.5 * options.led_diameter_mm)
    if options.led_depth_mm > 0:  # the apparent emitting centre, moved towards the camera
        moved = emitting_centres(R, t, leds, options.led_depth_mm)
        _, centres, maps, _ = led_ellipses(camera, R, t, moved, 0.5 * options.led_diameter_mm)
    if options.centre_jitter_px > 0:
        centres = centres + options.centre_jitter_px * rng.standard_normal(centres.shape)
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
    drawn = np.asarray(visible, bool) & (cos_view > 0) & inside
    drawn &= rng.random(len(leds)) >= options.occlude_prob
    level = options.led_level * fw * np.clip(cos_view, 0, None) ** options.beam_exponent
    if options.led_level_spread > 0:
        level = level * np.exp(options.led_level_spread * rng.standard_normal(len(leds)))

    # Spots to draw: LEDs first, then distractors (centre, ellipse map, flat-top electrons).
    spots = [(centres[i], maps[i], level[i]) for i in np.flatnonzero(drawn)]
    spots += _distractors(centres[drawn], maps[drawn], level[drawn], options, W, H, rng)

    bg = _background(options, W, H)
    sigma = options.psf_sigma_px
    mu = bg
    windows = []
    for centre, A, lev in spots:
        x0, y0, x1, y1 = _spot_window(centre, A, sigma, W, H)
        if x1 <= x0 or y1 <= y0:
            continue
        prof = spot_expected(centre, A, sigma, options.supersample, x0, y0, x1 - x0, y1 - y0)
        mu[y0:y1, x0:x1] += (lev * prof).astype(np.float32)
        windows.append((x0, y0, x1, y1))

    if gain_map is not None:
        mu = mu * gain_map
    read2 = np.float32(options.read_noise_e**2)
    if options.exact_poisson:
        e = rng.poisson(mu).astype(np.float32)
        e += np.sqrt(read2) * rng.standard_normal((H, W), dtype=np.float32)
    else:
        # One normal draw with the variance of shot plus read noise (one full-frame pass)...
        e = rng.standard_normal((H, W), dtype=np.float32)
        e *= np.sqrt(mu + read2)
        e += mu
        for x0, y0, x1, y1 in windows:  # ...then exact Poisson shot noise where the spots are
            m = mu[y0:y1, x0:x1]
            e[y0:y1, x0:x1] = rng.poisson(m) + np.sqrt(read2) * rng.standard_normal(m.shape)
    image = electrons_to_dn(e, options)
    if options.hot_pixels:
        n = int(options.hot_pixels)
        xs, ys = rng.integers(0, W, n), rng.integers(0, H, n)
        image[ys, xs] = (rng.uniform(0.5, 1.0, n) * options.max_dn).astype(image.dtype)
    points = np.where(drawn[:, None], uv, np.nan)
    return image, points


def _distractors(uv, maps, level, options: RenderOptions, W, H, rng) -> list:
    """Reflections beside LEDs and second lights, clear of the LEDs' spots and of each other
    (a distractor with no free place after 20 draws is left out)."""
    out: list = []
    if len(uv) == 0:
        return out
    radius = np.sqrt(np.abs(np.linalg.det(maps))).mean()  # mean LED radius in the image, px
    gap = 4.0 * options.psf_sigma_px + 2.0
    placed = [(c, radius) for c in uv]

    def free(c, r):
        inside = r + gap <= c[0] < W - r - gap and r + gap <= c[1] < H - r - gap
        return inside and all(np.hypot(*(c - q)) > r + rq + gap for q, rq in placed)

    for _ in range(int(options.reflections)):
        for _attempt in range(20):
            i = rng.integers(len(uv))
            scale = rng.uniform(0.6, 1.0)
            ang = rng.uniform(0, 2 * np.pi)
            dist = (1.0 + scale) * radius + gap + rng.uniform(0.0, 3.0) * radius
            c = uv[i] + dist * np.array([np.cos(ang), np.sin(ang)])
            if free(c, scale * radius):
                out.append((c, scale * maps[i], rng.uniform(0.2, 0.5) * level[i]))
                placed.append((c, scale * radius))
                break
    for _ in range(int(options.second_lights)):
        for _attempt in range(20):
            r = rng.uniform(0.6, 1.5) * radius
            c = np.array([rng.uniform(0, W), rng.uniform(0, H)])
            if free(c, r):
                lev = rng.uniform(0.5, 1.0) * options.led_level * options.full_well
                out.append((c, r * np.eye(2), lev))
                placed.append((c, r))
                break
    return out


def prnu_map(width: int, height: int, prnu: float, seed: int = 0) -> np.ndarray | None:
    """A sensor's fixed pixel-gain pattern: 1 + prnu * N(0, 1) per pixel (None if prnu is 0)."""
    if prnu <= 0:
        return None
    g = np.random.default_rng([seed, 7]).standard_normal((height, width), dtype=np.float32)
    return 1.0 + np.float32(prnu) * g


def render_session(
    session: Session, options: RenderOptions | None = None, rng=None, progress=None
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Render every frame of a simulated session.

    LEDs the scene marks as unseen (outside the image, dropped) are not drawn; ``options``
    may occlude more and add distractors.

    Parameters
    ----------
    session : Session
    options : RenderOptions, optional
    rng : int, Generator or None
    progress : callable, optional
        Called as ``progress(done, total)`` after each frame.

    Returns
    -------
    list of (name, image, true_points)
        ``image`` of shape (height, width), uint8 or uint16; ``true_points`` of shape (N, 2):
        the projected LED centres in the rendered frame's pixels, NaN for LEDs not drawn.
    """
    options = options or RenderOptions()
    rng = np.random.default_rng(rng)
    spec, truth = session.spec, session.truth
    camera = render_camera(spec.real_camera, options.size)
    gain = prnu_map(camera.width, camera.height, options.prnu)
    out = []
    for k, name in enumerate(truth.names):
        visible = np.all(np.isfinite(truth.points[k]), axis=1)
        image, pts = render_frame(
            camera,
            truth.rotations[k],
            truth.translations[k],
            spec.real_leds,
            visible,
            options,
            rng,
            gain,
        )
        out.append((name, image, pts))
        if progress is not None:
            progress(k + 1, len(truth.names))
    return out


def _group_folder(group) -> str:
    return f"group{group}" if group in (1, 2) else "frames"


def leds_outside_image(session: Session) -> dict:
    """The LEDs of each frame whose true centre projects outside the scene camera's image.

    Parameters
    ----------
    session : Session

    Returns
    -------
    dict of str to list of int
        Frame name -> 1-based LED numbers (frames with none are left out).
    """
    out = {}
    for name, inside in zip(session.truth.names, _inside_image(session), strict=True):
        bad = [int(i) + 1 for i in np.flatnonzero(~inside)]
        if bad:
            out[name] = bad
    return out


def leds_dropped(session: Session) -> dict:
    """The LEDs of each frame inside the image but not seen (``drop_prob``: dropped at random).

    Returns
    -------
    dict of str to list of int
        Frame name -> 1-based LED numbers (frames with none are left out).
    """
    out = {}
    seen = np.all(np.isfinite(session.truth.points), axis=2)
    for name, inside, s in zip(session.truth.names, _inside_image(session), seen, strict=True):
        bad = [int(i) + 1 for i in np.flatnonzero(inside & ~s)]
        if bad:
            out[name] = bad
    return out


def _inside_image(session: Session) -> np.ndarray:
    """(K, N) bool: each LED centre's true projection falls inside the scene camera's image
    (from the true poses: an LED dropped at random is not outside)."""
    spec, truth = session.spec, session.truth
    cam = spec.real_camera
    P = np.einsum("kij,nj->kni", truth.rotations, spec.real_leds) + truth.translations[:, None]
    uv = cam.project(P)
    u, v = uv[..., 0], uv[..., 1]
    return (u >= -0.5) & (u <= cam.width - 0.5) & (v >= -0.5) & (v <= cam.height - 0.5)


def write_session_images(
    session: Session,
    folder: str | os.PathLike,
    options: RenderOptions | None = None,
    rng=None,
    fmt: str = "png",
    progress=None,
) -> list[str]:
    """Render a session and write its frames as image files.

    Frames of group 1 go to ``folder/group1/``, group 2 to ``folder/group2/``, ungrouped ones to
    ``folder/frames/``, each named ``<frame name>.<fmt>``. ``folder/images-truth.json`` lists every
    file with the true projected centre of every LED (null where not drawn), and
    ``folder/images-camera.yaml`` is the camera of the rendered frames (the scene's camera unless
    ``options.size`` changes the resolution).

    Parameters
    ----------
    session : Session
    folder : path-like
    options : RenderOptions, optional
    rng : int, Generator or None
    fmt : str
        ``png``, ``tif`` or ``tiff``.
    progress : callable, optional
        ``progress(done, total)`` while rendering.

    Returns
    -------
    list of str
        The image paths written, in frame order.
    """
    fmt = fmt.lower().lstrip(".")
    if fmt not in IMAGE_FORMATS:
        raise InputError(f"image format must be one of {', '.join(IMAGE_FORMATS)}", fmt)
    options = options or RenderOptions()
    folder = os.fspath(folder)
    groups = {f.name: f.group for f in session.frames}
    rendered = render_session(session, options, rng, progress)
    outside, dropped = leds_outside_image(session), leds_dropped(session)
    paths, records = [], []
    for name, image, pts in rendered:
        sub = os.path.join(folder, _group_folder(groups.get(name)))
        os.makedirs(sub, exist_ok=True)
        path = os.path.join(sub, f"{name}.{fmt}")
        write_image(path, image)
        paths.append(path)
        records.append(
            {
                "name": name,
                "group": groups.get(name),
                "file": os.path.relpath(path, folder),
                "points_true": [None if not np.all(np.isfinite(p)) else p.tolist() for p in pts],
                "outside_image": outside.get(name, []),
                "dropped": dropped.get(name, []),
            }
        )
    camera = render_camera(session.spec.camera, options.size)
    save_camera(camera, os.path.join(folder, "images-camera.yaml"))
    write_json(
        os.path.join(folder, "images-truth.json"),
        {
            "note": "points_true: projection of each LED centre, px (origin at the centre of "
            "the top-left pixel); null where the LED was not drawn; outside_image: the LEDs "
            "(1-based) whose centre projects outside the image; dropped: those inside it left "
            "out at random (drop_prob)",
            "bit_depth": options.bit_depth,
            "width": camera.width,
            "height": camera.height,
            "frames": records,
        },
    )
    return paths
