"""The balanced behaviour against format 3's (v3), on frames drawn by the sampler alone (no
render): the activity mix is honoured, the arms rarely aim at the target, the body's turn
mostly ignores the target, the incidental arm poses are sound; and the switches that select
the behaviour reach the manifest."""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from gfie.camera import Intrinsics
from gfie.errors import ConfigError
from gfie.layout import FORMAT_VERSION
from synthgaze.make.sampler import sample_frame
from synthgaze.people import arm_poses
from synthgaze.people.bodies import mannequin_for
from synthgaze.people.kinematics import JOINT_INDEX, forward_kinematics
from synthgaze.run.settings import GeneratorConfig, parse_activity
from synthgaze.scenes.placement import facing_yaw
from synthgaze.scenes.spec import load_scene_spec
from synthgaze.seeding import split_schedule

N_FRAMES = 160
AIMED_DEG = 20.0  # a forearm within this angle of the shoulder -> target direction aims at it


def _persons(behaviour: str, family: str = "office", n: int = N_FRAMES, activity=None) -> list:
    spec = load_scene_spec(family)
    ps = replace(spec.persons, behaviour=behaviour)
    if activity is not None:
        ps = replace(ps, activity=activity, activity_v3=activity)
    spec = replace(spec, persons=ps)
    K = Intrinsics.kinect(640, 360)
    return [p for slot in split_schedule(n) for p in sample_frame(spec, slot, 0, 0, (1, 1), K).persons]


@pytest.fixture(scope="module")
def drawn() -> dict[str, list]:
    return {b: _persons(b) for b in ("v3", "balanced")}


def _aim_deg(person) -> float:
    """Smallest angle (degrees) between a forearm (elbow -> wrist) and the direction from
    its shoulder to the gaze target."""
    j, t = np.asarray(person.joints), np.asarray(person.target)
    best = 180.0
    for s, e, w in ((5, 7, 9), (6, 8, 10)):
        fa, st = j[w] - j[e], t - j[s]
        c = float(fa @ st / (np.linalg.norm(fa) * np.linalg.norm(st)))
        best = min(best, float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))))
    return best


def _body_to_target_deg(person) -> float:
    """|angle| (degrees) between the body's heading and the plan direction to the target."""
    f = person.factors
    d = np.deg2rad(f["yaw_deg"]) - facing_yaw(np.asarray(f["position"]), np.asarray(person.target)[:2])
    return abs(float(np.degrees(np.angle(np.exp(1j * d)))))


def test_the_office_mix_is_honoured(drawn) -> None:
    # the built-in office spec: balanced idle 0.55 / typing 0.25, v3 idle 0.2 / typing 0.25; the
    # sampler redraws a rejected person, so the realised shares drift a little from the weights
    for behaviour, idle_w in (("balanced", 0.55), ("v3", 0.2)):
        acts = Counter(p.activity for p in drawn[behaviour])
        n = sum(acts.values())
        assert abs(acts["idle"] / n - idle_w) < 0.12, (behaviour, acts)
        assert abs(acts["typing"] / n - 0.25) < 0.12, (behaviour, acts)
    gives_away = ("pointing", "touching", "reaching", "holding")
    share = {b: sum(p.activity in gives_away for p in drawn[b]) / len(drawn[b]) for b in drawn}
    assert share["balanced"] < 0.3 < share["v3"], share


def test_an_idle_only_mix_draws_only_idle_persons_with_incidental_arms() -> None:
    persons = _persons("balanced", "living_room", 40, (("idle", 1.0),))
    assert {p.activity for p in persons} == {"idle"}
    variants = Counter(p.factors["arm_variant"] for p in persons)
    assert set(variants) <= set(arm_poses.INCIDENTAL_VARIANTS)
    assert len(variants) >= 4, variants  # several incidental poses, not one


def test_arms_rarely_aim_at_the_target_in_the_balanced_mix(drawn) -> None:
    aimed = {b: float(np.mean([_aim_deg(p) < AIMED_DEG for p in drawn[b]])) for b in drawn}
    assert aimed["balanced"] < 0.25, aimed
    assert aimed["v3"] - aimed["balanced"] > 0.08, aimed
    # pointing always aims; the incidental poses almost never do
    idle = [p for p in drawn["balanced"] if p.activity == "idle"]
    assert np.mean([_aim_deg(p) < AIMED_DEG for p in idle]) < 0.2


def test_the_body_turn_is_mostly_independent_of_the_target(drawn) -> None:
    bal = drawn["balanced"]
    follows = [p.factors["torso_follows_target"] for p in bal if "torso_follows_target" in p.factors]
    assert len(follows) > 0.8 * len(bal)
    assert 0.08 < np.mean(follows) < 0.35  # torso_follows_target: 0.2 in the office spec
    assert all("torso_follows_target" not in p.factors for p in drawn["v3"])
    # v3 turns the body towards the target beyond 45 degrees of head yaw; balanced only when
    # the head's range needs it, so the body points away from the target more often
    ang = {b: np.array([_body_to_target_deg(p) for p in drawn[b]]) for b in drawn}
    assert np.median(ang["balanced"]) > np.median(ang["v3"]) + 15.0, {b: np.median(a) for b, a in ang.items()}
    free = np.array([_body_to_target_deg(p) for p in bal if p.factors.get("torso_follows_target") is False])
    assert np.mean(free > 60.0) > 0.4
    # the head and eyes stay within their anatomical range (the sampler rejects the rest)
    for p in bal:
        assert abs(p.factors["head_yaw_deg"]) <= 80.0 + 1e-6 and abs(p.factors["eye_yaw_deg"]) <= 36.0


@pytest.mark.parametrize("variant", arm_poses.INCIDENTAL_VARIANTS)
def test_incidental_poses_keep_the_hands_near_the_body(variant: str) -> None:
    from synthgaze.people.behaviour import sitting_pose, standing_pose

    model = mannequin_for(0, 3)
    rng = np.random.default_rng(1)
    desk = None
    if variant in ("hands_on_lap", "hands_on_desk"):
        pose, _ = sitting_pose(model, np.array([2.0, 2.0]), 0.0, 0.46, rng)
        if variant == "hands_on_desk":
            desk = (np.array([2.0, 2.35, 0.74]), np.array([0.0, 1.0, 0.0]), 0.74)
    else:
        pose, _ = standing_pose(model, np.array([2.0, 2.0]), 0.0, rng)
    out, info = arm_poses.incidental_arms(model, pose, variant, rng, desk)
    assert info["arm_variant"] == variant and info["reached"]
    T = forward_kinematics(model, out)
    pelvis = T[JOINT_INDEX["pelvis"], :3, 3]
    for side in ("left", "right"):
        wrist = T[JOINT_INDEX[f"wrist_{side}"], :3, 3]
        assert np.linalg.norm(wrist[:2] - pelvis[:2]) < 0.7, (variant, side)  # within reach of the body
        assert 0.3 < wrist[2] < 1.6, (variant, side)
    if variant in arm_poses.CARRIED_KINDS:
        item = arm_poses.carried_item(model, T, info["active_arm"], info["carried_object"], "c", rng)
        assert not item.target  # a distractor, never the gaze target
        hand = T[JOINT_INDEX[f"wrist_{info['active_arm']}"], :3, 3]
        assert np.linalg.norm(item.vertices.mean(axis=0) - hand) < 0.25


def test_the_switches_reach_the_manifest_identity() -> None:
    from synthgaze.scenes.spec import resolve_specs

    assert FORMAT_VERSION == 5
    base = GeneratorConfig(n=4, scene="office")
    old = GeneratorConfig(n=4, scene="office", behaviour="v3", keypoints_model="oracle")
    idle = GeneratorConfig(n=4, scene="office", activity=parse_activity("idle=1"))
    ids = {}
    for name, cfg in (("base", base), ("old", old), ("idle", idle)):
        cfg.validate()
        ids[name] = cfg.identity(cfg.apply_to_specs(resolve_specs(cfg.scene)))
    assert ids["base"]["keypoints_model"] == "measured" and ids["old"]["keypoints_model"] == "oracle"
    assert ids["base"]["behaviour"] == {"office": "balanced"} and ids["old"]["behaviour"] == {"office": "v3"}
    assert ids["idle"]["activity_override"] == [["idle", 1.0]] and ids["base"]["activity_override"] is None
    # the specs' digests change with the behaviour and the mix, so the folders cannot be mixed up
    digests = {k: v["scene_specs"]["office"] for k, v in ids.items()}
    assert len(set(digests.values())) == 3
    spec = idle.apply_to_specs(resolve_specs("office"))["office"]
    assert spec.persons.mix() == (("idle", 1.0),)


def test_bad_switches_are_one_line_errors() -> None:
    from synthgaze.cli import build_generate_parser

    for text in ("idle", "sleeping=1", "idle=-1", "idle=x", "idle=0"):
        with pytest.raises(ConfigError):
            parse_activity(text)
    with pytest.raises(ConfigError, match="behaviour"):
        GeneratorConfig(n=1, behaviour="v2").validate()
    with pytest.raises(ConfigError, match="key-point model"):
        GeneratorConfig(n=1, keypoints_model="blazepose").validate()
    args = build_generate_parser().parse_args(["--n", "2", "--behaviour", "v3", "--activity", "idle=1,typing=0.5",
                                      "--keypoints-model", "oracle"])
    assert isinstance(args, argparse.Namespace)
    assert args.behaviour == "v3" and args.activity == (("idle", 1.0), ("typing", 0.5))
    assert args.keypoints_model == "oracle"
