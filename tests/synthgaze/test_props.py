"""Props: every kind's builder makes a sensible mesh; the records agree with their builders and
with the spec validation; a malformed record is refused."""

from __future__ import annotations

import numpy as np
import pytest

from synthgaze.scenes import props
from synthgaze.scenes.prop_builders import Prop
from synthgaze.scenes.props import FLOOR, PROP_KINDS, SURFACE, WALL, PropKind
from synthgaze.scenes.spec import SpecError, parse_scene_spec


def _built(kind: str, rng: np.random.Generator) -> Prop:
    return PROP_KINDS[kind].build(rng, (0.5, 0.5, 0.5))


def test_every_kind_has_a_builder_with_a_sensible_size() -> None:
    rng = np.random.default_rng(0)
    for kind in props.furniture_kinds() + props.object_kinds():
        record = PROP_KINDS[kind]
        for build in {record.build, record.wall_build} - {None}:
            prop = build(rng, (0.5, 0.5, 0.5))
            v, f, c = prop.mesh.arrays()
            assert len(f) > 0 and c.shape == (len(f), 4)
            w, d, h = prop.size
            assert 0.0 < w < 3.0 and 0.0 < d < 1.5 and 0.0 < h < 2.5, kind
            lo, hi = v.min(0), v.max(0)
            assert np.all(hi - lo < np.array([w, d, h]) + 0.25), kind  # the size bounds the mesh


def test_records_agree_with_their_builders() -> None:
    rng = np.random.default_rng(1)
    for kind, record in PROP_KINDS.items():
        if record.build is None:
            continue
        for _ in range(3):
            prop = _built(kind, rng)
            # surface furniture offers surfaces inside its footprint; nothing else does
            assert bool(prop.surfaces) == record.surface, kind
            w, d, h = prop.size
            for s in prop.surfaces:
                assert abs(s.cx) + s.hx <= w / 2 + 1e-9 and abs(s.cy) + s.hy <= d / 2 + 1e-9, kind
                assert 0.0 < s.z <= h + 1e-9 and s.clearance > 0, kind
            for st in prop.seats:
                assert 0.35 < st.height < 0.65 and abs(st.hip_x) < w / 2 and abs(st.hip_y) < d / 2, kind
        assert bool(prop.seats) == (kind in ("chair", "sofa", "armchair")), kind


def test_held_forms_face_forward_and_fit_in_a_hand() -> None:
    rng = np.random.default_rng(2)
    assert props.held_kinds() == ("book", "tablet", "phone", "mug", "box")  # the draw order is pinned
    for kind in props.held_kinds():
        v, f, c = PROP_KINDS[kind].held(rng).arrays()
        assert len(f) > 0 and c.shape == (len(f), 4)
        assert np.all(np.abs(v.mean(axis=0)) < 0.1) and np.all(v.max(0) - v.min(0) < 0.3), kind


def test_the_derived_lists_are_the_known_ones() -> None:
    assert props.furniture_kinds() == ("armchair", "bench", "cabinet", "chair", "coffee_table", "desk",
                                       "floor_lamp", "plant", "shelf", "sofa", "table")
    assert props.surface_kinds() == ("bench", "cabinet", "coffee_table", "desk", "shelf", "table")
    assert props.chair_kinds() == ("desk", "bench")
    wall_only = [k for k in props.object_kinds() if PROP_KINDS[k].mounting == (WALL,)]
    assert wall_only == ["clock", "picture", "poster", "whiteboard", "window"]
    assert "tablet" not in props.object_kinds() and PROP_KINDS["tablet"].held is not None


def test_the_spec_validation_reads_the_table(monkeypatch: pytest.MonkeyPatch) -> None:
    base = {"name": "t", "room": {"width": 4, "depth": 5, "wall_colors": [[0.8, 0.8, 0.8]],
                                  "floor_colors": [[0.4, 0.4, 0.4]]},
            "furniture": [{"kind": "desk", "where": ["back"]}]}
    doc = {**base, "objects": [{"kind": "lantern", "where": ["desk"]}]}
    with pytest.raises(SpecError, match="unknown object kind 'lantern'"):
        parse_scene_spec(doc, "t.yaml")
    monkeypatch.setitem(PROP_KINDS, "lantern", PropKind(PROP_KINDS["vase"].build, (SURFACE,)))
    spec = parse_scene_spec(doc, "t.yaml")
    assert spec.objects[0].kind == "lantern" and not spec.objects[0].is_furniture
    with pytest.raises(SpecError, match="has 'wall', which is not allowed"):
        parse_scene_spec({**base, "objects": [{"kind": "lantern", "where": ["wall"]}]}, "t.yaml")
    with pytest.raises(SpecError, match="only desk and bench take a chair"):
        table = {"kind": "table", "where": ["floor"], "chair": 0.5}
        parse_scene_spec({**base, "furniture": [table]}, "t.yaml")


@pytest.mark.parametrize("kwargs,message", [
    ({"mounting": ("ceiling",)}, "mounting must be"),
    ({"mounting": (FLOOR, SURFACE)}, "mounting must be"),
    ({"mounting": (SURFACE,), "build": None}, "needs a builder"),
    ({"mounting": (), "build": None}, "must be held"),
    ({"mounting": (WALL,)}, "wall_height is needed"),
    ({"mounting": (SURFACE,), "wall_height": (1.0, 1.5)}, "wall_height is needed"),
    ({"mounting": (FLOOR,), "oriented": True}, "furniture"),
    ({"mounting": (SURFACE,), "takes_chair": True}, "objects take no furniture fields"),
    ({"mounting": (SURFACE,), "zone": "middle"}, "zone must be"),
])
def test_malformed_records_are_refused(kwargs: dict, message: str) -> None:
    args = {"build": PROP_KINDS["vase"].build, **kwargs}
    with pytest.raises(ValueError, match=message):
        PropKind(**args)
