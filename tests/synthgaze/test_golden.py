"""Pinned output: sampled frames and sensor output must match the values recorded in
``tests/synthgaze/data/golden.json``.

The other tests check that a run reproduces itself (same seed, any worker count, resumed
runs); this one checks that it reproduces what the generator made when the file was
recorded, so that a refactoring which changes a single random draw, its order or a
formula shows up here. It pins the renderer-free stages (the sampler's frames: layout,
objects and their meshes, people, targets, lights, every factor; the sensor models on a
fixed input), which are plain NumPy/OpenCV arithmetic. The frames are sampled with
``persons.bodies: capsule``, the bodies of format 3, so that the file recorded before the
skinned bodies still pins them (the switch keeps the old bodies' every draw). The rendered pixels depend on the
OpenGL driver and are not pinned here; ``test_runner`` checks their determinism.
``frames`` pins the ``v3`` behaviour (format 3's, recorded before format 4 and unchanged
since: the switch reproduces it), ``frames_balanced`` the ``balanced`` default of format 4;
``sensor.keypoints`` the oracle key points, ``keypoints_measured`` the measured table's.

Floats are compared to a relative 1e-9 (absolute 1e-9 near zero; 1.5e-4 inside
``factors``, whose numbers the generator rounds to 4 decimals, so that a last-bit
difference cannot fail the test by flipping a rounding), so the last-bit differences
between CPUs' vector maths pass and a changed draw does not (it moves values by far more).
After an intended change of the output, record the file again with
``python -m tests.synthgaze.test_golden`` and say so in the commit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

GOLDEN = Path(__file__).resolve().parent / "data" / "golden.json"
SEED = 0
# (scene family, frame index, split, scene_id, frame_id, attempt, persons, width, height)
CASES = (
    ("office", 0, "train", 0, 0, 0, (1, 1), 640, 360),
    ("office", 7, "valid", 4, 2, 1, (1, 3), 320, 180),
    ("office", 44, "train", 9, 6, 0, (1, 2), 640, 360),
    ("office", 50, "test", 2, 3, 3, (3, 3), 640, 360),
    ("living_room", 3, "train", 3, 3, 0, (2, 3), 640, 360),
    ("living_room", 21, "test", 5, 0, 0, (1, 2), 160, 90),
    ("living_room", 60, "train", 12, 10, 1, (1, 1), 640, 360),
    ("living_room", 61, "valid", 1, 4, 0, (2, 3), 320, 180),
    ("lab", 12, "train", 6, 12, 0, (1, 3), 640, 360),
    ("lab", 30, "valid", 7, 1, 2, (2, 2), 320, 180),
    ("lab", 70, "train", 15, 0, 0, (1, 2), 640, 360),
    ("lab", 71, "test", 8, 5, 1, (1, 3), 640, 360),
)


def _arr(x: Any) -> list:
    return np.asarray(x, dtype=np.float64).round(12).tolist()


def frame_record(frame: Any) -> dict[str, Any]:
    """JSON-able summary of a sampled Frame: everything it holds, meshes as counts and sums."""
    objects = []
    for o in frame.objects:
        v = np.asarray(o.mesh.vertices, dtype=np.float64)
        c = np.asarray(o.mesh.visual.face_colors, dtype=np.int64)
        objects.append({
            "name": o.name, "instance_id": int(o.instance_id), "category": o.category,
            "part": o.part, "person_index": int(o.person_index), "target": bool(o.target_candidate),
            "roughness": float(o.roughness), "metallic": float(o.metallic),
            "n_vertices": len(v), "n_faces": len(o.mesh.faces),
            "faces_sum": int(np.asarray(o.mesh.faces, dtype=np.int64).sum()),
            "vertex_sum": _arr(v.sum(axis=0)), "vertex_abs_sum": float(np.abs(v).sum()),
            "color_sum": c.sum(axis=0).tolist(),
        })
    persons = [{
        "person_id": int(p.person_id), "joints": _arr(p.joints), "eye": _arr(p.eye), "gaze": _arr(p.gaze),
        "target": _arr(p.target), "target_object": p.target_object, "activity": p.activity,
        "head_points_sum": _arr(np.sum(p.head_points, axis=0)),
        "face_points_sum": _arr(np.sum(p.face_points, axis=0)), "factors": p.factors,
    } for p in frame.persons]
    lights = [{"kind": lt.kind, "position": _arr(lt.position), "direction": _arr(lt.direction),
               "color": _arr(lt.color), "intensity": float(lt.intensity)} for lt in frame.lights]
    cam = frame.camera
    return {
        "index": frame.index, "split": frame.split, "scene_id": frame.scene_id, "frame_id": frame.frame_id,
        "scene_family": frame.scene_family, "camera": _arr(cam.world_from_cam),
        "znear": float(cam.znear), "zfar": float(cam.zfar), "ambient": float(frame.ambient),
        "lights": lights, "persons": persons, "objects": objects, "factors": frame.factors,
    }


def sample_records(behaviour: str = "v3") -> list[dict[str, Any]]:
    from dataclasses import replace

    from gfie.camera import Intrinsics
    from synthgaze.make.sampler import sample_frame
    from synthgaze.scenes.spec import load_scene_spec
    from synthgaze.seeding import Slot

    out = []
    for family, index, split, scene_id, frame_id, attempt, persons, w, h in CASES:
        slot = Slot(index, split, index, scene_id // 3, scene_id, frame_id)
        spec = load_scene_spec(family)
        spec = replace(spec, persons=replace(spec.persons, behaviour=behaviour, bodies="capsule"))
        frame = sample_frame(spec, slot, SEED, attempt, persons, Intrinsics.kinect(w, h))
        out.append(frame_record(frame))
    return out


def sensor_record() -> dict[str, Any]:
    """The sensor models on a fixed scene: a slanted floor, a box in front, a dark patch, a hole."""
    from synthgaze.sensor.models import detect_keypoints, simulate_depth, simulate_rgb

    h, w = 90, 160
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    depth = 1.5 + 3.0 * v / h + 0.002 * u
    depth[30:60, 50:90] = 1.2
    depth[5:10, 140:150] = np.nan
    rgb = np.stack([(u * 1.5) % 256, (v * 2.8) % 256, np.full_like(u, 120.0)], axis=-1).astype(np.uint8)
    rgb[60:80, 10:40] = 6
    out: dict[str, Any] = {}
    for model in ("none", "kinect"):
        d = simulate_depth(depth, rgb, model, np.random.default_rng(3))
        out[f"depth_{model}"] = {"nan": int(np.isnan(d).sum()), "sum": float(np.nansum(d.astype(np.float64))),
                                 "sq_sum": float(np.nansum(d.astype(np.float64) ** 2))}
    noisy = simulate_rgb(rgb, np.random.default_rng(4))
    out["rgb"] = {"sum": noisy.astype(np.int64).sum(axis=(0, 1)).tolist(),
                  "sq_sum": int((noisy.astype(np.int64) ** 2).sum())}
    kp = np.stack([np.linspace(20, 140, 17), np.linspace(10, 80, 17)], axis=1)
    vis = np.array([2, 2, 1, 0, 2, 2, 2, 1, 1, 2, 2, 2, 0, 2, 1, 2, 2])
    det = detect_keypoints(kp, vis, 40.0, (w, h), np.random.default_rng(5))
    out["keypoints"] = np.nan_to_num(det, nan=-1.0).round(12).tolist()
    return out


def measured_record() -> list:
    """The measured key-point model on a fixed person (:mod:`synthgaze.sensor.keypoint_noise`)."""
    from synthgaze.sensor.keypoint_noise import measured_keypoints

    kp = np.stack([np.linspace(20, 140, 17), np.linspace(10, 80, 17)], axis=1)
    vis = np.array([2, 2, 1, 0, 2, 2, 2, 1, 1, 2, 2, 2, 0, 2, 1, 2, 2])
    out = [measured_keypoints(kp, vis, (160, 90), np.random.default_rng(s)) for s in range(6)]
    return np.nan_to_num(np.stack(out), nan=-1.0).round(12).tolist()


def record() -> dict[str, Any]:
    """What :data:`GOLDEN` holds (JSON-able)."""
    return json.loads(json.dumps({"frames": sample_records("v3"), "sensor": sensor_record(),
                                  "frames_balanced": sample_records("balanced"),
                                  "keypoints_measured": measured_record()}))


def _compare(got: Any, want: Any, where: str, problems: list[str], rounded: bool = False) -> None:
    """Append to ``problems`` every difference between ``got`` and ``want`` (JSON values)."""
    if len(problems) > 20:
        return
    if isinstance(want, dict):
        if not isinstance(got, dict) or list(got) != list(want):
            problems.append(f"{where}: keys {list(got) if isinstance(got, dict) else got!r} != {list(want)}")
            return
        for k in want:
            _compare(got[k], want[k], f"{where}.{k}", problems, rounded or k == "factors")
    elif isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            problems.append(f"{where}: {got!r} != {want!r}")
            return
        for i, (g, w) in enumerate(zip(got, want)):
            _compare(g, w, f"{where}[{i}]", problems, rounded)
    elif isinstance(want, float) and isinstance(got, (int, float)) and not isinstance(got, bool):
        if not math.isclose(got, want, rel_tol=1e-9, abs_tol=1.5e-4 if rounded else 1e-9):
            problems.append(f"{where}: {got!r} != {want!r}")
    elif got != want or type(got) is not type(want):
        problems.append(f"{where}: {got!r} != {want!r}")


def test_output_matches_the_recorded_values() -> None:
    want = json.loads(GOLDEN.read_text(encoding="utf-8"))
    problems: list[str] = []
    _compare(record(), want, "golden", problems)
    assert not problems, "output differs from tests/synthgaze/data/golden.json:\n" + "\n".join(problems[:20])


def test_the_comparison_catches_a_changed_draw() -> None:
    want = {"a": [1.0, 2.5, {"b": "x", "n": 3}], "f": 0.123456789, "factors": {"r": 0.1235}}
    changed = (("a", 1, 2.5001), ("factors", "r", 0.1238), ("b", None, "y"), ("n", None, 4))
    for key, sub, value in changed:
        got = json.loads(json.dumps(want))
        if key == "a":
            got["a"][sub] = value
        elif key == "factors":
            got["factors"][sub] = value
        else:
            got["a"][2][key] = value
        problems: list[str] = []
        _compare(got, want, "t", problems)
        assert problems, got
    for got in ({**want, "a": [1.0, 2.5]}, {**want, "a": [1.0, 2.5, {"n": 3, "b": "x"}]}, {**want, "f": 1}):
        problems = []
        _compare(got, want, "t", problems)
        assert problems, got
    problems = []
    _compare({"a": [1.0 + 1e-12, 2.5, {"b": "x", "n": 3}], "f": 0.123456789 * (1 + 1e-12),
              "factors": {"r": 0.1236}}, want, "t", problems)
    assert not problems


if __name__ == "__main__":
    GOLDEN.parent.mkdir(exist_ok=True)
    rec = record()
    frames = ",\n".join(json.dumps(f, separators=(",", ":")) for f in rec["frames"])
    sensor = json.dumps(rec["sensor"], separators=(",", ":"))
    balanced = ",\n".join(json.dumps(f, separators=(",", ":")) for f in rec["frames_balanced"])
    measured = json.dumps(rec["keypoints_measured"], separators=(",", ":"))
    GOLDEN.write_text(f'{{"frames": [\n{frames}\n],\n"sensor": {sensor},\n"frames_balanced": [\n{balanced}\n],\n'
                      f'"keypoints_measured": {measured}}}\n', encoding="utf-8")
    print(f"wrote {GOLDEN}")
