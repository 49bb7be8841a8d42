"""A simulated light pen for the console: rendered frames of the paper's target, in real time.

The scene is the paper's experiment (:func:`lightpen.simulate.scene.paper_camera`, 2048 x 2560
px, the Table 1 target with the paper's calibrated tip as the true tip, its cone at
(-16.3, 280.0, 1931.7) mm). Two scripts, switched at run time with :meth:`SimulatedPen.set_mode`:

* ``measure``: the tip rests on the corners of a 60 mm square (tilted by 30 deg about the camera
  x axis, so that it runs in depth too) for ``rest_s`` seconds each while the hand pivots the pen
  slowly about the tip, then moves to the next corner in ``transit_s`` seconds, lifted towards
  the camera on the way;
* ``pivot``: the tip rests in the cone and the hand circles the pen about it, the in-plane
  rotation gamma swinging between -28 and 28 deg and the tilt beta between 0 and 30 deg (the
  ranges of the paper's two groups) out of step, with a little wobble.

By default the pen is a real one, as ``lightpen demo``'s: its LEDs 0.02 mm off the target file, the
camera's intrinsics off by a calibration's error (both declared in the files), LED centres that move
with the view, 0.04 px centring jitter and 1 % pixel non-uniformity
(:data:`lightpen.simulate.imperfect.REALISTIC` and ``REALISTIC_RENDERING``); ``ideal=True`` renders
a perfect pen (the files exact, photon and read noise only).

Frames are rendered with :mod:`lightpen.simulate.render`'s LED model (the exact perspective image
of each 5 mm disc, blurred, pixel-integrated, with Poisson shot noise and read noise), but the
noisy background of a full frame, which costs 100-150 ms to draw, is drawn once for a few frames
and reused: each frame costs a copy and the LED windows (a few ms), so the pen runs at a camera's
rate. All randomness comes from ``seed``.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..geometry import rot_y, rot_z
from ..measuring.sources import SourceFrame
from ..model.led_image import emitting_centres
from ..session_poses import paper_base_rotation
from ..target import Target, builtin_target
from .imperfect import REALISTIC, REALISTIC_RENDERING, Imperfections, imperfect_files
from .render import RenderOptions, electrons_to_dn, led_ellipses, prnu_map, spot_expected
from .scene import paper_camera
from .touches import square_corners

__all__ = ["PenScene", "SimulatedPen", "MODES"]

MODES = ("measure", "pivot")


@dataclass(frozen=True)
class PenScene:
    """The simulated world.

    Parameters
    ----------
    camera : Camera
        The camera file's.
    target : Target
        The pen as its file gives it (nominal tip).
    true_tip : ndarray of shape (3,)
        The real tip, target frame, mm.
    cone : ndarray of shape (3,)
        The pivot cone's centre, camera frame, mm.
    points : ndarray of shape (P, 3)
        The points the pen touches in ``measure`` mode, camera frame, mm.
    lamps : tuple of (u, v, radius_px)
        Lights in the room that look like LEDs (detection finds them, identification must
        leave them out), image px.
    true_leds : ndarray of shape (N, 3), optional
        The real LED layout, target frame, mm (None: the file's).
    true_camera : Camera, optional
        The real camera (None: the file's).
    label : str
        What pen this is, for the console's page: ``ideal`` or ``real (...)``.
    """

    camera: Camera
    target: Target
    true_tip: np.ndarray
    cone: np.ndarray
    points: np.ndarray
    lamps: tuple = ()
    true_leds: np.ndarray | None = None
    true_camera: Camera | None = None
    label: str = "ideal (LEDs and camera exactly as their files, photon and read noise only)"

    @classmethod
    def paper(cls) -> PenScene:
        """The paper's experiment (Section 4, Table 2)."""
        return cls(
            camera=paper_camera(),
            target=builtin_target("paper-table1"),
            true_tip=np.array([-19.271, -0.234, -0.967]),
            cone=np.array([-16.319, 280.036, 1931.738]),
            points=square_corners(np.array([-16.0, 262.0, 1900.0]), 60.0, tilt_deg=30.0),
            lamps=((1620.0, 760.0, 9.0),),
        )

    def real(self, imperfections: Imperfections = REALISTIC, rng=None) -> PenScene:
        """This scene with a real pen: layout and camera drawn off the files as ``demo`` does.

        Parameters
        ----------
        imperfections : Imperfections
            Default :data:`lightpen.simulate.imperfect.REALISTIC`.
        rng : int, Generator or None

        Returns
        -------
        PenScene
            The files carry the declared std; ``true_leds`` and ``true_camera`` the real ones.
        """
        target, camera, leds, real_camera = imperfect_files(
            self.target, self.camera, imperfections, rng
        )
        imp = imperfections
        label = (
            f"real (LEDs {imp.led_error_mm:g} mm off the target file, intrinsics off by a "
            f"calibration's error: f {100 * imp.focal_error:g} %, centre {imp.centre_error_px:g}"
            " px; LED centres that move with the view, their depth in the target file, "
            f"{REALISTIC_RENDERING['centre_jitter_px']:g} px centring noise, "
            f"{100 * REALISTIC_RENDERING['prnu']:g} % pixel non-uniformity)"
        )
        return dataclasses.replace(
            self, target=target, camera=camera, true_leds=leds, true_camera=real_camera,
            label=label,
        )  # fmt: skip

    @property
    def real_leds(self) -> np.ndarray:
        """ndarray of shape (N, 3): the LEDs as they are (the file's for an ideal pen)."""
        return self.target.leds if self.true_leds is None else self.true_leds

    @property
    def real_camera(self) -> Camera:
        """The camera as it is (the file's for an ideal pen)."""
        return self.camera if self.true_camera is None else self.true_camera

    @property
    def calibrated_target(self) -> Target:
        """The pen with its true tip: what a perfect calibration gives."""
        return self.target.with_tip(self.true_tip)


class SimulatedPen:
    """A frame source (as :mod:`lightpen.measuring.sources`) of the simulated pen.

    Iterating yields :class:`~lightpen.measuring.sources.SourceFrame` records named
    ``sim-000000``, ... at ``rate_hz`` frames a second of wall-clock time (``realtime=False``:
    as fast as they render), until ``max_frames`` or :meth:`close`.

    Parameters
    ----------
    scene : PenScene, optional
        Default :meth:`PenScene.paper`, made a real pen (:meth:`PenScene.real`, drawn from
        ``seed``) unless ``ideal``.
    rate_hz : float
    seed : int
    realtime : bool
    max_frames : int, optional
    mode : str
        ``measure`` or ``pivot`` (see the module docstring).
    rest_s, transit_s : float
        Seconds on each point and between points (``measure``).
    backgrounds : int
        Distinct noisy backgrounds drawn at the start and cycled through.
    render : RenderOptions, optional
        Unless ``ideal``, a real pen's LED images (``REALISTIC_RENDERING``) replace its fields
        of the same names. Its ``led_depth_mm`` goes into the scene's target file
        (``led_depth``), as a real pen's file would declare it.
    ideal : bool
        A perfect pen: the scene as given and ``render`` as given.
    """

    kind = "simulated"
    live = True

    def __init__(
        self,
        scene: PenScene | None = None,
        rate_hz: float = 10.0,
        seed: int = 0,
        realtime: bool = True,
        max_frames: int | None = None,
        mode: str = "measure",
        rest_s: float = 4.0,
        transit_s: float = 1.5,
        backgrounds: int = 3,
        render: RenderOptions | None = None,
        ideal: bool = False,
    ):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
        self.ideal = bool(ideal)
        if scene is None:
            scene = PenScene.paper()
            scene = scene if ideal else scene.real(REALISTIC, np.random.default_rng([seed, 2]))
        self.scene = scene
        self.rate_hz = float(rate_hz)
        self.realtime = bool(realtime)
        self.max_frames = max_frames
        self.rest_s, self.transit_s = float(rest_s), float(transit_s)
        self.options = render or RenderOptions()
        if not ideal:
            self.options = dataclasses.replace(self.options, **REALISTIC_RENDERING)
        if self.scene.target.led_depth_mm != self.options.led_depth_mm:  # the file says it
            target = dataclasses.replace(self.scene.target, led_depth_mm=self.options.led_depth_mm)
            self.scene = dataclasses.replace(self.scene, target=target)
        self.description = f"simulated pen: {self.scene.label}, {self.rate_hz:g} frames/s"
        self._rng = np.random.default_rng(seed)
        self._mode = mode
        self._mode_start = 0
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self.frames_made = 0
        self.last_tip: np.ndarray | None = None  # true tip of the last frame, camera frame
        self.last_points: np.ndarray | None = None  # (N, 2) its true LED centres, px; NaN: unseen
        cam = self.scene.real_camera
        self._gain = prnu_map(cam.width, cam.height, self.options.prnu, seed)
        self._bg_mean = self._background(cam.width, cam.height)
        read2 = self.options.read_noise_e**2
        self._backgrounds = []
        for _ in range(max(1, int(backgrounds))):
            e = self._rng.standard_normal(self._bg_mean.shape, dtype=np.float32)
            e *= np.sqrt(self._bg_mean + np.float32(read2))
            e += self._bg_mean
            self._backgrounds.append(electrons_to_dn(e, self.options))
        n = len(self.scene.points)
        self._phase = self._rng.uniform(0, 2 * np.pi, (n, 2))
        self._base_angles = np.column_stack(
            [self._rng.uniform(-15, 15, n), self._rng.uniform(5, 20, n)]
        )

    # -- control ------------------------------------------------------------------------------

    @property
    def mode(self) -> str:
        return self._mode

    def set_mode(self, mode: str) -> None:
        """Switch script (``measure`` or ``pivot``); the new one starts from its beginning."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        with self._lock:
            if mode != self._mode:
                self._mode = mode
                self._mode_start = self.frames_made

    def close(self) -> None:
        self._closed.set()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the scripts --------------------------------------------------------------------------

    def pose(self, mode: str, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The true pose at ``t`` seconds into a script: (R, tip in the camera frame)."""
        Rb = paper_base_rotation()
        if mode == "pivot":
            gamma, beta = self._pivot_angles(t)
            tip = self.scene.cone
        else:
            tip, gamma, beta = self._measure_pose(t)
        R = Rb @ rot_z(np.deg2rad(gamma)) @ rot_y(np.deg2rad(beta))
        return R, tip

    def _pivot_angles(self, t: float) -> tuple[float, float]:
        # The hand circles the pen about its tip: the in-plane angle and the tilt swing out of
        # step (periods 8 s and 5.3 s), so both are covered within seconds, as in a session
        # of the paper's two groups.
        wob = 0.7 * np.sin(2 * np.pi * t / 1.7)
        gamma = 28.0 * np.sin(2 * np.pi * t / 8.0)
        beta = 15.0 - 15.0 * np.cos(2 * np.pi * t / 5.3)
        return gamma + wob, beta + 0.5 * wob

    def _measure_pose(self, t: float) -> tuple[np.ndarray, float, float]:
        pts = self.scene.points
        n = len(pts)
        seg = self.rest_s + self.transit_s
        k = int(t // seg)
        u = t - k * seg
        i, j = k % n, (k + 1) % n
        gi, bi = self._angles_at(i, t)
        if u < self.rest_s:
            return pts[i], gi, bi
        f = (u - self.rest_s) / self.transit_s
        s = 0.5 - 0.5 * np.cos(np.pi * f)  # smooth start and stop
        gj, bj = self._angles_at(j, t)
        tip = pts[i] + s * (pts[j] - pts[i]) + np.array([0.0, 0.0, -25.0 * np.sin(np.pi * s)])
        return tip, gi + s * (gj - gi), bi + s * (bj - bi)

    def _angles_at(self, i: int, t: float) -> tuple[float, float]:
        g0, b0 = self._base_angles[i]
        pg, pb = self._phase[i]
        return g0 + 6.0 * np.sin(2 * np.pi * t / 5.0 + pg), b0 + 4.0 * np.sin(
            2 * np.pi * t / 3.7 + pb
        )

    # -- rendering ----------------------------------------------------------------------------

    def _background(self, width: int, height: int) -> np.ndarray:
        o = self.options
        gx, gy = o.background_gradient
        col = (o.background + gx * (np.arange(width) / max(width - 1, 1) - 0.5)) * o.full_well
        row = gy * (np.arange(height) / max(height - 1, 1) - 0.5) * o.full_well
        bg = np.maximum(np.add.outer(row, col), 0.0).astype(np.float32)
        return bg if self._gain is None else bg * self._gain

    def render(self, R: np.ndarray, tip: np.ndarray, index: int = 0) -> np.ndarray:
        """One frame of the pen at rotation R with its true tip at ``tip`` (camera frame).

        Sets :attr:`last_points`, the projections of the real LED centres by the real camera
        (NaN: not drawn), the truth the pose model needs (as :func:`render_frame`'s points).
        """
        o, cam, leds = self.options, self.scene.real_camera, self.scene.real_leds
        t = tip - R @ self.scene.true_tip
        image = self._backgrounds[index % len(self._backgrounds)].copy()
        uv, centres, maps, cos_view = led_ellipses(cam, R, t, leds, 0.5 * o.led_diameter_mm)
        if o.led_depth_mm > 0:  # the emitting centre moves towards the camera (as render's)
            moved = emitting_centres(R, t, leds, o.led_depth_mm)
            _, centres, maps, _ = led_ellipses(cam, R, t, moved, 0.5 * o.led_diameter_mm)
        if o.centre_jitter_px > 0:
            centres = centres + o.centre_jitter_px * self._rng.standard_normal(centres.shape)
        W, H = cam.width, cam.height
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5)
        inside &= (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
        self.last_points = np.full((len(leds), 2), np.nan)
        for i in range(len(leds)):
            if cos_view[i] <= 0 or not inside[i]:
                continue
            self.last_points[i] = uv[i]
            level = o.led_level * o.full_well * max(cos_view[i], 0.0) ** o.beam_exponent
            self._spot(image, centres[i], maps[i], level)
        for u, v, r in self.scene.lamps:
            self._spot(image, np.array([u, v]), r * np.eye(2), 0.5 * o.led_level * o.full_well)
        return image

    def _spot(self, image: np.ndarray, c: np.ndarray, A: np.ndarray, level: float) -> None:
        o = self.options
        H, W = image.shape
        half = np.sqrt((A * A).sum(axis=1)) + 4.0 * o.psf_sigma_px + 2.0
        x0, y0 = max(int(np.floor(c[0] - half[0])), 0), max(int(np.floor(c[1] - half[1])), 0)
        x1 = min(int(np.ceil(c[0] + half[0])) + 1, W)
        y1 = min(int(np.ceil(c[1] + half[1])) + 1, H)
        if x1 <= x0 or y1 <= y0:
            return
        prof = spot_expected(c, A, o.psf_sigma_px, o.supersample, x0, y0, x1 - x0, y1 - y0)
        signal = level * prof
        if self._gain is not None:  # the background carries the gain already
            signal = signal * self._gain[y0:y1, x0:x1]
        mu = self._bg_mean[y0:y1, x0:x1] + signal
        e = self._rng.poisson(mu).astype(np.float32)
        e += np.float32(o.read_noise_e) * self._rng.standard_normal(mu.shape, dtype=np.float32)
        image[y0:y1, x0:x1] = electrons_to_dn(e, o)

    def __iter__(self) -> Iterator[SourceFrame]:
        period = 1.0 / self.rate_hz
        next_time = time.monotonic()
        while not self._closed.is_set():
            if self.max_frames is not None and self.frames_made >= self.max_frames:
                return
            with self._lock:
                mode, k = self._mode, self.frames_made - self._mode_start
            R, tip = self.pose(mode, k * period)
            image = self.render(R, tip, self.frames_made)
            self.last_tip = tip
            name = f"sim-{self.frames_made:06d}"
            self.frames_made += 1
            if self.realtime:
                next_time += period
                delay = next_time - time.monotonic()
                if delay > 0:
                    if self._closed.wait(delay):
                        return
                else:
                    next_time = time.monotonic()  # fell behind: do not try to catch up
            yield SourceFrame(name, image)
