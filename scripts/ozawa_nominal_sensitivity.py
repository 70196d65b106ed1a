"""Where the Ozawa rig's nominal-expansion distance error comes from: geometry only, no rendering or matching.

The target centre (azimuth 60 deg, 450 mm above the floor, as in ``mirrorlab distance-experiment``) at 1..5 m
is projected through the as-built rig (true surface, true poses: non-central reflection by Newton), each pixel is
back-projected through the nominal rig (design surface, nominal poses), and the distance is taken from the two
elevations as the panorama formula does (Y = B / (tan e_lower - tan e_upper), B = 246 mm).  Error sources are
switched on one at a time (each assembly tolerance alone, the form error alone) and over other seeds.

``centred``: the same through the nominal rig with each camera's principal point moved to the centre of the
as-built rim's image (the ellipse through the projected rim, :func:`mirrorlab.stereo.geometry.rim_centre_px`):
Ozawa's (x_c, y_c) found from the picture by a perfect rim detector (the rendered experiment's
``nominal-centred`` geometry detects it in a frame instead).

    PYTHONPATH=. .venv/bin/python scripts/ozawa_nominal_sensitivity.py results/realism/ozawa-nominal-sensitivity.json
"""

import dataclasses
import json
import math
import sys

import numpy as np

from mirrorlab.deform.assembly import AssemblyTolerance
from mirrorlab.frames import apply_R, apply_T, invert_T
from mirrorlab.geometry.projection import backproject, project_points
from mirrorlab.scene.realise import realise
from mirrorlab.scene.scene import load_scene
from mirrorlab.stereo.geometry import rim_centre_px
from mirrorlab.surfaces.design import DesignSurface

DISTANCES_MM = (1000.0, 2000.0, 3000.0, 4000.0, 5000.0)
AZIMUTH = math.radians(60.0)
HEIGHT_MM = 450.0


def nominal_errors(sc, deform: bool, assembly: bool, centred: bool = False) -> list[float]:
    """Relative error (%) of the nominal central distance at each of DISTANCES_MM; ``centred``: about the
    as-built rim's image centre instead of the nominal principal point."""
    rr = realise(sc, deform=deform, assembly=assembly)
    K_back = {}
    for name, cam in rr.cameras.items():
        m = rr.mirrors[cam.mirror]
        K_back[name] = cam.intrinsics
        if centred:
            (cx, cy), _, _ = rim_centre_px(m.surface, cam.intrinsics, invert_T(m.T_world_mirror) @ cam.T_world_cam,
                                           m.design.profile.outer_radius)
            K_back[name] = dataclasses.replace(cam.intrinsics, cx=cx, cy=cy)
    out = []
    for D in DISTANCES_MM:
        X = np.array([D * math.cos(AZIMUTH), D * math.sin(AZIMUTH), HEIGHT_MM])
        tan_e = {}
        for name, cam in rr.cameras.items():
            m = rr.mirrors[cam.mirror]
            px, _ = project_points(m.surface, cam.intrinsics, invert_T(m.T_world_mirror) @ cam.T_world_cam,
                                   apply_T(invert_T(m.T_world_mirror), X)[None], m.r_stereo)
            bp = backproject(DesignSurface.of(m.design), K_back[name],
                             invert_T(m.T_world_mirror_nominal) @ cam.T_world_cam_nominal, px)
            d = apply_R(invert_T(rr.T_world_rig), apply_R(m.T_world_mirror_nominal, bp.direction)[0])
            tan_e[name] = d[2] / math.hypot(d[0], d[1])
        Y = sc.rig.baseline_mm / (tan_e["lower"] - tan_e["upper"])
        out.append(round(100.0 * (Y - D) / D, 3))
    return out


def table(sc0, centred: bool) -> dict[str, list[float]]:
    tol = sc0.assembly.tolerance
    rows: dict[str, list[float]] = {
        "ideal": nominal_errors(sc0, False, False, centred),
        "scene default (form error + assembly)": nominal_errors(sc0, True, True, centred),
        "form error only": nominal_errors(sc0, True, False, centred),
        "assembly only": nominal_errors(sc0, False, True, centred),
    }
    names = [f.name for f in dataclasses.fields(AssemblyTolerance)]
    for n in names:
        one = AssemblyTolerance(**{k: (getattr(tol, k) if k == n else 0.0) for k in names})
        sc = dataclasses.replace(sc0, assembly=dataclasses.replace(sc0.assembly, tolerance=one))
        rows[f"assembly: {n} = {getattr(tol, n)} only"] = nominal_errors(sc, False, True, centred)
    for seed in (2, 3, 4, 5):
        sc = dataclasses.replace(sc0, assembly=dataclasses.replace(sc0.assembly, seed=seed))
        rows[f"assembly only, assembly seed {seed}"] = nominal_errors(sc, False, True, centred)
    for seed in (2, 3):
        sc = dataclasses.replace(sc0, deformation=dataclasses.replace(sc0.deformation, seed=seed))
        rows[f"form error only, deformation seed {seed}"] = nominal_errors(sc, True, False, centred)
    return rows


def main(path: str) -> None:
    sc0 = load_scene("ozawa2023-vertical")
    rows, rows_c = table(sc0, False), table(sc0, True)
    parts = __doc__.split("\n\n")
    doc = {"what": parts[1].replace("\n", " "), "what_centred": parts[2].replace("\n", " "),
           "distances_m": [d / 1000 for d in DISTANCES_MM],
           "relative_error_percent": rows, "relative_error_percent_centred": rows_c}
    with open(path, "w") as f:
        json.dump(doc, f, indent=1)
    for label, rs in (("nominal", rows), ("centred", rows_c)):
        print(label)
        for k, v in rs.items():
            print(f"  {k:48s} " + " ".join(f"{e:+7.2f}" for e in v))


if __name__ == "__main__":
    main(sys.argv[1])
