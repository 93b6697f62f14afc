"""The room shell: floor, ceiling and four walls, coloured and patterned from the scene spec.

World frame: metres, z up, floor at z = 0; the room spans ``[0, W] x [0, D] x [0, Hc]``;
the camera stands near the front wall (y = 0). Walls face into the room. Each surface is a
grid of flat cells (:func:`synthgaze.scenes.meshes.grid_panel`) coloured by its pattern, with its
plain rectangle as the visibility proxy. The patterns a spec may ask for are
:data:`WALL_PATTERNS` and :data:`FLOOR_PATTERNS` (the spec validation reads them here).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from synthgaze.scenes.colors import Color, draw_color, shade
from synthgaze.scenes.meshes import MeshParts, grid_panel, rgba8
from synthgaze.scenes.placement import LayoutItem, draw_weighted

if TYPE_CHECKING:
    from synthgaze.scenes.spec import RoomSpec

WALL_PATTERNS = ("plain", "stripes", "panels", "tiles")
FLOOR_PATTERNS = ("plain", "checks", "planks", "carpet")
_QUAD = np.array([[0, 1, 2], [0, 2, 3]])


@dataclass(frozen=True)
class _Look:
    """A room's drawn colours (sRGB), patterns and pattern sizes (metres)."""

    wall: Color
    wall2: Color
    floor: Color
    floor2: Color
    ceiling: Color
    wall_pattern: str
    floor_pattern: str
    stripe: float
    wainscot: float
    tile: float
    floor_tile: float
    plank: float


def _draw_look(rng: np.random.Generator, room: RoomSpec) -> _Look:
    """The room's colours, patterns and pattern sizes, in a fixed order of draws."""
    wall_c = draw_color(rng, room.wall_colors, room.color_jitter)
    wall2 = (
        shade(wall_c, rng.uniform(0.75, 0.9))
        if rng.random() < 0.6
        else draw_color(rng, room.wall_colors, room.color_jitter)
    )
    floor_c = draw_color(rng, room.floor_colors, room.color_jitter)
    floor2 = shade(floor_c, rng.uniform(0.6, 0.85))
    ceil_c = draw_color(rng, room.ceiling_colors, room.color_jitter)
    wp = draw_weighted(rng, room.wall_patterns) or "plain"
    fp = draw_weighted(rng, room.floor_patterns) or "plain"
    stripe = float(rng.uniform(0.08, 0.3))
    wainscot = float(rng.uniform(0.8, 1.1))
    tile = float(rng.uniform(0.2, 0.4))
    ftile = float(rng.uniform(0.3, 0.6))
    plank = float(rng.uniform(0.1, 0.25))
    return _Look(wall_c, wall2, floor_c, floor2, ceil_c, wp, fp, stripe, wainscot, tile, ftile, plank)


def _wall_cells(
    look: _Look, length: float, height: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A wall's cell boundaries along it and up it (fractions) and its cells' colours (nv, nu, 4)
    uint8, for a wall ``length`` x ``height`` metres."""
    wp, wall_c, wall2 = look.wall_pattern, look.wall, look.wall2
    if wp == "stripes":
        nu = max(1, round(length / look.stripe))
        ub, vb = np.linspace(0, 1, nu + 1), np.array([0.0, 1.0])
        cols = np.array([rgba8(wall_c if i % 2 == 0 else wall2) for i in range(nu)])[None]
    elif wp == "panels":
        ub, vb = np.array([0.0, 1.0]), np.array([0.0, look.wainscot / height, 1.0])
        cols = np.array([[rgba8(wall2)], [rgba8(wall_c)]])
    elif wp == "tiles":
        nu, nv = max(1, round(length / look.tile)), max(1, round(height / look.tile))
        ub, vb = np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1)
        k = 1.0 + 0.04 * rng.standard_normal((nv, nu, 1))
        cols = np.concatenate([np.clip(np.array(wall_c) * k * 255, 0, 255), np.full((nv, nu, 1), 255)], -1)
        cols = cols.astype(np.uint8)
    else:
        ub, vb = np.array([0.0, 1.0]), np.array([0.0, 1.0])
        cols = np.array([[rgba8(wall_c)]])
    return ub, vb, cols


def _floor_cells(look: _Look, W: float, D: float, rng: np.random.Generator) -> tuple[int, int, np.ndarray]:
    """The floor's cell counts across (x) and along (y) and its cells' colours (nv, nu, 4)."""
    fp, floor_c, floor2 = look.floor_pattern, look.floor, look.floor2
    if fp == "checks":
        nu, nv = max(1, round(W / look.floor_tile)), max(1, round(D / look.floor_tile))
        cols = np.array(
            [[rgba8(floor_c if (i + j) % 2 == 0 else floor2) for i in range(nu)] for j in range(nv)]
        )
    elif fp == "planks":
        nu, nv = max(1, round(W / look.plank)), max(1, round(D / rng.uniform(1.0, 2.0)))
        k = 1.0 + 0.08 * rng.standard_normal((nv, nu, 1))
        cols = np.concatenate([np.clip(np.array(floor_c) * k * 255, 0, 255), np.full((nv, nu, 1), 255)], -1)
    elif fp == "carpet":
        nu, nv = max(1, round(W / 0.5)), max(1, round(D / 0.5))
        k = 1.0 + 0.03 * rng.standard_normal((nv, nu, 1))
        cols = np.concatenate([np.clip(np.array(floor_c) * k * 255, 0, 255), np.full((nv, nu, 1), 255)], -1)
    else:
        nu = nv = 1
        cols = np.array([[rgba8(floor_c)]])
    return nu, nv, cols


def build_room(
    rng: np.random.Generator, room: RoomSpec, W: float, D: float, Hc: float
) -> tuple[list[LayoutItem], dict[str, Any]]:
    """The walls (back, left, right, front), the floor and, if the spec has one, the ceiling of a
    ``W`` x ``D`` x ``Hc`` metre room, as world-frame items (category "structure"), and their
    factor levels (patterns, colours)."""
    look = _draw_look(rng, room)
    items = []
    walls = {
        "wall_back": (np.array([0.0, D, 0.0]), np.array([W, 0.0, 0.0]), W, room.wall_targets),
        "wall_left": (np.array([0.0, 0.0, 0.0]), np.array([0.0, D, 0.0]), D, room.wall_targets),
        "wall_right": (np.array([W, D, 0.0]), np.array([0.0, -D, 0.0]), D, room.wall_targets),
        "wall_front": (np.array([W, 0.0, 0.0]), np.array([-W, 0.0, 0.0]), W, False),
    }
    up = np.array([0.0, 0.0, Hc])
    for name, (origin, u, length, target) in walls.items():
        mp = MeshParts()
        ub, vb, cols = _wall_cells(look, length, Hc, rng)
        grid_panel(mp, origin, u, up, ub, vb, cols)
        v, f, c = mp.arrays()
        n = np.cross(u, up)
        n2 = n[:2] / np.linalg.norm(n[:2])
        proxy_v = np.array([origin, origin + u, origin + u + up, origin + up])
        items.append(LayoutItem(name, "structure", v, f, c, target, 0.9, 0.0, n2, None, (proxy_v, _QUAD)))
    mp = MeshParts()
    nu, nv, cols = _floor_cells(look, W, D, rng)
    grid_panel(
        mp,
        np.zeros(3),
        np.array([W, 0.0, 0.0]),
        np.array([0.0, D, 0.0]),
        np.linspace(0, 1, nu + 1),
        np.linspace(0, 1, nv + 1),
        cols.astype(np.uint8),
    )
    v, f, c = mp.arrays()
    fv = np.array([[0, 0, 0], [W, 0, 0], [W, D, 0], [0, D, 0]], dtype=np.float64)
    items.append(LayoutItem("floor", "structure", v, f, c, False, 0.85, 0.0, None, None, (fv, _QUAD)))
    if room.ceiling:
        mp = MeshParts()
        grid_panel(
            mp,
            np.array([0.0, 0.0, Hc]),
            np.array([0.0, D, 0.0]),
            np.array([W, 0.0, 0.0]),
            np.array([0.0, 1.0]),
            np.array([0.0, 1.0]),
            np.array([[rgba8(look.ceiling)]]),
        )
        v, f, c = mp.arrays()
        cv = fv + [0, 0, Hc]
        ceiling_faces = np.array([[0, 2, 1], [0, 3, 2]])
        items.append(
            LayoutItem("ceiling", "structure", v, f, c, False, 0.9, 0.0, None, None, (cv, ceiling_faces))
        )
    factors = {
        "wall_pattern": look.wall_pattern,
        "floor_pattern": look.floor_pattern,
        "wall_color": [round(x, 4) for x in look.wall],
        "floor_color": [round(x, 4) for x in look.floor],
        "ceiling_color": [round(x, 4) for x in look.ceiling],
    }
    return items, factors
