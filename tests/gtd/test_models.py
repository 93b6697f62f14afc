"""Registry-driven model tests (timm style), plus known answers for the building blocks."""

from __future__ import annotations

import dataclasses
import json
import logging
import urllib.error
from collections.abc import Iterator

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import torchvision
from torch import nn

from gtd.geometry import fov_maps
from gtd.models import (
    GazeTargetPipeline,
    HeatmapEncoderDecoder,
    HeatmapEncoderDecoderConfig,
    PretrainedWeightsError,
    adapt_input_conv,
    build_from_config,
    create_backbone,
    create_model,
    list_models,
)
from gtd.models.heatmap import native_heatmap_size

SMALL = 64  # image / head-crop side used for the ResNet-50 presets here


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def small_overrides(name: str) -> dict:
    """Overrides that make a preset cheap on CPU without changing its architecture."""
    over: dict = {"pretrained": "none"}
    if "_r50" in name:
        over["head_crop_size" if name.startswith("gaze_headcrop") else "image_size"] = SMALL
        if name.startswith("gtd_"):
            over["image_size"] = SMALL
            if "headcrop" in name:
                over["head_crop_size"] = SMALL
    return over


def random_batch(model: nn.Module, b: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    """A batch with every key of gtd.data's samples that the model's InputSpec needs."""
    g = torch.Generator().manual_seed(seed)
    spec = model.input_spec
    batch: dict[str, torch.Tensor] = {}
    if spec.image_size is not None:
        s = spec.image_size
        batch["image"] = torch.randn(b, 3, s, s, generator=g)
        batch["head_mask"] = torch.zeros(b, 1, s, s)
        batch["head_mask"][:, :, : s // 4, s // 3: s // 2] = 1.0
        batch["depth"] = 1.0 + 3.0 * torch.rand(b, 1, s, s, generator=g)
        batch["depth"][:, :, 0, 0] = 0.0  # an invalid pixel
    if spec.head_crop_size is not None:
        hc = spec.head_crop_size
        batch["head_crop"] = torch.randn(b, 3, hc, hc, generator=g)
    if spec.joints is not None:
        j = {"upper": 13, "full": 17}[spec.joints]
        batch["keypoints"] = torch.randn(b, j, 2, generator=g)
        valid = torch.rand(b, j, generator=g) > 0.2
        valid[:, 5] = True
        batch["keypoints_valid"] = valid
        batch["keypoints_conf"] = torch.rand(b, j, generator=g) * valid
        batch["keypoints_3d"] = 0.5 * torch.randn(b, j, 3, generator=g)
        batch["keypoints_3d_valid"] = valid & (torch.rand(b, j, generator=g) > 0.1)
    batch["eye_xyz"] = torch.tensor([[0.1, -0.3, 2.0], [-0.2, -0.1, 2.5]]).repeat(b, 1)[:b]
    batch["gaze_vec"] = F.normalize(torch.randn(b, 3, generator=g), dim=1)
    batch["intrinsics"] = torch.tensor([910.0, 910.0, 958.0, 542.0]).repeat(b, 1)
    batch["full_size"] = torch.tensor([1920.0, 1080.0]).repeat(b, 1)
    return batch


def expected_keys(model: nn.Module) -> set[str]:
    return {"gaze", "heatmap", "fov"} if isinstance(model, GazeTargetPipeline) else {"gaze"}


@pytest.mark.parametrize("name", list_models())
def test_forward_backward_every_model(name: str) -> None:
    torch.manual_seed(0)
    model = create_model(name, **small_overrides(name)).train()
    spec = model.input_spec
    batch = random_batch(model)
    assert set(spec.inputs) <= set(batch)
    out = model(batch)
    assert set(out) == expected_keys(model)
    assert out["gaze"].shape == (2, 3)
    torch.testing.assert_close(out["gaze"].norm(dim=1), torch.ones(2))
    if "heatmap" in out:
        assert out["heatmap"].shape == (2, 1, spec.heatmap_size, spec.heatmap_size)
        assert out["fov"].shape == (2, 2, spec.image_size, spec.image_size)
    for key, value in out.items():
        assert value.dtype == torch.float32 and torch.isfinite(value).all(), key
    loss = (1 - (out["gaze"] * batch["gaze_vec"]).sum(dim=1)).mean()
    if "heatmap" in out:
        loss = loss + out["heatmap"].pow(2).mean()
    loss.backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None, f"{name}: {pname} received no gradient"
        assert torch.isfinite(p.grad).all(), f"{name}: {pname} has a non-finite gradient"


def test_registry_holds_every_preset_model_and_old_names_still_build(caplog) -> None:
    from gtd.models import canonical_model_name
    from gtd.presets import PRESETS, VARIANTS

    names = set(list_models())
    for preset in PRESETS.values():
        assert tuple(preset.models) == VARIANTS  # every preset names a model for every variant
        for gaze_name, full_name in preset.models.values():
            assert gaze_name in names and full_name in names
            assert gaze_name.startswith("gaze_") and full_name.startswith("gtd_")
    assert names == {n for p in PRESETS.values() for pair in p.models.values() for n in pair}
    # names of earlier releases (*_r50_cpu were ResNet-18s) build today's models, with a warning
    assert canonical_model_name("gtd_posedepth_r50_cpu") == PRESETS["cpu"].models["posedepth"][1]
    with caplog.at_level(logging.WARNING, logger="gtd.models.registry"):
        old = create_model("gaze_posedepth_r50_cpu", pretrained="none")
    assert "now called" in caplog.text and old.config.backbone == "resnet18"


def test_unknown_model_name_lists_known_names() -> None:
    with pytest.raises(ValueError, match=r"unknown model 'gaze_nope'.*gtd_posedepth_r50"):
        create_model("gaze_nope")


def test_unknown_override_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="bogus"):
        create_model("gaze_posedepth_r18_96", bogus=1)
    with pytest.raises(ValueError, match="bogus"):
        create_model("gtd_posedepth_r18_96", bogus=1)
    with pytest.raises(ValueError, match="joints"):
        create_model("gaze_posedepth_r18_96", joints="legs", pretrained="none")


def test_pipeline_rejects_inconsistent_image_sizes() -> None:
    with pytest.raises(ValueError, match="image_size"):
        create_model("gtd_posedepth_r18_96", pretrained="none", gaze={"image_size": 128})


@pytest.mark.parametrize("name", [n for n in list_models() if "_r18_" in n])
def test_config_round_trip(name: str) -> None:
    torch.manual_seed(1)
    model = create_model(name, pretrained="none").eval()
    saved = json.loads(json.dumps(dataclasses.asdict(model.config)))
    rebuilt = build_from_config(saved).eval()
    assert rebuilt.config == model.config
    assert type(rebuilt) is type(model)
    assert list(rebuilt.state_dict()) == list(model.state_dict())
    batch = random_batch(model)
    with torch.no_grad():
        before = rebuilt(batch)["gaze"].clone()
        rebuilt.load_state_dict(model.state_dict())
        a, b = model(batch), rebuilt(batch)
    assert not torch.equal(before, a["gaze"])  # the comparison below is not vacuous
    for key in a:
        assert torch.equal(a[key], b[key]), key
    # create_model with every field overridden builds the same config
    assert create_model(name, **saved).config == model.config


def test_build_from_config_unknown_arch() -> None:
    with pytest.raises(ValueError, match="known architectures"):
        build_from_config({"arch": "Nope"})


def test_adapt_input_conv_keeps_rgb_response_with_zero_extra_channels() -> None:
    torch.manual_seed(2)
    conv = nn.Conv2d(3, 8, 7, stride=2, padding=3, bias=True)
    new = adapt_input_conv(conv, 6)
    assert (new.in_channels, new.stride, new.padding, new.kernel_size) == (6, (2, 2), (3, 3), (7, 7))
    x = torch.randn(2, 3, 20, 20)
    x6 = torch.cat([x, torch.zeros(2, 3, 20, 20)], dim=1)
    torch.testing.assert_close(new(x6), conv(x))
    # extra channels start as the mean RGB filter
    torch.testing.assert_close(new.weight[:, 4], conv.weight.mean(dim=1))


def test_adapt_input_conv_one_channel_is_grey_response() -> None:
    torch.manual_seed(3)
    conv = nn.Conv2d(3, 4, 3, padding=1, bias=False)
    new = adapt_input_conv(conv, 1)
    g = torch.randn(1, 1, 9, 9)
    torch.testing.assert_close(new(g), conv(g.expand(-1, 3, -1, -1)))


def test_adapt_input_conv_rejects_bad_channels() -> None:
    with pytest.raises(ValueError, match="in_chans"):
        adapt_input_conv(nn.Conv2d(3, 4, 3), 0)


def test_pretrained_none_and_local_file(tmp_path, caplog) -> None:
    torch.manual_seed(4)
    reference = torchvision.models.resnet18(weights=None)
    path = tmp_path / "r18.pth"
    torch.save(reference.state_dict(), path)
    with caplog.at_level(logging.INFO, logger="gtd.models.backbones"):
        feats = create_backbone("resnet18", pretrained=str(path), in_chans=1)
    assert "weights from file" in caplog.text
    torch.testing.assert_close(feats.layer3[0].conv1.weight, reference.layer3[0].conv1.weight)
    torch.testing.assert_close(feats.conv1.weight, reference.conv1.weight.sum(dim=1, keepdim=True))
    random = create_backbone("resnet18", pretrained="none")
    assert not torch.equal(random.layer3[0].conv1.weight, reference.layer3[0].conv1.weight)
    # a file without BatchNorm step counters (as torchvision's older weight files) loads too
    old_style = {k: v for k, v in reference.state_dict().items() if not k.endswith("num_batches_tracked")}
    old_style["layer1.0.bn1.running_var"] = torch.full((64,), 2.0)
    path_old = tmp_path / "r18_old.pth"
    torch.save(old_style, path_old)
    old = create_backbone("resnet18", pretrained=str(path_old))
    torch.testing.assert_close(old.layer1[0].bn1.running_var, torch.full((64,), 2.0))
    # a whole model picks the file up for its backbone
    model = create_model("gaze_headcrop_r18_96", pretrained=str(path))
    torch.testing.assert_close(model.backbone.layer4[1].conv2.weight, reference.layer4[1].conv2.weight)
    # a state_dict of an already adapted backbone loads too
    path6 = tmp_path / "r18_6ch.pth"
    six = create_backbone("resnet18", pretrained="none", in_chans=6)
    torch.save(six.state_dict(), path6)
    again = create_backbone("resnet18", pretrained=str(path6), in_chans=6)
    torch.testing.assert_close(again.conv1.weight, six.conv1.weight)


def test_pretrained_file_errors(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        create_backbone("resnet18", pretrained=str(tmp_path / "missing.pth"))
    r34 = tmp_path / "r34.pth"
    torch.save(torchvision.models.resnet34(weights=None).state_dict(), r34)
    with pytest.raises(ValueError, match="do not fit a torchvision resnet18"):
        create_backbone("resnet18", pretrained=str(r34))
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        create_backbone("resnet18", pretrained=str(junk))
    with pytest.raises(ValueError, match="unknown backbone"):
        create_backbone("vgg16")


def _offline(*args, **kwargs):
    raise urllib.error.URLError("no network in this test")


def test_imagenet_falls_back_with_warning_when_offline(monkeypatch, caplog) -> None:
    monkeypatch.setattr(torchvision.models.ResNet18_Weights, "get_state_dict", _offline)
    with caplog.at_level(logging.WARNING, logger="gtd.models.backbones"):
        feats = create_backbone("resnet18", pretrained="imagenet", in_chans=6)
    assert "could not fetch ImageNet weights" in caplog.text and "random initialisation" in caplog.text
    assert feats.conv1.in_channels == 6
    with pytest.raises(PretrainedWeightsError, match=r"ResNet18_Weights\.IMAGENET1K_V1"):
        create_backbone("resnet18", pretrained="imagenet", strict_pretrained=True)


def test_imagenet_weights_are_loaded_when_available(monkeypatch) -> None:
    torch.manual_seed(5)
    reference = torchvision.models.resnet18(weights=None).state_dict()
    monkeypatch.setattr(torchvision.models.ResNet18_Weights, "get_state_dict", lambda *a, **k: reference)
    feats = create_backbone("resnet18", pretrained="imagenet", in_chans=6)
    torch.testing.assert_close(feats.conv1.weight[:, :3], reference["conv1.weight"])
    torch.testing.assert_close(feats.layer2[1].bn2.running_mean, reference["layer2.1.bn2.running_mean"])


class _Payload:
    """Unpickled without weights_only, this runs code: it creates the file ``marker``."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _planted_cache(tmp_path):
    """A TORCH_HOME whose hub cache holds a crafted resnet18-f37072fd.pth; returns (home, marker)."""
    home = tmp_path / "torch_home"
    (home / "hub" / "checkpoints").mkdir(parents=True)
    marker = tmp_path / "payload_ran"
    planted = home / "hub" / "checkpoints" / "resnet18-f37072fd.pth"
    torch.save({"conv1.weight": _Payload(str(marker))}, planted)
    return home, marker


def test_a_planted_hub_cache_file_is_refused_and_runs_nothing(tmp_path, monkeypatch) -> None:
    home, marker = _planted_cache(tmp_path)
    monkeypatch.setenv("TORCH_HOME", str(home))
    monkeypatch.setattr(torch.hub, "_hub_dir", None)
    with pytest.raises(PretrainedWeightsError, match="SHA-256 .* does not start with f37072fd") as e:
        create_backbone("resnet18", pretrained="imagenet", strict_pretrained=True)
    assert "\n" not in str(e.value) and not marker.exists()
    # and read past the hash check, it would still run nothing: weights_only=True
    monkeypatch.setattr("gtd.models.backbones._check_hash", lambda path: None)
    with pytest.raises(PretrainedWeightsError, match="could not fetch"):
        create_backbone("resnet18", pretrained="imagenet", strict_pretrained=True)
    assert not marker.exists()


def test_train_with_a_planted_hub_cache_file_is_one_line(gfie_dataset, tmp_path) -> None:
    import os
    import subprocess
    import sys

    home, marker = _planted_cache(tmp_path)
    env = {**os.environ, "TORCH_HOME": str(home)}
    r = subprocess.run([sys.executable, "-m", "gtd", "-q", "train", "--root", str(gfie_dataset), "--out",
                        str(tmp_path / "run"), "--stage", "gaze", "--epochs", "1", "--pretrained", "imagenet",
                        "--threads", "1"], capture_output=True, text=True, timeout=600, check=False, env=env)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "f37072fd" in r.stderr and not marker.exists() and not (tmp_path / "run" / "last.pt").exists()


def test_missing_and_misshapen_inputs_are_named() -> None:
    model = create_model("gaze_posedepth_r18_96", pretrained="none").eval()
    batch = random_batch(model)
    with pytest.raises(ValueError, match=r"needs batch\['depth'\]"):
        model({k: v for k, v in batch.items() if k != "depth"})
    with pytest.raises(ValueError, match=r"keypoints.*\(\*, 13, 2\)"):
        model({**batch, "keypoints": torch.zeros(2, 17, 2)})


def test_posedepth_ignores_invalid_joints() -> None:
    torch.manual_seed(6)
    model = create_model("gaze_posedepth_r18_96", pretrained="none").eval()
    batch = random_batch(model)
    other = dict(batch)
    kp = batch["keypoints"].clone()
    kp[~batch["keypoints_valid"]] = float("nan")
    other["keypoints"] = kp
    changed = dict(batch)
    kp2 = batch["keypoints"].clone()
    kp2[:, 5] += 0.5  # joint 5 is valid in random_batch
    changed["keypoints"] = kp2
    with torch.no_grad():
        ref, nan_invalid, moved = model(batch)["gaze"], model(other)["gaze"], model(changed)["gaze"]
    torch.testing.assert_close(nan_invalid, ref)
    assert not torch.allclose(moved, ref)


def test_posedepth_mean_pooling_variant() -> None:
    model = create_model("gaze_posedepth_r18_96", pretrained="none", token_pooling="mean").eval()
    assert model.head[0].in_features == model.config.feature_dim
    with torch.no_grad():
        g = model(random_batch(model))["gaze"]
    torch.testing.assert_close(g.norm(dim=1), torch.ones(2))


def test_pipeline_fov_uses_predicted_or_oracle_gaze() -> None:
    torch.manual_seed(7)
    model = create_model("gtd_posedepth_r18_96", pretrained="none").eval()
    batch = random_batch(model)
    args = (batch["depth"], batch["eye_xyz"])
    cam = (batch["intrinsics"], batch["full_size"])
    with torch.no_grad():
        pred = model(batch)
        oracle = model(batch, oracle_gaze=True)
    torch.testing.assert_close(pred["fov"], fov_maps(*args, pred["gaze"], *cam, alpha=3.0))
    torch.testing.assert_close(oracle["fov"], fov_maps(*args, batch["gaze_vec"], *cam, alpha=3.0))
    torch.testing.assert_close(oracle["gaze"], pred["gaze"])
    assert not torch.allclose(oracle["fov"], pred["fov"])


def test_pipeline_heatmap_loss_reaches_gaze_module_only_without_oracle() -> None:
    torch.manual_seed(8)
    model = create_model("gtd_posedepth_r18_96", pretrained="none", heatmap_trains_gaze=True).train()
    batch = random_batch(model)
    model(batch)["heatmap"].pow(2).mean().backward()
    grad = model.gaze.head[-1].weight.grad
    assert grad is not None and grad.abs().sum() > 0
    # the stop-gradient variant: the gaze module learns from its own loss only
    cpu = create_model("gtd_posedepth_r18_96", pretrained="none", heatmap_trains_gaze=False).train()
    cpu(random_batch(cpu))["heatmap"].pow(2).mean().backward()
    assert cpu.gaze.head[-1].weight.grad is None and cpu.heatmap.encoder.conv1.weight.grad is not None
    model.zero_grad(set_to_none=True)
    model(batch, oracle_gaze=True)["heatmap"].pow(2).mean().backward()
    assert model.gaze.head[-1].weight.grad is None
    assert model.heatmap.encoder.conv1.weight.grad is not None


def test_pipeline_from_modules_and_multistage_loading() -> None:
    torch.manual_seed(9)
    gaze = create_model("gaze_posedepth_r18_96", pretrained="none")
    pipe = create_model("gtd_posedepth_r18_96", pretrained="none")
    pipe.gaze.load_state_dict(gaze.state_dict())  # multi-stage training: same architecture
    assert pipe.config.gaze == gaze.config
    heat = HeatmapEncoderDecoder(HeatmapEncoderDecoderConfig(
        backbone="resnet18", pretrained="none", image_size=gaze.config.image_size, heatmap_size=32))
    manual = GazeTargetPipeline(gaze, heat, fov_alpha=2.0)
    assert manual.config.fov_alpha == 2.0 and manual.config.heatmap.heatmap_size == 32
    assert manual.input_spec.joints == "upper"
    with pytest.raises(TypeError, match="gaze_module"):
        GazeTargetPipeline(heat, heat)


@pytest.mark.parametrize(("image_size", "heatmap_size"), [(64, 24), (64, 32), (96, 32), (96, 17)])
def test_heatmap_size_is_exact(image_size: int, heatmap_size: int) -> None:
    model = HeatmapEncoderDecoder(HeatmapEncoderDecoderConfig(
        backbone="resnet18", pretrained="none", image_size=image_size, heatmap_size=heatmap_size)).eval()
    s = image_size
    with torch.no_grad():
        out = model(torch.randn(1, 3, s, s), torch.zeros(1, 1, s, s), torch.rand(1, 2, s, s))
    assert out.shape == (1, 1, heatmap_size, heatmap_size)
    with pytest.raises(ValueError, match="fov must have shape"):
        model(torch.randn(1, 3, s, s), torch.zeros(1, 1, s, s), torch.rand(1, 1, s, s))


def test_native_heatmap_size_matches_gfie() -> None:
    assert native_heatmap_size(224) == 64  # 7x7 ResNet cells -> GFIE's 64x64 heatmap
    assert native_heatmap_size(96) == 32
    assert native_heatmap_size(64) == 24


def test_input_specs_describe_preprocessing() -> None:
    paper = create_model("gtd_posedepth_r18_96", pretrained="none").input_spec
    assert paper.joints == "upper" and paper.head_crop_size is None
    assert "head_crop" not in paper.inputs and {"keypoints", "depth", "image"} <= set(paper.inputs)
    base = create_model("gtd_headcrop_r18_96", pretrained="none").input_spec
    assert base.joints is None and base.head_crop_size == 96 and "keypoints" not in base.inputs
    full = create_model("gaze_posedepth_r18_96_full", pretrained="none").input_spec
    assert full.joints == "full" and full.heatmap_size is None


@pytest.mark.parametrize("mode", ["none", "add", "gate"])
def test_fov_prior_modes(mode: str) -> None:
    torch.manual_seed(0)
    model = create_model("gtd_posedepth_r18_96", pretrained="none", fov_prior=mode).eval()
    batch = random_batch(model, 2)
    with torch.no_grad():
        out = model(batch)
        bare = model.heatmap(batch["image"], batch["head_mask"], out["fov"])
    p = F.interpolate(out["fov"][:, 1:2], size=bare.shape[-2:], mode="area")
    expect = {"none": bare, "add": bare + p, "gate": 2.0 * p * torch.sigmoid(bare)}[mode]
    assert torch.allclose(out["heatmap"], expect, atol=1e-6)
    if mode == "gate":  # zero wherever the cone is zero: the gaze bounds the heatmap
        assert torch.all(out["heatmap"][p == 0] == 0) and bool((p == 0).any())
    assert build_from_config(dataclasses.asdict(model.config)).config.fov_prior == mode


def test_preset_priors_and_old_boolean_configs() -> None:
    assert create_model("gtd_posedepth_r18_96", pretrained="none").config.fov_prior == "gate"
    assert create_model("gtd_posedepth_r50", pretrained="none", image_size=64).config.fov_prior == "none"
    old = dataclasses.asdict(create_model("gtd_posedepth_r18_96", pretrained="none").config)
    assert build_from_config({**old, "fov_prior": True}).config.fov_prior == "add"
    assert build_from_config({**old, "fov_prior": False}).config.fov_prior == "none"


def test_resize_valid_area_averages_valid_pixels_only() -> None:
    from gtd.models.gaze import resize_valid_area

    d = torch.tensor([[[[1.0, 3.0, 0.0, 0.0], [5.0, 0.0, 0.0, 0.0], [2.0, 2.0, 4.0, 4.0], [2.0, 2.0, 4.0, 0.0]]]])
    out = resize_valid_area(d, 2)
    torch.testing.assert_close(out, torch.tensor([[[[3.0, 0.0], [2.0, 4.0]]]]))
    model = create_model("gaze_posedepth_r18_96", pretrained="none").eval()
    assert model.config.depth_size == 64 and model.config.image_size == 96
    with torch.no_grad():
        assert model(random_batch(model))["gaze"].shape == (2, 3)


@pytest.mark.parametrize("name", list_models())
def test_every_model_overfits_a_fixed_batch(name: str) -> None:
    """A few Adam steps on one fixed batch lower the training loss (the losses of gtd.train)."""
    from gtd.train import losses
    from gtd.train_config import TrainConfig, resolve

    torch.manual_seed(0)
    model = create_model(name, **small_overrides(name)).train()
    b = 2 if "_r50" in name else 4
    batch = random_batch(model, b, seed=1)
    if isinstance(model, GazeTargetPipeline):
        hm = model.input_spec.heatmap_size
        target = torch.zeros(b, 1, hm, hm)
        target[:, :, hm // 3, hm // 2] = 1.0
        batch["heatmap"] = F.avg_pool2d(target, 5, 1, 2) * 25  # a blob peaking at 1
    cfg, _ = resolve(TrainConfig(root="", out="", stage="full" if name.startswith("gtd_") else "gaze"))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    history = []
    for _ in range(8):
        loss = losses(model(batch), batch, cfg)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(loss.item())
    assert np.isfinite(history).all()
    assert min(history[-3:]) < 0.7 * history[0], history


def test_paper_pipeline_at_its_native_size_gives_64x64() -> None:
    """The paper's 224-px ResNet-50 pipeline, no resize anywhere: the GFIE decoder's own 64x64."""
    from gtd.presets import PRESETS

    model = create_model(PRESETS["paper"].models["posedepth"][1], pretrained="none").eval()
    assert model.config.heatmap.image_size == 224 and native_heatmap_size(224) == 64
    batch = random_batch(model, 1)
    with torch.no_grad():
        out = model(batch)
    assert out["heatmap"].shape == (1, 1, 64, 64) and out["fov"].shape == (1, 2, 224, 224)
    assert torch.isfinite(out["heatmap"]).all()
