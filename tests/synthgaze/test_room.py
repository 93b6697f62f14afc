"""The room shell: walls face into the room, the floor and ceiling close it, patterns and colours."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from synthgaze.scenes.room import FLOOR_PATTERNS, WALL_PATTERNS, build_room
from synthgaze.scenes.spec import load_scene_spec

W, D, H = 4.0, 5.0, 2.7


def _normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@pytest.mark.parametrize("wall,floor", list(zip(WALL_PATTERNS, FLOOR_PATTERNS)))
def test_shell_faces_into_the_room_and_covers_it(wall: str, floor: str) -> None:
    room = dataclasses.replace(load_scene_spec("office").room, wall_patterns=((wall, 1.0),),
                               floor_patterns=((floor, 1.0),))
    items, factors = build_room(np.random.default_rng(0), room, W, D, H)
    names = ["wall_back", "wall_left", "wall_right", "wall_front", "floor", "ceiling"]
    assert [it.name for it in items] == names
    assert factors["wall_pattern"] == wall and factors["floor_pattern"] == floor
    centre = np.array([W / 2, D / 2, H / 2])
    areas = {"wall_back": W * H, "wall_left": D * H, "wall_right": D * H, "wall_front": W * H, "floor": W * D,
             "ceiling": W * D}
    for it in items:
        assert it.category == "structure" and it.colors.shape == (len(it.faces), 4)
        n = _normals(it.vertices, it.faces)
        to_centre = centre - it.vertices[it.faces].mean(axis=1)
        assert np.all(np.einsum("ij,ij->i", n, to_centre) > 0), it.name  # every face looks into the room
        tri = it.vertices[it.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
        assert area == pytest.approx(areas[it.name]), it.name
        pv, pf = it.proxy
        assert np.all(np.einsum("ij,ij->i", _normals(pv, pf), centre - pv[pf].mean(axis=1)) > 0)
    assert items[0].target == room.wall_targets and not items[3].target  # the camera's own wall never is
    if wall != "plain":
        assert len(np.unique(items[0].colors, axis=0)) > 1


def test_no_ceiling_when_the_spec_has_none() -> None:
    room = dataclasses.replace(load_scene_spec("office").room, ceiling=False)
    items, _ = build_room(np.random.default_rng(1), room, W, D, H)
    assert "ceiling" not in [it.name for it in items]
