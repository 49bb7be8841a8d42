"""Camera model: intrinsics, OpenCV distortion, file I/O, undistortion and projection.

Files are OpenCV FileStorage YAML exactly as OpenCV's calibration writes them (keys
``camera_matrix``, ``distortion_coefficients``, ``image_width``, ``image_height``), or the same keys
in plain JSON. Image points are pixels with the origin at the centre of the top-left pixel; the
camera frame is OpenCV's (x right, y down, z along the optical axis).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field

import cv2
import numpy as np

from .errors import InputError, _not_a_number, _short, check_array, is_number
from .fileio import (
    atomic_write_text,
    atomic_write_with,
    check_input_file,
    parse_json,
    parse_yaml,
    read_text,
)

__all__ = ["Camera", "load_camera", "save_camera", "check_camera_matrix"]

_DIST_LENGTHS = (0, 4, 5, 8, 12)


@dataclass(frozen=True)
class Camera:
    """A calibrated pinhole camera with OpenCV's distortion model.

    Parameters
    ----------
    camera_matrix : ndarray of shape (3, 3)
        Intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    dist_coeffs : ndarray of shape (M,)
        OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4]]])``,
        M in {0, 4, 5, 8, 12}.
    width, height : int
        Image size in pixels.
    intrinsics_std : ndarray of shape (M,) or None
        Standard uncertainty of the intrinsics from their calibration, in OpenCV's
        ``calibrateCameraExtended`` order (fx, fy, cx, cy, k1, k2, p1, p2, k3, ...; px and
        unitless), M >= 4; the file's ``intrinsics_std``. Propagated into the tip's uncertainty
        budget (as independent inputs). None: not declared (treated as exact).
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray = field(default_factory=lambda: np.zeros(5))
    width: int = 2560
    height: int = 2048
    intrinsics_std: np.ndarray | None = None

    def __post_init__(self):
        K = check_camera_matrix(self.camera_matrix)
        d = check_dist_coeffs(self.dist_coeffs)
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise InputError(
                f"image size must be positive, got {self.width} x {self.height}", "camera"
            )
        object.__setattr__(self, "camera_matrix", K)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if self.intrinsics_std is not None:
            std = check_array(np.ravel(self.intrinsics_std), "intrinsics_std", (None,))
            if std.size < 4 or np.any(std < 0):
                raise InputError(
                    "intrinsics_std must hold at least 4 numbers >= 0 (fx, fy, cx, cy, k1, ...), "
                    f"got {std.size}",
                    "camera",
                )
            object.__setattr__(self, "intrinsics_std", std)

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist_coeffs != 0))

    def _dist12(self) -> np.ndarray:
        d = np.zeros(12)
        d[: self.dist_coeffs.size] = self.dist_coeffs
        return d

    def normalize(self, points: np.ndarray) -> np.ndarray:
        """Undistort raw image points to normalized image coordinates.

        Parameters
        ----------
        points : ndarray of shape (N, 2)
            Raw pixel coordinates.

        Returns
        -------
        ndarray of shape (N, 2)
            Ideal normalized coordinates ``(X/Z, Y/Z)``.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
        if pts.shape[0] == 0:
            return np.zeros((0, 2))
        if not self.has_distortion:
            K = self.camera_matrix
            out = np.empty((len(pts), 2))
            out[:, 1] = (pts[:, 0, 1] - K[1, 2]) / K[1, 1]
            out[:, 0] = (pts[:, 0, 0] - K[0, 2] - K[0, 1] * out[:, 1]) / K[0, 0]
            return out
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
        und = cv2.undistortPoints(
            pts, self.camera_matrix, self.dist_coeffs, None, None, criteria=criteria
        )
        return und.reshape(-1, 2)

    def project(self, points_in_camera: np.ndarray, jacobian: bool = False):
        """Project camera-frame points to raw pixel coordinates, with distortion.

        Written with NumPy instead of ``cv2.projectPoints`` because the joint estimator needs the
        Jacobian with respect to the camera-frame point for many frames at once (vectorized).

        Parameters
        ----------
        points_in_camera : ndarray of shape (..., 3)
            Points in the camera frame, mm.
        jacobian : bool
            Also return d(u, v)/d(X, Y, Z).

        Returns
        -------
        uv : ndarray of shape (..., 2)
        J : ndarray of shape (..., 2, 3), only if ``jacobian``
        """
        P = np.asarray(points_in_camera, dtype=np.float64)
        X, Y, Z = P[..., 0], P[..., 1], P[..., 2]
        iz = 1.0 / Z
        x, y = X * iz, Y * iz
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = self._dist12()
        r2 = x * x + y * y
        a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        rad = a / b
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2 * r2
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2 * r2
        K = self.camera_matrix
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        uv = np.stack([u, v], axis=-1)
        if not jacobian:
            return uv
        da = k1 + r2 * (2 * k2 + 3 * k3 * r2)
        db = k4 + r2 * (2 * k5 + 3 * k6 * r2)
        drad = (da * b - a * db) / (b * b)  # d rad / d r2
        ts1 = s1 + 2 * s2 * r2
        ts3 = s3 + 2 * s4 * r2
        dxd_dx = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x + 2 * x * ts1
        dxd_dy = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * y * ts1
        dyd_dx = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * x * ts3
        dyd_dy = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x + 2 * y * ts3
        du_dx = K[0, 0] * dxd_dx + K[0, 1] * dyd_dx
        du_dy = K[0, 0] * dxd_dy + K[0, 1] * dyd_dy
        dv_dx = K[1, 1] * dyd_dx
        dv_dy = K[1, 1] * dyd_dy
        J = np.empty(P.shape[:-1] + (2, 3))
        J[..., 0, 0] = du_dx * iz
        J[..., 0, 1] = du_dy * iz
        J[..., 0, 2] = -(du_dx * x + du_dy * y) * iz
        J[..., 1, 0] = dv_dx * iz
        J[..., 1, 1] = dv_dy * iz
        J[..., 1, 2] = -(dv_dx * x + dv_dy * y) * iz
        return uv, J

    def pixel_scale(self) -> float:
        """Mean focal length in pixels, for converting pixel noise to normalized units."""
        return float(0.5 * (self.camera_matrix[0, 0] + self.camera_matrix[1, 1]))


def check_camera_matrix(value, source: str | None = None) -> np.ndarray:
    """Validate a 3 x 3 intrinsic matrix (positive focal lengths, last row 0 0 1)."""
    K = check_array(value, "camera_matrix", (3, 3), source)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(
            f"camera_matrix is not a camera matrix: focal lengths must be positive, "
            f"got fx={K[0, 0]:g}, fy={K[1, 1]:g}",
            source,
        )
    lo, hi = FOCAL_RANGE
    if not (lo <= K[0, 0] <= hi and lo <= K[1, 1] <= hi):
        raise InputError(
            f"camera_matrix: focal lengths must be between {lo:g} and {hi:g} px, "
            f"got fx={K[0, 0]:g}, fy={K[1, 1]:g}",
            source,
        )
    if not (abs(K[0, 2]) <= 1e7 and abs(K[1, 2]) <= 1e7):
        raise InputError(
            f"camera_matrix: principal point ({K[0, 2]:g}, {K[1, 2]:g}) px is not plausible",
            source,
        )
    if K[0, 1] != 0:
        raise InputError(
            f"camera_matrix has skew {K[0, 1]:g}; OpenCV's undistortion ignores skew, so lightpen "
            "needs it 0 (OpenCV's calibration always gives 0)",
            source,
        )
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise InputError(
            "camera_matrix is not a camera matrix: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]",
            source,
        )
    return K


def check_dist_coeffs(value, source: str | None = None) -> np.ndarray:
    """Validate OpenCV distortion coefficients (0, 4, 5, 8 or 12 of them)."""
    if value is None:
        return np.zeros(5)
    if _not_a_number(value) is not None:
        raise InputError(
            f"distortion_coefficients must hold numbers, got {_short(_not_a_number(value))}",
            source,
        )
    d = np.asarray(value, dtype=np.float64).ravel() if _is_numeric(value) else None
    if d is None:
        raise InputError("distortion_coefficients must be numeric", source)
    if d.size not in _DIST_LENGTHS:
        raise InputError(
            f"distortion_coefficients must have 4, 5, 8 or 12 values, got {d.size}", source
        )
    if not np.all(np.isfinite(d)):
        raise InputError("distortion_coefficients contains NaN or infinite values", source)
    if np.any(np.abs(d) > MAX_DISTORTION):
        raise InputError(
            f"distortion_coefficients: |{d[np.argmax(np.abs(d))]:g}| exceeds "
            f"{MAX_DISTORTION:g}; no lens has such distortion (the undistortion cannot converge)",
            source,
        )
    return d


def _is_numeric(value) -> bool:
    try:
        np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return False
    return True


def load_camera(path: str | os.PathLike) -> Camera:
    """Read a camera file: OpenCV FileStorage YAML/XML, plain YAML, or JSON with the same keys.

    A ``.yaml``/``.yml`` file without OpenCV's ``%YAML:1.0`` header is read as plain YAML, each
    matrix a list of rows, a flat list or a mapping with ``rows``, ``cols`` and ``data``.

    Raises
    ------
    InputError
        If the file is missing, unreadable or malformed, naming the file.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> camera = lightpen.load_camera("session/camera.yaml")
    >>> camera.width, camera.height
    (2048, 2560)
    >>> camera.camera_matrix.shape, camera.dist_coeffs.shape
    ((3, 3), (5,))
    """
    path = os.fspath(path)
    _not_a_picture(path)
    text = read_text(path, max_bytes=MAX_CAMERA_BYTES)
    head = text.lstrip()
    if path.lower().endswith(".json"):
        doc = parse_json(text, path)
        if not isinstance(doc, dict):
            raise InputError("expected a JSON object with camera_matrix", path)
        fields = {k: _plain_matrix(doc.get(k), k, path) for k in _KEYS + _OPTIONAL_KEYS}
    elif head.startswith("%YAML") or head.startswith("<"):
        fields = _read_filestorage(path)
        _check_scalar_tokens(text, path)
    else:
        doc = parse_yaml(text, path)
        if not isinstance(doc, dict):
            raise InputError("expected a YAML mapping with camera_matrix", path)
        fields = {k: _plain_matrix(doc.get(k), k, path) for k in _KEYS + _OPTIONAL_KEYS}
    if fields["camera_matrix"] is None:
        raise InputError("missing key camera_matrix", path)
    try:
        K = check_camera_matrix(fields["camera_matrix"], path)
        d = check_dist_coeffs(fields["distortion_coefficients"], path)
        w, h = (_as_size(fields[k], k, path) for k in ("image_width", "image_height"))
        std = fields.get("intrinsics_std")
        return Camera(K, d, w, h, None if std is None else np.ravel(np.asarray(std, float)))
    except InputError as exc:
        if exc.source is None:
            raise InputError(exc.message, path) from None
        raise


_KEYS = ("camera_matrix", "distortion_coefficients", "image_width", "image_height")
_OPTIONAL_KEYS = ("intrinsics_std",)
MAX_CAMERA_BYTES = 1024 * 1024

# The first bytes of the picture and video files a camera option is most often given by mistake.
_PICTURE_MAGIC = (
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"II*\x00", "a TIFF image"),
    (b"MM\x00*", "a TIFF image"),
    (b"RIFF", "a video or sound file (RIFF)"),
    (b"\x1a\x45\xdf\xa3", "a video (Matroska)"),
    (b"%PDF", "a PDF document"),
    (b"PK\x03\x04", "a zip archive"),
)


def _not_a_picture(path: str) -> None:
    """Refuse an image (or another binary file) given where a camera file is read, by its first
    bytes: say what it is, not that it is too large or not text."""
    check_input_file(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError:
        return  # read_text names the problem
    for magic, what in _PICTURE_MAGIC:
        if head.startswith(magic):
            raise InputError(
                f"is {what}, not a camera file: give the camera's intrinsics as OpenCV YAML/XML "
                "or JSON (lightpen camera-calibrate writes one)",
                path,
            )


MAX_IMAGE_SIDE = 1_000_000  # px
FOCAL_RANGE = (1.0, 1e8)  # px: below 1 px or above 1e8 px no camera images anything
MAX_DISTORTION = 1e6  # |coefficient|: beyond it OpenCV's undistortion cannot converge


_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def _check_scalar_tokens(text: str, path: str) -> None:
    """OpenCV reads ``image_width: true`` as 1: the sizes must be written as numbers."""
    for key in ("image_width", "image_height"):
        m = re.search(rf"^\s*{key}\s*:\s*([^\s#]+)", text, re.MULTILINE) or re.search(
            rf"<{key}>\s*([^<]*?)\s*</{key}>", text
        )
        if m and not _NUMBER.fullmatch(m.group(1)):
            raise InputError(f"{key} must be a positive integer, got {m.group(1)!r}", path)


def _plain_matrix(value, key: str, path: str):
    """A matrix of a plain YAML/JSON camera file: nested lists, or {rows, cols, data}."""
    if isinstance(value, dict):
        if not {"rows", "cols", "data"} <= set(value):
            raise InputError(f"{key} must be a list of numbers or have rows, cols and data", path)
        rows, cols, data = value["rows"], value["cols"], value["data"]
        if not (is_number(rows) and is_number(cols) and isinstance(data, list)):
            raise InputError(f"{key}: rows and cols must be numbers and data a list", path)
        if rows * cols != len(data) or rows < 0 or cols < 0:
            raise InputError(f"{key}: {len(data)} data values for {rows} x {cols}", path)
        value = data
    if value is not None and not is_number(value) and _not_a_number(value) is not None:
        raise InputError(f"{key} must hold numbers, got {_short(_not_a_number(value))}", path)
    if isinstance(value, dict):  # pragma: no cover - handled above
        return None
    if key == "camera_matrix" and isinstance(value, list) and len(value) == 9:
        value = np.reshape(np.asarray(value, dtype=np.float64), (3, 3))
    return value


def _as_size(value, key: str, path: str) -> int:
    if value is None:
        raise InputError(f"missing key {key}", path)
    if not is_number(value):
        raise InputError(f"{key} must be a positive integer, got {_short(value)}", path)
    try:
        f = float(value)
    except OverflowError:
        f = float("inf")
    if not np.isfinite(f) or f <= 0 or f != int(f) or f > MAX_IMAGE_SIDE:
        raise InputError(
            f"{key} must be a positive integer up to {MAX_IMAGE_SIDE}, got {_short(value)}", path
        )
    return int(f)


def _read_filestorage(path: str) -> dict:
    try:
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_AUTO)
    except (cv2.error, SystemError):  # OpenCV's parser raises either on malformed files
        raise InputError("not a valid OpenCV FileStorage YAML/XML file", path) from None
    try:
        if not fs.isOpened():
            raise InputError("not a valid OpenCV FileStorage YAML/XML file", path)
        out = {}
        for key in _KEYS + _OPTIONAL_KEYS:
            out[key] = _node_value(fs, key, path)
        return out
    except (cv2.error, SystemError):
        raise InputError("not a valid OpenCV FileStorage YAML/XML file", path) from None
    finally:
        fs.release()


def _node_value(fs, key: str, path: str):
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        return None
    if node.isMap() or node.isSeq():
        mat = node.mat()
        if mat is None and node.isSeq():
            items = [node.at(i) for i in range(node.size())]
            if not all(n.isInt() or n.isReal() for n in items):
                raise InputError(f"{key} must hold numbers", path)
            mat = [n.real() for n in items]
        if mat is None:
            raise InputError(f"{key} is not a matrix", path)
        return mat
    if node.isInt() or node.isReal():
        return node.real()
    raise InputError(f"{key} must be a number, got {node.string()!r}", path)


def save_camera(camera: Camera, path: str | os.PathLike) -> None:
    """Write a camera file: OpenCV FileStorage YAML (``.yaml``/``.yml``/``.xml``) or JSON.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import numpy as np
    >>> import lightpen
    >>> camera = lightpen.load_camera("session/camera.yaml")
    >>> lightpen.save_camera(camera, "camera-copy.yaml")
    >>> again = lightpen.load_camera("camera-copy.yaml")
    >>> bool(np.array_equal(again.camera_matrix, camera.camera_matrix))
    True
    """
    path = os.fspath(path)
    if path.lower().endswith(".json"):
        doc = {
            "camera_matrix": camera.camera_matrix.tolist(),
            "distortion_coefficients": camera.dist_coeffs.tolist(),
            "image_width": camera.width,
            "image_height": camera.height,
        }
        if camera.intrinsics_std is not None:
            doc["intrinsics_std"] = camera.intrinsics_std.tolist()
        atomic_write_text(path, json.dumps(doc, indent=2) + "\n")
        return

    def write(tmp: str) -> None:
        try:
            fs = cv2.FileStorage(tmp, cv2.FILE_STORAGE_WRITE)
            if not fs.isOpened():
                raise InputError("cannot write (OpenCV could not open it)", path)
            fs.write("image_width", camera.width)
            fs.write("image_height", camera.height)
            fs.write("camera_matrix", camera.camera_matrix)
            fs.write("distortion_coefficients", camera.dist_coeffs.reshape(-1, 1))
            if camera.intrinsics_std is not None:
                fs.write("intrinsics_std", camera.intrinsics_std.reshape(-1, 1))
            fs.release()
        except (cv2.error, SystemError) as exc:
            raise InputError(f"cannot write ({_short(str(exc).strip())})", path) from None

    def check(tmp: str) -> None:
        try:
            back = _read_filestorage(tmp)
            ok = (
                back["camera_matrix"] is not None
                and np.array_equal(np.asarray(back["camera_matrix"]), camera.camera_matrix)
                and _as_size(back["image_width"], "image_width", path) == camera.width
                and _as_size(back["image_height"], "image_height", path) == camera.height
                and np.array_equal(
                    check_dist_coeffs(back["distortion_coefficients"]), camera.dist_coeffs
                )
            )
        except InputError:
            ok = False
        if not ok:
            raise InputError("cannot write: the file read back differs (disk full?)", path)

    atomic_write_with(path, write, check, suffix=os.path.splitext(path)[1] or ".yaml")
