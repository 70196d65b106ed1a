"""A rig design's figures of merit in about a second: what a designer would otherwise compute by hand.

From the nominal rig of a scene (design surfaces, poses without assembly errors), with occlusion by the
rig's own solids (:mod:`mirrorlab.scene.sight`):

* per camera: the stereo band (elevation of the outgoing rays, rig frame), its azimuth coverage, and
  the same without occlusion; angular resolution (px per degree, along elevation and along azimuth)
  as a map over the fan of rays and at the horizon; image fill (the mirror rim's radius in px, the
  focal length that puts the rim on the sensor's short side); vignetting by the host mirror's aperture
  (chief rays and lens pupil); defocus (blur diameter over the stereo band at the lens's focus,
  :mod:`mirrorlab.geometry.lens`); the monocular view through the inner rim (floor and ceiling
  distances reached; the nearest floor distance from the robot's outline);
* for the pair: the common band (elevations at which both cameras see at least half of the world azimuths,
  at infinity), the overlap as an angle and as heights at given distances (the longest run of heights both
  see), the blind zone (per elevation from the midpoint of the viewpoints, the nearest distance from that
  midpoint, searched from the rig's edge radius outwards, at which both cameras see a point out to the
  room's wall; ``from_edge``: seen already at the edge), and depth resolution against the horizontal
  distance from the rig axis in native pixels (the change of that distance for one pixel in either image,
  and the depth sigma for a pixel noise, optionally with the calibration planner's calibration part);
* making it: volume, mass, surface area and an FDM print-time estimate per mirror; with
  ``printability``, checks on the exported STL (:mod:`mirrorlab.sweep.printability`).

Visibility of a world point by a camera (overlap, blind zone, depth) is the exact projection through the
stereo part of its mirror, in the image, with both legs (camera-mirror, mirror-point) clear.
Distances are mm, angles degrees in the result (radians inside).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..cad.export import DEFAULT_DENSITY_G_CM3
from ..frames import apply_T, invert_T
from ..serialize import fields_to_dict
from ..geometry.projection import project_points
from ..scene.realise import RealRig, realise
from ..scene.rigcheck import RigCheck, check_rig_geometry, stereo_baseline_mm, viewpoints_world
from ..scene.scene import Scene, load_scene
from ..scene.sight import REGION_RIM, REGION_STEREO, CameraSight, camera_sight, occluders
from ..surfaces.design import DesignSurface

__all__ = ["MakeSettings", "DesignMetrics", "design_metrics", "visible", "METRICS_SCHEMA", "DEFAULT_DISTANCES_MM",
           "DEFAULT_RANGES_MM"]

METRICS_SCHEMA = "mirrorlab.design-metrics/1"
DEFAULT_DISTANCES_MM = (500.0, 1000.0, 2000.0)
DEFAULT_RANGES_MM = (250.0, 500.0, 1000.0, 2000.0, 4000.0)
_BIN_DEG = 1.0


@dataclass(frozen=True)
class MakeSettings:
    """How a mirror would be made, for mass and print time: material density (g/cm^3; default an
    assumption, PolyJet Vero / PLA are 1.17-1.25), FDM layer height, line width and print speed (mm, mm/s):
    print time = volume / (layer height x line width x speed), a solid-infill lower bound without
    travel moves.  ``nozzle_mm``: the printability check's wall limit is twice it."""

    density_g_cm3: float = DEFAULT_DENSITY_G_CM3
    layer_height_mm: float = 0.2
    line_width_mm: float = 0.45
    speed_mm_s: float = 40.0
    nozzle_mm: float = 0.4

    def to_dict(self) -> dict[str, float]:
        return fields_to_dict(self)


@dataclass(frozen=True)
class DesignMetrics:
    """The figures of merit of one rig (``to_dict`` is the JSON; :meth:`figures` the flat row a sweep keeps).
    ``maps``: arrays for the plots (not in the JSON)."""

    scene: str
    cameras: Mapping[str, Any]
    pair: Mapping[str, Any] | None
    mirrors: Mapping[str, Any]
    check: Mapping[str, Any]
    printability: Mapping[str, Any] | None
    settings: Mapping[str, Any]
    seconds: float
    maps: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    schema: str = METRICS_SCHEMA

    def to_dict(self) -> dict[str, Any]:
        return {"schema": self.schema, "scene": self.scene, "cameras": dict(self.cameras), "pair": self.pair,
                "mirrors": dict(self.mirrors), "check": dict(self.check), "printability": self.printability,
                "settings": dict(self.settings), "seconds": round(self.seconds, 3)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DesignMetrics":
        from ..errors import InputError

        if d.get("schema") != METRICS_SCHEMA:
            raise InputError(f"unsupported schema {d.get('schema')!r} (this version reads {METRICS_SCHEMA})", field="schema")
        return cls(d["scene"], d["cameras"], d["pair"], d["mirrors"], d["check"], d.get("printability"), d["settings"],
                   float(d["seconds"]))

    def figures(self) -> dict[str, float | None]:
        """Scalar figures by dotted name (``pair.common_band_deg``, ``camera.top.rim_radius_px``, ...)."""
        out: dict[str, float | None] = {}

        def put(prefix: str, v: Any) -> None:
            if isinstance(v, Mapping):
                for k, x in v.items():
                    put(f"{prefix}.{k}" if prefix else str(k), x)
            elif isinstance(v, bool):
                out[prefix] = float(v)
            elif isinstance(v, (int, float)) or v is None:
                out[prefix] = None if v is None or not math.isfinite(float(v)) else float(v)

        put("pair", {k: v for k, v in (self.pair or {}).items() if not isinstance(v, list)})
        for n, c in self.cameras.items():
            put(f"camera.{n}", {k: v for k, v in c.items() if not isinstance(v, list)})
        for n, m in self.mirrors.items():
            put(f"mirror.{n}", m)
        out["check.ok"] = float(bool(self.check.get("ok")))
        for k in ("mass_g", "print_time_h"):
            vals = [m.get(k) for m in self.mirrors.values()]
            out[f"total.{k}"] = float(sum(vals)) if vals and all(v is not None for v in vals) else None
        for dist in (self.pair or {}).get("depth", []):
            out[f"pair.depth_step_1px_mm@{dist['range_mm']:g}"] = dist["step_1px_mm"]
            out[f"pair.depth_sigma_mm@{dist['range_mm']:g}"] = dist["sigma_mm"]
        for h in (self.pair or {}).get("overlap_heights", []):
            lo_hi = h["heights_mm"]
            out[f"pair.overlap_height_mm@{h['distance_mm']:g}"] = None if lo_hi is None else lo_hi[1] - lo_hi[0]
        return out


# -- visibility of world points ------------------------------------------------------------------

def visible(rr: RealRig, camera: str, X_world: np.ndarray, occ=None, region: str = "stereo") -> tuple[np.ndarray, np.ndarray]:
    """Whether ``camera`` sees world points ``X_world`` ``(N, 3)`` through the stereo part (or ``rim``) of
    its mirror, in the image, both legs clear; and the pixels ``(N, 2)`` (NaN where not projected).
    Nominal design surface, the poses of ``rr``."""
    c = rr.cameras[camera]
    m = rr.mirrors[c.mirror]
    p = m.design.profile
    occ = occluders(rr) if occ is None else occ
    T_mw = invert_T(m.T_world_mirror)
    T_mc = T_mw @ c.T_world_cam
    rng = (p.stereo_inner_radius, p.outer_radius) if region == "stereo" else (p.aperture_radius, p.rim_junction_radius)
    X = np.asarray(X_world, float).reshape(-1, 3)
    px, refl = project_points(DesignSurface.of(m.design), c.intrinsics, T_mc, apply_T(T_mw, X), rng, rim=(region != "stereo"))
    ok = refl.converged & np.all(np.isfinite(px), 1) & c.intrinsics.in_image(np.nan_to_num(px, nan=-1e9))
    if ok.any():
        from ..scene.sight import legs_blocked

        P = apply_T(m.T_world_mirror, refl.point[ok])
        out = X[ok] - P
        Lo = np.linalg.norm(out, axis=1)
        bi, bo, _ = legs_blocked(occ, camera, c.mirror, c.T_world_cam[:3, 3], P, out / Lo[:, None], Lo - 0.05)
        ok[np.nonzero(ok)[0]] = (bi < 0) & (bo < 0)
    return ok, px


# -- per camera ----------------------------------------------------------------------------------

_AZ_BIN_DEG = 5.0


def _coverage_grid(s: CameraSight, region: int, clear: bool) -> tuple[np.ndarray, np.ndarray]:
    """Which (world azimuth, elevation) cells the camera sees: ``(A, B)`` booleans over 5-degree azimuth and
    1-degree elevation bins (rig frame), and the elevation bins' centres ``(B,)``.  Along each image radius,
    consecutive seen rays cover what lies between them."""
    edges = np.arange(-90.0, 90.0 + _BIN_DEG, _BIN_DEG)
    n_az, n_r = s.grid_shape
    el = np.degrees(s.elevation).reshape(n_az, n_r)
    az = np.degrees(s.azimuth).reshape(n_az, n_r) % 360.0
    ok = ((s.clear(region) if clear else (s.region == region)) & s.in_image).reshape(n_az, n_r)
    n_abin = int(round(360.0 / _AZ_BIN_DEG))
    line_cov = np.zeros((n_az, len(edges) - 1), bool)
    line_az = np.full(n_az, np.nan)
    for i in range(n_az):
        idx = np.nonzero(ok[i])[0]
        if len(idx):   # the line's world azimuth: the circular mean of its seen rays' azimuths
            line_az[i] = math.degrees(np.angle(np.mean(np.exp(1j * np.radians(az[i, idx]))))) % 360.0
        for a, b in zip(idx[:-1], idx[1:]):
            if b == a + 1:
                lo, hi = sorted((el[i, a], el[i, b]))
                line_cov[i, max(0, int(np.floor((lo + 90) / _BIN_DEG))):int(np.ceil((hi + 90) / _BIN_DEG))] = True
    cov = np.zeros((n_abin, len(edges) - 1), bool)
    have = np.nonzero(np.isfinite(line_az))[0]
    if len(have):   # each azimuth cell takes the coverage of the image radius nearest to it in world azimuth
        centres_az = (np.arange(n_abin) + 0.5) * _AZ_BIN_DEG
        d = np.abs(((centres_az[:, None] - line_az[have][None, :]) + 180.0) % 360.0 - 180.0)
        nearest = have[np.argmin(d, axis=1)]
        near_enough = d.min(axis=1) <= max(_AZ_BIN_DEG, 360.0 / n_az)
        cov = line_cov[nearest] & near_enough[:, None]
    return cov, 0.5 * (edges[:-1] + edges[1:])


def _coverage(s: CameraSight, region: int, clear: bool) -> tuple[np.ndarray, np.ndarray]:
    """Fraction of the world azimuths (5-degree bins) seen in each 1-degree elevation bin: ``(centres, coverage)``."""
    cov, centres = _coverage_grid(s, region, clear)
    return centres, cov.mean(0)


def _longest_run(ok: np.ndarray) -> tuple[int, int] | None:
    """First and last index of the longest run of True in ``ok``."""
    best, start = None, None
    for k, g in enumerate(np.append(ok, False)):
        if g and start is None:
            start = k
        elif not g and start is not None:
            if best is None or k - start > best[1] - best[0] + 1:
                best = (start, k - 1)
            start = None
    return best


def _band(centres: np.ndarray, cov: np.ndarray, level: float) -> list[float] | None:
    """Widest contiguous run of bins with coverage >= ``level``, as ``[lo, hi]`` edges (deg)."""
    run = _longest_run(cov >= level)
    if run is None:
        return None
    return [float(centres[run[0]] - _BIN_DEG / 2), float(centres[run[1]] + _BIN_DEG / 2)]


def _angular_resolution(s: CameraSight) -> dict[str, np.ndarray]:
    """Per clear stereo ray: px per degree along elevation (down the image radius) and along azimuth
    (between neighbouring image radii), from the fan's neighbours."""
    n_az, n_r = s.grid_shape
    ok = (s.clear(REGION_STEREO) & s.in_image).reshape(n_az, n_r)
    px = s.px.reshape(n_az, n_r, 2)
    D = s.direction_world.reshape(n_az, n_r, 3)
    el = s.elevation.reshape(n_az, n_r)
    rad = np.full((n_az, n_r), np.nan)
    tan = np.full((n_az, n_r), np.nan)
    ang_r = np.degrees(np.arccos(np.clip(np.sum(D[:, 1:] * D[:, :-1], -1), -1, 1)))
    dpx_r = np.linalg.norm(px[:, 1:] - px[:, :-1], axis=-1)
    both_r = ok[:, 1:] & ok[:, :-1] & (ang_r > 1e-9)
    rad[:, :-1] = np.where(both_r, dpx_r / np.where(ang_r > 0, ang_r, 1), np.nan)
    Dn = np.roll(D, -1, axis=0)
    ang_t = np.degrees(np.arccos(np.clip(np.sum(D * Dn, -1), -1, 1)))
    dpx_t = np.linalg.norm(np.roll(px, -1, axis=0) - px, axis=-1)
    both_t = ok & np.roll(ok, -1, axis=0) & (ang_t > 1e-9)
    tan = np.where(both_t, dpx_t / np.where(ang_t > 0, ang_t, 1), np.nan)
    return {"elevation_deg": np.degrees(el), "azimuth_deg": np.degrees(s.azimuth.reshape(n_az, n_r)),
            "radial_px_per_deg": rad, "tangential_px_per_deg": tan}


def _rim_image(rr: RealRig, camera: str) -> dict[str, float]:
    c = rr.cameras[camera]
    m = rr.mirrors[c.mirror]
    K = c.intrinsics
    prof = m.design.profile
    phi = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    R = np.full(64, prof.outer_radius)
    rim = np.stack([R * np.cos(phi), R * np.sin(phi), DesignSurface.of(m.design).sag(R, phi)], 1)
    T_cm = invert_T(c.T_world_cam) @ m.T_world_mirror
    rim_px = K.project(apply_T(T_cm, rim))
    centre = K.project(apply_T(T_cm, np.zeros(3)))
    r_px = float(np.mean(np.linalg.norm(rim_px - centre, axis=1)))
    half = min(K.width, K.height) / 2.0
    cm = rr.scene.rig.camera(camera)
    f_mm = cm.focal_mm if cm.focal_mm > 0 else None
    return {"rim_radius_px": r_px, "fill_fraction": r_px / half,
            "rim_inside_image": bool(np.all(K.in_image(rim_px))),
            "focal_fill_mm": (f_mm * half / r_px) if f_mm else None,
            "focal_fill_px": K.fx * half / r_px}


def _vignetting(rr: RealRig, camera: str, s: CameraSight) -> dict[str, Any]:
    """The host mirror's aperture: the fraction of the stereo part's chief rays it blocks, and for a thin
    lens the mean fraction of the pupil's rim rays (to each stereo reflection point) it blocks."""
    cm = rr.scene.rig.camera(camera)
    if cm.embedded_in is None:
        return {"host": None, "chief_blocked_fraction": 0.0, "pupil_blocked_fraction": None}
    st = (s.region == REGION_STEREO) & s.in_image
    host = next(i for i, o in enumerate(s.occluders) if o.owner == f"mirror:{cm.embedded_in}")
    chief = float(np.mean(s.blocked_in[st] == host)) if st.any() else None
    c = rr.cameras[camera]
    pupil = None
    if c.lens is not None and st.any():
        P = s.origin_world[st][::12]
        a = c.lens.aperture_radius_mm
        R = c.T_world_cam[:3, :3]
        blocked = []
        for th in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            O = c.T_world_cam[:3, 3] + R @ [a * np.cos(th), a * np.sin(th), 0.0]
            leg = P - O
            L = np.linalg.norm(leg, axis=1)
            t = s.occluders[host].entry_t(np.broadcast_to(O, leg.shape), leg / L[:, None], L - 0.05)
            blocked.append(np.isfinite(t))
        pupil = float(np.mean(blocked))
    return {"host": cm.embedded_in, "chief_blocked_fraction": chief, "pupil_blocked_fraction": pupil}


def _defocus(rr: RealRig, camera: str) -> dict[str, Any] | None:
    from ..geometry.lens import band_points, blur, pencil
    from ..scene.realise import band_distances_mm

    c = rr.cameras[camera]
    if c.lens is None:
        return None
    m = rr.mirrors[c.mirror]
    surf = DesignSurface.of(m.design)
    r = m.r_stereo
    T = invert_T(m.T_world_mirror) @ c.T_world_cam
    up = invert_T(m.T_world_mirror)[:3, :3] @ rr.T_world_rig[:3, 2]
    dists = band_distances_mm(rr.scene)
    el = tuple(math.radians(v) for v in rr.scene.stereo.panorama_elevation_deg)
    out: dict[str, Any] = {"f_number": c.lens.f_number, "focus_distance_mm": c.lens.focus_distance_mm,
                           "distances_mm": [float(v) for v in dists], "band_deg": list(rr.scene.stereo.panorama_elevation_deg)}
    for key, band in (("", el), ("_whole_stereo_part", None)):
        try:
            X = band_points(surf, T, r, dists, n_r=8, azimuths=4, elevation_rad=band, up_mirror=up)
        except ValueError:
            out[f"blur_worst{key}_px"] = out[f"blur_median{key}_px"] = None
            continue
        d = blur(pencil(surf, c.intrinsics, T, X, r, c.lens, n_rim=8), c.intrinsics, c.lens.focus_distance_mm).diameter_px
        d = d[np.isfinite(d)]
        out[f"blur_worst{key}_px"] = float(d.max()) if d.size else None
        out[f"blur_median{key}_px"] = float(np.median(d)) if d.size else None
    return out


def _footprint_radius_mm(rr: RealRig) -> float:
    """The robot's outline: the largest horizontal distance from the rig axis of any rig solid."""
    from ..geometry.solids import to_mesh
    from ..scene.rigcheck import rig_solids

    ax = rr.T_world_rig[:3, 3]
    R = rr.T_world_rig[:3, :3]
    best = 0.0
    for _, _, _, solid in rig_solids(rr):
        v, _ = to_mesh(solid)
        if len(v):
            q = (v - ax) @ R
            best = max(best, float(np.hypot(q[:, 0], q[:, 1]).max()))
    return best


def _monocular(rr: RealRig, s: CameraSight, footprint_mm: float) -> dict[str, Any] | None:
    """Where the inner rim's clear rays meet the floor (or ceiling): horizontal distances from the rig axis."""
    rim = (s.region == REGION_RIM) & s.in_image & (s.blocked_in < 0) & (s.blocked_out < 0)
    if not (s.region == REGION_RIM).any():
        return None
    room = rr.scene.world.room
    P, D = s.origin_world[rim], s.direction_world[rim]
    out: dict[str, Any] = {"rays": int(((s.region == REGION_RIM) & s.in_image).sum()), "clear_rays": int(rim.sum())}
    ax = rr.T_world_rig[:3, 3]
    for name, z, sign in (("floor", room.lo[2], -1), ("ceiling", room.hi[2], 1)):
        going = sign * D[:, 2] > 1e-6
        if not going.any():
            out[name] = None
            continue
        t = (z - P[going, 2]) / D[going, 2]
        Q = P[going] + t[:, None] * D[going]
        inside = np.all((Q[:, :2] >= room.lo[:2]) & (Q[:, :2] <= room.hi[:2]), axis=1)   # a wall comes first otherwise
        if not inside.any():
            out[name] = None
            continue
        Q = Q[inside]
        dist = np.hypot(Q[:, 0] - ax[0], Q[:, 1] - ax[1])
        out[name] = {"nearest_mm": float(dist.min()), "farthest_mm": float(dist.max()),
                     "nearest_from_outline_mm": float(dist.min() - footprint_mm)}
    out["outline_radius_mm"] = footprint_mm
    return out


# -- the pair ------------------------------------------------------------------------------------

def _pair(rr: RealRig, cams: tuple[str, str], sights: dict[str, CameraSight], cover: dict[str, tuple[np.ndarray, np.ndarray]],
          occ, distances_mm, ranges_mm, noise_px: float) -> tuple[dict[str, Any], dict[str, Any]]:
    sc = rr.scene
    centres = cover[cams[0]][0]
    # joint coverage: the azimuth cells both cameras see, per elevation
    grids = [_coverage_grid(sights[c], REGION_STEREO, True)[0] for c in cams]
    both = (grids[0] & grids[1]).mean(0)
    common = _band(centres, both, 0.5)
    out: dict[str, Any] = {"cameras": list(cams), "common_band_deg": common,
                           "overlap_deg": 0.0 if common is None else common[1] - common[0],
                           "baseline_mm": stereo_baseline_mm(rr)}
    vp = viewpoints_world(rr)
    mids = [rr.cameras[c].mirror for c in cams]
    centre = 0.5 * (vp[mids[0]] + vp[mids[1]])
    R = rr.T_world_rig[:3, :3]
    room = sc.world.room

    def seen_by_both(X: np.ndarray) -> np.ndarray:
        a, _ = visible(rr, cams[0], X, occ)
        b, _ = visible(rr, cams[1], X, occ)
        return a & b

    # every point of the overlap heights and the blind zone in one projection per camera
    az = (np.arange(4) + 0.5) * 2 * np.pi / 4        # 45, 135, .. deg: between the posts of a three-post rig
    blocks: list[np.ndarray] = []
    for D in distances_mm:
        z = np.linspace(centre[2] - 2.5 * D, centre[2] + 2.5 * D, 401)
        z = z[(z > room.lo[2]) & (z < room.hi[2])]
        blocks.append(np.concatenate([centre + (R @ np.stack([D * np.cos(a) * np.ones_like(z), D * np.sin(a) * np.ones_like(z),
                                                              z - centre[2]], 1).T).T for a in az]))
    # ranges from the rig's edge (the largest radius of its mirror bodies) outwards
    edge = max(max(m.design.body.flange_radius, m.design.profile.outer_radius) for m in rr.mirrors.values())
    rho = np.geomspace(edge, 20000.0, 73)
    out["blind_zone_from_mm"] = float(edge)
    elevs = []
    if common is not None:
        n_e = int(common[1] - common[0]) + 1
        elevs = np.linspace(common[0], common[1], min(n_e, 13))
    for e in elevs:
        er = math.radians(e)
        blocks.append(np.concatenate([centre + (R @ np.stack([rho * math.cos(er) * math.cos(a), rho * math.cos(er) * math.sin(a),
                                                              rho * math.sin(er)], 1).T).T for a in az]))
    Xall = np.concatenate(blocks)
    seen = seen_by_both(Xall)
    k0 = 0
    heights = []
    for D, X in zip(distances_mm, blocks[:len(distances_mm)]):
        nz = len(X) // len(az)
        z = X[:nz, 2]
        ok = seen[k0:k0 + len(X)].reshape(len(az), nz).mean(0) >= 0.5
        k0 += len(X)
        run = _longest_run(ok)
        heights.append({"distance_mm": float(D), "heights_mm": [float(z[run[0]]), float(z[run[1]])] if run else None,
                        "seen_fraction_outside": float(ok.sum() - (run[1] - run[0] + 1 if run else 0)) / max(1, len(ok)),
                        "note": "the longest run of world z seen by both cameras' stereo parts, at the majority of 4 azimuths"})
    out["overlap_heights"] = heights
    # blind zone: per elevation of the common band (from the midpoint of the viewpoints), the nearest range
    # (from the rig's edge) from which both cameras see the point out to the farthest range tried (or the wall)
    blind = []
    for e, X in zip(elevs, blocks[len(distances_mm):]):
        inside = room.contains(X, 1.0).reshape(len(az), -1).all(0)
        ok = seen[k0:k0 + len(X)].reshape(len(az), -1).mean(0) >= 0.5
        k0 += len(X)
        ok |= ~inside
        far_ok = np.flip(np.cumprod(np.flip(ok)).astype(bool))      # seen from here out to the far end
        k = int(np.argmax(far_ok)) if far_ok.any() else None
        blind.append({"elevation_deg": float(e), "nearest_mm": float(rho[k]) if k is not None and inside[k] else None,
                      "from_edge": k == 0})
    out["blind_zone"] = blind
    vals = [b["nearest_mm"] for b in blind if b["nearest_mm"] is not None]
    out["blind_zone_min_mm"] = min(vals) if vals else None
    out["blind_zone_max_mm"] = max(vals) if vals and len(vals) == len(blind) else None
    # every elevation seen right from the rig's edge: the blind zone lies inside the rig (no figure beyond the edge)
    out["blind_zone_within_edge"] = bool(blind) and all(b["from_edge"] for b in blind)
    # depth resolution against range, at the elevation of the common band's centre
    e0 = 0.0 if common is None else math.radians(0.5 * (common[0] + common[1]))
    depth = []
    for rho0 in ranges_mm:
        row: dict[str, Any] = {"range_mm": float(rho0), "step_1px_mm": None, "sigma_mm": None}
        a0 = az[0]
        u = R @ np.array([math.cos(a0), math.sin(a0), 0.0])
        w = R[:, 2]
        base = centre + rho0 * math.cos(e0) * u + rho0 * math.sin(e0) * w
        h = max(1e-3 * rho0, 0.05)
        pts = np.array([base, base + h * u, base + h * w])
        J = np.zeros((2, 2))
        good = True
        for i, cam in enumerate(cams):
            ok, px = visible(rr, cam, pts, occ)
            if not ok.all():
                good = False
                break
            cpx = sights[cam].centre_px
            rad = np.linalg.norm(px - cpx, axis=1)
            J[i] = [(rad[1] - rad[0]) / h, (rad[2] - rad[0]) / h]
        if good and abs(np.linalg.det(J)) > 1e-12:
            Ji = np.linalg.inv(J)           # d(range, height) / d(radial px of each camera)
            row["step_1px_mm"] = float(np.max(np.abs(Ji[0])))
            row["sigma_mm"] = float(noise_px * np.sqrt(np.sum(Ji[0] ** 2)))
            row["px_per_mm"] = [float(J[0, 0]), float(J[1, 0])]
        depth.append(row)
    out["depth"] = depth
    out["depth_elevation_deg"] = math.degrees(e0)
    out["noise_px"] = noise_px
    return out, {"common_coverage": both}


# -- making it -----------------------------------------------------------------------------------

def _making(design, make: MakeSettings) -> dict[str, Any]:
    v = design.revolved_volume_mm3()
    p, bd = design.profile, design.body
    height = float(np.max(p.z(np.linspace(p.aperture_radius, p.outer_radius, 513)))) - bd.back_z
    return {"design": design.name, "volume_mm3": v, "mass_g": v / 1000.0 * make.density_g_cm3,
            "surface_area_mm2": design.surface_area_mm2(), "height_mm": height,
            "layers": int(math.ceil(height / make.layer_height_mm)),
            "print_time_h": v / (make.layer_height_mm * make.line_width_mm * make.speed_mm_s) / 3600.0,
            "body_depth_mm": float(bd.depth), "body_depth_auto": bool(design.depth_auto)}


# -- entry point ---------------------------------------------------------------------------------

def _nominal_rig(sc: Scene) -> RealRig:
    """The nominal rig, its lenses focused as the scene's default focus (searched on a coarser grid, see
    :func:`mirrorlab.scene.realise.quick_focus_mm`): the renders' 400-point search is half of a metrics call."""
    import dataclasses

    from ..geometry.lens import ThinLens
    from ..scene.realise import quick_focus_mm

    rr = realise(sc.with_pinhole_cameras(), deform=False, assembly=False)
    cams = dict(rr.cameras)
    for cm in sc.rig.cameras:
        f = quick_focus_mm(sc, rr, cm.name)
        if f is not None:
            cams[cm.name] = dataclasses.replace(cams[cm.name], lens=ThinLens(cm.focal_mm, float(cm.f_number), f))
    return dataclasses.replace(rr, scene=sc, cameras=cams)



def design_metrics(scene: str | Scene, distances_mm=DEFAULT_DISTANCES_MM, ranges_mm=DEFAULT_RANGES_MM,
                   noise_px: float | None = None, make: MakeSettings = MakeSettings(), printability: bool = False,
                   n_az: int = 72, n_r: int = 160, plan_boards: int | None = None) -> DesignMetrics:
    """The figures of merit of ``scene``'s nominal rig (see the module's docstring).

    ``noise_px``: the pixel noise of the depth sigma (default the scene's ``[calibration] detector_noise_px``);
    ``plan_boards``: also run the calibration planner with that many boards and add the calibration's part of its
    predicted test reprojection (per coordinate) to the noise in quadrature: a calibrated rig's depth sigma."""
    t0 = time.perf_counter()
    sc = load_scene(scene)
    rr = _nominal_rig(sc)
    occ = occluders(rr)
    sights = {c: camera_sight(rr, c, n_az=n_az, n_r=n_r, occ=occ) for c in rr.cameras}
    check: RigCheck = check_rig_geometry(rr, sights=sights)
    foot = _footprint_radius_mm(rr)
    cams: dict[str, Any] = {}
    cover: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    maps: dict[str, Any] = {"cameras": {}}
    for name, s in sights.items():
        centres, cov = _coverage(s, REGION_STEREO, clear=True)
        _, cov_raw = _coverage(s, REGION_STEREO, clear=False)
        cover[name] = (centres, cov)
        res = _angular_resolution(s)
        el = res["elevation_deg"]
        horizon = np.abs(el) < 1.0
        rad_h = res["radial_px_per_deg"][horizon]
        tan_h = res["tangential_px_per_deg"][horizon]
        finite = lambda a: a[np.isfinite(a)]  # noqa: E731
        cams[name] = {"mirror": s.mirror, "stereo_band_deg": _band(centres, cov, 0.5),
                      "stereo_band_full_deg": _band(centres, cov, 0.95),
                      "stereo_band_unoccluded_deg": _band(centres, cov_raw, 0.5),
                      "clear_fraction": check.cameras.get(name, {}).get("clear_fraction"),
                      "radial_px_per_deg_horizon": float(np.median(finite(rad_h))) if finite(rad_h).size else None,
                      "tangential_px_per_deg_horizon": float(np.median(finite(tan_h))) if finite(tan_h).size else None,
                      **_rim_image(rr, name), "vignetting": _vignetting(rr, name, s), "defocus": _defocus(rr, name),
                      "monocular": _monocular(rr, s, foot)}
        maps["cameras"][name] = {"coverage": cov, "coverage_unoccluded": cov_raw, "resolution": res}
    maps["elevation_bins_deg"] = next(iter(cover.values()))[0] if cover else None
    viewed = list(dict.fromkeys(c.mirror for c in rr.cameras.values()))
    pair = None
    base_noise = sc.calibration.detector_noise_px if noise_px is None else float(noise_px)
    noise = base_noise
    planned = None
    if plan_boards:
        from ..calibrate.plan import plan_calibration

        pr = plan_calibration(sc, boards=plan_boards)
        tr = pr.prediction["test_reprojection"]
        # the calibration's own part of the predicted test reprojection (per corner, 2-D), per coordinate
        planned = tr["total" if "total" in tr else "noise"]["calibration_rms_px"] / math.sqrt(2.0)
        noise = math.hypot(base_noise, planned)
    if len(viewed) >= 2:
        pair_cams = tuple(next(c for c in rr.cameras if rr.cameras[c].mirror == m) for m in viewed[:2])
        pair, pm = _pair(rr, pair_cams, sights, cover, occ, distances_mm, ranges_mm, noise)
        pair["planned_reprojection_px"] = planned
        maps.update(pm)
    mirrors = {n: _making(m.design, make) for n, m in rr.mirrors.items()}
    pr_out = None
    if printability:
        from .printability import printability_report

        pr_out = {n: printability_report(m.design, make) for n, m in rr.mirrors.items()}
    settings = {"distances_mm": [float(v) for v in distances_mm], "ranges_mm": [float(v) for v in ranges_mm],
                "noise_px": noise, "detector_noise_px": base_noise, "fan": [n_az, n_r], "make": make.to_dict(),
                "geometry": "nominal: design surfaces, poses without assembly errors; occlusion by the rig's solids"}
    return DesignMetrics(sc.name, cams, pair, mirrors, check.to_dict(), pr_out, settings, time.perf_counter() - t0, maps)


def single_mirror_scene(design, width: int = 2592, height: int = 1944, focal_mm: float = 6.0, pixel_um: float = 2.2) -> Scene:
    """A one-mirror rig for a design alone: the mirror facing up 1 m above the floor of the default room,
    a pinhole camera at the design's viewpoint looking down its axis (default: the compact rig's
    2592 x 1944 sensor of 2.2 um pixels behind a 6 mm lens)."""
    from ..design.presets import load_design
    from .. import scene as S

    d = load_design(design)
    rig = S.Rig(name=f"{d.name}-alone", mirrors=(S.MirrorMount(name="mirror", design=d, vertex_mm=(0.0, 0.0, 0.0)),),
                cameras=(S.CameraMount(name="camera", mirror="mirror", width=width, height=height, focal_mm=focal_mm,
                                       pixel_um=pixel_um),),
                position_mm=(0.0, 0.0, 1000.0))
    return Scene(name=f"{d.name}-alone", rig=rig, description=f"design {d.name} alone, camera at its viewpoint")


def metrics_target(ref: str) -> Scene:
    """A scene for ``design metrics``: a scene file or name, else a design (file or preset) alone."""
    from ..errors import InputError

    try:
        return load_scene(ref)
    except InputError as scene_error:
        try:
            return single_mirror_scene(ref)
        except InputError:
            raise scene_error from None


def metrics_lines(m: DesignMetrics) -> list[str]:
    """What ``mirrorlab design metrics`` prints."""
    f = lambda v, fmt=".1f": "-" if v is None else format(v, fmt)  # noqa: E731
    out = [f"{m.scene}: rig check {'passed' if m.check['ok'] else 'REFUSED'} "
           f"({m.check['seconds']:.2f} s); metrics in {m.seconds:.2f} s"]
    for p in m.check["problems"]:
        out.append(f"  problem {p['field']}: {p['message']}")
    for name, c in m.cameras.items():
        b, u = c["stereo_band_deg"], c["stereo_band_unoccluded_deg"]
        mono = c.get("monocular") or {}
        fl = mono.get("floor")
        out.append(f"camera {name} (mirror {c['mirror']}): stereo band {f(b and b[0], '+.0f')}..{f(b and b[1], '+.0f')} deg "
                   f"(without occlusion {f(u and u[0], '+.0f')}..{f(u and u[1], '+.0f')}), clear {f(c['clear_fraction'], '.0%')}; "
                   f"{f(c['radial_px_per_deg_horizon'])} px/deg along elevation, {f(c['tangential_px_per_deg_horizon'])} along azimuth "
                   f"at the horizon; rim {c['rim_radius_px']:.0f} px ({c['fill_fraction']:.0%} of the half short side, "
                   f"fills it at f = {f(c['focal_fill_mm'], '.2f')} mm)"
                   + (f"; floor through the rim from {fl['nearest_mm']:.0f} mm ({fl['nearest_from_outline_mm']:.0f} mm from the outline)" if fl else "")
                   + (f"; blur {c['defocus']['blur_median_px']:.1f}/{c['defocus']['blur_worst_px']:.1f} px (median/worst)"
                      if c.get("defocus") and c["defocus"].get("blur_worst_px") is not None else ""))
    if m.pair:
        p = m.pair
        cb = p["common_band_deg"]
        out.append(f"pair {'/'.join(p['cameras'])}: baseline {f(p['baseline_mm'])} mm (viewpoint to viewpoint); common band "
                   + (f"{cb[0]:+.0f}..{cb[1]:+.0f} deg ({p['overlap_deg']:.0f} deg)" if cb else "none")
                   + f"; blind zone from {f(p['blind_zone_min_mm'], '.0f')} mm (nearest over the band)")
        for h in p["overlap_heights"]:
            hh = h["heights_mm"]
            out.append(f"  at {h['distance_mm']:.0f} mm both see heights " + (f"{hh[0]:.0f}..{hh[1]:.0f} mm" if hh else "none"))
        out.append("  depth step for 1 px: " + ", ".join(f"{r['range_mm'] / 1000:g} m {f(r['step_1px_mm'], '.1f')} mm" for r in p["depth"]))
    for n, mm in m.mirrors.items():
        out.append(f"mirror {n} ({mm['design']}): {mm['volume_mm3'] / 1000:.1f} cm^3, {mm['mass_g']:.0f} g, "
                   f"print about {mm['print_time_h']:.1f} h (FDM estimate), body depth {mm['body_depth_mm']:g} mm"
                   + (" (auto)" if mm["body_depth_auto"] else ""))
    for n, pr in (m.printability or {}).items():
        w = pr["wall_thickness"]
        out.append(f"printability {n}: watertight {pr['watertight']}, thinnest wall {w['min_mm']:.2f} mm "
                   f"({'ok' if w['ok'] else 'BELOW'} {w['limit_mm']:.2f}), overhang {pr['overhang']['area_mm2']:.0f} mm^2, "
                   f"cusp up to {pr['cusp']['max_um']:.0f} um")
    return out
