"""Top-down 2D pose for real frames: RTMPose (COCO-17) through ONNX Runtime -> extras key points.

(BlazePose through LiteRT, the default estimator of ``gtd pose``, is :mod:`gtd.blazepose`;
:func:`run_pose` and :func:`gtd.pose_compare.compare_pose` take either, see :mod:`gtd.estimators`.)

GFIE ships no skeletons; the paper ran a top-down 2D estimator on its frames. This module
runs RTMPose (Jiang et al., 2023) exported to ONNX, with pre- and post-processing written
here with OpenCV and NumPy. It follows the conventions of rtmlib (the mmcv-free RTMPose
runtime) so that the ONNX files published for it work unchanged:

- **Crop.** The person box ``[x0, y0, x1, y1]`` becomes a centre and a size padded by
  :data:`BOX_PADDING` (1.25); the size is widened or heightened to the model's aspect
  ratio (192:256); the crop is the uniform scaling ``k = 192 / width`` about the centre,
  ``x' = k (x - cx) + 96``, ``y' = k (y - cy) + 128``, warped with bilinear interpolation
  (outside the frame: black), as rtmlib's ``bbox_xyxy2cs`` + ``top_down_affine``.
- **Normalisation.** ``(pixel - mean) / std`` with mean (123.675, 116.28, 103.53) and std
  (58.395, 57.12, 57.375), NCHW float32. Channel order: RGB by default, the order RTMPose is
  trained in (mmpose's configs convert BGR to RGB); rtmlib feeds OpenCV's BGR frame as it is
  (``channel_order="bgr"`` reproduces that).
- **Decoding.** SimCC: the argmax of ``simcc_x`` (K, 2 W) and ``simcc_y`` (K, 2 H), divided
  by the split ratio 2, is the joint in crop pixels, mapped back through the crop; the
  score is the smaller of the two maxima; a joint whose score is <= 0 is missing
  (``[NaN, NaN, 0]``, written as ``[null, null, 0.0]``).

Person boxes (:func:`head_prior_box`): from the annotation's head box with a body prior, or
from a person detector (:class:`PersonDetector`, rtmlib's YOLOX / RTMDet ONNX convention)
choosing the detection that contains the head box (:func:`box_for_head`).

:func:`run_pose` (``python -m gtd pose``) writes ``extras/{split}/scene{N}/{FFFF}.json`` with
``persons[i].keypoints_2d_detected`` for every annotated person, atomically, resuming after
an interruption; :func:`gtd.pose_compare.compare_pose` scores the estimator against synthgaze's exact key
points. ``onnxruntime`` is an optional dependency (``pip install synthgaze[pose]``),
imported only here.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from gfie.annotations import read_annotations
from gfie.errors import DatasetError
from gfie.extras import KEYPOINT_KEYS, read_extras, write_extras
from gfie.integrity import file_digest
from gfie.layout import SPLITS, annotation_file, frame_file
from gfie.readers import read_image
from gtd.keypoints import NUM_JOINTS, keypoints_json

log = logging.getLogger(__name__)


# RTMPose (rtmlib's RTMPose class)
POSE_MEAN = (123.675, 116.28, 103.53)
POSE_STD = (58.395, 57.12, 57.375)
BOX_PADDING = 1.25
SIMCC_SPLIT_RATIO = 2.0
CHANNEL_ORDERS = ("rgb", "bgr")

# Person detectors (rtmlib's YOLOX and RTMDet classes): letterbox to the model's input size
# (top-left aligned, the rest filled with 114), BGR; RTMDet also normalises (BGR statistics).
DET_PAD_VALUE = 114
DET_KINDS = ("yolox", "rtmdet")
DET_NORMALISATION = {"yolox": None, "rtmdet": ((103.53, 116.28, 123.675), (57.375, 57.12, 58.395))}
DET_SCORE_MIN = 0.3  # rtmlib keeps end-to-end detections scoring above 0.3
# A detection is the person of a head box when it holds at least this share of the head box.
HEAD_IN_BOX_MIN = 0.5

# Body prior of a head box, in units of the head box's longer side s, from its top edge y0
# and its centre column cx: the box [cx - 2 s, y0 - 0.25 s, cx + 2 s, y0 + 8 s], clipped to
# the frame. An adult standing is about 7.5 heads tall; on synthgaze's exact key points 98 %
# of the joints inside the frame lie within 3 s of the head's centre column and within 7.7 s
# below the head's top, and the crop's padding (x1.25) and aspect fix (to 3:4) widen the box
# to about 7.7 s, so the prior box holds a whole standing person and a seated one is cut
# only by the frame.
PRIOR_HALF_WIDTH = 2.0
PRIOR_ABOVE = 0.25
PRIOR_BELOW = 8.0



class PoseError(ValueError):
    """A pose model, weights file or pose-stage run that cannot work (the message says how to fix it)."""


# ---------------------------------------------------------------------------------------
# ONNX Runtime


def _onnxruntime():
    try:
        import onnxruntime
    except ImportError:
        raise PoseError("the pose stage needs ONNX Runtime: pip install 'synthgaze[pose]' "
                        "(or bash scripts/setup.sh pose)") from None
    return onnxruntime


def _ort_errors() -> tuple[type[BaseException], ...]:
    """The exception classes ONNX Runtime raises for bad models and inputs (its own derive
    directly from Exception), plus the builtin ones it uses."""
    from onnxruntime.capi import onnxruntime_pybind11_state as state

    names = ("Fail", "InvalidArgument", "NoSuchFile", "NoModel", "EngineError", "RuntimeException",
             "InvalidProtobuf", "ModelLoaded", "NotImplemented", "InvalidGraph", "EPFail")
    return (RuntimeError, ValueError, OSError, *(getattr(state, n) for n in names if hasattr(state, n)))


def _providers(device: str) -> list:
    from gtd.device import DeviceError, onnx_providers

    try:
        return onnx_providers(device, _onnxruntime().get_available_providers())
    except DeviceError as e:
        raise PoseError(str(e)) from None


def load_session(path: str | os.PathLike, device: str = "cpu", threads: int = 0, what: str = "pose"):
    """An ONNX Runtime session of the model file ``path`` on ``device`` (a ``--device``: auto,
    cpu, cuda or cuda:N; :func:`gtd.device.onnx_providers`).

    Raises:
        PoseError: onnxruntime missing, no such file, not a loadable ONNX model, or CUDA not usable.
    """
    providers = _providers(device)
    ort = _onnxruntime()
    p = Path(path)
    if not p.is_file():
        raise PoseError(f"{what} weights {p} do not exist: download the ONNX file (see README, "
                        f"'Keypoints for real frames') and pass its path")
    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = int(threads)
    opts.log_severity_level = 3
    try:
        sess = ort.InferenceSession(str(p), sess_options=opts, providers=providers)
    except _ort_errors() as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise PoseError(f"cannot load {what} model {p} with ONNX Runtime: {first[:300]}") from None
    if providers[0] != "CPUExecutionProvider" and sess.get_providers()[0] != "CUDAExecutionProvider":
        raise PoseError(f"ONNX Runtime could not start CUDA for {p} (is the CUDA runtime onnxruntime-gpu "
                        f"needs installed?); use --device cpu")
    return sess


# The largest input side an ONNX model may declare (RTMPose: 192-384, detectors: 416-640); each
# frame is warped into an input of that size, so a larger one read from a file is refused.
MAX_INPUT_SIDE = 4096


def _check_input_size(path: Path, h: int | None, w: int | None) -> None:
    if any(d is not None and d > MAX_INPUT_SIDE for d in (h, w)):
        raise PoseError(f"{path}: the model's input is {w}x{h} pixels, more than the {MAX_INPUT_SIDE} a side "
                        f"may be (not a pose or detector model, or a damaged one)")


def _static_dims(shape: list[Any]) -> tuple[int | None, ...]:
    return tuple(d if isinstance(d, int) and d > 0 else None for d in shape)


def _io_text(sess) -> str:
    ins = ", ".join(f"{i.name} {tuple(i.shape)}" for i in sess.get_inputs())
    outs = ", ".join(f"{o.name} {tuple(o.shape)}" for o in sess.get_outputs())
    return f"inputs [{ins}], outputs [{outs}]"


def _run(sess, outputs: list[str], feed: dict[str, np.ndarray], path: Path) -> list[np.ndarray]:
    try:
        return sess.run(outputs, feed)
    except _ort_errors() as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise PoseError(f"{path} failed on its input: {first[:300]}") from None


# ---------------------------------------------------------------------------------------
# Crop geometry (rtmlib's bbox_xyxy2cs + top_down_affine)


def box_center_scale(box: np.ndarray, input_size: tuple[int, int], padding: float = BOX_PADDING
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(4,) ``[x0, y0, x1, y1]`` px -> centre (2,) and size (2,) ``(w, h)`` of the crop, px.

    The size is the box's, times ``padding``, then grown along one axis to the aspect ratio
    ``input_size = (w, h)`` of the model (rtmlib: ``w > h * aspect`` keeps the width).
    """
    b = np.asarray(box, dtype=np.float64).reshape(4)
    center = np.array([b[0] + b[2], b[1] + b[3]]) * 0.5
    w, h = (b[2] - b[0]) * padding, (b[3] - b[1]) * padding
    aspect = input_size[0] / input_size[1]
    size = np.array([w, w / aspect]) if w > h * aspect else np.array([h * aspect, h])
    return center, size


def crop_matrix(center: np.ndarray, size: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """(2, 3) float64 affine map from frame pixels to crop pixels (rtmlib's warp, no rotation):
    ``x' = k (x - cx) + W / 2``, ``y' = k (y - cy) + H / 2`` with ``k = W / size[0]``."""
    k = input_size[0] / float(size[0])
    return np.array([[k, 0.0, input_size[0] / 2 - k * center[0]],
                     [0.0, k, input_size[1] / 2 - k * center[1]]])


def crop_to_frame(points: np.ndarray, center: np.ndarray, size: np.ndarray, input_size: tuple[int, int]
                  ) -> np.ndarray:
    """(..., 2) crop pixels -> frame pixels (rtmlib: ``p / input_size * size + center - size / 2``)."""
    return np.asarray(points, dtype=np.float64) / np.asarray(input_size, dtype=np.float64) * size + center - size / 2


def decode_simcc(simcc_x: np.ndarray, simcc_y: np.ndarray, split_ratio: float = SIMCC_SPLIT_RATIO
                 ) -> tuple[np.ndarray, np.ndarray]:
    """SimCC decoding: (K, Wx), (K, Wy) -> locations (K, 2) in crop pixels and scores (K,).

    Location = first argmax of each axis / ``split_ratio``; score = the smaller of the two
    maxima; a joint with score <= 0 gets NaN coordinates (rtmlib marks it -1).
    """
    sx, sy = np.asarray(simcc_x, dtype=np.float64), np.asarray(simcc_y, dtype=np.float64)
    locs = np.stack([np.argmax(sx, axis=1), np.argmax(sy, axis=1)], axis=1).astype(np.float64) / split_ratio
    scores = np.minimum(sx.max(axis=1), sy.max(axis=1))
    locs[scores <= 0] = np.nan
    return locs, scores


def head_prior_box(head_box: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The person box that the body prior derives from a head box (see :data:`PRIOR_BELOW`).

    head_box: (4,) px; size: ``(W, H)`` of the frame. Returns (4,) float64 px, clipped to the
    frame's pixel centres ``[0, W - 1] x [0, H - 1]``.
    """
    x0, y0, x1, y1 = np.asarray(head_box, dtype=np.float64).reshape(4)
    s = max(x1 - x0, y1 - y0, 1.0)
    cx = 0.5 * (x0 + x1)
    box = np.array([cx - PRIOR_HALF_WIDTH * s, y0 - PRIOR_ABOVE * s, cx + PRIOR_HALF_WIDTH * s, y0 + PRIOR_BELOW * s])
    return np.clip(box, 0.0, [size[0] - 1, size[1] - 1, size[0] - 1, size[1] - 1])


def box_for_head(detections: np.ndarray, head_box: np.ndarray) -> int | None:
    """Index of the detection that is the person of ``head_box``, or None.

    detections: (M, 5) ``[x0, y0, x1, y1, score]`` px. The candidates hold at least
    :data:`HEAD_IN_BOX_MIN` of the head box's area; among them the one holding the largest
    share wins (shares within 0.01 count as equal), then the one whose top edge is nearest
    the head box's top (a head sits at the top of its own person's box), then the higher score.
    """
    det = np.asarray(detections, dtype=np.float64).reshape(-1, 5)
    hb = np.asarray(head_box, dtype=np.float64).reshape(4)
    area = max((hb[2] - hb[0]) * (hb[3] - hb[1]), 1e-9)
    iw = np.clip(np.minimum(det[:, 2], hb[2]) - np.maximum(det[:, 0], hb[0]), 0, None)
    ih = np.clip(np.minimum(det[:, 3], hb[3]) - np.maximum(det[:, 1], hb[1]), 0, None)
    share = iw * ih / area
    ok = np.flatnonzero(share >= HEAD_IN_BOX_MIN)
    if ok.size == 0:
        return None
    best = share[ok].max()
    ok = ok[share[ok] >= best - 0.01]
    s = max(hb[2] - hb[0], hb[3] - hb[1], 1.0)
    order = sorted(ok, key=lambda i: (round(abs(det[i, 1] - hb[1]) / s, 2), -det[i, 4]))
    return int(order[0])


# ---------------------------------------------------------------------------------------
# Models


class RTMPose:
    """A top-down COCO-17 RTMPose model (ONNX, SimCC head) with rtmlib's pre/post-processing.

    The model must have one input ``(1, 3, H, W)`` (RTMPose-t/s/m/l: 256 x 192; 384 x 288 works
    too) and outputs ``simcc_x (1, 17, 2 W)``, ``simcc_y (1, 17, 2 H)`` (by these names, else
    the first two outputs).

    Args:
        path: the ONNX file. device: "cpu" or "cuda" (ONNX Runtime's CUDA provider).
        channel_order: "rgb" (default, as RTMPose is trained) or "bgr" (as rtmlib feeds it).
        threads: ONNX Runtime intra-op threads (0 = its default).
    """

    def __init__(self, path: str | os.PathLike, device: str = "cpu", channel_order: str = "rgb",
                 threads: int = 0) -> None:
        if channel_order not in CHANNEL_ORDERS:
            raise PoseError(f"channel order must be one of {CHANNEL_ORDERS}, got {channel_order!r}")
        self.path = Path(path)
        self.channel_order = channel_order
        self.session = load_session(path, device, threads, what="pose")
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        bad = (f"{self.path} is not an RTMPose COCO-17 SimCC model: expected one input (1, 3, H, W) and "
               f"outputs simcc_x (1, 17, 2W), simcc_y (1, 17, 2H); it has {_io_text(self.session)}. Use an "
               f"RTMPose body ONNX file (e.g. RTMPose-m body7 256x192, see README)")
        if len(ins) != 1 or len(outs) < 2 or len(ins[0].shape) != 4:
            raise PoseError(bad)
        _, c, h, w = _static_dims(ins[0].shape)
        if c not in (3, None) or h is None or w is None:
            raise PoseError(bad if c not in (3, None) else f"{self.path}: the pose model's input must have a "
                            f"fixed size (1, 3, H, W), got {tuple(ins[0].shape)}")
        _check_input_size(self.path, h, w)
        names = [o.name for o in outs]
        ix, iy = (names.index("simcc_x"), names.index("simcc_y")) if {"simcc_x", "simcc_y"} <= set(names) else (0, 1)
        self.input_name = ins[0].name
        self.input_size = (int(w), int(h))  # (W, H), rtmlib's model_input_size
        self.output_names = [names[ix], names[iy]]
        want = {ix: (NUM_JOINTS, round(w * SIMCC_SPLIT_RATIO)), iy: (NUM_JOINTS, round(h * SIMCC_SPLIT_RATIO))}
        for i, (k, n) in want.items():
            shape = _static_dims(outs[i].shape)
            if len(shape) != 3 or shape[1] not in (k, None) or shape[2] not in (n, None):
                raise PoseError(bad)
        self._checked = False
        self._mean = np.array(POSE_MEAN, dtype=np.float32)
        self._std = np.array(POSE_STD, dtype=np.float32)

    def preprocess(self, bgr: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 BGR frame and (4,) box -> ((1, 3, h, w) float32 input, centre, size)."""
        center, size = box_center_scale(box, self.input_size)
        m = crop_matrix(center, size, self.input_size)
        crop = cv2.warpAffine(bgr, m, self.input_size, flags=cv2.INTER_LINEAR)  # (h, w, 3) uint8
        if self.channel_order == "rgb":
            crop = crop[:, :, ::-1]
        x = (crop.astype(np.float32) - self._mean) / self._std
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None]), center, size

    def __call__(self, bgr: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """Key points of each person box.

        bgr: (H, W, 3) uint8 frame as OpenCV decodes it. boxes: (N, 4) ``[x0, y0, x1, y1]`` px.
        Returns (N, 17, 3) float64 ``[u, v, score]`` in frame pixels, NaN ``u, v`` (score 0)
        for a joint the model does not find.
        """
        if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise ValueError(f"the frame must be (H, W, 3) uint8 BGR, got {bgr.shape} {bgr.dtype}")
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        out = np.zeros((len(boxes), NUM_JOINTS, 3))
        for n, box in enumerate(boxes):
            x, center, size = self.preprocess(bgr, box)
            sx, sy = _run(self.session, self.output_names, {self.input_name: x}, self.path)
            if not self._checked:
                want = ((1, NUM_JOINTS, round(self.input_size[0] * SIMCC_SPLIT_RATIO)),
                        (1, NUM_JOINTS, round(self.input_size[1] * SIMCC_SPLIT_RATIO)))
                if (sx.shape, sy.shape) != want:
                    raise PoseError(f"{self.path} returned simcc_x {sx.shape} and simcc_y {sy.shape}, expected "
                                    f"{want[0]} and {want[1]}: not an RTMPose COCO-17 model with split ratio 2")
                self._checked = True
            locs, scores = decode_simcc(sx[0], sy[0])
            out[n, :, :2] = crop_to_frame(locs, center, size, self.input_size)
            out[n, :, 2] = np.where(np.isfinite(locs[:, 0]), scores, 0.0)
        return out


class PersonDetector:
    """A person detector in rtmlib's YOLOX / RTMDet ONNX convention (exported with NMS inside).

    Input ``(1, 3, H, W)`` (640 x 640 for rtmlib's YOLOX-m/l HumanArt and RTMDet-m person
    models): the BGR frame scaled by ``r = min(H / h, W / w)`` (bilinear), placed at the
    top-left corner of an image filled with 114; YOLOX reads raw 0-255 values, RTMDet
    ``(pixel - (103.53, 116.28, 123.675)) / (57.375, 57.12, 58.395)``. First output
    ``(1, N, 5)`` ``[x0, y0, x1, y1, score]`` in input pixels (divided by ``r`` here); a second
    output (labels) is ignored, as rtmlib does for its person models. Detections scoring above
    :data:`DET_SCORE_MIN` are kept.
    """

    def __init__(self, path: str | os.PathLike, kind: str = "yolox", device: str = "cpu", threads: int = 0) -> None:
        if kind not in DET_KINDS:
            raise PoseError(f"detector kind must be one of {DET_KINDS}, got {kind!r}")
        self.path = Path(path)
        self.kind = kind
        self.session = load_session(path, device, threads, what="detector")
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        bad = (f"{self.path} is not a person detector in rtmlib's end-to-end convention: expected one input "
               f"(1, 3, H, W) and a first output (1, N, 5) [x0, y0, x1, y1, score]; it has "
               f"{_io_text(self.session)}. Use rtmlib's YOLOX or RTMDet person ONNX file (see README)")
        if len(ins) != 1 or not outs or len(ins[0].shape) != 4 or len(outs[0].shape) != 3:
            raise PoseError(bad)
        _, c, h, w = _static_dims(ins[0].shape)
        if c not in (3, None) or _static_dims(outs[0].shape)[2] not in (5, None):
            raise PoseError(bad)
        _check_input_size(self.path, h, w)
        self.input_name = ins[0].name
        self.output_name = outs[0].name
        self.input_hw = (int(h or 640), int(w or 640))
        self._norm = DET_NORMALISATION[kind]

    def preprocess(self, bgr: np.ndarray) -> tuple[np.ndarray, float]:
        """(H, W, 3) uint8 BGR -> ((1, 3, h, w) float32 letterboxed input, ratio r)."""
        ih, iw = self.input_hw
        h, w = bgr.shape[:2]
        if (h, w) == (ih, iw):
            padded, ratio = bgr.copy(), 1.0
        else:
            ratio = min(ih / h, iw / w)
            nw, nh = int(w * ratio), int(h * ratio)
            padded = np.full((ih, iw, 3), DET_PAD_VALUE, dtype=np.uint8)
            padded[:nh, :nw] = cv2.resize(bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
        x = padded.astype(np.float32)
        if self._norm is not None:
            x = (x - np.array(self._norm[0], dtype=np.float32)) / np.array(self._norm[1], dtype=np.float32)
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None]), ratio

    def __call__(self, bgr: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 BGR frame -> (M, 5) float64 ``[x0, y0, x1, y1, score]`` frame pixels."""
        x, ratio = self.preprocess(bgr)
        (dets,) = _run(self.session, [self.output_name], {self.input_name: x}, self.path)
        dets = np.asarray(dets, dtype=np.float64)
        if dets.ndim != 3 or dets.shape[0] != 1 or dets.shape[2] != 5:
            raise PoseError(f"{self.path} returned detections of shape {dets.shape}, expected (1, N, 5)")
        d = dets[0]
        d = d[d[:, 4] > DET_SCORE_MIN].copy()
        d[:, :4] /= ratio
        return d


# ---------------------------------------------------------------------------------------
# The pose stage over a GFIE-layout folder


@dataclass
class FrameJob:
    """One frame of a split: where it is and its annotated persons (annotation order)."""

    split: str
    scene_id: int
    frame_id: int
    slots: list[int] = field(default_factory=list)  # persons[] index of each annotated person
    head_boxes: list[np.ndarray] = field(default_factory=list)


def _frames(root: Path, split: str) -> list[FrameJob]:
    c = read_annotations(root / annotation_file(split))
    n = len(c["scene_id"])
    jobs: dict[tuple[int, int], FrameJob] = {}
    for i in range(n):
        key = (int(c["scene_id"][i]), int(c["frame_id"][i]))
        job = jobs.setdefault(key, FrameJob(split, *key))
        slot = int(c["person_index"][i]) if "person_index" in c else len(job.slots)
        job.slots.append(slot)
        job.head_boxes.append(np.array([c["h_x_min"][i], c["h_y_min"][i], c["h_x_max"][i], c["h_y_max"][i]]))
    return list(jobs.values())


def resolve_splits(root: Path, split: str | None) -> list[str]:
    """The splits to run: ``split`` (checked), or every split of ``root`` with an annotation file.

    Raises:
        DatasetError: not a GFIE-layout folder, an unknown split, or no annotation file.
    """
    if not (root / "rgb").is_dir():
        raise DatasetError(f"{root} is not a GFIE-layout folder (no rgb/; see docs/format.md)")
    have = [s for s in SPLITS if (root / annotation_file(s)).is_file()]
    if split:
        if split not in SPLITS:
            raise DatasetError(f"--split must be one of {', '.join(SPLITS)}, got {split!r}")
        if split not in have:
            raise DatasetError(f"{root} has no {annotation_file(split)}; splits found: {', '.join(have) or 'none'}")
        return [split]
    if not have:
        raise DatasetError(f"{root} holds no {{train,valid,test}}_annotation.txt")
    return have


def pose_signature(pose: RTMPose, detector: PersonDetector | None) -> dict[str, Any]:
    """What made a frame's key points (stored as the extras' ``pose_stage``; resume compares it)."""
    return {"estimator": pose.path.name, "estimator_sha256": file_digest(pose.path)["sha256"][:16],
            "channel_order": pose.channel_order,
            "detector": detector.path.name if detector else None,
            "detector_sha256": file_digest(detector.path)["sha256"][:16] if detector else None,
            "detector_kind": detector.kind if detector else None}


def _read_bgr(path: Path) -> np.ndarray:
    try:
        return read_image(path, cv2.IMREAD_COLOR)
    except DatasetError as e:
        raise DatasetError(f"{e}: restore the frame or remove its annotation rows") from None


def person_boxes(bgr: np.ndarray, head_boxes: list[np.ndarray], detector: PersonDetector | None
                 ) -> tuple[np.ndarray, list[str]]:
    """(P, 4) person boxes for the annotated head boxes and where each came from
    (``"detector"``, or ``"head_prior"`` without a detector or when no detection holds the head)."""
    size = (bgr.shape[1], bgr.shape[0])
    dets = detector(bgr) if detector is not None else np.zeros((0, 5))
    boxes, sources = [], []
    for hb in head_boxes:
        j = box_for_head(dets, hb) if len(dets) else None
        if j is None:
            boxes.append(head_prior_box(hb, size))
            sources.append("head_prior")
        else:
            boxes.append(dets[j, :4])
            sources.append("detector")
    return np.array(boxes, dtype=np.float64).reshape(-1, 4), sources


def estimate(pose, bgr: np.ndarray, boxes: np.ndarray, rois: list | None = None) -> np.ndarray:
    """(N, 17, 3) key points of the persons in ``boxes`` (with their ROIs where the estimator takes them)."""
    if rois is not None and getattr(pose, "accepts_rois", False):
        return pose(bgr, boxes, rois)
    return pose(bgr, boxes)


def frame_keypoints(bgr: np.ndarray, head_boxes: list[np.ndarray], pose: Any, detector: Any
                    ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Key points (P, 17, 3), person boxes (P, 4) and their sources for the annotated head
    boxes of a frame: :func:`person_boxes`, or the BlazePose detector's ROIs
    (:meth:`gtd.blazepose.BlazePoseDetector.match_heads`)."""
    if hasattr(detector, "match_heads"):
        boxes, sources, rois = detector.match_heads(bgr, head_boxes)
        return estimate(pose, bgr, boxes, rois), boxes, sources
    boxes, sources = person_boxes(bgr, head_boxes, detector)
    return estimate(pose, bgr, boxes), boxes, sources


def _status(extras: dict | None, job: FrameJob, signature: dict[str, Any]) -> str:
    """"new" (nothing to keep), "done" (this configuration wrote it), or "foreign" (other key points)."""
    if extras is None:
        return "new"
    persons = extras.get("persons")
    if not isinstance(persons, list):
        return "new"
    have = [isinstance(persons[s], dict) and KEYPOINT_KEYS["detected"] in persons[s] if s < len(persons) else False
            for s in job.slots]
    if not any(have):
        return "new"
    if all(have) and extras.get("pose_stage") == signature:
        return "done"
    return "foreign"


def run_pose(root: str | os.PathLike, pose: RTMPose, detector: PersonDetector | None = None,
             split: str | None = None, overwrite: bool = False, max_frames: int = 0,
             progress: bool = True) -> dict[str, Any]:
    """Write ``keypoints_2d_detected`` for every annotated person of a GFIE-layout folder.

    For each frame of the split(s) (annotation order) and each annotated person: the person
    box (:func:`person_boxes`), RTMPose's key points, written into
    ``extras/{split}/scene{N}/{FFFF}.json`` as ``persons[i].keypoints_2d_detected`` (with
    ``pose_box`` and ``pose_box_source``), ``i`` = the row's ``person_index`` (else its place
    among the frame's rows); the frame-level ``pose_stage`` records the models
    (:func:`pose_signature`). An existing extras file keeps every other key.

    Resume: a frame whose extras already hold this configuration's key points is skipped.
    Key points from elsewhere (synthgaze's own, or another model's) are replaced only with
    ``overwrite``; without it the run stops before writing anything. Each file is written
    atomically; nothing else in the folder changes.

    Returns: ``{"frames", "written", "skipped", "persons", "detector_boxes", "prior_boxes"}`` counts.

    Raises:
        DatasetError: bad folder or split, unreadable extras or image (frames written before
            stay whole). PoseError: conflicting key points without ``overwrite``.
    """
    root = Path(root)
    jobs = [j for s in resolve_splits(root, split) for j in _frames(root, s)]
    if max_frames > 0:
        jobs = jobs[:max_frames]
    signature = pose_signature(pose, detector)
    plan: list[tuple[FrameJob, dict | None]] = []
    conflicts: list[Path] = []
    skipped = 0
    for job in jobs:
        p = frame_file(root, "extras", job.split, job.scene_id, job.frame_id, ".json")
        extras = read_extras(p) if p.is_file() else None
        st = _status(extras, job, signature)
        if st == "done":
            skipped += 1
            continue
        if st == "foreign" and not overwrite:
            conflicts.append(p)
        rgb = frame_file(root, "rgb", job.split, job.scene_id, job.frame_id, ".jpg")
        if not rgb.is_file():
            raise DatasetError(f"missing image {rgb}: restore the frame or remove its annotation rows")
        plan.append((job, extras))
    if conflicts:
        raise PoseError(f"{len(conflicts)} frame(s) already hold keypoints_2d_detected from elsewhere (e.g. "
                        f"{conflicts[0]}); pass --overwrite to replace them")
    counts = {"frames": len(jobs), "written": 0, "skipped": skipped, "persons": 0, "detector_boxes": 0,
              "prior_boxes": 0}
    if skipped:
        log.info("resuming: %d of %d frames already done", skipped, len(jobs))
    for job, extras in tqdm(plan, desc="pose", unit="frame", disable=not progress):
        bgr = _read_bgr(frame_file(root, "rgb", job.split, job.scene_id, job.frame_id, ".jpg"))
        kps, boxes, sources = frame_keypoints(bgr, job.head_boxes, pose, detector)
        data = dict(extras) if extras is not None else {}
        persons = list(data.get("persons") or [])
        while len(persons) <= max(job.slots):
            persons.append({})
        for slot, kp, box, src in zip(job.slots, kps, boxes, sources, strict=True):
            person = dict(persons[slot]) if isinstance(persons[slot], dict) else {}
            person[KEYPOINT_KEYS["detected"]] = keypoints_json(kp)
            person["pose_box"] = [round(float(v), 3) for v in box]
            person["pose_box_source"] = src
            persons[slot] = person
            counts["detector_boxes" if src == "detector" else "prior_boxes"] += 1
        data["persons"] = persons
        data["pose_stage"] = signature
        write_extras(frame_file(root, "extras", job.split, job.scene_id, job.frame_id, ".json"), data,
                     reseal=True)  # a synthgaze frame stays verifiable (synthgaze check)
        counts["written"] += 1
        counts["persons"] += len(job.slots)
    return counts
