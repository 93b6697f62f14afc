"""BlazePose (MediaPipe's pose detector and full landmark model) through LiteRT, top-down.

A trained pose estimator that needs no model hub: the two model files ship inside the
``mediapipe`` 0.10.21 wheel (Apache-2.0); :func:`fetch_models` (``python -m gtd.blazepose
fetch``, run by ``bash scripts/setup.sh pose``) extracts them into :func:`models_dir` and
checks them against the SHA-256 digests pinned here. Nothing is downloaded at run time.
The files run through LiteRT (``ai-edge-litert``); ``mediapipe`` itself is not installed
(it needs numpy < 2 and a second OpenCV). Pre- and post-processing follow MediaPipe's own
graphs (``pose_detection_cpu``, ``pose_detection_to_roi``, ``pose_landmark_by_roi_cpu``,
``tensors_to_pose_landmarks_and_segmentation``):

- **Detector** (:class:`BlazePoseDetector`, ``pose_detection.tflite``): the frame is
  letterboxed (centred, the rest black) to 224 x 224 RGB scaled to [-1, 1]; 2254 SSD anchors
  (:func:`ssd_anchors`: 5 layers, strides 8, 16, 32, 32, 32, scales 0.1484375 to 0.75, two
  anchors per cell, fixed size 1); per anchor a box and 4 key points regressed in 224ths of
  the anchor (``reverse_output_order``: x first), the score ``sigmoid(clip(logit, +-100))``
  kept above :data:`DET_SCORE_MIN` (0.2), weighted non-maximum suppression at IoU 0.3, the
  letterbox removed. Key point 0 is the hip midpoint, key point 1 a point on the full body's
  circle; the box is the face's.
- **ROI** (:class:`Roi`, :func:`roi_from_keypoints`): a square centred on key point 0, side
  ``2 |kp1 - kp0|`` times :data:`ROI_SCALE` (1.25), rotated so that kp0 -> kp1 points up
  (``rotation = 90 deg - atan2(-(y1 - y0), x1 - x0)``). A person box with no detection
  (the head-box prior of ``gtd pose``) gives an upright square ROI on the box's centre, side
  the box's longer side times 1.25 (:func:`roi_from_box`; see :data:`BOX_ROI_SCALE`).
- **Landmarks** (:class:`BlazePose`, ``pose_landmark_full.tflite``): the ROI warped to
  256 x 256 RGB in [0, 1] (bilinear, the border replicated); 39 points x (x, y, z,
  visibility, presence) in crop pixels, refined by the 64 x 64 heatmaps (weighted mean of
  ``sigmoid(heatmap)`` in a 7 x 7 window when its maximum is >= 0.5), mapped back through
  the ROI. The pose flag (a probability) below 0.5 means no person: every joint is
  ``[NaN, NaN, 0]``, as MediaPipe outputs no landmarks then. COCO-17 takes landmarks
  :data:`BLAZE_TO_COCO`; the confidence is ``sigmoid(visibility logit)``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gfie.integrity import file_digest
from gtd.keypoints import NUM_JOINTS
from gtd.pose import PoseError, head_prior_box

# ---------------------------------------------------------------------------------------
# The model files

MEDIAPIPE_VERSION = "0.10.21"
# file name -> (path inside the wheel, SHA-256 of the file)
MODEL_FILES = {
    "pose_detection.tflite": ("mediapipe/modules/pose_detection/pose_detection.tflite",
                              "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c"),
    "pose_landmark_full.tflite": ("mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
                                  "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f"),
}
LICENSE_IN_WHEEL = f"mediapipe-{MEDIAPIPE_VERSION}.dist-info/LICENSE"
LICENSE_FILE = "LICENSE"  # Apache-2.0, copied from the wheel beside the model files
MODELS_ENV = "SYNTHGAZE_MODELS"
SETUP_COMMAND = "bash scripts/setup.sh pose"
# The wheel fetched: one fixed build (the model files are the same in every build of 0.10.21).
WHEEL_TAGS = ("--only-binary=:all:", "--python-version", "3.11", "--implementation", "cp", "--abi", "cp311",
              "--platform", "manylinux_2_28_x86_64")


def models_dir(override: str | os.PathLike | None = None) -> Path:
    """The folder of the BlazePose files: ``override`` (``--pose-models``), else
    ``$SYNTHGAZE_MODELS``, else ``${XDG_CACHE_HOME:-~/.cache}/synthgaze/blazepose``."""
    if override:
        return Path(override).expanduser()
    if os.environ.get(MODELS_ENV):
        return Path(os.environ[MODELS_ENV]).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "synthgaze" / "blazepose"


def model_problem(folder: str | os.PathLike | None = None) -> str | None:
    """Why the BlazePose files of ``folder`` (:func:`models_dir`) cannot be used, or None."""
    d = models_dir(folder)
    for name, (_, digest) in MODEL_FILES.items():
        p = d / name
        if not p.is_file():
            return f"BlazePose model file {p} is missing"
        if file_digest(p)["sha256"] != digest:
            return f"BlazePose model file {p} is corrupt (its SHA-256 is not the pinned one)"
    return None


def models_available(folder: str | os.PathLike | None = None) -> bool:
    """Whether the BlazePose files check out and LiteRT imports."""
    if model_problem(folder) is not None:
        return False
    try:
        _interpreter_class()
    except PoseError:
        return False
    return True


def check_models(folder: str | os.PathLike | None = None) -> Path:
    """The folder of checked model files. Raises PoseError (one line naming the set-up command)."""
    why = model_problem(folder)
    if why:
        raise PoseError(f"{why}: run {SETUP_COMMAND} (it extracts the files from the mediapipe "
                        f"{MEDIAPIPE_VERSION} wheel; --pose-models DIR or ${MODELS_ENV} point elsewhere)")
    return models_dir(folder)


def extract_models(wheel: str | os.PathLike, folder: str | os.PathLike | None = None) -> Path:
    """Copy the model files and the licence out of a mediapipe wheel into ``folder``, checked.

    Raises:
        PoseError: not a zip, a file missing from it, or a digest that does not match.
    """
    d = models_dir(folder)
    d.mkdir(parents=True, exist_ok=True)
    try:
        with zipfile.ZipFile(wheel) as z:
            names = set(z.namelist())
            for name, (inner, digest) in MODEL_FILES.items():
                if inner not in names:
                    raise PoseError(f"{wheel} holds no {inner}: not the mediapipe {MEDIAPIPE_VERSION} wheel")
                data = z.read(inner)
                if hashlib.sha256(data).hexdigest() != digest:
                    raise PoseError(f"{inner} in {wheel} does not match its pinned SHA-256")
                tmp = d / f".{name}.tmp"
                tmp.write_bytes(data)
                os.replace(tmp, d / name)
            if LICENSE_IN_WHEEL in names:
                (d / LICENSE_FILE).write_bytes(z.read(LICENSE_IN_WHEEL))
    except (zipfile.BadZipFile, OSError) as e:
        raise PoseError(f"cannot read the wheel {wheel}: {e}") from None
    return d


def fetch_models(folder: str | os.PathLike | None = None, wheel: str | os.PathLike | None = None,
                 quiet: bool = False) -> Path:
    """Make the model files present and checked in ``folder`` (idempotent: nothing is done
    when they already check out). Without ``wheel``, ``pip download mediapipe==0.10.21
    --no-deps`` fetches it into a temporary folder, removed afterwards."""
    d = models_dir(folder)
    if model_problem(d) is None and (d / LICENSE_FILE).is_file():
        if not quiet:
            print(f"BlazePose model files present and checked in {d}")
        return d
    if wheel:
        extract_models(wheel, d)
    else:
        tmp = tempfile.mkdtemp(prefix="mediapipe-wheel-")
        try:
            cmd = [sys.executable, "-m", "pip", "download", "-q", "--disable-pip-version-check", "--no-deps",
                   *WHEEL_TAGS, "-d", tmp, f"mediapipe=={MEDIAPIPE_VERSION}"]
            r = subprocess.run(cmd, check=False, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            wheels = sorted(Path(tmp).glob("mediapipe-*.whl"))
            if r.returncode != 0 or not wheels:
                last = (r.stdout.strip().splitlines() or ["no wheel"])[-1]
                raise PoseError(f"pip download mediapipe=={MEDIAPIPE_VERSION} failed: {last[:300]}")
            extract_models(wheels[0], d)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    check_models(d)
    if not quiet:
        print(f"BlazePose model files extracted and checked in {d} (Apache-2.0, {LICENSE_FILE} beside them)")
    return d


# ---------------------------------------------------------------------------------------
# LiteRT


def _interpreter_class():
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        raise PoseError(f"BlazePose needs LiteRT (ai-edge-litert): run {SETUP_COMMAND}") from None
    return Interpreter


class _Model:
    """One .tflite file in a LiteRT interpreter (one float32 input)."""

    def __init__(self, path: Path, threads: int = 0) -> None:
        cls = _interpreter_class()
        self.path = path
        try:
            self.interp = cls(model_path=str(path), num_threads=threads or None)
            self.interp.allocate_tensors()
        except (RuntimeError, ValueError) as e:
            raise PoseError(f"LiteRT cannot load {path}: {str(e).strip()[:200]}: run {SETUP_COMMAND}") from None
        self.input = self.interp.get_input_details()[0]
        self.outputs = {o["name"]: o["index"] for o in self.interp.get_output_details()}

    def __call__(self, x: np.ndarray) -> dict[str, np.ndarray]:
        self.interp.set_tensor(self.input["index"], x.astype(np.float32, copy=False))
        self.interp.invoke()
        return {name: self.interp.get_tensor(i) for name, i in self.outputs.items()}


# ---------------------------------------------------------------------------------------
# Detector: anchors, decoding, NMS (MediaPipe's SsdAnchorsCalculator, TensorsToDetections,
# NonMaxSuppression WEIGHTED, DetectionLetterboxRemoval)

DET_INPUT = 224
DET_SCORE_MIN = 0.2
DET_SCORE_CLIP = 100.0
NMS_IOU = 0.3
ANCHOR_LAYERS = 5
ANCHOR_MIN_SCALE = 0.1484375
ANCHOR_MAX_SCALE = 0.75
ANCHOR_STRIDES = (8, 16, 32, 32, 32)
NUM_ANCHORS = 2254
ROI_SCALE = 1.25  # pose_detection_to_roi: scale_x = scale_y = 1.25, square_long
# A person box (no detection) -> the side of its upright square ROI, in units of the box's
# longer side: MediaPipe's margin, 1.25. Chosen on the default dataset's valid split with
# BlazePose's own detector (`gtd pose --compare --det-kind blazepose`; the head boxes it does
# not match take this ROI), 1.0 / 1.25 / 1.5: found 95.0 / 96.1 / 95.6 %, PCK@0.05 0.684 /
# 0.680 / 0.631, shoulder flips 20.7 / 21.4 / 24.4 % (found x PCK 0.650 / 0.653 / 0.603).
BOX_ROI_SCALE = 1.25


def ssd_anchors() -> np.ndarray:
    """(2254, 2) anchor centres ``(x, y)`` in [0, 1] (widths and heights are 1: fixed size),
    in the order of the model's outputs, as MediaPipe's SsdAnchorsCalculator makes them."""
    out = []
    layer = 0
    n = len(ANCHOR_STRIDES)
    while layer < ANCHOR_LAYERS:
        count = 0
        last = layer
        while last < n and ANCHOR_STRIDES[last] == ANCHOR_STRIDES[layer]:
            count += 2  # aspect ratio 1.0 and the interpolated scale (aspect 1.0)
            last += 1
        fm = int(np.ceil(DET_INPUT / ANCHOR_STRIDES[layer]))
        for y in range(fm):
            for x in range(fm):
                out.extend([((x + 0.5) / fm, (y + 0.5) / fm)] * count)
        layer = last
    return np.array(out, dtype=np.float64)


_ANCHORS: np.ndarray | None = None


def decode_detections(raw: np.ndarray, logits: np.ndarray, anchors: np.ndarray,
                      score_min: float = DET_SCORE_MIN) -> np.ndarray:
    """(2254, 12) regressions and (2254,) score logits -> (M, 13) ``[score, x0, y0, x1, y1,
    kx0, ky0, ..., kx3, ky3]`` in [0, 1] of the (letterboxed) input, score > ``score_min``."""
    raw = np.asarray(raw, dtype=np.float64).reshape(-1, 12)
    scores = 1.0 / (1.0 + np.exp(-np.clip(np.asarray(logits, dtype=np.float64).reshape(-1),
                                          -DET_SCORE_CLIP, DET_SCORE_CLIP)))
    keep = scores > score_min
    r, a, s = raw[keep], anchors[keep], scores[keep]
    xc = r[:, 0] / DET_INPUT + a[:, 0]
    yc = r[:, 1] / DET_INPUT + a[:, 1]
    w, h = r[:, 2] / DET_INPUT, r[:, 3] / DET_INPUT
    kp = r[:, 4:12].reshape(-1, 4, 2) / DET_INPUT + a[:, None, :]
    return np.concatenate([s[:, None], np.stack([xc - w / 2, yc - h / 2, xc + w / 2, yc + h / 2], 1),
                           kp.reshape(-1, 8)], axis=1)


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    iw = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    ih = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    inter = iw * ih
    union = (box[2] - box[0]) * (box[3] - box[1]) + (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]) - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def weighted_nms(dets: np.ndarray, iou_min: float = NMS_IOU) -> np.ndarray:
    """MediaPipe's WEIGHTED non-maximum suppression of (M, 13) detections: from the highest
    score down, every remaining detection overlapping it by IoU > ``iou_min`` joins its
    cluster; the output is the cluster's score-weighted mean box and key points with the
    top detection's score."""
    d = dets[np.argsort(-dets[:, 0], kind="stable")]
    out = []
    while len(d):
        iou = _iou(d[0, 1:5], d[:, 1:5])
        cluster = iou > iou_min
        cluster[0] = True
        c = d[cluster]
        merged = d[0].copy()
        merged[1:] = (c[:, 1:] * c[:, :1]).sum(axis=0) / c[:, 0].sum()
        out.append(merged)
        d = d[~cluster]
    return np.array(out).reshape(-1, 13)


@dataclass
class Roi:
    """A rotated square region of a frame: centre ``(x, y)`` px, side px, rotation (radians,
    clockwise on the image: the ROI's up is the frame's up turned by it)."""

    center: np.ndarray
    size: float
    rotation: float = 0.0

    def corners(self) -> np.ndarray:
        """(4, 2) frame pixels of the crop's corners (top-left, top-right, bottom-right, bottom-left)."""
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        u = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]) * self.size
        return self.center + np.stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]], axis=1)

    def box(self) -> np.ndarray:
        """(4,) axis-aligned box around the ROI, px."""
        p = self.corners()
        return np.concatenate([p.min(axis=0), p.max(axis=0)])

    def to_frame(self, uv: np.ndarray, side: int) -> np.ndarray:
        """(..., 2) crop pixels of a ``side`` x ``side`` crop -> frame pixels (MediaPipe's
        LandmarkProjectionCalculator)."""
        q = np.asarray(uv, dtype=np.float64) / side - 0.5
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        return self.center + self.size * np.stack([c * q[..., 0] - s * q[..., 1], s * q[..., 0] + c * q[..., 1]], -1)

    def matrix(self, side: int) -> np.ndarray:
        """(2, 3) affine map frame pixels -> crop pixels."""
        src = self.to_frame(np.array([[0.0, 0.0], [side, 0.0], [0.0, side]]), side).astype(np.float32)
        dst = np.array([[0.0, 0.0], [side, 0.0], [0.0, side]], dtype=np.float32)
        return cv2.getAffineTransform(src, dst)


def roi_from_keypoints(kp0: np.ndarray, kp1: np.ndarray, scale: float = ROI_SCALE) -> Roi:
    """MediaPipe's AlignmentPointsRectsCalculator + RectTransformationCalculator: frame pixels
    of the hip midpoint ``kp0`` and the full-body circle point ``kp1`` -> the ROI."""
    kp0, kp1 = np.asarray(kp0, dtype=np.float64), np.asarray(kp1, dtype=np.float64)
    d = kp1 - kp0
    rot = np.pi / 2 - np.arctan2(-d[1], d[0])
    rot = float(rot - 2 * np.pi * np.floor((rot + np.pi) / (2 * np.pi)))
    return Roi(kp0, 2.0 * float(np.hypot(*d)) * scale, rot)


def roi_from_box(box: np.ndarray, scale: float = BOX_ROI_SCALE) -> Roi:
    """An upright square ROI on a person box ``[x0, y0, x1, y1]``: its centre, side its longer
    side times ``scale``."""
    b = np.asarray(box, dtype=np.float64).reshape(4)
    return Roi(np.array([b[0] + b[2], b[1] + b[3]]) / 2, max(b[2] - b[0], b[3] - b[1], 1.0) * scale, 0.0)


# A detection is a head box's person when its face box's centre lies inside the head box grown
# by this share of its size on each side (the detector's face box sits up to half a face low).
HEAD_MATCH_GROW = 0.25


@dataclass
class Detection:
    """One person found by :class:`BlazePoseDetector`, frame pixels."""

    score: float
    face_box: np.ndarray  # (4,)
    keypoints: np.ndarray  # (4, 2): hip midpoint, full-body circle point, shoulder midpoint, upper-body point
    roi: Roi


class BlazePoseDetector:
    """BlazePose's person detector (``pose_detection.tflite``) with MediaPipe's processing.

    ``detect(bgr)`` -> :class:`Detection` list (best first); ``__call__(bgr)`` -> (M, 5)
    ``[x0, y0, x1, y1, score]`` (the ROI's axis-aligned box, as :class:`gtd.pose.PersonDetector`
    returns); :meth:`match_heads` assigns detections to annotated head boxes.
    """

    kind = "blazepose"

    def __init__(self, folder: str | os.PathLike | None = None, threads: int = 0) -> None:
        d = check_models(folder)
        self.path = d / "pose_detection.tflite"
        self.model = _Model(self.path, threads)
        global _ANCHORS
        if _ANCHORS is None:
            _ANCHORS = ssd_anchors()
        self.anchors = _ANCHORS

    def preprocess(self, bgr: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """Frame -> ((1, 224, 224, 3) float32 in [-1, 1], scale, (2,) offset): input px = frame px * scale + offset."""
        h, w = bgr.shape[:2]
        k = DET_INPUT / max(h, w)
        off = np.array([(DET_INPUT - w * k) / 2, (DET_INPUT - h * k) / 2])
        m = np.array([[k, 0, off[0]], [0, k, off[1]]])
        img = cv2.warpAffine(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), m, (DET_INPUT, DET_INPUT), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        return (img.astype(np.float32) / 127.5 - 1.0)[None], k, off

    def detect(self, bgr: np.ndarray) -> list[Detection]:
        x, k, off = self.preprocess(bgr)
        out = self.model(x)
        reg = next(v for v in out.values() if v.shape[-1] == 12)
        logit = next(v for v in out.values() if v.shape[-1] == 1)
        dets = weighted_nms(decode_detections(reg, logit, self.anchors))
        found = []
        for d in dets:
            pts = (d[1:].reshape(6, 2) * DET_INPUT - off) / k  # box corners + 4 key points, frame px
            found.append(Detection(float(d[0]), pts[:2].reshape(4), pts[2:], roi_from_keypoints(pts[2], pts[3])))
        return found

    def __call__(self, bgr: np.ndarray) -> np.ndarray:
        dets = self.detect(bgr)
        return np.array([[*d.roi.box(), d.score] for d in dets]).reshape(-1, 5)

    def match_heads(self, bgr: np.ndarray, head_boxes: list[np.ndarray]
                    ) -> tuple[np.ndarray, list[str], list[Roi]]:
        """ROIs for annotated head boxes: each takes the unused detection whose face box centre
        lies inside the head box grown by :data:`HEAD_MATCH_GROW` of its size on each side (the
        nearest to its centre), else the head box's body prior
        (:func:`gtd.pose.head_prior_box`, upright ROI). Returns (P, 4) boxes, sources
        ("detector" / "head_prior") and ROIs."""
        size = (bgr.shape[1], bgr.shape[0])
        dets = self.detect(bgr) if len(head_boxes) else []
        used: set[int] = set()
        boxes, sources, rois = [], [], []
        for hb in head_boxes:
            hb = np.asarray(hb, dtype=np.float64).reshape(4)
            best, best_d = None, np.inf
            grow = HEAD_MATCH_GROW * (hb[2:] - hb[:2])
            for i, d in enumerate(dets):
                c = (d.face_box[:2] + d.face_box[2:]) / 2
                if i in used or not ((hb[:2] - grow <= c).all() and (c <= hb[2:] + grow).all()):
                    continue
                dist = float(np.hypot(*(c - (hb[:2] + hb[2:]) / 2)))
                if dist < best_d:
                    best, best_d = i, dist
            if best is None:
                box = head_prior_box(hb, size)
                boxes.append(box)
                sources.append("head_prior")
                rois.append(roi_from_box(box))
            else:
                used.add(best)
                boxes.append(dets[best].roi.box())
                sources.append("detector")
                rois.append(dets[best].roi)
        return np.array(boxes, dtype=np.float64).reshape(-1, 4), sources, rois


# ---------------------------------------------------------------------------------------
# Landmarks

LANDMARK_INPUT = 256
NUM_LANDMARKS = 39
HEATMAP_KERNEL = 7
HEATMAP_MIN_CONF = 0.5
POSE_PRESENCE_MIN = 0.5
# COCO-17 joint j is BlazePose landmark BLAZE_TO_COCO[j]
BLAZE_TO_COCO = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))


def refine_from_heatmap(xy: np.ndarray, heatmap: np.ndarray, kernel: int = HEATMAP_KERNEL,
                        min_conf: float = HEATMAP_MIN_CONF) -> np.ndarray:
    """MediaPipe's RefineLandmarksFromHeatmapCalculator: (L, 2) normalised crop coordinates and
    (Hm, Wm, L) heatmap logits -> refined (L, 2)."""
    hm_h, hm_w, n = heatmap.shape
    out = np.array(xy, dtype=np.float64)
    off = (kernel - 1) // 2
    for i in range(min(n, len(out))):
        col, row = int(out[i, 0] * hm_w), int(out[i, 1] * hm_h)
        if not (0 <= col < hm_w and 0 <= row < hm_h):
            continue
        r0, r1 = max(0, row - off), min(hm_h, row + off + 1)
        c0, c1 = max(0, col - off), min(hm_w, col + off + 1)
        conf = _sigmoid(heatmap[r0:r1, c0:c1, i].astype(np.float64))
        total = conf.sum()
        if conf.max() >= min_conf and total > 0:
            rows, cols = np.mgrid[r0:r1, c0:c1]
            out[i] = [(cols * conf).sum() / hm_w / total, (rows * conf).sum() / hm_h / total]
    return out


class BlazePose:
    """BlazePose's full landmark model (``pose_landmark_full.tflite``), top-down, COCO-17.

    ``__call__(bgr, boxes, rois=None)`` -> (N, 17, 3) ``[u, v, conf]`` frame pixels, the same
    interface as :class:`gtd.pose.RTMPose`; ``rois`` (from :class:`BlazePoseDetector`) replace
    the upright ROIs made from ``boxes``.
    """

    channel_order = "rgb"
    accepts_rois = True

    def __init__(self, folder: str | os.PathLike | None = None, threads: int = 0,
                 box_scale: float = BOX_ROI_SCALE) -> None:
        d = check_models(folder)
        self.path = d / "pose_landmark_full.tflite"
        self.model = _Model(self.path, threads)
        self.box_scale = box_scale
        names = sorted(self.model.outputs)
        shapes = {n: tuple(self.model.interp.get_tensor(self.model.outputs[n]).shape) for n in names}
        self._lm = next(n for n, s in shapes.items() if s == (1, NUM_LANDMARKS * 5))
        self._flag = next(n for n, s in shapes.items() if s == (1, 1))
        self._heat = next(n for n, s in shapes.items() if len(s) == 4 and s[-1] == NUM_LANDMARKS)

    def crop(self, bgr: np.ndarray, roi: Roi) -> np.ndarray:
        """(1, 256, 256, 3) float32 RGB in [0, 1] of the ROI (bilinear, border replicated)."""
        img = cv2.warpAffine(bgr, roi.matrix(LANDMARK_INPUT), (LANDMARK_INPUT, LANDMARK_INPUT),
                             flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return (cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0)[None]

    def landmarks(self, bgr: np.ndarray, roi: Roi) -> tuple[np.ndarray, float]:
        """All 39 landmarks ``[u, v, z, visibility, presence]`` (frame px; probabilities) of one
        ROI, and the pose flag."""
        out = self.model(self.crop(bgr, roi))
        lm = out[self._lm].reshape(NUM_LANDMARKS, 5).astype(np.float64)
        xy = refine_from_heatmap(lm[:, :2] / LANDMARK_INPUT, out[self._heat][0])
        res = np.empty_like(lm)
        res[:, :2] = roi.to_frame(xy * LANDMARK_INPUT, LANDMARK_INPUT)
        res[:, 2] = lm[:, 2] / LANDMARK_INPUT * roi.size
        res[:, 3:] = _sigmoid(lm[:, 3:])
        return res, float(out[self._flag].reshape(-1)[0])

    def __call__(self, bgr: np.ndarray, boxes: np.ndarray, rois: list[Roi] | None = None) -> np.ndarray:
        if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise ValueError(f"the frame must be (H, W, 3) uint8 BGR, got {bgr.shape} {bgr.dtype}")
        if rois is None:
            rois = [roi_from_box(b, self.box_scale) for b in np.asarray(boxes, dtype=np.float64).reshape(-1, 4)]
        out = np.zeros((len(rois), NUM_JOINTS, 3))
        for n, roi in enumerate(rois):
            lm, flag = self.landmarks(bgr, roi)
            if flag < POSE_PRESENCE_MIN:
                out[n, :, :2] = np.nan
                continue
            sel = lm[list(BLAZE_TO_COCO)]
            out[n, :, :2] = sel[:, :2]
            out[n, :, 2] = sel[:, 3]
        return out


def main(argv: list[str] | None = None) -> int:
    """``python -m gtd.blazepose fetch [--dir DIR] [--wheel WHEEL]``: extract the model files."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m gtd.blazepose",
                                description="Extract BlazePose's model files from the mediapipe wheel and check them.")
    p.add_argument("command", choices=("fetch", "check"))
    p.add_argument("--dir", default="", help=f"target folder (default ${MODELS_ENV}, else the user cache)")
    p.add_argument("--wheel", default="", help="a mediapipe 0.10.21 wheel already downloaded (default: pip download)")
    a = p.parse_args(argv)
    try:
        if a.command == "fetch":
            fetch_models(a.dir or None, a.wheel or None)
        else:
            print(check_models(a.dir or None))
    except PoseError as e:
        print(f"python -m gtd.blazepose {a.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
