"""Frame index -> slot -> sample -> render -> sensor -> labels (+ checks) -> files, over a worker pool.

One frame's way (:meth:`FrameMaker.make`)::

    index -> slot (seeding.split_schedule) -> scene spec of the slot's layout
          -> sampler.sample_frame(spec, slot, seed, attempt, persons, K) -> Renderer.render
          -> sensor.simulate_depth / simulate_rgb (generator: seeding.sensor_rng(seed, index, attempt))
          -> labels.make_labels -> labels.check_frame (exact render) and labels.check_row (each row
             against the depth as written: what ``python -m synthgaze check`` runs)
          -> any failure: attempt + 1, again (at most ``max_attempts``) -> writer

A frame's files depend only on (configuration, seed, index): the number of workers, the
order frames are made in and interruptions change nothing. Workers make, encode and stage
frames (their files written under temporary names: :func:`synthgaze.writer.stage_frame`);
the parent process commits them with a few threads (each file flushed to disk, renamed into
place, its folder flushed; extras JSON last: :func:`synthgaze.writer.commit_frame`), so that
waiting for the disk overlaps making the next frames instead of stalling a worker, and
rebuilds the aggregate files from the per-frame files at the end of every run.
A rerun first verifies every frame it keeps (:func:`plan_resume`: sizes and SHA-256 of
each file against its extras record) and makes the broken ones again.

``workers == 1`` makes every frame in this process (no pool), for debugging and tests.
Otherwise a ``spawn`` process pool: each worker creates its own :class:`~synthgaze.render.Renderer`
(an OpenGL context belongs to one process) in its initializer, with ``LP_NUM_THREADS``
set so that workers x llvmpipe threads do not exceed the cores.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import platform as _platform
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Self

import numpy as np

from synthgaze import writer
from synthgaze.camera import Intrinsics
from synthgaze.options import GeneratorConfig, available_cores
from synthgaze.seeding import SPLITS, Slot, sensor_rng, split_schedule

log = logging.getLogger(__name__)


class GenerationError(RuntimeError):
    """A frame could not be made (no sample passed the label checks within the attempt bound)."""


WRITE_THREADS = 4  # threads of the parent process committing (flushing to disk) frames at once
WRITE_BACKLOG = 8  # staged frames waiting for their commit at most


# --------------------------------------------------------------------------- scene specs


def resolve_specs(scene: str) -> dict[str, Any]:
    """``"all"`` -> every built-in spec ``{name: SceneSpec}`` (in :func:`scene_names` order);
    a name or a path -> ``{spec.name: spec}``. Raises ``synthgaze.config.SpecError``."""
    from synthgaze.config import SpecError, load_scene_spec, scene_names

    if scene == "all":
        names = list(scene_names())
        if not names:
            raise SpecError("no built-in scene specs found (the scenes/ folder is empty)")
        return {name: load_scene_spec(name) for name in names}
    spec = load_scene_spec(scene)
    return {spec.name: spec}


def spec_name_for(slot: Slot, names: Sequence[str]) -> str:
    """The scene family of ``slot``'s layout: the families take turns per split, each split
    starting one family further along, so every split sees every family as soon as it has
    as many layouts as there are families."""
    return names[(slot.scene_index + SPLITS.index(slot.split)) % len(names)]


# --------------------------------------------------------------------------- one process


@dataclass(frozen=True)
class FrameOutcome:
    """What a worker reports about one written frame.

    index: frame index; split: its split; n_rows: persons (annotation rows); attempt: the
    attempt that passed; seconds: time to make and encode it (its write is timed apart);
    pid: worker process;
    peak_rss_kib: the worker's peak resident memory so far (KiB, 0 where unknown).
    """

    index: int
    split: str
    n_rows: int
    attempt: int
    seconds: float
    pid: int
    peak_rss_kib: int


@dataclass(frozen=True)
class MadeFrame:
    """One frame ready to be written. frame: the sampled Frame; result: the clean render;
    rgb: (H, W, 3) uint8 sensed RGB; depth: (H, W) float32 metres, NaN invalid, sensed depth;
    labels: labels.FrameLabels; attempt: the attempt that passed the checks;
    rejections: the problems of every failed attempt, in order."""

    frame: Any
    result: Any
    rgb: np.ndarray
    depth: np.ndarray
    labels: Any
    attempt: int
    rejections: list[list[str]] = field(default_factory=list)


def _failures(problems: Sequence[str]) -> list[str]:
    return [p for p in problems if not str(p).startswith("warning:")]


def _peak_rss_kib() -> int:
    try:
        import resource
    except ImportError:
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


class FrameMaker:
    """Makes and writes frames in one process; owns that process's Renderer.

    config: the run's configuration; specs: ``{name: SceneSpec}`` as :func:`resolve_specs`
    returns; renderer: an open Renderer of the configured size, or None to create one.
    """

    def __init__(self, config: GeneratorConfig, specs: dict[str, Any], renderer: Any = None):
        from synthgaze.render import Renderer

        if not specs:
            raise ValueError("FrameMaker needs at least one scene spec")
        self.config = config
        self.specs = dict(specs)
        self.names = list(self.specs)
        self.intrinsics = Intrinsics.kinect(config.width, config.height)
        self._own_renderer = renderer is None
        gl = None if config.gl == "auto" else config.gl
        self.renderer = renderer if renderer is not None else Renderer(config.width, config.height, gl)

    def close(self) -> None:
        """Close the Renderer if this maker made it (idempotent)."""
        if self._own_renderer and self.renderer is not None:
            self.renderer.close()
        self.renderer = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def make(self, slot: Slot) -> MadeFrame:
        """Sample, render, sense and label frame ``slot.index``, resampling (attempt + 1) until
        :func:`labels.check_frame` and :meth:`written_problems` find no failure."""
        from synthgaze.labels import check_frame, make_labels
        from synthgaze.sampler import SamplingError, sample_frame
        from synthgaze.sensor import simulate_depth, simulate_rgb

        cfg = self.config
        spec = self.specs[spec_name_for(slot, self.names)]
        rejections: list[list[str]] = []
        for attempt in range(cfg.max_attempts):
            try:
                frame = sample_frame(spec, slot, cfg.seed, attempt, cfg.persons, self.intrinsics)
            except SamplingError as e:
                rejections.append([f"sampling: {e}"])
                log.debug("frame %d attempt %d: sampling failed: %s", slot.index, attempt, e)
                continue
            result = self.renderer.render(frame)
            rng = sensor_rng(cfg.seed, slot.index, attempt)
            depth = simulate_depth(result.depth, result.rgb, cfg.depth_noise, rng)
            rgb = simulate_rgb(result.rgb, rng)
            labels = make_labels(frame, result, depth, rng)
            problems = _failures(check_frame(frame, result, labels))
            if not problems:
                problems = self.written_problems(labels, depth)
            if not problems:
                return MadeFrame(frame, result, rgb, depth, labels, attempt, rejections)
            rejections.append(list(problems))
            log.debug("frame %d attempt %d rejected: %s", slot.index, attempt, "; ".join(problems))
        last = "; ".join(rejections[-1]) if rejections else "none recorded"
        raise GenerationError(
            f"frame {slot.index} ({slot.split}/scene{slot.scene_id}/{slot.frame_id:04d}, scene "
            f"{spec_name_for(slot, self.names)!r}): no sample passed the label checks in "
            f"{cfg.max_attempts} attempts; last problems: {last}")

    def written_problems(self, labels: Any, depth: np.ndarray) -> list[str]:
        """Failures of ``labels.check_row`` on the rows and the depth as they will be written
        (png16 quantised to millimetres), with the generator's 3x3 target rule
        (``labels.GENERATED_TARGET_WINDOW``: a target whose sensed neighbourhood shows another
        surface is resampled), so that ``python -m synthgaze check`` passes on every generated
        dataset. depth: (H, W) float32 metres, NaN invalid (the sensed depth)."""
        from synthgaze.labels import GENERATED_TARGET_WINDOW, check_row

        if self.config.depth_format == "png16":
            depth = writer.png16_to_depth(writer.depth_to_png16(depth))
        problems: list[str] = []
        for row in labels.rows:
            found = check_row(row, depth, self.intrinsics, target_window=GENERATED_TARGET_WINDOW)
            problems += [f"as written: {p}" for p in _failures(found)]
        return problems

    def encode(self, made: MadeFrame) -> writer.EncodedFrame:
        """The frame's file bytes. Checks that the annotation rows the writer will rebuild from
        the extras JSON are exactly the rows the labels produced."""
        labels = made.labels
        encoded = writer.encode_frame(made.rgb, made.depth, labels.mask, labels.extras,
                                      self.config.depth_format)
        rebuilt = writer.rows_from_extras(json.loads(encoded.extras))
        expected = [writer.to_jsonable({c: r[c] for c in writer.ANNOTATION_COLUMNS}) for r in labels.rows]
        if rebuilt != expected:
            raise GenerationError(f"frame {made.frame.index}: the annotation rows rebuilt from the extras "
                                  "JSON differ from the labels' rows (a labelling bug)")
        return encoded

    def make_encoded(self, slot: Slot) -> tuple[writer.EncodedFrame, FrameOutcome]:
        """Make and encode one frame (nothing is written): its file bytes and its outcome."""
        t0 = time.perf_counter()
        made = self.make(slot)
        encoded = self.encode(made)
        if (encoded.split, encoded.scene_id, encoded.frame_id) != (slot.split, slot.scene_id, slot.frame_id):
            raise GenerationError(f"frame {slot.index}: labels place it at {encoded.split}/scene"
                                  f"{encoded.scene_id}/{encoded.frame_id}, the schedule at {slot.split}/scene"
                                  f"{slot.scene_id}/{slot.frame_id}")
        return encoded, FrameOutcome(slot.index, slot.split, encoded.n_rows, made.attempt,
                                     time.perf_counter() - t0, os.getpid(), _peak_rss_kib())

    def make_staged(self, slot: Slot) -> tuple[writer.StagedFrame, FrameOutcome]:
        """Make and encode one frame and stage its files under ``config.out`` (not yet in place)."""
        encoded, outcome = self.make_encoded(slot)
        return writer.stage_frame(self.config.out, encoded), outcome

    def produce(self, slot: Slot) -> FrameOutcome:
        """Make, encode and write (durably) one frame under ``config.out``."""
        encoded, outcome = self.make_encoded(slot)
        writer.write_frame(self.config.out, encoded)
        return outcome


# --------------------------------------------------------------------------- worker processes

_worker: dict[str, Any] = {}  # this worker process's FrameMaker (or the error that prevented it)


def _init_worker(config: GeneratorConfig, specs: dict[str, Any], log_level: int,
                 lp_threads: int | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    pkg = logging.getLogger("synthgaze")  # the package's records only (not OpenGL's INFO chatter)
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s [%(process)d]: %(message)s"))
    pkg.addHandler(handler)
    pkg.setLevel(log_level)
    pkg.propagate = False
    if lp_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(lp_threads)
    try:
        import cv2

        cv2.setNumThreads(1)
        _worker["maker"] = FrameMaker(config, specs)
    except Exception as e:  # noqa: BLE001 (reported by the first task, with its own message, not "broken pool")
        _worker["error"] = e


def _work(slot: Slot) -> tuple[writer.StagedFrame, FrameOutcome]:
    if "error" in _worker:
        raise _worker["error"]
    return _worker["maker"].make_staged(slot)


def llvmpipe_threads(workers: int, cores: int | None = None) -> int:
    """llvmpipe threads per worker so that workers x threads <= cores (at least 1)."""
    return max(1, (cores or available_cores()) // max(1, workers))


class DeferredSignals:
    """While active in the main thread, SIGINT and SIGTERM are only recorded, and :meth:`check`
    handles them (with the handlers they had: Ctrl-C's KeyboardInterrupt, the CLI's SIGTERM)
    at points where no executor lock is held.

    A KeyboardInterrupt raised inside ``concurrent.futures.wait`` can leave some futures'
    locks taken for good; the thread that completes such a future then blocks, and so does
    the executor's shutdown. Elsewhere (or in another thread) this does nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.pending: list[int] = []
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> Self:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self.previous[sig] = signal.signal(sig, self._record)
        return self

    def _record(self, signum: int, frame: Any) -> None:
        self.pending.append(signum)

    def check(self) -> None:
        """Handle a recorded signal now (its handler usually raises)."""
        if not self.pending:
            return
        signum = self.pending[0]
        self.pending.clear()
        handler = self.previous.get(signum)
        if callable(handler):
            handler(signum, None)
        elif handler != signal.SIG_IGN:  # the default action (SIGTERM: end the process)
            self._restore()
            signal.raise_signal(signum)

    def _restore(self) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        self.previous = {}

    def __exit__(self, *exc: object) -> None:
        self._restore()
        if self.pending and exc[0] is None:
            signal.raise_signal(self.pending[0])  # handled by the restored handler, now


def _wait(futures: set[Future], signals: DeferredSignals) -> set[Future]:
    """The completed ones of ``futures`` (at least one), handling signals while waiting."""
    while True:
        done, _ = wait(futures, timeout=0.2, return_when=FIRST_COMPLETED)
        signals.check()
        if done:
            return done


def produce_frames(config: GeneratorConfig, specs: dict[str, Any], slots: Sequence[Slot],
                   renderer: Any = None) -> Iterator[FrameOutcome]:
    """Make and write ``slots``; yields one outcome per frame once its files are on disk (any order).

    Frames are made and staged in this process (``config.workers == 1`` or a single slot; with
    ``renderer`` if given) or in a spawn process pool of ``min(workers, len(slots))`` workers,
    fed a few frames ahead; either way this process commits them, :data:`WRITE_THREADS` at a
    time, with at most :data:`WRITE_BACKLOG` staged frames waiting. If the consumer stops early
    (an exception, Ctrl-C) or a frame fails, the frames not started are cancelled, the pool
    shuts down (every worker ignores SIGINT) and the frames already staged are committed;
    finished frames stay on disk. Ctrl-C and SIGTERM are handled between frames (:class:`DeferredSignals`).
    A worker that dies (killed, out of memory) raises GenerationError instead of hanging the run.
    """
    if not slots:
        return
    workers = min(config.workers, len(slots))

    def commit(staged: writer.StagedFrame, outcome: FrameOutcome) -> FrameOutcome:
        writer.commit_frame(staged)
        return outcome

    with DeferredSignals() as signals:
        io = ThreadPoolExecutor(WRITE_THREADS, thread_name_prefix="synthgaze-commit")
        writes: set[Future] = set()
        try:
            if workers > 1:
                yield from _pool_frames(config, specs, slots, workers, io, commit, writes, signals)
                return
            with FrameMaker(config, specs, renderer) as maker:
                for slot in slots:
                    writes.add(io.submit(commit, *maker.make_staged(slot)))
                    signals.check()
                    done = {f for f in writes if f.done()}
                    if len(writes) - len(done) >= WRITE_BACKLOG:  # the disk is behind: wait for it
                        done = _wait(writes, signals)
                    writes -= done
                    for f in done:
                        yield f.result()
            while writes:
                done = _wait(writes, signals)
                writes -= done
                for f in done:
                    yield f.result()
        finally:
            io.shutdown(wait=True)  # the frames already staged are committed (a failed one raises nowhere)


def _pool_frames(config: GeneratorConfig, specs: dict[str, Any], slots: Sequence[Slot], workers: int,
                 io: ThreadPoolExecutor, commit: Callable[..., FrameOutcome], writes: set[Future],
                 signals: DeferredSignals) -> Iterator[FrameOutcome]:
    """:func:`produce_frames` over a process pool; ``writes`` holds the pending commits."""
    lp = None if "LP_NUM_THREADS" in os.environ else llvmpipe_threads(workers)
    level = logging.getLogger("synthgaze").getEffectiveLevel()
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                               initargs=(config, specs, level, lp))
    queue = iter(slots)
    making: set[Future] = set()
    ahead = 3 * workers

    def feed() -> None:
        while len(making) < ahead and len(making) + len(writes) < ahead + WRITE_BACKLOG:
            nxt = next(queue, None)
            if nxt is None:
                return
            making.add(pool.submit(_work, nxt))

    try:
        feed()
        while making or writes:
            for future in _wait(making | writes, signals):
                if future in making:
                    making.discard(future)
                    writes.add(io.submit(commit, *future.result()))  # re-raises a worker's exception here
                else:
                    writes.discard(future)
                    yield future.result()
            feed()
    except BrokenProcessPool:
        signals.check()  # workers killed by the SIGTERM this process got too: handle that instead
        raise GenerationError("a worker process died (killed, or out of memory?); the finished frames are "
                              "kept: run the same command again to resume") from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------------- a whole run


def package_versions() -> dict[str, str]:
    """Versions of Python and of the packages that decide the output's bytes."""
    import cv2
    import trimesh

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
        "trimesh": trimesh.__version__,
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
    workers: worker processes used; peak_rss_mib: largest peak memory of a frame-making process;
    verify_seconds: time spent verifying the frames found on disk.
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


def verify_frames(frames: Sequence[writer.FramePaths], progress: bool = False,
                  verify: Callable[[writer.FramePaths], Any] = writer.verify_frame) -> list[Any]:
    """``verify(frame)`` of every frame, :data:`VERIFY_THREADS` at a time, in order (a tqdm bar
    with ``progress``). Reads only: nothing is deleted."""
    from tqdm import tqdm

    with ThreadPoolExecutor(VERIFY_THREADS, thread_name_prefix="synthgaze-verify") as pool:
        return list(tqdm(pool.map(verify, frames), total=len(frames), unit="frame", desc="verifying",
                         disable=not progress or not frames, dynamic_ncols=True))


def plan_resume(config: GeneratorConfig, progress: bool = False) -> ResumePlan:
    """Verify every frame of ``0..n-1`` found in ``config.out`` (:func:`writer.verify_frame`:
    sizes and SHA-256 against its extras record, no decoding) and plan the run: a frame without
    an extras JSON is made (its leftover files are replaced), a broken one is deleted and made
    again, an intact one is kept. Frames are verified :data:`VERIFY_THREADS` at a time."""
    t0 = time.perf_counter()
    slots = split_schedule(config.n, config.shares, config.frames_per_scene)

    paths = {s.index: writer.frame_paths(config.out, s.split, s.scene_id, s.frame_id, config.depth_format)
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
            writer.remove_frame(paths[s.index])
            broken.append((s, problems))
            todo.append(s)
    return ResumePlan(todo, kept, broken, time.perf_counter() - t0)


def _log_broken(out: Path, broken: list[tuple[Slot, list[tuple[Path, str]]]]) -> None:
    for slot, problems in broken[:MAX_LOGGED_BROKEN]:
        what = "; ".join(f"{writer.relative_path(p, out)}: {why}" for p, why in problems)
        log.warning("frame %d (%s/scene%d/%04d) is broken (%s): making it again", slot.index, slot.split,
                    slot.scene_id, slot.frame_id, what)
    if len(broken) > MAX_LOGGED_BROKEN:
        log.warning("... and %d more broken frames, made again too", len(broken) - MAX_LOGGED_BROKEN)


def run(config: GeneratorConfig, specs: dict[str, Any], plan: writer.OutputPlan, *,
        progress: bool = True, renderer: Any = None,
        on_outcome: Callable[[FrameOutcome], None] | None = None) -> RunSummary:
    """Generate (or resume, or extend) a dataset. Everything must already be validated:
    ``specs`` from :func:`resolve_specs`, ``plan`` from :func:`writer.plan_output` (see
    :func:`synthgaze.cli.prepare`). Writes ``config.out``; returns the summary.

    progress: show a tqdm bar (frames/s, ETA); renderer: an open Renderer to use when
    frames are made in this process; on_outcome: called after each frame is written.
    """
    from tqdm import tqdm

    from synthgaze.preview import write_preview

    t_start = time.perf_counter()
    out = Path(config.out)
    identity = config.identity(specs)
    intrinsics = Intrinsics.kinect(config.width, config.height).as_gfie()
    versions = package_versions()
    if plan.stored_versions and plan.stored_versions != versions:
        changed = sorted(k for k in set(versions) | set(plan.stored_versions)
                         if versions.get(k) != plan.stored_versions.get(k))
        log.warning("resuming a dataset made with other package versions (%s): new frames may differ "
                    "in their pixels from an uninterrupted run", ", ".join(changed))
    with writer.locked(out):
        if plan.mode == "overwrite":
            log.info("--overwrite: deleting the dataset in %s", out)
            writer.clear_dataset(out)
        stale = writer.remove_stale_temporaries(out)
        if stale:
            log.info("removed %d temporary files left by an interrupted run", stale)
        if writer.read_manifest(out) is None:
            writer.write_manifest(out, identity, intrinsics, versions, counts=None)
        resume = plan_resume(config, progress=progress and plan.mode == "resume")
        todo, kept, redone = resume.todo, resume.kept, len(resume.broken)
        _log_broken(out, resume.broken)
        workers = min(config.workers, max(1, len(todo)))
        if kept or redone:
            log.info("resuming: verified %d frames in %.1f s: kept %d, redoing %d broken; %d of %d to make",
                     kept + redone, resume.seconds, kept, redone, len(todo), config.n)
        made, rejected, peak_kib = 0, 0, 0
        t_gen = time.perf_counter()
        bar = tqdm(total=len(todo), unit="frame", desc="generating", disable=not progress or not todo,
                   dynamic_ncols=True, smoothing=0.05)
        outcomes = produce_frames(config, specs, todo, renderer)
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
        counts = writer.write_aggregates(out, identity, intrinsics, versions)
        preview = write_preview(out, out / writer.PREVIEW_FILE)
    return RunSummary(
        out=out, requested=config.n, made=made, kept=kept, redone=redone, counts=counts,
        seconds=time.perf_counter() - t_start, gen_seconds=gen_seconds, rejected=rejected,
        disk_bytes=writer.disk_usage(out), preview=preview,
        annotations=[out / writer.annotation_file(s) for s in SPLITS], workers=workers,
        peak_rss_mib=peak_kib / 1024.0, verify_seconds=resume.seconds,
    )
