"""Generation frames/s on Ray against the local pool, with the same worker counts, in one run.

For each worker count K (``--workers 1 2``) and each repeat, two fresh subprocesses generate the
same ``--n`` frames into temporary folders: the local backend with ``--workers K``, and the Ray
backend on a new local Ray instance of K CPUs (``ray.init(num_cpus=K)``, its start not timed;
the Ray worker processes' imports and OpenGL contexts are, as the local pool's start-up is).
The figure is the run's own: frames made per second of frame-making time
(``RunSummary.frames_per_second``: from the first frame handed out to the last one on disk).
Both outputs are compared file by file (they must be byte-identical). Prints a table with the
ratio Ray / local per K (``--json``: one JSON object).

``python bench/bench_ray.py --n 100 --workers 1 2 [--resolution 640x360] [--repeat 2] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def one_run(backend: str, workers: int, n: int, resolution: str, out: Path) -> dict:
    """Generate in this process (``--one``); the figures of its summary."""
    from synthgaze.cli import prepare
    from synthgaze.run.runner import run
    from synthgaze.run.settings import GeneratorConfig, parse_resolution

    width, height = parse_resolution(resolution)
    config = GeneratorConfig(n=n, out=out, seed=0, workers=workers, width=width, height=height,
                             backend=backend)
    specs, plan, _ = prepare(config)
    if backend == "ray":
        import ray

        ray.init(num_cpus=workers, include_dashboard=False, logging_level="WARNING")
    try:
        summary = run(config, specs, plan, progress=False)
    finally:
        if backend == "ray":
            ray.shutdown()
    return {"backend": backend, "workers": workers, "made": summary.made,
            "gen_seconds": round(summary.gen_seconds, 2), "fps": round(summary.frames_per_second, 2)}


def measure(backend: str, workers: int, n: int, resolution: str, out: Path) -> dict:
    """:func:`one_run` in a fresh subprocess (a fresh OpenGL driver and pool every time)."""
    cmd = [sys.executable, __file__, "--one", backend, str(workers), "--n", str(n),
           "--resolution", resolution, "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=ROOT)
    if r.returncode != 0:
        sys.exit(f"bench_ray.py: {backend} run failed (exit {r.returncode}):\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--resolution", default="640x360")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--json", action="store_true")
    p.add_argument("--one", nargs=2, metavar=("BACKEND", "K"), help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        print(json.dumps(one_run(args.one[0], int(args.one[1]), args.n, args.resolution, args.out)))
        return

    from tests.conftest import hash_tree

    tmp = Path(tempfile.mkdtemp(prefix="r"))  # short: Ray's socket paths live under RAY_TMPDIR
    os.environ.setdefault("RAY_TMPDIR", str(tmp))
    rows = []
    try:
        for k in args.workers:
            for rep in range(args.repeat):
                order = ("local", "ray") if rep % 2 == 0 else ("ray", "local")
                got = {b: measure(b, k, args.n, args.resolution, tmp / f"{b}-{k}-{rep}") for b in order}
                same = hash_tree(tmp / f"local-{k}-{rep}") == hash_tree(tmp / f"ray-{k}-{rep}")
                rows.append({"workers": k, "repeat": rep, "local_fps": got["local"]["fps"],
                             "ray_fps": got["ray"]["fps"],
                             "ratio_ray_to_local": round(got["ray"]["fps"] / got["local"]["fps"], 3),
                             "byte_identical": same})
                for b in order:
                    shutil.rmtree(tmp / f"{b}-{k}-{rep}", ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result = {"n": args.n, "resolution": args.resolution, "load_average": os.getloadavg(), "runs": rows,
              "median_ratio": {k: statistics.median(r["ratio_ray_to_local"] for r in rows if r["workers"] == k)
                               for k in args.workers}}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"generation, {args.n} frames at {args.resolution}, load average "
          f"{', '.join(f'{x:.1f}' for x in result['load_average'])}")
    print(f"{'workers':>7} {'repeat':>6} {'local f/s':>10} {'ray f/s':>8} {'ray/local':>10} {'same bytes':>10}")
    for r in rows:
        print(f"{r['workers']:>7} {r['repeat']:>6} {r['local_fps']:>10.2f} {r['ray_fps']:>8.2f} "
              f"{r['ratio_ray_to_local']:>10.3f} {r['byte_identical']!s:>10}")
    for k, v in result["median_ratio"].items():
        print(f"median ray/local with {k} worker{'s' if k != 1 else ''}: {v:.3f}")
    if not all(r["byte_identical"] for r in rows):
        sys.exit("bench_ray.py: the Ray and local outputs differ")


if __name__ == "__main__":
    main()
