"""(scene spec, seed, scene id) -> :class:`Layout`: what every frame of a scene shares.

A layout is drawn from ``scene_rng(seed, scene_id)`` only, in this order: the room's size,
the camera's placement (a Kinect on a tripod near the front wall, tilted so that heads in
the persons' area are in view), the room shell (:mod:`synthgaze.scenes.room`), the furniture and
objects of the spec (:mod:`synthgaze.scenes.props`: each kind's record says how it is placed),
the candidate gaze targets (points on target-candidate surfaces that the camera sees,
inside the image and the depth sensor's range), and the base lights
(:mod:`synthgaze.scenes.lighting`). :func:`scene_layout` caches layouts per process.

World frame: metres, z up, floor at z = 0; the room spans ``[0, width] x [0, depth]``;
the camera stands near the front wall (y = 0) looking towards the back wall.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gfie.camera import Intrinsics, project, world_to_camera
from synthgaze.scenes.colors import bright_color, draw_color
from synthgaze.scenes.frame import Camera, SceneObject
from synthgaze.scenes.lighting import LayoutLights, layout_lights
from synthgaze.scenes.occlusion import PIXEL_RAY_EPS, Occluder, OccluderSet, pixel_center_points
from synthgaze.scenes.placement import (
    LayoutItem,
    circle_rect_distance,
    in_image,
    plan_dir,
    rect_of,
    rects_overlap,
    yaw_transform,
)
from synthgaze.scenes.prop_builders import Prop, build_chair
from synthgaze.scenes.props import PROP_KINDS
from synthgaze.scenes.room import build_room
from synthgaze.scenes.spec import ItemSpec, SceneSpec
from synthgaze.scenes.viewpoint import Placement, place_camera
from synthgaze.seeding import scene_rng

log = logging.getLogger(__name__)

IMAGE_MARGIN_PX = 3.0  # eye, head box and target stay this far inside the image
MIN_EYE_DEPTH = 0.5  # metres in front of the camera
# Gaze targets lie within the depth sensor's range (Azure Kinect NFOV binned: 0.5-5.46 m,
# synthgaze.sensor.models.KINECT_RANGE_M), with a margin for noise, so their depth is measurable.
MAX_TARGET_CAMERA_DEPTH = 5.2
MIN_FACING_COS = 0.25  # target surfaces face the camera at most ~75 degrees off (not grazing)


@dataclass(frozen=True)
class Seat:
    """A place to sit in a layout. name: the seat's furniture object; hip_xy: (2,) world plan
    point under the hip joints; yaw: the sitter's heading (radians, 0 faces +y); height: seat
    surface, metres; recline_deg: backrest lean; kind: "chair", "sofa", "armchair";
    desk: for a chair at a desk, (front_center (3,) top of the desk's front edge in front
    of the chair, into (3,) horizontal unit vector towards the desk, top_z); exclude: the
    furniture footprints a sitter may overlap (the seat, its desk)."""

    name: str
    hip_xy: np.ndarray
    yaw: float
    height: float
    recline_deg: float
    kind: str
    desk: tuple[np.ndarray, np.ndarray, float] | None
    exclude: frozenset[str]


@dataclass(frozen=True)
class Candidates:
    """Candidate gaze targets of a layout, all visible from the camera and inside the image.

    names: target-candidate object names; points / normals: (N, 3) world surface points and
    unit normals; obj: (N,) index into ``names``; front: (N, 2) horizontal unit direction
    from which a person approaches the point (its face normal, or the front of the
    furniture it stands on); edge: (N,) metres from the point to the furniture's front edge
    along ``front`` (0 for points on vertical faces).
    """

    names: tuple[str, ...]
    points: np.ndarray
    normals: np.ndarray
    obj: np.ndarray
    front: np.ndarray
    edge: np.ndarray


@dataclass(frozen=True)
class Layout:
    """Everything a scene's frames share (built from ``scene_rng`` only).

    room: (width, depth, height) metres; camera: the scene's camera; objects: structure,
    furniture and objects (instance ids 1..len); occluders: their visibility proxies;
    footprints: (F, 4) plan rectangles [xmin, ymin, xmax, ymax] of furniture, with
    footprint_names; area_center (2,), area_axes (2, 2) rows (lateral, forward) unit
    vectors, area_half (2,) metres: the persons' area; seats; candidates; lights: the base
    lights; factors: the layout's factor levels (JSON-serialisable).
    """

    spec_name: str
    room: tuple[float, float, float]
    camera: Camera
    objects: tuple[SceneObject, ...]
    occluders: OccluderSet
    footprints: np.ndarray
    footprint_names: tuple[str, ...]
    area_center: np.ndarray
    area_axes: np.ndarray
    area_half: np.ndarray
    seats: tuple[Seat, ...]
    candidates: Candidates
    lights: LayoutLights
    factors: dict[str, Any]

    @property
    def cam_pos(self) -> np.ndarray:
        """(3,) the camera's centre, world metres."""
        return self.camera.world_from_cam[:3, 3]


@dataclass
class _Surface:
    """A furniture surface being furnished: its kind and owner, frame ``T`` (world, origin at
    the rectangle's centre on top), half sizes, free height, the owner's front, and the
    (x, y, radius) footprints of what already stands on it (local metres)."""

    kind: str
    owner: str
    T: np.ndarray  # (4, 4) surface frame: origin at the rectangle centre on the top
    half: tuple[float, float]
    clearance: float
    front: np.ndarray
    placed: list[tuple[float, float, float]] = field(default_factory=list)  # local (x, y, radius)


def _draw_prop_color(rng: np.random.Generator, item: ItemSpec) -> Any:
    """The main colour of one prop of ``item``: from the spec's palette, else its kind's
    (jittered by 6 %), else a random bright colour."""
    palette = item.colors or PROP_KINDS[item.kind].palette
    return draw_color(rng, palette, 0.06) if palette else bright_color(rng)


class _Furnisher:
    """Mutable state while a layout is furnished (one use, inside :func:`_build_layout`): the
    items placed so far, their plan footprints, the free surfaces and wall spans, the seats."""

    def __init__(
        self,
        spec: SceneSpec,
        rng: np.random.Generator,
        W: float,
        D: float,
        Hc: float,
        gap: float,
        area_center: np.ndarray,
    ):
        self.spec, self.rng = spec, rng
        self.W, self.D, self.Hc, self.gap = W, D, Hc, gap
        self.area_center = area_center
        self.items: list[LayoutItem] = []
        self.rects: list[np.ndarray] = []
        self.rect_names: list[str] = []
        self.surfaces: list[_Surface] = []
        self.wall_rects: dict[str, list[tuple[float, float, float, float]]] = {
            "back": [],
            "left": [],
            "right": [],
        }
        self.seats: list[Seat] = []
        self.item_factors: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {}
        self.side_min = gap + 1.3  # side-wall items start this far into the room

    def name(self, kind: str) -> str:
        """The next free object name of ``kind``: ``desk_0``, ``desk_1``, ..."""
        k = self.counts.get(kind, 0)
        self.counts[kind] = k + 1
        return f"{kind}_{k}"

    def add_prop(
        self,
        kind: str,
        prop: Prop,
        T: np.ndarray,
        category: str,
        target: bool,
        front: np.ndarray,
        edge_point: np.ndarray | None,
        color: Any = None,
    ) -> str:
        """Place ``prop`` with the (4, 4) transform ``T``; returns its object name and records
        its factor levels (position, heading, size, main colour)."""
        v, f, c = prop.mesh.arrays()
        name = self.name(kind)
        self.item_factors.append(
            {
                "name": name,
                "position": [round(float(x), 4) for x in T[:3, 3]],
                "yaw_deg": round(float(np.degrees(np.arctan2(T[1, 0], T[0, 0]))), 3),
                "size": [round(float(x), 4) for x in prop.size],
                "color": [round(float(x), 4) for x in color] if color is not None else None,
            }
        )
        self.items.append(
            LayoutItem(
                name,
                category,
                v @ T[:3, :3].T + T[:3, 3],
                f,
                c,
                target,
                prop.roughness,
                prop.metallic,
                front,
                edge_point,
            )
        )
        return name

    # ----------------------------------------------------------------- furniture

    def _wall_slot(self, wall: str, w: float, d: float) -> tuple[float, float, float, float] | None:
        """(x, y, yaw, along) for an item of width w / depth d against ``wall``, or None."""
        rng = self.rng
        if wall == "back":
            lo, hi = w / 2 + 0.02, self.W - w / 2 - 0.02
            if lo > hi:
                return None
            a = rng.uniform(lo, hi)
            return a, self.D - d / 2 - 0.01, np.pi, a
        lo, hi = self.side_min + w / 2, self.D - w / 2 - 0.02
        if lo > hi:
            return None
        a = rng.uniform(lo, hi)
        if wall == "left":
            return d / 2 + 0.01, a, -np.pi / 2, a
        return self.W - d / 2 - 0.01, a, np.pi / 2, a

    def place_furniture(self, item: ItemSpec) -> None:
        """Build one piece of furniture of ``item`` and put it on the floor (free in the room,
        away from the persons' area) or against one of the walls its spec allows, without
        overlapping what is there; record its surfaces and seats, and maybe a chair at it.
        Gives up (a debug message) after 20 tries."""
        rng = self.rng
        kind = PROP_KINDS[item.kind]
        color = _draw_prop_color(rng, item)
        prop = kind.build(rng, color)
        w, d, h = prop.size
        for _ in range(20):
            where = item.where[int(rng.integers(len(item.where)))]
            if where == "floor":
                yaw = (
                    float(rng.uniform(-np.pi, np.pi))
                    if kind.free_heading
                    else float(rng.integers(4)) * np.pi / 2
                )
                probe = rect_of(np.zeros(2), yaw, w, d)
                hx, hy = probe[2], probe[3]
                xlo, xhi = 0.3 + hx, self.W - 0.3 - hx
                ylo, yhi = self.gap + 1.2 + hy, self.D - 0.3 - hy
                if xlo > xhi or ylo > yhi:
                    continue
                xy = np.array([rng.uniform(xlo, xhi), rng.uniform(ylo, yhi)])
                rect = rect_of(xy, yaw, w, d)
                if circle_rect_distance(self.area_center, rect[None])[0] < 0.7:
                    continue
                wall, along = None, 0.0
            else:
                slot = self._wall_slot(where, w, d)
                if slot is None:
                    continue
                x, y, yaw, along = slot
                xy = np.array([x, y])
                rect = rect_of(xy, yaw, w, d)
                wall = where
            if rects_overlap(rect, np.array(self.rects).reshape(-1, 4), 0.05):
                continue
            if wall is not None and any(
                a0 < along + w / 2 and a1 > along - w / 2 and z0 < h
                for a0, a1, z0, z1 in self.wall_rects[wall]
            ):
                continue
            break
        else:
            log.debug("layout: no room for a %s", item.kind)
            return
        T = yaw_transform(yaw, (xy[0], xy[1], 0.0))
        front = plan_dir(yaw)
        edge = xy + front * d / 2
        name = self.add_prop(item.kind, prop, T, "furniture", item.target, front, edge, color)
        self.rects.append(rect)
        self.rect_names.append(name)
        if wall is not None:
            self.wall_rects[wall].append((along - w / 2, along + w / 2, 0.0, h))
        for s in prop.surfaces:
            Ts = T @ yaw_transform(0.0, (s.cx, s.cy, s.z))
            self.surfaces.append(_Surface(item.kind, name, Ts, (s.hx, s.hy), s.clearance, front))
        for st in prop.seats:
            hip = (T @ [st.hip_x, st.hip_y, 0.0, 1.0])[:2]
            self.seats.append(
                Seat(name, hip, yaw, st.height, st.recline_deg, item.kind, None, frozenset({name}))
            )
        if item.chair > 0 and rng.random() < item.chair:
            self._desk_chair(name, T, w, d, h, yaw)

    def _desk_chair(self, desk: str, T: np.ndarray, w: float, d: float, h: float, yaw: float) -> None:
        """A chair at the front of the desk (or bench) ``desk`` placed with ``T`` (its size w, d,
        h metres, heading ``yaw``), turned towards it, as a seat for typing; none if it does not fit."""
        rng = self.rng
        u = rng.uniform(-(w / 2 - 0.3), w / 2 - 0.3) if w > 0.6 else 0.0
        local = np.array([u, d / 2 + rng.uniform(0.16, 0.24), 0.0, 1.0])
        xy = (T @ local)[:2]
        cyaw = yaw + np.pi + rng.uniform(-0.15, 0.15)
        seat_h = float(np.clip(h - rng.uniform(0.26, 0.3), 0.42, 0.62))
        color = draw_color(rng, PROP_KINDS["chair"].palette, 0.06)
        prop = build_chair(rng, color, seat_h)
        rect = rect_of(xy, cyaw, 0.45, 0.45)
        others = [r for r, n in zip(self.rects, self.rect_names) if n != desk]  # it may tuck under its desk
        if rects_overlap(rect, np.array(others).reshape(-1, 4), 0.02):
            return
        if not (
            0.25 < rect[0]
            and rect[2] < self.W - 0.25
            and rect[1] > self.gap + 0.8
            and rect[3] < self.D - 0.25
        ):
            return
        Tc = yaw_transform(cyaw, (xy[0], xy[1], 0.0))
        name = self.add_prop("chair", prop, Tc, "furniture", False, plan_dir(cyaw), None, color)
        self.rects.append(rect)
        self.rect_names.append(name)
        hx_, hy_, sz, recline = prop.seats[0]
        hip = (Tc @ [hx_, hy_ - 0.03, 0.0, 1.0])[:2]
        front_center = (T @ np.array([u, d / 2, h, 1.0]))[:3]
        into = np.array([*(-plan_dir(yaw)), 0.0])
        self.seats.append(
            Seat(
                name,
                hip,
                float(cyaw),
                sz,
                recline,
                "desk_chair",
                (front_center, into, float(h)),
                frozenset({name, desk}),
            )
        )

    # ----------------------------------------------------------------- objects

    def place_object(self, item: ItemSpec) -> None:
        """Build one object of ``item`` and put it on a wall or on a surface of the kinds its
        spec allows (chosen at random among those present); nothing if there is none."""
        rng = self.rng
        color = _draw_prop_color(rng, item)
        wall_ok = "wall" in item.where
        surf_kinds = [w for w in item.where if w != "wall"]
        surfaces = [s for s in self.surfaces if s.kind in surf_kinds]
        options = (["wall"] if wall_ok else []) + (["surface"] if surfaces else [])
        if not options:
            log.debug("layout: nowhere to put a %s", item.kind)
            return
        mode = options[int(rng.integers(len(options)))]
        if mode == "wall":
            self._place_on_wall(item, color)
        else:
            self._place_on_surface(item, color, surfaces)

    def _place_on_surface(self, item: ItemSpec, color: Any, surfaces: list[_Surface]) -> None:
        """Stand the object on one of ``surfaces`` with room above it, in its kind's zone
        (facing the front if oriented), clear of what stands there; up to 15 tries."""
        rng = self.rng
        kind = PROP_KINDS[item.kind]
        prop = kind.build(rng, color)
        w, d, h = prop.size
        fits = [s for s in surfaces if s.clearance >= h]
        if not fits:
            return
        for _ in range(15):
            s = fits[int(rng.integers(len(fits)))]
            hx, hy = s.half
            if kind.oriented:
                rel_yaw = float(rng.uniform(-0.25, 0.25))
                ex, ey = w / 2, d / 2
            else:
                rel_yaw = float(rng.uniform(-np.pi, np.pi))
                ex = ey = 0.5 * float(np.hypot(w, d))
            if ex > hx or ey > hy:
                continue
            x = rng.uniform(-hx + ex, hx - ex)
            if kind.zone == "back":
                y = rng.uniform(-hy + ey, -hy + ey + 0.4 * (2 * hy - 2 * ey))
            elif kind.zone == "front":
                y = rng.uniform(hy - ey - 0.5 * (2 * hy - 2 * ey), hy - ey)
            else:
                y = rng.uniform(-hy + ey, hy - ey)
            r = 0.5 * float(np.hypot(w, d))
            if any(np.hypot(x - px, y - py) < r + pr + 0.01 for px, py, pr in s.placed):
                continue
            s.placed.append((x, y, r))
            T = s.T @ yaw_transform(rel_yaw, (x, y, 0.0))
            owner_T = s.T
            edge = (owner_T @ np.array([0.0, hy, 0.0, 1.0]))[:2]
            self.add_prop(item.kind, prop, T, "object", item.target, s.front, edge, color)
            return

    def _place_on_wall(self, item: ItemSpec, color: Any) -> None:
        """Hang the object on the back or a side wall (by their lengths), at its kind's height,
        clear of what hangs or stands there; up to 15 tries."""
        rng = self.rng
        kind = PROP_KINDS[item.kind]
        prop = (kind.wall_build or kind.build)(rng, color)
        w, _, h = prop.size
        zr = kind.wall_height
        side_len = max(self.D - self.side_min, 0.0)
        walls, lens = ["back", "left", "right"], np.array([self.W, side_len, side_len])
        if lens.sum() <= 0:
            return
        for _ in range(15):
            wall = walls[int(rng.choice(3, p=lens / lens.sum()))]
            zc = rng.uniform(*zr)
            zc = min(zc, self.Hc - 0.08 - h / 2)
            if wall == "back":
                lo, hi = w / 2 + 0.05, self.W - w / 2 - 0.05
            else:
                lo, hi = self.side_min + w / 2, self.D - w / 2 - 0.05
            if lo > hi:
                continue
            a = rng.uniform(lo, hi)
            z0, z1 = zc - h / 2, zc + h / 2
            if any(
                a0 < a + w / 2 + 0.05 and a1 > a - w / 2 - 0.05 and r0 < z1 + 0.05 and r1 > z0 - 0.05
                for a0, a1, r0, r1 in self.wall_rects[wall]
            ):
                continue
            if wall == "back":
                pos, yaw = (a, self.D - 0.002, zc), np.pi
            elif wall == "left":
                pos, yaw = (0.002, a, zc), -np.pi / 2
            else:
                pos, yaw = (self.W - 0.002, a, zc), np.pi / 2
            self.wall_rects[wall].append((a - w / 2, a + w / 2, z0, z1))
            front = plan_dir(yaw)
            self.add_prop(
                item.kind,
                prop,
                yaw_transform(yaw, pos),
                "object",
                item.target,
                front,
                np.array(pos[:2]),
                color,
            )
            return


def _sample_candidates(
    items: list[LayoutItem],
    occ: OccluderSet,
    cam: np.ndarray,
    world_from_cam: np.ndarray,
    K: Intrinsics,
    rng: np.random.Generator,
) -> Candidates:
    """Points on target-candidate items, facing and visible from the camera, inside the image."""
    names, pts, nrm, obj, fronts, edges = [], [], [], [], [], []
    for it in items:
        if not it.target:
            continue
        tri = it.vertices[it.faces]
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cr, axis=1)
        good = area > 1e-8
        n = np.zeros_like(cr)
        n[good] = cr[good] / (2 * area[good, None])
        cen = tri.mean(axis=1)
        to_cam = cam - cen
        facing = good & (np.einsum("ij,ij->i", n, to_cam) > MIN_FACING_COS * np.linalg.norm(to_cam, axis=1))
        if not facing.any():
            continue
        a = np.where(facing, area, 0.0)
        k = int(np.clip(a.sum() * 60.0, 6, 40 if it.category == "structure" else 24))
        fi = rng.choice(len(a), size=k, p=a / a.sum())
        r1, r2 = rng.random(k), rng.random(k)
        s1 = np.sqrt(r1)
        bw = np.stack([1 - s1, s1 * (1 - r2), s1 * r2], 1)
        p = np.einsum("kj,kjd->kd", bw, tri[fi])
        uv = project(world_to_camera(p, world_from_cam), K)
        zc = world_to_camera(p, world_from_cam)[:, 2]
        keep = in_image(uv, K, IMAGE_MARGIN_PX + 1.0) & (zc > 0.3) & (zc < MAX_TARGET_CAMERA_DEPTH)
        if keep.any():
            idx = np.flatnonzero(keep)
            starts = np.tile(cam, (2 * len(idx), 1))
            ends = np.concatenate([p[idx], pixel_center_points(p[idx], world_from_cam, K)])
            skips = [frozenset()] * len(idx) + [frozenset({it.name})] * len(idx)
            eps = np.r_[np.full(len(idx), 0.002), np.full(len(idx), PIXEL_RAY_EPS)]
            blocked = occ.blocked(starts, ends, skips, eps_end=eps)
            keep[idx[blocked[: len(idx)] | blocked[len(idx) :]]] = False
        if not keep.any():
            continue
        j = len(names)
        names.append(it.name)
        P, N = p[keep], n[fi[keep]]
        for q, nq in zip(P, N, strict=True):
            horiz = nq[:2]
            on_surface = it.category == "object" and it.front is not None and it.edge_point is not None
            if on_surface or (np.linalg.norm(horiz) <= 0.6 and it.front is not None):
                # approached from the front of what it stands on (objects) or from its own front
                # (the top of a piece of furniture): the edge is between the person and the point
                f2 = it.front
                e = float(max(0.0, (it.edge_point - q[:2]) @ f2)) if it.edge_point is not None else 0.0
            else:  # a vertical face of furniture or a wall: approached along its normal
                n_h = float(np.linalg.norm(horiz))
                f2 = horiz / n_h if n_h > 1e-6 else np.array([0.0, -1.0])
                e = 0.0
            fronts.append(f2)
            edges.append(e)
        pts.append(P)
        nrm.append(N)
        obj.append(np.full(len(P), j))
    if not names:
        z3 = np.zeros((0, 3))
        return Candidates((), z3, z3, np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros(0))
    return Candidates(
        tuple(names),
        np.concatenate(pts),
        np.concatenate(nrm),
        np.concatenate(obj),
        np.array(fronts),
        np.array(edges),
    )


def _furnish(spec: SceneSpec, rng: np.random.Generator, pl: Placement) -> tuple[_Furnisher, dict[str, Any]]:
    """The room shell, then the spec's furniture, then its objects (each item's count drawn
    before its pieces are placed); returns the furnished state and the shell's factors."""
    room_items, struct = build_room(rng, spec.room, pl.W, pl.D, pl.Hc)
    b = _Furnisher(spec, rng, pl.W, pl.D, pl.Hc, pl.gap, pl.area_center)
    b.items.extend(room_items)
    for item in spec.furniture:
        for _ in range(int(rng.integers(item.count[0], item.count[1] + 1))):
            b.place_furniture(item)
    for item in spec.objects:
        for _ in range(int(rng.integers(item.count[0], item.count[1] + 1))):
            b.place_object(item)
    return b, struct


def _seats_in_view(seats: list[Seat], pose: np.ndarray, K: Intrinsics) -> list[Seat]:
    """The seats whose sitter's head would be in front of the camera and inside the image."""
    out = []
    for s in seats:
        head = np.array([s.hip_xy[0], s.hip_xy[1], s.height + 0.75])
        c = world_to_camera(head, pose)
        if c[2] > MIN_EYE_DEPTH and in_image(project(c, K), K, 10.0)[0]:
            out.append(s)
    return out


def _layout_factors(
    pl: Placement, struct: dict[str, Any], b: _Furnisher, seats: list[Seat], cands: Candidates
) -> dict[str, Any]:
    """The layout's factor levels (JSON-serialisable), as every frame of it records them."""
    kinds = sorted({it.name.rsplit("_", 1)[0] for it in b.items if it.category != "structure"})
    return {
        "room_width": round(pl.W, 4),
        "room_depth": round(float(pl.D), 4),
        "room_height": round(pl.Hc, 4),
        "camera_height": round(float(pl.height), 4),
        "camera_tilt_deg": round(float(pl.tilt), 4),
        "camera_distance": round(pl.dist, 4),
        "camera_yaw_deg": round(float(np.degrees(pl.yaw)), 4),
        "camera_wall_gap": round(pl.gap, 4),
        "camera_view_tries": int(pl.view_tries),
        "area_width": round(pl.aw, 4),
        "area_depth": round(pl.ad, 4),
        **struct,
        "furniture": [it.name for it in b.items if it.category == "furniture"],
        "objects": [it.name for it in b.items if it.category == "object"],
        "kinds": kinds,
        "items": b.item_factors,
        "n_seats": len(seats),
        "n_target_objects": len(cands.names),
        "n_target_points": len(cands.points),
        "n_layout_faces": int(sum(len(it.faces) for it in b.items)),
    }


def _build_layout(spec: SceneSpec, seed: int, scene_id: int, K: Intrinsics) -> Layout:
    """The layout of scene ``scene_id``, every draw from ``scene_rng(seed, scene_id)`` (see the module)."""
    rng = scene_rng(seed, scene_id)
    pl = place_camera(spec, rng, K)
    b, struct = _furnish(spec, rng, pl)
    occ = OccluderSet(
        [
            Occluder(it.name, *(it.proxy if it.proxy is not None else (it.vertices, it.faces)))
            for it in b.items
        ]
    )
    objects = tuple(it.scene_object(i + 1) for i, it in enumerate(b.items))
    cands = _sample_candidates(b.items, occ, pl.cam, pl.pose, K, rng)
    seats = _seats_in_view(b.seats, pl.pose, K)
    lights = layout_lights(rng, spec.lighting, (pl.W, pl.D, pl.Hc), pl.gap)
    lateral = np.array([pl.fwd[1], -pl.fwd[0]])
    return Layout(
        spec.name,
        (float(pl.W), float(pl.D), float(pl.Hc)),
        pl.camera,
        objects,
        occ,
        np.array(b.rects).reshape(-1, 4),
        tuple(b.rect_names),
        pl.area_center,
        np.stack([lateral, pl.fwd]),
        np.array([pl.aw / 2, pl.ad / 2]),
        tuple(seats),
        cands,
        lights,
        _layout_factors(pl, struct, b, seats, cands),
    )


@functools.lru_cache(maxsize=24)
def scene_layout(spec: SceneSpec, seed: int, scene_id: int, intrinsics: Intrinsics) -> Layout:
    """The layout of scene ``scene_id`` (cached per process; built from
    ``seeding.scene_rng(seed, scene_id)`` only, so every frame of the scene shares it).
    Treat it, and the meshes of its objects, as read-only."""
    return _build_layout(spec, seed, scene_id, intrinsics)
