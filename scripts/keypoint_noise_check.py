"""Score the measured detector-like key points beside the estimator's, on the same persons.

On a synthgaze folder whose ``keypoints_2d_detected`` hold a real estimator's key points
(``gtd pose --estimator blazepose --overwrite``), redraw synthgaze's measured key points
(:func:`synthgaze.sensor.keypoint_noise.measured_keypoints`) from each person's exact key points
and visibility (what the generator draws them from) and score both as ``gtd pose --compare``
does (found, PCK@0.05 of the mask box, flips, confidence AUC; :mod:`gtd.pose_compare`).
The table is measured on the train and valid splits; score the test split::

    python scripts/keypoint_noise_check.py --root DATA --split test [--model oracle]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gfie.readers import read_mask
from gtd.pose_compare import _person_size, _summary, accumulate, compare_text
from synthgaze.make.labels import _person_scale
from synthgaze.sensor.keypoint_noise import load_table, measured_keypoints
from synthgaze.sensor.models import detect_keypoints


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--table", type=Path, default=None, help="default: the package's table")
    p.add_argument("--model", choices=("measured", "oracle"), default="measured",
                   help="the detector-like model to draw: measured (default) or oracle (format 3's)")
    a = p.parse_args()
    table = load_table(a.table)
    rng = np.random.default_rng(a.seed)
    acc = {k: ([], [], [], [], [], []) for k in ("estimator", "measured")}
    frames = persons = 0
    for f in sorted((a.root / "extras" / a.split).glob("*/*.json")):
        d = json.loads(f.read_text(encoding="utf-8"))
        frames += 1
        w, h = d["image_size"]
        mpath = a.root / "mask" / a.split / f.parent.name / (f.stem + ".png")
        mask = read_mask(mpath) if mpath.is_file() else None
        for slot, person in enumerate(d["persons"]):
            exact = np.array(person["keypoints_2d"], dtype=np.float64)
            size = _person_size(mask, slot, exact)
            if size is None:
                continue
            persons += 1
            labelled = exact[:, 2] >= 1
            norm = np.where(labelled, size, np.nan)
            est = np.array(person["keypoints_2d_detected"], dtype=np.float64)
            if a.model == "measured":
                sim = measured_keypoints(exact[:, :2], exact[:, 2].astype(int), (w, h), rng, table)
            else:
                sim = detect_keypoints(exact[:, :2], exact[:, 2].astype(int),
                                       _person_scale(exact[:, :2], person["head_box"]), (w, h), rng)
            for name, cand in (("estimator", est), ("measured", sim)):
                accumulate(acc[name], cand, exact, norm)
    report = {"root": str(a.root), "splits": [a.split], "frames": frames, "persons": persons,
              "pck_threshold": 0.05, "estimator": _summary(*acc["estimator"]),
              "synthgaze_detector_like": _summary(*acc["measured"])}
    print(compare_text(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
