"""Forward non-central projection throughput (world point -> pixel), side by side in one run.

Run: ``.venv/bin/python benchmarks/bench_projection.py`` -> ``results/bench/projection.json``.
The compact rig's bottom camera (as built: off-axis by its assembly error) looks at the top
mirror; points lie around the rig at 0.3 to 2 m in the stereo band.  Cases, each on the same
points: the cold solve (radius search along the azimuth, then Newton) and the warm-started solve
a calibration uses (Newton from the previous iteration's reflection points), each through the
ground-truth height field and through the calibration models; plus the projection Jacobian
(implicit differentiation) the solver evaluates with every residual; and, for ``hyperbola:N`` and
``poly:K``, the compiled (numba) kernel of :mod:`mirrorlab.geometry.kernels`, cold (central start)
and warm.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mirrorlab.calibrate.models import initial_surface, parse_model, surface_param_derivatives  # noqa: E402
from mirrorlab.frames import apply_T, invert_T  # noqa: E402
from mirrorlab.geometry.projection import project_points, project_points_jacobian  # noqa: E402
from mirrorlab.scene.realise import realise  # noqa: E402
from mirrorlab.scene.scene import load_scene  # noqa: E402
from mirrorlab.surfaces.design import DesignSurface  # noqa: E402


def _time(f, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main(n: int = 50_000, repeats: int = 3) -> dict:
    rr = realise(load_scene("jud2014-compact"))
    cam = rr.cameras["bottom"]
    mir = rr.mirrors[cam.mirror]
    T = invert_T(mir.T_world_mirror) @ cam.T_world_cam
    g = np.random.default_rng(0)
    az = g.uniform(0, 2 * np.pi, n)
    dist = g.uniform(300, 2000, n)
    Xw = np.stack([dist * np.cos(az), dist * np.sin(az), 175 + dist * np.tan(np.radians(g.uniform(-3, 3, n)))], -1)
    X = apply_T(invert_T(mir.T_world_mirror), Xw)
    p = mir.design.profile
    hyp = (p.a, p.b, p.r0)
    models = {"ground truth heightfield": mir.surface}
    for name in ("hyperbola:4", "poly:6", "polyfourier:4,3", "spline:8,32"):
        s = initial_surface(parse_model(name), DesignSurface.of(mir.design), mir.r_stereo, hyperbola=hyp)
        models[name] = s
    out = {"n_points": n, "camera_offset_mm": float(np.linalg.norm(T[:2, 3])), "cases": {}}
    for name, s in models.items():
        px, refl = project_points(s, cam.intrinsics, T, X, mir.r_stereo)
        start = refl.point[:, :2]
        ok = int(np.sum(np.isfinite(px[:, 0])))
        cold = _time(lambda: project_points(s, cam.intrinsics, T, X, mir.r_stereo), repeats)
        warm_start = start + g.normal(0, 0.01, start.shape)   # as after a small parameter step
        warm = _time(lambda: project_points(s, cam.intrinsics, T, X, mir.r_stereo, start_xy=warm_start), repeats)
        # the ground truth is not a calibration model (393k grid values): pose derivatives only
        pd = None if name.startswith("ground") else (lambda x, y, s=s: surface_param_derivatives(s, x, y))
        jac = _time(lambda: project_points_jacobian(s, cam.intrinsics, T, X, mir.r_stereo, start_xy=warm_start,
                                                    param_derivatives=pd), 1)
        extra = {}
        from mirrorlab.geometry import kernels

        if kernels.supports(s):
            kernels.project_points_compiled(s, cam.intrinsics, T, X[:10], mir.r_stereo)   # compile (cached)
            ccold = _time(lambda: kernels.project_points_compiled(s, cam.intrinsics, T, X, mir.r_stereo), repeats)
            cwarm = _time(lambda: kernels.project_points_compiled(s, cam.intrinsics, T, X, mir.r_stereo,
                                                                  start_xy=warm_start), repeats)
            extra = {"numba_cold_Mpts_per_s": n / ccold / 1e6, "numba_warm_Mpts_per_s": n / cwarm / 1e6,
                     "numba_cold_over_numpy_cold": cold / ccold, "numba_warm_over_numpy_warm": warm / cwarm}
        out["cases"][name] = {**extra, "converged": ok, "cold_Mpts_per_s": n / cold / 1e6, "warm_Mpts_per_s": n / warm / 1e6,
                              "warm_over_cold": cold / warm, "jacobian_warm_Mpts_per_s": n / jac / 1e6,
                              "n_params": s.n_params}
        print(f"{name:28s} cold {n / cold / 1e6:6.3f} M/s  warm {n / warm / 1e6:6.3f} M/s  "
              f"jacobian {n / jac / 1e6:6.3f} M/s  ({ok} of {n} converged)")
        if extra:
            print(f"{'':28s} numba: cold {extra['numba_cold_Mpts_per_s']:6.3f} M/s (central start)  "
                  f"warm {extra['numba_warm_Mpts_per_s']:6.3f} M/s")
    out["target_Mpts_per_s"] = 5.0
    out["note"] = ("timed side by side in one run; absolute rates depend on machine load (compare ratios); "
                   "numba threads: " + str(__import__("os").environ.get("NUMBA_NUM_THREADS", "default")))
    out["machine"] = {"python": platform.python_version(), "numpy": np.__version__, "cpus": __import__("os").cpu_count()}
    dest = Path(__file__).resolve().parents[1] / "results" / "bench" / "projection.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {dest}")
    return out


if __name__ == "__main__":
    main()
