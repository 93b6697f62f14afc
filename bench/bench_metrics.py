"""Per-sample cost of GFIE's evaluation: fast vs literal AUC, and the 3D window retrieval.

Rerunnable; prints a markdown table. Example::

    python bench/bench_metrics.py --samples 5

For each image size, random 64 x 64 heatmaps (half of them quantised, so that ties occur)
are scored by :func:`gtd.metrics.auc` and by the literal protocol
:func:`gtd.metrics.auc_naive` (PIL NEAREST upsampling + sklearn), and the largest
difference between the two is reported. :func:`gtd.retrieval.retrieve_target` is timed on
a full-resolution plane depth map.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
from collections.abc import Callable

import numpy as np

from gtd.metrics import auc, auc_naive
from gtd.retrieval import retrieve_target

log = logging.getLogger("bench_metrics")


def _time_per_call(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of one call of ``fn`` over ``repeats`` calls, seconds."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _heatmaps(rng: np.random.Generator, n: int, size: int) -> list[np.ndarray]:
    maps = [rng.random((size, size)).astype(np.float32) for _ in range(n)]
    return [np.round(m * 8) / 8 if i % 2 else m for i, m in enumerate(maps)]


def bench_auc(rng: np.random.Generator, image_size: tuple[int, int], samples: int, repeats: int) -> dict:
    """Time auc and auc_naive on the same samples; returns times (s) and the largest |difference|."""
    hms = _heatmaps(rng, samples, 64)
    uvs = rng.random((samples, 2))
    fast, naive, diff = [], [], 0.0
    for hm, uv in zip(hms, uvs, strict=True):
        a = auc(hm, uv, image_size)
        b = auc_naive(hm, uv, image_size)
        diff = max(diff, abs(a - b))
        fast.append(_time_per_call(lambda hm=hm, uv=uv: auc(hm, uv, image_size), repeats))
        naive.append(_time_per_call(lambda hm=hm, uv=uv: auc_naive(hm, uv, image_size), 1))
    return {"fast": statistics.median(fast), "naive": statistics.median(naive), "max_diff": diff}


def bench_retrieval(rng: np.random.Generator, image_size: tuple[int, int], repeats: int) -> float:
    """Median time (s) of one retrieve_target call on an (H, W) plane depth map."""
    big_h, big_w = image_size
    k = np.array([913.0 * big_w / 1920, 913.0 * big_h / 1080, big_w / 2, big_h / 2])
    depth = np.full(image_size, 2.5, dtype=np.float32)
    hm = rng.random((64, 64)).astype(np.float32)
    eye = np.array([0.1, -0.3, 1.2])
    gaze = np.array([0.2, 0.1, 1.0])
    return _time_per_call(lambda: retrieve_target(hm, depth, k, eye, gaze), repeats)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=3, help="heatmaps per image size (naive AUC is slow)")
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per fast measurement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--sizes", nargs="+", default=["1920x1080", "640x360"],
        help="image sizes as WxH (default: %(default)s)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        sizes = [tuple(int(s) for s in text.lower().split("x")) for text in args.sizes]
        if any(len(s) != 2 or min(s) < 1 for s in sizes) or args.samples < 1 or args.repeats < 1:
            raise ValueError
    except ValueError:
        parser.error("--sizes takes WxH with positive integers (e.g. 1920x1080); --samples, --repeats >= 1")
    rng = np.random.default_rng(args.seed)

    print("| image (W x H) | auc_naive (ms) | auc (ms) | speed-up | max abs diff |")
    print("|---|---|---|---|---|")
    for w, h in sizes:
        log.info("AUC at %dx%d, %d samples ...", w, h, args.samples)
        r = bench_auc(rng, (h, w), args.samples, args.repeats)
        print(
            f"| {w} x {h} | {r['naive'] * 1e3:.1f} | {r['fast'] * 1e3:.3f} | "
            f"{r['naive'] / r['fast']:.0f}x | {r['max_diff']:.1e} |"
        )
    print()
    print("| image (W x H) | retrieve_target (ms) |")
    print("|---|---|")
    for w, h in sizes:
        t = bench_retrieval(rng, (h, w), args.repeats)
        print(f"| {w} x {h} | {t * 1e3:.2f} |")


if __name__ == "__main__":
    main()
