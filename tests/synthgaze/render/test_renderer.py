"""Known-answer tests of the Renderer: planes at known depth, tiny objects on known pixels, exact
instance ids, colour and labels agreeing, lights, the caches, antialiasing, textures, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from gfie.camera import Intrinsics, look_at, project, world_to_camera
from synthgaze import render
from synthgaze.render import Renderer, RenderResult
from synthgaze.scenes.frame import Light
from tests.synthgaze.render.scenes import H, K, W, camera_plane, make_frame, obj, quad, ray_dirs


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
