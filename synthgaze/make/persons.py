"""One frame's persons, drawn one at a time: where each stands or sits, their posture and
activity, their gaze target and their pose (:class:`FrameSampler`, used by
:func:`synthgaze.make.sampler.sample_frame`, whose docstring gives the rules and the layers of
randomness). Pure data, no renderer.
"""

from __future__ import annotations

import logging
import weakref
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gfie.camera import Intrinsics, project, world_to_camera
from synthgaze.people import arm_poses, behaviour
from synthgaze.people.bodies import mannequin_for, posed_parts
from synthgaze.people.kinematics import (
    JOINT_INDEX,
    Pose,
    chain_transform,
    coco17,
    forward_kinematics,
    head_point,
)
from synthgaze.people.mannequin import Mannequin
from synthgaze.scenes.colors import draw_color
from synthgaze.scenes.frame import Person
from synthgaze.scenes.layout import (
    IMAGE_MARGIN_PX,
    MAX_TARGET_CAMERA_DEPTH,
    MIN_EYE_DEPTH,
    Layout,
    Seat,
)
from synthgaze.scenes.occlusion import (
    EPS_SEGMENT,
    PIXEL_RAY_EPS,
    Occluder,
    OccluderSet,
    Segment,
    check_segments,
    occluders,
    pixel_center_points,
    segment_distance,
)
from synthgaze.scenes.placement import (
    LayoutItem,
    circle_rect_distance,
    draw_weighted,
    facing_yaw,
    in_image,
    plan_dir,
    yaw_transform,
)
from synthgaze.scenes.prop_builders import build_chair
from synthgaze.scenes.props import PROP_KINDS, held_kinds
from synthgaze.scenes.spec import SceneSpec

log = logging.getLogger(__name__)

MIN_TARGET_DISTANCE = 0.5  # metres from the eye (held or touched objects: MIN_HELD_DISTANCE)
MIN_HELD_DISTANCE = 0.2
MAX_TARGET_DISTANCE = 12.0
PERSON_RADIUS = 0.22  # plan footprint of a standing body, metres
PERSON_GAP = 0.08  # clearance between two people's footprints
ROOM_MARGIN = 0.05  # metres between a person's footprint circle and the walls
FACING_COS = 0.4  # gaze within ~66 degrees of the direction to the camera: the face must be seen
TARGET_DISTANCE_SCALE = 2.2  # metres: target objects are drawn with weight exp(-distance / scale)
_NO_TORSO = {"torso_turn_deg": 0.0, "spine_twist_deg": 0.0, "torso_lean_deg": 0.0}

_J = JOINT_INDEX




@dataclass
class Placed:
    """An accepted person: the label record plus what later persons must respect.

    parts: posed meshes ``[(part, vertices, faces, face_colors)]``; occluders: its parts
    (named ``person{p}/{part}``) and its per-frame chair / held object; extras: those
    per-frame items; circles: plan footprint ``[(centre (2,), radius)]``; seat: the layout
    seat taken, if any; segments: (start, end, skip, eps_end) sight lines that must stay
    unblocked (eye -> target, camera -> target, camera -> head centre).
    """

    person: Person
    parts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]
    occluders: list[Occluder]
    extras: list[LayoutItem]
    circles: list[tuple[np.ndarray, float]]
    seat: str | None
    segments: list[Segment]


class Rejected(Exception):
    """One person draw failed a check (the reason names which)."""


@dataclass
class Draft:
    """One person being drawn (see :meth:`FrameSampler.try_person`), filled in step by step.

    Where: posture, seat (a layout seat, or None), free_chair (seated on a chair of their own),
    target_k (the layout candidate chosen first, or -1), xy (2,) / yaw: the plan position and
    heading (world metres, radians), exclude: furniture footprints they may overlap. Pose:
    pose, base (its factor levels), mode (how the torso follows the gaze). Aim: target /
    normal (3,) world, target_name, torso / arms (factor levels), held (a held object) and
    held_kind, chair_item (the free chair). Look: res (head and eyes), dist (eye to target,
    metres), head_pts (K, 3). Sight: segments, parts, own (its occluders), extras.
    """

    p: int
    person_id: int
    model: Mannequin
    params: behaviour.GazeParams
    activity: str
    posture: str = "standing"
    seat: Seat | None = None
    free_chair: bool = False
    target_k: int = -1
    xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    yaw: float = 0.0
    exclude: frozenset[str] = frozenset()
    pose: Pose | None = None
    base: dict[str, Any] = field(default_factory=dict)
    mode: str = "body"
    target: np.ndarray | None = None
    normal: np.ndarray | None = None
    target_name: str = ""
    torso: dict[str, Any] = field(default_factory=dict)
    arms: dict[str, Any] = field(default_factory=dict)
    held: LayoutItem | None = None
    held_kind: str = ""
    carried: LayoutItem | None = None
    chair_item: LayoutItem | None = None
    res: behaviour.GazeResult | None = None
    dist: float = 0.0
    head_pts: np.ndarray | None = None
    segments: list[Segment] = field(default_factory=list)
    parts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    own: list[Occluder] = field(default_factory=list)
    extras: list[LayoutItem] = field(default_factory=list)


# id(layout) -> (a weak reference to it, its tables): Layouts hold arrays, so they cannot be hashed.
_CANDIDATE_TABLES: dict[int, tuple[weakref.ref, tuple[np.ndarray, list[np.ndarray], np.ndarray]]] = {}


def candidate_tables(layout: Layout) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """Per layout (computed once, every frame of the layout shares them): the indices of the
    reachable candidate points (near an edge, 0.6-1.85 m high), each target object's
    candidate point indices, and their centres (K, 3)."""
    entry = _CANDIDATE_TABLES.get(id(layout))
    if entry is not None and entry[0]() is layout:
        return entry[1]
    c = layout.candidates
    reachable = np.flatnonzero((c.edge <= 0.45) & (c.points[:, 2] > 0.6) & (c.points[:, 2] < 1.85))
    obj_points = [np.flatnonzero(c.obj == j) for j in range(len(c.names))]
    centers = np.array([c.points[ix].mean(axis=0) for ix in obj_points]).reshape(-1, 3)
    key = id(layout)
    _CANDIDATE_TABLES[key] = (weakref.ref(layout, lambda _: _CANDIDATE_TABLES.pop(key, None)),
                              (reachable, obj_points, centers))
    return reachable, obj_points, centers


class FrameSampler:
    """Draws the persons of one frame, in order, against one layout (one use per frame try):
    the persons placed so far, the layout seats they took, the rejection counts."""

    def __init__(self, spec: SceneSpec, layout: Layout, seed: int, rng: np.random.Generator, K: Intrinsics):
        self.spec, self.layout, self.seed, self.rng, self.K = spec, layout, seed, rng, K
        self.placed: list[Placed] = []
        self.used_seats: set[str] = set()
        self.rejections: dict[str, int] = {}
        self.reachable, self.obj_points, self.obj_centers = candidate_tables(layout)

    # ------------------------------------------------------------------ helpers

    def _reject(self, reason: str) -> None:
        """Count ``reason`` and reject the person being drawn (raises :class:`Rejected`)."""
        self.rejections[reason] = self.rejections.get(reason, 0) + 1
        raise Rejected(reason)

    def _free_seats(self, desk: bool | None = None) -> list[Seat]:
        """The layout seats nobody took yet: all, only desk chairs (True) or only the others (False)."""
        return [
            s
            for s in self.layout.seats
            if s.name not in self.used_seats and (desk is None or (s.desk is not None) == desk)
        ]

    def _area_point(self) -> np.ndarray:
        """A uniform plan point (2,) of the persons' area (world metres)."""
        L = self.layout
        a = self.rng.uniform(-1.0, 1.0, 2) * L.area_half
        return L.area_center + a[0] * L.area_axes[0] + a[1] * L.area_axes[1]

    def _check_footprint(self, circles: list[tuple[np.ndarray, float]], exclude: frozenset[str]) -> None:
        """Reject unless every plan circle (centre (2,), radius metres) is inside the room, off
        the furniture (except ``exclude``) and clear of the persons placed before."""
        L = self.layout
        W, D, _ = L.room
        mask = np.array([n not in exclude for n in L.footprint_names], dtype=bool)
        rects = L.footprints[mask] if len(mask) else L.footprints
        for c, r in circles:
            m = r + ROOM_MARGIN
            if not (m <= c[0] <= W - m and L.cam_pos[1] + 0.3 <= c[1] <= D - m):
                self._reject("outside_room")
            if len(rects) and np.any(circle_rect_distance(c, rects) < r):
                self._reject("furniture_overlap")
            for other in self.placed:
                for oc, orad in other.circles:
                    if np.hypot(*(c - oc)) < r + orad + PERSON_GAP:
                        self._reject("person_overlap")

    def _pick_target(self, eye: np.ndarray, min_dist: float) -> int:
        """A layout candidate point at least ``min_dist`` from ``eye``; target objects are
        weighted by exp(-distance / TARGET_DISTANCE_SCALE), then a point is uniform."""
        c = self.layout.candidates
        if len(c.names) == 0:
            self._reject("no_targets")
        d = np.linalg.norm(self.obj_centers - eye, axis=1)
        w = np.exp(-d / TARGET_DISTANCE_SCALE) * (d > 0.5 * min_dist)
        if w.sum() <= 0:
            self._reject("target_distance")
        for _ in range(4):
            j = int(self.rng.choice(len(w), p=w / w.sum()))
            idx = self.obj_points[j]
            k = int(idx[int(self.rng.integers(len(idx)))])
            if min_dist <= float(np.linalg.norm(c.points[k] - eye)) <= MAX_TARGET_DISTANCE:
                return k
        self._reject("target_distance")
        return -1

    def _activity(self) -> str:
        """The person's activity, drawn by the spec's weights among those the layout allows now
        (typing needs a free desk chair; touching and reaching a reachable target)."""
        ps = self.spec.persons
        allowed = {"idle", "pointing", "holding"}
        if self._free_seats(desk=True):
            allowed.add("typing")
        if len(self.reachable):
            allowed |= {"touching", "reaching"}
        a = draw_weighted(self.rng, ps.mix(), allowed)
        return a if a is not None else "idle"

    # ------------------------------------------------------------------ one person

    def try_person(self, p: int, person_id: int) -> Placed:
        """Draw person ``p`` (identity ``person_id``) once: activity, place, pose, target, head
        and eyes, then every check. Returns the accepted person; raises :class:`Rejected` (after
        counting the reason) when a check fails. The steps draw from ``self.rng`` in a fixed
        order, so the same generator state gives the same person."""
        ps = self.spec.persons
        model = mannequin_for(self.seed, person_id, ps.bodies)
        params = behaviour.draw_gaze_params(
            self.rng, ps.head_eye_ratio[0], ps.head_eye_ratio[1], ps.eye_limit_deg, ps.torso_follow_deg
        )
        d = Draft(p, person_id, model, params, self._activity())
        self._choose_place(d)
        self._base_pose(d)
        self._aim(d)
        self._early_sight_checks(d)
        self._look(d)
        self._sight_lines(d)
        return self._placed_person(d)

    def _choose_place(self, d: Draft) -> None:
        """Where the person is and which way they face: a desk chair for typing; in front of a
        reachable target for touching and reaching (the target chosen here); else standing
        or sitting (a free layout seat, or a chair of their own) in the persons' area, often
        facing the camera. Then a cheap footprint check (knees estimated for sitters)."""
        rng, cand, cam, ps = self.rng, self.layout.candidates, self.layout.cam_pos, self.spec.persons
        activity = d.activity
        if activity == "typing":
            seats = self._free_seats(desk=True)
            d.seat = seats[int(rng.integers(len(seats)))]
            d.posture = "sitting"
        elif activity in ("touching", "reaching"):
            d.posture = "standing"
            d.target_k = target_k = int(self.reachable[int(rng.integers(len(self.reachable)))])
            f = cand.front[target_k]
            gap = rng.uniform(0.3, 0.45) if activity == "touching" else rng.uniform(0.55, 0.8)
            side = np.array([f[1], -f[0]])
            d.xy = (
                cand.points[target_k, :2] + f * (cand.edge[target_k] + gap) + side * rng.uniform(-0.15, 0.15)
            )
            d.yaw = facing_yaw(d.xy, cand.points[target_k]) + np.deg2rad(rng.normal(0.0, 10.0))
        else:
            d.posture = draw_weighted(rng, ps.posture) or "standing"
            if d.posture == "sitting":
                seats = self._free_seats()
                if seats and rng.random() < 0.6:
                    d.seat = seats[int(rng.integers(len(seats)))]
                else:
                    d.free_chair = True
            if d.seat is None:
                d.xy = self._area_point()
                if activity == "holding":  # both the person and the camera must see the object
                    d.yaw = facing_yaw(d.xy, cam) + np.deg2rad(rng.normal(0.0, 35.0))
                elif rng.random() < ps.facing_camera:
                    d.yaw = facing_yaw(d.xy, cam) + np.deg2rad(rng.normal(0.0, 30.0))
                else:
                    d.yaw = float(rng.uniform(-np.pi, np.pi))
        if d.seat is not None:
            d.xy, d.yaw, d.exclude = d.seat.hip_xy, d.seat.yaw, d.seat.exclude
        circles = [(np.asarray(d.xy, dtype=np.float64).copy(), PERSON_RADIUS)]
        if d.posture == "sitting":
            circles.append((d.xy + plan_dir(d.yaw) * 0.85 * d.model.lengths["thigh"], 0.16))
        if d.free_chair:
            circles.append((d.xy - plan_dir(d.yaw) * 0.05, 0.3))
        self._check_footprint(circles, d.exclude)

    def _base_pose(self, d: Draft) -> None:
        """The body's pose before the gaze: seated on the layout seat (the torso twists to
        follow the gaze), seated on a free chair or standing (the whole body turns)."""
        rng, model, seat = self.rng, d.model, d.seat
        if seat is not None:
            d.pose, d.base = behaviour.sitting_pose(model, d.xy, d.yaw, seat.height, rng, seat.recline_deg)
            d.mode = "twist"
        elif d.posture == "sitting":
            d.pose, d.base = behaviour.sitting_pose(
                model, d.xy, d.yaw, float(rng.uniform(0.43, 0.5)), rng, rng.uniform(-2.0, 6.0)
            )
            d.mode = "body"
        else:
            d.pose, d.base = behaviour.standing_pose(model, d.xy, d.yaw, rng)
            d.mode = "body"

    def _aim(self, d: Draft) -> None:
        """The gaze target (a layout candidate; for holding, a point on the held object, made
        after the arms), the torso following it, the arms doing the activity; then the knees'
        footprint of a turned sitter and a free chair under them."""
        rng, model, cand = self.rng, d.model, self.layout.candidates
        balanced = self.spec.persons.behaviour == "balanced"
        if d.activity == "holding":
            d.mode = "none"
        elif d.target_k < 0:
            H = chain_transform(model, d.pose, "head")
            eye0 = H[:3, :3] @ model.eye_local + H[:3, 3]
            d.target_k = self._pick_target(
                eye0, 1.2 if d.activity == "pointing" else MIN_TARGET_DISTANCE + 0.1
            )
        if d.target_k >= 0:
            d.target, d.normal = cand.points[d.target_k], cand.normals[d.target_k]
            d.target_name = cand.names[int(cand.obj[d.target_k])]
            params, follows = d.params, True
            if balanced and d.activity not in ("touching", "reaching"):
                # most bodies keep their own heading: they turn only as far as the head's range needs
                follows = bool(rng.random() < self.spec.persons.torso_follows_target)
                if not follows:
                    params = replace(params, torso_follow_deg=max(params.torso_follow_deg, params.head_yaw_limit_deg))
            d.pose, d.torso = behaviour.follow_torso(model, d.pose, d.target, params, d.mode)
            if balanced:
                d.torso["torso_follows_target"] = follows
        else:
            d.torso = dict(_NO_TORSO)
        desk = d.seat.desk if d.seat else None
        if balanced and d.activity == "idle":
            variants = arm_poses.variants_for(d.posture, desk is not None)
            variant = variants[int(rng.integers(len(variants)))]
            d.pose, d.arms = arm_poses.incidental_arms(model, d.pose, variant, rng, desk)
            if d.arms["carried_object"]:
                T = forward_kinematics(model, d.pose)
                d.carried = arm_poses.carried_item(
                    model, T, d.arms["active_arm"], d.arms["carried_object"], f"carried_p{d.p}_{d.arms['carried_object']}", rng
                )
        else:
            d.pose, d.arms = behaviour.set_arms(model, d.pose, d.activity, rng, d.target, d.normal, desk)
        if d.activity in ("touching", "typing") and not d.arms.get("reached", True):
            self._reject("unreachable")
        if d.activity == "holding":
            kinds = held_kinds()
            d.held_kind = kinds[int(rng.integers(len(kinds)))]
            d.held, d.target, d.normal = self._held(
                d.p, model, forward_kinematics(model, d.pose), d.arms["active_arm"], d.held_kind
            )
            d.target_name = d.held.name
        if d.posture == "sitting" and d.mode == "body" and abs(d.torso["torso_turn_deg"]) > 1.0:
            knees = np.array([chain_transform(model, d.pose, k)[:2, 3] for k in ("knee_left", "knee_right")])
            self._check_footprint([(knees.mean(axis=0), 0.16)], d.exclude)
        d.chair_item = self._free_chair(d.p, d.pose, model) if d.free_chair else None

    def _early_sight_checks(self, d: Draft) -> None:
        """Cheap, approximate sight-line checks before the head turns (the eye moves by a few
        cm when it does): the layout does not hide the target from the eye, and the camera's
        view of the target does not pass through the person's own body axis."""
        if d.held is not None:
            return
        H = chain_transform(d.model, d.pose, "head")
        eye_pre = H[:3, :3] @ d.model.eye_local + H[:3, 3]
        if self.layout.occluders.blocked(eye_pre[None], d.target[None], eps_end=0.03)[0]:
            self._reject("occluded_static")
        body_axis = (d.pose.root, chain_transform(d.model, d.pose, "neck")[:3, 3])
        if segment_distance(self.layout.cam_pos, d.target, *body_axis) < 0.12:
            self._reject("occluded_by_self")

    def _look(self, d: Draft) -> None:
        """Turn head and eyes to the target, then check the eyes' range, the target's distance,
        that eye, head and target are in front of the camera and inside the image, and that
        the target is within the depth sensor's range."""
        L, K = self.layout, self.K
        d.res = res = behaviour.look_at(d.model, d.pose, d.target, d.params)
        if not res.within_limits:
            self._reject("eye_range")
        eye, target = res.eye, d.target
        d.dist = float(np.linalg.norm(target - eye))
        near_ok = d.held is not None or d.activity == "touching"  # what one holds or touches is close
        if d.dist < (MIN_HELD_DISTANCE if near_ok else MIN_TARGET_DISTANCE) or d.dist > MAX_TARGET_DISTANCE:
            self._reject("target_distance")
        d.head_pts = head_point(res.transforms, d.model.head_points)
        pts_c = world_to_camera(np.vstack([eye[None], d.head_pts, target[None]]), L.camera.world_from_cam)
        if pts_c[0, 2] < MIN_EYE_DEPTH:
            self._reject("eye_behind_camera")
        if np.any(pts_c[:, 2] <= 0.1) or not np.all(in_image(project(pts_c, K), K, IMAGE_MARGIN_PX)):
            self._reject("outside_image")
        if pts_c[-1, 2] > MAX_TARGET_CAMERA_DEPTH:
            self._reject("target_out_of_sensor_range")

    def _sight_lines(self, d: Draft) -> None:
        """The exact sight lines: the person sees the target; the camera sees the target and
        the eye point (through the back of the head when facing away; on the face, hidden by
        nothing but the nose, when the gaze comes towards the camera) and the rays through
        their pixel centres are clear; against the layout, the people placed before and this
        person's own meshes, which must not hide the earlier people's sight lines either."""
        L, K, p, res, target = self.layout, self.K, d.p, d.res, d.target
        cam, eye = L.cam_pos, res.eye
        own_head = frozenset({f"person{p}/head"})
        hand = d.arms.get("active_arm", "")
        near_hand = d.activity in ("touching", "holding", "pointing", "reaching")  # eye, hand, target in line
        eye_skip = own_head | (
            {f"person{p}/hand_{hand}", f"person{p}/forearm_{hand}"} if near_hand else set()
        )
        to_cam = (cam - eye) / np.linalg.norm(cam - eye)
        facing = float(res.gaze @ to_cam) > FACING_COS
        t_px, e_px = pixel_center_points(np.stack([target, eye]), L.camera.world_from_cam, K)
        segments = [
            (eye, target, eye_skip, 0.03 if d.activity in ("touching", "holding") else EPS_SEGMENT),
            (cam, target, frozenset(), 0.002),
            (cam, eye, frozenset() if facing else own_head, 0.012 if facing else EPS_SEGMENT),
            (cam, t_px, frozenset({d.target_name}), PIXEL_RAY_EPS),
            (cam, e_px, own_head, PIXEL_RAY_EPS),
        ]
        # layout points are known to be visible from the camera
        static = segments if d.held is not None else [segments[0], segments[2], segments[4]]
        if not check_segments(L.occluders, static):
            self._reject("occluded_static")
        parts = posed_parts(d.model, res.transforms, res.pose.eye_rotations)
        extras = [it for it in (d.chair_item, d.held, d.carried) if it is not None]
        own = occluders(
            [f"person{p}/{name}" for name, *_ in parts] + [it.name for it in extras],
            [(v, f) for _, v, f, _ in parts] + [(it.vertices, it.faces) for it in extras],
        )
        dynamic = OccluderSet([o for q in self.placed for o in q.occluders] + own)
        if not check_segments(dynamic, segments):
            self._reject("occluded_by_person")
        if self.placed and not check_segments(
            OccluderSet(own), [sg for q in self.placed for sg in q.segments]
        ):
            self._reject("occludes_other")
        d.segments, d.parts, d.own, d.extras = segments, parts, own, extras

    def _placed_person(self, d: Draft) -> Placed:
        """The accepted person: its label record (Person, every factor level) and what later
        persons must respect (meshes, occluders, footprint, seat, sight lines)."""
        L, res, seat, pose = self.layout, d.res, d.seat, d.pose
        T = res.transforms
        if d.held is not None:
            target_kind = "held"
        else:
            target_kind = next((o.category for o in L.objects if o.name == d.target_name), "object")
        arm_f = {(k if k.startswith("arm") else f"arm_{k}"): v for k, v in d.arms.items()}
        factors: dict[str, Any] = {
            "person_id": int(d.person_id),
            "body": d.model.body.factors(),
            "posture": d.posture,
            "seat": seat.kind if seat is not None else ("free_chair" if d.free_chair else "none"),
            "position": [round(float(x), 4) for x in pose.root[:2]],
            "yaw_deg": round(float(np.degrees(np.angle(np.exp(1j * pose.yaw)))), 3),
            "activity": d.activity,
            **arm_f,
            **d.base,
            **d.torso,
            "head_eye_ratio": round(d.params.head_eye_ratio, 4),
            "eye_limit_deg": d.params.eye_limit_deg,
            "torso_follow_deg": d.params.torso_follow_deg,
            "head_yaw_deg": round(res.head_yaw_deg, 3),
            "head_pitch_deg": round(res.head_pitch_deg, 3),
            "eye_yaw_deg": round(res.eye_yaw_deg, 3),
            "eye_pitch_deg": round(res.eye_pitch_deg, 3),
            "target_kind": target_kind,
            "target_distance": round(d.dist, 4),
            "held_object": d.held_kind,
        }
        person = Person(
            int(d.person_id),
            coco17(d.model, T),
            res.eye,
            res.gaze,
            np.asarray(d.target, dtype=np.float64).copy(),
            d.target_name,
            d.head_pts,
            head_point(T, d.model.face_points),
            d.activity,
            factors,
        )
        circles = [(pose.root[:2].copy(), PERSON_RADIUS)]
        if d.posture == "sitting":
            circles.append((0.5 * (T[_J["knee_left"], :2, 3] + T[_J["knee_right"], :2, 3]), 0.16))
        if d.chair_item is not None:
            circles.append((d.chair_item.edge_point, 0.3))  # the chair's centre
        return Placed(
            person, d.parts, d.own, d.extras, circles, seat.name if seat is not None else None, d.segments
        )

    def _held(
        self, p: int, model: Mannequin, T: np.ndarray, side: str, kind: str
    ) -> tuple[LayoutItem, np.ndarray, np.ndarray]:
        """A hand-held ``kind`` in the ``side`` hand of person ``p`` (joint transforms ``T``),
        turned so that the person and the camera both see its front, and a target point on a
        face both see, inside the image: (the object, target (3,), its face normal (3,)),
        world metres."""
        rng, L, K = self.rng, self.layout, self.K
        W = T[_J[f"wrist_{side}"]]
        center = W[:3, 3] + W[:3, :3] @ np.array([0.0, 0.0, -0.6 * model.lengths["hand"]])
        eye = head_point(T, model.eye_local)
        cam = L.cam_pos
        to_eye = (eye - center) / np.linalg.norm(eye - center)
        to_cam = (cam - center) / np.linalg.norm(cam - center)
        # the front face between the eyes and the camera (the bisector, tilted a little), so that
        # the person looks at a face of the object that the camera sees too
        n = to_eye + to_cam
        if np.linalg.norm(n) < 0.2:
            self._reject("held_orientation")
        n = n / np.linalg.norm(n) + rng.normal(0.0, 0.12, 3)
        if np.linalg.norm(n) < 1e-3:
            self._reject("held_orientation")
        n = n / np.linalg.norm(n)
        up = np.array([0.0, 0.0, 1.0])
        z = up - (up @ n) * n
        z = z / np.linalg.norm(z) if np.linalg.norm(z) > 1e-3 else np.array([1.0, 0.0, 0.0])
        R = np.stack([np.cross(n, z), n, z], axis=1)
        v, f, c = PROP_KINDS[kind].held(rng).arrays()
        v = v @ R.T + center
        tri = v[f]
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cr, axis=1)
        nrm = cr / np.maximum(2 * area[:, None], 1e-12)
        cen = tri.mean(1)
        ok = (
            (area > 1e-6)
            & (np.einsum("ij,ij->i", nrm, eye - cen) > 0.15 * np.linalg.norm(eye - cen, axis=1))
            & (np.einsum("ij,ij->i", nrm, cam - cen) > 0.08 * np.linalg.norm(cam - cen, axis=1))
        )
        if not ok.any():
            self._reject("held_not_visible")
        a = np.where(ok, area, 0.0)
        for _ in range(8):
            fi = int(rng.choice(len(a), p=a / a.sum()))
            r1, r2 = rng.random(), rng.random()
            s1 = np.sqrt(r1)
            q = (1 - s1) * tri[fi, 0] + s1 * (1 - r2) * tri[fi, 1] + s1 * r2 * tri[fi, 2]
            if in_image(project(world_to_camera(q, L.camera.world_from_cam), K), K, IMAGE_MARGIN_PX)[0]:
                item = LayoutItem(f"held_p{p}_{kind}", "object", v, f, c, True, 0.5, 0.0)
                return item, q, nrm[fi]
        self._reject("held_outside_image")
        raise AssertionError("unreachable")

    def _free_chair(self, p: int, pose: Pose, model: Mannequin) -> LayoutItem:
        """A chair under a person seated away from the layout's seats, turned with them."""
        rng = self.rng
        seat_z = pose.root[2] - model.lengths["hip_drop"] - 0.9 * model.radii["thigh"]
        prop = build_chair(rng, draw_color(rng, PROP_KINDS["chair"].palette, 0.06), float(seat_z))
        hx, hy = prop.seats[0][:2]
        Tc = yaw_transform(pose.yaw, (0.0, 0.0, 0.0))
        origin = pose.root[:2] - (Tc[:2, :2] @ np.array([hx, hy]))
        Tc[:2, 3] = origin
        v, f, c = prop.mesh.arrays()
        item = LayoutItem(
            f"chair_p{p}",
            "furniture",
            v @ Tc[:3, :3].T + Tc[:3, 3],
            f,
            c,
            False,
            0.8,
            0.0,
            plan_dir(pose.yaw),
            origin.copy(),
        )
        L = self.layout
        if len(L.footprints) and np.any(circle_rect_distance(origin, L.footprints) < 0.3):
            self._reject("furniture_overlap")
        W, D, _ = L.room
        if not (0.35 <= origin[0] <= W - 0.35 and 0.35 <= origin[1] <= D - 0.35):
            self._reject("outside_room")
        return item
