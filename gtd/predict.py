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
import hashlib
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
from gfie.camera import parse_intrinsics as synth_parse_intrinsics
from gfie.camera import read_intrinsics
from gfie.depth import read_depth
from gfie.errors import ConfigError, DatasetError
from gfie.extras import KEYPOINT_KEYS, extras_numbers, person_keypoints, read_extras
from gfie.layout import CAMERA_FILE, SPLITS, frame_file
from gfie.readers import image_size, npy_header, read_image, read_json, read_npy
from gtd import transforms as T
from gtd.data import DataConfig, decode_rgb, decode_scale, frame_inputs, scene_image
from gtd.geometry import keypoint_valid
from gtd.person import PersonEstimate, estimate_person
from gtd.retrieval import argmax_cell, retrieve_target

log = logging.getLogger(__name__)

# --vis: the blur covers the head box grown by this fraction of its size on each side.
VIS_BLUR_GROW = 0.1
VIS_JPEG_QUALITY = 90
# A float .npy depth is metres (GFIE); one whose valid values have a median above this is
# refused as not metres (millimetres, most likely: an indoor frame's median is 1-5 m).
MAX_MEDIAN_DEPTH_M = 20.0
# COCO-17 limbs drawn in --vis (the face's are not: nothing is drawn inside a head box).
BODY_LIMBS = ((5, 6), (5, 7), (7, 9), (6, 8), (8, 10), (5, 11), (6, 12), (11, 12), (11, 13), (13, 15),
              (12, 14), (14, 16))
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
RUN_FILE = "predict_run.json"


class PredictError(ValueError):
    """Bad input to ``gtd predict`` (the message says what is wrong and how to fix it)."""


# ---------------------------------------------------------------------------------------
# Inputs


@dataclass(frozen=True)
class FrameSpec:
    """One RGB-D frame to predict on.

    name: output path stem relative to ``--out`` (``NAME`` or ``{split}/scene{N}/{FFFF}``).
    rgb, depth: files. keypoints: the extras-layout key-point file (``--keypoints-from``) or None.
    """

    name: str
    rgb: Path
    depth: Path
    keypoints: Path | None = None


def parse_intrinsics(value: str) -> np.ndarray:
    """``"fx,fy,cx,cy"`` or a ``CameraKinect.npy``-style file -> (4,) float64 pixels (the
    generator's own parser, :func:`gfie.camera.parse_intrinsics`).

    Raises:
        PredictError: neither 4 numbers with fx, fy > 0 nor a readable intrinsics file.
    """
    try:
        return np.array(synth_parse_intrinsics(value), dtype=np.float64)
    except ConfigError as e:
        raise PredictError(f"--{e}") from None


def _depth_beside(image: Path) -> Path | None:
    stem = image.with_suffix("")
    for cand in (stem.with_suffix(".npy"), Path(f"{stem}_depth.npy"), Path(f"{stem}_depth.png")):
        if cand.is_file():
            return cand
    return None


def _is_gfie(root: Path) -> bool:
    return (root / "rgb").is_dir() and (root / "depth").is_dir()


def find_frames(input_path: str | os.PathLike, depth: str | os.PathLike | None = None,
                keypoints_from: str | os.PathLike | None = None, split: str | None = None
                ) -> tuple[list[FrameSpec], Path | None]:
    """The frames of ``input_path`` and the intrinsics file it brings (GFIE layout), if any.

    ``input_path`` is one of:

    - an RGB image (``.jpg``/``.jpeg``/``.png``) with ``depth`` or, beside it, ``NAME.npy``,
      ``NAME_depth.npy`` or ``NAME_depth.png`` (depth as ``.npy`` float metres, or integer units
      times ``depth_scale``: an integer ``.npy`` or a 16-bit PNG, see :func:`read_frame_depth`);
    - a folder of such pairs (matched by name; files named ``*_depth.*`` are depth maps);
    - a GFIE/synthgaze folder (``rgb/{split}/scene{N}/{FFFF}.jpg`` and ``depth/...``;
      annotations are not read): every split present, or ``split``.

    With ``keypoints_from``, each frame's key points are read from
    ``DIR/extras/{split}/scene{N}/{FFFF}.json`` (GFIE layout) or ``DIR/NAME.json`` (pairs).

    Raises:
        PredictError: no such input, an image without depth, no frame, a missing key-point file.
    """
    src = Path(input_path)
    kdir = Path(keypoints_from) if keypoints_from else None
    if kdir is not None and not kdir.is_dir():
        raise PredictError(f"--keypoints-from {kdir} is not a folder")
    frames: list[FrameSpec] = []
    camera: Path | None = None
    if src.is_file():
        if src.suffix.lower() not in IMAGE_EXTENSIONS:
            raise PredictError(f"--input {src}: expected an RGB image ({', '.join(IMAGE_EXTENSIONS)}) or a folder")
        d = Path(depth) if depth else _depth_beside(src)
        if d is None or not d.is_file():
            raise PredictError(f"no depth for {src}: pass --depth FILE or put {src.stem}.npy "
                               f"(or {src.stem}_depth.png) beside it")
        kp = kdir / f"{src.stem}.json" if kdir else None
        frames.append(FrameSpec(src.stem, src, d, kp))
    elif src.is_dir() and _is_gfie(src):
        splits = [split] if split else [s for s in SPLITS if (src / "rgb" / s).is_dir()]
        if split and split not in SPLITS:
            raise PredictError(f"--split must be one of {', '.join(SPLITS)}, got {split!r}")
        for s in splits:
            for scene_dir in sorted((src / "rgb" / s).glob("scene*"), key=lambda p: (len(p.name), p.name)):
                if not scene_dir.name[5:].isdigit():
                    continue
                n = int(scene_dir.name[5:])
                for img in sorted(scene_dir.glob("*.jpg")):
                    if not img.stem.isdigit():
                        continue
                    f = int(img.stem)
                    d = next((p for p in (frame_file(src, "depth", s, n, f, e) for e in (".npy", ".png"))
                              if p.is_file()), None)
                    if d is None:
                        raise PredictError(f"no depth for {img}: expected {frame_file(src, 'depth', s, n, f, '.npy')}")
                    kp = frame_file(kdir, "extras", s, n, f, ".json") if kdir else None
                    frames.append(FrameSpec(f"{s}/scene{n}/{f:04d}", img, d, kp))
        if (src / CAMERA_FILE).is_file():
            camera = src / CAMERA_FILE
    elif src.is_dir():
        if depth:
            raise PredictError("--depth goes with a single RGB image, not a folder")
        images = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS
                        and not p.stem.endswith("_depth"))
        for img in images:
            d = _depth_beside(img)
            if d is None:
                raise PredictError(f"no depth for {img}: put {img.stem}.npy (float metres) or {img.stem}_depth.png "
                                   f"(16-bit) beside it")
            kp = kdir / f"{img.stem}.json" if kdir else None
            frames.append(FrameSpec(img.stem, img, d, kp))
    else:
        raise PredictError(f"--input {src} does not exist")
    if not frames:
        raise PredictError(f"--input {src} holds no RGB-D frame (see python -m gtd predict --help)")
    if kdir is not None:
        missing = [f.keypoints for f in frames if not f.keypoints.is_file()]
        if missing:
            raise PredictError(f"--keypoints-from {kdir} lacks {len(missing)} key-point file(s), e.g. {missing[0]} "
                               f"(write them with python -m gtd pose, or run the pose model: --pose-weights)")
    return frames, camera


def check_sizes(frames: list[FrameSpec]) -> None:
    """Every frame's RGB and depth have the same size (read from the file headers only).

    Raises:
        PredictError: an unreadable file or sizes that differ (the depth must be registered to
            the colour frame, pixel for pixel).
    """
    for fr in frames:
        try:
            rgb_wh = image_size(fr.rgb)
            if fr.depth.suffix.lower() == ".npy":
                shape = npy_header(fr.depth)[0]
                depth_wh = (shape[1], shape[0]) if len(shape) == 2 else None
            else:
                depth_wh = image_size(fr.depth, where=f"depth {fr.depth}")
        except DatasetError as e:
            raise PredictError(str(e)) from None
        if depth_wh is None:
            raise PredictError(f"depth {fr.depth} must be an (H, W) map")
        if rgb_wh != depth_wh:
            raise PredictError(f"{fr.rgb} is {rgb_wh[0]}x{rgb_wh[1]} but its depth {fr.depth} is "
                               f"{depth_wh[0]}x{depth_wh[1]}: register the depth to the colour frame first")


def read_frame_depth(path: Path, depth_scale: float) -> np.ndarray:
    """(H, W) float32 metres, NaN invalid.

    A float ``.npy`` is metres (GFIE's convention; refused when the median of its valid values
    exceeds :data:`MAX_MEDIAN_DEPTH_M`, as no metres); integer depth, a 16-bit PNG or an
    integer-dtype ``.npy``, is in sensor units (millimetres by default) times ``depth_scale``,
    0 invalid.

    Raises:
        PredictError: an unreadable file, or values implausible for their unit (one line).
    """
    try:
        if path.suffix.lower() == ".png":
            raw = read_image(path, cv2.IMREAD_UNCHANGED, what="depth")
            if raw.ndim != 2 or raw.dtype != np.uint16:
                raise PredictError(f"depth PNG {path} must be single-channel 16-bit, got {raw.dtype} {raw.shape}")
        else:
            _, dtype, _ = npy_header(path)
            if not np.issubdtype(dtype, np.integer):
                d = read_depth(path)
                valid = d[np.isfinite(d)]
                median = float(np.median(valid)) if valid.size else 0.0
                if median > MAX_MEDIAN_DEPTH_M:
                    raise PredictError(
                        f"depth {path} holds {dtype} values with median {median:.4g}, implausible for metres "
                        f"(a float .npy depth is metres): save sensor units (millimetres) as an integer .npy "
                        f"or 16-bit PNG, which --depth-scale (now {depth_scale:g} m per unit) converts")
                return d
            raw = read_npy(path)
            if raw.ndim != 2:
                raise PredictError(f"depth {path} must be an (H, W) map, got shape {raw.shape}")
    except DatasetError as e:
        raise PredictError(str(e)) from None
    d = raw.astype(np.float32) * np.float32(depth_scale)
    d[raw <= 0] = np.nan
    return d


# ---------------------------------------------------------------------------------------
# Model, retrieval, output


def load_pipeline(path: str | os.PathLike, device: torch.device) -> tuple[torch.nn.Module, DataConfig, dict]:
    """The pipeline model of a checkpoint and its data configuration (blur forced on).

    Raises:
        PredictError: not a pipeline (``kind != "full"``), or a head-crop pipeline.
        CheckpointError: not a readable checkpoint.
    """
    from gtd.checkpoint import data_config_of, model_from_checkpoint, read_checkpoint

    ckpt = read_checkpoint(path)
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
    model = model_from_checkpoint(ckpt).to(device).eval()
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


def keypoints_list(kp: np.ndarray) -> list[list[float | None]]:
    """(17, 3) -> JSON lists, NaN -> null."""
    return [[None if not np.isfinite(v) else round(float(v), 3 if i < 2 else 4) for i, v in enumerate(j)]
            for j in np.asarray(kp, dtype=np.float64)]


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
    d: dict[str, Any] = {"source_index": est.source_index, "keypoints": keypoints_list(est.keypoints),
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
# Pictures


def blur_head_boxes(image: np.ndarray, boxes: list[np.ndarray], grow: float = VIS_BLUR_GROW) -> np.ndarray:
    """Gaussian-blur each box (px, grown by ``grow`` of its size per side) of a (H, W, 3) uint8
    frame in place, sigma = :data:`gtd.transforms.HEAD_BLUR_SIGMA` times the grown box's longer
    side (the training blur's rule), reading a 3-sigma margin around the box."""
    h, w = image.shape[:2]
    for b in boxes:
        bw, bh = b[2] - b[0], b[3] - b[1]
        x0, y0, x1, y1 = b[0] - grow * bw, b[1] - grow * bh, b[2] + grow * bw, b[3] + grow * bh
        c0, r0 = max(math.floor(x0), 0), max(math.floor(y0), 0)
        c1, r1 = min(math.ceil(x1) + 1, w), min(math.ceil(y1) + 1, h)
        if c1 <= c0 or r1 <= r0:
            continue
        sigma = max(T.HEAD_BLUR_SIGMA * max(x1 - x0, y1 - y0), 1.0)
        rad = math.ceil(3 * sigma)
        pc0, pr0, pc1, pr1 = max(c0 - rad, 0), max(r0 - rad, 0), min(c1 + rad, w), min(r1 + rad, h)
        patch = cv2.GaussianBlur(image[pr0:pr1, pc0:pc1], (2 * rad + 1, 2 * rad + 1), sigma,
                                 borderType=cv2.BORDER_REFLECT_101)
        image[r0:r1, c0:c1] = patch[r0 - pr0:r1 - pr0, c0 - pc0:c1 - pc0]
    return image


def _outside(p: np.ndarray, q: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The part of segment p -> q outside ``box`` that ends at q (None if q is inside the box)."""
    x0, y0, x1, y1 = box
    if x0 <= q[0] <= x1 and y0 <= q[1] <= y1:
        return None
    if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
        return p, q
    d = q - p
    t = 1.0
    for k, lo, hi in ((0, x0, x1), (1, y0, y1)):
        if d[k] > 0:
            t = min(t, (hi - p[k]) / d[k])
        elif d[k] < 0:
            t = min(t, (lo - p[k]) / d[k])
    return p + (t + 1e-3) * d, q


def draw_vis(bgr: np.ndarray, estimates: list[PersonEstimate], results: list[dict[str, Any] | None],
             min_conf: float) -> np.ndarray:
    """The ``--vis`` picture: a copy of the frame blurred inside every head box (grown by
    :data:`VIS_BLUR_GROW`), then body skeletons, head boxes, gaze rays (from the head box's
    edge to the retrieved target) and targets; nothing is drawn inside a head box."""
    img = blur_head_boxes(bgr.copy(), [e.head_box for e in estimates if e.head_box is not None])
    h, w = img.shape[:2]
    t = max(1, round(min(h, w) / 300))
    grown = []
    for e in estimates:
        if e.head_box is not None:
            b = e.head_box
            gw, gh = VIS_BLUR_GROW * (b[2] - b[0]), VIS_BLUR_GROW * (b[3] - b[1])
            grown.append(np.array([b[0] - gw, b[1] - gh, b[2] + gw, b[3] + gh]))
    for e, res in zip(estimates, results, strict=True):
        ok = keypoint_valid(e.keypoints, min_conf)
        color = (0, 200, 0) if res is not None else (0, 0, 200)
        for a, b in BODY_LIMBS:
            if ok[a] and ok[b]:
                cv2.line(img, tuple(round(v) for v in e.keypoints[a, :2]),
                         tuple(round(v) for v in e.keypoints[b, :2]), color, t, cv2.LINE_AA)
        for j in range(5, 17):
            if ok[j]:
                cv2.circle(img, tuple(round(v) for v in e.keypoints[j, :2]), t + 1, color, -1, cv2.LINE_AA)
        if e.head_box is not None:
            x0, y0, x1, y1 = (round(v) for v in e.head_box)
            cv2.rectangle(img, (x0, y0), (x1, y1), (255, 255, 255), 1)
        if res is not None:
            seg = _outside(np.asarray(e.eye_uv, float), np.asarray(res["target_uv"], float), e.head_box)
            if seg is not None:
                p, q = (tuple(round(v) for v in s) for s in seg)
                cv2.line(img, p, q, (0, 255, 255), t + 1, cv2.LINE_AA)
                cv2.circle(img, q, 3 * t + 2, (0, 0, 255), -1, cv2.LINE_AA)
    # a privacy guard: whatever was drawn, the (grown) head boxes hold only the blurred frame
    blurred = blur_head_boxes(bgr.copy(), [e.head_box for e in estimates if e.head_box is not None])
    for b in grown:
        c0, r0 = max(math.floor(b[0]) + 1, 0), max(math.floor(b[1]) + 1, 0)
        c1, r1 = min(math.ceil(b[2]), w), min(math.ceil(b[3]), h)
        if c1 > c0 and r1 > r0:
            img[r0:r1, c0:c1] = blurred[r0:r1, c0:c1]
    for e in estimates:
        if e.head_box is not None:
            x0, y0, x1, y1 = (round(v) for v in e.head_box)
            cv2.rectangle(img, (x0, y0), (x1, y1), (255, 255, 255), 1)
    return img


# ---------------------------------------------------------------------------------------
# The run


@dataclass
class PredictConfig:
    """Settings of a predict run (recorded in ``OUT/predict_run.json``; a rerun with the same
    settings resumes)."""

    model: str
    input: str
    out: str
    intrinsics: str = ""
    depth: str = ""
    depth_scale: float = 0.001
    keypoints_from: str = ""
    keypoints_key: str = "detected"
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


def _digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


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

    if cfg.depth_scale <= 0 or not math.isfinite(cfg.depth_scale):
        raise PredictError(f"--depth-scale must be > 0 (metres per depth unit), got {cfg.depth_scale}")
    if cfg.max_frames < 0:
        raise PredictError("--max-frames must be >= 0")
    if cfg.keypoints_key not in KEYPOINT_KEYS:
        raise PredictError(f"--keypoints-key must be one of {sorted(KEYPOINT_KEYS)}, got {cfg.keypoints_key!r}")
    if cfg.keypoints_from and (cfg.pose_weights or cfg.estimator):
        raise PredictError("give --estimator/--pose-weights (the pose stage) or --keypoints-from, not both")
    frames, camera = find_frames(cfg.input, cfg.depth or None, cfg.keypoints_from or None, cfg.split or None)
    check_out(Path(cfg.out), frames, camera, [p for p in (cfg.input, cfg.keypoints_from) if p])
    if cfg.max_frames:
        frames = frames[:cfg.max_frames]
    check_sizes(frames)
    read_frame_depth(frames[0].depth, cfg.depth_scale)  # a depth in the wrong unit: refused before --out is made
    # every key-point file read (and checked) before --out is made; they are small
    given = ([_read_keypoints(fr.keypoints, KEYPOINT_KEYS[cfg.keypoints_key]) for fr in frames]
             if cfg.keypoints_from else [None] * len(frames))
    if cfg.intrinsics:
        intrinsics = parse_intrinsics(cfg.intrinsics)
    elif camera is not None:
        intrinsics = read_intrinsics(camera)
    else:
        raise PredictError("missing intrinsics: pass --intrinsics fx,fy,cx,cy (pixels of the RGB frame) or a "
                           "CameraKinect.npy file")
    if cfg.device == "auto":
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        try:
            device = torch.device(cfg.device)
        except RuntimeError as e:
            raise PredictError(f"--device {cfg.device!r}: {e}") from None
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    model, data_cfg, ckpt = load_pipeline(cfg.model, device)
    pose = det = None
    if not cfg.keypoints_from:
        from gtd.estimators import build_detector, build_estimator, default_estimator
        from gtd.pose import onnx_cuda_available

        name = cfg.estimator or default_estimator(cfg.pose_weights)
        onnx = name == "rtmpose" or bool(cfg.det_weights)
        ort_device = "cuda" if onnx and device.type == "cuda" and (cfg.device != "auto" or onnx_cuda_available()) \
            else "cpu"
        pose = build_estimator(name, cfg.pose_weights, cfg.pose_models, device=ort_device,
                               channel_order=cfg.channel_order, threads=cfg.threads, weights_flag="--pose-weights")
        kind = "blazepose" if name == "blazepose" and not cfg.det_weights else cfg.det_kind
        det = build_detector(kind, cfg.det_weights, cfg.pose_models, device=ort_device, threads=cfg.threads)
    elif cfg.det_weights:
        raise PredictError("--det-weights needs the pose stage (with --keypoints-from the persons come from the files)")

    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise PredictError(f"--out {out} exists and is not a folder")
    record = {"model": str(Path(ckpt["path"]).resolve()), "model_sha256": _digest(ckpt["path"]),
              "input": str(Path(cfg.input).resolve()), "intrinsics": [float(v) for v in intrinsics],
              "depth_scale": cfg.depth_scale,
              "keypoints_from": str(Path(cfg.keypoints_from).resolve()) if cfg.keypoints_from else None,
              "keypoints_key": cfg.keypoints_key,
              "estimator": type(pose).__name__ if pose is not None else None,
              "pose_weights": _digest(pose.path) if pose is not None else None,
              "det_weights": _digest(det.path) if det is not None else None,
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
