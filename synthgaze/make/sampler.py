"""(scene spec, slot, seed, attempt) -> :class:`synthgaze.scenes.frame.Frame`: pure data, no renderer.

:func:`sample_frame` builds one frame in three layers of randomness, each from its own
generator of :mod:`synthgaze.seeding`, so that the right things are shared:

- the **layout** (room size and surfaces, furniture, objects, camera placement, base
  lights, candidate gaze targets) from ``scene_rng(seed, scene_id)``: every frame of a
  scene shares it (:mod:`synthgaze.scenes.layout`, cached per process);
- each **mannequin identity** (body, colours) from ``identity_rng(seed, person_id)``, with
  identities drawn from the split's own pool (:func:`synthgaze.seeding.identity_pool`);
- the **frame** (who appears, where, posture, activity, target, pose, lighting jitter) from
  ``frame_rng(seed, index, attempt)``: this module.

A frame is valid when every person's eye and head are inside the image and in front of
the camera, the person stands (or sits) in free floor space inside the room, and the gaze
target is a point on a target-candidate surface (not seen at a grazing angle) that lies
inside the image. Sight lines are exact segment-triangle tests (:mod:`synthgaze.scenes.occlusion`,
walls simplified to their planes): the person sees the target (nothing but their own head,
and the hand they point or touch with, on the way); the camera sees the target and the eye
point (the face itself when the gaze comes towards the camera), and nothing stands in
front of them along the rays through their pixel centres, which is where the label
checks look. Invalid draws are redrawn a bounded number of times from the same
generator; :class:`SamplingError` reports a frame that cannot be made.

Targets are drawn by object with weight exp(-distance / :data:`TARGET_DISTANCE_SCALE`), so
that target distances spread from under 0.5 m (held objects) to several metres with a mean
near GFIE's ~2 m. Activities that need a place (typing: a chair at a desk; touching and
reaching: a reachable target) choose it first and put the person there.

World frame: metres, z up, floor at z = 0; the room spans ``[0, width] x [0, depth]``;
the camera stands near the front wall (y = 0) looking towards the back wall.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from gfie.camera import Intrinsics
from synthgaze.make.persons import FrameSampler, Placed, Rejected
from synthgaze.scenes.frame import Frame, SceneObject
from synthgaze.scenes.layout import (
    IMAGE_MARGIN_PX,
    MAX_TARGET_CAMERA_DEPTH,
    MIN_EYE_DEPTH,
    Layout,
    scene_layout,
)
from synthgaze.scenes.lighting import frame_lights
from synthgaze.scenes.meshes import to_trimesh
from synthgaze.scenes.spec import SceneSpec
from synthgaze.seeding import Slot, frame_rng, identity_pool

__all__ = [
    "IMAGE_MARGIN_PX",
    "MAX_TARGET_CAMERA_DEPTH",
    "MIN_EYE_DEPTH",
    "SamplingError",
    "sample_frame",
    "scene_layout",
]

log = logging.getLogger(__name__)

MAX_FRAME_TRIES = 6  # whole-frame redraws (new person count and identities)
MAX_PERSON_TRIES = 60  # draws per person before the frame is redrawn


class SamplingError(RuntimeError):
    """No valid frame configuration was found within the bounded number of redraws."""


@dataclass
class _People:
    """The persons of a frame as drawn: the sampler that placed them, the whole-frame try that
    succeeded, the draws each person took, and the rejection counts of every try."""

    sampler: FrameSampler
    frame_try: int
    person_tries: list[int]
    rejections: dict[str, int]


def _draw_people(
    spec: SceneSpec,
    slot: Slot,
    layout: Layout,
    seed: int,
    rng: np.random.Generator,
    persons: tuple[int, int],
    pool: list[int],
    intrinsics: Intrinsics,
) -> _People:
    """Draw the frame's persons: a count in ``persons`` and that many identities of ``pool``,
    then each person in turn (up to :data:`MAX_PERSON_TRIES` draws); the whole frame is
    redrawn when one cannot be placed, up to :data:`MAX_FRAME_TRIES` times, after which
    :class:`SamplingError` names the most frequent rejections."""
    lo, hi = persons
    rejections: dict[str, int] = {}
    person_tries: list[int] = []
    for frame_try in range(1, MAX_FRAME_TRIES + 1):
        n = int(rng.integers(lo, hi + 1))
        ids = rng.choice(np.asarray(pool), size=n, replace=False)
        fs = FrameSampler(spec, layout, int(seed), rng, intrinsics)
        person_tries = []
        for p, pid in enumerate(ids):
            for t in range(1, MAX_PERSON_TRIES + 1):
                try:
                    placed = fs.try_person(p, int(pid))
                except Rejected:
                    continue
                fs.placed.append(placed)
                if placed.seat is not None:
                    fs.used_seats.add(placed.seat)
                person_tries.append(t)
                break
            else:
                break
        for k, v in fs.rejections.items():
            rejections[k] = rejections.get(k, 0) + v
        if len(fs.placed) == n:
            return _People(fs, frame_try, person_tries, rejections)
    worst = sorted(rejections.items(), key=lambda kv: -kv[1])[:3]
    raise SamplingError(
        f"scene {spec.name!r} scene{slot.scene_id}: no valid placement for the persons after "
        f"{MAX_FRAME_TRIES} redraws (most frequent rejections: "
        f"{', '.join(f'{k} x{v}' for k, v in worst) or 'none'}); try another attempt, "
        "fewer persons or a larger room / persons area in the spec"
    )


def _frame_objects(layout: Layout, placed: list[Placed]) -> list[SceneObject]:
    """The layout's objects, then for each person their chair / held object and their body
    parts, with instance ids counting on from the layout's."""
    objects = list(layout.objects)
    nid = len(objects) + 1
    for p, q in enumerate(placed):
        for it in q.extras:
            objects.append(it.scene_object(nid))
            nid += 1
        for name, v, f, c in q.parts:
            objects.append(
                SceneObject(
                    f"person{p}/{name}",
                    nid,
                    "person",
                    to_trimesh(v, f, c),
                    person_index=p,
                    part=name,
                    roughness=0.6 if name in ("head", "hand_left", "hand_right") else 0.85,
                )
            )
            nid += 1
    return objects


def sample_frame(
    spec: SceneSpec, slot: Slot, seed: int, attempt: int, persons: tuple[int, int], intrinsics: Intrinsics
) -> Frame:
    """Draw frame ``slot.index`` of a run with master ``seed``: a pure function of its
    arguments (the same arguments give an identical Frame, world frame, metres).

    spec: the scene family; slot: where the frame goes (split, scene, frame number);
    attempt: 0 for the first draw, > 0 after the frame failed a later check (a fresh
    draw); persons: inclusive (min, max) number of people; intrinsics: the camera's.
    Raises :class:`SamplingError` when no valid configuration is found, ``ValueError``
    for impossible arguments.
    """
    lo, hi = int(persons[0]), int(persons[1])
    pool = identity_pool(slot.split, spec.pool_size(slot.split))
    if not 1 <= lo <= hi:
        raise ValueError(f"persons must be 1 <= min <= max, got {persons}")
    if hi > len(pool):
        raise ValueError(
            f"persons max {hi} exceeds the {slot.split} identity pool of scene spec "
            f"{spec.name!r} ({len(pool)}); raise persons.pool_size.{slot.split} in the spec"
        )
    if attempt < 0:
        raise ValueError(f"attempt must be >= 0, got {attempt}")
    layout = scene_layout(spec, int(seed), int(slot.scene_id), intrinsics)
    rng = frame_rng(seed, slot.index, attempt)
    people = _draw_people(spec, slot, layout, seed, rng, (lo, hi), pool, intrinsics)
    placed = people.sampler.placed
    lights, ambient, light_factors = frame_lights(layout.lights, layout.room, spec.lighting.jitter, rng)
    objects = _frame_objects(layout, placed)
    factors = {
        "attempt": int(attempt),
        "frame_tries": people.frame_try,
        "person_tries": people.person_tries,
        "n_persons": len(placed),
        "person_ids": [int(q.person.person_id) for q in placed],
        "rejections": dict(sorted(people.rejections.items())),
        **light_factors,
        **layout.factors,
        "n_faces": int(sum(len(o.mesh.faces) for o in objects)),
    }
    return Frame(
        index=int(slot.index),
        seed=int(seed),
        split=slot.split,
        scene_id=int(slot.scene_id),
        frame_id=int(slot.frame_id),
        scene_family=spec.name,
        camera=layout.camera,
        objects=tuple(objects),
        lights=lights,
        persons=tuple(q.person for q in placed),
        ambient=ambient,
        factors=factors,
    )
