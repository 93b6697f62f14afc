"""OpenGL platform selection (EGL or OSMesa, probed in a subprocess) and context creation.

:func:`select_platform` picks EGL or OSMesa before OpenGL is first imported
(``PYOPENGL_PLATFORM`` cannot change afterwards); :func:`make_platform` creates an
offscreen context with pyrender's platform classes (pyrender's renderer itself is not
used). pyrender and OpenGL are imported only inside the functions that need them.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from typing import Any

from synthgaze.render import egl_probe

logger = logging.getLogger(__name__)

PLATFORMS = ("egl", "osmesa")
PLATFORM_ENV = "SYNTHGAZE_GL"  # "egl" | "osmesa" | "auto" (default)
FIX_HINT = (
    "install the Debian/Ubuntu packages libegl1 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa), "
    f"or choose a platform with {PLATFORM_ENV}=egl|osmesa"
)
# The probes make the context a Renderer would make; EGL's without importing pyrender (see egl_probe).
_PROBE_SCRIPTS = {"osmesa": ["-c", "import pyrender; r = pyrender.OffscreenRenderer(8, 8); r.delete()"],
                  "egl": [egl_probe.__file__]}
_probe_results: dict[str, str | None] = {}  # platform -> None (works) or the failure's last line


class RenderBackendError(RuntimeError):
    """No usable OpenGL platform (or the chosen one failed to create a context)."""


# --------------------------------------------------------------------------------------
# Platform selection
# --------------------------------------------------------------------------------------
def _probe(platform: str) -> str | None:
    """Try to create an offscreen context with ``platform`` in a short subprocess.

    A failed EGL attempt can leave PyOpenGL unusable in the process that tried, hence the
    subprocess. Returns None when it works, else the last line of the error. Cached.
    """
    if platform in _probe_results:
        return _probe_results[platform]
    env = dict(os.environ, PYOPENGL_PLATFORM=platform)
    try:
        proc = subprocess.run([sys.executable, *_PROBE_SCRIPTS[platform]], check=False, env=env,
                              capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        failure: str | None = f"probe did not run ({e})"
    else:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        failure = None if proc.returncode == 0 else (lines[-1] if lines else f"exit code {proc.returncode}")
    _probe_results[platform] = failure
    logger.debug("OpenGL platform probe %s: %s", platform, "ok" if failure is None else failure)
    return failure


def _opengl_loaded() -> bool:
    return "OpenGL.GL" in sys.modules or "OpenGL.platform" in sys.modules


def select_platform(preferred: str | None = None) -> str:
    """Choose the PyOpenGL platform, set ``os.environ["PYOPENGL_PLATFORM"]`` and return its name.

    Must run before anything imports OpenGL (pyrender does at import). Precedence:
    ``preferred`` (``"egl"``, ``"osmesa"`` or ``"auto"``; None = no preference), then an
    already-set ``PYOPENGL_PLATFORM`` (respected as is, without a probe, so worker
    processes that inherit their parent's choice start at no cost), then the environment
    variable ``SYNTHGAZE_GL``, then ``"auto"``. ``"auto"`` tries EGL first, then OSMesa.
    A platform is accepted only after an 8x8 offscreen context was actually created with
    it in a short subprocess (a failed EGL attempt can poison PyOpenGL in the process
    that made it); results are cached per process.

    Raises ValueError for an unknown name; RenderBackendError when no platform works, or
    when OpenGL is already loaded with another platform.
    """
    valid = PLATFORMS + ("auto",)
    current = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    choice = (preferred or "").strip().lower()
    if choice and choice not in valid:
        raise ValueError(f"unknown OpenGL platform {preferred!r}; valid: {', '.join(valid)}")
    if current and choice in ("", "auto", current):
        if current not in PLATFORMS:
            raise RenderBackendError(
                f"PYOPENGL_PLATFORM={current!r} is not supported by synthgaze; use one of "
                f"{', '.join(PLATFORMS)} (or unset it and let {PLATFORM_ENV} choose)")
        return current
    if _opengl_loaded():
        raise RenderBackendError(
            f"OpenGL is already loaded (platform {current or 'default'!r}), so the platform cannot "
            f"change to {choice or 'auto'!r} in this process; call select_platform before importing "
            "pyrender or OpenGL")
    if not choice:
        choice = os.environ.get(PLATFORM_ENV, "auto").strip().lower() or "auto"
        if choice not in valid:
            raise ValueError(f"{PLATFORM_ENV}={choice!r} is not a valid OpenGL platform; "
                             f"valid: {', '.join(valid)}")
    candidates = PLATFORMS if choice == "auto" else (choice,)
    failures = []
    for name in candidates:
        failure = _probe(name)
        if failure is None:
            os.environ["PYOPENGL_PLATFORM"] = name
            logger.info("OpenGL platform: %s", name)
            return name
        failures.append(f"{name}: {failure}")
    raise RenderBackendError(f"no working OpenGL platform (tried {'; '.join(failures)}); {FIX_HINT}")


# --------------------------------------------------------------------------------------
# EGL device choice (in egl_probe.py, which the probe runs without importing this package)
# --------------------------------------------------------------------------------------
def choose_egl_device(extensions: list[str], env: dict[str, str]) -> tuple[int, str]:
    """:func:`synthgaze.render.egl_probe.choose_egl_device`, raising RenderBackendError for a
    bad ``EGL_DEVICE_ID``."""
    try:
        return egl_probe.choose_egl_device(extensions, env)
    except ValueError as e:
        raise RenderBackendError(str(e)) from None


def egl_device_extensions() -> list[str]:
    """The extension string of every EGL device, in EGL's order ([] without the device query
    extension). Needs ``PYOPENGL_PLATFORM=egl``."""
    return [ext for _, ext in egl_probe.egl_devices()]


def make_platform(width: int, height: int, name: str) -> Any:
    """A pyrender offscreen platform (``name``: "egl" or "osmesa") of ``width`` x ``height``
    pixels, with its context created and current. EGL renders on the device
    :func:`choose_egl_device` picks (an NVIDIA GPU when there is one); the platform's
    ``synthgaze_device`` says which (e.g. ``"EGL device 1 of 2 (the first NVIDIA GPU)"``)."""
    if name == "egl":
        from pyrender.platforms import egl

        devices = egl_probe.egl_devices()
        index, reason = choose_egl_device([ext for _, ext in devices], dict(os.environ))
        device = egl.EGLDevice(devices[index][0]) if devices else egl.get_default_device()
        platform = egl.EGLPlatform(width, height, device=device)
        platform.synthgaze_device = f"EGL device {index} of {max(len(devices), 1)} ({reason})"
    else:
        from pyrender.platforms.osmesa import OSMesaPlatform

        platform = OSMesaPlatform(width, height)
        platform.synthgaze_device = "OSMesa (CPU)"
    platform.init_context()
    platform.make_current()
    return platform
