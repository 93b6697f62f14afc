"""Seeding: one generator per (seed, stream, index), reproducible and independent; the split
schedule's shares, prefix stability and scene numbering; identity pools."""

from __future__ import annotations

import numpy as np
import pytest

from synthgaze import seeding as Z
from synthgaze.seeding import (
    SPLITS,
    frame_rng,
    identity_pool,
    identity_rng,
    scene_rng,
    sensor_rng,
    split_schedule,
)


def test_same_seed_and_index_give_the_same_stream() -> None:
    for make in (frame_rng, sensor_rng):
        a, b = make(7, 123), make(7, 123)
        np.testing.assert_array_equal(a.random(50), b.random(50))
        c, d = make(7, 123, 2), make(7, 123, 2)
        np.testing.assert_array_equal(c.integers(0, 1 << 30, 20), d.integers(0, 1 << 30, 20))
    np.testing.assert_array_equal(scene_rng(3, 9).normal(size=10), scene_rng(3, 9).normal(size=10))
    np.testing.assert_array_equal(identity_rng(3, 9).normal(size=10), identity_rng(3, 9).normal(size=10))


def test_streams_differ_by_seed_index_attempt_and_kind() -> None:
    first = {
        "frame": frame_rng(7, 5).random(8),
        "other seed": frame_rng(8, 5).random(8),
        "other index": frame_rng(7, 6).random(8),
        "other attempt": frame_rng(7, 5, 1).random(8),
        "sensor": sensor_rng(7, 5).random(8),
        "scene": scene_rng(7, 5).random(8),
        "identity": identity_rng(7, 5).random(8),
    }
    values = list(first.values())
    for i in range(len(values)):
        for j in range(i):
            assert not np.allclose(values[i], values[j])


def test_neighbouring_indices_are_independent() -> None:
    # The first draws of frames i and i + 1 (and of a frame's sampler and sensor streams) are
    # uncorrelated over many indices, as independent uniforms would be.
    n = 3000
    x = np.array([frame_rng(0, i).random() for i in range(n + 1)])
    s = np.array([sensor_rng(0, i).random() for i in range(n)])
    for a, b in ((x[:-1], x[1:]), (x[:-1], s)):
        assert abs(np.corrcoef(a, b)[0, 1]) < 4 / np.sqrt(n)
    assert abs(x.mean() - 0.5) < 4 * np.sqrt(1 / 12 / n)


def test_seeds_must_be_non_negative() -> None:
    with pytest.raises(ValueError, match="seed must be >= 0"):
        frame_rng(-1, 0)
    assert Z.seed_sequence(5, 1, 2).spawn_key == (1, 2)


def test_split_schedule_shares_prefixes_and_scenes() -> None:
    n, fps = 2000, 7
    slots = split_schedule(n, frames_per_scene=fps)
    assert [s.index for s in slots] == list(range(n))
    assert split_schedule(137, frames_per_scene=fps) == slots[:137]  # prefix-stable
    counts = np.zeros(3)
    share = np.array(Z.DEFAULT_SHARES) / sum(Z.DEFAULT_SHARES)
    ranks = {s: 0 for s in SPLITS}
    for i, s in enumerate(slots):
        code = SPLITS.index(s.split)
        counts[code] += 1
        assert np.all(np.abs(counts - (i + 1) * share) <= 1.0)  # every prefix is within one frame
        assert s.split_rank == ranks[s.split]
        ranks[s.split] += 1
        assert (s.scene_index, s.frame_id) == divmod(s.split_rank, fps)
        assert s.scene_id == 3 * s.scene_index + code  # unique across splits
    assert {s.split for s in split_schedule(40)} == set(SPLITS)  # --n 40 has all three
    assert split_schedule(0) == []
    assert {s.split for s in split_schedule(10, shares=(1.0, 0.0, 0.0))} == {"train"}


def test_split_schedule_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match="n must be"):
        split_schedule(-1)
    with pytest.raises(ValueError, match="frames_per_scene"):
        split_schedule(5, frames_per_scene=0)
    for shares in ((0.5, 0.5), (1.0, -0.1, 0.1), (0.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match="shares"):
            split_schedule(5, shares=shares)


def test_identity_pools_are_disjoint() -> None:
    pools = {s: identity_pool(s, 40) for s in SPLITS}
    assert pools["valid"][:3] == [1, 4, 7] and all(len(p) == 40 for p in pools.values())
    assert not (set(pools["train"]) & set(pools["valid"])) and not (set(pools["valid"]) & set(pools["test"]))
    assert not (set(pools["train"]) & set(pools["test"]))
