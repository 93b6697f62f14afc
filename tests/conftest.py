"""Shared fixtures: a tiny generated dataset (made once per test session) and file hashing.

``tiny_dataset`` is what ``generate.py`` writes for :data:`TINY_ARGS` (40 frames, 160x90,
seed 0, 1-2 persons, one worker): all three splits, two train layouts, npy depth, the
Kinect depth model. Tests must not modify it (copy it first).

It renders in the test process. With a torch build that ships triton, importing triton after
Mesa's llvmpipe has been loaded crashes the process (both bring their own LLVM), so this file
imports torchvision (and with it triton) before any test runs: a test that trains in-process
after another has rendered is then safe whatever the order the tests run in.
"""

from __future__ import annotations

import hashlib
import signal
import socket
from collections.abc import Callable
from pathlib import Path

import pytest

try:  # before the first render: see the module docstring
    import torchvision  # noqa: F401
except ImportError:  # the generator's own tests need no torch
    pass

TINY_ARGS = ("--n", "40", "--seed", "0", "--persons", "1-2", "--resolution", "160x90")


def hash_tree(root: Path) -> dict[str, str]:
    """{relative posix path: sha256 hex} of every file under ``root``."""
    root = Path(root)
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def unused_port() -> int:
    """A localhost TCP port nobody listens on (bound once by the OS, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ctrl_c_delivered():
    """Ctrl-C (SIGINT) handled by Python's default handler in this process, and so at its default
    in the processes it starts, for the test's duration, whatever the test run inherited: a shell
    script that starts ``pytest`` in the background (``pytest &``, no job control) starts it with
    SIGINT ignored, and every process it starts inherits that, so a test of what Ctrl-C does
    would see nothing happen."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def make_tiny(out: Path, n: int = 40, workers: int = 1, **overrides) -> Path:
    """Generate a tiny dataset in-process into ``out`` (the settings of :data:`TINY_ARGS`)."""
    from synthgaze.cli import prepare
    from synthgaze.run.runner import run
    from synthgaze.run.settings import GeneratorConfig

    settings = {"n": n, "out": Path(out), "seed": 0, "workers": workers, "persons": (1, 2), "width": 160, "height": 90}
    settings.update(overrides)
    config = GeneratorConfig(**settings)
    specs, plan, _ = prepare(config)
    run(config, specs, plan, progress=False)
    return Path(out)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of a 40-frame synthgaze dataset (GFIE layout + extras), read-only by convention."""
    return make_tiny(tmp_path_factory.mktemp("tiny") / "synthgaze")


@pytest.fixture(scope="session")
def tiny_exact_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 24-frame dataset as :func:`tiny_dataset` but of exact depth (``depth_noise="none"``),
    read-only by convention: without the extras, a check cannot know which targets the Kinect
    model left unsensed (edge holes, range), and a folder of exact depth has every target's."""
    return make_tiny(tmp_path_factory.mktemp("tiny_exact") / "synthgaze", n=24, depth_noise="none")


@pytest.fixture(scope="session")
def tiny_hashes(tiny_dataset: Path) -> dict[str, str]:
    """:func:`hash_tree` of ``tiny_dataset``."""
    return hash_tree(tiny_dataset)


@pytest.fixture
def tree_hashes() -> Callable[[Path], dict[str, str]]:
    """The :func:`hash_tree` function."""
    return hash_tree
