"""Rigs: mirrors, cameras and the parts that hold them, as plain data.

Frames (see :mod:`mirrorlab.frames`): the rig frame has ``z`` up along the
stereo axis; ``T_world_rig`` places the rig in the room, ``T_rig_mirror``
each mirror (mirror frame: origin at the vertex, ``+z`` towards the camera
that looks at it), ``T_mirror_cam`` each camera relative to the mirror it
views.  Nominal poses come from the file; as-built poses add the seeded
assembly errors of :mod:`mirrorlab.deform.assembly`
(``T_rig_part_actual = T_rig_part @ T_nominal_actual``).  mm and radians
inside; degrees only in file fields whose names end in ``_deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..frames import make_T, rotation_from_rotvec
from ..design.mirror import MirrorDesign
from ..geometry.camera import PinholeCamera

#: colour filter arrays a camera may have (the top-left 2 x 2 pixels, row by row)
BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")

__all__ = ["BAYER_PATTERNS", "MirrorMount", "CameraMount", "Part", "Rig", "frame_from_axis"]


def frame_from_axis(axis: np.ndarray, clocking: float = 0.0) -> np.ndarray:
    """Rotation ``(3, 3)`` whose ``z`` column is ``axis``; ``x`` is the parent's ``x`` (or ``y``)
    projected perpendicular to it, then turned by ``clocking`` (rad) about ``z``."""
    z = np.asarray(axis, float)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - np.dot(ref, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return R @ rotation_from_rotvec(np.array([0.0, 0.0, clocking]))


def _vec3(v, name: str) -> np.ndarray:
    a = np.asarray(v, float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"expected 3 finite numbers, got {v!r}", field=name)
    return a


@dataclass(frozen=True)
class MirrorMount:
    """A mirror of the rig: its design (preset name, file, or a :class:`~mirrorlab.design.mirror.MirrorDesign`
    object, written inline in a scene file as a table) and nominal pose in the rig frame.

    ``axis``: direction of the mirror's ``+z`` (towards the camera viewing it) in rig coordinates.
    Position: ``vertex_mm`` (the mirror frame's origin), or ``viewpoint_mm`` (where its viewpoint goes:
    the design's inner focus ``z = b - c`` on its axis; the vertex follows), or neither when the rig gives
    ``baseline_mm``: then the rig is stacked on its ``z`` axis with the first mirror's viewpoint at
    ``+baseline/2`` and the second's at ``-baseline/2`` (see :meth:`Rig.T_rig_mirror`).
    ``manufacturing``: how it was made, a manufacturing class (a spec in ``cad/deformations/`` by
    name, or a path relative to the scene file); None: the scene's ``[deformation] spec``.
    """

    name: str
    design: str | MirrorDesign
    vertex_mm: tuple[float, float, float] | None = None
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    clocking_deg: float = 0.0
    material: str = "Cr"
    manufacturing: str | None = None
    viewpoint_mm: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        a = _vec3(self.axis, "axis")
        if np.linalg.norm(a) < 1e-9:
            raise InputError("axis must not be zero", field="axis")
        if self.vertex_mm is not None and self.viewpoint_mm is not None:
            raise InputError("give vertex_mm or viewpoint_mm, not both", field="viewpoint_mm")
        for name in ("vertex_mm", "viewpoint_mm"):
            if getattr(self, name) is not None:
                _vec3(getattr(self, name), name)

    @property
    def R_rig_mirror(self) -> np.ndarray:
        return frame_from_axis(np.array(self.axis), math.radians(self.clocking_deg))

    @property
    def T_rig_mirror(self) -> np.ndarray:
        """The nominal pose from ``vertex_mm`` (a mount placed by its viewpoint needs its design: use
        :meth:`Rig.T_rig_mirror`)."""
        if self.vertex_mm is None:
            raise InputError("placed by its viewpoint: its pose needs the design (Rig.T_rig_mirror)", field="vertex_mm")
        return make_T(self.R_rig_mirror, np.array(self.vertex_mm))


@dataclass(frozen=True)
class CameraMount:
    """A camera looking at ``mirror``: intrinsics, nominal pose relative to that mirror, body.

    Nominal pose: pinhole on the mirror axis at ``distance_mm`` from the vertex
    (default: the design's ``viewpoint_z``), optical axis along the mirror's
    ``-z``; then ``decentre_mm`` (x, y in the mirror frame), ``tilt_deg``
    (about the camera's x and y) and ``roll_deg`` (about its optical axis).
    A camera embedded in another mirror (Jud et al.) names it in ``embedded_in``
    instead: its pinhole sits ``embed_depth_mm`` behind that host mirror's vertex on
    the host's axis, looking along the host's ``+z`` (towards the mirror it views),
    so it follows its host when the baseline changes.
    Intrinsics: ``focal_mm`` and ``pixel_um`` (square pixels) unless ``fx`` is
    given; principal point centred unless ``cx``/``cy`` are given.
    Lens: a pinhole unless ``f_number`` is given; then a thin lens of ``focal_mm`` at that f-number
    focused at ``focus_distance_mm`` (pupil to the plane in focus, mm), or, without it, at the
    distance that minimises the worst defocus blur over the rig's stereo band
    (:func:`mirrorlab.scene.realise.default_focus_mm`).
    Body (occluder, camera frame, mm): a lens barrel of ``lens_radius_mm``
    from ``lens_front_mm`` behind the pinhole over ``lens_length_mm``, then a
    housing box ``body_size_mm`` (x, y, z) behind the barrel.
    ``bayer``: the colour filter array of a colour sensor (``RGGB``, ``BGGR``, ``GRBG``, ``GBRG``:
    the colours of the top-left 2 x 2 pixels, row by row); absent: every pixel sees R, G and B.
    """

    name: str
    mirror: str
    width: int
    height: int
    focal_mm: float = 0.0
    pixel_um: float = 0.0
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    distance_mm: float | None = None
    embedded_in: str | None = None
    embed_depth_mm: float = 8.0
    decentre_mm: tuple[float, float] = (0.0, 0.0)
    tilt_deg: tuple[float, float] = (0.0, 0.0)
    roll_deg: float = 0.0
    lens_radius_mm: float = 6.0
    lens_front_mm: float = 0.5
    lens_length_mm: float = 10.0
    body_size_mm: tuple[float, float, float] = (30.0, 30.0, 20.0)
    model: str = ""
    f_number: float | None = None
    focus_distance_mm: float | None = None
    bayer: str | None = None

    def __post_init__(self) -> None:
        if self.bayer is not None and self.bayer not in BAYER_PATTERNS:
            raise InputError(f"unknown Bayer pattern {self.bayer!r} (one of {', '.join(BAYER_PATTERNS)}, or leave it out "
                             "for a monochrome sensor)", field="bayer")
        if self.fx is None and not (self.focal_mm > 0 and self.pixel_um > 0):
            raise InputError("give focal_mm and pixel_um (both > 0), or fx", field="focal_mm")
        if self.lens_front_mm <= 0:
            raise InputError("must be > 0 (the lens would cut the pinhole)", field="lens_front_mm")
        if self.focus_distance_mm is not None and self.f_number is None:
            raise InputError("a focus distance needs an aperture: give f_number too (or neither, for a pinhole)",
                             field="focus_distance_mm")
        if self.f_number is not None:
            if not self.focal_mm > 0:
                raise InputError("a thin lens needs focal_mm (the aperture is focal_mm / f_number)", field="f_number")
            from ..geometry.lens import ThinLens

            # the same checks as the lens itself (f-number >= 0.5, focus beyond the focal length)
            (ThinLens(self.focal_mm, self.f_number, self.focus_distance_mm) if self.focus_distance_mm is not None
             else ThinLens.unfocused(self.focal_mm, self.f_number))

    def intrinsics(self) -> PinholeCamera:
        if self.fx is not None:
            fy = self.fy if self.fy is not None else self.fx
            return PinholeCamera(self.width, self.height, self.fx, fy,
                                 (self.width - 1) / 2.0 if self.cx is None else self.cx,
                                 (self.height - 1) / 2.0 if self.cy is None else self.cy, self.dist)
        return PinholeCamera.from_lens(self.width, self.height, self.focal_mm, self.pixel_um, self.cx, self.cy, self.dist)

    def _turn(self) -> np.ndarray:
        tx, ty = (math.radians(v) for v in self.tilt_deg)
        return make_T(rotation_from_rotvec(np.array([tx, ty, 0.0])) @ rotation_from_rotvec(np.array([0.0, 0.0, math.radians(self.roll_deg)])))

    def T_host_cam(self) -> np.ndarray:
        """Nominal ``(4, 4)`` pose of an embedded camera in its host mirror's frame (mm)."""
        return make_T(np.eye(3), [self.decentre_mm[0], self.decentre_mm[1], -self.embed_depth_mm]) @ self._turn()

    def mount_in_mirror(self, viewpoint_z: float) -> np.ndarray:
        """Where the mount description puts this camera: its nominal ``(4, 4)`` pose in the frame of the
        mirror it views (mm), pinhole at ``viewpoint_z`` unless ``distance_mm`` is given.  (The pose of a
        built rig's camera in its mirror is :meth:`mirrorlab.geometry.rig.RigModel.T_mirror_cam`.)"""
        dz = viewpoint_z if self.distance_mm is None else self.distance_mm
        base = make_T(np.diag([1.0, -1.0, -1.0]), [self.decentre_mm[0], self.decentre_mm[1], dz])
        return base @ self._turn()


@dataclass(frozen=True)
class Part:
    """A non-reflective occluder: ``cylinder`` (``p0_mm`` to ``p1_mm``, ``radius_mm``) or
    ``box`` (``centre_mm``, ``size_mm``, axis-aligned in its ``frame``), in the ``rig`` or ``world`` frame.

    ``shade``: its self-lit grey level (0 black .. 1 white).  ``attached_to``: the part it is fixed to,
    ``camera:NAME``, ``mirror:NAME`` or ``part:NAME`` (a holder's arm screwed to a camera body): the rig
    check accepts that the two touch or overlap.
    """

    name: str
    kind: str
    frame: str = "rig"
    p0_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    p1_mm: tuple[float, float, float] = (0.0, 0.0, 1.0)
    radius_mm: float = 1.0
    centre_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    size_mm: tuple[float, float, float] = (1.0, 1.0, 1.0)
    shade: float = 0.15
    note: str = ""
    attached_to: str = ""


    def __post_init__(self) -> None:
        if self.kind not in ("cylinder", "box"):
            raise InputError(f"unknown part kind {self.kind!r} (cylinder, box)", field="kind")
        if self.frame not in ("rig", "world"):
            raise InputError(f"frame must be 'rig' or 'world', got {self.frame!r}", field="frame")
        if self.kind == "cylinder" and (self.radius_mm <= 0 or np.allclose(self.p0_mm, self.p1_mm)):
            raise InputError("a cylinder needs radius_mm > 0 and p0_mm != p1_mm", field="radius_mm")
        if self.kind == "box" and min(self.size_mm) <= 0:
            raise InputError("a box needs positive size_mm", field="size_mm")
        if self.attached_to and self.attached_to.split(":")[0] not in ("camera", "mirror", "part"):
            raise InputError(f"must be camera:NAME, mirror:NAME or part:NAME, got {self.attached_to!r}", field="attached_to")


@dataclass(frozen=True)
class Rig:
    """Mirrors, cameras and parts; ``position_mm``/``yaw_deg`` place the rig frame in the world."""

    name: str
    mirrors: tuple[MirrorMount, ...]
    cameras: tuple[CameraMount, ...]
    parts: tuple[Part, ...] = ()
    position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    baseline_mm: float | None = None     # stereo baseline: viewpoint to viewpoint (checked by the rig check)
    description: str = ""

    def __post_init__(self) -> None:
        names = [m.name for m in self.mirrors]
        if len(set(names)) != len(names):
            raise InputError(f"mirror names must be unique, got {names}", field="mirrors")
        cams = [c.name for c in self.cameras]
        if len(set(cams)) != len(cams):
            raise InputError(f"camera names must be unique, got {cams}", field="cameras")
        if not self.cameras:
            raise InputError("a rig needs at least one camera", field="cameras")
        for i, c in enumerate(self.cameras):
            if c.embedded_in is not None and c.embedded_in not in names:
                raise InputError(f"camera {c.name!r} is embedded in mirror {c.embedded_in!r}, which the rig does not have",
                                 field=f"cameras[{i}].embedded_in")
            if c.embedded_in is not None and c.distance_mm is not None:
                raise InputError("give either embedded_in or distance_mm, not both", field=f"cameras[{i}].distance_mm")
            if c.mirror not in names:
                raise InputError(f"camera {c.name!r} views mirror {c.mirror!r}, which the rig does not have "
                                 f"(mirrors: {', '.join(names)})", field=f"cameras[{i}].mirror")
        unplaced = [i for i, m in enumerate(self.mirrors) if m.vertex_mm is None and m.viewpoint_mm is None]
        if unplaced:
            if self.baseline_mm is None or len(self.mirrors) != 2 or len(unplaced) != 2:
                raise InputError("give vertex_mm or viewpoint_mm (or, for a rig of two mirrors neither of which has "
                                 "one, the rig's baseline_mm: stacked on the rig's z axis)",
                                 field=f"mirrors[{unplaced[0]}].vertex_mm")
            if not self.baseline_mm > 0:
                raise InputError(f"must be > 0, got {self.baseline_mm}", field="baseline_mm")

    def T_rig_mirror(self, name: str, design) -> np.ndarray:
        """Nominal ``(4, 4)`` pose of mirror ``name`` in the rig frame (mm), ``design`` its
        :class:`~mirrorlab.design.mirror.MirrorDesign` (for a mount placed by its viewpoint: the vertex is
        the viewpoint less ``(b - c)`` along the axis)."""
        i = next(i for i, m in enumerate(self.mirrors) if m.name == name)
        m = self.mirrors[i]
        if m.vertex_mm is not None:
            return m.T_rig_mirror
        R = m.R_rig_mirror
        p = design.profile
        if m.viewpoint_mm is not None:
            v = np.array(m.viewpoint_mm, float)
        else:   # stacked by the baseline: first mirror's viewpoint up, second's down
            v = np.array([0.0, 0.0, (0.5 if i == 0 else -0.5) * float(self.baseline_mm)])
        return make_T(R, v - R[:, 2] * (p.b - p.c))

    @property
    def T_world_rig(self) -> np.ndarray:
        return make_T(rotation_from_rotvec(np.array([0.0, 0.0, math.radians(self.yaw_deg)])), np.array(self.position_mm))

    def mirror(self, name: str) -> MirrorMount:
        return next(m for m in self.mirrors if m.name == name)

    def camera(self, name: str) -> CameraMount:
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"no camera {name!r} (cameras: {', '.join(c.name for c in self.cameras)})", field="camera")
