"""Training and evaluation throughput, measured in one run.

Prints, for one model preset on a GFIE-layout dataset:
  - training samples/s of the real loop (DataLoader with augmentation -> forward -> losses ->
    backward -> Adam step),
  - the same model step on batches already in memory (no data loading), and
  - the bare backbone forward/backward alone (the model's ResNets on random tensors),
so that ``loop / in-memory`` shows what the data loader costs (1.0 = never the bottleneck);
and the evaluation protocol's time per sample at 1920x1080 (window retrieval + AUC + 2D
distance on a full-resolution depth map).

    python bench/bench_train.py --root data/synthgaze --model gtd_posedepth_r18_96 --steps 20
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from gtd import metrics
from gtd.data import GFIEDataset, make_loader
from gtd.models import create_model
from gtd.train import data_config_for, losses
from gtd.train_config import TrainConfig, resolve


def _timeit(fn, steps: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - t0) / steps


def main() -> int:
    ap = argparse.ArgumentParser(description="training/evaluation throughput")
    ap.add_argument("--root", required=True, help="GFIE-layout dataset (e.g. synthgaze output)")
    ap.add_argument("--model", default="gtd_posedepth_r18_96")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--num-workers", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--eval-samples", type=int, default=50)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)

    stage = "gaze" if a.model.startswith("gaze_") else "full"
    model = create_model(a.model, pretrained="none")
    cfg, _ = resolve(TrainConfig(root=a.root, out="", stage=stage, model=a.model))
    ds = GFIEDataset(a.root, "train", data_config_for(model, cfg), train=True)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-4)
    model.train()

    def step(batch: dict[str, torch.Tensor]) -> None:
        ls = losses(model(batch), batch, cfg)
        opt.zero_grad(set_to_none=True)
        ls["loss"].backward()
        opt.step()

    # 1) the real loop
    loader = make_loader(ds, a.batch_size, shuffle=True, num_workers=a.num_workers, seed=0, drop_last=True)
    it = iter(loader)
    step(next(it))  # warm-up (worker start, allocator)
    n = 0
    t0 = time.perf_counter()
    for _ in range(a.steps):
        try:
            b = next(it)
        except StopIteration:
            it = iter(loader)
            b = next(it)
        step(b)
        n += b["gaze_vec"].shape[0]
    loop = n / (time.perf_counter() - t0)

    # 2) the same step on batches in memory
    batches = [next(iter(make_loader(ds, a.batch_size, shuffle=True, num_workers=0, seed=s)))
               for s in range(3)]
    k = iter(range(10**9))
    mem = a.batch_size / _timeit(lambda: step(batches[next(k) % 3]), a.steps)

    # 3) bare backbones forward/backward (no heads, no loss, no optimiser step), on random
    # inputs of the shapes the backbones saw in a real step (captured by hooks)
    nets = [m for m in model.modules() if type(m).__name__ == "ResNetFeatures"]
    shapes: dict[int, torch.Size] = {}
    def recorder(i: int):
        def hook(module: torch.nn.Module, args: tuple) -> None:  # returns None: inputs unchanged
            shapes.setdefault(i, args[0].shape)
        return hook

    # on each backbone's first convolution: the FPN decoder runs the stages one by one, not forward()
    firsts = [next(m for m in net.modules() if isinstance(m, torch.nn.Conv2d)) for net in nets]
    hooks = [conv.register_forward_pre_hook(recorder(i)) for i, conv in enumerate(firsts)]
    step(batches[0])
    for h in hooks:
        h.remove()

    def bare() -> None:
        for i, net in enumerate(nets):
            net(torch.randn(shapes[i])).float().sum().backward()

    back = a.batch_size / _timeit(bare, a.steps)
    s = ds.config.image_size

    # 4) evaluation protocol at 1920x1080
    rng = np.random.default_rng(0)
    H, W = 1080, 1920
    K = np.array([913.0, 913.0, 960.0, 540.0])
    depth = (2.0 + rng.random((H, W)) * 0.01).astype(np.float32)
    eye = np.array([0.1, -0.3, 2.0])
    ev_t = []
    for _ in range(a.eval_samples):
        heat = rng.random((64, 64)).astype(np.float32)
        t1 = time.perf_counter()
        metrics.sample_metrics(heat, depth, K, eye, rng.normal(size=3), np.array([0.0, 0.0, 2.0]),
                               rng.random(2))
        ev_t.append(time.perf_counter() - t1)

    print(f"model {a.model}, batch {a.batch_size}, {a.threads} torch threads, "
          f"{a.num_workers} loader workers, "
          f"image {s}px, dataset {a.root} ({len(ds)} rows)")
    print(f"{'training loop (loader + step)':<42}{loop:8.1f} samples/s")
    print(f"{'model step, batches in memory':<42}{mem:8.1f} samples/s")
    print(f"{'bare backbones forward+backward':<42}{back:8.1f} samples/s")
    print(f"{'loop / in-memory step':<42}{loop / mem:8.2f}")
    print(f"{'evaluation protocol at 1920x1080':<42}{np.median(ev_t) * 1e3:8.2f} ms/sample (median)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
