"""Fixtures of the gtd tests: a NumPy-drawn dataset for the tests that only need a dataset
(``gfie_dataset``, no renderer), and tiny trained runs (one epoch on a few rows of the rendered
tiny dataset).

Every test that uses the generator's rendered dataset (``tiny_dataset``, directly or through a
checkpoint trained on it) checks the generator-to-detector path and is marked ``rendered``
(:func:`pytest_collection_modifyitems`): ``pytest -m "not rendered" tests/gtd`` runs the rest
without OpenGL."""

from __future__ import annotations

from pathlib import Path

import pytest

from gtd.train import train
from gtd.train_config import TrainConfig
from tests.gtd.numpy_dataset import write_numpy_dataset

RENDERED_FIXTURES = ("tiny_dataset", "tiny_hashes", "full_checkpoint", "gaze_checkpoint")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark ``rendered`` every gtd test that needs the rendered dataset (its fixture closure
    holds one of :data:`RENDERED_FIXTURES`)."""
    for item in items:
        if "tests/gtd/" in item.nodeid and set(getattr(item, "fixturenames", ())) & set(RENDERED_FIXTURES):
            item.add_marker(pytest.mark.rendered)


@pytest.fixture(scope="session")
def gfie_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of a 40-frame GFIE-layout dataset (synthgaze's files: extras, masks, manifest) drawn
    with NumPy alone (tests/gtd/numpy_dataset.py), read-only by convention."""
    return write_numpy_dataset(tmp_path_factory.mktemp("numpy") / "gfie")


def user_folder(d: Path, marker: str, marker_text: str) -> dict[str, str]:
    """Make ``d`` a folder of someone's work that happens to hold a file named like a command's
    marker (``marker``, with ``marker_text``), a CSV and ``notes/thesis.tex``; returns every
    file's text by relative path, to compare with afterwards."""
    (d / "notes").mkdir(parents=True)
    (d / marker).write_text(marker_text)
    (d / "results.csv").write_text("a,b\n1,2\n")
    (d / "notes" / "thesis.tex").write_text("\\section{Results}")
    return {p.relative_to(d).as_posix(): p.read_text() for p in d.rglob("*") if p.is_file()}

TINY_RUN = {"preset": "cpu", "epochs": 1, "batch_size": 4, "max_train": 8, "max_val": 4, "threads": 1}


@pytest.fixture(scope="session")
def full_checkpoint(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``model.pt`` of a full pipeline (the CPU preset) trained one epoch on 8 rows."""
    out = tmp_path_factory.mktemp("full_run")
    train(TrainConfig(root=str(tiny_dataset), out=str(out), stage="full", **TINY_RUN), progress=False)
    return out / "model.pt"


@pytest.fixture(scope="session")
def gaze_checkpoint(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``model.pt`` of a gaze module alone (the CPU preset) trained one epoch on 8 rows."""
    out = tmp_path_factory.mktemp("gaze_run")
    train(TrainConfig(root=str(tiny_dataset), out=str(out), stage="gaze", **TINY_RUN), progress=False)
    return out / "model.pt"
