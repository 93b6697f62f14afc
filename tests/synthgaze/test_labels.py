"""Labels of hand-built frames with known answers, and the consistency checks catching
deliberately wrong labels (on the exact render and on written rows)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import trimesh

from gfie import layout
from gfie import rows as gfie_rows
from gfie.camera import Intrinsics, camera_to_world, look_at, project
from gfie.layout import FORMAT_VERSION, GFIE_COLUMNS
from gfie.rows import check_row
from gfie.skeleton import COCO17
from synthgaze.make import labels as L
from synthgaze.make.labels import check_frame, make_labels
from synthgaze.render import Renderer
from synthgaze.scenes.frame import Camera, Frame, Person, SceneObject
from synthgaze.sensor.models import simulate_depth

W, H = 160, 120
K = Intrinsics(fx=120.0, fy=120.0, cx=79.6, cy=59.3, width=W, height=H)
HEAD_C = np.array([0.3, 0.0, 2.1])  # head centre, camera frame
HEAD_R = 0.1
EYE = HEAD_C - [0.0, 0.0, HEAD_R]  # on the face, towards the camera
TARGET = np.array([-0.5, 0.0, 1.5])  # on the front face of the box


def _colored(m: trimesh.Trimesh, rgb: tuple[int, int, int]) -> trimesh.Trimesh:
    m.visual.face_colors = np.array([*rgb, 255], dtype=np.uint8)
    return m


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float],
         rgb: tuple[int, int, int] = (150, 150, 150)) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return _colored(m, rgb)


def _joints() -> np.ndarray:
    """COCO-17 joints (camera frame) with known visibility: see EXPECTED_VIS."""
    def on_head(d):
        d = np.asarray(d, float)
        return HEAD_C + HEAD_R * d / np.linalg.norm(d)

    j = np.zeros((17, 3))
    # The person faces the camera, so their left (COCO "left_*") is on the image's right (+x).
    j[0] = on_head((0.0, 0.3, -1.0))  # nose, on the face
    j[1] = on_head((0.35, -0.1, -1.0))  # eyes
    j[2] = on_head((-0.35, -0.1, -1.0))
    j[3] = on_head((0.7, 0.0, -0.7))  # ears, forward of the head's silhouette
    j[4] = on_head((-0.7, 0.0, -0.7))
    j[5], j[6] = (0.45, 0.2, 2.15), (0.15, 0.2, 2.15)  # shoulders, 10 cm inside the torso box
    j[7] = (0.3, 0.4, 2.2)  # left elbow: 15 cm inside the torso (> 8 cm tolerance): occluded
    j[8] = (9.0, 0.3, 2.0)  # right elbow: far outside the image
    j[9] = (0.3, 0.5, 2.45)  # left wrist: behind the torso: occluded
    j[10] = (-0.35, 0.0, 1.6)  # right wrist: behind the box's front face (not this person): occluded
    j[11], j[12] = (0.4, 0.55, 2.15), (0.2, 0.55, 2.15)  # hips inside the torso box
    j[13], j[14] = (0.4, 1.3, 2.15), (0.2, 1.3, 2.15)  # knees, ankles: below the image
    j[15], j[16] = (0.4, 1.8, 2.15), (0.2, 1.8, 2.15)
    return j


EXPECTED_VIS = [2, 2, 2, 2, 2, 2, 2, 1, 0, 1, 1, 2, 2, 0, 0, 0, 0]


def _scene(pose: np.ndarray | None = None, eye=EYE, target=TARGET, extra: tuple[SceneObject, ...] = (),
           head_center=HEAD_C) -> Frame:
    """Camera-frame geometry placed in the world by ``pose`` (identity: world = camera frame)."""
    pose = np.eye(4) if pose is None else pose

    def world(m: trimesh.Trimesh) -> trimesh.Trimesh:
        m = m.copy()
        m.vertices = camera_to_world(np.asarray(m.vertices), pose)
        return m

    head = _colored(trimesh.creation.icosphere(subdivisions=3, radius=HEAD_R), (220, 180, 150))
    head.apply_translation(head_center)
    torso = _box((0.1, 0.12, 2.05), (0.5, 0.75, 2.3), (40, 80, 160))
    wall = trimesh.Trimesh([[-50, -50, 4], [-50, 50, 4], [50, 50, 4], [50, -50, 4]], [[0, 1, 2], [0, 2, 3]],
                           process=False)
    _colored(wall, (200, 200, 190))
    box = _box((-0.8, -0.3, 1.5), (-0.3, 0.3, 1.9), (180, 60, 60))
    objects = (
        SceneObject("wall", 1, "structure", world(wall), target_candidate=True),
        SceneObject("box_0", 2, "object", world(box), target_candidate=True),
        SceneObject("person0/head", 3, "person", world(head), person_index=0, part="head"),
        SceneObject("person0/torso", 4, "person", world(torso), person_index=0, part="torso"),
    ) + tuple(dataclasses.replace(o, mesh=world(o.mesh)) for o in extra)
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    head_points = head_center + HEAD_R * axes
    face_points = EYE + np.array([[-0.04, -0.02, 0.0], [0.04, -0.02, 0.0], [0.0, 0.06, 0.0]])
    g = np.asarray(target, float) - np.asarray(eye, float)
    person = Person(
        person_id=7, joints=camera_to_world(_joints(), pose),
        eye=camera_to_world(np.asarray(eye, float), pose),
        gaze=pose[:3, :3] @ (g / np.linalg.norm(g)), target=camera_to_world(np.asarray(target, float), pose),
        target_object="box_0", head_points=camera_to_world(head_points, pose),
        face_points=camera_to_world(face_points, pose), activity="pointing",
        factors={"height": np.float64(1.7)})
    return Frame(index=12, seed=3, split="valid", scene_id=4, frame_id=2, scene_family="test",
                 camera=Camera(K, pose), objects=objects, lights=(), persons=(person,), ambient=0.8,
                 factors={"attempt": 1, "light_level": np.float32(0.5), "camera_height": 1.5})


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    with Renderer(W, H) as r:
        yield r


@pytest.fixture(scope="module")
def made(renderer: Renderer):
    frame = _scene()
    result = renderer.render(frame)
    labels = make_labels(frame, result, result.depth, np.random.default_rng(0))
    return frame, result, labels


def test_gfie_columns_have_the_known_values(made) -> None:
    _frame, _result, labels = made
    assert len(labels.rows) == 1
    row = labels.rows[0]
    assert tuple(row)[:16] == GFIE_COLUMNS and tuple(row)[16:] == layout.EXTRA_COLUMNS
    fx, fy, cx, cy = K.fx, K.fy, K.cx, K.cy
    assert row["scene_id"] == 4 and row["frame_id"] == 2
    assert row["person_index"] == 0 and row["person_id"] == 7 and row["frame_index"] == 12
    assert (row["eye_X"], row["eye_Y"], row["eye_Z"]) == pytest.approx((0.3, 0.0, 2.0), abs=1e-12)
    assert (row["eye_u"], row["eye_v"]) == pytest.approx((fx * 0.3 / 2.0 + cx, cy), abs=1e-9)
    assert (row["gaze_X"], row["gaze_Y"], row["gaze_Z"]) == pytest.approx((-0.5, 0.0, 1.5), abs=1e-12)
    assert (row["gaze_u"], row["gaze_v"]) == pytest.approx((fx * -0.5 / 1.5 + cx, cy), abs=1e-9)
    # Head box: bounds of the six axis points of the head sphere (x and y extremes at z = 2.1).
    expected = (fx * 0.2 / 2.1 + cx, cy - fy * 0.1 / 2.1, fx * 0.4 / 2.1 + cx, cy + fy * 0.1 / 2.1)
    box = (row["h_x_min"], row["h_y_min"], row["h_x_max"], row["h_y_max"])
    assert box == pytest.approx(expected, abs=1e-9)
    for k, v in row.items():
        assert type(v) is (int if k in ("scene_id", "frame_id") + layout.EXTRA_COLUMNS else float), k


def test_extras_match_the_format(made) -> None:
    _frame, _result, labels = made
    ex = labels.extras
    json.dumps(ex, allow_nan=False)  # plain JSON, no NaN
    assert ex["format_version"] == FORMAT_VERSION and ex["frame_index"] == 12
    assert ex["seed"] == 3 and ex["attempt"] == 1
    assert (ex["split"], ex["scene_id"], ex["frame_id"], ex["scene_family"]) == ("valid", 4, 2, "test")
    assert ex["image_size"] == [W, H] and ex["intrinsics"] == [K.fx, K.fy, K.cx, K.cy]
    assert ex["factors"] == {"attempt": 1, "light_level": 0.5, "camera_height": 1.5}
    p = ex["persons"][0]
    row = labels.rows[0]
    assert p["eye_uv"] == [row["eye_u"], row["eye_v"]]
    assert p["eye_xyz"] == [row["eye_X"], row["eye_Y"], row["eye_Z"]]
    assert p["target_uv"] == [row["gaze_u"], row["gaze_v"]]
    assert p["head_box"] == [row["h_x_min"], row["h_y_min"], row["h_x_max"], row["h_y_max"]]
    g = np.array([-0.8, 0.0, -0.5])
    assert p["gaze"] == pytest.approx((g / np.linalg.norm(g)).tolist(), abs=1e-12)
    assert p["face_box"] == pytest.approx([K.fx * 0.26 / 2.0 + K.cx, K.cy - K.fy * 0.02 / 2.0,
                                           K.fx * 0.34 / 2.0 + K.cx, K.cy + K.fy * 0.06 / 2.0], abs=1e-9)
    assert p["activity"] == "pointing" and p["target_object"] == "box_0" and p["factors"] == {"height": 1.7}
    np.testing.assert_allclose(p["keypoints_3d"], _joints(), atol=1e-12)
    kp2d = np.array(p["keypoints_2d"], dtype=float)
    np.testing.assert_allclose(kp2d[:, :2], project(_joints(), K), atol=1e-9)
    assert kp2d[:, 2].astype(int).tolist() == EXPECTED_VIS
    det = p["keypoints_2d_detected"]
    assert len(det) == 17 and all(len(d) == 3 for d in det)
    assert all(d[0] is None and d[1] is None and d[2] == 0.0 for d in det if d[0] is None)
    assert p["target_depth_sensed"] == pytest.approx(1.5, abs=1e-4)
    assert ex["depth_valid_fraction"] == 1.0


def test_visibility_known_answers(made) -> None:
    _, _, labels = made
    vis = [int(k[2]) for k in labels.extras["persons"][0]["keypoints_2d"]]
    for name, got, want in zip(COCO17, vis, EXPECTED_VIS):
        assert got == want, f"{name}: visibility {got}, expected {want}"


def test_mask_marks_the_person(made) -> None:
    _frame, result, labels = made
    assert labels.mask.dtype == np.uint8 and labels.mask.shape == (H, W)
    np.testing.assert_array_equal(labels.mask == 1, np.isin(result.instance, [3, 4]))
    assert set(np.unique(labels.mask).tolist()) == {0, 1}


def test_labels_do_not_depend_on_the_world_pose(renderer: Renderer, made) -> None:
    # The same scene seen from a camera placed anywhere in a z-up world gives the same labels.
    _, _, ref = made
    pose = look_at(np.array([1.0, -3.0, 1.6]), np.array([2.0, 1.0, 1.0]))
    frame = _scene(pose)
    result = renderer.render(frame)
    labels = make_labels(frame, result, result.depth, np.random.default_rng(0))
    for k in GFIE_COLUMNS:
        assert labels.rows[0][k] == pytest.approx(ref.rows[0][k], abs=1e-6), k
    assert [k[2] for k in labels.extras["persons"][0]["keypoints_2d"]] == EXPECTED_VIS
    assert check_frame(frame, result, labels) == []


def test_check_frame_passes_a_correct_frame(made) -> None:
    frame, result, labels = made
    assert check_frame(frame, result, labels) == []


def _relabel(renderer: Renderer, frame: Frame) -> tuple[Frame, list[str]]:
    result = renderer.render(frame)
    labels = make_labels(frame, result, result.depth, np.random.default_rng(0))
    return frame, check_frame(frame, result, labels)


def test_check_frame_catches_wrong_labels(made) -> None:
    frame, result, labels = made

    def edited(**changes) -> L.FrameLabels:
        rows = [dict(labels.rows[0], **changes)]
        return dataclasses.replace(labels, rows=rows)

    probs = check_frame(frame, result, edited(eye_u=labels.rows[0]["eye_u"] + 3.0))
    assert any("eye" in p and "projects" in p for p in probs)
    probs = check_frame(frame, result, edited(gaze_v=labels.rows[0]["gaze_v"] + 0.5))
    assert any("target" in p and "projects" in p for p in probs)
    probs = check_frame(frame, result, edited(h_x_max=labels.rows[0]["eye_u"] - 2.0))
    assert any("does not contain the eye" in p for p in probs)
    probs = check_frame(frame, result, edited(gaze_Z=math.nan))
    assert any("non-finite" in p and "gaze_Z" in p for p in probs)
    assert all(not gfie_rows.is_warning(p) for p in probs)


def test_check_frame_catches_a_target_off_the_surface(renderer: Renderer) -> None:
    # Target 30 cm behind the box's face along the same ray: projects right, depth is wrong.
    far = TARGET * (1.8 / 1.5)
    _, probs = _relabel(renderer, _scene(target=far))
    assert any("rendered depth at the target" in p for p in probs), probs


def test_check_frame_catches_an_occluded_target(renderer: Renderer) -> None:
    blocker = SceneObject("blocker", 9, "object",
                          _box((-0.5, -0.1, 1.0), (-0.25, 0.1, 1.05)))
    _, probs = _relabel(renderer, _scene(extra=(blocker,)))
    assert any("shows 'blocker'" in p for p in probs), probs


def test_check_frame_catches_an_eye_off_the_head(renderer: Renderer) -> None:
    # The head mesh moved 40 cm to the side: the eye label floats in the air.
    _, probs = _relabel(renderer, _scene(head_center=HEAD_C + [0.4, 0.0, 0.0]))
    assert any("does not show the person's head" in p for p in probs), probs
    # The eye 5 cm in front of the face while the person faces the camera: off the surface.
    _, probs = _relabel(renderer, _scene(eye=EYE - [0.0, 0.0, 0.05]))
    assert any("head surface at the eye pixel" in p for p in probs), probs


def test_check_frame_accepts_the_back_of_the_head() -> None:
    # Looking away from the camera (at the wall), the eye pixel shows the back of the head,
    # up to a head's depth in front of the eye: accepted.
    with Renderer(W, H) as r:
        frame = _scene(eye=HEAD_C + [0.0, 0.0, HEAD_R], target=np.array([0.3, 0.0, 4.0]))
        person = dataclasses.replace(frame.persons[0], target_object="wall")
        frame = dataclasses.replace(frame, persons=(person,))
        result = r.render(frame)
        labels = make_labels(frame, result, result.depth, np.random.default_rng(0))
        assert check_frame(frame, result, labels) == []


def test_sensed_depth_holes_are_recorded(made) -> None:
    frame, result, _ = made
    holes = result.depth.copy()
    holes[:, :45] = np.nan
    labels = make_labels(frame, result, holes, np.random.default_rng(0))
    p = labels.extras["persons"][0]
    c = int(np.floor(labels.rows[0]["gaze_u"] + 0.5))
    assert c < 45 and p["target_depth_sensed"] is None
    assert labels.extras["depth_valid_fraction"] == pytest.approx(1 - 45 / W)


def test_make_labels_shape_errors(made) -> None:
    frame, result, _ = made
    with pytest.raises(ValueError, match="sensed depth"):
        make_labels(frame, result, result.depth[:10], np.random.default_rng(0))
    bad = dataclasses.replace(result, instance=result.instance[:, :10])
    with pytest.raises(ValueError, match="instance"):
        make_labels(frame, bad, result.depth, np.random.default_rng(0))


# ------------------------------------------------------------------------------ check_row
def test_check_row_on_written_data(made) -> None:
    _frame, result, labels = made
    row = {k: labels.rows[0][k] for k in GFIE_COLUMNS}
    assert check_row(row, result.depth, K) == []
    noisy = simulate_depth(result.depth, result.rgb, "kinect", np.random.default_rng(1))
    assert all(gfie_rows.is_warning(p) for p in check_row(row, noisy, K))
    # A hole at the target is a warning, not a failure.
    holed = result.depth.copy()
    c, r = int(np.floor(row["gaze_u"] + 0.5)), int(np.floor(row["gaze_v"] + 0.5))
    holed[r - 3:r + 4, c - 3:c + 4] = np.nan
    probs = check_row(row, holed, K)
    assert len(probs) == 1 and gfie_rows.is_warning(probs[0]) and "target" in probs[0]
    # Zero depth (the baseline's NaN replacement) counts as invalid too.
    assert check_row(row, np.nan_to_num(holed), K) == probs


def test_check_row_catches_wrong_rows(made) -> None:
    _frame, result, labels = made
    row = {k: labels.rows[0][k] for k in GFIE_COLUMNS}

    def fails(**changes) -> list[str]:
        probs = check_row(dict(row, **changes), result.depth, K)
        assert probs and not all(gfie_rows.is_warning(p) for p in probs), changes
        return probs

    assert any("projects" in p for p in fails(eye_u=row["eye_u"] + 10.0))
    assert any("target" in p and "depth" in p for p in fails(gaze_X=row["gaze_X"] * 1.5, gaze_Y=0.0,
                                                            gaze_Z=row["gaze_Z"] * 1.5))
    assert any("leaves the" in p for p in fails(h_x_max=W + 20.0))
    assert any("min > max" in p for p in fails(h_x_min=row["h_x_max"] + 1.0))
    assert any("behind the camera" in p for p in fails(eye_Z=-1.0))
    assert any("outside" in p for p in fails(gaze_u=-40.0, gaze_X=(-40.0 - K.cx) / K.fx * row["gaze_Z"]))
    assert any("missing column" in p for p in check_row({k: v for k, v in row.items() if k != "eye_v"},
                                                         result.depth, K))
    assert any("non-finite" in p for p in fails(eye_X=float("nan")))
    # The eye far behind the rendered surface (more than a head's depth): not on a head.
    z = row["eye_Z"] + 0.6
    assert any("eye" in p and "depth" in p for p in fails(eye_X=row["eye_X"] * z / row["eye_Z"], eye_Z=z,
                                                         eye_Y=0.0))
    with pytest.raises(ValueError, match="intrinsics"):
        check_row(row, result.depth[:, :100], K)


def test_check_row_tolerates_gfie_like_annotation_noise() -> None:
    # A 1920x1080 Kinect frame: a wall at 3 m, a head at 2 m; eye/target clicked 2 px off their
    # exact projections (annotation noise) and the depth noisy: still accepted.
    k = Intrinsics.kinect(1920, 1080)
    depth = np.full((1080, 1920), 3.0, dtype=np.float32)
    depth[400:600, 800:1000] = 2.0
    eye = np.array([(900 - k.cx) / k.fx * 2.0, (500 - k.cy) / k.fy * 2.0, 2.0])
    target = np.array([(300 - k.cx) / k.fx * 3.0, (700 - k.cy) / k.fy * 3.0, 3.0])
    values = [1, 5, 850.0, 420.0, 950.0, 560.0, 902.0, 498.5, *eye, 298.0, 701.5, *target]
    row = dict(zip(GFIE_COLUMNS, values, strict=True))
    noisy = simulate_depth(depth, np.full((1080, 1920, 3), 128, np.uint8), "kinect", np.random.default_rng(0))
    assert [p for p in check_row(row, noisy, k) if not gfie_rows.is_warning(p)] == []


def test_generated_target_rule_on_a_depth_edge() -> None:
    """The issue's case: a target at Z 3.09 m on an object's rim, where the sensed 3x3 around its
    pixel holds the background (4.55 m) and holes; only a pixel two away sees the object. GFIE's
    loose 5x5 rule accepts it; the generator's 3x3 rule (GENERATED_TARGET_WINDOW) rejects it; a
    3x3 that is all hole is a warning under both."""
    k = Intrinsics.kinect(640, 360)
    depth = np.full((360, 640), 4.55, dtype=np.float32)
    depth[150:171, 100:121] = 2.0  # the head, eye pixel (110, 160)
    eye = np.array([(110 - k.cx) / k.fx * 2.0, (160 - k.cy) / k.fy * 2.0, 2.0])
    c, r = 400, 200
    target = np.array([(c - k.cx) / k.fx * 3.09, (r - k.cy) / k.fy * 3.09, 3.09])
    values = [0, 0, 100.0, 150.0, 120.0, 170.0, 110.0, 160.0, *eye, float(c), float(r), *target]
    row = dict(zip(GFIE_COLUMNS, values, strict=True))
    depth[r - 1:r + 2, c - 1:c + 2] = [[np.nan, 4.55, np.nan], [4.55, np.nan, 4.55], [np.nan, np.nan, 4.56]]
    depth[r, c + 2] = 3.10  # the object, two pixels right of the target
    assert check_row(row, depth, k) == []
    probs = check_row(row, depth, k, target_window=gfie_rows.GENERATED_TARGET_WINDOW)
    assert len(probs) == 1 and not gfie_rows.is_warning(probs[0])
    assert "target pixel (400, 200) is 4.550 m" in probs[0] and "3.090 m" in probs[0]
    depth[r, c - 1] = 3.2  # within 0.15 m of the target: the sensor sees the object there
    assert check_row(row, depth, k, target_window=gfie_rows.GENERATED_TARGET_WINDOW) == []
    depth[r - 1:r + 2, c - 1:c + 2] = np.nan  # a hole: kept, with a warning
    probs = check_row(row, depth, k, target_window=gfie_rows.GENERATED_TARGET_WINDOW)
    assert len(probs) == 1 and gfie_rows.is_warning(probs[0]) and "target pixel" in probs[0]


# --------------------------------------------------------------------------- integration
def test_sampled_frames_pass_their_checks(renderer: Renderer) -> None:
    """End to end with the real sampler (when it exists): a few sampled frames, rendered and
    labelled, pass check_frame, or are rejected with readable reasons."""
    sampler = pytest.importorskip("synthgaze.make.sampler", reason="synthgaze.make.sampler is not written yet")
    config = pytest.importorskip("synthgaze.scenes.spec")
    from synthgaze.seeding import sensor_rng, split_schedule

    names = config.scene_names()
    if not names:
        pytest.skip("no scene specs in synthgaze/scenes/ yet")
    spec = config.load_scene_spec(names[0])
    intr = Intrinsics.kinect(W, H)
    passed = 0
    with Renderer(W, H) as r:
        for slot in split_schedule(3):
            for attempt in range(5):
                frame = sampler.sample_frame(spec, slot, 0, attempt, (1, 2), intr)
                result = r.render(frame)
                labels = make_labels(frame, result, result.depth, sensor_rng(0, slot.index, attempt))
                probs = [p for p in check_frame(frame, result, labels) if not gfie_rows.is_warning(p)]
                assert all(isinstance(p, str) and p for p in probs)
                if not probs:
                    passed += 1
                    json.dumps(labels.extras, allow_nan=False)
                    break
    assert passed >= 2


def test_person_mask_maps_ids_to_persons() -> None:
    instance = np.array([[0, 1, 2], [3, 2, 0]], dtype=np.int32)
    person_of = np.array([-1, -1, 0, 1])  # ids 2 and 3 are persons 0 and 1
    np.testing.assert_array_equal(L.person_mask(person_of, instance), [[0, 0, 1], [2, 1, 0]])
    # more than 256 ids: the same answer without the 8-bit table
    big = np.full(300, -1)
    big[299], big[2] = 4, 0
    mask = L.person_mask(big, np.array([[299, 2, 0]], dtype=np.int32))
    assert mask.dtype == np.uint8 and mask.tolist() == [[5, 1, 0]]
