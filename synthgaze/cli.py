"""Command line: ``synthgaze generate|check|preview`` (the console script; ``python -m synthgaze``)
and ``generate.py`` (``generate`` without the command word).

``main()`` parses, validates everything (numbers, resolution, scene specs, the output
folder, an OpenGL context) before it writes anything, then runs. A user's mistake is one
line on stderr (``PROG: error: ...``) and exit status 2; a failed run exits 1; Ctrl-C stops
the workers, keeps every finished frame and exits 130 (SIGTERM likewise, exit 143).
"""

from __future__ import annotations

import argparse
import functools
import logging
import os
import shlex
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gfie.camera import parse_intrinsics
from gfie.command import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TERMINATED,
    EXIT_USAGE,
    UsageError,
    add_overwrite,
    add_verbosity,
    check_verbosity,
    split_verbosity,
    unknown_command,
)
from gfie.command import Parser as _Parser
from gfie.errors import ConfigError
from synthgaze.run.settings import (
    BACKENDS,
    BEHAVIOUR_CHOICES,
    BODY_CHOICES,
    DEFAULT_KEYPOINT_MODEL,
    DEFAULT_OUT,
    DEPTH_FORMATS,
    GL_CHOICES,
    KEYPOINT_MODELS,
    LOG_PACKAGES,
    MAX_WORKERS,
    GeneratorConfig,
    available_cores,
    intrinsics_for_hfov,
    parse_activity,
    parse_persons,
    parse_resolution,
)

log = logging.getLogger("synthgaze.cli")

SUBCOMMANDS = ("generate", "check", "preview")
COMMAND_HELP = {
    "generate": "write a synthgaze dataset: RGB-D frames with GFIE-layout labels",
    "check": "check every file and annotation row of a GFIE-layout folder (exit 1 on a failure)",
    "preview": "draw a contact sheet of a few frames of a GFIE-layout folder",
}


def _positive_int(name: str, lo: int = 1):
    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"{name} must be >= {lo}, got {value}")
        return value

    return parse


def _typed(fn):
    def parse(text: str):
        try:
            return fn(text)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    return parse


def _depth_model(text: str) -> str:
    """``--depth-noise``: a key of :data:`synthgaze.sensor.models.DEPTH_MODELS`."""
    from synthgaze.sensor.models import DEPTH_MODELS

    if text not in DEPTH_MODELS:
        raise argparse.ArgumentTypeError(f"unknown depth noise model {text!r}; choose one of "
                                         f"{', '.join(DEPTH_MODELS)}")
    return text


def build_generate_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The generator's argument parser (``--help`` explains every flag)."""
    from synthgaze.sensor.models import DEFAULT_DEPTH_MODEL, DEPTH_MODELS

    models = "; ".join(f"{name}: {m.description}" for name, m in DEPTH_MODELS.items())
    p = _Parser(
        prog=prog,
        description="Generate a synthgaze dataset: RGB-D frames of mannequins looking at known 3D targets, "
                    "in the GFIE layout (see docs/format.md). Rerunning the same command resumes an "
                    "interrupted run; a larger --n extends the dataset; the output is byte-identical "
                    "whatever --workers is and however often the run was interrupted.",
    )
    p.add_argument("--n", type=_positive_int("--n"), required=True, metavar="N",
                   help="number of frames (frame indices 0..N-1), split train/valid/test like GFIE "
                        "(82.5/8.75/8.75 %%)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default: {DEFAULT_OUT})")
    p.add_argument("--seed", type=_positive_int("--seed", 0), default=0,
                   help="master seed; every random draw derives from (seed, frame index) (default: 0)")
    p.add_argument("--workers", type=_positive_int("--workers"), default=None, metavar="K",
                   help="frame-making processes, at most (default: all cores available, here "
                        f"{available_cores()}); this process makes frames too, and a worker is "
                        "started per 16 frames; 1 makes every frame in this process")
    p.add_argument("--scene", default="all", metavar="NAME|PATH",
                   help="'all' (default: every built-in scene family, taking turns per scene layout), "
                        "a built-in scene name (from synthgaze/scenes/) or the path of a scene spec file")
    p.add_argument("--persons", type=_typed(parse_persons), default=(1, 1), metavar="K|MIN-MAX",
                   help="people per frame: a count (2) or an inclusive range (1-3) (default: 1)")
    p.add_argument("--resolution", type=_typed(parse_resolution), default=(640, 360), metavar="WxH",
                   help="image size in pixels, even width and height (default: 640x360; GFIE: 1920x1080)")
    p.add_argument("--intrinsics", type=_typed(parse_intrinsics), default=None, metavar="FX,FY,CX,CY|FILE",
                   help="the camera's pinhole in pixels at --resolution, or a CameraKinect.npy file "
                        "(default: the Azure Kinect colour camera's, scaled to --resolution, as GFIE's); "
                        "written to CameraKinect.npy")
    p.add_argument("--hfov", type=float, default=None, metavar="DEG",
                   help="instead of --intrinsics: a camera of this horizontal field of view in degrees, "
                        "square pixels, principal point at the centre (the default camera's: 92.9)")
    p.add_argument("--depth-noise", type=_depth_model, choices=tuple(DEPTH_MODELS),
                   default=DEFAULT_DEPTH_MODEL,
                   help=f"depth sensor model ({models}) (default: {DEFAULT_DEPTH_MODEL})")
    p.add_argument("--depth-format", choices=DEPTH_FORMATS, default="npy",
                   help="npy: float32 metres, NaN invalid, as GFIE (default); png16: uint16 millimetres "
                        "PNG, 0 invalid, about 6x smaller with Kinect noise (readers must convert, see "
                        "docs/format.md)")
    p.add_argument("--bodies", choices=BODY_CHOICES, default=None,
                   help="the mannequins' bodies in every scene: skinned (smooth bodies deformed by the "
                        "skeleton, with hands, faces and hair, a front and a back; format 5's), capsule "
                        "(rigid capsule parts, format 3's) or skinned_v4 (format 4's skinned bodies: no "
                        "front/back clothing cue, 20 trunk segments, box shoes, format 4's face contrast; "
                        "format 4's RGB, depth and mask files) (default: as each scene spec's "
                        "persons.bodies says; the built-in ones: skinned)")
    p.add_argument("--frames-per-scene", type=_positive_int("--frames-per-scene"), default=25, metavar="F",
                   help="frames per scene layout (room, furniture, camera) (default: 25)")
    add_overwrite(p, "generate: delete an existing synthgaze dataset in --out first (needed when its settings "
                     "differ from this run's; rerunning without it resumes); other folders are never deleted")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local: a process pool on this machine (default); ray: Ray tasks on a Ray "
                        "cluster (pip install 'synthgaze[ray]'), writing into --out, which every node "
                        "must see (a shared filesystem); the files are the same either way")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                   help="with --backend ray: the cluster, 'auto' (the one this node joined with ray "
                        "start) or its head's HOST:PORT (default: $RAY_ADDRESS, else a new local Ray "
                        "instance on this machine)")
    p.add_argument("--gl", choices=GL_CHOICES, default=None,
                   help="OpenGL platform for offscreen rendering (default: $SYNTHGAZE_GL, else auto: "
                        "EGL, then OSMesa)")
    p.add_argument("--behaviour", choices=BEHAVIOUR_CHOICES, default=None,
                   help="persons' behaviour for every scene spec: balanced (incidental arm poses, the "
                        "body's turn mostly independent of the target, a GFIE-like activity mix) or v3 "
                        "(format 3's, with each spec's activity_v3 mix) (default: each spec's "
                        "persons.behaviour, balanced in the built-in specs); see docs/behaviour.md")
    p.add_argument("--activity", type=_typed(parse_activity), default=None, metavar="NAME=W[,NAME=W...]",
                   help="replace every spec's activity mix, e.g. idle=1 for an idle-only variant of the "
                        "same layouts (default: the specs' mixes)")
    p.add_argument("--keypoints-model", choices=KEYPOINT_MODELS, default=DEFAULT_KEYPOINT_MODEL,
                   help="keypoints_2d_detected: measured (drawn from the table measured with BlazePose, "
                        "synthgaze/data/keypoint_noise.json; default) or oracle (format 3's, built from "
                        "the exact occlusion flag)")
    add_verbosity(p)
    return p


def build_check_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The ``check`` subcommand's argument parser."""
    p = _Parser(prog=prog, description="Check every annotation row of a GFIE-layout folder (synthgaze's or "
                                       "GFIE's) against its depth map and intrinsics. Exit 1 if any fails.")
    _add_dataset(p)
    add_verbosity(p)
    return p


def _image_path(text: str) -> Path:
    """``preview --out``: a path whose suffix names an image format."""
    from gfie.preview import image_format_problem

    why = image_format_problem(Path(text))
    if why:
        raise argparse.ArgumentTypeError(why)
    return Path(text)


def build_preview_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The ``preview`` subcommand's argument parser."""
    p = _Parser(prog=prog, description="Draw a contact sheet of a few frames of a GFIE-layout folder with "
                                       "their labels.")
    _add_dataset(p)
    p.add_argument("--out", type=_image_path, default=None, metavar="FILE",
                   help="image to write, in the format its suffix names: .png, .jpg/.jpeg, .webp, .bmp or "
                        ".tif/.tiff (default: DIR/preview.png)")
    p.add_argument("--n", type=_positive_int("--n"), default=8, metavar="K",
                   help="frames to draw, spread over the splits (default: 8)")
    add_overwrite(p, "preview: an existing --out file")
    add_verbosity(p)
    return p


def _add_dataset(p: argparse.ArgumentParser) -> None:
    """The dataset folder: a positional DIR, or --root DIR as in every other command."""
    p.add_argument("dir", type=Path, nargs="?", default=None, metavar="DIR", help="dataset folder (GFIE layout)")
    p.add_argument("--root", type=Path, default=None, metavar="DIR", help="dataset folder (GFIE layout): the same as DIR")


def _dataset_dir(args: argparse.Namespace) -> Path:
    if args.dir is not None and args.root is not None and args.dir != args.root:
        raise UsageError(f"give the dataset folder once: DIR {args.dir} or --root {args.root}")
    folder = args.dir if args.dir is not None else args.root
    if folder is None:
        raise UsageError("the dataset folder is required: DIR or --root DIR")
    return folder


_handler: logging.Handler | None = None


def setup_logging(level: int) -> None:
    """Send the generator's and the format package's log records to stderr at ``level`` (idempotent)."""
    global _handler
    loggers = [logging.getLogger(name) for name in LOG_PACKAGES]
    if _handler is not None:
        for pkg in loggers:
            pkg.removeHandler(_handler)
    _handler = logging.StreamHandler(sys.stderr)
    fmt = "%(levelname)s %(name)s: %(message)s" if level <= logging.DEBUG else "%(message)s"
    _handler.setFormatter(logging.Formatter(fmt))
    for pkg in loggers:
        pkg.addHandler(_handler)
        pkg.setLevel(level)
        pkg.propagate = False


def config_from_args(args: argparse.Namespace) -> GeneratorConfig:
    """The :class:`GeneratorConfig` of parsed ``generate`` arguments (not yet validated)."""
    width, height = args.resolution
    intrinsics = args.intrinsics
    if args.hfov is not None:
        if intrinsics is not None:
            raise UsageError("give the camera as --intrinsics or as --hfov, not both")
        intrinsics = intrinsics_for_hfov(args.hfov, width, height)
    return GeneratorConfig(
        n=args.n, out=args.out, seed=args.seed,
        workers=(args.workers if args.workers is not None
                 else MAX_WORKERS if args.backend == "ray" else available_cores()),
        scene=args.scene, persons=tuple(args.persons), width=width, height=height,
        depth_noise=args.depth_noise, depth_format=args.depth_format,
        frames_per_scene=args.frames_per_scene, gl=args.gl or "auto", overwrite=args.overwrite,
        backend=args.backend, address=args.address, intrinsics=intrinsics, bodies=args.bodies,
        behaviour=args.behaviour, activity=args.activity, keypoints_model=args.keypoints_model,
    )


def prepare(config: GeneratorConfig, gl: str | None = None) -> tuple[dict[str, Any], Any, str]:
    """Validate everything a run needs, writing nothing: the settings, the scene specs, the
    output folder, and an OpenGL context (probed in a subprocess).

    gl: platform preference passed to ``render.select_platform`` (None: $SYNTHGAZE_GL / auto).
    Returns (specs, output plan, OpenGL platform). Raises ConfigError (incl. OutputError),
    ``config.SpecError`` or ``render.RenderBackendError``.
    """
    from synthgaze.render import select_platform
    from synthgaze.run import output
    from synthgaze.scenes.spec import resolve_specs
    from synthgaze.seeding import SPLITS

    config.validate()
    if config.backend == "ray":
        from synthgaze.run.ray_cluster import import_ray

        import_ray()  # a one-line error naming the extra to install
    specs = config.apply_to_specs(resolve_specs(config.scene))
    for name, spec in specs.items():
        for split in SPLITS:
            if config.persons[1] > spec.pool_size(split):
                raise ConfigError(f"persons max {config.persons[1]} exceeds the {spec.pool_size(split)} "
                                  f"{split} identities of scene {name!r}; lower --persons or raise "
                                  f"persons.pool_size.{split} in the spec")
    plan = output.plan_output(Path(config.out), config.identity(specs), config.overwrite)
    try:
        platform = select_platform(gl)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return specs, plan, platform


def _user_errors() -> tuple[type[BaseException], ...]:
    from synthgaze.render import RenderBackendError
    from synthgaze.scenes.spec import SpecError

    return ConfigError, SpecError, RenderBackendError


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C (a batch scheduler's polite stop)."""


_terminated = threading.Event()


def _raise_terminated(signum: int, frame: Any) -> None:
    _terminated.set()
    raise _Terminated()


def _generate(argv: Sequence[str], prog: str | None, note: str = "") -> int:
    previous = None
    _terminated.clear()
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return _generate_inner(argv, prog, note)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _generate_inner(argv: Sequence[str], prog: str | None, note: str = "") -> int:
    args = build_generate_parser(prog).parse_args(argv)
    check_verbosity(args)
    setup_logging(logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO)
    config = config_from_args(args)
    specs, plan, platform = prepare(config, args.gl)
    if note:  # after the checks, so that a bad input stays one line
        sys.stderr.write(note + "\n")
    log.debug("OpenGL platform %s; %d scene spec(s): %s", platform, len(specs), ", ".join(specs))
    connected = False
    if config.backend == "ray":
        from synthgaze.run import ray_cluster

        connected = ray_cluster.connect(config.address)
    try:
        return _run_and_report(config, specs, plan, args, prog)
    finally:
        if connected:
            ray_cluster.disconnect()


def _run_and_report(config: GeneratorConfig, specs: dict[str, Any], plan: Any, args: argparse.Namespace,
                    prog: str | None) -> int:
    from synthgaze.make.maker import GenerationError
    from synthgaze.run.runner import run

    try:
        from tqdm.contrib.logging import logging_redirect_tqdm

        with logging_redirect_tqdm(loggers=[logging.getLogger(name) for name in LOG_PACKAGES]):
            summary = run(config, specs, plan, progress=not args.quiet)
    except KeyboardInterrupt as e:
        from gfie import layout

        done = len(layout.scan_frames(config.out)) if Path(config.out).is_dir() else 0
        what = "terminated" if isinstance(e, _Terminated) else "interrupted"
        sys.stderr.write(f"{_prog(prog)}: {what}; {done} complete frames kept in {config.out}; "
                         "run the same command again to resume\n")
        return EXIT_TERMINATED if isinstance(e, _Terminated) else EXIT_INTERRUPTED
    except GenerationError as e:
        if _terminated.is_set():  # the workers died of the same SIGTERM first
            sys.stderr.write(f"{_prog(prog)}: terminated; complete frames are kept in {config.out}; "
                             "run the same command again to resume\n")
            return EXIT_TERMINATED
        sys.stderr.write(f"{_prog(prog)}: error: {e}\n")
        return EXIT_FAILED
    except OSError as e:
        sys.stderr.write(f"{_prog(prog)}: error: writing {config.out} failed: {e}\n")
        return EXIT_FAILED
    if not args.quiet:
        sys.stdout.write(summary.text() + "\n")
    return EXIT_OK


def _check(argv: Sequence[str], prog: str | None) -> int:
    from gfie import checker

    args = build_check_parser(prog).parse_args(argv)
    check_verbosity(args)
    folder = _dataset_dir(args)
    setup_logging(logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO)
    report = checker.check_dataset(folder, progress=not args.quiet)
    sys.stdout.write(report.text() + "\n")
    return EXIT_FAILED if report.n_failures else EXIT_OK


def _preview(argv: Sequence[str], prog: str | None) -> int:
    from gfie import checker, errors, layout
    from gfie.preview import write_preview

    args = build_preview_parser(prog).parse_args(argv)
    check_verbosity(args)
    folder = _dataset_dir(args)
    setup_logging(logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO)
    why = checker.gfie_layout_problem(folder)
    if why:
        raise errors.OutputError(why)
    target = args.out if args.out is not None else folder / layout.PREVIEW_FILE
    if target.is_file() and not args.overwrite:
        raise errors.OutputError(f"--out {target} exists; give another path or --overwrite to replace it")
    try:
        path = write_preview(folder, args.out, n=args.n)
    except (OSError, ValueError) as e:
        raise errors.OutputError(str(e)) from None
    if path is None:
        raise errors.OutputError(f"{folder} has no annotated frames to draw")
    if not args.quiet:
        sys.stdout.write(f"{path}\n")
    return EXIT_OK


def _prog(prog: str | None) -> str:
    return prog or os.path.basename(sys.argv[0]) or "synthgaze"


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser of ``synthgaze COMMAND ...``: its ``--help`` lists the commands (each
    command parses its own flags, see the ``build_*_parser`` functions)."""
    p = _Parser(prog=prog, description="synthgaze: synthetic RGB-D gaze-target data in the GFIE layout.",
                epilog=f"A command's own flags: {_prog(prog)} COMMAND --help.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for name, text in COMMAND_HELP.items():
        sub.add_parser(name, help=text, add_help=False)
    return p


def main(argv: Sequence[str] | None = None, prog: str | None = None,
         default_command: str | None = None) -> int:
    """Entry point of ``synthgaze COMMAND ...`` (the console script, ``python -m synthgaze``).

    ``argv`` defaults to ``sys.argv[1:]``; its first word is the command (``generate``, ``check``
    or ``preview``). Without one, ``--help`` lists the commands, and flags (the old spelling,
    ``python -m synthgaze --n 5``) still run ``generate``, with a deprecation line on stderr.
    default_command: the command that runs, silently, when no command word is given
    (``generate.py`` passes ``"generate"``). Returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    note = ""
    verbosity, rest = split_verbosity(argv)  # -q/-v before the command word: as after it
    if rest and rest[0] in SUBCOMMANDS:
        command = rest.pop(0)
        argv = [*rest, *verbosity]
        sub_prog = f"{_prog(prog)} {command}"
    elif default_command is not None:
        command, sub_prog = default_command, _prog(prog)
    elif argv and argv[0] in ("-h", "--help"):
        build_parser(_prog(prog)).print_help()
        return EXIT_OK
    elif not rest or not rest[0].startswith("-"):
        what = unknown_command(rest[0], SUBCOMMANDS) if rest else f"a command is required: {', '.join(SUBCOMMANDS)}"
        sys.stderr.write(f"{_prog(prog)}: error: {what} (see --help)\n")
        return EXIT_USAGE
    else:
        command, sub_prog = "generate", _prog(prog)
        note = (f"{sub_prog}: note: flags without a command are deprecated and will stop working in the "
                f"next release; write: {sub_prog} generate {shlex.join(argv)}")
    generate = functools.partial(_generate, note=note)
    handler = {"generate": generate, "check": _check, "preview": _preview}[command]
    try:
        return handler(argv, sub_prog)
    except UsageError as e:
        sys.stderr.write(f"{sub_prog}: error: {e} (see --help)\n")
        return EXIT_USAGE
    except SystemExit as e:  # --help
        return int(e.code or 0) if not isinstance(e.code, str) else EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write(f"{sub_prog}: interrupted\n")
        return EXIT_INTERRUPTED
    except Exception as e:
        if isinstance(e, _user_errors()):
            sys.stderr.write(f"{sub_prog}: error: {e}\n")
            return EXIT_USAGE
        raise
