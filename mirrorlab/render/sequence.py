"""Rendering an experiment's sequence (a scene with ``[world.sequence]``) into a dataset.

:func:`render_sequence` is what ``render dataset`` does for such a scene.  Frame ``k`` shows the world with the
sequence's frame ``k`` (its LEDs; its flat targets at their poses), and each recording camera's view of it is
rendered as the sequence says (:data:`mirrorlab.scene.world.SEQUENCE_VIEWS`):

* ``led-windows``: per LED a window of ``window_px`` around its true image through the mirror's ``region``
  (:func:`.truth.led_truth`: the exact reflection solve and the scene's occluders) at the windows' spp, written as
  one layer and one exposure: its render seed is the frame's ``led_seeds[j]`` plus the camera's position among the
  recording cameras, its sensor seed one more (no seeds given: the board datasets' view seed of the frame, camera
  and LED);
* ``target-windows``: the image of the mirror and its holder (the bounding box of the holder flange's image, plus
  8 px), rendered once per distinct background (the frame's ``background_targets``) at the frame spp, and a window
  around each target's image (its outline through the truth, plus 24 px at full resolution and 8 px) rendered at
  the frame's own poses at the windows' spp; one exposure pastes both over the background's region.

The digital images are synthesised from these layers when the dataset is read
(:meth:`mirrorlab.dataset.Dataset.exposure`).  Resumable like every dataset: finished frames are kept (checked by
SHA-256, a shared background with them), a folder made with other settings is refused.  Cameras are rendered in
ideal pixels (no lens distortion, centred principal point with a thin lens): others are refused.
"""

from __future__ import annotations

import json
import sys
import time
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..dataset.format import Exposure, Manifest, ViewTruth
from ..errors import InputError, RigError
from ..frames import apply_T, invert_T
from ..scene.realise import RealRig, realise

__all__ = ["render_sequence", "mirror_region", "target_window"]

#: the background's margin about the holder flange's image, and a target window's about its outline (px)
REGION_MARGIN_PX = 8.0
TARGET_MARGIN_PX = 24.0


def mirror_region(rr: RealRig, camera: str) -> tuple[int, int, int, int]:
    """Window ``(x0, y0, w, h)`` of ``camera``'s film that shows its mirror and the mirror's holder: the bounding box
    of the image of the body's flange rim (and of the mirror's outer rim), seen directly, plus 8 px."""
    from ..geometry.camera import film_window

    c = rr.cameras[camera]
    m = rr.mirrors[c.mirror]
    prof, body = m.design.profile, m.design.body
    phi = np.linspace(0.0, 2.0 * np.pi, 180, endpoint=False)
    r_out = prof.outer_radius
    z_out = float(m.surface.sag(np.array(r_out), np.array(0.0)))
    rings = [(r_out, z_out)] + ([(body.flange_radius, body.flange_top_z)] if body.flange_radius > r_out else [])
    pts = np.concatenate([np.stack([r * np.cos(phi), r * np.sin(phi), np.full_like(phi, z)], 1) for r, z in rings])
    X_cam = apply_T(invert_T(c.T_world_cam) @ m.T_world_mirror, pts)
    K = c.intrinsics
    px = K.project(X_cam[X_cam[:, 2] > 0])
    win = film_window(px, K.width, K.height, REGION_MARGIN_PX)
    if win is None:
        raise RigError(f"camera {camera!r} does not see its mirror {c.mirror!r}", field="rig.cameras")
    return win


def target_window(rr: RealRig, camera: str, target, margin_px: float) -> tuple[int, int, int, int] | None:
    """Window ``(x0, y0, w, h)`` around ``target``'s image in ``camera`` through the stereo part of its mirror (the
    target's outline projected through the truth), plus ``margin_px``; None when none of it is seen."""
    from ..geometry.projection import project_points
    from ..geometry.camera import film_window

    c = rr.cameras[camera]
    m = rr.mirrors[c.mirror]
    X_w = apply_T(target.T_world_target(rr.T_world_rig), target.outline_target(12))
    px, _ = project_points(m.surface, c.intrinsics, rr.T_mirror_cam(camera), apply_T(invert_T(m.T_world_mirror), X_w),
                           m.r_stereo)
    return film_window(px, c.intrinsics.width, c.intrinsics.height, margin_px)


def _view_truth(rr: RealRig, camera: str, seed: int, **kw) -> ViewTruth:
    c = rr.cameras[camera]
    return ViewTruth(camera=camera, mirror=c.mirror, intrinsics=c.intrinsics, T_world_cam=c.T_world_cam,
                     T_world_mirror=rr.mirrors[c.mirror].T_world_mirror, scale=rr.scale, render_seed=seed, **kw)


def _target_dict(t, T_world_rig: np.ndarray) -> dict[str, Any]:
    from ..serialize import dataclass_to_dict

    return {**dataclass_to_dict(t), "T_world_target": t.T_world_target(T_world_rig).tolist()}


@dataclass(frozen=True, eq=False)
class _Loaded:
    """A frame's rig (its LEDs in the scene) and the renderer with it loaded."""

    rr: RealRig
    renderer: Any


def _renderer(rr: RealRig, assets: dict[str, str], seed: int, variant: str | None):
    """The renderer with ``rr`` loaded and no board (a board dataset's session without its board)."""
    from ..io.ply import read_ply
    from .mitsuba_adapter import Renderer
    from .scene_dict import build_scene_dict

    sc = rr.scene
    T0 = np.eye(4)
    T0[:3, 3] = sc.world.room.hi - 1.0          # where a board dataset parks its board until the first frame
    bodies = {n: read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
    return Renderer(build_scene_dict(rr, assets, sc.render, None, T0, seed=seed, bodies=bodies), prefer=variant or sc.render.variant)


class _Sequence:
    """One sequence being rendered: the realised rig, the writer, the renderer of the current frame's content."""

    def __init__(self, req, rr: RealRig, writer, say):
        from .scene_dict import valid_spp

        sc = req.scene
        self.req, self.rr, self.writer, self.say = req, rr, writer, say
        self.seq = sc.world.sequence
        self.cameras = tuple(self.seq.cameras or rr.cameras)
        self.window_spp = valid_spp(self.seq.spp or sc.render.window_spp, sc.render.active_sampler)
        self._session = None
        self._leds: tuple | None = None
        self.backgrounds: dict[str, dict[str, Any]] = {}      # background key -> camera -> Layer
        self.timing: dict[str, list[float]] = {"load": [], "render": []}

    # -- the renderer for a frame's content ----------------------------------------------------------
    def session(self, fr):
        """The renderer with frame ``fr``'s LEDs and sampler seed (kept while the next frame has the same ones)."""
        from .assets import prepare_assets

        key = (fr.leds, self.req.seed if fr.sampler_seed is None else int(fr.sampler_seed))
        if self._session is None or key != self._leds:
            rr_k = self.rig_of(fr.leds)
            t0 = time.perf_counter()
            self._session = _Loaded(rr_k, _renderer(rr_k, prepare_assets(self.req.out, rr_k, self.say), key[1],
                                                    self.req.variant))
            self._leds = key
            self.timing["load"].append(time.perf_counter() - t0)
        return self._session

    def rig_of(self, leds: tuple) -> RealRig:
        sc = self.rr.scene
        return replace(self.rr, scene=replace(sc, world=replace(sc.world, leds=sc.world.leds + tuple(leds))))

    def check_frame(self, k: int, fr) -> None:
        room = self.rr.scene.world.room
        for j, led in enumerate(fr.leds):
            if not room.contains(np.array(led.position_mm), led.radius_mm):
                raise RigError(f"LED {led.name!r} is outside the room (behind a wall)",
                               field=f"world.sequence.frames[{k}].leds[{j}]", source=self.rr.scene.source)
        for j, t in enumerate(fr.targets + fr.background_targets):
            w, h = t.size_mm
            pts = apply_T(t.T_world_target(self.rr.T_world_rig),
                          np.array([[sx * w / 2, sy * h / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)]))
            if not np.all(room.contains(pts, 0.0)):
                raise RigError(f"target {t.name!r} is not inside the room (behind a wall)",
                               field=f"world.sequence.frames[{k}].targets", source=self.rr.scene.source)

    # -- views -----------------------------------------------------------------------------------------
    def led_view(self, k: int, fr, camera: str) -> None:
        """The LED windows of ``camera`` in frame ``k`` (see the module)."""
        from .session import view_seed as _view_seed
        from .truth import led_truth

        t0 = time.perf_counter()
        s = self.session(fr)
        rr_k, r = s.rr, s.renderer
        K = rr_k.cameras[camera].intrinsics
        i = self.cameras.index(camera)
        truths = led_truth(rr_k, r, camera)
        mine = {x.name for x in fr.leds}
        layers, exposures = [], []
        for j, led in enumerate(fr.leds):
            t = next(x for x in truths if x["name"] == led.name)
            p = t.get(f"px_{self.seq.region}")
            if p is None:
                continue
            w, h = min(self.seq.window_px, K.width), min(self.seq.window_px, K.height)
            x0 = int(np.clip(round(p[0]) - w // 2, 0, K.width - w))
            y0 = int(np.clip(round(p[1]) - h // 2, 0, K.height - h))
            s0 = (int(fr.led_seeds[j]) if fr.led_seeds else _view_seed(self.req.seed, k, f"{camera}:{led.name}")) + i
            lin = r.render(camera, spp=self.window_spp, seed=s0, crop=(x0, y0, w, h))
            layers.append(self.writer.write_layer(camera, led.name, lin, (x0, y0, w, h), self.window_spp, s0))
            exposures.append(Exposure(led.name, (led.name,), (x0, y0, w, h), s0 + 1))
        vt = _view_truth(rr_k, camera, self.req.seed, leds=tuple(x for x in truths if x["name"] in mine),
                         region=self.seq.region)
        dt = time.perf_counter() - t0
        self.timing["render"].append(dt)
        self.writer.write_layered_view(camera, layers, exposures, vt, {"views": self.seq.views, "spp": self.window_spp,
                                                                       "windows": len(layers)}, {"total": dt})

    def target_view(self, k: int, fr, camera: str) -> None:
        """The background (once per distinct one) and the targets' windows of ``camera`` in frame ``k``."""
        from .session import view_seed as _view_seed
        from .scene_dict import target_to_world

        t0 = time.perf_counter()
        s = self.session(fr)
        r, T_wr = s.renderer, self.rr.T_world_rig
        back = fr.background_targets or fr.targets
        key = json.dumps([_target_dict(t, T_wr) for t in back], sort_keys=True)
        bg = self.backgrounds.setdefault(key, {}).get(camera)
        if bg is None:
            for t in back:
                r.set_transform(f"target__{t.name}", target_to_world(t, T_wr))
            region = mirror_region(self.rr, camera)
            seed = zlib.crc32(f"{self.req.seed}:background:{key}:{camera}".encode()) & 0x7FFFFFFF
            lin = r.render(camera, spp=self.req.spp, seed=seed, crop=region)
            bg = self.writer.write_layer(camera, "background", lin, region, self.req.spp, seed)
            self.backgrounds[key][camera] = bg
        layers, names = [bg], ["background"]
        vseed = _view_seed(self.req.seed, k, camera)
        for n, t in enumerate(fr.targets):
            r.set_transform(f"target__{t.name}", target_to_world(t, T_wr))
            win = target_window(self.rr, camera, t, TARGET_MARGIN_PX * self.rr.scale + 8.0)
            if win is None:
                continue
            label = f"target.{t.name}"
            lin = r.render(camera, spp=self.window_spp, seed=vseed + 2 + n, crop=win)
            layers.append(self.writer.write_layer(camera, label, lin, win, self.window_spp, vseed + 2 + n))
            names.append(label)
        vt = _view_truth(self.rr, camera, self.req.seed, targets=tuple(_target_dict(t, T_wr) for t in fr.targets))
        dt = time.perf_counter() - t0
        self.timing["render"].append(dt)
        self.writer.write_layered_view(camera, layers, (Exposure("frame", tuple(names), bg.window, vseed + 1),), vt,
                                       {"views": self.seq.views, "spp": self.req.spp, "window_spp": self.window_spp},
                                       {"total": dt})

    def keep(self, frame, fr) -> None:
        """A finished frame of an earlier run: kept, and its backgrounds known to the frames that share them."""
        self.writer.keep_frame(frame)
        if self.seq.views == "target-windows":
            key = json.dumps([_target_dict(t, self.rr.T_world_rig) for t in (fr.background_targets or fr.targets)],
                             sort_keys=True)
            for v in frame.views:
                self.backgrounds.setdefault(key, {}).setdefault(v.camera, v.layer("background"))


def _check_cameras(rr: RealRig, cameras) -> None:
    from .scene_dict import camera_render_intrinsics

    for c in cameras:
        if c not in rr.cameras:
            raise InputError(f"no camera {c!r} in the rig ({', '.join(rr.cameras)})", field="world.sequence.cameras",
                             source=rr.scene.source)
        if camera_render_intrinsics(rr.cameras[c]) is not rr.cameras[c].intrinsics:
            raise InputError(f"camera {c!r} has lens distortion, non-square pixels or (with a thin lens) an off-centre "
                             "principal point; a sequence renders windows of the ideal image only", field="rig.cameras",
                             source=rr.scene.source)


def render_sequence(req, echo: Callable[[str], None] | None = None, progress: bool = True) -> Manifest:
    """Render the sequence of ``req.scene`` (a :class:`~.dataset.RenderRequest`) into ``req.out``; returns the
    manifest.  See the module."""
    from tqdm import tqdm

    from ..dataset.writer import DatasetWriter
    from .session import _config, _config_hash, _manifest, check_rig

    say = echo or (lambda m: None)
    sc = req.scene
    t_start = time.perf_counter()
    rr = realise(sc, scale=req.scale, deform=req.deform, assembly=req.assembly, deform_seed=req.deform_seed)
    for w in check_rig(rr).warnings:
        say(f"rig check: {w}")
    chash = _config_hash(_config(sc, rr, req.scale, req.spp, req.seed, req.deform_seed, req.deform, req.assembly))
    writer = DatasetWriter(req.out, _manifest(req, rr, chash, {}))
    writer.write_inputs(sc, rr)
    writer.write_truth(rr)
    run = _Sequence(req, rr, writer, say)
    _check_cameras(rr, run.cameras)
    frames = run.seq.frames
    say(f"sequence {run.seq.experiment or '(unnamed)'}: {len(frames)} frames, {run.seq.views} of "
        f"{', '.join(run.cameras)}")
    view = run.led_view if run.seq.views == "led-windows" else run.target_view
    done = kept = 0
    with tqdm(total=len(frames) * len(run.cameras), desc=f"render {sc.name}", unit="view", file=sys.stderr,
              disable=not progress) as bar:
        for k, fr in enumerate(frames):
            prev = writer.previous_frame(k)
            if writer.frame_complete(prev, run.cameras):
                run.keep(prev, fr)
                kept += len(run.cameras)
                bar.update(len(run.cameras))
                continue
            run.check_frame(k, fr)
            writer.begin_frame(k, None, None)
            for cam in run.cameras:
                view(k, fr, cam)
                done += 1
                bar.update()
            if (k + 1) % 10 == 0 or k + 1 == len(frames):
                say(f"frame {k + 1}/{len(frames)}")
    variant = run._session.renderer.choice.to_dict() if run._session is not None else {}
    writer.manifest = replace(writer.manifest, variant=variant or writer.manifest.variant)
    t = run.timing
    return writer.complete(len(frames), {
        "total": time.perf_counter() - t_start, "rendered_views": done, "skipped_views": kept,
        "render_per_view_mean": float(np.mean(t["render"])) if t["render"] else None,
        "scene_load": float(np.sum(t["load"])) if t["load"] else None, "scene_loads": len(t["load"])})

