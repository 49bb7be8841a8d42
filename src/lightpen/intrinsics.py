"""Camera intrinsics from images of a planar calibration board (OpenCV).

Boards (``Board``):

- ``chessboard``: ``rows`` x ``cols`` *inner* corners (where four squares meet), as OpenCV counts
  them: a board of 10 x 7 squares has 9 x 6 inner corners. Found with
  ``cv2.findChessboardCorners`` in a copy of the image scaled down to ``DETECT_SIDE`` (1000) px
  on its longest side (so the board should span at least a fifth of the image), then refined
  with ``cv2.cornerSubPix`` at full resolution (search window: 35 % of the smallest corner
  spacing, half-size 2 to 11 px). A board with an even number of squares along one side and an
  odd number along the other has no 180-degree ambiguity.
- ``circles``: a symmetric grid of ``rows`` x ``cols`` dark circles on a light ground, found with
  ``cv2.findCirclesGrid`` (blob centres).

``spacing_mm`` is the square size (chessboard) or the circle pitch (circles). Board point k lies
at ``((k % cols) * spacing, (k // cols) * spacing, 0)`` in the board frame.

``cv2.calibrateCameraExtended`` then estimates the camera matrix and the distortion of the chosen
model (``MODELS``; default OpenCV's five coefficients k1 k2 p1 p2 k3) with the board poses, and
the standard deviations of the intrinsics. Reprojection errors are the pixel distances between
each detected point and the projection of its board point: per view and in total,
``rms = sqrt(mean |e|^2)`` over the points.

Coverage rule (``board_coverage``): distortion is only measured where the board has been seen.
A warning is given when the convex hull of all detected points, over every view, covers less than
``MIN_HULL_FRACTION`` (60 %) of the image, and when any of the four corner cells of the image
(``CORNER_CELL`` = the outer 20 % of the width by the outer 20 % of the height) holds no detected
point. Other warnings: fewer than ``FEW_VIEWS`` views, a view whose RMS is over 3 times the
median (and above 0.5 px), a total RMS above 1 px. Fewer than ``MIN_VIEWS`` usable views is
a :class:`~lightpen.errors.DegenerateError`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .detect.images import expand_paths, frame_name, read_frame_image
from .detect.options import DetectOptions
from .errors import DegenerateError, FrameRejected, InputError

__all__ = [
    "BOARDS",
    "MODELS",
    "MIN_VIEWS",
    "FEW_VIEWS",
    "MIN_HULL_FRACTION",
    "CORNER_CELL",
    "Board",
    "Coverage",
    "IntrinsicsCalibration",
    "detect_board",
    "board_coverage",
    "calibrate_intrinsics",
    "calibrate_from_images",
]

BOARDS = ("chessboard", "circles")
# Distortion models: name -> (calibrateCamera flags, number of coefficients written).
MODELS = {
    "k1k2p1p2k3": (0, 5),
    "k1k2p1p2": (cv2.CALIB_FIX_K3, 5),
    "k1k2": (cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST, 5),
    "rational": (cv2.CALIB_RATIONAL_MODEL, 8),
}
DEFAULT_MODEL = "k1k2p1p2k3"
MIN_VIEWS = 3  # Zhang: a planar board needs three views for the five intrinsics of K alone
FEW_VIEWS = 8  # below this, distortion and principal point are usually poorly determined
MIN_HULL_FRACTION = 0.6
CORNER_CELL = 0.2
DETECT_SIDE = 1000  # px: chessboards are searched for in a copy scaled to this longest side
_OUTLIER_FACTOR, _OUTLIER_PX, _HIGH_RMS_PX = 3.0, 0.5, 1.0
_CORNER_NAMES = ("top-left", "top-right", "bottom-left", "bottom-right")


@dataclass(frozen=True)
class Board:
    """A planar calibration board.

    Parameters
    ----------
    kind : {"chessboard", "circles"}
    rows, cols : int
        Inner corners (chessboard) or circles (circles) per column and per row, >= 2 each.
    spacing_mm : float
        Square size or circle pitch, mm.
    """

    kind: str
    rows: int
    cols: int
    spacing_mm: float

    def __post_init__(self):
        if self.kind not in BOARDS:
            raise InputError(f"board must be one of {', '.join(BOARDS)}, got {self.kind!r}")
        for name in ("rows", "cols"):
            value = getattr(self, name)
            if int(value) != value or value < 2:
                raise InputError(f"must be an integer of at least 2, got {value}", f"--{name}")
        if self.kind == "chessboard" and self.rows == self.cols:
            # A square chessboard is symmetric under 90-degree rotations: corners may be
            # numbered differently in different views. OpenCV cannot disambiguate it.
            raise InputError(
                f"a chessboard needs different row and column counts, got {self.rows} x "
                f"{self.cols} (a square board's corner order is ambiguous)",
                "--rows",
            )
        if not (np.isfinite(self.spacing_mm) and self.spacing_mm > 0):
            raise InputError(f"must be a positive number of mm, got {self.spacing_mm}", "--square")

    @property
    def pattern_size(self) -> tuple[int, int]:
        """OpenCV's ``patternSize``: (points per row, points per column)."""
        return (int(self.cols), int(self.rows))

    @property
    def n_points(self) -> int:
        return int(self.rows * self.cols)

    def object_points(self) -> np.ndarray:
        """Board points in the board frame, ndarray of shape (rows * cols, 3), mm."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        xy = np.column_stack([j.ravel(), i.ravel()]) * float(self.spacing_mm)
        return np.column_stack([xy, np.zeros(len(xy))])


@dataclass(frozen=True)
class Coverage:
    """How much of the image the board points have covered, over every view.

    Parameters
    ----------
    hull_fraction : float
        Area of the convex hull of all detected points over the image area.
    empty_corners : tuple of str
        Image corner cells (``CORNER_CELL`` of width and height) without a detected point.
    cells : ndarray of int, shape (5, 5)
        Detected points per cell of a 5 x 5 grid over the image (row 0 at the top).
    """

    hull_fraction: float
    empty_corners: tuple
    cells: np.ndarray

    @property
    def warnings(self) -> tuple:
        out = []
        if self.hull_fraction < MIN_HULL_FRACTION:
            out.append(
                f"the board points cover only {100 * self.hull_fraction:.0f} % of the image "
                f"(convex hull of all views, want at least {100 * MIN_HULL_FRACTION:.0f} %): "
                "the distortion outside them is extrapolated; add views nearer the edges"
            )
        if self.empty_corners:
            out.append(
                f"no board point reached the {', '.join(self.empty_corners)} corner"
                f"{'s' if len(self.empty_corners) > 1 else ''} of the image (outer "
                f"{100 * CORNER_CELL:.0f} % x {100 * CORNER_CELL:.0f} %): the distortion there is "
                "extrapolated; add views with the board in the corners"
            )
        return tuple(out)


@dataclass(frozen=True)
class IntrinsicsCalibration:
    """A camera calibrated from board views.

    Parameters
    ----------
    camera : Camera
    model : str
        Distortion model, a key of ``MODELS``.
    rms_px : float
        RMS reprojection error over every point of every view, px.
    view_names : tuple of str
        Views used, in order.
    view_rms_px : ndarray of shape (V,)
        RMS reprojection error per view, px.
    camera_matrix_std : ndarray of shape (4,)
        Standard deviation of fx, fy, cx, cy, px (OpenCV's, from the residual variance).
    dist_std : ndarray of shape (M,)
        Standard deviation of each distortion coefficient (0 for a fixed one).
    rotations : ndarray of shape (V, 3, 3)
        board2camera rotations (X_cam = R X_board + t).
    translations : ndarray of shape (V, 3)
        board2camera translations, mm.
    image_points : tuple of ndarray of shape (N, 2)
        Detected points per view, px.
    coverage : Coverage
    skipped : dict of str to str
        Images not used (board not found) and why.
    warnings : tuple of str
    """

    camera: Camera
    model: str
    rms_px: float
    view_names: tuple
    view_rms_px: np.ndarray
    camera_matrix_std: np.ndarray
    dist_std: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    image_points: tuple
    coverage: Coverage
    skipped: dict
    warnings: tuple


def _to_gray8(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype == np.uint8:
        return image
    top = float(np.max(image))
    scale = 255.0 / top if top > 0 else 1.0
    return np.clip(image.astype(np.float64) * scale + 0.5, 0, 255).astype(np.uint8)


def _min_spacing(points: np.ndarray, board: Board) -> float:
    grid = points.reshape(board.rows, board.cols, 2)
    along = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    across = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    return float(min(along.min(), across.min()))


def _blob_detector(shape: tuple, board: Board):
    params = cv2.SimpleBlobDetector_Params()  # type: ignore[attr-defined]  # not in cv2's stubs
    params.minArea = 10.0
    # OpenCV's default maxArea (5000 px) misses large circles in big images: allow up to one
    # grid cell's share of the image.
    params.maxArea = float(shape[0] * shape[1]) / board.n_points
    params.filterByArea = True
    return cv2.SimpleBlobDetector_create(params)  # type: ignore[attr-defined]  # not in stubs


def detect_board(image: np.ndarray, board: Board) -> np.ndarray | None:
    """Find the board's points in one image.

    Parameters
    ----------
    image : ndarray of shape (H, W) or (H, W, 3)
        8- or 16-bit image.
    board : Board

    Returns
    -------
    ndarray of shape (rows * cols, 2) or None
        Sub-pixel points in OpenCV's order (row by row), px; None if the board is not found.
    """
    gray = _to_gray8(image)
    if board.kind == "chessboard":
        flags = (
            cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        )
        # findChessboardCorners takes seconds on a large image that holds no board of this size
        # (its quad grouping is combinatorial): search a copy at most DETECT_SIDE px wide, then
        # refine at full resolution.
        scale = min(1.0, DETECT_SIDE / max(gray.shape))
        small = gray
        if scale < 1.0:
            size = (round(gray.shape[1] * scale), round(gray.shape[0] * scale))
            small = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
            sx, sy = gray.shape[1] / size[0], gray.shape[0] / size[1]
        found, corners = cv2.findChessboardCorners(small, board.pattern_size, flags=flags)
        if not found or corners is None:
            return None
        pts = corners.reshape(-1, 2).astype(np.float64)
        if scale < 1.0:  # pixel centres: u_full + 0.5 = (u_small + 0.5) * sx
            pts = (pts + 0.5) * [sx, sy] - 0.5
        pts = pts.astype(np.float32)
        half = int(np.clip(0.35 * _min_spacing(pts, board), 2, 11))
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
        refined = cv2.cornerSubPix(gray, pts.reshape(-1, 1, 2), (half, half), (-1, -1), criteria)
        return refined.reshape(-1, 2).astype(np.float64)
    found, centres = cv2.findCirclesGrid(
        gray,
        board.pattern_size,
        flags=cv2.CALIB_CB_SYMMETRIC_GRID,
        blobDetector=_blob_detector(gray.shape, board),
    )
    if not found or centres is None:
        return None
    return centres.reshape(-1, 2).astype(np.float64)


def board_coverage(image_points, width: int, height: int) -> Coverage:
    """Coverage of the image by the detected points of every view (the rule in the docstring).

    Parameters
    ----------
    image_points : sequence of ndarray of shape (N, 2)
    width, height : int
        Image size, px.
    """
    pts = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in image_points])
    hull = cv2.convexHull(pts.astype(np.float32))
    fraction = float(cv2.contourArea(hull)) / float(width * height)
    # Pixel (u, v) covers [u - 0.5, u + 0.5]: the image spans -0.5 .. width - 0.5.
    fx = (pts[:, 0] + 0.5) / width
    fy = (pts[:, 1] + 0.5) / height
    cells = np.zeros((5, 5), dtype=int)
    ix = np.clip((fx * 5).astype(int), 0, 4)
    iy = np.clip((fy * 5).astype(int), 0, 4)
    np.add.at(cells, (iy, ix), 1)
    left, right = fx < CORNER_CELL, fx > 1 - CORNER_CELL
    top, bottom = fy < CORNER_CELL, fy > 1 - CORNER_CELL
    hit = (top & left, top & right, bottom & left, bottom & right)
    empty = tuple(name for name, h in zip(_CORNER_NAMES, hit) if not np.any(h))
    return Coverage(fraction, empty, cells)


def calibrate_intrinsics(
    image_points,
    board: Board,
    width: int,
    height: int,
    names=None,
    model: str = DEFAULT_MODEL,
    skipped: dict | None = None,
) -> IntrinsicsCalibration:
    """Calibrate a camera from the board points detected in several views.

    Parameters
    ----------
    image_points : sequence of ndarray of shape (rows * cols, 2)
        Detected points per view, px, in the board's order.
    board : Board
    width, height : int
        Image size, px.
    names : sequence of str, optional
        View names (default "1".."V").
    model : str
        Distortion model, a key of ``MODELS``.
    skipped : dict of str to str, optional
        Views left out before (listed in the result).

    Raises
    ------
    DegenerateError
        Fewer than ``MIN_VIEWS`` views, or OpenCV cannot calibrate them.
    """
    if model not in MODELS:
        raise InputError(f"model must be one of {', '.join(MODELS)}, got {model!r}", "--model")
    views = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in image_points]
    names = tuple(str(n) for n in (names or range(1, len(views) + 1)))
    skipped = dict(skipped or {})
    if len(views) < MIN_VIEWS:
        raise DegenerateError(
            f"{len(views)} usable board view{'s' if len(views) != 1 else ''}: at least "
            f"{MIN_VIEWS} are needed (10 or more at varied tilts are recommended)"
            + (f"; board not found in {len(skipped)} image(s)" if skipped else "")
        )
    for name, v in zip(names, views):
        if v.shape != (board.n_points, 2):
            raise InputError(f"view {name}: expected {board.n_points} points, got {len(v)}")
    obj = board.object_points().astype(np.float32)
    flags, n_coef = MODELS[model]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        # OpenCV allocates K and the distortion when given None; its stubs do not allow None
        out = cv2.calibrateCameraExtended(  # type: ignore[call-overload]
            [obj] * len(views),
            [v.astype(np.float32).reshape(-1, 1, 2) for v in views],
            (int(width), int(height)),
            None,
            None,
            flags=flags,
            criteria=criteria,
        )
    except cv2.error as exc:
        raise DegenerateError(
            f"OpenCV could not calibrate these views ({_cv_message(exc)})"
        ) from None
    _, K, dist, rvecs, tvecs, std_intr, _, _ = out
    dist = np.asarray(dist, dtype=np.float64).ravel()
    dist = np.concatenate([dist, np.zeros(max(0, n_coef - dist.size))])[:n_coef]
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(dist)):
        raise DegenerateError("the calibration diverged (non-finite parameters): check the views")
    std_intr = np.asarray(std_intr, dtype=np.float64).ravel()
    # OpenCV's order is fx, fy, cx, cy, then the distortion coefficients: the camera file keeps
    # the ones of this model, for the tip's uncertainty budget.
    std_kept = np.nan_to_num(std_intr[: 4 + n_coef], nan=0.0, posinf=0.0)
    camera = Camera(K, dist, int(width), int(height), std_kept)
    R = np.stack([cv2.Rodrigues(np.asarray(r, dtype=np.float64))[0] for r in rvecs])
    t = np.stack([np.asarray(x, dtype=np.float64).ravel() for x in tvecs])
    rms_per_view: list[float] = []
    sq, count = 0.0, 0
    for v, rv, tv in zip(views, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj.astype(np.float64), rv, tv, K, dist)
        e2 = np.sum((proj.reshape(-1, 2) - v) ** 2, axis=1)
        rms_per_view.append(float(np.sqrt(np.mean(e2))))
        sq += float(np.sum(e2))
        count += len(e2)
    view_rms = np.array(rms_per_view)
    rms = float(np.sqrt(sq / count))
    coverage = board_coverage(views, width, height)
    warnings = list(coverage.warnings)
    if len(views) < FEW_VIEWS:
        warnings.append(
            f"only {len(views)} views: the distortion and the principal point are poorly "
            f"determined (use {FEW_VIEWS} or more, tilted in different directions)"
        )
    med = float(np.median(view_rms))
    for name, e in zip(names, view_rms):
        if e > _OUTLIER_FACTOR * med and e > _OUTLIER_PX:
            warnings.append(
                f"view {name}: RMS {e:.2f} px is {e / med:.1f} x the median ({med:.2f} px): "
                "check it (blur, a misdetected or renumbered board)"
            )
    if rms > _HIGH_RMS_PX:
        warnings.append(
            f"RMS reprojection error {rms:.2f} px is high for a sharp board (expect well under "
            f"{_HIGH_RMS_PX:g} px): check the board size, flatness and focus"
        )
    dist_std = np.zeros(n_coef)
    k = min(n_coef, std_intr.size - 4)
    dist_std[:k] = std_intr[4 : 4 + k]
    return IntrinsicsCalibration(
        camera=camera,
        model=model,
        rms_px=rms,
        view_names=names,
        view_rms_px=view_rms,
        camera_matrix_std=std_intr[:4].copy(),
        dist_std=dist_std,
        rotations=R,
        translations=t,
        image_points=tuple(views),
        coverage=coverage,
        skipped=skipped,
        warnings=tuple(warnings),
    )


def _cv_message(exc: cv2.error) -> str:
    text = str(exc).strip().splitlines()
    return text[-1].strip() if text else "cv2.error"


def calibrate_from_images(
    paths,
    board: Board,
    model: str = DEFAULT_MODEL,
) -> IntrinsicsCalibration:
    """Find the board in image files (or folders, or glob patterns) and calibrate.

    Parameters
    ----------
    paths : sequence of str
        Image files, folders of images or glob patterns.
    board : Board
    model : str
        Distortion model, a key of ``MODELS``.

    Raises
    ------
    InputError
        No image named, a path that gives no image, an unreadable image, images of different
        sizes.
    DegenerateError
        The board is found in fewer than ``MIN_VIEWS`` images.
    """
    if not paths:
        raise InputError("no images given", "IMAGES")
    files, problems = expand_paths([os.fspath(p) for p in paths])
    if problems:
        where, why = next(iter(problems.items()))
        raise InputError(why, where)
    if not files:
        raise InputError("no images given", "IMAGES")
    size = None
    found, names, skipped = [], [], {}
    options = DetectOptions(colour="convert")
    for f in files:
        try:
            image = read_frame_image(f, options)
        except FrameRejected as exc:
            raise InputError(exc.reason, f) from None
        shape = (image.shape[1], image.shape[0])
        if size is None:
            size = shape
        elif shape != size:
            raise InputError(
                f"image is {shape[0]} x {shape[1]} px, the first one ({files[0]}) is "
                f"{size[0]} x {size[1]}: all views must come from the same camera mode",
                f,
            )
        pts = detect_board(image, board)
        if pts is None:
            skipped[f] = "board not found"
        else:
            found.append(pts)
            names.append(frame_name(f))
    if len(set(names)) < len(names):  # same file name in different folders: use the paths
        names = [f for f in files if f not in skipped]
    if not found:
        raise DegenerateError(
            f"the {board.rows} x {board.cols} {board.kind} was not found in "
            + (f"any of the {len(files)} images" if len(files) > 1 else "the image")
            + " (check --board, --rows, --cols: a chessboard counts inner corners)"
        )
    assert size is not None  # set by the first image, and one was found
    return calibrate_intrinsics(found, board, size[0], size[1], names, model, skipped)
