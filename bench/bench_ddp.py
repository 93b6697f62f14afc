"""Training samples/s with 1 and 2 DistributedDataParallel processes, measured in one run.

Runs the real ``gtd train`` (the same flags, the same global batch) three ways on one machine:

  - one process without torchrun (``python -m gtd train``), with ``--threads T`` and ``T/2``,
  - ``torchrun --standalone --nproc-per-node 1`` (``--threads T``): what DDP costs alone,
  - ``torchrun --standalone --nproc-per-node 2`` (``--threads T/2`` each): the same cores split
    into two processes,

and prints each one's training samples/s (the run's own ``train_samples_per_s`` of its last
epoch: all processes' samples over rank 0's loop time, start-up and validation excluded) and the
ratios to the first. On a machine with C cores and T = C, the 2-process run has no more cores
than the 1-process one: next to one process of T threads, its ratio says how two processes of T/2
threads use the same cores (on a busy machine, torch's T-thread parallel regions wait for the
slowest core); next to one process of T/2 threads, what the second process adds. The speed-up
that DDP is for comes with more devices (K GPUs: ``--device cuda``) or nodes. The load average
before and after is printed: the figures are only comparable within one run.

    python bench/bench_ddp.py --root data/synthgaze --out RUNS_DIR
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runs import GTD, Runner, write_json

TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone"]


def last_epoch(run: Path) -> dict[str, str]:
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))[-1]


def main() -> int:
    ap = argparse.ArgumentParser(description="gtd train samples/s with 1 and 2 DDP processes")
    ap.add_argument("--root", required=True, help="GFIE-layout dataset (e.g. synthgaze output)")
    ap.add_argument("--out", required=True, help="folder for the runs, their log and bench_ddp.json")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--stage", default="full", choices=("gaze", "full"))
    ap.add_argument("--batch-size", type=int, default=16, help="the global batch (a multiple of 2)")
    ap.add_argument("--max-train", type=int, default=256, help="training rows per epoch")
    ap.add_argument("--epochs", type=int, default=2, help="the last epoch's figure is kept (the first warms up)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2,
                    help="torch threads of the 1-process runs; the 2 processes take half each")
    ap.add_argument("--device", default="cpu", help="cpu, or cuda (the 2-process run then needs 2 GPUs)")
    ap.add_argument("--one-process", action="store_true",
                    help="skip the 2-process run (e.g. on a machine with one GPU)")
    a = ap.parse_args()
    if a.batch_size % 2 or a.threads < 2:
        sys.exit("bench_ddp.py: --batch-size must be even and --threads >= 2")
    runner = Runner(Path(a.out))
    common = ["--root", a.root, "--preset", a.preset, "--stage", a.stage, "--batch-size", str(a.batch_size),
              "--max-train", str(a.max_train), "--max-val", "16", "--epochs", str(a.epochs),
              "--device", a.device, "--overwrite"]
    ways = [
        ("one process", [*GTD, "train"], a.threads),
        ("one process", [*GTD, "train"], a.threads // 2),
        ("torchrun, 1 process", [*TORCHRUN, "--nproc-per-node", "1", "-m", "gtd", "-q", "train"], a.threads),
        ("torchrun, 2 processes", [*TORCHRUN, "--nproc-per-node", "2", "-m", "gtd", "-q", "train"],
         a.threads // 2),
    ]
    if a.one_process:
        ways = ways[:3]
    rows = []
    load0 = os.getloadavg()[0]
    for i, (name, cmd, threads) in enumerate(ways):
        out = runner.folder / f"run{i}"
        os.environ["OMP_NUM_THREADS"] = str(threads)  # torchrun would set 1
        wall = runner.run([*cmd, "--out", str(out), *common, "--threads", str(threads)], name)
        rec = last_epoch(out)
        rows.append({"way": name, "threads_per_process": threads, "samples_per_s": float(rec["train_samples_per_s"]),
                     "wall_s": round(wall, 1)})
    base = rows[0]["samples_per_s"]
    print(f"gtd train, preset {a.preset}, stage {a.stage}, global batch {a.batch_size}, {a.max_train} rows, "
          f"{a.device}, {os.cpu_count()} cores; last of {a.epochs} epochs; 1-minute load average "
          f"{load0:.1f} before, {os.getloadavg()[0]:.1f} after")
    for r in rows:
        r["ratio_to_one_process"] = round(r["samples_per_s"] / base, 3)
        print(f"{r['way']:<24}{r['threads_per_process']:>2} threads each {r['samples_per_s']:8.1f} samples/s"
              f"  x{r['ratio_to_one_process']:.2f}  (wall {r['wall_s']:.0f} s with start-up and validation)")
    write_json(runner.folder / "bench_ddp.json", {"args": vars(a), "rows": rows, **runner.info()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
