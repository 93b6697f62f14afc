"""A whole run: frame index -> slot -> a backend's frame makers -> files, resumed and summed up.

A frame's files depend only on (configuration, seed, index): the number of workers, the
backend, the order frames are made in and interruptions change nothing. Every frame maker
writes its own frames, durably (:mod:`synthgaze.make.maker`); the aggregate files are rebuilt
from the per-frame files at the end of every run (:func:`gfie.manifest.write_aggregates`). A
rerun first verifies every frame it keeps (:func:`plan_resume`: sizes and SHA-256 of each file
against its extras record) and makes the broken ones again.
"""

from __future__ import annotations

import logging
import os
import platform as _platform
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from gfie.frame_files import remove_frame, remove_stale_temporaries, verify_frame
from gfie.layout import PREVIEW_FILE, FramePaths, annotation_file, frame_paths, relative_path
from gfie.manifest import read_manifest, write_aggregates, write_manifest
from synthgaze.make.maker import FrameOutcome
from synthgaze.run import backends
from synthgaze.run.output import OutputPlan, clear_dataset, disk_usage, locked
from synthgaze.run.settings import GeneratorConfig, available_cores
from synthgaze.seeding import SPLITS, Slot, split_schedule

log = logging.getLogger(__name__)


def package_versions() -> dict[str, str]:
    """Versions of Python and of the packages that decide the output's bytes."""
    import cv2

    def dist(*names: str) -> str:
        for n in names:
            try:
                return metadata.version(n)
            except metadata.PackageNotFoundError:
                continue
        return "unknown"

    return {
        "python": _platform.python_version(),
        "numpy": np.__version__,
        "trimesh": dist("trimesh"),  # (trimesh.__version__ is this; its import costs a second)
        "pyrender": dist("pyrender2", "pyrender", "pyrender-maintained"),
        "opencv": cv2.__version__,
        "PyOpenGL": dist("PyOpenGL"),
        "synthgaze": dist("synthgaze"),
    }


@dataclass(frozen=True)
class RunSummary:
    """The outcome of :func:`run`.

    out: the dataset folder; requested: frames asked for (n); made: frames made by this run;
    kept: frames of ``0..n-1`` found complete and intact (verified) before it; redone: broken
    frames found (a file missing, cut short or changed) and made again; counts:
    ``{split: {"frames": int, "rows": int}}`` of the whole folder (which may hold more than n
    frames from an earlier, larger run); seconds: wall time of the run;
    gen_seconds: time spent making frames; rejected: failed attempts (resampled frames);
    disk_bytes: size of the folder; preview: preview.png path or None; annotations: paths;
    workers: frame-making processes used (this one included, see
        :func:`synthgaze.run.backends.workers_for`);
    peak_rss_mib: largest peak memory of a frame-making process; verify_seconds: time spent
    verifying the frames found on disk.
    """

    out: Path
    requested: int
    made: int
    kept: int
    redone: int
    counts: dict[str, dict[str, int]]
    seconds: float
    gen_seconds: float
    rejected: int
    disk_bytes: int
    preview: Path | None
    annotations: list[Path]
    workers: int
    peak_rss_mib: float
    verify_seconds: float = 0.0

    @property
    def frames_per_second(self) -> float:
        """Frames made per second of frame-making time (0 if none were made)."""
        return self.made / self.gen_seconds if self.made and self.gen_seconds > 0 else 0.0

    def text(self) -> str:
        """The one-paragraph summary printed at the end of a run."""
        total = sum(c["frames"] for c in self.counts.values())
        rows = sum(c["rows"] for c in self.counts.values())
        per_split = ", ".join(f"{s} {c['frames']} frames / {c['rows']} rows" for s, c in self.counts.items())
        made = f"made {self.made} frames"
        speed = (f" in {self.gen_seconds:.1f} s ({self.frames_per_second:.1f} frames/s, {self.workers} "
                 f"worker{'s' if self.workers != 1 else ''})" if self.made else "")
        kept = f"; kept {self.kept} complete frames (verified)" if self.kept or self.redone else ""
        if self.redone:
            kept += f", redid {self.redone} broken frame{'s' if self.redone != 1 else ''}"
        parts = [
            f"synthgaze: {made}{speed}{kept};",
            f"{self.rejected} resampled attempt{'s' if self.rejected != 1 else ''};" if self.rejected else "",
            f"{self.out} now holds {total} frames and {rows} annotation rows ({per_split}),",
            f"{_human_bytes(self.disk_bytes)} on disk; total time {self.seconds:.1f} s.",
            f"Preview: {self.preview}." if self.preview else "No preview (no frames).",
            f"Annotations: {', '.join(str(p) for p in self.annotations)}.",
        ]
        return " ".join(p for p in parts if p)


def _human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


VERIFY_THREADS = max(2, min(8, available_cores()))  # frames verified at once (hashing releases the GIL)
MAX_LOGGED_BROKEN = 10  # broken frames named one by one in the log


@dataclass(frozen=True)
class ResumePlan:
    """What a run finds in its output folder. todo: slots of ``0..n-1`` to make (never made,
    interrupted, or broken); kept: frames verified complete and intact; broken: ``[(slot,
    [(file, problem), ...]), ...]`` of the frames found broken (their files are deleted);
    seconds: time the verification took."""

    todo: list[Slot]
    kept: int
    broken: list[tuple[Slot, list[tuple[Path, str]]]]
    seconds: float


def verify_frames(frames: Sequence[FramePaths], progress: bool = False,
                  verify: Callable[[FramePaths], Any] = verify_frame) -> list[Any]:
    """``verify(frame)`` of every frame, :data:`VERIFY_THREADS` at a time, in order (a tqdm bar
    with ``progress``). Reads only: nothing is deleted."""
    from tqdm import tqdm

    with ThreadPoolExecutor(VERIFY_THREADS, thread_name_prefix="synthgaze-verify") as pool:
        return list(tqdm(pool.map(verify, frames), total=len(frames), unit="frame", desc="verifying",
                         disable=not progress or not frames, dynamic_ncols=True))


def plan_resume(config: GeneratorConfig, progress: bool = False) -> ResumePlan:
    """Verify every frame of ``0..n-1`` found in ``config.out`` (:func:`gfie.frame_files.verify_frame`:
    sizes and SHA-256 against its extras record, no decoding) and plan the run: a frame without
    an extras JSON is made (its leftover files are replaced), a broken one is deleted and made
    again, an intact one is kept. Frames are verified :data:`VERIFY_THREADS` at a time."""
    t0 = time.perf_counter()
    slots = split_schedule(config.n, config.shares, config.frames_per_scene)

    paths = {s.index: frame_paths(config.out, s.split, s.scene_id, s.frame_id, config.depth_format)
             for s in slots}
    found = [s for s in slots if os.path.lexists(paths[s.index].extras)]  # an empty file counts too
    checked = verify_frames([paths[s.index] for s in found], progress)
    results = dict(zip((s.index for s in found), checked, strict=True))
    todo, kept, broken = [], 0, []
    for s in slots:
        problems = results.get(s.index)
        if problems is None:  # never made, or interrupted before its extras JSON
            todo.append(s)
        elif not problems:
            kept += 1
        else:
            remove_frame(paths[s.index])
            broken.append((s, problems))
            todo.append(s)
    return ResumePlan(todo, kept, broken, time.perf_counter() - t0)


def _log_broken(out: Path, broken: list[tuple[Slot, list[tuple[Path, str]]]]) -> None:
    for slot, problems in broken[:MAX_LOGGED_BROKEN]:
        what = "; ".join(f"{relative_path(p, out)}: {why}" for p, why in problems)
        log.warning("frame %d (%s/scene%d/%04d) is broken (%s): making it again", slot.index, slot.split,
                    slot.scene_id, slot.frame_id, what)
    if len(broken) > MAX_LOGGED_BROKEN:
        log.warning("... and %d more broken frames, made again too", len(broken) - MAX_LOGGED_BROKEN)


def run(config: GeneratorConfig, specs: dict[str, Any], plan: OutputPlan, *,
        progress: bool = True, renderer: Any = None,
        on_outcome: Callable[[FrameOutcome], None] | None = None) -> RunSummary:
    """Generate (or resume, or extend) a dataset. Everything must already be validated:
    ``specs`` from :func:`synthgaze.scenes.spec.resolve_specs`, ``plan`` from
    :func:`synthgaze.run.output.plan_output` (see
    :func:`synthgaze.cli.prepare`). Writes ``config.out``; returns the summary.

    progress: show a tqdm bar (frames/s of every process or Ray task together, ETA); renderer:
    an open Renderer to use when frames are made in this process (the local backend);
    on_outcome: called after each frame is written (with the ``ray`` backend: once its chunk's
    task has returned).
    """
    from tqdm import tqdm

    from gfie.preview import write_preview

    t_start = time.perf_counter()
    out = Path(config.out)
    identity = config.identity(specs)
    intrinsics = config.camera().as_gfie()
    versions = package_versions()
    if plan.stored_versions and plan.stored_versions != versions:
        changed = sorted(k for k in set(versions) | set(plan.stored_versions)
                         if versions.get(k) != plan.stored_versions.get(k))
        log.warning("resuming a dataset made with other package versions (%s): new frames may differ "
                    "in their pixels from an uninterrupted run", ", ".join(changed))
    with locked(out):
        if plan.mode == "overwrite":
            log.info("--overwrite: deleting the dataset in %s", out)
            clear_dataset(out)
        stale = remove_stale_temporaries(out)
        if stale:
            log.info("removed %d temporary files left by an interrupted run", stale)
        if read_manifest(out) is None:
            write_manifest(out, identity, intrinsics, versions, counts=None)
        resume = plan_resume(config, progress=progress and plan.mode == "resume")
        todo, kept, redone = resume.todo, resume.kept, len(resume.broken)
        _log_broken(out, resume.broken)
        workers = backends.workers_for(config, len(todo))
        outcomes = backends.produce_frames(config, specs, todo, renderer)
        if kept or redone:
            log.info("resuming: verified %d frames in %.1f s: kept %d, redoing %d broken; %d of %d to make",
                     kept + redone, resume.seconds, kept, redone, len(todo), config.n)
        made, rejected, peak_kib = 0, 0, 0
        t_gen = time.perf_counter()
        bar = tqdm(total=len(todo), unit="frame", desc="generating", disable=not progress or not todo,
                   dynamic_ncols=True, smoothing=0.05)
        try:
            for outcome in outcomes:
                made += 1
                rejected += outcome.attempt
                peak_kib = max(peak_kib, outcome.peak_rss_kib)
                bar.update(1)
                if on_outcome is not None:
                    on_outcome(outcome)
        finally:
            outcomes.close()  # stops the pool at once if the loop ended early
            bar.close()
        gen_seconds = time.perf_counter() - t_gen
        counts = write_aggregates(out, identity, intrinsics, versions)
        preview = write_preview(out, out / PREVIEW_FILE)
    return RunSummary(
        out=out, requested=config.n, made=made, kept=kept, redone=redone, counts=counts,
        seconds=time.perf_counter() - t_start, gen_seconds=gen_seconds, rejected=rejected,
        disk_bytes=disk_usage(out), preview=preview,
        annotations=[out / annotation_file(s) for s in SPLITS], workers=workers,
        peak_rss_mib=peak_kib / 1024.0, verify_seconds=resume.seconds,
    )
