"""Timings of the design loop, measured side by side in one run; writes results/bench/design.json.

* ``design_metrics`` of each seed rig and of a design alone, in a warm process (imports done) with the
  lens-focus values of the cache (:mod:`mirrorlab.cache`) cleared before every call (a sweep's variants each have a new design): the
  median of 3 calls; with ``--printability`` once (it exports the STL with cadquery);
* the rig check refusing a blocked and a colliding rig, as ``render dataset`` sees it (scene load to the error);
* the example sweeps: the 5-variant ``compact-baseline`` into a fresh folder, then its cached rerun (the ratio
  is the target's); the 24-variant ``small-robot-ab``.

    .venv/bin/python benchmarks/bench_design.py [--out results/bench/design.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _metrics_times(target, repeat: int = 3) -> dict:
    from mirrorlab.cache import clear
    from mirrorlab.scene.metrics import design_metrics

    ts = []
    for _ in range(repeat):
        clear("focus-choice")
        t0 = time.perf_counter()
        design_metrics(target)
        ts.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(ts), "all_s": ts}


def _refusal(scene_text: str, tmp: Path, name: str) -> dict:
    from mirrorlab.errors import RigError
    from mirrorlab.render.dataset import render_dataset

    p = tmp / f"{name}.toml"
    p.write_text(scene_text)
    t0 = time.perf_counter()
    try:
        render_dataset(p, tmp / f"{name}-ds", pairs=1, scale=0.05, progress=False)
        msg = None
    except RigError as e:
        msg = str(e)
    return {"seconds": time.perf_counter() - t0, "refused": msg is not None, "message": (msg or "")[:300]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "results" / "bench" / "design.json"))
    a = ap.parse_args()
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.metrics import design_metrics, single_mirror_scene
    from mirrorlab.sweep.run import run_sweep

    design_metrics("jud2014-compact")            # imports and first-call set-up out of the timings
    out: dict = {"machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}, "metrics": {}}
    for name, target in (("jud2014-compact", "jud2014-compact"), ("ozawa2023-vertical", "ozawa2023-vertical"),
                         ("jud2014-bottom alone", single_mirror_scene("jud2014-bottom"))):
        out["metrics"][name] = _metrics_times(target)
    t0 = time.perf_counter()
    design_metrics("jud2014-compact", printability=True)
    out["metrics"]["jud2014-compact --printability"] = {"seconds": time.perf_counter() - t0}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        oz = Path(load_scene("ozawa2023-vertical").source).read_text()
        out["refusal"] = {
            "blocked (lower mirror between the upper camera and its mirror)": _refusal(
                oz.replace("vertex_mm = [0.0, 0.0, -132.4]", "vertex_mm = [0.0, 0.0, 70.0]")
                  .replace("baseline_mm = 246.0", "baseline_mm = 43.6"), tmp, "blocked"),
            "colliding (upper camera housing in the lower mirror)": _refusal(
                oz.replace("vertex_mm = [0.0, 0.0, -132.4]", "vertex_mm = [0.0, 0.0, -40.0]")
                  .replace("baseline_mm = 246.0", "baseline_mm = 153.6"), tmp, "colliding")}
        sw = {}
        first = run_sweep(ROOT / "examples/sweeps/compact-baseline.toml", tmp / "cb", progress=False)
        again = run_sweep(ROOT / "examples/sweeps/compact-baseline.toml", tmp / "cb", progress=False)
        sw["compact-baseline (5 variants)"] = {"first_s": first.seconds, "cached_rerun_s": again.seconds,
                                               "cached_over_first": again.seconds / first.seconds,
                                               "cluster_start_s": first.cluster_start_seconds,
                                               "counts": first.counts.to_dict()}
        ab = run_sweep(ROOT / "examples/sweeps/small-robot-ab.toml", tmp / "ab", progress=False)
        sw["small-robot-ab (24 variants)"] = {"seconds": ab.seconds, "counts": ab.counts.to_dict()}
        out["sweeps"] = sw
        shutil.rmtree(tmp, ignore_errors=True)
    out["targets"] = {"metrics_per_rig_s": 1.0, "metrics_with_printability_s": 15.0, "sweep_5_variants_s": 30.0,
                      "cached_rerun_fraction": 0.10, "sweep_24_variants_s": 60.0, "refusal_s": 5.0}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
