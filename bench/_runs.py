"""What the training benches share: running ``python -m gtd`` commands with a log, the CPU
recipe's two stages, and reading the metrics back. Every command is printed and recorded, so
a table can be reproduced by hand from its JSON."""

from __future__ import annotations

import json
import os
import platform
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

GTD = [sys.executable, "-m", "gtd", "-q"]


class Runner:
    """Runs commands, appending their output to ``log``; keeps each command and its wall and CPU time."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.log = self.folder / "log.txt"
        self.commands: list[dict[str, Any]] = []

    def run(self, cmd: list[str], name: str) -> float:
        """Run ``cmd`` (exits the bench on failure); returns its wall seconds."""
        print("$", shlex.join(cmd), flush=True)
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        with open(self.log, "a") as f:
            f.write(f"$ {shlex.join(cmd)}\n")
            f.flush()
            r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=False)
        wall = time.perf_counter() - t0
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if r.returncode != 0:
            sys.exit(f"{Path(sys.argv[0]).name}: command failed (exit {r.returncode}), see {self.log}: "
                     f"{shlex.join(cmd)}")
        cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
        self.commands.append({"name": name, "command": shlex.join(cmd), "wall_s": round(wall, 1),
                              "cpu_s": round(cpu, 1)})
        return wall

    def train(self, name: str, args: list[str]) -> Path:
        """``gtd train --out FOLDER/name ARGS``; rerunning resumes (or skips a finished run)."""
        out = self.folder / name
        self.run([*GTD, "train", "--out", str(out), *args], name)
        return out / "model.pt"

    def evaluate(self, name: str, root: str, predictor: str, split: str = "test",
                 extra: list[str] | None = None) -> dict[str, Any]:
        """``gtd evaluate``; returns the summary JSON, cached in FOLDER/name.json (scored again when the
        predictor's checkpoint is newer than it)."""
        path = self.folder / f"{name}.json"
        ckpt = Path(predictor.split(":", 1)[-1])
        if path.exists() and (not ckpt.exists() or ckpt.stat().st_mtime <= path.stat().st_mtime):
            self.commands.append({"name": name, "cached": str(path)})
            return json.loads(path.read_text())  # scored after the checkpoint was last written
        self.run([*GTD, "evaluate", "--root", root, "--split", split, "--predictor", predictor,
                  "--out", str(path), *(extra or [])], name)
        return json.loads(path.read_text())

    def info(self) -> dict[str, Any]:
        return {"hardware": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                "python": platform.python_version(), "commands": self.commands}


def write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


def markdown_table(rows: list[dict[str, Any]], first: list[tuple[str, str]]) -> str:
    """A Markdown table of GFIE metrics; ``first``: (key, header) columns shown before them."""
    head = [h for _, h in first] + ["3D dist. (m)", "Angle (deg)", "AUC", "2D dist.", "gaze-module angle (deg)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        raw = f"{r['gaze_angle_deg']:.1f}" if "gaze_angle_deg" in r else "-"
        cells = [str(r.get(k, "")) for k, _ in first]
        cells += [f"{r['dist_3d']:.3f}", f"{r['angle_deg']:.1f}", f"{r['auc']:.3f}", f"{r['dist_2d']:.3f}", raw]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
