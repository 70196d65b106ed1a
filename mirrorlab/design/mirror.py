"""Mirror designs: profile (hyperbola + polynomial inner rim), body and mount.

All lengths in millimetres, in the mirror frame of :mod:`mirrorlab.frames`
(origin on the axis at the vertex, ``z`` towards the camera that looks at the
mirror, reflective surface facing ``+z``).

Profile (rotationally symmetric design shape), ``r`` in mm:

* main part, Jud et al. eq. 1 with radial offset ``r0``::

      h(r) = b - (b / a) * sqrt((r - r0)^2 + a^2)

  For ``r0 = 0`` this is the two-sheet hyperboloid
  ``(x^2 + y^2)/a^2 - Z^2/b^2 = -1`` of Ozawa et al. with ``Z = b - z``: its
  foci sit on the axis at ``z = b - c`` (inner, behind the vertex) and
  ``z = b + c`` (outer, where the camera's pinhole belongs), ``c = sqrt(a^2 + b^2)``.

* inner rim on ``aperture_radius <= r < rim_junction_radius``: a second-order
  polynomial with the height and slope of ``h`` at the junction ``r_j``::

      g(r) = h(r_j) + h'(r_j) (r - r_j) + c2 (r - r_j)^2

  ``c2`` is set by the rim's slope ``dz/dr`` at its inner end (the aperture
  edge), ``rim_inner_slope``, which is what a designer chooses: it sets how
  steeply the rim throws the camera's rays past the opposing mirror.

* central aperture of radius ``aperture_radius`` (0: none) through which the
  camera embedded in this mirror looks at the opposing mirror.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import DesignError
from ..serialize import dataclass_from_dict, dataclass_to_dict

__all__ = ["ProfileDesign", "BodyDesign", "MirrorDesign"]


@dataclass(frozen=True)
class ProfileDesign:
    """Rotationally symmetric reflective profile (mm; slopes are dz/dr, dimensionless)."""

    a: float
    b: float
    outer_radius: float
    r0: float = 0.0
    aperture_radius: float = 0.0
    rim_junction_radius: float | None = None
    rim_inner_slope: float | None = None

    # -- derived ---------------------------------------------------------------
    @property
    def c(self) -> float:
        """Focal half-distance ``sqrt(a^2 + b^2)`` of the hyperbola (mm)."""
        return math.hypot(self.a, self.b)

    @property
    def has_rim(self) -> bool:
        return self.rim_junction_radius is not None

    @property
    def inner_radius(self) -> float:
        """Smallest radius of the reflective surface (the aperture edge, mm)."""
        return self.aperture_radius

    @property
    def stereo_inner_radius(self) -> float:
        """Inner radius of the hyperbolic (stereo) part: the rim junction, or the aperture."""
        return self.rim_junction_radius if self.has_rim else self.aperture_radius

    @property
    def rim_c2(self) -> float:
        """Quadratic coefficient ``c2`` of the rim polynomial (1/mm); 0 without a rim."""
        if not self.has_rim:
            return 0.0
        rj = self.rim_junction_radius
        slope_j = float(self.hyperbola_derivs(np.array(rj))[1])
        return (self.rim_inner_slope - slope_j) / (2.0 * (self.aperture_radius - rj))

    # -- evaluation --------------------------------------------------------------
    def hyperbola_derivs(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``h, h', h''`` of the main hyperbola at radii ``r`` (any shape, mm)."""
        u = np.asarray(r, dtype=float) - self.r0
        q = np.sqrt(u * u + self.a * self.a)
        k = self.b / self.a
        return self.b - k * q, -k * u / q, -k * self.a * self.a / q**3

    def derivs(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Profile height ``z``, slope ``dz/dr`` and ``d2z/dr2`` at radii ``r`` (any shape).

        The rim polynomial is used for ``r < rim_junction_radius``; the formula
        is extended beyond the physical surface (inside the aperture, outside the
        outer radius) so that callers can evaluate anywhere.
        """
        r = np.asarray(r, dtype=float)
        z, dz, d2z = self.hyperbola_derivs(r)
        if self.has_rim:
            rj = self.rim_junction_radius
            zj, sj, _ = (float(v) for v in self.hyperbola_derivs(np.array(rj)))
            c2 = self.rim_c2
            u = r - rj
            inner = r < rj
            z = np.where(inner, zj + sj * u + c2 * u * u, z)
            dz = np.where(inner, sj + 2.0 * c2 * u, dz)
            d2z = np.where(inner, 2.0 * c2, d2z)
        return z, dz, d2z

    def z(self, r: np.ndarray) -> np.ndarray:
        """Profile height (mm) at radii ``r`` (mm), any shape."""
        return self.derivs(r)[0]


@dataclass(frozen=True)
class BodyDesign:
    """Printed body behind the reflective surface (mm).

    The back face is the plane ``z = -depth``; ``depth = "auto"`` sizes it from the profile: the
    smallest depth (rounded up to 0.1 mm) that leaves ``min_wall`` under the lowest surface point and over
    the pocket, and keeps the flange below the surface's outer edge (:meth:`MirrorDesign.auto_depth_mm`).  A flange ring of radius
    ``flange_radius`` and thickness ``flange_thickness`` sits at the back with
    ``bolt_count`` through holes on ``bolt_circle_radius``.  A rectangular pocket
    ``pocket_width`` (x) by ``pocket_height`` (y), ``pocket_depth`` deep, opens
    from the back face for the embedded board camera (all zero: no pocket); the
    aperture bore joins it to the reflective surface.
    """

    depth: float | str
    flange_radius: float
    flange_thickness: float
    bolt_count: int = 0
    bolt_circle_radius: float = 0.0
    bolt_hole_diameter: float = 0.0
    pocket_width: float = 0.0
    pocket_height: float = 0.0
    pocket_depth: float = 0.0
    min_wall: float = 1.5

    @property
    def has_pocket(self) -> bool:
        return self.pocket_width > 0 or self.pocket_height > 0 or self.pocket_depth > 0

    @property
    def back_z(self) -> float:
        return -self.depth

    @property
    def flange_top_z(self) -> float:
        return -self.depth + self.flange_thickness

    @property
    def pocket_top_z(self) -> float:
        return -self.depth + self.pocket_depth


@dataclass(frozen=True)
class MirrorDesign:
    """A complete, validated mirror design.

    ``viewpoint_z`` is the design viewpoint: the height (mm, mirror frame) of
    the pinhole of the camera that looks at this mirror.  It defaults to the
    outer focus ``b + c`` for a central profile (``r0 = 0``) and must be given
    otherwise.  The fold-back check and the default rig geometry use it.

    ``viewpoint_z_given`` records which: ``True`` when a value off the focus was
    given (in the design file, or to the constructor or :meth:`replace`),
    ``False`` when it was derived from the profile -- or given exactly at the
    focus ``b + c`` of a central profile, which is the same design.  A derived
    viewpoint follows the profile: :meth:`replace` derives it again (a design
    sweep over ``b`` keeps the camera at the focus); a given one is kept.
    :meth:`to_dict` always writes the value (saved designs and the datasets'
    configuration hashes keep their form), and reading it back keeps the
    distinction because a derived value is exactly ``b + c``.

    ``provenance`` maps dotted field names (``profile.a``) to where the value
    comes from (a paper and its table, or ``assumption: ...``).
    """

    name: str
    profile: ProfileDesign
    body: BodyDesign
    viewpoint_z: float | None = None
    description: str = ""
    provenance: dict[str, str] = field(default_factory=dict)
    viewpoint_z_given: bool = field(init=False, default=True)
    depth_auto: bool = field(init=False, default=False)

    def __post_init__(self) -> None:
        if isinstance(self.body.depth, str):
            if self.body.depth != "auto":
                raise DesignError(f"must be a number (mm) or \"auto\", got {self.body.depth!r}", field="body.depth")
            object.__setattr__(self, "body", dataclasses.replace(self.body, depth=self.auto_depth_mm()))
            object.__setattr__(self, "depth_auto", True)
        at_focus = self.profile.r0 == 0.0 and self.viewpoint_z == self.profile.b + self.profile.c
        object.__setattr__(self, "viewpoint_z_given", self.viewpoint_z is not None and not at_focus)
        if self.viewpoint_z is None:
            if self.profile.r0 != 0.0:
                raise DesignError("required when profile.r0 != 0 (no single focus to default to)", field="viewpoint_z")
            object.__setattr__(self, "viewpoint_z", self.profile.b + self.profile.c)
        _validate(self)

    # -- serialisation -------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain data, as in a design file (``viewpoint_z`` always: a derived one is ``b + c`` exactly,
        which reads back as derived)."""
        d: dict[str, Any] = {"name": self.name, "description": self.description, "viewpoint_z": self.viewpoint_z,
                             "profile": dataclass_to_dict(self.profile), "body": dataclass_to_dict(self.body)}
        if self.depth_auto:   # the value it resolved to, and that it was automatic
            d["provenance"] = {**self.provenance, "body.depth": f"auto: {self.body.depth:g} mm (MirrorDesign.auto_depth_mm)"}
        if self.provenance and "provenance" not in d:
            d["provenance"] = dict(self.provenance)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str | None = None) -> "MirrorDesign":
        """Build and validate a design; errors name ``source`` and the field."""
        try:
            return dataclass_from_dict(cls, data, err=DesignError)
        except DesignError as e:
            raise e.with_source(source) if source else e

    @classmethod
    def load(cls, path: str | Path) -> "MirrorDesign":
        """Load a design file (TOML, see ``cad/README.md``)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise DesignError(f"invalid TOML: {e}", source=str(path)) from e
        except OSError as e:
            raise DesignError(f"cannot read design file: {e.strerror}", source=str(path)) from e
        return cls.from_dict(data, source=str(path))

    def save(self, path: str | Path) -> Path:
        import tomli_w

        path = Path(path)
        path.write_text(tomli_w.dumps(_drop_none(self.to_dict())))
        return path

    def replace(self, **changes: Any) -> "MirrorDesign":
        """Copy with top-level fields changed (``profile=``, ``body=``, ...), re-validated.

        A derived ``viewpoint_z`` is derived again from the new profile; a given one is kept.
        ``viewpoint_z=value`` gives one, ``viewpoint_z=None`` asks for the derived one.  (Use this,
        not :func:`dataclasses.replace`, which passes the current value on as given.)
        """
        if "viewpoint_z" not in changes and not self.viewpoint_z_given:
            changes["viewpoint_z"] = None
        if self.depth_auto and "body" not in changes:   # an automatic depth follows the profile
            changes["body"] = dataclasses.replace(self.body, depth="auto")
        return dataclasses.replace(self, **changes)

    def auto_depth_mm(self) -> float:
        """The body depth ``body.depth = "auto"`` gives (mm): the smallest, rounded up to 0.1 mm, with
        ``body.min_wall`` under the lowest surface point and over the pocket's ceiling, and the flange's
        top no higher than the surface's outer edge."""
        p, bd = self.profile, self.body
        r = np.linspace(p.aperture_radius, p.outer_radius, 4001)
        z = p.z(r)
        need = [bd.min_wall - float(z.min()), bd.flange_thickness - float(p.z(p.outer_radius))]
        if bd.has_pocket:
            inside = r <= math.hypot(bd.pocket_width, bd.pocket_height) / 2.0
            if inside.any():
                need.append(bd.pocket_depth + bd.min_wall - float(z[inside].min()))
        return math.ceil(max(need) * 10.0 - 1e-9) / 10.0

    # -- derived quantities ------------------------------------------------------------
    def revolved_volume_mm3(self) -> float:
        """Analytic volume (mm^3) of the body: revolved profile plus flange, minus pocket and bolt holes."""
        from scipy import integrate

        p, bd = self.profile, self.body
        f = lambda r: 2.0 * math.pi * r * (float(p.z(r)) - bd.back_z)  # noqa: E731
        pts = [x for x in (p.rim_junction_radius, p.r0) if x is not None and p.aperture_radius < x < p.outer_radius]
        v, _ = integrate.quad(f, p.aperture_radius, p.outer_radius, points=pts or None, epsabs=1e-9, epsrel=1e-12, limit=200)
        v += math.pi * (bd.flange_radius**2 - p.outer_radius**2) * bd.flange_thickness
        if bd.has_pocket:
            v -= (bd.pocket_width * bd.pocket_height - math.pi * p.aperture_radius**2) * bd.pocket_depth
        v -= bd.bolt_count * math.pi * (bd.bolt_hole_diameter / 2.0) ** 2 * bd.flange_thickness
        return v

    def wall_clearances(self) -> dict[str, float]:
        """Measured material thicknesses of the body (mm); each is >= ``body.min_wall`` for a valid design."""
        r = np.linspace(self.profile.aperture_radius, self.profile.outer_radius, 4001)
        return _clearances(self, r, self.profile.z(r))

    def summary_lines(self, provenance: bool = True) -> list[str]:
        """What ``mirrorlab cad list`` prints of the design: its key values (and where each comes from)."""
        p, b = self.profile, self.body
        rim = (f"rim {p.aperture_radius:g}-{p.rim_junction_radius:g} mm (inner slope {p.rim_inner_slope:g})"
               if p.has_rim else "no rim")
        out = [f"\n{self.name}: {self.description}",
               f"  a = {p.a:g} mm, b = {p.b:g} mm, c = {p.c:.1f} mm, r0 = {p.r0:g} mm, diameter {2 * p.outer_radius:g} mm, "
               f"aperture radius {p.aperture_radius:g} mm, {rim}",
               f"  viewpoint z = {self.viewpoint_z:.1f} mm, body depth {b.depth:g} mm, flange radius {b.flange_radius:g} mm, "
               f"{b.bolt_count} bolt holes" + (f", camera pocket {b.pocket_width:g} x {b.pocket_height:g} x "
                                               f"{b.pocket_depth:g} mm" if b.has_pocket else "")]
        return out + ([f"    {k}: {v}" for k, v in self.provenance.items()] if provenance else [])

    def validation_line(self) -> str:
        """What ``mirrorlab cad validate`` prints of a valid design: its outer radius, viewpoint and clearances."""
        cl = {k: v for k, v in self.wall_clearances().items() if v != float("inf")}
        return (f"{self.name}: valid; outer radius {self.profile.outer_radius:g} mm, viewpoint z {self.viewpoint_z:.3f} mm, "
                f"body.min_wall {self.body.min_wall:g} mm; clearances (mm): " + ", ".join(f"{k} {v:.3f}" for k, v in cl.items()))

    def surface_area_mm2(self) -> float:
        """Area (mm^2) of the reflective surface (for coating estimates)."""
        from scipy import integrate

        p = self.profile
        f = lambda r: 2.0 * math.pi * r * math.sqrt(1.0 + float(p.derivs(r)[1]) ** 2)  # noqa: E731
        return integrate.quad(f, p.aperture_radius, p.outer_radius, limit=200)[0]


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    return d


def _clearances(d: "MirrorDesign", r: np.ndarray, z: np.ndarray) -> dict[str, float]:
    """Material thicknesses (mm) of the body, measured on the profile sample ``z(r)``.

    ``inf`` where a feature is absent.  The design check compares each with
    ``body.min_wall``; export summaries report them.
    """
    p, bd = d.profile, d.body
    inf = float("inf")
    c = {"under_surface": float(z.min()) - bd.back_z, "flange_thickness": bd.flange_thickness,
         "pocket_roof": inf, "pocket_side_wall": inf, "flange_outside_holes": inf, "holes_to_body": inf,
         "between_holes": inf}
    if bd.has_pocket:
        half_diag = math.hypot(bd.pocket_width, bd.pocket_height) / 2.0
        c["pocket_side_wall"] = p.outer_radius - half_diag
        inside = r <= half_diag
        if inside.any():
            c["pocket_roof"] = float((z[inside] - bd.pocket_top_z).min())
    if bd.bolt_count > 0:
        hr = bd.bolt_hole_diameter / 2.0
        c["flange_outside_holes"] = bd.flange_radius - (bd.bolt_circle_radius + hr)
        c["holes_to_body"] = bd.bolt_circle_radius - hr - p.outer_radius
        if bd.bolt_count > 1:
            c["between_holes"] = 2 * bd.bolt_circle_radius * math.sin(math.pi / bd.bolt_count) - 2 * hr
    return c


def _validate(d: MirrorDesign) -> None:
    """Check a design; raise :class:`DesignError` naming the offending field (the profile's values, how the
    viewpoint sees the profile, then the body and its mount, in that order)."""
    _validate_profile(d)
    # profile sampled densely for the shape checks below
    r = np.linspace(d.profile.aperture_radius, d.profile.outer_radius, 4001)
    z, dz, _ = d.profile.derivs(r)
    _validate_sight(d, r, z, dz)
    _validate_body(d, r, z)


def _validate_profile(d: MirrorDesign) -> None:
    """The name and the profile's own values: positive sizes, vertex ring, aperture and inner rim in order."""
    p = d.profile
    E = DesignError
    if not d.name or any(c in d.name for c in "/\\ \t"):
        raise E(f"must be a non-empty file-name-safe string, got {d.name!r}", field="name")
    for name in ("a", "b", "outer_radius"):
        v = getattr(p, name)
        if not v > 0:
            raise E(f"must be positive, got {v!r}", field=f"profile.{name}")
    if p.r0 < 0:
        raise E(f"must be >= 0, got {p.r0!r}", field="profile.r0")
    if p.r0 >= p.outer_radius:
        raise E(f"vertex ring radius r0={p.r0} must be inside profile.outer_radius={p.outer_radius}", field="profile.r0")
    if p.aperture_radius < 0:
        raise E(f"must be >= 0, got {p.aperture_radius!r}", field="profile.aperture_radius")
    if p.aperture_radius >= p.outer_radius:
        raise E(f"aperture radius {p.aperture_radius} must be smaller than profile.outer_radius={p.outer_radius}",
                field="profile.aperture_radius")
    if p.has_rim:
        rj = p.rim_junction_radius
        if p.rim_inner_slope is None:
            raise E("required when profile.rim_junction_radius is set", field="profile.rim_inner_slope")
        if p.aperture_radius >= rj:
            raise E(f"aperture radius {p.aperture_radius} must be smaller than profile.rim_junction_radius={rj}",
                    field="profile.aperture_radius")
        if rj >= p.outer_radius:
            raise E(f"rim junction radius {rj} must be smaller than profile.outer_radius={p.outer_radius}",
                    field="profile.rim_junction_radius")
    elif p.rim_inner_slope is not None:
        raise E("given without profile.rim_junction_radius", field="profile.rim_inner_slope")


def _validate_sight(d: MirrorDesign, r: np.ndarray, z: np.ndarray, dz: np.ndarray) -> None:
    """The profile as the viewpoint sees it, on the sample ``z(r)``, ``dz(r)``: in front of the surface, no
    fold-back, printable slopes."""
    p, bd = d.profile, d.body
    E = DesignError
    vz = d.viewpoint_z
    zmax = float(z.max())
    if not vz > zmax + bd.min_wall:
        raise E(f"viewpoint z={vz:.3f} must lie in front of the surface (highest point z={zmax:.3f})", field="viewpoint_z")
    # Fold-back: the angle under which the viewpoint sees the surface point at
    # radius r, atan(r / (vz - z)), must increase with r; otherwise part of the
    # surface is hidden behind the part nearer the axis (or seen from behind).
    # d/dr of that angle has the sign of (vz - z) + r z'; ask for a grazing
    # angle of at least 2 degrees.
    sight = (vz - z) + r * dz
    cos_graze = sight / (np.hypot(r, vz - z) * np.sqrt(1.0 + dz * dz))
    bad = cos_graze < math.sin(math.radians(2.0))
    if bad.any():
        rb = float(r[np.argmax(bad)])
        where = "profile.rim_inner_slope" if p.has_rim and rb < p.rim_junction_radius else "profile"
        raise E(f"profile folds back as seen from the viewpoint z={vz:.3f}: the surface at r={rb:.2f} mm is hidden or "
                f"seen at grazing incidence (< 2 deg)", field=where)
    if np.any(np.abs(dz) > math.tan(math.radians(80.0))):
        rb = float(r[np.argmax(np.abs(dz) > math.tan(math.radians(80.0)))])
        raise E(f"profile slope exceeds 80 deg at r={rb:.2f} mm (not printable as a mirror)", field="profile")


def _validate_body(d: MirrorDesign, r: np.ndarray, z: np.ndarray) -> None:
    """The body and its mount on the profile sample ``z(r)``: wall thicknesses (:func:`_clearances`), flange,
    bolt holes and camera pocket."""
    p, bd = d.profile, d.body
    E = DesignError
    w = bd.min_wall
    if not w > 0:
        raise E(f"must be positive, got {w!r}", field="body.min_wall")
    if not bd.depth > 0:
        raise E(f"must be positive, got {bd.depth!r}", field="body.depth")
    cl = _clearances(d, r, z)
    if cl["under_surface"] < w:
        raise E(f"back face z={bd.back_z:.3f} leaves {cl['under_surface']:.3f} mm under the lowest surface point "
                f"(z={float(z.min()):.3f}); need at least body.min_wall={w}", field="body.depth")
    if bd.flange_radius < p.outer_radius:
        raise E(f"flange radius {bd.flange_radius} must be >= profile.outer_radius={p.outer_radius}", field="body.flange_radius")
    if bd.flange_thickness < w:
        raise E(f"flange thickness {bd.flange_thickness} is below body.min_wall={w}", field="body.flange_thickness")
    z_edge = float(p.z(p.outer_radius))
    if bd.flange_radius > p.outer_radius and bd.flange_top_z > z_edge:
        raise E(f"the reflective surface meets the outer wall at z={z_edge:.3f}, below the flange top "
                f"z={bd.flange_top_z:.3f}: the profile intersects the mount", field="body.flange_thickness")
    if bd.bolt_count < 0:
        raise E(f"must be >= 0, got {bd.bolt_count}", field="body.bolt_count")
    if bd.bolt_count > 0:
        _validate_bolts(d, cl)
    if bd.has_pocket:
        _validate_pocket(d, cl)


def _validate_bolts(d: MirrorDesign, cl: dict[str, float]) -> None:
    """The bolt holes of a body that has them, against its clearances ``cl``."""
    p, bd = d.profile, d.body
    E = DesignError
    w = bd.min_wall
    hr = bd.bolt_hole_diameter / 2.0
    if not hr > 0:
        raise E(f"must be positive when body.bolt_count > 0, got {bd.bolt_hole_diameter!r}", field="body.bolt_hole_diameter")
    if cl["holes_to_body"] < 0:
        raise E(f"bolt holes (circle {bd.bolt_circle_radius}, diameter {bd.bolt_hole_diameter}) cut into the "
                f"mirror body (outer radius {p.outer_radius})", field="body.bolt_circle_radius")
    if cl["flange_outside_holes"] < w:
        raise E(f"bolt holes leave {cl['flange_outside_holes']:.3f} mm of flange outside them; "
                f"need body.min_wall={w}", field="body.flange_radius")
    if cl["between_holes"] < w:
        raise E(f"{bd.bolt_count} holes of diameter {bd.bolt_hole_diameter} do not fit on the bolt circle with "
                f"body.min_wall={w} between them", field="body.bolt_count")


def _validate_pocket(d: MirrorDesign, cl: dict[str, float]) -> None:
    """The camera pocket of a body that has one, against its clearances ``cl``."""
    p, bd = d.profile, d.body
    E = DesignError
    w = bd.min_wall
    for name in ("pocket_width", "pocket_height", "pocket_depth"):
        if not getattr(bd, name) > 0:
            raise E(f"must be positive when a pocket is given, got {getattr(bd, name)!r}", field=f"body.{name}")
    half_diag = math.hypot(bd.pocket_width, bd.pocket_height) / 2.0
    if cl["pocket_side_wall"] < w:
        raise E(f"pocket corner at radius {half_diag:.3f} leaves {cl['pocket_side_wall']:.3f} mm of outer wall; "
                f"need body.min_wall={w}", field="body.pocket_width")
    if p.aperture_radius > min(bd.pocket_width, bd.pocket_height) / 2.0:
        raise E(f"aperture radius {p.aperture_radius} is wider than the camera pocket", field="profile.aperture_radius")
    if cl["pocket_roof"] < w:
        raise E(f"pocket ceiling z={bd.pocket_top_z:.3f} leaves {cl['pocket_roof']:.3f} mm under the reflective surface; "
                f"need body.min_wall={w}", field="body.pocket_depth")
