"""Time of a rerun's verification pass over a dataset folder, measured alone (nothing is written).

A rerun of ``generate.py`` checks every frame it keeps before it makes anything
(``synthgaze.run.runner.plan_resume``): each file of the frame is read once and its size and
SHA-256 compared with the record in the frame's extras JSON, which must carry its own seal.
This script runs that pass (``synthgaze.run.runner.verify_frames``, the same threads) on the
frames of a folder, read-only. For a folder of an older format (no records), it times
the same work: every frame file read and hashed, the extras JSON parsed.

``python bench/bench_verify.py --root data/synthgaze [--n N] [--passes 2]``

The first pass may read from disk, later ones from the page cache; both are printed.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gfie import frame_files, integrity, layout
from gfie import manifest as gfie_manifest
from gfie.layout import SEALED_FORMAT
from synthgaze.run import runner

log = logging.getLogger("bench_verify")


def _digest_frame(paths: layout.FramePaths) -> list[tuple[Path, str]]:
    """The verification's work on a frame without records: read and hash every file, parse the extras."""
    for p in paths.data_files():
        integrity.file_digest(p)
    json.loads(paths.extras.read_bytes())
    return []


def _cpu() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, required=True, help="a synthgaze dataset folder (read only)")
    p.add_argument("--n", type=int, default=0, help="verify the first N frames only (default: all)")
    p.add_argument("--passes", type=int, default=2, help="passes over the frames (default 2)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    manifest = gfie_manifest.read_manifest(args.root)
    if manifest is None:
        p.error(f"{args.root} holds no synthgaze manifest.json")
    depth_format = manifest["config"]["depth_format"]
    records = layout.scan_frames(args.root)[: args.n or None]
    frames = [layout.frame_paths(args.root, r.split, r.scene_id, r.frame_id, depth_format) for r in records]
    sealed = manifest.get("format_version", 1) >= SEALED_FORMAT
    verify = frame_files.verify_frame if sealed else _digest_frame
    nbytes = sum(f.stat().st_size for fr in frames for f in fr.all_files())
    what = ("writer.verify_frame (records)" if sealed else
            "the same reads and SHA-256 of every file, extras parsed (no records in this format)")
    folder = f"{args.root} / {manifest.get('format_version')} / {len(frames)} / {nbytes / 2**30:.2f} GiB"
    rows = [("folder / format / frames / size", folder), ("what is timed", what),
            ("threads", str(runner.VERIFY_THREADS))]
    for k in range(args.passes):
        t0, c0 = time.perf_counter(), _cpu()
        results = runner.verify_frames(frames, progress=False, verify=verify)
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
        broken = sum(1 for r in results if r)
        rows.append((f"pass {k + 1}: seconds wall / CPU", f"{wall:.2f} / {cpu:.2f}"))
        rows.append((f"pass {k + 1}: frames/s, MiB/s, broken frames",
                     f"{len(frames) / wall:.0f}, {nbytes / 2**20 / wall:.0f}, {broken}"))
        per_5000 = 5000 * wall / max(len(frames), 1)
        rows.append((f"pass {k + 1}: 5000 frames at this speed (s)", f"{per_5000:.1f}"))
    width = max(len(a) for a, _ in rows)
    sys.stdout.write("\n".join(f"{a:<{width}}  {b}" for a, b in rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
