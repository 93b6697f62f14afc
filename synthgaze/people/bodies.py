"""A person's mannequin, drawn any way: an identity's body built as ``skinned``, ``skinned_v4``
or ``capsule`` (:func:`mannequin_for`), and its world-space meshes in a pose (:func:`posed_parts`).

The one place that knows every kind of body: :mod:`synthgaze.people.mannequin` (identities'
bodies, the rigid capsule parts), :mod:`synthgaze.people.body_mesh` (the skinned mesh) and
:mod:`synthgaze.people.kinematics` (the skeleton) do not import each other in a circle.
"""

from __future__ import annotations

import functools

import numpy as np

from synthgaze.people.body_mesh import BODY_KINDS, SKIN_STYLES, build_skinned_mannequin, posed_skin_parts
from synthgaze.people.mannequin import Mannequin, build_mannequin, sample_body
from synthgaze.seeding import identity_rng


def mannequin_for(seed: int, person_id: int, bodies: str = "skinned") -> Mannequin:
    """The mannequin of identity ``person_id`` under master ``seed`` (cached; its body comes
    only from ``seeding.identity_rng(seed, person_id)``), drawn as ``bodies``: ``"skinned"``
    (:mod:`synthgaze.people.body_mesh`), ``"skinned_v4"`` (format 4's skinned bodies) or
    ``"capsule"`` (rigid parts, :func:`build_mannequin`)."""
    return _mannequin_for(int(seed), int(person_id), str(bodies))  # one cache key however called


@functools.lru_cache(maxsize=256)
def _mannequin_for(seed: int, person_id: int, bodies: str) -> Mannequin:
    body = sample_body(identity_rng(seed, person_id))
    if bodies == "capsule":
        return build_mannequin(body)
    if bodies in SKIN_STYLES:
        return build_skinned_mannequin(body, bodies)
    raise ValueError(f"unknown bodies {bodies!r}; valid: {', '.join(BODY_KINDS)}")


def posed_parts(
    model: Mannequin, T: np.ndarray, eye_rotations: np.ndarray
) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """World-space meshes of every part: ``[(part, vertices (V, 3), faces (F, 3), face_colors
    (F, 4) uint8)]`` in :data:`synthgaze.people.kinematics.PARTS` order (a skinned body's parts are its skinned mesh's,
    see :func:`synthgaze.people.body_mesh.posed_skin_parts`). The eyeballs, turned by ``eye_rotations``
    (2, 3, 3, head frame), are merged into the ``head`` part."""
    if np.shape(eye_rotations) != (2, 3, 3):
        raise ValueError(f"eye_rotations must be (2, 3, 3), got {np.shape(eye_rotations)}")
    if model.skin is not None:  # a skinned body (synthgaze.people.body_mesh), deformed by the skeleton
        return posed_skin_parts(model, T, eye_rotations)
    out = []
    ev, ef, ec = model.eyeball
    for p in model.parts:
        Tj = T[p.joint]
        R, t = Tj[:3, :3], Tj[:3, 3]
        if p.name == "head":
            vs, fs, cs = [p.vertices], [p.faces], [p.face_colors]
            n = len(p.vertices)
            for i in range(2):
                vs.append(ev @ eye_rotations[i].T + model.eye_centers[i])
                fs.append(ef + n)
                cs.append(ec)
                n += len(ev)
            v = np.concatenate(vs) @ R.T + t
            out.append((p.name, v, np.concatenate(fs), np.concatenate(cs)))
        else:
            out.append((p.name, p.vertices @ R.T + t, p.faces, p.face_colors))
    return out
