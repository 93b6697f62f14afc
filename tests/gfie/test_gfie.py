"""The format package (gfie): readers agree with the writer, atomic writes, clear errors."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from gfie import annotations as gfie_annotations
from gfie import atomic, camera, depth, errors, frame_files, integrity, layout, readers
from gfie import extras as gfie_extras


def test_reading_a_dataset_never_loads_the_renderer():
    code = ("import sys, gfie.checker, gfie.preview, gtd.data, gtd.metrics, gtd.retrieval, gtd.geometry; "
            "bad = [m for m in ('pyrender', 'OpenGL', 'synthgaze.render') if m in sys.modules]; "
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_png16_round_trip_and_invalid_values():
    d = np.array([[1.2344, np.nan, 0.0], [-1.0, 70.0, 0.0004]], dtype=np.float32)
    mm = depth.depth_to_png16(d)
    assert mm.dtype == np.uint16 and mm.tolist() == [[1234, 0, 0], [0, 0, 0]]
    back = depth.png16_to_depth(mm)
    assert back[0, 0] == np.float32(1.234) and np.isnan(back[0, 1:]).all() and np.isnan(back[1]).all()


def test_read_depth_marks_invalid_and_rejects_broken_files(tmp_path):
    p = tmp_path / "0000.npy"
    np.save(p, np.array([[0.0, 2.0], [np.inf, -3.0]]))
    d = depth.read_depth(p)
    assert d.dtype == np.float32 and d[0, 1] == 2.0 and np.isnan(d[[0, 1, 1], [0, 0, 1]]).all()
    empty = tmp_path / "empty.npy"
    empty.write_bytes(b"")
    with pytest.raises(errors.DatasetError, match="empty"):
        depth.read_depth(empty)
    trunc = tmp_path / "trunc.npy"
    trunc.write_bytes(p.read_bytes()[:-5])
    with pytest.raises(errors.DatasetError, match="cannot read depth"):
        depth.read_depth(trunc)
    with pytest.raises(errors.DatasetError, match="unknown depth file type"):
        depth.read_depth(tmp_path / "x.tiff")
    np.save(tmp_path / "cube.npy", np.zeros((2, 2, 2)))
    with pytest.raises(errors.DatasetError, match=r"\(H, W\)"):
        depth.read_depth(tmp_path / "cube.npy")


def test_annotations_by_name_with_bom_and_extra_columns(tmp_path):
    cols = ["extra", *layout.GFIE_COLUMNS[::-1]]
    vals = ["x", *[str(float(i)) for i in range(16)][::-1]]
    p = tmp_path / "test_annotation.txt"
    p.write_text(",".join(cols) + "\n" + ",".join(vals) + "\n", encoding="utf-8-sig")
    t = gfie_annotations.read_annotations(p)
    assert t["scene_id"].dtype == np.int64 and t["scene_id"][0] == 0 and t["gaze_Z"][0] == 15.0
    assert t["extra"][0] == "x"
    assert gfie_annotations.annotation_rows(t)[0]["eye_u"] == 6.0
    p.write_text("scene_id,frame_id\n1,2\n")
    with pytest.raises(errors.DatasetError, match="lacks the GFIE column"):
        gfie_annotations.read_annotations(p)


def test_atomic_open_leaves_the_old_file_on_failure(tmp_path):
    target = tmp_path / "sub" / "f.bin"
    atomic.atomic_write(target, b"old", durable=True)
    with pytest.raises(RuntimeError), atomic.atomic_open(target) as f:
        f.write(b"partial")
        raise RuntimeError("killed")
    assert target.read_bytes() == b"old"
    assert sorted(os.listdir(target.parent)) == ["f.bin"]
    atomic.write_csv(target.with_suffix(".csv"), [{"a": 1}, {"a": 2, "b": 3}])
    assert target.with_suffix(".csv").read_text() == "a,b\n1,\n2,3\n"


def test_person_keypoints_schema():
    ex = {"persons": [{"keypoints_2d_detected": [[1.0, 2.0, 0.5]] * 16 + [[None, None, 0.0]]}]}
    kp = gfie_extras.person_keypoints(ex, 0, "keypoints_2d_detected")
    assert kp.shape == (17, 3) and np.isnan(kp[16, :2]).all() and kp[0].tolist() == [1.0, 2.0, 0.5]
    with pytest.raises(errors.DatasetError, match="no persons\\[1\\]"):
        gfie_extras.person_keypoints(ex, 1, "keypoints_2d_detected")
    with pytest.raises(errors.DatasetError, match="must be 17"):
        gfie_extras.person_keypoints({"persons": [{"k": [[1, 2, 3]]}]}, 0, "k")


# --------------------------------------------------------------------------- integrity


def test_seal_known_answer_and_every_damage_is_found():
    import hashlib
    import json

    sealed = integrity.seal_json(b'{"a":1,"b":[2.5,null]}\n')
    h = hashlib.sha256(b'{"a":1,"b":[2.5,null]').hexdigest()
    assert sealed == b'{"a":1,"b":[2.5,null],"extras_sha256":"' + h.encode() + b'"}\n'
    assert json.loads(sealed) == {"a": 1, "b": [2.5, None], integrity.SEAL_KEY: h}
    assert integrity.seal_problem(sealed) is None
    assert "empty" in integrity.seal_problem(b"")
    assert "no extras_sha256 seal" in integrity.seal_problem(sealed[:10])
    assert "cut short" in integrity.seal_problem(sealed[:-5])
    for i in range(len(sealed)):  # one flipped bit anywhere, the seal itself included
        b = bytearray(sealed)
        b[i] ^= 0x01
        assert integrity.seal_problem(bytes(b)) is not None, i
    with pytest.raises(ValueError):
        integrity.seal_json(b"{}")


def test_record_problem_compares_size_then_sha256(tmp_path):
    p = tmp_path / "f.bin"
    p.write_bytes(b"hello world")
    rec = integrity.digest(b"hello world")
    assert rec == {"bytes": 11, "sha256": "b94d27b9934d3e08a52e52d7da7dabfac484efe37a5380ee9088f7ace2efcde9"}
    assert integrity.file_digest(p) == rec and integrity.record_problem(p, rec) is None
    p.write_bytes(b"hello")
    assert "5 bytes, the extras record says 11 bytes" in integrity.record_problem(p, rec)
    p.write_bytes(b"")
    assert integrity.record_problem(p, rec).startswith("empty")
    p.write_bytes(b"hello World")
    assert "SHA-256 differs" in integrity.record_problem(p, rec)
    assert integrity.record_problem(tmp_path / "none", rec) == "missing"
    assert "malformed" in integrity.record_problem(p, {"bytes": "11"})


def test_whole_jpeg_and_png():
    import cv2

    img = np.random.default_rng(0).integers(0, 255, (24, 40, 3), dtype=np.uint8)
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    png = cv2.imencode(".png", img)[1].tobytes()
    assert integrity.jpeg_problem(jpg) is None and integrity.png_problem(png) is None
    assert integrity.jpeg_problem(jpg + b"\x00" * 7) is None  # zero padding after the end marker
    for cut in (2, len(jpg) // 2, len(jpg) - 1):
        assert "truncated JPEG" in integrity.jpeg_problem(jpg[:cut])
        assert "truncated JPEG" in integrity.jpeg_problem(jpg[:cut] + b"\x00" * 100)  # a crash's zero-filled tail
    for cut in (len(png) // 2, len(png) - 1):
        assert "truncated PNG" in integrity.png_problem(png[:cut])
    assert "not a JPEG" in integrity.jpeg_problem(png) and "not a PNG" in integrity.png_problem(jpg)
    assert integrity.jpeg_problem(b"") == integrity.png_problem(b"") == "the file is empty"


def test_write_extras_and_the_seal(tiny_dataset, tmp_path):
    import shutil

    from gfie import extras as gfie_extras
    from gfie import integrity, layout

    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset, out)
    rec = layout.scan_frames(out)[0]
    paths = layout.frame_paths(out, rec.split, rec.scene_id, rec.frame_id)
    original = rec.extras.read_bytes()
    extras = gfie_extras.read_extras(rec.extras)
    gfie_extras.write_extras(rec.extras, extras)
    assert rec.extras.read_bytes() == original  # read and written back unchanged: the same bytes
    extras["persons"][0]["pose_box"] = [1.0, 2.0, 3.0, 4.0]  # a change, as gtd pose makes
    gfie_extras.write_extras(rec.extras, extras)
    assert "does not match its extras_sha256" in integrity.seal_problem(rec.extras.read_bytes())
    gfie_extras.write_extras(rec.extras, extras, reseal=True)  # a deliberate one
    assert integrity.seal_problem(rec.extras.read_bytes()) is None and frame_files.verify_frame(paths) == []
    assert gfie_extras.read_extras(rec.extras)["persons"][0]["pose_box"] == [1.0, 2.0, 3.0, 4.0]


# --------------------------------------------------------------------------- bounded readers


def claim_size(data: bytes, width: int, height: int) -> bytes:
    """A JPEG or PNG whose header claims ``width x height`` pixels (a decompression bomb's header:
    the data stays small, a decoder would allocate for the claim)."""
    import struct
    import zlib

    if data.startswith(integrity.PNG_SIGNATURE):
        ihdr = b"IHDR" + struct.pack(">II", width, height) + data[24:29]
        return data[:12] + ihdr + struct.pack(">I", zlib.crc32(ihdr)) + data[33:]
    i = next(i for i in range(2, len(data) - 1) if data[i] == 0xFF and data[i + 1] in (0xC0, 0xC1, 0xC2))
    return data[:i + 5] + struct.pack(">HH", height, width) + data[i + 9:]


def test_images_over_the_pixel_limit_are_refused_before_decoding(tmp_path):
    import cv2

    img = np.zeros((8, 8, 3), np.uint8)
    for ext in (".jpg", ".png"):
        p = tmp_path / f"small{ext}"
        cv2.imwrite(str(p), img)
        assert readers.image_size(p) == (8, 8) and readers.image_problem(p) is None
        for w, h in ((9000, 9000), (20000, 20000)):  # above our limit; above Pillow's bomb error too
            p.write_bytes(claim_size(cv2.imencode(ext, img)[1].tobytes(), w, h))
            with pytest.raises(errors.DatasetError, match=r"more than 67108864 pixels"):
                readers.read_rgb(p)
            assert "more than" in readers.image_header_problem(p.read_bytes())


def test_json_is_read_within_size_and_depth_limits(tmp_path):
    p = tmp_path / "0000.json"
    p.write_text("[" * 100_000 + "]" * 100_000)  # json.load: RecursionError
    with pytest.raises(errors.DatasetError, match=r"0000.json: JSON nested more than 32 levels"):
        gfie_extras.read_extras(p)
    p.write_text('{"persons": ' + "[" * 40 + "]" * 40 + "}")  # parses, but deeper than the limit
    with pytest.raises(errors.DatasetError, match="nested more than 32"):
        gfie_extras.read_extras(p)
    p.write_bytes(b" " * (readers.MAX_JSON_BYTES + 1))
    with pytest.raises(errors.DatasetError, match="bytes, more than"):
        gfie_extras.read_extras(p)
    p.write_text('{"persons": [], "x": ')
    with pytest.raises(errors.DatasetError, match=r"0000.json: invalid JSON"):
        gfie_extras.read_extras(p)
    with pytest.raises(errors.DatasetError, match=r"intrinsics must be a list of 4 finite numbers"):
        gfie_extras.extras_numbers({"fx": 1}, 4, "x.json: intrinsics")
    assert gfie_extras.extras_numbers([1, 2], 2, "x", integer=True).tolist() == [1, 2]


def test_npy_header_is_checked_against_the_file_size(tmp_path):
    p = tmp_path / "0000.npy"
    np.save(p, np.ones((4, 5), np.float32))
    assert readers.npy_header(p)[:2] == ((4, 5), np.dtype(np.float32))
    header = np.lib.format.header_data_from_array_1_0(np.ones((4, 5), np.float32))
    header["shape"] = (200_000, 200_000)  # 149 GiB of float32 claimed by a 200-byte file
    with open(p, "wb") as f:
        np.lib.format.write_array_header_1_0(f, header)
        f.write(b"\0" * 80)
    with pytest.raises(errors.DatasetError, match=r"cannot read depth .*0000.npy: .*200000x200000 float32"):
        depth.read_depth(p)
    with pytest.raises(errors.DatasetError, match="truncated"):
        camera.read_intrinsics(p)
    np.save(p, np.array(["a", "b"]))
    with pytest.raises(errors.DatasetError, match="numeric array"):
        readers.read_npy(p)
