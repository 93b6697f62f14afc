"""Fault injection: files damaged as a crash, a full disk or an edit leaves them (cut short,
emptied, one bit flipped) for every file kind, and writes interrupted at deterministic points.
``synthgaze check`` names every damaged file, one per line, and rerunning the same command
gives a folder byte-identical to an uninterrupted run."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from gfie import atomic, frame_files, layout
from gfie import extras as gfie_extras
from gfie import manifest as gfie_manifest
from gfie.layout import FORMAT_VERSION
from synthgaze import cli
from tests.conftest import TINY_ARGS, hash_tree, make_tiny


def _truncate(data: bytes) -> bytes:
    return data[: len(data) // 2]


def _empty(data: bytes) -> bytes:
    return b""


def _bitflip(data: bytes) -> bytes:
    b = bytearray(data)
    b[len(b) // 2] ^= 0x01
    return bytes(b)


FAULTS = {"truncate": _truncate, "empty": _empty, "bitflip": _bitflip}
KINDS = ("rgb", "depth", "mask", "extras")


def _damage(root: Path, rec: layout.FrameRecord, kind: str, fault: str, depth_format: str = "npy") -> str:
    """Damage one file of frame ``rec``; returns its path relative to ``root``."""
    path = getattr(layout.frame_paths(root, rec.split, rec.scene_id, rec.frame_id, depth_format), kind)
    data = path.read_bytes()
    damaged = FAULTS[fault](data)
    assert damaged != data
    path.write_bytes(damaged)
    return path.relative_to(root).as_posix()


def _check(root: Path, capsys) -> tuple[int, list[str]]:
    """(exit status of ``synthgaze check``, the files it reports corrupt)."""
    code = cli.main(["check", str(root), "-q"], prog="synthgaze")
    lines = capsys.readouterr().out.splitlines()
    return code, [line.removeprefix("corrupt file: ").split(": ")[0] for line in lines
                  if line.startswith("corrupt file: ")]


def _generate(argv: list[str], capsys) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv], prog="generate.py", default_command="generate")
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_every_damaged_file_is_named_and_a_rerun_is_byte_identical(tmp_path, tiny_dataset, tiny_hashes,
                                                                    capsys):
    out = tmp_path / "damaged"
    shutil.copytree(tiny_dataset, out)
    frames = layout.scan_frames(out)
    cases = [(kind, fault) for kind in KINDS for fault in FAULTS]
    damaged = [_damage(out, rec, kind, fault) for rec, (kind, fault) in zip(frames[::3], cases, strict=False)]
    assert len(damaged) == 12

    code, corrupt = _check(out, capsys)
    assert code == 1
    assert sorted(corrupt) == sorted(damaged)  # each damaged file, once, and nothing else

    code, stdout, err = _generate([*TINY_ARGS, "--out", out, "--workers", "1"], capsys)
    assert code == 0, err
    assert "Traceback" not in err
    assert "kept 28 complete frames (verified), redid 12 broken frames" in stdout
    assert err.count("is broken") == 10 and "2 more broken frames" in err  # named, then counted
    assert hash_tree(out) == tiny_hashes
    assert _check(out, capsys) == (0, [])


def test_png16_depth_faults(tmp_path, capsys):
    ref = make_tiny(tmp_path / "ref", n=5, depth_format="png16")
    out = tmp_path / "damaged"
    shutil.copytree(ref, out)
    frames = layout.scan_frames(out)
    damaged = [_damage(out, rec, "depth", fault, "png16") for rec, fault in zip(frames, FAULTS, strict=False)]
    assert all(p.endswith(".png") for p in damaged)
    code, corrupt = _check(out, capsys)
    assert code == 1 and sorted(corrupt) == sorted(damaged)
    make_tiny(out, n=5, depth_format="png16")
    assert hash_tree(out) == hash_tree(ref)


@pytest.mark.parametrize("kind", KINDS)
def test_a_write_cut_at_any_file_of_a_frame_resumes_byte_identical(kind, tmp_path, tiny_hashes, monkeypatch):
    """The run stops (a power cut, a full disk) when frame 5's ``kind`` file is about to be renamed
    into place: that file exists only as a temporary (left behind, as a kill leaves it), the files
    before it are in place. The same command then completes the folder."""
    out = tmp_path / "cut"
    victim = getattr(layout.frame_paths(out, "train", 0, 5), kind)
    real_replace = os.replace

    def replace(src, dst):
        if Path(dst) == victim:
            os.link(src, victim.with_name(f".{victim.name}.99999{atomic.TMP_SUFFIX}"))  # survives the cleanup
            raise OSError(28, "No space left on device (injected)")
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(OSError, match="injected"):
        make_tiny(out)
    monkeypatch.setattr(atomic.os, "replace", real_replace)
    assert not victim.exists() and victim.with_name(f".{victim.name}.99999{atomic.TMP_SUFFIX}").exists()
    before = {k: getattr(layout.frame_paths(out, "train", 0, 5), k).exists() for k in KINDS}
    assert before == {k: KINDS.index(k) < KINDS.index(kind) for k in KINDS}
    make_tiny(out)
    assert hash_tree(out) == tiny_hashes


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="names file descriptors via /proc")
def test_each_file_is_flushed_before_its_rename_and_its_folder_after(tmp_path, monkeypatch):
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", str(dst)))
        return real_replace(src, dst)

    h, w = 18, 32
    extras = {"split": "train", "scene_id": 0, "frame_id": 1, "frame_index": 1, "persons": []}
    frame = frame_files.encode_frame(np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32),
                                np.zeros((h, w), np.uint8), extras, "npy")
    monkeypatch.setattr(atomic.os, "fsync", fsync)
    monkeypatch.setattr(atomic.os, "replace", replace)
    paths = frame_files.write_frame(tmp_path.resolve(), frame)
    expected = []
    for p in paths.all_files():  # rgb, depth, mask, then the extras JSON
        tmp = p.with_name(f".{p.name}.{os.getpid()}{atomic.TMP_SUFFIX}")
        expected += [("fsync", str(tmp)), ("replace", str(p)), ("fsync", str(p.parent))]
    assert events == expected
    assert frame_files.verify_frame(paths) == []


def test_a_broken_frame_beyond_n_is_left_out_and_remade_by_a_larger_n(tmp_path, tiny_dataset, tiny_hashes,
                                                                         capsys):
    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset, out)
    last = max(layout.scan_frames(out), key=lambda r: gfie_extras.read_extras(r.extras)["frame_index"])
    last.extras.write_bytes(b"")  # frame 39's extras, outside --n 10
    code, _, err = _generate(["--n", "10", *TINY_ARGS[2:], "--out", out, "--workers", "1"], capsys)
    assert code == 0 and "Traceback" not in err
    assert "left 1 frame(s) with a broken extras JSON out of the annotation files" in err
    assert sum(c["frames"] for c in gfie_manifest.read_manifest(out)["counts"].values()) == 39
    code, stdout, _ = _generate([*TINY_ARGS, "--out", out, "--workers", "1"], capsys)
    assert code == 0 and "redid 1 broken frame" in stdout
    assert hash_tree(out) == tiny_hashes


def test_a_folder_of_the_previous_format_is_refused_with_what_to_do(tmp_path, tiny_dataset, capsys):
    out = tmp_path / "old"
    shutil.copytree(tiny_dataset, out)
    manifest = json.loads((out / layout.MANIFEST_FILE).read_text())
    manifest["format_version"] = manifest["config"]["format_version"] = FORMAT_VERSION - 1
    (out / layout.MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    before = hash_tree(out)
    code, _, err = _generate([*TINY_ARGS, "--out", out, "--workers", "1"], capsys)
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert f"format version {FORMAT_VERSION - 1}" in err and "--overwrite" in err
    assert hash_tree(out) == before
    # check still reads it, by the rules of its own format (no seals required).
    assert cli.main(["check", str(out), "-q"], prog="synthgaze") == 0
    capsys.readouterr()


def test_check_reads_every_file_of_a_gfie_folder(tmp_path, tiny_exact_dataset, capsys):
    """A real GFIE folder has no extras, masks, manifest or checksums: check still reads every
    RGB and depth file it names and reports the broken ones."""
    gfie_dir = tmp_path / "gfie"
    shutil.copytree(tiny_exact_dataset, gfie_dir, ignore=shutil.ignore_patterns("extras", "mask", "manifest.json"))
    assert _check(gfie_dir, capsys) == (0, [])
    frames = layout.scan_frames(tiny_exact_dataset)
    faults = (("rgb", "truncate"), ("rgb", "empty"), ("depth", "truncate"), ("depth", "empty"))
    damaged = [_damage(gfie_dir, rec, *fault) for rec, fault in zip(frames, faults, strict=False)]
    d = layout.frame_paths(gfie_dir, frames[4].split, frames[4].scene_id, frames[4].frame_id).depth
    d.unlink()
    code, corrupt = _check(gfie_dir, capsys)
    assert code == 1 and sorted(corrupt) == sorted([*damaged, d.relative_to(gfie_dir).as_posix()])
    (gfie_dir / "CameraKinect.npy").write_bytes(b"")  # a file check cannot do without: one line, exit 2
    assert cli.main(["check", str(gfie_dir), "-q"], prog="synthgaze") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "CameraKinect.npy" in err
