"""Throughput of the surface models (sag + first and second derivatives), side by side in one run.

Run: ``.venv/bin/python benchmarks/bench_surfaces.py`` -> ``results/bench/surfaces.json``.
Each model evaluates ``derivatives(r, phi, order=2)`` on the same 1e6 random
points; the ratio to the design profile is what to compare across machines.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mirrorlab.deform import Deformation, DeformationSpec  # noqa: E402
from mirrorlab.design import load_design  # noqa: E402
from mirrorlab.surfaces import DesignSurface, EvenPolynomial, InterpolatedHyperbolas, PolyFourier  # noqa: E402


def main(n: int = 1_000_000, repeats: int = 3) -> dict:
    d = load_design("jud2014-bottom")
    p = d.profile
    r_fit = np.linspace(p.stereo_inner_radius, p.outer_radius, 300)
    poly = EvenPolynomial.fit(r_fit, p.z(r_fit), 10, p.outer_radius)
    models = {
        "design": DesignSurface.of(d),
        "hyperbola:4": InterpolatedHyperbolas.uniform(4, p.a, p.b, p.r0),
        "hyperbola:8": InterpolatedHyperbolas.uniform(8, p.a, p.b, p.r0),
        "poly:10": poly,
        "polyfourier:10,4": PolyFourier.from_polynomial(poly, 4, 2),
        "heightfield 384x1024 (ground truth)": Deformation(d, DeformationSpec(seed=1)).ground_truth(),
    }
    g = np.random.default_rng(0)
    r = g.uniform(p.inner_radius, p.outer_radius, n)
    phi = g.uniform(-np.pi, np.pi, n)
    out = {}
    for name, s in models.items():
        s.derivatives(r[:1000], phi[:1000], order=2)  # warm caches (spline coefficients)
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            s.derivatives(r, phi, order=2)
            best = min(best, time.perf_counter() - t0)
        out[name] = {"seconds": best, "points_per_s": n / best}
    base = out["design"]["seconds"]
    for v in out.values():
        v["time_ratio_to_design"] = v["seconds"] / base
    res = {"benchmark": "surface derivatives(order=2)", "points": n, "repeats": repeats, "best_of": repeats,
           "machine": {"platform": platform.platform(), "python": platform.python_version()}, "models": out}
    path = Path(__file__).resolve().parents[1] / "results" / "bench" / "surfaces.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2) + "\n")
    for k, v in out.items():
        print(f"{k:40s} {v['points_per_s'] / 1e6:7.2f} M points/s   x{v['time_ratio_to_design']:.1f} design time")
    return res


if __name__ == "__main__":
    main()
