"""Where the 3D eye of ``gtd predict`` goes wrong: its error against the label, per cause.

``gtd predict`` estimates each person's 3D eye from the key points and the depth map alone
(:func:`gtd.person.estimate_person`). The label is synthgaze's ``bridge`` landmark, the point
between the eyes on the face's surface (``synthgaze.people.mannequin``). This bench scores the
estimate on a synthgaze split and swaps its parts, one at a time, for the exact ones:

- **a. predict**: the estimate (key points from ``--keypoints-key``, the written depth);
- **b. exact key points**: the same rule on the exact key points (``keypoints_2d``, whose
  visibility flag 1 or 2 stands for the confidence);
- **c. 2D eye alone**: the estimated 2D eye unprojected at the label's own depth;
- **d. depth rule, written depth**: the label's 2D eye unprojected at the estimated depth;
- **e. depth rule, exact depth** (``--exact-depth``): as d, the rule run on the noise-free
  depth map, which the bench renders again through the generator (checked: the sensor model
  applied to it with the frame's own random stream gives the written depth); d - e is what
  the sensor's noise costs, e what the rule's choice of surface does;
- **f. exact surface at the label** (``--exact-depth``): the label's 2D eye at the rendered
  depth of its own pixel (the label's distance behind the surface the camera sees there);
- **g. the label's turn**: as a, with the offset behind the surface taken at the label's own
  ``cos_away`` (below) instead of the head model's posterior: what a misread turn costs.

Each row: the share of persons within 5 cm (of all persons; a rejected one counts as
beyond), the median and the 90th percentile (cm, over the persons accepted). The persons
beyond 5 cm in row a are counted by cause (:func:`beyond_causes`: rejected, by the reason;
the 2D eye, the depth, both, or neither alone, by rows c and d). It also prints
the depth error (estimate - label) by how far the face is turned away from the camera
(``cos_away``: the cosine between the face's direction, from the ears' to the eyes' midpoint
of the 3D key points, and the viewing ray; -1 facing the camera, +1 facing away).

    python bench/bench_eye.py --root data/synthgaze --split test --exact-depth --out eye.json

BlazePose's key points: the same command on a copy whose extras hold them (``gtd pose
--estimator blazepose --overwrite`` writes them as ``keypoints_2d_detected``), e.g.
``--root data/synthgaze_bp``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from unittest import mock

import numpy as np

from gfie.atomic import atomic_write
from gfie.depth import read_depth
from gfie.errors import DatasetError
from gfie.extras import KEYPOINT_KEYS, person_keypoints, read_extras
from gfie.layout import frame_file
from gtd import person
from gtd.geometry import KEYPOINT_MIN_CONF
from gtd.person import estimate_person

ROWS = {
    "a_predict": "a. predict (estimated 2D eye and depth)",
    "b_exact_keypoints": "b. predict on the exact key points",
    "c_2d_eye_alone": "c. 2D eye alone (at the label's depth)",
    "d_depth_rule_written": "d. depth rule alone, written depth (label's 2D eye)",
    "e_depth_rule_exact": "e. depth rule alone, exact depth (label's 2D eye)",
    "f_surface_at_label": "f. exact surface at the label's pixel",
    "g_label_turn": "g. predict with the label's turn (offset behind the surface)",
}
COS_BINS = (-1.0, -0.6, -0.2, 0.2, 0.6, 1.0)


def unproject(uv: np.ndarray, z: float, k: np.ndarray) -> np.ndarray:
    return np.array([(uv[0] - k[2]) * z / k[0], (uv[1] - k[3]) * z / k[1], z])


class ExactDepth:
    """The noise-free depth of a synthgaze frame, rendered again from the generator's seeds."""

    def __init__(self, root: Path) -> None:
        from gfie import manifest
        from gfie.camera import Intrinsics
        from synthgaze.render import Renderer
        from synthgaze.scenes.spec import resolve_specs

        man = manifest.read_manifest(root)
        if man is None:
            raise DatasetError(f"{root} has no manifest.json: --exact-depth needs a synthgaze dataset")
        c = man["config"]
        self.seed, self.persons, self.noise = int(c["seed"]), tuple(c["persons"]), c["depth_noise"]
        self.shares, self.fps = tuple(c["split_shares"]), int(c["frames_per_scene"])
        w, h = c["resolution"]
        self.intrinsics = Intrinsics.from_gfie(np.asarray(man["intrinsics"]), w, h)
        self.specs = resolve_specs(c["scene"])
        self.names = list(self.specs)
        self.renderer = Renderer(w, h, None)
        self.slots: list = []
        self.checked = self.mismatched = 0

    def __call__(self, ex: dict, written: np.ndarray) -> np.ndarray:
        from synthgaze.make.sampler import sample_frame
        from synthgaze.scenes.spec import spec_name_for
        from synthgaze.seeding import sensor_rng, split_schedule
        from synthgaze.sensor.models import simulate_depth

        idx = int(ex["frame_index"])
        if idx >= len(self.slots):
            self.slots = split_schedule(idx + 1, self.shares, self.fps)
        slot = self.slots[idx]
        frame = sample_frame(self.specs[spec_name_for(slot, self.names)], slot, self.seed, int(ex["attempt"]),
                             self.persons, self.intrinsics)
        result = self.renderer.render(frame)
        again = simulate_depth(result.depth, result.rgb, self.noise, sensor_rng(self.seed, idx, int(ex["attempt"])))
        self.checked += 1
        if not np.array_equal(np.isnan(again), np.isnan(written)) or not np.allclose(
                np.nan_to_num(again), np.nan_to_num(written), atol=1e-6):
            self.mismatched += 1
        exact = np.asarray(result.depth, dtype=np.float32).copy()
        exact[~np.isfinite(exact) | (exact <= 0)] = np.nan
        return exact


def cos_away(p: dict) -> float:
    k3 = np.asarray(p["keypoints_3d"], dtype=np.float64)
    eye = np.asarray(p["eye_xyz"], dtype=np.float64)
    f = k3[[1, 2]].mean(axis=0) - k3[[3, 4]].mean(axis=0)
    return float(f @ eye / (np.linalg.norm(f) * np.linalg.norm(eye)))


def beyond_causes(errs: dict[str, list[float | None]], reasons: list[str | None]) -> dict:
    """The persons beyond 5 cm in row a, by cause: rejected (by the reason), the 2D eye alone
    beyond 5 cm (row c) but not the depth alone (row d), the depth alone but not the 2D eye,
    both, or neither (each within 5 cm alone, beyond together)."""
    by: dict[str, int] = {}
    beyond = 0
    for i, e in enumerate(errs["a_predict"]):
        if e is not None and e < 5.0:
            continue
        beyond += 1
        if e is None:
            cause = f"rejected: {reasons[i]}"
        else:
            c, d = errs["c_2d_eye_alone"][i], errs["d_depth_rule_written"][i]
            far_c, far_d = c is None or c >= 5.0, d is None or d >= 5.0
            cause = {(True, False): "the 2D eye (row c beyond 5 cm, row d within)",
                     (False, True): "the depth (row d beyond 5 cm, row c within)",
                     (True, True): "both (rows c and d beyond 5 cm)",
                     (False, False): "neither alone (rows c and d within 5 cm)"}[(far_c, far_d)]
        by[cause] = by.get(cause, 0) + 1
    return {"beyond": beyond, "by_cause": dict(sorted(by.items(), key=lambda kv: -kv[1]))}


def summary(errs: list[float | None]) -> dict:
    n = len(errs)
    ok = np.array([e for e in errs if e is not None], dtype=np.float64)
    if not ok.size:
        return {"persons": n, "accepted": 0}
    return {"persons": n, "accepted": int(ok.size), "within_5cm": float((ok < 5.0).sum() / n),
            "median_cm": float(np.median(ok)), "p90_cm": float(np.percentile(ok, 90))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="gtd predict's 3D eye error against the label, per cause")
    ap.add_argument("--root", required=True, help="a synthgaze folder (GFIE layout with extras)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--keypoints-key", default="keypoints_2d_detected",
                    help="the extras key to read each person's key points from (detected and exact are "
                         "short for keypoints_2d_detected and keypoints_2d; default: keypoints_2d_detected)")
    ap.add_argument("--min-conf", type=float, default=KEYPOINT_MIN_CONF,
                    help=f"the key points' validity threshold (default: {KEYPOINT_MIN_CONF}, the models')")
    ap.add_argument("--exact-depth", action="store_true",
                    help="render the noise-free depth again through the generator (rows e and f; needs OpenGL)")
    ap.add_argument("--max-frames", type=int, default=0, help="first N frames only (0 = all)")
    ap.add_argument("--out", default="", help="write the results JSON here too")
    a = ap.parse_args(argv)
    if not 0.0 <= a.min_conf <= 1.0 or a.max_frames < 0:
        print("error: --min-conf must be in [0, 1] and --max-frames >= 0", file=sys.stderr)
        return 2
    try:
        return run(a)
    except (DatasetError, OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def run(a: argparse.Namespace) -> int:
    key = KEYPOINT_KEYS.get(a.keypoints_key, a.keypoints_key)
    root = Path(a.root)
    files = sorted((root / "extras" / a.split).glob("scene*/*.json"),
                   key=lambda p: (int(p.parent.name[5:]) if p.parent.name[5:].isdigit() else -1, p.name))
    if not files:
        print(f"error: {root} has no extras/{a.split}/scene*/*.json (a synthgaze dataset's split)", file=sys.stderr)
        return 2
    if a.max_frames:
        files = files[:a.max_frames]
    exact_depth = ExactDepth(root) if a.exact_depth else None

    errs: dict[str, list[float | None]] = {k: [] for k in ROWS}
    dz_by_cos: list[tuple[float, float | None, float | None]] = []
    missing_key = 0
    reasons: list[str | None] = []
    for ef in files:
        ex = read_extras(ef)
        k = np.asarray(ex["intrinsics"], dtype=np.float64)
        s, n, f = ex["split"], int(ex["scene_id"]), int(ex["frame_id"])
        dpath = next((p for p in (frame_file(root, "depth", s, n, f, e) for e in (".npy", ".png")) if p.is_file()), None)
        if dpath is None:
            print(f"error: no depth for {ef}", file=sys.stderr)
            return 2
        depth = read_depth(dpath)
        exact = exact_depth(ex, depth) if exact_depth is not None else None
        for i, p in enumerate(ex["persons"]):
            if key not in p:
                missing_key += 1
                for r in ROWS:
                    errs[r].append(None)
                reasons.append(f"no {key}")
                continue
            lab, luv = np.asarray(p["eye_xyz"], dtype=np.float64), np.asarray(p["eye_uv"], dtype=np.float64)
            kp = person_keypoints(ex, i, key, where=str(ef))
            est = estimate_person(kp, depth, k, a.min_conf)
            est_x = estimate_person(person_keypoints(ex, i, "keypoints_2d", where=str(ef)), depth, k, a.min_conf)
            reasons.append(est.reason)

            def cm(xyz: np.ndarray | None, lab: np.ndarray = lab) -> float | None:
                return None if xyz is None else 100.0 * float(np.linalg.norm(xyz - lab))

            errs["a_predict"].append(cm(est.eye_xyz))
            turn = person.eye_behind_surface(cos_away(p))
            with mock.patch.object(person, "eye_behind_posterior", lambda _w, t=turn: t):
                errs["g_label_turn"].append(cm(estimate_person(kp, depth, k, a.min_conf).eye_xyz))
            errs["b_exact_keypoints"].append(cm(est_x.eye_xyz))
            errs["c_2d_eye_alone"].append(cm(unproject(est.eye_uv, lab[2], k)) if est.eye_uv is not None else None)
            errs["d_depth_rule_written"].append(cm(unproject(luv, est.eye_xyz[2], k)) if est.eye_xyz is not None
                                                else None)
            dz_e = None
            if exact is not None:
                est_e = estimate_person(kp, exact, k, a.min_conf)
                errs["e_depth_rule_exact"].append(cm(unproject(luv, est_e.eye_xyz[2], k))
                                                  if est_e.eye_xyz is not None else None)
                h, w = exact.shape
                c, r = min(max(round(luv[0]), 0), w - 1), min(max(round(luv[1]), 0), h - 1)
                zs = float(exact[r, c])
                errs["f_surface_at_label"].append(cm(unproject(luv, zs, k)) if np.isfinite(zs) else None)
                dz_e = 100.0 * (est_e.eye_xyz[2] - lab[2]) if est_e.eye_xyz is not None else None
            dz = 100.0 * (est.eye_xyz[2] - lab[2]) if est.eye_xyz is not None else None
            dz_by_cos.append((cos_away(p), dz, dz_e))

    rows = {r: summary(v) for r, v in errs.items() if v}
    causes = beyond_causes(errs, reasons)
    cosv = np.array([c for c, _, _ in dz_by_cos])
    by_cos = []
    for lo, hi in itertools.pairwise(COS_BINS):
        sel = [(dz, dze) for c, dz, dze in dz_by_cos if lo <= c < hi or (hi == COS_BINS[-1] and c == hi)]
        dzs = [d for d, _ in sel if d is not None]
        dzes = [d for _, d in sel if d is not None]
        by_cos.append({"cos_away": [lo, hi], "persons": len(sel),
                       "depth_error_median_cm": float(np.median(dzs)) if dzs else None,
                       "depth_error_p10_p90_cm": [float(np.percentile(dzs, 10)), float(np.percentile(dzs, 90))]
                       if dzs else None,
                       "depth_error_exact_median_cm": float(np.median(dzes)) if dzes else None})
    result = {"root": str(root), "split": a.split, "keypoints_key": key, "min_conf": a.min_conf,
              "frames": len(files), "persons": len(dz_by_cos) + missing_key, "persons_without_key": missing_key,
              "rows": rows, "beyond_5cm_causes": causes, "depth_error_by_cos_away": by_cos, "persons_facing_away": int((cosv > 0).sum())}
    if exact_depth is not None:
        result["exact_depth_check"] = {"frames": exact_depth.checked, "mismatched": exact_depth.mismatched}
        exact_depth.renderer.close()

    print(f"\n{a.split} split of {root}: {result['persons']} persons in {len(files)} frames, key points {key}"
          + (f" ({missing_key} persons without them)" if missing_key else ""))
    print("| row | within 5 cm | median (cm) | p90 (cm) | accepted |")
    print("|---|---|---|---|---|")
    for r, s in rows.items():
        if s["accepted"]:
            print(f"| {ROWS[r]} | {100 * s['within_5cm']:.1f} % | {s['median_cm']:.1f} | {s['p90_cm']:.1f} | "
                  f"{s['accepted']}/{s['persons']} |")
    print(f"\npersons beyond 5 cm (row a), by cause: {causes['beyond']} of {result['persons']}")
    for c, n in causes["by_cause"].items():
        print(f"- {c}: {n}")
    print("\ndepth error (estimate - label) by the face's turn away from the camera:")
    print("| cos_away | persons | median (cm) | p10, p90 (cm) | median on exact depth (cm) |")
    print("|---|---|---|---|---|")
    for b in by_cos:
        med = "" if b["depth_error_median_cm"] is None else f"{b['depth_error_median_cm']:+.1f}"
        pp = "" if b["depth_error_p10_p90_cm"] is None else "{:+.1f}, {:+.1f}".format(*b["depth_error_p10_p90_cm"])
        me = "" if b["depth_error_exact_median_cm"] is None else f"{b['depth_error_exact_median_cm']:+.1f}"
        print(f"| [{b['cos_away'][0]:+.1f}, {b['cos_away'][1]:+.1f}) | {b['persons']} | {med} | {pp} | {me} |")
    if exact_depth is not None:
        print(f"exact depth rendered again for {exact_depth.checked} frames; {exact_depth.mismatched} differ from the "
              f"written depth once the sensor model is applied (0 expected)")
    if a.out:
        atomic_write(a.out, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
