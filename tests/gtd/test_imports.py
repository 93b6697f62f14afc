"""Importing any module of gtd (the CLI, training, evaluation, figures included) loads no
OpenGL code: neither synthgaze's renderer nor pyrender / PyOpenGL. The detector and its data
loader work on a machine without an OpenGL stack; the figures' point-cloud view loads the
renderer only when it draws."""

from __future__ import annotations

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
