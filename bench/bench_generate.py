"""Generation speed, start-up, memory and disk size, measured in one run.

Measures, at the given resolution and default settings:

1. per-worker start-up: a spawned process that does what a pool worker does before its
   first frame (imports, OpenGL context, shaders), timed from ``Process.start``;
2. the whole command: ``generate.py --n N --workers K`` as a subprocess into a temporary
   folder (start-up, GL probe, every frame, aggregates and preview included): frames/s, the
   time to its first written frame and, from a second run of the fewest frames for which it
   starts as many processes (``runner.processes_for``: start-up and finish, mostly), its
   steady state;
3. the bare render loop of the same frames with the same number of processes, each taking
   the frames the command's workers take (whole layouts, :func:`synthgaze.run.scheduling.layout_chunks`):
   frames are sampled first (not timed), then only ``Renderer.render_bare`` (scene update +
   the colour/id/depth pass and its read-back; no labels, noise, encoding or files) is
   timed, all processes starting together: frames/s;
4. pyrender's own ``OffscreenRenderer.render`` (its default PBR shading) of the same
   frames, with the same processes: the render loop synthgaze's renderer replaced;
5. their ratios (by wall time, and by CPU time per frame, which a busy shared machine
   distorts less), the peak resident memory of the largest process of each, the disk bytes per
   frame (npy as written; png16 estimated by re-encoding the depth files) and the size of a
   5000-frame dataset;
6. (``--stages K``) CPU time per stage of one frame, in this process, over K frames, as
   :class:`synthgaze.make.maker.FrameMaker` runs them in a long run (identities already built,
   each layout built once and its cost shared by the frames of the layout; the one-time
   costs of an identity and a layout reported beside), and the sampler's CPU time per frame
   of a 1-3 person office layout with warm caches (layouts and identities built); the write
   is also timed by the wall clock, durable (as the generator writes: ``fsync`` before each
   rename and of the folder after it) and without the flushes (``write_no_fsync``): the time
   a writer thread waits for the disk;
7. (``--durable-cost``) the whole command once more per repeat with ``os.fsync`` made a no-op
   in all its processes (a measurement only; the generator never skips the flushes), so
   that the ratio of the two steady states is what durable writes cost the command, their
   flushes waiting on the writer threads while the next frames are made.

Steps 2 and 3 run ``--repeat`` times (alternating), so that one run shows the spread of the
ratio on a noisy machine. ``--json`` prints every figure as one JSON object instead of the
table (the ratios under ``ratio_whole_to_bare`` and ``ratio_whole_to_bare_cpu``).

``python bench/bench_generate.py --n 300 --workers 2 [--resolution 1920x1080] [--json]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import multiprocessing as mp
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gfie import frame_files, layout
from synthgaze.run import output
from synthgaze.run.local import POOL_FRAMES_PER_WORKER, llvmpipe_threads, processes_for
from synthgaze.run.scheduling import layout_chunks
from synthgaze.run.settings import GeneratorConfig, available_cores
from synthgaze.scenes.spec import resolve_specs, spec_name_for
from synthgaze.seeding import split_schedule

log = logging.getLogger("bench_generate")


def _pyrender_scene(frame):
    """The frame as a plain pyrender scene (its default PBR shading), for the reference loop."""
    import pyrender

    from gfie.camera import opencv_to_opengl_pose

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
    from synthgaze.make.sampler import SamplingError, sample_frame
    from synthgaze.render import Renderer

    k = config.camera()
    slots = split_schedule(config.n, config.shares, config.frames_per_scene)
    names = list(specs)
    frames = []
    for i in indices:  # in the order this process renders them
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


def worker_shares(config: GeneratorConfig) -> list[list[int]]:
    """The frame indices of each of ``config.workers`` processes, in rendering order: the
    command's chunks (:func:`~synthgaze.run.scheduling.layout_chunks`), each to the process with the
    fewest frames so far (the command's pool hands them to whichever worker is free)."""
    slots = split_schedule(config.n, config.shares, config.frames_per_scene)
    shares: list[list[int]] = [[] for _ in range(config.workers)]
    for chunk in layout_chunks(slots, config.workers):
        min(shares, key=len).extend(s.index for s in chunk)
    return [part for part in shares if part]


def _startup_worker(config: GeneratorConfig, lp_threads: int | None, results) -> None:
    """What a pool worker does before its first frame (see runner._init_worker)."""
    if lp_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(lp_threads)
    import cv2

    from synthgaze.make.maker import FrameMaker

    cv2.setNumThreads(1)
    with FrameMaker(config, resolve_specs(config.scene)) as maker:
        results.put((time.perf_counter(), maker.renderer.device, maker.renderer.gl_renderer))


def worker_startup(config: GeneratorConfig) -> tuple[float, str, str]:
    """(seconds from ``Process.start`` to a ready FrameMaker in a spawned process, the EGL
    device, GL_RENDERER)."""
    from synthgaze.render import select_platform

    select_platform(None if config.gl == "auto" else config.gl)
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    lp = None if "LP_NUM_THREADS" in os.environ else llvmpipe_threads(config.workers)
    proc = ctx.Process(target=_startup_worker, args=(config, lp, results))
    t0 = time.perf_counter()
    proc.start()
    t1, device, gl = results.get()
    proc.join()
    return t1 - t0, device, gl


def bare_loop(config: GeneratorConfig, specs: dict, reference: bool = False) -> tuple[float, float, float]:
    """(frames/s, peak RSS MiB of the largest process, CPU ms per frame) of the bare render loop
    (``reference``: of pyrender's own ``OffscreenRenderer.render`` of the same frames instead)."""
    from synthgaze.render import select_platform

    select_platform(None if config.gl == "auto" else config.gl)
    ctx = mp.get_context("spawn")
    k = config.workers
    barrier, results = ctx.Barrier(k), ctx.Queue()
    lp = None if k == 1 or "LP_NUM_THREADS" in os.environ else llvmpipe_threads(k)
    procs = [ctx.Process(target=_bare_worker, args=(config, specs, part, lp, barrier, results, reference))
             for part in worker_shares(config)]
    for p in procs:
        p.start()
    got = [results.get() for _ in procs]
    for p in procs:
        p.join()
    start, end = min(g[0] for g in got), max(g[1] for g in got)
    frames = sum(g[2] for g in got)
    return frames / (end - start), max(g[3] for g in got) / 1024.0, 1000.0 * sum(g[4] for g in got) / frames


_NO_FSYNC = "import os\nos.fsync = lambda fd: None  # bench_generate --durable-cost only\n"


def whole_command(config: GeneratorConfig, out: Path, fsync: bool = True) -> tuple[float, float, float, float]:
    """(wall seconds, peak RSS MiB of the largest process, CPU seconds of all its processes,
    seconds from the launch to the first frame on disk) of ``generate.py`` with ``config``
    into ``out``. ``fsync=False``: with ``os.fsync`` a no-op in the command and its workers
    (a ``sitecustomize`` module on their ``PYTHONPATH``), to measure what the flushes cost."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    cpu0 = _cpu(resource.RUSAGE_CHILDREN)
    cmd = [sys.executable, str(ROOT / "generate.py"), "--n", str(config.n), "--out", str(out),
           "--workers", str(config.workers), "--resolution", f"{config.width}x{config.height}",
           "--scene", config.scene, "--seed", str(config.seed), "-q"]
    if config.gl != "auto":
        cmd += ["--gl", config.gl]
    env = dict(os.environ)
    with tempfile.TemporaryDirectory(prefix="synthgaze-bench-site-") as site:
        if not fsync:
            (Path(site) / "sitecustomize.py").write_text(_NO_FSYNC)
            env["PYTHONPATH"] = os.pathsep.join(x for x in (site, env.get("PYTHONPATH")) if x)
        t0, launched_ns = time.perf_counter(), time.time_ns()
        subprocess.run(cmd, check=True, env=env)
        seconds = time.perf_counter() - t0
    cpu = _cpu(resource.RUSAGE_CHILDREN) - cpu0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    first_ns = min(p.stat().st_mtime_ns for p in (out / "extras").rglob("*.json"))  # a frame's last file
    return seconds, max(peak, before) / 1024.0, cpu, (first_ns - launched_ns) / 1e9


def disk_figures(out: Path, n: int) -> dict[str, float]:
    """Bytes per frame by kind, and the npy / png16 totals per frame."""
    kinds = {d: output.disk_usage(out / d) / n for d in layout.FRAME_DIRS}
    png = 0
    for f in sorted((out / "depth").rglob("*.npy")):
        png += len(frame_files.encode_depth(np.load(f), "png16"))
    total = output.disk_usage(out) / n
    return {**kinds, "total_npy": total, "total_png16": total - kinds["depth"] + png / n,
            "depth_png16": png / n}


def stage_times(config: GeneratorConfig, specs: dict, k: int) -> tuple[dict[str, float], dict[str, float],
                                                                     dict[str, float]]:
    """(CPU milliseconds per frame of each stage, in this process (rasteriser threads included),
    over the first ``k`` frames taken in the workers' order, as FrameMaker.make/encode/write run
    them; wall milliseconds per frame of the write, durable and without the flushes; the
    one-time costs). ``render_bare`` is timed on its own, beside ``render`` (the same frame
    again).

    As in a long run, the stages are timed with every identity built (a process builds each
    identity it draws once, whatever the run's length: ``identity_each_cpu_ms``) and each
    layout built at its first frame (the slots come layout by layout) and shared by the frames
    that follow: its cost is ``layout_each_cpu_ms``, and the stage ``layout`` is the layouts'
    cost shared over the frames (``--frames-per-scene`` of them in a long run)."""
    from synthgaze.make.labels import check_frame, make_labels
    from synthgaze.make.maker import FrameMaker, MadeFrame
    from synthgaze.make.sampler import sample_frame
    from synthgaze.people.bodies import mannequin_for
    from synthgaze.scenes.layout import scene_layout
    from synthgaze.scenes.spec import SPLIT_NAMES
    from synthgaze.seeding import identity_pool, sensor_rng
    from synthgaze.sensor.models import simulate_depth, simulate_rgb

    slots = [s for c in layout_chunks(split_schedule(k, config.shares, config.frames_per_scene), 1) for s in c]
    names = list(specs)
    stages = ("layout", "sample", "render", "render_bare", "sensor_depth", "sensor_rgb", "labels", "checks",
              "encode", "write")
    acc = dict.fromkeys(stages, 0.0)
    wall = {"write": 0.0, "write_no_fsync": 0.0}
    ids = sorted({pid for spec in specs.values() for split in SPLIT_NAMES
                  for pid in identity_pool(split, spec.pool_size(split))})
    t0 = time.process_time()
    for pid in ids:
        mannequin_for(config.seed, pid)
    identity_ms = 1000.0 * (time.process_time() - t0) / max(len(ids), 1)
    layouts: set[tuple[str, int]] = set()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = dataclasses.replace(config, out=Path(tmp) / "durable", workers=1)
        with FrameMaker(cfg, specs) as maker:
            r = maker.renderer
            for s in slots:
                spec = specs[spec_name_for(s, names)]
                if (spec.name, s.scene_id) not in layouts:  # a layout's first frame: build it
                    layouts.add((spec.name, s.scene_id))
                    t0 = time.process_time()
                    scene_layout(spec, cfg.seed, s.scene_id, maker.intrinsics)
                    acc["layout"] += time.process_time() - t0
                t = [time.process_time()]
                frame = sample_frame(spec, s, cfg.seed, 0, cfg.persons, maker.intrinsics)
                t.append(time.process_time())
                res = r.render(frame)
                t.append(time.process_time())
                r.render_bare(frame)
                t.append(time.process_time())
                rng = sensor_rng(cfg.seed, s.index, 0)
                depth = simulate_depth(res.depth, res.rgb, cfg.depth_noise, rng)
                t.append(time.process_time())
                rgb = simulate_rgb(res.rgb, rng)
                t.append(time.process_time())
                labels = make_labels(frame, res, depth, rng)
                t.append(time.process_time())
                check_frame(frame, res, labels)
                maker.written_problems(labels, depth)
                t.append(time.process_time())
                enc = maker.encode(MadeFrame(frame, res, rgb, depth, labels, 0))
                t.append(time.process_time())
                w0 = time.perf_counter()
                frame_files.write_frame(cfg.out, enc)  # fsync before each rename, the folder after
                t.append(time.process_time())
                w1 = time.perf_counter()
                frame_files.write_frame(Path(tmp) / "plain", enc, durable=False)  # the same without the flushes
                wall["write"] += w1 - w0
                wall["write_no_fsync"] += time.perf_counter() - w1
                for name, a, b in zip(stages[1:], t[:-1], t[1:], strict=True):
                    acc[name] += b - a
    cpu = {name: 1000.0 * v / len(slots) for name, v in acc.items()}
    once = {"identity_each_cpu_ms": identity_ms, "identities": len(ids),
            "layout_each_cpu_ms": 1000.0 * acc["layout"] / len(layouts), "layouts": len(layouts)}
    return cpu, {name: 1000.0 * v / len(slots) for name, v in wall.items()}, once


def warm_sampling(config: GeneratorConfig, specs: dict, frames: int = 12) -> float:
    """CPU ms per sampled frame once the layout and the identities are built (the cached
    part of sampling excluded): ``frames`` frames of one office layout, 1-3 persons."""
    from synthgaze.make.sampler import sample_frame
    from synthgaze.people.bodies import mannequin_for
    from synthgaze.scenes.layout import scene_layout
    from synthgaze.scenes.spec import load_scene_spec
    from synthgaze.seeding import Slot, identity_pool

    spec = load_scene_spec("office")
    k = config.camera()
    slots = [Slot(i, "train", i, 4, 12, i) for i in range(frames)]  # train scene 12 (layout index 4)
    scene_layout(spec, config.seed, 12, k)
    for pid in identity_pool("train", spec.pool_size("train")):
        mannequin_for(config.seed, pid)
    t0 = time.process_time()
    for s in slots:
        sample_frame(spec, s, config.seed, 0, (1, 3), k)
    return 1000.0 * (time.process_time() - t0) / frames


def _spread(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def measure(args: argparse.Namespace) -> dict:
    """Every figure of one bench run, by name (see the module docstring)."""
    w, h = (int(x) for x in args.resolution.lower().split("x"))
    config = GeneratorConfig(n=args.n, workers=args.workers, width=w, height=h, scene=args.scene, gl=args.gl)
    config.validate()
    specs = resolve_specs(config.scene)
    procs = processes_for(args.n, args.workers)  # the command's frame-making processes
    same = dataclasses.replace(config, workers=procs)  # the bare loops use as many
    # The start-up-and-finish run: the fewest frames for which the command starts as many processes.
    n_fixed = max(procs, (procs - 1) * POOL_FRAMES_PER_WORKER)
    if n_fixed >= args.n:
        raise SystemExit(f"bench_generate.py: need --n above {n_fixed} for {procs} processes")
    cores = min(procs, available_cores())
    load0 = os.getloadavg()[0]
    log.info("per-worker start-up ...")
    startup_s, device, gl_renderer = worker_startup(same)
    runs = []
    for rep in range(args.repeat):
        with tempfile.TemporaryDirectory(prefix="synthgaze-bench-") as tmp:
            log.info("[%d/%d] start-up and finish: generate.py --n %d --workers %d ...", rep + 1, args.repeat,
                     n_fixed, args.workers)
            fix_s, _, fix_cpu, _ = whole_command(dataclasses.replace(config, n=n_fixed), Path(tmp) / "fixed")
            log.info("[%d/%d] whole command: generate.py --n %d --workers %d --resolution %s ...", rep + 1,
                     args.repeat, args.n, args.workers, args.resolution)
            out = Path(tmp) / "data"
            cmd_s, cmd_rss, cmd_cpu, first_s = whole_command(config, out)
            if rep == 0:
                disk = disk_figures(out, args.n)
            nofsync_s = None
            if args.durable_cost:
                log.info("[%d/%d] whole command again, os.fsync a no-op ...", rep + 1, args.repeat)
                nofsync_s = whole_command(config, Path(tmp) / "nofsync", fsync=False)[0]
        log.info("[%d/%d] bare render loop: %d processes ...", rep + 1, args.repeat, procs)
        bare_fps, bare_rss, bare_cpu = bare_loop(same, specs)
        extra = args.n - n_fixed
        steady_fps = extra / max(cmd_s - fix_s, 1e-9)  # frames/s once started (start-up and finish removed)
        steady_cpu = 1000.0 * (cmd_cpu - fix_cpu) / extra  # CPU ms per frame, start-up and finish removed
        runs.append({"cmd_s": cmd_s, "fix_s": fix_s, "fix_cpu": fix_cpu, "first_s": first_s, "cmd_rss": cmd_rss,
                     "steady_fps": steady_fps, "steady_cpu": steady_cpu, "bare_fps": bare_fps,
                     "bare_rss": bare_rss, "bare_cpu": bare_cpu,
                     "ratio": steady_fps / bare_fps, "ratio_cpu": bare_cpu / steady_cpu,
                     "ratio_total": (args.n / cmd_s) / bare_fps,
                     "nofsync_s": nofsync_s, "durable_cost": None if nofsync_s is None else cmd_s / nofsync_s})
    log.info("pyrender's own render loop (PBR), %d processes ...", procs)
    ref_fps, _, ref_cpu = bare_loop(same, specs, reference=True)
    load1 = os.getloadavg()[0]
    stages, write_wall, once = stage_times(config, specs, args.stages) if args.stages > 0 else ({}, {}, {})
    sampling = warm_sampling(config, specs) if args.stages > 0 else None
    med = {key: statistics.median(r[key] for r in runs) for key in runs[0] if runs[0][key] is not None}
    durable = ({"whole_s_durable_over_no_fsync": med["durable_cost"],
                "spread": _spread([r["durable_cost"] for r in runs]),
                "whole_fps_durable": args.n / med["cmd_s"], "whole_fps_no_fsync": args.n / med["nofsync_s"]}
               if args.durable_cost else None)
    return {
        "resolution": [w, h], "frames": args.n, "processes": procs, "workers_option": args.workers,
        "repeat": args.repeat,
        "egl_device": device, "gl_renderer": gl_renderer,
        "ratio_whole_to_bare": med["ratio"],
        "ratio_whole_to_bare_cpu": med["ratio_cpu"],
        "ratio_whole_to_bare_spread": _spread([r["ratio"] for r in runs]),
        "ratio_whole_to_bare_cpu_spread": _spread([r["ratio_cpu"] for r in runs]),
        "ratio_whole_to_bare_with_startup": med["ratio_total"],
        "whole_fps": args.n / med["cmd_s"],
        "whole_steady_fps": med["steady_fps"],
        "bare_fps": med["bare_fps"],
        "whole_steady_cpu_ms_per_frame": med["steady_cpu"],
        "bare_cpu_ms_per_frame": med["bare_cpu"],
        "startup_finish_s": med["fix_s"], "startup_finish_cpu_s": med["fix_cpu"],
        "time_to_first_frame_s": med["first_s"],
        "worker_startup_s": startup_s,
        "pyrender_fps": ref_fps, "pyrender_cpu_ms_per_frame": ref_cpu,
        "ratio_whole_to_pyrender": med["steady_fps"] / ref_fps,
        "ratio_whole_to_pyrender_cpu": ref_cpu / med["steady_cpu"],
        "minutes_5000_now": (med["fix_s"] + 5000 / med["steady_fps"]) / 60,
        "minutes_5000_free_cores": (med["fix_s"] + 5000 * med["steady_cpu"] / 1000 / cores) / 60,
        "free_cores": cores,
        "load_average": [load0, load1],
        "peak_rss_mib_command": max(r["cmd_rss"] for r in runs),
        "peak_rss_mib_bare": max(r["bare_rss"] for r in runs),
        "disk_kib_per_frame": {key: v / 1024 for key, v in disk.items()},
        "disk_mib_5000": {"npy": 5000 * disk["total_npy"] / 2**20, "png16": 5000 * disk["total_png16"] / 2**20},
        "stage_cpu_ms_per_frame": stages,
        "write_wall_ms_per_frame": write_wall,
        "one_time_cpu_ms": once,
        "durable_write_cost": durable,
        "sampling_warm_cpu_ms_per_frame": sampling,
        "runs": runs,
    }


def table(f: dict) -> str:
    """The figures as an aligned two-column text table."""
    sp, spc = f["ratio_whole_to_bare_spread"], f["ratio_whole_to_bare_cpu_spread"]
    d = f["disk_kib_per_frame"]
    rows = [
        ("resolution / frames / processes / repeats",
         f"{f['resolution'][0]}x{f['resolution'][1]} / {f['frames']} / {f['processes']} / {f['repeat']}"),
        ("rendering on", f"{f['egl_device']}: {f['gl_renderer']}"),
        ("whole command, start-up to summary (frames/s)", f"{f['whole_fps']:.2f}"),
        ("start-up + finish of the command (s wall / s CPU)",
         f"{f['startup_finish_s']:.1f} / {f['startup_finish_cpu_s']:.1f}"),
        ("time to the first frame on disk (s)", f"{f['time_to_first_frame_s']:.1f}"),
        ("per-worker start-up: spawn, imports, context (s)", f"{f['worker_startup_s']:.1f}"),
        ("whole command, steady state (frames/s)", f"{f['whole_steady_fps']:.2f}"),
        ("bare render loop (frames/s)", f"{f['bare_fps']:.2f}"),
        ("ratio steady command / bare (median, min-max)",
         f"{f['ratio_whole_to_bare']:.2f} ({sp['min']:.2f}-{sp['max']:.2f})"),
        ("CPU per frame, steady command / bare loop (ms)",
         f"{f['whole_steady_cpu_ms_per_frame']:.1f} / {f['bare_cpu_ms_per_frame']:.1f}"),
        ("ratio by CPU time (median, min-max)",
         f"{f['ratio_whole_to_bare_cpu']:.2f} ({spc['min']:.2f}-{spc['max']:.2f})"),
        ("ratio with start-up, whole command / bare", f"{f['ratio_whole_to_bare_with_startup']:.2f}"),
        ("pyrender's own render loop, same frames (frames/s)", f"{f['pyrender_fps']:.2f}"),
        ("ratio steady command / pyrender loop (wall / CPU)",
         f"{f['ratio_whole_to_pyrender']:.2f} / {f['ratio_whole_to_pyrender_cpu']:.2f}"),
        ("5000 frames at this machine's current speed (min)", f"{f['minutes_5000_now']:.1f}"),
        (f"5000 frames with {f['free_cores']} free cores, from CPU time (min)",
         f"{f['minutes_5000_free_cores']:.1f}"),
        ("load average before / after (other processes compete)",
         f"{f['load_average'][0]:.2f} / {f['load_average'][1]:.2f}"),
        ("peak RSS, largest process of the command (MiB)", f"{f['peak_rss_mib_command']:.0f}"),
        ("peak RSS, bare loop process (MiB)", f"{f['peak_rss_mib_bare']:.0f}"),
        ("disk per frame, npy depth (KiB)", f"{d['total_npy']:.1f}"),
        ("  rgb / depth npy / depth png16 / mask / extras (KiB)",
         " / ".join(f"{d[k]:.1f}" for k in ("rgb", "depth", "depth_png16", "mask", "extras"))),
        ("disk per frame, png16 depth (KiB)", f"{d['total_png16']:.1f}"),
        ("5000 frames, npy / png16 (MiB)", f"{f['disk_mib_5000']['npy']:.0f} / {f['disk_mib_5000']['png16']:.0f}"),
    ]
    for name, ms in f["stage_cpu_ms_per_frame"].items():
        rows.append((f"stage {name} (CPU ms/frame, 1 process)", f"{ms:.1f}"))
    once = f["one_time_cpu_ms"]
    if once:
        rows.append(("  one-time: an identity / a layout (CPU ms each)",
                     f"{once['identity_each_cpu_ms']:.1f} / {once['layout_each_cpu_ms']:.1f}"))
    if f["durable_write_cost"] is not None:
        dc = f["durable_write_cost"]
        rows.append(("whole command durable / os.fsync no-op (s ratio, min-max)",
                     f"{dc['whole_s_durable_over_no_fsync']:.3f} ({dc['spread']['min']:.3f}-{dc['spread']['max']:.3f})"))
        rows.append(("  frames/s durable / os.fsync no-op",
                     f"{dc['whole_fps_durable']:.2f} / {dc['whole_fps_no_fsync']:.2f}"))
    for name, ms in f["write_wall_ms_per_frame"].items():
        rows.append((f"stage {name} (wall ms/frame, 1 process)", f"{ms:.1f}"))
    if f["sampling_warm_cpu_ms_per_frame"] is not None:
        rows.append(("sampling, warm caches (CPU ms/frame)", f"{f['sampling_warm_cpu_ms_per_frame']:.1f}"))
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{a:<{width}}  {b}" for a, b in rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=300, help="frames (default 300)")
    p.add_argument("--workers", type=int, default=available_cores(), help="processes (default: all cores)")
    p.add_argument("--resolution", default="640x360", help="WxH (default 640x360; GFIE's is 1920x1080)")
    p.add_argument("--scene", default="all", help="scene spec (default all)")
    p.add_argument("--gl", default="auto", choices=("auto", "egl", "osmesa"))
    p.add_argument("--repeat", type=int, default=1, metavar="R",
                   help="measure the command and the bare loop R times, alternating (default 1)")
    p.add_argument("--stages", type=int, default=30, metavar="K",
                   help="also time each stage over K frames in this process (0: skip; default 30)")
    p.add_argument("--durable-cost", action="store_true",
                   help="also run the command with os.fsync a no-op, per repeat, and report the ratio")
    p.add_argument("--json", action="store_true", help="print every figure as one JSON object")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.n < 2 or args.repeat < 1:
        p.error("need --n >= 2 and --repeat >= 1")
    figures = measure(args)
    sys.stdout.write(json.dumps(figures, indent=1) + "\n" if args.json else table(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
