"""Only making a Renderer loads OpenGL, and only the render package, the frame maker and the CLI
reach the renderer's code: importing the data side of the generator (sampler, labels, the
output folder, the run and its backends, ...) loads neither ``synthgaze.render`` nor pyrender / PyOpenGL, so it, and every
reader of synthgaze's files, works without an OpenGL stack. Importing the render package
itself does not load pyrender or PyOpenGL either (that happens when a Renderer is made)."""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import synthgaze

ROOT = Path(__file__).resolve().parents[2]
GL = ("pyrender", "OpenGL")
RENDER_SIDE = ("synthgaze.render", "synthgaze.make.maker", "synthgaze.cli")

# Imports the modules named in argv[2:] one by one and stops at the first one after which a
# watched module (argv[1], comma-separated; a watched package counts with its submodules) is loaded.
_SCRIPT = """
import importlib, json, sys
watch = sys.argv[1].split(",")
loaded = lambda: sorted(w for w in watch if any(m == w or m.startswith(w + ".") for m in sys.modules))
out = {"before": loaded(), "offender": None, "loaded": []}
for name in sys.argv[2:]:
    importlib.import_module(name)
    if loaded():
        out["offender"], out["loaded"] = name, loaded()
        break
print(json.dumps(out))
"""


def all_modules() -> list[str]:
    """Every module of the synthgaze package, sub-packages included, sorted."""
    mods = [m.name for m in pkgutil.walk_packages(synthgaze.__path__, "synthgaze.")]
    return sorted(m for m in mods if m != "synthgaze.__main__")


def _is_render_side(name: str) -> bool:
    return any(name == r or name.startswith(r + ".") for r in RENDER_SIDE)


def import_watch(names: list[str], watch: tuple[str, ...]) -> dict:
    """Import ``names`` in order in a fresh interpreter: the first one after which a module of
    ``watch`` is loaded (``offender``, None if none) and what was loaded."""
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, ",".join(watch), *names], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_data_side_never_loads_the_renderer() -> None:
    names = [m for m in all_modules() if not _is_render_side(m)]
    for required in ("synthgaze.make.labels", "synthgaze.run.output", "synthgaze.make.sampler", "synthgaze.scenes.frame",
                     "synthgaze.sensor.models", "synthgaze.scenes.props", "synthgaze.scenes.layout",
                     "synthgaze.run.runner", "synthgaze.run.local", "synthgaze.run.ray_cluster"):
        assert required in names
    got = import_watch(names, (*GL, "synthgaze.render"))
    assert got == {"before": [], "offender": None, "loaded": []}, got


def test_the_render_side_loads_opengl_only_when_a_renderer_is_made() -> None:
    names = [m for m in all_modules() if _is_render_side(m)]
    assert "synthgaze.render.renderer" in names and "synthgaze.render.platform" in names
    assert "synthgaze.make.maker" in names and "synthgaze.cli" in names
    got = import_watch(names, GL)
    assert got == {"before": [], "offender": None, "loaded": []}, got


def test_the_check_names_the_offender() -> None:
    got = import_watch(["gfie.camera", "synthgaze.make.labels", "OpenGL"], (*GL, "synthgaze.render"))
    assert got["offender"] == "OpenGL" and got["loaded"] == ["OpenGL"]
    names = ["synthgaze.make.labels", "synthgaze.run.runner", "synthgaze.render.shading"]
    got = import_watch(names, ("synthgaze.render",))
    assert got["offender"] == "synthgaze.render.shading" and got["loaded"] == ["synthgaze.render"]


def test_the_former_render_module_names_stay_importable() -> None:
    # Every public name other code imported from the single render.py module before it became
    # a package (the CLI, the runner, labels, bench/, the render tests).
    import synthgaze.scenes.frame
    from synthgaze import render

    names = (
        "Renderer", "RenderResult", "RenderBackendError", "select_platform", "frame_exposure",
        "linear_to_srgb", "srgb_to_linear", "tone_map", "projection_matrix", "PLATFORMS", "PLATFORM_ENV",
        "SHADING_MODES", "MAX_LIGHTS", "MAX_SHININESS", "MAX_INSTANCE_ID", "CREASE_ANGLE_DEG",
        "TESSELLATE_EDGE_M", "EXPOSURE_KEY", "EXPOSURE_REFERENCE", "EXPOSURE_ADAPTATION", "EXPOSURE_RANGE",
    )
    missing = [n for n in names if not hasattr(render, n)]
    assert not missing and sorted(render.__all__) == sorted(names)
    assert render.RenderResult is synthgaze.scenes.frame.RenderResult
