"""A pose estimator's key points on a synthgaze folder, person by person: left/right flips, PCK
and found rate by how far each person faces away from the camera, misses by cause and PCK by
activity and arm pose.

``python scripts/pose_by_facing.py --root BP_COPY [--splits test]`` reads a copy of a synthgaze
folder whose ``keypoints_2d_detected`` an estimator wrote (``gtd pose --estimator blazepose
--overwrite``) and scores them against the exact ``keypoints_2d`` as ``gtd pose --compare``
does (PCK@0.05 of the mask box, flips of the shoulders, :mod:`gtd.pose_compare`). The facing
angle is the angle between the body's forward direction (from the exact 3D shoulders and
hips) and the direction to the camera, both in the body's horizontal plane: 0 faces the
camera, 180 shows the back. A miss is a labelled joint not found; its person is counted
``truncated`` (3 or more joints outside the image), else ``occluded`` (6 or more hidden),
else ``small`` (under 80 px), else ``facing away`` (over 120 degrees), else ``other``.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from gfie.extras import KEYPOINT_KEYS, person_keypoints, read_extras
from gfie.readers import read_mask
from gtd.pose_compare import FLIP_PAIR, PCK_THRESHOLD, _person_size, pair_flips

ANGLE_EDGES = (0, 30, 60, 90, 120, 150, 180)
GROUPS = {"wrists": [9, 10], "elbows": [7, 8], "shoulders": [5, 6], "hips": [11, 12], "knees": [13, 14],
          "ankles": [15, 16], "face": [0, 1, 2, 3, 4]}


def facing_angle(k3: np.ndarray) -> float:
    """Degrees between a person's forward direction and the direction from the person to the
    camera, from the exact camera-frame 3D COCO-17 key points ``k3`` (17, >= 3; OpenCV camera):
    0 facing the camera, 180 showing the back."""
    k3 = np.asarray(k3, dtype=np.float64)[:, :3]
    left = (k3[5] - k3[6]) + (k3[11] - k3[12])  # towards the person's left
    up = 0.5 * (k3[5] + k3[6]) - 0.5 * (k3[11] + k3[12])
    up /= np.linalg.norm(up)
    left -= up * (left @ up)
    left /= np.linalg.norm(left)
    forward = np.cross(left, up)
    to_cam = -0.5 * (k3[5] + k3[6])
    to_cam -= up * (to_cam @ up)
    to_cam /= np.linalg.norm(to_cam)
    return float(np.degrees(np.arccos(np.clip(forward @ to_cam, -1.0, 1.0))))


def persons(root: Path, splits: list[str]) -> list[dict]:
    """One record per person with exact key points inside the frame."""
    out = []
    for split in splits:
        for p in sorted((root / "extras" / split).glob("scene*/*.json")):
            ex = read_extras(p)
            if "pose_stage" not in ex:
                raise SystemExit(f"error: {p} has no estimator key points (run gtd pose --overwrite on a copy first)")
            mp = root / "mask" / split / p.parent.name / f"{p.stem}.png"
            mask = read_mask(mp) if mp.is_file() else None
            for slot, per in enumerate(ex["persons"]):
                exact = person_keypoints(ex, slot, KEYPOINT_KEYS["exact"], where=str(p))
                cand = person_keypoints(ex, slot, KEYPOINT_KEYS["detected"], where=str(p))
                size = _person_size(mask, slot, exact)
                if size is None:
                    continue
                lab = exact[:, 2] >= 1
                err = np.linalg.norm(cand[:, :2] - exact[:, :2], axis=1)
                found = np.isfinite(cand[:, 0])
                f = per.get("factors", {})
                out.append({"angle": facing_angle(np.asarray(per["keypoints_3d"])),
                            "flip": pair_flips(cand, exact)[FLIP_PAIR[0]], "lab": lab, "found": found & lab,
                            "hit": lab & found & (np.nan_to_num(err, nan=np.inf) <= PCK_THRESHOLD * size),
                            "occluded": int((exact[:, 2] == 1).sum()), "outside": int((exact[:, 2] == 0).sum()),
                            "size": size, "arm": f"{f.get('activity')}/{f.get('arm_variant')}",
                            "posture": f.get("posture")})
    return out


def _rate(rs: list[dict], key: str) -> float:
    lab = sum(int(r["lab"].sum()) for r in rs)
    return sum(int(r[key].sum()) for r in rs) / lab if lab else float("nan")


def _flips(rs: list[dict]) -> tuple[int, int]:
    f = np.array([r["flip"] for r in rs], dtype=np.float64)
    f = f[np.isfinite(f)]
    return int(f.sum()), int(f.size)


def cause(r: dict) -> str:
    """Why a person's joints might be missed (see the module's docstring)."""
    if r["outside"] >= 3:
        return "truncated"
    if r["occluded"] >= 6:
        return "occluded"
    if r["size"] < 80:
        return "small"
    return "facing away" if r["angle"] > 120 else "other"


def report(rs: list[dict]) -> str:
    lines = [f"{len(rs)} persons", "facing angle | share | flips (flipped/with shoulders) | PCK | found"]
    ang = np.array([r["angle"] for r in rs])
    for lo, hi in itertools.pairwise(ANGLE_EDGES):
        sel = [r for r, a in zip(rs, ang) if lo <= a < hi or (hi == 180 and a == 180)]
        k, n = _flips(sel)
        lines.append(f"{lo:3d}-{hi:3d} | {len(sel) / len(rs):.3f} ({len(sel)}) | {k / max(n, 1):.3f} ({k}/{n}) | "
                     f"{_rate(sel, 'hit'):.3f} | {_rate(sel, 'found'):.3f}")
    k, n = _flips(rs)
    lines.append(f"all     | 1.000 ({len(rs)}) | {k / max(n, 1):.3f} ({k}/{n}) | {_rate(rs, 'hit'):.3f} | "
                 f"{_rate(rs, 'found'):.3f}")
    lines.append("misses by cause | persons | persons with a miss | joints missed")
    by: dict[str, list[dict]] = defaultdict(list)
    for r in rs:
        by[cause(r)].append(r)
    for c in sorted(by):
        miss = [int((r["lab"] & ~r["found"]).sum()) for r in by[c]]
        lines.append(f"{c} | {len(by[c])} | {sum(m > 0 for m in miss)} | {sum(miss)}")
    lines.append("PCK by activity/arm pose | persons | " + " ".join(GROUPS) + " | all | flips")
    arms: dict[str, list[dict]] = defaultdict(list)
    for r in rs:
        arms[r["arm"]].append(r)
    for a in sorted(arms, key=lambda a: -len(arms[a])):
        sel = arms[a]
        per_group = []
        for js in GROUPS.values():
            lab = sum(int(r["lab"][js].sum()) for r in sel)
            per_group.append(f"{sum(int(r['hit'][js].sum()) for r in sel) / lab:.2f}" if lab else "-")
        k, n = _flips(sel)
        lines.append(f"{a} | {len(sel)} | {' '.join(per_group)} | {_rate(sel, 'hit'):.3f} | {k / max(n, 1):.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, required=True, help="a synthgaze folder with an estimator's key points")
    p.add_argument("--splits", default="test", help="comma-separated splits (default: test)")
    a = p.parse_args(argv)
    if not (a.root / "extras").is_dir():
        print(f"error: {a.root} is not a synthgaze folder (no extras/)", file=sys.stderr)
        return 2
    rs = persons(a.root, [s for s in a.splits.split(",") if s])
    if not rs:
        print(f"error: no person with exact key points in {a.root} ({a.splits})", file=sys.stderr)
        return 2
    print(report(rs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
