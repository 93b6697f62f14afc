"""The generator's options: the text parsers, the validation of every setting, the identity
that decides resume vs refuse, and its human-readable differences."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest

from gfie.camera import Intrinsics, parse_intrinsics
from gfie.errors import ConfigError
from gfie.layout import FORMAT_VERSION
from synthgaze.run.settings import (
    GeneratorConfig,
    available_cores,
    describe_difference,
    intrinsics_for_hfov,
    parse_persons,
    parse_resolution,
    spec_digest,
)
from synthgaze.scenes.spec import load_scene_spec


def test_parsers() -> None:
    assert parse_resolution("640x360") == (640, 360)
    assert parse_resolution(" 1920 X 1080 ") == (1920, 1080)
    assert parse_persons("2") == (2, 2) and parse_persons("1-3") == (1, 3)
    assert parse_persons(" 1 - 4 ") == (1, 4)
    for bad in ("640", "640x", "x360", "640x360x2", "-640x360", "640*360"):
        with pytest.raises(ConfigError, match="WIDTHxHEIGHT"):
            parse_resolution(bad)
    for bad in ("", "two", "1-", "-2", "1-2-3", "1.5"):
        with pytest.raises(ConfigError, match="persons must be a count"):
            parse_persons(bad)


BAD = [
    ({"n": 0}, "n (number of frames) must be >= 1"),
    ({"n": 2.5}, "must be an integer"),
    ({"n": True}, "must be an integer"),
    ({"n": 2_000_000}, "at most"),
    ({"seed": -1}, "seed must be >= 0"),
    ({"workers": 0}, "workers must be >= 1"),
    ({"workers": 1000}, "workers must be at most"),
    ({"persons": (3, 1)}, "range 3-1 is empty"),
    ({"persons": (0, 1)}, "persons must be >= 1"),
    ({"persons": (1, 9)}, "at most 4 per frame"),
    ({"width": 16}, "width must be >= 32"),
    ({"width": 641}, "even width and height"),
    ({"width": 8000}, "too large"),
    ({"depth_noise": "lidar"}, "unknown depth noise model 'lidar'; choose one of none, kinect"),
    ({"depth_format": "exr"}, "unknown depth format 'exr'"),
    ({"frames_per_scene": 0}, "frames per scene must be >= 1"),
    ({"frames_per_scene": 10_000}, "4-digit frame"),
    ({"shares": (1.0, 0.0)}, "split shares"),
    ({"shares": (0.0, 0.0, 0.0)}, "split shares"),
    ({"max_attempts": 0}, "max attempts must be >= 1"),
    ({"gl": "vulkan"}, "unknown OpenGL platform 'vulkan'"),
    ({"scene": "  "}, "scene must be"),
    ({"intrinsics": (500.0, 500.0, 320.0)}, "4 finite numbers"),
    ({"intrinsics": (500.0, float("nan"), 320.0, 180.0)}, "4 finite numbers"),
    ({"intrinsics": (0.0, 500.0, 320.0, 180.0)}, "fx and fy must be > 0"),
    ({"intrinsics": (500.0, 500.0, 700.0, 180.0)}, "principal point (700, 180) must lie inside the 640x360"),
    ({"intrinsics": (80.0, 300.0, 320.0, 180.0)}, "horizontal field of view of 151.9 deg at 640x360"),
    ({"intrinsics": (2000.0, 2000.0, 320.0, 180.0)}, "horizontal field of view of 18.2 deg"),
]


def test_intrinsics_parsers(tmp_path: Path) -> None:
    import numpy as np

    assert parse_intrinsics("500, 501,320,180.5") == (500.0, 501.0, 320.0, 180.5)
    np.save(tmp_path / "k.npy", np.array([400.0, 400.0, 320.0, 180.0]))
    np.save(tmp_path / "K.npy", np.array([[400.0, 0, 321.0], [0, 401.0, 181.0], [0, 0, 1]]))
    assert parse_intrinsics(str(tmp_path / "k.npy")) == (400.0, 400.0, 320.0, 180.0)
    assert parse_intrinsics(str(tmp_path / "K.npy")) == (400.0, 401.0, 321.0, 181.0)
    np.save(tmp_path / "bad.npy", np.array([1.0, 2.0]))
    for bad, message in (("500,500,320,x", "fx,fy,cx,cy in pixels"), ("no-such.npy", "neither fx,fy,cx,cy"),
                         (str(tmp_path / "bad.npy"), "4 finite numbers")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            parse_intrinsics(bad)
    f, f2, cx, cy = intrinsics_for_hfov(90.0, 640, 360)
    assert f == f2 == pytest.approx(320.0) and (cx, cy) == (320.0, 180.0)
    vertical = 2 * math.degrees(math.atan(180 / 320))
    assert Intrinsics(f, f, cx, cy, 640, 360).fields_of_view == pytest.approx((90.0, vertical))
    assert Intrinsics.kinect(1920, 1080).fields_of_view[0] == pytest.approx(92.9, abs=0.05)  # as docs/format.md says
    with pytest.raises(ConfigError, match="between 0 and 180"):
        intrinsics_for_hfov(180.0, 640, 360)


def test_the_camera_is_the_kinect_by_default_else_the_given_pinhole() -> None:
    from gfie.camera import Intrinsics

    assert GeneratorConfig(n=1, width=320, height=180).camera() == Intrinsics.kinect(320, 180)
    k = GeneratorConfig(n=1, width=320, height=180, intrinsics=(200.0, 210.0, 150.0, 95.0))
    k.validate()
    assert k.camera() == Intrinsics(200.0, 210.0, 150.0, 95.0, 320, 180)


@pytest.mark.parametrize("change,message", BAD, ids=[str(c) for c, _ in BAD])
def test_validation_names_the_setting(change: dict, message: str) -> None:
    config = dataclasses.replace(GeneratorConfig(n=10, workers=1), **change)
    with pytest.raises(ConfigError, match=re.escape(message)):
        config.validate()


def test_defaults_are_valid_and_custom_models_can_be_given() -> None:
    GeneratorConfig(n=10).validate()
    assert GeneratorConfig(n=1).workers == available_cores() >= 1
    GeneratorConfig(n=10, depth_noise="mine").validate(depth_noise_models=("mine",))
    with pytest.raises(ConfigError, match="choose one of mine"):
        GeneratorConfig(n=10).validate(depth_noise_models=("mine",))


def test_identity_holds_what_decides_the_frames_only() -> None:
    specs = {"office": load_scene_spec("office")}
    a = GeneratorConfig(n=10, out=Path("a"), workers=1, scene="office")
    ident = a.identity(specs)
    assert ident["format_version"] == FORMAT_VERSION and ident["scene"] == "office"
    assert ident["scene_specs"] == {"office": spec_digest(specs["office"])}
    assert ident["resolution"] == [640, 360] and ident["persons"] == [1, 1]
    assert ident["depth_noise"] == "kinect"
    # the number of frames, the folder, the workers, the platform and overwrite change no frame
    b = dataclasses.replace(a, n=99, out=Path("b"), workers=4, gl="egl", overwrite=True)
    assert b.identity(specs) == ident
    for change in ({"seed": 1}, {"persons": (1, 2)}, {"width": 320}, {"depth_noise": "none"},
                   {"depth_format": "png16"}, {"frames_per_scene": 5}, {"max_attempts": 3},
                   {"shares": (0.8, 0.1, 0.1)}, {"intrinsics": (400.0, 400.0, 320.0, 180.0)}):
        assert dataclasses.replace(a, **change).identity(specs) != ident, change
    # the default camera adds no key, so folders written before the option keep their identity
    assert "intrinsics" not in ident
    assert dataclasses.replace(a, intrinsics=(400.0, 400.0, 320.0, 180.0)).identity(specs)["intrinsics"] == [
        400.0, 400.0, 320.0, 180.0]


def test_spec_digest_follows_content() -> None:
    office = load_scene_spec("office")
    assert spec_digest(office) == spec_digest(load_scene_spec("office"))
    assert len(spec_digest(office)) == 16
    tweaked = dataclasses.replace(office, room=dataclasses.replace(office.room, color_jitter=0.07))
    assert spec_digest(tweaked) != spec_digest(office)
    assert spec_digest(load_scene_spec("lab")) != spec_digest(office)


def test_describe_difference() -> None:
    specs = {"office": load_scene_spec("office"), "lab": load_scene_spec("lab")}
    a = GeneratorConfig(n=10, workers=1).identity(specs)
    assert describe_difference(a, a) == []
    b = GeneratorConfig(n=10, workers=1, seed=3, width=320, height=180, persons=(1, 3)).identity(specs)
    assert describe_difference(a, b) == [
        "persons 1-1 (this run: 1-3)",
        "resolution 640x360 (this run: 320x180)",
        "seed 0 (this run: 3)",
    ]
    c = dict(a, scene_specs={**a["scene_specs"], "lab": "0" * 16})
    assert describe_difference(a, c) == ["scene specs lab differ (content or set of scenes)"]
    d = {k: v for k, v in a.items() if k != "max_attempts"}
    assert describe_difference(a, d) == ['max attempts 20 (this run: "<missing>")']
