"""The generator's output folder: plan how a run uses it (new, resume, overwrite), lock it, clear
synthgaze's own files from it, measure it.

The files themselves follow the GFIE layout and are written by the format package
(:mod:`gfie.frame_files`, :mod:`gfie.manifest`); see docs/format.md.
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gfie.atomic import TMP_SUFFIX, creatable_problem
from gfie.errors import OutputError
from gfie.frame_files import remove_stale_temporaries
from gfie.layout import (
    CAMERA_FILE,
    FORMAT_VERSION,
    FRAME_DIRS,
    LOCK_FILE,
    MANIFEST_FILE,
    PREVIEW_FILE,
    SPLITS,
    annotation_file,
)
from gfie.manifest import read_manifest


@dataclass(frozen=True)
class OutputPlan:
    """What a run will do with its output folder. mode: "new" (create or fill an empty folder),
    "resume" (same configuration: keep finished frames), or "overwrite" (delete the dataset first);
    stored_versions: package versions in the existing manifest (resume only)."""

    out: Path
    mode: str
    stored_versions: dict[str, str] | None = None


def plan_output(out: Path, identity: dict[str, Any], overwrite: bool) -> OutputPlan:
    """Decide how to use ``out`` without writing anything. Raises OutputError with the reason.

    Refuses: a path that is a file or lies under a file; an unwritable folder; a non-empty
    folder that is not a synthgaze dataset (even with ``overwrite``: it is never deleted; a
    folder with an unreadable manifest.json is one unless it holds synthgaze's files only);
    a dataset made with another configuration unless ``overwrite`` (the message lists the
    settings that differ).
    """
    from synthgaze.run.settings import describe_difference

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file, not a folder")
    if not out.exists():
        problem = creatable_problem(out)
        if problem:
            raise OutputError(f"cannot create --out {out}: {problem}")
        return OutputPlan(out, "new")
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"--out {out} is not writable")
    try:
        manifest = read_manifest(out)
    except OutputError as e:
        if "not a readable" not in str(e):  # a JSON manifest of something else: never ours
            raise
        foreign = _foreign_entries(out)
        if foreign:
            unreadable = str(e).split("; pass --overwrite")[0]
            raise OutputError(f"{unreadable}, and --out {out} holds {foreign[0]!r}, which synthgaze does "
                              "not write; choose another --out") from None
        if overwrite:  # everything in the folder is synthgaze's: the run deletes only that
            return OutputPlan(out, "overwrite")
        raise
    if manifest is None:
        entries = [p.name for p in out.iterdir() if p.name != LOCK_FILE]
        if entries:
            raise OutputError(f"--out {out} is not empty and holds no synthgaze dataset "
                              f"(no {MANIFEST_FILE}); choose an empty or new folder")
        return OutputPlan(out, "new")
    if overwrite:
        return OutputPlan(out, "overwrite")
    stored = manifest.get("format_version")
    if stored != FORMAT_VERSION:
        if isinstance(stored, int) and stored > FORMAT_VERSION:
            what = "and cannot extend a newer one: update synthgaze, or choose another --out"
        else:
            what = ("and does not resume or extend an older one (the same settings give other bytes): "
                    "regenerate it with --overwrite, or choose another --out "
                    "(check and gtd still read it)")
        raise OutputError(f"--out {out} holds a synthgaze dataset of format version {stored}; this synthgaze "
                          f"writes format {FORMAT_VERSION}, {what}")
    diff = describe_difference(manifest["config"], identity)
    if diff:
        raise OutputError(f"--out {out} holds a dataset made with other settings: {'; '.join(diff)}. "
                          "Use the same settings to resume or extend it, another --out, or --overwrite")
    return OutputPlan(out, "resume", manifest.get("versions"))


def _foreign_entries(out: Path) -> list[str]:
    """The names directly under ``out`` that synthgaze never writes (sorted)."""
    ours = {*FRAME_DIRS, *(annotation_file(s) for s in SPLITS), CAMERA_FILE, PREVIEW_FILE, MANIFEST_FILE,
            LOCK_FILE}
    tmp = re.compile(rf"\..+\.\d+{re.escape(TMP_SUFFIX)}")
    return sorted(p.name for p in out.iterdir() if p.name not in ours and not tmp.fullmatch(p.name))


def clear_dataset(out: Path) -> None:
    """Delete everything synthgaze writes under ``out`` (only its own files and folders)."""
    out = Path(out)
    for d in FRAME_DIRS:
        if (out / d).is_dir():
            shutil.rmtree(out / d)
    for name in [annotation_file(s) for s in SPLITS] + [CAMERA_FILE, PREVIEW_FILE, MANIFEST_FILE]:
        (out / name).unlink(missing_ok=True)
    remove_stale_temporaries(out)


@contextmanager
def locked(out: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``out`` (``.synthgaze.lock``) so two runs never write one dataset.

    Raises OutputError if another process holds it. The lock file is removed on exit.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_FILE
    f = open(path, "a+b")  # noqa: SIM115 (held open, and locked, until the finally below)
    try:
        try:
            import fcntl
        except ImportError:  # not POSIX: no advisory lock available
            fcntl = None
        if fcntl is not None:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise OutputError(f"another synthgaze run is writing to {out}; wait for it or stop it"
                                  ) from None
        try:
            yield
        finally:
            path.unlink(missing_ok=True)
    finally:
        f.close()


def disk_usage(out: Path) -> int:
    """Total bytes of the regular files under ``out``."""
    total = 0
    for dirpath, _, names in os.walk(out):
        for n in names:
            try:
                total += os.lstat(os.path.join(dirpath, n)).st_size
            except OSError:
                pass
    return total
