"""Generation speed, memory and disk size, measured in one run.

Measures, at the given resolution and default settings:

1. the whole command: ``generate.py --n N --workers K`` as a subprocess into a temporary
   folder (start-up, GL probe, every frame, aggregates and preview included): frames/s,
   and, from a second run of K frames (start-up and finish only), its steady state;
2. the bare render loop of the same frames with the same number of processes: frames are
   sampled first (not timed), then only ``Renderer.render_bare`` (scene update + colour
   pass; no instance pass, labels, noise, encoding or files) is timed, all processes
   starting together: frames/s;
3. pyrender's own ``OffscreenRenderer.render`` (its default PBR shading) of the same
   frames, with the same processes: the render loop synthgaze's renderer replaced;
4. their ratios (by wall time, and by CPU time per frame, which a busy shared machine
   distorts less), the peak resident memory of the largest process of each, the disk bytes per
   frame (npy as written; png16 estimated by re-encoding the depth files) and the size of a
   5000-frame dataset;
5. (``--stages K``) the time per stage of one frame, in this process, over K frames; the
   write is timed durable (as the generator writes: ``fsync`` before each rename and of the
   folder after it) and without the flushes. The command hides most of the difference:
   frames are written by threads of the parent process while the workers make the next.

``python bench/bench_generate.py --n 300 --workers 2``
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import multiprocessing as mp
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from synthgaze import writer  # noqa: E402
from synthgaze.camera import Intrinsics  # noqa: E402
from synthgaze.options import GeneratorConfig, available_cores  # noqa: E402
from synthgaze.runner import llvmpipe_threads, resolve_specs, spec_name_for  # noqa: E402
from synthgaze.seeding import split_schedule  # noqa: E402

log = logging.getLogger("bench_generate")


def _pyrender_scene(frame):
    """The frame as a plain pyrender scene (its default PBR shading), for the reference loop."""
    import pyrender

    from synthgaze.camera import opencv_to_opengl_pose

    scene = pyrender.Scene(ambient_light=np.full(3, frame.ambient), bg_color=np.zeros(4))
    for o in frame.objects:
        scene.add(pyrender.Mesh.from_trimesh(o.mesh, smooth=False))
    for li in frame.lights:
        d = np.asarray(li.direction, dtype=np.float64)
        pose = np.eye(4)
        z = -d / np.linalg.norm(d)  # pyrender lights shine down their -z
        x = np.cross([0.0, 0.0, 1.0], z)
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
        pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, np.cross(z, x), z, li.position
        cls = {"directional": pyrender.DirectionalLight, "point": pyrender.PointLight,
               "spot": pyrender.SpotLight}[li.kind]
        scene.add(cls(color=np.asarray(li.color), intensity=li.intensity), pose=pose)
    k = frame.camera.intrinsics
    cam = pyrender.IntrinsicsCamera(k.fx, k.fy, k.cx + 0.5, k.cy + 0.5, frame.camera.znear, frame.camera.zfar)
    scene.add(cam, pose=opencv_to_opengl_pose(frame.camera.world_from_cam))
    return scene


def _bare_worker(config: GeneratorConfig, specs: dict, indices: list[int], lp_threads: int | None,
                 barrier, results, reference: bool = False) -> None:
    if lp_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(lp_threads)
    from synthgaze.render import Renderer
    from synthgaze.sampler import SamplingError, sample_frame

    k = Intrinsics.kinect(config.width, config.height)
    slots = split_schedule(config.n, config.shares, config.frames_per_scene)
    names = list(specs)
    frames = []
    for i in indices:
        s = slots[i]
        for attempt in range(config.max_attempts):
            try:
                frames.append(sample_frame(specs[spec_name_for(s, names)], s, config.seed, attempt,
                                           config.persons, k))
                break
            except SamplingError:
                continue
    if reference:  # pyrender's own render (scene built untimed, as render_bare's input is)
        import pyrender

        scenes = [_pyrender_scene(f) for f in frames]
        r = pyrender.OffscreenRenderer(config.width, config.height)
        if scenes:
            r.render(scenes[0])
        barrier.wait()
        t0, c0 = time.perf_counter(), _cpu(resource.RUSAGE_SELF)
        for sc in scenes:
            r.render(sc)
        t1, c1 = time.perf_counter(), _cpu(resource.RUSAGE_SELF)
        r.delete()
        results.put((t0, t1, len(frames), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, c1 - c0))
        return
    with Renderer(config.width, config.height) as r:
        if frames:
            r.render_bare(frames[0])  # context warm-up, not timed (the command's warm-up is timed)
        barrier.wait()
        t0, c0 = time.perf_counter(), _cpu(resource.RUSAGE_SELF)
        for f in frames:
            r.render_bare(f)
        t1, c1 = time.perf_counter(), _cpu(resource.RUSAGE_SELF)
    results.put((t0, t1, len(frames), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, c1 - c0))


def _cpu(who: int) -> float:
    """CPU seconds (user + system) of this process (RUSAGE_SELF, all threads) or of its
    waited-for descendants (RUSAGE_CHILDREN)."""
    u = resource.getrusage(who)
    return u.ru_utime + u.ru_stime


def bare_loop(config: GeneratorConfig, specs: dict, reference: bool = False) -> tuple[float, float, float]:
    """(frames/s, peak RSS MiB of the largest process, CPU ms per frame) of the bare render loop
    (``reference``: of pyrender's own ``OffscreenRenderer.render`` of the same frames instead)."""
    from synthgaze.render import select_platform

    select_platform(None if config.gl == "auto" else config.gl)
    ctx = mp.get_context("spawn")
    k = config.workers
    barrier, results = ctx.Barrier(k), ctx.Queue()
    lp = None if k == 1 or "LP_NUM_THREADS" in os.environ else llvmpipe_threads(k)
    procs = [ctx.Process(target=_bare_worker, args=(config, specs, list(range(w, config.n, k)), lp, barrier,
                                                     results, reference)) for w in range(k)]
    for p in procs:
        p.start()
    got = [results.get() for _ in procs]
    for p in procs:
        p.join()
    start, end = min(g[0] for g in got), max(g[1] for g in got)
    frames = sum(g[2] for g in got)
    return frames / (end - start), max(g[3] for g in got) / 1024.0, 1000.0 * sum(g[4] for g in got) / frames


def whole_command(config: GeneratorConfig, out: Path) -> tuple[float, float, float]:
    """(wall seconds, peak RSS MiB of the largest process, CPU seconds of all its processes)
    of ``generate.py`` with ``config`` into ``out``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    cpu0 = _cpu(resource.RUSAGE_CHILDREN)
    cmd = [sys.executable, str(ROOT / "generate.py"), "--n", str(config.n), "--out", str(out),
           "--workers", str(config.workers), "--resolution", f"{config.width}x{config.height}",
           "--scene", config.scene, "--seed", str(config.seed), "-q"]
    if config.gl != "auto":
        cmd += ["--gl", config.gl]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    seconds = time.perf_counter() - t0
    cpu = _cpu(resource.RUSAGE_CHILDREN) - cpu0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return seconds, max(peak, before) / 1024.0, cpu


def disk_figures(out: Path, n: int) -> dict[str, float]:
    """Bytes per frame by kind, and the npy / png16 totals per frame."""
    kinds = {d: writer.disk_usage(out / d) / n for d in writer.FRAME_DIRS}
    png = 0
    for f in sorted((out / "depth").rglob("*.npy")):
        png += len(writer.encode_depth(np.load(f), "png16"))
    total = writer.disk_usage(out) / n
    return {**kinds, "total_npy": total, "total_png16": total - kinds["depth"] + png / n,
            "depth_png16": png / n}


def stage_times(config: GeneratorConfig, specs: dict, k: int) -> dict[str, float]:
    """Milliseconds per frame of each stage, in this process, over the first ``k`` frames."""
    from synthgaze.labels import check_frame, make_labels
    from synthgaze.render import Renderer
    from synthgaze.sampler import sample_frame
    from synthgaze.seeding import sensor_rng
    from synthgaze.sensor import simulate_depth, simulate_rgb

    slots = split_schedule(k, config.shares, config.frames_per_scene)
    names = list(specs)
    intr = Intrinsics.kinect(config.width, config.height)
    stages = ("sample", "render", "render_bare", "sensor", "labels", "check", "encode", "write",
              "write_no_fsync")
    acc = dict.fromkeys(stages, 0.0)
    with tempfile.TemporaryDirectory() as tmp, Renderer(config.width, config.height) as r:
        for s in slots:
            t = [time.perf_counter()]
            frame = sample_frame(specs[spec_name_for(s, names)], s, config.seed, 0, config.persons, intr)
            t.append(time.perf_counter())
            res = r.render(frame)
            t.append(time.perf_counter())
            r.render_bare(frame)
            t.append(time.perf_counter())
            rng = sensor_rng(config.seed, s.index, 0)
            depth = simulate_depth(res.depth, res.rgb, config.depth_noise, rng)
            rgb = simulate_rgb(res.rgb, rng)
            t.append(time.perf_counter())
            labels = make_labels(frame, res, depth, rng)
            t.append(time.perf_counter())
            check_frame(frame, res, labels)
            t.append(time.perf_counter())
            enc = writer.encode_frame(rgb, depth, labels.mask, labels.extras, config.depth_format)
            t.append(time.perf_counter())
            writer.write_frame(Path(tmp) / "durable", enc)  # fsync before each rename, folder after
            t.append(time.perf_counter())
            writer.write_frame(Path(tmp) / "plain", enc, durable=False)  # what the write cost without them
            t.append(time.perf_counter())
            for name, a, b in zip(stages, t[:-1], t[1:], strict=True):
                acc[name] += b - a
    return {name: 1000.0 * v / len(slots) for name, v in acc.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=300, help="frames (default 300)")
    p.add_argument("--workers", type=int, default=available_cores(), help="processes (default: all cores)")
    p.add_argument("--resolution", default="640x360", help="WxH (default 640x360)")
    p.add_argument("--scene", default="all", help="scene spec (default all)")
    p.add_argument("--gl", default="auto", choices=("auto", "egl", "osmesa"))
    p.add_argument("--stages", type=int, default=30, metavar="K",
                   help="also time each stage over K frames in this process (0: skip; default 30)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    w, h = (int(x) for x in args.resolution.lower().split("x"))
    config = GeneratorConfig(n=args.n, workers=args.workers, width=w, height=h, scene=args.scene, gl=args.gl)
    config.validate()
    specs = resolve_specs(config.scene)
    cores = min(args.workers, available_cores())
    with tempfile.TemporaryDirectory(prefix="synthgaze-bench-") as tmp:
        load0 = os.getloadavg()[0]
        log.info("start-up and finish: generate.py --n %d --workers %d ...", args.workers, args.workers)
        fix_s, _, fix_cpu = whole_command(dataclasses.replace(config, n=args.workers), Path(tmp) / "fixed")
        log.info("whole command: generate.py --n %d --workers %d --resolution %s ...", args.n, args.workers,
                 args.resolution)
        out = Path(tmp) / "data"
        cmd_s, cmd_rss, cmd_cpu = whole_command(config, out)
        disk = disk_figures(out, args.n)
    log.info("bare render loop: %d processes ...", args.workers)
    bare_fps, bare_rss, bare_cpu = bare_loop(config, specs)
    log.info("pyrender's own render loop (PBR), %d processes ...", args.workers)
    ref_fps, _, ref_cpu = bare_loop(config, specs, reference=True)
    load1 = os.getloadavg()[0]
    stages = stage_times(config, specs, args.stages) if args.stages > 0 else {}

    extra = args.n - args.workers
    steady_fps = extra / max(cmd_s - fix_s, 1e-9)  # frames/s once started (start-up and finish removed)
    steady_cpu = 1000.0 * (cmd_cpu - fix_cpu) / extra  # CPU ms per frame, start-up and finish removed
    rows = [
        ("resolution / frames / processes", f"{w}x{h} / {args.n} / {args.workers}"),
        ("whole command, start-up to summary (frames/s)", f"{args.n / cmd_s:.2f}"),
        ("start-up + finish of the command (s wall / s CPU)", f"{fix_s:.1f} / {fix_cpu:.1f}"),
        ("whole command, steady state (frames/s)", f"{steady_fps:.2f}"),
        ("bare render loop (frames/s)", f"{bare_fps:.2f}"),
        ("ratio steady command / bare", f"{steady_fps / bare_fps:.2f}"),
        ("CPU per frame, steady command / bare loop (ms)", f"{steady_cpu:.1f} / {bare_cpu:.1f}"),
        ("ratio by CPU time (robust to a shared machine)", f"{bare_cpu / steady_cpu:.2f}"),
        ("pyrender's own render loop, same frames (frames/s)", f"{ref_fps:.2f}"),
        ("ratio steady command / pyrender loop (wall / CPU)",
         f"{steady_fps / ref_fps:.2f} / {ref_cpu / steady_cpu:.2f}"),
        ("5000 frames at this machine's current speed (min)", f"{(fix_s + 5000 / steady_fps) / 60:.1f}"),
        (f"5000 frames with {cores} free cores, from CPU time (min)",
         f"{(fix_s + 5000 * steady_cpu / 1000 / cores) / 60:.1f}"),
        ("load average before / after (other processes compete)", f"{load0:.2f} / {load1:.2f}"),
        ("peak RSS, largest process of the command (MiB)", f"{cmd_rss:.0f}"),
        ("peak RSS, bare loop process (MiB)", f"{bare_rss:.0f}"),
        ("disk per frame, npy depth (KiB)", f"{disk['total_npy'] / 1024:.1f}"),
        ("  rgb / depth npy / depth png16 / mask / extras (KiB)",
         " / ".join(f"{disk[k] / 1024:.1f}" for k in ("rgb", "depth", "depth_png16", "mask", "extras"))),
        ("disk per frame, png16 depth (KiB)", f"{disk['total_png16'] / 1024:.1f}"),
        ("5000 frames, npy / png16 (MiB)",
         f"{5000 * disk['total_npy'] / 2**20:.0f} / {5000 * disk['total_png16'] / 2**20:.0f}"),
    ]
    for name, ms in stages.items():
        rows.append((f"stage {name} (ms/frame, 1 process)", f"{ms:.1f}"))
    width = max(len(r[0]) for r in rows)
    sys.stdout.write("\n".join(f"{a:<{width}}  {b}" for a, b in rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
