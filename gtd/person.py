"""A person's head box and 3D eye from COCO-17 key points and a depth map, with no face kept.

:func:`estimate_person` is step 2 of :mod:`gtd.predict`: every rule and fall-back is written
there. The head model (:func:`head_pose`) reads how far the face is turned from the camera,
and :func:`eye_behind_surface` places the eye behind the surface the depth sees
(``bench/bench_eye.py`` measures it against synthgaze's labels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gtd.geometry import keypoint_valid

NOSE, LEFT_EYE, RIGHT_EYE, LEFT_EAR, RIGHT_EAR = 0, 1, 2, 3, 4
LEFT_SHOULDER, RIGHT_SHOULDER = 5, 6
FACE = (NOSE, LEFT_EYE, RIGHT_EYE, LEFT_EAR, RIGHT_EAR)

# Head box from the eye depth Z: a box of this metric size at Z (synthgaze's head boxes
# measure 0.20 x 0.23 m at the eye's depth, median; an adult head with hair is about
# 0.16-0.20 m wide and 0.23-0.25 m from chin to crown), centred on the face key points'
# column range and on the eye row, grown to hold every face key point.
HEAD_BOX_WIDTH_M = 0.22
HEAD_BOX_HEIGHT_M = 0.25
# Without depth: the longest distance between face key points is about 0.69 head-box sides
# on synthgaze (0.55-0.87); dividing by 0.6 errs on the large side (the box is blurred).
FACE_SPREAD_PER_HEAD = 0.6
SHOULDER_WIDTH_PER_HEAD = 2.0  # one face key point only: head side = shoulder width / 2
FRAME_FRACTION_PER_HEAD = 0.1  # ... and without shoulders: a tenth of the frame height
# Depth at a group of key points: the valid pixels of (2 r + 1)^2 windows around them, r =
# max(DEPTH_WINDOW_MIN, round(DEPTH_WINDOW_FRACTION * head side)), pooled (valid when at
# least MIN_VALID_DEPTH of the pooled pixels are); the estimate is the median of the
# nearest surface among them: the pixels within NEAR_BAND_M of their NEAR_PERCENTILE-th
# percentile. A window around a face key point straddles the face and whatever is behind
# it (and the sensor's flying pixels between the two); the face is the nearest surface.
# Chosen on synthgaze's valid split (detector-like key points, Kinect-like depth), before the
# eye was placed behind the surface (below): eye depth error 7.0 cm mean, 2 % beyond 20 cm,
# against 24.9 cm and 16 % for the plain median.
DEPTH_WINDOW_FRACTION = 0.15
DEPTH_WINDOW_MIN = 2
MIN_VALID_DEPTH = 0.3
HEAD_BOX_MIN_VALID_DEPTH = 0.1  # the last fall-back, the head box: dark hair loses most of its depth
NEAR_PERCENTILE = 5
NEAR_BAND_M = 0.1
# The 3D eye (the label: the point between the eyes on the face's surface) lies behind the
# surface the depth sees by an amount that depends on how far the face is turned away from the
# camera (0 facing it, a head's depth facing away: the camera sees the back of the head). The
# turn comes from a head model fitted to the face key points (:func:`head_pose`): their
# positions (weak perspective at the surface's depth), their confidences read as visibility,
# and the shoulders. Head model: COCO's nose, left eye, right eye, left ear, right ear and the
# eye point, metres, [to the person's left, forward, up] from the ears' midpoint (synthgaze's
# mannequins, the median over its valid split's 3D key points).
HEAD_MODEL_M = np.array([[0.0, 0.1156, -0.0484], [0.0306, 0.1094, 0.0], [-0.0306, 0.1094, 0.0],
                         [0.0841, 0.0, 0.0], [-0.0841, 0.0, 0.0]])
HEAD_MODEL_EYE_M = np.array([0.0, 0.1087, 0.0])
HEAD_YAW_STEPS = 72  # hypotheses: every 5 deg of yaw ...
HEAD_PITCH_DEG = np.linspace(-30.0, 30.0, 9)  # ... times these pitches, prior N(0, HEAD_PITCH_SD_DEG)
HEAD_PITCH_SD_DEG = 15.0
HEAD_FIT_SD_M = 0.2  # key-point residuals' scale: metres at the face times COCO's sigma / conf
COCO_FACE_SIGMAS = np.array([0.026, 0.025, 0.025, 0.035, 0.035])  # COCO's OKS constants
# Visibility: key point j is seen when its outward normal n_j (nose: forward; eyes: forward
# turned 35 deg to their side; ears: to their side) has n_j . (towards the camera) > t_j; the
# likelihood of the confidences c_j is prod (c_j q_j + (1 - c_j)(1 - q_j))^VIS_WEIGHT with
# q_j = sigmoid((n_j . towards - t_j) / VIS_SOFTNESS) (fitted to synthgaze's visibility flags).
EYE_NORMAL_TURN_DEG = 35.0
VIS_THRESHOLDS = np.array([0.8, -0.3, -0.3, 0.2, 0.2])
VIS_SOFTNESS = 0.15
VIS_WEIGHT = 3.0
SHOULDER_WIDTH_M, SHOULDER_SD_M = 0.36, 0.1  # shoulders: the body's turn, a loose prior on the head's
# The eye's depth behind the surface read at the 2D eye (window radius EYE_WINDOW_M at the face)
# against cos_away (-1 facing the camera, +1 facing away), linear between these knots (the
# median on synthgaze's valid split, detector-like key points; 0 where the face is seen: the
# eye is on that surface). The head fit's scales and weights were chosen there too: within
# 5 cm of the label for 90.6 % of its persons (91.1 % with EYES_MIDPOINT_MIN_CONF below),
# against 43.6 % for the surface alone at the eyes' midpoint (bench/bench_eye.py).
EYE_WINDOW_M = 0.04
# The 2D eye is the midpoint of the two eyes only when both look seen (confidence at least
# this); otherwise the head model's eye, fitted to every face key point: an eye the detector
# cannot see is placed less well than the face around it says (synthgaze's valid split: 91.1 %
# within 5 cm, median 1.82 cm, against 90.6 % / 1.94 cm for the midpoint of any two valid eyes).
EYES_MIDPOINT_MIN_CONF = 0.75
EYE_BEHIND_COS = np.linspace(-1.0, 1.0, 9)
EYE_BEHIND_SURFACE_M = np.array([0.0, 0.0, 0.020, 0.038, 0.048, 0.064, 0.084, 0.118, 0.137])


@dataclass(frozen=True)
class PersonEstimate:
    """What :func:`estimate_person` derives for one person (frame pixels, metres).

    keypoints: (17, 3) ``[u, v, conf]``. head_box: (4,) or None (no face key point).
    head_box_source: ``"depth"`` (metric size at the eye depth) or ``"face_spread"`` (no depth).
    eye_uv: (2,) px; eye_uv_source: ``"eyes"``, ``"nose"`` or ``"ears"``. eye_xyz: (3,) m or
    None; eye_depth_source: ``"eyes"``, ``"nose"``, ``"ears"`` or ``"head_box"``.
    face_score: mean confidence of the face key points used for the eye, clipped to [0, 1].
    reason: why the person is rejected (None = accepted).
    person_box: the box the key points came from, or None. source_index: the person's place
    in its source (the detection, or ``persons[i]`` of the key-point file).
    """

    keypoints: np.ndarray
    head_box: np.ndarray | None
    head_box_source: str | None
    eye_uv: np.ndarray | None
    eye_uv_source: str | None
    eye_xyz: np.ndarray | None
    eye_depth_source: str | None
    face_score: float
    reason: str | None
    person_box: np.ndarray | None = None
    source_index: int | None = None


def nearest_surface(values: np.ndarray) -> float:
    """The depth of the nearest surface among valid depth values (1D, metres, non-empty): the
    median of those within :data:`NEAR_BAND_M` of their :data:`NEAR_PERCENTILE`-th percentile."""
    v = np.asarray(values, dtype=np.float64)
    ref = np.percentile(v, NEAR_PERCENTILE, method="lower")  # one of the values
    return float(np.median(v[np.abs(v - ref) <= NEAR_BAND_M]))


def _window_depth(depth: np.ndarray, points: np.ndarray, radius: int) -> float | None:
    """:func:`nearest_surface` of the valid depth pooled over (2 r + 1)^2 windows around
    ``points`` (N, 2) px, or None when fewer than :data:`MIN_VALID_DEPTH` of the pooled
    pixels are valid."""
    h, w = depth.shape
    vals = []
    total = 0
    for u, v in np.asarray(points, dtype=np.float64).reshape(-1, 2):
        c, r = math.floor(u + 0.5), math.floor(v + 0.5)
        c0, c1, r0, r1 = max(c - radius, 0), min(c + radius + 1, w), max(r - radius, 0), min(r + radius + 1, h)
        if c0 >= c1 or r0 >= r1:
            continue
        win = np.asarray(depth[r0:r1, c0:c1], dtype=np.float64)
        total += win.size
        vals.append(win[np.isfinite(win) & (win > 0)])
    if total == 0:
        return None
    good = np.concatenate(vals)
    if good.size == 0 or good.size < MIN_VALID_DEPTH * total:
        return None
    return nearest_surface(good)


def _head_hypotheses() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per (yaw, pitch) hypothesis: the head model's points and eye in camera axes (x right,
    y down, z away; yaw 0 pitch 0 faces the camera upright), (H, 5, 3) and (H, 3); cos_away
    (H,); the visibility margins ``n_j . towards - t_j`` (H, 5); the shoulders' x direction (H,)."""
    yaw = np.linspace(-np.pi, np.pi, HEAD_YAW_STEPS, endpoint=False)
    y, p = (a.ravel() for a in np.meshgrid(yaw, np.deg2rad(HEAD_PITCH_DEG), indexing="ij"))
    n = y.size
    left = np.tile([1.0, 0.0, 0.0], (n, 1))
    fwd = np.cos(p)[:, None] * [0.0, 0.0, -1.0] + np.sin(p)[:, None] * [0.0, -1.0, 0.0]
    up = np.cos(p)[:, None] * [0.0, -1.0, 0.0] - np.sin(p)[:, None] * [0.0, 0.0, -1.0]

    def turn(v: np.ndarray) -> np.ndarray:  # yaw about the camera's vertical axis
        c, s = np.cos(y), np.sin(y)
        return np.stack([c * v[:, 0] + s * v[:, 2], v[:, 1], -s * v[:, 0] + c * v[:, 2]], axis=1)

    left, fwd, up = turn(left), turn(fwd), turn(up)
    pts = (HEAD_MODEL_M[None, :, 0, None] * left[:, None] + HEAD_MODEL_M[None, :, 1, None] * fwd[:, None]
           + HEAD_MODEL_M[None, :, 2, None] * up[:, None])
    eye = HEAD_MODEL_EYE_M[0] * left + HEAD_MODEL_EYE_M[1] * fwd + HEAD_MODEL_EYE_M[2] * up
    t = math.radians(EYE_NORMAL_TURN_DEG)
    f_t, l_t = -fwd[:, 2], -left[:, 2]  # components towards the camera
    toward = np.stack([f_t, math.cos(t) * f_t + math.sin(t) * l_t, math.cos(t) * f_t - math.sin(t) * l_t, l_t, -l_t], 1)
    return pts, eye, fwd[:, 2], toward - VIS_THRESHOLDS, left[:, 0]


_HEAD = _head_hypotheses()
_HEAD_LOG_PRIOR = -0.5 * (np.repeat(HEAD_PITCH_DEG[None], HEAD_YAW_STEPS, 0).ravel() / HEAD_PITCH_SD_DEG) ** 2


def head_pose(keypoints: np.ndarray, valid: np.ndarray, px_per_m: float) -> tuple[np.ndarray, float]:
    """The 2D eye (px) and cos_away (-1: the face towards the camera, +1: away) of a head model
    fitted to the valid face key points (at least one), the posterior means over yaw and pitch
    hypotheses (:data:`HEAD_MODEL_M`, weak perspective at ``px_per_m``; the translation
    fitted per hypothesis by weighted least squares, weights ``(conf / COCO sigma)^2``; the
    confidences read as visibility; the shoulders as a loose prior on the turn).
    With one face key point the orientation stays the prior's."""
    pts, eye, cos_away, margin, shoulder_x = _HEAD
    kp = np.asarray(keypoints, dtype=np.float64)
    js = [j for j in range(5) if valid[j]]
    w = kp[js, 2] ** 2 / COCO_FACE_SIGMAS[js] ** 2
    r = kp[None, js, :2] - px_per_m * pts[:, js, :2]  # (H, J, 2)
    t = (r * w[None, :, None]).sum(1) / w.sum()
    cost = (w[None, :, None] * (r - t[:, None]) ** 2).sum((1, 2)) / px_per_m ** 2
    logp = _HEAD_LOG_PRIOR - 0.5 * cost / HEAD_FIT_SD_M ** 2
    conf = np.clip(np.nan_to_num(kp[:5, 2]), 0.02, 0.98)
    q = 1.0 / (1.0 + np.exp(-margin / VIS_SOFTNESS))
    logp = logp + VIS_WEIGHT * np.log(conf * q + (1.0 - conf) * (1.0 - q)).sum(1)
    if valid[LEFT_SHOULDER] and valid[RIGHT_SHOULDER]:
        du = (kp[LEFT_SHOULDER, 0] - kp[RIGHT_SHOULDER, 0]) / px_per_m
        logp = logp - 0.5 * ((du - SHOULDER_WIDTH_M * shoulder_x) / SHOULDER_SD_M) ** 2
    p = np.exp(logp - logp.max())
    p /= p.sum()
    return p @ (t + px_per_m * eye[:, :2]), float(p @ cos_away)


def eye_behind_surface(cos_away: float) -> float:
    """Metres from the surface read at the 2D eye to the eye, along the depth (:data:`EYE_BEHIND_SURFACE_M`)."""
    return float(np.interp(cos_away, EYE_BEHIND_COS, EYE_BEHIND_SURFACE_M))


def _box(center: tuple[float, float], width: float, height: float) -> np.ndarray:
    cx, cy = center
    return np.array([cx - width / 2, cy - height / 2, cx + width / 2, cy + height / 2], dtype=np.float64)


def estimate_person(keypoints: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray,
                    min_conf: float, person_box: np.ndarray | None = None, source_index: int | None = None
                    ) -> PersonEstimate:
    """Head box and 3D eye of one person from its key points and the depth map.

    The rules, in order (a key point counts when :func:`gtd.geometry.keypoint_valid` passes
    it with ``min_conf``, the model's own validity rule):

    1. Face key points: nose, eyes, ears. None valid: rejected ("no face key point").
    2. Head side without depth, ``s0``: the longest distance between valid face key points
       / :data:`FACE_SPREAD_PER_HEAD`; with one face key point: the shoulder width /
       :data:`SHOULDER_WIDTH_PER_HEAD`, else :data:`FRAME_FRACTION_PER_HEAD` of the frame
       height.
    3. The surface ``Z0``, the first that exists: the nearest surface (:func:`nearest_surface`)
       in windows around the valid eyes, around the nose, around the valid ears
       (:func:`_window_depth`, radius ``max(2, round(0.15 s0))``), then over the depth-free
       head box of rule 6 (valid when :data:`HEAD_BOX_MIN_VALID_DEPTH` of it is). None:
       rejected ("no valid depth at the head"), with the depth-free head box.
    4. The head model fitted to the valid face key points at ``fx / Z0`` px per metre
       (:func:`head_pose`; depth-free: ``s0 / HEAD_BOX_WIDTH_M``) gives the 2D eye ``eye_uv``
       (with both eyes valid and both confidences at least :data:`EYES_MIDPOINT_MIN_CONF`:
       their midpoint) and ``cos_away``, how far the face is turned away from the camera.
       ``eye_uv_source`` names the best key points it had: ``"eyes"``
       (one or both), else ``"nose"``, else ``"ears"``.
    5. Eye depth ``Z``: the nearest surface in a window around ``eye_uv`` (radius
       ``max(2, round(EYE_WINDOW_M fx / Z0))``; ``Z0`` if too few of its pixels are valid)
       plus :func:`eye_behind_surface` of ``cos_away`` (0 facing the camera, 0.135 m facing
       away: the camera sees the back of the head and the eye is on the face).
    6. Head box: ``HEAD_BOX_WIDTH_M x HEAD_BOX_HEIGHT_M`` projected at ``Z``
       (``0.22 fx / Z`` by ``0.25 fy / Z`` px); depth-free: ``s0 x s0``. Centred on the middle
       of the valid face key points' column range and on the eye row, grown to hold every
       valid face key point with a margin of 5 % of its size, clipped to the frame.
    7. 3D eye: ``eye_uv`` unprojected at ``Z`` with the pinhole intrinsics.

    Args:
        keypoints: (17, 3) ``[u, v, conf]`` frame pixels. depth: (H, W) metres, NaN/<= 0
        invalid. intrinsics: (4,) ``[fx, fy, cx, cy]``. min_conf: the validity threshold.
        person_box, source_index: where the key points came from (recorded only).
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    h, w = depth.shape
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    valid = keypoint_valid(kp, min_conf)
    face = [j for j in FACE if valid[j]]
    if not face:
        return PersonEstimate(kp, None, None, None, None, None, None, 0.0,
                              "no face key point (nose, eyes, ears) with confidence >= "
                              f"{min_conf:g}", person_box, source_index)
    eyes = [j for j in (LEFT_EYE, RIGHT_EYE) if valid[j]]
    ears = [j for j in (LEFT_EAR, RIGHT_EAR) if valid[j]]
    used, uv_source = (eyes, "eyes") if eyes else (([NOSE], "nose") if valid[NOSE] else (ears, "ears"))
    face_score = float(np.clip(kp[used, 2].mean(), 0.0, 1.0))
    pts = kp[face, :2]
    spread = float(np.max(np.linalg.norm(pts[:, None] - pts[None], axis=-1))) if len(face) > 1 else 0.0
    if spread > 0:
        s0 = spread / FACE_SPREAD_PER_HEAD
    elif valid[LEFT_SHOULDER] and valid[RIGHT_SHOULDER]:
        s0 = float(np.linalg.norm(kp[LEFT_SHOULDER, :2] - kp[RIGHT_SHOULDER, :2])) / SHOULDER_WIDTH_PER_HEAD
    else:
        s0 = FRAME_FRACTION_PER_HEAD * h
    s0 = max(s0, 2.0)

    def eye_2d(px_per_m: float) -> tuple[np.ndarray, float]:
        uv, cos_away = head_pose(kp, valid, px_per_m)
        both = len(eyes) == 2 and kp[eyes, 2].min() >= EYES_MIDPOINT_MIN_CONF
        return (kp[eyes, :2].mean(axis=0) if both else uv), cos_away

    def finish(box: np.ndarray) -> np.ndarray:
        margin = 0.05 * max(box[2] - box[0], box[3] - box[1])
        box = np.array([min(box[0], pts[:, 0].min() - margin), min(box[1], pts[:, 1].min() - margin),
                        max(box[2], pts[:, 0].max() + margin), max(box[3], pts[:, 1].max() + margin)])
        return np.clip(box, 0.0, [w - 1, h - 1, w - 1, h - 1])

    def free_box() -> np.ndarray:
        eye_uv = eye_2d(s0 / HEAD_BOX_WIDTH_M)[0]
        return eye_uv, finish(_box((0.5 * (pts[:, 0].min() + pts[:, 0].max()), float(eye_uv[1])), s0, s0))

    radius = max(DEPTH_WINDOW_MIN, round(DEPTH_WINDOW_FRACTION * s0))
    z, z_source = None, None
    for group, name in ((eyes, "eyes"), ([NOSE] if valid[NOSE] else [], "nose"), (ears, "ears")):
        if group:
            z = _window_depth(depth, kp[group, :2], radius)
            if z is not None:
                z_source = name
                break
    if z is None:
        eye_uv, free = free_box()
        c0, r0 = int(free[0]), int(free[1])
        c1, r1 = max(math.ceil(free[2]) + 1, c0 + 1), max(math.ceil(free[3]) + 1, r0 + 1)
        region = np.asarray(depth[r0:r1, c0:c1], dtype=np.float64)
        good = region[np.isfinite(region) & (region > 0)]
        if good.size and good.size >= HEAD_BOX_MIN_VALID_DEPTH * region.size:
            z, z_source = nearest_surface(good), "head_box"
    if z is None:
        return PersonEstimate(kp, free, "face_spread", eye_uv, uv_source, None, None, face_score,
                              "no valid depth at the head", person_box, source_index)
    eye_uv, cos_away = eye_2d(fx / z)
    z_eye = _window_depth(depth, eye_uv[None], max(DEPTH_WINDOW_MIN, round(EYE_WINDOW_M * fx / z)))
    z = (z if z_eye is None else z_eye) + eye_behind_surface(cos_away)
    center = (0.5 * (pts[:, 0].min() + pts[:, 0].max()), float(eye_uv[1]))
    head_box = finish(_box(center, HEAD_BOX_WIDTH_M * fx / z, HEAD_BOX_HEIGHT_M * fy / z))
    eye_xyz = np.array([(eye_uv[0] - cx) * z / fx, (eye_uv[1] - cy) * z / fy, z])
    return PersonEstimate(kp, head_box, "depth", eye_uv, uv_source, eye_xyz, z_source, face_score, None,
                          person_box, source_index)
