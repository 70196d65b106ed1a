"""Render benchmark -> results/bench/render.json.

Measured side by side in one run (these machines are noisy):

1. samples per second, ``llvm_ad_rgb`` against ``scalar_rgb``, same scene (the tiny test rig at
   200x150, 16 spp); scalar runs in a subprocess because a process holds one variant;
2. seconds per 2592x1944 view of the Jud compact rig ready for corner detection (base pass at
   the scene's spp plus the board and LED windows at feature_spp), and for 4 and 16 spp frames; each the
   median of three renders after one warm-up (kernel compilation excluded and reported apart);
3. seconds for the per-pixel depth/region maps of one full view;
4. the lit world (``lighting = "lit"``) on the tiny test rig at 800x600: the board-window spp whose
   corners stay within 0.02 px of the noise-free ones, and the seconds per view at it, beside the
   self-lit view of the same rig.

Run: ``.venv/bin/python benchmarks/bench_render.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SAMPLES_CODE = r"""
import sys, time, json
import numpy as np
from mirrorlab.scene import load_scene
from mirrorlab.scene.realise import realise
from mirrorlab.render.assets import prepare_assets
from mirrorlab.io.ply import read_ply
from mirrorlab.render.scene_dict import build_scene_dict
from mirrorlab.render.mitsuba_adapter import Renderer
from pathlib import Path
prefer, out, scale, spp = sys.argv[1], Path(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
sc = load_scene(sys.argv[5]); rr = realise(sc, scale=scale)
assets = prepare_assets(out, rr, lambda m: None)
bodies = {n: read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
T = np.eye(4); T[:3, 3] = sc.world.room.hi - 1.0
r = Renderer(build_scene_dict(rr, assets, sc.render, sc.world.board, T, bodies=bodies), prefer=prefer)
cam = next(iter(rr.cameras)); K = rr.cameras[cam].intrinsics
t = time.perf_counter(); r.render(cam, spp=spp, seed=1); first = time.perf_counter() - t
t = time.perf_counter(); r.render(cam, spp=spp, seed=2); dt = time.perf_counter() - t
print(json.dumps({"variant": r.choice.variant, "pixels": K.width * K.height, "spp": spp, "seconds": dt,
                  "first_call_seconds": first, "samples_per_s": K.width * K.height * spp / dt}))
"""


def samples_per_second(prefer: str, scene: str, scale: float, spp: int, tmp: Path) -> dict:
    env = dict(os.environ)
    if prefer == "scalar":
        env["MIRRORLAB_VARIANT"] = "scalar_rgb"
    p = subprocess.run([sys.executable, "-c", SAMPLES_CODE, prefer, str(tmp), str(scale), str(spp), scene],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    if p.returncode != 0:
        return {"failed": True, "stderr": p.stderr[-2000:]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def full_view(tmp: Path, quick: bool) -> dict:
    from mirrorlab.io.ply import read_ply
    from mirrorlab.render.assets import prepare_assets
    from mirrorlab.render.dataset import _draw_board, _render_view  # the render internals being timed
    from mirrorlab.render.mitsuba_adapter import Renderer
    from mirrorlab.render.scene_dict import build_scene_dict, valid_spp
    from mirrorlab.render.truth import view_maps
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.realise import realise

    sc = load_scene("jud2014-compact")
    rr = realise(sc)
    assets = prepare_assets(tmp, rr, lambda m: None)
    bodies = {n: read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
    T0 = np.eye(4)
    T0[:3, 3] = sc.world.room.hi - 1.0
    t = time.perf_counter()
    r = Renderer(build_scene_dict(rr, assets, sc.render, sc.world.board, T0, bodies=bodies))
    load = time.perf_counter() - t
    from mirrorlab.render.truth import led_truth

    T, truths, _, _ = _draw_board(rr, r, 0, 0)
    r.set_board(T)
    cam = "bottom"
    leds = led_truth(rr, r, cam)
    out: dict = {"camera": cam, "resolution": [2592, 1944], "variant": r.choice.variant, "scene_load_s": load}
    fspp = valid_spp(sc.render.feature_spp, sc.render.sampler)
    t = time.perf_counter()
    _render_view(rr, r, cam, sc.render.spp, fspp, 1, truths[cam], leds)
    out["first_view_with_compilation_s"] = time.perf_counter() - t
    runs = []
    configs = [(sc.render.spp, fspp)] if quick else [(sc.render.spp, fspp), (4, fspp), (16, fspp), (16, 16)]
    for spp, fs in configs:
        _render_view(rr, r, cam, spp, fs, 2, truths[cam], leds)  # warm-up (compilation)
        times, info = [], {}
        for rep in range(3):
            t = time.perf_counter()
            _, info = _render_view(rr, r, cam, spp, fs, 3 + rep, truths[cam], leds)
            times.append(time.perf_counter() - t)
        runs.append({"spp": spp, "feature_spp": fs, "seconds": float(np.median(times)), "seconds_all": times, **info})
    out["views"] = runs
    out["default"] = runs[0]
    t = time.perf_counter()
    view_maps(rr, r, cam)
    out["maps_s"] = time.perf_counter() - t
    return out


def lit_view(tmp: Path, quick: bool) -> dict:
    """The lit world (``[render] lighting = "lit"``) on the tiny test rig at its full 800x600 (the
    compact rig's 5 Mpx lit views are too slow to sweep here): the board-window spp whose corner
    detection error (cornerSubPix from the truth, as ``render check``) is within 0.02 px of the
    noise-free one (window at 4096 spp), sensor noise off in both so that only the Monte Carlo
    noise counts; then the seconds per view at that spp (median of three after a warm-up)."""
    import dataclasses

    from mirrorlab.render.assets import prepare_assets
    from mirrorlab.render.check import refine_corners
    from mirrorlab.render.dataset import RenderSession, _render_view
    from mirrorlab.scene.sensor import apply_sensor
    from mirrorlab.render.truth import led_truth, square_px
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.realise import realise

    sc = load_scene(ROOT / "tests" / "data" / "tiny-vertical.toml")
    sc = dataclasses.replace(sc, render=dataclasses.replace(sc.render, lighting="lit"))
    rr = realise(sc)
    s = RenderSession(rr, prepare_assets(tmp, rr, lambda m: None), sc.seed)
    T, truths, _ = s.place_board(0, sc.seed, None)
    st = sc.render
    clean = dataclasses.replace(sc.sensor, noise=False)
    spec = sc.world.board

    def corners(cam, fspp, seed):
        lin, info = _render_view(rr, s.renderer, cam, st.lit_spp, fspp, seed, truths[cam], None)
        grey = apply_sensor(lin, clean, 0).mean(-1).astype(np.float32)
        gt = truths[cam].px
        det, used = refine_corners(grey, gt, square_px(gt, spec.cols, spec.rows), 6.0)
        return det, used, gt

    cams = list(rr.cameras)
    ref = {c: corners(c, 4096, 1) for c in cams}
    sweep = []
    chosen = None
    for fspp in ([16, 64, 256, 1024] if not quick else [64, 256]):
        disp, err, excess = [], [], []
        for seed in (11, 12, 13):
            for c in cams:
                det, used, gt = corners(c, fspp, seed)
                d0, u0, _ = ref[c]
                u = used & u0
                e = float(np.sqrt(np.mean(np.sum((det[u] - gt[u]) ** 2, 1))))
                e0 = float(np.sqrt(np.mean(np.sum((d0[u] - gt[u]) ** 2, 1))))
                disp.append(np.sqrt(np.mean(np.sum((det[u] - d0[u]) ** 2, 1))))
                err.append(e)
                excess.append(abs(e - e0))
        ref_err = float(np.sqrt(np.mean([np.mean(np.sum((ref[c][0][ref[c][1]] - ref[c][2][ref[c][1]]) ** 2, 1)) for c in cams])))
        row = {"feature_spp": fspp, "error_excess_px_max": float(max(excess)), "rms_vs_noise_free_px_max": float(max(disp)),
               "rms_vs_truth_px_mean": float(np.mean(err)), "rms_vs_truth_noise_free_px": ref_err}
        sweep.append(row)
        print(json.dumps(row), flush=True)
        if row["error_excess_px_max"] <= 0.02:
            chosen = fspp
            break
    out = {"scene": "tests/data/tiny-vertical.toml, lighting = lit (default lamps), 800x600", "lit_spp": st.lit_spp,
           "lit_max_depth": st.lit_max_depth, "sampler": st.active_sampler, "criterion":
           "smallest board-window spp (16, 64, 256, 1024) whose corner detection error (cornerSubPix from the "
           "truth, RMS against the truth) is within 0.02 px of the noise-free one (window at 4096 spp), worst "
           "of 3 seeds x 2 cameras (error_excess_px_max); sensor noise off.  rms_vs_noise_free_px_max: the "
           "RMS displacement from the 4096-spp corners (includes that reference's own noise)",
           "sweep": sweep, "chosen_feature_spp": chosen}
    fs = chosen or sweep[-1]["feature_spp"]
    cam = cams[0]
    leds = led_truth(rr, s.renderer, cam)
    _render_view(rr, s.renderer, cam, st.lit_spp, fs, 2, truths[cam], leds)  # warm-up
    times, info = [], {}
    for rep in range(3):
        t = time.perf_counter()
        _, info = _render_view(rr, s.renderer, cam, st.lit_spp, fs, 3 + rep, truths[cam], leds)
        times.append(time.perf_counter() - t)
    out["view"] = {"camera": cam, "spp": st.lit_spp, "feature_spp": fs, "seconds": float(np.median(times)),
                   "seconds_all": times, **info}
    # the self-lit view of the same rig, same machine, same run
    self_lit = RenderSession(realise(load_scene(ROOT / "tests" / "data" / "tiny-vertical.toml")), prepare_assets(tmp / "s", rr, lambda m: None), sc.seed)
    self_lit.renderer.set_board(T)
    ssc = self_lit.rr.scene.render
    _render_view(self_lit.rr, self_lit.renderer, cam, ssc.spp, ssc.feature_spp, 2, truths[cam], leds)
    times = []
    for rep in range(3):
        t = time.perf_counter()
        _render_view(self_lit.rr, self_lit.renderer, cam, ssc.spp, ssc.feature_spp, 3 + rep, truths[cam], leds)
        times.append(time.perf_counter() - t)
    out["self_lit_view_same_rig"] = {"spp": ssc.spp, "feature_spp": ssc.feature_spp, "seconds": float(np.median(times)),
                                     "seconds_all": times}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="default configuration only")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench" / "render.json"))
    a = ap.parse_args()
    from mirrorlab.provenance import versions
    from mirrorlab.serialize import write_json_atomic

    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        tiny = str(ROOT / "tests" / "data" / "tiny-vertical.toml")
        llvm = samples_per_second("llvm", tiny, 0.25, 16, tmp / "a")
        scalar = samples_per_second("scalar", tiny, 0.25, 16, tmp / "b")
        res = {"schema": "mirrorlab.bench-render/1", "machine": {"cpus": os.cpu_count()}, "versions": versions(),
               "samples_per_second": {"scene": "tests/data/tiny-vertical.toml at 200x150, 16 spp",
                                      "llvm": llvm, "scalar": scalar,
                                      "llvm_over_scalar": (llvm.get("samples_per_s", 0) / scalar["samples_per_s"])
                                      if scalar.get("samples_per_s") else None},
               "full_view": full_view(tmp / "c", a.quick), "target_seconds_per_view": 5.0,
               "lit_view": lit_view(tmp / "d", a.quick)}
    write_json_atomic(a.out, res)
    fv = res["full_view"]["default"]
    print(json.dumps({"llvm_over_scalar": res["samples_per_second"]["llvm_over_scalar"],
                      "seconds_per_view": fv["seconds"], "maps_s": res["full_view"]["maps_s"],
                      "lit_seconds_per_view": res["lit_view"]["view"]["seconds"],
                      "lit_feature_spp": res["lit_view"]["chosen_feature_spp"]}, indent=1))


if __name__ == "__main__":
    main()
