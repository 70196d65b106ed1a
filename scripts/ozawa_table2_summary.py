"""Write results/realism/ozawa-table2.md and .json: the Ozawa rig's distance experiment with its present defaults
(commercial-moulded mirrors, bought-sensor assembly tolerances) beside Ozawa et al. Table 2, with the
geometry-only error breakdown of scripts/ozawa_nominal_sensitivity.py.

    PYTHONPATH=. .venv/bin/python scripts/ozawa_table2_summary.py results/realism
(reads results/realism/ozawa-table2/distance.json and results/realism/ozawa-nominal-sensitivity.json, and, when
it is there, results/realism/ozawa-table2-centred/distance.json: the same experiment with the ``nominal-centred``
geometry, Ozawa's method with the image centre measured from the mirror's rim in a frame)
"""

import json
import sys
from pathlib import Path

from mirrorlab.deform.manufacturing import load_deformation_spec, manufacturing_class_path

TARGET_PCT = (0.5, 5.0)   # the range issue 13 asks the defaults to land in (Ozawa et al. Table 2: 2.6 %)


def _coat(cls: str) -> str:
    """How the render made a manufacturing class's mirror: a GGX rough conductor of the class's coat roughness, or
    a smooth conductor where the coat has none (the render's rule, ``mirrorlab/render/scene_dict.py``)."""
    path = manufacturing_class_path(cls)
    if path is None:
        return f"{cls} (class file not found)"
    alpha = load_deformation_spec(str(path), 0).coat.roughness
    return f"{cls} (smooth conductors)" if alpha == 0 else f"{cls} (rough conductors, the coat's GGX alpha {alpha:g})"


def _render_settings(scene_file: Path) -> str:
    """One sentence on how the folder's images were rendered (lens and mirror coat), from its scene.json."""
    sc = json.loads(scene_file.read_text())
    lens = sorted({(c.get("f_number"), c.get("focus_distance_mm")) for c in sc["rig"]["cameras"]}, key=str)
    lenses = ", ".join("pinhole" if n is None else f"thin lens f/{n:g} " + ("at the default focus" if f is None else f"focused at {f:g} mm")
                       for n, f in lens)
    classes = sorted({m.get("manufacturing") or sc["deformation"]["spec"] for m in sc["rig"]["mirrors"]})
    coats = ", ".join(_coat(c) for c in classes) if sc["deformation"].get("enabled", True) else "undeformed (smooth conductors)"
    return (f"Rendered with: cameras {lenses}; mirrors {coats}; "
            f"lighting {sc['render'].get('lighting', 'self-lit')}.")


def centred_section(doc: dict, sens: dict, scene_file: Path) -> tuple[dict, list[str]]:
    """The ``nominal-centred`` run beside Table 2 (its own nominal and truth measured the same images)."""
    res, paper, reps = doc["results"], doc["ozawa_table2"], doc["settings"]["repeats"]
    keys = [f"{d:g}" for d in doc["settings"]["distances_m"]]
    names = [g for g in ("nominal", "nominal-centred", "truth") if g in res]
    summary = {g: {"max_relative_error_pct": max(res[g][k]["relative_error_pct"] for k in keys),
                   "relative_error_pct": {k: res[g][k]["relative_error_pct"] for k in keys},
                   "measured_m": {k: res[g][k]["measured_m"] for k in keys},
                   "n": {k: res[g][k]["n"] for k in keys}} for g in names}
    cen = doc["geometries"]["nominal-centred"]["image_centre"]
    worst = summary["nominal-centred"]["max_relative_error_pct"]
    inside = TARGET_PCT[0] <= worst <= TARGET_PCT[1]
    lines = ["## Ozawa's method with the image centre from the picture (`nominal-centred`)", "",
             f"Run: `{doc['redo']}` (folder `ozawa-table2-centred/`; {reps} repeats per distance; the same scene, "
             "settings and seeds as above, all three geometries measuring the same images).", "",
             "`nominal-centred`: Ozawa's central closed-form expansion of the nominal mirror and lens, about the image "
             "centre (x_c, y_c) measured in the picture: the mirror's rim is found in one frame of each camera (the "
             "first distance's scene through the sensor model; edge points along 720 rays from the nominal centre, "
             "a robust least-squares ellipse, `mirrorlab/detect/rim.py`), once for the whole experiment.  Only "
             "the image is used; the as-built rim's image centre is recorded beside it for checking.  "
             + _render_settings(scene_file), "",
             "| actual (m) | Ozawa measured (m) | Ozawa RE (%) | " + " | ".join(f"{g} measured (m) | {g} RE (%)" for g in names) + " |",
             "|---|---|---|" + "---|---|" * len(names)]
    for k in keys:
        pm, _mae, pr = paper[k]
        row = f"| {float(k):.2f} | {pm:.2f} | {pr:.1f} |"
        for g in names:
            r = res[g][k]
            fails = f" ({r['n']} of {r['n'] + r['failed']})" if r["failed"] else ""
            row += f" {r['measured_m']:.3f}{fails} | {r['relative_error_pct']:.2f} |"
        lines.append(row)
    lines += ["", "Max relative error at 1-5 m: " + ", ".join(f"{g} {summary[g]['max_relative_error_pct']:.2f} %" for g in names)
              + f"; Ozawa et al. 2.6 %.  The `nominal-centred` figure is **{worst:.2f} %**, "
              f"{'inside' if inside else 'outside'} the {TARGET_PCT[0]}-{TARGET_PCT[1]} % the issue expected"
              f" ({reps} repeats per distance).", "",
              "Image centres (px; x, y):", "",
              "| camera | nominal | detected | as-built rim (true) | detected - true | nominal - true | as-built axis point |",
              "|---|---|---|---|---|---|---|"]
    for cam, v in cen.items():
        n, d, t, a = v["nominal_px"], v["detected_px"], v["true_rim_centre_px"], v["true_axis_px"]
        lines.append(f"| {cam} | ({n[0]:.2f}, {n[1]:.2f}) | ({d[0]:.2f}, {d[1]:.2f}) | ({t[0]:.2f}, {t[1]:.2f}) | "
                     f"({d[0] - t[0]:+.3f}, {d[1] - t[1]:+.3f}) | ({n[0] - t[0]:+.2f}, {n[1] - t[1]:+.2f}) | "
                     f"({a[0]:.2f}, {a[1]:.2f}) |")
    lines += ["", "True rim centre: the centre of the ellipse through the as-built rim projected into the as-built "
              "camera (what a perfect detector finds); the as-built axis point, the image of the rim plane's point "
              "on the mirror axis, differs from it by the perspective of the tilted circle.", ""]
    rc = sens.get("relative_error_percent_centred")
    if rc:
        lines += ["Geometry only, centred (`scripts/ozawa_nominal_sensitivity.py`: the nominal back-projection about "
                  "the as-built rim's image centre, i.e. a perfect detector; signed relative error, %):", "",
                  "| source | " + " | ".join(f"{d:g} m" for d in sens["distances_m"]) + " |",
                  "|---|" + "---|" * len(sens["distances_m"])]
        for name, v in rc.items():
            lines.append(f"| {name} | " + " | ".join(f"{e:+.2f}" for e in v) + " |")
        signed = ", ".join(f"{100 * res['nominal-centred'][k]['mean_error_m'] / res['nominal-centred'][k]['actual_m']:+.2f}"
                           for k in keys)
        seeds = {n.rsplit(" ", 1)[1]: max(abs(e) for e in v) for n, v in rc.items() if n.startswith("assembly only, assembly seed")}
        lines += ["", f"Rendered `nominal-centred`, signed mean error per distance (%): {signed}; the geometry-only "
                  f"prediction for the same seeds with a perfect detector: "
                  + ", ".join(f"{e:+.2f}" for e in rc["scene default (form error + assembly)"]) + ".  The truth geometry's "
                  f"own error on these images (matching and sampling alone) reaches {summary['truth']['max_relative_error_pct']:.2f} %.  "
                  "Centring absorbs the image shift of the camera rotation almost entirely; what stays is what "
                  "moves the viewpoint rather than the image: the mirror tilt and the pinhole's offset from the outer "
                  "focus (non-central), and the axial error.  Over other assembly seeds (geometry only, centred) the worst "
                  "error at 1-5 m is " + ", ".join(f"{v:.1f} % (seed {k})" for k, v in seeds.items())
                  + ": seed 1, the scene's, is a favourable draw for the centred method, as it was an unfavourable one "
                  "for the nominal.", ""]
        lines.append("")
    return {"redo": doc["redo"], "repeats": reps, "summary": summary, "image_centre": cen,
            "nominal_centred_inside_expected_range": inside}, lines


def main(folder: str) -> None:
    root = Path(folder)
    doc = json.loads((root / "ozawa-table2" / "distance.json").read_text())
    sens = json.loads((root / "ozawa-nominal-sensitivity.json").read_text())
    res, paper = doc["results"], doc["ozawa_table2"]
    keys = [f"{d:g}" for d in doc["settings"]["distances_m"]]
    summary = {}
    for g in ("nominal", "truth"):
        summary[g] = {"max_relative_error_pct": max(res[g][k]["relative_error_pct"] for k in keys),
                      "relative_error_pct": {k: res[g][k]["relative_error_pct"] for k in keys},
                      "measured_m": {k: res[g][k]["measured_m"] for k in keys},
                      "n": {k: res[g][k]["n"] for k in keys}}
    worst = summary["nominal"]["max_relative_error_pct"]
    inside = TARGET_PCT[0] <= worst <= TARGET_PCT[1]
    lines = ["# Ozawa et al. Table 2 with the rig's manufacturing and assembly defaults", "",
             f"Run: `{doc['redo']}` (folder `ozawa-table2/`; {doc['settings']['repeats']} repeats per distance, full "
             "resolution, sensor noise on).  " + _render_settings(root / "ozawa-table2" / "scene.json")
             + "  Rig defaults (`scenes/ozawa2023-vertical.toml`): both mirrors "
             "`commercial-moulded` (2 um RMS low-order form error, seed 1; `cad/deformations/commercial-moulded.toml`), "
             "assembly tolerances of bought sensors on a frame (1 sigma: mirror tilt 1 mrad, decentre 0.05 mm, axial "
             "0.05 mm, camera offset 0.1 mm, camera rotation 1 mrad; seed 1).  Values and their sources or assumptions "
             "are in those files' `[provenance]`; none was tuned to this table.", "",
             "`nominal`: Ozawa's own method (central closed-form expansion of the nominal geometry, distance by the "
             "formula); `truth`: the as-built rig's model expansion (what a perfect calibration would give).", "",
             "| actual (m) | Ozawa measured (m) | Ozawa RE (%) | nominal measured (m) | nominal RE (%) | truth measured (m) | truth RE (%) |",
             "|---|---|---|---|---|---|---|"]
    for k in keys:
        pm, _mae, pr = paper[k]   # Ozawa et al. Table 2: measured (m), mean absolute error (m), relative error (%)
        n, t = res["nominal"][k], res["truth"][k]
        lines.append(f"| {float(k):.2f} | {pm:.2f} | {pr:.1f} | {n['measured_m']:.3f} ({n['n']} of {doc['settings']['repeats']}) | "
                     f"{n['relative_error_pct']:.2f} | {t['measured_m']:.3f} | {t['relative_error_pct']:.2f} |")
    lines += ["", f"Max relative error at 1-5 m: nominal **{worst:.2f} %**, truth {summary['truth']['max_relative_error_pct']:.2f} %; "
              f"Ozawa et al. 2.6 %.  The nominal figure is {'inside' if inside else 'outside'} the "
              f"{TARGET_PCT[0]}-{TARGET_PCT[1]} % the issue expected.", "",
              "## Why (geometry only: `scripts/ozawa_nominal_sensitivity.py`, `ozawa-nominal-sensitivity.json`)", "",
              "The target centre projected through the as-built rig and back through the nominal one, distance from the "
              "two elevations; each error source alone (signed relative error, %):", "",
              "| source | " + " | ".join(f"{d:g} m" for d in sens["distances_m"]) + " |",
              "|---|" + "---|" * len(sens["distances_m"])]
    for name, v in sens["relative_error_percent"].items():
        lines.append(f"| {name} | " + " | ".join(f"{e:+.2f}" for e in v) + " |")
    lines += ["",
              "The rendered nominal errors follow the geometric prediction of the same seeds (the SGM median of the "
              "target region against its centre).  The 2 um form error moves the distance by at most 0.5 %; the "
              "assembly errors decide it: the central expansion assumes the pinhole exactly at the outer focus and "
              "the lens axis on the mirror axis, and a 1 mrad camera rotation alone (5 px of image shift at f = 5000 px) "
              "gives up to 18 % at 5 m, a 0.1 mm pinhole offset 13 %, a 1 mrad mirror tilt 10 %.  The errors grow "
              "with distance like a constant disparity offset (several px).  Over other assembly seeds the worst "
              "error at 1-5 m ranges from about 3 % to 22 %: seed 1 is one of the unlucky draws.  Ozawa et al. do "
              "not describe their alignment; a real set-up is adjusted until the mirror's image is centred (and its "
              "centre found in the image for the expansion), which removes most of the camera rotation and offset "
              "that mirrorlab's nominal expansion, which uses the nominal intrinsics and poses, cannot see.  "
              "The `nominal-centred` geometry below models the second part (the centre found in the image); "
              "mirrorlab models neither the mechanical adjustment nor a per-sensor error of the frame (both parts "
              "of one sensor moving together).", ""]
    centred = None
    cfile = root / "ozawa-table2-centred" / "distance.json"
    if cfile.exists():
        centred, more = centred_section(json.loads(cfile.read_text()), sens, cfile.parent / "scene.json")
        lines += more
    (root / "ozawa-table2.md").write_text("\n".join(lines))
    out = {"what": "Ozawa et al. Table 2 with the ozawa2023-vertical defaults (commercial-moulded, bought-sensor assembly)",
           "redo": doc["redo"], "settings": doc["settings"], "ozawa_table2": paper, "summary": summary,
           "max_relative_error_pct": {"nominal": worst, "truth": summary["truth"]["max_relative_error_pct"], "ozawa": 2.6},
           "expected_range_pct": list(TARGET_PCT), "nominal_inside_expected_range": inside,
           "sensitivity": sens, "centred": centred}
    (root / "ozawa-table2.json").write_text(json.dumps(out, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1])
