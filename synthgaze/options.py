"""The generator's configuration: one frozen dataclass, its validation and its identity.

:class:`GeneratorConfig` holds every setting of a ``generate.py`` run. Only some of them
decide what the frames contain; :meth:`GeneratorConfig.identity` returns exactly those
(seed, scene specs, persons, resolution, camera intrinsics when not the default Kinect's,
depth noise and format, frames per scene, split shares, attempt bound, format version). The
identity is stored in ``manifest.json`` and an existing output folder is only resumed or
extended by a run with the same identity. The number of frames, the output folder, the worker
count, the backend (a local pool or a Ray cluster), the OpenGL platform and verbosity change
nothing in the files and are not part of it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from synthgaze.camera import Intrinsics
from synthgaze.seeding import DEFAULT_SHARES
from synthgaze.sensor import DEFAULT_DEPTH_MODEL, DEPTH_MODELS

# The format written (docs/format.md, "Format versions"): 3 = the quantile-table sensor noise and
# unfiltered mask PNGs, with extras JSON that record their frame's files (sizes, SHA-256) and are sealed;
# 4 = skinned mannequin bodies by default (persons.bodies; "capsule" draws format 3's).
FORMAT_VERSION = 4
SEALED_FORMAT = 3  # the first format whose extras record and seal their frame's files (2 was never released)
DEPTH_FORMATS = ("npy", "png16")
GL_CHOICES = ("auto", "egl", "osmesa")
BACKENDS = ("local", "ray")
DEFAULT_OUT = Path("data") / "synthgaze"
DEFAULT_RESOLUTION = (640, 360)

MAX_FRAMES = 1_000_000  # the split schedule is built in memory; GFIE has ~72k frames
MAX_PERSONS = 4
MIN_SIDE = 32
MAX_WIDTH, MAX_HEIGHT = 3840, 2160
MAX_FRAMES_PER_SCENE = 9999  # frame numbers are written with 4 digits (GFIE's layout)
MAX_WORKERS = 256
FOV_RANGE_DEG = (30.0, 140.0)  # fields of view --intrinsics / --hfov may give, each axis


class ConfigError(ValueError):
    """A setting of the generator is invalid; the message says which and how to fix it."""


def available_cores() -> int:
    """Number of CPU cores this process may run on (affinity-aware where the OS tells)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def parse_resolution(text: str) -> tuple[int, int]:
    """``"640x360"`` -> ``(640, 360)`` (width, height in pixels). Raises :class:`ConfigError`."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m:
        raise ConfigError(f"resolution must look like WIDTHxHEIGHT, e.g. 640x360, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def parse_persons(text: str) -> tuple[int, int]:
    """``"2"`` -> ``(2, 2)``; ``"1-3"`` -> ``(1, 3)`` (inclusive bounds). Raises :class:`ConfigError`."""
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", str(text))
    if not m:
        raise ConfigError(f"persons must be a count like 2 or a range like 1-3, got {text!r}")
    lo = int(m.group(1))
    hi = int(m.group(2)) if m.group(2) is not None else lo
    return lo, hi


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` (pixels, at the output resolution) or the path of a
    ``CameraKinect.npy``-style file (4 numbers, or a 3x3 K) -> ``(fx, fy, cx, cy)``.
    Raises :class:`ConfigError`; the numbers are checked against the image size by
    :meth:`GeneratorConfig.validate`."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) == 4:
        try:
            k = tuple(float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"intrinsics must be fx,fy,cx,cy in pixels or a CameraKinect.npy file, "
                              f"got {text!r}") from None
        if not (all(math.isfinite(v) for v in k) and k[0] > 0 and k[1] > 0):
            raise ConfigError(f"intrinsics {text!r}: fx and fy must be > 0 and all four finite")
        return k[0], k[1], k[2], k[3]
    if not Path(text).is_file():
        raise ConfigError(f"intrinsics {text!r} are neither fx,fy,cx,cy (pixels) nor an existing .npy file")
    from synthgaze.gfie import DatasetError, read_intrinsics

    try:
        v = read_intrinsics(text)
    except DatasetError as e:
        raise ConfigError(f"intrinsics: {e}") from None
    return float(v[0]), float(v[1]), float(v[2]), float(v[3])


def intrinsics_for_hfov(hfov_deg: float, width: int, height: int) -> tuple[float, float, float, float]:
    """A pinhole of horizontal field of view ``hfov_deg`` with square pixels and the principal
    point at the image centre: ``(fx, fy, cx, cy)`` for ``width`` x ``height``. Raises
    :class:`ConfigError` unless the angle is a finite number of degrees."""
    if not math.isfinite(hfov_deg) or not 0.0 < hfov_deg < 180.0:
        raise ConfigError(f"horizontal field of view must be in degrees, between 0 and 180, got {hfov_deg}")
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return f, f, width / 2.0, height / 2.0


def spec_digest(spec: Any) -> str:
    """A short stable digest (16 hex digits) of a scene spec's content.

    Dataclass specs are serialised field by field (sorted keys); anything else by ``repr``.
    Two specs with the same digest produce the same frames.
    """
    if dataclasses.is_dataclass(spec) and not isinstance(spec, type):
        payload: Any = dataclasses.asdict(spec)
    else:
        payload = repr(spec)
    text = json.dumps(payload, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


@dataclass(frozen=True)
class GeneratorConfig:
    """Every setting of one generator run.

    n: number of frames (frame indices ``0..n-1``).
    out: output folder (GFIE layout, see docs/format.md).
    seed: master seed (>= 0); every random draw derives from (seed, frame index).
    workers: worker processes; 1 renders in this process. With the ``ray`` backend: Ray tasks
        at once, at most (each takes one of the cluster's CPUs).
    scene: ``"all"`` (every built-in spec, chosen per scene layout), a built-in spec name or
        a path to a spec file.
    persons: (min, max) people per frame, inclusive.
    width, height: image size in pixels (even, 32..3840 x 32..2160).
    depth_noise: sensor model name (a key of ``synthgaze.sensor.DEPTH_MODELS``).
    depth_format: ``"npy"`` (float32 metres, NaN invalid; GFIE's) or ``"png16"`` (uint16 mm, 0 invalid).
    frames_per_scene: frames per scene layout (GFIE scene folder).
    shares: train / valid / test fractions of the split schedule.
    max_attempts: resamples allowed per frame when its label checks fail.
    gl: OpenGL platform, ``"auto"``, ``"egl"`` or ``"osmesa"``.
    overwrite: replace an existing dataset in ``out``.
    backend: ``"local"`` (a process pool on this machine) or ``"ray"`` (tasks on a Ray cluster,
        :mod:`synthgaze.distributed`).
    address: the Ray cluster (``"auto"`` or ``HOST:PORT``; None: ``$RAY_ADDRESS``, else a new
        local instance); only with the ``ray`` backend.
    intrinsics: the camera's ``(fx, fy, cx, cy)`` in pixels at ``width`` x ``height``; None
        (default): the Azure Kinect's colour camera scaled to the resolution, as GFIE's.
    bodies: the mannequins' bodies in every scene spec, ``"skinned"`` or ``"capsule"``
        (``synthgaze.config.BODIES``); None (default): as each spec's ``persons.bodies`` says.
    """

    n: int
    out: Path = DEFAULT_OUT
    seed: int = 0
    workers: int = field(default_factory=available_cores)
    scene: str = "all"
    persons: tuple[int, int] = (1, 1)
    width: int = DEFAULT_RESOLUTION[0]
    height: int = DEFAULT_RESOLUTION[1]
    depth_noise: str = DEFAULT_DEPTH_MODEL
    depth_format: str = "npy"
    frames_per_scene: int = 25
    shares: tuple[float, float, float] = DEFAULT_SHARES
    max_attempts: int = 20
    gl: str = "auto"
    overwrite: bool = False
    backend: str = "local"
    address: str | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    bodies: str | None = None

    def camera(self) -> Intrinsics:
        """The pinhole every frame is rendered with (see ``intrinsics``)."""
        if self.intrinsics is None:
            return Intrinsics.kinect(self.width, self.height)
        fx, fy, cx, cy = (float(v) for v in self.intrinsics)
        return Intrinsics(fx, fy, cx, cy, int(self.width), int(self.height))

    def validate(self, depth_noise_models: tuple[str, ...] | None = None) -> None:
        """Raise :class:`ConfigError` naming the first invalid setting.

        depth_noise_models: accepted noise model names (default: the keys of
            ``synthgaze.sensor.DEPTH_MODELS``).
        """
        _int_at_least("n (number of frames)", self.n, 1)
        if self.n > MAX_FRAMES:
            raise ConfigError(f"n must be at most {MAX_FRAMES}, got {self.n}")
        _int_at_least("seed", self.seed, 0)
        _int_at_least("workers", self.workers, 1)
        if self.workers > MAX_WORKERS:
            raise ConfigError(f"workers must be at most {MAX_WORKERS}, got {self.workers}")
        lo, hi = self.persons
        _int_at_least("persons", lo, 1)
        _int_at_least("persons", hi, 1)
        if lo > hi:
            raise ConfigError(f"persons range {lo}-{hi} is empty: write it as MIN-MAX, e.g. {hi}-{lo}")
        if hi > MAX_PERSONS:
            raise ConfigError(f"persons must be at most {MAX_PERSONS} per frame, got {hi}")
        _int_at_least("width", self.width, MIN_SIDE)
        _int_at_least("height", self.height, MIN_SIDE)
        if self.width > MAX_WIDTH or self.height > MAX_HEIGHT:
            raise ConfigError(f"resolution {self.width}x{self.height} is too large: at most "
                              f"{MAX_WIDTH}x{MAX_HEIGHT}")
        if self.width % 2 or self.height % 2:
            raise ConfigError(f"resolution {self.width}x{self.height} must have an even width and height")
        if depth_noise_models is None:
            depth_noise_models = tuple(DEPTH_MODELS)
        if self.depth_noise not in depth_noise_models:
            raise ConfigError(f"unknown depth noise model {self.depth_noise!r}; "
                              f"choose one of {', '.join(depth_noise_models)}")
        if self.depth_format not in DEPTH_FORMATS:
            raise ConfigError(f"unknown depth format {self.depth_format!r}; choose one of "
                              f"{', '.join(DEPTH_FORMATS)}")
        _int_at_least("frames per scene", self.frames_per_scene, 1)
        if self.frames_per_scene > MAX_FRAMES_PER_SCENE:
            raise ConfigError(f"frames per scene must be at most {MAX_FRAMES_PER_SCENE} (4-digit frame "
                              f"numbers), got {self.frames_per_scene}")
        if len(self.shares) != 3 or any(s < 0 for s in self.shares) or sum(self.shares) <= 0:
            raise ConfigError(f"split shares must be 3 non-negative numbers, got {self.shares}")
        _int_at_least("max attempts", self.max_attempts, 1)
        if self.gl not in GL_CHOICES:
            raise ConfigError(f"unknown OpenGL platform {self.gl!r}; choose one of {', '.join(GL_CHOICES)}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"unknown backend {self.backend!r}; choose one of {', '.join(BACKENDS)}")
        if self.address is not None and self.backend != "ray":
            raise ConfigError("--address names a Ray cluster: it needs --backend ray")
        if self.address is not None and not str(self.address).strip():
            raise ConfigError("--address must be 'auto' or the head node's HOST:PORT, got an empty string")
        if not str(self.scene).strip():
            raise ConfigError("scene must be 'all', a built-in scene name or a spec file path")
        if self.intrinsics is not None:
            self._validate_intrinsics()
        if self.bodies is not None and self.bodies not in ("skinned", "capsule"):
            raise ConfigError(f"bodies must be skinned or capsule, got {self.bodies!r}")

    def _validate_intrinsics(self) -> None:
        k = tuple(self.intrinsics or ())
        if len(k) != 4 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in k):
            raise ConfigError(f"intrinsics must be 4 finite numbers fx,fy,cx,cy, got {list(k)}")
        fx, fy, cx, cy = (float(v) for v in k)
        if fx <= 0 or fy <= 0:
            raise ConfigError(f"intrinsics: fx and fy must be > 0 pixels, got {fx:g}, {fy:g}")
        if not (0 < cx < self.width and 0 < cy < self.height):
            raise ConfigError(f"intrinsics: the principal point ({cx:g}, {cy:g}) must lie inside the "
                              f"{self.width}x{self.height} image (they are pixels at --resolution)")
        lo, hi = FOV_RANGE_DEG
        fovs = Intrinsics(fx, fy, cx, cy, self.width, self.height).fields_of_view
        for axis, fov in zip(("horizontal", "vertical"), fovs, strict=True):
            if not lo <= fov <= hi:
                raise ConfigError(f"intrinsics give a {axis} field of view of {fov:.1f} deg at "
                                  f"{self.width}x{self.height}; synthgaze renders {lo:g} to {hi:g} deg "
                                  "(are they pixels at --resolution?)")

    def identity(self, specs: dict[str, Any]) -> dict[str, Any]:
        """The settings that decide the content of every frame (JSON-serialisable, sorted).

        specs: the resolved scene specs, ``{name: SceneSpec}`` in the order frames pick them.
        """
        identity = {
            "format_version": FORMAT_VERSION,
            "seed": int(self.seed),
            "scene": "all" if self.scene == "all" else next(iter(specs)),
            "scene_specs": {name: spec_digest(s) for name, s in specs.items()},
            "persons": [int(self.persons[0]), int(self.persons[1])],
            "resolution": [int(self.width), int(self.height)],
            "depth_noise": self.depth_noise,
            "depth_format": self.depth_format,
            "frames_per_scene": int(self.frames_per_scene),
            "split_shares": [float(s) for s in self.shares],
            "max_attempts": int(self.max_attempts),
            # how each spec's mannequins are drawn (also inside its digest), readable here
            "bodies": {name: getattr(getattr(s, "persons", None), "bodies", None) for name, s in specs.items()},
        }
        if self.intrinsics is not None:  # absent for the default camera: older folders keep their identity
            identity["intrinsics"] = [float(v) for v in self.intrinsics]
        return identity


def describe_difference(stored: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """Human-readable list of settings that differ between two identities (empty if equal)."""
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key, "<missing>"), current.get(key, "<missing>")
        if a != b:
            if key == "scene_specs" and isinstance(a, dict) and isinstance(b, dict):
                changed = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
                out.append(f"scene specs {', '.join(changed)} differ (content or set of scenes)")
            else:
                out.append(f"{key.replace('_', ' ')} {_show(key, a)} (this run: {_show(key, b)})")
    return out


def _show(key: str, v: Any) -> str:
    if key in ("resolution", "persons") and isinstance(v, list) and len(v) == 2:
        return f"{v[0]}{'x' if key == 'resolution' else '-'}{v[1]}"
    return json.dumps(v)


def _int_at_least(name: str, value: Any, lo: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if value < lo:
        raise ConfigError(f"{name} must be >= {lo}, got {value}")
