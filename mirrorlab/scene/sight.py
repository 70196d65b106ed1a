"""What each camera of a rig sees, ray by ray, with occlusion by the rig's own solids.

A fan of pixels around each camera's mirror centre is back-projected through the mirror (camera ray ->
reflection -> outgoing ray); every ray is then tested against the rig's solids on both legs: camera to
mirror (the embedded camera looks out through its host's bore and pocket) and mirror to the world.  The
solids are analytic: cylinders (standoffs, posts, lens barrels, a robot body), boxes (camera housings,
parts) and mirror bodies (the design's revolved cross-section with its bore and pocket, tested by
marching along the ray).  Pure numpy; no renderer.  Used by the geometric rig check
(:mod:`mirrorlab.scene.rigcheck`) and the design metrics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..frames import apply_T, invert_T, make_T
from ..geometry.projection import backproject
from ..surfaces.design import DesignSurface
from .realise import RealRig
from .rig import frame_from_axis

__all__ = ["Occluder", "occluders", "first_hit", "legs_blocked", "CameraSight", "camera_sight", "REGION_STEREO", "REGION_RIM", "REGION_NONE"]

REGION_NONE, REGION_STEREO, REGION_RIM = 0, 1, 2
_EPS_MM = 1e-3


@dataclass(frozen=True, eq=False)
class Occluder:
    """One solid of the rig: ``kind`` ``cylinder`` (``size = (radius, length)``, local ``z`` from 0 to
    length), ``box`` (``size = (lo, hi)`` corners, local frame) or ``mirror`` (a mirror body, local frame
    the mirror frame).  ``owner``: ``mirror:NAME``, ``camera:NAME`` or ``part:NAME``; ``field``: the
    scene field that places it."""

    name: str
    owner: str
    field: str
    kind: str
    T_world_local: np.ndarray
    size: Any = None
    design: Any = None

    def entry_t(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        """First ``t`` in ``(eps, t_max)`` at which the ray ``o + t d`` (world, ``(N, 3)``, ``d`` unit) is
        inside this solid; ``inf`` where it never is."""
        T = invert_T(self.T_world_local)
        ol = o @ T[:3, :3].T + T[:3, 3]
        dl = d @ T[:3, :3].T
        t_max = np.broadcast_to(np.asarray(t_max, float), (len(o),))
        if self.kind == "box":
            lo, hi = self.size
            t0, t1 = _slabs(ol, dl, np.asarray(lo, float), np.asarray(hi, float))
        elif self.kind == "cylinder":
            t0, t1 = _cylinder_span(ol, dl, self.size[0], 0.0, self.size[1])
        else:
            return self._mirror_entry(ol, dl, t_max)
        t0 = np.maximum(t0, _EPS_MM)
        t1 = np.minimum(t1, t_max)
        return np.where(t0 < t1, t0, np.inf)

    def _mirror_entry(self, ol: np.ndarray, dl: np.ndarray, t_max: np.ndarray, steps: int | None = None) -> np.ndarray:
        """Marching along the part of the ray inside the body's bounding cylinder, in steps of at most half the
        design's minimum wall (at least 96 steps)."""
        p, bd = self.design.profile, self.design.body
        r_out = max(p.outer_radius, bd.flange_radius)
        z_top = float(np.max(p.z(np.linspace(p.aperture_radius, p.outer_radius, 257)))) + 0.01
        t0, t1 = _cylinder_span(ol, dl, r_out, bd.back_z, z_top)
        t0 = np.maximum(t0, _EPS_MM)
        t1 = np.minimum(t1, t_max)
        out = np.full(len(ol), np.inf)
        idx = np.nonzero(t0 < t1)[0]
        if not len(idx):
            return out
        if steps is None:
            steps = int(np.clip(np.ceil(np.max(t1[idx] - t0[idx]) / (0.5 * bd.min_wall)), 96, 2048))
        s = (np.arange(steps) + 0.5) / steps
        t = t0[idx, None] + (t1[idx] - t0[idx])[:, None] * s[None, :]
        P = ol[idx, None, :] + t[..., None] * dl[idx, None, :]
        inside = _inside_mirror_body(self.design, P)
        first = np.argmax(inside, axis=1)
        hit = inside[np.arange(len(idx)), first]
        out[idx[hit]] = t[hit, first[hit]]
        return out


def _slabs(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        a, b = (lo - o) * inv, (hi - o) * inv
    par = np.abs(d) < 1e-15
    inside = (o >= lo) & (o <= hi)
    a = np.where(par, np.where(inside, -np.inf, np.inf), a)
    b = np.where(par, np.where(inside, np.inf, -np.inf), b)
    return np.max(np.minimum(a, b), axis=1), np.min(np.maximum(a, b), axis=1)


def _cylinder_span(o: np.ndarray, d: np.ndarray, radius: float, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """``t`` interval inside the closed cylinder ``x^2 + y^2 <= radius^2, z0 <= z <= z1`` (local frame)."""
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - radius * radius
    disc = b * b - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        l0, l1 = (-b - sq) / (2 * a), (-b + sq) / (2 * a)
    axial = a < 1e-15
    l0 = np.where(axial, np.where(c <= 0, -np.inf, np.inf), np.where(disc >= 0, l0, np.inf))
    l1 = np.where(axial, np.where(c <= 0, np.inf, -np.inf), np.where(disc >= 0, l1, -np.inf))
    s0, s1 = _slabs(o[:, 2:3], d[:, 2:3], np.array([z0]), np.array([z1]))
    return np.maximum(l0, s0), np.minimum(l1, s1)


def _inside_mirror_body(design, P: np.ndarray) -> np.ndarray:
    """Whether points ``P`` ``(..., 3)`` (mirror frame, mm) are inside the design's body (revolved
    cross-section less the bore and the camera pocket; bolt holes ignored)."""
    p, bd = design.profile, design.body
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    r = np.hypot(x, y)
    above_back = z >= bd.back_z
    main = (r >= p.aperture_radius) & (r <= p.outer_radius) & above_back
    zs = np.full(r.shape, -np.inf)
    zs[main] = p.z(r[main])
    inside = main & (z <= zs)
    inside |= (r > p.outer_radius) & (r <= bd.flange_radius) & above_back & (z <= bd.flange_top_z)
    if bd.has_pocket:
        inside &= ~((np.abs(x) < bd.pocket_width / 2) & (np.abs(y) < bd.pocket_height / 2) & (z < bd.pocket_top_z))
    return inside


def occluders(rr: RealRig, nominal: bool = False) -> tuple[Occluder, ...]:
    """Every solid of ``rr``: mirror bodies, camera lens barrels and housings, the scene's parts (world
    frame; as built, or the nominal poses)."""
    sc = rr.scene
    out: list[Occluder] = []
    for i, mm in enumerate(sc.rig.mirrors):
        m = rr.mirrors[mm.name]
        T = m.T_world_mirror_nominal if nominal else m.T_world_mirror
        out.append(Occluder(f"mirror {mm.name!r}", f"mirror:{mm.name}", f"rig.mirrors[{i}]", "mirror", T, design=m.design))
    for i, cm in enumerate(sc.rig.cameras):
        c = rr.cameras[cm.name]
        T = c.T_world_cam_nominal if nominal else c.T_world_cam
        z0, z1 = -c.lens_front_mm, -c.lens_front_mm - c.lens_length_mm
        out.append(Occluder(f"camera {cm.name!r} lens", f"camera:{cm.name}", f"rig.cameras[{i}].lens_radius_mm", "cylinder",
                            T @ make_T(np.eye(3), [0.0, 0.0, z1]), size=(c.lens_radius_mm, z0 - z1)))
        bx, by, bz = c.body_size_mm
        out.append(Occluder(f"camera {cm.name!r} body", f"camera:{cm.name}", f"rig.cameras[{i}].body_size_mm", "box", T,
                            size=((-bx / 2, -by / 2, z1 - bz), (bx / 2, by / 2, z1))))
    for i, part in enumerate(sc.rig.parts):
        T = rr.T_world_rig if part.frame == "rig" else np.eye(4)
        if part.kind == "cylinder":
            p0, p1 = apply_T(T, np.array(part.p0_mm)), apply_T(T, np.array(part.p1_mm))
            out.append(Occluder(f"part {part.name!r}", f"part:{part.name}", f"rig.parts[{i}]", "cylinder",
                                make_T(frame_from_axis(p1 - p0), p0), size=(part.radius_mm, float(np.linalg.norm(p1 - p0)))))
        else:
            c = np.array(part.centre_mm)
            h = np.array(part.size_mm) / 2
            out.append(Occluder(f"part {part.name!r}", f"part:{part.name}", f"rig.parts[{i}]", "box", T, size=(c - h, c + h)))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class CameraSight:
    """A camera's fan of rays (``N = n_az * n_r`` pixels, image radius by image radius: ``grid_shape``;
    ``in_image`` marks those inside the image): pixel, region it meets (``REGION_*``), reflection point and
    outgoing direction (world, mm), elevation and azimuth of the outgoing ray in the rig frame (rad),
    and the index into :attr:`occluders` of the first solid on the camera-mirror leg (``blocked_in``) and
    on the outgoing ray (``blocked_out``), -1 where clear.  ``t_out``: distance along the outgoing ray
    to that solid (inf where clear)."""

    camera: str
    mirror: str
    px: np.ndarray
    region: np.ndarray
    r_mirror: np.ndarray
    origin_world: np.ndarray
    direction_world: np.ndarray
    elevation: np.ndarray
    azimuth: np.ndarray
    blocked_in: np.ndarray
    blocked_out: np.ndarray
    t_out: np.ndarray
    occluders: tuple[Occluder, ...]
    centre_px: np.ndarray
    grid_shape: tuple[int, int]
    in_image: np.ndarray

    def clear(self, region: int = REGION_STEREO) -> np.ndarray:
        """Rays of ``region`` with both legs clear."""
        return (self.region == region) & (self.blocked_in < 0) & (self.blocked_out < 0)


def first_hit(occ: tuple[Occluder, ...], skip: set[str], o: np.ndarray, d: np.ndarray, t_max) -> tuple[np.ndarray, np.ndarray]:
    best_t = np.full(len(o), np.inf)
    best_i = np.full(len(o), -1)
    for i, oc in enumerate(occ):
        if oc.owner in skip or not len(o):
            continue
        t = oc.entry_t(o, d, t_max)
        nearer = t < best_t
        best_t[nearer] = t[nearer]
        best_i[nearer] = i
    return best_i, best_t


def legs_blocked(occ: tuple[Occluder, ...], camera: str, mirror: str, C: np.ndarray, P: np.ndarray, D: np.ndarray,
                 t_out_max) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The two legs of rays of ``camera`` reflected by ``mirror`` at ``P`` ``(N, 3)`` (world): the camera-mirror
    leg from ``C`` (the camera's own body and the mirror left out) and the outgoing ray along unit ``D`` up to
    ``t_out_max`` (the mirror left out).  Returns the first solid's index on each leg (-1: clear) and the distance
    along the outgoing ray to its solid (inf: clear)."""
    leg = P - C
    L = np.linalg.norm(leg, axis=1)
    bi, _ = first_hit(occ, {f"mirror:{mirror}", f"camera:{camera}"}, np.broadcast_to(C, leg.shape), leg / L[:, None], L - 0.05)
    bo, to = first_hit(occ, {f"mirror:{mirror}"}, P, D, t_out_max)
    return bi, bo, to


def camera_sight(rr: RealRig, camera: str, *, n_az: int = 72, n_r: int = 160, occ: tuple[Occluder, ...] | None = None,
                 surface=None, far_mm: float = 1e5) -> CameraSight:
    """Rays of ``camera`` on ``n_az`` image radii from its mirror's centre pixel, ``n_r`` pixels each
    (those inside the image), through ``surface`` (default: the mirror's design surface, fast; the
    as-built poses of ``rr``), tested against ``occ`` (default :func:`occluders` of ``rr``)."""
    c = rr.cameras[camera]
    m = rr.mirrors[c.mirror]
    K = c.intrinsics
    occ = occluders(rr) if occ is None else occ
    surf = DesignSurface.of(m.design) if surface is None else surface
    T_mc = invert_T(m.T_world_mirror) @ c.T_world_cam
    centre = K.project(apply_T(invert_T(c.T_world_cam), m.T_world_mirror[:3, 3]))
    reach = max(np.hypot(*(np.array(corner) - centre)) for corner in
                [(0, 0), (K.width, 0), (0, K.height), (K.width, K.height)])
    a = np.linspace(0, 2 * np.pi, n_az, endpoint=False)
    t = np.linspace(0.0, reach, n_r + 1)[1:]
    px = (centre[None, None, :] + t[None, :, None] * np.stack([np.cos(a), np.sin(a)], -1)[:, None, :]).reshape(-1, 2)
    inside = K.in_image(px)
    bp = backproject(surf, K, T_mc, np.where(inside[:, None], px, centre))
    r = np.hypot(bp.origin[:, 0], bp.origin[:, 1])
    p = m.design.profile
    region = np.full(len(px), REGION_NONE)
    ok = inside & bp.hit & np.all(np.isfinite(bp.origin), axis=1)
    rs, re = p.stereo_inner_radius, p.outer_radius
    region[ok & (r >= rs) & (r <= re)] = REGION_STEREO
    if p.has_rim:
        region[ok & (r >= p.aperture_radius) & (r < p.rim_junction_radius)] = REGION_RIM
    P = apply_T(m.T_world_mirror, np.where(ok[:, None], bp.origin, 0.0))
    D = np.where(ok[:, None], bp.direction, [0.0, 0.0, 1.0]) @ m.T_world_mirror[:3, :3].T
    C = c.T_world_cam[:3, 3]
    seen = region != REGION_NONE
    blocked_in = np.full(len(px), -1)
    blocked_out = np.full(len(px), -1)
    t_out = np.full(len(px), np.inf)
    if seen.any():
        blocked_in[seen], blocked_out[seen], t_out[seen] = legs_blocked(occ, camera, c.mirror, C, P[seen], D[seen], far_mm)
    R_rig = rr.T_world_rig[:3, :3]
    d_rig = D @ R_rig
    elev = np.arctan2(d_rig[:, 2], np.hypot(d_rig[:, 0], d_rig[:, 1]))
    az = np.arctan2(d_rig[:, 1], d_rig[:, 0])
    return CameraSight(camera, c.mirror, px, region, r, P, D, elev, az, blocked_in, blocked_out, t_out, occ, centre,
                       (n_az, n_r), inside)
