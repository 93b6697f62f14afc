"""``python -m gtd train|evaluate|visualize|pose|predict|models``: thin entry points (parse, build, run)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import signal
import sys
import threading
from typing import NoReturn

from gfie.atomic import atomic_write
from gfie.command import (
    EXIT_USAGE,
    Parser,
    UsageError,
    add_deprecated_alias,
    add_device,
    add_overwrite,
    add_verbosity,
    check_verbosity,
    error_line,
)

# the `gtd` console script, or `python -m gtd` (whose sys.argv[0] is gtd/__main__.py)
PROG = "gtd" if os.path.basename(sys.argv[0]) == "gtd" else "python -m gtd"


# The shared vocabulary of gtd's commands (docs/cli.md): one flag, one help text per concept.
ROOT_HELP = "dataset folder (GFIE layout)"
KEYPOINTS_HELP = ("which 2D key points to read from the extras: detected (keypoints_2d_detected, the "
                  "detector-like ones or a pose estimator's) or exact (synthgaze's keypoints_2d)")
MAX_FRAMES_HELP = "a frame cap: only the first N frames (0 = all)"
MAX_SAMPLES_HELP = "a sample cap: {what} (0 = all)"
ESTIMATOR_HELP = ("the pose stage: blazepose (LiteRT, its files from bash scripts/setup.sh pose) or rtmpose "
                  "(needs --pose-weights); default: rtmpose with --pose-weights, else blazepose")
POSE_WEIGHTS_HELP = "RTMPose COCO-17 ONNX file (e.g. RTMPose-m body7 256x192; see README)"
POSE_MODELS_HELP = ("folder of BlazePose's model files (default $SYNTHGAZE_MODELS, else "
                    "~/.cache/synthgaze/blazepose)")
DET_WEIGHTS_HELP = "person detector ONNX file (rtmlib's YOLOX/RTMDet, NMS inside)"
DET_KIND_HELP = ("the detector's input normalisation: yolox (raw pixels, default) or rtmdet; or blazepose: "
                 "BlazePose's own detector (no --det-weights)")
CHANNEL_ORDER_HELP = "colour order fed to RTMPose: rgb (as trained, default) or bgr (as rtmlib feeds it)"
_ONNX_DEVICE = ("ONNX Runtime (its CUDA provider needs onnxruntime-gpu); BlazePose's LiteRT models run on "
                "the CPU")


def _command(sub: argparse._SubParsersAction, name: str, **kwargs) -> argparse.ArgumentParser:
    """A command's parser, with -q/-v accepted after the command word too."""
    p = sub.add_parser(name, **kwargs)
    add_verbosity(p, sub=True)
    return p


def _add_root(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", required=True, metavar="DIR", help=ROOT_HELP)


def _add_predictor(p: argparse.ArgumentParser, pipeline: bool = False, note: str = "") -> None:
    from gtd.predictors import PREDICTOR_HELP, PREDICTOR_METAVAR

    text = PREDICTOR_HELP + (f"; {note}" if note else "")
    if pipeline:  # predict: a checkpoint of the whole pipeline (--model: its old spelling)
        add_deprecated_alias(p, "--predictor", "--model", required=True, metavar=PREDICTOR_METAVAR,
                             help="RUN/model.pt (or RUN) of a pose+depth pipeline (--stage full): predict runs "
                                  "a trained pipeline, not a reference or cone: predictor")
    else:
        p.add_argument("--predictor", required=True, metavar=PREDICTOR_METAVAR, help=text)


def _add_keypoints(p: argparse.ArgumentParser, default: str, note: str, choices=("detected", "exact"),
                   old: tuple[str, ...] = ()) -> None:
    add_deprecated_alias(p, "--keypoints", *old, default=default, choices=tuple(choices),
                         help=f"{KEYPOINTS_HELP} ({note})")


def _add_max_frames(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-frames", type=int, default=0, metavar="N", help=MAX_FRAMES_HELP)


def _add_max_samples(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--max-samples", type=int, default=0, metavar="N", help=MAX_SAMPLES_HELP.format(what=what))


def _add_pose_model(p: argparse.ArgumentParser, deprecated_weights: bool = False) -> None:
    """The pose model's flags, the same in pose and predict (pose's --weights: the old spelling)."""
    from gtd.estimators import DETECTOR_KINDS, ESTIMATORS

    p.add_argument("--estimator", default=None, choices=ESTIMATORS, help=ESTIMATOR_HELP)
    add_deprecated_alias(p, "--pose-weights", *(("--weights",) if deprecated_weights else ()), default="",
                         metavar="POSE.onnx", help=POSE_WEIGHTS_HELP)
    p.add_argument("--pose-models", default="", metavar="DIR", help=POSE_MODELS_HELP)
    p.add_argument("--det-weights", default="", metavar="DET.onnx",
                   help=DET_WEIGHTS_HELP + ("; default: the person box is the head box's body prior"
                                            if deprecated_weights else
                                            "; default: BlazePose's detector with --estimator blazepose, else "
                                            "the whole frame is one person"))
    p.add_argument("--det-kind", default="yolox", choices=DETECTOR_KINDS, help=DET_KIND_HELP)
    p.add_argument("--channel-order", default="rgb", choices=("rgb", "bgr"), help=CHANNEL_ORDER_HELP)


def _add_train(sub: argparse._SubParsersAction) -> None:
    from gtd.presets import BATCHNORM_MODES, KEYPOINT_SOURCES, PRESETS, SCHEDULES, VARIANTS

    p = _command(sub, "train", help="train a gaze module or the full pipeline",
                     description="Train on a GFIE-layout folder (synthgaze's output or the real GFIE). "
                                 "Rerunning the same command resumes an interrupted run, exactly.")
    _add_root(p)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="run folder: last.pt, model.pt, metrics.csv, curves.png")
    p.add_argument("--stage", default="full", choices=("gaze", "full"),
                   help="gaze: the gaze module alone (cosine loss); full: the whole pipeline (default)")
    p.add_argument("--variant", default="", choices=VARIANTS,
                   help="gaze module: upper-body pose + depth (paper), 17-joint pose + depth (ablation), "
                        "or GFIE's head-crop baseline (default posedepth, or --init-from's)")
    p.add_argument("--preset", default="", choices=tuple(PRESETS),
                   help="; ".join(f"{k}: {v.description}" for k, v in PRESETS.items())
                        + " (default cpu). With --init-from it sets the optimisation only")
    p.add_argument("--model", default="", metavar="NAME",
                   help="registry name overriding stage/variant/preset (see 'models'); a checkpoint to start "
                        "from is --init-from")
    p.add_argument("--init-from", default="", metavar="CKPT",
                   help="start from a checkpoint: a gaze-stage one for the multi-stage regime, "
                        "a full one to fine-tune (e.g. synthgaze -> GFIE; its architecture and data "
                        "configuration are kept); none = end-to-end")
    p.add_argument("--epochs", type=int, default=0, help="default: the preset's")
    p.add_argument("--batch-size", type=int, default=0,
                   help="the global batch: under torchrun, all processes together (each takes batch-size / "
                        "processes of it, so the same flags train the same schedule on any process count); "
                        "default: the preset's")
    p.add_argument("--lr", type=float, default=0.0, help="peak learning rate (default: the preset's)")
    p.add_argument("--schedule", default="", choices=SCHEDULES, help="learning-rate schedule (default: the preset's)")
    p.add_argument("--weight-decay", type=float, default=-1.0, help="default: the preset's (1e-4)")
    p.add_argument("--w-heat", type=float, default=-1.0, help="heatmap MSE weight (default: the preset's, 10000)")
    p.add_argument("--w-gaze", type=float, default=-1.0, help="cosine gaze loss weight (default: the preset's, 10)")
    p.add_argument("--pretrained", default="",
                   help="backbone weights: imagenet (torchvision's; an error if they cannot be loaded), "
                        "none (random initialisation) or a .pth file; default: the preset's")
    _add_keypoints(p, default="", choices=KEYPOINT_SOURCES, note="default: detected, or --init-from's")
    p.add_argument("--no-blur", action="store_true",
                   help="do not blur the head in the scene image (ablation)")
    p.add_argument("--no-augment", action="store_true", help="no crop/flip/colour/head-box augmentation")
    p.add_argument("--dropout", type=float, default=-1.0, metavar="P",
                   help="dropout probability of every dropout layer while training, e.g. 0 for none (a "
                        "training choice; the model keeps its architecture); default: the model's (0.1)")
    p.add_argument("--batchnorm", default="batch", choices=BATCHNORM_MODES,
                   help="what BatchNorm normalises with while training: batch (default; under torchrun "
                        "each process's own part of the batch), sync (the global batch: SyncBatchNorm, "
                        "torchrun on GPUs only), frozen (the running statistics, not updated; the same on "
                        "every process)")
    p.add_argument("--heatmap-grad", default="", choices=("on", "off"),
                   help="on: the heatmap loss reaches the gaze module through the FoV maps (the paper's "
                        "end-to-end coupling); off: a stop-gradient, the gaze module learns from its cosine "
                        "loss only (default: the model's; paper on, cpu off)")
    p.add_argument("--amp", default="off", choices=("off", "bf16", "fp16"),
                   help="mixed-precision training step (bf16 on recent GPUs; fp16 uses a loss scaler); "
                        "validation stays in float32 (default off)")
    p.add_argument("--channels-last", action="store_true",
                   help="NHWC memory layout for the convolutions (faster with AMP on recent GPUs)")
    p.add_argument("--max-train", type=int, default=0, metavar="N",
                   help="a sample cap: train on at most N rows (persons) (0 = all)")
    p.add_argument("--max-val", type=int, default=0, metavar="N",
                   help="a sample cap: validate on at most N rows (persons) (0 = all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-workers", type=int, default=0, help="data-loader processes")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    add_device(p)
    add_overwrite(p, "train: start afresh in --out, deleting the run there (rerunning without it resumes)")
    p.add_argument("--keep", default="best", choices=("best", "last", "all"),
                   help="checkpoints the run folder keeps: best (default) last.pt (to resume) and model.pt "
                        "(best validation score); last: last.pt only (the last epoch's weights: evaluate "
                        "RUN/last.pt or RUN); all: also each epoch's weights as RUN/epochNNN.pt")
    p.add_argument("--snapshots", action="store_true", help="deprecated: --keep all")
    p.add_argument("--max-steps", type=int, default=0, metavar="N",
                   help="stop after N optimiser steps in all, for a quick smoke run: the epoch it stops in "
                        "is validated and saved (the schedule stays that of --epochs; a resume may change "
                        "N); 0 = no limit")
    p.add_argument("--log", default="csv", choices=("csv", "tensorboard"),
                   help="csv (default): metrics.csv and curves.png; tensorboard: also TensorBoard event "
                        "files in RUN/tensorboard (needs: pip install 'synthgaze[tensorboard]')")
    p.add_argument("--patience", type=int, default=0, metavar="P",
                   help="early stopping: end the run after P epochs without a better validation score "
                        "(--epochs is then the cap; the schedule still spans --epochs; 0 = off)")


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "evaluate", help="score a checkpoint or a reference predictor with GFIE's protocol",
                     description="GFIE's evaluation protocol: argmax of the heatmap, window retrieval "
                                 "on the full-resolution depth, 3D distance, angle, AUC, 2D distance.")
    _add_root(p)
    p.add_argument("--split", default="test", help="train, valid or test (default test)")
    _add_predictor(p)
    p.add_argument("--out", default="", metavar="JSON", help="write the summary JSON here (default: print only)")
    p.add_argument("--json", action="store_true",
                   help="print the summary as one JSON line (what --out writes) instead of a table")
    p.add_argument("--per-sample", default="", metavar="CSV", help="also write one row per sample")
    p.add_argument("--report", default="", metavar="DIR",
                   help="also write a report folder: index.html with histograms, metrics by distance, "
                        "gaze yaw, activity and persons, and the worst cases (see gtd.report)")
    _add_max_samples(p, "evaluate the first N rows (persons) only")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--num-workers", type=int, default=0)
    p.add_argument("--seed", type=int, default=0, help="seed of the random predictor")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    add_device(p)
    add_overwrite(p, "evaluate: --out, --per-sample and --report")


def _add_pose(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "pose", help="2D COCO-17 key points for real frames (BlazePose or RTMPose)",
                     description="Run a top-down pose estimator (BlazePose through LiteRT, or an RTMPose "
                                 "ONNX model) on every annotated person of a "
                                 "GFIE-layout folder and write extras/{split}/scene{N}/{FFFF}.json "
                                 "(persons[i].keypoints_2d_detected). Rerunning the same command resumes. "
                                 "With --compare (synthgaze folders), score it against the exact key "
                                 "points instead and write nothing into the folder.")
    _add_root(p)
    _add_pose_model(p, deprecated_weights=True)
    p.add_argument("--split", default="", help="train, valid or test (default: every split present)")
    add_device(p, default="cpu", note=_ONNX_DEVICE)
    add_overwrite(p, "pose: keypoints_2d_detected that other models (or synthgaze) wrote, and --compare's "
                     "--report")
    p.add_argument("--compare", action="store_true",
                   help="score against the exact key points (synthgaze folders): found rate, PCK@0.05, pixel "
                        "error, left/right flips and the confidence's visible-vs-occluded AUC")
    p.add_argument("--report", default="pose_compare.json", metavar="JSON",
                   help="where --compare writes its report (default pose_compare.json)")
    _add_max_frames(p)
    p.add_argument("--threads", type=int, default=0, help="ONNX Runtime threads (0 = its default)")


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "predict", help="3D gaze targets from your own RGB-D frames (no annotations)",
                     description="Run a pipeline checkpoint on raw RGB-D frames: key points (the pose "
                                 "stage, or --keypoints-from), a head box and the 3D eye from the face key "
                                 "points and the depth, the gaze, the heatmap and the 3D target retrieved "
                                 "from the estimated eye. Writes OUT/{frame}.json (and OUT/{frame}.jpg with "
                                 "--vis, faces blurred). Rerunning the same command resumes.")
    _add_predictor(p, pipeline=True)
    p.add_argument("--input", required=True,
                   help="an RGB image (depth beside it: NAME.npy, NAME_depth.npy or NAME_depth.png), a folder "
                        "of such pairs, or a GFIE/synthgaze folder (annotations are not read)")
    p.add_argument("--depth", default="", help="the depth of a single --input image (.npy float metres or integer "
                                               "units, or 16-bit PNG: see --depth-scale)")
    p.add_argument("--intrinsics", default="", metavar="fx,fy,cx,cy|FILE",
                   help="pinhole intrinsics of the RGB frame in pixels, or a CameraKinect.npy file "
                        "(default: the GFIE folder's CameraKinect.npy)")
    p.add_argument("--depth-scale", type=float, default=0.001,
                   help="metres per unit of integer depth, a 16-bit PNG or an integer .npy (default 0.001: "
                        "millimetres); a float .npy is metres")
    _add_pose_model(p)
    p.add_argument("--keypoints-from", default="", metavar="DIR",
                   help="read key points in the extras layout instead of running the pose model: "
                        "DIR/extras/{split}/scene{N}/{FFFF}.json (GFIE folders) or DIR/NAME.json (pairs)")
    _add_keypoints(p, default="detected", note="with --keypoints-from; default detected", old=("--keypoints-key",))
    p.add_argument("--split", default="", help="GFIE folders: train, valid or test (default: all present)")
    p.add_argument("--out", default="predictions", metavar="DIR", help="output folder (default ./predictions)")
    p.add_argument("--vis", action="store_true", help="also write a picture per frame (faces blurred)")
    p.add_argument("--save-heatmaps", action="store_true", help="also write OUT/{frame}.heatmaps.npy (P, Hm, Hm)")
    _add_max_frames(p)
    add_device(p, note="the pipeline on torch, and RTMPose / a detector on " + _ONNX_DEVICE)
    p.add_argument("--threads", type=int, default=0, help="CPU threads (0 = default)")
    add_overwrite(p, "predict: recompute frames already written, or with other settings (rerunning without "
                     "it resumes)")


def _add_visualize(sub: argparse._SubParsersAction) -> None:
    p = _command(sub, "visualize", help="draw predictions in the paper's four-panel figure",
                     description="Per chosen sample: the depth input, the normalised skeleton, the "
                                 "blurred scene with the heatmap and 2D targets, and the point cloud "
                                 "with the true (red) and predicted (blue) gaze rays (off-screen "
                                 "OpenGL); plus a contact sheet and, with --ply, PLY files.")
    _add_root(p)
    p.add_argument("--split", default="test", help="train, valid or test (default test)")
    _add_predictor(p, note="a gaze-stage checkpoint only as cone:RUN/model.pt (it draws no heatmap of its own)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder (written whole; a previous one is replaced with --overwrite)")
    p.add_argument("--n", type=int, default=16, help="number of samples to draw (default 16)")
    p.add_argument("--select", default="worst", choices=("worst", "best", "random"),
                   help="which samples: worst or best by --by, or random with --seed (default worst)")
    p.add_argument("--by", default="dist_3d",
                   choices=("dist_3d", "angle_deg", "dist_2d", "auc", "gaze_angle_deg"),
                   help="metric that ranks the samples (default dist_3d)")
    p.add_argument("--ply", action="store_true",
                   help="also write each sample's coloured point cloud and gaze rays as PLY files")
    _add_max_samples(p, "choose among the first N rows (persons) only")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--num-workers", type=int, default=0)
    p.add_argument("--seed", type=int, default=0, help="seed of --select random and of the random predictor")
    p.add_argument("--gl", default=None, choices=("auto", "egl", "osmesa"),
                   help="OpenGL platform of the point-cloud view (default: as the generator chooses)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    add_device(p)
    add_overwrite(p, "visualize: a previous --out of visualize")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog=PROG, description="Privacy-preserving 3D gaze target detection "
                                    "(upper-body pose + depth) on GFIE-layout datasets.")
    add_verbosity(parser)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train(sub)
    _add_evaluate(sub)
    _add_visualize(sub)
    _add_pose(sub)
    _add_predict(sub)
    _command(sub, "models", help="list the registered models")
    return parser


class _Terminated(KeyboardInterrupt):
    """SIGTERM while training (torchrun stopping the others when one process failed, a scheduler's
    stop): handled like Ctrl-C, so that no half-written temporary file stays behind."""


def _raise_terminated(signum: int, frame: object) -> NoReturn:
    raise _Terminated()


def _run_train(a: argparse.Namespace) -> int:
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return _run_train_inner(a)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _run_train_inner(a: argparse.Namespace) -> int:
    from gtd.train import train
    from gtd.train_config import TrainConfig

    cfg = TrainConfig(root=a.root, out=a.out, stage=a.stage, variant=a.variant, preset=a.preset,
                      model=a.model, epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, schedule=a.schedule,
                      weight_decay=a.weight_decay, w_heat=a.w_heat, w_gaze=a.w_gaze, seed=a.seed,
                      num_workers=a.num_workers, init_from=a.init_from, pretrained=a.pretrained,
                      blur_head=False if a.no_blur else None,
                      heatmap_grad={"on": True, "off": False}.get(a.heatmap_grad), augment=not a.no_augment, keypoints=a.keypoints,
                      max_train=a.max_train, max_val=a.max_val, threads=a.threads, device=a.device,
                      keep="all" if a.snapshots else a.keep, max_steps=a.max_steps, log=a.log, amp=a.amp, channels_last=a.channels_last,
                      dropout=a.dropout, batchnorm=a.batchnorm, patience=a.patience)
    if a.snapshots and _torchrun_rank() in (None, 0):
        print(f"{PROG} train: --snapshots is deprecated; use --keep all", file=sys.stderr)
    res = train(cfg, overwrite=a.overwrite, progress=not a.quiet)
    last = res["history"][-1] if res["history"] else {}
    shown = {k: round(v, 4) for k, v in last.items() if k.startswith("val_")}
    if _torchrun_rank() in (None, 0):
        kept = "last.pt" if res["config"].keep == "last" else "model.pt"
        print(f"trained {res['config'].model} -> {res['out']}/{kept}; last epoch validation: {shown}")
    return 0


def _run_evaluate(a: argparse.Namespace) -> int:
    from gtd.evaluate_run import EvaluateConfig, run_evaluate

    cfg = EvaluateConfig(root=a.root, predictor=a.predictor, split=a.split, out=a.out, per_sample=a.per_sample,
                         report=a.report, max_samples=a.max_samples, batch_size=a.batch_size,
                         num_workers=a.num_workers, seed=a.seed, threads=a.threads, device=a.device,
                         overwrite=a.overwrite, command_line=getattr(a, "command_line", "unknown"))
    summary = run_evaluate(cfg, progress=not a.quiet)
    if a.json:
        print(json.dumps(summary))
    else:
        from gtd.evaluate import summary_table

        print(summary_table(summary))
    return 0


def _run_pose(a: argparse.Namespace) -> int:
    from gfie.command import refuse_existing
    from gtd.estimators import build_detector, build_estimator
    from gtd.pose import run_pose
    from gtd.pose_compare import compare_pose, compare_text, report_json

    if a.max_frames < 0 or a.threads < 0:
        raise ValueError("--max-frames and --threads must be >= 0")
    if a.compare:
        from gtd.outputs import check_output_file

        check_output_file(a.report, "--report")  # before the comparison, not after it
        refuse_existing(a.report, "--report", a.overwrite)
    pose = build_estimator(a.estimator, a.pose_weights, a.pose_models, device=a.device, channel_order=a.channel_order,
                           threads=a.threads, weights_flag="--pose-weights")
    det = build_detector(a.det_kind, a.det_weights, a.pose_models, device=a.device, threads=a.threads)
    if a.compare:
        report = compare_pose(a.root, pose, det, split=a.split or None, max_frames=a.max_frames,
                              progress=not a.quiet)
        atomic_write(a.report, report_json(report))
        print(compare_text(report))
        print(f"report written to {a.report}")
        return 0
    counts = run_pose(a.root, pose, det, split=a.split or None, overwrite=a.overwrite, max_frames=a.max_frames,
                      progress=not a.quiet)
    print(json.dumps(counts))
    return 0


def _run_predict(a: argparse.Namespace) -> int:
    from gtd.predict import PredictConfig, run_predict

    cfg = PredictConfig(predictor=a.predictor, input=a.input, out=a.out, intrinsics=a.intrinsics, depth=a.depth,
                        depth_scale=a.depth_scale, keypoints_from=a.keypoints_from, keypoints=a.keypoints,
                        pose_weights=a.pose_weights, det_weights=a.det_weights, det_kind=a.det_kind,
                        estimator=a.estimator, pose_models=a.pose_models,
                        channel_order=a.channel_order, split=a.split, vis=a.vis, save_heatmaps=a.save_heatmaps,
                        max_frames=a.max_frames, device=a.device, threads=a.threads)
    counts = run_predict(cfg, overwrite=a.overwrite, progress=not a.quiet)
    print(json.dumps(counts))
    return 0


def _run_visualize(a: argparse.Namespace) -> int:
    import torch

    from gtd.visualize import visualize

    if a.threads:
        torch.set_num_threads(a.threads)
    m = visualize(a.root, a.split, a.predictor, a.out, n=a.n, select=a.select, by=a.by, ply=a.ply,
                  max_samples=a.max_samples, seed=a.seed, batch_size=a.batch_size, num_workers=a.num_workers,
                  device=a.device, platform=a.gl, progress=not a.quiet, overwrite=a.overwrite)
    print(f"wrote {len(m['samples'])} figures and contact_sheet.png to {a.out} "
          f"({a.select} {len(m['samples'])} of {m['n_evaluated']} rows by {a.by})")
    return 0


def _torchrun_rank() -> int | None:
    """This process's rank when torchrun started it, else None (from the environment: no torch import)."""
    if "TORCHELASTIC_RUN_ID" not in os.environ:
        return None
    try:
        return int(os.environ.get("RANK", "0"))
    except ValueError:
        return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    rank = _torchrun_rank()
    tag = f"[rank {rank}] " if rank else ""  # under torchrun, every rank but 0 says who it is
    try:
        a = parser.parse_args(argv)
        check_verbosity(a)
    except UsageError as e:
        print(f"{tag}{error_line(e.prog or PROG, str(e))}", file=sys.stderr)
        return EXIT_USAGE
    a.command_line = f"{PROG} {shlex.join(sys.argv[1:] if argv is None else argv)}"  # (report stamps)
    level = logging.DEBUG if a.verbose else (logging.WARNING if a.quiet or rank else logging.INFO)
    logging.basicConfig(level=level, format=f"{tag}%(levelname)s %(name)s: %(message)s")
    from gfie.errors import DatasetError
    from gtd.checkpoint import CheckpointError
    from gtd.train_config import TrainError

    if rank is not None and a.command != "train":
        print(f"{tag}{PROG} {a.command}: error: only train runs under torchrun (data-parallel); run "
              f"{PROG} {a.command} as one process", file=sys.stderr)
        return 2
    try:
        if a.command == "train":
            return _run_train(a)
        if a.command == "evaluate":
            return _run_evaluate(a)
        if a.command == "visualize":
            return _run_visualize(a)
        if a.command == "pose":
            return _run_pose(a)
        if a.command == "predict":
            return _run_predict(a)
        from gtd.models import list_models

        print("\n".join(list_models()))
        return 0
    except (TrainError, DatasetError, CheckpointError, ValueError, OSError) as e:
        print(f"{tag}{PROG} {a.command}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        how = "terminated" if isinstance(e, _Terminated) else "interrupted"
        print(f"{tag}{PROG} {a.command}: {how}; rerun the same command to resume", file=sys.stderr)
        return 143 if isinstance(e, _Terminated) else 130
    except RuntimeError as e:  # torch.distributed's errors (DistError) are RuntimeErrors; others propagate
        import torch.distributed as dist

        if not (dist.is_available() and isinstance(e, dist.DistError)):
            raise
        print(f"{tag}{PROG} {a.command}: error: another process of the run stopped or cannot be reached "
              f"({type(e).__name__}: {' '.join(str(e).split())[:200]}); rerun the same command to resume",
              file=sys.stderr)
        return 1
