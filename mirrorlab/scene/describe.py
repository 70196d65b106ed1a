"""What each camera of a rig sees, for rig design: mirror size in the image, the elevation band of
the stereo part, and the heights at which a point at a given distance is seen by every camera
(the stereo overlap).  Pure numpy on the as-built rig; no renderer (occlusion is not considered)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

import numpy as np

from ..frames import apply_T, invert_T
from ..geometry.projection import backproject, project_points
from ..serialize import DocumentResult
from .realise import RealRig

__all__ = ["describe_rig", "RigDescription", "CameraView", "describe_scene", "SceneDescription", "describe_lenses",
           "LensDescription", "LensChoice"]


def _elevations(rr: RealRig, camera: str, n: int = 256) -> np.ndarray:
    """Elevations (rad, world) of the reflected rays of the stereo part along eight image radii."""
    c = rr.cameras[camera]
    m = rr.mirrors[c.mirror]
    K = c.intrinsics
    T_mc = rr.T_mirror_cam(camera)
    centre = K.project(apply_T(invert_T(c.T_world_cam), m.T_world_mirror[:3, 3]))
    out = []
    for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        t = np.linspace(0, max(K.width, K.height), n)
        px = centre + t[:, None] * [np.cos(a), np.sin(a)]
        px = px[K.in_image(px)]
        bp = backproject(m.surface, K, T_mc, px)
        r = np.hypot(bp.origin[:, 0], bp.origin[:, 1])
        ok = bp.hit & (r >= m.r_stereo[0]) & (r <= m.r_stereo[1])
        d_w = bp.direction[ok] @ m.T_world_mirror[:3, :3].T
        out.append(np.arctan2(d_w[:, 2], np.hypot(d_w[:, 0], d_w[:, 1])))
    return np.concatenate(out)


class CameraView(NamedTuple):
    """What one camera sees of its mirror: the mirror's name, the image size ``(width, height)`` (px), the radius
    of the mirror's outer rim in the image (px, mean over the rim), whether the whole rim is inside the image, and
    the elevation band ``(lowest, highest)`` (deg, world) of the stereo part's reflected rays (None: none seen)."""

    mirror: str
    image: tuple[int, int]
    rim_radius_px: float
    rim_inside_image: bool
    stereo_elevation_deg: tuple[float, float] | None

    def to_dict(self) -> dict[str, Any]:
        el = self.stereo_elevation_deg
        return {"mirror": self.mirror, "image": list(self.image), "rim_radius_px": self.rim_radius_px,
                "rim_inside_image": self.rim_inside_image, "stereo_elevation_deg": None if el is None else list(el)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CameraView":
        el = d["stereo_elevation_deg"]
        return cls(d["mirror"], tuple(d["image"]), float(d["rim_radius_px"]), bool(d["rim_inside_image"]),
                   None if el is None else (float(el[0]), float(el[1])))


#: what the overlap's heights are (kept in the document beside them)
OVERLAP_NOTE = "world z (within the room) seen through the stereo part of every camera at 8 azimuths; occlusion ignored"


@dataclass(frozen=True)
class RigDescription(DocumentResult):
    """What each camera of a rig sees (:func:`describe_rig`; ``mirrorlab scene describe``): per camera its
    :class:`CameraView`, and the world heights ``heights_mm`` ``(lowest, highest)`` (mm; None: nowhere) at which a
    point ``distance_mm`` from the rig axis is seen through the stereo part of every camera."""

    cameras: Mapping[str, CameraView]
    distance_mm: float
    heights_mm: tuple[float, float] | None
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RigDescription":
        h = d["overlap"]["heights_mm"]
        return cls({n: CameraView.from_dict(c) for n, c in d["cameras"].items()}, float(d["overlap"]["distance_mm"]),
                   None if h is None else (float(h[0]), float(h[1])), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab scene describe`` prints of it: a line per camera, then the overlap."""
        out = []
        for name, c in self.cameras.items():
            el = c.stereo_elevation_deg
            out.append(f"camera {name} (views mirror {c.mirror}, {c.image[0]}x{c.image[1]}): mirror rim radius "
                       f"{c.rim_radius_px:.0f} px{'' if c.rim_inside_image else ' (rim leaves the image)'}; "
                       f"stereo part sees elevations {el[0]:+.1f} to {el[1]:+.1f} deg" if el else "no stereo part visible")
        h = self.heights_mm
        out.append(f"at {self.distance_mm:.0f} mm from the axis every camera sees heights "
                   + (f"{h[0]:.0f} to {h[1]:.0f} mm (world z)" if h else "nowhere: no stereo overlap") + " (occlusion ignored)")
        return out


def describe_rig(rr: RealRig, distance_mm: float = 1000.0, *, n_heights: int = 801) -> RigDescription:
    """Per camera: mirror rim radius in the image (px), stereo elevation band (deg); and the heights
    (world z, mm) at which a point ``distance_mm`` from the rig axis is imaged by the stereo part of
    every camera, at eight azimuths (the stereo overlap, ignoring occlusion)."""
    cams = {name: _camera_view(rr, name) for name in rr.cameras}
    axis = rr.T_world_rig[:3, 3]
    room = rr.scene.world.room
    z = np.linspace(max(room.lo[2], axis[2] - 2.5 * distance_mm), min(room.hi[2], axis[2] + 2.5 * distance_mm), n_heights)
    seen_all = np.ones_like(z, bool)
    for az in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        X = np.stack([axis[0] + distance_mm * np.cos(az) * np.ones_like(z),
                      axis[1] + distance_mm * np.sin(az) * np.ones_like(z), z], axis=1)
        for name, c in rr.cameras.items():
            m = rr.mirrors[c.mirror]
            T_mw = invert_T(m.T_world_mirror)
            px, refl = project_points(m.surface, c.intrinsics, T_mw @ c.T_world_cam, apply_T(T_mw, X), m.r_stereo)
            seen_all &= refl.converged & c.intrinsics.in_image(px)
    band = (float(z[seen_all].min()), float(z[seen_all].max())) if seen_all.any() else None
    doc = {"cameras": {n: c.to_dict() for n, c in cams.items()},
           "overlap": {"distance_mm": distance_mm, "heights_mm": None if band is None else list(band), "note": OVERLAP_NOTE}}
    return RigDescription(cams, float(distance_mm), band, doc)


def _camera_view(rr: RealRig, name: str) -> CameraView:
    c = rr.cameras[name]
    m = rr.mirrors[c.mirror]
    K = c.intrinsics
    prof = m.design.profile
    phi = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    rim_m = np.stack([prof.outer_radius * np.cos(phi), prof.outer_radius * np.sin(phi),
                      m.surface.sag(np.full(64, prof.outer_radius), phi)], axis=1)
    rim_px = K.project(apply_T(invert_T(c.T_world_cam) @ m.T_world_mirror, rim_m))
    centre = K.project(apply_T(invert_T(c.T_world_cam), m.T_world_mirror[:3, 3]))
    el = np.degrees(_elevations(rr, name))
    return CameraView(c.mirror, (K.width, K.height), float(np.mean(np.linalg.norm(rim_px - centre, axis=1))),
                      bool(np.all(K.in_image(rim_px))), (float(el.min()), float(el.max())) if el.size else None)


@dataclass(frozen=True)
class SceneDescription(DocumentResult):
    """``mirrorlab scene describe``: what each camera of a scene's rig sees (:class:`RigDescription`) and the rig
    check (:class:`~mirrorlab.scene.rigcheck.RigCheck`); its JSON is :meth:`to_dict`."""

    rig: RigDescription
    check: Any
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @property
    def ok(self) -> bool:
        return bool(self.check.ok)

    def summary_lines(self) -> list[str]:
        c = self.check
        return self.rig.summary_lines() + [
            f"rig check: {'passed' if c.ok else 'REFUSED'} ({len(c.problems)} problems, {len(c.warnings)} warnings; "
            f"occlusion, collisions and the baseline: mirrorlab design metrics for the figures with occlusion)"
        ] + [f"  problem {p.field}: {p.message}" for p in c.problems]


def describe_scene(scene, *, distance_mm: float = 1000.0, deform: bool = False) -> SceneDescription:
    """:func:`describe_rig` of ``scene``'s as-built rig (``deform``: with its deformed surfaces, else the designs),
    with the geometric rig check that render, design metrics and sweep apply (occlusion included)."""
    from .realise import realise
    from .rigcheck import check_rig_geometry
    from .scene import load_scene

    if not distance_mm > 0:
        from ..errors import InputError

        raise InputError(f"must be > 0, got {distance_mm:g}", field="--distance")
    sc = load_scene(scene)
    rr = realise(sc, deform=deform)
    d = describe_rig(rr, distance_mm=distance_mm)
    c = check_rig_geometry(rr)
    doc = {"schema": "mirrorlab.scene-describe/1", "scene": scene if isinstance(scene, str) else sc.name, "deform": deform,
           **d.to_dict(),
           "rig_check": c.to_dict()}
    return SceneDescription(d, c, doc)


class LensChoice(NamedTuple):
    """A camera's lens at one f-number: the default focus and the blur it leaves (``mirrorlab scene lens``)."""

    camera: str
    f_number: float | None              # None: a pinhole
    focus_distance_mm: float | None
    scene_focus_mm: float | None
    median_blur_px: float | None
    worst_blur_px: float | None
    in_focus_range_mm: tuple[float, float] | None

    def line(self) -> str:
        if self.f_number is None:
            return f"  {self.camera}: pinhole (no f_number)"
        given = f", scene focus {self.scene_focus_mm:g} mm" if self.scene_focus_mm is not None else ""
        return (f"  {self.camera}: f/{self.f_number:g}: default focus {self.focus_distance_mm:.1f} mm{given}; blur over "
                f"the band median {self.median_blur_px:.2f} px, worst {self.worst_blur_px:.2f} px; virtual images at "
                f"{self.in_focus_range_mm[0]:.1f} .. {self.in_focus_range_mm[1]:.1f} mm")


@dataclass(frozen=True)
class LensDescription:
    """Each camera's lens of a scene: the stereo band and its distances, and per camera and f-number a
    :class:`LensChoice`."""

    scene: str
    band_deg: tuple[float, float]
    distances_mm: tuple[float, ...]
    choices: tuple[LensChoice, ...]

    def summary_lines(self) -> list[str]:
        d = self.distances_mm
        return [f"{self.scene}: stereo band {self.band_deg[0]:g} .. {self.band_deg[1]:g} deg, distances {d[0]:.0f} .. "
                f"{d[-1]:.0f} mm (full resolution)"] + [c.line() for c in self.choices]


def describe_lenses(scene, f_numbers: tuple[float, ...] | None = None) -> LensDescription:
    """Each camera's default focus (the minimax of the blur over the stereo band) and the blur it leaves, at its own
    f-number or at each of ``f_numbers``."""
    from .realise import band_distances_mm, focus_choice
    from .scene import load_scene

    sc = load_scene(scene)
    out = []
    for cm in sc.rig.cameras:
        ns = tuple(f_numbers) if f_numbers else ((cm.f_number,) if cm.f_number else ())
        if not ns:
            out.append(LensChoice(cm.name, None, None, None, None, None, None))
        for n in ns:
            fc = focus_choice(sc, cm.name, n)
            out.append(LensChoice(cm.name, float(n), float(fc.focus_distance_mm), cm.focus_distance_mm,
                                  float(fc.median_blur_px), float(fc.worst_blur_px),
                                  (float(fc.in_focus_range_mm[0]), float(fc.in_focus_range_mm[1]))))
    return LensDescription(sc.name, tuple(sc.stereo.panorama_elevation_deg), band_distances_mm(sc), tuple(out))
