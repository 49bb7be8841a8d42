"""Simulated fixture sessions: one pivot a fixture point, the stylus leaning a different way at
each, the contact fixed or sliding, with their truth.

A session at point i: the stylus's mean orientation ``L_i`` leans ``lean_deg`` from the base
orientation towards an azimuth of its own; about it the stylus sweeps a smooth two-axis tilt of
``tilt_deg`` and a spin about its axis, as a hand does (consecutive poses about a degree apart).
The contact sits at the fixture's point ``c_i = R_f (x_i + e_i) + t_f`` (``e_i``: the fixture's
own error, ``point_std`` per coordinate) and, with ``slide_mm_per_rad`` = s, slides about it with
the stylus's axis: ``c_ik = c_i + s (R_k d - mean_k R_k d)`` (d: the axis, unit, marker frame).
A pivot fit takes that for a tip ``s`` mm shorter along the axis, with the same residuals; the
mean contact stays at ``c_i``.

- :func:`simulate_tracker_fixture`: marker2tracker poses with AR(1) tracker noise on the tip's
  position (``noise_mm`` std per axis, ``rho`` lag-1 correlation, as real recordings show);
- :func:`simulate_light_pen_fixture`: light-pen frames (the paper's camera and target at the
  paper experiment's distance, 0.05 px image noise) of the same motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import Camera
from ..errors import InputError
from ..fixtures import Fixture, parse_fixture
from ..observations import Frame
from ..session_poses import paper_base_rotation
from ..target import Target, builtin_target
from .scene import paper_camera

__all__ = [
    "FIXTURE_PRESETS",
    "fixture_preset",
    "FixtureTruth",
    "simulate_tracker_fixture",
    "simulate_light_pen_fixture",
    "LIGHT_PEN_TIP",
]

FIXTURE_PRESETS = {
    "plate": """
name: plate of four cones
points: {C1: [0, 0, 0], C2: [80, 0, 0], C3: [0, 60, 0], C4: [80, 60, 6]}
point_std: 0.01
""",
    "phantom": """
name: phantom of eight landmarks (the fCal 2.0's)
points:
  L1: [104.3, 5.0, 20.0]
  L2: [104.3, 45.0, 20.0]
  L3: [104.3, 45.0, 0.0]
  L4: [104.3, -5.0, 0.0]
  L5: [-34.3, 45.0, 15.0]
  L6: [-34.3, -5.0, 20.0]
  L7: [-34.3, -5.0, 0.0]
  L8: [-34.3, 45.0, 0.0]
point_std: 0.02
""",
    "scale-bar": """
name: scale bar in six positions
distances:
  - [A1, B1, 120.0]
  - [A2, B2, 120.0]
  - [A3, B3, 120.0]
  - [A4, B4, 120.0]
  - [A5, B5, 120.0]
  - [A6, B6, 120.0]
distance_std: 0.005
""",
}
# where the scale bar's cones sit in each position (the fixture frame of the simulation): along
# x, y, z and three diagonals, mm
_DIRECTIONS = (
    np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1]])
    / (np.array([1, 1, 1, 2, 2, 2]) ** 0.5)[:, None]
)
_BAR = {f"A{k + 1}": 10.0 * np.array([k % 2, k // 2, 0]) for k in range(6)}
_BAR.update({f"B{k + 1}": _BAR[f"A{k + 1}"] + 120.0 * d for k, d in enumerate(_DIRECTIONS)})
LIGHT_PEN_TIP = np.array([-1.0, -1.0, -1.0])  # the paper's simulated tip error, target frame


def fixture_preset(name: str) -> Fixture:
    """A simulated fixture: ``plate``, ``phantom`` or ``scale-bar``."""
    if name not in FIXTURE_PRESETS:
        raise InputError(
            f"unknown fixture {name!r}; known: {', '.join(sorted(FIXTURE_PRESETS))}", "--fixture"
        )
    return parse_fixture(FIXTURE_PRESETS[name], f"<fixture {name}>")


def _positions(fixture: Fixture) -> np.ndarray:
    if fixture.points is not None:
        return fixture.points
    return np.array([_BAR[n] for n in fixture.names], dtype=np.float64)


@dataclass(frozen=True)
class FixtureTruth:
    """The truth of simulated fixture sessions.

    Parameters
    ----------
    tip : ndarray of shape (3,)
        marker (target) frame, mm.
    fixture_rotation, fixture_translation : ndarray of shape (3, 3), (3,)
        fixture2tracker (fixture2camera).
    contacts : dict of str to ndarray of shape (3,)
        Each point's mean contact, tracker frame, mm (the fixture's point with its own error).
    slide_mm_per_rad : float
    axis : ndarray of shape (3,)
        The stylus's axis, unit, marker frame.
    poses : dict of str to (ndarray (n, 3, 3), ndarray (n, 3)) or None
        Light-pen sessions: each point's true target2camera poses (to render its images).
    """

    tip: np.ndarray
    fixture_rotation: np.ndarray
    fixture_translation: np.ndarray
    contacts: dict
    slide_mm_per_rad: float
    axis: np.ndarray
    poses: dict | None = None

    def to_json(self) -> dict:
        return {
            "format": "lightpen-fixture-truth",
            "tip": self.tip.tolist(),
            "fixture2tracker_R": self.fixture_rotation.tolist(),
            "fixture2tracker_t": self.fixture_translation.tolist(),
            "contacts": {k: v.tolist() for k, v in self.contacts.items()},
            "slide_mm_per_rad": self.slide_mm_per_rad,
            "stylus_axis": self.axis.tolist(),
        }


def _lean_frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit axis and two unit directions across it (marker frame): the azimuth's 0 and 90."""
    a = axis / np.linalg.norm(axis)
    e1 = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return a, e1, np.cross(a, e1)


def _azimuths(fixture: Fixture, base: Rotation, axis: np.ndarray, Rf, offset: float) -> dict:
    """The azimuth of the stylus's lean at each point, by name.

    A points fixture: evenly spread from ``offset``. A distances fixture (a bar in several
    positions): at the two cones of each position the stylus leans along the bar, the marker
    away from the other cone (outward at both ends), so that the two mean contacts move apart
    with the tip's length (an along-stylus error changes each length by ``2 sin(lean)`` times
    the bar's share across the stylus); the same lean at both would hide it. A bar of unknown
    length (``invariant``) cannot tell that change from its length: there every other position
    leans the same way at both cones, and the tip's length is the contrast between the two.
    """
    names = fixture.names
    if fixture.pairs is None:
        return {n: offset + 2.0 * np.pi * i / len(names) for i, n in enumerate(names)}
    a, e1, e2 = _lean_frame(axis)
    x = _positions(fixture)
    out: dict = {}
    for k, (i, j) in enumerate(fixture.pairs):
        u = base.inv().apply(Rf @ (x[j] - x[i]))  # from A to B, marker frame
        w = np.cross(a, u - (u @ a) * a)  # the lean that tilts the axis towards u
        az = float(np.arctan2(w @ e2, w @ e1)) if np.linalg.norm(w) > 1e-9 else offset
        out.setdefault(names[i], az)  # at A the axis towards B: the marker away from it
        out.setdefault(names[j], az if fixture.invariant and k % 2 else az + np.pi)
    return out


def _orientations(rng, base: Rotation, axis: np.ndarray, n: int, lean_deg, azimuth, tilt_deg):
    """Rotations (n, 3, 3): a lean of its own, a smooth two-axis tilt and a spin about ``axis``."""
    a, e1, e2 = _lean_frame(axis)
    lean = np.radians(lean_deg) * (np.cos(azimuth) * e1 + np.sin(azimuth) * e2)
    s = np.linspace(0.0, 2.0 * np.pi, n) + rng.uniform(0.0, 2.0 * np.pi)
    phase = rng.uniform(0.0, 2.0 * np.pi)
    tilt = np.radians(tilt_deg)
    w = (
        tilt * np.sin(s)[:, None] * e1
        + tilt * np.sin(2.0 * s + phase)[:, None] * e2
        + 0.5 * tilt * np.sin(3.0 * s)[:, None] * a
    )
    return (base * Rotation.from_rotvec(lean) * Rotation.from_rotvec(w)).as_matrix()


def _ar1(rng, n: int, std: float, rho: float) -> np.ndarray:
    white = rng.normal(0.0, std, size=(n, 3))
    out = np.empty_like(white)
    out[0] = white[0]
    for k in range(1, n):
        out[k] = rho * out[k - 1] + np.sqrt(1.0 - rho**2) * white[k]
    return out


def _contacts(rng, fixture: Fixture, Rf, tf, point_error: bool) -> dict:
    x = _positions(fixture)
    if point_error and fixture.point_std is not None:
        x = x + rng.normal(size=x.shape) * fixture.point_std[:, None]
    if point_error and fixture.length_std is not None:  # each cone of a bar off its length
        x = x + rng.normal(size=x.shape) * (fixture.length_std.max() / np.sqrt(6.0))
    return {n: Rf @ xi + tf for n, xi in zip(fixture.names, x)}


def _session_poses(rng, base, axis, tip, contact, n, lean_deg, azimuth, tilt_deg, slide):
    R = _orientations(rng, base, axis, n, lean_deg, azimuth, tilt_deg)
    u = np.einsum("kij,j->ki", R, axis)
    c = contact + slide * (u - u.mean(axis=0))
    return R, c - np.einsum("kij,j->ki", R, tip)


def simulate_tracker_fixture(
    fixture: Fixture, rng=None, *, n_poses: int = 90, lean_deg: float = 20.0,
    tilt_deg: float = 12.0, slide_mm_per_rad: float = 0.0, noise_mm: float = 0.1,
    rho: float = 0.9, tip=None, point_error: bool = True,
) -> tuple[dict, FixtureTruth]:  # fmt: skip
    """Tracker sessions on every point of ``fixture`` (module docstring).

    Parameters
    ----------
    fixture : Fixture
    rng : None, int or Generator
    n_poses : int
        Poses a session.
    lean_deg, tilt_deg : float
        The stylus's lean at each point (a different azimuth each) and its tilt about it.
    slide_mm_per_rad : float
    noise_mm, rho : float
        Tracker noise on the tip position: std per axis, mm, and lag-1 correlation.
    tip : ndarray of shape (3,), optional
        The stylus's tip, marker frame (default a 160 mm stylus like LSQRRecipes' pointer).
    point_error : bool
        Move each point by the fixture's declared std (the fixture as made, not as drawn).

    Returns
    -------
    sessions : dict of str to (ndarray (n, 3, 3), ndarray (n, 3))
        marker2tracker rotations and translations, by point name.
    truth : FixtureTruth
    """
    rng = np.random.default_rng(rng)
    p = np.array([-17.8, 1.1, -156.9]) if tip is None else np.asarray(tip, dtype=np.float64)
    axis = p / np.linalg.norm(p)
    base = Rotation.from_euler("xyz", [170.0, 10.0, 40.0], degrees=True)
    Rf = Rotation.random(random_state=rng).as_matrix()
    tf = np.array([150.0, -60.0, -1040.0])
    contacts = _contacts(rng, fixture, Rf, tf, point_error)
    sessions = {}
    azimuths = _azimuths(fixture, base, axis, Rf, rng.uniform(0.0, 2.0 * np.pi))
    for name in fixture.names:
        R, t = _session_poses(
            rng, base, axis, p, contacts[name], n_poses, lean_deg, azimuths[name], tilt_deg,
            slide_mm_per_rad,
        )  # fmt: skip
        sessions[name] = (R, t + _ar1(rng, n_poses, noise_mm, rho))
    return sessions, FixtureTruth(p, Rf, tf, contacts, slide_mm_per_rad, axis)


def simulate_light_pen_fixture(
    fixture: Fixture, rng=None, *, n_frames: int = 24, lean_deg: float = 12.0,
    tilt_deg: float = 15.0, slide_mm_per_rad: float = 0.0, pixel_noise: float = 0.05,
    camera: Camera | None = None, target: Target | None = None, point_error: bool = True,
) -> tuple[Camera, Target, dict, FixtureTruth]:  # fmt: skip
    """Light-pen sessions on every point of ``fixture``: the paper's camera and target
    (tip ``LIGHT_PEN_TIP``), the fixture near the paper experiment's pivot (1930 mm).

    Returns
    -------
    camera : Camera
    target : Target
        The target file (nominal tip at the origin).
    sessions : dict of str to list of Frame
    truth : FixtureTruth
    """
    rng = np.random.default_rng(rng)
    cam = camera or paper_camera()
    tgt = target or builtin_target("paper-table1")
    p = LIGHT_PEN_TIP
    axis = p - tgt.leds.mean(axis=0)
    axis /= np.linalg.norm(axis)
    base = Rotation.from_matrix(paper_base_rotation())
    x = _positions(fixture)
    Rf = Rotation.from_euler("xyz", rng.uniform(-20.0, 20.0, 3), degrees=True).as_matrix()
    tf = np.array([-16.0, 280.0, 1930.0]) - Rf @ x.mean(axis=0)
    contacts = _contacts(rng, fixture, Rf, tf, point_error)
    sessions, poses = {}, {}
    azimuths = _azimuths(fixture, base, axis, Rf, rng.uniform(0.0, 2.0 * np.pi))
    for name in fixture.names:
        R, t = poses[name] = _session_poses(
            rng, base, axis, p, contacts[name], n_frames, lean_deg, azimuths[name], tilt_deg,
            slide_mm_per_rad,
        )  # fmt: skip
        P = np.einsum("kij,nj->kni", R, tgt.leds) + t[:, None, :]
        uv = cam.project(P)
        seen = (uv[..., 0] >= -0.5) & (uv[..., 0] <= cam.width - 0.5)
        seen &= (uv[..., 1] >= -0.5) & (uv[..., 1] <= cam.height - 0.5)
        uv = uv + pixel_noise * rng.standard_normal(uv.shape)
        uv[~seen] = np.nan
        sessions[name] = [Frame(f"{name}-{k:02d}", uv[k]) for k in range(n_frames)]
    return cam, tgt, sessions, FixtureTruth(p, Rf, tf, contacts, slide_mm_per_rad, axis, poses)
