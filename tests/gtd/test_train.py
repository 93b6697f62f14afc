"""Training runs end to end on generated frames; checkpoints rebuild, resume and initialise."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from gtd.checkpoint import model_from_checkpoint, read_checkpoint
from gtd.data import DataConfig, GFIEDataset
from gtd.evaluate import evaluate_model, summarize
from gtd.train import TrainConfig, TrainError, losses, train

FAST = dict(preset="cpu", batch_size=4, max_train=8, max_val=4, threads=1)


@pytest.fixture(scope="module")
def gaze_run(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "gaze"
    cfg = TrainConfig(root=str(tiny_dataset), out=str(out), stage="gaze", epochs=1, **FAST)
    train(cfg, progress=False)
    return cfg, out


def test_gaze_stage_checkpoint_rebuilds_from_file_alone(gaze_run, tiny_dataset):
    cfg, out = gaze_run
    for name in ("model.pt", "last.pt", "metrics.csv", "curves.png"):
        assert (out / name).is_file(), name
    ck = read_checkpoint(out / "model.pt")
    assert ck["kind"] == "gaze" and ck["train_config"]["stage"] == "gaze" and ck["epoch"] == 1
    model = model_from_checkpoint(ck)
    ds = GFIEDataset(tiny_dataset, "valid", DataConfig(**ck["data_config"]), train=False)
    rows = evaluate_model(model, ds, "gaze", batch_size=4, max_samples=4, progress=False)
    assert len(rows) == 4 and all(0 <= r["gaze_angle_deg"] <= 180 for r in rows)


def test_resume_continues_the_history(gaze_run):
    cfg, out = gaze_run
    before = read_checkpoint(out / "last.pt")
    import dataclasses

    res = train(dataclasses.replace(cfg, epochs=2), progress=False)
    assert [h["epoch"] for h in res["history"]] == [1, 2]
    assert res["history"][0] == before["history"][0]


def test_changed_settings_are_refused(gaze_run):
    cfg, _ = gaze_run
    import dataclasses

    with pytest.raises(TrainError, match="other settings .*lr"):
        train(dataclasses.replace(cfg, lr=1e-3), progress=False)


def test_multi_stage_full_run_starts_from_gaze_module(gaze_run, tiny_dataset, tmp_path):
    _, gaze_out = gaze_run
    gaze_state = read_checkpoint(gaze_out / "last.pt")["state_dict"]
    out = tmp_path / "full"
    cfg = TrainConfig(root=str(tiny_dataset), out=str(out), stage="full", epochs=1, lr=1e-12,
                      init_from=str(gaze_out / "last.pt"), **FAST)
    res = train(cfg, progress=False)
    assert {"val_dist_3d", "val_angle_deg", "val_auc", "val_dist_2d"} <= set(res["history"][0])
    full = read_checkpoint(out / "last.pt")["state_dict"]
    # with a vanishing learning rate the pipeline's gaze module still holds the gaze-stage weights
    k = next(k for k in gaze_state if k.endswith("weight") and gaze_state[k].ndim == 2)
    assert torch.allclose(full[f"gaze.{k}"], gaze_state[k], atol=1e-6)


def test_losses_follow_the_paper_weights():
    b = {"gaze_vec": torch.tensor([[0.0, 0.0, 1.0]]), "heatmap": torch.zeros(1, 1, 4, 4)}
    out = {"gaze": torch.tensor([[1.0, 0.0, 0.0]]), "heatmap": torch.full((1, 1, 4, 4), 0.1)}
    cfg = TrainConfig(root="", out="", stage="full").resolved()
    ls = losses(out, b, cfg)
    assert ls["gaze"].item() == pytest.approx(1.0)
    assert ls["heat"].item() == pytest.approx(0.01)
    assert ls["loss"].item() == pytest.approx(10000 * 0.01 + 10 * 1.0)


def test_train_cli_bad_input(tiny_dataset, tmp_path):
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "train", "--root", str(tiny_dataset), "--out",
                        str(tmp_path / "r"), "--epochs", "-1"], capture_output=True, text=True)
    assert r.returncode == 2 and "--epochs must be >= 1" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "r").exists()
    summary = summarize([{"gaze_angle_deg": 10.0}, {"gaze_angle_deg": 20.0}])
    assert summary == {"n": 2, "gaze_angle_deg": 15.0}
