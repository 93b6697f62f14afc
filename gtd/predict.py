"""Raw RGB-D frames -> persons, eyes, gaze and 3D gaze targets, with no annotations and no face kept.

One frame's way (``python -m gtd predict``):

1. **Key points** (COCO-17 ``[u, v, conf]``, frame pixels): the pose stage
   (:class:`gtd.blazepose.BlazePose` on the ROIs of BlazePose's detector by default, or
   :class:`gtd.pose.RTMPose` on each person box: a detector's, or the whole frame as one
   person; see :mod:`gtd.estimators`), or read from files in the extras layout (``--keypoints-from``).
2. **Head box and eye** (:func:`gtd.person.estimate_person`), from the face key points and the depth
   alone; every rule and fall-back is written there.
3. **Model inputs** by :func:`gtd.data.frame_inputs` and :func:`gtd.data.scene_image`, the
   functions that make the training samples, configured by the checkpoint's
   ``data_config``; the head box of every person found is blurred in the scene image.
4. **Gaze and heatmap** from the pipeline checkpoint; the **3D target** by GFIE's window
   retrieval (:func:`gtd.retrieval.retrieve_target`) from the *estimated* eye.

Privacy by construction: the RGB frame reaches only the pose stage and the face-blurred
scene image. The only pictures written (``--vis``) are made from a copy of the frame that is
Gaussian-blurred inside every head box found (grown by :data:`VIS_BLUR_GROW`), and nothing
is drawn inside a head box. A face that the pose stage does not find (no face key point)
is not blurred: the promise covers the persons the pose stage finds. Head-crop pipelines,
whose gaze module reads the unblurred face, are refused.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from tqdm import tqdm

from gfie.atomic import atomic_open, atomic_write, creatable_problem
from gfie.camera import read_intrinsics
from gfie.errors import DatasetError
from gfie.extras import KEYPOINT_KEYS, extras_numbers, person_keypoints, read_extras
from gfie.integrity import file_digest
from gfie.readers import read_image, read_json
from gtd import transforms as T
from gtd.data import DataConfig, decode_rgb, decode_scale, frame_inputs, scene_image
from gtd.device import onnx_device, torch_device
from gtd.keypoints import keypoints_json
from gtd.person import PersonEstimate, estimate_person
from gtd.predict_vis import VIS_JPEG_QUALITY, draw_vis
from gtd.predictors import check_predictor, load_predictor
from gtd.retrieval import argmax_cell, retrieve_target
from gtd.rgbd_frames import (
    FrameSpec,
    PredictError,
    check_sizes,
    find_frames,
    parse_intrinsics,
    read_frame_depth,
)

log = logging.getLogger(__name__)

RUN_FILE = "predict_run.json"


# ---------------------------------------------------------------------------------------
# Model, retrieval, output


def load_pipeline(predictor: str | os.PathLike, device: torch.device) -> tuple[torch.nn.Module, DataConfig, dict]:
    """The pipeline model of a ``--predictor`` checkpoint and its data configuration (blur forced on).

    Raises:
        PredictorError: a reference predictor or ``cone:`` (:func:`gtd.predictors.load_predictor`).
        PredictError: not a pipeline (``kind != "full"``), or a head-crop pipeline.
        CheckpointError: not a readable checkpoint.
    """
    from gtd.checkpoint import data_config_of

    resolved = load_predictor(str(predictor), need="pipeline")
    ckpt = resolved.ckpt
    if ckpt["kind"] != "full":
        raise PredictError(f"{ckpt['path']} is a {ckpt['kind']!r} checkpoint (a gaze module alone); predict needs "
                           f"a whole pipeline: train with --stage full")
    cfg = dataclasses.asdict(data_config_of(ckpt))
    if cfg.get("head_crop_size") is not None:
        raise PredictError(f"{ckpt['path']} is a head-crop pipeline: its gaze module reads the unblurred face, "
                           f"and predict runs only the privacy-preserving pose models (train --variant posedepth)")
    if not cfg.get("blur_head", True):
        log.warning("%s was trained without the head blur; predict blurs the head boxes anyway", ckpt["path"])
    cfg["blur_head"] = True
    model = resolved.model.to(device).eval()
    return model, DataConfig(**cfg), ckpt


def _geometry(size: tuple[int, int], intrinsics: np.ndarray, est: PersonEstimate, others: list[np.ndarray],
              with_keypoints: bool) -> T.Geometry:
    zero2, zero3 = np.zeros(2), np.zeros(3)
    return T.Geometry(size=size, intrinsics=np.asarray(intrinsics, dtype=np.float64), head_box=est.head_box,
                      eye_uv=est.eye_uv, target_uv=zero2, eye_xyz=est.eye_xyz, target_xyz=zero3,
                      keypoints=est.keypoints if with_keypoints else None,
                      other_boxes=np.array(others, dtype=np.float64).reshape(-1, 4))


def _r(values: Any, nd: int = 4) -> list[float] | None:
    if values is None:
        return None
    return [round(float(v), nd) for v in np.asarray(values, dtype=np.float64).reshape(-1)]


@torch.no_grad()
def predict_frame(model: torch.nn.Module, cfg: DataConfig, scene_bgr: np.ndarray, depth: np.ndarray,
                  intrinsics: np.ndarray, estimates: list[PersonEstimate], device: torch.device
                  ) -> tuple[list[dict[str, Any]], np.ndarray]:
    """Gaze, heatmap and retrieved target of each accepted person of one frame.

    Args:
        scene_bgr: the frame's BGR pixels for the scene image (decoded as the training
            samples are, maybe at a reduced scale). depth: (H, W) full-resolution metres.
        intrinsics: (4,) of the full-resolution frame. estimates: every person found
            (rejected ones are blurred in the scene image, not predicted).

    Returns:
        (one dict per accepted person, in order: ``gaze`` (3,) unit, ``heatmap_argmax_uv``
        (2,) px, ``target_uv`` (2,) px of the retrieved pixel, ``target_xyz`` (3,) m,
        ``direction`` (3,) unit ``normalize(target - eye)``, ``target_depth_valid``,
        ``heatmap_peak``; heatmaps (P, Hm, Hm) float32).
    """
    h, w = depth.shape
    boxes = [e.head_box for e in estimates]
    accepted = [i for i, e in enumerate(estimates) if e.reason is None]
    hm_size = cfg.heatmap_size
    if not accepted:
        return [], np.zeros((0, hm_size, hm_size), np.float32)
    base = scene_image(scene_bgr, cfg.image_size)  # (S, S, 3) unblurred; blurred per person below
    samples = []
    for i in accepted:
        others = [b for j, b in enumerate(boxes) if j != i and b is not None]
        g = _geometry((w, h), intrinsics, estimates[i], others, cfg.keypoints is not None)
        samples.append(frame_inputs(base.copy(), depth, g, cfg))
    batch = {k: torch.stack([s[k] for s in samples]).to(device) for k in samples[0]}
    out = model(batch)
    gaze = out["gaze"].float().cpu().numpy().astype(np.float64)  # (P, 3)
    heat = out["heatmap"][:, 0].float().cpu().numpy()  # (P, Hm, Hm)
    results = []
    for n, i in enumerate(accepted):
        r = retrieve_target(heat[n], depth, intrinsics, estimates[i].eye_xyz, gaze[n])
        row, col = argmax_cell(heat[n])
        results.append({"gaze": gaze[n] / np.linalg.norm(gaze[n]),
                        "heatmap_argmax_uv": np.array([col * w / heat.shape[2], row * h / heat.shape[1]]),
                        "target_uv": r["uv"], "target_xyz": r["point"], "direction": r["direction"],
                        "target_depth_valid": bool(r["valid"]), "heatmap_peak": float(heat[n].max())})
    return results, heat.astype(np.float32)


def confidence(heatmap_peak: float, est: PersonEstimate) -> float:
    """A ranking score in [0, 1] (not a calibrated probability): the heatmap's peak clipped to
    [0, 1] (the training target peaks at 1), times the mean confidence of the face key points
    the eye came from, halved when the eye's depth came from a fall-back (not the eyes)."""
    return float(np.clip(heatmap_peak, 0.0, 1.0) * est.face_score * (1.0 if est.eye_depth_source == "eyes" else 0.5))


def person_json(est: PersonEstimate, res: dict[str, Any] | None) -> dict[str, Any]:
    """The JSON record of one person (``res`` None for a rejected one)."""
    d: dict[str, Any] = {"source_index": est.source_index, "keypoints": keypoints_json(est.keypoints),
                         "person_box": _r(est.person_box, 2),
                         "head_box": _r(est.head_box, 2), "head_box_source": est.head_box_source,
                         "eye_uv": _r(est.eye_uv, 2), "eye_uv_source": est.eye_uv_source}
    if res is None:
        d["rejected"] = est.reason
        return d
    d.update({"eye_xyz": _r(est.eye_xyz), "eye_depth_source": est.eye_depth_source,
              "gaze": _r(res["gaze"]), "heatmap_argmax_uv": _r(res["heatmap_argmax_uv"], 2),
              "target_uv": _r(res["target_uv"], 2), "target_xyz": _r(res["target_xyz"]),
              "direction": _r(res["direction"]), "target_depth_valid": res["target_depth_valid"],
              "heatmap_peak": round(res["heatmap_peak"], 4), "confidence": round(confidence(res["heatmap_peak"], est), 4)})
    return d


# ---------------------------------------------------------------------------------------
# The run


@dataclass
class PredictConfig:
    """Settings of a predict run (recorded in ``OUT/predict_run.json``; a rerun with the same
    settings resumes)."""

    predictor: str  # --predictor: RUN/model.pt (or RUN) of a pipeline (gtd.predictors)
    input: str
    out: str
    intrinsics: str = ""
    depth: str = ""
    depth_scale: float = 0.001
    keypoints_from: str = ""
    keypoints: str = "detected"  # with keypoints_from: which key points (KEYPOINT_KEYS)
    pose_weights: str = ""
    det_weights: str = ""
    det_kind: str = "yolox"
    estimator: str | None = None  # None: rtmpose with pose_weights, else blazepose
    pose_models: str = ""  # BlazePose's model folder ("" = gtd.blazepose.models_dir())
    channel_order: str = "rgb"
    split: str = ""
    vis: bool = False
    save_heatmaps: bool = False
    max_frames: int = 0
    device: str = "auto"
    threads: int = 0


def _read_keypoints(path: Path, key: str) -> tuple[list[np.ndarray], list[np.ndarray | None], list[int]]:
    """Every person of an extras-layout file that has ``key``: key points, pose boxes, indices."""
    try:
        ex = read_extras(path)
    except DatasetError as e:
        raise PredictError(str(e)) from None
    persons = ex.get("persons")
    if not isinstance(persons, list):
        raise PredictError(f"{path} has no persons list (expected the extras layout, docs/format.md)")
    kps, boxes, index = [], [], []
    for i, p in enumerate(persons):
        if isinstance(p, dict) and key in p:
            try:
                kps.append(person_keypoints(ex, i, key, where=str(path)))
            except DatasetError as e:
                raise PredictError(str(e)) from None
            pb = p.get("pose_box")
            try:
                boxes.append(extras_numbers(pb, 4, f"{path}: pose_box of person {i}") if pb is not None else None)
            except DatasetError as e:
                raise PredictError(str(e)) from None
            index.append(i)
    return kps, boxes, index


def check_out(out: Path, frames: list[FrameSpec], camera: Path | None, sources: list[str]) -> None:
    """Check ``--out`` before any work: a folder that can be written, apart from every input.

    ``out`` may not be, contain or lie inside an input folder of ``sources`` (``--input``,
    ``--keypoints-from``), nor contain any input file: the predictions (``{name}.json``,
    ``{name}.jpg``) would be written among them, and ``--overwrite`` replace them.

    Raises:
        PredictError: one line naming the clash or why ``out`` cannot be written.
    """
    if out.exists() and not out.is_dir():
        raise PredictError(f"--out {out} exists and is not a folder")
    o = out.resolve()
    for src in map(Path, sources):
        r = src.resolve()
        if src.is_dir() and (o == r or r in o.parents or o in r.parents):
            where = "is" if o == r else ("lies inside" if r in o.parents else "contains")
            raise PredictError(f"--out {out} {where} the input folder {src}: the predictions would be written "
                               "among its files; give a separate --out folder")
    # (a folder's files lie in the folders checked above; a single frame's may lie anywhere)
    single = frames if len(frames) == 1 else []
    inputs = [p for fr in single for p in (fr.rgb, fr.depth, fr.keypoints) if p is not None]
    for p in [*inputs, *([camera] if camera is not None else [])]:
        if o in p.resolve().parents:
            raise PredictError(f"--out {out} contains the input file {p}: give a separate --out folder")
    if out.is_dir():
        if not os.access(out, os.W_OK | os.X_OK):
            raise PredictError(f"--out {out} is not writable")
    else:
        problem = creatable_problem(out)
        if problem:
            raise PredictError(f"cannot create --out {out}: {problem}")


def run_predict(cfg: PredictConfig, overwrite: bool = False, progress: bool = True) -> dict[str, Any]:
    """Predict on every frame of ``cfg.input`` and write ``OUT/{name}.json`` (+ ``.jpg`` with
    ``vis``, ``.heatmaps.npy`` with ``save_heatmaps``); returns counts and the frames/s.

    Raises:
        PredictError, DatasetError, CheckpointError, PoseError: bad input (one line each).
    """
    import time

    check_predictor(cfg.predictor, need="pipeline")  # a reference or cone: predictor, before any work
    if cfg.depth_scale <= 0 or not math.isfinite(cfg.depth_scale):
        raise PredictError(f"--depth-scale must be > 0 (metres per depth unit), got {cfg.depth_scale}")
    if cfg.max_frames < 0:
        raise PredictError("--max-frames must be >= 0")
    if cfg.keypoints not in KEYPOINT_KEYS:
        raise PredictError(f"--keypoints must be one of {sorted(KEYPOINT_KEYS)}, got {cfg.keypoints!r}")
    if cfg.keypoints_from and (cfg.pose_weights or cfg.estimator):
        raise PredictError("give --estimator/--pose-weights (the pose stage) or --keypoints-from, not both")
    frames, camera = find_frames(cfg.input, cfg.depth or None, cfg.keypoints_from or None, cfg.split or None)
    check_out(Path(cfg.out), frames, camera, [p for p in (cfg.input, cfg.keypoints_from) if p])
    if cfg.max_frames:
        frames = frames[:cfg.max_frames]
    check_sizes(frames)
    read_frame_depth(frames[0].depth, cfg.depth_scale)  # a depth in the wrong unit: refused before --out is made
    # every key-point file read (and checked) before --out is made; they are small
    given = ([_read_keypoints(fr.keypoints, KEYPOINT_KEYS[cfg.keypoints]) for fr in frames]
             if cfg.keypoints_from else [None] * len(frames))
    if cfg.intrinsics:
        intrinsics = parse_intrinsics(cfg.intrinsics)
    elif camera is not None:
        intrinsics = read_intrinsics(camera)
    else:
        raise PredictError("missing intrinsics: pass --intrinsics fx,fy,cx,cy (pixels of the RGB frame) or a "
                           "CameraKinect.npy file")
    device = torch_device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    model, data_cfg, ckpt = load_pipeline(cfg.predictor, device)
    pose = det = None
    if not cfg.keypoints_from:
        from gtd.estimators import build_detector, build_estimator, default_estimator

        name = cfg.estimator or default_estimator(cfg.pose_weights)
        onnx = name == "rtmpose" or bool(cfg.det_weights)
        ort_device = onnx_device(cfg.device) if onnx and device.type == "cuda" else "cpu"
        pose = build_estimator(name, cfg.pose_weights, cfg.pose_models, device=ort_device,
                               channel_order=cfg.channel_order, threads=cfg.threads, weights_flag="--pose-weights")
        kind = "blazepose" if name == "blazepose" and not cfg.det_weights else cfg.det_kind
        det = build_detector(kind, cfg.det_weights, cfg.pose_models, device=ort_device, threads=cfg.threads)
    elif cfg.det_weights:
        raise PredictError("--det-weights needs the pose stage (with --keypoints-from the persons come from the files)")

    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise PredictError(f"--out {out} exists and is not a folder")
    record = {"model": str(Path(ckpt["path"]).resolve()), "model_sha256": file_digest(ckpt["path"])["sha256"][:16],
              "input": str(Path(cfg.input).resolve()), "intrinsics": [float(v) for v in intrinsics],
              "depth_scale": cfg.depth_scale,
              "keypoints_from": str(Path(cfg.keypoints_from).resolve()) if cfg.keypoints_from else None,
              "keypoints_key": cfg.keypoints,
              "estimator": type(pose).__name__ if pose is not None else None,
              "pose_weights": file_digest(pose.path)["sha256"][:16] if pose is not None else None,
              "det_weights": file_digest(det.path)["sha256"][:16] if det is not None else None,
              "det_kind": det.kind if det is not None else None, "channel_order": cfg.channel_order,
              "vis": cfg.vis, "save_heatmaps": cfg.save_heatmaps}
    run_file = out / RUN_FILE
    if run_file.is_file() and not overwrite:
        try:
            old = read_json(run_file, what="run record")
        except DatasetError:
            old = None
        if old != record:
            diff = sorted(k for k in record if not isinstance(old, dict) or old.get(k) != record[k])
            raise PredictError(f"--out {out} holds predictions made with other settings ({', '.join(diff)}); use "
                               f"another --out or --overwrite")
    elif out.is_dir() and any(out.iterdir()) and not run_file.is_file() and not overwrite:
        raise PredictError(f"--out {out} is not empty and holds no predictions; use another folder or --overwrite")
    atomic_write(run_file, json.dumps(record, indent=2) + "\n")

    counts = {"frames": len(frames), "written": 0, "skipped": 0, "persons": 0, "rejected": 0}
    t0, busy = time.perf_counter(), 0.0
    for fr, frame_keypoints in tqdm(zip(frames, given, strict=True), total=len(frames), desc="predict",
                                    unit="frame", disable=not progress):
        dest = out / f"{fr.name}.json"
        if dest.is_file() and not overwrite:
            counts["skipped"] += 1
            continue
        t1 = time.perf_counter()
        depth = read_frame_depth(fr.depth, cfg.depth_scale)
        h, w = depth.shape
        bgr = None
        if pose is not None or cfg.vis:
            try:
                bgr = read_image(fr.rgb, cv2.IMREAD_COLOR)
            except DatasetError as e:
                raise PredictError(str(e)) from None
            if bgr.shape[:2] != (h, w):
                raise PredictError(f"{fr.rgb} is {bgr.shape[1]}x{bgr.shape[0]} but its depth {fr.depth} is {w}x{h}: "
                                   f"register the depth to the colour frame first")
        scale = decode_scale(w, h, data_cfg)
        if bgr is not None and scale == 1:
            scene_bgr = bgr
        else:
            try:
                scene_bgr = decode_rgb(fr.rgb, scale)
            except DatasetError as e:
                raise PredictError(str(e)) from None
            want = (-(-h // scale), -(-w // scale))
            if scene_bgr.shape[:2] != want:
                raise PredictError(f"{fr.rgb} is {scene_bgr.shape[1] * scale}x{scene_bgr.shape[0] * scale} but its "
                                   f"depth {fr.depth} is {w}x{h}: register the depth to the colour frame first")
        if pose is not None:
            from gtd.estimators import detect_and_estimate

            kps, pboxes = detect_and_estimate(pose, det, bgr)
            index = list(range(len(kps)))
        else:
            kps, pboxes, index = frame_keypoints
        estimates = [estimate_person(kp, depth, intrinsics, data_cfg.keypoint_min_conf, pb, n)
                     for kp, pb, n in zip(kps, pboxes, index, strict=True)]
        results, heat = predict_frame(model, data_cfg, scene_bgr, depth, intrinsics, estimates, device)
        it = iter(results)
        per = [next(it) if e.reason is None else None for e in estimates]
        doc = {"frame": fr.name, "rgb": str(fr.rgb), "depth": str(fr.depth), "image_size": [w, h],
               "intrinsics": [float(v) for v in intrinsics],
               "persons": [person_json(e, r) for e, r in zip(estimates, per, strict=True) if r is not None],
               "rejected": [person_json(e, None) for e in estimates if e.reason is not None]}
        if cfg.save_heatmaps:
            with atomic_open(out / f"{fr.name}.heatmaps.npy") as f:
                np.save(f, heat, allow_pickle=False)
        if cfg.vis:
            pic = draw_vis(bgr, estimates, per, data_cfg.keypoint_min_conf)
            ok, buf = cv2.imencode(".jpg", pic, [cv2.IMWRITE_JPEG_QUALITY, VIS_JPEG_QUALITY])
            if not ok:
                raise PredictError(f"OpenCV could not encode the picture of {fr.name}")
            atomic_write(out / f"{fr.name}.jpg", buf.tobytes())
        atomic_write(dest, json.dumps(doc, allow_nan=False) + "\n")  # last: the frame is done once it exists
        busy += time.perf_counter() - t1
        counts["written"] += 1
        counts["persons"] += len(doc["persons"])
        counts["rejected"] += len(doc["rejected"])
    counts["seconds"] = round(time.perf_counter() - t0, 3)
    counts["frames_per_s"] = round(counts["written"] / busy, 3) if busy > 0 else None
    return counts
