"""Packaging: the wheel carries what a run needs (the built-in scene specs, both console
scripts) and generates from a fresh environment outside the checkout; the ``gtd`` command's
unknown-command error and ``--help``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from tests.conftest import hash_tree

REPO = Path(__file__).resolve().parents[1]
# what the build reads: the project's metadata and its three packages
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "CITATION.cff", "gfie", "synthgaze", "gtd")
GEN_ARGS = ("--n", "3", "--frames-per-scene", "1", "--resolution", "160x90", "--workers", "1", "-q")


def test_gtd_unknown_command_is_one_line_listing_the_commands(capsys):
    from gtd import cli

    assert cli.main(["trian", "--root", "x"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "invalid choice: 'trian'" in err[0], err
    for command in ("train", "evaluate", "visualize", "pose", "predict", "models"):
        assert f"'{command}'" in err[0]


def test_gtd_help_lists_every_command(capsys):
    from gtd import cli

    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for command in ("train", "evaluate", "visualize", "pose", "predict", "models"):
        assert f"    {command} " in text


def test_license_and_citation_agree_with_the_metadata():
    import yaml

    license_text = (REPO / "LICENSE").read_text(encoding="utf-8")
    assert license_text.startswith("MIT License\n\nCopyright (c) 2026 the synthgaze authors\n")
    pyproject = (REPO / "pyproject.toml").read_text(encoding="utf-8")
    assert 'license = "MIT"\nlicense-files = ["LICENSE"]\n' in pyproject
    cff = yaml.safe_load((REPO / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "MIT" and cff["type"] == "software"
    assert f'version = "{cff["version"]}"' in pyproject
    (paper,) = cff["references"]
    assert paper["title"] == ("Upper-Body Pose-based Gaze Estimation for Privacy-Preserving 3D Gaze Target "
                              "Detection")
    assert [a["family-names"] for a in paper["authors"]] == ["Toaiari", "Murino", "Cristani", "Beyan"]


def _clean_env() -> dict[str, str]:
    """The environment without anything that would put the checkout on sys.path."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}
    env["PYTHONNOUSERSITE"] = "1"
    return env


def _run(cmd: list, cwd: Path, timeout: int = 300) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=_clean_env(), capture_output=True, text=True,
                          timeout=timeout, check=False)
    return proc


def _build_wheel(tmp_path: Path) -> Path:
    """``pip wheel --no-deps`` of a copy of the sources (the checkout is left without build files);
    without build isolation, so no network is needed (the test extra installs setuptools)."""
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        elif path.is_file():
            shutil.copy2(path, src / name)
    dist = tmp_path / "dist"
    proc = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                 "--disable-pip-version-check", "-q", "-w", dist, src], cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    wheels = list(dist.glob("synthgaze-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def _fresh_venv(tmp_path: Path, wheel: Path) -> Path:
    """A new venv holding the wheel; its dependencies are this environment's site-packages (a
    ``.pth`` line per folder: plain paths, so an editable install's hooks there do not run)."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site = _run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp_path)
    assert site.returncode == 0, site.stderr
    deps = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    Path(site.stdout.strip(), "_deps_of_the_test_environment.pth").write_text("\n".join(deps) + "\n")
    proc = _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index",
                 "--disable-pip-version-check", "-q", wheel], cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return venv


@pytest.mark.slow
def test_the_wheel_generates_from_a_fresh_venv_outside_the_checkout(tmp_path):
    wheel = _build_wheel(tmp_path)
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        info = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
        entry_points = z.read(info).decode()
    assert {"synthgaze/scenes/office.yaml", "synthgaze/scenes/living_room.yaml",
            "synthgaze/scenes/lab.yaml"} <= names
    assert {"gfie/layout.py", "gfie/checker.py", "synthgaze/cli.py", "gtd/cli.py"} <= names  # the three packages
    assert "synthgaze = synthgaze.cli:main" in entry_points and "gtd = gtd.cli:main" in entry_points
    assert "gfie/command.py" in names  # the format package under both
    assert not any(n.startswith(("tests/", "bench/", "scenes/")) for n in names)
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)

    venv = _fresh_venv(tmp_path, wheel)
    work = tmp_path / "work"  # the current folder of every command: not the checkout
    work.mkdir()
    where = _run([venv / "bin" / "python", "-c",
                  ("import json, synthgaze, synthgaze.scenes.spec as c; "
                   "print(json.dumps([synthgaze.__file__, str(c.scenes_dir()), c.scene_names()]))")], cwd=work)
    assert where.returncode == 0, where.stderr
    module, scenes, names = json.loads(where.stdout)
    assert Path(module).is_relative_to(venv) and Path(scenes).is_relative_to(venv), (module, scenes)
    assert names == ["lab", "living_room", "office"]

    out = work / "data"  # --scene all: every built-in spec, read from the installed package
    proc = _run([venv / "bin" / "synthgaze", "generate", *GEN_ARGS, "--out", out], cwd=work)
    assert proc.returncode == 0, proc.stderr
    assert _run([venv / "bin" / "synthgaze", "check", out, "-q"], cwd=work).returncode == 0
    office = _run([venv / "bin" / "synthgaze", "generate", "--scene", "office", *GEN_ARGS,
                   "--out", work / "office"], cwd=work)
    assert office.returncode == 0, office.stderr

    # the same frames as a run from the checkout (the manifest's recorded versions may differ)
    from synthgaze import cli

    here = tmp_path / "checkout_run"
    assert cli.main([*GEN_ARGS, "--out", str(here)], prog="generate.py", default_command="generate") == 0
    a, b = hash_tree(out), hash_tree(here)
    assert a.pop("manifest.json") and b.pop("manifest.json") and a == b
    manifests = [json.loads((d / "manifest.json").read_text()) for d in (out, here)]
    assert manifests[0]["config"] == manifests[1]["config"]

    for command, flag in (("synthgaze", "preview"), ("gtd", "predict")):
        helped = _run([venv / "bin" / command, "--help"], cwd=work)
        assert helped.returncode == 0 and flag in helped.stdout, helped.stderr
    typo = _run([venv / "bin" / "gtd", "trian"], cwd=work)
    assert typo.returncode == 2
    assert typo.stderr.startswith("gtd: error: argument command: invalid choice: 'trian'")
    assert len(typo.stderr.splitlines()) == 1
