"""The rendered-dataset format (schema ``mirrorlab.dataset/3``): frozen typed values, one reader, one writer.

A dataset folder ``DIR`` holds::

    DIR/manifest.json           Manifest: settings, the as-built rig (poses with assembly errors, designs,
                                intrinsics), board, truth surfaces, variant, versions, redo, frames
    DIR/scene.json              the scene as rendered, with designs/*.toml and deformation.toml beside it
    DIR/assets/truth.<m>.json   the ground-truth surface of mirror <m>, float64, exactly as rendered
    DIR/assets/surface.<m>.exr  the same height field in float32 (for viewers; not the truth)
    DIR/assets/...              render meshes, CAD bodies, textures
    DIR/frames/NNNN/<camera>.png | .exr | .gt.json   (ViewTruth)
    DIR/frames/NNNN/<camera>.<label>.exr             an experiment's layers (float32 radiance over a window)
    DIR/detections/<name>.json                        what a detector found in the images, keyed by its settings
                                                      and the images' checksums (a rerun reuses it)

An experiment's frames (a scene whose ``[world.sequence]`` gives them: the LED spiral, the laser dots, the
distance targets) are views of :class:`Layer` s and :class:`Exposure` s instead of a PNG: the digital image is
synthesised on reading, through the scene's sensor model (:meth:`mirrorlab.dataset.Dataset.exposure`).

Only this module reads or writes ``manifest.json``, ``*.gt.json`` and ``detections/*.json``.  Schema ``/2`` folders
(before the experiments' layers) read as they are; schema ``/1`` folders (written before the truth surfaces were
stored) are read too; their truth is re-derived from their
own scene and settings and checked against the stored float32 height fields (see
:meth:`mirrorlab.dataset.Dataset.as_built_rig`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..geometry.camera import PinholeCamera
from ..serialize import read_json, write_json_atomic

__all__ = ["REGION_CODES", "DATASET_SCHEMA", "READABLE_SCHEMAS", "GT_SCHEMA", "TRUTH_SCHEMA", "Settings", "Board", "Layer", "Exposure", "View",
           "Frame",
           "ViewTruth", "Manifest", "read_manifest", "write_manifest", "read_view_truth", "write_view_truth", "sha256",
           "DETECTIONS_SCHEMA", "detections_path", "read_detections", "write_detections"]

#: codes of a view's per-pixel region mask (the EXR's ``mask`` channel)
REGION_CODES = {"nothing": 0, "stereo": 1, "rim": 2, "aperture": 3, "body": 4}

DATASET_SCHEMA = "mirrorlab.dataset/3"
READABLE_SCHEMAS = ("mirrorlab.dataset/1", "mirrorlab.dataset/2", DATASET_SCHEMA)
GT_SCHEMA = "mirrorlab.view-gt/1"
TRUTH_SCHEMA = "mirrorlab.truth-surface/1"


# a truth re-derived from a folder's scene and settings must match its stored float32 height field to the
# field's rounding (|dz| <= 0.5 mm, float32 spacing 6e-8 mm there): 1e-6 mm is 16 ulps, far below any real
# disagreement
HEIGHT_FIELD_TOLERANCE_MM = 1e-6


def matches_height_field(surface, path: Path) -> bool:
    """Whether the height field ``surface`` is the one stored (float32 EXR) at ``path``, to its rounding."""
    from ..io.exr import read_heightfield_exr

    stored = read_heightfield_exr(path)
    return (stored.values.shape == surface.values.shape
            and float(np.max(np.abs(stored.values - surface.values))) <= HEIGHT_FIELD_TOLERANCE_MM)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _opt_array(v: Any) -> np.ndarray | None:
    return None if v is None else np.array(v, float)


@dataclass(frozen=True)
class Settings:
    """The resolved render settings (what the redo command passes)."""

    scale: float = 1.0
    spp: int = 0
    seed: int = 0
    deform_seed: int | None = None
    deform: bool = False
    assembly: bool = False
    pairs: int | None = None
    # pinhole datasets
    views: int | None = None
    feature_spp: int | None = None
    fill: tuple[float, float] | None = None
    tilt_deg: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = {"scale": self.scale, "spp": self.spp, "seed": self.seed, "deform_seed": self.deform_seed,
             "deform": self.deform, "assembly": self.assembly, "pairs": self.pairs}
        if self.views is not None:
            d.pop("pairs"), d.pop("deform_seed"), d.pop("assembly")
            d.update(views=self.views, feature_spp=self.feature_spp, fill=list(self.fill or ()), tilt_deg=self.tilt_deg)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Settings":
        return cls(scale=float(d["scale"]), spp=int(d["spp"]), seed=int(d["seed"]),
                   deform_seed=None if d.get("deform_seed") is None else int(d["deform_seed"]),
                   deform=bool(d.get("deform", False)), assembly=bool(d.get("assembly", False)),
                   pairs=None if d.get("pairs") is None else int(d["pairs"]),
                   views=None if d.get("views") is None else int(d["views"]),
                   feature_spp=None if d.get("feature_spp") is None else int(d["feature_spp"]),
                   fill=None if d.get("fill") is None else tuple(float(x) for x in d["fill"]),
                   tilt_deg=None if d.get("tilt_deg") is None else float(d["tilt_deg"]))


@dataclass(frozen=True)
class Board:
    pattern: tuple[int, int]      # inner corners (cols, rows)
    square_mm: float

    def to_dict(self) -> dict[str, Any]:
        return {"pattern": list(self.pattern), "square_mm": self.square_mm}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Board":
        return cls((int(d["pattern"][0]), int(d["pattern"][1])), float(d["square_mm"]))


def _window(v: Any) -> tuple[int, int, int, int]:
    x0, y0, w, h = (int(x) for x in v)
    return (x0, y0, w, h)


@dataclass(frozen=True)
class Layer:
    """Linear radiance (RGB, float32 EXR, exactly as rendered) that a view's camera recorded over ``window``
    ``(x0, y0, w, h)`` of its film, at ``spp`` samples per pixel with render seed ``seed``; ``label`` says what it
    shows (``background``, ``target``, an LED's name).  Several frames may name one file (a shared background)."""

    label: str
    file: str
    window: tuple[int, int, int, int]
    spp: int
    seed: int
    sha256: str

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "file": self.file, "window": list(self.window), "spp": self.spp, "seed": self.seed,
                "sha256": self.sha256}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Layer":
        return cls(str(d["label"]), str(d["file"]), _window(d["window"]), int(d["spp"]), int(d["seed"]), str(d["sha256"]))


@dataclass(frozen=True)
class Exposure:
    """A digital image of a view, synthesised on reading (:meth:`mirrorlab.dataset.Dataset.exposure`): the view's
    ``layers`` of these labels pasted in order over ``region`` ``(x0, y0, w, h)``, through the scene's sensor model
    with its noise drawn from ``sensor_seed`` (zero outside ``region``).  Light is linear in what is rendered, so
    this is the image the camera would have taken; storing radiance instead of digital frames lets frames that
    differ in a small window share the rest (a 20 Mpx background is rendered and stored once)."""

    label: str
    layers: tuple[str, ...]
    region: tuple[int, int, int, int]
    sensor_seed: int

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "layers": list(self.layers), "region": list(self.region),
                "sensor_seed": self.sensor_seed}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Exposure":
        return cls(str(d["label"]), tuple(str(x) for x in d["layers"]), _window(d["region"]), int(d["sensor_seed"]))


@dataclass(frozen=True)
class View:
    """One camera's record of one frame: file names (relative to the folder) and their checksums.

    A rendered image (``image``: the sensor's PNG, ``exr``: its linear radiance and maps), or, for an experiment's
    sequence, ``layers`` of radiance over windows of the film and the ``exposures`` synthesised from them (no
    ``image`` or ``exr`` then).  ``gt``: the :class:`ViewTruth`."""

    camera: str
    image: str | None
    exr: str | None
    gt: str
    n_visible: int = 0
    sha256: Mapping[str, str] = field(default_factory=dict)
    render: Mapping[str, Any] | None = None
    seconds: Mapping[str, float] | None = None
    layers: tuple[Layer, ...] = ()
    exposures: tuple[Exposure, ...] = ()

    @property
    def layered(self) -> bool:
        """Whether the view is an experiment's layers and exposures (no rendered image)."""
        return self.image is None

    def layer(self, label: str) -> Layer:
        for x in self.layers:
            if x.label == label:
                return x
        raise KeyError(f"view {self.camera!r} has no layer {label!r} ({', '.join(x.label for x in self.layers)})")

    def exposure(self, label: str | None = None) -> Exposure:
        """The exposure ``label`` (None: the only one)."""
        if label is None:
            if len(self.exposures) != 1:
                raise KeyError(f"view {self.camera!r} has {len(self.exposures)} exposures: name one")
            return self.exposures[0]
        for e in self.exposures:
            if e.label == label:
                return e
        raise KeyError(f"view {self.camera!r} has no exposure {label!r}")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"camera": self.camera}
        if self.image is not None:
            d["image"] = self.image
        if self.exr is not None:
            d["exr"] = self.exr
        d.update({"gt": self.gt, "n_visible": self.n_visible})
        if self.layers:
            d["layers"] = [x.to_dict() for x in self.layers]
            d["exposures"] = [e.to_dict() for e in self.exposures]
        if self.render is not None:
            d["render"] = dict(self.render)
        if self.seconds is not None:
            d["seconds"] = dict(self.seconds)
        d["sha256"] = dict(self.sha256)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "View":
        return cls(str(d["camera"]), None if d.get("image") is None else str(d["image"]),
                   None if d.get("exr") is None else str(d["exr"]), str(d["gt"]), int(d.get("n_visible", 0)),
                   dict(d.get("sha256", {})), d.get("render"), d.get("seconds"),
                   tuple(Layer.from_dict(x) for x in d.get("layers", ())),
                   tuple(Exposure.from_dict(x) for x in d.get("exposures", ())))

    def complete(self, folder: Path) -> bool:
        """Every file exists and matches the checksum recorded when it was written."""
        if not self.sha256:
            return False
        files = [(getattr(self, k), self.sha256.get(k)) for k in ("image", "exr", "gt") if getattr(self, k) is not None]
        files += [(x.file, x.sha256) for x in self.layers]
        for rel, digest in files:
            p = folder / rel
            if not p.is_file() or sha256(p) != digest:
                return False
        return True


@dataclass(frozen=True, eq=False)
class Frame:
    index: int
    T_world_board: np.ndarray | None
    views: tuple[View, ...] = ()
    tries: int | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"index": self.index, "T_world_board": None if self.T_world_board is None else self.T_world_board.tolist()}
        d["tries"] = self.tries
        d["views"] = [v.to_dict() for v in self.views]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Frame":
        return cls(int(d["index"]), _opt_array(d.get("T_world_board")), tuple(View.from_dict(v) for v in d.get("views", [])),
                   d.get("tries"))

    def view(self, camera: str) -> View | None:
        return next((v for v in self.views if v.camera == camera), None)


@dataclass(frozen=True, eq=False)
class ViewTruth:
    """What the renderer knows about one view (``<camera>.gt.json``): the camera and mirror as built,
    the board's corners (pixels, with the reason where one is not visible), their reflection points,
    the LEDs' pixels, the flat targets' poses (``targets``: per target its fields and ``T_world_target``).  Arrays: ``corners_px`` ``(N, 2)`` px and ``reflection_points_world`` ``(N, 3)``
    mm, NaN where not visible; ``corners_world`` ``(N, 3)`` mm."""

    camera: str
    mirror: str | None
    intrinsics: PinholeCamera
    T_world_cam: np.ndarray
    T_world_mirror: np.ndarray | None
    scale: float
    render_seed: int
    leds: tuple[Mapping[str, Any], ...] = ()
    board_pattern: tuple[int, int] | None = None
    square_mm: float | None = None
    T_world_board: np.ndarray | None = None
    corners_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    corners_reason: tuple[str | None, ...] = ()
    corners_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    reflection_points_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    region: str = "stereo"
    kind: str = "rig"
    targets: tuple[Mapping[str, Any], ...] = ()

    @property
    def visible(self) -> np.ndarray:
        return np.isfinite(self.corners_px[:, 0])

    def to_dict(self) -> dict[str, Any]:
        vis = self.visible
        d: dict[str, Any] = {"schema": GT_SCHEMA}
        if self.kind != "rig":
            d["kind"] = self.kind
        d.update({"camera": self.camera, "mirror": self.mirror, "intrinsics": self.intrinsics.to_dict(),
                  "T_world_cam": self.T_world_cam.tolist()})
        if self.T_world_mirror is not None or self.kind == "rig":
            d["T_world_mirror"] = None if self.T_world_mirror is None else self.T_world_mirror.tolist()
        if self.kind == "rig":
            d["region"] = self.region
        d.update({"scale": self.scale, "render_seed": self.render_seed, "leds": [dict(x) for x in self.leds],
                  "board_pattern": None if self.board_pattern is None else list(self.board_pattern),
                  "square_mm": self.square_mm,
                  "T_world_board": None if self.T_world_board is None else self.T_world_board.tolist(),
                  "corners_px": [[float(p[0]), float(p[1])] if v else None for p, v in zip(self.corners_px, vis)],
                  "corners_reason": list(self.corners_reason),
                  "corners_world": self.corners_world.tolist()})
        if self.kind == "rig":        # a pinhole view has no mirror to reflect in
            d["reflection_points_world"] = [p.tolist() if v and np.all(np.isfinite(p)) else None
                                            for p, v in zip(self.reflection_points_world, vis)]
        if self.targets:
            d["targets"] = [dict(t) for t in self.targets]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str | None = None) -> "ViewTruth":
        if d.get("schema") != GT_SCHEMA:
            raise InputError(f"unsupported schema {d.get('schema')!r} (expected {GT_SCHEMA})", field="schema", source=source)

        def pts(key: str, k: int) -> np.ndarray:
            v = d.get(key) or []
            return np.array([[np.nan] * k if p is None else p for p in v], float).reshape(-1, k)

        px = pts("corners_px", 2)
        refl = pts("reflection_points_world", 3)
        if not len(refl) and len(px):
            refl = np.full((len(px), 3), np.nan)
        return cls(camera=str(d["camera"]), mirror=d.get("mirror"), intrinsics=PinholeCamera.from_dict(d["intrinsics"]),
                   T_world_cam=np.array(d["T_world_cam"], float), T_world_mirror=_opt_array(d.get("T_world_mirror")),
                   scale=float(d.get("scale", 1.0)), render_seed=int(d.get("render_seed", 0)),
                   leds=tuple(d.get("leds") or ()),
                   board_pattern=None if d.get("board_pattern") is None else tuple(d["board_pattern"]),
                   square_mm=d.get("square_mm"), T_world_board=_opt_array(d.get("T_world_board")),
                   corners_px=px, corners_reason=tuple(d.get("corners_reason") or ()), corners_world=pts("corners_world", 3),
                   reflection_points_world=refl, region=str(d.get("region", "stereo")), kind=str(d.get("kind", "rig")),
                   targets=tuple(d.get("targets") or ()))


@dataclass(frozen=True, eq=False)
class Manifest:
    """``manifest.json``.  ``rig``: the as-built rig as rendered (per mirror its design, as-built and nominal
    pose, deformation spec; per camera its intrinsics at the dataset's scale and both poses), in the
    form :meth:`mirrorlab.scene.realise.RealRig.to_dict` writes; ``truth_surfaces``: per mirror the
    float64 truth file and its checksum (schema ``/2``)."""

    schema: str
    settings: Settings
    frames: tuple[Frame, ...] = ()
    kind: str = "rig"
    status: str = "running"
    config_hash: str | None = None
    scene_name: str | None = None
    scene_source: str | None = None
    scene: Mapping[str, Any] | None = None
    scene_file: str = "scene.json"
    rig: Mapping[str, Any] = field(default_factory=dict)
    board: Board | None = None
    truth_surfaces: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    ground_truth_surfaces: Mapping[str, str] = field(default_factory=dict)
    region_codes: Mapping[str, int] | None = None
    variant: Mapping[str, Any] | None = None
    versions: Mapping[str, str] | None = None
    redo: str | None = None
    timing_s: Mapping[str, Any] = field(default_factory=dict)
    failure: Mapping[str, Any] | None = None
    # pinhole datasets: the camera alone
    camera: str | None = None
    intrinsics: PinholeCamera | None = None
    T_world_cam: np.ndarray | None = None
    sensor: Mapping[str, Any] | None = None

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(self.rig.get("cameras", {}))

    @property
    def mirror_names(self) -> tuple[str, ...]:
        return tuple(self.rig.get("mirrors", {}))

    def with_frames(self, frames) -> "Manifest":
        return replace(self, frames=tuple(frames))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab render dataset`` prints of a render just made: the frames and views, and the time."""
        t = self.timing_s
        return [f"{len(self.frames)} frames, {t.get('rendered_views', 0)} views rendered, {t.get('skipped_views', 0)} "
                f"already done; {float(t.get('total') or 0.0):.1f} s"]

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"schema": self.schema}
        if self.kind != "rig":
            d["kind"] = self.kind
        d.update({"config_hash": self.config_hash, "status": self.status, "scene_name": self.scene_name,
                  "scene_source": self.scene_source})
        if self.kind == "pinhole":
            d.update({"camera": self.camera, "intrinsics": self.intrinsics.to_dict() if self.intrinsics else None,
                      "T_world_cam": None if self.T_world_cam is None else self.T_world_cam.tolist()})
        else:
            d.update({"scene": self.scene, "scene_file": self.scene_file})
        d["settings"] = self.settings.to_dict()
        d["rig"] = self.rig
        d["board"] = self.board.to_dict() if self.board else None
        if self.kind != "pinhole":
            d["truth_surfaces"] = {k: dict(v) for k, v in self.truth_surfaces.items()}
            d["ground_truth_surfaces"] = dict(self.ground_truth_surfaces)
            d["region_codes"] = self.region_codes
        if self.sensor is not None:
            d["sensor"] = self.sensor
        d.update({"variant": self.variant, "versions": self.versions, "redo": self.redo,
                  "frames": [f.to_dict() for f in self.frames], "timing_s": dict(self.timing_s)})
        if self.failure is not None:
            d["failure"] = dict(self.failure)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str | None = None) -> "Manifest":
        schema = d.get("schema")
        if schema not in READABLE_SCHEMAS:
            raise InputError(f"unsupported schema {schema!r} (this mirrorlab reads {', '.join(READABLE_SCHEMAS)}); "
                             "render the dataset again with the redo command in its manifest", field="schema", source=source)
        try:
            return cls(
                schema=schema, settings=Settings.from_dict(d["settings"]),
                frames=tuple(Frame.from_dict(f) for f in d.get("frames", [])), kind=str(d.get("kind", "rig")),
                status=str(d.get("status", "")), config_hash=d.get("config_hash"), scene_name=d.get("scene_name"),
                scene_source=d.get("scene_source"), scene=d.get("scene"), scene_file=str(d.get("scene_file", "scene.json")),
                rig=d.get("rig", {}), board=None if d.get("board") is None else Board.from_dict(d["board"]),
                truth_surfaces=d.get("truth_surfaces", {}), ground_truth_surfaces=d.get("ground_truth_surfaces", {}),
                region_codes=d.get("region_codes"), variant=d.get("variant"), versions=d.get("versions"),
                redo=d.get("redo"), timing_s=d.get("timing_s", {}), failure=d.get("failure"), camera=d.get("camera"),
                intrinsics=None if d.get("intrinsics") is None else PinholeCamera.from_dict(d["intrinsics"]),
                T_world_cam=_opt_array(d.get("T_world_cam")), sensor=d.get("sensor"))
        except InputError as e:
            raise e.with_source(source) if source else e
        except KeyError as e:
            raise InputError("missing field", field=str(e.args[0]), source=source) from e
        except (TypeError, ValueError, IndexError) as e:
            raise InputError(f"malformed manifest ({type(e).__name__}: {e})", source=source) from e


def read_manifest(folder: str | Path) -> tuple[Path, Manifest]:
    """``(manifest path, Manifest)`` of a dataset folder; errors name the folder or the field."""
    d = Path(folder)
    mp = d / "manifest.json"
    if not mp.is_file():
        raise InputError("not a dataset folder (no manifest.json)", source=str(d))
    return mp, Manifest.from_dict(read_json(mp), source=str(mp))


def write_manifest(folder: str | Path, manifest: Manifest) -> Path:
    return write_json_atomic(Path(folder) / "manifest.json", manifest.to_dict())


DETECTIONS_SCHEMA = "mirrorlab.detections/1"


def detections_path(folder: str | Path, name: str) -> Path:
    return Path(folder) / "detections" / f"{name}.json"


def read_detections(folder: str | Path, name: str, key: str) -> Mapping[str, Any] | None:
    """The records stored under ``name`` when they were made with ``key``; None when there are none or others."""
    p = detections_path(folder, name)
    if not p.is_file():
        return None
    d = read_json(p)
    if not isinstance(d, Mapping) or d.get("schema") != DETECTIONS_SCHEMA:
        raise InputError(f"unsupported schema {d.get('schema') if isinstance(d, Mapping) else d!r} "
                         f"(expected {DETECTIONS_SCHEMA})", field="schema", source=str(p))
    return d.get("records") if d.get("key") == key else None


def write_detections(folder: str | Path, name: str, key: str, records: Mapping[str, Any]) -> Path:
    """Store a detector's ``records`` in the dataset under ``name``, with the ``key`` they were made with."""
    p = detections_path(folder, name)
    p.parent.mkdir(parents=True, exist_ok=True)
    return write_json_atomic(p, {"schema": DETECTIONS_SCHEMA, "name": name, "key": key, "records": dict(records)})


def read_view_truth(path: str | Path) -> ViewTruth:
    return ViewTruth.from_dict(read_json(path), source=str(path))


def write_view_truth(path: str | Path, truth: ViewTruth) -> Path:
    return write_json_atomic(path, truth.to_dict())
