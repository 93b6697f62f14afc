"""Skinned bodies (synthgaze.people.body_mesh): a closed, finite surface that follows the skeleton,
the same labels as the capsule bodies, and the switch recorded where a run is identified."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from synthgaze.people.bodies import mannequin_for, posed_parts
from synthgaze.people.body_mesh import skin_vertices
from synthgaze.people.kinematics import JOINT_INDEX, PARTS, Pose, coco17, forward_kinematics
from synthgaze.scenes.meshes import rgba8, rot_x, rot_z

EYES = np.tile(np.eye(3), (2, 1, 1))


def _bent_pose(model):
    """Standing, right arm raised forward and elbow bent, left knee bent, torso turned."""
    pose = Pose.rest(np.array([0.3, -0.2, model.root_height]), yaw=0.4)
    pose = pose.with_rotation("shoulder_right", rot_x(1.3))
    pose = pose.with_rotation("elbow_right", rot_x(1.2))
    pose = pose.with_rotation("hip_left", rot_x(1.1))
    pose = pose.with_rotation("knee_left", rot_x(-1.3))
    return pose.with_rotation("chest", rot_z(0.3))


@pytest.mark.parametrize("person_id", [0, 7, 23])
def test_skinned_surface_is_closed_but_for_the_hair_and_finite(person_id: int) -> None:
    model = mannequin_for(0, person_id, "skinned")
    skin = model.skin
    assert [p.name for p in skin.parts] == [name for name, _ in PARTS]
    assert all(len(p.faces) > 0 for p in skin.parts)
    assert np.allclose(skin.weights.sum(axis=1), 1.0) and np.all(skin.weights >= 0)
    faces = np.concatenate([p.vertex_ids[p.faces] for p in skin.parts])
    colors = np.concatenate([p.face_colors for p in skin.parts])
    edges = Counter(tuple(sorted(e)) for f in faces for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])))
    open_edges = {e for e, n in edges.items() if n != 2}
    hair = rgba8(model.body.hair)
    for f, c in zip(faces, colors):  # only the hair (a shell over the skull) has a rim
        if {tuple(sorted(e)) for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))} & open_edges:
            assert np.array_equal(c, hair), (f, c)
    T = forward_kinematics(model, _bent_pose(model))
    for name, v, f, c in posed_parts(model, T, EYES):
        assert np.all(np.isfinite(v)) and f.min() >= 0 and f.max() < len(v) and len(c) == len(f), name


def test_skinned_surface_follows_the_skeleton() -> None:
    model = mannequin_for(0, 3, "skinned")
    skin = model.skin
    pose = _bent_pose(model)
    T = forward_kinematics(model, pose)
    world = skin_vertices(skin, T)
    J = JOINT_INDEX
    # vertices bound to one bone alone move rigidly with it
    for joint in ("wrist_right", "elbow_right", "knee_left", "head"):
        j = J[joint]
        only = (skin.bones[:, 0] == j) & (skin.weights[:, 0] > 1 - 1e-12)
        assert only.sum() > 10, joint
        want = (skin.vertices[only] - skin.rest_joints[j]) @ T[j, :3, :3].T + T[j, :3, 3]
        assert np.allclose(world[only], want, atol=1e-12), joint
    # the surface stays around each posed joint: the nearest vertex is about a limb radius away
    for joint, radius in (("elbow_right", "elbow"), ("knee_left", "knee"), ("wrist_right", "wrist")):
        d = np.linalg.norm(world - T[J[joint], :3, 3], axis=1).min()
        assert 0.3 * model.radii[radius] < d < 1.6 * model.radii[radius], (joint, d)
    # the rest pose gives back the rest-pose parts, in their joints' frames
    T0 = forward_kinematics(model, Pose.rest(np.zeros(3)))
    for tpl, (name, v, f, _) in zip(model.parts, posed_parts(model, T0, EYES)):
        n = len(tpl.vertices)
        assert name == tpl.name and np.allclose(v[:n], tpl.vertices + T0[tpl.joint, :3, 3], atol=1e-12)


@pytest.mark.parametrize("person_id", [1, 5, 11])
def test_the_switch_keeps_skeleton_and_landmarks(person_id: int) -> None:
    cap, sk = mannequin_for(0, person_id, "capsule"), mannequin_for(0, person_id, "skinned")
    assert np.array_equal(cap.offsets, sk.offsets) and cap.root_height == sk.root_height
    assert cap.lengths == sk.lengths
    for key in cap.landmarks:
        assert np.allclose(cap.landmarks[key], sk.landmarks[key], atol=1e-12), key
    assert np.allclose(cap.eye_centers, sk.eye_centers, atol=1e-12)
    assert np.array_equal(cap.eyeball[0], sk.eyeball[0])
    pose = _bent_pose(cap)
    Tc, Ts = forward_kinematics(cap, pose), forward_kinematics(sk, pose)
    assert np.array_equal(Tc, Ts)
    assert np.allclose(coco17(cap, Tc), coco17(sk, Ts), atol=1e-12)
    # a bald identity is given short hair on the skinned body, and says so
    assert sk.body.hair_style == (cap.body.hair_style if cap.body.hair_style != "bald" else "short")


def test_the_switch_is_a_spec_field_recorded_in_the_run_identity(tmp_path) -> None:
    from gfie.layout import FORMAT_VERSION
    from synthgaze.run.settings import GeneratorConfig
    from synthgaze.scenes.spec import SpecError, load_scene_spec, resolve_specs

    assert FORMAT_VERSION == 5
    assert load_scene_spec("office").persons.bodies == "skinned"
    specs = GeneratorConfig(n=4, bodies="capsule").apply_to_specs(resolve_specs("office"))
    assert specs["office"].persons.bodies == "capsule"
    ident = GeneratorConfig(n=4).identity(specs)
    assert ident["bodies"] == {"office": "capsule"}
    assert ident != GeneratorConfig(n=4).identity(resolve_specs("office"))
    text = (load_scene_spec.__globals__["scenes_dir"]() / "office.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("persons:\n", "persons:\n  bodies: wooden\n", 1))
    with pytest.raises(SpecError, match="bodies"):
        load_scene_spec(str(bad))
    good = tmp_path / "old.yaml"
    good.write_text(text.replace("persons:\n", "persons:\n  bodies: capsule\n", 1))
    assert load_scene_spec(str(good)).persons.bodies == "capsule"
    with pytest.raises(ValueError, match="bodies"):
        GeneratorConfig(n=4, bodies="wooden").validate()


def _rest_faces(model, part_names=None):
    """(centroids (F, 3), colours (F, 4)) of the rest-pose skin's faces, model space."""
    skin = model.skin
    cen, cols = [], []
    for p in skin.parts:
        if part_names is None or p.name in part_names:
            cen.append(skin.vertices[p.vertex_ids[p.faces]].mean(axis=1))
            cols.append(p.face_colors)
    return np.concatenate(cen), np.concatenate(cols)


@pytest.mark.parametrize("person_id", [0, 3, 4])  # plain tops: green, dark green, white
def test_the_shirt_has_a_front_its_back_lacks(person_id: int) -> None:
    from synthgaze.people.body_mesh import _inner_colour

    model = mannequin_for(0, person_id, "skinned")
    body = model.body
    J = JOINT_INDEX
    P = model.skin.rest_joints
    cen, cols = _rest_faces(model, {"torso", "abdomen"})
    mid = (cen[:, 2] > 0.5 * P[J["chest"], 2]) & (cen[:, 2] < P[J["chest"], 2] + 0.1) & (np.abs(cen[:, 0]) < 0.015)
    front, back = mid & (cen[:, 1] > 0.05), mid & (cen[:, 1] < -0.05)
    assert front.sum() >= 2 and back.sum() >= 2
    inner, top = rgba8(_inner_colour(body.top)), rgba8(body.top)
    assert (cols[front] == inner).all() and (cols[back] == top).all()
    lum = lambda c: 0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2]
    assert abs(lum(_inner_colour(body.top)) - lum(body.top)) > 0.3  # the opening stands out
    # a V-neck of skin at the front, below the height where the back's collar ends
    cen, cols = _rest_faces(model, {"torso", "abdomen", "neck"})
    skin = np.all(cols == rgba8(body.skin), axis=1)
    front_skin = skin & (cen[:, 1] > 0.05) & (np.abs(cen[:, 0]) < 0.05)
    back_skin = skin & (cen[:, 1] < -0.05) & (np.abs(cen[:, 0]) < 0.05)
    assert cen[front_skin, 2].min() < cen[back_skin, 2].min() - 0.03


@pytest.mark.parametrize("person_id", [0, 7])
def test_shoes_point_forward_with_a_lower_toe(person_id: int) -> None:
    model = mannequin_for(0, person_id, "skinned")
    J = JOINT_INDEX
    ankle = model.skin.rest_joints[J["ankle_left"]]
    skin = model.skin
    part = next(p for p in skin.parts if p.name == "foot_left")
    v = skin.vertices[part.vertex_ids] - ankle
    shoe = v[v[:, 2] < -0.5 * model.lengths["ankle_height"]]
    assert shoe[:, 1].max() > 1.8 * -shoe[:, 1].min()  # the toes reach far forward, the heel a little back
    top = v[v[:, 2] > -0.5 * model.lengths["ankle_height"]]
    toe = v[(v[:, 1] > 0.9 * v[:, 1].max()) & (v[:, 2] > 0.014 - model.lengths["ankle_height"])]  # above the sole
    assert toe[:, 2].max() < top[:, 2].max() - 0.02  # the toe is lower than the heel's top
    assert np.ptp(toe[:, 0]) < 0.9 * np.ptp(v[:, 0])  # and narrower



@pytest.mark.parametrize("person_id", [0, 4, 9])
def test_the_face_features_stand_out_from_the_skin(person_id: int) -> None:
    """Dark eye sockets round each eyeball and dark brows above them: the face reads at a few
    pixels a feature."""
    model = mannequin_for(0, person_id, "skinned")
    J = JOINT_INDEX
    cen, cols = _rest_faces(model, {"head"})
    rel = cen - model.skin.rest_joints[J["head"]]
    skin = np.asarray(rgba8(model.body.skin)[:3], dtype=float)
    lum = cols[:, :3].astype(float) @ [0.3, 0.59, 0.11]
    skin_lum = skin @ [0.3, 0.59, 0.11]
    re = 0.0125 * model.body.head_scale
    for eye in model.eye_centers:
        near = (np.linalg.norm(rel - eye, axis=1) < 2.0 * re) & (rel[:, 1] > eye[1] - re)
        assert near.any() and lum[near].min() < 0.55 * skin_lum
        brow = (np.abs(rel[:, 0] - eye[0]) < 1.5 * re) & (rel[:, 2] > eye[2] + 1.2 * re) & (rel[:, 2] < eye[2] + 3.5 * re)
        brow &= rel[:, 1] > eye[1] - 2 * re
        assert brow.any() and lum[brow].min() < 0.5 * skin_lum


# format 4's skinned bodies (bodies: skinned_v4)


def test_skinned_v4_is_a_kind_everywhere_the_kinds_are_listed(tmp_path, capsys) -> None:
    from synthgaze import cli
    from synthgaze.people.body_mesh import BODY_KINDS, SKIN_STYLES
    from synthgaze.run.settings import BODY_CHOICES, ConfigError, GeneratorConfig
    from synthgaze.scenes.spec import BODIES, load_scene_spec, resolve_specs

    assert set(BODY_KINDS) == set(BODIES) == set(BODY_CHOICES) == {"skinned", "capsule", "skinned_v4"}
    assert set(SKIN_STYLES) == {"skinned", "skinned_v4"}
    text = (load_scene_spec.__globals__["scenes_dir"]() / "office.yaml").read_text()
    spec = tmp_path / "v4.yaml"
    spec.write_text(text.replace("persons:\n", "persons:\n  bodies: skinned_v4\n", 1))
    assert load_scene_spec(str(spec)).persons.bodies == "skinned_v4"
    config = GeneratorConfig(n=4, bodies="skinned_v4")
    config.validate()
    specs = config.apply_to_specs(resolve_specs("office"))
    assert specs["office"].persons.bodies == "skinned_v4"
    ident = config.identity(specs)
    assert ident["bodies"] == {"office": "skinned_v4"}
    for other in ("skinned", "capsule"):  # another configuration: never resumed into the same folder
        assert ident != GeneratorConfig(n=4, bodies=other).identity(
            GeneratorConfig(n=4, bodies=other).apply_to_specs(resolve_specs("office")))
    with pytest.raises(ConfigError, match="unknown bodies 'skinned_v3'; choose one of skinned, capsule, "
                                          "skinned_v4"):
        GeneratorConfig(n=4, bodies="skinned_v3").validate()
    with pytest.raises(ValueError, match="unknown bodies 'skinned_v3'; valid: skinned, capsule, skinned_v4"):
        mannequin_for(0, 0, "skinned_v3")
    # the CLI: one line and exit 2 for a bad value, the kind in --help
    out = tmp_path / "out"
    code = cli.main(["--n", "2", "--bodies", "skinned_v3", "--out", str(out)], prog="generate.py",
                    default_command="generate")
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "invalid choice: 'skinned_v3'" in err[0] and "skinned_v4" in err[0], err
    assert not out.exists()
    assert cli.main(["--help"], prog="generate.py", default_command="generate") == 0
    assert "skinned_v4 (format 4's skinned bodies" in " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("person_id", [1, 4, 8])
def test_skinned_v4_differs_only_in_trunk_shirt_front_shoes_and_face_colours(person_id: int) -> None:
    from synthgaze.people.body_mesh import _inner_colour

    new, old = mannequin_for(0, person_id, "skinned"), mannequin_for(0, person_id, "skinned_v4")
    # the same identity, skeleton, landmarks and labels
    assert new.body == old.body and new.lengths == old.lengths and new.radii == old.radii
    assert np.array_equal(new.offsets, old.offsets) and new.root_height == old.root_height
    assert new.landmarks.keys() == old.landmarks.keys()
    for key in new.landmarks:
        assert np.array_equal(new.landmarks[key], old.landmarks[key]), key
    for a, b in ((new.eye_centers, old.eye_centers), (new.head_points, old.head_points),
                 (new.face_points, old.face_points), (new.skin.rest_joints, old.skin.rest_joints)):
        assert np.array_equal(a, b)
    assert all(np.array_equal(a, b) for a, b in zip(new.eyeball, old.eyeball))
    pose = _bent_pose(new)
    Tn, To = forward_kinematics(new, pose), forward_kinematics(old, pose)
    assert np.array_equal(Tn, To) and np.array_equal(coco17(new, Tn), coco17(old, To))
    # part by part: arms, hands, thighs and shins are the same; the head has the same surface in
    # other colours; the trunk has 20 segments around, not 22; the shoes are format 4's boxes
    trunk, feet = {"neck", "torso", "abdomen", "pelvis"}, {"foot_left", "foot_right"}
    for pn, po in zip(new.skin.parts, old.skin.parts):
        vn, vo = new.skin.vertices[pn.vertex_ids], old.skin.vertices[po.vertex_ids]
        if pn.name in trunk:
            assert len(pn.faces) * 20 == len(po.faces) * 22, pn.name
        elif pn.name in feet:
            # the upper: a hull of 48 triangles, not a box of 12
            assert len(pn.faces) - len(po.faces) == 36, pn.name
        else:
            assert np.array_equal(vn, vo) and np.array_equal(pn.faces, po.faces), pn.name
            same = np.array_equal(pn.face_colors, po.face_colors)
            assert same == (pn.name != "head"), pn.name
    # no open front: the trunk's front shows the top, as its back does; no face has the inner shirt's colour
    body = old.body
    J = JOINT_INDEX
    P = old.skin.rest_joints
    cen, cols = _rest_faces(old, {"torso", "abdomen"})
    chest = P[J["chest"], 2]
    mid = (cen[:, 2] > 0.5 * chest) & (cen[:, 2] < chest + 0.1) & (np.abs(cen[:, 0]) < 0.05)
    front = mid & (cen[:, 1] > 0.05)
    assert front.sum() >= 2
    if body.top_pattern == "plain":
        assert (cols[front] == rgba8(body.top)).all()
    assert not np.all(cols == rgba8(_inner_colour(body.top)), axis=1).any()
    _, cols_new = _rest_faces(new, {"torso", "abdomen"})
    assert np.all(cols_new == rgba8(_inner_colour(body.top)), axis=1).any()
    # box shoes: above the sole, the upper is as high and as wide at the toe as at the heel (format 5's toe
    # is lower and narrower)
    def toe_and_heel(model):
        part = next(p for p in model.skin.parts if p.name == "foot_left")
        v = model.skin.vertices[part.vertex_ids] - P[J["ankle_left"]]
        upper = v[(v[:, 2] < 0.03) & (v[:, 2] > 0.013 - model.lengths["ankle_height"])]
        y = upper[:, 1]
        return upper[y > y.max() - 0.01], upper[y < y.min() + 0.01]

    toe, heel = toe_and_heel(old)
    assert toe[:, 2].max() == pytest.approx(heel[:, 2].max())
    assert np.ptp(toe[:, 0]) == pytest.approx(np.ptp(heel[:, 0]))
    toe, heel = toe_and_heel(new)
    assert toe[:, 2].max() < heel[:, 2].max() - 0.02 and np.ptp(toe[:, 0]) < 0.9 * np.ptp(heel[:, 0])
    # the face's features are lighter than format 5's: eye sockets, lids, brows (colours only)
    lum = np.array([0.3, 0.59, 0.11])
    cn, co = (next(p for p in m.skin.parts if p.name == "head").face_colors[:, :3].astype(float) @ lum
              for m in (new, old))
    assert (co >= cn - 1e-9).all() and (co > cn).sum() > 20
    assert co.min() > cn.min()


# Rest-pose meshes of format 4's generator (the commit before format 5's bodies, kind "skinned") for
# identities 0 and 5 of seed 0: vertex count; the first 16 hex digits of the SHA-256 of every part's
# name, vertex ids, faces and face colours (int64 little-endian, uint8) and the bones; sums of the
# vertices, of their absolute values and of weight times bone index.
FORMAT4_MESHES = {
    0: (2360, "bfd94ab90e236112", 199.2197258319273, 1243.6459883497228, 16851.431917290865),
    5: (2444, "daa70882246aa2ab", 154.68200411647638, 1388.1408948549206, 17929.374036102065),
}


@pytest.mark.parametrize("person_id", sorted(FORMAT4_MESHES))
def test_skinned_v4_is_format_4s_mesh(person_id: int) -> None:
    """The values pinned here were computed by format 4's generator (the commit before format 5's
    bodies) and checked to equal this kind's: a 12-frame run (``--n 12 --seed 3``) of each gave the
    same RGB, depth and mask files byte for byte. Floats to a relative 1e-9 (other CPUs' last bits)."""
    import hashlib

    skin = mannequin_for(0, person_id, "skinned_v4").skin
    h = hashlib.sha256()
    for p in skin.parts:
        h.update(p.name.encode())
        h.update(p.vertex_ids.astype("<i8").tobytes())
        h.update(p.faces.astype("<i8").tobytes())
        h.update(p.face_colors.astype(np.uint8).tobytes())
    h.update(skin.bones.astype("<i8").tobytes())
    n, digest, *sums = FORMAT4_MESHES[person_id]
    assert (len(skin.vertices), h.hexdigest()[:16]) == (n, digest)
    got = (skin.vertices.sum(), np.abs(skin.vertices).sum(), (skin.weights * skin.bones).sum())
    assert got == pytest.approx(sums, rel=1e-9)


def test_a_skinned_v4_run_passes_the_checks_and_is_recorded(tmp_path, capsys) -> None:
    from gfie import manifest
    from synthgaze import cli

    out = tmp_path / "v4"
    args = ["--n", "3", "--resolution", "160x90", "--workers", "1", "--out", str(out)]
    assert cli.main([*args, "--bodies", "skinned_v4"], prog="generate.py", default_command="generate") == 0
    assert set(manifest.read_manifest(out)["config"]["bodies"].values()) == {"skinned_v4"}
    capsys.readouterr()
    assert cli.main(["check", str(out), "-q"], prog="synthgaze") == 0, capsys.readouterr().out
    capsys.readouterr()
    # the default bodies are another configuration: refused, not resumed into the folder
    code = cli.main(args, prog="generate.py", default_command="generate")
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "bodies" in err and "skinned_v4" in err, err
