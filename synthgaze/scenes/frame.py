"""Plain-data description of one frame: what the sampler builds, the renderer draws and returns.

Nothing here imports a renderer (:class:`RenderResult` is the renderer's output container,
kept here so that the labels and the writer can use it without loading OpenGL). World
frame: metres, z up, floor at z = 0 (internal only: every label that leaves the generator
is in the OpenCV camera frame, see :mod:`gfie.camera`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from gfie.camera import Intrinsics

if TYPE_CHECKING:  # (a type only: processes that never build a mesh skip trimesh's 1 s import)
    import trimesh


CATEGORIES = ("structure", "furniture", "object", "person")


@dataclass(frozen=True)
class SceneObject:
    """One rigid mesh of the scene.

    name: unique within the frame, e.g. ``"desk_0"``, ``"person0/head"``.
    instance_id: > 0, unique within the frame (0 means "nothing" in instance maps).
    category: one of :data:`CATEGORIES`.
    mesh: world coordinates, metres; ``mesh.visual`` carries the colours (face or vertex
        colours, or a texture with UVs), drawn as is by the renderer.
    person_index: index into ``Frame.persons`` for body parts, -1 for everything else.
    part: body-part name for person meshes (``"head"``, ``"torso"``, ...), "" otherwise.
    target_candidate: the sampler may pick gaze targets on this object.
    roughness, metallic: PBR material parameters.
    """

    name: str
    instance_id: int
    category: str
    mesh: trimesh.Trimesh
    person_index: int = -1
    part: str = ""
    target_candidate: bool = False
    roughness: float = 0.8
    metallic: float = 0.0


@dataclass(frozen=True)
class Light:
    """kind: "directional" | "point" | "spot"; position/direction (3,) world metres;
    color (3,) linear RGB in [0, 1]; intensity: W/m^2 (directional) or candela-ish (point/spot)
    as pyrender interprets it."""

    kind: str
    position: np.ndarray
    direction: np.ndarray
    color: tuple[float, float, float]
    intensity: float


@dataclass(frozen=True)
class Camera:
    """intrinsics: pixels; world_from_cam: (4, 4) OpenCV-convention camera-to-world pose;
    znear/zfar: metres, the renderer's clip planes."""

    intrinsics: Intrinsics
    world_from_cam: np.ndarray
    znear: float = 0.05
    zfar: float = 20.0


@dataclass(frozen=True)
class Person:
    """One mannequin's state, all positions in world coordinates (metres).

    person_id: identity, stable across frames and never shared between splits.
    joints: (17, 3) float64, COCO-17 order (:data:`gfie.skeleton.COCO17`).
    eye: (3,) midpoint between the two eyes, on the face surface (as GFIE annotates it).
    gaze: (3,) unit vector from ``eye`` towards ``target``.
    target: (3,) the looked-at point, on the surface of ``target_object``.
    target_object: ``SceneObject.name`` of the looked-at object (or wall).
    head_points: (K, 3) points on the head surface; their projection bounds the head box.
    face_points: (M, 3) points on the face (eyes, nose, mouth region); bound the face region.
    activity: what the arms do, e.g. "pointing", "reaching", "holding", "typing", "idle".
    factors: every randomised factor level of this person (body size, head-eye ratio,
        colours, ...), JSON-serialisable.
    """

    person_id: int
    joints: np.ndarray
    eye: np.ndarray
    gaze: np.ndarray
    target: np.ndarray
    target_object: str
    head_points: np.ndarray
    face_points: np.ndarray
    activity: str
    factors: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Frame:
    """Everything needed to render and label one frame.

    index: global frame index (0-based) in the run; seed: the master seed.
    split / scene_id / frame_id: where the frame lands in the GFIE layout.
    scene_family: name of the scene spec it was drawn from.
    factors: every randomised frame-level factor (lighting, camera height/tilt/distance,
        room size, attempt count, ...), JSON-serialisable.
    """

    index: int
    seed: int
    split: str
    scene_id: int
    frame_id: int
    scene_family: str
    camera: Camera
    objects: tuple[SceneObject, ...]
    lights: tuple[Light, ...]
    persons: tuple[Person, ...]
    ambient: float = 0.25
    factors: dict[str, Any] = field(default_factory=dict)

    def object_by_name(self, name: str) -> SceneObject:
        """The object called ``name``; KeyError if there is none."""
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)


@dataclass(frozen=True)
class RenderResult:
    """One rendered frame (what :meth:`synthgaze.render.Renderer.render` returns).

    rgb: (H, W, 3) uint8, sRGB colour.
    depth: (H, W) float32 metres, planar z (OpenCV camera frame) of the surface at each
        pixel centre, NaN where nothing was hit.
    instance: (H, W) int32, ``SceneObject.instance_id`` of that surface, 0 = nothing.
    """

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
