"""Frame index -> slot -> sample -> render -> sensor -> labels (+ checks) -> files, over a worker pool.

One frame's way (:meth:`FrameMaker.make`)::

    index -> slot (seeding.split_schedule) -> scene spec of the slot's layout
          -> sampler.sample_frame(spec, slot, seed, attempt, persons, K) -> Renderer.render
          -> sensor.simulate_depth / simulate_rgb (generator: seeding.sensor_rng(seed, index, attempt))
          -> labels.make_labels -> labels.check_frame (exact render) and labels.check_row (each row
             against the depth as written, with the generator's 3x3 target rule: what
             ``python -m synthgaze check`` runs)
          -> any failure: attempt + 1, again (at most ``max_attempts``) -> writer

A frame's files depend only on (configuration, seed, index): the number of workers, the
order frames are made in and interruptions change nothing. Every process writes its own
frames, durably (:func:`synthgaze.writer.write_frame`: each file flushed to disk before its
rename into place and its folder after it, the extras JSON, which records and seals the
others, last), on threads of its own while it makes the next frames
(:meth:`FrameMaker.produce_many`); pool workers send back a few numbers; the aggregate
files are rebuilt from the per-frame files at the end of every run. A rerun first verifies
every frame it keeps (:func:`plan_resume`: sizes and SHA-256 of each file against its
extras record) and makes the broken ones again.

This process always makes frames itself. ``workers == 1`` (or a short run, see
:func:`processes_for`) makes every frame here (no pool), for debugging and tests.
Otherwise a ``spawn`` process pool of ``workers - 1`` more: each worker creates its own
:class:`~synthgaze.render.Renderer` (an OpenGL context belongs to one process) in its
initializer, with ``LP_NUM_THREADS`` set (here too) so that processes x llvmpipe threads
do not exceed the cores, and is handed frames by layout once it has started. Ctrl-C and
SIGTERM are handled between frames (:class:`DeferredSignals`); the workers ignore Ctrl-C
and stop between frames when this process asks them to.
"""

from __future__ import annotations

import collections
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
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from synthgaze import writer
from synthgaze.options import GeneratorConfig, available_cores
from synthgaze.seeding import SPLITS, Slot, sensor_rng, split_schedule

log = logging.getLogger(__name__)


class GenerationError(RuntimeError):
    """A frame could not be made (no sample passed the label checks within the attempt bound)."""


WRITE_THREADS = 2  # threads per frame-making process encoding and writing (durably) the frames it made


# --------------------------------------------------------------------------- scene specs


def resolve_specs(scene: str, bodies: str | None = None) -> dict[str, Any]:
    """``"all"`` -> every built-in spec ``{name: SceneSpec}`` (in :func:`scene_names` order);
    a name or a path -> ``{spec.name: spec}``; with ``bodies`` (``"skinned"`` or
    ``"capsule"``), every spec's ``persons.bodies`` set to it. Raises
    ``synthgaze.config.SpecError``."""
    import dataclasses

    from synthgaze.config import SpecError, load_scene_spec, scene_names, scenes_dir

    if scene == "all":
        names = list(scene_names())
        if not names:
            raise SpecError(f"no built-in scene specs found ({scenes_dir()} has no .yaml file)")
        specs = {name: load_scene_spec(name) for name in names}
    else:
        spec = load_scene_spec(scene)
        specs = {spec.name: spec}
    if bodies is not None:
        specs = {name: dataclasses.replace(s, persons=dataclasses.replace(s.persons, bodies=bodies))
                 for name, s in specs.items()}
    return specs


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
    attempt that passed; seconds: time to make and write it; pid: worker process;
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
        self.intrinsics = config.camera()
        self._own_renderer = renderer is None
        gl = None if config.gl == "auto" else config.gl
        self.renderer = renderer if renderer is not None else Renderer(config.width, config.height, gl)
        if self._own_renderer:
            log.info("rendering on %s: %s", self.renderer.device, self.renderer.gl_renderer)

    def close(self) -> None:
        """Close the Renderer if this maker made it (idempotent)."""
        if self._own_renderer and self.renderer is not None:
            self.renderer.close()
        self.renderer = None

    def __enter__(self) -> FrameMaker:  # noqa: PYI034 (typing.Self is 3.11+; we support 3.10)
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

    def produce(self, slot: Slot) -> FrameOutcome:
        """Make, encode and write (durably) one frame under ``config.out``."""
        t0 = time.perf_counter()
        made = self.make(slot)
        return self._finish(slot, made, time.perf_counter() - t0)

    def _finish(self, slot: Slot, made: MadeFrame, seconds: float) -> FrameOutcome:
        """Encode and write a made frame (:meth:`produce`'s second half); ``seconds``: its making time."""
        t0 = time.perf_counter()
        encoded = self.encode(made)
        if (encoded.split, encoded.scene_id, encoded.frame_id) != (slot.split, slot.scene_id, slot.frame_id):
            raise GenerationError(f"frame {slot.index}: labels place it at {encoded.split}/scene"
                                  f"{encoded.scene_id}/{encoded.frame_id}, the schedule at {slot.split}/scene"
                                  f"{slot.scene_id}/{slot.frame_id}")
        writer.write_frame(self.config.out, encoded)
        return FrameOutcome(slot.index, slot.split, encoded.n_rows, made.attempt,
                            seconds + time.perf_counter() - t0, os.getpid(), _peak_rss_kib())

    def produce_many(self, slots: Sequence[Slot],
                     between: Callable[[], bool | None] | None = None) -> Iterator[FrameOutcome]:
        """:meth:`produce` each of ``slots``, in order, with the encoding and the durable writing
        of the frames made on :data:`WRITE_THREADS` threads while the next frame is made
        (OpenCV's encoders, the writes, the flushes to disk and OpenGL's wait for the rasteriser
        release the GIL); at most that many frames wait to be written. Yields each outcome, in
        order, once its frame is on disk.

        between: called after each frame is made and handed to the writers (a point where this
        process holds no lock of its own): it may raise (a deferred Ctrl-C), or return True to
        stop making frames. However the sequence ends (a failure, a stop, the consumer closing
        it), the frames already handed to the writers are finished first.
        """
        if not slots:
            return
        if len(slots) == 1 and between is None:
            yield self.produce(slots[0])
            return
        with ThreadPoolExecutor(WRITE_THREADS, thread_name_prefix="synthgaze-write") as pool:
            pending: collections.deque[Future] = collections.deque()
            for slot in slots:
                t0 = time.perf_counter()
                made = self.make(slot)
                pending.append(pool.submit(self._finish, slot, made, time.perf_counter() - t0))
                stop = between() if between is not None else False
                while pending and (pending[0].done() or len(pending) > WRITE_THREADS):
                    yield pending.popleft().result()  # re-raises a failed write here
                if stop:
                    break
            while pending:
                yield pending.popleft().result()


# --------------------------------------------------------------------------- worker processes

_worker: dict[str, Any] = {}  # this worker process's FrameMaker (or the error that prevented it), stop event


def _init_worker(config: GeneratorConfig, specs: dict[str, Any], log_level: int,
                 lp_threads: int | None, stop: Any = None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    pkg = logging.getLogger("synthgaze")  # the package's records only (not OpenGL's INFO chatter)
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s [%(process)d]: %(message)s"))
    pkg.addHandler(handler)
    pkg.setLevel(log_level)
    pkg.propagate = False
    if lp_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(lp_threads)
    _worker["stop"] = stop
    try:
        import cv2

        cv2.setNumThreads(1)
        _worker["maker"] = FrameMaker(config, specs)
    except Exception as e:  # noqa: BLE001 (reported by the first task, with its own message, not "broken pool")
        _worker["error"] = e


def _stop_requested() -> bool:
    stop = _worker.get("stop")
    return stop is not None and stop.is_set()


def _work(chunk: list[Slot]) -> list[FrameOutcome]:
    """A pool worker's task: the frames of ``chunk`` (:meth:`FrameMaker.produce_many`), up to
    the frame at which the parent asks the workers to stop; their outcomes."""
    if "error" in _worker:
        raise _worker["error"]
    if _stop_requested():
        return []
    return list(_worker["maker"].produce_many(chunk, between=_stop_requested))


def layout_chunks(slots: Sequence[Slot], workers: int) -> Iterator[list[Slot]]:
    """``slots`` as the worker tasks take them: grouped by layout (split, scene_id), in the
    order of each layout's first slot, and cut into chunks that shrink as the work runs out
    (each at most a ``2 * workers``-th of the slots not yet handed out), so that a layout is
    mostly built, and its vertex buffers filled, by one worker, while the last tasks are
    small enough to end the run together. Every slot appears once."""
    groups: dict[tuple[str, int], list[Slot]] = {}
    for s in slots:
        groups.setdefault((s.split, s.scene_id), []).append(s)
    remaining = len(slots)
    for group in groups.values():
        i = 0
        while i < len(group):
            size = max(1, min(len(group) - i, -(-remaining // (2 * max(1, workers)))))
            yield group[i:i + size]
            i += size
            remaining -= size


def llvmpipe_threads(workers: int, cores: int | None = None) -> int:
    """llvmpipe threads per worker so that workers x threads <= cores (at least 1)."""
    return max(1, (cores or available_cores()) // max(1, workers))


POOL_FRAMES_PER_WORKER = 16  # frames per spawned worker, at least (its start-up costs seconds)


def processes_for(n_frames: int, workers: int) -> int:
    """How many processes make ``n_frames`` frames with at most ``workers``: this one, plus a
    spawned worker per :data:`POOL_FRAMES_PER_WORKER` frames beyond it, so that a short run
    does not start workers it cannot use (their start-up overlaps this process's frames)."""
    return max(1, min(workers, n_frames, 1 + n_frames // POOL_FRAMES_PER_WORKER))


def _ready() -> int:
    """A pool worker's first task: nothing but its start-up (raises what prevented it)."""
    if "error" in _worker:
        raise _worker["error"]
    return os.getpid()


@contextmanager
def _environment(name: str, value: str | None) -> Iterator[None]:
    """``os.environ[name] = value`` inside the block (nothing when value is None)."""
    old = os.environ.get(name)
    if value is not None:
        os.environ[name] = value
    try:
        yield
    finally:
        if value is not None:
            if old is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = old


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored inside the block (in the main thread; elsewhere nothing changes), so that
    processes spawned there inherit SIG_IGN before their interpreter starts: a Ctrl-C to the
    process group while a worker is still importing cannot kill it (the workers' initializer
    ignores it too, for the record). A Ctrl-C inside the block itself (milliseconds) is lost."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class DeferredSignals:
    """While active in the main thread, SIGINT and SIGTERM are only recorded, and :meth:`check`
    handles them (with the handlers they had: Ctrl-C's KeyboardInterrupt, the CLI's SIGTERM)
    at points where no executor lock is held: between frames.

    A KeyboardInterrupt raised inside ``concurrent.futures.wait`` (or a future's ``result``)
    can leave some futures' locks taken for good; the thread that completes such a future then
    blocks, and so does the executor's shutdown. Elsewhere (or in another thread) this does
    nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.pending: list[int] = []
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> DeferredSignals:  # noqa: PYI034 (typing.Self is 3.11+; we support 3.10)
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

    Frames are taken by layout in chunks (:func:`layout_chunks`); each process writes the frames
    it makes, durably, on threads of its own while it makes the next
    (:meth:`FrameMaker.produce_many`). This process makes frames itself (with ``renderer`` if
    given) from the first moment; with :func:`processes_for` > 1 it also starts a spawn pool of
    that many minus one workers, which are handed chunks (two each, a chunk's outcomes arriving
    together) once they have started, so their start-up overlaps this process's first frames.

    Ctrl-C and SIGTERM are handled between frames (:class:`DeferredSignals`). If the consumer
    stops early (an exception, Ctrl-C) or a frame fails, the chunks not started are cancelled,
    the workers (which ignore SIGINT) are asked to stop after the frame they are making, and
    every process finishes writing the frames it made; finished frames stay on disk. A worker
    that dies (killed, out of memory) raises GenerationError instead of hanging the run.
    """
    if not slots:
        return
    processes = processes_for(len(slots), config.workers)
    lp = None if "LP_NUM_THREADS" in os.environ or processes == 1 else llvmpipe_threads(processes)
    queue = layout_chunks(slots, processes)
    with DeferredSignals() as signals:
        if processes == 1:
            with FrameMaker(config, specs, renderer) as maker:
                yield from maker.produce_many([s for chunk in queue for s in chunk], between=signals.check)
            return
        yield from _pool_frames(config, specs, queue, processes, lp, renderer, signals)


def _pool_frames(config: GeneratorConfig, specs: dict[str, Any], queue: Iterator[list[Slot]], processes: int,
                 lp: int | None, renderer: Any, signals: DeferredSignals) -> Iterator[FrameOutcome]:
    """:func:`produce_frames` with ``processes - 1`` pool workers beside this process."""
    ctx = mp.get_context("spawn")
    stop = ctx.Event()  # set: the workers stop between frames
    level = logging.getLogger("synthgaze").getEffectiveLevel()
    pool = ProcessPoolExecutor(processes - 1, mp_context=ctx, initializer=_init_worker,
                               initargs=(config, specs, level, lp, stop))
    with _sigint_ignored():  # the workers start (on the first submit) ignoring Ctrl-C from their first moment
        starting = {pool.submit(_ready) for _ in range(processes - 1)}
    pending: set[Future] = set()
    ready = 0
    try:
        with _environment("LP_NUM_THREADS", None if lp is None else str(lp)):
            maker = FrameMaker(config, specs, renderer)
        with maker:
            chunk: list[Slot] | None = []
            while chunk is not None or pending:
                signals.check()
                for future in [f for f in starting if f.done()]:
                    starting.discard(future)
                    future.result()  # a worker's start-up error, with its own message
                    ready += 1
                for future in [f for f in pending if f.done()]:
                    pending.discard(future)
                    yield from future.result()  # re-raises a worker's exception here
                while chunk is not None and len(pending) < 2 * ready:
                    chunk = next(queue, None)
                    if chunk is not None:
                        pending.add(pool.submit(_work, chunk))
                if chunk is not None:
                    chunk = next(queue, None)
                    if chunk is not None:  # this process's share
                        yield from maker.produce_many(chunk, between=signals.check)
                elif pending:
                    _wait(pending, signals)
    except BrokenProcessPool:
        signals.check()  # workers killed by the SIGTERM this process got too: handle that instead
        raise GenerationError("a worker process died (killed, or out of memory?); the finished frames are "
                              "kept: run the same command again to resume") from None
    finally:
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------------- a whole run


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
    workers: frame-making processes used (this one included, see :func:`processes_for`);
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

    progress: show a tqdm bar (frames/s of every process or Ray task together, ETA); renderer:
    an open Renderer to use when frames are made in this process (the local backend);
    on_outcome: called after each frame is written (with the ``ray`` backend: once its chunk's
    task has returned).
    """
    from tqdm import tqdm

    from synthgaze.preview import write_preview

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
        if config.backend == "ray":
            from synthgaze import distributed

            workers = distributed.task_slots(config, len(todo)) if todo else 1
            outcomes = distributed.produce_frames(config, specs, todo)
        else:
            workers = processes_for(len(todo), config.workers)
            outcomes = produce_frames(config, specs, todo, renderer)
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
        counts = writer.write_aggregates(out, identity, intrinsics, versions)
        preview = write_preview(out, out / writer.PREVIEW_FILE)
    return RunSummary(
        out=out, requested=config.n, made=made, kept=kept, redone=redone, counts=counts,
        seconds=time.perf_counter() - t_start, gen_seconds=gen_seconds, rejected=rejected,
        disk_bytes=writer.disk_usage(out), preview=preview,
        annotations=[out / writer.annotation_file(s) for s in SPLITS], workers=workers,
        peak_rss_mib=peak_kib / 1024.0, verify_seconds=resume.seconds,
    )
