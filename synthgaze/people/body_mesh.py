"""Skinned mannequin bodies: one smooth rest-pose mesh per identity, deformed by the skeleton.

``bodies: skinned`` (the default of the scene specs' ``persons`` section; ``capsule`` keeps
the rigid capsule parts of :mod:`synthgaze.people.mannequin`; ``skinned_v4`` draws format 4's
skinned bodies, without format 5's front and back: :data:`SKIN_STYLES`). A skinned identity
has the same :class:`~synthgaze.people.mannequin.Body`, skeleton (bone offsets, root height)
and landmarks as its capsule twin, so every label is the same point of the same person; what
differs is the surface drawn around the skeleton:

- the trunk, each arm and each leg are one lofted tube each: elliptic cross-sections along
  the rest pose's bones (pelvis and buttocks, waist, ribcage, shoulders, trapezius and neck;
  deltoid, upper arm, elbow, forearm, wrist; thigh, knee, calf, ankle), interpolated smoothly
  (PCHIP) so that no capsule or joint sphere shows;
- hands are a palm, a block of fingers and a thumb; feet are shoes; the head, its face and
  hair come from :mod:`synthgaze.people.face`;
- clothing: a shirt (the identity's top colour and pattern: stripes, checks or two tones,
  long or short sleeves, a neckline), a belt, trousers, shoes, over its skin tone;
- every vertex carries up to :data:`INFLUENCES` bone weights that blend across each joint
  (and tie the tops of the limbs to the trunk a little), and a posed body is the
  linear-blend skinning of the rest mesh by the frame's joint transforms
  (:func:`skin_vertices`).

The posed mesh is handed out in the parts of :data:`~synthgaze.people.kinematics.PARTS` (each
triangle goes to the part of the bone that moves it most), so occlusion checks and masks
still know a hand from a head. Model space is the rest pose with the pelvis joint at the
origin, facing +y (metres; see :mod:`synthgaze.people.kinematics`). Nothing here draws or
imports a renderer; nothing here is random (a body is a function of its identity).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.interpolate import PchipInterpolator

from synthgaze.people.face import FORMAT4_TONES, STRONG_TONES, FaceTones, build_face_head
from synthgaze.people.kinematics import JOINT_INDEX, N_JOINTS, PARTS, Pose, forward_kinematics
from synthgaze.people.mannequin import Body, Mannequin, PartTemplate, _dimensions, _offsets, _pattern_colors
from synthgaze.scenes.meshes import MeshParts, box, revolve_cells, rgba8, rot_x

BODY_KINDS = ("skinned", "capsule", "skinned_v4")  # the values of synthgaze.scenes.spec.PersonsSpec.bodies
INFLUENCES = 3  # bone weights per vertex
_J = JOINT_INDEX
_PART_OF_JOINT = {JOINT_INDEX[joint]: name for name, joint in PARTS}
_SEGMENTS = {"arm": 12, "leg": 14}  # the trunk's: SkinStyle.trunk_segments


@dataclass(frozen=True)
class SkinStyle:
    """What a skinned kind draws differently (its skeleton, landmarks and labels are the same):
    trunk_segments: around the trunk (22: one segment faces straight forward, the shirt's front);
    shirt_front: the top open down the front over a contrasting shirt, with a V-neck of skin
    (:func:`_shirt_front`); toed_shoes: shoes with a lower, narrower toe (:func:`_shoe`), else
    format 4's box shoes (:func:`_box_shoe`); face: how dark the face's features are
    (:class:`synthgaze.people.face.FaceTones`)."""

    trunk_segments: int
    shirt_front: bool
    toed_shoes: bool
    face: FaceTones


# bodies: skinned (format 5's, a front and a back) and skinned_v4 (format 4's bodies, byte for byte)
SKIN_STYLES = {
    "skinned": SkinStyle(22, True, True, STRONG_TONES),
    "skinned_v4": SkinStyle(20, False, False, FORMAT4_TONES),
}


@dataclass(frozen=True)
class SkinPart:
    """One part of the skinned mesh: name (of :data:`PARTS`), joint (its bone's index),
    vertex_ids (n,) int64 into the body's vertices, faces (F, 3) int64 into vertex_ids,
    face_colors (F, 4) uint8."""

    name: str
    joint: int
    vertex_ids: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray


@dataclass(frozen=True)
class SkinnedBody:
    """A rest-pose body mesh and its skin weights.

    vertices: (V, 3) float64 model space (rest pose, pelvis joint at the origin), metres;
    bones: (V, K) int64 joint indices; weights: (V, K) float64, each row summing to 1;
    rest_joints: (17, 3) float64 joint positions of the rest pose, model space;
    parts: one :class:`SkinPart` per entry of :data:`PARTS`, in that order;
    weight_matrix: (V, 17) float64, the weights as a dense matrix (row v: bone weights).
    """

    vertices: np.ndarray
    bones: np.ndarray
    weights: np.ndarray
    rest_joints: np.ndarray
    parts: tuple[SkinPart, ...]
    weight_matrix: np.ndarray

    @property
    def n_faces(self) -> int:
        """Triangles of the body (without the eyeballs)."""
        return int(sum(len(p.faces) for p in self.parts))


def skin_vertices(skin: SkinnedBody, T: np.ndarray) -> np.ndarray:
    """(V, 3) float64 world vertices of ``skin`` posed by FK transforms ``T`` (17, 4, 4):
    linear-blend skinning, ``v' = sum_k w_k (R_b (v - p_b) + t_b)`` with ``p_b`` the bone's
    rest joint position (rest rotations are the identity)."""
    if np.shape(T) != (N_JOINTS, 4, 4):
        raise ValueError(f"T must be ({N_JOINTS}, 4, 4), got {np.shape(T)}")
    # each bone's map v -> R_b v + (t_b - R_b p_b), blended per vertex by one matrix product
    R = T[:, :3, :3]
    c = T[:, :3, 3] - np.einsum("bij,bj->bi", R, skin.rest_joints)
    affine = np.concatenate([R.reshape(N_JOINTS, 9), c], axis=1)  # (17, 12)
    blended = skin.weight_matrix @ affine  # (V, 12)
    v = skin.vertices
    out = blended[:, 9:].copy()
    for i in range(3):
        out[:, i] += blended[:, 3 * i] * v[:, 0] + blended[:, 3 * i + 1] * v[:, 1] + blended[:, 3 * i + 2] * v[:, 2]
    return out


def posed_skin_parts(
    model: Mannequin, T: np.ndarray, eye_rotations: np.ndarray
) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`synthgaze.people.bodies.posed_parts` for a skinned mannequin: ``[(part, vertices
    (V, 3), faces (F, 3), face_colors (F, 4) uint8)]`` in :data:`PARTS` order, world metres,
    the eyeballs (turned by ``eye_rotations`` (2, 3, 3), head frame) merged into ``head``."""
    skin = model.skin
    world = skin_vertices(skin, T)
    ev, ef, ec = model.eyeball
    head = T[_J["head"]]
    out = []
    for p in skin.parts:
        v = world[p.vertex_ids]
        if p.name == "head":
            n = len(v)
            eyes = [ev @ eye_rotations[i].T + model.eye_centers[i] for i in range(2)]
            v = np.concatenate([v, np.concatenate(eyes) @ head[:3, :3].T + head[:3, 3]])
            f = np.concatenate([p.faces, ef + n, ef + n + len(ev)])
            c = np.concatenate([p.face_colors, ec, ec])
            out.append((p.name, v, f, c))
        else:
            out.append((p.name, v, p.faces, p.face_colors))
    return out


# --------------------------------------------------------------------------- building


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _chain_weights(z: np.ndarray, joints: list[int], cuts: list[float], widths: list[float]) -> np.ndarray:
    """(V, N_JOINTS) weights along a chain hanging or standing along z: bone ``joints[i]``
    below ``cuts[i]`` (ascending heights), ``joints[i + 1]`` above it, blended smoothly over
    ``widths[i]`` metres around the cut."""
    w = np.zeros((len(z), N_JOINTS))
    w[:, joints[0]] = 1.0
    for i, (cut, width) in enumerate(zip(cuts, widths)):
        up = _smoothstep((z - cut) / width + 0.5)  # 0 below, 1 above
        w *= (1.0 - up)[:, None]
        w[:, joints[i + 1]] += up
    return w


def _loft(
    keys: np.ndarray, z: np.ndarray, segments: int, x0: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A closed tube along z through elliptic rings: keys (n, 4) rows (z, half-width x,
    half-depth y, centre y) interpolated smoothly at heights ``z`` (ascending, within the
    keys), closed by poles at both ends; centred on x = ``x0``. Returns vertices (V, 3),
    faces (F, 3) outwards, cells (F, 2) (ring, segment) and the ring height of each face."""
    zk = keys[:, 0]
    fa, fb, fy = (PchipInterpolator(zk, keys[:, i]) for i in (1, 2, 3))
    zz = np.concatenate([[zk[0] - 1e-3], z, [zk[-1] + 1e-3]])
    r = np.ones(len(zz))
    r[0] = r[-1] = 0.0
    v, f, cells = revolve_cells(zz, r, segments)
    # the ring of each vertex: poles are single vertices
    sizes = np.where(r > 0, segments, 1)
    ring = np.repeat(np.arange(len(zz)), sizes)
    zr = np.clip(zz[ring], zk[0], zk[-1])
    a, b, yc = fa(zr), fb(zr), fy(zr)
    v = np.stack([x0 + a * v[:, 0], yc + b * v[:, 1], v[:, 2]], axis=1)
    v[ring == 0, 2] = zk[0]
    v[ring == len(zz) - 1, 2] = zk[-1]
    face_z = zz[np.clip(cells[:, 0], 0, len(zz) - 1)]
    return v, f, cells, face_z


def _heights(z0: float, z1: float, step: float) -> np.ndarray:
    """Ring heights strictly inside (z0, z1), about ``step`` apart (at least 4)."""
    n = max(4, int(np.ceil((z1 - z0) / step)))
    return np.linspace(z0, z1, n + 1)[1:-1]


class _Builder:
    """Accumulates pieces with per-vertex weights (V, N_JOINTS) and per-face colours."""

    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.w: list[np.ndarray] = []
        self.n = 0

    def add(self, v: np.ndarray, f: np.ndarray, colors: np.ndarray, w: np.ndarray) -> None:
        self.v.append(v)
        self.f.append(f + self.n)
        self.c.append(colors)
        self.w.append(w)
        self.n += len(v)

    def rigid(self, mp: MeshParts, joint: int, offset: np.ndarray) -> None:
        """Add ``mp``'s pieces (in ``joint``'s frame) riding on ``joint`` alone."""
        v, f, c = mp.arrays()
        w = np.zeros((len(v), N_JOINTS))
        w[:, joint] = 1.0
        self.add(v + offset, f, c, w)


def _trunk(body: Body, L: dict, R: dict, P: np.ndarray, step: float, style: SkinStyle, out: _Builder) -> None:
    sw, hw, dr = body.shoulder_width, body.hip_width, body.torso_depth
    hip_z = P[_J["hip_left"], 2]
    chest_z, neck_z, head_z = P[_J["chest"], 2], P[_J["neck"], 2], P[_J["head"], 2]
    sh_z = P[_J["shoulder_left"], 2]
    hw2 = 0.5 * hw + 0.95 * R["thigh"]
    ua = R["upper_arm"]
    chest_a = 0.5 * sw - 0.15 * ua
    k = [  # z, half-width, half-depth, centre y
        (hip_z - 0.85 * R["thigh"], 0.35 * hw2, 0.35 * hw2 * dr, -0.005),
        (hip_z - 0.55 * R["thigh"], 0.82 * hw2, 0.9 * hw2 * dr, -0.008),
        (hip_z, hw2, 1.05 * hw2 * dr, -0.01),
        (0.5 * (hip_z + 0.0) + 0.02, 0.98 * hw2, 1.02 * hw2 * dr, -0.008),
        (0.45 * chest_z, 1.0 * R["waist"], 1.1 * R["waist"] * dr, 0.0),
        (chest_z, 1.06 * R["waist"], 1.12 * R["waist"] * dr, 0.004),
        (chest_z + 0.45 * L["chest"], chest_a, 1.05 * chest_a * dr, 0.01),
        (chest_z + 0.78 * L["chest"], 0.5 * sw + 0.15 * ua, 0.95 * chest_a * dr, 0.006),
        (sh_z, 0.5 * sw + 0.5 * ua, 0.72 * chest_a * dr, 0.0),
        (sh_z + 0.75 * ua, 0.34 * sw, 0.55 * chest_a * dr, -0.004),
        (neck_z + 0.012, 1.15 * R["neck"], 1.05 * R["neck"], 0.0),
        (neck_z + 0.5 * L["neck"], R["neck"], 0.95 * R["neck"], 0.005),
        (head_z + 0.03, 0.95 * R["neck"], 0.9 * R["neck"], 0.01),
        (head_z + 0.06, 0.5 * R["neck"], 0.5 * R["neck"], 0.01),
    ]
    keys = np.array(k)
    z = _heights(keys[0, 0], keys[-1, 0], step)
    v, f, cells, fz = _loft(keys, z, style.trunk_segments, 0.0)
    # weights: pelvis / spine / chest / neck / head along the trunk
    w = _chain_weights(
        v[:, 2],
        [_J["pelvis"], _J["spine"], _J["chest"], _J["neck"], _J["head"]],
        [0.0, chest_z, neck_z, head_z],
        [0.08, 0.1, 0.05, 0.04],
    )
    # below the hip joints the pelvis follows the thighs in part (sitting keeps a seat)
    below = 0.55 * _smoothstep((hip_z - v[:, 2]) / (0.8 * R["thigh"]) + 0.15)
    side = 0.5 + 0.5 * np.tanh(v[:, 0] / (0.25 * hw))  # 0: left (-x), 1: right
    w *= (1.0 - below)[:, None]
    w[:, _J["hip_left"]] += below * (1.0 - side)
    w[:, _J["hip_right"]] += below * side
    # clothing: trousers up to the belt, a belt, the shirt up to the neckline, skin above
    belt_z = 0.3 * chest_z
    neckline = sh_z + 0.45 * ua
    cols = _pattern_colors(cells, body, body.top, body.top_pattern)
    cols[fz < belt_z + 0.035] = rgba8(_belt(body))
    cols[fz < belt_z] = rgba8(body.bottom)
    cols[fz > neckline] = rgba8(body.skin)
    if style.shirt_front:
        _shirt_front(body, cells, fz, belt_z + 0.035, neckline, style.trunk_segments, cols)
    out.add(v, f, cols, w)


def _inner_colour(top: tuple[float, ...]) -> tuple[float, float, float]:
    """The shirt seen in the open front of ``top``: light under a dark top, dark under a light one."""
    lum = 0.3 * top[0] + 0.59 * top[1] + 0.11 * top[2]
    return (0.9, 0.9, 0.87) if lum < 0.45 else (0.13, 0.13, 0.15)


def _shirt_front(body: Body, cells: np.ndarray, fz: np.ndarray, low: float, neckline: float, n: int,
                 cols: np.ndarray) -> None:
    """Give the trunk's clothing a front that its back lacks (in place, ``cols`` (F, 4) of the
    trunk's faces by ``cells`` and ring height ``fz``, ``n`` segments around): the top is open
    down the front, from the belt (``low``) to a V-neck of skin below the ``neckline``, showing
    a shirt of a contrasting shade; seen from behind the top stays whole."""
    seg = cells[:, 1]
    front = n // 4  # the segment centred on +y (needs n = 2 mod 4)
    d = np.abs(seg - front)
    s = body.height / 1.72
    vee = (d <= 1) & (fz > neckline - (0.07 - 0.035 * d) * s)
    cols[(d == 0) & (fz > low) & ~vee] = rgba8(_inner_colour(body.top))
    cols[vee] = rgba8(body.skin)


def _belt(body: Body) -> tuple[float, float, float]:
    b = np.asarray(body.bottom) * 0.45
    return (float(b[0]), float(b[1]), float(b[2]))


def _arm(body: Body, L: dict, R: dict, P: np.ndarray, step: float, side: str, out: _Builder) -> None:
    sj, ej, wj = _J[f"shoulder_{side}"], _J[f"elbow_{side}"], _J[f"wrist_{side}"]
    x0 = P[sj, 0]
    zs, ze, zw = P[sj, 2], P[ej, 2], P[wj, 2]
    ua, el, fa, wr = R["upper_arm"], R["elbow"], R["forearm"], R["wrist"]
    lu, lf = L["upper_arm"], L["forearm"]
    k = [
        (zw - 0.03, 0.6 * wr, 0.55 * wr, 0.0),
        (zw - 0.012, 0.95 * wr, 0.8 * wr, 0.0),
        (zw + 0.25 * lf, 0.95 * fa, 0.8 * fa, 0.0),
        (zw + 0.7 * lf, 1.1 * fa, 0.95 * fa, 0.002),
        (ze, el, 0.95 * el, -0.003),
        (ze + 0.3 * lu, 0.9 * ua, 0.92 * ua, 0.0),
        (ze + 0.75 * lu, 1.0 * ua, 1.0 * ua, 0.0),
        (zs, 1.08 * ua, 1.05 * ua, 0.0),
        (zs + 0.55 * ua, 0.8 * ua, 0.8 * ua, 0.0),
        (zs + 0.9 * ua, 0.3 * ua, 0.3 * ua, 0.0),
    ]
    keys = np.array(k)
    z = _heights(keys[0, 0], keys[-1, 0], step)
    v, f, cells, fz = _loft(keys, z, _SEGMENTS["arm"], x0)
    w = _chain_weights(v[:, 2], [wj, ej, sj], [zw + 0.005, ze], [0.03, 0.07])
    top = 0.35 * _smoothstep((v[:, 2] - zs) / (0.9 * ua))  # the deltoid stays with the trunk a little
    w *= (1.0 - top)[:, None]
    w[:, _J["chest"]] += top
    stripes = "stripes" if body.top_pattern == "stripes" else "plain"
    cols = _pattern_colors(cells, body, body.top, stripes)
    if body.sleeves == "long":
        cols[fz < zw + 0.02] = rgba8(body.skin)
    else:
        cols[fz < zs - 0.45 * lu] = rgba8(body.skin)
    out.add(v, f, cols, w)
    # hand: palm, fingers, thumb (wrist frame: hangs along -z, thumb forward, palm inwards)
    s = body.height / 1.72
    g = body.girth ** 0.5 * s
    inward = 1.0 if side == "left" else -1.0  # towards the body's midline (+x for the left hand)
    hand = MeshParts()
    lh = L["hand"]
    hand.add(*box((0.026 * g, 0.082 * s, 0.52 * lh), (0.0, 0.004, -0.27 * lh)), body.skin)
    fv, ff = box((0.021 * g, 0.076 * s, 0.46 * lh))
    Tf = np.eye(4)
    Tf[:3, :3] = np.array([[np.cos(0.2), 0, inward * np.sin(0.2)], [0, 1, 0], [-inward * np.sin(0.2), 0, np.cos(0.2)]])
    Tf[:3, 3] = (inward * 0.006, 0.0, -0.74 * lh)
    hand.add(fv, ff, tuple(0.97 * c for c in body.skin), Tf)
    tv, tf = box((0.02 * g, 0.022 * s, 0.36 * lh))
    Tt = np.eye(4)
    Tt[:3, :3] = rot_x(0.45)
    Tt[:3, 3] = (inward * 0.008, 0.045 * s, -0.3 * lh)
    hand.add(tv, tf, tuple(0.95 * c for c in body.skin), Tt)
    out.rigid(hand, wj, P[wj])


def _leg(body: Body, L: dict, R: dict, P: np.ndarray, side: str, style: SkinStyle, out: _Builder) -> None:
    hj, kj, aj = _J[f"hip_{side}"], _J[f"knee_{side}"], _J[f"ankle_{side}"]
    x0 = P[hj, 0]
    zh, zk, za = P[hj, 2], P[kj, 2], P[aj, 2]
    th, kn, sh, an = R["thigh"], R["knee"], R["shin"], R["ankle"]
    lt, ls = L["thigh"], L["shin"]
    k = [
        (za - 0.03, 0.6 * an, 0.6 * an, 0.0),
        (za - 0.01, 0.98 * an, 0.98 * an, 0.0),
        (za + 0.3 * ls, 0.95 * sh, 1.0 * sh, -0.003),
        (za + 0.72 * ls, 1.12 * sh, 1.2 * sh, -0.008),
        (zk, 0.95 * kn, 1.0 * kn, 0.0),
        (zk + 0.3 * lt, 0.5 * (th + kn) * 1.05, 0.5 * (th + kn) * 1.05, 0.0),
        (zh - 0.25 * lt, 0.95 * th, 0.98 * th, 0.0),
        (zh, 1.0 * th, 1.0 * th, -0.005),
        (zh + 0.5 * th, 0.85 * th, 0.85 * th, -0.005),
        (zh + 0.9 * th, 0.3 * th, 0.3 * th, 0.0),
    ]
    keys = np.array(k)
    z = _heights(keys[0, 0], keys[-1, 0], 0.035)
    v, f, _, _ = _loft(keys, z, _SEGMENTS["leg"], x0)
    w = _chain_weights(v[:, 2], [aj, kj, hj], [za + 0.01, zk], [0.04, 0.08])
    top = 0.3 * _smoothstep((v[:, 2] - zh) / (0.9 * th))
    w *= (1.0 - top)[:, None]
    w[:, _J["pelvis"]] += top
    out.add(v, f, np.tile(rgba8(body.bottom), (len(f), 1)), w)
    out.rigid(_shoe(body, L) if style.toed_shoes else _box_shoe(body, L), aj, P[aj])


def _shoe(body: Body, L: dict) -> MeshParts:
    """A shoe in the ankle's frame (y forward, z up, the floor at ``-ankle_height``), over the
    capsule bodies' foot box: a heel as high as the ankle, the upper sloping down over the
    instep to a lower, narrower, rounded toe in a lighter toe cap, on a dark sole; its toes
    say which way the person faces."""
    s = body.height / 1.72
    fl, ah = L["foot_length"], L["ankle_height"]
    y0 = -0.14 * fl - 0.05 * s  # heel
    y1 = y0 + fl  # toe
    w = 0.045 * s
    zf = -ah + 0.012  # top of the sole
    prof = (  # (y, half-width, top height) along the foot
        (y0, 0.8 * w, 0.012), (y0 + 0.06 * fl, w, 0.012), (y0 + 0.35 * fl, w, 0.0),
        (y0 + 0.65 * fl, 1.05 * w, -0.45 * ah), (y1 - 0.12 * fl, 0.95 * w, -0.62 * ah),
        (y1 - 0.02 * fl, 0.6 * w, -0.7 * ah), (y1, 0.3 * w, -0.8 * ah),
    )
    pts = [(sx * hw, y, z) for y, hw, top in prof for sx in (-1.0, 1.0) for z in (zf, top)]
    hull = trimesh.convex.convex_hull(np.array(pts))
    hv, hf = np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)
    cen = hv[hf].mean(axis=1)
    cols = np.tile(rgba8(body.shoes), (len(hf), 1))
    toe = tuple(min(1.0, 0.12 + 1.25 * c) for c in body.shoes)
    cols[cen[:, 1] > y1 - 0.3 * fl] = rgba8(toe)
    shoe = MeshParts()
    shoe.add(hv, hf, cols)
    sole = tuple(0.5 * c for c in body.shoes)
    shoe.add(*box((2.1 * w, fl + 0.004, 0.012), (0.0, 0.5 * (y0 + y1), -ah + 0.006)), sole)
    return shoe


def _box_shoe(body: Body, L: dict) -> MeshParts:
    """Format 4's shoe in the ankle's frame (``bodies: skinned_v4``): the capsule bodies' foot,
    a box as high as the ankle on a dark sole, the same seen from the front and from behind."""
    s = body.height / 1.72
    fl, ah = L["foot_length"], L["ankle_height"]
    shoe = MeshParts()
    shoe.add(*box((0.09 * s, fl, ah + 0.012), (0.0, 0.36 * fl - 0.05 * s, -0.5 * ah + 0.006)), body.shoes)
    sole = tuple(0.5 * c for c in body.shoes)
    shoe.add(*box((0.094 * s, fl + 0.004, 0.012), (0.0, 0.36 * fl - 0.05 * s, -ah + 0.006)), sole)
    return shoe


def _top_influences(w: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest weights of each row of ``w`` (V, J), renormalised: (bones (V, k)
    int64, weights (V, k) float64)."""
    order = np.argsort(-w, axis=1, kind="stable")[:, :k]
    vals = np.take_along_axis(w, order, axis=1)
    vals = vals / vals.sum(axis=1, keepdims=True)
    return order.astype(np.int64), vals


def build_skinned_mannequin(body: Body, kind: str = "skinned") -> Mannequin:
    """The skinned :class:`Mannequin` of ``body``: the capsule mannequin's skeleton and
    landmarks (:func:`synthgaze.people.mannequin.build_mannequin`) with a skinned body
    (:class:`SkinnedBody` in ``skin``) and, in ``parts``, its rest-pose parts in their joints'
    frames. A bald identity gets short hair (see :mod:`synthgaze.people.face`); its
    ``body.hair_style`` says so. ``kind``: a key of :data:`SKIN_STYLES`, ``"skinned"``
    (format 5's) or ``"skinned_v4"`` (format 4's)."""
    if kind not in SKIN_STYLES:
        raise ValueError(f"unknown skinned bodies {kind!r}; valid: {', '.join(SKIN_STYLES)}")
    style = SKIN_STYLES[kind]
    if body.hair_style == "bald":
        body = dataclasses.replace(body, hair_style="short")
    L, R = _dimensions(body)
    off, root_height = _offsets(body, L)
    probe = Mannequin(body, off, float(root_height), L, R, (), (np.zeros((0, 3)),) * 3, np.zeros((2, 3)), {},
                      np.zeros((0, 3)), np.zeros((0, 3)))
    P = forward_kinematics(probe, Pose.rest(np.zeros(3)))[:, :3, 3]
    step = 0.5 * body.pattern_period if body.top_pattern in ("stripes", "checks") else 0.03
    out = _Builder()
    head = MeshParts()
    landmarks, head_points, face_points, eyeball, eye_centers = build_face_head(body, head, style.face)
    out.rigid(head, _J["head"], P[_J["head"]])
    n_head = sum(len(x) for x in out.f)  # the head's triangles come first
    _trunk(body, L, R, P, step, style, out)
    for side in ("left", "right"):
        _arm(body, L, R, P, step, side, out)
        _leg(body, L, R, P, side, style, out)
    v = np.concatenate(out.v)
    f = np.concatenate(out.f).astype(np.int64)
    c = np.concatenate(out.c).astype(np.uint8)
    bones, weights = _top_influences(np.concatenate(out.w), INFLUENCES)
    # each triangle goes to the part of the bone that moves it most
    wf = np.zeros((len(f), N_JOINTS))
    for kk in range(INFLUENCES):
        for corner in range(3):
            np.add.at(wf, (np.arange(len(f)), bones[f[:, corner], kk]), weights[f[:, corner], kk])
    owner = np.argmax(wf, axis=1)
    # the neck's top reaches into the skull: it stays in the neck part, so that the head part is
    # the head's own surface (its bounds are the head box's)
    owner[(owner == _J["head"]) & (np.arange(len(f)) >= n_head)] = _J["neck"]
    skin_parts, templates = [], []
    for name, joint in PARTS:
        j = _J[joint]
        sel = np.nonzero(owner == j)[0]
        if len(sel) == 0:
            raise AssertionError(f"skinned body has no triangles for part {name!r}")
        used, inv = np.unique(f[sel], return_inverse=True)
        pf = inv.reshape(-1, 3).astype(np.int64)
        skin_parts.append(SkinPart(name, j, used.astype(np.int64), pf, c[sel]))
        templates.append(PartTemplate(name, j, v[used] - P[j], pf, c[sel]))
    dense = np.zeros((len(v), N_JOINTS))
    np.put_along_axis(dense, bones, weights, axis=1)
    skin = SkinnedBody(v, bones, weights, P, tuple(skin_parts), dense)
    return Mannequin(body, off, float(root_height), L, R, tuple(templates), eyeball, eye_centers, landmarks,
                     head_points, face_points, skin)
