"""Rendering a rig dataset: ``mirrorlab render dataset --scene SCENE --out DIR``.

The folder's format (schema ``mirrorlab.dataset/3``: manifest, scene, assets with the float64
ground-truth surfaces, frames) belongs to :mod:`mirrorlab.dataset`, which also writes it
(:class:`~mirrorlab.dataset.DatasetWriter`).  Here: the resolved settings
(:class:`RenderRequest`), the renderer with the as-built rig loaded (:class:`RenderSession`:
board placement, corner truth, one view), and :func:`render_dataset`, which joins them.
Re-running the same command keeps every finished view (checked by SHA-256); a folder made with
other settings is refused, never overwritten.
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from dataclasses import replace

import numpy as np

from ..dataset.format import Frame, Manifest, ViewTruth
from ..errors import InputError, RigError
from ..frames import apply_T
from ..geometry.camera import film_window
from ..scene.realise import RealRig, realise
from ..scene.scene import Scene
from .session import (LEGACY_MAX_TRIES, NEW_FIELD_DEFAULTS, RenderOptions, RenderRequest, _config,  # noqa: F401
                      _config_hash, _manifest, _view_seed, check_rig)
from .truth import CornerTruth

__all__ = ["RigError", "check_rig", "render_dataset", "RenderOptions", "RenderRequest", "RenderSession"]


def _draw_board(rr: RealRig, renderer, frame: int, seed: int) -> tuple[np.ndarray, dict[str, CornerTruth], int, dict[str, int]]:
    """A seeded board pose of ``frame`` that every camera sees well enough (the placement's visible fraction and
    square size): ``(T_world_board, corner truth per camera, tries, why earlier tries were refused)``; the board
    is left there.  Refused with the reasons after ``max_tries``."""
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
            frac = float(t.visible.mean())
            sq = np.nanmin(square_px(t.px, spec.cols, spec.rows)) / rr.scale if t.visible.any() else 0.0
            if frac < pl.min_visible_fraction:
                reasons = [r for r in t.reason if r]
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


def _feature_window(K, Kr, truths: CornerTruth, outline_px: np.ndarray | None, spec) -> tuple[int, int, int, int] | None:
    """Window ``(x0, y0, w, h)`` of the render camera ``Kr`` around the board's image: the bounding
    box of the projected board outline (margin included) and of the visible corners, plus 2 px and
    one local square size (for outline points whose image fell outside the stereo part)."""
    from .truth import square_px

    px = truths.px
    pts = px[np.isfinite(px[:, 0])]
    if outline_px is not None:
        pts = np.concatenate([pts, outline_px[np.isfinite(outline_px[:, 0])]])
    if not len(pts):
        return None
    q = pts if Kr is K else Kr.project(K.rays(pts))
    sq = np.nanmax(square_px(px, spec.cols, spec.rows)) if np.isfinite(px[:, 0]).any() else np.nan
    grow = (sq if np.isfinite(sq) else 10.0) + 2.0
    return film_window(q, Kr.width, Kr.height, grow)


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
                 truths: CornerTruth | None, leds: list[dict[str, Any]] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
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

        win = _feature_window(K, Kr, truths, board_outline_px(rr, camera, spec, truths.T_world_board), spec)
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


class RenderSession:
    """The renderer with one as-built rig loaded: board placement, corner truth and views of it."""

    def __init__(self, rr: RealRig, assets: dict[str, str], seed: int, *, variant: str | None = None, boards: bool = True):
        from ..io.ply import read_ply
        from .mitsuba_adapter import Renderer
        from .scene_dict import build_scene_dict

        sc = rr.scene
        self.rr = rr
        self.spec = sc.world.board
        T0 = np.eye(4)
        T0[:3, 3] = sc.world.room.hi - 1.0  # parked in a corner until the first frame
        bodies = {n: read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
        sdict = build_scene_dict(rr, assets, sc.render, self.spec if boards else None, T0, seed=seed, bodies=bodies)
        self.renderer = Renderer(sdict, prefer=variant or sc.render.variant)

    def place_board(self, frame: int, seed: int,
                    previous: Frame | None) -> tuple[np.ndarray | None, dict[str, CornerTruth | None], int | None]:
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

    def view(self, camera: str, frame: int, *, seed: int, spp: int, feature_spp: int, truth: CornerTruth | None,
             T_board, maps: bool) -> tuple[np.ndarray, np.ndarray, dict, ViewTruth, dict, dict]:
        """``(image, linear, maps, truth, render info, seconds)`` of one view."""
        from ..scene.sensor import apply_sensor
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
            vis = truth.visible
            vt = replace(vt, board_pattern=(self.spec.cols, self.spec.rows), square_mm=self.spec.square_mm,
                         T_world_board=np.asarray(T_board, float),
                         corners_px=np.where(vis[:, None], truth.px, np.nan),
                         corners_reason=tuple(r or None for r in truth.reason), corners_world=truth.X_world,
                         reflection_points_world=np.where(vis[:, None], truth.P_world, np.nan))
        return img, lin, mp, vt, rinfo, {"render": t_render, "maps": t_maps}


def render_dataset(scene: str | Path | Scene, out: str | Path, options: RenderOptions | None = None, *,
                   progress: bool = True, echo: Callable[[str], None] | None = None,
                   frames: Iterable[int] | None = None, **asked: Any) -> Manifest:
    """Render ``options.pairs`` frames (one board pose each, every camera) into ``out``; returns the manifest.

    ``options``: :class:`~mirrorlab.render.session.RenderOptions`, or its fields by name in ``asked``
    (``render_dataset(scene, out, pairs=2, scale=0.5)``).  Its ``maps`` overrides the scene's ``render.maps``
    (depth/region maps in the EXR; off for calibration datasets, which need only images and corners); the override
    is kept in the folder's scene.json.  ``placement``: a named board placement of the scene's
    ``[world.placements]`` instead of its default (kept in scene.json too, so the redo command needs no option for
    it).  A scene with ``[world.sequence]`` (an experiment's frames) is rendered by
    :func:`mirrorlab.render.sequence.render_sequence` instead.
    ``frames``: only these frame indices (of ``range(pairs)``), the folder then a shard of the dataset
    (status ``shard``): shards rendered side by side (e.g. on a cluster's workers) become one dataset with
    :func:`mirrorlab.dataset.writer.merge_shards`; each frame is the same as in a render of all of them.
    """
    say = echo or (lambda m: None)
    req = RenderRequest.resolve(scene, out, options, **asked)
    if req.scene.world.sequence is not None:
        if frames is not None:
            raise InputError("a sequence is rendered whole (no shards)", field="frames")
        from .sequence import render_sequence

        return render_sequence(req, echo=say, progress=progress)
    return _render_board_frames(req, say, progress, frames)


def _render_board_frames(req: RenderRequest, say: Callable[[str], None], progress: bool,
                         frames: Iterable[int] | None) -> Manifest:
    """:func:`render_dataset` of a scene without a sequence: its board frames ``frames`` (None: all)."""
    from tqdm import tqdm

    from ..dataset.writer import SHARD_STATUS, DatasetWriter
    from .assets import prepare_assets

    sc = req.scene
    t_start = time.perf_counter()
    rr = realise(sc, scale=req.scale, deform=req.deform, assembly=req.assembly, deform_seed=req.deform_seed)
    for w in check_rig(rr).warnings:
        say(f"rig check: {w}")
    chash = _config_hash(_config(sc, rr, req.scale, req.spp, req.seed, req.deform_seed, req.deform, req.assembly))
    writer = DatasetWriter(req.out, _manifest(req, rr, chash, {}))
    writer.write_inputs(sc, rr)
    writer.write_truth(rr)
    session = RenderSession(rr, prepare_assets(req.out, rr, say), req.seed, variant=req.variant,
                            boards=bool(sc.world.boards))
    r = session.renderer
    say(f"variant {r.choice.variant} ({r.choice.reason}); scene loaded in {r.load_seconds:.1f} s")
    writer.manifest = replace(writer.manifest, variant=r.choice.to_dict())
    cams = list(rr.cameras)
    todo = list(range(req.pairs)) if frames is None else sorted({int(k) for k in frames})
    if any(not 0 <= k < req.pairs for k in todo):
        raise InputError(f"frames {todo} must lie in 0..{req.pairs - 1}", field="frames")
    done_views = skipped = 0
    view_times: list[float] = []
    with tqdm(total=len(todo) * len(cams), desc=f"render {sc.name}", unit="view", file=sys.stderr, disable=not progress) as bar:
        for k in todo:
            done, kept, times = _render_frame(req, session, writer, k, bar)
            done_views, skipped = done_views + done, skipped + kept
            view_times += times
    return writer.complete(req.pairs, {
        "total": time.perf_counter() - t_start, "rendered_views": done_views, "skipped_views": skipped,
        "render_per_view_mean": float(np.mean(view_times)) if view_times else None, "scene_load": r.load_seconds},
        status="complete" if frames is None else SHARD_STATUS)


def _render_frame(req: RenderRequest, session: RenderSession, writer, k: int, bar) -> tuple[int, int, list[float]]:
    """Frame ``k``: kept whole from an earlier run, or its board placed (the earlier run's pose if it has one) and each
    camera's view rendered unless finished before.  Returns ``(views rendered, views kept, render seconds of each)``."""
    cams = list(session.rr.cameras)
    prev = writer.previous_frame(k)
    if writer.frame_complete(prev, cams):
        writer.keep_frame(prev)
        bar.update(len(cams))
        return 0, len(cams), []
    try:
        T, truths, tries = session.place_board(k, req.seed, prev)
    except RigError as e:
        writer.fail(k, e.message)
        raise
    writer.begin_frame(k, T, tries)  # filled view by view: an interrupted frame keeps its finished views
    done = kept = 0
    times: list[float] = []
    for cam in cams:
        vp = prev.view(cam) if prev is not None else None
        if vp is not None and vp.complete(writer.folder):
            writer.keep_view(vp)
            kept += 1
            bar.update()
            continue
        t0 = time.perf_counter()
        img, lin, mp, vt, rinfo, secs = session.view(cam, k, seed=req.seed, spp=req.spp, feature_spp=req.feature_spp,
                                                     truth=truths[cam], T_board=T, maps=req.scene.render.maps)
        times.append(secs["render"])
        writer.write_view(cam, img, lin, mp, vt, rinfo, {**secs, "total": time.perf_counter() - t0})
        done += 1
        bar.update()
    return done, kept, times
