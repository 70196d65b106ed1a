"""Dense depth of the Ozawa rig through its calibrations, beside the as-built geometry (results/depth/ozawa-calibrated.*).

Usage: .venv/bin/python scripts/ozawa_calibrated_depth.py [WORK] [OUT]   (defaults: runs/ozawa, results/depth)

Needs the calibrations of ``mirrorlab report calibration --no-real --scene ozawa2023-vertical --pairs 50
--scale 0.5 --work WORK`` (WORK/ozawa2023-vertical-s0.5.MODEL.calib.json).  Renders two frames of the
same as-built rig at the same scale with the renderer's depth maps (WORK/ozawa2023-vertical-s0.5-depth,
board seed 7; resumable), measures each frame's vertical-disparity depth through the as-built geometry
and through every calibration found (``mirrorlab depth FRAME [--rig CALIB.json | --geometry truth]
--width 1024``), and writes the table.  About 3 min on 2 cores once the calibrations exist.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

SCENE = "ozawa2023-vertical"
SCALE = 0.5
WIDTH = 1024


def _f(v, fmt: str) -> str:
    return "n/a" if v is None else format(v, fmt)


def main(work: Path, out: Path) -> Path:
    from mirrorlab.dataset import open as open_dataset
    from mirrorlab.render.dataset import render_dataset
    from mirrorlab.serialize import write_json_atomic
    from mirrorlab.stereo.geometry import from_calibration, from_dataset
    from mirrorlab.stereo.run import default_spec, depth_frame

    t0 = time.perf_counter()
    tag = f"{SCENE}-s{SCALE:g}"
    calibs = sorted(work.glob(f"{tag}.*.calib.json"))
    if not calibs:
        raise SystemExit(f"no {tag}.*.calib.json in {work}: run mirrorlab report calibration first (see the docstring)")
    frames_dir = work / f"{tag}-depth"
    render_dataset(SCENE, frames_dir, pairs=2, scale=SCALE, seed=7, maps=True)
    ds = open_dataset(frames_dir)
    rows = []
    for f in sorted((frames_dir / "frames").iterdir()):
        geoms = [("truth", "as built (the dataset's truth)", from_dataset(ds, "truth"))]
        geoms += [(c.name[len(tag) + 1:-len(".calib.json")], f"calibration {c.name}", from_calibration(c, frames_dir / "scene.json"))
                  for c in calibs]
        for key, what, g in geoms:
            d = depth_frame([str(f)], work / "depth" / f"{f.name}.{key}", g, default_spec(g, WIDTH))
            q = d.quality
            pano = d.document.get("panorama", {})
            rows.append({"frame": f.name, "geometry": key, "what": what, "panorama": [pano.get("width"), pano.get("height")],
                         "matched_fraction": q.matched_fraction if q else None,
                         "median_rel_error_pct": q.median_rel_error_pct if q else None,
                         "p90_rel_error_pct": q.p90_rel_error_pct if q else None,
                         "within_5pct": q.within_5pct if q else None})
            print(f"{f.name} {key}: median {_f(rows[-1]['median_rel_error_pct'], '.2f')} %", flush=True)
    cmd = f".venv/bin/python scripts/ozawa_calibrated_depth.py {work} {out}"
    doc = {"scene": SCENE, "scale": SCALE, "width": WIDTH, "rows": rows, "seconds": time.perf_counter() - t0, "command": cmd}
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "ozawa-calibrated.json", doc)
    L = ["# Dense depth of the Ozawa rig through its calibrations", "",
         f"Regenerate: `{cmd}` ({doc['seconds'] / 60:.0f} min; the calibrations from `mirrorlab report calibration --no-real "
         f"--scene {SCENE} --pairs 50 --scale {SCALE:g} --work {work}`, results/calibration/{SCENE}.table.md).", "",
         f"Two frames of the same as-built rig as the calibrations (scene defaults, resolution x {SCALE:g}, board seed 7), "
         f"`mirrorlab depth` with a {WIDTH}-px wide panorama over the rig's stereo band, SGBM, distances by triangulating "
         "the two pixels' rays; against the renderer's depth of every matched pixel of the stereo region.", "",
         "| frame | geometry | matched | median rel. error (%) | p90 (%) | within 5 % |", "|---|---|---|---|---|---|"]
    for r in rows:
        pct = lambda v: "n/a" if v is None else f"{v * 100:.1f} %"  # noqa: E731
        L.append(f"| {r['frame']} | {r['what']} | {pct(r['matched_fraction'])} | {_f(r['median_rel_error_pct'], '.2f')} | "
                 f"{_f(r['p90_rel_error_pct'], '.1f')} | {pct(r['within_5pct'])} |")
    (out / "ozawa-calibrated.md").write_text("\n".join(L) + "\n")
    return out / "ozawa-calibrated.md"


if __name__ == "__main__":
    a = sys.argv[1:]
    print(main(Path(a[0]) if a else Path("runs/ozawa"), Path(a[1]) if len(a) > 1 else Path("results/depth")))
