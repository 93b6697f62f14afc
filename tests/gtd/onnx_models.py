"""Small ONNX models with exactly RTMPose's and rtmlib's person detectors' I/O, built with
``onnx.helper`` (no trained weights): their outputs are known functions of the input image,
so the tests know where every joint and box must come back in frame pixels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

POSE_W, POSE_H = 192, 256
BAND = 15  # joint k reads crop rows [15 k, 15 k + 15)
SCORE_SCALE = 0.07
RTM_MEAN, RTM_STD = np.array([123.675, 116.28, 103.53]), np.array([58.395, 57.12, 57.375])


def _save(graph: onnx.GraphProto, path: Path) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _const(name: str, value: np.ndarray) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(np.asarray(value), name))


def constant_pose_model(path: Path, bins_x: np.ndarray, bins_y: np.ndarray, peak: float = 0.9,
                        input_hw: tuple[int, int] = (POSE_H, POSE_W), joints: int = 17) -> Path:
    """simcc_x / simcc_y peak (value ``peak``, 0.05 elsewhere) at the given bins, whatever the image."""
    h, w = input_hw
    sx = np.full((1, joints, 2 * w), 0.05, np.float32)
    sy = np.full((1, joints, 2 * h), 0.05, np.float32)
    sx[0, np.arange(joints), np.asarray(bins_x)] = peak
    sy[0, np.arange(joints), np.asarray(bins_y)] = peak
    nodes = [
        helper.make_node("ReduceMean", ["input"], ["m"], keepdims=0),  # () : the output depends on the input
        _const("zero", np.float32(0.0)),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        _const("cx", sx), _const("cy", sy),
        helper.make_node("Add", ["cx", "z"], ["simcc_x"]),
        helper.make_node("Add", ["cy", "z"], ["simcc_y"]),
    ]
    graph = helper.make_graph(
        nodes, "const_pose", [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, [1, joints, 2 * w]),
         helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, [1, joints, 2 * h])])
    return _save(graph, path)


def band_pose_model(path: Path, channel_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> Path:
    """Joint k = the brightest pixel of crop rows [15 k, 15 k + 15): its column and row profiles
    (max over the band) are the SimCC vectors, each crop pixel filling its two bins, so the
    first argmax is bin 2 * column (2 * row): the joint decodes at that crop pixel. Brightness
    is ``sum_c weight_c * input_c`` shifted so that black scores -0.0035 and any pixel value
    of 1 or more in a weighted channel scores above 0 (white about 0.9 with all channels)."""
    black = float(np.sum(np.array(channel_weights) * (-RTM_MEAN / RTM_STD)))
    mask = np.full((1, 17, POSE_H, POSE_W), -1e4, np.float32)
    for k in range(17):
        mask[0, k, BAND * k:BAND * (k + 1)] = 0.0

    def upsample(src: str, n: int, out: str) -> list[onnx.NodeProto]:
        return [helper.make_node("Unsqueeze", [src, "last"], [src + "_u"]),
                helper.make_node("Concat", [src + "_u", src + "_u"], [src + "_c"], axis=-1),
                _const(src + "_shape", np.array([1, 17, 2 * n], np.int64)),
                helper.make_node("Reshape", [src + "_c", src + "_shape"], [out])]

    nodes = [
        _const("w", np.array(channel_weights, np.float32).reshape(1, 3, 1, 1)),
        helper.make_node("Mul", ["input", "w"], ["weighted"]),
        _const("axis1", np.array([1], np.int64)),
        helper.make_node("ReduceSum", ["weighted", "axis1"], ["gray0"], keepdims=1),  # (1, 1, H, W)
        _const("offset", np.float32(-black - 0.05)),
        helper.make_node("Add", ["gray0", "offset"], ["gray"]),
        _const("mask", mask),
        helper.make_node("Add", ["gray", "mask"], ["banded"]),  # (1, 17, H, W)
        helper.make_node("ReduceMax", ["banded"], ["px"], axes=[2], keepdims=0),  # (1, 17, W)
        helper.make_node("ReduceMax", ["banded"], ["py"], axes=[3], keepdims=0),  # (1, 17, H)
        _const("last", np.array([-1], np.int64)),
        *upsample("px", POSE_W, "sx"), *upsample("py", POSE_H, "sy"),
        _const("scale", np.float32(SCORE_SCALE)),
        helper.make_node("Mul", ["sx", "scale"], ["simcc_x"]),
        helper.make_node("Mul", ["sy", "scale"], ["simcc_y"]),
    ]
    graph = helper.make_graph(
        nodes, "band_pose", [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, POSE_H, POSE_W])],
        [helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, [1, 17, 2 * POSE_W]),
         helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, [1, 17, 2 * POSE_H])])
    return _save(graph, path)


def crop_pixel_of(point: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Where rtmlib's crop puts a frame point, computed from rtmlib's definition (independent
    of gtd.pose): centre and 1.25-padded size of the box, widened to 3:4, scale 192 / width."""
    x0, y0, x1, y1 = box
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    w, h = (x1 - x0) * 1.25, (y1 - y0) * 1.25
    if w > h * 0.75:
        h = w / 0.75
    else:
        w = h * 0.75
    return (np.asarray(point, float) - c) * (POSE_W / w) + np.array([POSE_W / 2, POSE_H / 2])


def detector_model(path: Path, decoys: list[list[float]] | None = None, size: int = 640, output_dim: int = 5
                   ) -> Path:
    """rtmlib's end-to-end person detector I/O: input (1, 3, size, size) raw BGR values, outputs
    dets (1, N, 5) and labels (1, N). Detection 0 is the bounding box of the pixels brighter
    than 200 in any channel (in input pixels, [x0, y0, x1 + 1, y1 + 1], score 0.9); the
    ``decoys`` (input pixels, with their scores) follow unchanged."""
    decoys = decoys or []
    nodes = [
        helper.make_node("ReduceMax", ["input"], ["gray"], axes=[1], keepdims=1),  # (1, 1, S, S)
        _const("thr", np.float32(200.0)),
        helper.make_node("Greater", ["gray", "thr"], ["bright_b"]),
        helper.make_node("Cast", ["bright_b"], ["bright"], to=TensorProto.FLOAT),
        helper.make_node("ReduceMax", ["bright"], ["colp"], axes=[2], keepdims=0),  # (1, 1, S)
        helper.make_node("ReduceMax", ["bright"], ["rowp"], axes=[3], keepdims=0),
    ]
    parts = []
    for prof, a, b in (("colp", "x0", "x1"), ("rowp", "y0", "y1")):
        nodes += [helper.make_node("ArgMax", [prof], [a + "_i"], axis=2, keepdims=1, select_last_index=0),
                  helper.make_node("ArgMax", [prof], [b + "_i"], axis=2, keepdims=1, select_last_index=1),
                  helper.make_node("Cast", [a + "_i"], [a], to=TensorProto.FLOAT),
                  helper.make_node("Cast", [b + "_i"], [b + "_l"], to=TensorProto.FLOAT)]
    nodes += [_const("one", np.float32(1.0)),
              helper.make_node("Add", ["x1_l", "one"], ["x1"]), helper.make_node("Add", ["y1_l", "one"], ["y1"]),
              _const("score", np.full((1, 1, 1), 0.9, np.float32))]
    parts = ["x0", "y0", "x1", "y1", "score"]
    if output_dim != 5:
        nodes.append(_const("extra", np.zeros((1, 1, output_dim - 5), np.float32)))
        parts.append("extra")
    nodes.append(helper.make_node("Concat", parts, ["det0"], axis=2))  # (1, 1, 5)
    outs = ["det0"]
    if decoys:
        nodes.append(_const("decoys", np.array(decoys, np.float32).reshape(1, -1, 5)))
        outs.append("decoys")
    n = 1 + len(decoys)
    nodes += [helper.make_node("Concat", outs, ["dets"], axis=1),
              _const("labels", np.zeros((1, n), np.int64))]
    graph = helper.make_graph(
        nodes, "det", [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("dets", TensorProto.FLOAT, [1, n, output_dim]),
         helper.make_tensor_value_info("labels", TensorProto.INT64, [1, n])])
    return _save(graph, path)
