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
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import InputError
from ..frames import apply_T, invert_T, make_T
from ..geometry.camera import PinholeCamera
from ..geometry.rig import RigModel
from ..surfaces.base import Surface

__all__ = ["SensorGeometry", "StereoGeometry", "GeometrySource", "load_geometry", "from_rigs", "from_dataset", "from_real",
           "from_scene", "from_calibration", "expand", "stereo_band", "elevation_band", "rim_points_px", "rim_centre_px",
           "with_image_centres", "CENTRED"]

#: the nominal geometry with each camera's image centre measured from its image (:func:`with_image_centres`)
CENTRED = "nominal-centred"


@dataclass(frozen=True, eq=False)
class SensorGeometry:
    """One camera of a :class:`StereoGeometry`: a view into its :class:`~mirrorlab.geometry.rig.RigModel`
    (nothing stored twice) and the camera's panorama frame ``T_rig_pano``."""

    rig_model: RigModel
    index: int
    T_rig_pano: np.ndarray

    @property
    def camera(self) -> str:
        return self.rig_model.camera_names[self.index]

    @property
    def _m(self) -> int:
        return self.rig_model.camera_mirror[self.index]

    @property
    def mirror(self) -> str:
        return self.rig_model.mirror_names[self._m]

    @property
    def intrinsics(self) -> PinholeCamera:
        return self.rig_model.intrinsics[self.index]

    @property
    def surface(self) -> Surface:
        return self.rig_model.surfaces[self._m]

    @property
    def r_range(self) -> tuple[float, float]:
        """Radii (mm) of the stereo (hyperbolic) part."""
        return tuple(self.rig_model.r_ranges[self._m])

    @property
    def T_rig_mirror(self) -> np.ndarray:
        return self.rig_model.T_ref_mirror[self._m]

    @property
    def T_rig_cam(self) -> np.ndarray:
        return self.rig_model.T_ref_cam[self.index]

    @property
    def T_mirror_cam(self) -> np.ndarray:
        return self.rig_model.T_mirror_cam(self.index)

    @property
    def a(self) -> float:          # design hyperbola (mm)
        return self.rig_model.hyperbolas[self._m][0]

    @property
    def b(self) -> float:
        return self.rig_model.hyperbolas[self._m][1]

    @property
    def r0(self) -> float:
        return self.rig_model.hyperbolas[self._m][2]

    @property
    def central(self) -> bool:
        return self.r0 == 0.0


@dataclass(frozen=True, eq=False)
class StereoGeometry:
    """A rig model in its *rig frame* and the panorama frame of each camera; ``source``: ``nominal``,
    ``truth`` or ``calibration`` (the model's); ``origin``: where it was read from."""

    model: RigModel
    T_rig_pano: Mapping[str, np.ndarray]
    origin: str = ""
    panorama_band_deg: tuple[float, float] = (-50.0, 50.0)   # the scene's default panorama band (stereo settings)

    def __post_init__(self) -> None:
        if self.model.hyperbolas is None:
            raise ValueError("a stereo geometry needs each mirror's design hyperbola (the panorama viewpoints)")
        object.__setattr__(self, "sensors", {c: SensorGeometry(self.model, i, np.asarray(self.T_rig_pano[c], float))
                                             for i, c in enumerate(self.model.camera_names)})

    @property
    def rig(self) -> str:
        return self.model.name

    @property
    def source(self) -> str:
        return self.model.source

    @property
    def T_world_rig(self) -> np.ndarray:
        return self.model.T_world_ref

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


def from_rigs(model: RigModel, nominal: RigModel, T_world_rig: np.ndarray, origin: str = "",
              band: tuple[float, float] = (-50.0, 50.0)) -> StereoGeometry:
    """Geometry of ``model`` (nominal or truth, world frame) in the scene's rig frame (``T_world_rig``); the
    panorama viewpoints are the nominal inner foci of ``nominal`` (so nominal and truth share their grids)."""
    if model.frame != "world" or nominal.frame != "world":
        raise ValueError("from_rigs takes rig models in the world frame")
    T_rig_world = invert_T(T_world_rig)
    m_rig = model.reframed(T_rig_world, "rig", T_world_rig)
    n_rig = nominal.reframed(T_rig_world, "rig", T_world_rig)
    pano = {}
    for c in m_rig.camera_names:
        m = n_rig.mirror_of(c)
        a, b, _ = n_rig.hyperbolas[m]
        pano[c] = make_T(np.eye(3), _viewpoint(n_rig.T_ref_mirror[m], a, b))
    return StereoGeometry(m_rig, pano, origin, tuple(band))


def from_dataset(ds, source: str = "nominal") -> StereoGeometry:
    """``nominal`` (design surfaces, poses without assembly errors) or ``truth`` (exactly as rendered:
    :meth:`mirrorlab.dataset.Dataset.as_built_rig`) geometry of a rendered dataset."""
    if source not in ("nominal", "truth"):
        raise InputError(f"unknown geometry {source!r} (nominal, truth or a CALIB.json)", field="--geometry")
    nominal = ds.nominal_rig()
    return from_rigs(nominal if source == "nominal" else ds.as_built_rig(), nominal, ds.T_world_rig, str(ds.folder),
                     ds.scene().stereo.panorama_elevation_deg)


def from_scene(scene, source: str = "nominal", scale: float = 1.0) -> StereoGeometry:
    """Nominal or ``truth`` geometry of a scene *file* (no dataset): the truth is the scene's own
    as-built rig (its deformation and assembly settings).  For images of a rendered dataset use
    :func:`from_dataset`, which reads the truth the dataset was rendered with."""
    from ..scene.realise import realise
    from ..scene.scene import load_scene

    sc = load_scene(scene)
    if source not in ("nominal", "truth"):
        raise InputError(f"unknown geometry {source!r} (nominal, truth or a CALIB.json)", field="--geometry")
    rr = realise(sc, scale=scale) if source == "truth" else realise(sc, scale=scale, deform=False, assembly=False)
    return from_real(rr, source, sc.source or sc.name)


def from_real(rr, source: str, origin: str = "") -> StereoGeometry:
    """Geometry of a realised rig (:class:`~mirrorlab.scene.realise.RealRig`): ``nominal`` or ``truth``."""
    nominal = rr.model(nominal=True)
    return from_rigs(nominal if source == "nominal" else rr.model(nominal=False), nominal, rr.T_world_rig, origin,
                     rr.scene.stereo.panorama_elevation_deg)


def from_calibration(calibration, scene=None) -> StereoGeometry:
    """Geometry of a ``mirrorlab calibrate`` result (a :class:`~mirrorlab.calibrate.calibration.Calibration` or the
    path of its CALIB.json).  The designs' hyperbolas (viewpoints) and the nominal rig (which way is up and x) come
    from ``scene`` when given, else from the calibrated dataset; the calibration is placed in that rig's world by
    its one placement rule (:meth:`~mirrorlab.calibrate.calibration.Calibration.placed`)."""
    from ..calibrate.calibration import Calibration

    cal = calibration if isinstance(calibration, Calibration) else Calibration.load(calibration)
    cal.require_ok()
    if scene is not None:
        from ..scene.realise import realise
        from ..scene.scene import load_scene

        sc = load_scene(scene)
        rn = realise(sc, deform=False, assembly=False)
        nominal, T_world_rig, name, band = rn.model(nominal=True), rn.T_world_rig, sc.name, sc.stereo.panorama_elevation_deg
    else:
        from ..dataset import open as open_dataset

        ds_path = cal.dataset or Path("")
        if not (ds_path / "manifest.json").exists():
            raise InputError(f"the calibrated dataset {ds_path} is not there; pass the rig's scene", field="data.dataset",
                             source=cal.where)
        ds = open_dataset(ds_path)
        nominal, T_world_rig, name = ds.nominal_rig(), ds.T_world_rig, ds.scene_name or ""
        band = ds.scene().stereo.panorama_elevation_deg
    cal.require_rig(nominal.camera_names, nominal.mirror_names, name)
    placed, _how = cal.placed(nominal)
    st = placed
    hyp = {n: nominal.hyperbolas[nominal.mirror_index(n)] for n in st.mirror_names}
    vps = {n: _viewpoint(T, hyp[n][0], hyp[n][1]) for n, T in zip(st.mirror_names, st.T_ref_mirror)}
    # stereo axis: through the two viewpoints, pointing to the one that is higher in the nominal rig
    Tr = invert_T(T_world_rig)
    nominal_z = {n: _viewpoint(Tr @ nominal.T_world_mirror(n), hyp[n][0], hyp[n][1])[2] for n in st.mirror_names}
    hi, lo = sorted(st.mirror_names, key=lambda n: -nominal_z[n])[:2]
    z = vps[hi] - vps[lo]
    z /= np.linalg.norm(z)
    # x: the reference frame's direction that is the rig's x where the calibration is placed, orthogonal to z
    T_rig_ref = Tr @ placed.T_world_ref
    x_ref = T_rig_ref[:3, :3].T @ np.array([1.0, 0.0, 0.0])
    x = x_ref - z * (x_ref @ z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    model = replace(st, hyperbolas=tuple(hyp[n] for n in st.mirror_names), source="calibration", name=name,
                    frame=f"mirror:{st.mirror_names[0]}")
    pano = {c: make_T(R, vps[st.mirror_names[st.camera_mirror[i]]]) for i, c in enumerate(st.camera_names)}
    return StereoGeometry(model, pano, cal.where, tuple(band))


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
        method = "central" if (s.central and geometry.source in ("nominal", CENTRED)) else "model"
    if method == "central":
        if not s.central:
            raise InputError(f"mirror {s.mirror!r} is not a central hyperboloid (r0 = {s.r0} mm): the central expansion "
                             "does not apply; use the model-based expansion", field="--method", source=geometry.origin or None)
        return central_expansion(spec, s.a, s.b, s.intrinsics, s.T_mirror_cam, s.T_rig_mirror, s.T_rig_pano, s.r_range,
                                 camera=camera, extra_top=extra_top)
    if method != "model":
        raise InputError(f"unknown expansion method {method!r} (auto, central, model)", field="--method")
    return model_expansion(spec, s, radius_mm=radius_mm, camera=camera, extra_top=extra_top, progress=progress)


def rim_points_px(surface: Surface, intrinsics: PinholeCamera, T_mirror_cam: np.ndarray, radius_mm: float,
                  n: int = 360) -> np.ndarray:
    """Image points ``(n, 2)`` (px) of the mirror's rim, the circle of ``radius_mm`` on ``surface`` (mirror
    frame; ``T_mirror_cam``: the camera in the mirror frame): the outline a rim detector sees."""
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    r = np.full_like(t, float(radius_mm))
    P = np.stack([r * np.cos(t), r * np.sin(t), surface.sag(r, t)], -1)
    p_cam = apply_T(invert_T(T_mirror_cam), P)
    if np.any(p_cam[:, 2] <= 0):
        raise InputError(f"the rim (r = {radius_mm} mm) is not in front of the camera", field="T_mirror_cam")
    return intrinsics.project(p_cam)


def rim_centre_px(surface: Surface, intrinsics: PinholeCamera, T_mirror_cam: np.ndarray, radius_mm: float,
                  n: int = 360) -> tuple[tuple[float, float], float, tuple[float, float]]:
    """Centre of the ellipse through the rim's image (:func:`rim_points_px`; what a perfect rim detector
    returns), its mean semi-axis (px), and the image of the rim plane's axis point ``(0, 0, sag(radius))``
    (mirror frame), which the ellipse centre misses by the perspective bias of a tilted circle."""
    from ..detect.rim import fit_ellipse

    e = fit_ellipse(rim_points_px(surface, intrinsics, T_mirror_cam, radius_mm, n))
    z = float(np.asarray(surface.sag(np.array([float(radius_mm)]), np.array([0.0])))[0])
    axis = intrinsics.project(apply_T(invert_T(T_mirror_cam), np.array([[0.0, 0.0, z]])))[0]
    return e.centre, float(math.sqrt(e.axes[0] * e.axes[1])), (float(axis[0]), float(axis[1]))


def with_image_centres(geometry: StereoGeometry, centres: Mapping[str, tuple[float, float]]) -> StereoGeometry:
    """``geometry`` (nominal) with each camera's principal point moved to ``centres[camera]`` (px): Ozawa et
    al.'s ``(x_c, y_c)``, the image centre a user measures in the picture (the centre of the mirror's
    image, :func:`mirrorlab.detect.rim.detect_rim`).  Surfaces, poses and focal lengths stay nominal;
    ``source`` becomes :data:`CENTRED` (still expanded in closed form)."""
    if geometry.source != "nominal":
        raise InputError(f"image centres replace the nominal geometry's, not the {geometry.source!r} one's",
                         field="--geometry", source=geometry.origin or None)
    m = geometry.model
    missing = set(m.camera_names) - set(centres)
    if missing:
        raise InputError(f"no image centre for camera(s) {sorted(missing)}", field="centres", source=geometry.origin or None)
    K = tuple(replace(k, cx=float(centres[c][0]), cy=float(centres[c][1])) for c, k in zip(m.camera_names, m.intrinsics))
    return replace(geometry, model=replace(m, intrinsics=K, source=CENTRED))


@dataclass(frozen=True)
class GeometrySource:
    """Where a stereo geometry comes from, resolved once from the command line's ``--rig`` and ``--geometry``.

    ``kind``: ``calibration`` (``path`` is a CALIB.json), ``dataset`` (``path`` is a rendered dataset
    folder: nominal from its manifest, truth exactly as rendered) or ``scene`` (``path`` is a scene
    name or file: nominal, or the scene's own as-built truth at ``scale``)."""

    kind: str
    path: str
    geometry: str = "nominal"
    scale: float = 1.0
    scene: str | None = None      # for a calibration: the rig (scene or dataset) its designs come from, if given

    @classmethod
    def resolve(cls, rig: str | None, geometry: str = "nominal", near: str | Path | None = None) -> "GeometrySource":
        """``rig``: a CALIB.json, a dataset folder or a scene; without it, the dataset holding ``near``.
        ``geometry``: ``nominal``, ``truth`` or a CALIB.json (which then is the rig)."""
        if geometry not in ("nominal", "truth"):
            if Path(geometry).suffix == ".json" and Path(geometry).is_file():
                return cls("calibration", str(geometry), "calibration", scene=rig)
            raise InputError(f"{geometry!r} is neither nominal, truth nor an existing CALIB.json", field="--geometry")
        if rig is not None:
            p = Path(rig)
            if p.suffix == ".json" and p.is_file():
                from ..serialize import read_json

                if "state" in read_json(p):
                    return cls("calibration", str(p), "calibration")
                if p.name == "manifest.json":
                    return cls("dataset", str(p.parent), geometry)
                return cls("scene", str(p), geometry)
            if p.is_dir() and (p / "manifest.json").is_file():
                return cls("dataset", str(p), geometry)
            return cls("scene", str(rig), geometry)
        found = find_dataset_folder(near) if near is not None else None
        if found is None:
            raise InputError("not inside a rendered dataset: give the rig (--rig SCENE, DATASET or CALIB.json)", field="--rig",
                             source=str(near) if near else None)
        return cls("dataset", str(found), geometry)

    def load(self) -> StereoGeometry:
        if self.kind == "calibration":
            scene = self.scene
            if scene is not None and Path(scene).is_dir() and (Path(scene) / "manifest.json").is_file():
                scene = str(Path(scene) / "scene.json")        # a dataset given as the rig: its scene
            return from_calibration(self.path, scene)
        if self.kind == "dataset":
            from ..dataset import open as open_dataset

            return from_dataset(open_dataset(self.path, kind="rig"), self.geometry)
        return from_scene(self.path, self.geometry, self.scale)


def find_dataset_folder(path: str | Path, levels: int = 4) -> Path | None:
    """The dataset folder (with ``manifest.json``) holding ``path`` (itself or up to ``levels`` parents), or None."""
    p = Path(path).resolve()
    for q in [p] + list(p.parents)[:levels]:
        if (q / "manifest.json").is_file():
            return q
    return None


def load_geometry(spec: str, scene=None, scale: float = 1.0) -> StereoGeometry:
    """``spec``: ``nominal`` or ``truth`` of ``scene`` (a :class:`~mirrorlab.scene.scene.Scene`, a scene
    name or file, or a dataset folder), or the path of a CALIB.json (``scene``: where its designs come from)."""
    if spec not in ("nominal", "truth"):
        p = Path(spec)
        if p.suffix == ".json" and p.exists():
            return from_calibration(p, scene)
        raise InputError(f"{spec!r} is neither nominal, truth nor an existing CALIB.json", field="--geometry")
    if scene is None:
        raise InputError("a scene is needed for the nominal or ground-truth geometry", field="--rig")
    if hasattr(scene, "rig"):        # a Scene value
        return from_scene(scene, spec, scale)
    return replace(GeometrySource.resolve(str(scene), spec), scale=scale).load()
