"""The rig as geometry: mirror surfaces and poses, cameras with intrinsics, poses and the mirror each views.

:class:`RigModel` is the one rig type of the pipeline.  The nominal design
(:meth:`mirrorlab.scene.realise.RealRig.model` with ``nominal=True``), the as-built ground truth
(:meth:`mirrorlab.dataset.Dataset.as_built_rig`, read from what a dataset stores) and a calibration
(``CALIB.json``'s ``state``) all produce one; the calibration solves for one
(:mod:`mirrorlab.calibrate.problem` calls it ``RigState``), the score compares two, the stereo
stage expands panoramas with one.  The scene file's :class:`mirrorlab.scene.rig.Rig` is the
description it is made from.

Frames (see :mod:`mirrorlab.frames`): every pose is in one *reference frame* ``ref``; which one is
the model's business (``frame``): ``"world"`` for a rig read from a dataset, ``"rig"`` for the
scene's rig frame, ``"mirror:<name>"`` for a calibration, whose reference is its first mirror
(``T_ref_mirror[0]`` the identity).  ``T_world_ref`` places it in the world when that is known.
Units: mm, rad, px.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from ..frames import invert_T
from ..surfaces.base import Surface, surface_from_dict
from .camera import PinholeCamera

__all__ = ["RigModel", "T_mirror_cam"]


def T_mirror_cam(T_ref_mirror: np.ndarray, T_ref_cam: np.ndarray) -> np.ndarray:
    """Pose of a camera in the frame of the mirror it views, from both poses in any one frame ``ref``.

    The one definition used by every stage (projection, rendering truth, calibration, stereo)."""
    return invert_T(T_ref_mirror) @ T_ref_cam


def _index(names: tuple[str, ...], key: int | str, what: str) -> int:
    """Position of ``key`` (an index passes through) among ``names``; a ``KeyError`` naming the others."""
    if isinstance(key, (int, np.integer)):
        return int(key)
    if key not in names:
        raise KeyError(f"{what} {key!r} is not in the rig ({what}s: {', '.join(names)})")
    return names.index(key)


@dataclass(frozen=True, eq=False)
class RigModel:
    """Mirrors (surfaces in their own frames) and cameras, all posed in the reference frame.

    Per mirror ``m``: ``mirror_names[m]``, ``surfaces[m]``, ``r_ranges[m]`` (radii of its stereo
    part, mm), ``T_ref_mirror[m]`` (4x4) and, when known, the design hyperbola
    ``hyperbolas[m] = (a, b, r0)`` (mm; the viewpoint of a panorama).  Per camera ``c``:
    ``camera_names[c]``, ``camera_mirror[c]`` (index of the mirror it views), ``intrinsics[c]``,
    ``T_ref_cam[c]`` (4x4).
    """

    mirror_names: tuple[str, ...]
    surfaces: tuple[Surface, ...]
    r_ranges: tuple[tuple[float, float], ...]
    T_ref_mirror: tuple[np.ndarray, ...]
    camera_names: tuple[str, ...]
    camera_mirror: tuple[int, ...]
    intrinsics: tuple[PinholeCamera, ...]
    T_ref_cam: tuple[np.ndarray, ...]
    T_world_ref: np.ndarray | None = None
    hyperbolas: tuple[tuple[float, float, float], ...] | None = None
    source: str = ""          # "nominal", "truth" or "calibration"
    name: str = ""            # the rig's (scene's) name
    frame: str = ""           # what "ref" is: "world", "rig", "mirror:<name>"

    # -- lookup ------------------------------------------------------------------------------
    def mirror_index(self, mirror: int | str) -> int:
        return _index(self.mirror_names, mirror, "mirror")

    def camera_index(self, camera: int | str) -> int:
        return _index(self.camera_names, camera, "camera")

    def mirror_of(self, camera: int | str) -> int:
        """Index of the mirror ``camera`` views."""
        return self.camera_mirror[self.camera_index(camera)]

    def T_mirror_cam(self, camera: int | str) -> np.ndarray:
        c = self.camera_index(camera)
        return T_mirror_cam(self.T_ref_mirror[self.camera_mirror[c]], self.T_ref_cam[c])

    def T_world_mirror(self, mirror: int | str) -> np.ndarray:
        return self._world() @ self.T_ref_mirror[self.mirror_index(mirror)]

    def T_world_cam(self, camera: int | str) -> np.ndarray:
        return self._world() @ self.T_ref_cam[self.camera_index(camera)]

    def _world(self) -> np.ndarray:
        if self.T_world_ref is None:
            raise ValueError(f"rig {self.name!r} ({self.source}) is not placed in the world")
        return self.T_world_ref

    # -- changes of frame and content ----------------------------------------------------------
    def reframed(self, T_new_ref: np.ndarray, frame: str, T_world_new: np.ndarray | None = None) -> "RigModel":
        """The same rig with every pose in a new reference frame ``new`` (``T_new_ref``: old ref in new);
        ``T_world_new``: where ``new`` is in the world, when known exactly (else derived)."""
        if T_world_new is None and self.T_world_ref is not None:
            T_world_new = self.T_world_ref @ invert_T(T_new_ref)
        return replace(self, T_ref_mirror=tuple(T_new_ref @ T for T in self.T_ref_mirror),
                       T_ref_cam=tuple(T_new_ref @ T for T in self.T_ref_cam), T_world_ref=T_world_new, frame=frame)

    def in_mirror_frame(self, mirror: int | str = 0) -> "RigModel":
        """The calibration's convention: the reference frame is mirror ``mirror``'s (default the first)."""
        m = self.mirror_index(mirror)
        return self.reframed(invert_T(self.T_ref_mirror[m]), f"mirror:{self.mirror_names[m]}")

    def with_intrinsics(self, intrinsics: Mapping[str, PinholeCamera]) -> "RigModel":
        return replace(self, intrinsics=tuple(intrinsics.get(n, K) for n, K in zip(self.camera_names, self.intrinsics)))

    # -- serialisation ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "reference_frame": (f"frame of mirror {self.mirror_names[0]!r}" if not self.frame or self.frame.startswith("mirror:")
                                else self.frame),
            "mirrors": [{"name": n, "surface": s.to_dict(), "r_range_mm": list(r), "T_ref_mirror": T.tolist()}
                        for n, s, r, T in zip(self.mirror_names, self.surfaces, self.r_ranges, self.T_ref_mirror)],
            "cameras": [{"name": n, "mirror": self.mirror_names[m], "intrinsics": K.to_dict(), "T_ref_cam": T.tolist()}
                        for n, m, K, T in zip(self.camera_names, self.camera_mirror, self.intrinsics, self.T_ref_cam)],
        }
        if self.hyperbolas is not None:
            for md, h in zip(d["mirrors"], self.hyperbolas):
                md["hyperbola_mm"] = list(h)
        for k in ("source", "name", "frame"):
            if getattr(self, k):
                d[k] = getattr(self, k)
        if self.T_world_ref is not None:
            d["T_world_ref"] = self.T_world_ref.tolist()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RigModel":
        """Inverse of :meth:`to_dict`; reads the ``state`` of every CALIB.json written so far (the extra
        keys are optional)."""
        ms, cs = d["mirrors"], d["cameras"]
        names = tuple(m["name"] for m in ms)
        hyp = (tuple(tuple(float(x) for x in m["hyperbola_mm"]) for m in ms)
               if all("hyperbola_mm" in m for m in ms) else None)
        return cls(names, tuple(surface_from_dict(m["surface"]) for m in ms), tuple(tuple(m["r_range_mm"]) for m in ms),
                   tuple(np.array(m["T_ref_mirror"], float) for m in ms), tuple(c["name"] for c in cs),
                   tuple(names.index(c["mirror"]) for c in cs), tuple(PinholeCamera.from_dict(c["intrinsics"]) for c in cs),
                   tuple(np.array(c["T_ref_cam"], float) for c in cs),
                   T_world_ref=np.array(d["T_world_ref"], float) if d.get("T_world_ref") is not None else None,
                   hyperbolas=hyp, source=str(d.get("source", "")), name=str(d.get("name", "")),
                   frame=str(d.get("frame", "")))
