"""The README and docs/: every relative link and image points to a file that exists (and to a
heading that exists, for a ``#anchor``), the set-up is the two commands CI runs, and every
command of the tour parses with the real command-line parsers."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^()\s]+)\)")
FENCE = re.compile(r"^\s*(```|~~~)")


def prose_lines(text: str) -> list[str]:
    """The lines outside fenced code blocks, with inline code spans blanked out."""
    out, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            out.append(re.sub(r"`[^`]*`", lambda m: "`" + "x" * (len(m.group()) - 2) + "`", line))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.strip().lower().replace("`", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m and not fenced:
            base = slug(m.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(path: Path) -> list[str]:
    return [m.group(1) for line in prose_lines(path.read_text(encoding="utf-8"))
            for m in LINK.finditer(line)]


def test_slug_matches_github() -> None:
    assert slug("The gaze target detection pipeline (`gtd`)") == "the-gaze-target-detection-pipeline-gtd"
    assert slug("Speed, memory, disk") == "speed-memory-disk"
    assert slug("What BlazePose's key points cost a model trained on synthgaze's") == \
        "what-blazeposes-key-points-cost-a-model-trained-on-synthgazes"
    assert slug("`gtd predict` against the labels") == "gtd-predict-against-the-labels"


def test_links_are_found() -> None:
    found = links(REPO / "README.md")
    assert "docs/frames.jpg" in found and "docs/format.md" in found and "#set-up" in found


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_relative_link_and_image_exists(doc: Path) -> None:
    broken = []
    for target in links(doc):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (doc.parent / file_part).resolve() if file_part else doc
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading with that anchor in {dest.name}")
    assert not broken, f"{doc.name}: " + "; ".join(broken)


def section_blocks(text: str, heading: str) -> list[str]:
    """The fenced code blocks of one ``## heading`` section."""
    body = text.split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^```[^\n]*\n(.*?)^```", body, flags=re.MULTILINE | re.DOTALL)


def test_setup_is_the_two_commands_ci_runs() -> None:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    block = section_blocks(text, "Set-up")[0].strip().splitlines()
    assert block == ["bash scripts/setup.sh && .venv/bin/python generate.py --n 5000",
                     "bash scripts/setup.sh test && .venv/bin/python -m pytest"]
    assert block[1] in (REPO / ".ci" / "run").read_text(encoding="utf-8").splitlines()


def tour_commands() -> list[list[str]]:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    lines = section_blocks(text, "Five-minute tour")[0].strip().splitlines()
    return [shlex.split(line, comments=True) for line in lines]


def test_tour_commands_parse() -> None:
    from gtd import cli as gtd_cli
    from synthgaze import cli as synthgaze_cli

    commands = tour_commands()
    assert commands[0] == [".", ".venv/bin/activate"]
    parsed = {}
    for words in commands[1:]:
        program, command, *args = words
        if program == "synthgaze":
            build = {"generate": synthgaze_cli.build_generate_parser,
                     "preview": synthgaze_cli.build_preview_parser,
                     "check": synthgaze_cli.build_check_parser}[command]
            parsed[command] = build().parse_args(args)
        else:
            assert program == "gtd", words
            parsed[command] = gtd_cli.build_parser().parse_args([command, *args])
    assert set(parsed) == {"generate", "preview", "train", "evaluate", "visualize", "predict"}
    # every later step reads what the ones before it wrote (by value: flag names may change)
    values = {step: {str(v) for v in vars(ns).values()} for step, ns in parsed.items()}
    assert {"200", "data/tour"} <= values["generate"]
    assert "runs/tour" in values["train"]
    model = "runs/tour/model.pt"
    for step in ("preview", "train", "evaluate", "visualize", "predict"):
        assert "data/tour" in values[step], step
    for step in ("evaluate", "visualize", "predict"):
        assert model in values[step], step
