"""Output folders that appear whole or not at all (figures, reports).

A command that writes a folder of files (``visualize --out DIR``, ``evaluate --report DIR``)
builds it in a hidden sibling folder and swaps it into place when everything is written, so
an interrupted or failed run leaves no half-written folder behind. A previous output of the
same command (recognised by its marker file) is replaced; any other non-empty folder is
refused, so that a typo cannot delete someone's data.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from synthgaze.gfie import creatable_problem


def check_output_dir(path: str | os.PathLike, marker: str) -> Path:
    """Validate an output folder before any work: absent, empty, or a previous output.

    path: the folder to (re)write. marker: the file name that the command always writes into
    its folder (e.g. ``report.json``); a folder holding it is a previous output and may be
    replaced. Raises ValueError (one line: what is wrong, how to fix it) otherwise.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p} exists and is not a folder; give a folder path")
    if p.is_dir() and any(p.iterdir()) and not (p / marker).is_file():
        raise ValueError(f"{p} is a non-empty folder that this command did not write (no {marker}); "
                         "give a new or empty folder")
    return p


@contextmanager
def staged_dir(path: str | os.PathLike, marker: str) -> Iterator[Path]:
    """Yield a fresh hidden folder beside ``path``; on success it replaces ``path``.

    The caller writes every file, ``marker`` included, into the yielded folder. On an
    exception the folder is removed and ``path`` is left as it was. Raises ValueError as
    :func:`check_output_dir`, and when the caller did not write ``marker``.
    """
    p = check_output_dir(path, marker)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        if not (tmp / marker).is_file():
            raise ValueError(f"internal error: the output folder was built without its {marker}")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = p.with_name(f".{p.name}.old{os.getpid()}")
    if p.exists():
        os.replace(p, old)
    os.replace(tmp, p)
    shutil.rmtree(old, ignore_errors=True)


def check_output_file(path: str | os.PathLike, flag: str) -> Path:
    """Validate a file path to be written later, before any work: not a folder, and its folder
    exists (or can be created) and is writable. ``flag`` names the option in the message.

    Raises:
        ValueError: one line saying what is wrong.
    """
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {p} is a folder; give a file path (e.g. {p / 'metrics.json'})")
    problem = creatable_problem(p)
    if problem:
        raise ValueError(f"{flag} {p}: {problem}")
    return p
