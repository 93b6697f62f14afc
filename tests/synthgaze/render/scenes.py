"""Tiny scenes with known answers for the renderer's tests: planes facing the camera, objects,
frames, the shader's lighting model in NumPy. Camera frame = world frame unless a pose is given."""

from __future__ import annotations

import numpy as np
import trimesh

from gfie.camera import Intrinsics
from synthgaze.render import linear_to_srgb, srgb_to_linear, tone_map
from synthgaze.scenes.frame import Camera, Frame, Light, Person, SceneObject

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


def reference_rgb(p: np.ndarray, n: np.ndarray, color: tuple[int, int, int], roughness: float,
                  metallic: float, lights: tuple[Light, ...], ambient: float, exposure: float,
                  max_shininess: float) -> np.ndarray:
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


def lit_plane_frame(color: tuple[int, int, int], roughness: float, metallic: float) -> Frame:
    """A 3 m x 2 m plane 2 m in front of the camera (filling the view), an oblique key light,
    a point light between camera and plane, some ambient."""
    plane = obj("plane", 1, camera_plane(2.0, -1.5, 1.5, -1.0, 1.0, color=color), roughness=roughness,
                metallic=metallic)
    lights = (Light("directional", np.zeros(3), np.array([0.4, -0.3, 1.0]), (1.0, 0.95, 0.9), 2.5),
              Light("point", np.array([0.5, -0.3, 1.2]), np.zeros(3), (0.9, 0.9, 1.0), 1.5))
    return make_frame([plane], ambient=0.15, lights=lights)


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
