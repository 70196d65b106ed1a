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
  and the depth sigma for a pixel noise, optionally with a planned calibration's own part: ``planned_px``,
  from the calibration planner, :func:`mirrorlab.sweep.planned.planned_reprojection_px`; the planner comes
  later in the pipeline than the scene, so the caller runs it and passes its figure in);
* making it: volume, mass, surface area and an FDM print-time estimate per mirror; with
  ``printability``, checks on the exported STL (:mod:`mirrorlab.scene.printability`).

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
from ..surfaces.design import DesignSurface
from .realise import RealRig, realise
from .rigcheck import RigCheck, check_rig_geometry, stereo_baseline_mm, viewpoints_world
from .scene import Scene, load_scene
from .sight import REGION_RIM, REGION_STEREO, CameraSight, camera_sight, occluders

__all__ = ["MakeSettings", "DesignMetrics", "MirrorMaking", "Vignetting", "OverlapHeights", "BlindZone",
           "DepthResolution", "design_metrics", "visible", "single_mirror_scene", "metrics_target", "METRICS_SCHEMA",
           "DEFAULT_DISTANCES_MM", "DEFAULT_RANGES_MM", "LINE_WIDTH_PER_NOZZLE"]

METRICS_SCHEMA = "mirrorlab.design-metrics/1"
DEFAULT_DISTANCES_MM = (500.0, 1000.0, 2000.0)
DEFAULT_RANGES_MM = (250.0, 500.0, 1000.0, 2000.0, 4000.0)
#: the FDM line width for a nozzle when none is given, as a multiple of the nozzle's diameter: Slic3r's and
#: PrusaSlicer's automatic extrusion width for perimeters and infill (0.45 mm for the common 0.4 mm nozzle)
LINE_WIDTH_PER_NOZZLE = 1.125
_BIN_DEG = 1.0


@dataclass(frozen=True)
class MakeSettings:
    """How a mirror would be made, for mass and print time: material density (g/cm^3; default an
    assumption, PolyJet Vero / PLA are 1.17-1.25), FDM layer height, line width and print speed (mm, mm/s):
    print time = volume / (layer height x line width x speed), a solid-infill lower bound without
    travel moves.  ``nozzle_mm``: the printability check's wall limit is twice it; ``line_width_mm`` None
    (the default): :data:`LINE_WIDTH_PER_NOZZLE` times the nozzle, what a slicer extrudes with that nozzle
    unless told otherwise (0.45 mm for the default 0.4 mm nozzle).  After construction ``line_width_mm``
    is always a number."""

    density_g_cm3: float = DEFAULT_DENSITY_G_CM3
    layer_height_mm: float = 0.2
    line_width_mm: float | None = None
    speed_mm_s: float = 40.0
    nozzle_mm: float = 0.4

    def __post_init__(self) -> None:
        if self.line_width_mm is None:
            object.__setattr__(self, "line_width_mm", LINE_WIDTH_PER_NOZZLE * self.nozzle_mm)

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

    @property
    def ok(self) -> bool:
        """Whether the rig check passed (``design metrics`` exits 3 when not)."""
        return bool(self.check["ok"])

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab design metrics`` prints: the check, each camera, the pair, each mirror's making and
        printability."""
        out = [f"{self.scene}: rig check {'passed' if self.ok else 'REFUSED'} "
               f"({self.check['seconds']:.2f} s); metrics in {self.seconds:.2f} s"]
        for p in self.check["problems"]:
            out.append(f"  problem {p['field']}: {p['message']}")
        out += [_camera_line(name, c) for name, c in self.cameras.items()]
        if self.pair:
            out += _pair_lines(self.pair)
        for n, mm in self.mirrors.items():
            out.append(f"mirror {n} ({mm['design']}): {mm['volume_mm3'] / 1000:.1f} cm^3, {mm['mass_g']:.0f} g, "
                       f"print about {mm['print_time_h']:.1f} h (FDM estimate), body depth {mm['body_depth_mm']:g} mm"
                       + (" (auto)" if mm["body_depth_auto"] else ""))
        for n, pr in (self.printability or {}).items():
            w = pr["wall_thickness"]
            out.append(f"printability {n}: watertight {pr['watertight']}, thinnest wall {w['min_mm']:.2f} mm "
                       f"({'ok' if w['ok'] else 'BELOW'} {w['limit_mm']:.2f}), overhang {pr['overhang']['area_mm2']:.0f} mm^2, "
                       f"cusp up to {pr['cusp']['max_um']:.0f} um")
        return out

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

def visible(rr: RealRig, camera: str, X_world: np.ndarray, *, occ=None, region: str = "stereo"
            ) -> tuple[np.ndarray, np.ndarray]:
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
        from .sight import legs_blocked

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


@dataclass(frozen=True)
class Vignetting:
    """A camera embedded in a mirror (``host``; None: not embedded) seen through that mirror's aperture: the
    fraction of the stereo part's chief rays the aperture blocks, and for a thin lens the mean fraction of the
    pupil's rim rays (to each stereo reflection point) it blocks (None: a pinhole, or no stereo ray)."""

    host: str | None
    chief_blocked_fraction: float | None
    pupil_blocked_fraction: float | None

    def to_dict(self) -> dict[str, Any]:
        return {"host": self.host, "chief_blocked_fraction": self.chief_blocked_fraction,
                "pupil_blocked_fraction": self.pupil_blocked_fraction}


def _vignetting(rr: RealRig, camera: str, s: CameraSight) -> Vignetting:
    """:class:`Vignetting` of ``camera``, from its sight ``s``."""
    cm = rr.scene.rig.camera(camera)
    if cm.embedded_in is None:
        return Vignetting(None, 0.0, None)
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
    return Vignetting(cm.embedded_in, chief, pupil)


def _defocus(rr: RealRig, camera: str) -> dict[str, Any] | None:
    from ..geometry.lens import band_points, blur, pencil
    from .realise import band_distances_mm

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
    from .rigcheck import rig_solids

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
    """The pair's figures (the JSON's ``pair``) and its map for the plots (``common_coverage``)."""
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
    frame = _PairFrame(0.5 * (vp[mids[0]] + vp[mids[1]]), rr.T_world_rig[:3, :3])
    # every point of the overlap heights and the blind zone in one projection per camera
    room = rr.scene.world.room
    heights = [frame.height_line(D, room) for D in distances_mm]
    # ranges from the rig's edge (the largest radius of its mirror bodies) outwards
    edge = max(max(m.design.body.flange_radius, m.design.profile.outer_radius) for m in rr.mirrors.values())
    rho = np.geomspace(edge, 20000.0, 73)
    out["blind_zone_from_mm"] = float(edge)
    elevs = []
    if common is not None:
        n_e = int(common[1] - common[0]) + 1
        elevs = np.linspace(common[0], common[1], min(n_e, 13))
    rays = [frame.ray(e, rho) for e in elevs]
    X_all = np.concatenate(heights + rays)
    seen = np.split(visible(rr, cams[0], X_all, occ=occ)[0] & visible(rr, cams[1], X_all, occ=occ)[0],
                    np.cumsum([len(X) for X in heights + rays])[:-1])
    out["overlap_heights"] = [OverlapHeights.of(D, X, ok).to_dict() for D, X, ok in zip(distances_mm, heights, seen)]
    blind = [BlindZone.of(e, X, ok, room, rho) for e, X, ok in zip(elevs, rays, seen[len(heights):])]
    out["blind_zone"] = [b.to_dict() for b in blind]
    vals = [b.nearest_mm for b in blind if b.nearest_mm is not None]
    out["blind_zone_min_mm"] = min(vals) if vals else None
    out["blind_zone_max_mm"] = max(vals) if vals and len(vals) == len(blind) else None
    # every elevation seen right from the rig's edge: the blind zone lies inside the rig (no figure beyond the edge)
    out["blind_zone_within_edge"] = bool(blind) and all(b.from_edge for b in blind)
    # depth resolution against range, at the elevation of the common band's centre
    e0 = 0.0 if common is None else math.radians(0.5 * (common[0] + common[1]))
    out["depth"] = [_depth_at(rr, cams, sights, occ, frame, e0, rho0, noise_px).to_dict() for rho0 in ranges_mm]
    out["depth_elevation_deg"] = math.degrees(e0)
    out["noise_px"] = noise_px
    return out, {"common_coverage": both}


#: the azimuths (rig frame) of the pair's probes: 45, 135, .. deg, between the posts of a three-post rig
_PROBE_AZ = (np.arange(4) + 0.5) * 2 * np.pi / 4


@dataclass(frozen=True)
class _PairFrame:
    """Where the pair's probe points lie: around ``centre`` (the midpoint of the viewpoints, world mm) at the
    azimuths :data:`_PROBE_AZ` of the rig frame (``R``: the rig's rotation in the world)."""

    centre: np.ndarray
    R: np.ndarray

    def height_line(self, D: float, room) -> np.ndarray:
        """Points ``(4 n, 3)`` at horizontal distance ``D`` from the centre, 401 heights over +-2.5 ``D`` inside
        the room, one vertical line per azimuth."""
        c, R = self.centre, self.R
        z = np.linspace(c[2] - 2.5 * D, c[2] + 2.5 * D, 401)
        z = z[(z > room.lo[2]) & (z < room.hi[2])]
        return np.concatenate([c + (R @ np.stack([D * np.cos(a) * np.ones_like(z), D * np.sin(a) * np.ones_like(z),
                                                  z - c[2]], 1).T).T for a in _PROBE_AZ])

    def ray(self, elevation_deg: float, rho: np.ndarray) -> np.ndarray:
        """Points ``(4 n, 3)`` at ranges ``rho`` from the centre along ``elevation_deg``, one ray per azimuth."""
        c, R = self.centre, self.R
        er = math.radians(elevation_deg)
        return np.concatenate([c + (R @ np.stack([rho * math.cos(er) * math.cos(a), rho * math.cos(er) * math.sin(a),
                                                  rho * math.sin(er)], 1).T).T for a in _PROBE_AZ])


_HEIGHTS_NOTE = "the longest run of world z seen by both cameras' stereo parts, at the majority of 4 azimuths"


@dataclass(frozen=True)
class OverlapHeights:
    """At horizontal distance ``distance_mm`` from the midpoint of the viewpoints: the longest run of world heights
    ``heights_mm`` ``(lo, hi)`` both cameras see at the majority of the probe azimuths (None: none), and the
    fraction of the heights tried seen outside that run."""

    distance_mm: float
    heights_mm: tuple[float, float] | None
    seen_fraction_outside: float

    @classmethod
    def of(cls, D: float, X: np.ndarray, seen: np.ndarray) -> "OverlapHeights":
        """From the points ``X`` of :meth:`_PairFrame.height_line` and whether both cameras see each (``seen``)."""
        n_az = len(_PROBE_AZ)
        nz = len(X) // n_az
        z = X[:nz, 2]
        ok = seen.reshape(n_az, nz).mean(0) >= 0.5
        run = _longest_run(ok)
        return cls(float(D), (float(z[run[0]]), float(z[run[1]])) if run else None,
                   float(ok.sum() - (run[1] - run[0] + 1 if run else 0)) / max(1, len(ok)))

    def to_dict(self) -> dict[str, Any]:
        return {"distance_mm": self.distance_mm, "heights_mm": None if self.heights_mm is None else list(self.heights_mm),
                "seen_fraction_outside": self.seen_fraction_outside, "note": _HEIGHTS_NOTE}


@dataclass(frozen=True)
class BlindZone:
    """At elevation ``elevation_deg`` of the common band (from the midpoint of the viewpoints): the nearest range
    ``nearest_mm`` (from the rig's edge outwards) from which both cameras see the point out to the farthest range
    tried or the wall (None: nowhere inside the room); ``from_edge``: seen already at the edge."""

    elevation_deg: float
    nearest_mm: float | None
    from_edge: bool

    @classmethod
    def of(cls, e: float, X: np.ndarray, seen: np.ndarray, room, rho: np.ndarray) -> "BlindZone":
        """From the points ``X`` of :meth:`_PairFrame.ray` at the ranges ``rho`` and whether both cameras see each."""
        n_az = len(_PROBE_AZ)
        inside = room.contains(X, 1.0).reshape(n_az, -1).all(0)
        ok = seen.reshape(n_az, -1).mean(0) >= 0.5
        ok |= ~inside
        far_ok = np.flip(np.cumprod(np.flip(ok)).astype(bool))      # seen from here out to the far end
        k = int(np.argmax(far_ok)) if far_ok.any() else None
        return cls(float(e), float(rho[k]) if k is not None and inside[k] else None, k == 0)

    def to_dict(self) -> dict[str, Any]:
        return {"elevation_deg": self.elevation_deg, "nearest_mm": self.nearest_mm, "from_edge": self.from_edge}


@dataclass(frozen=True)
class DepthResolution:
    """At range ``range_mm`` (from the midpoint of the viewpoints): the change of the horizontal distance for one
    pixel of either camera's image radius (``step_1px_mm``), its sigma for the pixel noise (``sigma_mm``), and the
    image radii's change per mm of it (``px_per_mm``, one per camera); all None where a camera does not see it."""

    range_mm: float
    step_1px_mm: float | None = None
    sigma_mm: float | None = None
    px_per_mm: tuple[float, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"range_mm": self.range_mm, "step_1px_mm": self.step_1px_mm, "sigma_mm": self.sigma_mm}
        if self.px_per_mm is not None:
            out["px_per_mm"] = list(self.px_per_mm)
        return out


def _depth_at(rr: RealRig, cams: tuple[str, str], sights: dict[str, CameraSight], occ, frame: _PairFrame, e0: float,
              rho0: float, noise_px: float) -> DepthResolution:
    """:class:`DepthResolution` at range ``rho0`` along elevation ``e0`` (rad) and the first probe azimuth."""
    R = frame.R
    a0 = _PROBE_AZ[0]
    u = R @ np.array([math.cos(a0), math.sin(a0), 0.0])
    w = R[:, 2]
    base = frame.centre + rho0 * math.cos(e0) * u + rho0 * math.sin(e0) * w
    h = max(1e-3 * rho0, 0.05)
    pts = np.array([base, base + h * u, base + h * w])
    J = np.zeros((2, 2))
    for i, cam in enumerate(cams):
        ok, px = visible(rr, cam, pts, occ=occ)
        if not ok.all():
            return DepthResolution(float(rho0))
        cpx = sights[cam].centre_px
        rad = np.linalg.norm(px - cpx, axis=1)
        J[i] = [(rad[1] - rad[0]) / h, (rad[2] - rad[0]) / h]
    if abs(np.linalg.det(J)) <= 1e-12:
        return DepthResolution(float(rho0))
    Ji = np.linalg.inv(J)           # d(range, height) / d(radial px of each camera)
    return DepthResolution(float(rho0), float(np.max(np.abs(Ji[0]))), float(noise_px * np.sqrt(np.sum(Ji[0] ** 2))),
                           (float(J[0, 0]), float(J[1, 0])))


# -- making it -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class MirrorMaking:
    """What making one mirror takes (:meth:`of`): its design's name, volume (mm^3, the revolved body less pocket and
    holes), mass (g), reflective area (mm^2), build height from the back face (mm), FDM layers and print time (h,
    :class:`MakeSettings`), body depth (mm) and whether it was derived (``body.depth = "auto"``)."""

    design: str
    volume_mm3: float
    mass_g: float
    surface_area_mm2: float
    height_mm: float
    layers: int
    print_time_h: float
    body_depth_mm: float
    body_depth_auto: bool

    @classmethod
    def of(cls, design, make: MakeSettings) -> "MirrorMaking":
        v = design.revolved_volume_mm3()
        p, bd = design.profile, design.body
        height = float(np.max(p.z(np.linspace(p.aperture_radius, p.outer_radius, 513)))) - bd.back_z
        return cls(design.name, v, v / 1000.0 * make.density_g_cm3, design.surface_area_mm2(), height,
                   int(math.ceil(height / make.layer_height_mm)),
                   v / (make.layer_height_mm * make.line_width_mm * make.speed_mm_s) / 3600.0,
                   float(bd.depth), bool(design.depth_auto))

    def to_dict(self) -> dict[str, Any]:
        return {"design": self.design, "volume_mm3": self.volume_mm3, "mass_g": self.mass_g,
                "surface_area_mm2": self.surface_area_mm2, "height_mm": self.height_mm, "layers": self.layers,
                "print_time_h": self.print_time_h, "body_depth_mm": self.body_depth_mm,
                "body_depth_auto": self.body_depth_auto}


# -- entry point ---------------------------------------------------------------------------------

def _nominal_rig(sc: Scene) -> RealRig:
    """The nominal rig, its lenses focused as the scene's default focus (searched on a coarser grid, see
    :func:`mirrorlab.scene.realise.quick_focus_mm`): the renders' 400-point search is half of a metrics call."""
    import dataclasses

    from ..geometry.lens import ThinLens
    from .realise import quick_focus_mm

    rr = realise(sc.with_pinhole_cameras(), deform=False, assembly=False)
    cams = dict(rr.cameras)
    for cm in sc.rig.cameras:
        f = quick_focus_mm(sc, rr, cm.name)
        if f is not None:
            cams[cm.name] = dataclasses.replace(cams[cm.name], lens=ThinLens(cm.focal_mm, float(cm.f_number), f))
    return dataclasses.replace(rr, scene=sc, cameras=cams)



def design_metrics(scene: str | Scene, distances_mm=DEFAULT_DISTANCES_MM, ranges_mm=DEFAULT_RANGES_MM, *,
                   noise_px: float | None = None, make: MakeSettings = MakeSettings(), printability: bool = False,
                   n_az: int = 72, n_r: int = 160, planned_px: float | None = None) -> DesignMetrics:
    """The figures of merit of ``scene``'s nominal rig (see the module's docstring): overlap heights at the
    horizontal ``distances_mm``, depth resolution at the ranges ``ranges_mm``; each camera's fan of ``n_az`` image
    radii of ``n_r`` rays.

    ``noise_px``: the pixel noise of the depth sigma (default the scene's ``[calibration] detector_noise_px``);
    ``planned_px``: a calibration's own part of its predicted test reprojection, per coordinate (px; e.g. the
    planner's, :func:`mirrorlab.sweep.planned.planned_reprojection_px`), added to the noise in quadrature: a
    calibrated rig's depth sigma.  ``printability``: also export each mirror and check its STL
    (:mod:`mirrorlab.scene.printability`, with ``make``)."""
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
        cams[name], cover[name], maps["cameras"][name] = _camera(rr, name, s, check, foot)
    maps["elevation_bins_deg"] = next(iter(cover.values()))[0] if cover else None
    viewed = list(dict.fromkeys(c.mirror for c in rr.cameras.values()))
    pair = None
    base_noise = sc.calibration.detector_noise_px if noise_px is None else float(noise_px)
    noise = base_noise if planned_px is None else math.hypot(base_noise, planned_px)
    if len(viewed) >= 2:
        pair_cams = tuple(next(c for c in rr.cameras if rr.cameras[c].mirror == m) for m in viewed[:2])
        pair, pm = _pair(rr, pair_cams, sights, cover, occ, distances_mm, ranges_mm, noise)
        pair["planned_reprojection_px"] = planned_px
        maps.update(pm)
    mirrors = {n: MirrorMaking.of(m.design, make).to_dict() for n, m in rr.mirrors.items()}
    pr_out = None
    if printability:
        from .printability import printability_report

        pr_out = {n: printability_report(m.design, make).to_dict() for n, m in rr.mirrors.items()}
    settings = {"distances_mm": [float(v) for v in distances_mm], "ranges_mm": [float(v) for v in ranges_mm],
                "noise_px": noise, "detector_noise_px": base_noise, "fan": [n_az, n_r], "make": make.to_dict(),
                "geometry": "nominal: design surfaces, poses without assembly errors; occlusion by the rig's solids"}
    return DesignMetrics(sc.name, cams, pair, mirrors, check.to_dict(), pr_out, settings, time.perf_counter() - t0, maps)


def _camera(rr: RealRig, name: str, s: CameraSight, check: RigCheck, foot: float
            ) -> tuple[dict[str, Any], tuple[np.ndarray, np.ndarray], dict[str, Any]]:
    """One camera's figures (the JSON's ``cameras.NAME``), its coverage ``(elevation bins, fraction)`` and its maps
    for the plots; ``foot``: the robot's outline radius (mm)."""
    centres, cov = _coverage(s, REGION_STEREO, clear=True)
    _, cov_raw = _coverage(s, REGION_STEREO, clear=False)
    res = _angular_resolution(s)
    el = res["elevation_deg"]
    horizon = np.abs(el) < 1.0
    rad_h = res["radial_px_per_deg"][horizon]
    tan_h = res["tangential_px_per_deg"][horizon]
    finite = lambda a: a[np.isfinite(a)]  # noqa: E731
    figures = {"mirror": s.mirror, "stereo_band_deg": _band(centres, cov, 0.5),
               "stereo_band_full_deg": _band(centres, cov, 0.95),
               "stereo_band_unoccluded_deg": _band(centres, cov_raw, 0.5),
               "clear_fraction": check.cameras.get(name, {}).get("clear_fraction"),
               "radial_px_per_deg_horizon": float(np.median(finite(rad_h))) if finite(rad_h).size else None,
               "tangential_px_per_deg_horizon": float(np.median(finite(tan_h))) if finite(tan_h).size else None,
               **_rim_image(rr, name), "vignetting": _vignetting(rr, name, s).to_dict(), "defocus": _defocus(rr, name),
               "monocular": _monocular(rr, s, foot)}
    return figures, (centres, cov), {"coverage": cov, "coverage_unoccluded": cov_raw, "resolution": res}


def single_mirror_scene(design, *, width: int = 2592, height: int = 1944, focal_mm: float = 6.0,
                        pixel_um: float = 2.2) -> Scene:
    """A one-mirror rig for a design alone: the mirror facing up 1 m above the floor of the default room,
    a pinhole camera at the design's viewpoint looking down its axis (default: the compact rig's
    2592 x 1944 sensor of 2.2 um pixels behind a 6 mm lens)."""
    from ..design.presets import load_design
    from .rig import CameraMount, MirrorMount, Rig

    d = load_design(design)
    rig = Rig(name=f"{d.name}-alone", mirrors=(MirrorMount(name="mirror", design=d, vertex_mm=(0.0, 0.0, 0.0)),),
              cameras=(CameraMount(name="camera", mirror="mirror", width=width, height=height, focal_mm=focal_mm,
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


def _f(v: Any, fmt: str = ".1f") -> str:
    return "-" if v is None else format(v, fmt)


def _camera_line(name: str, c: Mapping[str, Any]) -> str:
    """One camera's line of :meth:`DesignMetrics.summary_lines`."""
    f = _f
    b, u = c["stereo_band_deg"], c["stereo_band_unoccluded_deg"]
    mono = c.get("monocular") or {}
    fl = mono.get("floor")
    return (f"camera {name} (mirror {c['mirror']}): stereo band {f(b and b[0], '+.0f')}..{f(b and b[1], '+.0f')} deg "
            f"(without occlusion {f(u and u[0], '+.0f')}..{f(u and u[1], '+.0f')}), clear {f(c['clear_fraction'], '.0%')}; "
            f"{f(c['radial_px_per_deg_horizon'])} px/deg along elevation, {f(c['tangential_px_per_deg_horizon'])} along azimuth "
            f"at the horizon; rim {c['rim_radius_px']:.0f} px ({c['fill_fraction']:.0%} of the half short side, "
            f"fills it at f = {f(c['focal_fill_mm'], '.2f')} mm)"
            + (f"; floor through the rim from {fl['nearest_mm']:.0f} mm ({fl['nearest_from_outline_mm']:.0f} mm from the outline)" if fl else "")
            + (f"; blur {c['defocus']['blur_median_px']:.1f}/{c['defocus']['blur_worst_px']:.1f} px (median/worst)"
               if c.get("defocus") and c["defocus"].get("blur_worst_px") is not None else ""))


def _pair_lines(p: Mapping[str, Any]) -> list[str]:
    """The pair's lines of :meth:`DesignMetrics.summary_lines`."""
    f = _f
    cb = p["common_band_deg"]
    out = [f"pair {'/'.join(p['cameras'])}: baseline {f(p['baseline_mm'])} mm (viewpoint to viewpoint); common band "
           + (f"{cb[0]:+.0f}..{cb[1]:+.0f} deg ({p['overlap_deg']:.0f} deg)" if cb else "none")
           + f"; blind zone from {f(p['blind_zone_min_mm'], '.0f')} mm (nearest over the band)"]
    for h in p["overlap_heights"]:
        hh = h["heights_mm"]
        out.append(f"  at {h['distance_mm']:.0f} mm both see heights " + (f"{hh[0]:.0f}..{hh[1]:.0f} mm" if hh else "none"))
    out.append("  depth step for 1 px: " + ", ".join(f"{r['range_mm'] / 1000:g} m {f(r['step_1px_mm'], '.1f')} mm" for r in p["depth"]))
    return out
