"""docs/extending.md's worked examples, exactly as the document writes them: the classroom
scene spec, the globe prop kind and the stereo depth model are read from its code blocks,
built, and used to generate small datasets that pass ``python -m synthgaze check``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from synthgaze import cli
from synthgaze.scenes import prop_builders, props
from synthgaze.scenes.spec import SpecError, parse_scene_spec
from synthgaze.sensor import models as sensor

DOC = Path(__file__).resolve().parents[2] / "docs" / "extending.md"
SMALL = ("--n", "10", "--resolution", "160x90", "--workers", "1", "--persons", "1-2",
         "--frames-per-scene", "5")


def doc_block(first_line: str) -> str:
    """The fenced code block of docs/extending.md whose first line is ``first_line``."""
    text = DOC.read_text(encoding="utf-8")
    blocks = re.findall(r"^```[a-z]*\n(.*?)^```$", text, flags=re.DOTALL | re.MULTILINE)
    found = [b for b in blocks if b.splitlines()[0] == first_line]
    assert len(found) == 1, f"docs/extending.md has {len(found)} blocks starting {first_line!r}"
    return found[0]


def table_entry(first_line: str, namespace: dict) -> dict:
    """A block holding one dict entry (``"name": Record(...),``) evaluated in ``namespace``."""
    return eval("{" + doc_block(first_line) + "}", dict(namespace))  # the doc's own text


def generate(tmp_path: Path, spec_text: str, *extra: str) -> Path:
    """Write ``spec_text`` as a spec file and generate a small dataset from it (in this process)."""
    spec = tmp_path / "classroom.yaml"
    spec.write_text(spec_text, encoding="utf-8")
    out = tmp_path / "data"
    argv = [*SMALL, "--scene", str(spec), "--out", str(out), "-q", *extra]
    assert cli.main(argv, prog="generate.py", default_command="generate") == 0
    assert cli.main(["check", str(out), "-q"], prog="synthgaze") == 0
    return out


def extras(out: Path) -> list[dict]:
    """Every frame's extras JSON."""
    return [json.loads(p.read_text(encoding="utf-8")) for p in sorted((out / "extras").rglob("*.json"))]


@pytest.mark.slow
def test_the_new_scene_spec(tmp_path: Path) -> None:
    out = generate(tmp_path, doc_block("# synthgaze/scenes/classroom.yaml"))
    frames = extras(out)
    assert len(frames) == 10 and {f["scene_family"] for f in frames} == {"classroom"}
    assert {f["split"] for f in frames} == {"train", "valid", "test"}
    kinds = set().union(*(f["factors"]["kinds"] for f in frames))
    assert {"table", "desk", "chair", "whiteboard", "poster"} <= kinds


@pytest.mark.slow
def test_the_new_prop_kind(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    builders = dict(vars(prop_builders))
    exec(doc_block("# synthgaze/scenes/prop_builders.py: the builder, beside the others"), builders)  # noqa: S102
    namespace = {**vars(props), "build_globe": builders["build_globe"]}  # the table imports the builders
    entry = table_entry("# synthgaze/scenes/props.py: the entry, in PROP_KINDS", namespace)
    assert list(entry) == ["globe"]
    record = entry["globe"]
    prop = record.build(np.random.default_rng(0), (0.2, 0.4, 0.7))
    v = prop.mesh.arrays()[0]
    assert np.all(v.max(0) - v.min(0) <= np.array(prop.size) + 1e-9) and v[:, 2].min() >= 0.0
    spec_text = doc_block("# synthgaze/scenes/classroom.yaml")
    line = doc_block("# synthgaze/scenes/classroom.yaml: one more line under objects").splitlines()[1]
    with_globe = spec_text.rstrip("\n") + "\n" + line + "\n"
    with pytest.raises(SpecError, match="unknown object kind 'globe'"):
        parse_scene_spec(yaml.safe_load(with_globe), "classroom.yaml")
    monkeypatch.setitem(props.PROP_KINDS, "globe", record)
    out = generate(tmp_path, with_globe)
    frames = extras(out)
    assert all("globe" in f["factors"]["kinds"] for f in frames)
    assert all(any(name.startswith("globe_") for name in f["factors"]["objects"]) for f in frames)


def test_the_new_depth_model(monkeypatch: pytest.MonkeyPatch) -> None:
    namespace = dict(vars(sensor))
    exec(doc_block("# synthgaze/sensor/models.py: the model, beside the others"), namespace)  # noqa: S102 (the doc)
    entry = table_entry("# synthgaze/sensor/models.py: the entry, in DEPTH_MODELS", namespace)
    assert list(entry) == ["stereo_cm"]
    monkeypatch.setitem(sensor.DEPTH_MODELS, "stereo_cm", entry["stereo_cm"])
    depth = np.linspace(0.5, 6.0, 64 * 48).reshape(48, 64)
    depth[3, 4] = np.nan
    before = depth.copy()
    rgb = np.full((48, 64, 3), 128, dtype=np.uint8)
    out = sensor.simulate_depth(depth, rgb, "stereo_cm", np.random.default_rng(0))
    np.testing.assert_array_equal(depth, before)  # its input is not modified
    assert out.dtype == np.float32 and out.shape == depth.shape
    ok = depth <= 3.99
    np.testing.assert_allclose(out[ok], np.round(depth[ok] * 100) / 100, atol=1e-6)  # whole centimetres
    assert np.all(np.isnan(out[depth > 4.01])) and np.isnan(out[3, 4])
    args = cli.build_generate_parser().parse_args(["--n", "1", "--depth-noise", "stereo_cm"])
    assert args.depth_noise == "stereo_cm"
    assert "stereo_cm: depth rounded to 1 cm" in " ".join(cli.build_generate_parser().format_help().split())
