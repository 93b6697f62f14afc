"""Behaviour of a mannequin looking at a target: posture, torso follow, arms, head and eyes.

The gaze model follows the usual head-eye coordination account: for a gaze shift the head
turns a fraction of the way (the head-eye ratio, :attr:`GazeParams.head_eye_ratio`) and
the eyes do the rest; the head turns further when the eyes would exceed their range
(:attr:`GazeParams.eye_limit_deg`), and the torso follows when the head would have to
turn beyond :attr:`GazeParams.torso_follow_deg` relative to it. The eyeballs are then
rotated so that each one points exactly at the target, and the gaze label is
``unit(target - eye)`` from the point between the eyes on the face (:func:`look_at`).

Arms act out an activity (:data:`ACTIVITIES`): pointing at the target, touching or
reaching for it, holding an object in front of the chest, typing at a desk, or idle. Arm
poses come from an analytic two-bone inverse kinematics (:func:`two_bone_ik`).

Angles: yaw positive to the person's left, pitch positive up (see :mod:`synthgaze.people.mannequin`).
Every function is pure; randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from synthgaze.people.kinematics import (
    JOINT_INDEX,
    Pose,
    chain_transform,
    eye_centers_world,
    forward_kinematics,
    head_point,
    yaw_pitch_of,
    yaw_pitch_rotation,
)
from synthgaze.people.mannequin import Mannequin
from synthgaze.scenes.meshes import rot_x, rot_y, rot_z

ACTIVITIES = ("idle", "pointing", "touching", "reaching", "holding", "typing")
IDLE_VARIANTS = ("arms_down", "hands_front", "hands_on_hips")
SIDES = ("left", "right")
# "v3": format 3's behaviour (arms act out the activity towards the target, the body turns
# to the target beyond torso_follow_deg); "balanced": incidental arm poses for the idle
# activity (:mod:`synthgaze.people.arm_poses`) and the body's turn independent of the target for
# most persons (see synthgaze.scenes.spec.PersonsSpec and docs/behaviour.md).
BEHAVIOURS = ("v3", "balanced")

_J = JOINT_INDEX
_DOWN = np.array([0.0, 0.0, -1.0])


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("cannot normalise a zero vector")
    return v / n


@dataclass(frozen=True)
class GazeParams:
    """Head-eye coordination parameters (angles in degrees).

    head_eye_ratio: fraction of a gaze shift (yaw and pitch relative to the chest) made by
        the head; eye_limit_deg: largest eye-in-head yaw or pitch; torso_follow_deg: head yaw
        relative to the torso beyond which the torso turns; head_yaw_limit_deg,
        head_pitch_up_deg, head_pitch_down_deg: the head's range relative to the chest;
        neck_share: fraction of the head rotation made at the neck joint; max_twist_deg:
        largest spine twist; max_lean_deg: largest forward spine flexion.
    """

    head_eye_ratio: float = 0.6
    eye_limit_deg: float = 35.0
    torso_follow_deg: float = 45.0
    head_yaw_limit_deg: float = 80.0
    head_pitch_up_deg: float = 40.0
    head_pitch_down_deg: float = 55.0
    neck_share: float = 0.35
    max_twist_deg: float = 35.0
    max_lean_deg: float = 30.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.head_eye_ratio <= 1.0:
            raise ValueError(f"head_eye_ratio must be in [0, 1], got {self.head_eye_ratio}")
        if self.eye_limit_deg <= 0 or self.torso_follow_deg <= 0:
            raise ValueError("eye_limit_deg and torso_follow_deg must be > 0")


@dataclass(frozen=True)
class GazeResult:
    """Outcome of :func:`look_at`.

    pose: the final pose (head, neck and eye rotations set); transforms: its FK (17, 4, 4);
    eye: (3,) world point between the eyes on the face; gaze: (3,) unit(target - eye);
    head_yaw_deg / head_pitch_deg: the head's direction relative to the chest;
    eye_yaw_deg / eye_pitch_deg: the gaze direction in the head frame (the eyes' share);
    eyeball_deg: (2,) each eyeball's rotation from straight ahead; within_limits: whether
    the eyes stay within their range (otherwise the target is not comfortably visible).
    """

    pose: Pose
    transforms: np.ndarray
    eye: np.ndarray
    gaze: np.ndarray
    head_yaw_deg: float
    head_pitch_deg: float
    eye_yaw_deg: float
    eye_pitch_deg: float
    eyeball_deg: tuple[float, float]
    within_limits: bool


# --------------------------------------------------------------------------- postures


def _feet_to_floor(model: Mannequin, pose: Pose) -> Pose:
    low = min(chain_transform(model, pose, f"ankle_{side}")[2, 3] for side in SIDES)
    root = pose.root.copy()
    root[2] += model.lengths["ankle_height"] - low
    return Pose(root, pose.yaw, pose.rotations, pose.eye_rotations)


def standing_pose(
    model: Mannequin, xy: np.ndarray, yaw: float, rng: np.random.Generator
) -> tuple[Pose, dict]:
    """A relaxed standing pose at plan position ``xy`` (2,) metres facing ``yaw`` radians,
    arms down, feet on the floor. Returns the pose and its factor levels (degrees)."""
    pose = Pose.rest(np.array([xy[0], xy[1], model.root_height]), yaw)
    rots = pose.rotations
    spread = rng.uniform(1.0, 6.0, 2)
    flex = rng.uniform(-3.0, 4.0, 2)
    knee = rng.uniform(0.0, 6.0, 2)
    if rng.random() < 0.3:  # weight on one leg
        k = int(rng.integers(2))
        knee[k] += rng.uniform(8.0, 16.0)
        flex[k] += 0.5 * knee[k]
    for i, (side, sgn) in enumerate((("left", 1.0), ("right", -1.0))):
        rots[_J[f"hip_{side}"]] = rot_y(np.deg2rad(sgn * spread[i])) @ rot_x(np.deg2rad(flex[i]))
        rots[_J[f"knee_{side}"]] = rot_x(np.deg2rad(-knee[i]))
        rots[_J[f"ankle_{side}"]] = rot_x(np.deg2rad(knee[i] - flex[i]))
    lean = rng.uniform(-3.0, 3.0)
    rots[_J["spine"]] = rot_x(np.deg2rad(lean))
    pose = _feet_to_floor(model, pose)
    pose = arms_idle(model, pose, "arms_down", rng)[0]
    return pose, {
        "stance_deg": [round(float(x), 2) for x in spread],
        "knee_deg": [round(float(x), 2) for x in knee],
        "posture_lean_deg": round(float(lean), 2),
    }


def sitting_pose(
    model: Mannequin,
    hip_xy: np.ndarray,
    yaw: float,
    seat_height: float,
    rng: np.random.Generator,
    recline_deg: float = 0.0,
) -> tuple[Pose, dict]:
    """Seated on a surface ``seat_height`` metres high, the hip joints above plan point
    ``hip_xy`` (2,), facing ``yaw``; thighs on the seat, shins down to the floor (or hanging
    when the seat is high), arms down. ``recline_deg`` leans the back backwards."""
    hip_z = seat_height + 0.9 * model.radii["thigh"]
    pose = Pose.rest(np.array([hip_xy[0], hip_xy[1], hip_z + model.lengths["hip_drop"]]), yaw)
    rots = pose.rotations
    thigh, shin, ha = model.lengths["thigh"], model.lengths["shin"], model.lengths["ankle_height"]
    spread = rng.uniform(2.0, 12.0, 2)
    hip_flex = rng.uniform(80.0, 95.0, 2)
    knees = []
    for i, (side, sgn) in enumerate((("left", 1.0), ("right", -1.0))):
        th = np.deg2rad(hip_flex[i])
        knee_z = hip_z - thigh * np.cos(th)
        c = (knee_z - ha) / shin
        beta = float(np.arccos(np.clip(c, -1.0, 1.0))) if c < 1.0 else 0.0
        beta += np.deg2rad(rng.uniform(0.0, 6.0))
        phi = th - beta  # knee flexion
        knees.append(np.degrees(phi))
        rots[_J[f"hip_{side}"]] = rot_y(np.deg2rad(sgn * spread[i])) @ rot_x(th)
        rots[_J[f"knee_{side}"]] = rot_x(-phi)
        rots[_J[f"ankle_{side}"]] = rot_x(phi - th)
    lean = recline_deg + rng.uniform(-4.0, 4.0)
    rots[_J["spine"]] = rot_x(np.deg2rad(lean))
    pose = arms_idle(model, pose, "arms_down", rng)[0]
    return pose, {
        "hip_flex_deg": [round(float(x), 2) for x in hip_flex],
        "knee_deg": [round(float(x), 2) for x in knees],
        "posture_lean_deg": round(float(lean), 2),
    }


# --------------------------------------------------------------------------- torso follow


def _required_head(angle: float, ratio: float, eye_limit: float) -> float:
    """|head rotation| needed for a gaze shift of |angle| (same unit as the limits)."""
    a = abs(angle)
    return max(ratio * a, a - eye_limit)


def follow_torso(
    model: Mannequin, pose: Pose, target: np.ndarray, params: GazeParams, mode: str = "body"
) -> tuple[Pose, dict]:
    """Turn (and lean) the torso towards ``target`` (3,) world when the head alone would turn
    too far.

    mode: ``"body"`` turns the whole body about the vertical (a standing person, or one on
    a swivel chair), with up to 30% of the turn as a spine twist; ``"twist"`` only twists
    the spine (a person on a fixed seat), at most ``max_twist_deg``; ``"none"`` leaves it.
    The torso also leans forward when the target is too far below for head and eyes.
    Returns the pose and factor levels ``torso_turn_deg``, ``spine_twist_deg``, ``torso_lean_deg``.
    """
    if mode not in ("body", "twist", "none"):
        raise ValueError(f"mode must be 'body', 'twist' or 'none', got {mode!r}")
    H = chain_transform(model, pose, "head")
    eye = H[:3, :3] @ model.eye_local + H[:3, 3]
    R0 = rot_z(pose.yaw) @ pose.rotations[_J["pelvis"]]
    yaw_t, pitch_t = np.degrees(yaw_pitch_of(R0.T @ (np.asarray(target, dtype=np.float64) - eye)))
    r, L, e = params.head_eye_ratio, params.torso_follow_deg, params.eye_limit_deg
    turn = 0.0
    if mode != "none" and _required_head(yaw_t, r, e) > L:
        largest_free = min(L / r, L + e) if r > 0 else L + e  # gaze yaw the head can cover within L
        turn = float(np.sign(yaw_t) * (abs(yaw_t) - largest_free))
    if mode == "body":
        twist = float(np.clip(0.3 * turn, -20.0, 20.0))
        yaw = pose.yaw + np.deg2rad(turn - twist)
    elif mode == "twist":
        twist = float(np.clip(turn, -params.max_twist_deg, params.max_twist_deg))
        turn = twist
        yaw = pose.yaw
    else:
        twist, yaw = 0.0, pose.yaw
    lean = 0.0
    if mode != "none" and pitch_t < 0:
        excess = _required_head(pitch_t, r, e) - params.head_pitch_down_deg
        if excess > 0:
            lean = float(min(excess, params.max_lean_deg))
    rots = pose.rotations.copy()
    rots[_J["spine"]] = rot_z(np.deg2rad(twist)) @ rot_x(np.deg2rad(-lean)) @ rots[_J["spine"]]
    out = Pose(pose.root, float(yaw), rots, pose.eye_rotations)
    return out, {
        "torso_turn_deg": round(turn, 3),
        "spine_twist_deg": round(twist, 3),
        "torso_lean_deg": round(lean, 3),
    }


# --------------------------------------------------------------------------- arms


def two_bone_ik(
    root: np.ndarray, goal: np.ndarray, l1: float, l2: float, pole: np.ndarray
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Analytic two-bone IK: the middle joint and end of a chain of lengths ``l1``, ``l2``
    (metres) from ``root`` (3,) towards ``goal`` (3,), bending towards ``pole`` (3,)
    (a direction). Returns (middle (3,), end (3,), reached): an unreachable goal is
    approached along the straight line as far as the chain allows."""
    root = np.asarray(root, dtype=np.float64)
    d_vec = np.asarray(goal, dtype=np.float64) - root
    d = float(np.linalg.norm(d_vec))
    u = d_vec / d if d > 1e-9 else np.array([0.0, 0.0, -1.0])
    lo, hi = abs(l1 - l2) + 1e-6, (l1 + l2) * (1.0 - 1e-6)
    reached = lo <= d <= hi
    d = float(np.clip(d, lo, hi))
    p = np.asarray(pole, dtype=np.float64)
    v = p - (p @ u) * u
    if np.linalg.norm(v) < 1e-6:
        v = np.cross(u, [1.0, 0.0, 0.0])
        if np.linalg.norm(v) < 1e-6:
            v = np.cross(u, [0.0, 1.0, 0.0])
    v = _unit(v)
    cos_a = (l1 * l1 + d * d - l2 * l2) / (2 * l1 * d)
    a = float(np.arccos(np.clip(cos_a, -1.0, 1.0)))
    mid = root + l1 * (np.cos(a) * u + np.sin(a) * v)
    end = root + d * u
    return mid, end, bool(reached)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking direction ``a`` (3,) to direction ``b`` (3,)."""
    a, b = _unit(np.asarray(a, dtype=np.float64)), _unit(np.asarray(b, dtype=np.float64))
    v, c = np.cross(a, b), float(a @ b)
    if c < -1.0 + 1e-9:  # opposite: half a turn about any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        return Rotation.from_rotvec(np.pi * _unit(axis)).as_matrix()
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _set_arm(
    model: Mannequin,
    pose: Pose,
    side: str,
    goal: np.ndarray,
    pole: np.ndarray,
    T: np.ndarray | None = None,
    wrist_roll: float = 0.0,
    hand_to: np.ndarray | None = None,
) -> tuple[Pose, bool]:
    """Shoulder and elbow rotations putting the ``side`` wrist at ``goal`` (3,) world; the
    hand continues the forearm (rolled by ``wrist_roll`` radians) or, with ``hand_to`` (3,),
    points at that world point."""
    if T is None:
        T = forward_kinematics(model, pose)
    js, je = _J[f"shoulder_{side}"], _J[f"elbow_{side}"]
    S = T[js, :3, 3]
    Rparent = T[_J["chest"], :3, :3]
    l1, l2 = model.lengths["upper_arm"], model.lengths["forearm"]
    E, W, reached = two_bone_ik(S, goal, l1, l2, pole)
    zs = -_unit(E - S)  # the upper arm hangs along its frame's -z
    f = _unit(W - E)
    perp = f - (f @ -zs) * -zs
    if np.linalg.norm(perp) < 1e-6:  # straight arm: any hinge axis, keep it horizontal-ish
        perp = np.cross(zs, np.cross(np.array([0.0, 0.0, 1.0]), zs)) + 1e-3 * np.array([0.0, 1.0, 0.0])
        perp = perp - (perp @ zs) * zs
    ys = _unit(perp)
    xs = np.cross(ys, zs)
    Rs = np.stack([xs, ys, zs], axis=1)
    phi = float(np.arctan2(f @ ys, f @ -zs))
    rots = pose.rotations.copy()
    rots[js] = Rparent.T @ Rs
    rots[je] = rot_x(phi)
    wrist = rot_z(wrist_roll)
    if hand_to is not None and np.linalg.norm(hand_to - W) > 1e-6:
        R_fore = Rs @ rots[je]  # forearm frame, world; the hand hangs along its -z
        wrist = _rotation_between(np.array([0.0, 0.0, -1.0]), R_fore.T @ (hand_to - W)) @ wrist
    rots[_J[f"wrist_{side}"]] = wrist
    return Pose(pose.root, pose.yaw, rots, pose.eye_rotations), reached


def arms_idle(
    model: Mannequin, pose: Pose, variant: str, rng: np.random.Generator, sides: tuple[str, ...] = SIDES
) -> tuple[Pose, dict]:
    """Idle arms of ``sides``: ``"arms_down"`` (hanging, slightly bent), ``"hands_front"``
    (hands together in front of the belly) or ``"hands_on_hips"``."""
    if variant not in IDLE_VARIANTS:
        raise ValueError(f"idle variant must be one of {IDLE_VARIANTS}, got {variant!r}")
    rots = pose.rotations.copy()
    if variant == "arms_down":
        for side in sides:
            sgn = 1.0 if side == "left" else -1.0
            abd, flex, elbow = rng.uniform(4.0, 12.0), rng.uniform(-6.0, 12.0), rng.uniform(4.0, 25.0)
            rots[_J[f"shoulder_{side}"]] = rot_y(np.deg2rad(sgn * abd)) @ rot_x(np.deg2rad(flex))
            rots[_J[f"elbow_{side}"]] = rot_x(np.deg2rad(elbow))
            rots[_J[f"wrist_{side}"]] = np.eye(3)
        return Pose(pose.root, pose.yaw, rots, pose.eye_rotations), {"arm_variant": variant}
    out = Pose(pose.root, pose.yaw, rots, pose.eye_rotations)
    T = forward_kinematics(model, out)
    P = T[_J["pelvis"]]
    for side in sides:
        sgn = -1.0 if side == "left" else 1.0  # lateral sign (left is -x)
        if variant == "hands_front":
            local = np.array(
                [sgn * rng.uniform(0.02, 0.06), 0.16 + 0.5 * model.radii["waist"], rng.uniform(0.02, 0.12)]
            )
            pole_local = np.array([sgn * 0.8, -0.4, -1.0])
        else:
            local = np.array(
                [
                    sgn * (0.5 * model.body.hip_width + 0.1 * model.body.girth),
                    0.02,
                    0.05 + model.lengths["hip_drop"] * 0.2,
                ]
            )
            pole_local = np.array([sgn * 1.0, -0.6, 0.1])
        goal = P[:3, :3] @ local + P[:3, 3]
        out, _ = _set_arm(model, out, side, goal, P[:3, :3] @ pole_local, T)
    return out, {"arm_variant": variant}


def _lean_to_reach(
    model: Mannequin,
    pose: Pose,
    goals: list[np.ndarray],
    lean_deg: float,
    side: str | None = None,
    max_lean_deg: float = 40.0,
) -> tuple[Pose, float, np.ndarray]:
    """Bend the spine forward by ``lean_deg``, and further in 8-degree steps up to
    ``max_lean_deg`` until the wrist goals (3,) are within the arms' reach. Returns the
    pose, the lean used (degrees) and its FK transforms."""
    reach = 0.97 * (model.lengths["upper_arm"] + model.lengths["forearm"])
    spine = pose.rotations[_J["spine"]]
    sides = (side,) if side else SIDES
    lean = lean_deg
    while True:
        rots = pose.rotations.copy()
        rots[_J["spine"]] = rot_x(np.deg2rad(-lean)) @ spine
        cur = Pose(pose.root, pose.yaw, rots, pose.eye_rotations)
        T = forward_kinematics(model, cur)
        far = max(min(float(np.linalg.norm(g - T[_J[f"shoulder_{s}"], :3, 3])) for s in sides) for g in goals)
        if far <= reach or lean >= max_lean_deg:
            return cur, float(lean), T
        lean = min(lean + 8.0, max_lean_deg)


def set_arms(
    model: Mannequin,
    pose: Pose,
    activity: str,
    rng: np.random.Generator,
    target: np.ndarray | None = None,
    normal: np.ndarray | None = None,
    desk: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> tuple[Pose, dict]:
    """Arms acting out ``activity`` (:data:`ACTIVITIES`).

    target: (3,) world gaze target (pointing, touching, reaching); normal: (3,) surface
    normal at the target (touching: the hand lands beside the target, not on it);
    desk: (front_center (3,) world point on the desk's front edge at its top, into (3,)
    horizontal unit vector from the person into the desk, top_z) for typing.
    Returns the pose and factors: ``arm_variant``, ``active_arm``, ``reached`` (for
    touching/typing: whether the hand(s) got there).
    """
    if activity not in ACTIVITIES:
        raise ValueError(f"activity must be one of {ACTIVITIES}, got {activity!r}")
    if activity == "idle":
        return arms_idle(model, pose, IDLE_VARIANTS[int(rng.integers(len(IDLE_VARIANTS)))], rng)
    T = forward_kinematics(model, pose)
    Rc = T[_J["chest"], :3, :3]
    info: dict[str, Any] = {"arm_variant": activity}
    if activity == "typing":
        if desk is None:
            raise ValueError("typing needs the desk (front_center, into, top_z)")
        front, into, top = desk
        into = _unit(np.array([into[0], into[1], 0.0]))
        lateral = np.array([into[1], -into[0], 0.0])  # to the person's right
        goals = {}
        for side, sgn in (("left", -1.0), ("right", 1.0)):
            goal = front + into * rng.uniform(0.1, 0.2) + lateral * sgn * rng.uniform(0.1, 0.2)
            goal = goal - into * 0.8 * model.lengths["hand"]
            goal[2] = top + 0.035
            goals[side] = goal
        pose, lean, T = _lean_to_reach(model, pose, list(goals.values()), float(rng.uniform(3.0, 12.0)))
        reached_all = True
        for side, sgn in (("left", -1.0), ("right", 1.0)):
            pole = -into * 0.5 + _DOWN + lateral * sgn * 0.8
            pose, ok = _set_arm(model, pose, side, goals[side], pole, T, wrist_roll=sgn * np.pi / 2)
            reached_all &= ok
        info.update(active_arm="both", reached=bool(reached_all), reach_lean_deg=round(lean, 2))
        return pose, info
    if activity == "holding":
        side = SIDES[int(rng.integers(2))]
        sgn = -1.0 if side == "left" else 1.0
        C = T[_J["chest"]]
        local = np.array([sgn * rng.uniform(0.05, 0.15), rng.uniform(0.3, 0.4), rng.uniform(-0.05, 0.1)])
        goal = C[:3, :3] @ local + C[:3, 3]
        pose, ok = _set_arm(model, pose, side, goal, Rc @ np.array([sgn * 0.7, -0.3, -1.0]), T)
        other = "right" if side == "left" else "left"
        pose = arms_idle(model, pose, "arms_down", rng, (other,))[0]
        info.update(active_arm=side, reached=bool(ok))
        return pose, info
    if target is None:
        raise ValueError(f"{activity} needs the target")
    target = np.asarray(target, dtype=np.float64)
    yaw_t, _ = yaw_pitch_of(Rc.T @ (target - T[_J["chest"], :3, 3]))
    side = "left" if yaw_t > 0 else "right"
    if abs(yaw_t) < np.deg2rad(10):
        side = SIDES[int(rng.integers(2))]
    sgn = -1.0 if side == "left" else 1.0
    S = T[_J[f"shoulder_{side}"], :3, 3]
    reach = model.lengths["upper_arm"] + model.lengths["forearm"]
    u = _unit(target - S)
    pole = _DOWN + Rc @ np.array([sgn * 0.4, -0.3, 0.0])
    if activity == "pointing":
        goal = S + 0.97 * reach * u
        ok = True
    elif activity == "reaching":
        goal = S + min(float(np.linalg.norm(target - S)) - 0.1, 0.95 * reach) * u
        ok = True
    else:  # touching: the finger tips land beside the target on its surface
        n = _unit(np.asarray(normal, dtype=np.float64)) if normal is not None else -u
        side_dir = np.cross(n, [0.0, 0.0, 1.0])
        if np.linalg.norm(side_dir) < 0.2:
            side_dir = np.cross(n, u)
        side_dir = _unit(side_dir)
        touch = target + 0.015 * n + side_dir * rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.08)
        goal = touch - 0.85 * model.lengths["hand"] * _unit(touch - S)
        pose, lean, T = _lean_to_reach(model, pose, [goal], 0.0, side)
        S = T[_J[f"shoulder_{side}"], :3, 3]
        goal = touch - 0.85 * model.lengths["hand"] * _unit(touch - S)
        ok = float(np.linalg.norm(goal - S)) <= 0.99 * reach
        info["reach_lean_deg"] = round(lean, 2)
        pose, _ = _set_arm(model, pose, side, goal, pole, T, hand_to=touch)
        pose = arms_idle(model, pose, "arms_down", rng, ("right" if side == "left" else "left",))[0]
        info.update(active_arm=side, reached=bool(ok))
        return pose, info
    pose, _ = _set_arm(model, pose, side, goal, pole, T)
    other = "right" if side == "left" else "left"
    pose = arms_idle(model, pose, "arms_down", rng, (other,))[0]
    info.update(active_arm=side, reached=bool(ok))
    return pose, info


# --------------------------------------------------------------------------- head and eyes


def eyeball_rotation(R_head: np.ndarray, center: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 3) head-frame rotation of an eyeball at world ``center`` (3,) so that its pupil
    axis (+y) points at world ``target`` (3,); ``R_head``: (3, 3) head-to-world rotation."""
    yaw, pitch = yaw_pitch_of(R_head.T @ (np.asarray(target, dtype=np.float64) - center))
    return yaw_pitch_rotation(yaw, pitch)


def look_at(
    model: Mannequin, pose: Pose, target: np.ndarray, params: GazeParams, iterations: int = 3
) -> GazeResult:
    """Turn head and eyes of ``pose`` to ``target`` (3,) world, metres.

    The head takes ``head_eye_ratio`` of the gaze shift relative to the chest (more when
    the eyes would pass ``eye_limit_deg``; clamped to the head's range); it is split
    between the neck (``neck_share``) and the head joint so that the head's orientation
    relative to the chest is exactly ``Rz(head_yaw) @ Rx(head_pitch)``. Because the eye
    moves as the head turns, this is iterated. The eyeballs then point exactly at the
    target, and ``gaze = unit(target - eye)``.
    """
    target = np.asarray(target, dtype=np.float64)
    if target.shape != (3,):
        raise ValueError(f"target must be a (3,) point, got shape {target.shape}")
    r = params.head_eye_ratio
    e = np.deg2rad(params.eye_limit_deg)
    ylim = np.deg2rad(params.head_yaw_limit_deg)
    pdown, pup = np.deg2rad(params.head_pitch_down_deg), np.deg2rad(params.head_pitch_up_deg)
    ns = params.neck_share
    C = chain_transform(model, pose, "chest")  # unaffected by the neck and head
    Rc, tc = C[:3, :3], C[:3, 3]
    Rc_T = Rc.T
    off_neck, off_head = model.offsets[_J["neck"]], model.offsets[_J["head"]]
    t_neck = tc + Rc @ off_neck
    rots = pose.rotations.copy()
    hy = hp = 0.0
    for _ in range(max(1, iterations)):
        Rn = Rc @ rots[_J["neck"]]
        Rh = Rn @ rots[_J["head"]]
        eye = t_neck + Rn @ off_head + Rh @ model.eye_local
        d = target - eye
        if np.linalg.norm(d) < 1e-6:
            raise ValueError("the target coincides with the eye")
        yaw, pitch = yaw_pitch_of(Rc_T @ d)
        hy = yaw - float(np.clip(yaw - r * yaw, -e, e))
        hy = float(np.clip(hy, -ylim, ylim))
        hp = pitch - float(np.clip(pitch - r * pitch, -e, e))
        hp = float(np.clip(hp, -pdown, pup))
        neck = yaw_pitch_rotation(ns * hy, ns * hp)
        rots[_J["neck"]] = neck
        rots[_J["head"]] = neck.T @ yaw_pitch_rotation(hy, hp)
    cur = Pose(pose.root, pose.yaw, rots, pose.eye_rotations)
    T = forward_kinematics(model, cur)
    Rh = T[_J["head"], :3, :3]
    eye = head_point(T, model.eye_local)
    gaze = _unit(target - eye)
    centers = eye_centers_world(model, T)
    eyes = np.stack([eyeball_rotation(Rh, c, target) for c in centers])
    ball = tuple(float(np.degrees(np.arccos(np.clip(R[1, 1], -1.0, 1.0)))) for R in eyes)
    ey, ep = yaw_pitch_of(Rh.T @ gaze)
    lim = params.eye_limit_deg
    ok = (
        abs(np.degrees(ey)) <= lim + 1.0
        and abs(np.degrees(ep)) <= lim + 1.0
        and max(ball) <= lim * np.sqrt(2.0) + 8.0
    )
    final = Pose(cur.root, cur.yaw, cur.rotations, eyes)
    return GazeResult(
        final,
        T,
        eye,
        gaze,
        float(np.degrees(hy)),
        float(np.degrees(hp)),
        float(np.degrees(ey)),
        float(np.degrees(ep)),
        (ball[0], ball[1]),
        bool(ok),
    )


def draw_gaze_params(
    rng: np.random.Generator,
    ratio_mean: float,
    ratio_std: float,
    eye_limit_deg: float,
    torso_follow_deg: float,
) -> GazeParams:
    """Per-person head-eye parameters: the ratio drawn from N(mean, std) clipped to
    [0.1, 0.95]; the limits as given."""
    ratio = float(np.clip(rng.normal(ratio_mean, ratio_std), 0.1, 0.95))
    return GazeParams(head_eye_ratio=ratio, eye_limit_deg=eye_limit_deg, torso_follow_deg=torso_follow_deg)
