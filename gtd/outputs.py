"""Output folders that appear whole or not at all (figures, reports).

A command that writes a folder of files (``visualize --out DIR``, ``evaluate --report DIR``)
builds it in a hidden sibling folder and swaps it into place when everything is written, so
an interrupted or failed run leaves no half-written folder behind.

A previous output of the same command is recognised by its signature, not by a file name:
the command's marker file (a JSON object, e.g. ``report.json``) holds, under
:data:`SIGNATURE_KEY`, the command's name and the list of every file and folder it wrote.
Such a folder is replaced only while it holds nothing else; any other non-empty folder (a
marker without its signature, or a single file the command did not write) is refused, so
that a typo cannot delete someone's data.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from gfie.atomic import creatable_problem

SIGNATURE_KEY = "written_by"
MAX_MARKER_BYTES = 64 << 20  # a marker larger than this is not one of ours


def _entries(folder: Path) -> list[str]:
    """Every file, folder and link under ``folder``, as sorted relative POSIX paths (links not followed)."""
    out = []
    for dirpath, dirnames, filenames in os.walk(folder):
        rel = Path(dirpath).relative_to(folder)
        out += [(rel / n).as_posix() for n in dirnames + filenames]
    return sorted(out)


def _signature(p: Path, marker: str) -> dict | None:
    """The signature in ``p/marker``, or None when the file is no marker this code wrote."""
    f = p / marker
    try:
        if f.is_symlink() or not f.is_file() or f.stat().st_size > MAX_MARKER_BYTES:
            return None
        data = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    sig = data.get(SIGNATURE_KEY) if isinstance(data, dict) else None
    if (not isinstance(sig, dict) or not isinstance(sig.get("command"), str)
            or not isinstance(sig.get("files"), list) or not all(isinstance(x, str) for x in sig["files"])):
        return None
    return sig


def check_output_dir(path: str | os.PathLike, marker: str, command: str | None = None) -> Path:
    """Validate an output folder before any work: absent, empty, or a previous output.

    path: the folder to (re)write. marker: the JSON file that the command always writes into
    its folder (e.g. ``report.json``). command: the command's name in the signature
    (default: ``marker``). A folder is a previous output, which may be replaced, when its
    marker carries this command's signature and the folder holds nothing but the files the
    signature lists. Raises ValueError (one line: what is wrong, how to fix it) otherwise.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p} exists and is not a folder; give a folder path")
    problem = creatable_problem(p)  # the folder is built beside p and renamed into place
    if problem:
        raise ValueError(f"cannot write the folder {p}: {problem}")
    if not p.is_dir() or not any(p.iterdir()):
        return p
    sig = _signature(p, marker)
    if sig is None or sig["command"] != (command or marker):
        raise ValueError(f"{p} is a non-empty folder that this command did not write (no {marker} "
                         "signed by it); give a new or empty folder")
    foreign = [e for e in _entries(p) if e != marker and e not in set(sig["files"])]
    if foreign:
        raise ValueError(f"{p} holds {foreign[0]!r}, which this command did not write; move it away "
                         "or give a new or empty folder")
    return p


@contextmanager
def staged_dir(path: str | os.PathLike, marker: str, command: str | None = None) -> Iterator[Path]:
    """Yield a fresh hidden folder beside ``path``; on success it replaces ``path``.

    The caller writes every file, ``marker`` (a JSON object) included, into the yielded
    folder; on success the signature (:data:`SIGNATURE_KEY`: ``command`` and the list of
    what was written) is added to ``marker``. On an exception the folder is removed and
    ``path`` is left as it was. Raises ValueError as :func:`check_output_dir` (checked again
    just before the swap), and when the caller did not write ``marker``.
    """
    p = check_output_dir(path, marker, command)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        if not (tmp / marker).is_file():
            raise ValueError(f"internal error: the output folder was built without its {marker}")
        data = json.loads((tmp / marker).read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            # (a ValueError, not TypeError: the callers report ValueErrors in one line)
            raise ValueError(f"internal error: {marker} is not a JSON object")  # noqa: TRY004
        data[SIGNATURE_KEY] = {"command": command or marker,
                               "files": [e for e in _entries(tmp) if e != marker]}
        (tmp / marker).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        check_output_dir(p, marker, command)  # the folder may have changed during the work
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
