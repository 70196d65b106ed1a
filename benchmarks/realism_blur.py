"""Image blur of rough chrome -> results/realism/mirror_blur.{json,md}.

The mirrors are GGX ``roughconductor``s whose alpha is the deformation's coat roughness
(``CoatSpec.roughness``, default 0.005).  This measures what that roughness does to the image:
the edge spread across the board's square edges, rendered self-lit through the as-built rig at
full resolution, for several alphas (0 = the smooth conductor).

Per camera, the board of frame 0 (the dataset's seeded draw) is rendered in a window around it at
``--spp`` samples per pixel (so Monte Carlo noise is far below the edge contrast); for every
interior square edge (the midpoints between neighbouring corners) the image is sampled bilinearly
along the exact non-central projection of the board line crossing that edge perpendicularly
(ground-truth surface and poses), giving the edge profile against the signed image distance from
the edge (px).  Each profile is normalised between its two plateaus (the outer fifth of each side)
and its 10-90 % rise distance measured; the table gives the median over the edges and the blur
beyond the smooth mirror's rise, ``sqrt(w^2 - w0^2)`` (Gaussian-equivalent: divide by 2.563 for sigma).

Run: ``.venv/bin/python benchmarks/realism_blur.py [--scene jud2014-compact] [--alphas 0,0.001,...]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="jud2014-compact")
    ap.add_argument("--alphas", default="0,0.001,0.0025,0.005,0.01,0.02")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--board", default="4x3", help="COLSxROWS inner corners of the board used (squares scaled so "
                    "that the board keeps the scene board's width): bigger squares than a calibration board's, so "
                    "that the edge profiles reach their plateaus; '' keeps the scene's board")
    ap.add_argument("--out", default=str(ROOT / "results" / "realism"))
    a = ap.parse_args()
    from mirrorlab.io.ply import read_ply
    from mirrorlab.provenance import versions
    from mirrorlab.render.assets import prepare_assets
    from mirrorlab.geometry.camera import film_window
    from mirrorlab.render.dataset import _draw_board
    from mirrorlab.render.edges import edge_profiles, rise_10_90
    from mirrorlab.render.mitsuba_adapter import Renderer
    from mirrorlab.render.scene_dict import build_scene_dict, mirror_bsdf_dict, render_intrinsics
    from mirrorlab.render.truth import board_outline_px
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.realise import realise
    from mirrorlab.serialize import write_json_atomic

    alphas = [float(x) for x in a.alphas.split(",")]
    sc = load_scene(a.scene)
    if a.board:
        import dataclasses

        cols, rows = (int(v) for v in a.board.split("x"))
        b = sc.world.board
        sq = b.square_mm * (b.cols + 1) / (cols + 1)
        sc = dataclasses.replace(sc, world=dataclasses.replace(sc.world, board=dataclasses.replace(b, cols=cols, rows=rows, square_mm=sq)))
    # pinhole cameras: the chrome's blur alone (the lens's is measured in results/realism/lens.md)
    sc = sc.with_pinhole_cameras()
    rr = realise(sc, scale=a.scale)
    spec = sc.world.board
    default_alpha = {n: mirror_bsdf_dict(rr, n).get("alpha", 0.0) for n in rr.mirrors}
    res = {"schema": "mirrorlab.realism-blur/1", "scene": a.scene, "scale": a.scale, "spp": a.spp,
           "board": {"cols": spec.cols, "rows": spec.rows, "square_mm": spec.square_mm},
           "default_alpha": default_alpha, "method": __doc__.split("\n\n")[2].replace("\n", " "), "versions": versions(),
           "command": "python benchmarks/realism_blur.py " + " ".join(sys.argv[1:]), "alphas": {}}
    with tempfile.TemporaryDirectory() as td:
        assets = prepare_assets(Path(td), rr, lambda m: None)
        bodies = {n: read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
        T0 = np.eye(4)
        T0[:3, 3] = sc.world.room.hi - 1.0
        base = build_scene_dict(rr, assets, sc.render, spec, T0, bodies=bodies)
        T = truths = None
        for alpha in alphas:
            d = dict(base)
            for n in rr.mirrors:
                b = mirror_bsdf_dict(rr, n)
                d[f"mirror__{n}"] = {**d[f"mirror__{n}"], "bsdf": {"type": "conductor", "material": b["material"]} if alpha <= 0
                                     else {"type": "roughconductor", "material": b["material"], "distribution": "ggx", "alpha": alpha}}
            r = Renderer(d)
            if T is None:
                T, truths, _, _ = _draw_board(rr, r, 0, sc.seed)
            r.set_board(T)
            per_cam = {}
            for cam in rr.cameras:
                K = rr.cameras[cam].intrinsics
                Kr, _ = render_intrinsics(K)
                assert Kr is K, "the blur measurement samples the ideal render (undistorted cameras)"
                win = film_window(np.concatenate([truths[cam].px, board_outline_px(rr, cam, spec, T)]), K.width, K.height, 8.0)
                img = np.zeros((K.height, K.width, 3), np.float32)
                t0 = time.perf_counter()
                x0, y0, w, h = win
                img[y0:y0 + h, x0:x0 + w] = r.render(cam, spp=a.spp, seed=11, crop=win)
                secs = time.perf_counter() - t0
                grey = img.mean(-1)
                prof = edge_profiles(rr, cam, spec, T, grey, truths[cam].visible)
                w = np.array([rise_10_90(x, v) for x, v in prof])
                w = w[np.isfinite(w)]
                from mirrorlab.render.truth import square_px

                per_cam[cam] = {"edges": int(len(w)), "rise_10_90_px_median": float(np.median(w)),
                                "square_px_median": float(np.nanmedian(square_px(truths[cam].px, spec.cols, spec.rows))),
                                "rise_10_90_px_p90": float(np.percentile(w, 90)), "window": list(win), "seconds": secs}
                print(f"alpha {alpha:g} {cam}: {len(w)} edges, 10-90 rise median {np.median(w):.3f} px", flush=True)
            res["alphas"][f"{alpha:g}"] = per_cam
    for cam in rr.cameras:
        w0 = res["alphas"][f"{alphas[0]:g}"][cam]["rise_10_90_px_median"]
        for k, v in res["alphas"].items():
            w = v[cam]["rise_10_90_px_median"]
            v[cam]["blur_beyond_smooth_px"] = float(np.sqrt(max(w * w - w0 * w0, 0.0)))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "mirror_blur.json", res)
    cams = list(rr.cameras)
    lines = [f"# Image blur of rough chrome ({a.scene}, scale {a.scale:g}, {a.spp} spp in the board window)", "",
             "Cameras: pinholes (the scene's lenses removed), so the table is the chrome's blur alone; the lens's is in "
             "`lens.md`.  "
             f"Board: {spec.cols} x {spec.rows} inner corners, {spec.square_mm:g} mm squares (the scene's board width, "
             "bigger squares so that the edge profiles reach their plateaus).", "",
             f"Command: `{res['command']}`.  Default coat roughness (GGX alpha) of the deformed mirrors: "
             f"{', '.join(f'{n} {v:g}' for n, v in default_alpha.items())}; alpha 0 is the smooth conductor.", "",
             "10-90 % rise distance of the board's square edges in the image (median over the edges; px), "
             "and the blur beyond the smooth mirror's, sqrt(w^2 - w0^2):", "",
             "| alpha | " + " | ".join(f"{c}: edges | {c}: 10-90 rise px | {c}: blur beyond smooth px" for c in cams) + " |",
             "|---|" + "---|---|---|" * len(cams)]
    for k, v in res["alphas"].items():
        lines.append(f"| {k} | " + " | ".join(f"{v[c]['edges']} | {v[c]['rise_10_90_px_median']:.3f} | "
                                               f"{v[c]['blur_beyond_smooth_px']:.3f}" for c in cams) + " |")
    sq = ", ".join(f"{c} {res['alphas'][f'{alphas[0]:g}'][c]['square_px_median']:.1f} px" for c in cams)
    lines += ["", f"Median square size in the image: {sq}.  The profiles span 0.9 squares, so a rise near that "
              "width is a lower bound (the blur has outgrown the squares).", "", "Method: " + res["method"], ""]
    (out / "mirror_blur.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
