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

__all__ = ["describe_rig", "RigDescription", "CameraView"]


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
