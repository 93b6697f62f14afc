"""Frame + render -> the labels written to disk (GFIE rows, extras, person mask), and the
consistency checks run on every frame against its exact render before it is written (the
checks of a written row, :func:`gfie.rows.check_row`, belong to the format package).

Every label is in the frame's OpenCV camera frame (x right, y down, z forward, metres;
pixels with integer coordinates at pixel centres), see :mod:`gfie.camera` and
docs/format.md. A 3D point projects to pixel ``(floor(u + 0.5), floor(v + 0.5))``.

Problems are human-readable strings; those starting with :data:`gfie.rows.WARNING_PREFIX` are
warnings (e.g. a sensor hole at the target, which real Kinect data has too) and do not
reject a frame; every other string is a failure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gfie.camera import project, world_to_camera
from gfie.extras import to_jsonable
from gfie.layout import FORMAT_VERSION
from gfie.rows import (
    box_problems,
    finite_problems,
    inside_image,
    neighbourhood,
    pixel_of,
    projection_problems,
)
from gfie.skeleton import COCO17
from synthgaze.scenes.frame import Frame, RenderResult
from synthgaze.sensor.keypoint_noise import measured_keypoints
from synthgaze.sensor.models import detect_keypoints

HEAD_PARTS = ("head",)  # SceneObject.part values that make up a person's head

# A joint counts as visible when the pixel it projects to shows its own person and the
# surface there is at most this far in front of it (joints lie inside the body, about a
# limb radius behind the surface; face landmarks lie on it). Metres, COCO-17 order.
JOINT_DEPTH_TOL_M = np.array([0.04, 0.04, 0.04, 0.05, 0.05,  # nose, eyes, ears
                              0.12, 0.12, 0.08, 0.08, 0.07, 0.07,  # shoulders, elbows, wrists
                              0.15, 0.15, 0.10, 0.10, 0.08, 0.08])  # hips, knees, ankles

# check_frame tolerances (exact render).
FRAME_TOL_PX = 0.01  # label (u, v) vs projection of its (X, Y, Z)
FRAME_TARGET_TOL_M = 0.03  # |rendered depth - gaze_Z| near the target pixel, plus the local slope
FRAME_EYE_TOL_M = 0.03  # rendered head surface vs eye_Z, face towards the camera
HEAD_DEPTH_M = 0.30  # the most the head's surface can lie in front of the eye (back of the head)
FACING_COS = 0.5  # gaze within 60 degrees of the camera direction: the face must be seen


@dataclass(frozen=True)
class FrameLabels:
    """The labels of one frame.

    rows: one dict per person (frame order), keys :data:`GFIE_COLUMNS` + :data:`EXTRA_COLUMNS`,
        values Python ints (ids) and floats (px, metres, OpenCV camera frame).
    extras: the per-frame JSON of docs/format.md, JSON-serialisable (NaN already None).
    mask: (H, W) uint8, 0 = no person, ``p + 1`` = pixels of person_index ``p``.
    """

    rows: list[dict]
    extras: dict
    mask: np.ndarray


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def _box(uv: np.ndarray, width: int, height: int) -> list[float]:
    """Bounds [x_min, y_min, x_max, y_max] of finite (N, 2) points, clipped to the pixel
    centres of the image ([0, W - 1] x [0, H - 1]); NaN x 4 when none is finite."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    if len(uv) == 0:
        return [math.nan] * 4
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    x0, x1 = np.clip([lo[0], hi[0]], 0.0, width - 1.0)
    y0, y1 = np.clip([lo[1], hi[1]], 0.0, height - 1.0)
    return [float(x0), float(y0), float(x1), float(y1)]


def _depth_step(depth: np.ndarray, keep: np.ndarray) -> float:
    """Largest depth change between horizontally or vertically adjacent pixels that are both
    ``keep`` (metres; 0 when there are none): the surface's depth slope per pixel, which is how
    far the depth at a pixel centre can be from that of a point inside the pixel."""
    steps = [0.0]
    for a, b, ka, kb in ((depth[:, 1:], depth[:, :-1], keep[:, 1:], keep[:, :-1]),
                         (depth[1:], depth[:-1], keep[1:], keep[:-1])):
        both = ka & kb
        if both.any():
            steps.append(float(np.max(np.abs(a - b)[both])))
    return max(steps)


def _check_result(frame: Frame, result: RenderResult) -> tuple[int, int]:
    k = frame.camera.intrinsics
    shape = (k.height, k.width)
    for name, arr, tail in (("rgb", result.rgb, (3,)), ("depth", result.depth, ()),
                            ("instance", result.instance, ())):
        if tuple(arr.shape) != shape + tail:
            raise ValueError(f"render {name} has shape {arr.shape}, the frame's camera needs {shape + tail}")
    return k.width, k.height


def _person_of_instance(frame: Frame, instance: np.ndarray) -> np.ndarray:
    """(max_id + 1,) int64 lookup: instance id -> person_index (-1 for non-person objects / 0)."""
    max_id = max([int(o.instance_id) for o in frame.objects], default=0)
    found = int(instance.max()) if instance.size else 0
    if found > max_id:
        raise ValueError(f"the instance map holds id {found}, but no object of frame {frame.index} has it")
    lut = np.full(max_id + 1, -1, dtype=np.int64)
    for o in frame.objects:
        if o.person_index >= 0:
            if o.person_index >= len(frame.persons):
                raise ValueError(f"object {o.name!r} has person_index {o.person_index}, but frame "
                                 f"{frame.index} has {len(frame.persons)} persons")
            lut[int(o.instance_id)] = o.person_index
    return lut


def person_mask(person_of: np.ndarray, instance: np.ndarray) -> np.ndarray:
    """(H, W) uint8 person mask (0: no person, ``p + 1``: person_index ``p``) of an instance map.

    person_of: (max_id + 1,) int lookup from :func:`_person_of_instance`; instance: (H, W)
    int32 ids, all in ``0..max_id``. One table lookup per pixel (OpenCV's 8-bit LUT when
    every id fits in 8 bits, as in every generated frame with fewer than 256 objects).
    """
    table = (np.asarray(person_of) + 1).astype(np.uint8)  # (max_id + 1,)
    if len(table) <= 256:
        import cv2

        lut = np.zeros(256, dtype=np.uint8)
        lut[:len(table)] = table
        return cv2.LUT(np.asarray(instance).astype(np.uint8), lut)
    return table[instance]


def joint_visibility(kp3d: np.ndarray, kp2d: np.ndarray, own: np.ndarray, instance: np.ndarray,
                     depth: np.ndarray) -> np.ndarray:
    """COCO-style visibility of a person's joints in an exact render.

    kp3d: (17, 3) camera frame, metres; kp2d: (17, 2) their projections, px.
    own: (max_id + 1,) bool, which instance ids belong to this person.
    instance: (H, W) int32 ids; depth: (H, W) float32 exact planar depth, NaN = nothing.
    returns: (17,) int64: 0 outside the image (or behind the camera), 1 inside but
    occluded, 2 visible (the pixel shows this person, at most ``JOINT_DEPTH_TOL_M[j]`` in
    front of the joint).
    """
    kp3d = np.asarray(kp3d, dtype=np.float64)
    if kp3d.shape != (17, 3) or np.shape(kp2d) != (17, 2):
        raise ValueError(f"need (17, 3) and (17, 2) keypoints, got {kp3d.shape} and {np.shape(kp2d)}")
    h, w = instance.shape
    col, row = pixel_of(kp2d)
    inside = inside_image(col, row, w, h) & (kp3d[:, 2] > 0)
    c, r = np.where(inside, col, 0), np.where(inside, row, 0)
    ids = instance[r, c]
    mine = own[np.clip(ids, 0, len(own) - 1)] & (ids < len(own))
    with np.errstate(invalid="ignore"):
        close = kp3d[:, 2] - depth[r, c] <= JOINT_DEPTH_TOL_M
    return np.where(inside, np.where(mine & close, 2, 1), 0).astype(np.int64)


def _person_scale(kp2d: np.ndarray, head_box: list[float]) -> float:
    """Person size in px for detector jitter: the torso height (shoulder midpoint to hip
    midpoint), else 3 head-box heights, at least 4 px."""
    torso = np.linalg.norm((kp2d[5] + kp2d[6]) / 2.0 - (kp2d[11] + kp2d[12]) / 2.0)
    if not np.isfinite(torso) or torso < 1.0:
        torso = 3.0 * (head_box[3] - head_box[1])
    return float(max(torso, 4.0)) if np.isfinite(torso) else 4.0


# --------------------------------------------------------------------------------------
# labels
# --------------------------------------------------------------------------------------
def make_labels(frame: Frame, result: RenderResult, sensed_depth: np.ndarray,
                sensor_rng: np.random.Generator, keypoints_model: str = "oracle") -> FrameLabels:
    """Labels of one frame, per docs/format.md.

    frame: what was rendered; result: its exact render (rgb, depth, instance at (H, W));
    sensed_depth: (H, W) float32 metres, NaN invalid, the depth that will be written (its
    value at each target is recorded as ``target_depth_sensed``, and its valid fraction as
    ``depth_valid_fraction``); sensor_rng: draws the detector-like keypoints; keypoints_model:
    ``"oracle"`` (:func:`synthgaze.sensor.detect_keypoints`, from the exact occlusion flag) or
    ``"measured"`` (:func:`synthgaze.sensor.keypoint_noise.measured_keypoints`, the table measured
    with BlazePose).

    Head box: bounds of the projected ``Person.head_points``, clipped to the image's pixel
    centres; face box likewise from ``face_points``. Keypoint visibility: see
    :func:`joint_visibility`. The gaze vector is ``normalize(target - eye)`` in the camera frame.
    """
    w, h = _check_result(frame, result)
    sensed = np.asarray(sensed_depth)
    if sensed.shape != (h, w):
        raise ValueError(f"sensed depth has shape {sensed.shape}, expected {(h, w)}")
    k = frame.camera.intrinsics
    pose = frame.camera.world_from_cam
    person_of = _person_of_instance(frame, result.instance)
    mask = person_mask(person_of, result.instance)

    rows, persons = [], []
    for p, person in enumerate(frame.persons):
        eye = world_to_camera(np.asarray(person.eye, dtype=np.float64).reshape(3), pose)
        target = world_to_camera(np.asarray(person.target, dtype=np.float64).reshape(3), pose)
        eye_uv, target_uv = project(eye, k), project(target, k)
        g = target - eye
        n = float(np.linalg.norm(g))
        gaze = g / n if n > 0 else np.full(3, np.nan)
        head_pts = world_to_camera(np.asarray(person.head_points, dtype=np.float64).reshape(-1, 3), pose)
        face_pts = world_to_camera(np.asarray(person.face_points, dtype=np.float64).reshape(-1, 3), pose)
        head_box, face_box = _box(project(head_pts, k), w, h), _box(project(face_pts, k), w, h)
        joints = np.asarray(person.joints, dtype=np.float64)
        if joints.shape != (len(COCO17), 3):
            raise ValueError(f"person {p} of frame {frame.index}: joints must be (17, 3), got {joints.shape}")
        kp3d = world_to_camera(joints, pose)
        kp2d = project(kp3d, k)
        vis = joint_visibility(kp3d, kp2d, person_of == p, result.instance, result.depth)
        if keypoints_model == "measured":
            detected = measured_keypoints(kp2d, vis, (w, h), sensor_rng)
        elif keypoints_model == "oracle":
            detected = detect_keypoints(kp2d, vis, _person_scale(kp2d, head_box), (w, h), sensor_rng)
        else:
            raise ValueError(f"keypoints_model must be 'oracle' or 'measured', got {keypoints_model!r}")
        tc, tr = pixel_of(target_uv)
        sensed_at_target = float(sensed[tr, tc]) if inside_image(tc, tr, w, h) else math.nan

        eye_uv_l = [float(x) for x in eye_uv]
        eye_xyz = [float(x) for x in eye]
        target_uv_l = [float(x) for x in target_uv]
        target_xyz = [float(x) for x in target]
        rows.append({
            "scene_id": int(frame.scene_id), "frame_id": int(frame.frame_id),
            "h_x_min": head_box[0], "h_y_min": head_box[1], "h_x_max": head_box[2], "h_y_max": head_box[3],
            "eye_u": eye_uv_l[0], "eye_v": eye_uv_l[1],
            "eye_X": eye_xyz[0], "eye_Y": eye_xyz[1], "eye_Z": eye_xyz[2],
            "gaze_u": target_uv_l[0], "gaze_v": target_uv_l[1],
            "gaze_X": target_xyz[0], "gaze_Y": target_xyz[1], "gaze_Z": target_xyz[2],
            "person_index": p, "person_id": int(person.person_id), "frame_index": int(frame.index),
        })
        persons.append({
            "person_index": p, "person_id": int(person.person_id),
            "eye_uv": eye_uv_l, "eye_xyz": eye_xyz,
            "target_uv": target_uv_l, "target_xyz": target_xyz,
            "gaze": [float(x) for x in gaze],
            "head_box": head_box, "face_box": face_box,
            "keypoints_3d": kp3d.tolist(),
            "keypoints_2d": [[float(u), float(v), int(s)] for (u, v), s in zip(kp2d, vis)],
            "keypoints_2d_detected": detected.tolist(),
            "activity": str(person.activity), "target_object": str(person.target_object),
            "target_depth_sensed": sensed_at_target,
            "factors": dict(person.factors),
        })
    extras = {
        "format_version": FORMAT_VERSION,
        "frame_index": int(frame.index), "seed": int(frame.seed),
        "attempt": int(frame.factors.get("attempt", 0)),
        "split": str(frame.split), "scene_id": int(frame.scene_id), "frame_id": int(frame.frame_id),
        "scene_family": str(frame.scene_family),
        "image_size": [w, h],
        "intrinsics": [float(x) for x in k.as_gfie()],
        "depth_valid_fraction": np.count_nonzero(np.isfinite(sensed)) / sensed.size if sensed.size else 0.0,
        "factors": dict(frame.factors),
        "persons": persons,
    }
    return FrameLabels(rows=rows, extras=to_jsonable(extras), mask=mask)


# --------------------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------------------


def check_frame(frame: Frame, result: RenderResult, labels: FrameLabels) -> list[str]:
    """Consistency of one frame's labels with its exact render; [] when all is well.

    Per person: every GFIE value finite; eye and target project to their 2D labels (within
    :data:`FRAME_TOL_PX`) and lie inside the image; the target lies on the rendered target
    object (some pixel of the 3x3 around the target pixel shows ``target_object`` at a
    depth within :data:`FRAME_TARGET_TOL_M` of gaze_Z, plus the surface's depth change per
    pixel there, so that grazing surfaces are judged fairly); the eye lies on the person's
    rendered head (some pixel of the 3x3 around the eye pixel shows a head part of that
    person, at most :data:`HEAD_DEPTH_M` in front of eye_Z and at most
    :data:`FRAME_EYE_TOL_M` behind it; within :data:`FRAME_EYE_TOL_M` either way when the
    gaze points towards the camera, so the face must be seen); the head box contains the
    eye and lies in the image; the extras agree with the row. No warnings are produced.
    """
    w, h = _check_result(frame, result)
    k = frame.camera.intrinsics
    problems = []
    n_extras = len(labels.extras.get("persons", ()))
    if len(labels.rows) != len(frame.persons) or n_extras != len(frame.persons):
        return [(f"frame {frame.index}: {len(frame.persons)} persons, {len(labels.rows)} rows, "
                f"{n_extras} extras entries")]
    if labels.mask.shape != (h, w) or labels.mask.dtype != np.uint8:
        problems.append(f"frame {frame.index}: mask is {labels.mask.shape} {labels.mask.dtype}, "
                        f"expected ({h}, {w}) uint8")
    names = {o.name: o for o in frame.objects}
    for p, (row, ex) in enumerate(zip(labels.rows, labels.extras["persons"])):
        where = f"frame {frame.index} person {p}"
        bad = finite_problems(row, where)
        if bad:
            problems += bad
            continue
        problems += projection_problems(row, k, FRAME_TOL_PX, where)
        problems += box_problems(row, w, h, 0.5, where)
        if (ex["eye_uv"] != [row["eye_u"], row["eye_v"]] or ex["target_xyz"] != [row["gaze_X"], row["gaze_Y"],
                                                                                 row["gaze_Z"]]
                or ex["head_box"] != [row["h_x_min"], row["h_y_min"], row["h_x_max"], row["h_y_max"]]):
            problems.append(f"{where}: extras and annotation row disagree")
        person = frame.persons[p]

        # target on its object
        tc, tr = (int(x) for x in pixel_of(np.array([row["gaze_u"], row["gaze_v"]])))
        target_obj = names.get(person.target_object)
        if not inside_image(tc, tr, w, h):
            problems.append(f"{where}: target pixel ({tc}, {tr}) is outside the image")
        elif target_obj is None:
            problems.append(f"{where}: target object {person.target_object!r} is not in the frame")
        else:
            ids = neighbourhood(result.instance, tc, tr, 1)
            win = neighbourhood(result.depth, tc, tr, 1)
            on_target = ids == target_obj.instance_id
            depths = win[on_target]
            if depths.size == 0:
                seen = int(result.instance[tr, tc])
                seen_name = next((o.name for o in frame.objects if o.instance_id == seen), "nothing")
                problems.append(f"{where}: target pixel ({tc}, {tr}) shows {seen_name!r}, not the target "
                                f"{person.target_object!r} (occluded or off the object)")
            else:
                err = float(np.min(np.abs(depths - row["gaze_Z"])))
                tol = FRAME_TARGET_TOL_M + _depth_step(win, on_target)
                if err > tol:
                    problems.append(f"{where}: rendered depth at the target is {err:.3f} m from gaze_Z "
                                    f"{row['gaze_Z']:.3f} m (tolerance {tol:.3f} m)")

        # eye on the head
        ec, er = (int(x) for x in pixel_of(np.array([row["eye_u"], row["eye_v"]])))
        if not inside_image(ec, er, w, h):
            problems.append(f"{where}: eye pixel ({ec}, {er}) is outside the image")
            continue
        head_ids = [o.instance_id for o in frame.objects if o.person_index == p and o.part in HEAD_PARTS]
        ids = neighbourhood(result.instance, ec, er, 1)
        on_head = np.isin(ids, head_ids)
        if not on_head.any():
            problems.append(f"{where}: eye pixel ({ec}, {er}) does not show the person's head (occluded?)")
            continue
        d = neighbourhood(result.depth, ec, er, 1)[on_head]
        eye = np.array([row["eye_X"], row["eye_Y"], row["eye_Z"]])
        gaze = np.array([row["gaze_X"], row["gaze_Y"], row["gaze_Z"]]) - eye
        cos_to_camera = float(-gaze @ eye) / max(float(np.linalg.norm(gaze) * np.linalg.norm(eye)), 1e-12)
        facing = cos_to_camera > FACING_COS
        front = HEAD_DEPTH_M if not facing else FRAME_EYE_TOL_M
        ok = (row["eye_Z"] - d <= front) & (d - row["eye_Z"] <= FRAME_EYE_TOL_M)
        if not ok.any():
            err = float(np.min(np.abs(d - row["eye_Z"])))
            problems.append(f"{where}: the head surface at the eye pixel is {err:.3f} m from eye_Z "
                            f"{row['eye_Z']:.3f} m{' (the face should be visible)' if facing else ''}")
    return problems


