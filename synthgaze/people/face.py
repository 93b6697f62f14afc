"""Heads of the skinned mannequins: a finer skull with a face a person detector reads as one.

:func:`build_face_head` builds the head of :mod:`synthgaze.people.body_mesh`'s bodies in the head
frame (metres; x right, y forward, z up, as :mod:`synthgaze.people.kinematics`). It keeps the
geometry that the labels come from exactly as :func:`synthgaze.people.mannequin._build_head`
defines it (the skull ellipsoid, the eyeball centres and radius, the nose tip, the ears'
outer points and ``bridge``), so the COCO-17 face key points and the eye point are the same
points of the same identity whichever body is drawn; what changes is what is drawn around
them: a finer skull, darker eye sockets and lids around the eyeballs (which still follow the
gaze), heavier brows, a nose with a ridge and wings, lips, a chin and jaw shading, ears with
a rim, and hair that covers the top and back of the head down to the nape and leaves the face
free (a bald identity gets short hair: the back of a bare skull reads as a face).
Nothing here draws or imports a renderer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from synthgaze.people.mannequin import Body, head_samples
from synthgaze.scenes.meshes import MeshParts, box, ellipsoid, revolve, rgba8, rot_x


@dataclass(frozen=True)
class FaceTones:
    """How dark the face's features are drawn (colours only; the surface and landmarks are the
    same): the eye sockets' half-width and half-height in eyeball radii, the skin's shade at
    the socket's centre and how far it lightens towards its rim (``centre + rise * d**2``, d
    the distance from the centre over the socket's size), and the shades of the skin (of the
    hair for the brows, of the lips for the upper lip) that draw the lids, the nostrils' side,
    the upper lip, the line between the lips and the brows (1: the colour itself)."""

    socket_width: float
    socket_height: float
    socket_centre: float
    socket_rise: float
    lid: float
    nostril: float
    upper_lip: float
    mouth_line: float
    brow: float


# the faces of format 5 (the default) and the lighter ones of format 4 (bodies: skinned_v4)
STRONG_TONES = FaceTones(2.1, 1.5, 0.45, 0.45, 0.3, 0.4, 0.7, 0.2, 0.35)
FORMAT4_TONES = FaceTones(1.9, 1.35, 0.62, 0.3, 0.45, 0.55, 0.85, 0.3, 0.55)


def _centroids(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return v[f].mean(axis=1)


def _shade(c: tuple[float, ...], k: float | np.ndarray) -> tuple[float, float, float]:
    x = np.clip(np.asarray(c[:3], dtype=np.float64) * k, 0.0, 1.0)
    return (float(x[0]), float(x[1]), float(x[2]))


def _hair(body: Body, c: np.ndarray, axes: tuple[float, float, float], ze: float, mp: MeshParts) -> None:
    """Hair as a shell just outside the skull (centre ``c``, semi-axes ``axes``), kept over
    the top and the back: above a hairline at the forehead (a little above the brows), the
    temples and behind the ears, down to the nape at the back (to the bottom of the skull for long
    hair); a bun for that style."""
    ax, ay, az = axes
    sv, sf = ellipsoid((ax * 1.06, ay * 1.07, az * 1.05), rings=14, segments=22)
    sv = sv + c
    rel = _centroids(sv, sf) - c
    fy = rel[:, 1] / ay  # +1 at the face, -1 at the back
    fz = rel[:, 2] / az
    forehead = (ze - c[2]) / az + 0.42  # hairline height at the front, in skull heights
    nape = {"short": -0.55, "long": -1.0, "bun": -0.55}.get(body.hair_style, -0.55)
    # hairline: from the forehead (front) over the temples to the nape (back)
    line = np.where(fy > 0, forehead - (forehead - 0.05) * (1.0 - fy) ** 2, 0.05 + (nape - 0.05) * np.abs(fy) ** 0.7)
    keep = fz > line
    if body.hair_style == "long":  # falls behind the ears, never over the face
        keep |= (fy < -0.1) & (fz > -1.0)
    used, inv = np.unique(sf[keep], return_inverse=True)
    mp.add(sv[used], inv.reshape(-1, 3), body.hair)
    if body.hair_style == "bun":
        bv, bf = ellipsoid((0.045, 0.04, 0.04), rings=6, segments=10)
        mp.add(bv + c + [0.0, -0.95 * ay, 0.5 * az], bf, body.hair)


def build_face_head(
    body: Body, mp: MeshParts, tones: FaceTones = STRONG_TONES
) -> tuple[
    dict[str, np.ndarray], np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray
]:
    """Head meshes of ``body`` added to ``mp`` (head frame); returns (landmarks, head points
    (K, 3), face points (M, 3), eyeball (vertices, faces, colours), eye centres (2, 3)) as
    :func:`synthgaze.people.mannequin._build_head` does, with the same landmark positions.
    ``tones``: how dark its features are drawn (:data:`STRONG_TONES`, format 5's, or
    :data:`FORMAT4_TONES`)."""
    hs = body.head_scale
    az = 0.065 * body.height * hs
    ay, ax = 0.86 * az, 0.68 * az
    c = np.array([0.0, 0.15 * ay, 0.083 * body.height])
    skin = body.skin

    def y_surface(x: float, z: float) -> float:  # front surface of the skull ellipsoid
        q = 1.0 - (x / ax) ** 2 - ((z - c[2]) / az) ** 2
        return float(c[1] + ay * np.sqrt(max(q, 0.0)))

    ze = c[2] + 0.05 * az
    re = 0.0125 * hs
    ex = 0.5 * body.ipd
    eye_centers = np.array([[-ex, y_surface(ex, ze) - 0.3 * re, ze], [ex, y_surface(ex, ze) - 0.3 * re, ze]])
    zm = ze - 0.66 * az
    # skull, coloured: eye sockets and lids darker, cheeks a little warmer, the jaw's underside shaded
    hv, hf = ellipsoid((ax, ay, az), rings=14, segments=22)
    head_v = hv + c
    cen = _centroids(head_v, hf)
    k = np.ones(len(hf))
    for sx in (-1.0, 1.0):
        d = np.hypot((cen[:, 0] - sx * ex) / (tones.socket_width * re),
                     (cen[:, 2] - ze) / (tones.socket_height * re))
        front = cen[:, 1] > c[1]
        k = np.where(front & (d < 1.0), np.minimum(k, tones.socket_centre + tones.socket_rise * d**2), k)
    chin = (cen[:, 2] < zm - 0.01) & (cen[:, 1] > c[1])
    k = np.where(chin, np.minimum(k, 0.9), k)
    under = cen[:, 2] < c[2] - 0.8 * az
    k = np.where(under, np.minimum(k, 0.8), k)
    cols = np.full((len(hf), 4), 255, dtype=np.uint8)  # rgba8 of the shaded skin, face by face
    shaded = np.clip(np.asarray(skin[:3], dtype=np.float64)[None, :] * np.round(k, 2)[:, None], 0.0, 1.0)
    cols[:, :3] = np.rint(255.0 * shaded)
    mp.add(head_v, hf, cols)
    # eyeball: pole along +y, pupil (dark) and iris rings, sclera (as the capsule bodies')
    phi = np.deg2rad(np.array([180.0, 140.0, 105.0, 75.0, 45.0, 28.0, 14.0, 0.0]))
    ev, ef = revolve(re * np.cos(phi), re * np.sin(phi), 12)
    ev = ev @ rot_x(-np.pi / 2).T  # +z pole -> +y
    ang = np.degrees(np.arccos(np.clip(_centroids(ev, ef)[:, 1] / (re * 0.999), -1, 1)))
    ecol = np.tile(rgba8((0.95, 0.95, 0.93)), (len(ef), 1))
    ecol[ang < 30] = rgba8(body.iris)
    ecol[ang < 14] = rgba8((0.02, 0.02, 0.02))
    eyeball = (ev, ef, ecol)
    bridge = np.array([0.0, y_surface(0.0, ze), ze])
    # upper lids: thin dark arcs above each eyeball (behind its front, so the landmark stays clear)
    lid = _shade(skin, tones.lid)
    for sx in (-1.0, 1.0):
        lv, lf = box((2.3 * re, 0.006, 0.0035 * hs), (sx * ex, eye_centers[0, 1] + 0.55 * re, ze + 1.05 * re))
        mp.add(lv, lf, lid)
    # nose: ridge from the bridge to the tip, with wings and a darker underside
    tip = np.array([0.0, y_surface(0.0, ze - 0.42 * az) + 0.022 * hs, ze - 0.42 * az])
    nose_v = np.array(
        [
            bridge + [0, -0.004, -0.012 * hs],
            tip,
            tip + [-0.016 * hs, -0.018 * hs, -0.006],
            tip + [0.016 * hs, -0.018 * hs, -0.006],
            tip + [0.0, -0.012 * hs, -0.009 * hs],
            bridge + [-0.007, -0.012, -0.012 * hs],
            bridge + [0.007, -0.012, -0.012 * hs],
        ]
    )
    hull = trimesh.convex.convex_hull(nose_v)
    nose_v = np.asarray(hull.vertices, dtype=np.float64)
    nf = np.asarray(hull.faces, dtype=np.int64)
    nn = np.asarray(hull.face_normals)
    ncol = np.tile(rgba8(_shade(skin, 0.95)), (len(nf), 1))
    ncol[nn[:, 2] < -0.5] = rgba8(_shade(skin, tones.nostril))  # nostrils' side
    mp.add(nose_v, nf, ncol)
    # lips: upper darker, lower lighter, with a dark line between
    lips = tuple(np.clip(np.array(skin) * np.array([0.78, 0.5, 0.5]), 0, 1))
    ym = y_surface(0.0, zm)
    mv, mf = box((0.05 * hs, 0.012, 0.008 * hs), (0.0, ym - 0.003, zm + 0.005 * hs))
    mp.add(mv, mf, _shade(lips, tones.upper_lip))
    lv, lf = box((0.046 * hs, 0.012, 0.009 * hs), (0.0, ym - 0.004, zm - 0.0045 * hs))
    mp.add(lv, lf, lips)
    cv, cf = box((0.042 * hs, 0.012, 0.0018 * hs), (0.0, ym - 0.0015, zm + 0.0005 * hs))
    mp.add(cv, cf, _shade(skin, tones.mouth_line))
    mouth_v = np.concatenate([mv, lv])
    # brows: heavier, following the skull's front, in a darker shade of the hair
    brow = _shade(body.hair if body.hair_style != "bald" else (0.2, 0.15, 0.1), tones.brow)
    zb = ze + 0.024 * hs
    for sx in (-1.0, 1.0):
        for dx, dz in ((-0.009, 0.0), (0.009, 0.002)):  # inner half, outer half a little higher
            x = sx * (ex + dx * hs)
            bv, bf = box((0.02 * hs, 0.01, 0.007 * hs), (x, y_surface(abs(x), zb + dz) + 0.001, zb + dz))
            mp.add(bv, bf, brow)
    # ears: the same outer points as the capsule bodies' (the ear landmarks), with a darker rim
    ear_pts = []
    for sx in (-1.0, 1.0):
        ev2, ef2 = ellipsoid((0.011 * hs, 0.022 * hs, 0.03 * hs), rings=6, segments=10)
        ctr = np.array([sx * ax * 0.97, c[1] - 0.12 * ay, ze - 0.15 * az])
        ecen = _centroids(ev2, ef2)
        rim = np.hypot(ecen[:, 1] / (0.022 * hs), ecen[:, 2] / (0.03 * hs)) > 0.8
        ec = np.tile(rgba8(_shade(skin, 0.95)), (len(ef2), 1))
        ec[rim] = rgba8(_shade(skin, 0.75))
        mp.add(ev2 + ctr, ef2, ec)
        ear_pts.append(ctr + [sx * 0.011 * hs, 0.0, 0.0])
    _hair(body, c, (ax, ay, az), ze, mp)
    landmarks, head_points, face_points = head_samples(mp, c, tip, bridge, eye_centers, re, ear_pts, head_v, nose_v,
                                                       mouth_v, ay, ze, zm, hs)
    return landmarks, head_points, face_points, eyeball, eye_centers
