"""Forward non-central projection throughput (world point -> pixel), side by side in one run.

Run: ``.venv/bin/python benchmarks/bench_projection.py`` -> ``results/bench/projection.json``.
The compact rig's bottom camera (as built: off-axis by its assembly error) looks at the top
mirror; points lie around the rig at 0.3 to 2 m in the stereo band.  Cases, each on the same
points: the cold solve (radius search along the azimuth, then Newton) and the warm-started solve
a calibration uses (Newton from the previous iteration's reflection points), each through the
ground-truth height field and through the calibration models; plus the projection Jacobian
(implicit differentiation) the solver evaluates with every residual; and the compiled (numba)
solve of :mod:`mirrorlab.geometry.kernels` (``compiled=True``), cold (the same radius search) and
warm, with its largest distance from the numpy reflection points and whether both accept the same
points; and the compiled projection Jacobian (:func:`mirrorlab.geometry.kernels.projection_jacobian_sparse`,
warm-started as the solver calls it, parameter columns sparse: 16 B-spline coefficients per point for a
spline) with its largest difference from the numpy Jacobian.  Last, the path that needs the speed: the model-based panorama expansion
(:func:`mirrorlab.stereo.panorama.model_expansion`, 2048 px wide, -50..3 deg) of the Ozawa rig's
as-built lower mirror, numpy against compiled.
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
from mirrorlab.geometry import kernels  # noqa: E402
from mirrorlab.geometry.projection import project_points, project_points_jacobian  # noqa: E402
from mirrorlab.scene.realise import realise  # noqa: E402
from mirrorlab.scene.scene import load_scene  # noqa: E402
from mirrorlab.stereo.geometry import from_scene  # noqa: E402
from mirrorlab.stereo.panorama import PanoramaSpec, model_expansion  # noqa: E402
from mirrorlab.surfaces.design import DesignSurface  # noqa: E402


def _time(f, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _expansion(width: int = 2048) -> dict:
    """Model-based panorama expansion of the Ozawa rig's as-built lower mirror, numpy and compiled."""
    g = from_scene("ozawa2023-vertical", "truth")
    s = g.sensor(g.upper_lower()[1])
    spec = PanoramaSpec(width, None, (-50.0, 3.0))
    run = lambda compiled: model_expansion(spec, s, compiled=compiled)  # noqa: E731
    res, t = {}, {}
    for compiled in (False, True):
        t0 = time.perf_counter()
        res[compiled] = run(compiled)
        t[compiled] = time.perf_counter() - t0
    a, b = res[False], res[True]
    both = a.valid & b.valid
    out = {"rig": "ozawa2023-vertical (truth)", "camera": s.camera, "surface": type(s.surface).__name__,
           "size": [spec.width, spec.height], "numpy_s": t[False], "compiled_s": t[True],
           "compiled_speedup": t[False] / t[True], "same_valid": bool(np.array_equal(a.valid, b.valid)),
           "max_map_difference_px": float(max(np.abs(a.map_x[both] - b.map_x[both]).max(),
                                              np.abs(a.map_y[both] - b.map_y[both]).max()))}
    print(f"model_expansion {spec.width}x{spec.height} ({out['surface']}): numpy {t[False]:.1f} s, compiled "
          f"{t[True]:.1f} s (x{out['compiled_speedup']:.1f}); same valid pixels {out['same_valid']}, "
          f"max map difference {out['max_map_difference_px']:.1e} px")
    return out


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
    for name in ("hyperbola:4", "poly:6", "polyfourier:4,3", "spline:8,32", "spline:8,64"):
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
        if kernels.supports(s):
            project_points(s, cam.intrinsics, T, X[:10], mir.r_stereo, compiled=True)   # compile (cached)
            ccold = _time(lambda: project_points(s, cam.intrinsics, T, X, mir.r_stereo, compiled=True), repeats)
            cwarm = _time(lambda: project_points(s, cam.intrinsics, T, X, mir.r_stereo, start_xy=warm_start,
                                                 compiled=True), repeats)
            cpx, crefl = project_points(s, cam.intrinsics, T, X, mir.r_stereo, compiled=True)
            both = refl.converged & crefl.converged
            # the compiled Jacobian (what the solver and the score evaluate), its parameter columns sparse
            wants = not name.startswith("ground")
            kernels.projection_jacobian_sparse(s, cam.intrinsics, T, X[:10], mir.r_stereo, params=wants)   # compile
            cjac = _time(lambda: kernels.projection_jacobian_sparse(s, cam.intrinsics, T, X, mir.r_stereo,
                                                                    start_xy=warm_start, params=wants), repeats)
            a = project_points_jacobian(s, cam.intrinsics, T, X, mir.r_stereo, start_xy=warm_start, param_derivatives=pd)
            b = kernels.projection_jacobian(s, cam.intrinsics, T, X, mir.r_stereo, start_xy=warm_start, params=wants)
            okj = a.reflection.converged & b.reflection.converged
            dj = {k: float(np.abs(getattr(a, k)[okj] - getattr(b, k)[okj]).max())
                  for k in ("px", "d_point", "d_centre", "d_rotation") + (("d_params",) if wants else ())}
            sp = kernels.projection_jacobian_sparse(s, cam.intrinsics, T, X[:5], mir.r_stereo, params=wants)
            extra = {"compiled_jacobian_warm_Mpts_per_s": n / cjac / 1e6, "compiled_jacobian_over_numpy_jacobian": jac / cjac,
                     "compiled_jacobian_param_columns_per_point": int(sp.param_index.shape[1]),
                     "compiled_jacobian_max_difference": dj,
                     "compiled_cold_Mpts_per_s": n / ccold / 1e6, "compiled_warm_Mpts_per_s": n / cwarm / 1e6,
                     "compiled_cold_over_numpy_cold": cold / ccold, "compiled_warm_over_numpy_warm": warm / cwarm,
                     "compiled_same_converged": bool(np.array_equal(refl.converged, crefl.converged)),
                     "compiled_max_point_difference_mm": float(np.abs(crefl.point[both] - refl.point[both]).max()),
                     "compiled_max_pixel_difference_px": float(np.abs(cpx[both] - px[both]).max())}
        out["cases"][name] = {**extra, "converged": ok, "cold_Mpts_per_s": n / cold / 1e6, "warm_Mpts_per_s": n / warm / 1e6,
                              "warm_over_cold": cold / warm, "jacobian_warm_Mpts_per_s": n / jac / 1e6,
                              "n_params": s.n_params}
        print(f"{name:28s} cold {n / cold / 1e6:6.3f} M/s  warm {n / warm / 1e6:6.3f} M/s  "
              f"jacobian {n / jac / 1e6:6.3f} M/s  ({ok} of {n} converged)")
        if extra:
            print(f"{'':28s} compiled: cold {extra['compiled_cold_Mpts_per_s']:6.3f} M/s  "
                  f"warm {extra['compiled_warm_Mpts_per_s']:6.3f} M/s  (x{extra['compiled_cold_over_numpy_cold']:.1f}, "
                  f"x{extra['compiled_warm_over_numpy_warm']:.1f}; max difference "
                  f"{extra['compiled_max_point_difference_mm']:.1e} mm)")
            print(f"{'':28s} compiled jacobian {extra['compiled_jacobian_warm_Mpts_per_s']:6.3f} M/s "
                  f"(x{extra['compiled_jacobian_over_numpy_jacobian']:.1f}, {extra['compiled_jacobian_param_columns_per_point']} "
                  f"parameter columns per point; max difference px {dj['px']:.1e})")
    out["model_expansion"] = _expansion()
    out["target_Mpts_per_s"] = 5.0
    out["target_jacobian_Mpts_per_s"] = 1.0
    out["note"] = ("timed side by side in one run; absolute rates depend on machine load (compare ratios); "
                   "numba threads: " + str(__import__("os").environ.get("NUMBA_NUM_THREADS", "default")))
    out["machine"] = {"python": platform.python_version(), "numpy": np.__version__, "cpus": __import__("os").cpu_count(),
                      "numba": kernels._nb.__version__ if kernels.available() else None,
                      "numba_threads": kernels._nb.get_num_threads() if kernels.available() else None}
    dest = Path(__file__).resolve().parents[1] / "results" / "bench" / "projection.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {dest}")
    return out


if __name__ == "__main__":
    main()
