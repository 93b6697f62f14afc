"""The GL side of a Renderer: shader programs, framebuffers, vertex buffers, textures, the draw.

Call everything here with the Renderer's context current. OpenGL is imported inside the
functions that use it.
"""

from __future__ import annotations

import ctypes
from collections import OrderedDict
from typing import Any

import numpy as np

from synthgaze.render.platform import RenderBackendError
from synthgaze.render.shaders import GLSL_VERSION, MAX_LIGHTS, SHADERS, STRIDE
from synthgaze.render.shading import MAX_SHININESS
from synthgaze.render.vertices import Batch

_TEXTURE_CACHE_SIZE = 32  # textures kept on the GPU between frames
_MSAA_SAMPLES = 4


def _link(GL: Any, vert: str, frag: str, textured: bool) -> int:
    """Compile and link a program from shader bodies (without their version line)."""
    head = GLSL_VERSION + ("#define TEXTURED\n" if textured else "")
    vert, frag = head + vert, head + frag
    shaders = []
    for kind, src in ((GL.GL_VERTEX_SHADER, vert), (GL.GL_FRAGMENT_SHADER, frag)):
        s = GL.glCreateShader(kind)
        GL.glShaderSource(s, src)
        GL.glCompileShader(s)
        if not GL.glGetShaderiv(s, GL.GL_COMPILE_STATUS):
            raise RenderBackendError(f"shader failed to compile: {GL.glGetShaderInfoLog(s)!r}")
        shaders.append(s)
    program = GL.glCreateProgram()
    for s in shaders:
        GL.glAttachShader(program, s)
    GL.glLinkProgram(program)
    for s in shaders:
        GL.glDetachShader(program, s)
        GL.glDeleteShader(s)
    if not GL.glGetProgramiv(program, GL.GL_LINK_STATUS):
        raise RenderBackendError(f"shader failed to link: {GL.glGetProgramInfoLog(program)!r}")
    return program


def _framebuffer(GL: Any, width: int, height: int, samples: int,
                 colors: tuple[Any, ...]) -> tuple[int, list[int]]:
    """A framebuffer with one renderbuffer per colour format (attachments 0, 1, ...) and a
    float depth buffer; returns (framebuffer, renderbuffers)."""
    fbo = GL.glGenFramebuffers(1)
    rbs = [int(x) for x in np.atleast_1d(GL.glGenRenderbuffers(len(colors) + 1))]
    GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
    for i, (rb, fmt) in enumerate(zip(rbs, (*colors, GL.GL_DEPTH_COMPONENT32F))):
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
        GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, samples, fmt, width, height)
        attachment = GL.GL_DEPTH_ATTACHMENT if i == len(colors) else GL.GL_COLOR_ATTACHMENT0 + i
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, attachment, GL.GL_RENDERBUFFER, rb)
    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)
    status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
    GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
    if status != GL.GL_FRAMEBUFFER_COMPLETE:
        raise RenderBackendError(f"the OpenGL driver cannot make a {samples}-sample framebuffer of "
                                 f"formats {colors} (status {status})")
    return fbo, rbs


class Pipeline:
    """The GL side of a Renderer: programs, framebuffers, two vertex buffers (0: people,
    re-filled every frame; 1: the rest, kept while its content is unchanged) and textures."""

    _UNIFORMS = ("P", "n_lights", "light_position", "light_radiance", "light_axis", "light_cone",
                 "ambient", "max_shininess", "exposure", "base_texture")

    def __init__(self, width: int, height: int, antialias: bool, shading: str):
        from OpenGL import GL

        self.width, self.height, self.antialias, self.shading = width, height, antialias, shading
        vert, frag = SHADERS[shading]
        self.programs = {textured: _link(GL, vert, frag, textured) for textured in (False, True)}
        self.locations = {prog: {name: GL.glGetUniformLocation(prog, name) for name in self._UNIFORMS}
                          for prog in self.programs.values()}
        # Colour is stored sRGB-encoded: the shaders write linear values, the framebuffer encodes.
        self.fbo, self.rbs = _framebuffer(GL, width, height, 0, (GL.GL_SRGB8_ALPHA8, GL.GL_R32I, GL.GL_R32F))
        self.label_program = self.ms_fbo = None
        self.ms_rbs: list[int] = []
        if antialias:
            self.label_program = _link(GL, *SHADERS["label"], False)
            self.label_loc_p = GL.glGetUniformLocation(self.label_program, "P")
            self.ms_fbo, self.ms_rbs = _framebuffer(GL, width, height, _MSAA_SAMPLES, (GL.GL_SRGB8_ALPHA8,))
        self.vaos = [int(x) for x in GL.glGenVertexArrays(2)]
        self.vbos = [int(x) for x in GL.glGenBuffers(2)]
        self.ebos = [int(x) for x in GL.glGenBuffers(2)]
        stride = 4 * STRIDE
        for vao, vbo, ebo in zip(self.vaos, self.vbos, self.ebos):
            GL.glBindVertexArray(vao)
            GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, ebo)  # recorded in the vertex array
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
            for loc, (offset, size) in enumerate(((0, 3), (3, 3), (6, 3), (9, 2), (11, 2), (13, 1))):
                GL.glVertexAttribPointer(loc, size, GL.GL_FLOAT, GL.GL_FALSE, stride,
                                         ctypes.c_void_p(4 * offset))
                GL.glEnableVertexAttribArray(loc)
        GL.glBindVertexArray(0)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)
        self.batches: list[Batch | None] = [None, None]
        self.textures: OrderedDict[bytes, int] = OrderedDict()  # LRU, texture key -> GL texture

    def upload(self, slot: int, batch: Batch) -> None:
        """Fill vertex buffer ``slot`` (0: people, 1: the rest) with ``batch`` and make sure its
        textures are on the GPU (evicting unused ones beyond the cache size)."""
        from OpenGL import GL

        GL.glBindVertexArray(0)
        for target, buf, arr in ((GL.GL_ARRAY_BUFFER, self.vbos[slot], batch.data),
                                 (GL.GL_ELEMENT_ARRAY_BUFFER, self.ebos[slot], batch.indices)):
            GL.glBindBuffer(target, buf)
            GL.glBufferData(target, arr.nbytes, arr.ctypes.data_as(ctypes.c_void_p) if len(arr) else None,
                            GL.GL_STREAM_DRAW)
            GL.glBindBuffer(target, 0)
        self.batches[slot] = batch
        for key, image in batch.images.items():
            self._texture(key, image)
        pinned = {key for b in self.batches if b is not None for key in b.images}
        unpinned = [k for k in self.textures if k not in pinned]
        for key in unpinned[:max(0, len(self.textures) - _TEXTURE_CACHE_SIZE)]:
            GL.glDeleteTextures(1, [self.textures.pop(key)])

    def _texture(self, key: bytes, image: np.ndarray | None) -> int:
        from OpenGL import GL

        tex = self.textures.get(key)
        if tex is not None:
            self.textures.move_to_end(key)
            return tex
        if image is None:
            raise AssertionError("texture missing from the cache and from its batch")
        tex = int(GL.glGenTextures(1))
        GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        # Image row 0 is the top (v = 1) and OpenGL's texture row 0 is v = 0: upload flipped. The
        # image is sRGB: stored as such, the sampler returns linear values.
        GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_SRGB8_ALPHA8, image.shape[1], image.shape[0], 0,
                        GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, np.ascontiguousarray(image[::-1]))
        GL.glGenerateMipmap(GL.GL_TEXTURE_2D)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR_MIPMAP_LINEAR)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_S, GL.GL_REPEAT)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_T, GL.GL_REPEAT)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self.textures[key] = tex
        return tex

    def _set_uniforms(self, program: int, projection: np.ndarray, lights: tuple, ambient: float,
                      exposure: float) -> None:
        from OpenGL import GL

        loc = self.locations[program]
        count, position, radiance, axis, cone = lights
        GL.glUniformMatrix4fv(loc["P"], 1, GL.GL_TRUE, projection)
        GL.glUniform1i(loc["n_lights"], count)
        GL.glUniform4fv(loc["light_position"], MAX_LIGHTS, position)
        GL.glUniform3fv(loc["light_radiance"], MAX_LIGHTS, radiance)
        GL.glUniform3fv(loc["light_axis"], MAX_LIGHTS, axis)
        GL.glUniform2fv(loc["light_cone"], MAX_LIGHTS, cone)
        GL.glUniform3f(loc["ambient"], ambient, ambient, ambient)
        GL.glUniform1f(loc["max_shininess"], MAX_SHININESS[self.shading])
        GL.glUniform1f(loc["exposure"], exposure)
        GL.glUniform1i(loc["base_texture"], 0)

    def _draw_shaded(self, projection: np.ndarray, lights: tuple, ambient: float, exposure: float) -> None:
        """Draw every batch with the colour programs (each program's uniforms set once)."""
        from OpenGL import GL

        ready: set[int] = set()
        for vao, batch in zip(self.vaos, self.batches):
            if batch is None or not batch.draws:
                continue
            GL.glBindVertexArray(vao)
            for first, count, tex in batch.draws:
                program = self.programs[tex is not None]
                GL.glUseProgram(program)
                if program not in ready:
                    self._set_uniforms(program, projection, lights, ambient, exposure)
                    ready.add(program)
                if tex is not None:
                    GL.glActiveTexture(GL.GL_TEXTURE0)
                    GL.glBindTexture(GL.GL_TEXTURE_2D, self._texture(tex, None))
                GL.glDrawElements(GL.GL_TRIANGLES, count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(4 * first))
        GL.glBindVertexArray(0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glUseProgram(0)

    def _draw_labels(self, projection: np.ndarray) -> None:
        from OpenGL import GL

        GL.glUseProgram(self.label_program)
        GL.glUniformMatrix4fv(self.label_loc_p, 1, GL.GL_TRUE, projection)
        for vao, batch in zip(self.vaos, self.batches):
            if batch is None or not batch.draws:
                continue
            GL.glBindVertexArray(vao)
            for first, count, _ in batch.draws:
                GL.glDrawElements(GL.GL_TRIANGLES, count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(4 * first))
        GL.glBindVertexArray(0)
        GL.glUseProgram(0)

    def draw(self, projection: np.ndarray, lights: tuple, ambient: float, exposure: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draw both vertex buffers and read the images back: colour (H, W, 3) uint8 sRGB,
        instance ids (H, W) int32 (0: nothing) and planar depth (H, W) float32 metres (NaN:
        nothing), bottom row first (OpenGL's order). lights: :func:`light_uniforms`;
        projection: (4, 4)."""
        from OpenGL import GL

        projection = np.ascontiguousarray(projection, dtype=np.float32)
        GL.glViewport(0, 0, self.width, self.height)
        GL.glDisable(GL.GL_BLEND)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)
        GL.glCullFace(GL.GL_BACK)
        GL.glFrontFace(GL.GL_CCW)
        GL.glPolygonMode(GL.GL_FRONT_AND_BACK, GL.GL_FILL)
        GL.glEnable(GL.GL_FRAMEBUFFER_SRGB)
        zero = np.zeros(4, dtype=np.float32)
        one = np.ones(1, dtype=np.float32)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        attachments = [GL.GL_COLOR_ATTACHMENT0, GL.GL_COLOR_ATTACHMENT1, GL.GL_COLOR_ATTACHMENT2]
        GL.glDrawBuffers(3, attachments)
        GL.glClearBufferfv(GL.GL_COLOR, 0, zero)
        GL.glClearBufferiv(GL.GL_COLOR, 1, np.zeros(4, dtype=np.int32))
        GL.glClearBufferfv(GL.GL_COLOR, 2, np.full(4, np.nan, dtype=np.float32))
        GL.glClearBufferfv(GL.GL_DEPTH, 0, one)
        if not self.antialias:  # one pass: colour, ids and depth together
            GL.glDisable(GL.GL_MULTISAMPLE)
            self._draw_shaded(projection, lights, ambient, exposure)
        else:  # ids and depth at pixel centres, then the colour multisampled and resolved
            GL.glDisable(GL.GL_MULTISAMPLE)
            GL.glDrawBuffers(3, [GL.GL_NONE, *attachments[1:]])
            self._draw_labels(projection)
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.ms_fbo)
            GL.glEnable(GL.GL_MULTISAMPLE)
            GL.glDrawBuffers(3, [GL.GL_COLOR_ATTACHMENT0, GL.GL_NONE, GL.GL_NONE])
            GL.glClearBufferfv(GL.GL_COLOR, 0, zero)
            GL.glClearBufferfv(GL.GL_DEPTH, 0, one)
            self._draw_shaded(projection, lights, ambient, exposure)
            GL.glDisable(GL.GL_MULTISAMPLE)
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.ms_fbo)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.fbo)
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
            GL.glDrawBuffers(1, [GL.GL_COLOR_ATTACHMENT0])
            GL.glBlitFramebuffer(0, 0, self.width, self.height, 0, 0, self.width, self.height,
                                 GL.GL_COLOR_BUFFER_BIT, GL.GL_NEAREST)
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glDisable(GL.GL_FRAMEBUFFER_SRGB)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        h, w = self.height, self.width
        color = np.empty((h, w, 3), dtype=np.uint8)
        instance = np.empty((h, w), dtype=np.int32)
        depth = np.empty((h, w), dtype=np.float32)
        for i, (arr, fmt, kind) in enumerate(((color, GL.GL_RGB, GL.GL_UNSIGNED_BYTE),
                                             (instance, GL.GL_RED_INTEGER, GL.GL_INT),
                                             (depth, GL.GL_RED, GL.GL_FLOAT))):
            GL.glReadBuffer(attachments[i])
            GL.glReadPixels(0, 0, w, h, fmt, kind, arr.ctypes.data_as(ctypes.c_void_p))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return color, instance, depth

    def delete(self) -> None:
        """Free every GL object this pipeline made (programs, buffers, framebuffers, textures)."""
        from OpenGL import GL

        if self.textures:
            GL.glDeleteTextures(len(self.textures), list(self.textures.values()))
        GL.glDeleteBuffers(4, self.vbos + self.ebos)
        GL.glDeleteVertexArrays(2, self.vaos)
        GL.glDeleteFramebuffers(1, [self.fbo])
        GL.glDeleteRenderbuffers(len(self.rbs), self.rbs)
        for program in self.programs.values():
            GL.glDeleteProgram(program)
        if self.antialias:
            GL.glDeleteFramebuffers(1, [self.ms_fbo])
            GL.glDeleteRenderbuffers(len(self.ms_rbs), self.ms_rbs)
            GL.glDeleteProgram(self.label_program)
