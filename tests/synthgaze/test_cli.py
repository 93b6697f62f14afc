"""CLI: bad input is one line and writes nothing; refusing another configuration; resume
summary; Ctrl-C; ``python -m synthgaze check`` and ``preview``."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gfie import atomic, frame_files, layout, manifest
from synthgaze import cli
from synthgaze.run import output
from tests.conftest import TINY_ARGS, hash_tree

REPO = Path(__file__).resolve().parents[2]


def _run(argv, capsys):
    code = cli.main([str(a) for a in argv], prog="generate.py", default_command="generate")
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture
def bad_files(tmp_path):
    (tmp_path / "a_file").write_text("not a folder")
    (tmp_path / "broken.yaml").write_text("name: broken\nroom: [unclosed\n")
    (tmp_path / "invalid.yaml").write_text("name: invalid\nroom:\n  width: 'wide'\n")
    from tests.synthgaze.test_config import _laughs

    (tmp_path / "bomb.yaml").write_text(_laughs())  # a "billion laughs" alias bomb, under 1 KB
    return tmp_path


BAD = [
    (["--n", "0"], "--n must be >= 1"),
    (["--n", "-3"], "--n"),
    (["--n", "abc"], "--n must be an integer"),
    (["--n", "2.5"], "--n must be an integer"),
    ([], "--n"),
    (["--n", "5", "--seed", "-1"], "--seed must be >= 0"),
    (["--n", "5", "--workers", "0"], "--workers must be >= 1"),
    (["--n", "5", "--persons", "0"], "persons must be >= 1"),
    (["--n", "5", "--persons", "3-1"], "range 3-1 is empty"),
    (["--n", "5", "--persons", "two"], "persons must be a count"),
    (["--n", "5", "--persons", "1-9"], "at most"),
    (["--n", "5", "--resolution", "640"], "WIDTHxHEIGHT"),
    (["--n", "5", "--resolution", "641x360"], "even"),
    (["--n", "5", "--resolution", "100000x100000"], "too large"),
    (["--n", "5", "--resolution", "0x0"], "width must be >= 32"),
    (["--n", "5", "--depth-noise", "banana"], "unknown depth noise model 'banana'"),
    (["--n", "5", "--depth-format", "tiff"], "invalid choice"),
    (["--n", "5", "--frames-per-scene", "0"], "--frames-per-scene must be >= 1"),
    (["--n", "5", "--scene", "nosuchscene"], "unknown scene 'nosuchscene'"),
    (["--n", "5", "--scene", "{dir}/missing.yaml"], "not found"),
    (["--n", "5", "--scene", "{dir}/broken.yaml"], "malformed YAML"),
    (["--n", "5", "--scene", "{dir}/invalid.yaml"], "invalid.yaml"),
    (["--n", "5", "--scene", "{dir}/bomb.yaml"], "aliases (*name) are not allowed"),
    (["--n", "5", "--gl", "vulkan"], "invalid choice"),
    (["--n", "5", "--intrinsics", "500,500,320"], "neither fx,fy,cx,cy (pixels) nor an existing .npy file"),
    (["--n", "5", "--intrinsics", "500,500,900,180"], "principal point (900, 180) must lie inside the 640x360"),
    (["--n", "5", "--intrinsics", "{dir}/a_file"], "cannot read"),
    (["--n", "5", "--hfov", "200"], "between 0 and 180"),
    (["--n", "5", "--hfov", "20"], "horizontal field of view of 20.0 deg"),
    (["--n", "5", "--hfov", "60", "--intrinsics", "500,500,320,180"], "not both"),
    (["--n", "5", "--bogus"], "unrecognized arguments"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) or "no-args" for a, _ in BAD])
def test_bad_input_is_one_line_and_writes_nothing(argv, message, bad_files, capsys):
    out = bad_files / "out"
    argv = [a.replace("{dir}", str(bad_files)) for a in argv] + ["--out", str(out)]
    code, _, err = _run(argv, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("generate.py: error: "), err
    assert message in lines[0] and len(lines[0]) < 1000
    assert not out.exists()


@pytest.mark.parametrize("where", ["a_file", "a_file/sub"])
def test_out_that_is_a_file_is_refused(where, bad_files, capsys):
    code, _, err = _run(["--n", "3", "--out", bad_files / where], capsys)
    assert code == 2 and err.count("\n") == 1 and "is a file" in err
    assert (bad_files / "a_file").read_text() == "not a folder"


def test_unwritable_out_is_refused(tmp_path, capsys, monkeypatch):
    parent = tmp_path / "ro"
    parent.mkdir()
    real_access = os.access
    # Simulated, so that the test also runs as root (which may write anywhere).
    monkeypatch.setattr(output.os, "access", lambda p, mode: real_access(p, mode) and Path(p) != parent)
    code, _, err = _run(["--n", "3", "--out", parent / "out"], capsys)
    assert code == 2 and err.count("\n") == 1 and f"{parent} is not writable" in err
    code, _, err = _run(["--n", "3", "--out", parent], capsys)
    assert code == 2 and err.count("\n") == 1 and "is not writable" in err
    assert not (parent / "out").exists()


def test_no_working_opengl_is_one_line(tmp_path, capsys, monkeypatch):
    from synthgaze import render

    def fail(preferred=None):
        raise render.RenderBackendError("no working OpenGL platform (tried egl: boom; osmesa: boom)")

    monkeypatch.setattr(render, "select_platform", fail)
    code, _, err = _run(["--n", "3", "--out", tmp_path / "out"], capsys)
    assert code == 2 and err.strip().splitlines() == [
        "generate.py: error: no working OpenGL platform (tried egl: boom; osmesa: boom)"]
    assert not (tmp_path / "out").exists()


def test_script_error_has_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "generate.py", "--n", "0", "--out", str(tmp_path / "o")], cwd=REPO,
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [("generate.py: error: argument --n: --n must be >= 1, got 0 "
                                                 "(see --help)")]
    assert not (tmp_path / "o").exists()


def test_help_explains_every_flag(capsys):
    code = cli.main(["--help"], prog="generate.py", default_command="generate")
    text = capsys.readouterr().out
    assert code == 0
    for flag in ("--n", "--out", "--seed", "--workers", "--scene", "--persons", "--resolution",
                 "--depth-noise", "--depth-format", "--overwrite", "--gl", "--frames-per-scene", "--quiet",
                 "--verbose"):
        assert flag in text


def test_other_settings_are_refused_then_overwritten(tmp_path, tiny_dataset, tiny_hashes, capsys):
    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset, out)
    code, _, err = _run([*TINY_ARGS, "--out", out, "--seed", "7", "--depth-noise", "none"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "seed 0 (this run: 7)" in err and 'depth noise "kinect" (this run: "none")' in err
    assert hash_tree(out) == tiny_hashes
    code, stdout, _ = _run(["--n", "3", "--persons", "1-2", "--resolution", "160x90", "--seed", "7",
                            "--out", out, "--overwrite", "--workers", "1"], capsys)
    assert code == 0
    assert len(layout.scan_frames(out)) == 3
    assert manifest.read_manifest(out)["config"]["seed"] == 7
    assert "made 3 frames" in stdout


def test_another_camera_is_rendered_recorded_and_checked(tmp_path, capsys):
    out = tmp_path / "narrow"
    code, _, err = _run(["--n", "4", "--resolution", "160x90", "--hfov", "60", "--workers", "1", "--out", out],
                        capsys)
    assert code == 0, err
    f = 80.0 / np.tan(np.radians(30.0))  # the half width over tan(hfov / 2)
    k = np.load(out / "CameraKinect.npy")
    assert k == pytest.approx([f, f, 80.0, 45.0])
    assert manifest.read_manifest(out)["config"]["intrinsics"] == pytest.approx([f, f, 80.0, 45.0])
    # the labels agree with the pixels under that camera (the check reads CameraKinect.npy)
    assert cli.main(["check", str(out), "-q"], prog="synthgaze") == 0, capsys.readouterr().out
    capsys.readouterr()
    before = hash_tree(out)
    code, _, err = _run(["--n", "4", "--resolution", "160x90", "--workers", "1", "--out", out], capsys)
    assert code == 2 and err.count("\n") == 1 and "intrinsics" in err, err  # the Kinect default differs
    assert hash_tree(out) == before
    code, _, err = _run(["--n", "4", "--resolution", "160x90", "--workers", "1", "--out", out,
                         "--intrinsics", str(out / "CameraKinect.npy")], capsys)
    assert code == 0, err  # the same camera given as its file resumes
    assert hash_tree(out) == before


def test_rerun_resumes_and_summarises(tmp_path, tiny_dataset, tiny_hashes, capsys):
    out = tmp_path / "copy"
    shutil.copytree(tiny_dataset, out)
    code, stdout, err = _run([*TINY_ARGS, "--out", out, "--workers", "3"], capsys)
    assert code == 0, err
    assert "made 0 frames" in stdout and "kept 40" in stdout and str(out / "preview.png") in stdout
    assert "train_annotation.txt" in stdout and stdout.count("\n") == 1
    assert hash_tree(out) == tiny_hashes


@pytest.mark.parametrize("sig,code,word", [(signal.SIGINT, 130, "interrupted"),
                                           (signal.SIGTERM, 143, "terminated")])
def test_ctrl_c_or_sigterm_keeps_frames(sig, code, word, tmp_path, tiny_hashes, ctrl_c_delivered):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen([sys.executable, "generate.py", *TINY_ARGS, "--out", str(out), "--workers", "2"],
                            cwd=REPO, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and len(layout.scan_frames(out)) < 3:
        time.sleep(0.01)
    assert proc.poll() is None, "generate.py ended before the interrupt"
    os.killpg(proc.pid, sig)  # the whole process group, as a terminal's Ctrl-C or a batch scheduler does
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert word in err.strip().splitlines()[-1] and "resume" in err
    kept = len(layout.scan_frames(out))
    assert 3 <= kept < 40
    from tests.conftest import make_tiny

    make_tiny(out, n=40)
    assert hash_tree(out) == tiny_hashes


def test_check_passes_on_generated_data_and_fails_on_a_corrupted_copy(tmp_path, tiny_dataset, capsys):
    assert cli.main(["check", str(tiny_dataset), "-q"], prog="synthgaze") == 0
    report = capsys.readouterr().out
    assert "0 corrupt files, 0 row failures" in report and "checked" in report

    bad = tmp_path / "bad"
    shutil.copytree(tiny_dataset, bad)
    ann = bad / "train_annotation.txt"
    lines = ann.read_text().splitlines()
    header = lines[0].split(",")
    z = header.index("eye_Z")
    row = lines[1].split(",")
    # the eye now floats 1 m in front of the head: nothing the window around the eye pixel sees
    # is that near (1.5 m behind it, the check's range can meet the wall behind a head in profile)
    row[z] = str(float(row[z]) - 1.0)
    lines[1] = ",".join(row)
    ann.write_text("\n".join(lines) + "\n")
    assert cli.main(["check", str(bad), "-q"], prog="synthgaze") == 1
    report = capsys.readouterr().out
    assert " 0 row failures" not in report and "train row 1" in report
    assert "depth near the eye pixel" in report and "and the extras JSON disagree" in report


def test_check_on_png16_and_gfie_like_folder(tmp_path, tiny_exact_dataset, capsys):
    gfie = tmp_path / "gfie"
    shutil.copytree(tiny_exact_dataset, gfie, ignore=shutil.ignore_patterns("extras", "mask", "manifest.json"))
    for f in (gfie / "depth").rglob("*.npy"):  # png16 depth instead of npy
        atomic.atomic_write(f.with_suffix(".png"), frame_files.encode_depth(np.load(f), "png16"))
        f.unlink()
    assert cli.main(["check", str(gfie), "-q"], prog="synthgaze") == 0, capsys.readouterr().out
    capsys.readouterr()
    out = tmp_path / "sheet.png"
    assert cli.main(["preview", str(gfie), "--out", str(out), "--n", "3"], prog="synthgaze") == 0
    import cv2

    sheet = cv2.imread(str(out))
    assert sheet is not None and sheet.shape[1] > 3 * 300


def test_check_and_preview_refuse_a_non_gfie_folder(tmp_path, capsys):
    for command in ("check", "preview"):
        code = cli.main([command, str(tmp_path)], prog="synthgaze")
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "not a GFIE-layout folder" in err


def test_python_dash_m_preview(tmp_path, tiny_dataset):
    out = tmp_path / "p.png"
    proc = subprocess.run([sys.executable, "-m", "synthgaze", "preview", str(tiny_dataset), "--out", str(out),
                           "--n", "8"], cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes() == (tiny_dataset / "preview.png").read_bytes()  # the same sheet, deterministic


def test_check_reads_npy_headers_before_loading(tmp_path, tiny_dataset, capsys):
    bad = tmp_path / "bad"  # a GFIE-like folder: no extras recording the file sizes, so the depth is read
    shutil.copytree(tiny_dataset, bad, ignore=shutil.ignore_patterns("extras", "mask", "manifest.json"))
    depth = min((bad / "depth" / "train").rglob("*.npy"))
    header = np.lib.format.header_data_from_array_1_0(np.load(depth))
    header["shape"] = (200_000, 200_000)  # 149 GiB claimed by a file of a few hundred bytes
    with open(depth, "wb") as f:
        np.lib.format.write_array_header_1_0(f, header)
    assert cli.main(["check", str(bad), "-q"], prog="synthgaze") == 1  # MemoryError before
    report = capsys.readouterr().out
    assert f"{depth.relative_to(bad).as_posix()}: " in report and "200000x200000 float32" in report, report
    with open(bad / "CameraKinect.npy", "wb") as f:
        np.lib.format.write_array_header_1_0(f, header)
    assert cli.main(["check", str(bad), "-q"], prog="synthgaze") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "CameraKinect.npy" in err and "truncated" in err


@pytest.mark.parametrize("where, message", [
    ("a_file/sheet.png", "a_file is a file, not a folder"),
    ("folder.png", "it is a folder"),
    ("sheet", "no image suffix"),
    ("sheet.gif", "unknown image suffix '.gif'"),
])
def test_preview_output_problems_are_one_line(where, message, tmp_path, tiny_dataset, capsys):
    (tmp_path / "a_file").write_text("not a folder")
    (tmp_path / "folder.png").mkdir()
    code = cli.main(["preview", str(tiny_dataset), "--out", str(tmp_path / where)], prog="synthgaze")
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "folder.png"]
    assert not any((tmp_path / "folder.png").iterdir())


# --------------------------------------------------------------------------- the `synthgaze` command


@pytest.mark.parametrize("argv,expected", [
    (["chek", "data"],
     "unknown command 'chek' (did you mean 'check'?); choose one of: generate, check, preview"),
    (["frobnicate"], "unknown command 'frobnicate'; choose one of: generate, check, preview"),
    ([], "a command is required: generate, check, preview"),
])
def test_an_unknown_or_missing_command_is_one_line_listing_the_commands(argv, expected, tmp_path, capsys,
                                                                        monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv, prog="synthgaze") == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [f"synthgaze: error: {expected} (see --help)"]
    assert captured.out == "" and not any(tmp_path.iterdir())


def test_help_lists_every_command_and_each_command_has_its_own(capsys):
    assert cli.main(["--help"], prog="synthgaze") == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: synthgaze ")
    for command, help_text in cli.COMMAND_HELP.items():
        assert f"    {command} " in text and help_text.split()[0] in text
    for command, flag in (("generate", "--depth-format"), ("check", "--quiet"), ("preview", "--out")):
        assert cli.main([command, "--help"], prog="synthgaze") == 0
        text = capsys.readouterr().out
        assert text.startswith(f"usage: synthgaze {command} ") and flag in text


def test_flags_without_a_command_still_generate_with_a_deprecation_line(tmp_path, capsys):
    argv = ["--n", "2", "--resolution", "160x90", "--workers", "1", "--frames-per-scene", "1", "-q"]
    assert cli.main([*argv, "--out", str(tmp_path / "old")], prog="synthgaze") == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [(f"synthgaze: note: flags without a command are deprecated and will stop working in the "
                    f"next release; write: synthgaze generate {' '.join(argv)} --out {tmp_path / 'old'}")]
    assert cli.main(["generate", *argv, "--out", str(tmp_path / "new")], prog="synthgaze") == 0
    script = cli.main([*argv, "--out", str(tmp_path / "script")], prog="generate.py",
                      default_command="generate")
    assert script == 0
    assert capsys.readouterr().err == ""  # the new spelling and generate.py: no note
    assert hash_tree(tmp_path / "old") == hash_tree(tmp_path / "new") == hash_tree(tmp_path / "script")
    # a bad input in the old spelling is still one line (the note comes only once the checks pass)
    assert cli.main(["--n", "0", "--out", str(tmp_path / "bad")], prog="synthgaze") == 2
    assert capsys.readouterr().err.splitlines() == [
        "synthgaze: error: argument --n: --n must be >= 1, got 0 (see --help)"]


# --------------------------------------------------------------------------- preview --out FILE's format

TIFF = (b"II*\x00", b"MM\x00*")
MAGIC = {".png": (b"\x89PNG\r\n\x1a\n",), ".jpg": (b"\xff\xd8\xff",), ".jpeg": (b"\xff\xd8\xff",),
         ".webp": (b"RIFF",), ".bmp": (b"BM",), ".tif": TIFF, ".tiff": TIFF}


def test_preview_writes_the_format_its_suffix_names(tmp_path, tiny_dataset, capsys):
    import cv2

    from gfie.preview import IMAGE_FORMATS

    assert set(MAGIC) == set(IMAGE_FORMATS)
    png = cv2.imread(str(tiny_dataset / "preview.png"))
    for suffix in [*IMAGE_FORMATS, ".JPG"]:
        out = tmp_path / f"sheet{suffix}"
        assert cli.main(["preview", str(tiny_dataset), "--out", str(out)], prog="synthgaze") == 0
        assert capsys.readouterr().out == f"{out}\n"
        data = out.read_bytes()
        assert data.startswith(MAGIC[suffix.lower()]), (suffix, data[:12])
        if suffix == ".webp":
            assert data[8:12] == b"WEBP"
        sheet = cv2.imread(str(out))
        assert sheet is not None and sheet.shape == png.shape
        if suffix.lower() in (".png", ".bmp", ".tif", ".tiff"):  # lossless: the default sheet's pixels
            assert np.array_equal(sheet, png)
        else:  # lossy, but the same picture
            assert np.abs(sheet.astype(int) - png).mean() < 8
    assert (tmp_path / "sheet.png").read_bytes() == (tiny_dataset / "preview.png").read_bytes()


@pytest.mark.parametrize("name,what", [("sheet.gif", "unknown image suffix '.gif'"),
                                       ("sheet", "no image suffix")])
def test_preview_refuses_a_suffix_that_names_no_format(name, what, tmp_path, tiny_dataset, capsys):
    out = tmp_path / name
    assert cli.main(["preview", str(tiny_dataset), "--out", str(out)], prog="synthgaze") == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [(f"synthgaze preview: error: argument --out: {out}: {what}; the format follows the suffix: "
                    ".png, .jpg, .jpeg, .webp, .bmp, .tif, .tiff (see --help)")]
    assert not out.exists() and not any(tmp_path.iterdir())
