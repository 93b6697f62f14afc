"""scripts/pose_by_facing.py: the facing angle from exact 3D key points, and the miss causes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "pose_by_facing", Path(__file__).resolve().parents[1] / "scripts" / "pose_by_facing.py")
pbf = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(pbf)


def _person(yaw_deg: float, at=(0.5, 0.0, 3.0)) -> np.ndarray:
    """COCO-17 camera-frame key points (OpenCV: x right, y down, z forward) of a person whose
    body is turned ``yaw_deg`` from facing the camera (about the vertical axis)."""
    k = np.zeros((17, 3))
    # facing the camera: the person's left is the camera's +x
    body = {5: (0.2, -0.5, 0.0), 6: (-0.2, -0.5, 0.0), 11: (0.1, 0.0, 0.0), 12: (-0.1, 0.0, 0.0)}
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    for j, p in body.items():
        k[j] = R @ np.array(p) + at
    return k


@pytest.mark.parametrize("yaw", [0.0, 30.0, -45.0, 90.0, 135.0, 180.0])
def test_facing_angle_known_answers(yaw: float) -> None:
    # the person stands straight ahead of the camera, so the angle is the body's turn
    assert pbf.facing_angle(_person(yaw, at=(0.0, 0.0, 3.0))) == pytest.approx(abs((yaw + 180) % 360 - 180), abs=1e-6)


def test_facing_angle_counts_the_direction_to_the_camera() -> None:
    # not turned, but far to the side of the image: the camera sees the person's side a little
    k = _person(0.0, at=(3.0, 0.0, 3.0))
    assert pbf.facing_angle(k) == pytest.approx(45.0, abs=1e-6)
    # a lean towards the camera hardly changes it
    k2 = k.copy()
    k2[[5, 6], 2] -= 0.1
    assert pbf.facing_angle(k2) == pytest.approx(45.0, abs=1.0)


def test_miss_causes_in_order() -> None:
    base = {"outside": 0, "occluded": 0, "size": 200.0, "angle": 10.0}
    assert pbf.cause({**base, "outside": 3, "occluded": 9}) == "truncated"
    assert pbf.cause({**base, "occluded": 6, "angle": 170.0}) == "occluded"
    assert pbf.cause({**base, "size": 50.0, "angle": 170.0}) == "small"
    assert pbf.cause({**base, "angle": 150.0}) == "facing away"
    assert pbf.cause(base) == "other"
