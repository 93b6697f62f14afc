"""Atomic, durable file writes: a file appears whole or not at all, never through a planted link.

Every file is written to a temporary name in its destination folder (``.{name}.{pid}.tmp``),
optionally flushed to disk (``fsync``), and renamed with :func:`os.replace`; the folder is
flushed after the rename.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

TMP_SUFFIX = ".tmp"


def creatable_problem(path: str | os.PathLike) -> str | None:
    """Why ``path`` (a file or folder that does not exist yet) could not be created, or None:
    its nearest existing ancestor must be a writable folder (missing folders between are
    created later). The reason names that ancestor: "X is a file, not a folder" or "X is not
    writable"."""
    parent = Path(path).absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        return f"{parent} is a file, not a folder"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"{parent} is not writable"
    return None


def fsync_dir(path: str | os.PathLike) -> None:
    """Flush a folder's entries (new names, renames) to disk; a no-op where the platform or
    file system cannot open a folder for that."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # not supported on this platform or file system
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temporary_path(path: str | os.PathLike) -> Path:
    """Where ``path`` is written before its rename: ``.{name}.{pid}.tmp`` in the same folder."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}{TMP_SUFFIX}")


def open_temporary(tmp: str | os.PathLike) -> IO[bytes]:
    """Create the temporary file ``tmp`` for writing (binary), never through a link.

    The file is created with ``O_CREAT | O_EXCL`` (and ``O_NOFOLLOW``), so a symbolic link
    (or any file) planted at that name in a shared folder is never written through: such an
    entry is removed (the link itself, not what it points to) and the file created afresh;
    if that fails again the OSError propagates.
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(tmp, flags, 0o666)
    except FileExistsError:  # a stale temporary of a killed process with our pid, or a planted entry
        os.unlink(tmp)
        fd = os.open(tmp, flags, 0o666)
    return os.fdopen(fd, "wb")


@contextmanager
def atomic_open(path: str | os.PathLike, *, durable: bool = False) -> Iterator[IO[bytes]]:
    """Open ``path`` for writing (binary) so that it appears whole or not at all.

    Writes go to ``.{name}.{pid}.tmp`` in the same folder (created if needed, exclusively:
    :func:`open_temporary`, so a planted link there is never followed), which is
    renamed over ``path`` with :func:`os.replace` when the block ends without an exception;
    on any exception (a kill signal included) the temporary file is removed and ``path`` is
    left as it was. With ``durable=True`` the file is flushed to disk (``fsync``) before the
    rename and the folder after it, so an OS crash or power loss cannot leave an empty or
    partial ``path`` behind a completed rename.

    Usable with anything that writes to a binary file object: ``f.write(data)``,
    ``torch.save(obj, f)``, ``fig.savefig(f, format="png")``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        with open_temporary(tmp) as f:
            yield f
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_dir(path.parent)


def atomic_write(path: str | os.PathLike, data: bytes | str, *, durable: bool = False) -> None:
    """Write ``data`` (bytes, or str as UTF-8) to ``path`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, durable=durable) as f:
        f.write(data.encode("utf-8") if isinstance(data, str) else data)


def npy_bytes(array: np.ndarray) -> bytes:
    """``np.save`` of ``array`` (no pickle) as bytes."""
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def write_csv(path: str | os.PathLike, rows: list[dict[str, Any]]) -> None:
    """Write ``rows`` (dicts; the header is the union of their keys, in first-seen order) as a
    CSV file, atomically."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write(path, buf.getvalue())
