"""Incidental arm poses of the ``balanced`` behaviour: arms that do not line up with the gaze.

On GFIE, people mostly look at things without pointing at or reaching for them; their arms
hang at their sides, rest in pockets, on the table or crossed, or hold a phone or a cup that
is not what they look at. :func:`incidental_arms` poses both arms in one of
:data:`INCIDENTAL_VARIANTS` (those a posture allows: :func:`variants_for`), with the same
two-bone inverse kinematics as :mod:`synthgaze.people.behaviour`, and never looks at the gaze
target: the head and eyes stay the only cue.

A variant that carries an object (``carry_phone``, ``carry_cup``) returns which hand holds
it and the object kind; the sampler builds the object (:func:`carried_item`), which is a
distractor, never the gaze target.

Every function is pure; randomness comes from the ``numpy.random.Generator`` passed in.
Frames (pelvis / chest): x lateral (left is -x), y forward, z up, metres.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from synthgaze.people.behaviour import SIDES, _set_arm, _unit, arms_idle
from synthgaze.people.kinematics import JOINT_INDEX, Pose, forward_kinematics
from synthgaze.people.mannequin import Mannequin
from synthgaze.scenes.placement import LayoutItem
from synthgaze.scenes.props import PROP_KINDS

# Standing and seated variants; ``hands_on_desk`` needs a desk in front of the seat.
INCIDENTAL_VARIANTS = (
    "arms_down",
    "hands_front",
    "hands_on_hips",
    "hands_in_pockets",
    "arms_crossed",
    "hands_behind_back",
    "carry_phone",
    "carry_cup",
    "hands_on_lap",
    "hands_on_desk",
)
_STANDING = ("arms_down", "hands_front", "hands_on_hips", "hands_in_pockets", "arms_crossed",
             "hands_behind_back", "carry_phone", "carry_cup")
_SITTING = ("arms_down", "hands_on_lap", "arms_crossed", "carry_phone", "carry_cup")
CARRIED_KINDS = {"carry_phone": "phone", "carry_cup": "mug"}

_J = JOINT_INDEX


def variants_for(posture: str, desk: bool) -> tuple[str, ...]:
    """The incidental variants a ``posture`` (``"standing"`` / ``"sitting"``) allows; a seat
    with a desk adds ``hands_on_desk``."""
    if posture == "standing":
        return _STANDING
    return _SITTING + (("hands_on_desk",) if desk else ())


def _lateral(side: str) -> float:
    return -1.0 if side == "left" else 1.0


def incidental_arms(
    model: Mannequin,
    pose: Pose,
    variant: str,
    rng: np.random.Generator,
    desk: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> tuple[Pose, dict[str, Any]]:
    """Both arms of ``pose`` in the incidental ``variant`` (:data:`INCIDENTAL_VARIANTS`).

    desk: (front_center (3,), into (3,), top_z) as for typing (``hands_on_desk`` only).
    Returns the pose and factors ``arm_variant``, ``active_arm`` (the hand that carries an
    object, or ``"none"``), ``carried_object`` (the kind carried, or ``""``) and ``reached``.
    """
    if variant not in INCIDENTAL_VARIANTS:
        raise ValueError(f"incidental variant must be one of {INCIDENTAL_VARIANTS}, got {variant!r}")
    info: dict[str, Any] = {"arm_variant": variant, "active_arm": "none", "carried_object": "", "reached": True}
    if variant in ("arms_down", "hands_front", "hands_on_hips"):
        out, _ = arms_idle(model, pose, variant, rng)
        return out, info
    T = forward_kinematics(model, pose)
    P, C = T[_J["pelvis"]], T[_J["chest"]]
    waist = model.radii["waist"]
    out = pose
    if variant in CARRIED_KINDS:
        side = SIDES[int(rng.integers(2))]
        sgn = _lateral(side)
        if variant == "carry_phone":  # a phone held low in front, screen up, not looked at
            local = np.array([sgn * rng.uniform(0.08, 0.18), rng.uniform(0.22, 0.32), rng.uniform(-0.32, -0.2)])
            goal, pole = C[:3, :3] @ local + C[:3, 3], C[:3, :3] @ np.array([sgn * 0.8, -0.3, -1.0])
        else:  # a cup held at the side, forearm forward
            local = np.array([sgn * (0.5 * model.body.hip_width + rng.uniform(0.04, 0.1)),
                              rng.uniform(0.18, 0.28), rng.uniform(0.1, 0.22)])
            goal, pole = P[:3, :3] @ local + P[:3, 3], P[:3, :3] @ np.array([sgn * 0.3, -0.5, -1.0])
        out, ok = _set_arm(model, out, side, goal, pole, T)
        out = arms_idle(model, out, "arms_down", rng, ("right" if side == "left" else "left",))[0]
        info.update(active_arm=side, carried_object=CARRIED_KINDS[variant], reached=bool(ok))
        return out, info
    if variant == "hands_on_desk":
        if desk is None:
            raise ValueError("hands_on_desk needs the desk (front_center, into, top_z)")
        front, into, top = desk
        into = _unit(np.array([into[0], into[1], 0.0]))
        lateral = np.array([into[1], -into[0], 0.0])
        ok_all = True
        for side in SIDES:
            sgn = _lateral(side)
            goal = front + into * rng.uniform(0.0, 0.1) + lateral * sgn * rng.uniform(0.12, 0.3)
            goal[2] = top + 0.04
            pole = -into * 0.5 + np.array([0.0, 0.0, -1.0]) + lateral * sgn * 0.8
            out, ok = _set_arm(model, out, side, goal, pole, T, wrist_roll=sgn * np.pi / 2)
            ok_all &= ok
        info["reached"] = bool(ok_all)
        return out, info
    for side in SIDES:
        sgn = _lateral(side)
        if variant == "hands_in_pockets":
            local = np.array([sgn * (0.5 * model.body.hip_width + 0.3 * waist),
                              rng.uniform(0.02, 0.07), -model.lengths["hip_drop"] - rng.uniform(0.02, 0.08)])
            R, t, pole_local = P[:3, :3], P[:3, 3], np.array([sgn * 1.0, -0.7, 0.0])
        elif variant == "arms_crossed":  # each hand on the other upper arm, in front of the chest
            local = np.array([-sgn * rng.uniform(0.1, 0.15), 0.6 * waist + rng.uniform(0.14, 0.2),
                              rng.uniform(-0.16, -0.08) + (0.03 if side == "left" else 0.0)])
            R, t, pole_local = C[:3, :3], C[:3, 3], np.array([sgn * 1.0, 0.2, -1.0])
        elif variant == "hands_behind_back":
            local = np.array([sgn * rng.uniform(0.02, 0.07), -(waist + rng.uniform(0.06, 0.1)),
                              rng.uniform(0.0, 0.1)])
            R, t, pole_local = P[:3, :3], P[:3, 3], np.array([sgn * 1.0, -0.4, 0.0])
        else:  # hands_on_lap: on the thighs
            local = np.array([sgn * rng.uniform(0.06, 0.14), rng.uniform(0.18, 0.3), rng.uniform(0.02, 0.07)])
            R, t, pole_local = P[:3, :3], P[:3, 3], np.array([sgn * 1.0, -0.3, -0.5])
        out, _ = _set_arm(model, out, side, R @ local + t, R @ pole_local, T)
    return out, info


def carried_item(
    model: Mannequin, T: np.ndarray, side: str, kind: str, name: str, rng: np.random.Generator
) -> LayoutItem:
    """The object a ``carry_*`` variant holds: a ``kind`` prop (:data:`synthgaze.scenes.props.PROP_KINDS`)
    in the ``side`` hand of joint transforms ``T`` (17, 4, 4), upright (a cup) or lying in
    the palm (a phone), turned by a random yaw; never a gaze target (``target=False``)."""
    W = T[_J[f"wrist_{side}"]]
    center = W[:3, 3] + W[:3, :3] @ np.array([0.0, 0.0, -0.6 * model.lengths["hand"]])
    v, f, c = PROP_KINDS[kind].held(rng).arrays()
    a = float(rng.uniform(-np.pi, np.pi))
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    if kind == "phone":  # the screen (the prop's front, +y) faces up
        R = R @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    v = v @ R.T
    v = v - 0.5 * (v.min(axis=0) + v.max(axis=0)) + center
    return LayoutItem(name, "object", v, f, c, False, 0.5, 0.0)
