"""A small GFIE-layout dataset drawn with NumPy alone (no renderer, no OpenGL), written through
the format package as the generator writes its own: for the gtd tests that need a dataset but
not the generator's pictures.

Each frame: a back wall (a plane of planar depth ``Z = wall_z``), a person as a head (a sphere)
on a torso (a box), seen by the Kinect-like camera of :meth:`gfie.camera.Intrinsics.kinect`, one
or two persons looking at a point of the wall. Depth is exact (no sensor noise); the eye lies on
the head's front surface; the target lies on the wall, off every person; the key points are the
projections of a COCO-17 skeleton around the head and torso (``keypoints_2d_detected``: those
with a small seeded jitter). Every row passes :func:`gfie.rows.check_row` with the generator's
3x3 target rule, so :func:`gfie.checker.check_dataset` finds no failure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gfie.camera import Intrinsics, project, unproject
from gfie.frame_files import encode_frame, write_frame
from gfie.layout import FORMAT_VERSION, SPLITS
from gfie.manifest import write_aggregates

WIDTH, HEIGHT = 160, 90
FRAMES_PER_SCENE = 5
HEAD_RADIUS = 0.11
# COCO-17 offsets from the head's centre (metres, camera frame: x right, y down), the face
# landmarks on the head's front, the body below it.
_JOINTS = np.array([
    [0.0, 0.02, -1.0], [-0.035, -0.015, -0.9], [0.035, -0.015, -0.9], [-0.09, 0.0, -0.2], [0.09, 0.0, -0.2],
    [-0.2, 0.25, 0.0], [0.2, 0.25, 0.0], [-0.25, 0.5, 0.0], [0.25, 0.5, 0.0], [-0.25, 0.72, -0.05],
    [0.25, 0.72, -0.05], [-0.12, 0.75, 0.0], [0.12, 0.75, 0.0], [-0.12, 1.2, 0.0], [0.12, 1.2, 0.0],
    [-0.12, 1.62, 0.0], [0.12, 1.62, 0.0],
])
_JOINTS[:5, 2] *= HEAD_RADIUS  # face landmarks and ears on the head's surface (z towards the camera)


def split_of(index: int, n: int) -> tuple[str, int, int]:
    """(split, scene_id, frame_id) of frame ``index`` of ``n``: 75 % train, then valid, then
    test, :data:`FRAMES_PER_SCENE` frames per scene layout (test: at least two layouts)."""
    n_test = max(2, n // 8)
    n_valid = max(1, n // 8)
    n_train = n - n_valid - n_test
    if index < n_train:
        split, k = "train", index
    elif index < n_train + n_valid:
        split, k = "valid", index - n_train
    else:
        split, k = "test", index - n_train - n_valid
    per_scene = FRAMES_PER_SCENE if split != "test" else max(1, min(FRAMES_PER_SCENE, n_test // 2))
    scene_id = 1 + SPLITS.index(split) * 100 + k // per_scene
    return split, scene_id, k % per_scene


def _draw_frame(rng: np.random.Generator, k: Intrinsics, n_persons: int) -> dict[str, Any]:
    """One frame's depth, RGB, mask and per-person labels (see the module)."""
    h, w = k.height, k.width
    wall_z = float(rng.uniform(3.0, 4.0))
    depth = np.full((h, w), wall_z, dtype=np.float64)
    rgb = np.empty((h, w, 3), dtype=np.uint8)
    rgb[:] = rng.integers(120, 220, 3)
    rgb = cv2.add(rgb, rng.integers(0, 12, (h, w, 3), dtype=np.uint8))  # some texture
    mask = np.zeros((h, w), dtype=np.uint8)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    persons = []
    slots = rng.permutation([-0.35, 0.35]) if n_persons == 2 else [float(rng.uniform(-0.2, 0.2))]
    for p in range(n_persons):
        z = float(rng.uniform(1.6, 2.2))
        centre = np.array([float(slots[p]) * z, float(rng.uniform(-0.35, -0.15)) * z, z])
        # the torso: a box from the shoulders down, 0.5 m wide, at the head's depth
        top, bottom = project(centre + [0, 0.22, 0], k)[1], project(centre + [0, 1.7, 0], k)[1]
        left, right = project(centre + [-0.24, 0, 0], k)[0], project(centre + [0.24, 0, 0], k)[0]
        torso = (u >= left) & (u <= right) & (v >= top) & (v <= bottom) & (centre[2] + 0.05 < depth)
        depth[torso] = centre[2] + 0.05
        mask[torso] = p + 1
        rgb[torso] = rng.integers(30, 200, 3)
        # the head: the sphere's front surface, per pixel along its ray
        ray = unproject(np.stack([u, v], -1), np.ones((h, w)), k)  # (H, W, 3) at z = 1
        a = np.einsum("hwc,hwc->hw", ray, ray)
        b = -2.0 * ray @ centre
        disc = b * b - 4 * a * (centre @ centre - HEAD_RADIUS ** 2)
        t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        head = (disc >= 0) & (t < depth)
        depth[head] = t[head]
        mask[head] = p + 1
        rgb[head] = (200, 160, 130)
        eye = centre + [0.0, -0.015, -HEAD_RADIUS]
        joints = centre + _JOINTS
        kp2d = project(joints, k)
        persons.append({"p": p, "eye": eye, "centre": centre, "joints": joints, "kp2d": kp2d,
                        "head": head})
    # targets: a wall pixel that no person covers (3x3 of wall around it), one per person
    wall = mask == 0
    ok = wall.copy()
    ok[1:-1, 1:-1] = wall[:-2, :-2] & wall[2:, 2:] & wall[:-2, 2:] & wall[2:, :-2] & wall[1:-1, 1:-1]
    ok[[0, -1], :] = False
    ok[:, [0, -1]] = False
    ok[:4], ok[-4:], ok[:, :4], ok[:, -4:] = False, False, False, False
    rows, cols = np.nonzero(ok)
    out = []
    for q in persons:
        j = int(rng.integers(len(rows)))
        t_uv = np.array([float(cols[j]) + rng.uniform(-0.3, 0.3), float(rows[j]) + rng.uniform(-0.3, 0.3)])
        target = unproject(t_uv, np.float64(wall_z), k)
        hu, hv = np.nonzero(q["head"].T)
        head_box = [float(hu.min()), float(hv.min()), float(hu.max()), float(hv.max())]
        g = target - q["eye"]
        vis = np.where((q["kp2d"][:, 0] >= 0) & (q["kp2d"][:, 0] <= k.width - 1)
                       & (q["kp2d"][:, 1] >= 0) & (q["kp2d"][:, 1] <= k.height - 1), 2, 0)
        jitter = rng.normal(0.0, 0.8, (17, 2))
        detected = [[float(a), float(b), 0.9 if s else 0.0] for (a, b), s in zip(q["kp2d"] + jitter, vis)]
        out.append({
            "eye": q["eye"], "target": target, "target_uv": t_uv, "gaze": g / np.linalg.norm(g),
            "head_box": head_box, "kp3d": q["joints"], "kp2d": q["kp2d"], "vis": vis, "detected": detected,
        })
    return {"depth": depth.astype(np.float32), "rgb": rgb, "mask": mask, "persons": out}


def write_numpy_dataset(root: str | Path, n: int = 40, seed: int = 0) -> Path:
    """Write ``n`` frames (1-2 persons each) of the dataset of this module under ``root``; returns it."""
    root = Path(root)
    k = Intrinsics.kinect(WIDTH, HEIGHT)
    for index in range(n):
        rng = np.random.default_rng([seed, index])
        split, scene_id, frame_id = split_of(index, n)
        f = _draw_frame(rng, k, 1 + index % 2)
        persons = []
        for p, q in enumerate(f["persons"]):
            eye_uv = project(q["eye"], k)
            persons.append({
                "person_index": p, "person_id": 1000 * SPLITS.index(split) + 2 * scene_id + p,
                "eye_uv": [float(x) for x in eye_uv], "eye_xyz": [float(x) for x in q["eye"]],
                "target_uv": [float(x) for x in q["target_uv"]], "target_xyz": [float(x) for x in q["target"]],
                "gaze": [float(x) for x in q["gaze"]], "head_box": q["head_box"], "face_box": q["head_box"],
                "keypoints_3d": q["kp3d"].tolist(),
                "keypoints_2d": [[float(a), float(b), int(s)] for (a, b), s in zip(q["kp2d"], q["vis"])],
                "keypoints_2d_detected": q["detected"],
                "activity": ("idle", "pointing", "holding")[(index + p) % 3], "target_object": "wall_back",
                "target_depth_sensed": float(q["target"][2]), "factors": {},
            })
        extras = {
            "format_version": FORMAT_VERSION, "frame_index": index, "seed": seed, "attempt": 0,
            "split": split, "scene_id": scene_id, "frame_id": frame_id, "scene_family": "numpy_wall",
            "image_size": [WIDTH, HEIGHT], "intrinsics": [float(x) for x in k.as_gfie()],
            "depth_valid_fraction": 1.0, "factors": {}, "persons": persons,
        }
        write_frame(root, encode_frame(f["rgb"], f["depth"], f["mask"], extras, "npy"), durable=False)
    identity = {"format_version": FORMAT_VERSION, "generator": "tests/gtd/numpy_dataset.py", "n": n, "seed": seed,
                "width": WIDTH, "height": HEIGHT}
    write_aggregates(root, identity, k.as_gfie(), {"numpy": np.__version__})
    return root
