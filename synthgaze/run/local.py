"""The local backend: frames made by this process and a ``spawn`` pool of workers on this machine.

This process always makes frames itself. ``workers == 1`` (or a short run, see
:func:`processes_for`) makes every frame here (no pool), for debugging and tests.
Otherwise a ``spawn`` process pool of ``workers - 1`` more: each worker creates its own
:class:`~synthgaze.make.maker.FrameMaker` (and so its Renderer: an OpenGL context belongs to
one process) in its initializer, with ``LP_NUM_THREADS`` set (here too) so that processes x
llvmpipe threads do not exceed the cores, and is handed frames by layout once it has started.
Ctrl-C and SIGTERM are handled between frames (:class:`~synthgaze.run.scheduling.DeferredSignals`);
the workers ignore Ctrl-C and stop between frames when this process asks them to. Pool workers
write the frames they make and send back a few numbers.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import threading
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any

from synthgaze.make.maker import FrameMaker, FrameOutcome, GenerationError
from synthgaze.run.scheduling import DeferredSignals, layout_chunks
from synthgaze.run.settings import LOG_PACKAGES, GeneratorConfig, available_cores
from synthgaze.seeding import Slot

_worker: dict[str, Any] = {}  # this worker process's FrameMaker (or the error that prevented it), stop event


def _init_worker(config: GeneratorConfig, specs: dict[str, Any], log_level: int,
                 lp_threads: int | None, stop: Any = None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s [%(process)d]: %(message)s"))
    for name in LOG_PACKAGES:  # the packages' records only (not OpenGL's INFO chatter)
        pkg = logging.getLogger(name)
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
