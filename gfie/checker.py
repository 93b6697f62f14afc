"""The folder checker: read every file of every annotated frame of a GFIE-layout folder and check
every row (``synthgaze check``; :func:`check_dataset`)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gfie.annotations import read_annotation, rows_from_extras
from gfie.camera import Intrinsics, read_intrinsics
from gfie.depth import read_depth
from gfie.errors import DatasetError, OutputError
from gfie.frame_files import extras_record, json_problem
from gfie.integrity import jpeg_problem, png_problem, record_problem
from gfie.layout import (
    ANNOTATION_COLUMNS,
    CAMERA_FILE,
    FILES_KEY,
    MANIFEST_FILE,
    SEALED_FORMAT,
    SPLITS,
    annotation_file,
    find_depth,
    frame_file,
    relative_path,
)
from gfie.manifest import read_manifest
from gfie.readers import image_header_problem
from gfie.rows import GENERATED_TARGET_WINDOW, check_row


@dataclass
class CheckReport:
    """Result of :func:`check_dataset`. rows: rows checked; frames: frames read;
    failures: ``{kind: [example, ...]}`` (kind = the problem text with its numbers as ``#``);
    failure_counts: ``{kind: count}``; warnings: number of warnings; splits: rows per split;
    corrupt: every damaged or missing file, ``"relative/path: why"``, in dataset order."""

    rows: int = 0
    frames: int = 0
    failures: dict[str, list[str]] = field(default_factory=dict)
    failure_counts: dict[str, int] = field(default_factory=dict)
    warnings: int = 0
    splits: dict[str, int] = field(default_factory=dict)
    corrupt: list[str] = field(default_factory=list)

    @property
    def n_failures(self) -> int:
        """Row failures plus corrupt files."""
        return sum(self.failure_counts.values()) + len(self.corrupt)

    def add_failure(self, problem: str, where: str, max_examples: int = 3) -> None:
        kind = re.sub(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?", "#", problem)
        self.failure_counts[kind] = self.failure_counts.get(kind, 0) + 1
        examples = self.failures.setdefault(kind, [])
        if len(examples) < max_examples:
            examples.append(f"{where}: {problem}")

    def text(self) -> str:
        """A short human-readable report: a summary line, then each corrupt file on a line of its
        own (``corrupt file: PATH: why``), then the row failures grouped by kind."""
        per_split = ", ".join(f"{s} {n}" for s, n in self.splits.items())
        n_rows = sum(self.failure_counts.values())
        lines = [(f"checked {self.rows} rows ({per_split}) in {self.frames} frames: "
                  f"{len(self.corrupt)} corrupt files, {n_rows} row failures, {self.warnings} warnings")]
        lines.extend(f"corrupt file: {c}" for c in self.corrupt)
        for kind, count in sorted(self.failure_counts.items(), key=lambda kv: -kv[1]):
            lines.append(f"  {count} x {kind}")
            lines.extend(f"      e.g. {ex}" for ex in self.failures[kind])
        return "\n".join(lines)


def gfie_layout_problem(root: Path) -> str | None:
    """Why ``root`` is not a GFIE-layout folder, or None if it is one."""
    root = Path(root)
    if not root.exists():
        return f"{root} does not exist"
    if not root.is_dir():
        return f"{root} is not a folder"
    if not any((root / annotation_file(s)).is_file() for s in SPLITS):
        return (f"{root} is not a GFIE-layout folder: none of "
                f"{', '.join(annotation_file(s) for s in SPLITS)} found")
    if not (root / CAMERA_FILE).is_file():
        return f"{root} is not a GFIE-layout folder: {CAMERA_FILE} not found"
    if not (root / "depth").is_dir():
        return f"{root} is not a GFIE-layout folder: no depth/ folder"
    return None


@dataclass(frozen=True)
class CheckPolicy:
    """What :func:`check_dataset` demands of a folder's frames.

    synthgaze: the folder holds a synthgaze manifest: every frame has a mask and an extras
    JSON whose rows agree with the annotation rows. sealed: written by format 3 or later:
    every extras JSON is sealed and records its frame's files (sizes and SHA-256), and every
    target has valid sensed depth within ``check_row``'s tolerance in its 3x3 neighbourhood
    (:data:`gfie.rows.GENERATED_TARGET_WINDOW`), as the generator enforces."""

    synthgaze: bool = False
    sealed: bool = False


def check_policy(root: Path) -> tuple[CheckPolicy, str | None]:
    """The policy for ``root`` from its manifest.json (none: a GFIE folder), and why the
    manifest is unreadable (None if it is fine or absent)."""
    try:
        m = read_manifest(root)
    except OutputError as e:
        return CheckPolicy(), str(e).split(";")[0]
    if m is None:
        return CheckPolicy(), None
    version = m.get("format_version")
    return CheckPolicy(synthgaze=True, sealed=isinstance(version, int) and version >= SEALED_FORMAT), None


def _decode(data: bytes, flags: int) -> np.ndarray | None:
    return cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None


def check_frame_files(root: Path, split: str, scene_id: int, frame_id: int, rows: Sequence[dict[str, Any]],
                      policy: CheckPolicy) -> tuple[np.ndarray | None, list[tuple[Path, str]], list[str]]:
    """Read every file of one frame of a GFIE-layout folder.

    rows: the frame's annotation rows. Checks: the extras JSON parses (and, ``policy.sealed``,
    is sealed and records the other files, whose sizes and SHA-256 must match); the depth
    loads (``.npy`` or png16 ``.png``, a whole PNG); the RGB JPEG is whole (end-of-image
    marker), decodes and has the depth's size; the mask (required with ``policy.synthgaze``,
    else checked if present) is a whole PNG of the depth's size, uint8, with values at most the
    number of persons, showing every row's person; with ``policy.synthgaze`` the rows rebuilt
    from the extras equal the annotation rows.

    Returns (depth (H, W) float32 metres NaN invalid, or None if it cannot be used;
    corrupt files ``[(path, why)]``; frame-level failures of the rows, as text).
    """
    corrupt: list[tuple[Path, str]] = []
    failures: list[str] = []
    paths = {kind: frame_file(root, kind, split, scene_id, frame_id, ext)
             for kind, ext in (("rgb", ".jpg"), ("mask", ".png"), ("extras", ".json"))}
    extras, record = None, None
    if paths["extras"].is_file():
        extras, why = _read_extras_checked(paths["extras"], policy.sealed)
        if extras is None:
            corrupt.append((paths["extras"], why))
        elif policy.sealed:
            record = extras[FILES_KEY]
    elif policy.synthgaze:
        corrupt.append((paths["extras"], "missing"))

    def recorded_ok(kind: str, path: Path) -> bool:
        if record is None:
            return True
        why = record_problem(path, record.get(kind))
        if why:
            corrupt.append((path, why))
        return why is None

    depth = None
    try:
        depth_path = find_depth(root, split, scene_id, frame_id)
    except DatasetError:
        missing = frame_file(root, "depth", split, scene_id, frame_id, ".npy")
        corrupt.append((missing, "missing (no .npy or .png)"))
    else:
        if recorded_ok("depth", depth_path):
            try:
                why = png_problem(depth_path.read_bytes()) if depth_path.suffix == ".png" else None
                if why is None:
                    depth = read_depth(depth_path)
            except (OSError, DatasetError) as e:
                why = str(e).replace(f" {depth_path}", "")  # "cannot read depth: the file is empty"
            if why:
                corrupt.append((depth_path, why))
    size = depth.shape if depth is not None else None

    def image(kind: str, flags: int, whole: Any) -> np.ndarray | None:
        path = paths[kind]
        if not path.is_file():
            corrupt.append((path, "missing"))
            return None
        if not recorded_ok(kind, path):
            return None
        try:
            data = path.read_bytes()
        except OSError as e:
            corrupt.append((path, f"cannot read it: {e}"))
            return None
        why = whole(data) or image_header_problem(data)
        img = _decode(data, flags) if why is None else None
        if why is None and img is None:
            why = "cannot be decoded"
        if why is None and size is not None and img.shape[:2] != size:
            why = f"is {img.shape[1]}x{img.shape[0]}, its depth map {size[1]}x{size[0]}"
        if why:
            corrupt.append((path, why))
            return None
        return img

    image("rgb", cv2.IMREAD_COLOR, jpeg_problem)
    if policy.synthgaze or paths["mask"].is_file():
        mask = image("mask", cv2.IMREAD_UNCHANGED, png_problem)
        if mask is not None:
            persons = (extras or {}).get("persons")
            n_persons = len(persons) if isinstance(persons, list) else len(rows)
            if mask.ndim != 2 or mask.dtype != np.uint8:
                corrupt.append((paths["mask"], f"must be single-channel uint8, is {mask.dtype} {mask.shape}"))
            elif int(mask.max(initial=0)) > n_persons:
                why = f"holds person value {int(mask.max())}, the frame has {n_persons} persons"
                corrupt.append((paths["mask"], why))
            elif policy.synthgaze:
                shown = set(np.unique(mask).tolist())
                for r in rows:
                    p = int(r.get("person_index", 0))
                    if p + 1 not in shown:
                        failures.append(f"the mask shows no pixel of person_index {p}")
    if policy.synthgaze and extras is not None:
        try:
            rebuilt = {int(r["person_index"]): r for r in rows_from_extras(extras)}
        except (KeyError, TypeError, ValueError) as e:
            corrupt.append((paths["extras"], f"lacks a label the annotation rows come from ({e!r})"))
        else:
            for r in rows:
                if not _same_row(rebuilt.get(int(r.get("person_index", -1))), r):
                    failures.append(f"annotation row of person_index {r.get('person_index')} and the extras "
                                    "JSON disagree")
    return depth, corrupt, failures


def _read_extras_checked(path: Path, sealed: bool) -> tuple[dict[str, Any] | None, str | None]:
    """(parsed extras, None) or (None, why not): sealed (format 3+) or just a JSON object."""
    try:
        data = path.read_bytes()
    except OSError as e:
        return None, f"cannot read it: {e}"
    if sealed:
        return extras_record(data)
    if not data:
        return None, "the file is empty"
    extras, why = json_problem(data)
    if why:
        return None, why
    return (extras, None) if isinstance(extras, dict) else (None, "not a JSON object")


def _same_row(rebuilt: dict[str, Any] | None, row: dict[str, Any]) -> bool:
    """Whether a row rebuilt from the extras equals an annotation row in every column they share."""
    if rebuilt is None:
        return False
    try:
        return all(float(rebuilt[c]) == float(row[c]) for c in ANNOTATION_COLUMNS if c in row)
    except (TypeError, ValueError):
        return False


def check_dataset(root: Path, progress: bool = True) -> CheckReport:
    """Read every file of every annotated frame of a GFIE-layout folder and check every row.

    Frame files: :func:`check_frame_files` (corrupt or missing files are listed in
    ``report.corrupt``); rows: :func:`gfie.rows.check_row` against the frame's depth and
    intrinsics, with the generator's 3x3 target rule on folders of synthgaze format 3 or later.
    Columns are read by name; depth is ``.npy`` (float metres) or ``.png`` (png16 mm); the
    intrinsics come from ``CameraKinect.npy`` and each depth map's size. Raises OutputError
    when ``root`` is not a GFIE layout. Problems starting with ``"warning:"`` count as warnings.
    """
    from tqdm import tqdm

    root = Path(root)
    why = gfie_layout_problem(root)
    if why:
        raise OutputError(why)
    try:
        k = read_intrinsics(root / CAMERA_FILE)
        Intrinsics.from_gfie(k, 1, 1)
    except ValueError as e:
        raise OutputError(str(e)) from None
    tables = {}
    for split in SPLITS:
        p = root / annotation_file(split)
        if p.is_file():
            try:
                tables[split] = read_annotation(p)[1]
            except ValueError as e:
                raise OutputError(str(e)) from None
    policy, manifest_problem = check_policy(root)
    report = CheckReport(splits={s: len(r) for s, r in tables.items()})
    if manifest_problem:
        report.corrupt.append(f"{MANIFEST_FILE}: {manifest_problem}")
    row_options = {"target_window": GENERATED_TARGET_WINDOW} if policy.sealed else {}
    total = sum(len(r) for r in tables.values())
    with tqdm(total=total, unit="row", desc="checking", disable=not progress) as bar:
        for split, rows in tables.items():
            frames: dict[tuple[int, int], list[int]] = {}
            for i, row in enumerate(rows):
                frames.setdefault((int(row["scene_id"]), int(row["frame_id"])), []).append(i)
            for (scene_id, frame_id), members in frames.items():
                frame_rows = [rows[i] for i in members]
                depth, corrupt, frame_failures = check_frame_files(root, split, scene_id, frame_id,
                                                                   frame_rows, policy)
                report.frames += 1
                report.corrupt.extend(f"{relative_path(p, root)}: {why}" for p, why in corrupt)
                h_w = None if depth is None else depth.shape
                intrinsics = None if h_w is None else Intrinsics.from_gfie(k, h_w[1], h_w[0])
                for i, row in zip(members, frame_rows, strict=True):
                    where = f"{split} row {i + 1} (scene{scene_id}/{frame_id:04d})"
                    report.rows += 1
                    bar.update(1)
                    for problem in frame_failures:
                        report.add_failure(problem, where)
                    if depth is None:
                        report.add_failure("not checked: its depth file is missing or corrupt", where)
                        continue
                    for problem in check_row(row, depth, intrinsics, **row_options):
                        if problem.startswith("warning:"):
                            report.warnings += 1
                        else:
                            report.add_failure(problem, where)
    return report
