"""The geometry a panorama is expanded with: nominal (CAD), ground truth (as built), or a calibration.

A :class:`StereoGeometry` holds, per camera, the intrinsics, the surface of the mirror it views
and the poses of both in one *rig frame* (mm), and the panorama frame of each camera: origin
at the viewpoint, ``z`` along the stereo axis (up).  For ``nominal`` and ``truth`` the rig frame
is the scene's rig frame and the viewpoints are the nominal inner foci ``(0, 0, b - c)`` of
the mirrors (so the two geometries share their panorama grids); for a calibration (reference
frame: mirror 0) the axis is the line through the two calibrated viewpoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..frames import apply_T, invert_T, make_T
from ..scene.camera import PinholeCamera
from ..surfaces.base import Surface

__all__ = ["SensorGeometry", "StereoGeometry", "load_geometry", "from_scene", "from_calibration", "expand", "stereo_band",
           "elevation_band"]


@dataclass(frozen=True, eq=False)
class SensorGeometry:
    camera: str
    mirror: str
    intrinsics: PinholeCamera
    surface: Surface
    r_range: tuple[float, float]          # radii (mm) of the stereo (hyperbolic) part
    T_rig_mirror: np.ndarray
    T_rig_cam: np.ndarray
    a: float                              # design hyperbola (mm)
    b: float
    r0: float
    T_rig_pano: np.ndarray

    @property
    def T_mirror_cam(self) -> np.ndarray:
        return invert_T(self.T_rig_mirror) @ self.T_rig_cam

    @property
    def central(self) -> bool:
        return self.r0 == 0.0


@dataclass(frozen=True, eq=False)
class StereoGeometry:
    """Two (or more) sensors in one rig frame; ``source``: ``nominal``, ``truth`` or ``calibration``."""

    rig: str
    source: str
    sensors: dict[str, SensorGeometry]
    T_world_rig: np.ndarray
    origin: str = ""

    def sensor(self, camera: str) -> SensorGeometry:
        if camera not in self.sensors:
            raise InputError(f"camera {camera!r} is not in rig {self.rig!r} (cameras: {', '.join(self.sensors)})",
                             field="--camera", source=self.origin or None)
        return self.sensors[camera]

    def upper_lower(self) -> tuple[str, str]:
        """The two cameras ordered by the height of their viewpoints along the stereo axis."""
        if len(self.sensors) != 2:
            raise InputError(f"stereo needs two cameras, rig {self.rig!r} has {len(self.sensors)}", source=self.origin or None)
        a, b = self.sensors.values()
        axis = a.T_rig_pano[:3, 2]       # heights along the stereo axis (the rig frame's z need not be it)
        za, zb = a.T_rig_pano[:3, 3] @ axis, b.T_rig_pano[:3, 3] @ axis
        return (a.camera, b.camera) if za > zb else (b.camera, a.camera)

    @property
    def baseline_mm(self) -> float:
        up, lo = self.upper_lower()
        return float(np.linalg.norm(self.sensors[up].T_rig_pano[:3, 3] - self.sensors[lo].T_rig_pano[:3, 3]))


def _viewpoint(T_rig_mirror: np.ndarray, a: float, b: float) -> np.ndarray:
    return apply_T(T_rig_mirror, np.array([0.0, 0.0, b - math.hypot(a, b)]))


def _from_real(rr, source: str, origin: str) -> StereoGeometry:
    from ..surfaces.design import DesignSurface

    Tr = invert_T(rr.T_world_rig)
    sensors = {}
    for name, c in rr.cameras.items():
        m = rr.mirrors[c.mirror]
        p = m.design.profile
        T_nom = Tr @ m.T_world_mirror_nominal
        vp = _viewpoint(T_nom, p.a, p.b)
        if source == "nominal":
            surf, T_m, T_c = DesignSurface.of(m.design), T_nom, Tr @ c.T_world_cam_nominal
        else:
            surf, T_m, T_c = m.surface, Tr @ m.T_world_mirror, Tr @ c.T_world_cam
        sensors[name] = SensorGeometry(name, c.mirror, c.intrinsics, surf, (p.stereo_inner_radius, p.outer_radius),
                                       T_m, T_c, p.a, p.b, p.r0, make_T(np.eye(3), vp))
    return StereoGeometry(rr.scene.name, source, sensors, rr.T_world_rig, origin)


def from_scene(scene, source: str = "nominal", scale: float = 1.0) -> StereoGeometry:
    """Nominal (``deform`` and assembly off, design surfaces) or ``truth`` (as realised) geometry."""
    from ..scene.realise import realise
    from ..scene.scene import load_scene

    sc = load_scene(scene)
    if source not in ("nominal", "truth"):
        raise InputError(f"unknown geometry {source!r} (nominal, truth or a CALIB.json)", field="--geometry")
    rr = realise(sc, scale=scale) if source == "truth" else realise(sc, scale=scale, deform=False, assembly=False)
    return _from_real(rr, source, sc.source or sc.name)


def from_calibration(path: str | Path, scene=None) -> StereoGeometry:
    """Geometry of a ``mirrorlab calibrate`` result (CALIB.json); ``scene`` (default: the calibrated
    dataset's ``scene.json``) gives the designs' hyperbolas for the viewpoints."""
    from ..calibrate.problem import RigState
    from ..scene.realise import realise
    from ..scene.scene import load_scene
    from ..serialize import read_json

    path = Path(path)
    doc = read_json(path)
    if "state" not in doc:
        raise InputError("no calibrated state (the calibration failed or this is not a CALIB.json)", field="state",
                         source=str(path))
    st = RigState.from_dict(doc["state"])
    if scene is None:
        ds = Path(doc.get("data", {}).get("dataset", ""))
        scene = ds / "scene.json"
        if not scene.exists():
            raise InputError(f"the calibrated dataset's scene {scene} is not there; pass the rig's scene", field="data.dataset",
                             source=str(path))
    sc = load_scene(scene)
    rn = realise(sc, deform=False, assembly=False)
    if set(st.camera_names) != set(rn.cameras) or set(st.mirror_names) != set(rn.mirrors):
        raise InputError(f"calibration of cameras {sorted(st.camera_names)} / mirrors {sorted(st.mirror_names)} does not "
                         f"match rig {sc.name!r} ({sorted(rn.cameras)} / {sorted(rn.mirrors)})", field="state",
                         source=str(path))
    designs = {n: rn.mirrors[n].design.profile for n in st.mirror_names}
    vps = {n: _viewpoint(T, designs[n].a, designs[n].b) for n, T in zip(st.mirror_names, st.T_ref_mirror)}
    # stereo axis: through the two viewpoints, pointing to the one that is higher in the nominal rig
    Tr = invert_T(rn.T_world_rig)
    nominal_z = {n: _viewpoint(Tr @ rn.mirrors[n].T_world_mirror_nominal, designs[n].a, designs[n].b)[2] for n in st.mirror_names}
    hi, lo = sorted(st.mirror_names, key=lambda n: -nominal_z[n])[:2]
    z = vps[hi] - vps[lo]
    z /= np.linalg.norm(z)
    # x: the reference frame's direction that is the rig's x in the nominal rig, made orthogonal to z
    T_rig_ref = Tr @ rn.mirrors[st.mirror_names[0]].T_world_mirror_nominal
    x_ref = T_rig_ref[:3, :3].T @ np.array([1.0, 0.0, 0.0])
    x = x_ref - z * (x_ref @ z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    sensors = {}
    for ci, name in enumerate(st.camera_names):
        mi = st.camera_mirror[ci]
        mn = st.mirror_names[mi]
        p = designs[mn]
        sensors[name] = SensorGeometry(name, mn, st.intrinsics[ci], st.surfaces[mi], tuple(st.r_ranges[mi]),
                                       st.T_ref_mirror[mi], st.T_ref_cam[ci], p.a, p.b, p.r0, make_T(R, vps[mn]))
    return StereoGeometry(sc.name, "calibration", sensors, rn.T_world_rig @ T_rig_ref, str(path))


def elevation_band(geometry: StereoGeometry, camera: str, n_radii: int = 64, n_azimuths: int = 16) -> tuple[float, float]:
    """Elevations (deg, panorama frame of ``camera``) that its mirror's stereo part images: the
    reflected rays of pixels across the radii ``r_range`` (non-central: ray directions)."""
    from ..geometry.rays import intersect_surface, reflect

    s = geometry.sensor(camera)
    T_mc = s.T_mirror_cam
    c = T_mc[:3, 3]
    r = np.linspace(s.r_range[0], s.r_range[1], n_radii)
    phi = np.linspace(-np.pi, np.pi, n_azimuths, endpoint=False)
    R, PHI = np.meshgrid(r, phi)
    # aim the camera rays at the nominal surface points, then intersect the actual surface
    z = s.surface.sag(R, PHI)
    target = np.stack([R * np.cos(PHI), R * np.sin(PHI), z], -1)
    d = target - c
    hit = intersect_surface(s.surface, np.broadcast_to(c, d.shape), d / np.linalg.norm(d, axis=-1, keepdims=True))
    out = reflect(d / np.linalg.norm(d, axis=-1, keepdims=True), hit.normal)
    rr = np.hypot(hit.point[..., 0], hit.point[..., 1])
    ok = hit.converged & (rr >= s.r_range[0]) & (rr <= s.r_range[1])
    if not ok.any():
        raise InputError(f"camera {camera!r} sees no part of its mirror's stereo region", source=geometry.origin or None)
    d_pano = (out[ok] @ s.T_rig_mirror[:3, :3].T) @ s.T_rig_pano[:3, :3]
    el = np.degrees(np.arcsin(np.clip(d_pano[:, 2] / np.linalg.norm(d_pano, axis=1), -1, 1)))
    return float(el.min()), float(el.max())


def stereo_band(geometry: StereoGeometry, margin_deg: float = 0.3) -> tuple[float, float]:
    """The elevations (deg) both sensors image with their stereo parts, ``margin_deg`` inside."""
    up, lo = geometry.upper_lower()
    a, b = elevation_band(geometry, up), elevation_band(geometry, lo)
    band = (max(a[0], b[0]) + margin_deg, min(a[1], b[1]) - margin_deg)
    if band[1] <= band[0]:
        raise InputError(f"the two sensors' stereo bands do not overlap ({up}: {a[0]:.1f}..{a[1]:.1f} deg, {lo}: "
                         f"{b[0]:.1f}..{b[1]:.1f} deg)", source=geometry.origin or None)
    return band


def expand(geometry: StereoGeometry, camera: str, spec, method: str = "auto", radius_mm: float = 3000.0,
           extra_top: int = 0, progress=None):
    """The :class:`~.panorama.Expansion` of ``camera``: ``central`` (closed form, hyperbolic mirror with
    the camera at its outer focus), ``model`` (reflection solve on the geometry's surface) or
    ``auto`` (central for a nominal central mirror, model otherwise)."""
    from .panorama import central_expansion, model_expansion

    s = geometry.sensor(camera)
    if method == "auto":
        method = "central" if (s.central and geometry.source == "nominal") else "model"
    if method == "central":
        if not s.central:
            raise InputError(f"mirror {s.mirror!r} is not a central hyperboloid (r0 = {s.r0} mm): the central expansion "
                             "does not apply; use the model-based expansion", field="--method", source=geometry.origin or None)
        return central_expansion(spec, s.a, s.b, s.intrinsics, s.T_mirror_cam, s.T_rig_mirror, s.T_rig_pano, s.r_range,
                                 camera=camera, extra_top=extra_top)
    if method != "model":
        raise InputError(f"unknown expansion method {method!r} (auto, central, model)", field="--method")
    return model_expansion(spec, s.surface, s.intrinsics, s.T_mirror_cam, s.T_rig_mirror, s.T_rig_pano, s.r_range,
                           radius_mm=radius_mm, camera=camera, extra_top=extra_top, progress=progress)


def load_geometry(spec: str, scene=None, scale: float = 1.0) -> StereoGeometry:
    """``spec``: ``nominal`` or ``truth`` (of ``scene``), or the path of a CALIB.json."""
    if spec in ("nominal", "truth"):
        if scene is None:
            raise InputError("a scene is needed for the nominal or ground-truth geometry", field="--rig")
        return from_scene(scene, spec, scale)
    p = Path(spec)
    if p.suffix == ".json" and p.exists():
        return from_calibration(p, scene)
    raise InputError(f"{spec!r} is neither nominal, truth nor an existing CALIB.json", field="--geometry")
