"""One frame made and written: sample -> render -> sensor -> labels (+ checks) -> files.

One frame's way (:meth:`FrameMaker.make`)::

    index -> slot (seeding.split_schedule) -> scene spec of the slot's layout
          -> sampler.sample_frame(spec, slot, seed, attempt, persons, K) -> Renderer.render
          -> sensor.simulate_depth / simulate_rgb (generator: seeding.sensor_rng(seed, index, attempt))
          -> labels.make_labels -> labels.check_frame (exact render) and gfie.rows.check_row (each
             row against the depth as written, with the generator's 3x3 target rule: what
             ``python -m synthgaze check`` runs)
          -> any failure: attempt + 1, again (at most ``max_attempts``) -> files

A frame's files depend only on (configuration, seed, index). The maker writes its frames
durably (:func:`gfie.frame_files.write_frame`) on threads of its own while it makes the next
(:meth:`FrameMaker.produce_many`); whichever backend runs it (:mod:`synthgaze.run.backends`)
only hands it slots.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gfie.annotations import rows_from_extras
from gfie.depth import depth_to_png16, png16_to_depth
from gfie.extras import to_jsonable
from gfie.frame_files import EncodedFrame, encode_frame, write_frame
from gfie.layout import ANNOTATION_COLUMNS
from synthgaze.run.settings import GeneratorConfig
from synthgaze.scenes.spec import spec_name_for
from synthgaze.seeding import Slot, sensor_rng

log = logging.getLogger(__name__)


class GenerationError(RuntimeError):
    """A frame could not be made (no sample passed the label checks within the attempt bound)."""


WRITE_THREADS = 2  # threads per frame-making process encoding and writing (durably) the frames it made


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

    config: the run's configuration; specs: ``{name: SceneSpec}`` as :func:`synthgaze.scenes.spec.resolve_specs`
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
        from synthgaze.make.labels import check_frame, make_labels
        from synthgaze.make.sampler import SamplingError, sample_frame
        from synthgaze.sensor.models import simulate_depth, simulate_rgb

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
            labels = make_labels(frame, result, depth, rng, cfg.keypoints_model)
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
        from gfie.rows import GENERATED_TARGET_WINDOW, check_row

        if self.config.depth_format == "png16":
            depth = png16_to_depth(depth_to_png16(depth))
        problems: list[str] = []
        for row in labels.rows:
            found = check_row(row, depth, self.intrinsics, target_window=GENERATED_TARGET_WINDOW)
            problems += [f"as written: {p}" for p in _failures(found)]
        return problems

    def encode(self, made: MadeFrame) -> EncodedFrame:
        """The frame's file bytes. Checks that the annotation rows the writer will rebuild from
        the extras JSON are exactly the rows the labels produced."""
        labels = made.labels
        encoded = encode_frame(made.rgb, made.depth, labels.mask, labels.extras, self.config.depth_format)
        rebuilt = rows_from_extras(json.loads(encoded.extras))
        expected = [to_jsonable({c: r[c] for c in ANNOTATION_COLUMNS}) for r in labels.rows]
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
        write_frame(self.config.out, encoded)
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
