"""Frames made on a Ray cluster (``generate.py --backend ray``): the same chunks, frame makers
and durable writes as the local pool, scheduled as Ray tasks.

The parent (:func:`synthgaze.run.runner.run`) keeps everything but the making of frames: the
lock, the verification of the frames it keeps, the aggregates and the summary. This module
hands the chunks of :func:`synthgaze.run.scheduling.layout_chunks` to Ray tasks
(:func:`produce_frames`); each task runs in a Ray worker process that keeps one
:class:`~synthgaze.make.maker.FrameMaker` (one OpenGL context, ``LP_NUM_THREADS`` set so that
the node's tasks x llvmpipe threads do not exceed its cores) from task to task, makes and
writes its chunk's frames into ``--out`` (a path every node sees: a shared filesystem on a
cluster) exactly as a local worker does, and returns their outcomes. A frame's files depend
only on (configuration, seed, index), so the output is byte-identical to ``--backend local``
whatever the cluster's size.

A task whose worker process or node dies is retried by Ray (:data:`MAX_RETRIES`); the files
of its frames are renamed into place whole, so the retry rewrites the frames it finds with
the same bytes, and the temporaries a killed process left are removed once every task has
finished. A frame that cannot be made (:class:`~synthgaze.make.maker.GenerationError`) is not
retried. Ray is an optional extra: ``pip install 'synthgaze[ray]'``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import socket
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from gfie.errors import ConfigError
from gfie.frame_files import remove_stale_temporaries
from synthgaze.make.maker import FrameMaker, GenerationError
from synthgaze.run.scheduling import DeferredSignals, layout_chunks
from synthgaze.run.settings import GeneratorConfig, available_cores
from synthgaze.seeding import Slot

log = logging.getLogger(__name__)

MISSING_RAY = "--backend ray needs Ray, which is not installed: pip install 'synthgaze[ray]'"
MAX_RETRIES = 3  # retries of a task whose worker process or node died (Ray's max_retries)
HEAD_PROBE_SECONDS = 10.0  # how long a HOST:PORT head may take to accept a connection
TASKS_PER_WORKER = 2  # chunks in flight per concurrent task slot, so that no slot waits for work
POLL_SECONDS = 0.2  # the longest a Ctrl-C waits to be handled


def import_ray() -> Any:
    """The ``ray`` module; raises :class:`ConfigError` (one line: how to install it) without it."""
    try:
        import ray
    except ImportError:
        raise ConfigError(MISSING_RAY) from None
    return ray


def connect(address: str | None) -> bool:
    """Connect to Ray: ``address`` ``"auto"`` (the cluster this node belongs to), ``HOST:PORT``
    (its head's GCS address), or None (``$RAY_ADDRESS``, else a new local instance with every
    core of this machine, listening on the loopback address only: :func:`_init_local`).
    Nothing when Ray is already initialised in this process. Returns whether this call
    connected (the caller then calls :func:`disconnect`). Raises :class:`ConfigError` (Ray
    missing, no cluster at that address)."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    if address is not None:
        probe_head(address)
    elif os.environ.get("RAY_ADDRESS"):
        probe_head(os.environ["RAY_ADDRESS"], "$RAY_ADDRESS")
    try:
        if address is None and not os.environ.get("RAY_ADDRESS"):
            _init_local(ray)
        else:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=True,
                     include_dashboard=False)
    except (ConnectionError, ValueError, RuntimeError) as e:
        where = f"at {address!r}" if address else "(a local instance)"
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConfigError(f"cannot connect to a Ray cluster {where}: {first}") from None
    return True


LOCAL_IP = "127.0.0.1"
_RAY_CLUSTER_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # Ray's switch between the two behaviours below


def _init_local(ray: Any) -> None:
    """Start a new local Ray instance whose processes listen on :data:`LOCAL_IP` only.

    Ray's cluster API has no authentication (by design: CVE-2023-48022), and on Linux Ray
    takes the node's network address and listens on every interface. With clusters switched
    off (its default on Windows and macOS) it uses the loopback address instead; the switch
    is an environment variable, read at import (hence also set on Ray's module here) and
    inherited by the processes Ray starts. Both are restored once the instance runs."""
    from ray._private import ray_constants

    saved_env, saved = os.environ.get(_RAY_CLUSTER_ENV), getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
    os.environ[_RAY_CLUSTER_ENV] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        ray.init(address="local", _node_ip_address=LOCAL_IP, logging_level=logging.WARNING,
                 log_to_driver=True, include_dashboard=False)
    finally:
        if saved_env is None:
            os.environ.pop(_RAY_CLUSTER_ENV, None)
        else:
            os.environ[_RAY_CLUSTER_ENV] = saved_env
        ray_constants.ENABLE_RAY_CLUSTER = saved


def probe_head(address: str, source: str = "--address") -> None:
    """Check that a ``HOST:PORT`` head answers (a TCP connection within
    :data:`HEAD_PROBE_SECONDS`) before Ray is asked to join it: Ray itself retries an address
    where nothing listens for minutes, printing warnings, before it fails (``"auto"`` fails
    fast without a cluster). ``"auto"``, ``"local"`` and Ray Client addresses (``ray://...``)
    are left to Ray. ``source`` names where the address came from, for the message. Raises
    :class:`ConfigError` (one line) for a malformed address or a head that does not answer."""
    if address.strip() in ("auto", "local") or "://" in address:
        return
    host, sep, port = address.strip().rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"{source} must be 'auto' or the head node's HOST:PORT (e.g. 10.0.0.1:6379), "
                          f"got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=HEAD_PROBE_SECONDS):
            pass
    except OSError as e:
        if isinstance(e, TimeoutError):
            reason = f"no answer within {HEAD_PROBE_SECONDS:g} s"
        else:
            reason = e.strerror or type(e).__name__
        raise ConfigError(f"cannot connect to a Ray cluster at {address!r}: {reason}; start its head with "
                          "'ray start --head' and give the address it prints") from None


def disconnect() -> None:
    """Leave the Ray cluster (a local instance this process started ends with it)."""
    import ray

    ray.shutdown()


def cluster_cpus() -> int:
    """CPUs of the Ray cluster (every node's ``CPU`` resource), at least 1."""
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def task_slots(config: GeneratorConfig, n_frames: int, cpus: int | None = None) -> int:
    """Ray tasks run at once: the cluster's CPUs (one per task), at most ``config.workers``
    and ``n_frames``."""
    return max(1, min(cpus if cpus is not None else cluster_cpus(), config.workers, n_frames))


# --------------------------------------------------------------------------- in a Ray worker process

_maker: dict[str, Any] = {}  # this worker process's FrameMaker and the key of its configuration


def _node_lp_threads() -> int:
    """llvmpipe threads per task on this node: its cores over its Ray CPUs (at least 1)."""
    import ray

    node = ray.get_runtime_context().get_node_id()
    cpus = next((n.get("Resources", {}).get("CPU", 1) for n in ray.nodes() if n.get("NodeID") == node), 1)
    return max(1, available_cores() // max(1, int(cpus)))


def _maker_for(config: GeneratorConfig, specs: dict[str, Any]) -> Any:
    """This process's FrameMaker for ``config`` (made on its first task, kept for the next)."""
    key = json.dumps([config.identity(specs), str(config.out), config.gl], sort_keys=True)
    if _maker.get("key") != key:
        if "maker" in _maker:
            _maker.pop("maker").close()
        if "LP_NUM_THREADS" not in os.environ:
            os.environ["LP_NUM_THREADS"] = str(_node_lp_threads())
        import cv2

        cv2.setNumThreads(1)
        _maker["maker"] = FrameMaker(config, specs)
        _maker["key"] = key
    return _maker["maker"]


def _chunk_task(config: GeneratorConfig, specs: dict[str, Any], chunk: list[Slot]) -> list[Any]:
    """A Ray task: make and write (durably) the frames of ``chunk``; their FrameOutcomes, in order.
    (:func:`produce_frames` looks this name up when it starts: the module-level seam where a
    test puts a task of its own.)"""
    return list(_maker_for(config, specs).produce_many(chunk))


# --------------------------------------------------------------------------- the parent


def produce_frames(config: GeneratorConfig, specs: dict[str, Any], slots: Sequence[Slot], *,
                   max_retries: int | None = None) -> Iterator[Any]:
    """:func:`synthgaze.run.backends.produce_frames` on the Ray cluster this process is connected to
    (:func:`connect`): yields each FrameOutcome (any order) once its chunk's task has returned.

    Chunks (:func:`~synthgaze.run.scheduling.layout_chunks` for :func:`task_slots` tasks) are submitted
    :data:`TASKS_PER_WORKER` per slot ahead. Ctrl-C and SIGTERM are handled between polls
    (:class:`~synthgaze.run.scheduling.DeferredSignals`): the tasks not finished are cancelled (a task
    stops in the frame it is making, its writer threads finishing the frames made before), and
    the finished frames stay on disk. A task that raises re-raises its exception here; one whose
    worker died more than ``max_retries`` (default :data:`MAX_RETRIES`) times raises
    GenerationError.
    """
    import ray

    if not slots:
        return
    max_retries = MAX_RETRIES if max_retries is None else max_retries
    config = dataclasses.replace(config, out=Path(os.path.abspath(config.out)))  # the same on every node
    slots_at_once = task_slots(config, len(slots))
    queue = layout_chunks(slots, slots_at_once)
    task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_chunk_task)
    config_ref, specs_ref = ray.put(config), ray.put(specs)
    pending: dict[Any, list[Slot]] = {}
    finished = False
    with DeferredSignals() as signals:
        try:
            chunk = next(queue, None)
            while chunk is not None or pending:
                while chunk is not None and len(pending) < TASKS_PER_WORKER * slots_at_once:
                    pending[task.remote(config_ref, specs_ref, chunk)] = chunk
                    chunk = next(queue, None)
                done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_SECONDS)
                signals.check()
                for ref in done:
                    del pending[ref]
                    yield from _result(ray, ref, GenerationError)
            finished = True
        finally:
            if pending:
                _cancel(ray, list(pending))
    if finished:
        stale = remove_stale_temporaries(config.out)  # left by worker processes that died
        if stale:
            log.info("removed %d temporary files left by Ray tasks that were retried", stale)


def _result(ray: Any, ref: Any, generation_error: type[Exception]) -> list[Any]:
    """The outcomes of a finished task; its own exception (a frame that could not be made, a
    failed write) re-raised as itself, a lost worker as GenerationError."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, Exception):
            raise cause from None
        raise generation_error(f"a Ray task failed: {str(e).strip().splitlines()[-1]}") from None
    except ray.exceptions.RayError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise generation_error(f"a Ray task failed after its retries ({type(e).__name__}: {first}); the "
                               "finished frames are kept: run the same command again to resume") from None


def _cancel(ray: Any, refs: list[Any], grace_s: float = 60.0) -> None:
    """Cancel ``refs`` and wait (at most ``grace_s``) for them to end, so that their writer
    threads finish the frames they were handed."""
    for ref in refs:
        ray.cancel(ref, force=False)
    ray.wait(refs, num_returns=len(refs), timeout=grace_s)
