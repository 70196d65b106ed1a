"""Seeded manufacturing deformations: print layer steps, sanding, coat, form error.

The ground-truth surface of a made mirror is ``design + dz`` with (all mm)::

    dz = steps_after_sanding + (-removal) + coat + form

A *manufacturing class* is a spec file in ``cad/deformations/`` (``objet-sanded``,
``fdm-lightly-sanded``, ``commercial-moulded``, ...; :func:`manufacturing_classes`):
printed mirrors use the first three components, commercial (moulded or
machined) ones only the coat and the form error.

* **Print layer steps.**  Layers of height ``h`` are stacked along the print
  direction ``u`` (mirror frame).  A layer is printed where its mid-plane cuts
  the design solid, so along ``u`` the printed boundary sits at the nearest
  layer boundary: the displacement along ``u`` is ``-h saw(w / h)`` with
  ``w = p . u + phase h`` and ``saw(x) = x - round(x)``, exact for any solid
  that is a height field along ``u``.  As a sag change that is
  ``-h saw(w/h) (n . u) / n_z`` (first order in the step).  Steps of exactly
  ``h`` along ``u`` result.
* **Sanding, smoothing.**  Sanding rounds the steps away: the sawtooth is
  convolved with a Gaussian of width ``sigma`` (mm) along the surface, i.e.
  of width ``kappa = sigma |grad_s w| / h`` periods, evaluated in closed form
  (a sum of normal CDFs for small ``kappa``, the damped Fourier series
  ``exp(-2 pi^2 n^2 kappa^2)`` otherwise).  ``sigma`` varies smoothly over the
  surface (hand sanding is not uniform).  Where the surface is nearly
  perpendicular to ``u`` (flat tops) the terraces are wide and survive.
* **Sanding, removal.**  Material removed (mm, >= ``min_removal`` everywhere):
  a smooth rotationally symmetric part plus a rotationally asymmetric part
  (random Fourier harmonics in phi with smooth radial profiles, plus
  localised pressure spots).  The asymmetric part is scaled so that its largest
  deviation from the rotational average over the reflective surface is exactly
  ``amplitude`` (default 0.25 mm, the range of Jud et al. Fig. 10), or
  ``amplitude_relative`` times the mirror's outer radius, measured on a fixed
  reference grid so the field does not depend on output resolution.
* **Chrome coat.**  A uniform layer of ``thickness`` along the normal (sag
  change ``thickness / n_z``) and a roughness kept for rendering.
* **Form error** (moulded or machined mirrors).  A smooth low-order field
  ``sum_{m <= M, j < J} c_mj (r/R)^m P_j(2 (r/R)^2 - 1) (cos, sin)(m phi)``
  (``P_j`` Legendre polynomials, ``R`` the outer radius, Zernike-like: smooth
  through the axis; random ``c_mj`` with weights ``1 / ((1 + m)(1 + j))``, no
  piston term), its area-weighted mean over the reflective surface removed and
  scaled so that its area-weighted RMS over the reflective surface is exactly
  ``rms_mm`` (or ``rms_relative`` times ``R``), on a fixed reference grid.

Every random draw comes from ``numpy.random.SeedSequence([seed, crc32(design
name)])``, one child stream per component: the same seed and design give the
same surface bit for bit, two mirrors made with one seed are still two
different prints, and changing one component's settings leaves the others'
draws unchanged.  The form error has its own (fifth) child stream, so adding
it changed no earlier component's draws.  (Two mirrors of one design made with
one seed get the same surface: for a moulded mirror, two parts from one mould.)
"""

from __future__ import annotations

import functools
import math
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.special import i0e, ndtr

from ..cache import ARRAY, cached, code_identity
from ..design.mirror import MirrorDesign
from ..errors import DeformationError
from ..serialize import dataclass_from_dict, dataclass_to_dict
from ..surfaces.design import DesignSurface
from ..surfaces.heightfield import HeightField

__all__ = [
    "PrintSpec", "SandingSpec", "CoatSpec", "FormSpec", "GridSpec", "DeformationSpec", "Deformation",
    "smoothed_sawtooth", "load_deformation_spec", "manufacturing_classes", "manufacturing_class_path",
    "write_smooth_coat_copy", "DEFAULT_CLASS", "deformation_of_class",
]

DEFAULT_CLASS = "objet-sanded"
"""The manufacturing class a scene and the CLI use when none is named (``cad/deformations/objet-sanded.toml``:
Jud et al.'s printed, sanded and chromed mirrors, its sanding fitted to their Table 1).  ``DeformationSpec()``
is not it: the built-in defaults are the values before that fit."""


@dataclass(frozen=True)
class PrintSpec:
    """Layer steps of a 3D print.

    ``layer_height`` in mm (default 0.016: the Objet Eden 350V used by Jud et
    al.; FDM prints use 0.1 to 0.3).  ``direction``: build direction in the
    mirror frame (normalised).  ``phase``: offset of the layer grid in layers,
    ``[0, 1)``; ``None`` draws it from the seed.
    """

    layer_height: float = 0.016
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    phase: float | None = None


@dataclass(frozen=True)
class SandingSpec:
    """Hand sanding after printing (mm unless noted).

    ``smoothing``: Gaussian width that rounds the layer steps (0: none).
    ``smoothing_variation``: relative spatial variation of it (0..1).
    ``amplitude``: max deviation of the removal from its rotational average (mm), or
    ``amplitude_relative``: the same as a fraction of the mirror's outer radius (give exactly one; a
    file that gives ``amplitude_relative`` leaves ``amplitude`` out, in Python pass ``amplitude=None``).
    ``radial_variation``: peak-to-valley of the rotationally symmetric removal.
    ``min_removal``: least material removed anywhere.
    ``max_harmonic``, ``corner_harmonic``, ``spectral_slope``: asymmetric
    harmonics ``m = 1..M`` with amplitude ``~ 1 / (1 + (m / m_c)^slope)``: flat
    up to about ``m_c``, so the field is not dominated by the ``m = 1`` term
    (which, with a constant radial profile, is only a tilt).  ``radial_modes``: smooth radial profiles
    per harmonic.  ``spots``, ``spot_size``: localised pressure spots (Gaussian
    sigma in mm).
    """

    smoothing: float = 0.3
    smoothing_variation: float = 0.5
    amplitude: float | None = 0.25
    radial_variation: float = 0.05
    min_removal: float = 0.01
    max_harmonic: int = 8
    corner_harmonic: float = 2.5
    spectral_slope: float = 2.0
    radial_modes: int = 4
    spots: int = 6
    spot_size: float = 3.0
    amplitude_relative: float | None = None

    def amplitude_mm(self, outer_radius_mm: float) -> float:
        """The asymmetric removal amplitude (mm) on a mirror of ``outer_radius_mm``."""
        return float(self.amplitude) if self.amplitude is not None else float(self.amplitude_relative) * outer_radius_mm


@dataclass(frozen=True)
class FormSpec:
    """Smooth low-order form error of a moulded or machined mirror (no print, no sanding).

    ``rms_mm``: area-weighted RMS of the form error over the reflective surface (mm, piston
    removed), or ``rms_relative``: the same as a fraction of the outer radius (give exactly one).
    ``max_harmonic``: azimuthal orders ``m = 0..M``; ``radial_modes``: radial polynomials per order.
    """

    rms_mm: float | None = None
    rms_relative: float | None = None
    max_harmonic: int = 3
    radial_modes: int = 3

    def rms(self, outer_radius_mm: float) -> float:
        """The RMS target (mm) on a mirror of ``outer_radius_mm``."""
        return float(self.rms_mm) if self.rms_mm is not None else float(self.rms_relative) * outer_radius_mm


@dataclass(frozen=True)
class CoatSpec:
    """Vacuum-deposited chrome: ``thickness`` (mm) and GGX ``roughness`` (alpha) for rendering."""

    thickness: float = 0.0002
    roughness: float = 0.005
    material: str = "Cr"


@dataclass(frozen=True)
class GridSpec:
    """Resolution of the ground-truth height field over the reflective surface."""

    n_r: int = 384
    n_phi: int = 1024


@dataclass(frozen=True)
class DeformationSpec:
    """Everything that defines a deformation, with its seed.  ``printing``/``sanding``/``form`` may be
    ``None`` (off; ``form`` is off unless given).  ``provenance``: where the values come from (kept
    with the spec, in its TOML and dict; it does not change the surface)."""

    seed: int
    printing: PrintSpec | None = field(default_factory=PrintSpec)
    sanding: SandingSpec | None = field(default_factory=SandingSpec)
    coat: CoatSpec = field(default_factory=CoatSpec)
    grid: GridSpec = field(default_factory=GridSpec)
    form: FormSpec | None = None
    provenance: dict[str, str] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        E = DeformationError
        if self.seed < 0:
            raise E(f"must be >= 0, got {self.seed}", field="seed")
        p = self.printing
        if p is not None:
            if not p.layer_height > 0:
                raise E(f"must be positive, got {p.layer_height}", field="printing.layer_height")
            if p.layer_height > 1.0:
                raise E(f"{p.layer_height} mm is not a print layer (expected 0.005 to 1 mm)", field="printing.layer_height")
            if not np.linalg.norm(p.direction) > 0:
                raise E("must be a non-zero vector", field="printing.direction")
            if p.phase is not None and not 0.0 <= p.phase < 1.0:
                raise E(f"must be in [0, 1), got {p.phase}", field="printing.phase")
        s = self.sanding
        if s is not None:
            if (s.amplitude is None) == (s.amplitude_relative is None):
                raise E("give exactly one of sanding.amplitude (mm) and sanding.amplitude_relative (fraction of the "
                        "outer radius)", field="sanding.amplitude_relative" if s.amplitude is not None else "sanding.amplitude")
            for name in ("smoothing", "amplitude", "amplitude_relative", "radial_variation", "min_removal", "spot_size"):
                if getattr(s, name) is not None and getattr(s, name) < 0:
                    raise E(f"must be >= 0, got {getattr(s, name)}", field=f"sanding.{name}")
            if not 0.0 <= s.smoothing_variation < 1.0:
                raise E(f"must be in [0, 1), got {s.smoothing_variation}", field="sanding.smoothing_variation")
            if s.amplitude_mm(1.0) > 0 and s.max_harmonic < 1 and s.spots < 1:
                raise E("an asymmetric amplitude needs max_harmonic >= 1 or spots >= 1", field="sanding.amplitude")
            if s.corner_harmonic <= 0:
                raise E(f"must be positive, got {s.corner_harmonic}", field="sanding.corner_harmonic")
            if s.max_harmonic < 0 or s.radial_modes < 1 or s.spots < 0:
                raise E("max_harmonic >= 0, radial_modes >= 1 and spots >= 0 required", field="sanding")
        f = self.form
        if f is not None:
            if (f.rms_mm is None) == (f.rms_relative is None):
                raise E("give exactly one of form.rms_mm (mm) and form.rms_relative (fraction of the outer radius)",
                        field="form.rms_mm")
            for name in ("rms_mm", "rms_relative"):
                v = getattr(f, name)
                if v is not None and not 0.0 <= v < (1.0 if name == "rms_mm" else 0.05):
                    raise E(f"{v} is not a form error (expected 0 <= {name} < {1.0 if name == 'rms_mm' else 0.05})",
                            field=f"form.{name}")
            if f.max_harmonic < 0 or f.radial_modes < 1 or (f.max_harmonic == 0 and f.radial_modes < 2):
                raise E("need max_harmonic >= 0 and radial_modes >= 1, and at least one term besides piston",
                        field="form.max_harmonic")
        if self.coat.thickness < 0 or self.coat.roughness < 0:
            raise E("thickness and roughness must be >= 0", field="coat")
        if self.grid.n_r < 4 or self.grid.n_phi < 8:
            raise E(f"grid too coarse ({self.grid.n_r} x {self.grid.n_phi}); need n_r >= 4, n_phi >= 8", field="grid")

    def to_dict(self) -> dict[str, Any]:
        return _spec_to_dict(self)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the TOML form that :func:`load_deformation_spec` reads (a process that is off: ``enabled = false``)."""
        import tomli_w

        data: dict[str, Any] = {"seed": self.seed}
        for name, sec in self.to_dict().items():
            if name == "seed":
                continue
            data[name] = {"enabled": False} if sec is None else {k: v for k, v in sec.items() if v is not None}
        if self.form is None:
            data["form"] = {"enabled": False}
        path = Path(path)
        path.write_text(tomli_w.dumps(data))
        return path

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str | None = None) -> "DeformationSpec":
        d = dict(d)
        s = d.get("sanding")
        if isinstance(s, Mapping) and s.get("amplitude_relative") is not None and "amplitude" not in s:
            d["sanding"] = {**s, "amplitude": None}  # the relative amplitude replaces the absolute default
        try:
            return dataclass_from_dict(cls, d, err=DeformationError)
        except DeformationError as e:
            raise e.with_source(source) if source else e


def _spec_to_dict(spec: DeformationSpec) -> dict[str, Any]:
    """Like :func:`dataclass_to_dict` but keeps ``printing``/``sanding`` = None (meaning off); ``form`` and
    ``provenance`` appear only when given (a spec without them has the dict it had before they existed)."""
    out: dict[str, Any] = {"seed": spec.seed}
    for name in ("printing", "sanding", "coat", "grid"):
        v = getattr(spec, name)
        out[name] = None if v is None else dataclass_to_dict(v)
        if name == "printing" and v is not None and v.phase is None:
            out[name]["phase"] = None
    if spec.form is not None:
        out["form"] = dataclass_to_dict(spec.form)
    if spec.provenance:
        out["provenance"] = dict(spec.provenance)
    return out


def smoothed_sawtooth(x: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """``E[saw(x + kappa Z)]``, ``Z ~ N(0, 1)``, ``saw(x) = x - round(x)``, elementwise.

    ``kappa`` is the Gaussian width in periods; ``kappa = 0`` gives the exact
    sawtooth.  Accurate to ~1e-12 for all ``kappa`` >= 0.
    """
    x, kappa = np.broadcast_arrays(np.asarray(x, float), np.asarray(kappa, float))
    k0 = np.round(x)
    fx = x - k0
    out = np.empty_like(fx)
    small = kappa < 0.25
    if np.any(small):
        f, kap = fx[small], kappa[small]
        s = f.copy()
        pos = kap > 0
        if np.any(pos):
            fp, kp = f[pos], kap[pos]
            corr = np.zeros_like(fp)
            for j in range(4):
                corr += ndtr((fp - 0.5 - j) / kp) - ndtr((-0.5 - j - fp) / kp)
            s[pos] = fp - corr
        out[small] = s
    big = ~small
    if np.any(big):
        f, kap = fx[big], kappa[big]
        s = np.zeros_like(f)
        for n in range(1, 9):
            s += ((-1.0) ** (n + 1)) * np.sin(2 * np.pi * n * f) / (np.pi * n) * np.exp(-2 * np.pi**2 * n * n * kap * kap)
        out[big] = s
    return out


@dataclass(frozen=True, eq=False)
class Deformation:
    """A realised manufacturing deformation of one design (a ground-truth generator).

    ``deviation(r, phi)`` is the analytic sag change (mm) at any point;
    :meth:`ground_truth` samples it into the :class:`HeightField` that the
    renderer and the scoring use.
    """

    design: MirrorDesign
    spec: DeformationSpec

    # -- random draws (one child stream per component) ---------------------------------
    @functools.cached_property
    def _streams(self) -> list[np.random.Generator]:
        # the design's name is mixed in: two mirrors made with the same seed are still two different prints
        root = np.random.SeedSequence([self.spec.seed, zlib.crc32(self.design.name.encode())])
        # spawn(5): children 0..3 are the ones spawn(4) gave before the form error existed (a child's key is
        # its index), so the earlier components' draws are unchanged
        return [np.random.default_rng(s) for s in root.spawn(5)]

    @functools.cached_property
    def layer_phase(self) -> float:
        """Layer grid offset in layers, ``[0, 1)`` (given or drawn from the seed)."""
        p = self.spec.printing
        draw = float(self._streams[0].uniform())
        return draw if p is None or p.phase is None else float(p.phase)

    @property
    def r_in(self) -> float:
        return self.design.profile.inner_radius

    @property
    def r_out(self) -> float:
        return self.design.profile.outer_radius

    def _rho(self, r: np.ndarray) -> np.ndarray:
        return np.clip((r - self.r_in) / (self.r_out - self.r_in), 0.0, 1.0)

    @functools.cached_property
    def _removal_draws(self) -> dict[str, np.ndarray]:
        s = self.spec.sanding or SandingSpec(amplitude=0.0, radial_variation=0.0, spots=0)
        g = self._streams[1]
        M, J = s.max_harmonic, s.radial_modes
        harm = g.standard_normal((max(M, 0), J, 2))
        m = np.arange(1, M + 1, dtype=float)
        decay = (1.0 / (1.0 + (m / s.corner_harmonic) ** s.spectral_slope))[:, None, None] / (1.0 + np.arange(J))[None, :, None]
        axis = g.standard_normal(J)
        axis[0] = 0.0  # the mean is set by min_removal below
        axis = axis / (1.0 + np.arange(J))
        g2 = self._streams[2]
        n = s.spots
        spot_r = np.sqrt(g2.uniform(self.r_in**2, self.r_out**2, n))
        spot_phi = g2.uniform(0.0, 2 * np.pi, n)
        spot_w = g2.uniform(0.5, 1.0, n)
        spot_sigma = s.spot_size * g2.uniform(0.6, 1.4, n)
        g3 = self._streams[3]
        smooth = g3.standard_normal((3, 3, 2))
        return {"harm": harm * decay, "axis": axis, "spot_x": spot_r * np.cos(spot_phi), "spot_y": spot_r * np.sin(spot_phi),
                "spot_w": spot_w, "spot_sigma": spot_sigma, "smooth": smooth}

    def _raw_asym(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Unscaled asymmetric removal with zero mean over phi at every radius."""
        d = self._removal_draws
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        rho = self._rho(r)
        H = d["harm"]
        out = np.zeros(r.shape)
        if H.size:
            radial = np.stack([np.cos(j * np.pi * rho) for j in range(H.shape[1])], -1)  # (..., J)
            # harmonic m tapers like r^m towards the axis, so the field is single-valued and smooth there
            # (matters for mirrors without an aperture); r_c = 10 % of the outer radius
            taper = 1.0 - np.exp(-((r / (0.1 * self.r_out)) ** 2))
            for m in range(1, H.shape[0] + 1):
                tm = taper ** (m / 2.0)
                out = out + tm * ((radial @ H[m - 1, :, 0]) * np.cos(m * phi) + (radial @ H[m - 1, :, 1]) * np.sin(m * phi))
        if d["spot_w"].size:
            x, y = r * np.cos(phi), r * np.sin(phi)
            for sx, sy, w, sg in zip(d["spot_x"], d["spot_y"], d["spot_w"], d["spot_sigma"]):
                rk = math.hypot(sx, sy)
                spot = np.exp(-((x - sx) ** 2 + (y - sy) ** 2) / (2 * sg * sg))
                # its mean over phi at radius r, in closed form (modified Bessel I0)
                ring = np.exp(-((r - rk) ** 2) / (2 * sg * sg)) * i0e(r * rk / (sg * sg))
                out = out + 1.5 * w * (spot - ring)
        return out

    def _raw_axis(self, r: np.ndarray) -> np.ndarray:
        a = self._removal_draws["axis"]
        rho = self._rho(r)
        return sum(a[j] * np.cos(j * np.pi * rho) for j in range(len(a)))

    @functools.cached_property
    def _removal_norm(self) -> tuple[float, float, float]:
        """(asym scale, axisymmetric scale, offset) fixed on a reference grid, independent of output grids."""
        s = self.spec.sanding
        if s is None:
            return 0.0, 0.0, 0.0
        r = np.linspace(self.r_in, self.r_out, 257)
        phi = 2 * np.pi * np.arange(720) / 720
        R, P = np.meshgrid(r, phi, indexing="ij")
        asym = self._raw_asym(R, P)
        peak = float(np.abs(asym).max())
        sa = s.amplitude_mm(self.r_out) / peak if peak > 0 else 0.0
        ax = self._raw_axis(r)
        ptp = float(ax.max() - ax.min())
        sx = s.radial_variation / ptp if ptp > 0 else 0.0
        total = sa * asym + sx * ax[:, None]
        offset = s.min_removal - float(total.min())
        return sa, sx, offset

    @functools.cached_property
    def _form_draws(self) -> np.ndarray:
        """Coefficients ``(M + 1, J, 2)`` of the form error (weights applied, piston zero), stream 4."""
        f = self.spec.form or FormSpec(rms_mm=0.0)
        M, J = f.max_harmonic, f.radial_modes
        c = self._streams[4].standard_normal((M + 1, J, 2))
        c = c / ((1.0 + np.arange(M + 1))[:, None, None] * (1.0 + np.arange(J))[None, :, None])
        c[0, 0, :] = 0.0   # piston: an axial offset, not a form error (assembly.mirror_axial holds that)
        c[0, :, 1] = 0.0   # m = 0 has no sine term
        return c

    def _raw_form(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        from numpy.polynomial import legendre

        c = self._form_draws
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        t = r / self.r_out
        x = 2.0 * t * t - 1.0
        out = np.zeros(r.shape)
        for m in range(c.shape[0]):
            tm = t**m
            out = out + tm * (legendre.legval(x, c[m, :, 0]) * np.cos(m * phi) + legendre.legval(x, c[m, :, 1]) * np.sin(m * phi))
        return out

    @functools.cached_property
    def _form_norm(self) -> tuple[float, float]:
        """(scale, offset) of the form error: area-weighted mean zero and RMS ``form.rms`` over the reflective
        surface, on a fixed reference grid (trapezoid in r with weight r, uniform in phi)."""
        f = self.spec.form
        if f is None:
            return 0.0, 0.0
        r = np.linspace(self.r_in, self.r_out, 257)
        phi = 2 * np.pi * np.arange(720) / 720
        R, P = np.meshgrid(r, phi, indexing="ij")
        raw = self._raw_form(R, P)
        w = np.full(r.shape, r[1] - r[0]) * r
        w[[0, -1]] *= 0.5
        w = w / w.sum()
        mean = float(w @ raw.mean(axis=1))
        rms = float(np.sqrt(w @ ((raw - mean) ** 2).mean(axis=1)))
        scale = f.rms(self.r_out) / rms if rms > 0 else 0.0
        return scale, -scale * mean

    # -- components (all mm, shape of broadcast(r, phi)) --------------------------------------
    def form(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Sag change (mm) of the smooth form error of a moulded or machined mirror (zero if off)."""
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        if self.spec.form is None:
            return np.zeros(r.shape)
        scale, offset = self._form_norm
        return scale * self._raw_form(r, phi) + offset

    def removal(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Material removed by sanding (mm, >= ``min_removal``), along -z."""
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        if self.spec.sanding is None:
            return np.zeros(r.shape)
        sa, sx, off = self._removal_norm
        return sa * self._raw_asym(r, phi) + sx * self._raw_axis(r) + off

    def smoothing_sigma(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Local sanding smoothing width (mm), a smooth field around ``sanding.smoothing``."""
        s = self.spec.sanding
        if s is None or s.smoothing == 0:
            return np.zeros(np.broadcast(r, phi).shape)
        c = self._removal_draws["smooth"]
        rho = self._rho(np.asarray(r, float))
        f = np.zeros(np.broadcast(r, phi).shape)
        for m in range(3):
            for j in range(3):
                rad = np.cos(j * np.pi * rho)
                f = f + rad * (c[m, j, 0] * np.cos(m * phi) + c[m, j, 1] * np.sin(m * phi))
        f = np.tanh(f / 3.0)  # smooth, in (-1, 1)
        return s.smoothing * (1.0 + s.smoothing_variation * f)

    def steps(self, r: np.ndarray, phi: np.ndarray, smoothed: bool = True) -> np.ndarray:
        """Sag change (mm) from the print layer steps, after sanding smoothing unless ``smoothed=False``."""
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        p = self.spec.printing
        if p is None:
            return np.zeros(r.shape)
        surf = DesignSurface.of(self.design)
        u = np.asarray(p.direction, float)
        u = u / np.linalg.norm(u)
        pt = surf.point(r, phi)
        n = surf.normal(r, phi)
        h = p.layer_height
        w = (pt @ u) / h + self.layer_phase
        un = n @ u
        grad_w = np.sqrt(np.clip(1.0 - un * un, 0.0, None))  # |tangential gradient of p.u|
        kappa = (self.smoothing_sigma(r, phi) * grad_w / h) if smoothed else np.zeros(r.shape)
        along_u = -h * smoothed_sawtooth(w, kappa)
        return along_u * un / n[..., 2]

    def coat(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Sag change (mm) of the chrome coat (uniform thickness along the normal)."""
        n = DesignSurface.of(self.design).normal(r, phi)
        return self.spec.coat.thickness / n[..., 2]

    def deviation(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Total sag change ``dz`` (mm) of the made mirror against the design at ``(r, phi)``."""
        dz = self.steps(r, phi) - self.removal(r, phi) + self.coat(r, phi)
        return dz + self.form(r, phi) if self.spec.form is not None else dz

    # -- products -----------------------------------------------------------------------
    def ground_truth(self, n_r: int | None = None, n_phi: int | None = None) -> HeightField:
        """The made mirror as a :class:`HeightField` over the reflective surface (design base + grid), sampled
        (1-3 s for a compact-rig mirror) or read back, the same values bit for bit, from the cache
        (:mod:`mirrorlab.cache`: by design, spec with its seed, grid and this module's code)."""
        g = self.spec.grid
        n_r, n_phi = int(n_r or g.n_r), int(n_phi or g.n_phi)
        values = cached("ground-truth", {"design": self.design.to_dict(), "spec": self.spec.to_dict(), "n_r": n_r,
                                         "n_phi": n_phi},
                        lambda: HeightField.sample(self.deviation, self.r_in, self.r_out, n_r, n_phi).values,
                        code=code_identity(__name__, libraries=("numpy", "scipy")), codec=ARRAY)
        return HeightField(values, self.r_in, self.r_out, DesignSurface.of(self.design))

    def interpolation_error(self, hf: HeightField, n_angles: int = 16) -> dict[str, float]:
        """How well the grid of ``hf`` represents this deformation: the largest |error| (mm) at cell centres.

        Evaluated at the centre of every radial cell on ``n_angles`` angles
        (also at cell centres in phi), against the analytic :meth:`deviation`.
        """
        n_r, n_phi = hf.shape
        r = hf.radii[:-1] + 0.5 * (hf.radii[1] - hf.radii[0])
        step = max(1, n_phi // n_angles)
        phi = hf.angles[::step] + np.pi / n_phi
        R, P = np.meshgrid(r, phi, indexing="ij")
        err = np.abs(hf.deviation_derivatives(R, P).z - self.deviation(R, P))
        i = np.unravel_index(int(np.argmax(err)), err.shape)
        return {"max_mm": float(err[i]), "at_r_mm": float(R[i]), "at_phi_rad": float(P[i]),
                "rms_mm": float(np.sqrt(np.mean(err**2)))}

    def resolution_warnings(self, hf: HeightField | None = None, limit_mm: float = 1e-3,
                            error: dict[str, float] | None = None) -> list[str]:
        """Warnings when the height-field grid misrepresents the deformation by more than ``limit_mm``.

        The default, 1 um, is a fifth of the calibration target for the
        recovered surface (5 um RMS); the default grid stays below it for the
        default deformation (worst case: the flat terraces at a vertex ring).
        ``error``: an :meth:`interpolation_error` result already computed for ``hf``.
        """
        hf = hf if hf is not None else self.ground_truth()
        e = error if error is not None else self.interpolation_error(hf)
        if e["max_mm"] <= limit_mm:
            return []
        n_r, n_phi = hf.shape
        return [f"the {n_r} x {n_phi} height field misses the analytic deformation by up to {e['max_mm'] * 1000:.2f} um "
                f"(at r = {e['at_r_mm']:.2f} mm; residual layer steps the grid does not resolve); raise grid.n_r / "
                f"grid.n_phi if that region matters"]

    def to_dict(self) -> dict[str, Any]:
        return {"schema": "mirrorlab.deformation/1", "design": self.design.to_dict(), "spec": self.spec.to_dict(),
                "layer_phase": self.layer_phase}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str | None = None) -> "Deformation":
        design = MirrorDesign.from_dict(d["design"], source=source)
        return cls(design, DeformationSpec.from_dict(d["spec"], source=source))


def manufacturing_classes() -> list[str]:
    """Names of the manufacturing classes: the spec files in ``cad/deformations/`` (by stem)."""
    from ..design.presets import cad_dir

    return sorted(p.stem for p in (cad_dir() / "deformations").glob("*.toml"))


def manufacturing_class_path(ref: str, base_dir: str | os.PathLike | None = None) -> Path | None:
    """The spec file of a manufacturing class: a ``.toml`` path (relative to ``base_dir`` first) or a
    class name in ``cad/deformations/``; None if there is none."""
    from ..design.presets import cad_dir

    p = Path(ref)
    cands = ([Path(base_dir) / p] if base_dir is not None else []) + [cad_dir() / "deformations" / f"{ref}.toml", p]
    for cand in cands:
        if cand.suffix == ".toml" and cand.is_file():
            return cand
    return None


def deformation_of_class(design: MirrorDesign, seed: int, spec: str | None = None,
                         overrides: Mapping[str, Any] | None = None) -> "Deformation":
    """The seeded deformation of ``design`` made by manufacturing class ``spec``: a spec TOML or a class name of
    ``cad/deformations/`` (None: :data:`DEFAULT_CLASS`), with ``overrides`` (dotted spec fields, None values left
    out) applied; an unknown class is refused, naming the classes there are."""
    from ..errors import DeformationError

    ref = DEFAULT_CLASS if spec is None else spec
    path = manufacturing_class_path(ref)
    if path is None:
        raise DeformationError(f"no spec file or manufacturing class of that name (classes: "
                               f"{', '.join(manufacturing_classes())})", source=ref)
    return Deformation(design, load_deformation_spec(str(path), seed, **{k: v for k, v in (overrides or {}).items()}))


def write_smooth_coat_copy(src: str | os.PathLike, out: str | os.PathLike, why: str) -> Path:
    """Write a copy of the class file ``src`` to ``out`` with an ideal smooth coat (roughness 0: a
    smooth conductor in the render).  The coat's roughness does not enter the height field, so the
    copy gives the same surface, with sharp images; its name, description and provenance are kept and
    ``why`` is recorded as the provenance of ``coat.roughness``.  Returns ``out``."""
    import tomllib

    import tomli_w

    src, out = Path(src), Path(out)
    data = tomllib.loads(src.read_text())
    data.setdefault("coat", {})["roughness"] = 0.0
    data.setdefault("provenance", {})["coat.roughness"] = f"{src.stem} with a smooth coat: {why}"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(tomli_w.dumps(data))
    return out


def load_deformation_spec(path: str | None, seed: int, **overrides: Any) -> DeformationSpec:
    """Deformation spec from a TOML file (sections ``printing``, ``sanding``, ``coat``, ``grid``, ``form``,
    ``provenance``; top-level ``name`` and ``description`` are for readers and ignored).

    A section with ``enabled = false`` switches that process off (``form`` is off unless given).  ``seed``
    (and any ``section.field`` overrides, e.g. ``{"sanding.amplitude": 0.1}``)
    take precedence over the file.  Errors name the file and field.
    """
    import tomllib

    data: dict[str, Any] = {}
    src = None
    if path is not None:
        src = str(path)
        try:
            data = tomllib.loads(Path(path).read_text())
        except tomllib.TOMLDecodeError as e:
            raise DeformationError(f"invalid TOML: {e}", source=src) from e
        except OSError as e:
            raise DeformationError(f"cannot read deformation spec: {e.strerror}", source=src) from e
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items() if k not in ("name", "description")}
    for sec in ("printing", "sanding", "form"):
        if isinstance(data.get(sec), dict) and data[sec].pop("enabled", True) is False:
            data[sec] = None
    if "form" in data and data["form"] is None:
        del data["form"]
    for key, val in overrides.items():
        if val is None:
            continue
        sec, _, name = key.partition(".")
        if data.get(sec) is None and sec in data:
            continue  # that process is off: the override has nothing to act on
        data.setdefault(sec, {})[name] = val
        if key == "sanding.amplitude":
            data[sec].pop("amplitude_relative", None)  # an absolute amplitude given replaces a relative one
    data["seed"] = seed
    return DeformationSpec.from_dict(data, source=src)
