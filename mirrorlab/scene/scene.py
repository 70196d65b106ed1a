"""Scene files: rig + world + sensor + render settings + deformation, one TOML file in ``scenes/``.

A SCENE argument is a path or the stem of a file in the ``scenes/`` folder
(found next to the package, inside it as ``mirrorlab/_scenes`` in a wheel,
or at ``MIRRORLAB_SCENES_DIR``).  Every error names the file and the dotted
field.  The format is documented in ``scenes/README.md``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..deform.assembly import AssemblyTolerance
from ..deform.manufacturing import DEFAULT_CLASS
from ..errors import InputError
from ..serialize import dataclass_from_dict, fields_to_dict
from .rig import Rig
from .world import World

__all__ = ["LIGHTINGS", "LIT_RENDER_FIELDS", "SensorModel", "RenderSettings", "DeformationSettings", "AssemblySettings", "StereoSettings", "CalibrationSettings", "Scene",
           "scenes_dir", "scene_names", "load_scene"]

SCHEMA = "mirrorlab.scene/1"

#: values of ``[render] lighting``
LIGHTINGS = ("self-lit", "lit")

#: the ``[render]`` fields that only the lit world uses (left out of a self-lit dataset's configuration)
LIT_RENDER_FIELDS = ("lighting", "lit_spp", "lit_feature_spp", "lit_max_depth", "lit_sampler")


@dataclass(frozen=True)
class SensorModel:
    """Image sensor after the optics (applied to the linear render).

    A radiance of 1 fills ``exposure`` of the full well of ``full_well_e``
    electrons; with ``noise`` on, shot noise (Poisson) and read noise
    (Gaussian, ``read_noise_e`` electrons rms) are added; the result is
    encoded with ``response`` (``linear`` or ``srgb``) and quantised to
    ``bits`` (8 or 16).
    """

    noise: bool = True
    full_well_e: float = 8000.0
    read_noise_e: float = 3.0
    exposure: float = 0.85
    bits: int = 8
    response: str = "srgb"

    def __post_init__(self) -> None:
        if self.bits not in (8, 16):
            raise InputError(f"must be 8 or 16, got {self.bits}", field="sensor.bits")
        if self.response not in ("linear", "srgb"):
            raise InputError(f"must be 'linear' or 'srgb', got {self.response!r}", field="sensor.response")
        if self.full_well_e <= 0 or self.exposure <= 0 or self.read_noise_e < 0:
            raise InputError("full_well_e and exposure must be > 0, read_noise_e >= 0", field="sensor.full_well_e")


@dataclass(frozen=True)
class RenderSettings:
    """Mitsuba settings.  ``mesh_grid``: (radial, angular) vertices of each mirror's render mesh.

    ``spp`` samples per pixel everywhere; ``feature_spp`` in a window around the board's image
    (the calibration features), re-rendered with the same pixels and pasted in, so corners get
    clean anti-aliasing without paying for it over the whole frame.  ``max_depth = 3`` follows
    camera -> mirror -> (other mirror) -> self-lit surface; the ``stratified`` sampler rounds
    sample counts to a power of 4.

    ``lighting``: ``self-lit`` (every non-mirror surface an emitter with a black BSDF, the default)
    or ``lit`` (diffuse surfaces whose albedos are the self-lit values, lit by the world's area
    lights, rendered with Mitsuba's ``path`` integrator at ``lit_max_depth`` and ``lit_spp`` /
    ``lit_feature_spp`` instead of ``max_depth``, ``spp`` and ``feature_spp``, and ``lit_sampler``
    instead of ``sampler``: ``independent`` by default, because Mitsuba's ``stratified`` sampler
    biased this scene's path-traced mean at 4 spp (measured: +11 % on the tiny rig lit, 0.341 against
    0.307 at 1, 16, 64 and 1024 spp; ``independent`` gave 0.306-0.307 at every count).
    """

    spp: int = 1
    feature_spp: int = 64
    sampler: str = "stratified"
    max_depth: int = 3
    mesh_grid: tuple[int, int] = (384, 1536)
    variant: str = "auto"
    maps: bool = True
    body_tolerance_mm: float = 0.05
    lighting: str = "self-lit"
    lit_spp: int = 16
    lit_feature_spp: int = 256
    lit_max_depth: int = 6
    lit_sampler: str = "independent"

    def __post_init__(self) -> None:
        if self.lighting not in LIGHTINGS:
            raise InputError(f"must be one of {', '.join(LIGHTINGS)}, got {self.lighting!r}", field="render.lighting")
        if self.lit_spp < 1:
            raise InputError("must be >= 1", field="render.lit_spp")
        if self.lit_feature_spp < 1:
            raise InputError("must be >= 1", field="render.lit_feature_spp")
        if self.lit_max_depth < 3:
            raise InputError("must be >= 3 (camera -> mirror -> lit surface -> light)", field="render.lit_max_depth")
        if self.spp < 1:
            raise InputError("must be >= 1", field="render.spp")
        if self.feature_spp < 1:
            raise InputError("must be >= 1", field="render.feature_spp")
        for name in ("sampler", "lit_sampler"):
            if getattr(self, name) not in ("stratified", "independent", "multijitter", "ldsampler", "orthogonal"):
                raise InputError(f"unknown sampler {getattr(self, name)!r}", field=f"render.{name}")
        if min(self.mesh_grid) < 8:
            raise InputError("mesh grid too coarse (need >= 8 per axis)", field="render.mesh_grid")

    @property
    def lit(self) -> bool:
        """Whether the world is lit by area lights (``lighting = "lit"``) instead of self-lit."""
        return self.lighting == "lit"

    @property
    def frame_spp(self) -> int:
        """Samples per pixel of the whole frame under this lighting (``spp`` or ``lit_spp``)."""
        return self.lit_spp if self.lit else self.spp

    @property
    def active_sampler(self) -> str:
        """The sampler under this lighting (``sampler`` or ``lit_sampler``)."""
        return self.lit_sampler if self.lit else self.sampler

    @property
    def window_spp(self) -> int:
        """Samples per pixel in the board and LED windows (``feature_spp`` or ``lit_feature_spp``)."""
        return self.lit_feature_spp if self.lit else self.feature_spp


@dataclass(frozen=True)
class DeformationSettings:
    """Manufacturing deformation of the mirrors: ``spec`` is the manufacturing class of every mirror
    that does not name its own (``[[rig.mirrors]] manufacturing``): a file in ``cad/deformations``
    by stem, or a path relative to the scene file.  ``seed`` seeds every mirror's deformation; two
    mirrors of different designs get different surfaces because the design name enters the seed."""

    enabled: bool = True
    spec: str = DEFAULT_CLASS
    seed: int = 1


@dataclass(frozen=True)
class AssemblySettings:
    """Seeded assembly errors: ``tolerance`` (``[assembly.tolerance]``, 1-sigma, mm and rad; see
    :class:`~mirrorlab.deform.assembly.AssemblyTolerance`) defaults to a careful hand assembly of
    printed parts; a scene of bought parts on a frame gives its own values."""

    enabled: bool = True
    seed: int = 1
    tolerance: AssemblyTolerance = field(default_factory=AssemblyTolerance)


@dataclass(frozen=True)
class StereoSettings:
    """Per-rig defaults of the stereo stage and its reports.

    ``panorama_elevation_deg``: the elevation band (deg) a panorama covers by default, cut to the
    geometry's stereo overlap; ``report_seed``: board-pose seed of the frame ``mirrorlab report depth``
    renders; ``calibration_model``: the model whose calibration (``mirrorlab report calibration``) that
    report measures besides the nominal and true geometries."""

    panorama_elevation_deg: tuple[float, float] = (-50.0, 50.0)
    report_seed: int = 7
    calibration_model: str = "spline:8,64"

    def __post_init__(self) -> None:
        lo, hi = self.panorama_elevation_deg
        if not -90.0 < lo < hi < 90.0:
            raise InputError(f"need -90 < min < max < 90, got {lo}, {hi}", field="stereo.panorama_elevation_deg")


@dataclass(frozen=True)
class CalibrationSettings:
    """Per-rig figures of the calibration stage that the planner (``mirrorlab plan``) uses.

    ``detector_noise_px``: the corner detector's noise per image coordinate (px) on this rig's
    default renders: the planner's synthetic corners carry it.  The default is the compact rig's
    measured figure (see each scene's provenance)."""

    detector_noise_px: float = 0.062

    def __post_init__(self) -> None:
        if not self.detector_noise_px > 0:
            raise InputError(f"must be > 0, got {self.detector_noise_px}", field="calibration.detector_noise_px")


@dataclass(frozen=True)
class Scene:
    name: str
    rig: Rig
    world: World = field(default_factory=World)
    sensor: SensorModel = field(default_factory=SensorModel)
    render: RenderSettings = field(default_factory=RenderSettings)
    deformation: DeformationSettings = field(default_factory=DeformationSettings)
    assembly: AssemblySettings = field(default_factory=AssemblySettings)
    stereo: StereoSettings = field(default_factory=StereoSettings)
    calibration: CalibrationSettings = field(default_factory=CalibrationSettings)
    pairs: int = 4
    seed: int = 0
    description: str = ""
    provenance: dict[str, str] = field(default_factory=dict)
    schema: str = SCHEMA
    source: str | None = field(default=None, compare=False)

    def to_dict(self) -> dict[str, Any]:
        d = fields_to_dict(self)
        d.pop("source", None)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str | None = None) -> "Scene":
        try:
            if d.get("schema", SCHEMA) != SCHEMA:
                raise InputError(f"unsupported schema {d.get('schema')!r} (this version reads {SCHEMA})", field="schema")
            sc = dataclass_from_dict(cls, _with_named_placement(_with_stereo({k: v for k, v in d.items() if k != "source"})),
                                     err=InputError)
        except InputError as e:
            raise e.with_source(source) if source else e
        except (TypeError, ValueError) as e:
            raise InputError(str(e), source=source) from e
        return _with_source(sc, source)

    def with_placement(self, name: str | None) -> "Scene":
        """The scene with the named board placement of ``[world.placements]`` (None: as it is)."""
        if name is None:
            return self
        try:
            return _with_source(dataclasses.replace(self, world=self.world.with_placement(name)), self.source)
        except InputError as e:
            raise e.with_source(self.source) if self.source else e

    def with_reference_placement(self) -> "Scene":
        """The scene with the board placement of the paper it reproduces (``[world] reference_placement``),
        as the reports that compare with the paper render it; as it is when it names none."""
        return self.with_placement(self.world.reference_placement or None)

    def with_pinhole_cameras(self) -> "Scene":
        """The scene with every camera a pinhole (no ``f_number`` or ``focus_distance_mm``): the same
        rig and truth without the thin lens's defocus."""
        cams = tuple(dataclasses.replace(c, f_number=None, focus_distance_mm=None) for c in self.rig.cameras)
        return _with_source(dataclasses.replace(self, rig=dataclasses.replace(self.rig, cameras=cams)), self.source)

    def base_dir(self) -> Path:
        return Path(self.source).parent if self.source else Path.cwd()

    def deformation_spec_path(self, mirror: str | None = None) -> Path:
        """The spec file of the manufacturing class of ``mirror`` (its ``manufacturing``, else the scene's
        ``[deformation] spec``); None: the scene's.  An unknown class names the field and lists the classes."""
        from ..deform.manufacturing import manufacturing_class_path, manufacturing_classes
        from ..design.presets import cad_dir

        ref, fld = self.deformation.spec, "deformation.spec"
        if mirror is not None:
            i, mm = next((i, m) for i, m in enumerate(self.rig.mirrors) if m.name == mirror)
            if mm.manufacturing is not None:
                ref, fld = mm.manufacturing, f"rig.mirrors[{i}].manufacturing"
        path = manufacturing_class_path(ref, self.base_dir())
        if path is None:
            raise InputError(f"no manufacturing class or spec file {ref!r} (classes in {cad_dir() / 'deformations'}: "
                             f"{', '.join(manufacturing_classes())})", field=fld, source=self.source)
        return path

    def manufacturing(self, mirror: str) -> str:
        """The manufacturing class (or spec path) ``mirror`` is made with, as the scene names it."""
        m = self.rig.mirror(mirror)
        return m.manufacturing if m.manufacturing is not None else self.deformation.spec

    def design_ref(self, mirror_name: str):
        """Design reference of a mirror, resolved relative to the scene file when it is a path (a design
        given as an object or an inline table is returned as the object)."""
        ref = self.rig.mirror(mirror_name).design
        if not isinstance(ref, str):
            return ref
        p = self.base_dir() / ref
        return str(p) if ref.endswith(".toml") and p.is_file() else ref


def _with_named_placement(d: dict[str, Any]) -> dict[str, Any]:
    """``[world] placement = "NAME"`` (a string): the placement table ``[world.placements.NAME]``."""
    w = d.get("world")
    if not isinstance(w, Mapping) or not isinstance(w.get("placement"), str):
        return d
    name = w["placement"]
    named = w.get("placements") or {}
    if name not in named:
        raise InputError(f"names placement {name!r}, which [world.placements] does not have "
                         f"(it has: {', '.join(sorted(named)) or 'none'})", field="world.placement")
    return {**d, "world": {**w, "placement": named[name], "placement_name": name}}


def _with_stereo(d: dict[str, Any]) -> dict[str, Any]:
    """A scene written before the ``[stereo]`` section existed (the ``scene.json`` of an older dataset)
    takes that section from the preset scene of the same name in ``scenes/``, where the per-rig stereo
    defaults were then kept; other scenes take the defaults of :class:`StereoSettings`."""
    if "stereo" in d:
        return d
    preset = scenes_dir() / f"{d.get('name')}.toml"
    if not preset.is_file():
        return d
    st = tomllib.loads(preset.read_text()).get("stereo")
    return {**d, "stereo": st} if st is not None else d


def _with_source(sc: Scene, source: str | None) -> Scene:
    object.__setattr__(sc, "source", source)
    return sc


def scenes_dir() -> Path:
    """The folder holding scene files (``MIRRORLAB_SCENES_DIR`` overrides)."""
    from ..design.presets import data_dir

    return data_dir("scenes", "MIRRORLAB_SCENES_DIR")


def scene_names() -> list[str]:
    return sorted(p.stem for p in scenes_dir().glob("*.toml"))


def load_scene(scene: str | os.PathLike | Scene) -> Scene:
    """Load a scene from a path or a name in :func:`scenes_dir`; errors name the file and field."""
    if isinstance(scene, Scene):
        return scene
    p = Path(scene)
    if p.is_dir() and (p / "scene.json").is_file():
        p = p / "scene.json"
    if not p.is_file():
        cand = scenes_dir() / f"{scene}.toml"
        if cand.is_file():
            p = cand
        else:
            raise InputError(f"no scene file or scene of that name (scenes: {', '.join(scene_names())})",
                             source=str(scene))
    try:
        text = p.read_text()
        data = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"invalid JSON: {e}", source=str(p)) from e
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"invalid TOML: {e}", source=str(p)) from e
    except OSError as e:
        raise InputError(f"cannot read scene file: {e.strerror}", source=str(p)) from e
    return Scene.from_dict(data, source=str(p))
