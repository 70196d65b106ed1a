"""Rendered datasets: ``mirrorlab render --scene SCENE --out DIR`` (schema ``mirrorlab.dataset/1``).

``DIR`` holds everything needed to redo the run:

* ``manifest.json``: settings, the as-built rig (poses with assembly errors), designs,
  deformation spec and seed, variant, versions, the redo command, and ``frames`` (each
  with ``T_world_board`` and ``views``: ``camera``, ``image``, ``exr``, ``gt``),
* ``scene.json`` + ``designs/*.toml`` + ``deformation.toml``: the inputs, self-contained,
* ``assets/``: render meshes (analytic normals), CAD bodies, textures, and the ground-truth
  height field of each mirror (``surface.<mirror>.exr``),
* ``frames/NNNN/<camera>.png|.exr|.gt.json``.

Every file is written to a temporary name and renamed; the manifest is rewritten after each
view, so an interrupted run leaves only complete views behind, and re-running the same
command checks (SHA-256) and skips them.  A ``DIR`` made with other settings is refused,
never overwritten.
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

from ..errors import InputError
from ..frames import apply_T, invert_T
from ..serialize import read_json, write_json_atomic
from ..scene.realise import RealRig, realise
from ..scene.scene import Scene, load_scene

__all__ = ["RigError", "check_rig", "render_dataset", "read_manifest", "DATASET_SCHEMA"]

DATASET_SCHEMA = "mirrorlab.dataset/1"


def read_manifest(folder: str | Path) -> tuple[Path, dict[str, Any]]:
    """``(manifest path, manifest)`` of a dataset folder; errors name the folder or the field."""
    d = Path(folder)
    mp = d / "manifest.json"
    if not mp.is_file():
        raise InputError("not a dataset folder (no manifest.json)", source=str(d))
    man = read_json(mp)
    if man.get("schema") != DATASET_SCHEMA:
        raise InputError(f"unsupported schema {man.get('schema')!r} (expected {DATASET_SCHEMA})", field="schema",
                         source=str(mp))
    return mp, man
GT_SCHEMA = "mirrorlab.view-gt/1"


class RigError(InputError):
    """A rig or world that cannot work (camera inside the glass, board behind a wall, ...)."""


def _sha(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_rig(rr: RealRig) -> None:
    """Refuse impossible rigs with a reason naming the scene file and field."""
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


def _config(scene: Scene, rr: RealRig, scale: float, spp: int, seed: int, deform_seed: int | None, deform: bool,
            assembly: bool) -> dict[str, Any]:
    """What determines the images: resolved rig content (designs, deformation, poses), world,
    sensor and render settings; not file names, so a redo from the dataset's own ``scene.json``
    matches."""
    from .sensor import NOISE_MODEL

    d = scene.to_dict()
    return {"rig": rr.to_dict(), "rig_parts": d["rig"].get("parts", []), "world": d["world"], "sensor": d["sensor"],
            "noise_model": NOISE_MODEL, "render": d["render"], "scale": scale, "spp": spp, "seed": seed,
            "deform": deform, "assembly": assembly}


def _config_hash(cfg: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def _write_inputs(out: Path, scene: Scene, rr: RealRig) -> None:
    """``scene.json`` with designs and deformation spec copied beside it (self-contained redo)."""
    d = scene.to_dict()
    (out / "designs").mkdir(exist_ok=True)
    for m in d["rig"]["mirrors"]:
        rm = rr.mirrors[m["name"]]
        p = out / "designs" / f"{rm.design.name}.toml"
        if not p.exists():
            rm.design.save(p)
        m["design"] = f"designs/{rm.design.name}.toml"
    spec = next((m.deformation.spec for m in rr.mirrors.values() if m.deformation is not None), None)
    if spec is not None:
        spec.save(out / "deformation.toml")
        d["deformation"]["spec"] = "deformation.toml"
        d["deformation"]["seed"] = spec.seed
    write_json_atomic(out / "scene.json", d)


def _prepare_assets(out: Path, rr: RealRig, say: Callable[[str], None]) -> dict[str, str]:
    from ..io.exr import write_heightfield_exr
    from .assets import body_mesh_file, mirror_mesh_file, noise_texture, write_texture

    sc = rr.scene
    a = out / "assets"
    a.mkdir(parents=True, exist_ok=True)
    paths: dict[str, str] = {}
    grid = sc.render.mesh_grid
    for name, m in rr.mirrors.items():
        prof = m.design.profile
        p = a / f"mirror__{name}.ply"
        if not p.exists():
            say(f"mesh of mirror {name!r}: {grid[0]}x{grid[1]} grid, analytic normals")
            mirror_mesh_file(p, m.surface, prof.inner_radius, prof.outer_radius, grid)
        paths[f"mirror__{name}"] = str(p)
        b = a / f"mirror_body.{m.design.name}.ply"
        if not b.exists():
            say(f"CAD body of {m.design.name}")
            body_mesh_file(b, m.design, sc.render.body_tolerance_mm)
        paths[f"mirror_body.{name}"] = str(b)
        if m.deformation is not None:
            s = a / f"surface.{name}.exr"
            if not s.exists():
                write_heightfield_exr(s, m.surface, meta={"design": m.design.name, "mirror": name,
                                                          "deformation_seed": str(m.deformation.spec.seed)})
            paths[f"surface.{name}"] = str(s)
    room = sc.world.room
    size = np.array(room.size_mm)
    for k, (wall, dims) in enumerate((("floor", (0, 1)), ("ceiling", (0, 1)), ("wall_xmin", (1, 2)),
                                      ("wall_xmax", (1, 2)), ("wall_ymin", (0, 2)), ("wall_ymax", (0, 2)))):
        p = a / f"room__{wall}.png"
        if not p.exists():
            w_mm, h_mm = size[dims[0]], size[dims[1]]
            sc_px = room.texels / max(w_mm, h_mm)
            shape = (max(8, int(h_mm * sc_px)), max(8, int(w_mm * sc_px)))
            write_texture(p, noise_texture(shape, room.feature_mm * sc_px, room.texture_seed * 100 + k, *room.shade))
        paths[f"room__{wall}"] = str(p)
    for t in sc.world.targets:
        p = a / f"target__{t.name}.png"
        if not p.exists():
            w, h = t.size_mm
            n = 1024
            s = n / max(w, h)
            write_texture(p, noise_texture((int(h * s), int(w * s)), t.feature_mm * s, 10_000 + t.texture_seed, 0.05, 0.95))
        paths[f"target__{t.name}"] = str(p)
    return paths


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.load(path, process=False)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def _draw_board(rr: RealRig, renderer, frame: int, seed: int) -> tuple[np.ndarray, dict[str, Any], int, dict[str, int]]:
    from .truth import corner_truth, square_px

    sc = rr.scene
    pl, spec, room = sc.world.placement, sc.world.board, sc.world.room
    rng = np.random.default_rng(np.random.SeedSequence([seed, frame, 0xB0A2D]))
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

    from .scene_dict import render_intrinsics

    K = rr.cameras[camera].intrinsics
    Kr, off = render_intrinsics(K)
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


def render_dataset(scene: str | Path | Scene, out: str | Path, pairs: int | None = None, scale: float = 1.0,
                   spp: int | None = None, seed: int | None = None, deform_seed: int | None = None,
                   deform: bool | None = None, assembly: bool | None = None, variant: str | None = None,
                   progress: bool = True, echo: Callable[[str], None] | None = None,
                   maps: bool | None = None) -> dict[str, Any]:
    """Render ``pairs`` frames (one board pose each, every camera) into ``out``; returns the manifest.

    ``maps`` overrides the scene's ``render.maps`` (depth/region maps in the EXR; off for calibration
    datasets, which need only images and corners); the override is kept in the folder's scene.json.
    """
    from tqdm import tqdm

    from ..io.images import write_png, write_view_exr
    from ..pipeline import versions
    from .mitsuba_adapter import Renderer
    from .scene_dict import build_scene_dict
    from .sensor import apply_sensor
    from .truth import REGION_CODES, corner_truth, led_truth, view_maps

    say = echo or (lambda m: None)
    sc = load_scene(scene)
    if maps is not None and bool(maps) != sc.render.maps:
        import dataclasses

        sc = dataclasses.replace(sc, render=dataclasses.replace(sc.render, maps=bool(maps)))
    if scale <= 0:
        raise InputError("must be > 0", field="--scale")
    pairs = sc.pairs if pairs is None else int(pairs)
    if pairs < 1:
        raise InputError("must be >= 1", field="--pairs")
    from .scene_dict import valid_spp

    spp = valid_spp(sc.render.spp if spp is None else int(spp), sc.render.sampler)
    fspp = valid_spp(sc.render.feature_spp, sc.render.sampler)
    seed = sc.seed if seed is None else int(seed)
    use_def = sc.deformation.enabled if deform is None else deform
    use_asm = sc.assembly.enabled if assembly is None else assembly
    out = Path(out)
    t_start = time.perf_counter()
    rr = realise(sc, scale=scale, deform=use_def, assembly=use_asm, deform_seed=deform_seed)
    check_rig(rr)
    cfg = _config(sc, rr, scale, spp, seed, deform_seed, use_def, use_asm)
    chash = _config_hash(cfg)
    mpath = out / "manifest.json"
    old: dict[str, Any] | None = None
    if mpath.exists():
        try:
            old = read_json(mpath)
        except Exception as e:  # noqa: BLE001
            raise InputError(f"existing manifest is unreadable ({e}); use another --out", source=str(mpath)) from e
        if old.get("config_hash") != chash:
            raise InputError("this folder holds a dataset made with other settings; it is left untouched "
                             "(choose another --out)", field="config_hash", source=str(mpath))
    out.mkdir(parents=True, exist_ok=True)
    _write_inputs(out, sc, rr)
    assets = _prepare_assets(out, rr, say)
    spec = sc.world.board
    T0 = np.eye(4)
    T0[:3, 3] = sc.world.room.hi - 1.0  # parked in a corner until the first frame
    bodies = {n: _read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
    sdict = build_scene_dict(rr, assets, sc.render, spec if sc.world.boards else None, T0, seed, bodies=bodies)
    renderer = Renderer(sdict, prefer=variant or sc.render.variant)
    say(f"variant {renderer.choice.variant} ({renderer.choice.reason}); scene loaded in {renderer.load_seconds:.1f} s")
    redo = (f"mirrorlab render --scene {out / 'scene.json'} --out {out} --pairs {pairs} --scale {scale:g} "
            f"--spp {spp} --seed {seed}" + (f" --deform-seed {deform_seed}" if deform_seed is not None else "")
            + ("" if use_def else " --no-deform") + ("" if use_asm else " --no-assembly"))
    manifest: dict[str, Any] = {
        "schema": DATASET_SCHEMA, "config_hash": chash, "status": "running",
        "scene_name": sc.name, "scene_source": sc.source, "scene": sc.to_dict(), "scene_file": "scene.json",
        "settings": {"scale": scale, "spp": spp, "seed": seed, "deform_seed": deform_seed, "deform": use_def,
                     "assembly": use_asm, "pairs": pairs},
        "rig": rr.to_dict(), "board": {"pattern": [spec.cols, spec.rows], "square_mm": spec.square_mm},
        "ground_truth_surfaces": {n: Path(p).relative_to(out).as_posix() for k, p in assets.items()
                                  if k.startswith("surface.") for n in [k.split(".", 1)[1]]},
        "region_codes": REGION_CODES, "variant": renderer.choice.to_dict(), "versions": versions(),
        "redo": redo, "frames": [], "timing_s": {},
    }
    old_frames = {f["index"]: f for f in (old or {}).get("frames", [])}
    cams = list(rr.cameras)
    done_views = skipped = 0
    view_times: list[float] = []
    with tqdm(total=pairs * len(cams), desc=f"render {sc.name}", unit="view", file=sys.stderr, disable=not progress) as bar:
        for k in range(pairs):
            fdir = out / "frames" / f"{k:04d}"
            prev = old_frames.get(k)
            views_prev = {v["camera"]: v for v in (prev or {}).get("views", [])}
            if prev is not None and all(_view_ok(out, views_prev.get(c)) for c in cams):
                manifest["frames"].append(prev)
                skipped += len(cams)
                bar.update(len(cams))
                write_json_atomic(mpath, manifest)
                continue
            try:
                if not sc.world.boards:
                    T, truths, tries = None, {c: None for c in cams}, 0
                elif prev is not None:
                    T = np.array(prev["T_world_board"])
                    tries = prev.get("tries")
                    renderer.set_board(T)
                    truths = {c: corner_truth(rr, renderer, c, spec, T) for c in cams}
                else:
                    T, truths, tries, _why = _draw_board(rr, renderer, k, seed)
            except RigError as e:
                manifest["status"] = "failed"
                manifest["failure"] = {"frame": k, "reason": e.message}
                write_json_atomic(mpath, manifest)
                raise
            if T is not None:
                renderer.set_board(T)
            fdir.mkdir(parents=True, exist_ok=True)
            frame = {"index": k, "T_world_board": None if T is None else T.tolist(), "tries": tries, "views": []}
            manifest["frames"].append(frame)  # filled view by view: an interrupted frame keeps its finished views
            for cam in cams:
                vp = views_prev.get(cam)
                if _view_ok(out, vp):
                    frame["views"].append(vp)
                    skipped += 1
                    bar.update()
                    continue
                t0 = time.perf_counter()
                vseed = _view_seed(seed, k, cam)
                leds = led_truth(rr, renderer, cam)
                lin, rinfo = _render_view(rr, renderer, cam, spp, fspp, vseed, truths[cam], leds)
                t_render = time.perf_counter() - t0
                img = apply_sensor(lin, sc.sensor, vseed + 1)
                maps = view_maps(rr, renderer, cam) if sc.render.maps else {}
                t_maps = time.perf_counter() - t0 - t_render
                rel = f"frames/{k:04d}/{cam}"
                tr = truths[cam]
                gt = {"schema": GT_SCHEMA, "camera": cam, "mirror": rr.cameras[cam].mirror,
                      "intrinsics": rr.cameras[cam].intrinsics.to_dict(),
                      "T_world_cam": rr.cameras[cam].T_world_cam.tolist(),
                      "T_world_mirror": rr.mirrors[rr.cameras[cam].mirror].T_world_mirror.tolist(),
                      "region": "stereo", "scale": scale, "render_seed": vseed, "leds": leds,
                      "board_pattern": None, "square_mm": None, "T_world_board": None, "corners_px": [],
                      "corners_reason": [], "corners_world": [], "reflection_points_world": []}
                if tr is not None:
                    vis = tr["visible"]
                    gt.update({"board_pattern": [spec.cols, spec.rows], "square_mm": spec.square_mm,
                               "T_world_board": T.tolist(),
                               "corners_px": [[float(p[0]), float(p[1])] if v else None for p, v in zip(tr["px"], vis)],
                               "corners_reason": [r or None for r in tr["reason"]],
                               "corners_world": tr["X_world"].tolist(),
                               "reflection_points_world": [p.tolist() if v else None for p, v in zip(tr["P_world"], vis)]})
                write_png(out / f"{rel}.png", img)
                write_view_exr(out / f"{rel}.exr", lin, maps, meta={"camera": cam, "frame": str(k)})
                write_json_atomic(out / f"{rel}.gt.json", gt)
                dt = time.perf_counter() - t0
                view_times.append(t_render)
                frame["views"].append({
                    "camera": cam, "image": f"{rel}.png", "exr": f"{rel}.exr", "gt": f"{rel}.gt.json",
                    "n_visible": int(tr["visible"].sum()) if tr is not None else 0, "render": rinfo,
                    "seconds": {"render": t_render, "maps": t_maps, "total": dt},
                    "sha256": {x: _sha(out / f"{rel}{ext}") for x, ext in (("image", ".png"), ("exr", ".exr"), ("gt", ".gt.json"))}})
                done_views += 1
                bar.update()
                write_json_atomic(mpath, manifest)
            write_json_atomic(mpath, manifest)
    # frames of an earlier, longer run stay listed (their files are untouched): never drop data
    manifest["frames"] += [f for i, f in sorted(old_frames.items()) if i >= pairs]
    manifest["status"] = "complete"
    manifest["timing_s"] = {"total": time.perf_counter() - t_start, "rendered_views": done_views,
                            "skipped_views": skipped, "render_per_view_mean": float(np.mean(view_times)) if view_times else None,
                            "scene_load": renderer.load_seconds}
    write_json_atomic(mpath, manifest)
    return manifest


def _view_ok(out: Path, v: dict[str, Any] | None) -> bool:
    """A finished view: all three files exist and match the hashes the manifest recorded."""
    if not v or "sha256" not in v:
        return False
    for key in ("image", "exr", "gt"):
        p = out / v[key]
        if not p.is_file() or _sha(p) != v["sha256"].get(key):
            return False
    return True
