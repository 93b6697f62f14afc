"""Behaviour: the eyes hit the target, the head-eye split, torso follow, IK and arm activities."""

from __future__ import annotations

import numpy as np
import pytest

from synthgaze.people import behaviour, kinematics
from synthgaze.people.bodies import mannequin_for
from synthgaze.people.mannequin import Mannequin

J = kinematics.JOINT_INDEX


@pytest.fixture(scope="module")
def model() -> Mannequin:
    return mannequin_for(0, 6)


def _standing(model: Mannequin, yaw: float = 0.0, seed: int = 0) -> kinematics.Pose:
    return behaviour.standing_pose(model, np.array([0.0, 0.0]), yaw, np.random.default_rng(seed))[0]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def test_eyes_point_exactly_at_the_target(model: Mannequin) -> None:
    rng = np.random.default_rng(0)
    for i in range(40):
        pose = _standing(model, float(rng.uniform(-np.pi, np.pi)), i)
        target = np.array([*rng.uniform(-3, 3, 2), rng.uniform(0.2, 2.5)])
        params = behaviour.GazeParams(head_eye_ratio=float(rng.uniform(0.1, 0.95)))
        pose, _ = behaviour.follow_torso(model, pose, target, params)
        res = behaviour.look_at(model, pose, target, params)
        T = res.transforms
        Rh = T[J["head"], :3, :3]
        # each eyeball: head rotation composed with the eye rotation points its pupil axis at the target
        for centre, R_eye in zip(kinematics.eye_centers_world(model, T), res.pose.eye_rotations):
            assert _angle_deg(Rh @ R_eye @ [0.0, 1.0, 0.0], target - centre) < 0.1
        # the gaze label is exactly unit(target - eye) and its line passes through the target
        assert np.allclose(res.gaze, (target - res.eye) / np.linalg.norm(target - res.eye), atol=1e-12)
        t = (target - res.eye) @ res.gaze
        assert np.linalg.norm(res.eye + t * res.gaze - target) < 1e-9
        assert np.allclose(res.eye, kinematics.head_point(T, model.eye_local))


def test_head_takes_its_share_of_a_small_gaze_shift(model: Mannequin) -> None:
    pose = _standing(model)
    for ratio in (0.3, 0.6, 0.9):
        params = behaviour.GazeParams(head_eye_ratio=ratio, eye_limit_deg=40.0)
        for target in ([1.0, 3.0, 1.3], [-0.8, 2.5, 2.0], [0.2, 2.0, 0.9]):
            res = behaviour.look_at(model, pose, np.array(target), params, iterations=6)
            Rc = res.transforms[J["chest"], :3, :3]
            yaw, pitch = np.degrees(kinematics.yaw_pitch_of(Rc.T @ res.gaze))
            assert res.head_yaw_deg == pytest.approx(ratio * yaw, abs=0.3)
            assert res.head_pitch_deg == pytest.approx(ratio * pitch, abs=0.3)
            # the head's actual orientation relative to the chest is Rz(yaw) Rx(pitch)
            Rh = res.transforms[J["head"], :3, :3]
            want = kinematics.yaw_pitch_rotation(np.deg2rad(res.head_yaw_deg), np.deg2rad(res.head_pitch_deg))
            assert np.allclose(Rc.T @ Rh, want, atol=1e-9)
            assert res.within_limits


def test_eyes_stay_within_their_limit(model: Mannequin) -> None:
    pose = _standing(model)
    params = behaviour.GazeParams(head_eye_ratio=0.1, eye_limit_deg=30.0)
    res = behaviour.look_at(model, pose, np.array([-3.0, 1.0, 1.5]), params)  # far to the left
    assert abs(res.eye_yaw_deg) <= 31.0
    assert res.head_yaw_deg > 30.0  # the head turned beyond its 10% share


def test_torso_follows_large_turns(model: Mannequin) -> None:
    pose = _standing(model)
    params = behaviour.GazeParams(head_eye_ratio=0.5, eye_limit_deg=35.0, torso_follow_deg=45.0)
    behind = np.array([0.3, -3.0, 1.5])
    turned, f = behaviour.follow_torso(model, pose, behind, params, "body")
    assert abs(f["torso_turn_deg"]) > 90.0
    res = behaviour.look_at(model, turned, behind, params)
    assert abs(res.head_yaw_deg) <= 45.0 + 2.0 and res.within_limits
    # a fixed seat only twists the spine, at most max_twist_deg; the head cannot make up the rest
    twisted, f = behaviour.follow_torso(model, pose, behind, params, "twist")
    assert twisted.yaw == pose.yaw and abs(f["spine_twist_deg"]) == pytest.approx(params.max_twist_deg)
    assert not behaviour.look_at(model, twisted, behind, params).within_limits
    # a target straight ahead needs no turn
    ahead, f = behaviour.follow_torso(model, pose, np.array([0.0, 3.0, 1.6]), params, "body")
    assert f["torso_turn_deg"] == 0.0 and ahead.yaw == pose.yaw
    _, f = behaviour.follow_torso(model, pose, behind, params, "none")
    assert f["torso_turn_deg"] == 0.0
    with pytest.raises(ValueError, match="mode"):
        behaviour.follow_torso(model, pose, behind, params, "spin")


def test_torso_leans_for_low_targets(model: Mannequin) -> None:
    pose = _standing(model)
    params = behaviour.GazeParams(head_eye_ratio=0.5, eye_limit_deg=30.0, head_pitch_down_deg=40.0)
    _, f = behaviour.follow_torso(model, pose, np.array([0.0, 0.4, 0.1]), params, "body")  # at the feet
    assert f["torso_lean_deg"] > 5.0


def test_two_bone_ik_known_answers() -> None:
    root = np.array([0.0, 0.0, 1.4])
    goal = root + np.array([0.3, 0.2, -0.25])
    mid, end, ok = behaviour.two_bone_ik(root, goal, 0.3, 0.25, pole=np.array([0.0, 0.0, -1.0]))
    assert ok and np.allclose(end, goal)
    assert np.linalg.norm(mid - root) == pytest.approx(0.3) and np.linalg.norm(end - mid) == pytest.approx(
        0.25
    )
    assert (mid - root) @ [0, 0, -1] > (goal - root) @ [0, 0, -1] * 0.3 / np.linalg.norm(
        goal - root
    )  # bends to pole
    far = root + np.array([2.0, 0.0, 0.0])
    mid, end, ok = behaviour.two_bone_ik(root, far, 0.3, 0.25, pole=np.array([0.0, 0.0, -1.0]))
    assert not ok and np.allclose(end, root + [0.55 * (1 - 1e-6), 0, 0])


@pytest.mark.parametrize("side", ["left", "right"])
def test_arm_reaches_its_goal(model: Mannequin, side: str) -> None:
    pose = _standing(model)
    T = kinematics.forward_kinematics(model, pose)
    S = T[J[f"shoulder_{side}"], :3, 3]
    goal = S + np.array([0.1 if side == "right" else -0.1, 0.35, -0.2])
    out, ok = behaviour._set_arm(model, pose, side, goal, np.array([0.0, -0.3, -1.0]))
    assert ok
    T2 = kinematics.forward_kinematics(model, out)
    assert np.allclose(T2[J[f"wrist_{side}"], :3, 3], goal, atol=1e-9)
    elbow = T2[J[f"elbow_{side}"], :3, :3]
    assert np.allclose(elbow @ elbow.T, np.eye(3))


def test_activities(model: Mannequin) -> None:
    rng = np.random.default_rng(3)
    pose = _standing(model)
    target = np.array([1.5, 2.5, 1.2])
    out, info = behaviour.set_arms(model, pose, "pointing", rng, target)
    T = kinematics.forward_kinematics(model, out)
    side = info["active_arm"]
    assert side == "right"  # the target is on the person's right (+x when facing +y)
    S, W = T[J[f"shoulder_{side}"], :3, 3], T[J[f"wrist_{side}"], :3, 3]
    assert _angle_deg(W - S, target - S) < 1.0
    # touching: the hand tip lands next to the target
    near = np.array([0.25, 0.45, 1.1])
    out, info = behaviour.set_arms(model, pose, "touching", rng, near, normal=np.array([0.0, -1.0, 0.0]))
    assert info["reached"]
    T = kinematics.forward_kinematics(model, out)
    W = T[J[f"wrist_{info['active_arm']}"]]
    tip = W[:3, 3] + W[:3, :3] @ [0.0, 0.0, -0.85 * model.lengths["hand"]]
    assert 0.03 < np.linalg.norm(tip - near) < 0.12
    # typing: both wrists on the desk top
    front, into = np.array([0.0, 0.45, 0.74]), np.array([0.0, 1.0, 0.0])
    seated, _ = behaviour.sitting_pose(model, np.array([0.0, 0.0]), 0.0, 0.47, rng)
    out, info = behaviour.set_arms(model, seated, "typing", rng, desk=(front, into, 0.74))
    assert info["reached"] and info["active_arm"] == "both"
    T = kinematics.forward_kinematics(model, out)
    for s in ("left", "right"):
        assert T[J[f"wrist_{s}"], 2, 3] == pytest.approx(0.74 + 0.035, abs=1e-6)
    for variant in behaviour.IDLE_VARIANTS:
        out, info = behaviour.arms_idle(model, pose, variant, rng)
        assert info["arm_variant"] == variant
    with pytest.raises(ValueError, match="activity"):
        behaviour.set_arms(model, pose, "dancing", rng)
    with pytest.raises(ValueError, match="desk"):
        behaviour.set_arms(model, pose, "typing", rng)


def test_postures_touch_floor_and_seat(model: Mannequin) -> None:
    rng = np.random.default_rng(5)
    T = kinematics.forward_kinematics(model, _standing(model))
    assert min(T[J["ankle_left"], 2, 3], T[J["ankle_right"], 2, 3]) == pytest.approx(
        model.lengths["ankle_height"]
    )
    for seat in (0.42, 0.47):
        pose, _ = behaviour.sitting_pose(model, np.array([1.0, 1.0]), 0.4, seat, rng)
        T = kinematics.forward_kinematics(model, pose)
        hips = T[[J["hip_left"], J["hip_right"]], 2, 3]
        assert np.all(np.abs(hips - (seat + 0.9 * model.radii["thigh"])) < 0.03)
        ankles = T[[J["ankle_left"], J["ankle_right"]], 2, 3]
        assert np.all(ankles > model.lengths["ankle_height"] - 0.02) and np.all(ankles < 0.2)
        knees = T[[J["knee_left"], J["knee_right"]], :3, 3]
        facing = np.array([-np.sin(0.4), np.cos(0.4), 0.0])
        assert np.all((knees - pose.root) @ facing > 0.3)  # thighs point forward


def test_gaze_params_validation() -> None:
    with pytest.raises(ValueError, match="head_eye_ratio"):
        behaviour.GazeParams(head_eye_ratio=1.5)
    p = behaviour.draw_gaze_params(np.random.default_rng(0), 0.6, 0.5, 30.0, 40.0)
    assert 0.1 <= p.head_eye_ratio <= 0.95 and p.eye_limit_deg == 30.0
