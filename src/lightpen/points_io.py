"""Measured points as CSV: the file ``lightpen measure --points`` writes and ``features`` reads.

Format (UTF-8, comma-separated, one header row, then one row per point)::

    # lines starting with '#' are comments (before or after the header)
    name,x,y,z,std_x,std_y,std_z,cov_xy,cov_xz,cov_yz,frames
    p1,12.500000,-3.250000,1499.871000,0.012,0.011,0.041,1.2e-05,0,0,30
    p2,112.480000,-3.190000,1500.102000,0.013,0.012,0.043,,,,30

Columns (the order is free; names are matched without regard to case or surrounding spaces):

- ``name`` (required): the point's name, any text without a comma; ``features`` refers to points
  by name (or by their 1-based position in the file).
- ``x, y, z`` (required): the point, mm (the camera frame, for points from ``lightpen measure``).
- ``std_x, std_y, std_z`` (optional columns, all three or none): standard deviation per axis,
  mm, >= 0. All three left empty, or the columns absent (a plain ``name,x,y,z`` file as other
  CMM software exports it), means "uncertainty unknown" for that point.
- ``cov_xy, cov_xz, cov_yz`` (optional columns): covariances, mm^2; an empty or missing cell is 0.
  With the std they give the point's 3 x 3 covariance, which must be positive semi-definite.
- ``ball_diameter``, ``ball_diameter_std`` (optional, mm): the probe ball the point was taken
  with (``lightpen measure`` writes them from the target file or ``--ball-diameter``); the point
  is the ball's centre. ``axis_x, axis_y, axis_z`` (optional, all three or none): the stylus
  direction, a unit vector from the ball's centre towards the target (camera frame). Empty
  cells: unknown. :func:`probe_columns` reads them; ``features`` compensates the ball with them.
- Any other column is carried along as text (``PointSet.extra``) and otherwise ignored.

Reading refuses a missing column, an empty name, a non-numeric, NaN or infinite value, a negative
std, a covariance that is not positive semi-definite, a row with the wrong number of cells and a
file without points, with one :class:`~lightpen.errors.InputError` naming the file and the line.
"""

from __future__ import annotations

import csv
import io
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError, check_array
from .fileio import atomic_write_text, read_text

__all__ = [
    "PointSet",
    "REQUIRED_COLUMNS",
    "COV_COLUMNS",
    "read_points_csv",
    "write_points_csv",
    "PointsCsvWriter",
    "name_problem",
    "BALL_COLUMNS",
    "ProbeColumns",
    "probe_columns",
]

REQUIRED_COLUMNS = ("name", "x", "y", "z")
COV_COLUMNS = ("cov_xy", "cov_xz", "cov_yz")
_STD = ("std_x", "std_y", "std_z")
BALL_COLUMNS = ("ball_diameter", "ball_diameter_std", "axis_x", "axis_y", "axis_z")
_AXIS = BALL_COLUMNS[2:]
_UNIT_TOL = 1e-3  # |axis| within 0.1 % of 1: the 6-digit cells' rounding, not another vector
_OFF = ((0, 1), (0, 2), (1, 2))  # (row, column) of cov_xy, cov_xz, cov_yz
_PSD_TOL = 1e-6  # relative to the largest variance: absorbs the rounding of 9-digit cells


@dataclass(frozen=True)
class PointSet:
    """Points read from (or to be written to) a points CSV.

    Parameters
    ----------
    names : tuple of str
    points : ndarray of shape (N, 3)
        mm.
    covariances : ndarray of shape (N, 3, 3)
        mm^2; all NaN for a point whose uncertainty is unknown.
    lines : ndarray of int, shape (N,)
        Line number of each point in its file (0 when not read from a file).
    extra : dict of str to tuple of str
        Other columns, as text, one entry per point.
    source : str or None
        The file the points came from.
    """

    names: tuple
    points: np.ndarray
    covariances: np.ndarray
    lines: np.ndarray
    extra: dict = field(default_factory=dict)
    source: str | None = None

    def __len__(self) -> int:
        return len(self.names)

    @property
    def has_cov(self) -> np.ndarray:
        """Boolean mask of shape (N,): points with a known covariance."""
        return np.all(np.isfinite(self.covariances), axis=(1, 2))

    def subset(self, index) -> PointSet:
        """The points at ``index`` (integer array or list, 0-based), in that order."""
        idx = np.asarray(index, dtype=int)
        return PointSet(
            tuple(self.names[i] for i in idx),
            self.points[idx],
            self.covariances[idx],
            self.lines[idx],
            {k: tuple(v[i] for i in idx) for k, v in self.extra.items()},
            self.source,
        )


def read_points_csv(path: str | os.PathLike) -> PointSet:
    """Read a points CSV (format in the module docstring).

    Raises
    ------
    InputError
        Naming the file and the line, for any malformed content.

    Examples
    --------
    In a folder where ``lightpen simulate --measure square --out run`` wrote a simulated
    measuring run (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> truth = lightpen.read_points_csv("run/truth-points.csv")  # the points the pen touched
    >>> truth.names, truth.points.shape
    (('p1', 'p2', 'p3', 'p4'), (4, 3))
    """
    path = os.fspath(path)
    text = read_text(path)
    rows = [
        (n, row)
        for n, row in _numbered_rows(text, path)
        if row and not row[0].lstrip().startswith("#") and any(c.strip() for c in row)
    ]
    if not rows:
        raise InputError("no header row: expected columns " + ", ".join(REQUIRED_COLUMNS), path)
    header_line, header = rows[0]
    header = [h.strip().lower() for h in header]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise InputError(
            f"line {header_line}: missing column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)} (header must hold {', '.join(REQUIRED_COLUMNS)})",
            path,
        )
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InputError(f"line {header_line}: column {dup[0]} appears twice", path)
    stds = [c for c in _STD if c in header]
    if 0 < len(stds) < 3:
        absent = [c for c in _STD if c not in header]
        raise InputError(
            f"line {header_line}: {', '.join(stds)} without {', '.join(absent)} "
            "(give all three std columns or none)",
            path,
        )
    if not stds and any(c in header for c in COV_COLUMNS):
        raise InputError(
            f"line {header_line}: covariance columns without std_x, std_y, std_z", path
        )
    col = {h: i for i, h in enumerate(header)}
    known = set(REQUIRED_COLUMNS) | set(_STD) | set(COV_COLUMNS)
    extra_cols = [h for h in header if h not in known]
    data = rows[1:]
    if not data:
        raise InputError("no points: the file has a header but no data rows", path)
    names, pts, covs, lines = [], [], [], []
    extra: dict[str, list] = {h: [] for h in extra_cols}
    for n, row in data:
        if len(row) != len(header):
            raise InputError(
                f"line {n}: {len(row)} cells, the header has {len(header)} columns", path
            )
        cells = [c.strip() for c in row]
        name = cells[col["name"]]
        if not name:
            raise InputError(f"line {n}: empty name", path)
        xyz = [_number(cells[col[c]], c, n, path) for c in ("x", "y", "z")]
        names.append(name)
        pts.append(xyz)
        covs.append(_covariance(cells, col, n, path))
        lines.append(n)
        for h in extra_cols:
            extra[h].append(cells[col[h]])
    return PointSet(
        tuple(names),
        np.array(pts, dtype=np.float64),
        np.array(covs, dtype=np.float64),
        np.array(lines, dtype=int),
        {h: tuple(v) for h, v in extra.items()},
        path,
    )


def _numbered_rows(text: str, path: str):
    reader = csv.reader(io.StringIO(text), strict=True)
    try:
        for row in reader:
            yield reader.line_num, row
    except csv.Error as exc:
        raise InputError(f"line {reader.line_num}: not valid CSV ({exc})", path) from None


def _number(cell: str, column: str, line: int, path: str) -> float:
    if cell == "":
        raise InputError(f"line {line}: {column} is empty", path)
    try:
        value = float(cell)
    except ValueError:
        raise InputError(f"line {line}: {column} is not a number: {cell!r}", path) from None
    if not np.isfinite(value):
        raise InputError(f"line {line}: {column} is {cell}, expected a finite number", path)
    return value


def _covariance(cells: list, col: dict, line: int, path: str) -> np.ndarray:
    stds = [cells[col[c]] if c in col else "" for c in _STD]
    offs = [cells[col[c]] if c in col else "" for c in COV_COLUMNS]
    if all(s == "" for s in stds):
        if any(o != "" for o in offs):
            raise InputError(f"line {line}: covariances given without std_x, std_y, std_z", path)
        return np.full((3, 3), np.nan)
    std = np.array([_number(s, c, line, path) for s, c in zip(stds, _STD)])
    if np.any(std < 0):
        bad = _STD[int(np.argmax(std < 0))]
        raise InputError(f"line {line}: {bad} is negative", path)
    cov = np.diag(std**2)
    for (i, j), cell, c in zip(_OFF, offs, COV_COLUMNS):
        if cell != "":
            cov[i, j] = cov[j, i] = _number(cell, c, line, path)
    scale = max(float(np.max(np.diag(cov))), np.finfo(float).tiny)
    if np.linalg.eigvalsh(cov)[0] < -_PSD_TOL * scale:
        raise InputError(
            f"line {line}: the covariance is not positive semi-definite "
            "(|cov_ab| must not exceed std_a * std_b)",
            path,
        )
    return cov


def _header(extra_columns) -> list:
    standard = list(REQUIRED_COLUMNS) + list(_STD) + list(COV_COLUMNS)
    for c in extra_columns:
        c = str(c)
        if not c or c in standard or any(ch in c for ch in ',"\n') or c.startswith("#"):
            raise InputError(f"bad extra column name {c!r}")
    return standard + [str(c) for c in extra_columns]


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot be a row name of a points or frames CSV (None if it can).

    Commas and quotes are quoted by the CSV writer; a line break or another control character,
    a leading ``#`` (a comment line) and leading or trailing spaces (stripped when read) would
    not read back as written.
    """
    name = str(name)
    if not name:
        return "the name is empty"
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        return f"the name {name!r} holds a line break or another control character"
    if name.startswith("#"):
        return f"the name {name!r} starts with '#', which marks a comment line"
    if name != name.strip():
        return f"the name {name!r} starts or ends with a space"
    return None


def _row(name: str, point, cov, extra_values) -> list:
    name = str(name)
    problem = name_problem(name)
    if problem:
        raise InputError(f"cannot write the row: {problem}")
    p = check_array(point, "point", (3,))
    cells = [name] + [f"{v:.6f}" for v in p]
    if cov is None or not np.all(np.isfinite(cov)):
        cells += [""] * 6
    else:
        c = check_array(cov, "covariance", (3, 3))
        std = np.sqrt(np.clip(np.diag(c), 0.0, None))
        cells += [f"{v:.9g}" for v in std] + [f"{c[i, j]:.9g}" for i, j in _OFF]
    return cells + [str(v) for v in extra_values]


def _line(cells: list) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()


def write_points_csv(
    path: str | os.PathLike,
    names,
    points,
    covariances=None,
    extra: dict | None = None,
) -> None:
    """Write a points CSV atomically (replacing ``path``; the caller decides whether it may).

    Parameters
    ----------
    path : str or PathLike
    names : sequence of str, length N
    points : ndarray of shape (N, 3)
        mm.
    covariances : ndarray of shape (N, 3, 3), optional
        mm^2; a point whose covariance is None or not finite gets empty std cells.
    extra : dict of str to sequence, optional
        More columns, one value per point (written with ``str``).
    """
    names = [str(n) for n in names]
    pts = check_array(points, "points", (len(names), 3))
    covs = [None] * len(names) if covariances is None else list(covariances)
    if len(covs) != len(names):
        raise InputError(f"covariances has {len(covs)} entries for {len(names)} points")
    extra = dict(extra or {})
    for key, values in extra.items():
        if len(values) != len(names):
            raise InputError(f"column {key} has {len(values)} values for {len(names)} points")
    lines = [_line(_header(extra))]
    for k, name in enumerate(names):
        lines.append(_line(_row(name, pts[k], covs[k], [v[k] for v in extra.values()])))
    atomic_write_text(path, "".join(lines))


class PointsCsvWriter:
    """Append points to a CSV one row at a time, flushed line by line (a crash keeps every row;
    a failed write, as on a full disk, removes a file the writer made: none is left cut).

    Use as a context manager::

        with PointsCsvWriter("points.csv", extra_columns=("frames",)) as out:
            out.write("p1", xyz, cov, frames=30)

    Parameters
    ----------
    path : str or PathLike
    extra_columns : sequence of str
        Columns after the standard ones; ``write`` takes their values as keyword arguments.
    mode : {"new", "overwrite", "append"}
        ``new`` refuses an existing file; ``overwrite`` replaces it, but only when the writer
        is closed (the rows go to a hidden ``.NAME.*.partial`` file in the same folder until
        then, and :meth:`discard` keeps the old file); ``append`` adds rows to an existing
        file whose header must match (or starts a new file); a file of an older version,
        whose header lacks the newer columns at its end, is first rewritten with them (empty
        cells for its rows: unknown).
    fsync : bool
        Also ``os.fsync`` after every row (survives a power cut, not only a crash).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        extra_columns=(),
        mode: str = "new",
        fsync: bool = False,
    ):
        self.path = os.fspath(path)
        self.columns = _header(extra_columns)
        self._extra = tuple(extra_columns)
        self._fsync = fsync
        self._tmp: str | None = None
        self._broken = False
        self.created = False
        exists = os.path.exists(self.path)
        if mode not in ("new", "overwrite", "append"):
            raise ValueError(f"mode must be new, overwrite or append, got {mode!r}")
        if exists and mode == "new":
            raise InputError("exists; refusing to overwrite it", self.path)
        if exists and mode == "append" and os.path.getsize(self.path) > 0:
            header = [h.lower() for h in _first_header(self.path)]
            older = _older_columns(header, self.columns)
            if header != self.columns and not older:
                raise InputError(
                    "cannot append: its columns differ (" + ", ".join(header) + ")", self.path
                )
            if _has_rows(self.path):
                read_points_csv(self.path)  # refuse to append to a malformed file
            with open(self.path, "rb") as fh:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    raise InputError("cannot append: the last line is incomplete", self.path)
            if older:  # an older version's file: it gains the newer columns, empty for its rows
                _add_columns(self.path, len(self.columns) - len(header), self.columns)
            self._fh = open(self.path, "a", encoding="utf-8", newline="")
        elif exists:  # overwrite: the old file stays until the new one is complete
            folder = os.path.dirname(os.path.abspath(self.path))
            prefix = "." + os.path.basename(self.path) + "."
            try:
                fd, self._tmp = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=".partial")
            except OSError as exc:
                raise InputError(f"cannot write ({exc.strerror})", self.path) from None
            self._fh = os.fdopen(fd, "w", encoding="utf-8", newline="")
            self._emit(_line(self.columns))
        else:
            try:
                self._fh = open(self.path, "x", encoding="utf-8", newline="")
            except OSError as exc:
                raise InputError(f"cannot write ({exc.strerror})", self.path) from None
            self.created = True
            try:
                self._emit(_line(self.columns))
            except BaseException:
                self.discard()  # no empty or cut file left under its name (a full disk)
                raise

    @property
    def failed(self) -> bool:
        """A write failed (a full disk): the file is not whole."""
        return self._broken

    def write(self, name: str, point, cov=None, **extra) -> None:
        """Append one point (mm, covariance mm^2 or None) and flush."""
        unknown = set(extra) - set(self._extra)
        if unknown:
            raise ValueError(f"unknown columns {sorted(unknown)}")
        self._emit(_line(_row(name, point, cov, [extra.get(c, "") for c in self._extra])))

    def _emit(self, text: str) -> None:
        try:
            self._fh.write(text)
            self._fh.flush()
            if self._fsync:
                os.fsync(self._fh.fileno())
        except OSError as exc:
            self._broken = True
            raise InputError(f"cannot write ({exc.strerror})", self.path) from None

    def close(self) -> None:
        """Close the file; in ``overwrite`` mode the new file replaces the old one now. After a
        failed write (a full disk) a file this writer made is removed instead: its last row
        may be cut."""
        if self._broken and (self.created or self._tmp is not None):
            self.discard()
            return
        if not self._fh.closed:
            try:
                self._fh.close()
            except OSError as exc:
                self.discard()
                raise InputError(f"cannot write ({exc.strerror})", self.path) from None
        if self._tmp is not None:
            tmp, self._tmp = self._tmp, None
            try:
                os.replace(tmp, self.path)
            except OSError as exc:
                _remove(tmp)
                raise InputError(f"cannot write ({exc.strerror})", self.path) from None

    def discard(self) -> None:
        """Close without keeping this writer's rows: an overwritten file keeps its old content,
        a file this writer created is removed; rows appended to an existing file stay."""
        if not self._fh.closed:
            try:
                self._fh.close()
            except OSError:
                pass
        if self._tmp is not None:
            _remove(self._tmp)
            self._tmp = None
        elif self.created:
            _remove(self.path)
            self.created = False

    def __enter__(self) -> PointsCsvWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and not issubclass(exc_type, KeyboardInterrupt):
            if self._tmp is not None:  # a failed run leaves an overwritten file as it was
                self.discard()
                return
        self.close()


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _first_header(path: str) -> list:
    for _, row in _numbered_rows(read_text(path), path):
        if row and not row[0].lstrip().startswith("#") and any(c.strip() for c in row):
            return [c.strip() for c in row]
    return []


def _older_columns(header: list, columns: list) -> bool:
    """``header`` is an older version's of ``columns``: the same first columns, the newer ones
    (``ball_diameter``, ``axis_x`` ... that ``measure`` added) missing at the end."""
    return 0 < len(header) < len(columns) and header == columns[: len(header)]


def _add_columns(path: str, missing: int, columns: list) -> None:
    """Rewrite ``path`` (atomically) with the header ``columns`` and ``missing`` empty cells at
    the end of every data row: an older file gains the newer columns, unknown for its rows.
    Comment and blank lines stay as they are."""
    text = read_text(path)
    out, header_done = [], False
    for line in text.splitlines(keepends=True):
        body = line.rstrip("\r\n")
        if not body.strip() or body.lstrip().startswith("#"):
            out.append(line)
            continue
        end = line[len(body) :] or "\n"
        out.append((_line(columns).rstrip("\n") if not header_done else body + "," * missing) + end)
        header_done = True
    atomic_write_text(path, "".join(out))


def _has_rows(path: str) -> bool:
    rows = [
        r
        for _, r in _numbered_rows(read_text(path), path)
        if r and not r[0].lstrip().startswith("#") and any(c.strip() for c in r)
    ]
    return len(rows) > 1


@dataclass(frozen=True)
class ProbeColumns:
    """The probe's columns of a points CSV (NaN where a cell is empty or the column absent).

    Parameters
    ----------
    ball_diameter : ndarray of shape (N,)
        mm.
    ball_diameter_std : ndarray of shape (N,)
        mm.
    axes : ndarray of shape (N, 3)
        Unit stylus directions, camera frame, from the ball's centre towards the target.
    """

    ball_diameter: np.ndarray
    ball_diameter_std: np.ndarray
    axes: np.ndarray


def probe_columns(points: PointSet) -> ProbeColumns:
    """The ``ball_diameter``, ``ball_diameter_std`` and ``axis_*`` columns of ``points``.

    Raises
    ------
    InputError
        Naming the file and line: a cell that is not a number, a diameter that is not > 0, a
        negative std, some but not all of the axis columns or cells, an axis not of unit length.
    """
    n, src, ex = len(points), points.source, points.extra
    have = [c for c in _AXIS if c in ex]
    if 0 < len(have) < 3:
        raise InputError(f"{', '.join(have)} without the other axis columns", src)

    def column(name: str, check) -> np.ndarray:
        out = np.full(n, np.nan)
        for k, cell in enumerate(ex.get(name, ("",) * n)):
            if cell != "":
                out[k] = _number(cell, name, int(points.lines[k]), src or "")
                if not check(out[k]):
                    raise InputError(f"line {points.lines[k]}: {name} is {cell}", src)
        return out

    d = column("ball_diameter", lambda v: v > 0)
    sd = column("ball_diameter_std", lambda v: v >= 0)
    axes = np.column_stack([column(c, lambda v: True) for c in _AXIS])
    known = np.isfinite(axes)
    for k in np.flatnonzero(np.any(known, axis=1) & ~np.all(known, axis=1)):
        raise InputError(f"line {points.lines[k]}: axis_x, axis_y, axis_z must all be given", src)
    norm = np.linalg.norm(axes, axis=1)
    for k in np.flatnonzero(np.isfinite(norm) & (np.abs(norm - 1.0) > _UNIT_TOL)):
        raise InputError(
            f"line {points.lines[k]}: the axis has length {norm[k]:.6g}, not a unit vector", src
        )
    return ProbeColumns(d, sd, axes)
