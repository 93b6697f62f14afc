"""Known-answer tests of the renderer: planes at known depth, tiny objects on known pixels,
exact instance ids, colour and labels agreeing, shading against a NumPy model of the
shader, exposure, watertight tessellation, the caches, platform selection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from synthgaze import render
from synthgaze.camera import Intrinsics, look_at, opencv_to_opengl_pose, project, world_to_camera
from synthgaze.frame import Camera, Frame, Light, Person, SceneObject
from synthgaze.render import (
    RenderBackendError,
    Renderer,
    RenderResult,
    frame_exposure,
    linear_to_srgb,
    select_platform,
    srgb_to_linear,
    tone_map,
)

W, H = 64, 48
# Non-integer principal point: a half-pixel convention error shows up at once.
K = Intrinsics(fx=50.0, fy=52.0, cx=31.3, cy=23.6, width=W, height=H)


def quad(corners: np.ndarray, color: tuple[int, int, int] = (200, 200, 200)) -> trimesh.Trimesh:
    """Two triangles over 4 corners given counter-clockwise as seen from the camera."""
    m = trimesh.Trimesh(np.asarray(corners, dtype=np.float64), [[0, 1, 2], [0, 2, 3]], process=False)
    m.visual.face_colors = np.array([*color, 255], dtype=np.uint8)
    return m


def camera_plane(z: float, x0: float = -50.0, x1: float = 50.0, y0: float = -50.0, y1: float = 50.0,
                 slope_x: float = 0.0, color: tuple[int, int, int] = (200, 200, 200)) -> trimesh.Trimesh:
    """The plane z = z0 + slope_x * x (camera frame = world frame here) over a rectangle, facing
    the camera. Seen from the origin (x right, y down), (x0,y0) -> (x0,y1) -> (x1,y1) -> (x1,y0)
    runs counter-clockwise on screen."""
    pts = [(x0, y0), (x0, y1), (x1, y1), (x1, y0)]
    return quad(np.array([(x, y, z + slope_x * x) for x, y in pts]), color)


def obj(name: str, iid: int, mesh: trimesh.Trimesh, **kw) -> SceneObject:
    return SceneObject(name=name, instance_id=iid, category=kw.pop("category", "object"), mesh=mesh, **kw)


def make_frame(objects: list[SceneObject], intr: Intrinsics = K, pose: np.ndarray | None = None,
               ambient: float = 1.0, lights: tuple[Light, ...] = (), index: int = 0,
               persons: tuple[Person, ...] = ()) -> Frame:
    cam = Camera(intr, np.eye(4) if pose is None else pose, znear=0.05, zfar=20.0)
    return Frame(index=index, seed=0, split="train", scene_id=0, frame_id=index, scene_family="test",
                 camera=cam, objects=tuple(objects), lights=lights, persons=persons, ambient=ambient)


def person_at(eye: np.ndarray) -> Person:
    """A Person record with only its eye point set (what the exposure meter reads)."""
    z = np.zeros(3)
    return Person(person_id=1, joints=np.zeros((17, 3)), eye=np.asarray(eye, dtype=np.float64), gaze=z,
                  target=z, target_object="", head_points=np.zeros((0, 3)), face_points=np.zeros((0, 3)),
                  activity="idle")


def reference_rgb(p: np.ndarray, n: np.ndarray, color: tuple[int, int, int], roughness: float, metallic: float,
                  lights: tuple[Light, ...], ambient: float, exposure: float, max_shininess: float) -> np.ndarray:
    """The shader's lighting model in NumPy: 8-bit sRGB seen at surface points p (P, 3) with unit
    normal n (3,), camera at the origin (any frame works: the model is frame-independent)."""
    base = srgb_to_linear(np.asarray(color) / 255.0)
    v = -p / np.linalg.norm(p, axis=1, keepdims=True)
    r2 = np.clip(roughness, 0.04, 1.0) ** 2
    s = np.clip(2.0 / r2**2 - 2.0, 1.0, max_shininess)
    f0 = 0.04 + (base - 0.04) * metallic
    direct = np.zeros((len(p), 3))
    spec = np.zeros((len(p), 3))
    for light in lights:
        if light.kind == "directional":
            d = np.asarray(light.direction, dtype=np.float64)
            l_dir, att = np.broadcast_to(-d / np.linalg.norm(d), p.shape), np.ones(len(p))
        else:
            d = np.asarray(light.position) - p
            d2 = np.einsum("pd,pd->p", d, d)
            l_dir, att = d / np.sqrt(d2)[:, None], 1.0 / d2
        e = (att * np.maximum(l_dir @ n, 0.0))[:, None] * np.asarray(light.color) * light.intensity / np.pi
        h = l_dir + v
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        c = 1.0 - np.maximum(np.einsum("pd,pd->p", v, h), 0.0)
        fresnel = f0 + (1.0 - f0) * c[:, None] ** 5
        direct += e
        spec += e * fresnel * ((s + 8.0) / 8.0 * np.maximum(h @ n, 0.0) ** s)[:, None]
    radiance = base * (ambient + (1.0 - metallic) * direct) + spec
    return np.rint(255.0 * linear_to_srgb(tone_map(exposure * radiance)))


def ray_dirs(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ray direction components (x/z, y/z) through the pixel centres (OpenCV)."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    return (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    with Renderer(W, H) as r:
        yield r


@pytest.fixture(scope="module")
def fragment_renderer() -> Renderer:
    with Renderer(W, H, shading="fragment") as r:
        yield r


def test_opencv_opengl_pose_round_trip() -> None:
    rng = np.random.default_rng(0)
    pose = look_at(rng.normal(size=3), rng.normal(size=3) + 5.0)
    gl = opencv_to_opengl_pose(pose)
    np.testing.assert_allclose(opencv_to_opengl_pose(gl), pose, atol=1e-12)
    # A point 2 m in front of the OpenCV camera is at z = -2 in the OpenGL camera (which looks down -z),
    # and a point below the image centre (OpenCV +y) is at OpenGL -y.
    p_world = pose[:3, :3] @ np.array([0.0, 0.5, 2.0]) + pose[:3, 3]
    p_gl = np.linalg.inv(gl) @ np.append(p_world, 1.0)
    np.testing.assert_allclose(p_gl[:3], [0.0, -0.5, -2.0], atol=1e-9)


def test_result_types_and_background(renderer: Renderer) -> None:
    res = renderer.render(make_frame([obj("plane", 7, camera_plane(2.0, x0=0.0))]))
    assert isinstance(res, RenderResult)
    assert res.rgb.shape == (H, W, 3) and res.rgb.dtype == np.uint8
    assert res.depth.shape == (H, W) and res.depth.dtype == np.float32
    assert res.instance.shape == (H, W) and res.instance.dtype == np.int32
    # x >= 0 is the plane: columns u >= cx; the rest is empty (NaN depth, id 0, black).
    u = np.arange(W)
    hit = u >= K.cx
    assert np.all(res.instance[:, hit] == 7) and np.all(res.instance[:, ~hit] == 0)
    assert np.all(np.isnan(res.depth[:, ~hit])) and np.all(res.rgb[:, ~hit] == 0)
    assert np.all(res.rgb[:, hit].max(axis=-1) > 0)
    assert renderer.platform in render.PLATFORMS and isinstance(renderer.gl_renderer, str)
    assert renderer.gl_renderer


def test_plane_depth_is_planar_z_to_1mm(renderer: Renderer) -> None:
    # A fronto-parallel plane: depth is z everywhere (the ray length would grow towards the corners).
    res = renderer.render(make_frame([obj("wall", 1, camera_plane(2.5))]))
    assert np.all(np.isfinite(res.depth))
    np.testing.assert_allclose(res.depth, 2.5, atol=1e-3)
    assert np.max(np.abs(res.depth - 2.5)) < 1e-5  # float32 exact, not z-buffer quantised


def test_slanted_plane_depth_matches_ray_intersection(renderer: Renderer) -> None:
    # z = 2 + 0.6 x: the depth at pixel (c, r) is where the ray through the pixel CENTRE (c, r)
    # meets the plane; half a pixel of convention error would be ~1 cm off here.
    a, b = 2.0, 0.6
    res = renderer.render(make_frame([obj("slanted", 3, camera_plane(a, slope_x=b))]))
    dx, _ = ray_dirs(K)
    expected = a / (1.0 - b * dx)
    assert np.all(res.instance == 3)
    np.testing.assert_allclose(res.depth, expected, atol=1e-3)
    assert np.max(np.abs(res.depth - expected)) < 1e-4


def test_point_projects_onto_its_rendered_pixel(renderer: Renderer) -> None:
    # Squares 0.7 px wide centred on the projections (u, v) of known 3D points, each within
    # 0.3 px of a pixel centre, light exactly the pixel floor(u + 0.5), floor(v + 0.5). With
    # pixel centres at +0.5 (pyrender's own convention) the negative offsets would light the
    # pixel before.
    z = 3.0
    objects, expected = [], {}
    offsets = [(-0.3, -0.3), (0.3, 0.25), (-0.25, 0.3), (0.3, -0.3), (0.0, 0.0)]
    for i, ((c, r), (du, dv)) in enumerate(zip([(5, 5), (20, 11), (40, 30), (58, 42), (33, 24)], offsets)):
        u, v = c + du, r + dv
        p = np.array([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z])
        np.testing.assert_allclose(project(p, K), [u, v], atol=1e-9)
        hw = 0.35 * z / K.fx  # half-width in metres of 0.35 px
        hh = 0.35 * z / K.fy
        objects.append(obj(f"dot{i}", 10 + i, camera_plane(z, p[0] - hw, p[0] + hw, p[1] - hh, p[1] + hh)))
        expected[10 + i] = (int(np.floor(v + 0.5)), int(np.floor(u + 0.5)))
    res = renderer.render(make_frame(objects))
    for iid, (r, c) in expected.items():
        rows, cols = np.nonzero(res.instance == iid)
        assert list(zip(rows.tolist(), cols.tolist())) == [(r, c)], f"id {iid}: pixels {rows}, {cols}"
        assert abs(res.depth[r, c] - z) < 1e-4
        assert res.rgb[r, c].max() > 0  # the colour pass draws the same pixel


@pytest.mark.parametrize("ids", [(1, 255, 256, 257, 65535, 65536, 2**24 - 1, 123457)])
def test_instance_ids_decode_exactly(renderer: Renderer, ids: tuple[int, ...]) -> None:
    # One vertical strip per id, at different depths; every id comes back bit-exact.
    edges = np.linspace(-0.6, 0.6, len(ids) + 1)
    objects = [obj(f"strip{i}", iid, camera_plane(1.5 + 0.1 * i, edges[i], edges[i + 1], -1.0, 1.0))
               for i, iid in enumerate(ids)]
    res = renderer.render(make_frame(objects))
    assert set(np.unique(res.instance).tolist()) <= {0, *ids}
    for i, iid in enumerate(ids):
        xc = 0.5 * (edges[i] + edges[i + 1])
        z = 1.5 + 0.1 * i
        c, r = (int(np.floor(x + 0.5)) for x in project(np.array([xc, 0.0, z]), K))
        assert res.instance[r, c] == iid
        assert abs(res.depth[r, c] - z) < 1e-4


def test_nearest_surface_wins_whatever_the_order(renderer: Renderer) -> None:
    near = obj("near", 2, camera_plane(1.0, -0.2, 0.2, -0.2, 0.2, color=(255, 0, 0)))
    far = obj("far", 5, camera_plane(3.0, color=(0, 0, 255)))
    a = renderer.render(make_frame([near, far]))
    b = renderer.render(make_frame([far, near]))
    np.testing.assert_array_equal(a.instance, b.instance)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    c, r = (int(np.floor(x + 0.5)) for x in project(np.array([0.0, 0.0, 1.0]), K))
    assert a.instance[r, c] == 2 and abs(a.depth[r, c] - 1.0) < 1e-5
    assert a.rgb[r, c, 0] > 100 and a.rgb[r, c, 2] < 20  # red in front
    assert a.instance[0, 0] == 5 and abs(a.depth[0, 0] - 3.0) < 1e-4
    assert a.rgb[0, 0, 2] > 100 and a.rgb[0, 0, 0] < 20


def test_colour_and_labels_cover_the_same_pixels(renderer: Renderer) -> None:
    # Boxes and a sphere under full ambient light: every covered pixel is coloured, every
    # empty one black, and ids and depth agree pixel for pixel with the colour (one pass).
    rng = np.random.default_rng(2)
    objects = []
    for i in range(6):
        m = trimesh.creation.box(extents=rng.uniform(0.2, 0.5, 3)) if i % 2 else \
            trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.1, 0.3))
        m.apply_translation([rng.uniform(-0.8, 0.8), rng.uniform(-0.5, 0.5), rng.uniform(2.0, 4.0)])
        m.visual.face_colors = np.array([*rng.integers(60, 255, 3), 255], dtype=np.uint8)
        objects.append(obj(f"o{i}", i + 1, m))
    res = renderer.render(make_frame(objects))
    covered = res.rgb.max(axis=-1) > 0
    assert covered.sum() > 200
    mismatch = covered != (res.instance > 0)
    assert mismatch.sum() == 0, f"{mismatch.sum()} pixels differ between colour and ids"
    np.testing.assert_array_equal(np.isnan(res.depth), res.instance == 0)


def test_closed_box_depth_and_culling(renderer: Renderer) -> None:
    # A cube seen from the front: only its front face (z = 2.9) is visible; a room-like inverted
    # box around the camera shows its far wall.
    cube = trimesh.creation.box(extents=(0.4, 0.4, 0.2))
    cube.apply_translation([0.0, 0.0, 3.0])
    room = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    room.invert()  # faces point inwards
    res = renderer.render(make_frame([obj("cube", 4, cube), obj("room", 9, room, category="structure")]))
    c, r = (int(np.floor(x + 0.5)) for x in project(np.array([0.0, 0.0, 3.0]), K))
    assert res.instance[r, c] == 4
    assert abs(res.depth[r, c] - 2.9) < 1e-4
    assert res.instance[0, 0] == 9 and abs(res.depth[0, 0] - 5.0) < 1e-4


def test_world_pose_and_lighting(renderer: Renderer) -> None:
    # A camera placed in a z-up world looking at a floor-standing box: the box's front face
    # lands where the analytic projection says, and directional/point/spot lights render.
    pose = look_at(np.array([0.0, -4.0, 1.5]), np.array([0.0, 0.0, 1.0]))
    box = trimesh.creation.box(extents=(1.0, 1.0, 2.0))
    box.apply_translation([0.0, 0.0, 1.0])
    box.visual.face_colors = np.array([180, 180, 180, 255], dtype=np.uint8)
    lights = (Light("directional", np.zeros(3), np.array([0.0, 1.0, -1.0]), (1.0, 1.0, 1.0), 3.0),
              Light("point", np.array([0.0, -2.0, 2.5]), np.zeros(3), (1.0, 0.9, 0.8), 4.0),
              Light("spot", np.array([1.0, -2.0, 2.5]), np.array([-0.3, 1.0, -0.5]), (1.0, 1.0, 1.0), 4.0))
    frame = make_frame([obj("box", 6, box)], pose=pose, ambient=0.1, lights=lights)
    res = renderer.render(frame)
    front = world_to_camera(np.array([0.0, -0.5, 1.0]), pose)  # centre of the face towards the camera
    c, r = (int(np.floor(x + 0.5)) for x in project(front, K))
    assert res.instance[r, c] == 6
    # Planar depth of pixel (c, r): the ray through its centre meets the face's plane y = -0.5.
    ray = pose[:3, :3] @ np.array([(c - K.cx) / K.fx, (r - K.cy) / K.fy, 1.0])
    t = (-0.5 - pose[1, 3]) / ray[1]
    assert abs(res.depth[r, c] - t) < 1e-4
    dark = renderer.render(dataclasses.replace(frame, lights=(), ambient=0.05))
    assert int(res.rgb[r, c].sum()) > int(dark.rgb[r, c].sum())
    with pytest.raises(ValueError, match="light kind"):
        renderer.render(dataclasses.replace(frame, lights=(Light("laser", np.zeros(3), np.zeros(3),
                                                                   (1, 1, 1), 1.0),)))


def lit_plane_frame(color: tuple[int, int, int], roughness: float, metallic: float) -> Frame:
    """A 3 m x 2 m plane 2 m in front of the camera (filling the view), an oblique key light,
    a point light between camera and plane, some ambient."""
    plane = obj("plane", 1, camera_plane(2.0, -1.5, 1.5, -1.0, 1.0, color=color), roughness=roughness,
                metallic=metallic)
    lights = (Light("directional", np.zeros(3), np.array([0.4, -0.3, 1.0]), (1.0, 0.95, 0.9), 2.5),
              Light("point", np.array([0.5, -0.3, 1.2]), np.zeros(3), (0.9, 0.9, 1.0), 1.5))
    return make_frame([plane], ambient=0.15, lights=lights)


@pytest.mark.parametrize("shading", ["fragment", "vertex"])
@pytest.mark.parametrize("material", [(0.8, 0.0), (0.3, 0.0), (0.5, 0.7)])
def test_shading_matches_the_model(renderer: Renderer, fragment_renderer: Renderer, shading: str,
                                   material: tuple[float, float]) -> None:
    # Every pixel of a lit plane against the NumPy model of the shader at its pixel centre's surface
    # point: lit per pixel, within 1 level (float32, the framebuffer's sRGB encoding) everywhere; lit
    # at the vertices and interpolated over the 0.4 m tessellation, within a few levels.
    color = (200, 150, 100)
    frame = lit_plane_frame(color, *material)
    r = fragment_renderer if shading == "fragment" else renderer
    res = r.render(frame)
    dx, dy = ray_dirs(K)
    points = np.stack([2.0 * dx, 2.0 * dy, np.full_like(dx, 2.0)], axis=-1).reshape(-1, 3)
    expected = reference_rgb(points, np.array([0.0, 0.0, -1.0]), color, *material, frame.lights, frame.ambient,
                             frame_exposure(frame), render.MAX_SHININESS[shading]).reshape(H, W, 3)
    err = np.abs(res.rgb.astype(int) - expected)
    assert np.all(res.instance == 1)
    assert len(np.unique(expected[..., 0])) > 10  # the light varies across the plane
    if shading == "fragment":
        assert err.max() <= 1, err.max()
    else:
        # Highlights (narrow lobes, metals) suffer most from interpolation between vertices.
        assert err.max() <= 24 and err.mean() < 2.0 and np.percentile(err, 99) <= 12, (err.max(), err.mean())


def test_vertex_lighting_follows_point_light_falloff_on_big_triangles(renderer: Renderer,
                                                                      fragment_renderer: Renderer) -> None:
    # A 6 m x 4 m wall of two triangles 1 m away, a point light 0.5 m in front of it: lit only at its
    # 4 corners the wall would be dark everywhere; tessellated, vertex lighting shows the hotspot as
    # per-pixel lighting does. The split wall stays watertight: every pixel is the wall, depth exact.
    wall = obj("wall", 3, camera_plane(1.0, -3.0, 3.0, -2.0, 2.0), category="structure")
    frame = make_frame([wall], ambient=0.05, persons=(person_at(np.array([0.0, 0.0, 1.0])),),
                       lights=(Light("point", np.array([0.1, 0.05, 0.5]), np.zeros(3), (1.0, 1.0, 1.0), 1.0),))
    vert, frag = renderer.render(frame), fragment_renderer.render(frame)
    np.testing.assert_array_equal(vert.instance, np.full((H, W), 3))
    np.testing.assert_array_equal(vert.depth, frag.depth)
    assert np.max(np.abs(vert.depth - 1.0)) < 1e-6
    err = np.abs(vert.rgb.astype(int) - frag.rgb.astype(int))
    assert err.max() <= 16 and err.mean() < 5.0, (err.max(), err.mean())  # (untessellated: 186, 141)
    luma = frag.rgb.astype(float).mean(axis=-1)
    assert luma.max() - luma.min() > 80  # a real hotspot


def test_tessellation_is_watertight_and_keeps_orientation() -> None:
    # Two triangles sharing a 2 m edge, one far larger than the other (different subdivision levels):
    # both cut the shared edge at bit-identical points; the pieces cover exactly the original area,
    # all facing the original way; the crease-free normal stays the face's.
    v = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 0.1, 0.0], [1.3, -3.1, 0.0]])
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [1, 0, 3]], process=False)
    mesh.visual.face_colors = np.array([100, 120, 140, 255], dtype=np.uint8)
    data = render._prepare([obj("m", 1, mesh)], max_edge=0.4)
    tri = data.positions[data.indices.reshape(-1, 3).astype(int)]  # (T, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(cross[:, 2] >= 0.0)  # counter-clockwise (seen from +z) or degenerate
    np.testing.assert_allclose(cross[:, 2].sum() / 2, 0.5 * 2.0 * 0.1 + 0.5 * 2.0 * 3.1, rtol=1e-12)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1)
    assert edges[cross[:, 2] > 0].max() <= 2 * 0.4  # (snapping to a shorter edge's cuts can stretch)
    on_edge = data.positions[(data.positions[:, 1] == 0.0)]
    above = {tuple(p) for t, c in zip(tri, cross) if c[2] > 0 and t[:, 1].max() > 0 for p in t if p[1] == 0.0}
    below = {tuple(p) for t, c in zip(tri, cross) if c[2] > 0 and t[:, 1].min() < 0 for p in t if p[1] == 0.0}
    assert above == below and len(above) == 6  # 0, 0.4, ..., 2.0 m on both sides, bit for bit
    assert {tuple(p) for p in on_edge} == above
    np.testing.assert_allclose(data.normals, np.tile([0.0, 0.0, 1.0], (len(data.normals), 1)), atol=1e-6)
    assert sum(data.sizes) == len(data.positions)


def test_exposure_meters_the_faces() -> None:
    # One person's eye 3 m ahead, a white point light 1 m ahead (between camera and face, so it
    # lights the camera-facing side fully): metered light = ambient + I / pi / d**2; a directional
    # light from behind the face adds nothing. Exposure = key / (ref**(1 - a) * M**a).
    eye = np.array([0.0, 0.0, 3.0])
    lights = (Light("point", np.array([0.0, 0.0, 1.0]), np.zeros(3), (1.0, 1.0, 1.0), 8.0),
              Light("directional", np.zeros(3), np.array([0.0, 0.0, -1.0]), (1.0, 1.0, 1.0), 5.0))
    frame = make_frame([], ambient=0.2, lights=lights, persons=(person_at(eye),))
    m = 0.2 + 8.0 / np.pi / 4.0
    a = render.EXPOSURE_ADAPTATION
    expected = render.EXPOSURE_KEY / (render.EXPOSURE_REFERENCE ** (1 - a) * m**a)
    assert frame_exposure(frame) == pytest.approx(expected, rel=1e-12)
    # Without people the meter reads 3 m ahead on the optical axis: the same point here.
    assert frame_exposure(dataclasses.replace(frame, persons=())) == pytest.approx(expected, rel=1e-12)
    # Brighter light: lower exposure, yet a brighter image (the adaptation is partial).
    dim, bright = (make_frame([obj("wall", 1, camera_plane(2.0))], ambient=x) for x in (0.1, 0.4))
    assert frame_exposure(bright) < frame_exposure(dim)
    assert frame_exposure(bright) * 0.4 > frame_exposure(dim) * 0.1
    lo, hi = render.EXPOSURE_RANGE
    assert frame_exposure(make_frame([], ambient=0.0)) == hi
    assert frame_exposure(make_frame([], ambient=1e6)) == lo


def test_tone_curve_and_srgb() -> None:
    # The tone curve rises from 0 and rolls off, reaching 1 only at about 7.2; the sRGB transfer
    # functions invert each other and match the standard's break point.
    x = np.linspace(0.0, 7.2, 1441)
    y = tone_map(x)
    assert y[0] == 0.0 and np.all(np.diff(y) > 0) and y[-1] < 1.0
    assert tone_map(7.3) == 1.0 and tone_map(100.0) == 1.0
    assert tone_map(1.0) == pytest.approx(0.8038, abs=1e-4)
    c = np.linspace(0.0, 1.0, 1001)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(c)), c, atol=1e-12)
    assert srgb_to_linear(0.5) == pytest.approx(0.21404, abs=1e-5)
    assert linear_to_srgb(0.0031308) == pytest.approx(0.04045, abs=1e-5)


def test_bad_renderer_arguments(renderer: Renderer) -> None:
    with pytest.raises(ValueError, match="unknown shading 'pbr'; valid: vertex, fragment"):
        Renderer(8, 8, shading="pbr")
    many = tuple(Light("point", np.array([0.0, 0.0, 1.0]), np.zeros(3), (1.0, 1.0, 1.0), 1.0)
                 for _ in range(render.MAX_LIGHTS + 1))
    with pytest.raises(ValueError, match="at most 16"):
        renderer.render(make_frame([obj("wall", 1, camera_plane(2.0))], lights=many))


def test_cache_follows_content(renderer: Renderer) -> None:
    # Frames A, B, A: the repeated frame renders identically, and moving an object (same name)
    # moves it in the render: the cache keys on content, never on names.
    red = (255, 0, 0)
    base = [obj("wall", 1, camera_plane(4.0)),
            obj("block", 2, camera_plane(2.0, -0.3, 0.0, -0.3, 0.3, color=red))]
    moved = [base[0], obj("block", 2, camera_plane(2.0, 0.0, 0.3, -0.3, 0.3, color=red))]
    a1 = renderer.render(make_frame(base))
    b = renderer.render(make_frame(moved))
    a2 = renderer.render(make_frame(base))
    np.testing.assert_array_equal(a1.rgb, a2.rgb)
    np.testing.assert_array_equal(a1.instance, a2.instance)
    np.testing.assert_array_equal(a1.depth, a2.depth)
    left = (project(np.array([-0.15, 0.0, 2.0]), K) + 0.5).astype(int)
    right = (project(np.array([0.15, 0.0, 2.0]), K) + 0.5).astype(int)
    assert a1.instance[left[1], left[0]] == 2 and a1.instance[right[1], right[0]] == 1
    assert b.instance[left[1], left[0]] == 1 and b.instance[right[1], right[0]] == 2
    assert a1.rgb[left[1], left[0], 1] < 20 and b.rgb[left[1], left[0], 1] > 100  # the colour moved too
    # Two objects with identical content are both drawn (same geometry, different ids: one wins).
    twin = renderer.render(make_frame([base[1], obj("twin", 3, base[1].mesh)]))
    assert set(np.unique(twin.instance).tolist()) - {0} in ({2}, {3})


def test_cached_meshes_seen_from_another_camera(renderer: Renderer) -> None:
    # Merged meshes are sorted nearest-first for the camera that first saw them; reused from
    # another viewpoint (a cache hit) they must still render exactly what a fresh renderer does.
    rng = np.random.default_rng(4)
    objects = []
    for i in range(5):
        m = trimesh.creation.box(extents=rng.uniform(0.3, 0.6, 3))
        m.apply_translation([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(0.3, 1.0)])
        m.visual.face_colors = np.array([*rng.integers(60, 255, 3), 255], dtype=np.uint8)
        objects.append(obj(f"b{i}", i + 1, m, category="furniture" if i % 2 else "object"))
    floor = quad(np.array([[-5.0, -5.0, 0.0], [5.0, -5.0, 0.0], [5.0, 5.0, 0.0], [-5.0, 5.0, 0.0]]))
    objects.append(obj("floor", 9, floor, category="structure"))
    lights = (Light("directional", np.zeros(3), np.array([0.2, 0.5, -1.0]), (1.0, 1.0, 1.0), 3.0),)
    view_a = make_frame(objects, pose=look_at(np.array([0.0, -4.0, 2.0]), np.zeros(3)), ambient=0.3,
                        lights=lights)
    view_b = make_frame(objects, pose=look_at(np.array([3.0, 3.0, 2.5]), np.zeros(3)), ambient=0.3,
                        lights=lights)
    renderer.render(view_a)
    reused = renderer.render(view_b)
    with Renderer(W, H) as fresh:
        expected = fresh.render(view_b)
    np.testing.assert_array_equal(reused.instance, expected.instance)
    np.testing.assert_array_equal(reused.depth, expected.depth)
    np.testing.assert_array_equal(reused.rgb, expected.rgb)
    assert len(set(np.unique(reused.instance).tolist())) >= 4


def test_antialias_blends_edges_but_not_labels(renderer: Renderer) -> None:
    # A white square on black, edges off the pixel grid: with 4x multisampling (EGL or OSMesa) the
    # colour has intermediate edge values; ids and depth are the same as without it.
    frame = make_frame([obj("sq", 5, camera_plane(2.0, -0.31, 0.27, -0.23, 0.19, color=(255, 255, 255)))])
    sharp = renderer.render(frame)
    with Renderer(W, H, antialias=True) as r:
        smooth = r.render(frame)
    np.testing.assert_array_equal(smooth.instance, sharp.instance)
    np.testing.assert_array_equal(smooth.depth, sharp.depth)
    levels = np.unique(sharp.rgb[..., 0])
    assert len(levels) == 2  # aliased: background and the square only
    assert len(np.unique(smooth.rgb[..., 0])) > 2  # partly covered edge pixels


def test_bare_render_and_empty_frame(renderer: Renderer) -> None:
    frame = make_frame([obj("wall", 1, camera_plane(2.0))])
    assert renderer.render_bare(frame) is None
    empty = renderer.render(make_frame([]))
    assert np.all(empty.instance == 0) and np.all(np.isnan(empty.depth)) and np.all(empty.rgb == 0)


def test_bad_frames_raise(renderer: Renderer) -> None:
    big = Intrinsics(50.0, 50.0, 40.0, 30.0, 80, 60)
    with pytest.raises(ValueError, match="renderer is 64x48"):
        renderer.render(make_frame([], intr=big))
    for bad in (0, 2**24):
        with pytest.raises(ValueError, match="instance_id"):
            renderer.render(make_frame([obj("x", bad, camera_plane(2.0))]))
    with pytest.raises(ValueError, match="share instance_id 4"):
        renderer.render(make_frame([obj("a", 4, camera_plane(2.0)), obj("b", 4, camera_plane(3.0))]))
    with pytest.raises(ValueError, match="positive"):
        Renderer(0, 10)


def test_closed_renderer_refuses_and_others_live_on(renderer: Renderer) -> None:
    # Closing a second Renderer must not end the first one's context (pyrender's EGL clean-up
    # would terminate the display all contexts of the process share).
    r = Renderer(8, 8)
    r.close()
    r.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        r.render(make_frame([], intr=Intrinsics(5.0, 5.0, 3.5, 3.5, 8, 8)))
    res = renderer.render(make_frame([obj("wall", 1, camera_plane(2.0))]))
    assert np.all(res.instance == 1)


def platform_test_frame() -> Frame:
    """A lit scene of spheres in front of a wall (shared with the cross-platform subprocess)."""
    rng = np.random.default_rng(2)
    objects = [obj("wall", 1, camera_plane(4.0))]
    for i in range(4):
        m = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
        m.apply_translation([rng.uniform(-0.8, 0.8), rng.uniform(-0.5, 0.5), rng.uniform(2.0, 3.5)])
        m.visual.face_colors = np.array([*rng.integers(60, 255, 3), 255], dtype=np.uint8)
        objects.append(obj(f"o{i}", i + 2, m))
    lights = (Light("point", np.array([0.5, -0.5, 0.5]), np.zeros(3), (1.0, 1.0, 1.0), 3.0),)
    return make_frame(objects, ambient=0.2, lights=lights)


_PLATFORM_SCRIPT = """
import sys
import numpy as np
from synthgaze.render import Renderer
from tests.synthgaze.test_render import W, H, platform_test_frame
out = {}
for shading in ("vertex", "fragment"):
    with Renderer(W, H, platform=sys.argv[1], shading=shading) as r:
        res = r.render(platform_test_frame())
    out.update({f"{shading}_rgb": res.rgb, f"{shading}_depth": res.depth, f"{shading}_instance": res.instance})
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
    import os
    import subprocess
    import sys
    from pathlib import Path

    platform = renderer.platform if which == "same" else ("osmesa" if renderer.platform == "egl" else "egl")
    if render._probe(platform) is not None:
        pytest.skip(f"{platform} is not available here: {render._probe(platform)}")
    out = tmp_path / "other.npz"
    root = Path(__file__).resolve().parents[2]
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
    monkeypatch.setattr(render, "_probe", lambda name: pytest.fail("must not probe"))
    assert select_platform() == "osmesa"
    assert select_platform("auto") == "osmesa"
    # With OpenGL already loaded, switching platform is refused with a clear message.
    monkeypatch.setattr(render, "_opengl_loaded", lambda: True)
    with pytest.raises(RenderBackendError, match="already loaded"):
        select_platform("egl")


def test_select_platform_auto_and_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(render, "_opengl_loaded", lambda: False)
    tried = []

    def fake_probe(name: str) -> str | None:
        tried.append(name)
        return None if name == "osmesa" else "EGL: no display"

    monkeypatch.setattr(render, "_probe", fake_probe)
    monkeypatch.setenv(render.PLATFORM_ENV, "auto")
    assert select_platform() == "osmesa" and tried == ["egl", "osmesa"]
    import os

    assert os.environ["PYOPENGL_PLATFORM"] == "osmesa"
    monkeypatch.delenv("PYOPENGL_PLATFORM")
    monkeypatch.setattr(render, "_probe", lambda name: f"{name} broken")
    with pytest.raises(RenderBackendError) as err:
        select_platform()
    msg = str(err.value)
    assert "egl: egl broken" in msg and "osmesa: osmesa broken" in msg
    assert "libegl1" in msg and "libosmesa6" in msg and "\n" not in msg
    monkeypatch.setenv(render.PLATFORM_ENV, "glx")
    with pytest.raises(ValueError, match="SYNTHGAZE_GL"):
        select_platform()


def test_probe_runs_a_real_context() -> None:
    # The subprocess probe of the platform this process uses succeeds (cached afterwards).
    name = select_platform()
    render._probe_results.pop(name, None)
    assert render._probe(name) is None
    assert render._probe_results[name] is None


def test_texture_and_vertex_colours(renderer: Renderer) -> None:
    # A quad textured with a 4x4 image (quadrants red, green / blue, white) shows the four colours in its
    # four quadrants; a vertex-coloured quad beside it shows its colour; neither is merged wrongly.
    from PIL import Image

    tex = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], dtype=np.uint8)
    tex = np.kron(tex, np.ones((2, 2, 1), dtype=np.uint8))  # 2x2 texels per quadrant: filtering keeps them
    m = camera_plane(2.0, -0.8, 0.0, -0.5, 0.5)
    # Corners (x0,y0), (x0,y1), (x1,y1), (x1,y0); image row 0 is the top (v = 1), y grows downwards.
    uv = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    vc = camera_plane(2.0, 0.1, 0.6, -0.5, 0.5)
    vc.visual = trimesh.visual.ColorVisuals(vc, vertex_colors=np.tile([255, 255, 0, 255], (4, 1)))
    res = renderer.render(make_frame([obj("tex", 1, m), obj("vc", 2, vc)]))

    def px(x: float, y: float) -> np.ndarray:
        c, r = (int(np.floor(t + 0.5)) for t in project(np.array([x, y, 2.0]), K))
        return res.rgb[r, c].astype(int)

    for (x, y), rgb in (((-0.6, -0.25), (1, 0, 0)), ((-0.2, -0.25), (0, 1, 0)), ((-0.6, 0.25), (0, 0, 1)),
                        ((-0.2, 0.25), (1, 1, 1)), ((0.35, 0.0), (1, 1, 0))):
        got = px(x, y)
        assert np.all((got > 150) == np.array(rgb, bool)), (x, y, got)
        assert np.all((got < 40) == ~np.array(rgb, bool)), (x, y, got)
