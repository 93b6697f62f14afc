"""Where the camera stands: a scene layout's room size and camera placement (height, tilt,
distance and heading towards the persons' area), drawn from its spec so that standing and
seated heads there are in view. World frame: metres, z up (see :mod:`synthgaze.scenes.frame`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfie.camera import Intrinsics, look_at, project, world_to_camera
from synthgaze.scenes.frame import Camera
from synthgaze.scenes.placement import uniform_in
from synthgaze.scenes.spec import SceneSpec


def camera_pose(pos: np.ndarray, yaw: float, tilt: float) -> np.ndarray:
    """(4, 4) OpenCV camera-to-world pose at ``pos``, heading ``yaw``, pitched down by ``tilt`` (radians)."""
    f = np.array([np.sin(yaw), np.cos(yaw), 0.0])
    d = np.cos(tilt) * f + np.array([0.0, 0.0, -np.sin(tilt)])
    return look_at(pos, pos + d)


@dataclass(frozen=True)
class Placement:
    """A layout's room size (W, D, Hc metres) and camera placement, as drawn: height (m), tilt
    (deg, down), distance to the persons' area (m), yaw (rad), gap to the front wall (m), the
    persons' area size (aw, ad metres) and centre (2,), forward plan direction fwd (2,), the
    camera's centre cam (3,), pose (4, 4) and Camera, and the view tries it took."""

    W: float
    D: float
    Hc: float
    height: float
    tilt: float
    dist: float
    yaw: float
    gap: float
    aw: float
    ad: float
    area_center: np.ndarray
    fwd: np.ndarray
    cam: np.ndarray
    pose: np.ndarray
    camera: Camera
    view_tries: int


def place_camera(spec: SceneSpec, rng: np.random.Generator, K: Intrinsics) -> Placement:
    """Draw the room's size and the camera's placement; the tilt and height are redrawn (up to
    30 times, then the tilt is computed) until standing and seated heads in the persons' area
    are in view."""
    room, cs, ps = spec.room, spec.camera, spec.persons
    W, D, Hc = uniform_in(rng, room.width), uniform_in(rng, room.depth), uniform_in(rng, room.height)
    height, tilt = uniform_in(rng, cs.height), uniform_in(rng, cs.tilt_deg)
    dist, yaw, gap = (
        uniform_in(rng, cs.distance),
        np.deg2rad(uniform_in(rng, cs.yaw_deg)),
        uniform_in(rng, cs.wall_gap),
    )
    aw, ad = uniform_in(rng, ps.area_width), uniform_in(rng, ps.area_depth)
    D = max(D, gap + dist * np.cos(yaw) + ad / 2 + 1.0)
    lo, hi = max(0.3, 0.9 - dist * np.sin(yaw)), min(W - 0.3, W - 0.9 - dist * np.sin(yaw))
    if lo > hi:
        yaw, lo, hi = 0.0, 0.9, W - 0.9
    cam_xy = np.array([rng.uniform(lo, hi), gap])
    fwd = np.array([np.sin(yaw), np.cos(yaw)])
    area_center = cam_xy + dist * fwd
    # tilt/height so that standing and seated heads in the persons' area are in view
    view_tries = 0
    for view_tries in range(1, 31):
        pose = camera_pose(np.array([cam_xy[0], cam_xy[1], height]), yaw, np.deg2rad(tilt))
        probe = np.array([[*area_center, 1.8], [*area_center, 1.05], [*(area_center - fwd * ad / 2), 1.8]])
        uv = project(world_to_camera(probe, pose), K)
        if np.all(np.isfinite(uv)) and np.all((uv[:, 1] > 0.04 * K.height) & (uv[:, 1] < 0.96 * K.height)):
            break
        tilt = uniform_in(rng, cs.tilt_deg)
        if view_tries % 2 == 0:
            height = uniform_in(rng, cs.height)
    else:
        tilt = float(np.clip(np.degrees(np.arctan2(height - 1.4, dist)), *cs.tilt_deg))
        pose = camera_pose(np.array([cam_xy[0], cam_xy[1], height]), yaw, np.deg2rad(tilt))
    cam = np.array([cam_xy[0], cam_xy[1], height])
    zfar = float(np.ceil(np.sqrt(W * W + D * D + Hc * Hc) + 1.0))
    camera = Camera(K, pose, cs.znear, max(zfar, 5.0))
    return Placement(
        W, D, Hc, height, tilt, dist, yaw, gap, aw, ad, area_center, fwd, cam, pose, camera, view_tries
    )
