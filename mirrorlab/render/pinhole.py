"""Pinhole calibration datasets: one rig camera alone in the room, looking at the board directly.

Jud et al. calibrated the cameras' intrinsics with OpenCV beforehand, from ordinary checkerboard
images; this renders such images with the camera's exact intrinsics, distortion and sensor model
(mirrors, bodies and parts removed), with ground-truth corners by plain projection.  The dataset
has the contract of :mod:`mirrorlab.render.dataset` (``manifest.json`` with ``"kind": "pinhole"``,
per view PNG, linear EXR and GT JSON), so the same reader (:mod:`mirrorlab.dataset`) and ``mirrorlab render check`` work.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..dataset.format import Manifest, ViewTruth
from ..errors import InputError
from ..frames import apply_T, invert_T, make_T, rotation_from_rotvec
from ..scene.realise import RealRig, realise
from ..scene.scene import Scene, load_scene

__all__ = ["PinholeOptions", "render_pinhole_dataset"]


def _camera_pose(room) -> np.ndarray:
    """Camera at the room's centre, 1 m up (or mid-height), looking along world +x, image y down."""
    c = np.array([(room.lo[0] + room.hi[0]) / 2, (room.lo[1] + room.hi[1]) / 2, min(1000.0, room.hi[2] / 2)])
    z = np.array([1.0, 0.0, 0.0])
    y = np.array([0.0, 0.0, -1.0])
    return make_T(np.stack([np.cross(y, z), y, z], axis=1), c)


def _draw_pose(K, spec, T_world_cam: np.ndarray, rng: np.random.Generator, fill: tuple[float, float],
               tilt_deg: float) -> np.ndarray:
    """A board pose in front of the camera: its width fills a fraction ``fill`` of the image width,
    centred anywhere it stays in view, tilted up to ``tilt_deg`` about both board axes."""
    width_mm = (spec.cols + 1) * spec.square_mm
    frac = rng.uniform(*fill)
    d = width_mm * K.fx / (frac * K.width)
    u = rng.uniform(0.15, 0.85) * K.width   # reach towards the corners, where distortion shows
    v = rng.uniform(0.15, 0.85) * K.height
    ray = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
    centre_cam = ray / np.linalg.norm(ray) * d
    t = math.radians(tilt_deg)
    R_cam_board = rotation_from_rotvec(np.array([rng.uniform(-t, t), rng.uniform(-t, t), 0.0])) @ \
        rotation_from_rotvec(np.array([0.0, 0.0, rng.uniform(-0.35, 0.35)]))
    T_cam_board = make_T(R_cam_board, centre_cam - R_cam_board @ spec.centre_board())
    return T_world_cam @ T_cam_board


def _pose_in_view(K, spec, T_world_cam: np.ndarray, rng: np.random.Generator, fill, tilt_deg: float, max_tries: int,
                  source: str | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A drawn board pose facing the camera with every corner (5 px margin) and its outline in view:
    ``(T_world_board, corner pixels (N, 2), outline pixels)``; refused after ``max_tries`` draws."""
    T_cw = invert_T(T_world_cam)
    X_board = spec.corners_board()
    for _ in range(max_tries):
        T = _draw_pose(K, spec, T_world_cam, rng, fill, tilt_deg)
        px = K.project(apply_T(T_cw @ T, X_board))
        n_cam = (T_cw @ T)[:3, :3] @ np.array([0.0, 0.0, -1.0])
        facing = np.dot(n_cam, -apply_T(T_cw @ T, spec.centre_board())) > 0
        outline = K.project(apply_T(T_cw @ T, spec.outline_board()))
        if facing and np.all(K.in_image(px, 5.0)) and np.all(K.in_image(outline, 1.0)):
            return T, px, outline
    raise InputError(f"no board pose fully in view after {max_tries} tries", field="world.board", source=source)


@dataclass(frozen=True)
class PinholeOptions:
    """What a pinhole dataset is asked for: ``views`` images at the resolution factor ``scale``, each frame at
    ``spp`` (None: the scene's) and the board's window at ``board_spp`` (its squares are tens of pixels here, so 16
    spp suffices; the mirror datasets use 64); board poses drawn with ``seed``, the board's width a fraction
    ``fill`` of the image width, tilted up to ``tilt_deg`` about both board axes, at most ``max_tries`` draws each."""

    views: int = 12
    scale: float = 1.0
    spp: int | None = None
    board_spp: int = 16
    seed: int = 0
    fill: tuple[float, float] = (0.3, 0.6)
    tilt_deg: float = 40.0
    max_tries: int = 200


def render_pinhole_dataset(scene: str | Path | Scene, camera: str, out: str | Path, options: PinholeOptions | None = None,
                           *, progress: bool = True, echo: Callable[[str], None] | None = None, **asked: Any) -> Manifest:
    """Render ``options.views`` images of the scene's board seen directly by rig camera ``camera``.

    ``options``: :class:`PinholeOptions`, or its fields by name in ``asked`` (``views=10, scale=0.5``)."""
    from tqdm import tqdm

    from ..dataset.writer import DatasetWriter
    from .assets import prepare_assets
    from .mitsuba_adapter import Renderer
    from .scene_dict import build_scene_dict, render_intrinsics, valid_spp
    from ..scene.sensor import apply_sensor

    o = replace(options if options is not None else PinholeOptions(), **asked)
    say = echo or (lambda m: None)
    sc = load_scene(scene)
    sc.rig.camera(camera)  # names the camera in the error if it is not there
    if o.views < 1:
        raise InputError("must be >= 1", field="--views")
    rr = _camera_alone(sc, camera, o.scale)
    alone, cam = rr.scene, rr.cameras[camera]
    K, T_wc, spec = cam.intrinsics, cam.T_world_cam, alone.world.board
    spp = valid_spp(alone.render.frame_spp if o.spp is None else int(o.spp), alone.render.active_sampler)
    fspp = valid_spp(o.board_spp, alone.render.sampler)
    out = Path(out)
    if (out / "manifest.json").exists():
        raise InputError("folder already holds a dataset; choose another --out", source=str(out / "manifest.json"))
    out.mkdir(parents=True, exist_ok=True)
    assets = prepare_assets(out, rr, say)
    T0 = np.eye(4)
    T0[:3, 3] = alone.world.room.hi - 1.0
    renderer = Renderer(build_scene_dict(rr, assets, alone.render, spec, T0, seed=o.seed, bodies={}),
                        prefer=alone.render.variant)
    Kr, _ = render_intrinsics(K)
    writer = DatasetWriter(out, _manifest(sc, rr, camera, o, spp, fspp, renderer.choice.to_dict(), out))
    rng = np.random.default_rng(np.random.SeedSequence([o.seed, 0x9140]))
    X_board = spec.corners_board()
    t_start = time.perf_counter()
    with tqdm(total=o.views, desc=f"pinhole {camera}", unit="view", file=sys.stderr, disable=not progress) as bar:
        for k in range(o.views):
            T, px, outline = _pose_in_view(K, spec, T_wc, rng, o.fill, o.tilt_deg, o.max_tries, sc.source)
            renderer.set_board(T)
            vseed = (o.seed * 1_000_003 + k) & 0x7FFFFFFF
            t0 = time.perf_counter()
            img = _render_view(renderer, camera, K, Kr, outline, spp, fspp, vseed)
            t_render = time.perf_counter() - t0
            writer.begin_frame(k, T, None)
            vt = ViewTruth(camera=camera, mirror=None, intrinsics=K, T_world_cam=T_wc, T_world_mirror=None, scale=o.scale,
                           render_seed=vseed, board_pattern=(spec.cols, spec.rows), square_mm=spec.square_mm,
                           T_world_board=T, corners_px=px, corners_reason=(None,) * len(px),
                           corners_world=apply_T(T, X_board), reflection_points_world=np.full((len(px), 3), np.nan),
                           kind="pinhole")
            writer.write_view(camera, apply_sensor(img, alone.sensor, vseed + 2, sc.rig.camera(camera).bayer), img, {}, vt,
                              None, {"render": t_render})
            bar.update()
    return writer.complete(o.views, {"total": time.perf_counter() - t_start})


def _camera_alone(sc: Scene, camera: str, scale: float) -> RealRig:
    """The rig of ``camera`` alone in ``sc``'s room (no mirrors, parts, LEDs or targets in view), at the room's centre
    (:func:`_camera_pose`), as a pinhole: a camera calibrated alone is focused on the board, not on its mirror's
    virtual image."""
    alone = dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, parts=()),
                                world=dataclasses.replace(sc.world, leds=(), targets=()))
    rr_full = realise(alone, scale=scale, deform=False, assembly=False)
    T_wc = _camera_pose(alone.world.room)
    cam = dataclasses.replace(rr_full.cameras[camera], T_world_cam=T_wc, T_world_cam_nominal=T_wc, lens=None)
    return RealRig(alone, {}, {camera: cam}, rr_full.T_world_rig, None, scale)


def _manifest(sc: Scene, rr: RealRig, camera: str, o: PinholeOptions, spp: int, fspp: int, variant: dict[str, Any],
              out: Path) -> Manifest:
    """The running pinhole dataset's manifest (``kind = "pinhole"``): the camera alone, its settings and redo."""
    from ..dataset.format import DATASET_SCHEMA, Board, Settings
    from ..provenance import redo_command, versions
    from ..scene.sensor import NOISE_MODEL

    alone, cam = rr.scene, rr.cameras[camera]
    K, T_wc, spec = cam.intrinsics, cam.T_world_cam, rr.scene.world.board
    return Manifest(
        schema=DATASET_SCHEMA, kind="pinhole", status="running", scene_name=sc.name, scene_source=sc.source,
        camera=camera, intrinsics=K, T_world_cam=T_wc,
        settings=Settings(scale=o.scale, spp=spp, seed=o.seed, deform=False, views=o.views, feature_spp=fspp,
                          fill=tuple(o.fill), tilt_deg=o.tilt_deg),
        board=Board((spec.cols, spec.rows), spec.square_mm),
        sensor={**dataclasses.asdict(alone.sensor), "noise_model": NOISE_MODEL}, variant=variant,
        versions=versions(), rig={"cameras": {camera: {"intrinsics": K.to_dict(), "T_world_cam": T_wc.tolist()}}, "mirrors": {}},
        redo=redo_command("render pinhole", (camera,), {"scene": sc.source or sc.name, "out": out, "views": o.views,
                                                          "scale": o.scale, "spp": spp, "seed": o.seed}))


def _render_view(renderer, camera: str, K, Kr, outline: np.ndarray, spp: int, fspp: int, vseed: int) -> np.ndarray:
    """Linear RGB of one view at ``camera``'s pixels: the frame at ``spp``, the window around the board's
    ``outline`` (pixels) at ``fspp`` (render-camera pixels), resampled from the ideal render ``Kr`` if ``K`` differs."""
    img = renderer.render(camera, spp=spp, seed=vseed)
    q = Kr.project(K.rays(outline))
    x0, y0 = np.maximum(np.floor(q.min(0) - 4).astype(int), 0)
    x1 = min(Kr.width, int(np.ceil(q[:, 0].max() + 5)))
    y1 = min(Kr.height, int(np.ceil(q[:, 1].max() + 5)))
    if fspp > spp and x1 > x0 and y1 > y0:
        img[y0:y1, x0:x1] = renderer.render(camera, spp=fspp, seed=vseed + 1, crop=(x0, y0, x1 - x0, y1 - y0))
    if Kr is not K:
        import cv2

        from .dataset import _remap_grid

        mx, my = _remap_grid(K, Kr)
        img = cv2.remap(img, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return img
