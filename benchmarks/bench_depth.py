"""Time per frame of panoramic expansion + SGM + distance, side by side in one run.

Run: ``.venv/bin/python benchmarks/bench_depth.py`` -> ``results/bench/depth.json``.
Input: one rendered full-resolution frame of the Ozawa rig (5472x3648; the frame of
``mirrorlab report depth``, rendered into ``runs/depth/ozawa2023-vertical-frame`` if missing, about
two minutes), decoded into memory as a camera driver delivers it.  Timed per frame: both expansions (remap with the precomputed maps, then grey),
StereoSGBM on the transposed panoramas, and the distance of every matched pixel.  The maps are
made once per rig geometry (``prepare_s``, not per frame).  Cases: Ozawa's exact central
expansion with ``Y = B f / d`` and the model-based expansion (as-built surface) with ray
triangulation, at panorama widths 1024 / 2048 / 4096, and the SGBM modes at 2048.  Medians of
``REPEATS`` runs after one warm-up; Ozawa et al. report 0.033 s per frame; target <= 0.1 s at 2048.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mirrorlab.stereo.depth import MatcherSettings, StereoPipeline  # noqa: E402
from mirrorlab.stereo.geometry import from_dataset  # noqa: E402
from mirrorlab.stereo.panorama import PanoramaSpec  # noqa: E402

REPEATS = 7
SCENE = "ozawa2023-vertical"


def frame_images(work: Path) -> dict[str, np.ndarray]:
    from mirrorlab.io.images import read_png
    from mirrorlab.render.dataset import render_dataset

    if not (work / "manifest.json").exists() or json.loads((work / "manifest.json").read_text()).get("status") != "complete":
        render_dataset(SCENE, work, pairs=1, seed=7, maps=True, progress=True)
    return {c: np.ascontiguousarray(read_png(work / "frames" / "0000" / f"{c}.png")) for c in ("upper", "lower")}


def time_case(p: StereoPipeline, imgs, repeats: int = REPEATS) -> dict[str, float]:
    p.run(imgs[p.upper], imgs[p.lower])     # warm-up (fixed-point maps, SGBM buffers)
    rows = [p.run(imgs[p.upper], imgs[p.lower]) for _ in range(repeats)]
    out = {k: float(np.median([r.timing_s[k] for r in rows])) for k in rows[0].timing_s}
    out["valid_fraction"] = rows[-1].valid_fraction
    return out


def main() -> None:
    imgs = frame_images(ROOT / "runs" / "depth" / f"{SCENE}-frame")
    from mirrorlab.dataset import open as open_dataset

    ds = open_dataset(ROOT / "runs" / "depth" / f"{SCENE}-frame")      # the truth the frame was rendered with
    geoms = {"nominal": from_dataset(ds, "nominal"), "truth": from_dataset(ds, "truth")}
    cases = []
    # disparity range: nearest distance 0.84 m at width 2048 (D = 96 > f_v B / 0.84 m = 95.5 px; Ozawa's
    # experiment spans 1-5 m), scaled with the width; plus D = 128 (0.63 m) at 2048
    # and 2048 x 203 (half the rows: f_v halved, so D = 48 reaches the same 0.84 m)
    for width, height, D in ((1024, None, 48), (2048, None, 96), (2048, None, 128), (2048, 203, 48), (4096, None, 192)):
        spec = PanoramaSpec(width, height, (-50.0, 3.0))
        for name, method, dist in (("central+formula", "central", "formula"), ("model+rays", "model", "rays"),
                                   ("model+formula", "model", "formula")):
            if (width != 2048 or D != 96) and name == "model+formula" and height is None:
                continue
            t0 = time.perf_counter()
            p = StereoPipeline(geoms["nominal" if method == "central" else "truth"], spec,
                               MatcherSettings(num_disparities=D), method, dist)
            prep = time.perf_counter() - t0
            t = time_case(p, imgs)
            cases.append({"case": name, "width": width, "height": spec.height, "disparities": D, "mode": "3way",
                          "prepare_s": prep, **t})
            print(f"{name:16s} {width}x{spec.height} D={D}: {t['total'] * 1000:.1f} ms (expansion {t['expansion'] * 1000:.1f}, "
                  f"SGM {t['matching'] * 1000:.1f}, distance {t['distance'] * 1000:.1f}); maps {prep:.1f} s", flush=True)
    spec = PanoramaSpec(2048, None, (-50.0, 3.0))
    p0 = StereoPipeline(geoms["nominal"], spec, MatcherSettings(num_disparities=96), "central", "formula")
    for mode in ("sgbm", "hh4"):
        p = StereoPipeline(geoms["nominal"], spec, MatcherSettings(num_disparities=96, mode=mode), "central", "formula",
                           expansions=(p0.exp_upper, p0.exp_lower))
        t = time_case(p, imgs, 3)
        cases.append({"case": f"central+formula ({mode})", "width": 2048, "height": spec.height, "disparities": 96,
                      "mode": mode, **t})
        print(f"mode {mode}: {t['total'] * 1000:.1f} ms", flush=True)
    ref = next(c for c in cases if c["case"] == "central+formula" and c["width"] == 2048 and c["disparities"] == 96)
    half = next(c for c in cases if c["case"] == "central+formula" and c["width"] == 2048 and c["disparities"] == 48)
    doc = {
        "benchmark": "depth per frame: expansion + SGM + distance (Ozawa rig, 5472x3648 images)",
        "command": ".venv/bin/python benchmarks/bench_depth.py",
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()},
        "repeats": REPEATS, "cases": cases,
        "target": {"width": 2048, "max_s_per_frame": 0.1, "ozawa_s_per_frame": 0.033,
                   "measured_s_per_frame": ref["total"], "met": ref["total"] <= 0.1,
                   "half_height_s_per_frame": half["total"], "half_height_met": half["total"] <= 0.1},
        "ratios_to_central_2048": {f"{c['case']} @ {c['width']}x{c['height']} D{c['disparities']}": c["total"] / ref["total"]
                                   for c in cases},
    }
    out = ROOT / "results" / "bench" / "depth.json"
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
