"""Every import that the README and docs/ show in their Python code blocks works: the
statements are read from the fenced blocks (```python) and run in a fresh interpreter, so a
renamed or moved module shows up here, not in a reader's first script."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))


def python_blocks(text: str) -> list[str]:
    """The bodies of a Markdown text's fenced ```python (or ```py) code blocks."""
    return re.findall(r"^```(?:python|py)\n(.*?)^```$", text, flags=re.DOTALL | re.MULTILINE)


def _imports(source: str) -> list[str]:
    """The import statements of a whole program, as source text (raises SyntaxError)."""
    return [ast.unparse(n) for n in ast.walk(ast.parse(source))
            if isinstance(n, ast.Import) or (isinstance(n, ast.ImportFrom) and n.level == 0)]


def import_statements(block: str) -> list[str]:
    """The import statements of a code block, as source text. A block that is not a whole
    program (a table entry, a fragment) is read line by line."""
    try:
        return _imports(block)
    except SyntaxError:
        pass
    found = []
    for line in block.splitlines():
        if re.match(r"\s*(from\s+\S+\s+import\s|import\s)", line):
            try:
                found += _imports(line.strip())
            except SyntaxError:  # a multi-line import cut at its line end: not checkable here
                continue
    return found


def test_reading_blocks_finds_their_imports():
    text = ("```python\nfrom gfie.layout import SPLITS\nimport numpy as np\n```\n"
            "```python\n\"x\": f(1),\nfrom a.b import (c,\n```\n"
            "```yaml\nimport: no\n```\n")
    blocks = python_blocks(text)
    assert len(blocks) == 2
    assert import_statements(blocks[0]) == ["from gfie.layout import SPLITS", "import numpy as np"]
    assert import_statements(blocks[1]) == []


def test_every_import_shown_in_the_docs_works():
    statements = {}
    for doc in DOCS:
        for block in python_blocks(doc.read_text(encoding="utf-8")):
            for s in import_statements(block):
                statements.setdefault(s, doc.relative_to(ROOT).as_posix())
    assert any(s.startswith("from gfie.") for s in statements)  # docs/extending.md shows the format package
    script = "import sys\nbad = []\n" + "".join(
        f"try:\n    {s}\nexcept Exception as e:\n    bad.append({s!r} + ': ' + repr(e))\n" for s in statements
    ) + "print('\\n'.join(bad))\n"
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    failed = [line for line in proc.stdout.splitlines() if line.strip()]
    assert not failed, {line: statements[line.split(": ")[0]] for line in failed}
