"""EGL device choice and a light EGL context probe, importing nothing but PyOpenGL.

:func:`select_platform <synthgaze.render.platform.select_platform>` runs this file as a
script (``python egl_probe.py``) in a short subprocess to learn whether an offscreen EGL
context can be made, before the generator's processes import OpenGL: it makes the context
a Renderer makes (the device :func:`choose_egl_device` picks; pyrender's EGL
configuration: pbuffer-capable RGB8 + 24-bit depth, OpenGL 4.1 core), in about a fifth of
the time of a probe that imports pyrender (and so trimesh and SciPy). Run as a script it
prints the chosen device and exits 0, or exits 1 with the failure as its last line.
Needs ``PYOPENGL_PLATFORM=egl`` before OpenGL is imported.
"""

from __future__ import annotations

import ctypes
import os
import sys
from typing import Any

EGL_EXTENSIONS = 0x3055  # eglQueryDeviceStringEXT name: the device's extension list
EGL_PLATFORM_DEVICE_EXT = 0x313F
NVIDIA_EXTENSION = "EGL_NV_device_cuda"  # what NVIDIA's EGL devices (and no others) report


def choose_egl_device(extensions: list[str], env: dict[str, str]) -> tuple[int, str]:
    """(index, reason) of the EGL device to render on, among devices whose extension strings
    are ``extensions`` (in EGL's order), given the environment ``env``.

    ``EGL_DEVICE_ID`` (an index) wins; else an NVIDIA GPU when there is one: the
    ``CUDA_VISIBLE_DEVICES``-th NVIDIA device when that variable starts with an index
    (NVIDIA's EGL lists the GPUs in CUDA's order), none when it is empty or ``-1`` (no GPU
    wanted), else the first; else device 0 (Mesa's llvmpipe on a machine without a GPU).
    Raises ValueError for an ``EGL_DEVICE_ID`` that is not a device's index.
    """
    n = len(extensions)
    chosen = env.get("EGL_DEVICE_ID", "").strip()
    if chosen:
        if not chosen.isdigit() or int(chosen) >= max(n, 1):
            raise ValueError(f"EGL_DEVICE_ID={chosen!r} is not an EGL device index; this machine has "
                             f"{max(n, 1)} (0..{max(n, 1) - 1})")
        return int(chosen), "EGL_DEVICE_ID"
    nvidia = [i for i, ext in enumerate(extensions) if NVIDIA_EXTENSION in ext.split()]
    visible = env.get("CUDA_VISIBLE_DEVICES")
    if nvidia and visible is not None:
        first = visible.split(",")[0].strip()
        if first in ("", "-1"):
            others = [i for i in range(n) if i not in nvidia]
            return (others[0] if others else 0), "CUDA_VISIBLE_DEVICES hides the GPUs"
        if first.isdigit() and int(first) < len(nvidia):
            return nvidia[int(first)], f"NVIDIA GPU {first} of CUDA_VISIBLE_DEVICES"
    if nvidia:
        return nvidia[0], "the first NVIDIA GPU"
    return 0, "no NVIDIA GPU found" if n else "no EGL device list (default display)"


def _egl_function(name: str, restype: Any, *argtypes: Any) -> Any:
    from OpenGL import EGL

    address = EGL.eglGetProcAddress(name)
    if address is None:
        return None
    proto = ctypes.CFUNCTYPE(restype)
    proto.argtypes = argtypes
    return proto(address)


def egl_devices() -> list[tuple[Any, str]]:
    """Every EGL device (an ``EGLDeviceEXT`` handle) with its extension string, in EGL's order;
    [] where the device query extension is missing."""
    from OpenGL import EGL
    from OpenGL._opaque import opaque_pointer_cls

    query = _egl_function("eglQueryDevicesEXT", EGL.EGLBoolean)
    describe = _egl_function("eglQueryDeviceStringEXT", ctypes.c_char_p)
    if query is None or describe is None:
        return []
    count = EGL.EGLint()
    if not query(0, None, ctypes.pointer(count)) or count.value < 1:
        return []
    devices = (opaque_pointer_cls("EGLDeviceEXT") * count.value)()
    if not query(count.value, devices, ctypes.pointer(count)):
        return []
    out = []
    for i in range(count.value):
        raw = describe(devices[i], EGL_EXTENSIONS)
        out.append((devices[i], raw.decode("ascii", errors="replace") if raw else ""))
    return out


def probe() -> str:
    """Make and free an offscreen EGL context on the chosen device; returns its description
    (``"EGL device I of N (reason): GL_RENDERER"``). Raises on any failure."""
    from OpenGL import EGL, GL, arrays

    devices = egl_devices()
    index, reason = choose_egl_device([ext for _, ext in devices], dict(os.environ))
    if devices:
        get_display = _egl_function("eglGetPlatformDisplayEXT", EGL.EGLDisplay)
        display = get_display(EGL_PLATFORM_DEVICE_EXT, devices[index][0], None)
    else:
        display = EGL.eglGetDisplay(EGL.EGL_DEFAULT_DISPLAY)
    major, minor = ctypes.c_long(), ctypes.c_long()
    if not EGL.eglInitialize(display, major, minor):
        raise RuntimeError("eglInitialize failed")
    config_attributes = arrays.GLintArray.asArray([
        EGL.EGL_SURFACE_TYPE, EGL.EGL_PBUFFER_BIT, EGL.EGL_BLUE_SIZE, 8, EGL.EGL_RED_SIZE, 8,
        EGL.EGL_GREEN_SIZE, 8, EGL.EGL_DEPTH_SIZE, 24, EGL.EGL_COLOR_BUFFER_TYPE, EGL.EGL_RGB_BUFFER,
        EGL.EGL_RENDERABLE_TYPE, EGL.EGL_OPENGL_BIT, EGL.EGL_CONFORMANT, EGL.EGL_OPENGL_BIT, EGL.EGL_NONE])
    context_attributes = arrays.GLintArray.asArray([
        EGL.EGL_CONTEXT_MAJOR_VERSION, 4, EGL.EGL_CONTEXT_MINOR_VERSION, 1,
        EGL.EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL.EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT, EGL.EGL_NONE])
    configs, n_configs = (EGL.EGLConfig * 1)(), ctypes.c_long()
    if not EGL.eglChooseConfig(display, config_attributes, configs, 1, n_configs) or n_configs.value < 1:
        raise RuntimeError("eglChooseConfig found no RGB8 + depth 24 OpenGL configuration")
    if not EGL.eglBindAPI(EGL.EGL_OPENGL_API):
        raise RuntimeError("eglBindAPI(EGL_OPENGL_API) failed")
    context = EGL.eglCreateContext(display, configs[0], EGL.EGL_NO_CONTEXT, context_attributes)
    if not context:
        raise RuntimeError("eglCreateContext failed (no OpenGL 4.1 core context)")
    try:
        if not EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, context):
            raise RuntimeError("eglMakeCurrent failed")
        name = GL.glGetString(GL.GL_RENDERER)
        renderer = name.decode(errors="replace") if isinstance(name, bytes) else str(name)
    finally:
        EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
        EGL.eglDestroyContext(display, context)
        EGL.eglTerminate(display)
    return f"EGL device {index} of {max(len(devices), 1)} ({reason}): {renderer}"


if __name__ == "__main__":
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    try:
        sys.stdout.write(probe() + "\n")
    except Exception as e:  # noqa: BLE001 (the parent reads the last line)
        sys.stderr.write(f"{type(e).__name__}: {e}\n")
        raise SystemExit(1) from None
