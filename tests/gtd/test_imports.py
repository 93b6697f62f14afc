"""Importing any module of gtd (the CLI, training, evaluation, figures included) loads no
OpenGL code: neither synthgaze's renderer nor pyrender / PyOpenGL. The detector and its data
loader work on a machine without an OpenGL stack; the figures' point-cloud view loads the
renderer only when it draws.

And gtd stands on the format package (``gfie``) alone: its source imports nothing of the
generator beyond :data:`ALLOWED_FROM_SYNTHGAZE` (deferred imports included), and importing
every gtd module loads no ``synthgaze`` module at all."""

from __future__ import annotations

import ast
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import gtd

ROOT = Path(__file__).resolve().parents[2]
WATCHED = ("synthgaze.render", "pyrender", "OpenGL")

_SCRIPT = """
import importlib, json, sys
watch = sys.argv[1].split(",")
loaded = lambda: sorted(w for w in watch if any(m == w or m.startswith(w + ".") for m in sys.modules))
for name in sys.argv[2:]:
    importlib.import_module(name)
    if loaded():
        print(json.dumps({"offender": name, "loaded": loaded()}))
        break
else:
    print(json.dumps({"offender": None, "loaded": [], "imported": len(sys.argv) - 2}))
"""


def test_no_gtd_module_loads_the_renderer():
    mods = sorted(m.name for m in pkgutil.walk_packages(gtd.__path__, "gtd.") if m.name != "gtd.__main__")
    assert {"gtd.cli", "gtd.data", "gtd.train", "gtd.visualize", "gtd.pointcloud_view"} <= set(mods)
    r = subprocess.run([sys.executable, "-c", _SCRIPT, ",".join(WATCHED), "gtd", *mods], capture_output=True,
                       text=True, cwd=ROOT, check=True)
    out = json.loads(r.stdout)
    assert out["offender"] is None, f"importing {out['offender']} loaded {out['loaded']}"
    assert out["imported"] == len(mods) + 1


# gtd reads and writes datasets through the format package (gfie) alone; of the generator it may
# import only these names, each where it is the one implementation: the off-screen OpenGL
# platform probe and its error, for the point-cloud views of `gtd visualize` (deferred imports,
# made only when such a view is drawn).
ALLOWED_FROM_SYNTHGAZE = {
    "synthgaze.render": {"RenderBackendError", "select_platform"},
}


def synthgaze_imports(source: str) -> list[tuple[int, str, str]]:
    """Every import of the generator in a module's source, at any depth (deferred imports
    inside functions included): ``[(line, module, name), ...]``; ``name`` is ``"*"`` for a
    whole-module import (``import synthgaze.x``) and for ``from synthgaze import x`` it is the
    sub-module ``x`` (module ``synthgaze``)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name, "*") for a in node.names
                      if a.name == "synthgaze" or a.name.startswith("synthgaze.")]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module == "synthgaze" or node.module.startswith("synthgaze.")):
            found += [(node.lineno, node.module, a.name) for a in node.names]
        elif (isinstance(node, ast.Call) and isinstance(node.func, (ast.Attribute, ast.Name))
              and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)
              and str(node.args[0].value).startswith("synthgaze")):
            found.append((node.lineno, str(node.args[0].value), "*"))
    return found


def disallowed(found: list[tuple[int, str, str]]) -> list[tuple[int, str, str]]:
    return [f for f in found if f[2] not in ALLOWED_FROM_SYNTHGAZE.get(f[1], set())]


def test_gtd_imports_of_the_generator_are_only_the_allowed_ones():
    files = sorted((ROOT / "gtd").rglob("*.py"))
    assert len(files) > 20
    bad = {}
    for path in files:
        found = disallowed(synthgaze_imports(path.read_text(encoding="utf-8")))
        if found:
            bad[path.relative_to(ROOT).as_posix()] = found
    assert not bad, f"gtd imports the generator beyond {ALLOWED_FROM_SYNTHGAZE}: {bad}"


def test_the_import_rule_finds_deferred_and_module_imports():
    source = (
        "import numpy\n"
        "from gfie.layout import SPLITS\n"
        "def f():\n"
        "    from synthgaze.render import select_platform\n"
        "    from synthgaze.make.labels import make_labels\n"
        "    import synthgaze.run.runner\n"
        "    from synthgaze import writer\n"
        "    return importlib.import_module('synthgaze.make.sampler')\n"
    )
    assert disallowed(synthgaze_imports(source)) == [
        (5, "synthgaze.make.labels", "make_labels"), (6, "synthgaze.run.runner", "*"), (7, "synthgaze", "writer"),
        (8, "synthgaze.make.sampler", "*")]


def test_importing_gtd_loads_no_generator_module():
    mods = sorted(m.name for m in pkgutil.walk_packages(gtd.__path__, "gtd.") if m.name != "gtd.__main__")
    assert {"gtd.cli", "gtd.data", "gtd.train", "gtd.visualize", "gtd.pointcloud_view"} <= set(mods)
    r = subprocess.run([sys.executable, "-c", _SCRIPT, "synthgaze", "gtd", *mods], capture_output=True,
                       text=True, cwd=ROOT, check=True)
    out = json.loads(r.stdout)
    assert out["offender"] is None, f"importing {out['offender']} loaded {out['loaded']}"
    assert out["imported"] == len(mods) + 1
