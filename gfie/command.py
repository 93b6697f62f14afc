"""The command-line skeleton shared by ``synthgaze`` and ``gtd`` commands (see docs/cli.md).

One place for what every command means the same way:

- :class:`Parser`: an ``ArgumentParser`` whose errors raise :class:`UsageError`; the entry
  point prints it as one line (``PROG: error: ...``) and exits :data:`EXIT_USAGE` (2).
- :func:`add_verbosity`: ``-q/--quiet`` and ``-v/--verbose``, accepted before or after the
  command word (:func:`add_verbosity` on the top-level parser and ``sub=True`` on each
  command's; :func:`split_verbosity` for entry points that dispatch the command word themselves).
- :func:`unknown_command`: the error for a command word that is none, listing the valid ones.
- :func:`add_deprecated_alias` / :class:`AliasedStore`: an old flag spelling that keeps working
  for one release and prints one deprecation line on stderr (:func:`deprecation`).
- :func:`add_device` / :func:`device_spec`: ``--device auto|cpu|cuda|cuda:N``, one grammar
  validated at parse time (the torch device and the ONNX Runtime provider are resolved from it
  by ``gtd.device``).
- :func:`add_overwrite`: ``--overwrite``, one rule: an output that exists is replaced only with it
  (a command that resumes its own run with the same settings continues it without it).
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143

QUIET_HELP = "warnings only: no progress bars and no summary"
VERBOSE_HELP = "debug messages"
DEVICE_METAVAR = "auto|cpu|cuda|cuda:N"
DEVICE_HELP = ("where the models run: auto (the GPU when one is usable, else the CPU), cpu, cuda or "
               "cuda:N (the N-th GPU)")
OVERWRITE_HELP = ("replace an output that exists (without it a command refuses to; one that resumes its own "
                  "run with the same settings continues it)")
_DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?")
_QUIET, _VERBOSE = ("-q", "--quiet"), ("-v", "--verbose")


class UsageError(Exception):
    """Bad command-line input; the message is the whole explanation (without ``PROG: error:``)."""

    def __init__(self, message: str, prog: str | None = None) -> None:
        super().__init__(message)
        self.prog = prog


def error_line(prog: str, message: str, hint: bool = True) -> str:
    """The one line a command prints for a user's mistake (then it exits :data:`EXIT_USAGE`)."""
    text = " ".join(str(message).split())
    return f"{prog}: error: {text}" + (" (see --help)" if hint else "")


class HelpFormatter(argparse.HelpFormatter):
    """Leaves deprecated spellings (:class:`AliasedStore`) out of ``--help``."""

    def _format_action_invocation(self, action: argparse.Action) -> str:
        old = getattr(action, "deprecated", ())
        if not old:
            return super()._format_action_invocation(action)
        shown = [s for s in action.option_strings if s not in old]
        copy = argparse.Action(shown, action.dest, nargs=action.nargs, metavar=action.metavar,
                               choices=action.choices, help=action.help)
        copy.default = action.default
        return super()._format_action_invocation(copy)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise :class:`UsageError` (the entry point prints one line)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        raise UsageError(message, self.prog)


def deprecation(prog: str, old: str, new: str) -> None:
    """One line on stderr: ``old`` is deprecated, write ``new`` (it works for one more release)."""
    sys.stderr.write(f"{prog}: note: {old} is deprecated and will stop working in the next release; "
                     f"use {new}\n")


class AliasedStore(argparse.Action):
    """``store`` for a flag with deprecated spellings (``deprecated``): they set the same value and
    print one deprecation line naming the flag's first spelling."""

    def __init__(self, option_strings: Sequence[str], dest: str, deprecated: Sequence[str] = (),
                 **kwargs: Any) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.deprecated = tuple(deprecated)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        if option_string in self.deprecated:
            deprecation(parser.prog, option_string, self.option_strings[0])
        setattr(namespace, self.dest, values)


def add_deprecated_alias(parser: argparse.ArgumentParser, flag: str, *old: str, **kwargs: Any) -> argparse.Action:
    """``parser.add_argument(flag, *old, ...)`` where the ``old`` spellings are deprecated aliases
    (hidden from ``--help``, one deprecation line when used)."""
    return parser.add_argument(flag, *old, action=AliasedStore, deprecated=old, **kwargs)


def add_verbosity(parser: argparse.ArgumentParser, sub: bool = False) -> None:
    """``-q/--quiet`` and ``-v/--verbose``. On a command's own parser (``sub=True``) they default to
    "not given", so that the same flags given before the command word (on the top-level parser,
    ``sub=False``) are kept."""
    default: Any = argparse.SUPPRESS if sub else False
    parser.add_argument(*_QUIET, action="store_true", default=default, help=QUIET_HELP)
    parser.add_argument(*_VERBOSE, action="store_true", default=default, help=VERBOSE_HELP)


def check_verbosity(args: argparse.Namespace) -> None:
    """-q and -v together are a usage error."""
    if getattr(args, "quiet", False) and getattr(args, "verbose", False):
        raise UsageError("-q/--quiet and -v/--verbose exclude each other")


def split_verbosity(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(the -q/-v flags before the first other word, the rest): for an entry point that reads
    the command word itself (``synthgaze -q check DIR``)."""
    argv = list(argv)
    flags = []
    while argv and argv[0] in (*_QUIET, *_VERBOSE):
        flags.append(argv.pop(0))
    return flags, argv


def unknown_command(word: str, commands: Sequence[str]) -> str:
    """The message for a command word that is none of ``commands`` (with the closest one)."""
    close = difflib.get_close_matches(word, commands, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown command {word!r}{hint}; choose one of: {', '.join(commands)}"


def device_spec(text: str) -> str:
    """``--device``'s grammar: auto, cpu, cuda or cuda:N (whether the device exists is checked
    where it is used, by ``gtd.device``)."""
    value = text.strip().lower()
    if not _DEVICE.fullmatch(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a torch device: use auto, cpu, cuda or cuda:N")
    return value


def add_device(parser: argparse.ArgumentParser, default: str = "auto", note: str = "") -> argparse.Action:
    """``--device`` (:func:`device_spec`); ``note`` adds what the command runs where."""
    return parser.add_argument("--device", type=device_spec, default=default, metavar=DEVICE_METAVAR,
                               help=f"{DEVICE_HELP}{'; ' + note if note else ''} (default {default})")


def add_overwrite(parser: argparse.ArgumentParser, note: str = "") -> argparse.Action:
    """``--overwrite`` (:data:`OVERWRITE_HELP`); ``note`` says what it replaces in this command."""
    return parser.add_argument("--overwrite", action="store_true",
                               help=OVERWRITE_HELP + (f"; {note}" if note else ""))


def refuse_existing(path: Any, flag: str, overwrite: bool) -> None:
    """The overwrite rule for an output file or folder: one that exists is refused without
    ``--overwrite`` (raises ValueError, one line)."""
    from pathlib import Path

    p = Path(path)
    if not overwrite and (p.is_file() or (p.is_dir() and any(p.iterdir()))):
        raise ValueError(f"{flag} {p} exists; give another path or --overwrite to replace it")
