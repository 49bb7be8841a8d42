"""The ``lightpen`` command line: a thin layer over the library.

Each sub-command lives in ``cli/<name>_command.py`` with ``add_parser(subparsers)`` and
``run(args) -> int``. Bad input ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import logging
import os
import sys
import warnings

from .. import __version__
from ..errors import LightpenError

__all__ = ["main"]

# Each sub-command and its one line in ``lightpen --help`` (written here once: the parser of a
# command not being run is only this line, so that a command imports no library but its own).
COMMANDS = {
    "demo": "simulate and render the paper's experiment, detect, calibrate, compare to truth",
    "simulate": "simulate a pivot session or a measuring run, with ground truth",
    "detect": "find the LEDs in image files and write an observations file",
    "calibrate": "calibrate the probe tip from a pivot session",
    "plan": "predict the tip precision of planned pivot poses (Cramer-Rao bound)",
    "reproduce": "rerun the paper's simulation study and compare with its figures",
    "pivot": "pivot calibration from recorded tracker poses",
    "measure": "measure points with the calibrated pen (images, video or live camera)",
    "serve": "the live operator console: a local web page that shows the pen, takes points "
    "and guides a tip calibration",
    "features": "distance, best-fit line, plane, circle or sphere from measured points",
    "verify": "acceptance test (VDI/VDE 2634 Part 1): length, sphere, articulation; ISO 14253-1",
    "align": "the part's frame (3-2-1 or a best fit to nominal), points and deviations in it",
    "camera-calibrate": "camera intrinsics from images of a calibration board",
    "completion": "print a tab-completion script for bash, zsh, fish or tcsh",
}


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        # no prefix matching: --observation must not pass for --observations (nor a typo of
        # one option for another); every sub-command's parser is one of these
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)

    def parse_known_args(self, args=None, namespace=None):
        self._given = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def _unknown_option(self) -> str | None:
        """The first ``--word`` given that is none of this command's options, with a hint.

        argparse reports a missing required option before an unknown one, so that
        ``--observation`` for ``--observations`` was told "--observations is required"."""
        if any(isinstance(a, argparse._SubParsersAction) for a in self._actions):
            return None  # the top parser: the sub-command's words are not its own
        known = [o for a in self._actions for o in a.option_strings]
        for word in getattr(self, "_given", []):
            if word == "--":
                break
            name = word.split("=", 1)[0]
            if name.startswith("--") and name not in known:
                near = difflib.get_close_matches(name, known, n=1)
                return name + (f" (did you mean {near[0]}?)" if near else "")
        return None

    def error(self, message):  # one line, exit status 2 (argparse's default prints the usage too)
        unknown = None if "unrecognized arguments" in message else self._unknown_option()
        if unknown:
            message = f"unrecognized argument {unknown}"
        self.exit(2, f"{self.prog}: error: {message}\n")


def _command_in(argv: list[str]) -> str | None:
    """The sub-command argv runs (the first word that names one), or None."""
    for word in argv:
        if word in COMMANDS:
            return word
        if not word.startswith("-"):
            return None  # an unknown command: the full parser says so
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The command line's parser.

    Parameters
    ----------
    argv : list of str, optional
        The arguments it will parse: only the sub-command they name is built in full (its
        module imports the library it needs); the others are their help line. None: every
        sub-command in full (for completion scripts and tests).
    """
    parser = _Parser(
        prog="lightpen",
        description="Monocular light-pen measurement and on-site probe-tip calibration.",
    )
    parser.add_argument("--version", action="version", version=f"lightpen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    wanted = None if argv is None else _command_in(argv)
    for name, help_line in COMMANDS.items():
        if argv is None or name == wanted:
            module = importlib.import_module(f".{name.replace('-', '_')}_command", __name__)
            module.add_parser(sub)
        else:
            sub.add_parser(name, help=help_line, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    # one line on stderr: no stray NumPy RuntimeWarnings or matplotlib log records there
    logging.getLogger("matplotlib").setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return int(args.func(args) or 0)
    except LightpenError as exc:
        print(f"lightpen {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lightpen {args.command}: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print(f"lightpen {args.command}: error: out of memory", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as exc:  # a file the library did not expect to fail (a full disk, ...)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"lightpen {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
