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

from gfie.atomic import atomic_write, write_csv

# the `gtd` console script, or `python -m gtd` (whose sys.argv[0] is gtd/__main__.py)
PROG = "gtd" if os.path.basename(sys.argv[0]) == "gtd" else "python -m gtd"


def _add_train(sub: argparse._SubParsersAction) -> None:
    from gtd.presets import BATCHNORM_MODES, KEYPOINT_SOURCES, PRESETS, SCHEDULES, VARIANTS

    p = sub.add_parser("train", help="train a gaze module or the full pipeline",
                       description="Train on a GFIE-layout folder (synthgaze's output or the real GFIE). "
                                   "Rerunning the same command resumes an interrupted run, exactly.")
    p.add_argument("--root", required=True, help="dataset folder (GFIE layout)")
    p.add_argument("--out", required=True, help="run folder: last.pt, model.pt, metrics.csv, curves.png")
    p.add_argument("--stage", default="full", choices=("gaze", "full"),
                   help="gaze: the gaze module alone (cosine loss); full: the whole pipeline (default)")
    p.add_argument("--variant", default="", choices=VARIANTS,
                   help="gaze module: upper-body pose + depth (paper), 17-joint pose + depth (ablation), "
                        "or GFIE's head-crop baseline (default posedepth, or --init-from's)")
    p.add_argument("--preset", default="", choices=tuple(PRESETS),
                   help="; ".join(f"{k}: {v.description}" for k, v in PRESETS.items())
                        + " (default cpu). With --init-from it sets the optimisation only")
    p.add_argument("--model", default="", help="registry name overriding stage/variant/preset (see 'models')")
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
    p.add_argument("--keypoints", default="", choices=KEYPOINT_SOURCES,
                   help="which 2D key points to read from the extras (default: detected, the detector-like "
                        "ones or a pose estimator's)")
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
    p.add_argument("--max-train", type=int, default=0, help="train on at most this many rows (0 = all)")
    p.add_argument("--max-val", type=int, default=0, help="validate on at most this many rows (0 = all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-workers", type=int, default=0, help="data-loader processes")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1, ...")
    p.add_argument("--overwrite", action="store_true", help="start afresh in a non-empty --out")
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
    p = sub.add_parser("evaluate", help="score a checkpoint or a reference predictor with GFIE's protocol",
                       description="GFIE's evaluation protocol: argmax of the heatmap, window retrieval "
                                   "on the full-resolution depth, 3D distance, angle, AUC, 2D distance.")
    p.add_argument("--root", required=True, help="dataset folder (GFIE layout)")
    p.add_argument("--split", default="test", help="train, valid or test (default test)")
    p.add_argument("--predictor", required=True,
                   help="RUN/model.pt (or RUN); a reference: oracle, center, random, cone (the true "
                        "gaze's field-of-view cone as the heatmap), kp-mlp (an MLP on the 2D key points, "
                        "fitted on the training split, with its cone), kp-mlp-3d (the same MLP on the gaze "
                        "module's pose inputs: 2D key points, 3D joints, eye ray); or cone:RUN/model.pt (a model's "
                        "gaze with its cone instead of its heatmap)")
    p.add_argument("--out", default="", help="write the summary JSON here (default: print only)")
    p.add_argument("--json", action="store_true",
                   help="print the summary as one JSON line (what --out writes) instead of a table")
    p.add_argument("--per-sample", default="", metavar="CSV", help="also write one row per sample")
    p.add_argument("--report", default="", metavar="DIR",
                   help="also write a report folder: index.html with histograms, metrics by distance, "
                        "gaze yaw, activity and persons, and the worst cases (see gtd.report)")
    p.add_argument("--max-samples", type=int, default=0, help="evaluate the first N rows only (0 = all)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--num-workers", type=int, default=0)
    p.add_argument("--seed", type=int, default=0, help="seed of the random predictor")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    p.add_argument("--device", default="auto")


def _add_pose(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pose", help="2D COCO-17 key points for real frames (BlazePose or RTMPose)",
                       description="Run a top-down pose estimator (BlazePose through LiteRT, or an RTMPose "
                                   "ONNX model) on every annotated person of a "
                                   "GFIE-layout folder and write extras/{split}/scene{N}/{FFFF}.json "
                                   "(persons[i].keypoints_2d_detected). Rerunning the same command resumes. "
                                   "With --compare (synthgaze folders), score it against the exact key "
                                   "points instead and write nothing into the folder.")
    p.add_argument("--root", required=True, help="dataset folder (GFIE layout)")
    p.add_argument("--estimator", default=None, choices=("blazepose", "rtmpose"),
                   help="blazepose (LiteRT; its files from bash scripts/setup.sh pose) or rtmpose (needs "
                        "--weights); default: rtmpose with --weights, else blazepose")
    p.add_argument("--weights", default="", metavar="POSE.onnx",
                   help="RTMPose COCO-17 ONNX file (e.g. RTMPose-m body7 256x192; see README)")
    p.add_argument("--pose-models", default="", metavar="DIR",
                   help="folder of BlazePose's model files (default $SYNTHGAZE_MODELS, else "
                        "~/.cache/synthgaze/blazepose)")
    p.add_argument("--det-weights", default="", metavar="DET.onnx",
                   help="person detector ONNX file (rtmlib's YOLOX/RTMDet, NMS inside); default: the "
                        "person box is the head box's body prior")
    p.add_argument("--det-kind", default="yolox", choices=("yolox", "rtmdet", "blazepose"),
                   help="the detector's input normalisation: yolox (raw pixels, default) or rtmdet; or "
                        "blazepose: BlazePose's own detector (no --det-weights)")
    p.add_argument("--split", default="", help="train, valid or test (default: every split present)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"),
                   help="ONNX Runtime device; cuda needs onnxruntime-gpu")
    p.add_argument("--channel-order", default="rgb", choices=("rgb", "bgr"),
                   help="colour order fed to RTMPose: rgb (as trained, default) or bgr (as rtmlib feeds it)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace keypoints_2d_detected that other models (or synthgaze) wrote")
    p.add_argument("--compare", action="store_true",
                   help="score against the exact key points (synthgaze folders): found rate, PCK@0.05, pixel "
                        "error, left/right flips and the confidence's visible-vs-occluded AUC")
    p.add_argument("--report", default="pose_compare.json", metavar="JSON",
                   help="where --compare writes its report (default pose_compare.json)")
    p.add_argument("--max-frames", type=int, default=0, help="only the first N frames (0 = all)")
    p.add_argument("--threads", type=int, default=0, help="ONNX Runtime threads (0 = its default)")


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="3D gaze targets from your own RGB-D frames (no annotations)",
                       description="Run a pipeline checkpoint on raw RGB-D frames: key points (the pose "
                                   "stage, or --keypoints-from), a head box and the 3D eye from the face key "
                                   "points and the depth, the gaze, the heatmap and the 3D target retrieved "
                                   "from the estimated eye. Writes OUT/{frame}.json (and OUT/{frame}.jpg with "
                                   "--vis, faces blurred). Rerunning the same command resumes.")
    p.add_argument("--model", required=True, help="RUN/model.pt (or RUN) of a pose+depth pipeline (--stage full)")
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
    p.add_argument("--estimator", default=None, choices=("blazepose", "rtmpose"),
                   help="the pose stage: blazepose (LiteRT, with its own person detector) or rtmpose (needs "
                        "--pose-weights); default: rtmpose with --pose-weights, else blazepose")
    p.add_argument("--pose-weights", default="", metavar="POSE.onnx", help="RTMPose COCO-17 ONNX file")
    p.add_argument("--pose-models", default="", metavar="DIR",
                   help="folder of BlazePose's model files (default $SYNTHGAZE_MODELS, else "
                        "~/.cache/synthgaze/blazepose)")
    p.add_argument("--det-weights", default="", metavar="DET.onnx",
                   help="person detector ONNX file (rtmlib's YOLOX/RTMDet); default: BlazePose's detector "
                        "with --estimator blazepose, else the whole frame is one person")
    p.add_argument("--det-kind", default="yolox", choices=("yolox", "rtmdet", "blazepose"))
    p.add_argument("--channel-order", default="rgb", choices=("rgb", "bgr"), help="colour order fed to RTMPose")
    p.add_argument("--keypoints-from", default="", metavar="DIR",
                   help="read key points in the extras layout instead of running the pose model: "
                        "DIR/extras/{split}/scene{N}/{FFFF}.json (GFIE folders) or DIR/NAME.json (pairs)")
    p.add_argument("--keypoints-key", default="detected", choices=("detected", "exact"),
                   help="with --keypoints-from: keypoints_2d_detected (default) or synthgaze's exact keypoints_2d")
    p.add_argument("--split", default="", help="GFIE folders: train, valid or test (default: all present)")
    p.add_argument("--out", default="predictions", help="output folder (default ./predictions)")
    p.add_argument("--vis", action="store_true", help="also write a picture per frame (faces blurred)")
    p.add_argument("--save-heatmaps", action="store_true", help="also write OUT/{frame}.heatmaps.npy (P, Hm, Hm)")
    p.add_argument("--max-frames", type=int, default=0, help="only the first N frames (0 = all)")
    p.add_argument("--device", default="auto",
                   help="auto (the GPU when torch finds one, and ONNX Runtime's CUDA provider when "
                        "onnxruntime-gpu offers it), cpu, or cuda (both on the GPU)")
    p.add_argument("--threads", type=int, default=0, help="CPU threads (0 = default)")
    p.add_argument("--overwrite", action="store_true", help="recompute frames already written, or other settings")


def _add_visualize(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("visualize", help="draw predictions in the paper's four-panel figure",
                       description="Per chosen sample: the depth input, the normalised skeleton, the "
                                   "blurred scene with the heatmap and 2D targets, and the point cloud "
                                   "with the true (red) and predicted (blue) gaze rays (off-screen "
                                   "OpenGL); plus a contact sheet and, with --ply, PLY files.")
    p.add_argument("--root", required=True, help="dataset folder (GFIE layout)")
    p.add_argument("--split", default="test", help="train, valid or test (default test)")
    p.add_argument("--predictor", required=True,
                   help="RUN/model.pt (or RUN) of a full pipeline, or one of: oracle, center, random")
    p.add_argument("--out", required=True, help="output folder (written whole; a previous one is replaced)")
    p.add_argument("--n", type=int, default=16, help="number of samples to draw (default 16)")
    p.add_argument("--select", default="worst", choices=("worst", "best", "random"),
                   help="which samples: worst or best by --by, or random with --seed (default worst)")
    p.add_argument("--by", default="dist_3d",
                   choices=("dist_3d", "angle_deg", "dist_2d", "auc", "gaze_angle_deg"),
                   help="metric that ranks the samples (default dist_3d)")
    p.add_argument("--ply", action="store_true",
                   help="also write each sample's coloured point cloud and gaze rays as PLY files")
    p.add_argument("--max-samples", type=int, default=0, help="choose among the first N rows only (0 = all)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--num-workers", type=int, default=0)
    p.add_argument("--seed", type=int, default=0, help="seed of --select random and of the random predictor")
    p.add_argument("--gl", default=None, choices=("auto", "egl", "osmesa"),
                   help="OpenGL platform of the point-cloud view (default: as the generator chooses)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    p.add_argument("--device", default="auto")


class UsageError(Exception):
    """Bad command-line input; the message is the whole explanation."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise :class:`UsageError` (main prints them as one line)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: error: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Privacy-preserving 3D gaze target detection "
                                     "(upper-body pose + depth) on GFIE-layout datasets.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings only, no progress bars")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train(sub)
    _add_evaluate(sub)
    _add_visualize(sub)
    _add_pose(sub)
    _add_predict(sub)
    sub.add_parser("models", help="list the registered models")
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
    from gtd.train import TrainConfig, train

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
    import torch

    from gtd.checkpoint import data_config_of, model_from_checkpoint, read_checkpoint
    from gtd.data import DataConfig, GFIEDataset
    from gtd.evaluate import REFERENCES, evaluate_baseline, evaluate_model, summarize
    from gtd.outputs import check_output_file
    from gtd.train import parse_device

    if a.max_samples < 0 or a.batch_size < 1 or a.num_workers < 0 or a.threads < 0:
        raise ValueError("--max-samples, --num-workers and --threads must be >= 0, --batch-size >= 1")
    for flag, path in (("--out", a.out), ("--per-sample", a.per_sample)):
        if path:
            check_output_file(path, flag)  # before the evaluation, not after it
    device = parse_device(a.device)
    if a.threads:
        torch.set_num_threads(a.threads)
    report = None
    if a.report:
        from gtd.report import ReportBuilder

        report = ReportBuilder(a.report, command=getattr(a, "command_line", "unknown"))  # checks the folder now
    hook = report.on_sample if report is not None else None
    if a.predictor in REFERENCES:
        kp = "detected" if a.predictor.startswith("kp-mlp") else None
        ds = GFIEDataset(a.root, a.split, DataConfig(keypoints=kp, head_crop_size=None), train=False)
        train_ds = (GFIEDataset(a.root, "train", DataConfig(keypoints=kp, head_crop_size=None), train=False)
                    if a.predictor.startswith("kp-mlp") else None)
        for d in (ds, train_ds):
            if d is not None:
                d.preflight(progress=not a.quiet)
        rows = evaluate_baseline(a.predictor, ds, seed=a.seed, max_samples=a.max_samples,
                                 progress=not a.quiet, train_ds=train_ds, on_sample=hook)
        info = {"predictor": a.predictor}
    else:
        cone = a.predictor.startswith("cone:")
        ckpt = read_checkpoint(a.predictor[5:] if cone else a.predictor)
        model = model_from_checkpoint(ckpt)
        model.to(device)
        data_cfg = data_config_of(ckpt)
        ds = GFIEDataset(a.root, a.split, data_cfg, train=False)
        ds.preflight(progress=not a.quiet)
        rows = evaluate_model(model, ds, ckpt["kind"], batch_size=a.batch_size, num_workers=a.num_workers,
                              max_samples=a.max_samples, progress=not a.quiet, device=device,
                              heatmap="cone" if cone else "model", on_sample=hook)
        info = {"predictor": ("cone:" if cone else "") + ckpt["path"], "model": ckpt.get("model_name"),
                "kind": ckpt["kind"], "epoch": ckpt.get("epoch")}
    summary = {**summarize(rows, intervals=True), **info, "split": a.split, "root": str(a.root)}
    if a.out:
        atomic_write(a.out, json.dumps(summary, indent=2) + "\n")
    if a.per_sample:
        write_csv(a.per_sample, rows)
    if report is not None:
        report.write(rows, summary, ds, progress=not a.quiet)
    if a.json:
        print(json.dumps(summary))
    else:
        from gtd.evaluate import summary_table

        print(summary_table(summary))
    return 0


def _run_pose(a: argparse.Namespace) -> int:
    from gtd.estimators import build_detector, build_estimator
    from gtd.pose import run_pose
    from gtd.pose_compare import compare_pose, compare_text, report_json

    if a.max_frames < 0 or a.threads < 0:
        raise ValueError("--max-frames and --threads must be >= 0")
    if a.compare:
        from gtd.outputs import check_output_file

        check_output_file(a.report, "--report")  # before the comparison, not after it
    pose = build_estimator(a.estimator, a.weights, a.pose_models, device=a.device, channel_order=a.channel_order,
                           threads=a.threads)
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

    cfg = PredictConfig(model=a.model, input=a.input, out=a.out, intrinsics=a.intrinsics, depth=a.depth,
                        depth_scale=a.depth_scale, keypoints_from=a.keypoints_from, keypoints_key=a.keypoints_key,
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
                  device=a.device, platform=a.gl, progress=not a.quiet)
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
    except UsageError as e:
        print(f"{tag}{e} (see --help)", file=sys.stderr)
        return 2
    a.command_line = f"{PROG} {shlex.join(sys.argv[1:] if argv is None else argv)}"  # (report stamps)
    level = logging.DEBUG if a.verbose else (logging.WARNING if a.quiet or rank else logging.INFO)
    logging.basicConfig(level=level, format=f"{tag}%(levelname)s %(name)s: %(message)s")
    from gfie.errors import DatasetError
    from gtd.checkpoint import CheckpointError
    from gtd.train import TrainError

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
