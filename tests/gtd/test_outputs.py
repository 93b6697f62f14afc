"""Output folders appear whole or not at all, and never replace a folder someone else wrote."""

from __future__ import annotations

import pytest

from gtd.outputs import check_output_dir, staged_dir


def test_staged_dir_replaces_a_previous_output_only_when_complete(tmp_path):
    out = tmp_path / "out"
    with staged_dir(out, "done.json") as tmp:
        (tmp / "a.txt").write_text("1")
        (tmp / "done.json").write_text("{}")
        assert not out.exists()  # nothing visible until the end
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "done.json"]
    with pytest.raises(RuntimeError, match="boom"), staged_dir(out, "done.json") as tmp:
        (tmp / "b.txt").write_text("2")
        raise RuntimeError("boom")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "done.json"]  # the old output is untouched
    with staged_dir(out, "done.json") as tmp:
        (tmp / "done.json").write_text("{}")
    assert [p.name for p in out.iterdir()] == ["done.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary folder left behind


def test_foreign_or_incomplete_outputs_are_refused(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "x").write_text("mine")
    with pytest.raises(ValueError, match="did not write"):
        check_output_dir(tmp_path / "data", "done.json")
    (tmp_path / "f").write_text("")
    with pytest.raises(ValueError, match="not a folder"):
        check_output_dir(tmp_path / "f", "done.json")
    (tmp_path / "empty").mkdir()
    assert check_output_dir(tmp_path / "empty", "done.json") == tmp_path / "empty"
    with pytest.raises(ValueError, match="without its done.json"), staged_dir(tmp_path / "n", "done.json"):
        pass
    assert not (tmp_path / "n").exists()
