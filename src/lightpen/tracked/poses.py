"""Pose files recorded by optical trackers: parse them into rotations and translations.

A pose maps marker (pointer) coordinates to tracker coordinates, ``X_tracker = R X_marker + t``,
with ``t`` in mm. :func:`read_poses` is the one entry point for every format below; it returns a
:class:`PoseSet` whatever the file looked like.

Plain text (one pose a line, numbers separated by whitespace and/or commas; ``#`` starts a
comment, blank lines are ignored; CRLF allowed):

- ``quat``: ``x y z qx qy qz qw`` (7 numbers, unit quaternion with the scalar last, the order of
  SciPy's ``Rotation.from_quat`` and of NDI/LSQRRecipes exports);
- ``quat-wxyz``: ``x y z qw qx qy qz`` (7 numbers, scalar first). A file cannot tell which of the
  two quaternion orders it uses, so ``auto`` reads 7 numbers as ``quat``; choose ``quat-wxyz``
  explicitly (the pivot fit tells: the wrong order leaves residuals of tens of mm);
- ``matrix34``: the top three rows of the 4 x 4 transform, row-major (``R11 R12 R13 tx R21 ...``);
- ``matrix44``: all 16 numbers row-major; the last row must be ``0 0 0 1``. A 4 x 4 matrix may
  also be written over four lines of 4 numbers (as NifTK and scikit-surgery store each pose):
  lines of 4 numbers are read in blocks of four (of three for ``matrix34``).

``auto`` picks the format from the number of values (7, 12, 16, or 4 a line); every line must
have the same.

A folder of such files (``read_poses(folder)``): every visible regular file in it, in natural
name order (``pose2`` before ``pose10``), each holding one or more poses, e.g. one 4 x 4 matrix a
file as NifTK/scikit-surgery record NDI trackers. Each pose is labelled by its file name.

``sequence``: PLUS/IGSIO sequence files (``.igs.mha``, ``.seq.mha``, ``.mha``, ``.mhd``,
``.igs.nrrd``, ``.seq.nrrd``, ``.nrrd``; chosen by ``auto`` from the name or from a header that
starts with ``ObjectType``/``NDims`` or ``NRRD``). Only the text header is read: per frame,
``Seq_FrameNNNN_<Name>Transform = 16 numbers`` (row-major 4 x 4, mm; ``:=`` in NRRD) with
``Seq_FrameNNNN_<Name>TransformStatus = OK`` and optionally ``Seq_FrameNNNN_Timestamp`` (s).
``transform`` chooses ``<Name>`` (e.g. ``StylusToReference``; with or without the trailing
``Transform``); it may be left out when the file holds one transform only. Frames whose status is
not ``OK`` are skipped (listed in :attr:`PoseSet.skipped`).

``ndi-csv``: NDI Track / ToolBox / CAPI CSV exports: a header row and one row per sample, with
per tool the columns ``Q0, Qx, Qy, Qz, Tx, Ty, Tz`` (unit quaternion scalar first, mm). Several
tools a file: ``transform`` chooses one by the value of its ``Tool``/``ToolInfo``/``Port``
column (or ``tool 1``, ``tool 2``, ... by position). Rows whose numbers are empty or ``MISSING``,
or whose ``State``/``TransformStatus`` says missing, disabled or invalid, are skipped.
``auto`` recognises the header.

Validation (each failure is an :class:`~lightpen.errors.InputError` naming the file and the line,
frame or file): quaternion norms must be 1 within :data:`QUAT_TOL`, rotation blocks orthonormal
within :data:`ROTATION_TOL` (largest entry of ``|R^T R - I|``) with determinant +1, no NaN or
infinity. Accepted values are then projected exactly onto unit quaternions / SO(3) (SciPy
``Rotation``), which removes the rounding of the printed digits.
"""

from __future__ import annotations

import csv
import io
import os
import re
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InputError
from ..fileio import check_input_file, read_text

__all__ = [
    "FORMATS",
    "QUAT_TOL",
    "ROTATION_TOL",
    "SEQUENCE_SUFFIXES",
    "PoseSet",
    "read_poses",
    "parse_poses",
    "parse_sequence",
    "parse_ndi_csv",
    "reinterpret_quaternions",
]

FORMATS = ("auto", "quat", "quat-wxyz", "matrix34", "matrix44", "sequence", "ndi-csv")
_TEXT_FORMATS = ("auto", "quat", "quat-wxyz", "matrix34", "matrix44")
_COUNTS = {"quat": 7, "quat-wxyz": 7, "matrix34": 12, "matrix44": 16}
_AUTO = {7: "quat", 12: "matrix34", 16: "matrix44"}
SEQUENCE_SUFFIXES = (".igs.mha", ".seq.mha", ".mha", ".mhd", ".igs.nrrd", ".seq.nrrd", ".nrrd")

# |‖q‖ - 1| allowed before a quaternion is called non-unit. Trackers print 6+ significant digits
# (norm errors ~1e-6 in the real recordings); 1e-3 still refuses columns that are not a quaternion.
QUAT_TOL = 1e-3
# Largest |R^T R - I| entry allowed in a matrix file. Six printed digits leave up to ~5e-4 in real
# recordings (cas-assignment); 1e-2 (a 0.5 % scale or 0.6 deg shear) refuses anything that is not
# a rotation, e.g. a transposed or scaled block, while the projection onto SO(3) absorbs rounding.
ROTATION_TOL = 1e-2
# The last row of a 4 x 4 matrix must be (0, 0, 0, 1) within this (it is printed exactly).
_HOMOGENEOUS_TOL = 1e-6

_SPLIT = re.compile(r"\s*,\s*|\s+")
_NDI_COLUMNS = ("q0", "qx", "qy", "qz", "tx", "ty", "tz")
_NDI_TOOL_COLUMNS = (
    "tool",
    "tools",
    "toolinfo",
    "tool info",
    "tool name",
    "port",
    "port no.",
    "port no",
    "porthandle",
    "port handle",
    "toolhandle",
    "tool handle",
)
_NDI_STATUS_COLUMNS = ("transformstatus", "transform status", "state", "status")
_NDI_BAD_STATUS = ("missing", "disabled", "invalid", "not ")
_HEADER_CHUNK = 1 << 16
_MAX_HEADER = 64 << 20  # a sequence header longer than 64 MB is not a header


@dataclass(frozen=True)
class PoseSet:
    """Poses read from a tracker file, folder or sequence.

    Parameters
    ----------
    rotations : ndarray of shape (N, 3, 3)
        marker2tracker rotations (exact rotations after projection).
    translations : ndarray of shape (N, 3)
        marker2tracker translations, mm.
    lines : ndarray of shape (N,)
        Position of each pose in its source: the 1-based line number in a text file or CSV, the
        frame number of a sequence file, the 1-based position in a folder's name order.
    format : str
        The format used (never ``auto``).
    source : str or None
        The file or folder the poses came from.
    labels : tuple of str
        How messages name each pose (``line 12``, ``frame 0003``, a file name); default from
        ``lines``.
    times : ndarray of shape (N,) or None
        Time stamps, s (sequence files that carry them), else None.
    skipped : tuple of (str, str)
        ``(label, reason)`` of the entries that hold no usable pose (status not OK, missing).
    transform : str or None
        The transform or tool chosen in a sequence file or NDI CSV.
    """

    rotations: np.ndarray
    translations: np.ndarray
    lines: np.ndarray
    format: str
    source: str | None = None
    labels: tuple = ()
    times: np.ndarray | None = None
    skipped: tuple = field(default=())
    transform: str | None = None

    def __post_init__(self):
        if not self.labels:
            object.__setattr__(self, "labels", tuple(f"line {int(n)}" for n in self.lines))

    def __len__(self) -> int:
        return int(self.lines.size)

    @property
    def unit(self) -> str:
        """What one pose is called in this source: ``line``, ``frame``, ``file`` or ``row``."""
        if self.format == "sequence":
            return "frame"
        if self.format == "ndi-csv":
            return "row"
        if self.source is not None and os.path.isdir(self.source):
            return "file"
        return "line"


def read_poses(path: str | os.PathLike, fmt: str = "auto", transform: str | None = None) -> PoseSet:
    """Read poses from any supported file or folder (see the module docstring for the formats).

    Parameters
    ----------
    path : str or path-like
        A pose file, a PLUS/IGSIO sequence file, an NDI CSV export, or a folder of pose files.
    fmt : {"auto", "quat", "quat-wxyz", "matrix34", "matrix44", "sequence", "ndi-csv"}
    transform : str, optional
        The transform (sequence files) or tool (NDI CSV) to read; needed when there are several.

    Returns
    -------
    PoseSet

    Raises
    ------
    InputError
        Unreadable file, malformed line, non-unit quaternion, non-rotation, NaN or infinity, an
        absent or ambiguous transform, or no pose at all; the message names the line or frame.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import numpy as np
    >>> import lightpen
    >>> truth = lightpen.Truth.load("session/truth.json")  # its true poses, as a tracker's
    >>> with open("poses.txt", "w") as f:  # one 3 x 4 [R | t] a line
    ...     for R, t in zip(truth.rotations, truth.translations):
    ...         _ = f.write(" ".join(f"{v:.9f}" for v in np.c_[R, t].ravel()) + "\\n")
    >>> poses = lightpen.read_poses("poses.txt")
    >>> poses.format, poses.rotations.shape, poses.translations.shape
    ('matrix34', (22, 3, 3), (22, 3))
    >>> pivot = lightpen.robust_pivot(poses.rotations, poses.translations)
    >>> bool(np.allclose(pivot.tip, truth.tip, atol=1e-6))  # mm
    True
    """
    path = os.fspath(path)
    if fmt not in FORMATS:
        raise InputError(f"unknown pose format {fmt!r}, expected one of {', '.join(FORMATS)}")
    if os.path.isdir(path):
        if fmt not in _TEXT_FORMATS:
            raise InputError(f"is a folder; format {fmt} is read from one file", path)
        _no_transform(transform, "a folder of pose files", path)
        return _read_folder(path, fmt)
    check_input_file(path)  # a pipe would block the sniffing below
    kind = fmt
    if fmt == "auto" and _looks_like_sequence(path):
        kind = "sequence"
    if kind == "sequence":
        return parse_sequence(_read_sequence_header(path), transform, source=path)
    text = read_text(path)
    if kind == "ndi-csv" or (kind == "auto" and _ndi_header(text) is not None):
        return parse_ndi_csv(text, transform, source=path)
    _no_transform(transform, "a plain pose file", path)
    return parse_poses(text, fmt, source=path)


def _no_transform(transform, what, source):
    if transform is not None:
        raise InputError(
            f"--transform {transform} applies to sequence files and NDI CSV exports, not to {what}",
            source,
        )


def parse_poses(text: str, fmt: str = "auto", source: str | None = None) -> PoseSet:
    """Parse the text of a plain pose file; ``source`` names it in error messages.

    Parameters
    ----------
    text : str
    fmt : {"auto", "quat", "quat-wxyz", "matrix34", "matrix44"}
    source : str, optional

    Returns
    -------
    PoseSet
    """
    if fmt not in _TEXT_FORMATS:
        raise InputError(f"unknown pose format {fmt!r}, expected one of {', '.join(_TEXT_FORMATS)}")
    entries = []
    for number, raw in enumerate(text.splitlines(), start=1):
        body = raw.split("#", 1)[0].strip().rstrip(",").strip()
        if body:
            entries.append((number, _parse_numbers(body, number, source)))
    if not entries:
        raise InputError("no poses found (only blank or comment lines)", source)
    if len(entries[0][1]) == 4 and fmt in ("auto", "matrix44", "matrix34"):
        rows, lines, fmt = _matrix_blocks(entries, fmt, source)
    else:
        rows, lines, fmt = _one_pose_a_line(entries, fmt, source)
    data = np.array(rows, dtype=np.float64)
    line_numbers = np.array(lines, dtype=np.int64)
    labels = [f"line {n}" for n in lines]
    if fmt in ("quat", "quat-wxyz"):
        rotations, translations = _from_quaternions(data, fmt, labels, source)
    else:
        rotations, translations = _from_matrices(data, fmt, labels, source)
    return PoseSet(rotations, translations, line_numbers, fmt, source)


def _one_pose_a_line(entries, fmt, source):
    count = _COUNTS.get(fmt)
    first_line = None
    rows, lines = [], []
    for number, values in entries:
        if count is None:  # auto: the first data line decides
            if len(values) not in _AUTO:
                raise InputError(
                    f"line {number}: {len(values)} numbers; expected 7 (x y z qx qy qz qw), "
                    "12 (3 x 4 matrix), 16 (4 x 4 matrix) or 4 a line (a matrix over 4 lines)",
                    source,
                )
            count, fmt, first_line = len(values), _AUTO[len(values)], number
        elif len(values) != count:
            where = f"line {first_line} has {count}" if first_line else f"format {fmt} has {count}"
            raise InputError(f"line {number}: {len(values)} numbers, but {where}", source)
        rows.append(values)
        lines.append(number)
    return rows, lines, fmt


def _matrix_blocks(entries, fmt, source):
    """Lines of 4 numbers: a matrix over 4 lines (3 for matrix34), the first line labels it."""
    first = entries[0][0]
    for number, values in entries:
        if len(values) != 4:
            raise InputError(
                f"line {number}: {len(values)} numbers, but line {first} has 4 "
                "(a matrix written over several lines)",
                source,
            )
    if fmt == "auto":  # four lines a matrix unless only three fit (a 3 x 4 over three lines)
        n = len(entries)
        four = (n >= 4 and _is_last_row(entries[3][1])) or n % 3 != 0
        fmt = "matrix44" if four else "matrix34"
    size = 4 if fmt == "matrix44" else 3
    if len(entries) % size != 0:
        last = entries[-(len(entries) % size)][0]
        raise InputError(
            f"line {last}: an incomplete matrix ({len(entries) % size} of {size} lines) at the end",
            source,
        )
    rows, lines = [], []
    for k in range(0, len(entries), size):
        block = entries[k : k + size]
        rows.append([v for _, values in block for v in values])
        lines.append(block[0][0])
    return rows, lines, fmt


def _is_last_row(values) -> bool:
    return bool(np.abs(np.asarray(values, float) - [0.0, 0.0, 0.0, 1.0]).max() <= _HOMOGENEOUS_TOL)


def _natural_key(name: str):
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _read_folder(path: str, fmt: str) -> PoseSet:
    names = sorted(
        (
            n
            for n in os.listdir(path)
            if not n.startswith(".") and os.path.isfile(os.path.join(path, n))
        ),
        key=_natural_key,
    )
    if not names:
        raise InputError("the folder holds no pose files", path)
    rotations, translations, labels = [], [], []
    formats: set[str] = set()
    for name in names:
        file = os.path.join(path, name)
        if _looks_like_sequence(file):
            raise InputError(
                "is a sequence file inside a folder of pose files; give it on its own", file
            )
        poses = parse_poses(read_text(file), fmt, source=file)
        if formats and poses.format not in formats:
            raise InputError(
                f"format {poses.format}, but the files before it are {formats.pop()}", file
            )
        formats.add(poses.format)
        rotations.append(poses.rotations)
        translations.append(poses.translations)
        labels += [name] if len(poses) == 1 else [f"{name} {lab}" for lab in poses.labels]
    n = len(labels)
    return PoseSet(
        np.concatenate(rotations),
        np.concatenate(translations),
        np.arange(1, n + 1, dtype=np.int64),
        formats.pop(),
        path,
        tuple(labels),
    )


# ---------------------------------------------------------------------------------------------
# PLUS / IGSIO sequence files


def _looks_like_sequence(path: str) -> bool:
    lower = path.lower()
    if lower.endswith(SEQUENCE_SUFFIXES):
        return True
    try:
        with open(path, "rb") as fh:
            head = fh.read(64).lstrip()
    except OSError:
        return False
    return head.startswith((b"NRRD", b"ObjectType", b"NDims"))


def _read_sequence_header(path: str) -> str:
    """The text header of a MetaIO (.mha/.mhd) or NRRD sequence file, without the pixel data."""
    data = b""
    end = None
    try:
        with open(path, "rb") as fh:
            while end is None:
                # read sizes double: a header of n bytes costs O(n) whatever its length
                chunk = fh.read(max(_HEADER_CHUNK, len(data)))
                if not chunk:
                    break
                data += chunk
                end = _header_end(data)
                if end is None and len(data) > _MAX_HEADER:
                    raise InputError("no end of the header in its first 64 MB", path)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from None
    if end is not None:
        data = data[:end]
    return data.decode("utf-8", errors="replace")


def _header_end(data: bytes) -> int | None:
    if data.lstrip().startswith(b"NRRD"):
        for sep in (b"\r\n\r\n", b"\n\n"):
            k = data.find(sep)
            if k >= 0:
                return k
        return None
    m = re.search(rb"(^|\n)ElementDataFile[ \t]*=[^\n]*", data)
    if m is None or m.end() == len(data):  # the line may not be complete yet
        return None
    return m.end()


_SEQ_FIELD = re.compile(r"^\s*Seq_Frame(\d+)_([^=:\s]+)\s*:?=\s*(.*?)\s*$")


def parse_sequence(text: str, transform: str | None = None, source: str | None = None) -> PoseSet:
    """Parse the header text of a PLUS/IGSIO sequence file.

    Parameters
    ----------
    text : str
        The header (MetaIO ``key = value`` or NRRD ``key:=value`` lines).
    transform : str, optional
        ``<Name>`` of the ``Seq_FrameNNNN_<Name>Transform`` fields to read; may be omitted when
        the file holds one transform. ``AToB`` that the file does not hold is composed, as PLUS's
        transform repository does, from ``AToC`` and ``BToC`` that it holds
        (``inv(BToC) @ AToC``, e.g. StylusToReference from StylusToTracker and
        ReferenceToTracker), over the frames where both are OK.
    source : str, optional

    Returns
    -------
    PoseSet
        Format ``sequence``; ``lines`` are the frame numbers; ``times`` the time stamps if every
        used frame has one.
    """
    frames: dict = {}
    for line in text.splitlines():
        m = _SEQ_FIELD.match(line)
        if m:
            frames.setdefault(m.group(1), {})[m.group(2)] = m.group(3)
    names = sorted(
        {
            key[: -len("Transform")]
            for fields in frames.values()
            for key in fields
            if key.endswith("Transform") and len(key) > len("Transform")
        }
    )
    if not names:
        raise InputError(
            "no Seq_FrameNNNN_<Name>Transform fields: not a tracked sequence file", source
        )
    composed = _composition(transform, names)
    if composed is None:
        name = _choose(transform, names, "transform", source, "the file holds")
        parts: tuple[str, ...] = (name,)
    else:
        parts, name = composed, str(transform).removesuffix("Transform")
    keys = sorted(frames, key=int)
    usable = [_frame_matrices(frames, keys, part, source) for part in parts]
    skipped = []
    for key in keys:
        why = next((u[key] for u in usable if isinstance(u[key], str)), None)
        if why is not None:
            skipped.append((f"frame {key}", why))
    good = [key for key in keys if all(not isinstance(u[key], str) for u in usable)]
    if not good:
        why = ", ".join(sorted({r for _, r in skipped}))
        raise InputError(
            f"no frame holds a usable {name}Transform ({len(skipped)} frames: {why})", source
        )
    labels = [f"frame {key}" for key in good]
    matrices = []
    for u in usable:
        rotations, translations = _from_matrices(
            np.array([u[key] for key in good], dtype=np.float64), "matrix44", labels, source
        )
        M = np.tile(np.eye(4), (len(good), 1, 1))
        M[:, :3, :3], M[:, :3, 3] = rotations, translations
        matrices.append(M)
    pose = matrices[0] if len(matrices) == 1 else np.linalg.solve(matrices[1], matrices[0])
    t = np.array([_timestamp(frames[key]) for key in good], dtype=np.float64)
    return PoseSet(
        Rotation.from_matrix(pose[:, :3, :3]).as_matrix(),
        pose[:, :3, 3].copy(),
        np.array([int(key) for key in good], dtype=np.int64),
        "sequence",
        source,
        tuple(labels),
        t if np.all(np.isfinite(t)) else None,
        tuple(skipped),
        name,
    )


def _composition(transform, names) -> tuple[str, str] | None:
    """``(AToC, BToC)`` for a wanted ``AToB`` the file does not hold, or None."""
    if transform is None:
        return None
    wanted = transform.removesuffix("Transform")
    if wanted in names or wanted.lower() in (n.lower() for n in names) or "To" not in wanted:
        return None
    a, b = wanted.split("To", 1)
    for name in names:
        if name.startswith(a + "To"):
            c = name[len(a) + 2 :]
            if f"{b}To{c}" in names:
                return name, f"{b}To{c}"
    return None


def _frame_matrices(frames, keys, name, source) -> dict:
    """Per frame key, the 16 numbers of ``<name>Transform``, or why the frame has none."""
    out: dict = {}
    for key in keys:
        fields = frames[key]
        status = fields.get(f"{name}TransformStatus", "OK")
        if f"{name}Transform" not in fields:
            out[key] = f"no {name}Transform"
        elif status.strip().upper() != "OK":
            out[key] = f"status {status.strip() or 'empty'}"
        else:
            label = f"frame {key}"
            values = _parse_numbers(fields[f"{name}Transform"], label, source)
            if len(values) != 16:
                raise InputError(
                    f"{label}: {name}Transform has {len(values)} numbers, expected 16", source
                )
            out[key] = values
    return out


def _timestamp(fields) -> float:
    stamp = fields.get("Timestamp")
    try:
        return float(stamp) if stamp is not None else np.nan
    except ValueError:
        return np.nan


def _choose(wanted, names, what, source, holds):
    listed = ", ".join(names)
    if wanted is None:
        if len(names) == 1:
            return names[0]
        raise InputError(
            f"{holds} several {what}s ({listed}): choose one with --transform NAME", source
        )
    for cand in (wanted, wanted[: -len("Transform")] if wanted.endswith("Transform") else None):
        if cand in names:
            return cand
    folded = [n for n in names if n.lower() == wanted.lower().removesuffix("transform")]
    if len(folded) == 1:
        return folded[0]
    raise InputError(f"no {what} {wanted!r}; {holds}: {listed}", source)


# ---------------------------------------------------------------------------------------------
# NDI Track / ToolBox CSV exports


def _csv_rows(text: str, source):
    reader = csv.reader(io.StringIO(text))
    try:
        for row in reader:
            yield reader.line_num, row
    except csv.Error as exc:
        raise InputError(f"line {reader.line_num}: not valid CSV ({exc})", source) from None


def _column_is(name: str, wanted: str) -> bool:
    name = name.strip().lower()
    return name == wanted or (name.endswith(wanted) and name[-len(wanted) - 1] in " _.:-")


def _ndi_header(text: str):
    """(line number, header cells, block starts) of an NDI CSV export, or None."""
    for number, raw in enumerate(text.splitlines()[:50], start=1):
        body = raw.strip()
        if not body or body.startswith("#") and "q0" not in body.lower():
            continue
        if "," not in body:
            return None
        cells = next(csv.reader([raw]))
        starts = [
            i
            for i in range(len(cells) - 6)
            if all(_column_is(cells[i + j], c) for j, c in enumerate(_NDI_COLUMNS))
        ]
        return (number, cells, starts) if starts else None
    return None


def parse_ndi_csv(text: str, transform: str | None = None, source: str | None = None) -> PoseSet:
    """Parse an NDI Track/ToolBox CSV export (``Q0, Qx, Qy, Qz, Tx, Ty, Tz`` per tool).

    Parameters
    ----------
    text : str
    transform : str, optional
        The tool: its name (the value of its Tool/ToolInfo/Port column) or ``tool K``.
    source : str, optional

    Returns
    -------
    PoseSet
        Format ``ndi-csv``; ``lines`` are the CSV line numbers.
    """
    found = _ndi_header(text)
    if found is None:
        raise InputError(
            "no header row with the columns Q0, Qx, Qy, Qz, Tx, Ty, Tz: not an NDI CSV export",
            source,
        )
    header_line, header, starts = found
    data = [
        (n, row)
        for n, row in _csv_rows(text, source)
        if n > header_line and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")
    ]
    tools = _ndi_tools(header, starts, data)
    names = [t[0] for t in tools]
    if len(set(names)) < len(names):  # the same tool name twice: fall back to positions
        tools = [(f"tool {b + 1}", s, st) for b, (_, s, st) in enumerate(tools)]
        names = [t[0] for t in tools]
    by_position = re.fullmatch(r"tool (\d+)", (transform or "").strip().lower())
    if by_position and 1 <= int(by_position.group(1)) <= len(names):
        chosen = names[int(by_position.group(1)) - 1]
    else:
        chosen = _choose(transform, names, "tool", source, "the export holds")
    _, s, status_col = tools[names.index(chosen)]
    rows, lines, skipped = _ndi_rows(data, s, status_col, source)
    if not rows:
        raise InputError(f"no usable row for {chosen} ({len(skipped)} rows skipped)", source)
    labels = [f"line {n}" for n in lines]
    rotations, translations = _from_quaternions(
        np.array(rows, dtype=np.float64), "quat-wxyz", labels, source
    )
    return PoseSet(
        rotations,
        translations,
        np.array(lines, dtype=np.int64),
        "ndi-csv",
        source,
        tuple(labels),
        None,
        tuple(skipped),
        chosen,
    )


def _ndi_tools(header, starts, data) -> list:
    """``(name, first column, status column)`` of each tool block of an NDI CSV export."""
    tools = []  # (name, start, tool column, status column)
    for b, s in enumerate(starts):
        lo = starts[b - 1] + 7 if b else 0
        region = range(lo, s)
        tool_col = next((i for i in region if header[i].strip().lower() in _NDI_TOOL_COLUMNS), None)
        status_col = next(
            (i for i in reversed(region) if header[i].strip().lower() in _NDI_STATUS_COLUMNS),
            None,
        )
        if status_col is None:  # NDI Track puts the state after the block's error column
            hi = starts[b + 1] if b + 1 < len(starts) else len(header)
            status_col = next(
                (i for i in range(s + 7, hi) if header[i].strip().lower() in _NDI_STATUS_COLUMNS),
                None,
            )
        name = None
        if tool_col is not None:
            name = next(
                (
                    row[tool_col].strip()
                    for _, row in data
                    if tool_col < len(row) and row[tool_col].strip()
                ),
                None,
            )
        tools.append((name or f"tool {b + 1}", s, status_col))
    return tools


def _ndi_rows(data, s, status_col, source):
    """The ``x y z qw qx qy qz`` rows of the tool whose block starts at column ``s``."""
    rows, lines, skipped = [], [], []
    for n, row in data:
        label = f"line {n}"
        if len(row) < s + 7:
            skipped.append((label, "row ends before the tool's columns"))
            continue
        cells = [c.strip() for c in row[s : s + 7]]
        if status_col is not None and status_col < len(row):
            status = row[status_col].strip()
            if any(word in status.lower() for word in _NDI_BAD_STATUS):
                skipped.append((label, f"state {status}"))
                continue
        if any(c == "" or c.upper() == "MISSING" for c in cells):
            skipped.append((label, "missing"))
            continue
        values = []
        for c, col in zip(cells, _NDI_COLUMNS):
            try:
                v = float(c)
            except ValueError:
                raise InputError(
                    f"{label}: {col.capitalize()} is not a number: {c[:30]!r}", source
                ) from None
            if not np.isfinite(v):
                raise InputError(f"{label}: NaN or infinite value {c!r}", source)
            values.append(v)
        rows.append(values[4:7] + values[0:4])  # x y z qw qx qy qz
        lines.append(n)
    return rows, lines, skipped


def reinterpret_quaternions(poses: PoseSet) -> PoseSet:
    """The same quaternion file read with the other component order (``quat`` <-> ``quat-wxyz``).

    A file cannot say which order it uses; fitting both and comparing residuals can (the wrong
    order leaves tens of mm). Recovering the quaternions from the rotations is exact up to sign,
    which a quaternion's rotation does not depend on.

    Parameters
    ----------
    poses : PoseSet
        Read with format ``quat`` or ``quat-wxyz``.

    Returns
    -------
    PoseSet
    """
    if poses.format not in ("quat", "quat-wxyz"):
        raise ValueError(f"poses were read as {poses.format}, not as quaternions")
    q = Rotation.from_matrix(poses.rotations).as_quat()  # scalar last, as SciPy orders it
    if poses.format == "quat":  # the file's (a, b, c, d) were (x, y, z, w); now (w, x, y, z)
        other, fmt = np.roll(q, -1, axis=1), "quat-wxyz"
    else:  # the file's (a, b, c, d) = (w, x, y, z) are stored as (b, c, d, a); now (a, b, c, d)
        other, fmt = np.roll(q, 1, axis=1), "quat"
    return replace(poses, rotations=Rotation.from_quat(other).as_matrix(), format=fmt)


def _parse_numbers(body: str, number, source: str | None) -> list[float]:
    """Numbers of one line; ``number`` is its line number or a label such as ``frame 0003``."""
    where = f"line {number}" if isinstance(number, (int, np.integer)) else str(number)
    values = []
    for token in _SPLIT.split(body):
        if token == "":
            raise InputError(f"{where}: empty field", source)
        try:
            value = float(token)
        except ValueError:
            raise InputError(f"{where}: not a number: {token[:30]!r}", source) from None
        if not np.isfinite(value):
            raise InputError(f"{where}: NaN or infinite value {token!r}", source)
        values.append(value)
    return values


def _from_quaternions(data, fmt, lines, source):
    q = data[:, 3:7] if fmt == "quat" else data[:, [4, 5, 6, 3]]  # to scalar-last
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_TOL)
    if bad.size:
        k = bad[0]
        raise InputError(
            f"{lines[k]}: quaternion norm {norm[k]:.6g} is not 1 (tolerance {QUAT_TOL:g}); "
            f"{bad.size} such pose(s)",
            source,
        )
    rotations = Rotation.from_quat(q).as_matrix()  # normalizes
    return rotations, data[:, :3].copy()


def _from_matrices(data, fmt, lines, source):
    if fmt == "matrix44":
        M = data.reshape(-1, 4, 4)
        last = M[:, 3, :]
        bad = np.flatnonzero(np.abs(last - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > _HOMOGENEOUS_TOL)
        if bad.size:
            k = bad[0]
            hint = ""
            if np.allclose(M[k, :3, 3], 0.0) and abs(M[k, 3, 3] - 1.0) <= _HOMOGENEOUS_TOL:
                hint = " (the translation is in the last row: the matrix looks column-major)"
            raise InputError(
                f"{lines[k]}: last row of the 4 x 4 matrix is "
                f"{np.array2string(last[k], precision=4)}, expected [0 0 0 1]{hint}",
                source,
            )
        M = M[:, :3, :]
    else:
        M = data.reshape(-1, 3, 4)
    R = M[:, :, :3]
    err = np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > ROTATION_TOL) | (det <= 0.0))
    if bad.size:
        k = bad[0]
        raise InputError(
            f"{lines[k]}: rotation part is not a rotation (max |R^T R - I| = {err[k]:.3g}, "
            f"tolerance {ROTATION_TOL:g}; det = {det[k]:.4g}); {bad.size} such pose(s)",
            source,
        )
    rotations = Rotation.from_matrix(R).as_matrix()  # nearest rotation
    return rotations, M[:, :, 3].copy()
