"""Mannequins: forward kinematics with known answers, left/right, meshes, landmarks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from synthgaze import mannequin as M
from synthgaze.frame import COCO17

J = M.JOINT_INDEX


@pytest.fixture(scope="module")
def model() -> M.Mannequin:
    return M.mannequin_for(0, 3)


def first_hit(triangles: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Nearest intersection of a ray with (T, 3, 3) triangles, by plane intersection and
    barycentric coordinates (independent of the sampler's Moller-Trumbore test)."""
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    denom = n @ direction
    ok = np.abs(denom) > 1e-12
    t = np.full(len(triangles), np.inf)
    t[ok] = np.einsum("ij,ij->i", n[ok], triangles[ok, 0] - origin) / denom[ok]
    p = origin + t[ok, None] * direction
    bary = trimesh.triangles.points_to_barycentric(triangles[ok], p)
    inside = np.zeros(len(triangles), dtype=bool)
    inside[ok] = np.all(bary >= -1e-9, axis=1)
    t[~inside | (t <= 0)] = np.inf
    return origin + t.min() * direction


def _random_pose(model: M.Mannequin, rng: np.random.Generator) -> M.Pose:
    rots = Rotation.random(M.N_JOINTS, random_state=int(rng.integers(1 << 31))).as_matrix()
    return M.Pose(
        rng.uniform(-2, 2, 3),
        float(rng.uniform(-np.pi, np.pi)),
        rots,
        Rotation.random(2, random_state=int(rng.integers(1 << 31))).as_matrix(),
    )


def test_rest_pose_known_heights(model: M.Mannequin) -> None:
    L = model.lengths
    pose = M.Pose.rest(np.array([0.0, 0.0, model.root_height]))
    T = M.forward_kinematics(model, pose)
    z = T[:, 2, 3]
    assert z[J["pelvis"]] == pytest.approx(model.root_height)
    assert z[J["ankle_left"]] == pytest.approx(L["ankle_height"])
    assert z[J["ankle_right"]] == pytest.approx(L["ankle_height"])
    assert z[J["knee_left"]] == pytest.approx(L["ankle_height"] + L["shin"])
    assert z[J["hip_left"]] == pytest.approx(L["ankle_height"] + L["shin"] + L["thigh"])
    assert z[J["shoulder_right"]] == pytest.approx(
        model.root_height + L["spine"] + L["chest"] - L["shoulder_drop"]
    )
    assert z[J["wrist_left"]] == pytest.approx(z[J["shoulder_left"]] - L["upper_arm"] - L["forearm"])
    assert z[J["head"]] == pytest.approx(model.root_height + L["spine"] + L["chest"] + L["neck"])
    # every rest rotation is the identity: frames are world-aligned
    assert np.allclose(T[:, :3, :3], np.eye(3))
    # the body's height is its nominal stature within a few cm (hair on top)
    top = max(v[:, 2].max() for _, v, _, _ in M.posed_parts(model, T, pose.eye_rotations))
    assert model.body.height - 0.02 < top < model.body.height + 0.06


def test_left_is_the_persons_own_left(model: M.Mannequin) -> None:
    for yaw in (0.0, 0.7, np.pi / 2, -2.5):
        pose = M.Pose.rest(np.array([1.0, 2.0, model.root_height]), yaw)
        k = M.coco17(model, M.forward_kinematics(model, pose))
        facing = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        for left, right in (
            ("left_shoulder", "right_shoulder"),
            ("left_hip", "right_hip"),
            ("left_eye", "right_eye"),
            ("left_ear", "right_ear"),
            ("left_ankle", "right_ankle"),
        ):
            d = k[COCO17.index(left)] - k[COCO17.index(right)]
            # facing x (left - right) points up when left is on the person's left
            assert np.cross(facing, d)[2] > 0.05, (yaw, left)
        nose = k[0] - 0.5 * (k[COCO17.index("left_ear")] + k[COCO17.index("right_ear")])
        assert nose @ facing > 0.05  # the nose is in front


def test_bone_lengths_are_preserved_under_any_pose(model: M.Mannequin) -> None:
    rng = np.random.default_rng(0)
    rest = M.forward_kinematics(model, M.Pose.rest(np.zeros(3)))
    rest_k = M.coco17(model, rest)
    pairs = [(c, p) for c, p in enumerate(M.PARENTS) if p >= 0]
    for _ in range(20):
        T = M.forward_kinematics(model, _random_pose(model, rng))
        for c, p in pairs:
            assert np.linalg.norm(T[c, :3, 3] - T[p, :3, 3]) == pytest.approx(
                np.linalg.norm(model.offsets[c])
            )
        assert np.allclose(np.einsum("jab,jcb->jac", T[:, :3, :3], T[:, :3, :3]), np.eye(3), atol=1e-12)
        k = M.coco17(model, T)
        for a, b in ((1, 2), (0, 3), (3, 4)):  # face landmarks ride on the rigid head
            assert np.linalg.norm(k[a] - k[b]) == pytest.approx(np.linalg.norm(rest_k[a] - rest_k[b]))


def test_yaw_rotates_the_whole_body_about_the_root(model: M.Mannequin) -> None:
    rng = np.random.default_rng(1)
    pose = _random_pose(model, rng)
    T0 = M.forward_kinematics(model, M.Pose(pose.root, 0.0, pose.rotations, pose.eye_rotations))
    T1 = M.forward_kinematics(model, M.Pose(pose.root, 0.9, pose.rotations, pose.eye_rotations))
    Rz = M.rot_z(0.9)
    assert np.allclose(T1[:, :3, 3] - pose.root, (T0[:, :3, 3] - pose.root) @ Rz.T)
    assert np.allclose(T1[:, :3, :3], Rz @ T0[:, :3, :3])


def test_chain_transform_matches_full_fk(model: M.Mannequin) -> None:
    pose = _random_pose(model, np.random.default_rng(2))
    T = M.forward_kinematics(model, pose)
    for name in ("pelvis", "head", "wrist_left", "ankle_right", "chest"):
        assert np.allclose(M.chain_transform(model, pose, name), T[J[name]])


def test_elementary_rotations_and_yaw_pitch() -> None:
    assert np.allclose(M.rot_x(np.pi / 2) @ [0, 1, 0], [0, 0, 1])  # Rx(+) tilts forward up
    assert np.allclose(M.rot_x(np.pi / 2) @ [0, 0, -1], [0, 1, 0])  # and swings a hanging limb forward
    assert np.allclose(M.rot_z(np.pi / 2) @ [0, 1, 0], [-1, 0, 0])  # Rz(+) turns to the left (-x)
    for yaw, pitch in ((0.3, -0.2), (-2.0, 0.9), (3.0, -1.2)):
        d = M.yaw_pitch_rotation(yaw, pitch) @ [0.0, 1.0, 0.0]
        assert np.allclose(M.yaw_pitch_of(d), (yaw, pitch))


def test_meshes_are_closed_outward_and_modest(model: M.Mannequin) -> None:
    T = M.forward_kinematics(model, M.Pose.rest(np.zeros(3)))
    parts = M.posed_parts(model, T, np.tile(np.eye(3), (2, 1, 1)))
    assert [p[0] for p in parts] == [name for name, _ in M.PARTS]
    for name, v, f, c in parts:
        assert v.shape[1] == 3 and f.shape[1] == 3 and c.shape == (len(f), 4) and c.dtype == np.uint8
        assert f.min() >= 0 and f.max() < len(v)
        if name != "head":  # the head carries open hair shells
            m = trimesh.Trimesh(v, f, process=False)
            assert m.is_watertight and m.volume > 0, name  # positive volume: faces wound outwards
    assert 1500 < model.n_faces < 4500  # "a few thousand triangles" per person


def test_the_face_shows_eyes_with_dark_pupils_that_turn(model: M.Mannequin) -> None:
    ev, ef, ec = model.eyeball
    dark = ec[:, :3].max(axis=1) < 20
    assert dark.any() and dark.mean() < 0.2
    pupil_local = ev[ef[dark]].mean(axis=(0, 1))
    assert pupil_local[1] > 0.9 * np.linalg.norm(pupil_local)  # the pupil looks along +y at rest
    # turn the left eye 30 degrees to the person's left: its pupil moves there
    R = M.yaw_pitch_rotation(np.deg2rad(30), 0.0)
    T = M.forward_kinematics(model, M.Pose.rest(np.zeros(3)))
    head = M.posed_parts(model, T, np.stack([R, np.eye(3)]))[0]
    assert head[0] == "head"
    n_static = len(model.parts[0].vertices)
    left_eye = head[1][n_static : n_static + len(ev)]
    pupil = left_eye[np.unique(ef[dark])].mean(axis=0) - M.head_point(T, model.eye_centers[0])
    assert np.degrees(np.arctan2(-pupil[0], pupil[1])) == pytest.approx(30.0, abs=2.0)


def test_bridge_is_on_the_face_between_the_eyes(model: M.Mannequin) -> None:
    lm = model.landmarks
    b = model.eye_local
    assert b[0] == 0.0
    assert lm["left_eye"][2] == pytest.approx(b[2]) and lm["left_eye"][0] < 0 < lm["right_eye"][0]
    # on the surface: a ray from the front stops at the bridge (within 2 mm)
    head = model.parts[0]
    origin = b + np.array([0.0, 0.5, 0.0])
    first = first_hit(head.vertices[head.faces], origin, np.array([0.0, -1.0, 0.0]))
    assert np.linalg.norm(first - b) < 0.004
    # head and face points: the face is part of the head, in front of its centre
    assert model.face_points[:, 1].mean() > lm["head_center"][1]
    hp = model.head_points
    assert np.all(model.face_points.min(0) >= hp.min(0) - 0.02) and np.all(
        model.face_points.max(0) <= hp.max(0) + 0.02
    )


def test_identities_are_deterministic_and_varied() -> None:
    from synthgaze.seeding import identity_rng

    a = M.sample_body(identity_rng(7, 4))
    assert a == M.sample_body(identity_rng(7, 4))
    bodies = [M.sample_body(identity_rng(7, i)) for i in range(30)]
    assert len({b.height for b in bodies}) == 30
    assert len({b.skin for b in bodies}) > 5 and len({b.top_pattern for b in bodies}) >= 3
    assert min(b.height for b in bodies) < 1.65 and max(b.height for b in bodies) > 1.8
    json.dumps(a.factors())
    assert M.mannequin_for(7, 4) is M.mannequin_for(7, 4)  # cached


def test_revolve_profile_checks() -> None:
    with pytest.raises(ValueError, match="equal-length"):
        M.revolve(np.zeros(3), np.zeros(2), 8)
    v, f, cells = M.revolve_cells(np.array([0.0, 0.0, 1.0, 1.0]), np.array([0.0, 1.0, 1.0, 0.0]), 8)
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.volume == pytest.approx(8 * 0.5 * np.sin(2 * np.pi / 8))  # octagonal prism
    assert cells.shape == (len(f), 2) and set(cells[:, 0]) == {0, 1, 2}
