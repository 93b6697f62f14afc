"""The NumPy-drawn dataset of the gtd tests is a valid GFIE-layout folder written as the generator
writes its own, and making it needs neither the renderer nor any generator module."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from gfie.annotations import read_annotations
from gfie.checker import check_dataset
from gfie.layout import annotation_file

ROOT = Path(__file__).resolve().parents[2]


def test_it_passes_the_folder_checker(gfie_dataset):
    report = check_dataset(gfie_dataset, progress=False)
    assert report.n_failures == 0 and report.warnings == 0, report.text()
    assert report.frames == 40 and set(report.splits) == {"train", "valid", "test"}
    test = read_annotations(gfie_dataset / annotation_file("test"))
    assert len(set(test["scene_id"].tolist())) >= 2  # the layout intervals have two layouts to span


def test_making_it_loads_no_renderer_and_no_generator_module(tmp_path):
    code = ("import sys; from tests.gtd.numpy_dataset import write_numpy_dataset; "
            f"write_numpy_dataset({str(tmp_path / 'd')!r}, n=8); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('synthgaze', 'pyrender', 'OpenGL')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert check_dataset(tmp_path / "d", progress=False).n_failures == 0
