"""Helpers shared by the sub-commands: output safety, number formatting, the LED diameter."""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import tempfile

import numpy as np

from ..errors import InputError, LightpenError
from ..fileio import check_output_path, remove_stale_temporaries

__all__ = [
    "add_led_diameter_arguments",
    "check_led_diameter",
    "add_force_argument",
    "check_output_folder",
    "check_outputs",
    "check_overlay_folder",
    "check_folder_entries",
    "StagedOverlays",
    "report_written",
    "seed_type",
    "staged_folder",
    "fmt_vec",
    "folder_name",
    "led_diameter",
    "plural",
    "fmt_std",
]


def _same(a: str, b: str) -> bool:
    try:
        if os.path.exists(a) and os.path.exists(b):
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


def _inside(path: str, folder: str) -> bool:
    real, top = os.path.realpath(path), os.path.realpath(folder)
    return os.path.commonpath([real, top]) == top and real != top


def _read_from_folder(path: str) -> bool:
    """Would a command that reads a folder read ``path`` in it (an image file)?"""
    from ..detect.images import IMAGE_EXTENSIONS  # the image stack only when a folder is read

    return os.path.splitext(path)[1].lower() in IMAGE_EXTENSIONS


def check_outputs(
    outputs: dict,
    inputs: list,
    force: bool = False,
    existing_ok: tuple = (),
) -> None:
    """The one output rule of every command, checked before any work is done.

    Refuses, with an :class:`InputError` naming the path: an output that names a folder; an
    output that is one of the inputs, or an image inside a folder given as input (a file the
    command reads there, or would read next time); two outputs that
    name the same file; an existing output without ``--force``; an output whose folder does not
    exist, is a file or cannot be written into.

    Parameters
    ----------
    outputs : dict of str to str or None
        Option name -> path (None entries are ignored).
    inputs : list of str or None
        Paths the command reads (files or folders).
    force : bool
        ``--force`` was given: existing outputs may be replaced.
    existing_ok : tuple of str
        Options whose existing file is allowed anyway (``measure --append``).
    """
    ins = [os.fspath(p) for p in inputs if p]
    seen: dict[str, str] = {}
    for option, out in outputs.items():
        if not out:
            continue
        out = os.fspath(out)
        if os.path.isdir(out):
            raise InputError(f"{option} names a folder, expected a file path", out)
        for src in ins:
            if _same(out, src):
                raise InputError(f"{option} names an input file; refusing to overwrite it", out)
            if os.path.isdir(src) and _inside(out, src) and _read_from_folder(out):
                raise InputError(
                    f"{option} names an image inside the input folder {src}: it is (or would "
                    "be read as) an input; write it elsewhere",
                    out,
                )
        if os.path.exists(out) and not os.path.isfile(out):
            raise InputError(f"{option} is not a regular file (a device or a pipe)", out)
        key = os.path.realpath(out)
        if key in seen:
            raise InputError(f"{option} and {seen[key]} name the same file", out)
        seen[key] = option
        if os.path.lexists(out) and not force and option not in existing_ok:
            raise InputError("already exists; use --force to replace it", out)
        check_output_path(out)


def check_output_folder(folder: str, inputs: list) -> None:
    """A folder output (``simulate --out``, ``demo --out``): not an input, its parent writable."""
    folder = os.fspath(folder)
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise InputError("exists and is not a folder", folder)
    for src in (os.fspath(p) for p in inputs if p):
        if _same(folder, src) or (os.path.isdir(src) and _inside(folder, src)):
            raise InputError("is an input or inside an input folder; write elsewhere", folder)
    parent = os.path.dirname(os.path.abspath(folder))
    if not os.path.isdir(parent):
        what = "does not exist" if not os.path.exists(parent) else "is a file, not a folder"
        raise InputError(f"cannot write: folder {parent} {what}", folder)
    target = folder if os.path.isdir(folder) else parent
    if not os.access(target, os.W_OK | os.X_OK):
        raise InputError(f"cannot write: folder {target} is not writable", folder)


def _make_stage(folder: str) -> tuple[str, bool]:
    """A hidden temporary folder beside (or in) ``folder``, and whether ``folder`` exists."""
    exists = os.path.isdir(folder)
    where = folder if exists else os.path.dirname(os.path.abspath(folder))
    try:
        remove_stale_temporaries(where)
        tmp = tempfile.mkdtemp(dir=where, prefix=f".lightpen-tmp-{os.getpid()}-")
    except OSError as exc:
        raise InputError(f"cannot write ({exc.strerror})", folder) from None
    if not exists:  # mkdtemp makes 0700; the folder it becomes gets the usual permissions
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
    return tmp, exists


def _move_stage(tmp: str, folder: str) -> None:
    """Move the staged entries into ``folder`` (the staging folder becomes it if missing)."""
    try:
        if not os.path.isdir(folder):
            os.replace(tmp, folder)
            return
        for name in sorted(os.listdir(tmp)):
            src, dest = os.path.join(tmp, name), os.path.join(folder, name)
            if os.path.isdir(dest) and not os.path.islink(dest):
                shutil.rmtree(dest)
            os.replace(src, dest)
    except OSError as exc:
        raise InputError(f"cannot write ({exc.strerror})", folder) from None


def _rename_source(exc: LightpenError, tmp: str, folder: str) -> LightpenError:
    """The error with the output folder named instead of the hidden staging folder."""
    if exc.source and exc.source.startswith(tmp):
        return type(exc)(exc.message, folder + exc.source[len(tmp) :])
    return exc


def check_folder_entries(folder: str, names, inputs: list) -> None:
    """Refuse a folder output whose entries ``names`` are, or hold, one of the inputs.

    Parameters
    ----------
    folder : str
    names : iterable of str
        The files and sub-folders the command writes into ``folder`` (replaced with --force).
    inputs : list of str or None
    """
    folder = os.fspath(folder)
    for name in names:
        entry = os.path.join(folder, name)
        for src in (os.fspath(p) for p in inputs if p):
            if _same(entry, src) or _inside(src, entry):
                raise InputError(
                    f"{name} in it would replace the input {src}; write elsewhere", folder
                )


@contextlib.contextmanager
def staged_folder(folder: str):
    """Yield a hidden temporary folder to write a folder's outputs into; on success move them.

    A run killed half-way leaves only the hidden ``.lightpen-tmp-<pid>-*`` folder (which blocks
    nothing, and the next run in the same place removes), never a half session under the names
    the next run checks. Entries of the same
    name in ``folder`` are replaced (the caller has checked ``--force``).
    """
    folder = os.fspath(folder)
    tmp, _ = _make_stage(folder)
    try:
        try:
            yield tmp
        except LightpenError as exc:  # name the output folder, not the hidden one
            renamed = _rename_source(exc, tmp, folder)
            if renamed is exc:
                raise
            raise renamed from None
        _move_stage(tmp, folder)
    finally:
        if os.path.isdir(tmp):
            shutil.rmtree(tmp, ignore_errors=True)


OVERLAY_OPTION = "--overlay"


def check_overlay_folder(folder, inputs: list, outputs: dict, force: bool = False) -> None:
    """``--overlay DIR`` under the output rule, checked before any work is done.

    Refuses, naming the folder: a folder that images are read from (an input folder, or a
    session folder's ``group1/`` or ``group2/``) or that holds an input image (an overlay would
    replace it, or be read with it next time); another output
    that is the folder or an image in it (an overlay may take its name); a folder that already
    holds PNG files, without ``--force``; a folder that cannot be made or written into.

    Parameters
    ----------
    folder : str or None
        The ``--overlay`` folder (None: nothing to check).
    inputs : list of str or None
        Paths the command reads (files or folders).
    outputs : dict of str to str or None
        The command's other outputs, option name -> path.
    force : bool
    """
    if not folder:
        return
    folder = os.fspath(folder)
    from ..sessions import GROUP_FOLDERS  # noqa: PLC0415 - the folders a session is read from

    for src in (os.fspath(p) for p in inputs if p):
        read = [src] + ([os.path.join(src, g) for g in GROUP_FOLDERS.values()]
                        if os.path.isdir(src) else [])  # fmt: skip
        if any(_same(folder, r) for r in read):
            raise InputError(
                "is a folder the images are read from: the overlays would replace them or be "
                "read with them; write them elsewhere (a sub-folder is fine)",
                folder,
            )
    check_output_folder(folder, [])
    for src in (os.fspath(p) for p in inputs if p):
        if os.path.isfile(src) and _inside(src, folder) and _read_from_folder(src):
            raise InputError(
                f"holds the input image {src}: an overlay would replace it or be read with it; "
                "write the overlays elsewhere",
                folder,
            )
    for option, out in outputs.items():
        if not out:
            continue
        out = os.fspath(out)
        if _same(out, folder) or (_inside(out, folder) and _read_from_folder(out)):
            raise InputError(f"{option} {out} is the overlay folder or an image in it", folder)
    if os.path.isdir(folder) and not force:
        pictures = sorted(n for n in os.listdir(folder) if n.lower().endswith(".png"))
        if pictures:
            shown = ", ".join(pictures[:3]) + (", ..." if len(pictures) > 3 else "")
            raise InputError(
                f"already holds {plural(len(pictures), 'PNG file')} ({shown}); use --force to "
                "replace the overlays",
                folder,
            )


class StagedOverlays:
    """``--overlay DIR`` written whole, also when the run fails.

    The library draws into :attr:`path`, a hidden folder beside (or in) DIR; :meth:`commit`
    moves the pictures into DIR (replacing those of the same name: :func:`check_overlay_folder`
    has checked ``--force`` before any work). A run that fails with a :class:`LightpenError`
    after frames were drawn (no usable frame, a calibration refused) still gets its pictures,
    the debugging aid it needs most: leaving the ``with`` block with such an error moves them
    into DIR and ends the error's one line with ``; overlays of N frames in DIR``
    (:meth:`keep`). Any other way out (an interruption, an unexpected error) removes them, as
    does a run that drew nothing. Each picture is whole: the overlay writer removes a picture
    it could not write.

    Parameters
    ----------
    folder : str or None
        The ``--overlay`` folder (None: no overlays, :attr:`path` is None).
    """

    def __init__(self, folder):
        self.folder = os.fspath(folder) if folder else None
        self.path: str | None = None

    def __enter__(self):
        if self.folder:
            self.path, _ = _make_stage(self.folder)
        return self

    def commit(self) -> int:
        """Move the drawn pictures into the folder (once; later calls do nothing).

        Returns
        -------
        int
            How many pictures were moved.
        """
        moved = 0
        if self.path and os.path.isdir(self.path):
            moved = sum(n.lower().endswith(".png") for n in os.listdir(self.path))
            if moved:
                _move_stage(self.path, self.folder)
            if os.path.isdir(self.path):  # the emptied (or empty) staging folder
                shutil.rmtree(self.path, ignore_errors=True)
        self.path = None
        return moved

    def keep(self) -> str:
        """On a failed run: move the pictures into the folder and say so.

        Returns
        -------
        str
            ``"; overlays of N frames in DIR"`` to end the error's line with, or ``""``
            when nothing was drawn (or the pictures could not be moved: they are removed).
        """
        try:
            moved = self.commit()
        except LightpenError:
            self.discard()
            return ""
        if not moved:
            return ""
        return f"; overlays of {plural(moved, 'frame')} in {self.folder}"

    def discard(self) -> None:
        """Remove the staged pictures (once; later calls do nothing)."""
        if self.path and os.path.isdir(self.path):
            shutil.rmtree(self.path, ignore_errors=True)
        self.path = None

    def __exit__(self, kind, exc, tb):
        if not isinstance(exc, LightpenError) or self.path is None:
            self.discard()
            return False
        renamed = _rename_source(exc, self.path, self.folder)
        note = self.keep()
        if note:
            raise type(exc)(renamed.message + note, renamed.source) from None
        if renamed is not exc:
            raise renamed from None
        return False


def add_force_argument(p) -> None:
    """``--force``: the one switch that lets a command replace its existing outputs."""
    p.add_argument("--force", action="store_true", help="replace existing output files")


def report_written(paths, stream=None, verb: str = "wrote") -> None:
    """Print ``wrote A, B`` for the outputs that exist now (never for one that was not written)."""
    done = [p for p in paths if p and os.path.exists(p)]
    if done:
        print(f"{verb} " + ", ".join(done), file=stream or sys.stdout)


def folder_name(path) -> str:
    """A folder as printed: its path with one trailing separator (``session/``, never
    ``session//``)."""
    return os.path.join(os.fspath(path).rstrip(os.sep) or os.sep, "")


def fmt_vec(v, digits: int = 4) -> str:
    """Format a vector as ``(x, y, z)``, non-finite entries as ``-``."""
    parts = [f"{x:.{digits}f}" if np.isfinite(x) else "-" for x in np.asarray(v, dtype=float)]
    return "(" + ", ".join(parts) + ")"


def fmt_std(v, unit_mm: bool = False) -> str:
    """Standard deviations as ``(x, y, z) um`` below 0.1 mm (1 decimal), else ``mm`` (4 digits),
    so that a point's few-micrometre std never prints as ``0.000``."""
    v = np.asarray(v, dtype=float)
    finite = v[np.isfinite(v)]
    micro = not unit_mm and finite.size and float(np.max(np.abs(finite))) < 0.1
    if v.ndim == 0:
        if not np.isfinite(v):
            return "-"
        return f"{float(v) * 1000.0:.1f} um" if micro else f"{float(v):.4f} mm"
    return fmt_vec(v * 1000.0, 1) + " um" if micro else fmt_vec(v, 4) + " mm"


def plural(n: int, word: str, words: str | None = None) -> str:
    """``1 point``, ``2 points`` (``words`` for an irregular plural)."""
    return f"{n} {word if n == 1 else (words or word + 's')}"


def add_led_diameter_arguments(p, help_text: str) -> None:
    """``--led-diameter MM`` and ``--no-perspective-correction`` (one or the other)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--led-diameter", type=float, metavar="MM", help=help_text)
    g.add_argument(
        "--no-perspective-correction",
        action="store_true",
        help="do not correct the LED centres for perspective, whatever the target file says",
    )


def check_led_diameter(args, target=None) -> float | None:
    """``--led-diameter`` checked: None when not given, else a number of mm in the plausible
    range (:data:`lightpen.target.LED_DIAMETER_RANGE_MM`) and, with ``target``, below the
    distance of its closest two LEDs."""
    from ..target import check_led_diameter_mm  # noqa: PLC0415 - the CLI's light imports

    given = getattr(args, "led_diameter", None)
    if given is None:
        return None
    try:
        value = check_led_diameter_mm(given, "--led-diameter")
    except InputError as exc:
        raise InputError(exc.message.removeprefix("--led-diameter "), "--led-diameter") from None
    if target is not None:
        try:
            target.with_led_diameter(value)
        except InputError as exc:
            why = exc.message.removeprefix(f"led_diameter {value:g} mm ")
            raise InputError(f"{value:g} mm {why}", "--led-diameter") from None
    return value


def led_diameter(args, target) -> tuple[float | None, str]:
    """The LED diameter that corrects the perspective offsets, mm (None: no correction).

    ``--led-diameter`` if given, else the target file's ``led_diameter``; also where it came
    from, for the printed summary, with the target file's apparent LED depth where it has one
    (detection corrects it whatever the diameter).
    """
    depth = target.led_depth_mm
    also = f"; LEDs' apparent depth {depth:g} mm (target file)" if depth else ""
    if getattr(args, "no_perspective_correction", False):
        return None, "off (--no-perspective-correction)" + also
    given = check_led_diameter(args, target)
    if given is not None:
        return given, f"LED diameter {given:g} mm (--led-diameter)" + also
    if target.led_diameter_mm is not None:
        d = target.led_diameter_mm
        return d, f"LED diameter {d:g} mm (target file)" + also
    return None, "none (the target file has no led_diameter)" + also


MAX_SEED = 2**63 - 1


def seed_type(text: str) -> int:
    """argparse type of ``--seed``: an integer 0 .. 2**63 - 1 (NumPy refuses negative seeds)."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be between 0 and 2**63 - 1, got {text}")
    return value


def one_source(args, sources: tuple, command: str) -> str:
    """The one frame source given, of ``sources`` ((name, attribute) pairs), else an InputError."""
    given = [name for name, attr in sources if getattr(args, attr)]
    if len(given) != 1:
        what = "none" if not given else " and ".join(given)
        names = ", ".join(n for n, _ in sources[:-1]) + f" or {sources[-1][0]}"
        names = names.replace("IMAGES", "IMAGES...", 1)
        raise InputError(f"give exactly one frame source: {names} (got {what})", command)
    return given[0]
