"""The backends that make a run's frames, behind one interface: :func:`produce_frames`.

``local`` (:mod:`synthgaze.run.local`): this process and a process pool on this machine;
``ray`` (:mod:`synthgaze.run.ray_cluster`): Ray tasks on the cluster this process is connected
to. Either way every frame is made by a :class:`~synthgaze.make.maker.FrameMaker` and written
where it is made; the files do not depend on the backend.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

from synthgaze.make.maker import FrameOutcome
from synthgaze.run import local, ray_cluster
from synthgaze.run.settings import GeneratorConfig
from synthgaze.seeding import Slot


def workers_for(config: GeneratorConfig, n_frames: int) -> int:
    """How many frame makers work at once on ``n_frames`` frames (processes, or Ray task slots)."""
    if config.backend == "ray":
        return ray_cluster.task_slots(config, n_frames) if n_frames else 1
    return local.processes_for(n_frames, config.workers)


def produce_frames(config: GeneratorConfig, specs: dict[str, Any], slots: Sequence[Slot],
                   renderer: Any = None) -> Iterator[FrameOutcome]:
    """Make and write ``slots`` with ``config.backend``; yields one outcome per frame once its
    files are on disk (any order). renderer: an open Renderer for the frames this process
    makes (the local backend only)."""
    if config.backend == "ray":
        return ray_cluster.produce_frames(config, specs, slots)
    return local.produce_frames(config, specs, slots, renderer)
