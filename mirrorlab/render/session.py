"""What a dataset's render is asked for and made with: the resolved request (:class:`RenderRequest`), the rig check
(:func:`check_rig`), the configuration whose hash names a dataset folder's settings (:func:`_config`), the seeds of
its views and its manifest.  Shared by the board frames (:mod:`.dataset`) and an experiment's sequence
(:mod:`.sequence`)."""

from __future__ import annotations

import hashlib
import json
import math
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..dataset.format import DATASET_SCHEMA, Board, Manifest, Settings
from ..errors import InputError, RigError
from ..frames import apply_T, invert_T
from ..provenance import redo_command
from ..scene.realise import RealRig
from ..scene.scene import Scene, load_scene
from ..serialize import dataclass_to_dict

__all__ = ["check_rig", "RenderOptions", "RenderRequest", "view_seed"]


def check_rig(rr: RealRig):
    """Refuse impossible rigs with a reason naming the scene file and field; returns the geometric check
    (:class:`~mirrorlab.scene.rigcheck.RigCheck`, with its warnings)."""
    sc = rr.scene
    room = sc.world.room
    for i, cm in enumerate(sc.rig.cameras):
        cam = rr.cameras[cm.name]
        C = cam.T_world_cam[:3, 3]
        if not room.contains(C, 1.0):
            raise RigError(f"camera {cm.name!r} is outside the room", field=f"rig.cameras[{i}]", source=sc.source)
        for mname, m in rr.mirrors.items():
            p = apply_T(invert_T(m.T_world_mirror), C)
            prof, body = m.design.profile, m.design.body
            r = math.hypot(p[0], p[1])
            if r <= prof.outer_radius and -body.depth < p[2] < float(m.surface.sag(np.array(r), np.array(math.atan2(p[1], p[0])))):
                in_bore = r < prof.aperture_radius
                in_pocket = (abs(p[0]) < body.pocket_width / 2 and abs(p[1]) < body.pocket_height / 2
                             and p[2] < -body.depth + body.pocket_depth)
                if not (in_bore or in_pocket):
                    raise RigError(f"camera {cm.name!r} has its pinhole inside the body of mirror {mname!r} "
                                   f"(mirror frame: r = {r:.2f} mm, z = {p[2]:.2f} mm)", field=f"rig.cameras[{i}]",
                                   source=sc.source)
        # it must see its mirror: the vertex projects into the image, in front of the camera
        m = rr.mirrors[cm.mirror]
        v_cam = apply_T(invert_T(cam.T_world_cam), m.T_world_mirror[:3, 3])
        px = cam.intrinsics.project(v_cam)
        if not (v_cam[2] > 0 and cam.intrinsics.in_image(px)):
            raise RigError(f"camera {cm.name!r} does not see mirror {cm.mirror!r} (its vertex is not in the image)",
                           field=f"rig.cameras[{i}]", source=sc.source)
    for i, mm in enumerate(sc.rig.mirrors):
        if not room.contains(rr.mirrors[mm.name].T_world_mirror[:3, 3], 1.0):
            raise RigError(f"mirror {mm.name!r} is outside the room", field=f"rig.mirrors[{i}]", source=sc.source)
    for i, led in enumerate(sc.world.leds):
        if not room.contains(np.array(led.position_mm), led.radius_mm):
            raise RigError(f"LED {led.name!r} is outside the room (behind a wall)", field=f"world.leds[{i}]", source=sc.source)
    for i, t in enumerate(sc.world.targets):
        T = t.T_world_target(rr.T_world_rig)
        w, h = t.size_mm
        pts = apply_T(T, np.array([[sx * w / 2, sy * h / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)]))
        if not np.all(room.contains(pts, 0.0)):
            raise RigError(f"target {t.name!r} is not inside the room (behind a wall)", field=f"world.targets[{i}]",
                           source=sc.source)
    # the geometric check: views blocked, solids overlapping, a baseline that disagrees (scene/rigcheck.py); a
    # dataset's scene.json written before the baseline was defined viewpoint to viewpoint holds the mirrors'
    # vertex-to-vertex distance: accepted here with a warning, so that old datasets resume and redo
    from ..scene.rigcheck import check_rig_geometry

    c = check_rig_geometry(rr, legacy_baseline=True)
    c.raise_if_refused()
    return c


def _config(scene: Scene, rr: RealRig, scale: float, spp: int, seed: int, deform_seed: int | None, deform: bool,
            assembly: bool) -> dict[str, Any]:
    """What determines the images: resolved rig content (designs, deformation, poses), world,
    sensor and render settings; not file names, so a redo from the dataset's own ``scene.json``
    matches."""
    from ..scene.scene import LIT_RENDER_FIELDS
    from .scene_dict import mirror_bsdf_dict
    from ..scene.sensor import NOISE_MODEL

    d = _without_new_defaults(scene.to_dict())
    world, render = dict(d["world"]), dict(d["render"])
    # of the named placements only the one drawn from changes the images (a folder rendered before a
    # scene gained another protocol keeps its hash); nor does the name of the reports' protocol
    world.pop("reference_placement", None)
    named = {k: v for k, v in (world.pop("placements", None) or {}).items() if k == scene.world.placement_name}
    if named:
        world["placements"] = named
    # a band's detector noise is the planner's figure, not something the renderer uses; nor does the
    # number of draws a placement may take change a drawn pose (draws are seeded in sequence): it stands
    # at 300, its value when the first datasets were made, so that their hashes hold
    for pl in [world.get("placement")] + list((world.get("placements") or {}).values()):
        if pl:
            pl["max_tries"] = LEGACY_MAX_TRIES
        for band in (pl or {}).get("bands") or []:
            band.pop("detector_noise_px", None)
    cfg: dict[str, Any] = {}
    if scene.render.lit:
        world["lights"] = [dataclass_to_dict(x) for x in scene.world.lamps()]   # the defaults resolved
    else:
        # a self-lit render does not use these: at their defaults the configuration (and the hash
        # of every existing self-lit dataset) stays what it was before they existed
        world.pop("lights", None)
        for k in LIT_RENDER_FIELDS:
            render.pop(k, None)
    bayer = {c.name: c.bayer for c in scene.rig.cameras if c.bayer is not None}
    if bayer:
        cfg["bayer"] = bayer
    rough = {n: b for n, m in rr.mirrors.items() if (b := mirror_bsdf_dict(rr, n))["type"] != "conductor"}
    if rough:
        # rough chrome changed the images of deformed mirrors: a folder rendered before (smooth
        # mirrors, same scene and spec) must not be resumed with these
        cfg["mirror_bsdf"] = rough
    # what a part is attached to changes no image (the rig check reads it)
    parts = [{k: v for k, v in p.items() if k != "attached_to"} for p in d["rig"].get("parts", [])]
    return {"rig": _config_rig(rr.to_dict()), "rig_parts": parts, "world": world, "sensor": d["sensor"],
            "noise_model": NOISE_MODEL, "render": render, "scale": scale, "spp": spp, "seed": seed,
            "deform": deform, "assembly": assembly, **cfg}


def _config_rig(rig: dict[str, Any]) -> dict[str, Any]:
    """The as-built rig's dict without what does not change the images and was not there when the first
    datasets were made, so their hashes still hold: a mirror's manufacturing class name (its spec's
    values are there) and a spec's provenance.  (A spec's ``form`` and a sanding ``amplitude_relative``
    are absent from the dict unless given, so they need no dropping.)"""
    mirrors = {}
    for n, m in rig["mirrors"].items():
        m = {k: v for k, v in m.items() if k != "manufacturing"}
        if m.get("deformation") is not None:
            m["deformation"] = {k: v for k, v in m["deformation"].items() if k != "provenance"}
        mirrors[n] = m
    return {**rig, "mirrors": mirrors}


#: ``world.placement.max_tries`` as the configuration records it, whatever its value (see :func:`_config`)
LEGACY_MAX_TRIES = 300


#: scene fields added after datasets were made, with the value that means "as before": while a field
#: holds it, it is left out of the configuration, so those datasets keep their config hash and resume
NEW_FIELD_DEFAULTS: dict[str, dict[str, Any]] = {"rig.cameras": {"f_number": None, "focus_distance_mm": None},
                                                 "rig.mirrors": {"viewpoint_mm": None},
                                                 "world": {"placements": {}, "placement_name": ""},
                                                 "world.placement": {"bands": []}, "world.placements.*": {"bands": []}}


def _without_new_defaults(d: dict[str, Any]) -> dict[str, Any]:
    """``d`` (a scene's ``to_dict``) without the fields of :data:`NEW_FIELD_DEFAULTS` at their defaults."""
    out = json.loads(json.dumps(d))
    for path, fields in NEW_FIELD_DEFAULTS.items():
        node: Any = out
        for key in path.split("."):
            if key == "*":      # every value of a table (e.g. each named placement)
                node = list(node.values()) if isinstance(node, dict) else None
            else:
                node = node.get(key) if isinstance(node, dict) else None
        for item in (node if isinstance(node, list) else [node] if isinstance(node, dict) else []):
            for k, v in fields.items():
                if k in item and item[k] == v:
                    del item[k]
    return out


def _config_hash(cfg: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def view_seed(seed: int, frame: int, camera: str) -> int:
    return zlib.crc32(f"{seed}:{frame}:{camera}".encode()) & 0x7FFFFFFF


@dataclass(frozen=True)
class RenderOptions:
    """What ``render dataset`` is asked for, before the scene's defaults: ``pairs`` (frames), ``scale``
    (resolution factor), ``spp``, ``seed`` (board poses and renders), ``deform_seed``, ``deform`` and ``assembly``
    (the seeded errors on or off), ``variant`` (Mitsuba's), ``maps`` (depth/region maps) and ``placement`` (a named
    board placement of the scene).  None: the scene's value."""

    pairs: int | None = None
    scale: float = 1.0
    spp: int | None = None
    seed: int | None = None
    deform_seed: int | None = None
    deform: bool | None = None
    assembly: bool | None = None
    variant: str | None = None
    maps: bool | None = None
    placement: str | None = None

    @classmethod
    def of(cls, options: "RenderOptions | None" = None, **asked: Any) -> "RenderOptions":
        """``options`` (None: nothing asked) with the fields named in ``asked`` replaced (another name: TypeError)."""
        return replace(options if options is not None else cls(), **asked)


@dataclass(frozen=True)
class RenderRequest:
    """What ``render dataset`` was asked for, with every default resolved from the scene."""

    scene: Scene
    out: Path
    pairs: int
    scale: float
    spp: int
    feature_spp: int
    seed: int
    deform_seed: int | None
    deform: bool
    assembly: bool
    variant: str | None = None

    @classmethod
    def resolve(cls, scene: str | Path | Scene, out: str | Path, options: RenderOptions | None = None,
                **asked: Any) -> "RenderRequest":
        """The request for ``options`` (:class:`RenderOptions`; or its fields given by name in ``asked``)."""
        from .scene_dict import valid_spp

        o = RenderOptions.of(options, **asked)
        sc = load_scene(scene).with_placement(o.placement)
        if o.maps is not None and bool(o.maps) != sc.render.maps:
            sc = replace(sc, render=replace(sc.render, maps=bool(o.maps)))
        if o.scale <= 0:
            raise InputError("must be > 0", field="--scale")
        pairs = o.pairs
        seq = sc.world.sequence
        if seq is not None:
            # an experiment's sequence renders every one of its frames, no maps (its views are windows)
            if pairs is not None and int(pairs) != len(seq.frames):
                raise InputError(f"the scene's sequence has {len(seq.frames)} frames; leave --pairs out", field="--pairs")
            pairs = len(seq.frames)
            if sc.render.maps:
                sc = replace(sc, render=replace(sc.render, maps=False))
        pairs = sc.pairs if pairs is None else int(pairs)
        if pairs < 1:
            raise InputError("must be >= 1", field="--pairs")
        # spp (and --spp) of the scene's lighting: spp / feature_spp self-lit, lit_spp / lit_feature_spp lit
        return cls(sc, Path(out), pairs, float(o.scale),
                   valid_spp(sc.render.frame_spp if o.spp is None else int(o.spp), sc.render.active_sampler),
                   valid_spp(sc.render.window_spp, sc.render.active_sampler), sc.seed if o.seed is None else int(o.seed),
                   o.deform_seed, sc.deformation.enabled if o.deform is None else bool(o.deform),
                   sc.assembly.enabled if o.assembly is None else bool(o.assembly), o.variant)

    @property
    def settings(self) -> Settings:
        return Settings(scale=self.scale, spp=self.spp, seed=self.seed, deform_seed=self.deform_seed, deform=self.deform,
                        assembly=self.assembly, pairs=self.pairs)

    def redo(self) -> str:
        """The command that redoes this dataset from its own ``scene.json``: every value resolved."""
        return redo_command("render dataset", (), {
            "scene": self.out / "scene.json", "out": self.out, "pairs": self.pairs, "scale": self.scale, "spp": self.spp,
            "seed": self.seed, "deform-seed": self.deform_seed, "deform": self.deform, "assembly": self.assembly})


def _manifest(req: RenderRequest, rr: RealRig, config_hash: str, variant: dict[str, Any]) -> Manifest:
    from ..provenance import versions
    from .truth import REGION_CODES

    sc, spec = req.scene, req.scene.world.board
    return Manifest(schema=DATASET_SCHEMA, settings=req.settings, config_hash=config_hash, status="running",
                    scene_name=sc.name, scene_source=sc.source, scene=sc.to_dict(), scene_file="scene.json",
                    rig=rr.to_dict(), board=Board((spec.cols, spec.rows), spec.square_mm), region_codes=REGION_CODES,
                    variant=variant, versions=versions(), redo=req.redo())


_view_seed = view_seed
