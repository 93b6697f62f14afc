"""The paper's qualitative figure for any predictor: four panels per sample, a contact sheet, PLYs.

``python -m gtd visualize --root DATA --split test --predictor RUN/model.pt|oracle|center
--out DIR [--n 16] [--select worst|best|random] [--ply]``. Per sample, left to right, as in
the qualitative figure of Toaiari et al.:

1. **depth input**: the S x S depth map the gaze module reads (TURBO colours, near = red,
   invalid = black), stretched back to the frame's aspect with nearest-neighbour pixels.
2. **pose**: the normalised upper-body skeleton the gaze module reads (neck at the origin,
   neck-hip distance 1; :func:`gtd.geometry.normalize_pose`) on black, placed by
   :func:`skeleton_pixels`; left joints orange, right joints green, the nose white.
3. **scene**: the image the heatmap module reads (every head box blurred, unless the
   checkpoint was trained with ``--no-blur``) with the predicted heatmap overlaid (JET,
   opacity following the heat), the eye (yellow), the true 2D target (red cross, red line
   from the eye) and the predicted one (blue cross: the heatmap's argmax, GFIE's 2D
   prediction; blue line: from the eye to the projection of the retrieved 3D target).
4. **point cloud**: the frame's points coloured by that same scene image, the gaze from the
   eye to the true target (red) and to the target retrieved by GFIE's protocol (blue),
   rendered off-screen from beside and above the rays (:mod:`gtd.pointcloud_view`).

Samples are chosen among the evaluated rows (:class:`PredictionKeeper`): the ``n`` worst or
best by a metric (``--by``, default the 3D distance), or ``n`` drawn at random with
``--seed``. The predictions come from :mod:`gtd.evaluate` through its ``on_sample`` hook,
so a figure shows exactly what was scored. The output folder (written whole or not at all)
holds one PNG per sample, ``contact_sheet.png``, ``visualize.json`` (what was shown, with
every sample's metrics) and, with ``--ply``, ``*_points.ply`` + ``*_rays.ply`` per sample.
"""

from __future__ import annotations

import heapq
import json
import logging
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gtd.data import GFIEDataset
from gtd.geometry import POSE_JOINTS
from gtd.transforms import IMAGENET_MEAN, IMAGENET_STD

log = logging.getLogger(__name__)

SELECTIONS = ("worst", "best", "random")
SELECT_METRICS = ("dist_3d", "angle_deg", "dist_2d", "auc", "gaze_angle_deg")
HIGHER_IS_BETTER = frozenset({"auc"})
MARKER = "visualize.json"
COMMAND = "gtd visualize"  # the signature in MARKER (gtd.outputs)
PANEL_HEIGHT = 240  # pixels of every panel of a figure
CLOUD_SIZE = (320, 240)  # (width, height) of the point-cloud view
MAX_DISPLAY_SIDE = 1280  # the scene image is shown at most this wide (or high)
PLY_MAX_POINTS = 600_000  # the PLY point cloud subsamples the depth map to at most about this many
CONTACT_SCALE = 0.5  # figures are shrunk this much on the contact sheet
CONTACT_COLUMNS = 2
# skeleton panel: the box around the valid joints and the neck (origin) fills this fraction of
# the panel, and is at least MIN_SKELETON_EXTENT neck-hip distances wide (a lone joint is not blown up)
SKELETON_FILL = 0.8
MIN_SKELETON_EXTENT = 1.5
JOINT_RADIUS = 4
# BGR colours
TRUE_BGR = (30, 30, 230)
PRED_BGR = (240, 90, 30)
EYE_BGR = (40, 220, 255)
BONE_BGR = (150, 150, 150)
NOSE_BGR = (255, 255, 255)
LEFT_BGR = (0, 165, 255)
RIGHT_BGR = (80, 220, 80)
TEXT_BGR = (235, 235, 235)
HEATMAP_OPACITY = 0.6


class VisualizeError(ValueError):
    """A visualisation that cannot be made as asked (the message says why and what to do)."""


# ---------------------------------------------------------------------------------------
# Which samples


class PredictionKeeper:
    """An :data:`gtd.evaluate.SampleHook` that keeps ``n`` predictions chosen as they stream past.

    select: ``"worst"`` / ``"best"``: the ``n`` samples with the worst / best value of ``by``
    (lower is better except for ``auc``; ties go to the lower row index); ``"random"``: ``n``
    of the rows ``0 .. n_total - 1`` drawn without replacement from
    ``default_rng(SeedSequence(seed))``. Memory stays bounded by ``n`` whatever the split.
    """

    def __init__(self, n: int, select: str = "worst", by: str = "dist_3d", n_total: int | None = None,
                 seed: int = 0) -> None:
        if int(n) < 1:
            raise VisualizeError(f"n must be >= 1 (--n), got {n}")
        if select not in SELECTIONS:
            raise VisualizeError(f"unknown selection {select!r}; use one of {', '.join(SELECTIONS)}")
        if by not in SELECT_METRICS:
            raise VisualizeError(f"unknown metric {by!r}; use one of {', '.join(SELECT_METRICS)}")
        self.n, self.select, self.by = int(n), select, by
        self._heap: list[tuple[float, int, dict[str, Any]]] = []
        self._wanted: set[int] | None = None
        if select == "random":
            if n_total is None or n_total < 0:
                raise VisualizeError("random selection needs the number of evaluated rows")
            rng = np.random.default_rng(np.random.SeedSequence(int(seed)))
            self._wanted = {int(i) for i in rng.choice(n_total, size=min(self.n, n_total), replace=False)}

    def __call__(self, pred: dict[str, Any]) -> None:
        i = int(pred["index"])
        kept = {**pred, "heatmap": None if pred["heatmap"] is None else np.array(pred["heatmap"], copy=True)}
        if self._wanted is not None:
            if i in self._wanted:
                self._heap.append((0.0, -i, kept))
            return
        if self.by not in pred["row"]:
            raise VisualizeError(f"the predictor's rows have no {self.by!r} (they have "
                                 f"{', '.join(sorted(pred['row']))}); choose another --by")
        v = float(pred["row"][self.by])
        bad = -v if self.by in HIGHER_IS_BETTER else v
        key = (bad if self.select == "worst" else -bad, -i)  # larger = kept first
        if len(self._heap) < self.n:
            heapq.heappush(self._heap, (*key, kept))
        elif key > self._heap[0][:2]:
            heapq.heapreplace(self._heap, (*key, kept))

    def selected(self) -> list[dict[str, Any]]:
        """The kept predictions: worst (or best) first; random ones by row index."""
        if self._wanted is not None:
            return [p for _, _, p in sorted(self._heap, key=lambda t: -t[1])]
        return [p for _, _, p in sorted(self._heap, key=lambda t: (t[0], t[1]), reverse=True)]


# ---------------------------------------------------------------------------------------
# What one sample's figure shows


@dataclass(frozen=True)
class SampleView:
    """The inputs and labels a figure shows for one dataset row (numpy).

    scene: (h, w, 3) uint8 RGB, the image the heatmap module sees (blurred heads), at the
        frame's aspect. depth_input: (S, S) float32 metres, the gaze module's depth map, 0 =
        invalid. depth: (H, W) float32 metres, the full-resolution depth, 0 = invalid.
    keypoints: (J, 2) float32 normalised pose and keypoints_valid (J,) bool, or both None.
    intrinsics: (4,) ``[fx, fy, cx, cy]``. eye_xyz, target_xyz: (3,) metres. eye_uv,
        target_uv: (2,) normalised by ``(W, H)``. index, scene_id, frame_id, person_index: ints.
    """

    scene: np.ndarray
    depth_input: np.ndarray
    depth: np.ndarray
    keypoints: np.ndarray | None
    keypoints_valid: np.ndarray | None
    intrinsics: np.ndarray
    eye_xyz: np.ndarray
    target_xyz: np.ndarray
    eye_uv: np.ndarray
    target_uv: np.ndarray
    index: int
    scene_id: int
    frame_id: int
    person_index: int


def display_dataset(ds: GFIEDataset) -> GFIEDataset:
    """A copy of ``ds`` (same rows, no augmentation) whose samples are made for display.

    Its scene image is square with the frame's longer side (at most
    :data:`MAX_DISPLAY_SIDE`), blurred by the same rule as ``ds``; it reads key points even
    when ``ds`` does not (a head-crop model, a reference predictor), from the detector-like
    ones of the extras, when the split has extras; it makes the scene image even for a model
    that reads none (a gaze-only checkpoint); no head crop.
    """
    w, h = ds.image_size or (MAX_DISPLAY_SIDE, MAX_DISPLAY_SIDE)
    cfg = ds.config
    kp = cfg.keypoints if cfg.keypoints is not None else ("detected" if ds.has_extras else None)
    side = int(min(max(w, h), MAX_DISPLAY_SIDE))
    return GFIEDataset(ds.root, ds.split, replace(cfg, image_size=side, head_crop_size=None, keypoints=kp, scene=True),
                       train=False)


def load_view(model_ds: GFIEDataset, display_ds: GFIEDataset, i: int) -> SampleView:
    """What the figure of row ``i`` shows: the model's inputs (``model_ds``) and the display
    image and key points (``display_ds``, from :func:`display_dataset`)."""
    m = model_ds.sample(i)
    d = display_ds.sample(i)
    ev = model_ds.load_eval(i)
    big_h, big_w = ev["image_size"]
    img = d["image"].numpy().transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN  # (D, D, 3) RGB
    img = (np.clip(img, 0.0, 1.0) * 255.0).round().astype(np.uint8)
    side = img.shape[0]
    size = (side, max(1, round(side * big_h / big_w))) if big_w >= big_h else (
        max(1, round(side * big_w / big_h)), side)
    scene = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    has_kp = "keypoints" in d
    return SampleView(
        scene=scene, depth_input=m["depth"][0].numpy(), depth=ev["depth"],
        keypoints=d["keypoints"].numpy() if has_kp else None,
        keypoints_valid=d["keypoints_valid"].numpy() if has_kp else None,
        intrinsics=np.asarray(ev["intrinsics"], dtype=np.float64),
        eye_xyz=np.asarray(ev["eye_xyz"], dtype=np.float64), target_xyz=np.asarray(ev["target_xyz"]),
        eye_uv=np.asarray(ev["eye_uv"]), target_uv=np.asarray(ev["target_uv"]), index=int(ev["index"]),
        scene_id=int(ev["scene_id"]), frame_id=int(ev["frame_id"]), person_index=int(ev["person_index"]))


# ---------------------------------------------------------------------------------------
# Panels (pure functions: arrays in, BGR uint8 images out)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    """Write ``text`` at the top-left of ``img`` (in place) on a dark strip."""
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.42, 1)
    cv2.rectangle(img, (0, 0), (min(tw + 8, img.shape[1]), th + base + 6), (0, 0, 0), -1)
    cv2.putText(img, text, (4, th + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.42, TEXT_BGR, 1, cv2.LINE_AA)
    return img


# Each panel's legend: (symbol, BGR colour, text); symbols: dot, cross, xcross, line, ramp (the
# depth colours, near to far). compose_figure draws them at the bottom-left of the panels.
PANEL_LEGENDS: dict[str, list[tuple[str, tuple[int, int, int], str]]] = {
    "depth": [("ramp", (0, 0, 0), "near .. far"), ("dot", (0, 0, 0), "black: no depth")],
    "pose": [("dot", LEFT_BGR, "left"), ("dot", RIGHT_BGR, "right"), ("dot", NOSE_BGR, "nose")],
    "scene": [("dot", EYE_BGR, "eye"), ("xcross", TRUE_BGR, "true target"),
              ("cross", PRED_BGR, "predicted (heatmap peak)")],
    "cloud": [("line", TRUE_BGR, "true ray"), ("line", PRED_BGR, "predicted ray")],
}
LEGEND_LINE = 14  # pixels per legend entry


def legend(img: np.ndarray, entries: list[tuple[str, tuple[int, int, int], str]]) -> np.ndarray:
    """Draw ``entries`` (see :data:`PANEL_LEGENDS`) as a legend at the bottom-left of ``img``, in
    place, on a dark box: each symbol in its colour, then its text."""
    from gfie.preview import colorize_depth

    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.38
    width = max(cv2.getTextSize(t, font, scale, 1)[0][0] for _, _, t in entries) + 30
    h, w = img.shape[:2]
    top = h - LEGEND_LINE * len(entries) - 6
    cv2.rectangle(img, (0, top), (min(width, w - 1), h - 1), (16, 16, 16), -1)
    for k, (symbol, color, text) in enumerate(entries):
        cy = top + 3 + LEGEND_LINE * k + LEGEND_LINE // 2
        if symbol == "dot":
            cv2.circle(img, (11, cy), 4, color, -1, cv2.LINE_AA)
            if color == (0, 0, 0):
                cv2.circle(img, (11, cy), 4, BONE_BGR, 1, cv2.LINE_AA)
        elif symbol in ("cross", "xcross"):
            kind = cv2.MARKER_CROSS if symbol == "cross" else cv2.MARKER_TILTED_CROSS
            cv2.drawMarker(img, (11, cy), color, kind, 10, 2, cv2.LINE_AA)
        elif symbol == "line":
            cv2.line(img, (4, cy), (19, cy), color, 2, cv2.LINE_AA)
        elif symbol == "ramp":
            ramp = colorize_depth(np.linspace(1.0, 2.0, 16, dtype=np.float32)[None].repeat(6, axis=0))
            img[cy - 3:cy + 3, 4:20] = ramp
        else:
            raise ValueError(f"unknown legend symbol {symbol!r}")
        cv2.putText(img, text, (24, cy + 4), font, scale, TEXT_BGR, 1, cv2.LINE_AA)
    return img


def depth_panel(depth_input: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """depth_input: (S, S) metres, 0 = invalid -> (height, width, 3) uint8 BGR, ``size`` = (width,
    height); TURBO colours (near = red), invalid black, nearest-neighbour upscaling."""
    from gfie.preview import colorize_depth

    d = np.asarray(depth_input, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth_input must be (S, S), got shape {d.shape}")
    return np.ascontiguousarray(cv2.resize(colorize_depth(d), size, interpolation=cv2.INTER_NEAREST))


def skeleton_pixels(keypoints: np.ndarray, valid: np.ndarray, side: int) -> np.ndarray:
    """Where :func:`skeleton_panel` draws each normalised joint, (J, 2) float64 ``(x, y)`` pixels.

    With ``lo``, ``hi`` the corners of the box around the valid joints and the origin (the
    neck), ``extent = max(max(hi - lo), MIN_SKELETON_EXTENT)`` and ``scale = SKELETON_FILL *
    side / extent``, joint ``p`` goes to ``side / 2 + (p - (lo + hi) / 2) * scale``: the box is
    centred and the skeleton keeps its proportions (normalised y points down, as image rows).
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    if kp.ndim != 2 or kp.shape[1] != 2 or ok.shape != kp.shape[:1]:
        raise ValueError(f"keypoints must be (J, 2) with valid (J,), got {kp.shape} and {ok.shape}")
    pts = np.vstack([kp[ok], np.zeros((1, 2))])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = max(float((hi - lo).max()), MIN_SKELETON_EXTENT)
    scale = SKELETON_FILL * side / extent
    return side / 2.0 + (kp - (lo + hi) / 2.0) * scale


def joint_color(j: int) -> tuple[int, int, int]:
    """BGR colour of COCO-17 joint ``j``: the nose white, left joints (odd) orange, right green."""
    return NOSE_BGR if j == 0 else (LEFT_BGR if j % 2 == 1 else RIGHT_BGR)


def skeleton_panel(keypoints: np.ndarray | None, valid: np.ndarray | None, side: int = PANEL_HEIGHT
                   ) -> np.ndarray:
    """The normalised skeleton on black: (side, side, 3) uint8 BGR.

    keypoints: (J, 2) normalised (J = 13 or 17, COCO-17 order), valid: (J,) bool; None draws
    a note that there are no key points. Bones (grey, both ends valid) first, then each valid
    joint as a filled disc of :data:`JOINT_RADIUS` in :func:`joint_color` centred on
    :func:`skeleton_pixels`; missing joints are not drawn.
    """
    from gtd.keypoints import COCO17_BONES

    img = np.zeros((side, side, 3), dtype=np.uint8)
    if keypoints is None or valid is None or not np.any(valid):
        cv2.putText(img, "no key points", (8, side // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5, TEXT_BGR, 1,
                    cv2.LINE_AA)
        return img
    n = len(keypoints)
    if n not in POSE_JOINTS.values():
        raise ValueError(f"keypoints must hold {sorted(POSE_JOINTS.values())} joints, got {n}")
    px = np.round(skeleton_pixels(keypoints, valid, side)).astype(int)
    for a, b in COCO17_BONES:
        if a < n and b < n and valid[a] and valid[b]:
            cv2.line(img, tuple(px[a]), tuple(px[b]), BONE_BGR, 2, cv2.LINE_AA)
    for j in range(n):
        if valid[j]:
            cv2.circle(img, tuple(px[j]), JOINT_RADIUS, joint_color(j), -1, cv2.LINE_AA)
    return img


def _uv_px(uv: np.ndarray | None, w: int, h: int) -> tuple[int, int] | None:
    if uv is None or not np.all(np.isfinite(uv)):
        return None
    return round(float(uv[0]) * w), round(float(uv[1]) * h)


def scene_panel(scene: np.ndarray, heatmap: np.ndarray | None, eye_uv: np.ndarray, target_uv: np.ndarray,
                pred_uv: np.ndarray | None, pred_ray_uv: np.ndarray | None, size: tuple[int, int]
                ) -> np.ndarray:
    """The scene with the heatmap and the 2D gaze: (height, width, 3) uint8 BGR, ``size`` = (width, height).

    scene: (h, w, 3) uint8 RGB. heatmap: (hh, ww) covering the whole image, or None (no
    overlay). eye_uv, target_uv: (2,) normalised. pred_uv: the predicted 2D target (blue
    cross) or None. pred_ray_uv: the end of the predicted gaze line from the eye (blue), e.g.
    the projection of the retrieved 3D target, or None.
    """
    w, h = size
    img = cv2.resize(cv2.cvtColor(np.asarray(scene, dtype=np.uint8), cv2.COLOR_RGB2BGR), (w, h),
                     interpolation=cv2.INTER_AREA).astype(np.float32)
    if heatmap is not None:
        hm = cv2.resize(np.asarray(heatmap, dtype=np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        lo, hi = float(hm.min()), float(hm.max())
        t = (hm - lo) / (hi - lo) if hi > lo else np.zeros_like(hm)
        color = cv2.applyColorMap((t * 255).round().astype(np.uint8), cv2.COLORMAP_JET).astype(np.float32)
        a = (HEATMAP_OPACITY * t)[..., None]
        img = img * (1.0 - a) + color * a
    img = np.clip(img, 0, 255).round().astype(np.uint8)
    pe, pt = _uv_px(eye_uv, w, h), _uv_px(target_uv, w, h)
    pp, pr = _uv_px(pred_uv, w, h), _uv_px(pred_ray_uv, w, h)
    if pe and pr:
        cv2.line(img, pe, pr, PRED_BGR, 2, cv2.LINE_AA)
    if pe and pt:
        cv2.line(img, pe, pt, TRUE_BGR, 2, cv2.LINE_AA)
    if pp:
        cv2.drawMarker(img, pp, PRED_BGR, cv2.MARKER_CROSS, 16, 3, cv2.LINE_AA)
    if pt:
        cv2.drawMarker(img, pt, TRUE_BGR, cv2.MARKER_TILTED_CROSS, 16, 3, cv2.LINE_AA)
    if pe:
        cv2.circle(img, pe, 4, EYE_BGR, -1, cv2.LINE_AA)
    return img


def project_uv(points: np.ndarray, intrinsics: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(..., 3) camera-frame points -> (..., 2) normalised ``(u / W, v / H)``; NaN behind the camera.

    image_size: ``(H, W)`` of the full-resolution frame.
    """
    from gfie.camera import Intrinsics, project

    big_h, big_w = image_size
    uv = project(np.asarray(points, dtype=np.float64), Intrinsics.from_gfie(intrinsics, big_w, big_h))
    return uv / np.array([big_w, big_h], dtype=np.float64)


def metric_text(row: dict[str, Any]) -> str:
    """One line of a sample's metrics (those present in ``row``)."""
    parts = []
    if "dist_3d" in row:
        parts.append(f"3D {row['dist_3d']:.2f} m")
    if "angle_deg" in row:
        parts.append(f"angle {row['angle_deg']:.1f} deg")
    if "gaze_angle_deg" in row:
        parts.append(f"gaze {row['gaze_angle_deg']:.1f} deg")
    if "dist_2d" in row:
        parts.append(f"2D {row['dist_2d']:.3f}")
    if "auc" in row:
        parts.append(f"AUC {row['auc']:.3f}")
    return ", ".join(parts)


def scene_thumbnail(view: SampleView, pred: dict[str, Any], width: int) -> np.ndarray:
    """The scene panel of one prediction (a :data:`gtd.evaluate.SampleHook` dict), ``width``
    pixels wide, with the prediction's 2D target and gaze line (see :func:`scene_panel`).

    Without a retrieved point (a gaze-only checkpoint) the blue line is the raw gaze,
    drawn to the true target's distance from the eye.
    """
    from gtd.retrieval import argmax_2d

    h, w = view.scene.shape[:2]
    size = (int(width), max(1, round(width * h / w)))
    image_size = view.depth.shape
    if pred.get("point") is not None:
        end = np.asarray(pred["point"], dtype=np.float64)
    else:
        end = view.eye_xyz + np.asarray(pred["gaze"]) * float(np.linalg.norm(view.target_xyz - view.eye_xyz))
    ray_uv = project_uv(end, view.intrinsics, image_size)
    pred_uv = argmax_2d(pred["heatmap"]) if pred.get("heatmap") is not None else None
    return scene_panel(view.scene, pred.get("heatmap"), view.eye_uv, view.target_uv, pred_uv, ray_uv, size)


def compose_figure(view: SampleView, pred: dict[str, Any], cloud_rgb: np.ndarray | None,
                   title: str = "") -> np.ndarray:
    """The four panels of one sample side by side under a title, each with its legend
    (:data:`PANEL_LEGENDS`): (h, w, 3) uint8 BGR.

    cloud_rgb: the point-cloud view (RGB) or None (a placeholder panel).
    """
    ph = PANEL_HEIGHT
    h, w = view.scene.shape[:2]
    pw = max(1, round(ph * w / h))
    panels = [
        legend(_label(depth_panel(view.depth_input, (pw, ph)), f"depth input {view.depth_input.shape[0]}px"),
               PANEL_LEGENDS["depth"]),
        legend(_label(skeleton_panel(view.keypoints, view.keypoints_valid, ph), "pose (normalised)"),
               PANEL_LEGENDS["pose"]),
        legend(_label(scene_thumbnail(view, pred, pw), "scene + heatmap"), PANEL_LEGENDS["scene"]),
    ]
    if cloud_rgb is not None:
        cloud = cv2.cvtColor(np.asarray(cloud_rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
        cloud = cv2.resize(cloud, (round(ph * cloud.shape[1] / cloud.shape[0]), ph),
                           interpolation=cv2.INTER_AREA)
    else:
        cloud = np.zeros((ph, round(ph * CLOUD_SIZE[0] / CLOUD_SIZE[1]), 3), dtype=np.uint8)
    panels.append(legend(_label(cloud, "point cloud"), PANEL_LEGENDS["cloud"]))
    gap = 4
    width = sum(p.shape[1] for p in panels) + gap * (len(panels) + 1)
    bar = 26
    fig = np.full((bar + ph + gap, width, 3), 32, dtype=np.uint8)
    x = gap
    for p in panels:
        fig[bar:bar + ph, x:x + p.shape[1]] = p
        x += p.shape[1] + gap
    text = title or (f"row {view.index}  scene {view.scene_id} frame {view.frame_id} person "
                     f"{view.person_index}  |  {metric_text(pred['row'])}")
    cv2.putText(fig, text, (gap + 2, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, TEXT_BGR, 1, cv2.LINE_AA)
    return fig


def write_png(path: Path, img: np.ndarray) -> None:
    """Encode ``img`` (uint8 BGR) as PNG into ``path``."""
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise RuntimeError(f"OpenCV failed to encode {path.name}")
    path.write_bytes(buf.tobytes())


def contact_sheet(figures: list[np.ndarray], scale: float = CONTACT_SCALE,
                  columns: int = CONTACT_COLUMNS) -> np.ndarray:
    """All figures, shrunk by ``scale``, on one grid (uint8 BGR), by
    :func:`gfie.preview.contact_sheet`."""
    from gfie.preview import contact_sheet as grid

    width = max(f.shape[1] for f in figures)
    tiles = []
    for f in figures:
        if f.shape[1] != width:  # frames of another aspect: pad to the widest
            f = np.pad(f, ((0, 0), (0, width - f.shape[1]), (0, 0)), constant_values=32)
        tiles.append(cv2.resize(f, (round(width * scale), round(f.shape[0] * scale)),
                                interpolation=cv2.INTER_AREA))
    return grid(tiles, columns=columns)


# ---------------------------------------------------------------------------------------
# The command


def _sample_metrics(row: dict[str, Any]) -> dict[str, float]:
    return {k: float(row[k]) for k in SELECT_METRICS if k in row}


def visualize(root: str | os.PathLike, split: str, predictor: str, out: str | os.PathLike, n: int = 16,
              select: str = "worst", by: str = "dist_3d", ply: bool = False, max_samples: int = 0,
              seed: int = 0, batch_size: int = 32, num_workers: int = 0, device: str = "auto",
              platform: str | None = None, progress: bool = True, overwrite: bool = False) -> dict[str, Any]:
    """Evaluate ``predictor`` on a split and draw the chosen samples (see the module docstring).

    predictor: a ``--predictor`` (:mod:`gtd.predictors`): a full pipeline's checkpoint
    (``RUN/model.pt`` or ``RUN``), ``cone:`` a checkpoint, or a reference predictor. max_samples:
    evaluate (and choose among) the first N rows only (0 = all). overwrite: replace a previous
    output in ``out`` (without it a non-empty ``out`` is refused). Returns the manifest written
    to ``out/visualize.json``.

    Raises VisualizeError (a ValueError) for bad arguments, a gaze-only checkpoint or no
    OpenGL; DatasetError / CheckpointError for bad files. Nothing is written then.
    """
    from tqdm import tqdm

    from gfie.command import refuse_existing
    from gtd import evaluate as E
    from gtd.device import torch_device
    from gtd.outputs import check_output_dir, staged_dir
    from gtd.pointcloud_view import PointCloudViewer, depth_points, view_stride, write_ply
    from gtd.predictors import load_predictor

    if max_samples < 0 or batch_size < 1 or num_workers < 0:
        raise VisualizeError("--max-samples and --num-workers must be >= 0, --batch-size >= 1")
    check_output_dir(out, MARKER, COMMAND)  # another's folder: refused even with overwrite
    refuse_existing(out, "--out", overwrite)  # a previous output: replaced only with overwrite
    PredictionKeeper(n, select, by, n_total=0)  # validates n, select and by before any work
    resolved = load_predictor(predictor, need="figures")
    dev = torch_device(device)
    ds, train_ds = resolved.datasets(root, split)
    info: dict[str, Any] = resolved.info()
    n_eval = len(ds) if max_samples <= 0 else min(max_samples, len(ds))
    if n_eval == 0:
        raise VisualizeError(f"the {split} split of {root} has no rows to draw")
    keeper = PredictionKeeper(n, select, by, n_total=n_eval, seed=seed)
    from synthgaze.render import RenderBackendError

    try:
        viewer = PointCloudViewer(*CLOUD_SIZE, platform=platform)
    except RenderBackendError as e:
        raise VisualizeError(f"the point-cloud view needs OpenGL: {e}") from e
    with viewer:
        rows = resolved.evaluate(ds, train_ds, seed=seed, max_samples=n_eval, batch_size=batch_size,
                                 num_workers=num_workers, device=dev, progress=progress, on_sample=keeper)
        chosen = keeper.selected()
        shown = display_dataset(ds)
        samples, figures = [], []
        with staged_dir(out, MARKER, COMMAND) as tmp:
            for rank, pred in enumerate(tqdm(chosen, desc="figures", disable=not progress, unit="sample")):
                view = load_view(ds, shown, int(pred["index"]))
                big_h, big_w = view.depth.shape
                colors = cv2.resize(view.scene, (big_w, big_h), interpolation=cv2.INTER_LINEAR)
                stride = view_stride(big_h, big_w)
                pts, rgb = depth_points(view.depth, view.intrinsics, colors, stride=stride)
                cloud = viewer.render(pts, rgb, view.eye_xyz, view.target_xyz, pred["point"])
                fig = compose_figure(view, pred, cloud)
                stem = f"{rank:03d}_row{view.index}"
                write_png(tmp / f"{stem}.png", fig)
                figures.append(fig)
                entry = {"rank": rank, "index": view.index, "scene_id": view.scene_id,
                         "frame_id": view.frame_id, "person_index": view.person_index,
                         **_sample_metrics(pred["row"]),
                         "eye_xyz": view.eye_xyz.tolist(), "target_xyz": view.target_xyz.tolist(),
                         "pred_xyz": np.asarray(pred["point"], dtype=np.float64).tolist(),
                         "figure": f"{stem}.png"}
                if ply:
                    ply_stride = view_stride(big_h, big_w, PLY_MAX_POINTS)
                    pts, rgb = depth_points(view.depth, view.intrinsics, colors, stride=ply_stride)
                    paths = write_ply(tmp / stem, pts, rgb, view.eye_xyz, view.target_xyz, pred["point"])
                    entry["ply"] = [p.name for p in paths]
                samples.append(entry)
            write_png(tmp / "contact_sheet.png", contact_sheet(figures))
            manifest = {**info, "split": split, "root": str(root), "select": select, "by": by,
                        "n_evaluated": len(rows), "summary": E.summarize(rows), "samples": samples}
            (tmp / MARKER).write_text(json.dumps(manifest, indent=2) + "\n")
    log.info("wrote %d figures to %s", len(samples), out)
    return manifest
