"""The as-built rig: designs, ground-truth surfaces and actual poses, in world coordinates.

``realise(scene)`` turns a scene file into what the renderer and the
ground-truth projection use: per mirror its design, its ground-truth
surface (the seeded deformation's height field, or the design itself) and
``T_world_mirror`` with the seeded assembly error; per camera its
intrinsics (scaled) and ``T_world_cam``.  Pure numpy, no renderer.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..cache import JSON, Codec, cached, code_identity
from ..deform.assembly import AssemblyErrors
from ..design.mirror import MirrorDesign
from ..design.presets import load_design
from ..errors import InputError
from ..geometry.lens import FocusChoice, ThinLens
from ..geometry.rig import RigModel, T_mirror_cam
from ..surfaces.base import Surface
from ..surfaces.design import DesignSurface
from ..geometry.camera import PinholeCamera
from .scene import Scene

__all__ = ["RealMirror", "RealCamera", "RealRig", "realise", "default_focus_mm", "focus_choice", "band_distances_mm",
           "quick_focus_mm"]


@dataclass(frozen=True, eq=False)
class RealMirror:
    name: str
    design: MirrorDesign
    surface: Surface                 # ground truth (mirror frame, mm)
    T_world_mirror: np.ndarray       # as built
    T_world_mirror_nominal: np.ndarray
    deformation: Any = None          # mirrorlab.deform.Deformation or None
    manufacturing: str | None = None  # name of its own manufacturing class (None: the scene's [deformation] spec)

    @property
    def r_stereo(self) -> tuple[float, float]:
        p = self.design.profile
        return (p.stereo_inner_radius, p.outer_radius)

    @property
    def r_rim(self) -> tuple[float, float] | None:
        p = self.design.profile
        return (p.aperture_radius, p.rim_junction_radius) if p.has_rim else None


@dataclass(frozen=True, eq=False)
class RealCamera:
    name: str
    mirror: str                      # name of the mirror it views
    intrinsics: PinholeCamera        # at the dataset's scale
    T_world_cam: np.ndarray          # as built
    T_world_cam_nominal: np.ndarray
    lens_radius_mm: float
    lens_front_mm: float
    lens_length_mm: float
    body_size_mm: tuple[float, float, float]
    lens: ThinLens | None = None     # None: a pinhole


@dataclass(frozen=True, eq=False)
class RealRig:
    scene: Scene
    mirrors: dict[str, RealMirror]
    cameras: dict[str, RealCamera]
    T_world_rig: np.ndarray
    assembly: AssemblyErrors | None
    scale: float

    def T_mirror_cam(self, camera: str) -> np.ndarray:
        c = self.cameras[camera]
        return T_mirror_cam(self.mirrors[c.mirror].T_world_mirror, c.T_world_cam)

    def model(self, nominal: bool = False, surfaces: Mapping[str, Surface] | None = None) -> RigModel:
        """The rig as geometry (:class:`~mirrorlab.geometry.rig.RigModel`), poses in the world frame.

        ``nominal``: the design surfaces and the poses without assembly errors; else the ground-truth
        surfaces and the poses as built.  ``surfaces``: per mirror name, a surface to use instead."""
        names = tuple(self.mirrors)
        cams = tuple(self.cameras)
        surf = {n: (DesignSurface.of(m.design) if nominal else m.surface) for n, m in self.mirrors.items()}
        surf.update(surfaces or {})
        return RigModel(
            mirror_names=names, surfaces=tuple(surf[n] for n in names),
            r_ranges=tuple(self.mirrors[n].r_stereo for n in names),
            T_ref_mirror=tuple(m.T_world_mirror_nominal if nominal else m.T_world_mirror for m in self.mirrors.values()),
            camera_names=cams, camera_mirror=tuple(names.index(self.cameras[c].mirror) for c in cams),
            intrinsics=tuple(self.cameras[c].intrinsics for c in cams),
            T_ref_cam=tuple(c.T_world_cam_nominal if nominal else c.T_world_cam for c in self.cameras.values()),
            T_world_ref=np.eye(4), hyperbolas=tuple((m.design.profile.a, m.design.profile.b, m.design.profile.r0) for m in self.mirrors.values()),
            source="nominal" if nominal else "truth", name=self.scene.name, frame="world")

    @classmethod
    def from_stored(cls, scene: Scene, d: Mapping[str, Any], surfaces: Mapping[str, Surface]) -> "RealRig":
        """The rig :meth:`to_dict` stored (a dataset's ``manifest.rig``) with its ground-truth ``surfaces``: poses,
        intrinsics, lenses, designs and deformation specs as stored, the cameras' housings from ``scene``; nothing is
        re-drawn from seeds (a deformation's spec is kept, its surface is the stored one)."""
        from ..deform.manufacturing import Deformation, DeformationSpec

        def arr(v) -> np.ndarray:
            return np.array(v, float)

        mirrors = {}
        for n, m in d["mirrors"].items():
            design = MirrorDesign.from_dict(m["design"])
            spec = m.get("deformation")
            mirrors[n] = RealMirror(n, design, surfaces[n], arr(m["T_world_mirror"]), arr(m["T_world_mirror_nominal"]),
                                    None if spec is None else Deformation(design, DeformationSpec.from_dict(spec)),
                                    m.get("manufacturing"))
        cameras = {}
        for n, c in d["cameras"].items():
            cm = scene.rig.camera(n)
            cameras[n] = RealCamera(n, str(c["mirror"]), PinholeCamera.from_dict(c["intrinsics"]), arr(c["T_world_cam"]),
                                    arr(c["T_world_cam_nominal"]), cm.lens_radius_mm, cm.lens_front_mm, cm.lens_length_mm,
                                    cm.body_size_mm, None if c.get("lens") is None else ThinLens.from_dict(c["lens"]))
        asm = None if d.get("assembly") is None else AssemblyErrors.from_dict(d["assembly"])
        return cls(scene, mirrors, cameras, arr(d["T_world_rig"]), asm, float(d["scale"]))

    def to_dict(self) -> dict[str, Any]:
        return {
            "scale": self.scale,
            "T_world_rig": self.T_world_rig.tolist(),
            "assembly": self.assembly.to_dict() if self.assembly else None,
            "mirrors": {n: {"design": m.design.to_dict(), "T_world_mirror": m.T_world_mirror.tolist(),
                            "T_world_mirror_nominal": m.T_world_mirror_nominal.tolist(),
                            "deformation": m.deformation.spec.to_dict() if m.deformation is not None else None,
                            **({"manufacturing": m.manufacturing} if m.manufacturing is not None else {})}
                        for n, m in self.mirrors.items()},
            "cameras": {n: {"mirror": c.mirror, "intrinsics": c.intrinsics.to_dict(), "T_world_cam": c.T_world_cam.tolist(),
                            "T_world_cam_nominal": c.T_world_cam_nominal.tolist(),
                            **({"lens": c.lens.to_dict()} if c.lens is not None else {})}
                        for n, c in self.cameras.items()},
        }


def realise(scene: Scene, scale: float = 1.0, *, deform: bool | None = None, assembly: bool | None = None,
            deform_seed: int | None = None) -> RealRig:
    """Build the as-built rig of ``scene``.  ``deform``/``assembly`` default to the scene's settings;
    ``deform_seed`` overrides the deformation seed (assembly errors keep their own seed)."""
    from ..deform.manufacturing import Deformation, load_deformation_spec

    rig = scene.rig
    src = scene.source
    use_def = scene.deformation.enabled if deform is None else deform
    use_asm = scene.assembly.enabled if assembly is None else assembly
    T_world_rig = rig.T_world_rig
    asm = (AssemblyErrors.sample(scene.assembly.tolerance, scene.assembly.seed,
                                 mirrors=[m.name for m in rig.mirrors], cameras=[c.name for c in rig.cameras])
           if use_asm else None)
    seed = scene.deformation.seed if deform_seed is None else deform_seed
    specs: dict[str, Any] = {}  # one spec per class file, shared by the mirrors made with it

    def spec_of(mirror: str):
        path = str(scene.deformation_spec_path(mirror))
        if path not in specs:
            specs[path] = load_deformation_spec(path, seed)
        return specs[path]

    mirrors: dict[str, RealMirror] = {}
    for i, mm in enumerate(rig.mirrors):
        try:
            design = load_design(scene.design_ref(mm.name))
        except InputError as e:
            raise InputError(f"mirror {mm.name!r}: {e}", field=f"rig.mirrors[{i}].design", source=src) from e
        # each mirror is made by its own manufacturing class (the scene's [deformation] spec unless it names one)
        deformation = Deformation(design, spec_of(mm.name)) if use_def else None
        surf = deformation.ground_truth() if deformation is not None else DesignSurface.of(design)
        T_nom = T_world_rig @ rig.T_rig_mirror(mm.name, design)
        T_act = T_nom @ (asm.T_nominal_actual(f"mirror:{mm.name}") if asm else np.eye(4))
        mirrors[mm.name] = RealMirror(mm.name, design, surf, T_act, T_nom, deformation,
                                      Path(mm.manufacturing).stem if use_def and mm.manufacturing is not None else None)
    cameras: dict[str, RealCamera] = {}
    for cm in rig.cameras:
        m = mirrors[cm.mirror]
        if cm.embedded_in is not None:
            T_nom = mirrors[cm.embedded_in].T_world_mirror_nominal @ cm.T_host_cam()
        else:
            T_nom = m.T_world_mirror_nominal @ cm.mount_in_mirror(m.design.viewpoint_z)
        T_act = T_nom @ (asm.T_nominal_actual(f"camera:{cm.name}") if asm else np.eye(4))
        K = cm.intrinsics().scaled(scale) if scale != 1.0 else cm.intrinsics()
        lens = None
        if cm.f_number is not None:
            # the default focus from the nominal design and poses (full resolution), as focus_choice
            focus = (cm.focus_distance_mm if cm.focus_distance_mm is not None else
                     _rounded_focus(_nominal_focus_choice(scene, cm, float(cm.f_number), mirrors[cm.mirror].design,
                                                          mirrors[cm.mirror].T_world_mirror_nominal, T_nom)))
            lens = ThinLens(cm.focal_mm, float(cm.f_number), float(focus))
        cameras[cm.name] = RealCamera(cm.name, cm.mirror, K, T_act, T_nom, cm.lens_radius_mm, cm.lens_front_mm,
                                      cm.lens_length_mm, cm.body_size_mm, lens)
    return RealRig(scene, mirrors, cameras, T_world_rig, asm, scale)


def band_distances_mm(scene: Scene) -> tuple[float, ...]:
    """World distances (mm from the mirror) over which a lens focus is judged: the board placement's
    distance range, over all its bands (four steps, geometric)."""
    lo, hi = scene.world.placement.distance_range_mm()
    return tuple(float(v) for v in np.geomspace(lo, hi, 4))


def _nominal_focus_choice(scene: Scene, cm, f_number: float, design: MirrorDesign, T_world_mirror_nom: np.ndarray,
                          T_world_cam_nom: np.ndarray, n_grid: int = 400) -> FocusChoice:
    """:class:`~mirrorlab.geometry.lens.FocusChoice` of camera ``cm`` through the nominal ``design`` at
    the nominal poses, full-resolution intrinsics (see :func:`focus_choice`); ``n_grid``: the search's
    coarse grid (400 for the renders; the design metrics use a coarser one).  The same camera on the same design at
    the same relative pose (two identical sensors) gives the same choice: searched once, then read back from the
    cache (:mod:`mirrorlab.cache`, the floats exactly)."""
    import math

    from ..frames import invert_T
    from ..geometry.lens import band_points, default_focus

    T = T_mirror_cam(T_world_mirror_nom, T_world_cam_nom)
    up = invert_T(T_world_mirror_nom)[:3, :3] @ scene.rig.T_world_rig[:3, 2]
    inputs = {"design": design.to_dict(), "intrinsics": cm.intrinsics().to_dict(),
              "T_mirror_cam": np.round(T, 12).tolist(), "up": np.round(up, 12).tolist(), "elevation_deg": list(scene.stereo.panorama_elevation_deg),
              "distances_mm": list(band_distances_mm(scene)), "focal_mm": cm.focal_mm, "f_number": f_number,
              "n_grid": n_grid}

    def search() -> FocusChoice:
        surf = DesignSurface.of(design)
        r = (design.profile.stereo_inner_radius, design.profile.outer_radius)
        el = tuple(math.radians(v) for v in scene.stereo.panorama_elevation_deg)
        try:
            X = band_points(surf, T, r, band_distances_mm(scene), elevation_rad=el, up_mirror=up)
        except ValueError:   # a design that does not image the scene's band (a sweep's variant): its whole stereo part
            X = band_points(surf, T, r, band_distances_mm(scene), up_mirror=up)
        return default_focus(surf, cm.intrinsics(), T, X, r, ThinLens.unfocused(cm.focal_mm, f_number), n_grid=n_grid)

    return cached("focus-choice", inputs, search, code=code_identity(__name__, libraries=("numpy", "scipy")),
                  codec=_FOCUS_CODEC)


def _focus_bytes(c: FocusChoice) -> bytes:
    return JSON.encode([c.focus_distance_mm, c.worst_blur_px, c.median_blur_px, list(c.in_focus_range_mm)])


def _focus_of(data: bytes) -> FocusChoice:
    s, worst, median, (lo, hi) = JSON.decode(data)
    return FocusChoice(float(s), float(worst), float(median), (float(lo), float(hi)))


#: a :class:`~mirrorlab.geometry.lens.FocusChoice` as JSON (its floats exactly, NaN kept) and back
_FOCUS_CODEC = Codec(_focus_bytes, _focus_of)


def _rounded_focus(choice) -> float:
    """A focus choice's distance rounded to 0.1 mm (a lens is focused by hand to about that)."""
    return round(float(choice.focus_distance_mm), 1)


def quick_focus_mm(scene: Scene, rr: "RealRig", camera: str) -> float | None:
    """The focus distance (mm) of ``camera``'s lens for the design metrics: its ``focus_distance_mm``, or the
    default focus searched on a 60-point grid before the same bounded refinement (the renders' default uses
    400 points); None for a pinhole.  ``rr``: the scene's nominal rig."""
    cm = scene.rig.camera(camera)
    if cm.f_number is None:
        return None
    if cm.focus_distance_mm is not None:
        return float(cm.focus_distance_mm)
    c = rr.cameras[camera]
    m = rr.mirrors[c.mirror]
    return _rounded_focus(_nominal_focus_choice(scene, cm, float(cm.f_number), m.design, m.T_world_mirror_nominal,
                                                c.T_world_cam_nominal, n_grid=60))


def focus_choice(scene: Scene, camera: str, f_number: float | None = None):
    """:class:`~mirrorlab.geometry.lens.FocusChoice` of ``camera`` (nominal design and pose, full
    resolution): the focus distance with the smallest worst blur over the stereo band
    (``scene.stereo.panorama_elevation_deg``) at :func:`band_distances_mm`, at the camera's
    ``f_number`` (or the one given)."""
    cm = scene.rig.camera(camera)
    n = f_number if f_number is not None else cm.f_number
    if n is None:
        raise InputError(f"camera {camera!r} has no f_number (a pinhole has no focus)", field="f_number", source=scene.source)
    rr = realise(scene.with_pinhole_cameras(), deform=False, assembly=False)
    cam = rr.cameras[camera]
    m = rr.mirrors[cam.mirror]
    return _nominal_focus_choice(scene, cm, float(n), m.design, m.T_world_mirror_nominal, cam.T_world_cam_nominal)


def default_focus_mm(scene: Scene, camera: str) -> float:
    """The default focus distance (mm) of ``camera``'s thin lens: :func:`focus_choice`'s, rounded to
    0.1 mm (a lens is focused by hand to about that)."""
    return _rounded_focus(focus_choice(scene, camera))
