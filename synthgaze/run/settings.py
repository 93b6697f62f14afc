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

from gfie.camera import Intrinsics
from gfie.errors import ConfigError
from gfie.layout import FORMAT_VERSION
from synthgaze.seeding import DEFAULT_SHARES
from synthgaze.sensor.models import DEFAULT_DEPTH_MODEL, DEPTH_MODELS

# The loggers whose records a run shows: the generator's and the format package's (which writes
# the aggregate files), not OpenGL's INFO chatter.
LOG_PACKAGES = ("synthgaze", "gfie")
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
FOV_RANGE_DEG = (30.0, 140.0)
BEHAVIOUR_CHOICES = ("v3", "balanced")  # synthgaze.people.behaviour.BEHAVIOURS
KEYPOINT_MODELS = ("oracle", "measured")  # synthgaze.sensor.keypoint_noise
BODY_CHOICES = ("skinned", "capsule", "skinned_v4")  # synthgaze.scenes.spec.BODIES
DEFAULT_KEYPOINT_MODEL = "measured"  # fields of view --intrinsics / --hfov may give, each axis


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
    depth_noise: sensor model name (a key of ``synthgaze.sensor.models.DEPTH_MODELS``).
    depth_format: ``"npy"`` (float32 metres, NaN invalid; GFIE's) or ``"png16"`` (uint16 mm, 0 invalid).
    frames_per_scene: frames per scene layout (GFIE scene folder).
    shares: train / valid / test fractions of the split schedule.
    max_attempts: resamples allowed per frame when its label checks fail.
    gl: OpenGL platform, ``"auto"``, ``"egl"`` or ``"osmesa"``.
    overwrite: replace an existing dataset in ``out``.
    backend: ``"local"`` (a process pool on this machine) or ``"ray"`` (tasks on a Ray cluster,
        :mod:`synthgaze.run.ray_cluster`).
    address: the Ray cluster (``"auto"`` or ``HOST:PORT``; None: ``$RAY_ADDRESS``, else a new
        local instance); only with the ``ray`` backend.
    intrinsics: the camera's ``(fx, fy, cx, cy)`` in pixels at ``width`` x ``height``; None
        (default): the Azure Kinect's colour camera scaled to the resolution, as GFIE's.
    behaviour: None (default: each spec's ``persons.behaviour``) or ``"v3"`` / ``"balanced"``
        for every spec (:meth:`apply_to_specs`).
    activity: None (each spec's mix) or ``((activity, weight), ...)`` replacing every spec's
        mix, e.g. ``(("idle", 1.0),)`` for an idle-only variant of the same layouts.
    keypoints_model: how ``keypoints_2d_detected`` is drawn: ``"measured"`` (default, from
        the table measured with BlazePose, :mod:`synthgaze.sensor.keypoint_noise`) or ``"oracle"``
        (format 3's, built from the exact occlusion flag, :func:`synthgaze.sensor.detect_keypoints`).
    bodies: the mannequins' bodies in every scene spec, ``"skinned"``, ``"capsule"`` or
        ``"skinned_v4"`` (format 4's skinned bodies) (``synthgaze.scenes.spec.BODIES``); None
        (default): as each spec's ``persons.bodies`` says.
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
    behaviour: str | None = None
    activity: tuple[tuple[str, float], ...] | None = None
    keypoints_model: str = DEFAULT_KEYPOINT_MODEL
    bodies: str | None = None

    def apply_to_specs(self, specs: dict[str, Any]) -> dict[str, Any]:
        """``specs`` ({name: SceneSpec}) with :attr:`behaviour`, :attr:`activity` and
        :attr:`bodies` applied to every spec's persons (the mix the behaviour draws from is
        replaced)."""
        from dataclasses import replace

        out = {}
        for name, spec in specs.items():
            ps = spec.persons
            if self.behaviour is not None:
                ps = replace(ps, behaviour=self.behaviour)
            if self.activity is not None:
                ps = replace(ps, activity=tuple(self.activity), activity_v3=tuple(self.activity))
            if self.bodies is not None:
                ps = replace(ps, bodies=self.bodies)
            out[name] = replace(spec, persons=ps)
        return out

    def camera(self) -> Intrinsics:
        """The pinhole every frame is rendered with (see ``intrinsics``)."""
        if self.intrinsics is None:
            return Intrinsics.kinect(self.width, self.height)
        fx, fy, cx, cy = (float(v) for v in self.intrinsics)
        return Intrinsics(fx, fy, cx, cy, int(self.width), int(self.height))

    def validate(self, depth_noise_models: tuple[str, ...] | None = None) -> None:
        """Raise :class:`ConfigError` naming the first invalid setting.

        depth_noise_models: accepted noise model names (default: the keys of
            ``synthgaze.sensor.models.DEPTH_MODELS``).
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
        if self.behaviour is not None and self.behaviour not in BEHAVIOUR_CHOICES:
            raise ConfigError(f"unknown behaviour {self.behaviour!r}; choose one of {', '.join(BEHAVIOUR_CHOICES)}")
        if self.keypoints_model not in KEYPOINT_MODELS:
            raise ConfigError(f"unknown key-point model {self.keypoints_model!r}; choose one of "
                              f"{', '.join(KEYPOINT_MODELS)}")
        if self.activity is not None:
            _validate_activity(self.activity)
        if self.bodies is not None and self.bodies not in BODY_CHOICES:
            raise ConfigError(f"unknown bodies {self.bodies!r}; choose one of {', '.join(BODY_CHOICES)}")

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
        # the factors of format 4 (the specs' digests above cover the resolved behaviour and mix)
        identity["keypoints_model"] = self.keypoints_model
        identity["behaviour"] = {name: getattr(getattr(s, "persons", None), "behaviour", None)
                                 for name, s in specs.items()}
        identity["activity_override"] = (None if self.activity is None
                                         else [[a, float(w)] for a, w in self.activity])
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


def parse_activity(text: str) -> tuple[tuple[str, float], ...]:
    """``"idle=1"`` or ``"idle=0.5,pointing=0.5"`` -> ``(("idle", 1.0), ...)`` (order kept)."""
    out = []
    for part in str(text).split(","):
        name, eq, w = part.strip().partition("=")
        if not eq:
            raise ConfigError(f"activity mix {text!r}: write NAME=WEIGHT[,NAME=WEIGHT...], e.g. idle=1")
        try:
            out.append((name.strip(), float(w)))
        except ValueError:
            raise ConfigError(f"activity mix {text!r}: weight {w!r} of {name!r} is not a number") from None
    mix = tuple(out)
    _validate_activity(mix)
    return mix


def _validate_activity(mix: Any) -> None:
    from synthgaze.people.behaviour import ACTIVITIES

    names = [a for a, _ in mix]
    for a, w in mix:
        if a not in ACTIVITIES:
            raise ConfigError(f"unknown activity {a!r} in the activity mix; use some of: {', '.join(ACTIVITIES)}")
        if not math.isfinite(w) or w < 0:
            raise ConfigError(f"activity weight of {a!r} must be a non-negative number, got {w}")
    if len(set(names)) != len(names) or sum(w for _, w in mix) <= 0:
        raise ConfigError("the activity mix needs distinct activities and at least one positive weight")
