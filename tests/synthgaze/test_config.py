"""Scene specs: the built-in files load; every kind of bad input is a one-line SpecError that
names the file and the field."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import yaml

from synthgaze.scenes import spec as scenes_spec
from synthgaze.scenes.spec import SceneSpec, SpecError, load_scene_spec, parse_scene_spec, scene_names

MINIMAL = {
    "name": "tiny",
    "room": {
        "width": [4, 5],
        "depth": [5, 6],
        "wall_colors": [[0.9, 0.9, 0.9]],
        "floor_colors": [[0.5, 0.5, 0.5]],
    },
    "furniture": [{"kind": "desk", "count": [1, 2], "where": ["back"], "chair": 0.5}],
    "objects": [{"kind": "monitor", "count": 1, "where": ["desk"]}],
}


def _write(tmp_path: Path, doc: dict | str, name: str = "spec.yaml") -> Path:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc), encoding="utf-8")
    return p


def _with(path: str, value: object) -> dict:
    """MINIMAL with the dotted field ``path`` set to ``value``."""
    doc = yaml.safe_load(yaml.safe_dump(MINIMAL))
    keys = path.split(".")
    d = doc
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d.setdefault(k, {})
    d[keys[-1] if not isinstance(d, list) else int(keys[-1])] = value
    return doc


def test_builtin_specs_load_and_are_sorted() -> None:
    names = scene_names()
    assert names == sorted(names)
    assert {"office", "living_room", "lab"} <= set(names)
    for n in names:
        spec = load_scene_spec(n)
        assert isinstance(spec, SceneSpec) and spec.name == n
        assert spec.furniture and spec.description
        assert spec.pool_size("train") >= spec.pool_size("valid") >= 1
    lab = load_scene_spec("lab")
    assert any(o.kind == "robot_arm" for o in lab.objects)


def test_scenes_dir_is_inside_the_package() -> None:
    # package data (pyproject's package-data), found the same way from a checkout and from a wheel
    assert scenes_spec.scenes_dir() == Path(scenes_spec.__file__).resolve().parent  # the specs sit beside their reader
    assert (scenes_spec.scenes_dir() / "office.yaml").is_file()


def test_the_benches_shifted_spec_differs_from_its_family_only_in_the_camera() -> None:
    # bench/pretrain_value.py's documented target: the living room from near the ceiling
    base = load_scene_spec("living_room")
    high = load_scene_spec(str(Path(__file__).resolve().parents[2] / "bench" / "scenes"
                                / "living_room_high_camera.yaml"))
    assert high.name == "living_room_high_camera"
    assert high.camera.height == (2.0, 2.4) and high.camera.tilt_deg == (25.0, 40.0)
    assert base.camera.height[1] < high.camera.height[0] and base.camera.tilt_deg[1] <= high.camera.tilt_deg[0]
    assert high.camera.height[1] < base.room.height[0]  # below the lowest ceiling
    for part in ("room", "lighting", "persons", "furniture", "objects"):
        assert getattr(high, part) == getattr(base, part), part


def test_spec_is_hashable_and_picklable() -> None:
    spec = load_scene_spec("office")
    assert hash(spec) == hash(load_scene_spec("office"))
    assert pickle.loads(pickle.dumps(spec)) == spec


def test_load_by_path_and_defaults(tmp_path: Path) -> None:
    spec = load_scene_spec(str(_write(tmp_path, MINIMAL)))
    assert spec.name == "tiny"
    assert spec.room.height == (2.6, 3.0)  # default
    assert spec.camera == scenes_spec.CameraSpec()
    assert spec.lighting == scenes_spec.LightingSpec()
    assert spec.persons.pool_size == (40, 10, 10)
    assert spec.objects[0].count == (1, 1)  # a single number is [n, n]
    assert spec.furniture[0].chair == 0.5
    doc = dict(MINIMAL)
    del doc["name"]
    assert load_scene_spec(str(_write(tmp_path, doc, "my_room.yaml"))).name == "my_room"


def test_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(SpecError, match="unknown scene 'ofice'") as e:
        load_scene_spec("ofice")
    for n in scene_names():
        assert n in str(e.value)
    assert "\n" not in str(e.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match="not found"):
        load_scene_spec(str(tmp_path / "nope.yaml"))


def test_malformed_yaml_says_where(tmp_path: Path) -> None:
    p = _write(tmp_path, "room:\n  width: [4, 5\n  depth: 3\n")
    with pytest.raises(SpecError, match=r"spec.yaml: malformed YAML at line \d+") as e:
        load_scene_spec(str(p))
    assert "\n" not in str(e.value)
    with pytest.raises(SpecError, match="the document must be a mapping"):
        load_scene_spec(str(_write(tmp_path, "- 1\n- 2\n")))


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("camera.height", "tall", r"field 'camera.height' must be a \[min, max\] pair"),
        ("camera.tilt_deg", [0, 80], r"field 'camera.tilt_deg' is out of range: 80 not in \[-20, 60\]"),
        ("room.width", [6, 4], r"field 'room.width' has min > max"),
        ("room.wall_colors", [[1.2, 0, 0]], r"field 'room.wall_colors' is out of range"),
        ("room.wall_colors", [[1, 0]], r"field 'room.wall_colors' must be a list of \[r, g, b\] colours"),
        ("room.ceiling", "yes", r"field 'room.ceiling' must be true or false"),
        ("room.floor_patterns", {"marble": 1}, r"field 'room.floor_patterns' has unknown choice 'marble'"),
        (
            "room.wall_patterns",
            {"plain": 0},
            r"field 'room.wall_patterns' needs at least one positive weight",
        ),
        ("persons.activity", {"idle": -1}, r"field 'persons.activity.idle' is out of range"),
        ("persons.pool_size", {"train": 2.5}, r"field 'persons.pool_size.train' must be an integer"),
        ("persons.head_eye_ratio", {"mean": 1.5}, r"field 'persons.head_eye_ratio.mean' is out of range"),
        ("lighting.point_count", [1, 20], r"field 'lighting.point_count' is out of range"),
        ("furniture.0.kind", "bed", r"field 'furniture\[0\].kind' unknown furniture kind 'bed'; use one of"),
        ("furniture.0.kind", "monitor", r"'monitor' is listed under objects"),
        (
            "furniture.0.where",
            ["desk"],
            r"field 'furniture\[0\].where' has 'desk', which is not allowed here",
        ),
        ("furniture.0.count", [1.5, 2], r"field 'furniture\[0\].count' must be an integer"),
        ("objects.0.chair", 0.5, r"field 'objects\[0\].chair' only desk and bench take a chair"),
        ("name", "my room!", r"field 'name' must contain only letters"),
    ],
)
def test_bad_fields_name_the_field(tmp_path: Path, path: str, value: object, message: str) -> None:
    p = _write(tmp_path, _with(path, value))
    with pytest.raises(SpecError, match=message) as e:
        load_scene_spec(str(p))
    assert str(e.value).startswith("spec.yaml: ")
    assert "\n" not in str(e.value)


def test_where_depends_on_the_kind() -> None:
    spec = parse_scene_spec(_with("objects.0", {"kind": "tv", "where": ["wall", "desk", "wall"]}), "x.yaml")
    assert spec.objects[0].where == ("wall", "desk")  # both allowed for a TV; duplicates dropped
    with pytest.raises(SpecError, match=r"objects\[0\].where' has 'wall'.*use some of: bench"):
        parse_scene_spec(_with("objects.0", {"kind": "monitor", "where": ["wall"]}), "x.yaml")


def test_wall_only_objects_cannot_stand_on_surfaces() -> None:
    doc = _with("objects.0", {"kind": "poster", "where": ["desk"]})
    with pytest.raises(SpecError, match=r"objects\[0\].where' has 'desk'.*use some of: wall"):
        parse_scene_spec(doc, "x.yaml")


def test_unknown_field_is_a_typo(tmp_path: Path) -> None:
    doc = _with("camera.hieght", [1.0, 1.5])
    with pytest.raises(
        SpecError, match=r"unknown field 'hieght' in section 'camera'; known fields: .*height"
    ):
        parse_scene_spec(doc, "x.yaml")
    with pytest.raises(SpecError, match=r"unknown field 'lights' in the top level"):
        parse_scene_spec({**MINIMAL, "lights": {}}, "x.yaml")


def test_missing_required_fields() -> None:
    with pytest.raises(SpecError, match=r"field 'room' is missing"):
        parse_scene_spec({k: v for k, v in MINIMAL.items() if k != "room"}, "x.yaml")
    with pytest.raises(SpecError, match=r"field 'furniture' is missing"):
        parse_scene_spec({k: v for k, v in MINIMAL.items() if k != "furniture"}, "x.yaml")
    room = {k: v for k, v in MINIMAL["room"].items() if k != "width"}
    with pytest.raises(SpecError, match=r"field 'room.width' is missing"):
        parse_scene_spec({**MINIMAL, "room": room}, "x.yaml")
    with pytest.raises(SpecError, match=r"field 'furniture\[0\].where' is missing; add it"):
        parse_scene_spec({**MINIMAL, "furniture": [{"kind": "desk"}]}, "x.yaml")


def test_a_spec_needs_target_candidates() -> None:
    doc = _with("room.wall_targets", False)
    doc["furniture"][0]["target"] = False
    doc["objects"][0]["target"] = False
    with pytest.raises(SpecError, match="no gaze target candidates"):
        parse_scene_spec(doc, "x.yaml")


def _laughs(levels: int = 6, width: int = 10) -> str:
    """A "billion laughs" spec: each level an anchored list of ``width`` aliases of the one
    before, the last used as a field (``width ** levels`` strings once expanded)."""
    lines = ["name: bomb", 'l0: &l0 "lol"']
    for k in range(1, levels + 1):
        lines.append(f"l{k}: &l{k} [{', '.join([f'*l{k - 1}'] * width)}]")
    lines.append(f"room: {{width: *l{levels}}}")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_in_one_short_line(tmp_path: Path) -> None:
    p = _write(tmp_path, _laughs())
    assert p.stat().st_size < 1000
    with pytest.raises(SpecError, match=r"spec.yaml: malformed YAML at line 2, column \d+: anchors .* aliases") as e:
        load_scene_spec(str(p))
    assert "\n" not in str(e.value) and len(str(e.value)) <= scenes_spec.MAX_ERROR_CHARS


def test_deep_nesting_and_huge_specs_are_refused(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match=r"malformed YAML at line 1.*nested more than 32 levels"):
        load_scene_spec(str(_write(tmp_path, "room: " + "[" * 100_000 + "]" * 100_000 + "\n")))
    big = _write(tmp_path, "name: big\n" + "#" * (scenes_spec.MAX_SPEC_BYTES + 1) + "\n", "big.yaml")
    with pytest.raises(SpecError, match=r"big.yaml is \d+ bytes, more than"):
        load_scene_spec(str(big))


def test_an_error_quoting_a_huge_value_is_cut() -> None:
    with pytest.raises(SpecError) as e:
        parse_scene_spec({**MINIMAL, "name": "x!" * 100_000}, "x.yaml")
    assert str(e.value).startswith("x.yaml: field 'name'") and len(str(e.value)) <= scenes_spec.MAX_ERROR_CHARS
