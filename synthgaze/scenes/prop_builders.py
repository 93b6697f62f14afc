"""How each kind of prop is built: what a built prop is (:class:`Prop`: its mesh, footprint,
surfaces and seats) and one builder per kind, plus the hand-held forms.

A prop is built in its own frame (metres): floor, or for wall-hung objects the mounting
point, at the origin; its front towards +y; z up. A builder ``(rng, colour) -> Prop``
draws its sizes from the generator it is given and colours its faces (sRGB in [0, 1]);
the layout (:mod:`synthgaze.scenes.layout`) places it. Which builder makes which kind, and
everything else known about a kind, is the table of :mod:`synthgaze.scenes.props`.
Nothing here draws or imports a renderer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from synthgaze.scenes.colors import METAL, WOOD, bright_color, draw_color, shade
from synthgaze.scenes.meshes import (
    MeshParts,
    add_box,
    add_cylinder,
    ellipsoid,
    frame_between,
    grid_panel,
    revolve,
    rgba8,
    rot_x,
    rot_y,
    rot_z,
)


class PropSurface(NamedTuple):
    """A rectangle objects can stand on, in the prop's frame (metres): centre (cx, cy), half
    sizes (hx, hy), height z, and the free height above it (clearance)."""

    cx: float
    cy: float
    hx: float
    hy: float
    z: float
    clearance: float


class PropSeat(NamedTuple):
    """A place to sit, in the prop's frame: (hip_x, hip_y) the plan point under the sitter's
    hip joints, height the seat surface (metres), recline_deg the backrest's lean."""

    hip_x: float
    hip_y: float
    height: float
    recline_deg: float


@dataclass
class Prop:
    """One built prop in its own frame (see the module): its mesh, the (w, d, h) footprint box
    (metres) that bounds it, the surfaces objects may stand on, the seats, its material."""

    mesh: MeshParts
    size: tuple[float, float, float]
    surfaces: list[PropSurface] = field(default_factory=list)
    seats: list[PropSeat] = field(default_factory=list)
    roughness: float = 0.8
    metallic: float = 0.0


def _blocks_image(
    rng: np.random.Generator, nu: int, nv: int, palette: list[tuple[float, float, float]]
) -> np.ndarray:
    """(nv, nu, 4) uint8 cells of a poster-like picture: a few colour blocks."""
    cols = np.array([rgba8(c) for c in palette])
    img = np.empty((nv, nu, 4), dtype=np.uint8)
    img[:] = cols[0]
    for _ in range(int(rng.integers(2, 5))):
        i0, j0 = int(rng.integers(nv)), int(rng.integers(nu))
        img[i0 : i0 + int(rng.integers(1, nv + 1)), j0 : j0 + int(rng.integers(1, nu + 1))] = cols[
            int(rng.integers(len(cols)))
        ]
    return img


def _legs(mp: MeshParts, w: float, d: float, h: float, t: float, color: Any, inset: float = 0.03) -> None:
    for sx in (-1, 1):
        for sy in (-1, 1):
            add_box(mp, (t, t, h), (sx * (w / 2 - inset - t / 2), sy * (d / 2 - inset - t / 2), h / 2), color)


def build_desk(rng: np.random.Generator, color: Any) -> Prop:
    w, d, h = rng.uniform(1.0, 1.6), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.77)
    mp = MeshParts()
    add_box(mp, (w, d, 0.03), (0, 0, h - 0.015), color)
    leg = shade(color, 0.6) if rng.random() < 0.5 else (0.3, 0.3, 0.32)
    _legs(mp, w, d, h - 0.03, 0.05, leg)
    if rng.random() < 0.5:  # modesty panel at the back
        add_box(mp, (w - 0.1, 0.02, 0.35), (0, -d / 2 + 0.05, h - 0.25), shade(color, 0.85))
    return Prop(mp, (w, d, h), [PropSurface(0.0, 0.0, w / 2 - 0.03, d / 2 - 0.03, h, 1.2)])


def build_bench(rng: np.random.Generator, color: Any) -> Prop:
    w, d, h = rng.uniform(1.2, 2.0), rng.uniform(0.65, 0.8), rng.uniform(0.86, 0.92)
    mp = MeshParts()
    top = (0.12, 0.12, 0.13) if rng.random() < 0.4 else color
    add_box(mp, (w, d, 0.04), (0, 0, h - 0.02), top)
    _legs(mp, w, d, h - 0.04, 0.05, (0.55, 0.57, 0.6))
    cw = rng.uniform(0.4, 0.6) * w
    cx = (w - cw) / 2 * rng.choice([-1.0, 1.0])
    add_box(mp, (cw - 0.04, d - 0.1, h - 0.15), (cx - 0.0, 0.0, (h - 0.15) / 2 + 0.05), shade(color, 0.9))
    return Prop(mp, (w, d, h), [PropSurface(0.0, 0.0, w / 2 - 0.03, d / 2 - 0.03, h, 1.2)])


def build_table(rng: np.random.Generator, color: Any, low: bool = False) -> Prop:
    if low:
        w, d, h = rng.uniform(0.8, 1.2), rng.uniform(0.5, 0.7), rng.uniform(0.38, 0.46)
    else:
        w, d, h = rng.uniform(0.8, 1.5), rng.uniform(0.7, 1.0), rng.uniform(0.72, 0.76)
    mp = MeshParts()
    add_box(mp, (w, d, 0.04), (0, 0, h - 0.02), color)
    _legs(mp, w, d, h - 0.04, 0.05 if not low else 0.04, shade(color, 0.75))
    if low and rng.random() < 0.5:
        add_box(mp, (w - 0.1, d - 0.1, 0.02), (0, 0, 0.12), shade(color, 0.9))
    return Prop(mp, (w, d, h), [PropSurface(0.0, 0.0, w / 2 - 0.03, d / 2 - 0.03, h, 1.2)])


def build_shelf(rng: np.random.Generator, color: Any) -> Prop:
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.3, 0.4), rng.uniform(1.2, 2.0)
    n = int(rng.integers(3, 6))
    t = 0.02
    mp = MeshParts()
    for sx in (-1, 1):
        add_box(mp, (t, d, h), (sx * (w / 2 - t / 2), 0, h / 2), color)
    add_box(mp, (w, 0.01, h), (0, -d / 2 + 0.005, h / 2), shade(color, 0.8))
    levels = np.linspace(0.05, h - t, n + 1)
    surfaces: list[PropSurface] = []
    for i, z in enumerate(levels):
        add_box(mp, (w - 2 * t, d - 0.01, t), (0, 0.005, z), color)
        clearance = (levels[i + 1] - z - t - 0.02) if i + 1 < len(levels) else 0.6
        surfaces.append(PropSurface(0.0, 0.005, w / 2 - t - 0.01, d / 2 - 0.02, z + t / 2, float(clearance)))
    return Prop(mp, (w, d, h), surfaces)


def build_cabinet(rng: np.random.Generator, color: Any) -> Prop:
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.55), rng.uniform(0.7, 1.05)
    mp = MeshParts()
    add_box(mp, (w, d, h - 0.05), (0, 0, (h - 0.05) / 2 + 0.05), color)
    add_box(mp, (w - 0.04, d - 0.04, 0.05), (0, 0, 0.025), shade(color, 0.5))
    doors = int(rng.integers(1, 4))
    for i in range(1, doors):
        add_box(
            mp,
            (0.006, 0.004, h - 0.12),
            (-w / 2 + i * w / doors, d / 2 + 0.002, h / 2 + 0.02),
            shade(color, 0.6),
        )
    for i in range(doors):
        add_box(
            mp,
            (0.015, 0.02, 0.12),
            (-w / 2 + (i + 0.5) * w / doors + 0.08 * (w / doors), d / 2 + 0.01, h * 0.6),
            (0.6, 0.6, 0.62),
        )
    return Prop(mp, (w, d, h), [PropSurface(0.0, 0.0, w / 2 - 0.02, d / 2 - 0.02, h, 1.5)])


def build_sofa(rng: np.random.Generator, color: Any, single: bool = False) -> Prop:
    w = rng.uniform(0.8, 0.95) if single else rng.uniform(1.6, 2.3)
    d, seat = rng.uniform(0.8, 0.95), rng.uniform(0.41, 0.46)
    arm = rng.uniform(0.12, 0.2)
    mp = MeshParts()
    add_box(mp, (w, d, seat - 0.22), (0, 0, 0.08 + (seat - 0.22) / 2), shade(color, 0.9))
    add_box(mp, (w - 2 * arm, d - 0.22, 0.14), (0, 0.1, seat - 0.07), color)
    back_h = rng.uniform(0.8, 0.95)
    add_box(mp, (w, 0.2, back_h - 0.08), (0, -d / 2 + 0.1, 0.08 + (back_h - 0.08) / 2), shade(color, 0.95))
    for sx in (-1, 1):
        add_box(mp, (arm, d, 0.62 - 0.08), (sx * (w / 2 - arm / 2), 0, 0.08 + 0.27), shade(color, 0.95))
    _legs(mp, w, d, 0.08, 0.04, (0.2, 0.15, 0.1), 0.02)
    n = 1 if single else (2 if w < 1.9 else 3)
    inner = w - 2 * arm
    seats = [
        PropSeat(
            float(-inner / 2 + (i + 0.5) * inner / n),
            float(-d / 2 + 0.2 + 0.13),
            float(seat),
            float(rng.uniform(4.0, 12.0)),
        )
        for i in range(n)
    ]
    return Prop(mp, (w, d, back_h), [], seats)


def build_chair(rng: np.random.Generator, color: Any, seat: float | None = None) -> Prop:
    """A chair with a backrest; ``seat``: seat height in metres (None: drawn, 0.44-0.48 m)."""
    s = 0.45
    h = seat if seat is not None else rng.uniform(0.44, 0.48)
    mp = MeshParts()
    add_box(mp, (s, s, 0.05), (0, 0, h - 0.025), color)
    leg = (0.25, 0.25, 0.27) if rng.random() < 0.6 else shade(color, 0.7)
    _legs(mp, s, s, h - 0.05, 0.03, leg, 0.02)
    back = rng.uniform(0.35, 0.5)
    add_box(mp, (s, 0.04, back), (0, -s / 2 + 0.02, h + back / 2 + 0.03), color)
    return Prop(mp, (s, s, h + back), [], [PropSeat(0.0, -0.05, float(h), float(rng.uniform(-2.0, 5.0)))])


def build_plant(rng: np.random.Generator, color: Any, small: bool = False) -> Prop:
    k = 0.35 if small else 1.0
    r, hp = rng.uniform(0.14, 0.22) * k, rng.uniform(0.3, 0.45) * k
    mp = MeshParts()
    add_cylinder(mp, r, hp, color, (0, 0, 0), 12, r_top=r * 1.15)
    green = shade((0.2, 0.45, 0.18), rng.uniform(0.7, 1.3))
    top = hp
    for _ in range(int(rng.integers(2, 5))):
        rr = rng.uniform(0.15, 0.28) * k
        zc = hp + rng.uniform(0.1, 0.9) * k
        v, f = ellipsoid((rr, rr, rr * rng.uniform(0.8, 1.4)), 5, 8)
        mp.add(v + [rng.uniform(-0.08, 0.08) * k, rng.uniform(-0.08, 0.08) * k, zc], f, green)
        top = max(top, zc + rr * 1.4)
    w = 2 * max(r * 1.15, 0.3 * k)
    return Prop(mp, (w, w, float(top)))


def build_floor_lamp(rng: np.random.Generator, color: Any) -> Prop:
    h = rng.uniform(1.4, 1.75)
    mp = MeshParts()
    add_cylinder(mp, 0.15, 0.03, color, (0, 0, 0), 14)
    add_cylinder(mp, 0.015, h - 0.25, color, (0, 0, 0.03), 8)
    lampshade = shade((0.95, 0.9, 0.78), rng.uniform(0.85, 1.05))
    add_cylinder(
        mp, rng.uniform(0.18, 0.24), 0.28, lampshade, (0, 0, h - 0.28), 16, r_top=rng.uniform(0.11, 0.15)
    )
    return Prop(mp, (0.4, 0.4, h))


def build_monitor(rng: np.random.Generator, color: Any) -> Prop:
    w, h, lift = rng.uniform(0.45, 0.65), rng.uniform(0.28, 0.4), rng.uniform(0.1, 0.18)
    mp = MeshParts()
    add_box(mp, (0.22, 0.18, 0.015), (0, 0, 0.0075), color)
    add_box(mp, (0.05, 0.03, lift + 0.05), (0, -0.03, lift / 2 + 0.015), color)
    add_box(mp, (w, 0.03, h), (0, 0.0, lift + h / 2), color)
    screen = bright_color(rng) if rng.random() < 0.7 else (0.03, 0.03, 0.04)
    add_box(mp, (w - 0.025, 0.004, h - 0.025), (0, 0.016, lift + h / 2), screen)
    return Prop(mp, (w, 0.2, lift + h), roughness=0.35)


def build_laptop(rng: np.random.Generator, color: Any) -> Prop:
    w, d = rng.uniform(0.3, 0.38), rng.uniform(0.21, 0.26)
    mp = MeshParts()
    add_box(mp, (w, d, 0.02), (0, 0, 0.01), color)
    add_box(mp, (w - 0.03, d * 0.45, 0.002), (0, d * 0.12, 0.021), (0.1, 0.1, 0.1))
    ang = np.deg2rad(rng.uniform(95.0, 120.0))
    R = rot_x(-(ang - np.pi / 2))  # the lid leans back from vertical
    hinge = np.array([0.0, -d / 2, 0.02])
    add_box(mp, (w, 0.008, d), tuple(hinge + R @ [0, -0.004, d / 2]), color, R)
    add_box(mp, (w - 0.03, 0.002, d - 0.03), tuple(hinge + R @ [0, 0.001, d / 2]), bright_color(rng), R)
    return Prop(mp, (w, d, d + 0.02), roughness=0.4, metallic=0.3)


def build_keyboard(rng: np.random.Generator, color: Any) -> Prop:
    w, d = rng.uniform(0.36, 0.46), rng.uniform(0.12, 0.16)
    mp = MeshParts()
    add_box(mp, (w, d, 0.022), (0, 0, 0.011), color)
    keys = shade(color, 0.6) if np.mean(color) > 0.5 else shade(color, 2.5)
    add_box(mp, (w - 0.03, d - 0.03, 0.004), (0, 0, 0.024), keys)
    return Prop(mp, (w, d, 0.026))


def build_mug(rng: np.random.Generator, color: Any) -> Prop:
    r, h = rng.uniform(0.035, 0.045), rng.uniform(0.08, 0.11)
    mp = MeshParts()
    add_cylinder(mp, r, h, color, (0, 0, 0), 12)
    add_box(mp, (0.012, 0.03, h * 0.6), (r + 0.012, 0, h * 0.5), color)
    return Prop(mp, (2 * r + 0.04, 2 * r, h), roughness=0.4)


def build_bottle(rng: np.random.Generator, color: Any) -> Prop:
    r, h = rng.uniform(0.03, 0.045), rng.uniform(0.16, 0.26)
    mp = MeshParts()
    v, f = revolve(np.array([0, 0, 0.7 * h, 0.82 * h, h, h]), np.array([0, r, r, 0.4 * r, 0.35 * r, 0]), 12)
    mp.add(v, f, color)
    add_cylinder(mp, 0.4 * r, 0.025, bright_color(rng), (0, 0, h - 0.005), 8)
    return Prop(mp, (2 * r, 2 * r, h + 0.02), roughness=0.3)


def build_book(rng: np.random.Generator, color: Any) -> Prop:
    w, d, t = rng.uniform(0.15, 0.25), rng.uniform(0.2, 0.3), rng.uniform(0.02, 0.05)
    mp = MeshParts()
    add_box(mp, (w, d, t), (0, 0, t / 2), color)
    add_box(mp, (w - 0.01, d - 0.015, t - 0.006), (0.006, 0, t / 2), (0.95, 0.93, 0.88))
    return Prop(mp, (w + 0.01, d, t))


def build_books(rng: np.random.Generator, color: Any) -> Prop:
    n = int(rng.integers(3, 9))
    widths = rng.uniform(0.02, 0.05, n)
    heights = rng.uniform(0.17, 0.3, n)
    depth = rng.uniform(0.15, 0.22)
    mp = MeshParts()
    x = -widths.sum() / 2
    for wi, hi in zip(widths, heights):
        c = bright_color(rng) if rng.random() < 0.6 else shade(color, rng.uniform(0.6, 1.2))
        add_box(mp, (wi - 0.002, depth, hi), (x + wi / 2, 0, hi / 2), c)
        x += wi
    return Prop(mp, (float(widths.sum()), depth, float(heights.max())))


def build_box(rng: np.random.Generator, color: Any) -> Prop:
    e = rng.uniform(0.12, 0.4, 3)
    e[2] = min(e[2], 0.35)
    mp = MeshParts()
    add_box(mp, tuple(e), (0, 0, e[2] / 2), color)
    if rng.random() < 0.5:  # a label
        add_box(mp, (e[0] * 0.5, 0.003, e[2] * 0.3), (0, e[1] / 2 + 0.0015, e[2] * 0.55), (0.95, 0.95, 0.92))
    return Prop(mp, (float(e[0]), float(e[1]), float(e[2])))


def build_vase(rng: np.random.Generator, color: Any) -> Prop:
    r, h = rng.uniform(0.05, 0.09), rng.uniform(0.18, 0.35)
    mp = MeshParts()
    z = np.array([0, 0, 0.3, 0.75, 0.95, 1.0, 1.0]) * h
    rr = np.array([0, 0.7, 1.0, 0.55, 0.5, 0.6, 0]) * r
    v, f = revolve(z, rr, 14)
    mp.add(v, f, color)
    top = h
    if rng.random() < 0.6:
        for _ in range(int(rng.integers(2, 5))):
            v, f = ellipsoid((0.03, 0.03, 0.03), 4, 6)
            zc = h + rng.uniform(0.05, 0.18)
            mp.add(v + [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), zc], f, bright_color(rng))
            top = max(top, zc + 0.03)
    return Prop(mp, (2 * r + 0.06, 2 * r + 0.06, float(top)), roughness=0.3)


def build_desk_lamp(rng: np.random.Generator, color: Any) -> Prop:
    mp = MeshParts()
    add_cylinder(mp, 0.07, 0.02, color, (0, 0, 0), 12)
    a = np.deg2rad(rng.uniform(10.0, 30.0))
    R, _ = frame_between(np.zeros(3), np.array([0.0, np.sin(a), np.cos(a)]))
    add_cylinder(mp, 0.01, 0.35, color, (0, 0, 0.02), 6, R)
    top = np.array([0.0, 0.35 * np.sin(a), 0.02 + 0.35 * np.cos(a)])
    add_cylinder(
        mp,
        0.07,
        0.1,
        shade(color, 1.1),
        tuple(top + [0, 0.02, -0.06]),
        12,
        rot_x(np.deg2rad(-120)),
        r_top=0.03,
    )
    return Prop(mp, (0.16, 0.3, float(top[2] + 0.05)))


def build_flask(rng: np.random.Generator, color: Any) -> Prop:
    r, h = rng.uniform(0.045, 0.07), rng.uniform(0.14, 0.24)
    mp = MeshParts()
    z = np.array([0, 0, 0.05, 0.55, 0.7, 1.0, 1.0]) * h
    rr = np.array([0, r, r, 0.3 * r, 0.25 * r, 0.25 * r, 0])
    v, f = revolve(z, rr, 14)
    mp.add(v, f, color)
    if rng.random() < 0.7:  # liquid
        v, f = revolve(np.array([0.003, 0.003, 0.3 * h, 0.3 * h]), np.array([0, 0.95 * r, 0.75 * r, 0]), 14)
        mp.add(v, f, bright_color(rng))
    return Prop(mp, (2 * r, 2 * r, h), roughness=0.15)


def build_tv(rng: np.random.Generator, color: Any, wall: bool = False) -> Prop:
    w = rng.uniform(0.9, 1.4)
    h = w * 0.5625
    mp = MeshParts()
    screen = bright_color(rng) if rng.random() < 0.5 else (0.02, 0.02, 0.03)
    if wall:
        add_box(mp, (w, 0.05, h), (0, 0.025, 0), color)
        add_box(mp, (w - 0.03, 0.004, h - 0.03), (0, 0.051, 0), screen)
        return Prop(mp, (w, 0.06, h), roughness=0.3)
    add_box(mp, (0.3, 0.2, 0.02), (0, 0, 0.01), color)
    add_box(mp, (0.06, 0.04, 0.12), (0, -0.02, 0.07), color)
    add_box(mp, (w, 0.05, h), (0, 0, 0.1 + h / 2), color)
    add_box(mp, (w - 0.03, 0.004, h - 0.03), (0, 0.026, 0.1 + h / 2), screen)
    return Prop(mp, (w, 0.22, 0.1 + h), roughness=0.3)


def build_robot_arm(rng: np.random.Generator, color: Any) -> Prop:
    """A 4-joint industrial arm: base, shoulder, elbow, wrist and a two-finger gripper, in a
    random configuration."""
    grey = (0.25, 0.25, 0.27)
    mp = MeshParts()
    add_cylinder(mp, 0.11, 0.06, grey, (0, 0, 0), 16)
    add_cylinder(mp, 0.075, 0.14, color, (0, 0, 0.06), 14)
    q1 = rng.uniform(-np.pi, np.pi)
    q2, q3, q4 = (
        np.deg2rad(rng.uniform(-40, 50)),
        np.deg2rad(rng.uniform(30, 120)),
        np.deg2rad(rng.uniform(-60, 60)),
    )
    Rb = rot_z(q1)
    shoulder = np.array([0.0, 0.0, 0.22])
    l1, l2, l3 = rng.uniform(0.28, 0.38), rng.uniform(0.24, 0.32), 0.08
    d1 = Rb @ (rot_x(-q2) @ np.array([0.0, 0.0, 1.0]))
    elbow = shoulder + l1 * d1
    d2 = Rb @ (rot_x(-(q2 + q3)) @ np.array([0.0, 0.0, 1.0]))
    wrist = elbow + l2 * d2
    d3 = Rb @ (rot_x(-(q2 + q3 + q4)) @ np.array([0.0, 0.0, 1.0]))
    tool = wrist + l3 * d3
    v, f = ellipsoid((0.07, 0.07, 0.07), 6, 10)
    mp.add(v + shoulder, f, grey)
    for a, b, rad in ((shoulder, elbow, 0.05), (elbow, wrist, 0.04), (wrist, tool, 0.035)):
        R, L = frame_between(a, b)
        add_cylinder(mp, rad, L, color, tuple(a), 12, R)
    for p in (elbow, wrist):
        mp.add(ellipsoid((0.05, 0.05, 0.05), 5, 8)[0] + p, ellipsoid((0.05, 0.05, 0.05), 5, 8)[1], grey)
    R, _ = frame_between(wrist, tool)
    side = R[:, 0]
    for s in (-1.0, 1.0):
        add_box(mp, (0.015, 0.03, 0.07), tuple(tool + s * 0.025 * side + 0.035 * d3), grey, R)
    top = float(max(shoulder[2], elbow[2], wrist[2], tool[2]) + 0.08)
    return Prop(mp, (0.3, 0.3, top), roughness=0.4, metallic=0.4)


def build_poster(rng: np.random.Generator, color: Any) -> Prop:
    w, h = rng.uniform(0.4, 0.8), rng.uniform(0.5, 1.0)
    mp = MeshParts()
    nu, nv = int(rng.integers(2, 6)), int(rng.integers(2, 7))
    pal = [bright_color(rng) for _ in range(3)] + [(0.95, 0.95, 0.92)]
    grid_panel(
        mp,
        np.array([-w / 2, 0.006, -h / 2]),
        np.array([w, 0, 0]),
        np.array([0, 0, h]),
        np.linspace(0, 1, nu + 1),
        np.linspace(0, 1, nv + 1),
        _blocks_image(rng, nu, nv, pal),
    )
    add_box(mp, (w, 0.005, h), (0, 0.0025, 0), pal[-1])
    return Prop(mp, (w, 0.007, h))


def build_picture(rng: np.random.Generator, color: Any) -> Prop:
    w, h = rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.7)
    fr = rng.uniform(0.02, 0.05)
    mp = MeshParts()
    frame_c = draw_color(rng, WOOD + ((0.1, 0.1, 0.1), (0.85, 0.8, 0.6)), 0.05)
    add_box(mp, (w, 0.025, h), (0, 0.0125, 0), frame_c)
    nu, nv = int(rng.integers(2, 5)), int(rng.integers(2, 5))
    pal = [bright_color(rng) for _ in range(3)] + [
        draw_color(rng, ((0.4, 0.55, 0.75), (0.3, 0.5, 0.25)), 0.1)
    ]
    grid_panel(
        mp,
        np.array([-w / 2 + fr, 0.026, -h / 2 + fr]),
        np.array([w - 2 * fr, 0, 0]),
        np.array([0, 0, h - 2 * fr]),
        np.linspace(0, 1, nu + 1),
        np.linspace(0, 1, nv + 1),
        _blocks_image(rng, nu, nv, pal),
    )
    return Prop(mp, (w, 0.03, h))


def build_clock(rng: np.random.Generator, color: Any) -> Prop:
    r = rng.uniform(0.12, 0.18)
    mp = MeshParts()
    Ry = rot_x(-np.pi / 2)  # +z -> +y
    add_cylinder(
        mp,
        r,
        0.04,
        (0.15, 0.15, 0.15) if rng.random() < 0.5 else draw_color(rng, WOOD, 0.05),
        (0, 0, 0),
        20,
        Ry,
    )
    add_cylinder(mp, r * 0.9, 0.003, color, (0, 0.04, 0), 20, Ry)
    for ang, L in ((rng.uniform(0, 2 * np.pi), 0.55 * r), (rng.uniform(0, 2 * np.pi), 0.8 * r)):
        R = rot_y(ang)
        add_box(mp, (0.008, 0.003, L), tuple(R @ [0, 0, L / 2] + [0, 0.045, 0]), (0.05, 0.05, 0.05), R)
    return Prop(mp, (2 * r, 0.05, 2 * r))


def build_whiteboard(rng: np.random.Generator, color: Any) -> Prop:
    w, h = rng.uniform(1.2, 1.9), rng.uniform(0.85, 1.2)
    mp = MeshParts()
    add_box(mp, (w, 0.02, h), (0, 0.01, 0), (0.7, 0.7, 0.72))
    add_box(mp, (w - 0.04, 0.004, h - 0.04), (0, 0.022, 0), color)
    for _ in range(int(rng.integers(2, 7))):  # marker strokes
        L = rng.uniform(0.1, 0.5)
        R = rot_y(rng.uniform(-0.3, 0.3))
        c = draw_color(rng, ((0.1, 0.1, 0.6), (0.7, 0.1, 0.1), (0.1, 0.1, 0.1), (0.1, 0.5, 0.1)), 0.05)
        add_box(
            mp,
            (L, 0.002, 0.008),
            (rng.uniform(-w / 2 + 0.3, w / 2 - 0.3), 0.025, rng.uniform(-h / 2 + 0.1, h / 2 - 0.1)),
            c,
            R,
        )
    add_box(mp, (w * 0.6, 0.06, 0.02), (0, 0.03, -h / 2 - 0.01), (0.7, 0.7, 0.72))
    return Prop(mp, (w, 0.06, h + 0.02), roughness=0.3)


def build_window(rng: np.random.Generator, color: Any) -> Prop:
    w, h = rng.uniform(0.9, 1.6), rng.uniform(1.0, 1.4)
    mp = MeshParts()
    frame_c = draw_color(rng, ((0.95, 0.95, 0.95), (0.3, 0.3, 0.32), (0.55, 0.38, 0.22)), 0.03)
    add_box(mp, (w, 0.04, h), (0, 0.005, 0), frame_c)
    sky = shade(color, rng.uniform(0.9, 1.1))
    n = int(rng.integers(1, 3))
    pw = (w - 0.06 * (n + 1)) / n
    for i in range(n):
        add_box(mp, (pw, 0.004, h - 0.12), (-w / 2 + 0.06 + pw / 2 + i * (pw + 0.06), 0.027, 0), sky)
    return Prop(mp, (w, 0.05, h), roughness=0.1)


# =========================================================================== hand-held forms


def held_book(rng: np.random.Generator) -> MeshParts:
    """A book held open-side out: cover and a label on its front (+y) face."""
    mp = MeshParts()
    w, h, t = rng.uniform(0.13, 0.2), rng.uniform(0.18, 0.26), rng.uniform(0.02, 0.04)
    cover = bright_color(rng)
    add_box(mp, (w, t, h), (0, 0, 0), cover)
    add_box(mp, (w * 0.8, 0.002, h * 0.25), (0, t / 2 + 0.001, h * 0.15), bright_color(rng))
    return mp


def held_screen(
    rng: np.random.Generator, width: tuple[float, float], height: tuple[float, float]
) -> MeshParts:
    """A tablet or phone: a metal slab of the given width / height ranges (metres), its screen
    on the front (+y) face."""
    mp = MeshParts()
    w, h = rng.uniform(*width), rng.uniform(*height)
    t = rng.uniform(0.015, 0.022)
    add_box(mp, (w, t, h), (0, 0, 0), draw_color(rng, METAL + ((0.1, 0.1, 0.1),), 0.05))
    add_box(mp, (w - 0.012, 0.002, h - 0.02), (0, t / 2 + 0.001, 0), bright_color(rng))
    return mp


def held_mug(rng: np.random.Generator) -> MeshParts:
    """A mug (a cylinder) centred on its origin."""
    mp = MeshParts()
    r, h = rng.uniform(0.035, 0.045), rng.uniform(0.08, 0.11)
    add_cylinder(mp, r, h, bright_color(rng), (0, 0, -h / 2), 12)
    return mp


def held_box(rng: np.random.Generator) -> MeshParts:
    """A small box of random proportions."""
    mp = MeshParts()
    e = rng.uniform(0.1, 0.2, 3)
    add_box(mp, tuple(e), (0, 0, 0), bright_color(rng))
    return mp
