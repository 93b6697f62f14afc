"""Platform selection rules, the subprocess probe, and bit-identical renders across processes
and platforms."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from synthgaze.render import RenderBackendError, Renderer, select_platform
from synthgaze.render import platform as P
from tests.synthgaze.render.scenes import H, W, platform_test_frame

_PLATFORM_SCRIPT = """
import sys
import numpy as np
from synthgaze.render import Renderer
from tests.synthgaze.render.scenes import W, H, platform_test_frame
out = {}
for shading in ("vertex", "fragment"):
    with Renderer(W, H, platform=sys.argv[1], shading=shading) as r:
        res = r.render(platform_test_frame())
    out.update({f"{shading}_rgb": res.rgb, f"{shading}_depth": res.depth,
                f"{shading}_instance": res.instance})
with Renderer(W, H, platform=sys.argv[1], antialias=True) as r:
    res = r.render(platform_test_frame())
out.update(aa_rgb=res.rgb, aa_depth=res.depth, aa_instance=res.instance)
np.savez(sys.argv[2], **out)
"""


@pytest.mark.slow
@pytest.mark.parametrize("which", ["same", "other"])
def test_platforms_and_processes_render_the_same(renderer: Renderer, fragment_renderer: Renderer,
                                                 tmp_path, which: str) -> None:
    # A fresh process on this platform, and one on the other platform (a process cannot switch),
    # give bit-identical colour, ids and depth in both shading modes; with antialiasing, ids and
    # depth are those of the plain render and the colour differs at edges only (by a level inside).
    platform = renderer.platform if which == "same" else ("osmesa" if renderer.platform == "egl" else "egl")
    if P._probe(platform) is not None:
        pytest.skip(f"{platform} is not available here: {P._probe(platform)}")
    out = tmp_path / "other.npz"
    root = Path(__file__).resolve().parents[3]
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    proc = subprocess.run([sys.executable, "-c", _PLATFORM_SCRIPT, platform, str(out)], cwd=root, env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    theirs = np.load(out)
    frame = platform_test_frame()
    for shading, r in (("vertex", renderer), ("fragment", fragment_renderer)):
        mine = r.render(frame)
        for name in ("rgb", "depth", "instance"):
            np.testing.assert_array_equal(theirs[f"{shading}_{name}"], getattr(mine, name), err_msg=shading)
    plain = renderer.render(frame)
    np.testing.assert_array_equal(theirs["aa_instance"], plain.instance)
    np.testing.assert_array_equal(theirs["aa_depth"], plain.depth)
    diff = np.abs(theirs["aa_rgb"].astype(int) - plain.rgb.astype(int)).max(axis=-1)
    inner = np.ones((H, W), dtype=bool)  # pixels whose 3x3 neighbourhood is one surface
    ids = np.pad(plain.instance, 1, mode="edge")
    for dr in range(3):
        for dc in range(3):
            inner &= ids[dr:dr + H, dc:dc + W] == plain.instance
    assert diff[~inner].max() > 50  # blended edges
    assert diff[inner].max() <= 1  # inside surfaces: the resolve's sRGB round trip at most


def test_select_platform_rules(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="valid: egl, osmesa, auto"):
        select_platform("vulkan")
    # An already-set PYOPENGL_PLATFORM is respected without probing.
    monkeypatch.setenv("PYOPENGL_PLATFORM", "osmesa")
    monkeypatch.setattr(P, "_probe", lambda name: pytest.fail("must not probe"))
    assert select_platform() == "osmesa"
    assert select_platform("auto") == "osmesa"
    # With OpenGL already loaded, switching platform is refused with a clear message.
    monkeypatch.setattr(P, "_opengl_loaded", lambda: True)
    with pytest.raises(RenderBackendError, match="already loaded"):
        select_platform("egl")


def test_select_platform_auto_and_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(P, "_opengl_loaded", lambda: False)
    tried = []

    def fake_probe(name: str) -> str | None:
        tried.append(name)
        return None if name == "osmesa" else "EGL: no display"

    monkeypatch.setattr(P, "_probe", fake_probe)
    monkeypatch.setenv(P.PLATFORM_ENV, "auto")
    assert select_platform() == "osmesa" and tried == ["egl", "osmesa"]
    assert os.environ["PYOPENGL_PLATFORM"] == "osmesa"
    monkeypatch.delenv("PYOPENGL_PLATFORM")
    monkeypatch.setattr(P, "_probe", lambda name: f"{name} broken")
    with pytest.raises(RenderBackendError) as err:
        select_platform()
    msg = str(err.value)
    assert "egl: egl broken" in msg and "osmesa: osmesa broken" in msg
    assert "libegl1" in msg and "libosmesa6" in msg and "\n" not in msg
    monkeypatch.setenv(P.PLATFORM_ENV, "glx")
    with pytest.raises(ValueError, match="SYNTHGAZE_GL"):
        select_platform()


def test_probe_runs_a_real_context() -> None:
    # The subprocess probe of the platform this process uses succeeds (cached afterwards).
    name = select_platform()
    P._probe_results.pop(name, None)
    assert P._probe(name) is None
    assert P._probe_results[name] is None


MESA = "EGL_MESA_device_software EGL_EXT_device_drm_render_node"
NV = "EGL_NV_device_cuda EGL_EXT_device_drm EGL_EXT_device_drm_render_node"


def test_egl_device_choice_prefers_an_nvidia_gpu() -> None:
    assert P.choose_egl_device([MESA], {}) == (0, "no NVIDIA GPU found")
    assert P.choose_egl_device([], {}) == (0, "no EGL device list (default display)")
    assert P.choose_egl_device([NV, NV, MESA], {})[0] == 0
    assert P.choose_egl_device([MESA, NV, NV], {}) == (1, "the first NVIDIA GPU")
    # CUDA_VISIBLE_DEVICES picks among the NVIDIA devices, or hides them
    assert P.choose_egl_device([MESA, NV, NV], {"CUDA_VISIBLE_DEVICES": "1,0"})[0] == 2
    assert P.choose_egl_device([NV, NV, MESA], {"CUDA_VISIBLE_DEVICES": ""})[0] == 2
    assert P.choose_egl_device([NV, NV, MESA], {"CUDA_VISIBLE_DEVICES": "-1"})[0] == 2
    assert P.choose_egl_device([MESA, NV], {"CUDA_VISIBLE_DEVICES": "GPU-3f2a"})[0] == 1  # a UUID: the first
    assert P.choose_egl_device([MESA, NV], {"CUDA_VISIBLE_DEVICES": "5"})[0] == 1  # out of range: the first
    assert P.choose_egl_device([MESA], {"CUDA_VISIBLE_DEVICES": "0"})[0] == 0  # no GPU at all
    # EGL_DEVICE_ID wins, and must be a device's index
    assert P.choose_egl_device([MESA, NV], {"EGL_DEVICE_ID": "0", "CUDA_VISIBLE_DEVICES": "0"}) == (
        0, "EGL_DEVICE_ID")
    for bad in ("2", "x", "-1"):
        with pytest.raises(RenderBackendError, match="EGL_DEVICE_ID"):
            P.choose_egl_device([MESA, NV], {"EGL_DEVICE_ID": bad})


def test_renderer_says_which_device_renders(renderer: Renderer) -> None:
    if renderer.platform == "egl":
        extensions = P.egl_device_extensions()
        index, reason = P.choose_egl_device(extensions, dict(os.environ))
        assert renderer.device == f"EGL device {index} of {max(len(extensions), 1)} ({reason})"
    else:
        assert renderer.device == "OSMesa (CPU)"
