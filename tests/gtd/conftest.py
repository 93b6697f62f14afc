"""Fixtures of the gtd tests: tiny trained runs (one epoch on a few rows of the tiny dataset)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gtd.train import TrainConfig, train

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
