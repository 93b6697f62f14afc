"""What every backend shares: how slots are handed out (by layout, in shrinking chunks) and
when Ctrl-C and SIGTERM are handled (between frames, :class:`DeferredSignals`)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator, Sequence
from typing import Any

from synthgaze.seeding import Slot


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
