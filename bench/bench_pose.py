"""Speed of the BlazePose pose stage: ``gtd pose`` and ``gtd predict`` end to end, beside the
models alone.

On the first ``--frames`` frames of a split of a synthgaze folder (a copy, so the dataset is
not touched), one process, CPU:

- **models only**: LiteRT's ``invoke`` of the detector (one per frame) and of the landmark
  model (one per person), inputs prepared beforehand;
- **gtd pose**: ``gtd.pose.run_pose`` (read the JPEG, ROI per head box, landmarks, write the
  extras) with the head-box prior (as ``gtd pose`` runs by default) and with BlazePose's
  detector (``--det-kind blazepose``);
- **gtd predict**: ``gtd.predict.run_predict`` with no pose flags (BlazePose's detector and
  landmarks, the 3D eye, the pipeline's model, retrieval, JSON), with ``--model``.

    python bench/bench_pose.py --root data/synthgaze --model RUN/model.pt --frames 100 --threads 1
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import tempfile
import time
from pathlib import Path

import cv2

from gfie.layout import annotation_file, frame_file
from gtd.blazepose import BlazePose, BlazePoseDetector
from gtd.pose import _frames, run_pose
from gtd.predict import PredictConfig, run_predict


def _copy_subset(root: Path, split: str, n: int, dest: Path) -> Path:
    """A GFIE-layout folder with the first ``n`` frames of ``split`` (annotations with a header
    row, rgb, depth, extras)."""
    lines = (root / annotation_file(split)).read_text().splitlines()
    jobs = _frames(root, split)[:n]
    keep = {(j.scene_id, j.frame_id) for j in jobs}
    dest.mkdir(parents=True)
    rows = [ln for ln in lines[1:] if ln.strip() and (int(ln.split(",")[0]), int(ln.split(",")[1])) in keep]
    (dest / annotation_file(split)).write_text("\n".join([lines[0], *rows]) + "\n")
    for sub, ext in (("rgb", ".jpg"), ("depth", ".npy"), ("extras", ".json")):
        for j in jobs:
            src = frame_file(root, sub, split, j.scene_id, j.frame_id, ext)
            if src.is_file():
                dst = frame_file(dest, sub, split, j.scene_id, j.frame_id, ext)
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(src, dst)
    if (root / "CameraKinect.npy").is_file():
        shutil.copy(root / "CameraKinect.npy", dest / "CameraKinect.npy")
    return dest


def main() -> int:
    ap = argparse.ArgumentParser(description="frames/s of the BlazePose pose stage")
    ap.add_argument("--root", required=True, help="a synthgaze folder")
    ap.add_argument("--split", default="test")
    ap.add_argument("--model", default="", help="RUN/model.pt of a pose+depth pipeline (for gtd predict)")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1, help="LiteRT and torch threads")
    ap.add_argument("--out", default="", help="also write the results as JSON")
    a = ap.parse_args()
    root = Path(a.root)
    res: dict = {"machine": f"{platform.processor() or platform.machine()}, {platform.system()}",
                 "threads": a.threads, "split": a.split}
    with tempfile.TemporaryDirectory() as tmp:
        sub = _copy_subset(root, a.split, a.frames, Path(tmp) / "data")
        jobs = _frames(sub, a.split)
        res["frames"], res["persons"] = len(jobs), sum(len(j.slots) for j in jobs)
        det, pose = BlazePoseDetector(threads=a.threads), BlazePose(threads=a.threads)
        bgrs = [cv2.imread(str(frame_file(sub, "rgb", a.split, j.scene_id, j.frame_id, ".jpg"))) for j in jobs]
        xd = [det.preprocess(b)[0] for b in bgrs]
        crops = [pose.crop(b, r) for b, j in zip(bgrs, jobs, strict=True)
                 for r in det.match_heads(b, j.head_boxes)[2]]
        for x in (xd[0], crops[0]):  # warm-up
            (det.model if x.shape[1] == 224 else pose.model)(x)
        t0 = time.perf_counter()
        for x in xd:
            det.model(x)
        t1 = time.perf_counter()
        for x in crops:
            pose.model(x)
        t2 = time.perf_counter()
        res["detector_ms_per_frame"] = round(1000 * (t1 - t0) / len(xd), 2)
        res["landmark_ms_per_person"] = round(1000 * (t2 - t1) / len(crops), 2)
        res["models_only_frames_per_s"] = round(len(xd) / ((t1 - t0) + (t2 - t1)), 2)
        for name, d in (("pose_prior_frames_per_s", None), ("pose_detector_frames_per_s", det)):
            t = time.perf_counter()
            run_pose(sub, pose, d, split=a.split, overwrite=True, progress=False)
            res[name] = round(len(jobs) / (time.perf_counter() - t), 2)
        if a.model:
            import torch

            torch.set_num_threads(a.threads)
            c = run_predict(PredictConfig(predictor=a.model, input=str(sub), out=str(Path(tmp) / "pred"), split=a.split,
                                          device="cpu", threads=a.threads), progress=False)
            res["predict_frames_per_s"] = c["frames_per_s"]
            res["predict_persons"] = c["persons"]
    print(json.dumps(res, indent=2))
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
