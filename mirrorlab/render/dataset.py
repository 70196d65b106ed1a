"""Rendering a rig dataset: ``mirrorlab render dataset --scene SCENE --out DIR``.

The folder's format (schema ``mirrorlab.dataset/2``: manifest, scene, assets with the float64
ground-truth surfaces, frames) belongs to :mod:`mirrorlab.dataset`, which also writes it
(:class:`~mirrorlab.dataset.DatasetWriter`).  Here: the resolved settings
(:class:`RenderRequest`), the renderer with the as-built rig loaded (:class:`RenderSession`:
board placement, corner truth, one view), and :func:`render_dataset`, which joins them.
Re-running the same command keeps every finished view (checked by SHA-256); a folder made with
other settings is refused, never overwritten.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import sys
import time
import zlib
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dataclasses import dataclass, replace

from ..dataset.format import DATASET_SCHEMA, Board, Frame, Manifest, Settings, ViewTruth
from ..errors import InputError, RigError
from ..frames import apply_T, invert_T
from ..provenance import redo_command
from ..serialize import dataclass_to_dict
from ..scene.realise import RealRig, realise
from ..scene.scene import Scene, load_scene

__all__ = ["RigError", "check_rig", "render_dataset", "RenderRequest", "RenderSession", "film_window"]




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
    from .scene_dict import mirror_bsdf
    from .sensor import NOISE_MODEL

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
    rough = {n: b for n, m in rr.mirrors.items() if (b := mirror_bsdf(rr, n))["type"] != "conductor"}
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


def _draw_board(rr: RealRig, renderer, frame: int, seed: int) -> tuple[np.ndarray, dict[str, Any], int, dict[str, int]]:
    from .truth import corner_truth, square_px

    sc = rr.scene
    pl, spec, room = sc.world.placement.for_frame(frame), sc.world.board, sc.world.room
    rng = pl.rng(seed, frame)
    why: dict[str, int] = {}
    for attempt in range(1, pl.max_tries + 1):
        T = pl.draw(spec, rng, rr.T_world_rig)
        outline = apply_T(T, spec.outline_board())
        if not np.all(room.contains(outline, 5.0)):
            why["board outside the room"] = why.get("board outside the room", 0) + 1
            continue
        renderer.set_board(T)
        truths = {}
        ok = True
        for cam in rr.cameras:
            t = corner_truth(rr, renderer, cam, spec, T)
            frac = float(t["visible"].mean())
            sq = np.nanmin(square_px(t["px"], spec.cols, spec.rows)) / rr.scale if t["visible"].any() else 0.0
            if frac < pl.min_visible_fraction:
                reasons = [r for r in t["reason"] if r]
                key = f"{cam}: {max(set(reasons), key=reasons.count)}"
                why[key] = why.get(key, 0) + 1
                ok = False
                break
            if not sq >= pl.min_square_px:
                why[f"{cam}: squares smaller than {pl.min_square_px} px"] = why.get(f"{cam}: squares smaller than {pl.min_square_px} px", 0) + 1
                ok = False
                break
            truths[cam] = t
        if ok:
            return T, truths, attempt, why
    detail = "; ".join(f"{k} ({v}x)" for k, v in sorted(why.items(), key=lambda kv: -kv[1]))
    raise RigError(f"frame {frame}: no board pose visible in all cameras after {pl.max_tries} tries ({detail})",
                   field="world.placement", source=sc.source)


def _view_seed(seed: int, frame: int, camera: str) -> int:
    return zlib.crc32(f"{seed}:{frame}:{camera}".encode()) & 0x7FFFFFFF


def _feature_window(K, Kr, truths: dict[str, Any], outline_px: np.ndarray | None, spec) -> tuple[int, int, int, int] | None:
    """Window ``(x0, y0, w, h)`` of the render camera ``Kr`` around the board's image: the bounding
    box of the projected board outline (margin included) and of the visible corners, plus 2 px and
    one local square size (for outline points whose image fell outside the stereo part)."""
    from .truth import square_px

    px = truths["px"]
    pts = px[np.isfinite(px[:, 0])]
    if outline_px is not None:
        pts = np.concatenate([pts, outline_px[np.isfinite(outline_px[:, 0])]])
    if not len(pts):
        return None
    q = pts if Kr is K else Kr.project(K.rays(pts))
    sq = np.nanmax(square_px(px, spec.cols, spec.rows)) if np.isfinite(px[:, 0]).any() else np.nan
    grow = (sq if np.isfinite(sq) else 10.0) + 2.0
    return film_window(q, Kr.width, Kr.height, grow)


def film_window(px: np.ndarray, width: int, height: int, margin: float) -> tuple[int, int, int, int] | None:
    """Window ``(x0, y0, w, h)`` of a ``width x height`` film around the finite pixels ``px`` ``(N, 2)``
    plus ``margin`` px, clipped to the film; None if nothing is left."""
    px = px[np.all(np.isfinite(px), -1)]
    if not len(px):
        return None
    x0 = int(max(0, np.floor(px[:, 0].min() - margin)))
    y0 = int(max(0, np.floor(px[:, 1].min() - margin)))
    x1 = int(min(width, np.ceil(px[:, 0].max() + margin) + 1))
    y1 = int(min(height, np.ceil(px[:, 1].max() + margin) + 1))
    if x1 <= x0 or y1 <= y0:
        return None
    # sizes in steps of 64 px: each new film size costs a kernel compilation (about 1 s)
    w = min(width, -(-(x1 - x0) // 64) * 64)
    h = min(height, -(-(y1 - y0) // 64) * 64)
    return (min(x0, width - w), min(y0, height - h), w, h)


def _led_windows(K, Kr, leds: list[dict[str, Any]], half: int = 32) -> list[tuple[int, int, int, int]]:
    """Fixed 64 x 64 px windows (one kernel size) around each LED image, render-camera pixels."""
    out = []
    for led in leds:
        for region in ("stereo", "rim"):
            p = led.get(f"px_{region}")
            if p is None:
                continue
            q = np.asarray(p, float)
            if Kr is not K:
                q = Kr.project(K.rays(q))
            w, h = min(2 * half, Kr.width), min(2 * half, Kr.height)
            x0 = int(np.clip(round(q[0]) - half, 0, Kr.width - w))
            y0 = int(np.clip(round(q[1]) - half, 0, Kr.height - h))
            out.append((x0, y0, w, h))
    return out


def _render_view(rr: RealRig, renderer, camera: str, spp: int, feature_spp: int, seed: int,
                 truths: dict[str, Any] | None, leds: list[dict[str, Any]] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Linear RGB at the camera's pixels: ``spp`` everywhere, ``feature_spp`` in the board and LED windows;
    distortion applied by resampling the ideal render.  Returns ``(image, info)``."""
    import cv2

    from .scene_dict import camera_render_intrinsics

    K = rr.cameras[camera].intrinsics
    Kr = camera_render_intrinsics(rr.cameras[camera])
    t0 = time.perf_counter()
    img = renderer.render(camera, spp=spp, seed=seed)
    info: dict[str, Any] = {"spp": spp, "seconds_base": time.perf_counter() - t0}
    spec = rr.scene.world.board
    win = None
    if truths is not None and feature_spp > spp:
        from .truth import board_outline_px

        win = _feature_window(K, Kr, truths, board_outline_px(rr, camera, spec, truths["T_world_board"]), spec)
    windows = [win] if win is not None else []
    if leds and feature_spp > spp:
        windows += _led_windows(K, Kr, leds)
    if windows:
        t1 = time.perf_counter()
        for k, (x0, y0, w, h) in enumerate(windows):
            img[y0:y0 + h, x0:x0 + w] = renderer.render(camera, spp=feature_spp, seed=seed + 1 + k, crop=(x0, y0, w, h))
        info.update(feature_window=list(win) if win is not None else None, led_windows=[list(w) for w in windows[1 if win else 0:]],
                    feature_spp=feature_spp, seconds_feature=time.perf_counter() - t1)
    if Kr is not K:
        mx, my = _remap_grid(K, Kr)
        img = cv2.remap(img, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return img, info


@functools.lru_cache(maxsize=4)
def _remap_grid(K, Kr) -> tuple[np.ndarray, np.ndarray]:
    """Where each pixel of the distorted camera ``K`` samples the ideal render ``Kr`` (cached per
    camera: undistorting every pixel takes seconds at 5 Mpx)."""
    q = Kr.project(K.rays(K.pixel_grid())).astype(np.float32)
    return np.ascontiguousarray(q[..., 0]), np.ascontiguousarray(q[..., 1])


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
    def resolve(cls, scene: str | Path | Scene, out: str | Path, pairs: int | None = None, scale: float = 1.0,
                spp: int | None = None, seed: int | None = None, deform_seed: int | None = None,
                deform: bool | None = None, assembly: bool | None = None, variant: str | None = None,
                maps: bool | None = None, placement: str | None = None) -> "RenderRequest":
        from .scene_dict import valid_spp

        sc = load_scene(scene).with_placement(placement)
        if maps is not None and bool(maps) != sc.render.maps:
            sc = replace(sc, render=replace(sc.render, maps=bool(maps)))
        if scale <= 0:
            raise InputError("must be > 0", field="--scale")
        pairs = sc.pairs if pairs is None else int(pairs)
        if pairs < 1:
            raise InputError("must be >= 1", field="--pairs")
        # spp (and --spp) of the scene's lighting: spp / feature_spp self-lit, lit_spp / lit_feature_spp lit
        return cls(sc, Path(out), pairs, float(scale),
                   valid_spp(sc.render.frame_spp if spp is None else int(spp), sc.render.active_sampler),
                   valid_spp(sc.render.window_spp, sc.render.active_sampler), sc.seed if seed is None else int(seed), deform_seed,
                   sc.deformation.enabled if deform is None else bool(deform),
                   sc.assembly.enabled if assembly is None else bool(assembly), variant)

    @property
    def settings(self) -> Settings:
        return Settings(scale=self.scale, spp=self.spp, seed=self.seed, deform_seed=self.deform_seed, deform=self.deform,
                        assembly=self.assembly, pairs=self.pairs)

    def redo(self) -> str:
        """The command that redoes this dataset from its own ``scene.json``: every value resolved."""
        return redo_command("render dataset", (), {
            "scene": self.out / "scene.json", "out": self.out, "pairs": self.pairs, "scale": self.scale, "spp": self.spp,
            "seed": self.seed, "deform-seed": self.deform_seed, "deform": self.deform, "assembly": self.assembly})


class RenderSession:
    """The renderer with one as-built rig loaded: board placement, corner truth and views of it."""

    def __init__(self, rr: RealRig, assets: dict[str, str], seed: int, variant: str | None = None, boards: bool = True):
        from ..io.ply import read_ply
        from .mitsuba_adapter import Renderer
        from .scene_dict import build_scene_dict

        sc = rr.scene
        self.rr = rr
        self.spec = sc.world.board
        T0 = np.eye(4)
        T0[:3, 3] = sc.world.room.hi - 1.0  # parked in a corner until the first frame
        bodies = {n: read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
        sdict = build_scene_dict(rr, assets, sc.render, self.spec if boards else None, T0, seed, bodies=bodies)
        self.renderer = Renderer(sdict, prefer=variant or sc.render.variant)

    def place_board(self, frame: int, seed: int, previous: Frame | None) -> tuple[np.ndarray | None, dict, int | None]:
        """``(T_world_board, corner truth per camera, tries)`` of ``frame``: the earlier run's pose when
        there is one (a resumed frame must show the same board), else a new seeded draw."""
        from .truth import corner_truth

        cams = list(self.rr.cameras)
        if not self.rr.scene.world.boards:
            return None, {c: None for c in cams}, 0
        if previous is not None and previous.T_world_board is not None:
            T = previous.T_world_board
            self.renderer.set_board(T)
            return T, {c: corner_truth(self.rr, self.renderer, c, self.spec, T) for c in cams}, previous.tries
        T, truths, tries, _why = _draw_board(self.rr, self.renderer, frame, seed)   # leaves the board at T
        return T, truths, tries

    def view(self, camera: str, frame: int, seed: int, spp: int, feature_spp: int, truth: dict | None, T_board,
             maps: bool) -> tuple[np.ndarray, np.ndarray, dict, ViewTruth, dict, dict]:
        """``(image, linear, maps, truth, render info, seconds)`` of one view."""
        from .sensor import apply_sensor
        from .truth import led_truth, view_maps

        rr = self.rr
        t0 = time.perf_counter()
        vseed = _view_seed(seed, frame, camera)
        leds = led_truth(rr, self.renderer, camera)
        lin, rinfo = _render_view(rr, self.renderer, camera, spp, feature_spp, vseed, truth, leds)
        t_render = time.perf_counter() - t0
        img = apply_sensor(lin, rr.scene.sensor, vseed + 1, rr.scene.rig.camera(camera).bayer)
        mp = view_maps(rr, self.renderer, camera) if maps else {}
        t_maps = time.perf_counter() - t0 - t_render
        cam = rr.cameras[camera]
        vt = ViewTruth(camera=camera, mirror=cam.mirror, intrinsics=cam.intrinsics, T_world_cam=cam.T_world_cam,
                       T_world_mirror=rr.mirrors[cam.mirror].T_world_mirror, scale=rr.scale, render_seed=vseed,
                       leds=tuple(leds))
        if truth is not None:
            vis = truth["visible"]
            vt = replace(vt, board_pattern=(self.spec.cols, self.spec.rows), square_mm=self.spec.square_mm,
                         T_world_board=np.asarray(T_board, float),
                         corners_px=np.where(vis[:, None], truth["px"], np.nan),
                         corners_reason=tuple(r or None for r in truth["reason"]), corners_world=truth["X_world"],
                         reflection_points_world=np.where(vis[:, None], truth["P_world"], np.nan))
        return img, lin, mp, vt, rinfo, {"render": t_render, "maps": t_maps}


def _manifest(req: RenderRequest, rr: RealRig, config_hash: str, variant: dict[str, Any]) -> Manifest:
    from ..provenance import versions
    from .truth import REGION_CODES

    sc, spec = req.scene, req.scene.world.board
    return Manifest(schema=DATASET_SCHEMA, settings=req.settings, config_hash=config_hash, status="running",
                    scene_name=sc.name, scene_source=sc.source, scene=sc.to_dict(), scene_file="scene.json",
                    rig=rr.to_dict(), board=Board((spec.cols, spec.rows), spec.square_mm), region_codes=REGION_CODES,
                    variant=variant, versions=versions(), redo=req.redo())


def render_dataset(scene: str | Path | Scene, out: str | Path, pairs: int | None = None, scale: float = 1.0,
                   spp: int | None = None, seed: int | None = None, deform_seed: int | None = None,
                   deform: bool | None = None, assembly: bool | None = None, variant: str | None = None,
                   progress: bool = True, echo: Callable[[str], None] | None = None,
                   maps: bool | None = None, placement: str | None = None, frames=None) -> Manifest:
    """Render ``pairs`` frames (one board pose each, every camera) into ``out``; returns the manifest.

    ``maps`` overrides the scene's ``render.maps`` (depth/region maps in the EXR; off for calibration
    datasets, which need only images and corners); the override is kept in the folder's scene.json.
    ``placement``: a named board placement of the scene's ``[world.placements]`` instead of its
    default (kept in scene.json too, so the redo command needs no option for it).
    ``frames``: only these frame indices (of ``range(pairs)``), the folder then a shard of the dataset
    (status ``shard``): shards rendered side by side (e.g. on a cluster's workers) become one dataset with
    :func:`mirrorlab.dataset.writer.merge_shards`; each frame is the same as in a render of all of them.
    """
    from tqdm import tqdm

    from ..dataset.writer import DatasetWriter
    from .assets import prepare_assets

    say = echo or (lambda m: None)
    req = RenderRequest.resolve(scene, out, pairs, scale, spp, seed, deform_seed, deform, assembly, variant, maps, placement)
    sc = req.scene
    t_start = time.perf_counter()
    rr = realise(sc, scale=req.scale, deform=req.deform, assembly=req.assembly, deform_seed=req.deform_seed)
    for w in check_rig(rr).warnings:
        say(f"rig check: {w}")
    chash = _config_hash(_config(sc, rr, req.scale, req.spp, req.seed, req.deform_seed, req.deform, req.assembly))
    writer = DatasetWriter(req.out, _manifest(req, rr, chash, {}))
    writer.write_inputs(sc, rr)
    writer.write_truth(rr)
    session = RenderSession(rr, prepare_assets(req.out, rr, say), req.seed, req.variant, boards=bool(sc.world.boards))
    r = session.renderer
    say(f"variant {r.choice.variant} ({r.choice.reason}); scene loaded in {r.load_seconds:.1f} s")
    writer.manifest = replace(writer.manifest, variant=r.choice.to_dict())
    cams = list(rr.cameras)
    done_views = skipped = 0
    view_times: list[float] = []
    todo = list(range(req.pairs)) if frames is None else sorted({int(k) for k in frames})
    if any(not 0 <= k < req.pairs for k in todo):
        raise InputError(f"frames {todo} must lie in 0..{req.pairs - 1}", field="frames")
    with tqdm(total=len(todo) * len(cams), desc=f"render {sc.name}", unit="view", file=sys.stderr, disable=not progress) as bar:
        for k in todo:
            prev = writer.previous_frame(k)
            if writer.frame_complete(prev, cams):
                writer.keep_frame(prev)
                skipped += len(cams)
                bar.update(len(cams))
                continue
            try:
                T, truths, tries = session.place_board(k, req.seed, prev)
            except RigError as e:
                writer.fail(k, e.message)
                raise
            writer.begin_frame(k, T, tries)  # filled view by view: an interrupted frame keeps its finished views
            for cam in cams:
                vp = prev.view(cam) if prev is not None else None
                if vp is not None and vp.complete(writer.folder):
                    writer.keep_view(vp)
                    skipped += 1
                    bar.update()
                    continue
                t0 = time.perf_counter()
                img, lin, mp, vt, rinfo, secs = session.view(cam, k, req.seed, req.spp, req.feature_spp, truths[cam], T,
                                                             sc.render.maps)
                view_times.append(secs["render"])
                writer.write_view(cam, img, lin, mp, vt, rinfo, {**secs, "total": time.perf_counter() - t0})
                done_views += 1
                bar.update()
    from ..dataset.writer import SHARD_STATUS

    return writer.complete(req.pairs, {
        "total": time.perf_counter() - t_start, "rendered_views": done_views, "skipped_views": skipped,
        "render_per_view_mean": float(np.mean(view_times)) if view_times else None, "scene_load": r.load_seconds},
        status="complete" if frames is None else SHARD_STATUS)
