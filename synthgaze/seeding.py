"""Seeds, splits and scene numbering: pure functions of (master seed, frame index).

Every random draw of a frame comes from generators derived here with
``numpy.random.SeedSequence(seed, spawn_key=...)``; nothing uses global state. A frame's
content therefore depends only on (seed, index, configuration): the number of workers,
the order frames are made in, and interruptions change nothing.

Splits are assigned by a prefix-stable largest-deficit schedule: frame ``i`` goes to the
split whose share is most under-represented among frames ``0..i``. Any prefix of the run
has split counts within one frame of the requested shares (so ``--n 40`` already has all
three splits), and asking for more frames later never moves an existing frame.

Each split's frames are grouped, in order, into scene layouts of ``frames_per_scene``
frames. Scene numbers interleave the splits (``scene_id = 3 * k + split_code``) so that
a scene number is unique across the whole dataset and never depends on ``--n``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfie.layout import SPLITS

DEFAULT_SHARES = (0.825, 0.0875, 0.0875)  # GFIE: 59,217 / 6,281 / 6,281

# spawn_key streams: one per kind of randomness, so adding draws to one never shifts another.
STREAM_FRAME = 0  # sampler draws for one frame (persons, targets, lighting jitter)
STREAM_SENSOR = 1  # depth/RGB noise and detector-like keypoints of one frame
STREAM_SCENE = 2  # a scene layout (room, furniture, camera placement)
STREAM_IDENTITY = 3  # a mannequin identity (body shape, colours)


@dataclass(frozen=True)
class Slot:
    """Where frame ``index`` goes. split: name; split_rank: how many frames of that split
    come before it; scene_id: GFIE scene number; frame_id: frame number inside the scene."""

    index: int
    split: str
    split_rank: int
    scene_index: int
    scene_id: int
    frame_id: int


def split_schedule(n: int, shares: tuple[float, float, float] = DEFAULT_SHARES,
                   frames_per_scene: int = 25) -> list[Slot]:
    """Slots of frames ``0..n-1``. Prefix-stable: ``split_schedule(m)[:n] == split_schedule(n)``."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if frames_per_scene < 1:
        raise ValueError(f"frames_per_scene must be >= 1, got {frames_per_scene}")
    p = np.asarray(shares, dtype=np.float64)
    if p.shape != (3,) or np.any(p < 0) or p.sum() <= 0:
        raise ValueError(f"split shares must be 3 non-negative numbers, got {shares}")
    p = p / p.sum()
    counts = np.zeros(3, dtype=np.int64)
    slots = []
    for i in range(n):
        deficit = (i + 1) * p - counts
        s = int(np.argmax(deficit))  # ties -> the first split (train)
        rank = int(counts[s])
        counts[s] += 1
        k, f = divmod(rank, frames_per_scene)
        slots.append(Slot(i, SPLITS[s], rank, k, 3 * k + s, f))
    return slots


def seed_sequence(seed: int, *key: int) -> np.random.SeedSequence:
    """The ``SeedSequence`` of stream ``key`` (stream number, then its indices) under ``seed`` (>= 0)."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))


def frame_rng(seed: int, index: int, attempt: int = 0) -> np.random.Generator:
    """Sampler generator of frame ``index``; ``attempt`` > 0 after a failed consistency check."""
    return np.random.default_rng(seed_sequence(seed, STREAM_FRAME, index, attempt))


def sensor_rng(seed: int, index: int, attempt: int = 0) -> np.random.Generator:
    """Sensor generator of frame ``index`` (depth and RGB noise, detector-like keypoints)."""
    return np.random.default_rng(seed_sequence(seed, STREAM_SENSOR, index, attempt))


def scene_rng(seed: int, scene_id: int) -> np.random.Generator:
    """Layout generator of GFIE scene ``scene_id`` (shared by all frames of that scene)."""
    return np.random.default_rng(seed_sequence(seed, STREAM_SCENE, scene_id))


def identity_rng(seed: int, person_id: int) -> np.random.Generator:
    """Generator of mannequin identity ``person_id`` (same body in every frame it appears)."""
    return np.random.default_rng(seed_sequence(seed, STREAM_IDENTITY, person_id))


def identity_pool(split: str, pool_size: int) -> list[int]:
    """Identity numbers available to ``split``: ``3 * j + split_code``, so splits never share one."""
    code = SPLITS.index(split)
    return [3 * j + code for j in range(pool_size)]
