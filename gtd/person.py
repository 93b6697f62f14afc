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
# positions (weak perspective at the surface's depth), whether each is there at all, and the
# left/right order of the eye pair, the ear pair and the shoulders, each of which a pose
# estimator may read swapped. Head model: COCO's nose, left eye, right eye, left ear, right ear
# and the eye point, metres, [to the person's left, forward, up] from the ears' midpoint
# (synthgaze's mannequins, the median over its valid split's 3D key points; the same for the
# capsule heads of format 3 and the skinned faces of format 4).
HEAD_MODEL_M = np.array([[0.0, 0.1156, -0.0484], [0.0306, 0.1094, 0.0], [-0.0306, 0.1094, 0.0],
                         [0.0841, 0.0, 0.0], [-0.0841, 0.0, 0.0]])
HEAD_MODEL_EYE_M = np.array([0.0, 0.1087, 0.0])
HEAD_YAW_STEPS = 72  # hypotheses: every 5 deg of yaw ...
HEAD_PITCH_DEG = np.linspace(-30.0, 30.0, 9)  # ... times these pitches, prior N(0, HEAD_PITCH_SD_DEG)
HEAD_PITCH_SD_DEG = 15.0
# The key points' residuals cost a Cauchy loss of this scale (metres at the face), the
# translation fitted per hypothesis by this many reweighting rounds: a detector's face key
# point is a few centimetres off (synthgaze's detector-like ones: 3 % of the person's size,
# median) and now and then far off, and one such point should not carry the fit.
HEAD_FIT_SCALE_M = 0.04
HEAD_FIT_ITERATIONS = 3
# Prior chances that the estimator reads a pair left for right: the eye pair, the ear pair (each
# on its own) and the shoulders (the whole person seen facing the other way; then the face
# pairs' order says little). The measured detector-like key points swap the shoulders of 12 to
# 29 % of the persons and, of the others, the eyes of 12 to 40 % and the ears of 8 to 45 %,
# by how far apart the pair lies.
EYE_SWAP_PRIOR = 0.1
EAR_SWAP_PRIOR = 0.15
SHOULDER_SWAP_PRIOR = 0.15
# Visibility: face key point j is seen when its outward normal n_j (nose: forward; eyes:
# forward turned 35 deg to their side; ears: to their side) has n_j . (towards the camera) > t_j
# (soft: sigmoid((n_j . towards - t_j) / VIS_SOFTNESS), fitted to synthgaze's visibility
# flags). A confidence tells little more than whether the point is there: what the likelihood
# reads is only whether it is below LOW_CONF (or missing), which BlazePose does for 4 % of the
# joints it could see and 16 % of the hidden ones (synthgaze/data/keypoint_noise.json, measured
# on format 4's renders; above it the confidences of seen and hidden joints are alike). Reading
# the confidences as the chance of being seen (the rule before) costs 23 points on format 4's
# valid split with the rest as here; this reading gains 0.9 there and 2.6 on format 3's.
EYE_NORMAL_TURN_DEG = 35.0
VIS_THRESHOLDS = np.array([0.8, -0.3, -0.3, 0.2, 0.2])
VIS_SOFTNESS = 0.15
LOW_CONF, LOW_CONF_SEEN, LOW_CONF_HIDDEN = 0.3, 0.04, 0.16
SHOULDER_WIDTH_M, SHOULDER_SD_M = 0.36, 0.4  # shoulders: the body's turn, a loose prior on the head's
# The eye's depth behind the surface read at the 2D eye (window radius EYE_WINDOW_M at the face)
# against cos_away (-1 facing the camera, +1 facing away), linear between these knots: the
# median on synthgaze's valid split (format 4, skinned heads with hair, detector-like key
# points, by the label's cos_away; 0 where the face is seen, measured -0.3 and +0.7 cm: the eye
# is on that surface). The eye depth adds the posterior median of this offset over the head
# model's hypotheses: where the key points leave the face's front and back both likely, the
# depth takes one of them rather than the middle, which is wrong for both. The head fit's
# scales and priors were chosen on that split too (bench/bench_eye.py): within 5 cm of the
# label for 67.8 % of its persons, against 54.8 % before (format 3's capsule heads and table,
# the eyes' midpoint, the confidences read as the chance of being seen, a firm shoulder prior).
EYE_WINDOW_M = 0.04
EYE_BEHIND_COS = np.linspace(-1.0, 1.0, 9)
EYE_BEHIND_SURFACE_M = np.array([0.0, 0.0, 0.021, 0.042, 0.052, 0.064, 0.087, 0.126, 0.163])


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
    (H,); the shoulders' x direction (H,); how likely each face key point is seen (H, 5)."""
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
    seen = 1.0 / (1.0 + np.exp(-(toward - VIS_THRESHOLDS) / VIS_SOFTNESS))
    return pts, eye, fwd[:, 2], left[:, 0], seen


_HEAD = _head_hypotheses()
_HEAD_LOG_PRIOR = -0.5 * (np.repeat(HEAD_PITCH_DEG[None], HEAD_YAW_STEPS, 0).ravel() / HEAD_PITCH_SD_DEG) ** 2


def _log_swap(swapped: bool, prior: float) -> float:
    return math.log(prior) if swapped else math.log1p(-prior)


def face_readings(valid: np.ndarray) -> list[tuple[list[int], float]]:
    """The left/right readings :func:`head_pose` weighs: the face key points' order (nose, left
    eye, right eye, left ear, right ear) with the eye pair and the ear pair each as given or
    swapped (a pair swaps only when both of its points are valid), and each reading's prior log
    weight (:data:`EYE_SWAP_PRIOR`, :data:`EAR_SWAP_PRIOR`)."""
    eyes_both, ears_both = bool(valid[LEFT_EYE] and valid[RIGHT_EYE]), bool(valid[LEFT_EAR] and valid[RIGHT_EAR])
    out = []
    for eyes_swapped in (False, True) if eyes_both else (False,):
        for ears_swapped in (False, True) if ears_both else (False,):
            order = [NOSE] + ([RIGHT_EYE, LEFT_EYE] if eyes_swapped else [LEFT_EYE, RIGHT_EYE])
            order += [RIGHT_EAR, LEFT_EAR] if ears_swapped else [LEFT_EAR, RIGHT_EAR]
            logw = ((_log_swap(eyes_swapped, EYE_SWAP_PRIOR) if eyes_both else 0.0)
                    + (_log_swap(ears_swapped, EAR_SWAP_PRIOR) if ears_both else 0.0))
            out.append((order, logw))
    return out


def head_pose(keypoints: np.ndarray, valid: np.ndarray, px_per_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The 2D eye (px) of a head model fitted to the valid face key points (at least one) and the
    posterior weights (H,) of its yaw-pitch hypotheses (:data:`HEAD_MODEL_M`, weak perspective at
    ``px_per_m``), marginal over the left/right readings of the face (:func:`face_readings`).

    Per hypothesis and reading the translation is fitted by iteratively reweighted least
    squares under a Cauchy loss of scale :data:`HEAD_FIT_SCALE_M`; each face key point's
    confidence below :data:`LOW_CONF` or not is read against how likely the hypothesis shows it
    (:data:`VIS_THRESHOLDS`); the shoulders, as given or swapped (:data:`SHOULDER_SWAP_PRIOR`),
    are a loose prior on the turn. The 2D eye is the posterior mean of the hypotheses' eyes.
    With one face key point the orientation comes from the others' absence and the shoulders."""
    pts, eye, _, shoulder_x, seen = _HEAD
    kp = np.asarray(keypoints, dtype=np.float64)
    shoulders = 0.0
    if valid[LEFT_SHOULDER] and valid[RIGHT_SHOULDER]:
        du = (kp[LEFT_SHOULDER, 0] - kp[RIGHT_SHOULDER, 0]) / px_per_m
        straight = -0.5 * ((du - SHOULDER_WIDTH_M * shoulder_x) / SHOULDER_SD_M) ** 2
        crossed = -0.5 * ((du + SHOULDER_WIDTH_M * shoulder_x) / SHOULDER_SD_M) ** 2
        shoulders = np.logaddexp(_log_swap(False, SHOULDER_SWAP_PRIOR) + straight,
                                 _log_swap(True, SHOULDER_SWAP_PRIOR) + crossed)
    c2 = HEAD_FIT_SCALE_M ** 2
    logps, uvs = [], []
    for order, logw in face_readings(valid):
        js = [j for j in range(5) if valid[order[j]]]
        obs = kp[[order[j] for j in js], :2] / px_per_m  # metres at the face
        r = obs[None] - pts[:, js, :2]  # (H, J, 2)
        w = np.ones(r.shape[:2])
        for _ in range(HEAD_FIT_ITERATIONS + 1):
            t = (r * w[..., None]).sum(1) / w.sum(1)[:, None]
            e2 = ((r - t[:, None]) ** 2).sum(2)
            w = 1.0 / (1.0 + e2 / c2)
        low = np.nan_to_num(kp[order, 2]) < LOW_CONF  # (5,): below it or missing
        lik = (seen * np.where(low, LOW_CONF_SEEN, 1.0 - LOW_CONF_SEEN)
               + (1.0 - seen) * np.where(low, LOW_CONF_HIDDEN, 1.0 - LOW_CONF_HIDDEN))
        logps.append(_HEAD_LOG_PRIOR + logw - np.log1p(e2 / c2).sum(1) + shoulders + np.log(lik).sum(1))
        uvs.append(px_per_m * (t + eye[:, :2]))
    logp = np.stack(logps)  # (readings, H)
    p = np.exp(logp - logp.max())
    p /= p.sum()
    return np.einsum("rh,rhk->k", p, np.stack(uvs)), p.sum(0)


def eye_behind_surface(cos_away: float | np.ndarray) -> float | np.ndarray:
    """Metres from the surface read at the 2D eye to the eye, along the depth (:data:`EYE_BEHIND_SURFACE_M`)."""
    out = np.interp(cos_away, EYE_BEHIND_COS, EYE_BEHIND_SURFACE_M)
    return float(out) if np.ndim(out) == 0 else out


def eye_behind_posterior(weights: np.ndarray) -> float:
    """The posterior median of :func:`eye_behind_surface` over the head model's hypotheses
    (``weights`` from :func:`head_pose`)."""
    off = eye_behind_surface(_HEAD[2])
    order = np.argsort(off, kind="stable")
    cum = np.cumsum(np.asarray(weights, dtype=np.float64)[order])
    return float(off[order][min(int(np.searchsorted(cum, 0.5 * cum[-1])), len(off) - 1)])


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
       and the posterior over how far the face is turned away from the camera, with the eye
       and ear pairs and the shoulders each possibly read left for right.
       ``eye_uv_source`` names the best key points it had: ``"eyes"``
       (one or both), else ``"nose"``, else ``"ears"``.
    5. Eye depth ``Z``: the nearest surface in a window around ``eye_uv`` (radius
       ``max(2, round(EYE_WINDOW_M fx / Z0))``; ``Z0`` if too few of its pixels are valid)
       plus the posterior median of :func:`eye_behind_surface` (:func:`eye_behind_posterior`;
       0 facing the camera, 0.163 m facing away: the camera sees the back of the head and the
       eye is on the face).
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
        uv, weights = head_pose(kp, valid, px_per_m)
        return uv, eye_behind_posterior(weights)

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
    eye_uv, behind = eye_2d(fx / z)
    z_eye = _window_depth(depth, eye_uv[None], max(DEPTH_WINDOW_MIN, round(EYE_WINDOW_M * fx / z)))
    z = (z if z_eye is None else z_eye) + behind
    center = (0.5 * (pts[:, 0].min() + pts[:, 0].max()), float(eye_uv[1]))
    head_box = finish(_box(center, HEAD_BOX_WIDTH_M * fx / z, HEAD_BOX_HEIGHT_M * fy / z))
    eye_xyz = np.array([(eye_uv[0] - cx) * z / fx, (eye_uv[1] - cy) * z / fy, z])
    return PersonEstimate(kp, head_box, "depth", eye_uv, uv_source, eye_xyz, z_source, face_score, None,
                          person_box, source_index)
