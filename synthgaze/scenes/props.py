"""Props: every kind of furniture and object, one record each in :data:`PROP_KINDS`.

A prop is built in its own frame (metres): floor, or for wall-hung objects the mounting
point, at the origin; its front towards +y; z up. A builder ``(rng, colour) -> Prop``
draws its sizes from the generator it is given and colours its faces (sRGB in [0, 1]);
the layout (:mod:`synthgaze.scenes.layout`) places it. Everything else synthgaze knows about a
kind (its default palette, where it may go, how it is turned and placed, whether people
hold it) is a field of its :class:`PropKind`; the scene specs' validation
(:mod:`synthgaze.scenes.spec`) accepts exactly the kinds and places of this table.

A new kind is a builder plus one entry in :data:`PROP_KINDS`; see docs/extending.md.
Nothing here draws or imports a renderer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from synthgaze.scenes.colors import FABRIC, METAL, OFFICE, WOOD, Color
from synthgaze.scenes.meshes import MeshParts
from synthgaze.scenes.prop_builders import (
    Prop,
    build_bench,
    build_book,
    build_books,
    build_bottle,
    build_box,
    build_cabinet,
    build_chair,
    build_clock,
    build_desk,
    build_desk_lamp,
    build_flask,
    build_floor_lamp,
    build_keyboard,
    build_laptop,
    build_monitor,
    build_mug,
    build_picture,
    build_plant,
    build_poster,
    build_robot_arm,
    build_shelf,
    build_sofa,
    build_table,
    build_tv,
    build_vase,
    build_whiteboard,
    build_window,
    held_book,
    held_box,
    held_mug,
    held_screen,
)

FLOOR, SURFACE, WALL = "floor", "surface", "wall"  # where a layout puts a prop (PropKind.mounting)
ZONES = ("any", "back", "front")  # where on a surface an object stands (PropKind.zone)


Builder = Callable[[np.random.Generator, Any], Prop]  # (rng, sRGB colour) -> Prop
HeldBuilder = Callable[[np.random.Generator], MeshParts]  # rng -> mesh centred at its origin, front +y


@dataclass(frozen=True)
class PropKind:
    """Everything synthgaze knows about one kind of prop.

    build: ``(rng, colour) -> Prop``; None for a kind that only appears in people's hands.
    mounting: where a layout may put it: ``("floor",)`` for furniture (standing on the
        floor, free in the room or against a wall); for objects, ``"surface"`` (on a
        furniture surface), ``"wall"`` (hung on a wall) or both; ``()`` for held-only kinds.
    palette: default sRGB colours, one drawn per prop (a spec's ``colors`` replace them);
        empty: a random bright colour.
    free_heading: furniture on the floor turns to any heading (else a multiple of 90 deg).
    surface: furniture whose surfaces objects stand on (its builder returns ``surfaces``);
        objects name such kinds in their ``where``.
    takes_chair: furniture a chair may stand at (the spec field ``chair``).
    oriented: an object faces the front of its surface (else it gets a random heading).
    zone: where on a surface an object stands: ``"back"`` (screens, lamps), ``"front"``
        (keyboards), ``"any"``.
    wall_height: (min, max) metres of the centre of a wall-hung object; needed with "wall".
    wall_build: the wall-hung form's builder, when it differs from ``build`` (a TV's mount).
    held: ``rng -> MeshParts`` of a hand-held form centred at its origin, front face +y
        (the ``holding`` activity); None: never held.
    """

    build: Builder | None
    mounting: tuple[str, ...]
    palette: tuple[Color, ...] = ()
    free_heading: bool = False
    surface: bool = False
    takes_chair: bool = False
    oriented: bool = False
    zone: str = "any"
    wall_height: tuple[float, float] | None = None
    wall_build: Builder | None = None
    held: HeldBuilder | None = None

    def __post_init__(self) -> None:
        m = self.mounting
        if m == (FLOOR,):
            if self.oriented or self.zone != "any" or self.wall_height or self.wall_build:
                raise ValueError(
                    "furniture (mounting 'floor') takes no object fields "
                    "(oriented, zone, wall_height, wall_build)"
                )
        elif set(m) <= {SURFACE, WALL} and len(set(m)) == len(m):
            if self.free_heading or self.surface or self.takes_chair:
                raise ValueError("objects take no furniture fields (free_heading, surface, takes_chair)")
        else:
            raise ValueError(
                f"mounting must be ('floor',), a non-empty subset of ('surface', 'wall') or (), got {m!r}"
            )
        if m and self.build is None:
            raise ValueError("a kind a layout places needs a builder")
        if not m and self.held is None:
            raise ValueError("a kind with no mounting must be held (give held=...)")
        if (WALL in m) != (self.wall_height is not None):
            raise ValueError("wall_height is needed with mounting 'wall', and only then")
        if self.wall_build is not None and WALL not in m:
            raise ValueError("wall_build needs mounting 'wall'")
        if self.zone not in ZONES:
            raise ValueError(f"zone must be one of {', '.join(ZONES)}, got {self.zone!r}")

    @property
    def is_furniture(self) -> bool:
        """Furniture stands on the floor; objects go on surfaces, walls or into hands."""
        return self.mounting == (FLOOR,)

    @property
    def on_surface(self) -> bool:
        """Whether an object may stand on a furniture surface."""
        return SURFACE in self.mounting

    @property
    def on_wall(self) -> bool:
        """Whether an object may hang on a wall."""
        return WALL in self.mounting


# =========================================================================== the table

# One record per kind. The order matters only among held kinds: the holding activity draws
# one by its position in held_kinds(), so adding, removing or reordering a held kind changes
# what people hold in frames made before; other kinds can go anywhere.
PROP_KINDS: dict[str, PropKind] = {
    # furniture
    "desk": PropKind(build_desk, (FLOOR,), WOOD + OFFICE, surface=True, takes_chair=True),
    "bench": PropKind(build_bench, (FLOOR,), OFFICE + METAL, surface=True, takes_chair=True),
    "table": PropKind(build_table, (FLOOR,), WOOD, surface=True),
    "coffee_table": PropKind(lambda r, c: build_table(r, c, low=True), (FLOOR,), WOOD, surface=True),
    "shelf": PropKind(build_shelf, (FLOOR,), WOOD + OFFICE, surface=True),
    "cabinet": PropKind(build_cabinet, (FLOOR,), WOOD + OFFICE, surface=True),
    "sofa": PropKind(build_sofa, (FLOOR,), FABRIC),
    "armchair": PropKind(lambda r, c: build_sofa(r, c, single=True), (FLOOR,), FABRIC, free_heading=True),
    "chair": PropKind(build_chair, (FLOOR,), FABRIC + METAL, free_heading=True),
    "plant": PropKind(
        build_plant, (FLOOR,), ((0.55, 0.35, 0.25), (0.85, 0.85, 0.82), (0.2, 0.2, 0.22)), free_heading=True
    ),
    "floor_lamp": PropKind(build_floor_lamp, (FLOOR,), METAL + OFFICE, free_heading=True),
    # objects on surfaces
    "monitor": PropKind(
        build_monitor,
        (SURFACE,),
        ((0.08, 0.08, 0.09), (0.2, 0.2, 0.22), (0.85, 0.85, 0.85)),
        oriented=True,
        zone="back",
    ),
    "laptop": PropKind(build_laptop, (SURFACE,), METAL, oriented=True, zone="front"),
    "keyboard": PropKind(
        build_keyboard, (SURFACE,), ((0.1, 0.1, 0.1), (0.9, 0.9, 0.9)), oriented=True, zone="front"
    ),
    "book": PropKind(build_book, (SURFACE,), held=held_book),
    "tablet": PropKind(None, (), held=lambda r: held_screen(r, (0.16, 0.2), (0.23, 0.27))),
    "phone": PropKind(None, (), held=lambda r: held_screen(r, (0.065, 0.08), (0.13, 0.16))),
    "mug": PropKind(build_mug, (SURFACE,), held=held_mug),
    "box": PropKind(build_box, (SURFACE,), held=held_box),
    "books": PropKind(build_books, (SURFACE,), oriented=True),
    "bottle": PropKind(build_bottle, (SURFACE,)),
    "vase": PropKind(build_vase, (SURFACE,)),
    "desk_lamp": PropKind(build_desk_lamp, (SURFACE,), oriented=True, zone="back"),
    "flask": PropKind(build_flask, (SURFACE,), ((0.75, 0.88, 0.92),)),
    "plant_small": PropKind(lambda r, c: build_plant(r, c, small=True), (SURFACE,)),
    "robot_arm": PropKind(
        build_robot_arm,
        (SURFACE,),
        ((0.95, 0.55, 0.1), (0.9, 0.9, 0.9), (0.2, 0.45, 0.75)),
        oriented=True,
        zone="back",
    ),
    # on a surface or on a wall
    "tv": PropKind(
        build_tv,
        (SURFACE, WALL),
        ((0.05, 0.05, 0.06),),
        oriented=True,
        zone="back",
        wall_height=(1.2, 1.6),
        wall_build=lambda r, c: build_tv(r, c, wall=True),
    ),
    # on walls
    "poster": PropKind(build_poster, (WALL,), wall_height=(1.3, 1.8)),
    "picture": PropKind(build_picture, (WALL,), wall_height=(1.3, 1.8)),
    "clock": PropKind(build_clock, (WALL,), ((0.9, 0.9, 0.9), (0.1, 0.1, 0.1)), wall_height=(1.7, 2.1)),
    "whiteboard": PropKind(build_whiteboard, (WALL,), ((0.97, 0.97, 0.97),), wall_height=(1.3, 1.55)),
    "window": PropKind(build_window, (WALL,), ((0.75, 0.85, 0.95),), wall_height=(1.35, 1.6)),
}


def furniture_kinds() -> tuple[str, ...]:
    """Names of the furniture kinds (mounting "floor"), sorted."""
    return tuple(sorted(k for k, p in PROP_KINDS.items() if p.is_furniture))


def object_kinds() -> tuple[str, ...]:
    """Names of the object kinds a layout places (on surfaces or walls), sorted."""
    return tuple(sorted(k for k, p in PROP_KINDS.items() if p.on_surface or p.on_wall))


def surface_kinds() -> tuple[str, ...]:
    """Names of the furniture kinds whose surfaces objects stand on, sorted."""
    return tuple(sorted(k for k, p in PROP_KINDS.items() if p.surface))


def chair_kinds() -> tuple[str, ...]:
    """Names of the furniture kinds a chair may stand at, in table order."""
    return tuple(k for k, p in PROP_KINDS.items() if p.takes_chair)


def held_kinds() -> tuple[str, ...]:
    """Names of the kinds people hold, in table order (the holding activity draws by position)."""
    return tuple(k for k, p in PROP_KINDS.items() if p.held is not None)
