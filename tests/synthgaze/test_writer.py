"""Writer: encodings, atomic writes, annotation text, aggregates, the output plan, and the
round trip of a generated dataset."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from gfie import annotations as gfie_annotations
from gfie import atomic, errors, frame_files, layout, manifest, readers
from gfie import depth as gfie_depth
from gfie import extras as gfie_extras
from gfie.layout import FORMAT_VERSION
from synthgaze.run import output
from synthgaze.run.settings import GeneratorConfig
from synthgaze.seeding import SPLITS


def _extras(split: str, scene_id: int, frame_id: int, index: int, n_persons: int = 1) -> dict:
    persons = []
    for p in range(n_persons):
        persons.append({
            "person_index": p, "person_id": 3 * (p + 1) + SPLITS.index(split),
            "eye_uv": [10.25 + p, 20.5], "eye_xyz": [np.float64(0.1) * (p + 1), -0.2, 2.0],
            "target_uv": [30.0, 40.125], "target_xyz": [0.3, 0.4, np.float32(1.5)],
            "gaze": [0.0, 0.0, 1.0], "head_box": [5, 6, 15 + p, 16],
        })
    return {"format_version": 1, "frame_index": index, "seed": 0, "attempt": 0, "split": split,
            "scene_id": scene_id, "frame_id": frame_id, "persons": persons}


def test_frame_paths_follow_gfie_naming(tmp_path):
    p = layout.frame_paths(tmp_path, "valid", 7, 3, "npy")
    assert p.rgb == tmp_path / "rgb" / "valid" / "scene7" / "0003.jpg"
    assert p.depth == tmp_path / "depth" / "valid" / "scene7" / "0003.npy"
    assert p.mask == tmp_path / "mask" / "valid" / "scene7" / "0003.png"
    assert p.extras == tmp_path / "extras" / "valid" / "scene7" / "0003.json"
    assert layout.frame_paths(tmp_path, "test", 12, 25, "png16").depth.name == "0025.png"
    with pytest.raises(ValueError, match="split"):
        layout.frame_paths(tmp_path, "training", 0, 0)


def test_png16_known_values():
    depth = np.array([[1.2346, np.nan, 0.0], [65.535, 65.6, -1.0]], dtype=np.float32)
    mm = gfie_depth.depth_to_png16(depth)
    assert mm.dtype == np.uint16
    assert mm.tolist() == [[1235, 0, 0], [65535, 0, 0]]
    back = gfie_depth.png16_to_depth(mm)
    assert back[0, 0] == pytest.approx(1.235)
    assert np.isnan(back[0, 1]) and np.isnan(back[1, 1]) and back[1, 0] == pytest.approx(65.535)


def test_frame_round_trip_npy_and_png16(tmp_path):
    rng = np.random.default_rng(0)
    h, w = 18, 32
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:, :16] = (200, 30, 60)  # two flat halves: JPEG keeps them within a few levels
    rgb[:, 16:] = (20, 180, 90)
    depth = rng.uniform(0.5, 6.0, (h, w)).astype(np.float32)
    depth[0, :5] = np.nan
    mask = np.zeros((h, w), np.uint8)
    mask[3:9, 4:10] = 1
    mask[10:, 20:] = 2
    extras = _extras("train", 3, 11, 42, n_persons=2)
    extras["factors"] = {"nan_factor": float("nan"), "array": np.arange(3), "flag": np.bool_(True)}
    for fmt in ("npy", "png16"):
        out = tmp_path / fmt
        paths = frame_files.write_frame(out, frame_files.encode_frame(rgb, depth, mask, extras, fmt))
        assert frame_files.frame_complete(paths)
        rgb_back = readers.read_rgb(paths.rgb)
        assert rgb_back.shape == (h, w, 3)
        assert np.abs(rgb_back.astype(int) - rgb.astype(int))[:, 2:14].max() <= 3  # and RGB, not BGR
        d = gfie_depth.read_depth(paths.depth)
        assert d.dtype == np.float32 and d.shape == (h, w)
        assert np.array_equal(np.isnan(d), np.isnan(depth))
        if fmt == "npy":
            assert np.array_equal(d[~np.isnan(d)], depth[~np.isnan(depth)])
        else:
            assert np.nanmax(np.abs(d - depth)) <= 0.0005 + 1e-6
        assert np.array_equal(readers.read_mask(paths.mask), mask)
        back = gfie_extras.read_extras(paths.extras)
        assert back["persons"][1]["eye_xyz"] == [0.2, -0.2, 2.0]
        assert back["persons"][0]["target_xyz"][2] == 1.5
        assert back["factors"] == {"nan_factor": None, "array": [0, 1, 2], "flag": True}
        assert gfie_annotations.rows_from_extras(back)[1]["h_x_max"] == 16
        assert sorted(p.name for p in paths.extras.parent.iterdir()) == ["0011.json"]  # no temporaries


def test_encode_frame_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="same height and width"):
        frame_files.encode_frame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5), np.float32),
                            np.zeros((4, 4), np.uint8), _extras("train", 0, 0, 0), "npy")
    with pytest.raises(ValueError, match="uint8"):
        frame_files.encode_mask(np.zeros((4, 4), np.int32))


def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch):
    target = tmp_path / "a" / "f.bin"
    atomic.atomic_write(target, b"old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(output.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic.atomic_write(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in target.parent.iterdir()] == ["f.bin"]


def test_atomic_write_never_follows_a_planted_link(tmp_path):
    """In a folder others can write to, a link planted at the temporary's name (the pid is
    easy to guess) must not make the write land in the link's target."""
    shared = tmp_path / "shared"
    shared.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    target = shared / "out.bin"
    tmp = atomic.temporary_path(target)
    tmp.symlink_to(victim)
    atomic.atomic_write(target, b"new")
    assert victim.read_text() == "precious" and target.read_bytes() == b"new" and not target.is_symlink()
    assert not tmp.exists() and not tmp.is_symlink()
    tmp.symlink_to(tmp_path / "dangling")  # a link to a file that does not exist yet is not created
    atomic.atomic_write(target, b"newer")
    assert not (tmp_path / "dangling").exists() and target.read_bytes() == b"newer"


def test_remove_stale_temporaries(tmp_path):
    d = tmp_path / "rgb" / "train" / "scene0"
    d.mkdir(parents=True)
    (d / ".0003.jpg.1234.tmp").write_bytes(b"x")
    (d / "0003.jpg").write_bytes(b"y")
    (tmp_path / ".manifest.json.99.tmp").write_bytes(b"z")
    (tmp_path / "notes.tmp").write_bytes(b"user file")
    assert frame_files.remove_stale_temporaries(tmp_path) == 2
    assert (d / "0003.jpg").exists() and (tmp_path / "notes.tmp").exists()
    assert not (d / ".0003.jpg.1234.tmp").exists()


def test_format_value_is_round_trip_exact():
    assert gfie_annotations.format_value(3) == "3"
    assert gfie_annotations.format_value(np.int64(-4)) == "-4"
    assert gfie_annotations.format_value(2.0) == "2"
    assert gfie_annotations.format_value(0.1) == "0.1"
    x = float(np.float32(0.1))
    assert float(gfie_annotations.format_value(np.float32(0.1))) == x
    assert float(gfie_annotations.format_value(1 / 3)) == 1 / 3
    with pytest.raises(TypeError):
        gfie_annotations.format_value("1")


def test_annotation_round_trip_by_column_name(tmp_path):
    rows = gfie_annotations.rows_from_extras(_extras("test", 5, 2, 9, n_persons=2))
    text = gfie_annotations.annotation_text(rows)
    assert text.splitlines()[0] == ",".join(layout.ANNOTATION_COLUMNS)
    path = tmp_path / "test_annotation.txt"
    path.write_text(text)
    cols, back = gfie_annotations.read_annotation(path)
    assert cols == list(layout.ANNOTATION_COLUMNS)
    assert [{k: r[k] for k in rows[0]} for r in back] == [{k: float(v) for k, v in r.items()} for r in rows]
    # A GFIE-style file: pandas index column, other column order, no extras.
    order = ["gaze_Z", *layout.GFIE_COLUMNS[:-1]]
    gfie = tmp_path / "gfie.txt"
    values = ",".join(gfie_annotations.format_value(rows[0][c]) for c in order)
    gfie.write_text("," + ",".join(order) + "\n0," + values + "\n")
    cols, back = gfie_annotations.read_annotation(gfie)
    assert "gaze_Z" in cols and back[0]["gaze_Z"] == 1.5 and back[0]["eye_u"] == 10.25
    bad = tmp_path / "bad.txt"
    bad.write_text("scene_id,frame_id\n1,2\n")
    with pytest.raises(ValueError, match="lacks the GFIE column"):
        gfie_annotations.read_annotation(bad)


def test_write_aggregates_orders_and_counts(tmp_path):
    # Written out of order: the aggregate is ordered by scene, then frame, then person.
    for split, scene, frame, index, n in [("train", 3, 1, 5, 2), ("train", 0, 1, 1, 1), ("train", 0, 0, 0, 2),
                                          ("valid", 1, 0, 2, 1)]:
        e = _extras(split, scene, frame, index, n)
        e["persons"] = e["persons"][::-1]  # person order inside the JSON does not matter
        atomic.atomic_write(layout.frame_paths(tmp_path, split, scene, frame).extras, gfie_extras.encode_json(e))
    k = np.array([100.0, 101.0, 80.0, 45.0])
    counts = manifest.write_aggregates(tmp_path, {"seed": 0}, k, {"numpy": np.__version__})
    assert counts == {"train": {"frames": 3, "rows": 5}, "valid": {"frames": 1, "rows": 1},
                      "test": {"frames": 0, "rows": 0}}
    _, rows = gfie_annotations.read_annotation(tmp_path / "train_annotation.txt")
    assert [(r["scene_id"], r["frame_id"], r["person_index"]) for r in rows] == [
        (0, 0, 0), (0, 0, 1), (0, 1, 0), (3, 1, 0), (3, 1, 1)]
    assert (tmp_path / "test_annotation.txt").read_text().strip() == ",".join(layout.ANNOTATION_COLUMNS)
    assert np.load(tmp_path / "CameraKinect.npy").tolist() == k.tolist()
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["format_version"] == FORMAT_VERSION == 5 and m["counts"] == counts and m["config"] == {"seed": 0}


def _identity(**kw) -> dict:
    return GeneratorConfig(n=10, **kw).identity({"office": object()})


def test_plan_output_modes_and_refusals(tmp_path):
    ident = _identity()
    assert output.plan_output(tmp_path / "new" / "sub", ident, False).mode == "new"
    assert output.plan_output(tmp_path, ident, False).mode == "new"  # empty folder
    manifest.write_manifest(tmp_path, ident, np.ones(4), {"numpy": "1"}, None)
    plan = output.plan_output(tmp_path, ident, False)
    assert plan.mode == "resume" and plan.stored_versions == {"numpy": "1"}
    other = _identity(seed=7, width=320, height=180)
    with pytest.raises(errors.OutputError) as e:
        output.plan_output(tmp_path, other, False)
    assert "seed 0 (this run: 7)" in str(e.value) and "resolution 640x360 (this run: 320x180)" in str(e.value)
    assert output.plan_output(tmp_path, other, True).mode == "overwrite"
    # n and workers are not part of the identity.
    small, big = GeneratorConfig(n=5, workers=1), GeneratorConfig(n=50, workers=2, gl="egl")
    assert small.identity({"a": 1}) == big.identity({"a": 1})

    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(errors.OutputError, match="is a file"):
        output.plan_output(f, ident, True)
    with pytest.raises(errors.OutputError, match="is a file"):
        output.plan_output(f / "sub", ident, False)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "rgb").mkdir()
    with pytest.raises(errors.OutputError, match="no synthgaze dataset"):
        output.plan_output(foreign, ident, True)  # never deleted, even with overwrite


def test_overwrite_replaces_a_dataset_whose_manifest_is_corrupt(tmp_path):
    """The error for an unreadable manifest.json advises --overwrite: that must then work, on a
    folder holding synthgaze's files only; a folder with anything else is never deleted."""
    ident = _identity()
    out = tmp_path / "data"
    manifest.write_manifest(out, ident, np.ones(4), {"numpy": "1"}, None)
    (out / "rgb" / "train").mkdir(parents=True)
    (out / "train_annotation.txt").write_text("x\n")
    (out / ".manifest.json.77.tmp").write_bytes(b"")
    (out / "manifest.json").write_bytes(b'{"generator": "synth')  # a truncated manifest
    with pytest.raises(errors.OutputError, match="not a readable synthgaze manifest .*pass --overwrite"):
        output.plan_output(out, ident, False)
    assert output.plan_output(out, ident, True).mode == "overwrite"
    (out / "thesis.tex").write_text("mine")
    for overwrite in (False, True):
        with pytest.raises(errors.OutputError, match="holds 'thesis.tex', which synthgaze does not write; "
                                                      "choose another --out") as e:
            output.plan_output(out, ident, overwrite)
        assert "--overwrite" not in str(e.value)


def test_lock_refuses_a_second_writer(tmp_path):
    with output.locked(tmp_path):
        assert (tmp_path / layout.LOCK_FILE).exists()
        if os.name == "posix":
            with pytest.raises(errors.OutputError, match="another synthgaze run"), output.locked(tmp_path):
                pass
    assert not (tmp_path / layout.LOCK_FILE).exists()


# ----------------------------------------------------------------- a generated dataset


def test_generated_dataset_round_trip(tiny_dataset):
    frames = layout.scan_frames(tiny_dataset)
    assert len(frames) == 40
    k = np.load(tiny_dataset / "CameraKinect.npy")
    assert k.dtype == np.float64 and k.shape == (4,)
    for split in SPLITS:
        cols, rows = gfie_annotations.read_annotation(tiny_dataset / layout.annotation_file(split))
        assert cols == list(layout.ANNOTATION_COLUMNS)
        assert rows, f"no rows in {split}"
        keys = [(r["scene_id"], r["frame_id"], r["person_index"]) for r in rows]
        assert keys == sorted(keys)
        for r in rows[:6]:
            paths = layout.frame_paths(tiny_dataset, split, int(r["scene_id"]), int(r["frame_id"]))
            extras = gfie_extras.read_extras(paths.extras)
            rebuilt = gfie_annotations.rows_from_extras(extras)[int(r["person_index"])]
            assert {c: float(v) for c, v in rebuilt.items()} == r  # annotation == extras, exactly
            depth = gfie_depth.read_depth(paths.depth)
            assert depth.shape == (90, 160) and depth.dtype == np.float32
            assert np.load(paths.depth).dtype == np.float32
            mask = readers.read_mask(paths.mask)
            assert mask.shape == (90, 160) and mask.max() <= len(extras["persons"])
            assert readers.read_rgb(paths.rgb).shape == (90, 160, 3)
            assert extras["split"] == split and extras["image_size"] == [160, 90]
    m = json.loads((tiny_dataset / "manifest.json").read_text())
    assert sum(c["frames"] for c in m["counts"].values()) == 40
    assert m["config"]["persons"] == [1, 2] and m["config"]["resolution"] == [160, 90]
    assert (tiny_dataset / "preview.png").stat().st_size > 0


def test_image_encodings_round_trip():
    import cv2

    g = np.random.default_rng(0)
    rgb = g.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    jpg = frame_files.encode_rgb(rgb)
    # the bytes of OpenCV's JPEG of the BGR image, decoded back to (nearly) the same RGB
    assert jpg == cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, frame_files.JPEG_QUALITY])[1].tobytes()
    mask = np.zeros((30, 40), dtype=np.uint8)
    mask[5:20, 10:30] = 1
    mask[12:25, 20:35] = 2
    back = cv2.imdecode(np.frombuffer(frame_files.encode_mask(mask), np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(back, mask)
