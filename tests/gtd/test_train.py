"""Training runs end to end on generated frames; checkpoints rebuild, resume exactly, initialise
and fine-tune with their own architecture; bad input is one line."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torchvision

from gfie import annotations as gfie_annotations
from gfie import camera, depth, extras, layout
from gtd.checkpoint import model_from_checkpoint, read_checkpoint
from gtd.data import DataConfig, GFIEDataset
from gtd.evaluate import evaluate_model, summarize
from gtd.presets import PRESETS
from gtd.train import losses, train
from gtd.train_config import TrainConfig, TrainError, resolve

FAST = {"preset": "cpu", "batch_size": 4, "max_train": 8, "max_val": 4, "threads": 1}


@pytest.fixture(scope="module")
def gaze_run(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "gaze"
    cfg = TrainConfig(root=str(tiny_dataset), out=str(out), stage="gaze", epochs=1, **FAST)
    train(cfg, progress=False)
    return cfg, out


def test_gaze_stage_checkpoint_rebuilds_from_file_alone(gaze_run, tiny_dataset):
    _cfg, out = gaze_run
    for name in ("model.pt", "last.pt", "metrics.csv", "curves.png"):
        assert (out / name).is_file(), name
    ck = read_checkpoint(out / "model.pt")
    assert ck["kind"] == "gaze" and ck["train_config"]["stage"] == "gaze" and ck["epoch"] == 1
    assert ck["model_name"] == PRESETS["cpu"].models["posedepth"][0]
    model = model_from_checkpoint(ck)
    ds = GFIEDataset(tiny_dataset, "valid", DataConfig(**ck["data_config"]), train=False)
    rows = evaluate_model(model, ds, "gaze", batch_size=4, max_samples=4, progress=False)
    assert len(rows) == 4 and all(0 <= r["gaze_angle_deg"] <= 180 for r in rows)


def test_resume_continues_the_history(gaze_run):
    cfg, out = gaze_run
    assert (out / "last.pt").is_file()
    before = read_checkpoint(out / "last.pt")
    res = train(dataclasses.replace(cfg, epochs=2), progress=False)
    assert [h["epoch"] for h in res["history"]] == [1, 2]
    assert res["history"][0] == before["history"][0]


def test_resume_is_exact(tiny_dataset, tmp_path):
    """One epoch, then a resumed second one, gives the weights of two uninterrupted epochs
    (dropout, augmentation, shuffling and Adam's state all continue where they stopped)."""
    common = {"root": str(tiny_dataset), "stage": "gaze", "epochs": 2, **FAST}
    a = TrainConfig(out=str(tmp_path / "a"), **common)
    train(a, progress=False)
    b = TrainConfig(out=str(tmp_path / "b"), **common)

    def killed(epoch: int) -> None:
        raise KeyboardInterrupt  # as a kill right after epoch 1's files are written

    with pytest.raises(KeyboardInterrupt):
        train(b, progress=False, on_epoch=killed)
    assert read_checkpoint(tmp_path / "b" / "last.pt")["epoch"] == 1
    train(b, progress=False)  # resumes after epoch 1
    sa = read_checkpoint(tmp_path / "a" / "last.pt")["state_dict"]
    sb = read_checkpoint(tmp_path / "b" / "last.pt")["state_dict"]
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    one = TrainConfig(out=str(tmp_path / "c"), **{**common, "epochs": 1})
    train(one, progress=False)
    sc = read_checkpoint(tmp_path / "c" / "last.pt")["state_dict"]
    assert any(not torch.equal(sa[k], sc[k]) for k in sa)  # the second epoch did change the weights


@pytest.mark.parametrize("amp", ["bf16", "fp16"])
def test_mixed_precision_and_channels_last_train_the_full_pipeline(amp, tiny_dataset, tmp_path):
    """The GPU options run on the CPU too: the step is autocast (fp16 through a loss scaler
    whose state is checkpointed), the weights stay float32 and the loss is finite."""
    cfg = TrainConfig(root=str(tiny_dataset), out=str(tmp_path / amp), stage="full", amp=amp,
                      channels_last=True, epochs=1, **FAST)
    res = train(cfg, progress=False)
    assert math.isfinite(res["history"][0]["train_loss"])
    last = read_checkpoint(tmp_path / amp / "last.pt")
    assert all(v.dtype != torch.bfloat16 and v.dtype != torch.float16 for v in last["state_dict"].values())
    assert ("scaler" in last) == (amp == "fp16")
    assert last["train_config"]["amp"] == amp


def test_run_files_stay_consistent_after_a_kill(gaze_run, tmp_path):
    cfg, out = gaze_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    (run / "metrics.csv").unlink()  # killed after last.pt, before the log files
    (run / "curves.png").unlink()
    n = read_checkpoint(run / "last.pt")["epoch"]
    train(dataclasses.replace(cfg, out=str(run), epochs=n), progress=False)  # nothing left to train
    assert len((run / "metrics.csv").read_text().strip().splitlines()) == n + 1
    assert (run / "curves.png").stat().st_size > 0


def test_a_stop_before_the_first_last_pt_restarts_the_run(tiny_dataset, tmp_path):
    """Stopped after epoch 1's model.pt but before its last.pt (a full disk, a kill), the same
    command starts again and ends where an uninterrupted run ends; another folder's files
    are never taken for it."""
    common = {"root": str(tiny_dataset), "stage": "gaze", "epochs": 1, **FAST}
    train(TrainConfig(out=str(tmp_path / "a"), **common), progress=False)
    b = tmp_path / "b"
    train(TrainConfig(out=str(b), **common), progress=False)
    (b / "last.pt").unlink()
    (b / "metrics.csv").unlink()
    train(TrainConfig(out=str(b), **common), progress=False)
    sa = read_checkpoint(tmp_path / "a" / "last.pt")["state_dict"]
    sb = read_checkpoint(b / "last.pt")["state_dict"]
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    (b / "last.pt").unlink()
    with pytest.raises(TrainError, match="holds no run"):  # other settings: not this run's files
        train(TrainConfig(out=str(b), **{**common, "lr": 1e-3}), progress=False)


def test_overwrite_starts_afresh_without_stale_files(gaze_run, tmp_path):
    cfg, out = gaze_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    (run / "model.pt").write_bytes(b"stale")
    train(dataclasses.replace(cfg, out=str(run), lr=1e-3, epochs=1), overwrite=True, progress=False)
    ck = read_checkpoint(run / "model.pt")
    assert ck["train_config"]["lr"] == 1e-3 and ck["epoch"] == 1
    assert not [p.name for p in run.iterdir() if p.name.endswith(".tmp")]


def _tree(run: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in run.iterdir()}


def test_overwrite_deletes_nothing_before_the_command_is_checked(gaze_run, tiny_dataset, tmp_path):
    _cfg, out = gaze_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    before = _tree(run)
    missing = _without_file(tiny_dataset, tmp_path / "data", "rgb")
    for root, msg in ((str(tmp_path / "no_such_root"), "no_such_root"), (str(missing), "missing image")):
        r = subprocess.run([sys.executable, "-m", "gtd", "-q", "train", "--root", root, "--out", str(run),
                            "--stage", "gaze", "--epochs", "1", "--max-train", "8", "--max-val", "4",
                            "--batch-size", "4", "--threads", "1", "--overwrite"],
                           capture_output=True, text=True, timeout=600, check=False)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and msg in r.stderr, r.stderr
        assert _tree(run) == before  # model.pt, last.pt and the logs are all still there


def test_overwrite_keeps_the_old_run_until_the_first_write(gaze_run, tmp_path, monkeypatch):
    cfg, out = gaze_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    before = _tree(run)

    def fail(*args, **kwargs):  # the first epoch fails (a full GPU, a bad batch) before anything is written
        raise RuntimeError("out of memory")

    monkeypatch.setattr("gtd.train.losses", fail)
    with pytest.raises(RuntimeError, match="out of memory"):
        train(dataclasses.replace(cfg, out=str(run), lr=1e-3), overwrite=True, progress=False)
    assert _tree(run) == before
    monkeypatch.undo()
    train(dataclasses.replace(cfg, out=str(run), lr=1e-3), overwrite=True, progress=False)
    assert read_checkpoint(run / "last.pt")["train_config"]["lr"] == 1e-3


STALE_PID = 999_999_999  # above any pid_max: no such process


@pytest.mark.parametrize("snapshots", [False, True])
def test_a_kill_during_the_first_model_pt_write_starts_again(snapshots, tiny_dataset, tmp_path):
    """A kill while model.pt of epoch 1 is written leaves its temporary (and, with snapshots,
    epoch001.pt); the same command starts the run again and removes the temporary."""
    common = {"root": str(tiny_dataset), "stage": "gaze", "epochs": 1, "snapshots": snapshots, **FAST}
    a, b = tmp_path / "a", tmp_path / "b"
    train(TrainConfig(out=str(a), **common), progress=False)
    b.mkdir()
    (b / f".model.pt.{STALE_PID}.tmp").write_bytes((a / "model.pt").read_bytes()[:1000])
    if snapshots:
        shutil.copy(a / "epoch001.pt", b / "epoch001.pt")
    train(TrainConfig(out=str(b), **common), progress=False)
    assert not [p.name for p in b.iterdir() if p.name.endswith(".tmp")]
    sa, sb = (read_checkpoint(r / "last.pt")["state_dict"] for r in (a, b))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_stale_checkpoint_temporaries_are_removed_on_resume(gaze_run, tmp_path):
    cfg, out = gaze_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    for name in ("last.pt", "model.pt", "metrics.csv"):
        (run / f".{name}.{STALE_PID}.tmp").write_bytes(b"x" * 1000)
    (run / ".notes.txt.1.tmp").write_text("not a run file")  # not of our naming: kept
    train(dataclasses.replace(cfg, out=str(run), epochs=1), progress=False)  # finished: nothing to train
    assert sorted(p.name for p in run.iterdir() if p.name.endswith(".tmp")) == [".notes.txt.1.tmp"]


def test_a_diverging_run_stops_in_one_line_and_keeps_the_last_good_epoch(gaze_run, tmp_path, monkeypatch):
    import gtd.train as T

    cfg, out = gaze_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    for p in run.glob("epoch*.pt"):
        p.unlink()
    before = _tree(run)
    n = read_checkpoint(run / "last.pt")["epoch"]
    real = T.losses

    def nan_losses(*args, **kwargs):  # as a learning rate too high makes them
        ls = real(*args, **kwargs)
        return {**ls, "loss": ls["loss"] * float("nan")}

    monkeypatch.setattr(T, "losses", nan_losses)
    with pytest.raises(TrainError, match=f"training diverged in epoch {n + 1}: the mean training loss is nan; "
                                         f".*last.pt holds epoch {n}") as e:
        train(dataclasses.replace(cfg, out=str(run), epochs=n + 1), progress=False)
    assert "\n" not in str(e.value)
    assert _tree(run) == before  # nothing of the diverged epoch was saved


def test_changed_settings_are_refused(gaze_run):
    cfg, _out = gaze_run
    with pytest.raises(TrainError, match="other settings .*lr"):
        train(dataclasses.replace(cfg, lr=1e-3), progress=False)


def test_the_same_dataset_by_another_path_resumes(gaze_run, tmp_path):
    cfg, out = gaze_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    link = tmp_path / "data_link"
    link.symlink_to(Path(cfg.root).resolve(), target_is_directory=True)
    before = (run / "last.pt").read_bytes()
    for root in (str(Path(cfg.root).resolve()), str(link)):  # absolute, and through a symbolic link
        train(dataclasses.replace(cfg, out=str(run), root=root), progress=False)  # finished: nothing to do
        assert (run / "last.pt").read_bytes() == before
    other = tmp_path / "other"
    other.mkdir()
    with pytest.raises(TrainError, match="other settings .*root"):
        train(dataclasses.replace(cfg, out=str(run), root=str(other)), progress=False)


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
    cfg, _ = resolve(TrainConfig(root="", out="", stage="full", preset="paper"))
    ls = losses(out, b, cfg)
    assert ls["gaze"].item() == pytest.approx(1.0)
    assert ls["heat"].item() == pytest.approx(0.01)
    assert ls["loss"].item() == pytest.approx(10000 * 0.01 + 10 * 1.0)


def test_paper_preset_is_the_papers():
    """Every value of the paper preset against the paper (Sec. 3.5) and GFIE's baseline."""
    p = PRESETS["paper"]
    assert dict(p.epochs) == {"gaze": 30, "full": 50} and dict(p.batch_size) == {"gaze": 128, "full": 32}
    assert (p.lr, p.weight_decay, p.pretrained, p.schedule) == (1e-4, 1e-4, "imagenet", "constant")
    assert (p.w_heat, p.w_gaze) == (10000.0, 10.0)
    from gtd.models import create_model

    gaze = create_model(p.models["posedepth"][0], pretrained="none")
    c = gaze.config
    assert (c.backbone, c.image_size, c.joints, c.feature_dim, c.num_heads) == ("resnet50", 224, "upper", 256, 4)
    assert not (c.pose_confidence or c.pose_depth or c.eye_ray)  # the paper's 13 x 2 pose input
    assert gaze.pose_mlp[0].in_features == 13 * 3  # 13 x 2 coordinates + 13 validity flags
    pipe = create_model(p.models["posedepth"][1], pretrained="none")
    h = pipe.config.heatmap
    assert (h.backbone, h.image_size, h.heatmap_size, h.decoder) == ("resnet50", 224, 64, "gfie")
    assert pipe.config.fov_alpha == 3.0 and pipe.config.fov_prior == "none"
    assert pipe.config.heatmap_trains_gaze  # the paper's end-to-end coupling
    head = create_model(p.models["headcrop"][0], pretrained="none").config
    assert (head.backbone, head.head_crop_size, head.hidden_dim) == ("resnet50", 224, 256)


# --------------------------------------------------------------------------- fine-tuning


def gfie_like(src: Path, dst: Path, size: tuple[int, int] = (200, 120)) -> Path:
    """A copy of a synthgaze folder as the real GFIE looks after ``gtd pose``: another image
    size, no synthgaze extras but the pose stage's key points, no masks, no manifest."""
    w, h = size
    k = camera.read_intrinsics(src / layout.CAMERA_FILE)
    w0, h0 = cv2.imread(str(next((src / "rgb").rglob("*.jpg")))).shape[1::-1]
    sx, sy = w / w0, h / h0
    np.save(dst / layout.CAMERA_FILE, np.array([k[0] * sx, k[1] * sy, k[2] * sx, k[3] * sy]))
    for split in layout.SPLITS:
        table = gfie_annotations.read_annotations(src / layout.annotation_file(split))
        rows = gfie_annotations.annotation_rows(table)
        for r in rows:
            for c in ("h_x_min", "h_x_max", "eye_u", "gaze_u"):
                r[c] *= sx
            for c in ("h_y_min", "h_y_max", "eye_v", "gaze_v"):
                r[c] *= sy
        cols = list(layout.GFIE_COLUMNS)
        (dst / layout.annotation_file(split)).write_text(
            ",".join(cols) + "\n" + "".join(",".join(repr(float(r[c])) if c not in ("scene_id", "frame_id")
                                                     else str(int(r[c])) for c in cols) + "\n" for r in rows))
        for r in rows:
            s, f = int(r["scene_id"]), int(r["frame_id"])
            out_rgb = layout.frame_file(dst, "rgb", split, s, f, ".jpg")
            if out_rgb.exists():
                continue
            out_rgb.parent.mkdir(parents=True, exist_ok=True)
            img = cv2.imread(str(layout.frame_file(src, "rgb", split, s, f, ".jpg")))
            cv2.imwrite(str(out_rgb), cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA))
            d = depth.read_depth(layout.find_depth(src, split, s, f))
            out_d = layout.frame_file(dst, "depth", split, s, f, ".npy")
            out_d.parent.mkdir(parents=True, exist_ok=True)
            np.save(out_d, cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST))
            ex = extras.read_extras(layout.frame_file(src, "extras", split, s, f, ".json"))
            persons = []
            for p in ex["persons"]:
                kp = [[None if v is None else v for v in j] for j in p["keypoints_2d_detected"]]
                persons.append({"keypoints_2d_detected": [
                    [None if j[0] is None else j[0] * sx, None if j[1] is None else j[1] * sy, j[2]] for j in kp]})
            out_ex = layout.frame_file(dst, "extras", split, s, f, ".json")
            out_ex.parent.mkdir(parents=True, exist_ok=True)
            out_ex.write_text(json.dumps({"persons": persons}))
    return dst


@pytest.fixture(scope="module")
def gfie_folder(tiny_dataset, tmp_path_factory):
    return gfie_like(tiny_dataset, tmp_path_factory.mktemp("gfie"))


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_fine_tune_keeps_the_checkpoints_model(preset, tiny_dataset, gfie_folder, tmp_path):
    """A synthgaze-pretrained pipeline fine-tunes on a GFIE-layout folder of another image size
    with its own architecture and data configuration, whatever --preset says."""
    small = {} if preset == "cpu" else {"max_train": 2, "max_val": 2, "batch_size": 2}
    src = TrainConfig(root=str(tiny_dataset), out=str(tmp_path / "pre"), stage="full", epochs=1,
                      **{**FAST, "preset": preset, "pretrained": "none", **small})
    train(src, progress=False)
    pre = read_checkpoint(tmp_path / "pre" / "model.pt")
    ft = TrainConfig(root=str(gfie_folder), out=str(tmp_path / "ft"), stage="full", epochs=1,
                     init_from=str(tmp_path / "pre" / "model.pt"), **{**FAST, **small})  # --preset cpu
    res = train(ft, progress=False)
    got = read_checkpoint(tmp_path / "ft" / "model.pt")
    assert got["model_config"] == pre["model_config"] and got["model_name"] == pre["model_name"]
    keep = ("image_size", "heatmap_size", "joints", "keypoint_min_conf", "blur_head", "head_crop_size")
    assert {k: got["data_config"][k] for k in keep} == {k: pre["data_config"][k] for k in keep}
    assert res["config"].lr == PRESETS["cpu"].lr  # --preset sets the optimisation only
    assert np.isfinite(res["history"][0]["val_dist_3d"])


def test_fine_tune_flag_contradicting_the_checkpoint_is_named(full_checkpoint, gfie_folder, tmp_path):
    base = {"root": str(gfie_folder), "out": str(tmp_path / "x"), "stage": "full",
            "init_from": str(full_checkpoint)}
    with pytest.raises(TrainError, match="--variant headcrop contradicts"):
        resolve(TrainConfig(**base, variant="headcrop"))
    with pytest.raises(TrainError, match="--no-blur contradicts"):
        resolve(TrainConfig(**base, blur_head=False))
    with pytest.raises(TrainError, match="--model gtd_headcrop.* contradicts"):
        resolve(TrainConfig(**base, model=PRESETS["cpu"].models["headcrop"][1]))
    with pytest.raises(TrainError, match="full-pipeline checkpoint"):
        resolve(TrainConfig(**{**base, "stage": "gaze"}))


def test_no_blur_goes_with_a_gaze_stage_that_never_read_the_scene(gaze_checkpoint, full_checkpoint,
                                                                   gfie_folder, tmp_path):
    """The multi-stage ablation without blur starts its full stage from the usual gaze stage:
    that checkpoint read pose and depth only, so --no-blur contradicts nothing; a full
    pipeline (which read the blurred scene) still refuses it."""
    assert read_checkpoint(gaze_checkpoint)["data_config"]["scene"] is False
    base = {"root": str(gfie_folder), "out": str(tmp_path / "x"), "stage": "full"}
    cfg, _ = resolve(TrainConfig(**base, init_from=str(gaze_checkpoint), blur_head=False))
    assert cfg.blur_head is False
    cfg, _ = resolve(TrainConfig(**base, init_from=str(gaze_checkpoint)))
    assert cfg.blur_head is True  # not given: blurred, as every run by default
    with pytest.raises(TrainError, match="--no-blur contradicts"):
        resolve(TrainConfig(**base, init_from=str(full_checkpoint), blur_head=False))


def test_imagenet_unavailable_is_an_error_not_random_init(tiny_dataset, tmp_path, monkeypatch):
    def offline(*args, **kwargs):
        raise OSError("no network here")

    monkeypatch.setattr(torchvision.models.ResNet18_Weights, "get_state_dict", offline)
    cfg = TrainConfig(root=str(tiny_dataset), out=str(tmp_path / "r"), stage="gaze", epochs=1,
                      pretrained="imagenet", **FAST)
    with pytest.raises(TrainError, match="--pretrained FILE .*--pretrained none"):
        train(cfg, progress=False)
    assert not (tmp_path / "r" / "last.pt").exists()


def test_init_from_full_needs_no_imagenet(full_checkpoint, tiny_dataset, tmp_path, monkeypatch):
    def offline(*args, **kwargs):
        raise AssertionError("ImageNet weights must not be fetched when a checkpoint gives them")

    monkeypatch.setattr(torchvision.models.ResNet18_Weights, "get_state_dict", offline)
    cfg = TrainConfig(root=str(tiny_dataset), out=str(tmp_path / "r"), stage="full", epochs=1,
                      init_from=str(full_checkpoint), pretrained="imagenet", **FAST)
    train(cfg, progress=False)


# --------------------------------------------------------------------------- bad input, one line


def _header_only(src: Path, dst: Path, split: str) -> Path:
    shutil.copytree(src, dst)
    p = dst / layout.annotation_file(split)
    p.write_text(p.read_text().splitlines()[0] + "\n")
    return dst


def _without_file(src: Path, dst: Path, kind: str) -> Path:
    shutil.copytree(src, dst)
    rows = gfie_annotations.read_annotations(dst / layout.annotation_file("train"))
    s, f = int(rows["scene_id"][-1]), int(rows["frame_id"][-1])  # the last row, not the first
    ext = {"rgb": ".jpg", "depth": ".npy", "extras": ".json"}[kind]
    layout.frame_file(dst, kind, "train", s, f, ext).unlink()
    return dst


def _empty_depth(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    rows = gfie_annotations.read_annotations(dst / layout.annotation_file("train"))
    layout.frame_file(dst, "depth", "train", int(rows["scene_id"][-1]), int(rows["frame_id"][-1]), ".npy"
                    ).write_bytes(b"")
    return dst


def _truncated_jpeg(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    rows = gfie_annotations.read_annotations(dst / layout.annotation_file("train"))
    p = layout.frame_file(dst, "rgb", "train", int(rows["scene_id"][-1]), int(rows["frame_id"][-1]), ".jpg")
    p.write_bytes(p.read_bytes()[:-200])  # cut short: libjpeg only warns and decodes grey below the cut
    return dst


def _last_file(src: Path, dst: Path, kind: str, ext: str) -> Path:
    shutil.copytree(src, dst)
    rows = gfie_annotations.read_annotations(dst / layout.annotation_file("train"))
    return layout.frame_file(dst, kind, "train", int(rows["scene_id"][-1]), int(rows["frame_id"][-1]), ext)


def _bomb_jpeg(src: Path, dst: Path) -> Path:
    from tests.gfie.test_gfie import claim_size

    p = _last_file(src, dst, "rgb", ".jpg")
    p.write_bytes(claim_size(p.read_bytes(), 30000, 30000))  # Pillow: DecompressionBombError
    return dst


def _extras_edit(src: Path, dst: Path, text) -> Path:
    p = _last_file(src, dst, "extras", ".json")
    p.write_text(text(json.loads(p.read_text())))
    return dst


def _bom(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    for split in layout.SPLITS:
        p = dst / layout.annotation_file(split)
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    return dst


TRAIN_CASES = [
    ("valid split with a header only", lambda s, d: _header_only(s, d, "valid"), [], "valid split .* has no rows"),
    ("train split with a header only", lambda s, d: _header_only(s, d, "train"), [], "train split .* has no rows"),
    ("missing image beyond the first row", lambda s, d: _without_file(s, d, "rgb"), [], "missing image"),
    ("missing depth beyond the first row", lambda s, d: _without_file(s, d, "depth"), [], "missing depth"),
    ("missing extras beyond the first row", lambda s, d: _without_file(s, d, "extras"), [], "missing extras"),
    ("zero-length depth file", _empty_depth, [], "is empty"),
    ("a JPEG cut short", _truncated_jpeg, [], r"rgb/train/scene\d+/\d{4}\.jpg .*truncated JPEG"),
    ("a decompression bomb", _bomb_jpeg, [], r"\.jpg .*more than 67108864 pixels"),
    ("deeply nested extras", lambda s, d: _extras_edit(s, d, lambda ex: "[" * 100_000 + "]" * 100_000),
     [], r"extras file .*\.json: JSON nested more than 32 levels"),
    ("extras intrinsics of the wrong type",
     lambda s, d: _extras_edit(s, d, lambda ex: json.dumps({**ex, "intrinsics": {"fx": 1}})),
     [], r"\.json: intrinsics \[fx, fy, cx, cy\] must be a list of 4 finite numbers"),
    ("a gaze model for the full stage", None, ["--model", PRESETS["cpu"].models["posedepth"][0]],
     "is a gaze module; --stage full trains a pipeline"),
    ("a pipeline for the gaze stage", None,
     ["--model", PRESETS["cpu"].models["posedepth"][1], "--stage", "gaze"], "is a full pipeline"),
    ("cuda without CUDA", None, ["--device", "cuda:7"], "--device cuda:7"),
    ("a bogus device", None, ["--device", "bogus"], "is not a torch device"),
    ("negative threads", None, ["--threads", "-1"], "--threads"),
    ("negative epochs", None, ["--epochs", "-1"], "--epochs must be >= 1"),
    ("an infinite learning rate", None, ["--lr", "inf"], "--lr must be > 0 .*finite"),
    ("an infinite loss weight", None, ["--w-heat", "inf"], "--w-heat, --w-gaze >= 0, all finite"),
    ("an unknown preset", None, ["--preset", "gpu"], "--preset"),
    ("a missing pretrained file", None, ["--pretrained", "nope.pth"], "--pretrained 'nope.pth'"),
    ("an unreadable init checkpoint", None, ["--init-from", "nope.pt"], "does not exist"),
]


@pytest.mark.parametrize("name, make, args, msg", TRAIN_CASES, ids=[c[0] for c in TRAIN_CASES])
def test_train_cli_bad_input_one_line(name, make, args, msg, tiny_dataset, tmp_path):
    root = make(tiny_dataset, tmp_path / "data") if make is not None else tiny_dataset
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "train", "--root", str(root), "--out", str(out),
                        "--epochs", "1", "--max-train", "8", "--max-val", "4", "--batch-size", "4",
                        "--threads", "1", *args], capture_output=True, text=True, timeout=600, check=False)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert __import__("re").search(msg, lines[0]), lines[0]
    assert not (out / "last.pt").exists() and not (out / "model.pt").exists()


def test_bom_headers_are_read(tiny_dataset, tmp_path):
    root = _bom(tiny_dataset, tmp_path / "bom")
    ds = GFIEDataset(root, "train", DataConfig(keypoints=None, head_crop_size=None), train=False)
    assert len(ds) > 0 and "scene_id" in ds.columns


def test_summary_of_gaze_rows():
    assert summarize([{"gaze_angle_deg": 10.0}, {"gaze_angle_deg": 20.0}]) == {"n": 2, "gaze_angle_deg": 15.0}


def test_epochs_since_best():
    from gtd.train import epochs_since_best

    h = [{"val_dist_3d": v, "val_gaze_angle_deg": 50 - i} for i, v in enumerate([3.0, 2.0, 2.5, 2.0, 2.6])]
    assert epochs_since_best(h, "full") == 3  # the first of the tied best (epoch 2)
    assert epochs_since_best(h, "gaze") == 0
    assert epochs_since_best([], "full") == 0


def test_patience_stops_a_run_that_no_longer_improves(tiny_dataset, tmp_path, monkeypatch):
    # every epoch validates the same (the validation summary is pinned): the first is the best,
    # and patience 2 ends the run after epoch 3 of the 6 allowed
    monkeypatch.setattr("gtd.train.summarize", lambda rows: {"gaze_angle_deg": 10.0, "n": len(rows)})
    cfg = TrainConfig(root=str(tiny_dataset), out=str(tmp_path / "p"), stage="gaze", epochs=6, patience=2, **FAST)
    res = train(cfg, progress=False)
    assert [h["epoch"] for h in res["history"]] == [1, 2, 3]
    assert read_checkpoint(tmp_path / "p" / "model.pt")["epoch"] == 1  # the best epoch's weights
    again = train(cfg, progress=False)  # rerun: stopped, it stays stopped
    assert len(again["history"]) == 3
    longer = train(dataclasses.replace(cfg, patience=0), progress=False)  # without patience: to the cap
    assert len(longer["history"]) == 6
    with pytest.raises(TrainError, match="patience"):
        resolve(dataclasses.replace(cfg, patience=-1))


@pytest.mark.parametrize("content, msg", [
    ({"conv1.weight": torch.zeros(3)}, r"conv1\.weight"),  # IndexError before
    ({1: torch.zeros(3)}, "does not hold a state_dict"),  # AttributeError (int.startswith) before
    ([torch.zeros(3)], "does not hold a state_dict"),
    ({"conv1.weight": torch.zeros(64, 3, 7, 7)}, r"missing \[bn1"),
])
def test_a_malformed_pretrained_file_is_one_line(content, msg, tiny_dataset, tmp_path, capsys):
    from gtd import cli

    weights = tmp_path / "weights.pth"
    torch.save(content, weights)
    out = tmp_path / "run"
    code = cli.main(["-q", "train", "--root", str(tiny_dataset), "--out", str(out), "--epochs", "1",
                     "--max-train", "8", "--max-val", "4", "--batch-size", "4", "--threads", "1",
                     "--pretrained", str(weights)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert str(weights) in err and __import__("re").search(msg, err), err
    assert not (out / "last.pt").exists() and not (out / "model.pt").exists()


def test_max_steps_stops_after_n_optimiser_steps_and_a_resume_may_change_it(tiny_dataset, tmp_path):
    # 8 rows in batches of 4: 2 steps an epoch; 3 steps end the run inside epoch 2, which is saved
    cfg = TrainConfig(root=str(tiny_dataset), out=str(tmp_path / "s"), stage="gaze", epochs=3, max_steps=3, **FAST)
    res = train(cfg, progress=False)
    assert [h["epoch"] for h in res["history"]] == [1, 2]
    last = read_checkpoint(tmp_path / "s" / "last.pt")
    assert last["scheduler"]["last_epoch"] == 3 and last["epoch"] == 2
    assert len(train(cfg, progress=False)["history"]) == 2  # rerun: still at its limit
    longer = train(dataclasses.replace(cfg, max_steps=0), progress=False)  # a runtime field: resumes
    assert [h["epoch"] for h in longer["history"]] == [1, 2, 3]
    assert read_checkpoint(tmp_path / "s" / "last.pt")["scheduler"]["last_epoch"] == 5
    with pytest.raises(TrainError, match="max-steps"):
        resolve(dataclasses.replace(cfg, max_steps=-1))


@pytest.mark.parametrize("keep, files", [
    ("last", {"last.pt"}),
    ("best", {"last.pt", "model.pt"}),
    ("all", {"last.pt", "model.pt", "epoch001.pt", "epoch002.pt"}),
])
def test_keep_policy_decides_the_checkpoints(keep, files, tiny_dataset, tmp_path):
    out = tmp_path / "k"
    cfg = TrainConfig(root=str(tiny_dataset), out=str(out), stage="gaze", epochs=2, keep=keep, **FAST)
    train(cfg, progress=False)
    assert {p.name for p in out.glob("*.pt")} == files
    assert (out / "metrics.csv").is_file()
    # the run folder names its best weights, else (--keep last) its last
    assert read_checkpoint(out)["path"].endswith("last.pt" if keep == "last" else "model.pt")
    with pytest.raises(TrainError, match="--keep"):
        resolve(dataclasses.replace(cfg, keep="some"))


def test_keep_last_on_resume_removes_the_earlier_best_file(gaze_run, tmp_path):
    cfg, out = gaze_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    train(dataclasses.replace(cfg, out=str(run), epochs=int(read_checkpoint(run / "last.pt")["epoch"]) + 1,
                              keep="last"), progress=False)
    assert not (run / "model.pt").exists() and (run / "last.pt").is_file()


def test_train_cli_max_steps_and_the_deprecated_snapshots(tiny_dataset, tmp_path):
    out = tmp_path / "c"
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "train", "--root", str(tiny_dataset), "--out", str(out),
                        "--stage", "gaze", "--preset", "cpu", "--epochs", "3", "--batch-size", "4",
                        "--max-train", "8", "--max-val", "4", "--threads", "1", "--max-steps", "1",
                        "--snapshots"], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert "--snapshots is deprecated; use --keep all" in r.stderr
    assert {p.name for p in out.glob("*.pt")} == {"last.pt", "model.pt", "epoch001.pt"}  # one step: one epoch
    ck = read_checkpoint(out / "last.pt")
    assert ck["scheduler"]["last_epoch"] == 1 and ck["train_config"]["keep"] == "all"


def test_tensorboard_missing_is_one_line_naming_the_install(tiny_dataset, tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboard" else real(name, *a))
    cfg = TrainConfig(root=str(tiny_dataset), out=str(tmp_path / "t"), stage="gaze", epochs=1, log="tensorboard", **FAST)
    with pytest.raises(TrainError, match=r"needs the tensorboard package: pip install 'synthgaze\[tensorboard\]'"):
        resolve(cfg)


def test_tensorboard_log_beside_the_csv(tiny_dataset, tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "t"
    cfg = TrainConfig(root=str(tiny_dataset), out=str(out), stage="gaze", epochs=2, log="tensorboard", **FAST)
    res = train(cfg, progress=False)
    assert (out / "metrics.csv").is_file()
    acc = EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    val = acc.Scalars("val/gaze_angle_deg")
    assert [e.step for e in val] == [1, 2]
    np.testing.assert_allclose([e.value for e in val], [h["val_gaze_angle_deg"] for h in res["history"]], rtol=1e-6)
    assert "train/loss" in acc.Tags()["scalars"]
    train(dataclasses.replace(cfg, epochs=1), overwrite=True, progress=False)  # --overwrite: a fresh log
    acc = EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("val/gaze_angle_deg")] == [1]
