"""One vocabulary for every command of both packages (docs/cli.md): every command's ``--help``
is walked and the shared flags must have the same names and meanings (help text, metavar,
choices, type); -q/-v work before and after the command word; the deprecated spellings still
parse, say so in one line, and are left out of ``--help``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

import gtd.models  # torchvision before any render in this process (see tests/conftest.py)
import gtd.train  # noqa: F401
from gfie import command
from gtd import cli as gtd_cli
from synthgaze import cli as synth_cli

GTD_COMMANDS = ("train", "evaluate", "visualize", "pose", "predict", "models")
SYNTH_COMMANDS = ("generate", "check", "preview")


def _gtd_parsers() -> dict[str, argparse.ArgumentParser]:
    top = gtd_cli.build_parser()
    (sub,) = [a for a in top._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _synth_parsers() -> dict[str, argparse.ArgumentParser]:
    return {"generate": synth_cli.build_generate_parser("synthgaze generate"),
            "check": synth_cli.build_check_parser("synthgaze check"),
            "preview": synth_cli.build_preview_parser("synthgaze preview")}


PARSERS = {**{f"gtd {k}": v for k, v in _gtd_parsers().items()},
           **{f"synthgaze {k}": v for k, v in _synth_parsers().items()}}


def _flag(name: str, flag: str) -> argparse.Action:
    for action in PARSERS[name]._actions:
        if flag in action.option_strings:
            return action
    raise AssertionError(f"{name} has no {flag}")


def _has(name: str, flag: str) -> bool:
    return any(flag in a.option_strings for a in PARSERS[name]._actions)


def test_every_command_is_walked_and_its_help_renders():
    assert set(PARSERS) == {f"gtd {c}" for c in GTD_COMMANDS} | {f"synthgaze {c}" for c in SYNTH_COMMANDS}
    for name, p in PARSERS.items():
        text = p.format_help()
        assert text.startswith("usage: ") and "-q, --quiet" in text and "-v, --verbose" in text, name


def _same(flags: dict[str, str], concept: str, prefix: str | None = None) -> None:
    """Every command of ``flags`` (command -> flag) spells ``concept`` with the same metavar,
    choices, type and action, and its help starts with ``prefix`` (default: the first one's help)."""
    actions = {name: _flag(name, flag) for name, flag in flags.items()}
    first = next(iter(actions.values()))
    for name, a in actions.items():
        assert (a.metavar, a.choices and tuple(a.choices), type(a).__name__ != "_StoreTrueAction") == (
            first.metavar, first.choices and tuple(first.choices), type(first).__name__ != "_StoreTrueAction"), \
            (concept, name)
        if a.type not in (None, Path) and first.type not in (None, Path):  # (a str or a Path: one meaning)
            assert a.type.__name__ == first.type.__name__, (concept, name)
        assert a.help.startswith(prefix if prefix is not None else first.help), (concept, name, a.help)


def test_the_dataset_is_root_everywhere():
    readers = ("gtd train", "gtd evaluate", "gtd visualize", "gtd pose", "synthgaze check", "synthgaze preview")
    _same({n: "--root" for n in readers}, "dataset", prefix=gtd_cli.ROOT_HELP)
    assert all(_flag(n, "--root").metavar == "DIR" for n in readers)
    for n in ("synthgaze check", "synthgaze preview"):  # ... and their positional DIR stays
        assert any(not a.option_strings and a.dest == "dir" for a in PARSERS[n]._actions)


def test_a_trained_model_is_predictor_everywhere():
    from gtd.predictors import PREDICTOR_HELP

    takers = ("gtd evaluate", "gtd visualize", "gtd predict")
    _same({n: "--predictor" for n in takers}, "trained model", prefix="RUN/model.pt (or RUN)")
    assert _flag("gtd evaluate", "--predictor").help == PREDICTOR_HELP
    assert _flag("gtd visualize", "--predictor").help.startswith(PREDICTOR_HELP)
    assert all(_flag(n, "--predictor").required for n in takers)
    # train --model is a registry name, its checkpoint --init-from
    assert _flag("gtd train", "--model").metavar == "NAME" and _flag("gtd train", "--init-from").metavar == "CKPT"


def test_the_keypoint_source_is_keypoints_everywhere():
    _same({"gtd train": "--keypoints", "gtd predict": "--keypoints"}, "key points", prefix=gtd_cli.KEYPOINTS_HELP)
    assert set(_flag("gtd train", "--keypoints").choices) == {"detected", "exact"}


def test_the_pose_model_flags_are_the_same_in_pose_and_predict():
    for flag in ("--estimator", "--pose-weights", "--pose-models", "--det-kind", "--channel-order"):
        _same({"gtd pose": flag, "gtd predict": flag}, flag)
        assert _flag("gtd pose", flag).help == _flag("gtd predict", flag).help, flag
    _same({"gtd pose": "--det-weights", "gtd predict": "--det-weights"}, "detector", prefix=gtd_cli.DET_WEIGHTS_HELP)


def test_device_is_one_grammar_everywhere():
    users = [n for n in PARSERS if n.startswith("gtd ") and n != "gtd models"]
    _same({n: "--device" for n in users}, "device", prefix=command.DEVICE_HELP)
    assert all(_flag(n, "--device").metavar == command.DEVICE_METAVAR for n in users)
    assert not any(_has(n, "--device") for n in PARSERS if n.startswith("synthgaze "))
    for n in users:
        p = PARSERS[n]
        for good in ("auto", "cpu", "cuda", "cuda:1", "CUDA:0"):
            a = _flag(n, "--device")
            assert a.type(good) == good.lower()
        with pytest.raises(argparse.ArgumentTypeError, match="use auto, cpu, cuda or cuda:N"):
            _flag(n, "--device").type("gpu")
        assert p is not None


def test_counts_have_one_name_per_kind_of_cap():
    _same({"gtd pose": "--max-frames", "gtd predict": "--max-frames"}, "frames", prefix=gtd_cli.MAX_FRAMES_HELP)
    caps = {"gtd evaluate": "--max-samples", "gtd visualize": "--max-samples", "gtd train": "--max-train"}
    _same(caps, "samples", prefix="a sample cap: ")
    assert _flag("gtd train", "--max-val").help.startswith("a sample cap: ")
    for n in ("gtd pose", "gtd predict", "gtd evaluate", "gtd visualize"):
        assert not (_has(n, "--max-frames") and _has(n, "--max-samples")), n


def test_every_command_that_writes_has_out_and_one_overwrite_rule():
    writers = ("gtd train", "gtd evaluate", "gtd visualize", "gtd pose", "gtd predict", "synthgaze generate",
               "synthgaze preview")
    _same({n: "--overwrite" for n in writers}, "overwrite", prefix=command.OVERWRITE_HELP)
    assert all(_has(n, "--out") or n == "gtd pose" for n in writers)  # pose writes into --root's extras
    assert not _has("synthgaze check", "--overwrite") and not _has("gtd models", "--overwrite")


@pytest.mark.parametrize("name", GTD_COMMANDS)
def test_gtd_quiet_and_verbose_before_or_after_the_command(name):
    required = {"train": ["--root", "d", "--out", "o"], "evaluate": ["--root", "d", "--predictor", "oracle"],
                "visualize": ["--root", "d", "--predictor", "oracle", "--out", "o"], "pose": ["--root", "d"],
                "predict": ["--predictor", "m", "--input", "i"], "models": []}[name]
    p = gtd_cli.build_parser()
    for argv in (["-q", name, *required], [name, *required, "-q"], [name, "-q", *required]):
        a = p.parse_args(argv)
        assert a.quiet is True and a.verbose is False, argv
    for argv in (["-v", name, *required], [name, *required, "--verbose"]):
        a = p.parse_args(argv)
        assert a.verbose is True and a.quiet is False, argv
    a = p.parse_args([name, *required])
    assert a.quiet is False and a.verbose is False


def test_gtd_quiet_and_verbose_together_is_one_line(capsys):
    assert gtd_cli.main(["models", "-q", "-v"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "exclude each other" in err[0], err


def test_gtd_train_quiet_after_the_arguments_runs(tmp_path, capsys):
    """`gtd train ... -q` used to be a usage error: now it gets as far as reading the dataset."""
    assert gtd_cli.main(["train", "--root", str(tmp_path / "none"), "--out", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments" not in err and str(tmp_path / "none") in err


def test_synthgaze_quiet_before_or_after_the_command(tmp_path, capsys):
    for argv in (["check", str(tmp_path), "-q"], ["-q", "check", str(tmp_path)], ["check", "--root", str(tmp_path),
                                                                                  "-v"]):
        assert synth_cli.main(argv, prog="synthgaze") == 2  # an empty folder: not GFIE, one line
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and "unrecognized" not in err[0] and str(tmp_path) in err[0], (argv, err)
    assert synth_cli.main(["-q", "chek", str(tmp_path)], prog="synthgaze") == 2
    assert "unknown command 'chek' (did you mean 'check'?)" in capsys.readouterr().err


def test_synthgaze_dir_and_root_are_one_folder(tmp_path, capsys):
    assert synth_cli.main(["check", str(tmp_path), "--root", str(tmp_path / "other")], prog="synthgaze") == 2
    assert "give the dataset folder once" in capsys.readouterr().err
    assert synth_cli.main(["preview"], prog="synthgaze") == 2
    assert "the dataset folder is required: DIR or --root DIR" in capsys.readouterr().err


@pytest.mark.parametrize("name, old, new, value, rest", [
    ("predict", "--model", "--predictor", "RUN/model.pt", ["--input", "i"]),
    ("predict", "--keypoints-key", "--keypoints", "exact", ["--predictor", "m", "--input", "i"]),
    ("pose", "--weights", "--pose-weights", "p.onnx", ["--root", "d"]),
])
def test_deprecated_spellings_parse_warn_once_and_are_hidden(name, old, new, value, rest, capsys):
    p = gtd_cli.build_parser()
    a = p.parse_args([name, old, value, *rest])
    b = p.parse_args([name, new, value, *rest])
    dest = new.lstrip("-").replace("-", "_")
    assert getattr(a, dest) == getattr(b, dest) == value
    err = capsys.readouterr().err.splitlines()
    note = f"{name}: note: {old} is deprecated and will stop working in the next release; use {new}"
    assert len(err) == 1 and err[0] in (f"python -m gtd {note}", f"gtd {note}"), err
    text = _gtd_parsers()[name].format_help()
    assert f"{old} " not in text.replace(f"{new} ", "") and new in text


def test_predict_refuses_a_reference_or_cone_predictor_in_one_line(tmp_path, capsys):
    for spec, msg in (("oracle", "is a reference predictor"), ("cone:RUN/model.pt", "without 'cone:'")):
        code = gtd_cli.main(["predict", "--predictor", spec, "--input", str(tmp_path), "--keypoints-from",
                             str(tmp_path), "--intrinsics", "100,100,80,45", "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err.splitlines()
        assert code == 2 and len(err) == 1 and msg in err[0], err
        assert not (tmp_path / "o").exists()


def test_the_predictor_grammar():
    from gtd.evaluate import REFERENCES
    from gtd.predictors import PredictorError, parse_predictor

    for name in REFERENCES:
        s = parse_predictor(name)
        assert (s.reference, s.checkpoint, s.heatmap) == (name, None, "model")
    s = parse_predictor("cone:RUN/model.pt")
    assert (s.reference, s.checkpoint, s.heatmap) == (None, "RUN/model.pt", "cone")
    s = parse_predictor("RUN")
    assert (s.reference, s.checkpoint, s.heatmap) == (None, "RUN", "model")
    for bad in ("", "cone:"):
        with pytest.raises(PredictorError):
            parse_predictor(bad)


def test_one_device_resolver():
    import torch

    from gtd.device import DeviceError, onnx_device, onnx_providers, torch_device

    assert torch_device("cpu") == torch.device("cpu")
    assert torch_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(DeviceError, match="is not a torch device"):
        torch_device("gpu")
    assert onnx_device("cpu") == "cpu" and onnx_device("cuda:1") == "cuda:1"
    assert onnx_device("auto", cuda_available=False) == "cpu"
    cpu_only = ["CPUExecutionProvider"]
    assert onnx_providers("cpu", cpu_only) == cpu_only
    assert onnx_providers("auto", cpu_only) == cpu_only
    with pytest.raises(DeviceError, match="onnxruntime-gpu"):
        onnx_providers("cuda", cpu_only)
    gpu = ["CUDAExecutionProvider", "CPUExecutionProvider"]
    assert onnx_providers("cuda", gpu) == gpu
    assert onnx_providers("cuda:2", gpu) == [("CUDAExecutionProvider", {"device_id": 2}), "CPUExecutionProvider"]


def test_keypoints_json_writes_the_format_of_docs_format_md():
    """A missed joint is [null, null, 0.0] (docs/format.md), a NaN confidence 0.0, never null."""
    from gtd.keypoints import keypoints_json

    kp = np.zeros((17, 3))
    kp[:, 0], kp[:, 1], kp[:, 2] = 10.12345, 20.98765, 0.123456
    kp[1] = [math.nan, math.nan, 0.0]
    kp[2] = [5.0, 6.0, math.nan]
    kp[3] = [math.nan, 7.0, 0.5]
    out = keypoints_json(kp)
    assert out[0] == [10.123, 20.988, 0.1235]
    assert out[1] == [None, None, 0.0] and out[2] == [5.0, 6.0, 0.0] and out[3] == [None, None, 0.5]
    doc = (Path(__file__).resolve().parents[1] / "docs" / "format.md").read_text(encoding="utf-8")
    assert "a missed joint is [null, null, 0.0]" in doc


def test_coco17_in_one_place():
    from gfie.skeleton import COCO17
    from gtd.keypoints import COCO17_FLIP, COCO17_NAMES, FACE, NUM_JOINTS

    assert COCO17_NAMES == COCO17 and NUM_JOINTS == 17 and FACE == (0, 1, 2, 3, 4)
    assert COCO17_FLIP == (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)
    assert all(COCO17_NAMES[COCO17_FLIP[j]].replace("right", "left") == n.replace("right", "left")
               for j, n in enumerate(COCO17_NAMES))


def test_help_of_every_command_through_main(capsys):
    for name in GTD_COMMANDS:
        with pytest.raises(SystemExit) as e:
            gtd_cli.main([name, "--help"])
        assert e.value.code == 0 and capsys.readouterr().out.startswith("usage: ")
    for name in SYNTH_COMMANDS:
        assert synth_cli.main([name, "--help"], prog="synthgaze") == 0
        assert capsys.readouterr().out.startswith(f"usage: synthgaze {name} ")
