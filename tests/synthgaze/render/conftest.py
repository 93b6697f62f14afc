"""Renderers shared by the render tests of one module (one OpenGL context each)."""

from __future__ import annotations

import pytest

from synthgaze.render import Renderer
from tests.synthgaze.render.scenes import H, W


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    with Renderer(W, H) as r:
        yield r


@pytest.fixture(scope="module")
def fragment_renderer() -> Renderer:
    with Renderer(W, H, shading="fragment") as r:
        yield r
