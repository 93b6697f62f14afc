"""The pose stage's estimators and person detectors behind one interface.

An estimator is called as ``estimator(bgr, boxes) -> (N, 17, 3)`` COCO-17 ``[u, v, conf]``
frame pixels (NaN ``u, v`` and conf 0 for a joint it does not give) and has ``path`` (its
model file) and ``channel_order`` (what :func:`gtd.pose.pose_signature` records):
:class:`gtd.pose.RTMPose` (ONNX Runtime, needs its ONNX file) and
:class:`gtd.blazepose.BlazePose` (LiteRT, files from ``bash scripts/setup.sh pose``; it also
takes rotated ROIs: ``estimator(bgr, boxes, rois)``). A detector is called as
``detector(bgr) -> (M, 5)`` ``[x0, y0, x1, y1, score]`` and has ``path`` and ``kind``:
:class:`gtd.pose.PersonDetector` (YOLOX / RTMDet ONNX) and
:class:`gtd.blazepose.BlazePoseDetector` (no weights flag; it also gives each person's ROI).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from gtd.pose import PoseError, estimate

ESTIMATORS = ("blazepose", "rtmpose")
DETECTOR_KINDS = ("yolox", "rtmdet", "blazepose")


class Estimator(Protocol):
    path: Any
    channel_order: str

    def __call__(self, bgr: np.ndarray, boxes: np.ndarray) -> np.ndarray: ...


def default_estimator(weights: str | None) -> str:
    """``rtmpose`` when an ONNX file is given, else ``blazepose``."""
    return "rtmpose" if weights else "blazepose"


def build_estimator(estimator: str | None, weights: str = "", pose_models: str = "", device: str = "cpu",
                    channel_order: str = "rgb", threads: int = 0, weights_flag: str = "--weights"):
    """The estimator ``estimator`` (None: :func:`default_estimator`).

    Raises:
        PoseError: unknown name, RTMPose without its ONNX file, an ONNX file given to BlazePose,
            or the model files / runtime missing (one line naming the set-up command).
    """
    name = estimator or default_estimator(weights)
    if name not in ESTIMATORS:
        raise PoseError(f"--estimator must be one of {', '.join(ESTIMATORS)}, got {name!r}")
    if name == "rtmpose":
        if not weights:
            raise PoseError(f"--estimator rtmpose needs its ONNX file: {weights_flag} POSE.onnx")
        from gtd.pose import RTMPose

        return RTMPose(weights, device=device, channel_order=channel_order, threads=threads)
    if weights:
        raise PoseError(f"{weights_flag} is an RTMPose ONNX file; --estimator blazepose uses its own model "
                        f"files (leave {weights_flag} out, or use --estimator rtmpose)")
    if channel_order != "rgb":
        raise PoseError("--channel-order applies to RTMPose only (BlazePose reads RGB)")
    from gtd.blazepose import BlazePose

    return BlazePose(pose_models or None, threads=threads)


def build_detector(kind: str, det_weights: str = "", pose_models: str = "", device: str = "cpu", threads: int = 0):
    """A person detector: BlazePose's (``kind`` "blazepose", no weights), an ONNX one
    (``det_weights`` with ``kind`` yolox / rtmdet), or None (no ``det_weights``, another kind).

    Raises:
        PoseError: unknown kind, weights given to the BlazePose detector, files missing.
    """
    if kind not in DETECTOR_KINDS:
        raise PoseError(f"--det-kind must be one of {', '.join(DETECTOR_KINDS)}, got {kind!r}")
    if kind == "blazepose":
        if det_weights:
            raise PoseError("--det-kind blazepose uses BlazePose's own detector: leave --det-weights out")
        from gtd.blazepose import BlazePoseDetector

        return BlazePoseDetector(pose_models or None, threads=threads)
    if not det_weights:
        return None
    from gtd.pose import PersonDetector

    return PersonDetector(det_weights, kind=kind, device=device, threads=threads)


def detect_and_estimate(pose, detector, bgr: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Every person of a frame with no annotations: key points and person boxes. Without a
    detector the whole frame is one person box."""
    h, w = bgr.shape[:2]
    rois = None
    if detector is None:
        boxes = np.array([[0.0, 0.0, w, h]])
    elif hasattr(detector, "detect"):
        dets = detector.detect(bgr)
        rois = [d.roi for d in dets]
        boxes = np.array([r.box() for r in rois]).reshape(-1, 4)
    else:
        boxes = detector(bgr)[:, :4]
    kps = list(estimate(pose, bgr, boxes, rois)) if len(boxes) else []
    return kps, list(boxes)
