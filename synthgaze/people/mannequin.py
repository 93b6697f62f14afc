"""Mannequin identities: bodies drawn per identity, and the meshes and landmarks built from them.

A :class:`Mannequin` is one identity ready to be posed: its :class:`Body` (drawn from
``seeding.identity_rng(seed, person_id)`` only, so it looks the same in every frame), the
rest offsets of the skeleton of :mod:`synthgaze.people.kinematics`, one rigid mesh part per bone
(:data:`~synthgaze.people.kinematics.PARTS`), built from surfaces of revolution (capsules,
ellipsoids) and boxes of :mod:`synthgaze.scenes.meshes`, coloured with per-face colours (skin,
clothing with stripes or checks, hair, eyes with dark pupils), and its head landmarks.
Nothing here draws or imports a renderer.

Parts are built in their joint's frame (metres; see :mod:`synthgaze.people.kinematics` for the
person frame: x right, y forward, z up). The head carries the face landmarks: COCO-17
``nose``, ``left_eye``/``right_eye`` (the front of each eyeball in the rest pose),
``left_ear``/``right_ear``, and ``bridge``, the point between the eyes on the face
surface, which is the person's eye position as GFIE annotates it
(:attr:`Mannequin.eye_local`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from synthgaze.people.kinematics import JOINT_INDEX, N_JOINTS, PARTS
from synthgaze.scenes.meshes import (
    MeshParts,
    box,
    capsule_profile,
    ellipsoid,
    revolve,
    revolve_cells,
    rgba8,
    rot_x,
)

SKIN_TONES = (
    (0.98, 0.87, 0.77),
    (0.95, 0.79, 0.66),
    (0.89, 0.69, 0.53),
    (0.80, 0.58, 0.42),
    (0.67, 0.46, 0.32),
    (0.52, 0.35, 0.24),
    (0.38, 0.25, 0.17),
    (0.28, 0.18, 0.12),
)
HAIR_COLORS = (
    (0.06, 0.05, 0.05),
    (0.18, 0.11, 0.07),
    (0.33, 0.21, 0.12),
    (0.55, 0.40, 0.22),
    (0.80, 0.66, 0.40),
    (0.55, 0.22, 0.10),
    (0.55, 0.55, 0.55),
    (0.85, 0.85, 0.82),
)
IRIS_COLORS = ((0.25, 0.15, 0.08), (0.12, 0.08, 0.05), (0.25, 0.40, 0.55), (0.30, 0.40, 0.25))
BOTTOM_COLORS = (
    (0.15, 0.22, 0.38),
    (0.10, 0.10, 0.12),
    (0.35, 0.35, 0.38),
    (0.62, 0.55, 0.40),
    (0.30, 0.24, 0.18),
    (0.20, 0.30, 0.22),
    (0.55, 0.15, 0.15),
    (0.80, 0.78, 0.72),
)
HAIR_STYLES = ("short", "long", "bald", "bun")
TOP_PATTERNS = ("plain", "stripes", "checks", "two_tone")


# --------------------------------------------------------------------------- identity


@dataclass(frozen=True)
class Body:
    """A mannequin identity's shape and looks (constant across the frames it appears in).

    height: nominal stature, metres (head top above the floor when standing at rest is
        within a few cm of it); leg_ratio / arm_ratio: multipliers of limb lengths;
    shoulder_width: distance between the shoulder joints, metres; hip_width: between the
        hip joints, metres; head_scale: multiplier of head size; girth: multiplier of limb
        and torso thickness; torso_depth: front-back / side-side ratio of the torso;
    colours: sRGB in [0, 1]; hair_style: one of :data:`HAIR_STYLES`; top_pattern: one of
        :data:`TOP_PATTERNS`; pattern_period: stripe/check size, metres; sleeves: "long"
        or "short"; ipd: distance between the eyeball centres, metres.
    """

    height: float
    leg_ratio: float
    arm_ratio: float
    shoulder_width: float
    hip_width: float
    head_scale: float
    girth: float
    torso_depth: float
    ipd: float
    skin: tuple[float, float, float]
    hair: tuple[float, float, float]
    hair_style: str
    iris: tuple[float, float, float]
    top: tuple[float, float, float]
    top2: tuple[float, float, float]
    top_pattern: str
    pattern_period: float
    sleeves: str
    bottom: tuple[float, float, float]
    shoes: tuple[float, float, float]

    def factors(self) -> dict[str, Any]:
        """Every field as JSON-serialisable python values."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            out[k] = (
                [round(float(x), 4) for x in v]
                if isinstance(v, tuple)
                else (v if isinstance(v, str) else round(float(v), 4))
            )
        return out


def _jitter(rng: np.random.Generator, color: tuple[float, ...], amount: float) -> tuple[float, float, float]:
    c = np.clip(np.asarray(color, dtype=np.float64) * (1.0 + amount * rng.standard_normal(3)), 0.0, 1.0)
    return (float(c[0]), float(c[1]), float(c[2]))


def _random_cloth(rng: np.random.Generator) -> tuple[float, float, float]:
    """A clothing colour: HSV with varied saturation and value, as sRGB in [0, 1]."""
    import colorsys

    h = rng.random()
    s = rng.choice([rng.uniform(0.0, 0.15), rng.uniform(0.3, 0.9)])
    v = rng.uniform(0.2, 0.95)
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (float(r), float(g), float(b))


def sample_body(rng: np.random.Generator) -> Body:
    """Draw an identity's body from ``rng`` (use ``seeding.identity_rng(seed, person_id)``)."""
    height = float(np.clip(rng.normal(1.72, 0.09), 1.50, 1.98))
    pick = lambda seq: seq[int(rng.integers(len(seq)))]
    top_pattern = pick(TOP_PATTERNS) if rng.random() < 0.55 else "plain"
    return Body(
        height=height,
        leg_ratio=float(rng.uniform(0.94, 1.06)),
        arm_ratio=float(rng.uniform(0.95, 1.05)),
        shoulder_width=float(0.205 * height * rng.uniform(0.88, 1.1)),
        hip_width=float(0.1 * height * rng.uniform(0.9, 1.12)),
        head_scale=float(rng.uniform(0.93, 1.07)),
        girth=float(rng.uniform(0.85, 1.3)),
        torso_depth=float(rng.uniform(0.55, 0.75)),
        ipd=float(rng.uniform(0.058, 0.068)),
        skin=_jitter(rng, pick(SKIN_TONES), 0.04),
        hair=_jitter(rng, pick(HAIR_COLORS), 0.08),
        hair_style=pick(HAIR_STYLES),
        iris=pick(IRIS_COLORS),
        top=_random_cloth(rng),
        top2=_random_cloth(rng),
        top_pattern=top_pattern,
        pattern_period=float(rng.uniform(0.03, 0.08)),
        sleeves="long" if rng.random() < 0.6 else "short",
        bottom=_jitter(rng, pick(BOTTOM_COLORS), 0.1),
        shoes=_jitter(
            rng, pick(((0.08, 0.08, 0.08), (0.35, 0.2, 0.1), (0.9, 0.9, 0.9), (0.2, 0.2, 0.3))), 0.1
        ),
    )


@dataclass(frozen=True)
class PartTemplate:
    """One body part in its joint's frame: vertices (V, 3) float64 metres, faces (F, 3)
    int64, face_colors (F, 4) uint8; joint: index into :data:`JOINTS`."""

    name: str
    joint: int
    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray


@dataclass(frozen=True)
class Mannequin:
    """A posable identity: skeleton, part meshes and head landmarks.

    body: the identity's :class:`Body`. offsets: (17, 3) rest offset of each joint from its
    parent, metres, parent frame. root_height: pelvis height above the floor when standing
    at rest. lengths: bone lengths by name (``upper_arm``, ``forearm``, ``hand``, ``thigh``,
    ``shin``, ``ankle_height``, ``foot_length``, ``hip_drop``), metres. radii: thickness of
    limbs by name (``thigh``, ``upper_arm``, ...), metres. parts: the rigid parts except
    the eyeballs, in :data:`PARTS` order. eyeball: (vertices (E, 3), faces, face_colors) of
    one eyeball centred at its own origin, pupil along +y. eye_centers: (2, 3) left/right
    eyeball centres, head frame. landmarks: head-frame (3,) points:
    :data:`~synthgaze.people.kinematics.HEAD_LANDMARKS`
    plus ``bridge`` and ``head_center``. eye_local: the ``bridge`` landmark (Person.eye).
    head_points: (K, 3) points on the head surface, head frame. face_points: (M, 3) points of
    the face (eyes, brows, nose, mouth region), head frame. skin: None for the capsule
    bodies (rigid parts); for the skinned ones (:mod:`synthgaze.people.body_mesh`) the
    :class:`~synthgaze.people.body_mesh.SkinnedBody` that :func:`~synthgaze.people.bodies.posed_parts`
    deforms (``parts`` then hold its rest-pose parts).
    """

    body: Body
    offsets: np.ndarray
    root_height: float
    lengths: dict[str, float]
    radii: dict[str, float]
    parts: tuple[PartTemplate, ...]
    eyeball: tuple[np.ndarray, np.ndarray, np.ndarray]
    eye_centers: np.ndarray
    landmarks: dict[str, np.ndarray]
    head_points: np.ndarray
    face_points: np.ndarray
    skin: Any = None

    @property
    def eye_local(self) -> np.ndarray:
        """(3,) the eye point (``bridge`` landmark), head frame, metres."""
        return self.landmarks["bridge"]

    @property
    def n_faces(self) -> int:
        """Triangles of one posed mannequin (parts plus both eyeballs)."""
        return int(sum(len(p.faces) for p in self.parts) + 2 * len(self.eyeball[1]))


def _pattern_colors(
    cells: np.ndarray, body: Body, base: tuple[float, ...], pattern: str, sectors: int = 2
) -> np.ndarray:
    """(F, 4) uint8 face colours of a clothing part from its faces' (ring, segment) cells
    (:func:`revolve_cells`; rings one half pattern period apart): stripes alternate by
    ring, checks by ring and groups of ``sectors`` segments, two_tone splits at mid height."""
    a, b = rgba8(base), rgba8(body.top2)
    n = len(cells)
    if pattern == "plain":
        return np.tile(a, (n, 1))
    ring, seg = cells[:, 0], cells[:, 1]
    if pattern == "stripes":
        sel = ring % 2 == 0
    elif pattern == "checks":
        sel = (ring + seg // sectors) % 2 == 0
    else:  # two_tone: the upper part in the second colour
        sel = ring < 0.5 * (ring.max() + ring.min())
    out = np.tile(b, (n, 1))
    out[sel] = a
    return out


def _profile(z0: float, z1: float, step: float) -> np.ndarray:
    """Profile heights from z0 to z1 about ``step`` apart (at least 3 points)."""
    return np.linspace(z0, z1, max(3, round((z1 - z0) / step) + 1))


def _face_centroids(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return v[f].mean(axis=1)


def _add_hair(body: Body, hs: float, c: np.ndarray, axes: tuple[float, float, float], mp: MeshParts) -> None:
    """Add ``body``'s hair to the head mesh ``mp`` (head frame, metres): a slightly larger
    shell of the skull ellipsoid (centre ``c`` (3,), semi-axes ``axes``), kept above a
    hairline tilted from the forehead to the nape, and a bun for that style."""
    ax, ay, az = axes
    sv, sf = ellipsoid((ax * 1.07, ay * 1.07, az * 1.06), rings=10, segments=16)
    sv = sv + c
    cen = _face_centroids(sv, sf) - c
    low = {"short": -0.25, "long": -1.0, "bun": -0.3}[body.hair_style]
    hairline = np.where(cen[:, 1] > 0, 0.42 * az * cen[:, 1] / ay, low * az * (-cen[:, 1] / ay))
    hairline = np.maximum(hairline, 0.25 * az * np.clip(cen[:, 1] / ay, 0, 1))
    keep = cen[:, 2] > hairline
    if body.hair_style == "long":  # no hair over the face
        keep &= ~((cen[:, 1] > 0.3 * ay) & (cen[:, 2] < 0.42 * az))
    used, inv = np.unique(sf[keep], return_inverse=True)
    mp.add(sv[used], inv.reshape(-1, 3), body.hair)
    if body.hair_style == "bun":
        bv, bf = ellipsoid((0.04 * hs, 0.035 * hs, 0.035 * hs), rings=4, segments=8)
        mp.add(bv + c + [0.0, -0.95 * ay, 0.55 * az], bf, body.hair)


def head_samples(mp: MeshParts, c: np.ndarray, tip: np.ndarray, bridge: np.ndarray, eye_centers: np.ndarray,
                 re: float, ear_pts: list[np.ndarray], head_v: np.ndarray, nose_v: np.ndarray, mouth_v: np.ndarray,
                 ay: float, ze: float, zm: float, hs: float) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """A built head's landmarks, its sampled surface points (about 400 of ``mp``'s vertices)
    and its face points (the skull's vertices in front of the face, the nose, the mouth and the
    eyes' surface points), the same for every kind of head (head frame, metres)."""
    landmarks = {
        "nose": tip,
        "left_eye": eye_centers[0] + [0.0, re, 0.0],
        "right_eye": eye_centers[1] + [0.0, re, 0.0],
        "left_ear": ear_pts[0],
        "right_ear": ear_pts[1],
        "bridge": bridge,
        "head_center": c.copy(),
    }
    v_all, _, _ = mp.arrays()
    head_points = v_all[:: max(1, len(v_all) // 400)].copy()
    rel = head_v - c
    face_sel = (
        (rel[:, 1] > 0.55 * ay) & (rel[:, 2] < (ze - c[2]) + 0.035 * hs) & (rel[:, 2] > (zm - c[2]) - 0.02)
    )
    face_points = np.concatenate([head_v[face_sel], nose_v, mouth_v, eye_centers + [0.0, re, 0.0]])
    return landmarks, head_points, face_points


def _build_head(
    body: Body, hs: float, mp: MeshParts
) -> tuple[
    dict[str, np.ndarray], np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray
]:
    """Head meshes in the head frame; returns landmarks, head points, face points, eyeball,
    eye centres."""
    az = 0.065 * body.height * hs
    ay, ax = 0.86 * az, 0.68 * az
    c = np.array([0.0, 0.15 * ay, 0.083 * body.height])
    skin = body.skin
    hv, hf = ellipsoid((ax, ay, az), rings=10, segments=16)
    head_v = hv + c
    mp.add(head_v, hf, skin)

    def y_surface(x: float, z: float) -> float:  # front surface of the skull ellipsoid
        q = 1.0 - (x / ax) ** 2 - ((z - c[2]) / az) ** 2
        return float(c[1] + ay * np.sqrt(max(q, 0.0)))

    ze = c[2] + 0.05 * az
    re = 0.0125 * hs
    ex = 0.5 * body.ipd
    eye_centers = np.array([[-ex, y_surface(ex, ze) - 0.3 * re, ze], [ex, y_surface(ex, ze) - 0.3 * re, ze]])
    # eyeball: pole along +y, pupil (dark) and iris rings, sclera
    phi = np.deg2rad(np.array([180.0, 140.0, 105.0, 75.0, 45.0, 28.0, 14.0, 0.0]))
    ev, ef = revolve(re * np.cos(phi), re * np.sin(phi), 12)
    ev = ev @ rot_x(-np.pi / 2).T  # +z pole -> +y
    ang = np.degrees(np.arccos(np.clip(_face_centroids(ev, ef)[:, 1] / (re * 0.999), -1, 1)))
    ecol = np.tile(rgba8((0.95, 0.95, 0.93)), (len(ef), 1))
    ecol[ang < 30] = rgba8(body.iris)
    ecol[ang < 14] = rgba8((0.02, 0.02, 0.02))
    eyeball = (ev, ef, ecol)
    bridge = np.array([0.0, y_surface(0.0, ze), ze])
    # nose: a wedge from the bridge down to the tip
    tip = np.array([0.0, y_surface(0.0, ze - 0.42 * az) + 0.022 * hs, ze - 0.42 * az])
    nose_v = np.array(
        [
            bridge + [0, -0.004, -0.01 * hs],
            tip,
            tip + [-0.012 * hs, -0.016 * hs, -0.004],
            tip + [0.012 * hs, -0.016 * hs, -0.004],
            bridge + [-0.006, -0.01, -0.01 * hs],
            bridge + [0.006, -0.01, -0.01 * hs],
        ]
    )
    hull = trimesh.convex.convex_hull(nose_v)  # outward-wound faces
    nose_v = np.asarray(hull.vertices, dtype=np.float64)
    mp.add(nose_v, np.asarray(hull.faces, dtype=np.int64), tuple(0.93 * x for x in skin))
    # mouth and brows
    zm = ze - 0.66 * az
    lips = tuple(np.clip(np.array(skin) * np.array([0.75, 0.45, 0.45]), 0, 1))
    mv, mf = box((0.045 * hs, 0.01, 0.011 * hs), (0.0, y_surface(0.0, zm) - 0.002, zm))
    mp.add(mv, mf, lips)
    brow = tuple(0.6 * x for x in body.hair)
    for sx in (-1.0, 1.0):
        bv, bf = box(
            (0.03 * hs, 0.01, 0.006 * hs), (sx * ex, y_surface(ex, ze + 0.022 * hs) + 0.001, ze + 0.022 * hs)
        )
        mp.add(bv, bf, brow)
    # ears
    ear_pts = []
    for sx in (-1.0, 1.0):
        ev2, ef2 = ellipsoid((0.011 * hs, 0.022 * hs, 0.03 * hs), rings=4, segments=8)
        ctr = np.array([sx * ax * 0.97, c[1] - 0.12 * ay, ze - 0.15 * az])
        mp.add(ev2 + ctr, ef2, tuple(0.95 * x for x in skin))
        ear_pts.append(ctr + [sx * 0.011 * hs, 0.0, 0.0])
    if body.hair_style != "bald":
        _add_hair(body, hs, c, (ax, ay, az), mp)
    landmarks, head_points, face_points = head_samples(mp, c, tip, bridge, eye_centers, re, ear_pts, head_v, nose_v,
                                                       mv, ay, ze, zm, hs)
    return landmarks, head_points, face_points, eyeball, eye_centers


# A part before it becomes a PartTemplate: (part name, joint name, vertices (V, 3), faces (F, 3),
# colours: one sRGB triple or (F, 4) uint8), in its joint's frame.
_RawPart = tuple[str, str, np.ndarray, np.ndarray, Any]


def _dimensions(body: Body) -> tuple[dict[str, float], dict[str, float]]:
    """Bone lengths and limb radii of ``body`` by name, metres (see :class:`Mannequin`)."""
    H = body.height
    s = H / 1.72
    g = body.girth * s
    L = {
        "ankle_height": 0.039 * H,
        "shin": 0.246 * H * body.leg_ratio,
        "thigh": 0.245 * H * body.leg_ratio,
        "hip_drop": 0.035 * H,
        "spine": 0.13 * H,
        "chest": 0.115 * H,
        "shoulder_drop": 0.018 * H,
        "neck": 0.042 * H,
        "upper_arm": 0.186 * H * body.arm_ratio,
        "forearm": 0.146 * H * body.arm_ratio,
        "hand": 0.1 * H,
        "foot_length": 0.152 * H,
    }
    R = {
        "thigh": 0.072 * g,
        "knee": 0.052 * g,
        "shin": 0.048 * g,
        "ankle": 0.036 * g,
        "upper_arm": 0.043 * g,
        "elbow": 0.035 * g,
        "forearm": 0.033 * g,
        "wrist": 0.026 * g,
        "neck": 0.054 * g,
        "waist": 0.13 * g,
    }
    return L, R


def _offsets(body: Body, L: dict[str, float]) -> tuple[np.ndarray, float]:
    """(17, 3) rest offset of each joint from its parent (metres, parent frame), and the
    pelvis joint's height above the floor when standing at rest (metres)."""
    sw, hw = body.shoulder_width, body.hip_width
    off = np.zeros((N_JOINTS, 3))
    J = JOINT_INDEX
    off[J["chest"]] = (0, 0, L["spine"])
    off[J["neck"]] = (0, 0, L["chest"])
    off[J["head"]] = (0, 0, L["neck"])
    for side, sx in (("left", -1.0), ("right", 1.0)):
        off[J[f"shoulder_{side}"]] = (sx * sw / 2, 0, L["chest"] - L["shoulder_drop"])
        off[J[f"elbow_{side}"]] = (0, 0, -L["upper_arm"])
        off[J[f"wrist_{side}"]] = (0, 0, -L["forearm"])
        off[J[f"hip_{side}"]] = (sx * hw / 2, 0, -L["hip_drop"])
        off[J[f"knee_{side}"]] = (0, 0, -L["thigh"])
        off[J[f"ankle_{side}"]] = (0, 0, -L["shin"])
    root_height = L["ankle_height"] + L["shin"] + L["thigh"] + L["hip_drop"]
    return off, root_height


def _trunk_parts(body: Body, L: dict[str, float], R: dict[str, float], step: float) -> list[_RawPart]:
    """The neck, torso (chest frame), abdomen (spine frame) and pelvis (pelvis frame); the
    clothing's rings are ``step`` metres apart (half a pattern period)."""
    top, bottom = body.top, body.bottom
    sw, hw = body.shoulder_width, body.hip_width
    nv, nf = revolve(
        np.array([-0.02, -0.02, L["neck"] + 0.03, L["neck"] + 0.03]),
        np.array([0.0, R["neck"], R["neck"] * 0.95, 0.0]),
        10,
    )
    parts: list[_RawPart] = [("neck", "neck", nv, nf, body.skin)]
    chest_half = 0.5 * sw + 0.3 * R["upper_arm"]
    zt = _profile(-0.03, L["chest"] + 0.02, step)
    rt = np.interp(
        zt,
        [-0.03, 0.35 * L["chest"], 0.8 * L["chest"], L["chest"] + 0.02],
        [R["waist"] * 1.05, chest_half * 0.9, chest_half, chest_half * 0.75],
    )
    tv, tf, tc = revolve_cells(
        np.concatenate([[-0.03], zt, [L["chest"] + 0.03]]),
        np.concatenate([[0.0], rt, [0.0]]),
        14,
        1.0,
        body.torso_depth,
    )
    parts.append(("torso", "chest", tv, tf, _pattern_colors(tc, body, top, body.top_pattern)))
    za = _profile(-0.01, L["spine"] + 0.02, step)
    ra = np.interp(za, [-0.01, L["spine"] + 0.02], [R["waist"] * 1.08, R["waist"] * 1.02])
    av, af, ac = revolve_cells(
        np.concatenate([[-0.01], za, [L["spine"] + 0.02]]),
        np.concatenate([[0.0], ra, [0.0]]),
        14,
        1.0,
        body.torso_depth * 1.1,
    )
    abdomen_pattern = body.top_pattern if body.top_pattern != "two_tone" else "plain"
    parts.append(("abdomen", "spine", av, af, _pattern_colors(ac, body, top, abdomen_pattern)))
    ph = 0.5 * hw + 0.8 * R["thigh"]
    zp = np.array(
        [-L["hip_drop"] - 0.9 * R["thigh"], -L["hip_drop"] - 0.6 * R["thigh"], -L["hip_drop"], 0.0, 0.05]
    )
    rp = np.array([0.0, ph * 0.8, ph, ph * 0.95, R["waist"] * 1.08])
    pv, pf = revolve(
        np.concatenate([zp, [0.05]]), np.concatenate([rp, [0.0]]), 14, 1.0, body.torso_depth * 1.15
    )
    parts.append(("pelvis", "pelvis", pv, pf, bottom))
    return parts


def _limb_parts(
    body: Body, L: dict[str, float], R: dict[str, float], step: float, side: str
) -> list[_RawPart]:
    """The arm (upper arm, forearm, hand) and leg (thigh, shin, foot) of one ``side``, each in
    its joint's frame; sleeve stripes are ``step`` metres apart."""
    s = body.height / 1.72
    g = body.girth * s
    top, bottom = body.top, body.bottom
    sleeve_long = body.sleeves == "long"
    steps = max(3, round(L["upper_arm"] / step))
    z, r = capsule_profile(L["upper_arm"], R["upper_arm"], R["elbow"], 2, steps)
    v, f, cells = revolve_cells(z, r, 10)
    cols = _pattern_colors(cells, body, top, "stripes" if body.top_pattern == "stripes" else "plain")
    if not sleeve_long:
        cols[_face_centroids(v, f)[:, 2] < -0.45 * L["upper_arm"]] = rgba8(body.skin)
    parts: list[_RawPart] = [(f"upper_arm_{side}", f"shoulder_{side}", v, f, cols)]
    z, r = capsule_profile(L["forearm"], R["forearm"], R["wrist"], 2, 3)
    v, f = revolve(z, r, 10)
    parts.append((f"forearm_{side}", f"elbow_{side}", v, f, top if sleeve_long else body.skin))
    hv, hf = ellipsoid((0.016 * g, 0.042 * s, 0.5 * L["hand"]), rings=5, segments=8)
    parts.append((f"hand_{side}", f"wrist_{side}", hv + [0.0, 0.005, -0.48 * L["hand"]], hf, body.skin))
    z, r = capsule_profile(L["thigh"], R["thigh"], R["knee"], 2, 4)
    v, f = revolve(z, r, 10, 1.0, 1.05)
    parts.append((f"thigh_{side}", f"hip_{side}", v, f, bottom))
    z, r = capsule_profile(L["shin"], R["knee"], R["ankle"], 2, 4)
    v, f = revolve(z, r, 10)
    parts.append((f"shin_{side}", f"knee_{side}", v, f, bottom))
    fl = L["foot_length"]
    fv, ff = box(
        (0.09 * s, fl, L["ankle_height"] + 0.012),
        (0.0, 0.36 * fl - 0.05 * s, -0.5 * L["ankle_height"] + 0.006),
    )
    parts.append((f"foot_{side}", f"ankle_{side}", fv, ff, body.shoes))
    return parts


def build_mannequin(body: Body) -> Mannequin:
    """The posable :class:`Mannequin` of ``body``: skeleton offsets, part meshes in their
    joints' frames (metres), head landmarks (deterministic: no randomness)."""
    L, R = _dimensions(body)
    off, root_height = _offsets(body, L)
    mp = MeshParts()
    landmarks, head_points, face_points, eyeball, eye_centers = _build_head(body, body.head_scale, mp)
    raw: list[_RawPart] = [("head", "head", *mp.arrays())]
    # clothing rings half a pattern period apart
    step = 0.5 * body.pattern_period if body.top_pattern != "plain" else 0.03
    raw += _trunk_parts(body, L, R, step)
    for side in ("left", "right"):
        raw += _limb_parts(body, L, R, step, side)
    parts = []
    for name, joint, v, f, colors in raw:
        c = np.asarray(colors)
        if c.ndim == 1:
            c = np.tile(rgba8(tuple(c)), (len(f), 1))
        parts.append(PartTemplate(name, JOINT_INDEX[joint], v, f, c.astype(np.uint8)))
    order = {name: i for i, (name, _) in enumerate(PARTS)}
    parts.sort(key=lambda p: order[p.name])
    return Mannequin(
        body,
        off,
        float(root_height),
        L,
        R,
        tuple(parts),
        eyeball,
        eye_centers,
        landmarks,
        head_points,
        face_points,
    )
