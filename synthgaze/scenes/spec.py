"""Scene specs: the YAML files of ``synthgaze/scenes/`` parsed into frozen, validated dataclasses.

A scene spec is data, not code: it names a family of rooms (sizes, colours, patterns),
the furniture and objects that go into them and where, the camera placement (a Kinect on
a tripod), the lighting and how people behave. :func:`load_scene_spec` reads one by
name (a file of :func:`scenes_dir`) or by path and checks every field; any problem is a
:class:`SpecError` whose one-line message names the file, the field and the fix.

Conventions of the numbers in a spec: lengths in metres, angles in degrees, colours as
``[r, g, b]`` in [0, 1] (sRGB), ranges as ``[min, max]`` (inclusive; a single number
means ``[x, x]``), weights as ``{choice: weight}`` (non-negative, normalised by the
sampler). The room's world frame is z up with the floor at z = 0; the camera stands
near the front wall (y = 0) looking towards the back wall (y = depth); ``left`` is the
wall at x = 0 and ``right`` the one at x = width, as the camera sees them.

Every spec field is listed, with its unit and default, in the ``synthgaze/scenes/*.yaml`` files.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from gfie.layout import SPLITS
from synthgaze.people.behaviour import ACTIVITIES, BEHAVIOURS
from synthgaze.scenes.props import PROP_KINDS, chair_kinds, furniture_kinds, object_kinds, surface_kinds
from synthgaze.scenes.room import FLOOR_PATTERNS, WALL_PATTERNS
from synthgaze.seeding import Slot

Range = tuple[float, float]
IntRange = tuple[int, int]
Color = tuple[float, float, float]
Weights = tuple[tuple[str, float], ...]

WALLS = ("back", "left", "right")
POSTURES = ("standing", "sitting")
BODIES = ("skinned", "capsule", "skinned_v4")  # PersonsSpec.bodies: synthgaze.people.body_mesh.BODY_KINDS
SPLIT_NAMES = ("train", "valid", "test")


# A scene spec is read by a bounded YAML reader: at most MAX_SPEC_BYTES, at most
# MAX_SPEC_DEPTH nested collections, and no anchors or aliases (an alias bomb, "billion
# laughs", expands a few KB into gigabytes). Error lines are cut to MAX_ERROR_CHARS.
MAX_SPEC_BYTES = 1 << 20  # the built-in specs are about 4 KB
MAX_SPEC_DEPTH = 32
MAX_ERROR_CHARS = 500


class SpecError(ValueError):
    """A scene spec is missing, unknown or invalid. The message is one line saying what is
    wrong (file and field) and how to fix it, at most :data:`MAX_ERROR_CHARS` characters
    (a quoted value is cut, whatever it holds)."""

    def __init__(self, message: str) -> None:
        message = " ".join(str(message).split())
        if len(message) > MAX_ERROR_CHARS:
            message = message[:MAX_ERROR_CHARS - 3] + "..."
        super().__init__(message)


class _Refused(yaml.composer.ComposerError):
    """YAML that the bounded reader refuses (its message says what to write instead)."""


class _SpecLoader(yaml.SafeLoader):
    """PyYAML's safe loader, bounded: anchors and aliases are refused, and so is nesting
    deeper than :data:`MAX_SPEC_DEPTH` (PyYAML's composer recurses per level)."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            raise _Refused(
                None, None, "anchors (&name) and aliases (*name) are not allowed in a scene spec; "
                "write the values out", event.start_mark)
        depth = getattr(self, "_spec_depth", 0)
        if depth >= MAX_SPEC_DEPTH and isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            raise _Refused(
                None, None, f"nested more than {MAX_SPEC_DEPTH} levels deep", event.start_mark)
        self._spec_depth = depth + 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._spec_depth = depth


def read_spec_yaml(path: Path) -> Any:
    """The YAML document of a scene spec file, read by the bounded reader (see
    :data:`MAX_SPEC_BYTES`). Raises :class:`SpecError` (one line, naming the file)."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > MAX_SPEC_BYTES:
                raise SpecError(f"{path.name} is {size} bytes, more than the {MAX_SPEC_BYTES} a scene spec may "
                                "have")
            text = f.read(MAX_SPEC_BYTES + 1).decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SpecError(f"cannot read scene spec {path}: {e}") from None
    loader = _SpecLoader(text)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        fix = "" if isinstance(e, _Refused) else "; fix the syntax"
        raise SpecError(f"{path.name}: malformed YAML{where}: {problem}{fix}") from None
    finally:
        loader.dispose()


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class RoomSpec:
    """Room box and its surfaces. width (x), depth (y), height (z): metres.

    wall_colors / floor_colors / ceiling_colors: palettes of sRGB colours in [0, 1].
    wall_patterns / floor_patterns: weights over :data:`WALL_PATTERNS` / :data:`FLOOR_PATTERNS`.
    color_jitter: std of the multiplicative per-channel jitter applied to drawn colours.
    wall_targets: whether points on the walls may be gaze targets.
    ceiling: whether the room has a ceiling mesh.
    """

    width: Range
    depth: Range
    height: Range
    wall_colors: tuple[Color, ...]
    floor_colors: tuple[Color, ...]
    ceiling_colors: tuple[Color, ...]
    wall_patterns: Weights
    floor_patterns: Weights
    color_jitter: float = 0.05
    wall_targets: bool = True
    ceiling: bool = True


@dataclass(frozen=True)
class CameraSpec:
    """Kinect-on-a-tripod placement. height: metres above the floor; tilt_deg: downward
    pitch (0 = horizontal); distance: horizontal metres from the camera to the centre of the
    persons' area; yaw_deg: heading relative to the room's depth axis; wall_gap: metres
    between the front wall and the camera; znear: the renderer's near plane, metres."""

    height: Range = (1.0, 1.8)
    tilt_deg: Range = (0.0, 25.0)
    distance: Range = (1.5, 4.5)
    yaw_deg: Range = (-20.0, 20.0)
    wall_gap: Range = (0.2, 0.8)
    znear: float = 0.05


@dataclass(frozen=True)
class LightingSpec:
    """ambient: the renderer's ambient term in [0, 1]; sun_intensity: directional light,
    W/m^2 as pyrender reads it; sun_elevation_deg: its elevation above the horizon;
    point_count: number of point lights per layout; point_intensity: candela as pyrender
    reads it; temperature_k: colour temperature of every light, kelvin; jitter: std of the
    per-frame multiplicative jitter of every intensity."""

    ambient: Range = (0.15, 0.35)
    sun_intensity: Range = (1.5, 4.0)
    sun_elevation_deg: Range = (35.0, 80.0)
    point_count: IntRange = (1, 3)
    point_intensity: Range = (4.0, 14.0)
    temperature_k: Range = (3000.0, 6500.0)
    jitter: float = 0.15


@dataclass(frozen=True)
class PersonsSpec:
    """How people are placed and behave.

    area_width / area_depth: extent (metres) of the persons' area across and along the
    camera's view, centred ``camera.distance`` in front of it.
    pool_size: identities available per split, ``(train, valid, test)``.
    posture: weights over :data:`POSTURES`; activity: weights over :data:`ACTIVITIES`, the
    mix of the ``balanced`` behaviour; activity_v3: the mix of the ``v3`` behaviour (format
    3's, so that ``behaviour: v3`` reproduces format 3's frames).
    head_eye_ratio: (mean, std) of the fraction of a gaze shift the head makes.
    eye_limit_deg: the largest eye-in-head rotation; torso_follow_deg: head yaw relative
    to the torso beyond which the torso turns; facing_camera: probability that a freely
    placed person first faces the camera (otherwise a uniform heading).
    behaviour: ``"balanced"`` (default) or ``"v3"`` (:data:`synthgaze.people.behaviour.BEHAVIOURS`).
    torso_follows_target: ``balanced`` only: probability that a person's body turns to the
    target beyond ``torso_follow_deg`` (as ``v3``); the others turn only as far as the
    head's anatomical range requires, so their body's heading is drawn independently of
    the target.
    bodies: how the mannequins are drawn, one of :data:`BODIES`: ``"skinned"`` (smooth bodies
    deformed by the skeleton, with hands, faces and hair, and a front and a back since format 5;
    :mod:`synthgaze.people.body_mesh`), ``"capsule"`` (the rigid capsule parts of format 3) or
    ``"skinned_v4"`` (format 4's skinned bodies: no front/back clothing cue, 20 trunk segments,
    box shoes, format 4's face contrast); same skeletons and labels.
    """

    area_width: Range = (1.5, 3.0)
    area_depth: Range = (1.0, 2.0)
    pool_size: tuple[int, int, int] = (40, 10, 10)
    posture: Weights = (("standing", 0.65), ("sitting", 0.35))
    activity: Weights = (
        ("idle", 0.6),
        ("pointing", 0.04),
        ("touching", 0.04),
        ("reaching", 0.04),
        ("holding", 0.1),
        ("typing", 0.18),
    )
    activity_v3: Weights = (
        ("idle", 0.25),
        ("pointing", 0.15),
        ("touching", 0.15),
        ("reaching", 0.1),
        ("holding", 0.15),
        ("typing", 0.2),
    )
    head_eye_ratio: tuple[float, float] = (0.6, 0.12)
    eye_limit_deg: float = 35.0
    torso_follow_deg: float = 45.0
    facing_camera: float = 0.5
    behaviour: str = "balanced"
    torso_follows_target: float = 0.2

    bodies: str = "skinned"

    def mix(self) -> Weights:
        """The activity weights the behaviour draws from: ``activity_v3`` for ``v3``."""
        return self.activity_v3 if self.behaviour == "v3" else self.activity


@dataclass(frozen=True)
class ItemSpec:
    """One kind of furniture or object and how many of it a layout gets.

    kind: a furniture or object kind of :data:`synthgaze.scenes.props.PROP_KINDS`; count: (min,
    max) per layout; where: for furniture, walls of :data:`WALLS` and/or ``"floor"``; for
    objects, the surface kinds (``synthgaze.scenes.props.surface_kinds()``) it may stand on and/or
    ``"wall"``, as its kind's mounting allows; colors: palette (empty: the kind's default);
    target: whether its surface may hold gaze targets; chair: for kinds that take a chair
    (desks and benches), probability that a chair stands at it.
    """

    kind: str
    count: IntRange
    where: tuple[str, ...]
    colors: tuple[Color, ...] = ()
    target: bool = True
    chair: float = 0.0

    @property
    def is_furniture(self) -> bool:
        """Whether the kind is furniture (stands on the floor)."""
        return PROP_KINDS[self.kind].is_furniture


@dataclass(frozen=True)
class SceneSpec:
    """A scene family, as read from ``synthgaze/scenes/<name>.yaml``.

    name: the family's name (written to every frame as ``scene_family``);
    description: one sentence; room / camera / lighting / persons: see their classes;
    furniture / objects: the items a layout is furnished with.
    """

    name: str
    description: str
    room: RoomSpec
    camera: CameraSpec
    lighting: LightingSpec
    persons: PersonsSpec
    furniture: tuple[ItemSpec, ...]
    objects: tuple[ItemSpec, ...]

    def pool_size(self, split: str) -> int:
        """Number of mannequin identities available to ``split``."""
        return self.persons.pool_size[SPLIT_NAMES.index(split)]


# --------------------------------------------------------------------------- locating specs


def scenes_dir() -> Path:
    """The folder of the built-in specs: ``synthgaze/scenes/``, this module's own (package data, so a
    wheel install finds them where a checkout does)."""
    return Path(__file__).resolve().parent


def scene_names() -> list[str]:
    """Names of the built-in specs (file stems of ``synthgaze/scenes/*.yaml``), sorted."""
    d = scenes_dir()
    if not d.is_dir():
        return []
    return sorted(p.stem for p in d.glob("*.yaml"))


def load_scene_spec(name_or_path: str) -> SceneSpec:
    """Load and validate a spec: a built-in name (see :func:`scene_names`) or a path to a
    ``.yaml`` file. Raises :class:`SpecError` on an unknown name, a missing file, malformed
    YAML or any invalid field."""
    text = str(name_or_path)
    names = scene_names()
    if text in names:
        path = scenes_dir() / f"{text}.yaml"
    else:
        path = Path(text).expanduser()
        looks_like_path = path.suffix.lower() in (".yaml", ".yml") or "/" in text or "\\" in text
        if not looks_like_path:
            known = ", ".join(names) if names else f"none ({scenes_dir()} is missing or empty)"
            raise SpecError(
                f"unknown scene {text!r}: use one of the built-in scenes ({known}) "
                "or a path to a .yaml spec file"
            )
        if not path.is_file():
            raise SpecError(
                f"scene spec file not found: {path} (give an existing .yaml file or one of "
                f"the built-in names: {', '.join(names)})"
            )
    raw = read_spec_yaml(path)
    return parse_scene_spec(raw, source=path.name, default_name=path.stem)


def parse_scene_spec(raw: Any, source: str = "<spec>", default_name: str = "custom") -> SceneSpec:
    """Validate an already-parsed YAML document (a dict) into a :class:`SceneSpec`.

    source: file name used in error messages; default_name: the spec's name when the
    document has no ``name`` field. Raises :class:`SpecError`.
    """
    top = _Section(raw, source, "")
    name = top.string("name", default_name)
    if not name.replace("_", "").replace("-", "").isalnum():
        top.fail("name", f"must contain only letters, digits, '_' or '-', got {name!r}")
    description = top.string("description", "")
    room = _parse_room(top.section("room"))
    camera = _parse_camera(top.section("camera", required=False))
    lighting = _parse_lighting(top.section("lighting", required=False))
    persons = _parse_persons(top.section("persons", required=False))
    furniture = tuple(_parse_item(s, furniture=True) for s in top.section_list("furniture"))
    objects = tuple(_parse_item(s, furniture=False) for s in top.section_list("objects", required=False))
    top.finish()
    if not any(i.target for i in furniture + objects) and not room.wall_targets:
        top.fail(
            "objects",
            "no gaze target candidates: mark at least one item 'target: true' or set room.wall_targets: true",
        )
    return SceneSpec(name, description, room, camera, lighting, persons, furniture, objects)


# --------------------------------------------------------------------------- sections


def _parse_room(s: _Section) -> RoomSpec:
    room = RoomSpec(
        width=s.range("width", None, 2.5, 20.0),
        depth=s.range("depth", None, 3.0, 20.0),
        height=s.range("height", (2.6, 3.0), 2.2, 6.0),
        wall_colors=s.colors("wall_colors"),
        floor_colors=s.colors("floor_colors"),
        ceiling_colors=s.colors("ceiling_colors", ((0.92, 0.92, 0.9),)),
        wall_patterns=s.weights("wall_patterns", WALL_PATTERNS, (("plain", 1.0),)),
        floor_patterns=s.weights("floor_patterns", FLOOR_PATTERNS, (("plain", 1.0),)),
        color_jitter=s.number("color_jitter", 0.05, 0.0, 0.5),
        wall_targets=s.boolean("wall_targets", True),
        ceiling=s.boolean("ceiling", True),
    )
    s.finish()
    return room


def _parse_camera(s: _Section) -> CameraSpec:
    d = CameraSpec()
    cam = CameraSpec(
        height=s.range("height", d.height, 0.3, 3.0),
        tilt_deg=s.range("tilt_deg", d.tilt_deg, -20.0, 60.0),
        distance=s.range("distance", d.distance, 0.8, 10.0),
        yaw_deg=s.range("yaw_deg", d.yaw_deg, -60.0, 60.0),
        wall_gap=s.range("wall_gap", d.wall_gap, 0.05, 3.0),
        znear=s.number("znear", d.znear, 0.01, 1.0),
    )
    s.finish()
    return cam


def _parse_lighting(s: _Section) -> LightingSpec:
    d = LightingSpec()
    light = LightingSpec(
        ambient=s.range("ambient", d.ambient, 0.0, 1.0),
        sun_intensity=s.range("sun_intensity", d.sun_intensity, 0.0, 100.0),
        sun_elevation_deg=s.range("sun_elevation_deg", d.sun_elevation_deg, 5.0, 90.0),
        point_count=s.int_range("point_count", d.point_count, 0, 8),
        point_intensity=s.range("point_intensity", d.point_intensity, 0.0, 1000.0),
        temperature_k=s.range("temperature_k", d.temperature_k, 1500.0, 12000.0),
        jitter=s.number("jitter", d.jitter, 0.0, 1.0),
    )
    s.finish()
    return light


def _parse_persons(s: _Section) -> PersonsSpec:
    d = PersonsSpec()
    pool = s.section("pool_size", required=False)
    sizes = tuple(pool.integer(k, v, 1, 100_000) for k, v in zip(SPLIT_NAMES, d.pool_size))
    pool.finish()
    ratio = s.section("head_eye_ratio", required=False)
    he = (
        ratio.number("mean", d.head_eye_ratio[0], 0.0, 1.0),
        ratio.number("std", d.head_eye_ratio[1], 0.0, 0.5),
    )
    ratio.finish()
    persons = PersonsSpec(
        area_width=s.range("area_width", d.area_width, 0.2, 10.0),
        area_depth=s.range("area_depth", d.area_depth, 0.2, 10.0),
        pool_size=sizes,  # type: ignore[arg-type]
        posture=s.weights("posture", POSTURES, d.posture),
        activity=s.weights("activity", ACTIVITIES, d.activity),
        activity_v3=s.weights("activity_v3", ACTIVITIES, d.activity_v3),
        head_eye_ratio=he,
        eye_limit_deg=s.number("eye_limit_deg", d.eye_limit_deg, 5.0, 60.0),
        torso_follow_deg=s.number("torso_follow_deg", d.torso_follow_deg, 5.0, 120.0),
        facing_camera=s.number("facing_camera", d.facing_camera, 0.0, 1.0),
        behaviour=s.choice("behaviour", BEHAVIOURS, d.behaviour),
        torso_follows_target=s.number("torso_follows_target", d.torso_follows_target, 0.0, 1.0),
        bodies=s.string("bodies", d.bodies),
    )
    if persons.bodies not in BODIES:
        s.fail("bodies", f"must be one of {', '.join(BODIES)}, got {persons.bodies!r}")
    s.finish()
    return persons


def _parse_item(s: _Section, furniture: bool) -> ItemSpec:
    kinds = furniture_kinds() if furniture else object_kinds()
    kind = s.string("kind")
    if kind not in kinds:
        other = object_kinds() if furniture else furniture_kinds()
        hint = (
            f" ({kind!r} is listed under {'objects' if furniture else 'furniture'})" if kind in other else ""
        )
        s.fail(
            "kind",
            f"unknown {'furniture' if furniture else 'object'} kind {kind!r}{hint}; "
            f"use one of: {', '.join(kinds)}",
        )
    count = s.int_range("count", (1, 1), 0, 30)
    record = PROP_KINDS[kind]
    if furniture:
        allowed = WALLS + ("floor",)
    else:
        allowed = (surface_kinds() if record.on_surface else ()) + (("wall",) if record.on_wall else ())
    where = s.choices("where", allowed)
    chair = s.number("chair", 0.0, 0.0, 1.0)
    if chair > 0 and not record.takes_chair:
        s.fail("chair", f"only {' and '.join(chair_kinds())} take a chair, not {kind!r}; remove the field")
    item = ItemSpec(
        kind=kind,
        count=count,
        where=where,
        colors=s.colors("colors", ()),
        target=s.boolean("target", True),
        chair=chair,
    )
    s.finish()
    return item


# --------------------------------------------------------------------------- validation helpers


class _Section:
    """A mapping being validated: typed getters that raise :class:`SpecError` naming the
    field; :meth:`finish` rejects keys no getter asked for (typos)."""

    def __init__(self, raw: Any, source: str, path: str):
        self.source, self.path = source, path
        if raw is None:
            raw = {}
        if not isinstance(raw, dict):
            where = f"section {path!r}" if path else "the document"
            raise SpecError(f"{source}: {where} must be a mapping of fields, got {type(raw).__name__}")
        self.raw: dict[str, Any] = raw
        self.used: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str, message: str) -> None:
        raise SpecError(f"{self.source}: field {self._key(key)!r} {message}")

    def _get(self, key: str, default: Any) -> Any:
        self.used.add(key)
        if key in self.raw and self.raw[key] is not None:
            return self.raw[key]
        if default is None:
            self.fail(key, "is missing; add it")
        return default

    def finish(self) -> None:
        unknown = sorted(str(k) for k in self.raw if k not in self.used)
        if unknown:
            where = f"section {self.path!r}" if self.path else "the top level"
            known = ", ".join(sorted(self.used))
            raise SpecError(f"{self.source}: unknown field {unknown[0]!r} in {where}; known fields: {known}")

    def section(self, key: str, required: bool = True) -> _Section:
        self.used.add(key)
        raw = self.raw.get(key)
        if raw is None and required:
            self.fail(key, "is missing; add the section")
        return _Section(raw, self.source, self._key(key))

    def section_list(self, key: str, required: bool = True) -> list[_Section]:
        self.used.add(key)
        raw = self.raw.get(key)
        if raw is None:
            if required:
                self.fail(key, "is missing; add a list of items")
            return []
        if not isinstance(raw, list):
            self.fail(key, f"must be a list of items, got {type(raw).__name__}")
        return [_Section(r, self.source, f"{self._key(key)}[{i}]") for i, r in enumerate(raw)]

    def string(self, key: str, default: str | None = None) -> str:
        v = self._get(key, default)
        if not isinstance(v, str) or (not v and default is None):
            self.fail(key, f"must be a non-empty string, got {v!r}")
        return v

    def choice(self, key: str, allowed: tuple[str, ...], default: str) -> str:
        v = self.string(key, default)
        if v not in allowed:
            self.fail(key, f"must be one of {', '.join(allowed)}, got {v!r}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self._get(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"must be true or false, got {v!r}")
        return v

    def _num(self, key: str, v: Any, lo: float, hi: float, what: str = "a number") -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(key, f"must be {what}, got {v!r}")
        if not lo <= v <= hi:
            self.fail(key, f"is out of range: {v!r} not in [{lo:g}, {hi:g}]")
        return float(v)

    def number(self, key: str, default: float | None, lo: float, hi: float) -> float:
        return self._num(key, self._get(key, default), lo, hi)

    def integer(self, key: str, default: int | None, lo: int, hi: int) -> int:
        v = self._get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"must be an integer, got {v!r}")
        return int(self._num(key, v, lo, hi, "an integer"))

    def range(self, key: str, default: Range | None, lo: float, hi: float) -> Range:
        v = self._get(key, default)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [v, v]
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            self.fail(key, f"must be a [min, max] pair of numbers, got {v!r}")
        a = self._num(key, v[0], lo, hi, "a [min, max] pair of numbers")
        b = self._num(key, v[1], lo, hi, "a [min, max] pair of numbers")
        if a > b:
            self.fail(key, f"has min > max: {list(v)!r}; swap them")
        return (a, b)

    def int_range(self, key: str, default: IntRange | None, lo: int, hi: int) -> IntRange:
        v = self._get(key, default)
        if isinstance(v, int) and not isinstance(v, bool):
            v = [v, v]
        if (
            not isinstance(v, (list, tuple))
            or len(v) != 2
            or any(isinstance(x, bool) or not isinstance(x, int) for x in v)
        ):
            self.fail(key, f"must be an integer or a [min, max] pair of integers, got {v!r}")
        a = int(self._num(key, v[0], lo, hi, "an integer"))
        b = int(self._num(key, v[1], lo, hi, "an integer"))
        if a > b:
            self.fail(key, f"has min > max: {list(v)!r}; swap them")
        return (a, b)

    def colors(self, key: str, default: tuple[Color, ...] | None = None) -> tuple[Color, ...]:
        v = self._get(key, default)
        if isinstance(v, tuple):  # the default
            return v
        if not isinstance(v, list) or (not v and default is None):
            self.fail(key, f"must be a non-empty list of [r, g, b] colours in [0, 1], got {v!r}")
        out = []
        for c in v:
            if (
                not isinstance(c, (list, tuple))
                or len(c) != 3
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in c)
            ):
                self.fail(key, f"must be a list of [r, g, b] colours, got the entry {c!r}")
            if any(not 0.0 <= x <= 1.0 for x in c):
                self.fail(key, f"is out of range: colour {list(c)!r} must have components in [0, 1]")
            out.append((float(c[0]), float(c[1]), float(c[2])))
        return tuple(out)

    def weights(self, key: str, allowed: tuple[str, ...], default: Weights) -> Weights:
        v = self._get(key, default)
        if isinstance(v, tuple):
            return v
        if not isinstance(v, dict) or not v:
            self.fail(key, f"must be a mapping {{choice: weight}} over {', '.join(allowed)}, got {v!r}")
        out = []
        for name, w in v.items():
            if name not in allowed:
                self.fail(key, f"has unknown choice {name!r}; use some of: {', '.join(allowed)}")
            out.append((str(name), self._num(f"{key}.{name}", w, 0.0, 1e6, "a non-negative weight")))
        if sum(w for _, w in out) <= 0:
            self.fail(key, "needs at least one positive weight")
        return tuple(out)

    def choices(self, key: str, allowed: tuple[str, ...]) -> tuple[str, ...]:
        v = self._get(key, None)
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not v or any(not isinstance(x, str) for x in v):
            self.fail(key, f"must be a non-empty list of names from: {', '.join(allowed)}; got {v!r}")
        for x in v:
            if x not in allowed:
                self.fail(key, f"has {x!r}, which is not allowed here; use some of: {', '.join(allowed)}")
        return tuple(dict.fromkeys(v))


def resolve_specs(scene: str) -> dict[str, Any]:
    """``"all"`` -> every built-in spec ``{name: SceneSpec}`` (in :func:`scene_names` order);
    a name or a path -> ``{spec.name: spec}``. Raises :class:`SpecError`."""
    if scene == "all":
        names = list(scene_names())
        if not names:
            raise SpecError(f"no built-in scene specs found ({scenes_dir()} has no .yaml file)")
        return {name: load_scene_spec(name) for name in names}
    spec = load_scene_spec(scene)
    return {spec.name: spec}


def spec_name_for(slot: Slot, names: Sequence[str]) -> str:
    """The scene family of ``slot``'s layout: the families take turns per split, each split
    starting one family further along, so every split sees every family as soon as it has
    as many layouts as there are families."""
    return names[(slot.scene_index + SPLITS.index(slot.split)) % len(names)]
