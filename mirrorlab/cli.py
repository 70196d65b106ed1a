"""``mirrorlab`` command line: a thin shell over the library.

Bad input (a design or spec file with a wrong field, an unknown preset) ends
with ``error: FILE: FIELD: message`` on stderr and exit status 2; nothing
already written is removed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from .errors import InputError


def _fail(e: Exception) -> None:
    click.echo(f"error: {e}", err=True)
    sys.exit(2)


class _Group(click.Group):
    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except InputError as e:
            _fail(e)


def _parse_grid(value: str | None, name: str) -> tuple[int, int] | None:
    if value is None:
        return None
    try:
        a, b = (int(x) for x in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected NRxNPHI such as 256x1024, got {value!r}", param_hint=name) from None
    if a < 2 or b < 3:
        raise click.BadParameter("need at least 2 radii and 3 angles", param_hint=name)
    return a, b


@click.group(cls=_Group)
@click.version_option(package_name="mirrorlab")
def main() -> None:
    """mirrorlab: design, make, render and calibrate catadioptric stereo mirrors (mm, rad)."""


# ----------------------------------------------------------------------------- cad
@main.group(cls=_Group)
def cad() -> None:
    """Mirror designs: presets and STEP/STL export."""


@cad.command("list")
@click.option("--provenance/--no-provenance", default=True, help="Print where each value comes from.")
def cad_list(provenance: bool) -> None:
    """Print the preset designs (design files in cad/) with their key values."""
    from .design import cad_dir, load_design, preset_names

    click.echo(f"presets in {cad_dir()}:")
    for name in preset_names():
        d = load_design(name)
        p = d.profile
        rim = (f"rim {p.aperture_radius:g}-{p.rim_junction_radius:g} mm (inner slope {p.rim_inner_slope:g})"
               if p.has_rim else "no rim")
        click.echo(f"\n{name}: {d.description}")
        click.echo(f"  a = {p.a:g} mm, b = {p.b:g} mm, c = {p.c:.1f} mm, r0 = {p.r0:g} mm, "
                   f"diameter {2 * p.outer_radius:g} mm, aperture radius {p.aperture_radius:g} mm, {rim}")
        click.echo(f"  viewpoint z = {d.viewpoint_z:.1f} mm, body depth {d.body.depth:g} mm, "
                   f"flange radius {d.body.flange_radius:g} mm, {d.body.bolt_count} bolt holes"
                   + (f", camera pocket {d.body.pocket_width:g} x {d.body.pocket_height:g} x {d.body.pocket_depth:g} mm"
                      if d.body.has_pocket else ""))
        if provenance:
            for k, v in d.provenance.items():
                click.echo(f"    {k}: {v}")


def _deformation(design, seed: int, spec_file: str | None, overrides: dict[str, Any] | None = None):
    """``spec_file``: a spec TOML or a manufacturing class name (``cad/deformations/``); None: the default
    class (``objet-sanded``)."""
    from .deform import Deformation, load_deformation_spec, manufacturing_class_path, manufacturing_classes
    from .errors import DeformationError

    from .deform.manufacturing import DEFAULT_CLASS

    spec_file = DEFAULT_CLASS if spec_file is None else spec_file
    if spec_file is not None:
        path = manufacturing_class_path(spec_file)
        if path is None:
            raise DeformationError(f"no spec file or manufacturing class of that name (classes: "
                                   f"{', '.join(manufacturing_classes())})", source=spec_file)
        spec_file = str(path)
    return Deformation(design, load_deformation_spec(spec_file, seed, **(overrides or {})))


@cad.command("validate")
@click.argument("design")
def cad_validate(design: str) -> None:
    """Only validate DESIGN (preset name or file): its shape and body checks, in well under a second, without
    building the CAD solid.  Exit 0 and the body's clearances when valid; an error naming the field otherwise."""
    from .design import load_design

    d = load_design(design)          # the design's own checks (mirrorlab/design/mirror.py) raise naming the field
    cl = {k: v for k, v in d.wall_clearances().items() if v != float("inf")}
    click.echo(f"{d.name}: valid; outer radius {d.profile.outer_radius:g} mm, viewpoint z {d.viewpoint_z:.3f} mm, "
               f"body.min_wall {d.body.min_wall:g} mm; clearances (mm): "
               + ", ".join(f"{k} {v:.3f}" for k, v in cl.items()))


@main.group(cls=_Group)
def design() -> None:
    """The design loop: a rig's figures of merit."""


def _floats(value: str, name: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in value.split(",") if v.strip())
    except ValueError:
        raise InputError(f"expected comma-separated numbers, got {value!r}", field=name) from None


@design.command("metrics")
@click.argument("target")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False), help="Write the metrics as JSON.")
@click.option("--plots", "plots_dir", default=None, type=click.Path(file_okay=False),
              help="Write coverage, depth and angular-resolution plots into this folder.")
@click.option("--printability", is_flag=True, help="Also export each mirror's STL and check it for printing (cadquery, ~5 s each).")
@click.option("--distances", default="500,1000,2000", show_default=True, help="Distances (mm) for the overlap heights.")
@click.option("--ranges", default="250,500,1000,2000,4000", show_default=True, help="Ranges (mm) for depth resolution.")
@click.option("--noise-px", default=None, type=float, help="Pixel noise of the depth sigma (default: the scene's detector noise).")
@click.option("--plan-boards", default=None, type=int,
              help="Add the calibration planner's predicted test reprojection sigma for this many boards (seconds more).")
@click.option("--density", default=1.18, show_default=True, type=float, help="Material density (g/cm^3) for the mass.")
@click.option("--layer-height", default=0.2, show_default=True, type=float, help="Layer height (mm): print time and cusp map.")
@click.option("--nozzle", default=0.4, show_default=True, type=float, help="Nozzle width (mm): walls must be >= 2x.")
@click.option("--speed", default=40.0, show_default=True, type=float, help="Print speed (mm/s) for the print-time estimate.")
def design_metrics_cmd(target, json_path, plots_dir, printability, distances, ranges, noise_px, plan_boards, density,
                       layer_height, nozzle, speed) -> None:
    """Figures of merit of TARGET (a scene, or a design alone with a camera at its viewpoint): stereo bands with
    occlusion, common band, overlap, blind zone, depth and angular resolution, image fill, defocus, the monocular
    rim view, mass and print time; refused rigs (blocked views, colliding solids, a wrong baseline) exit 3."""
    from .serialize import write_json_atomic
    from .sweep.metrics import MakeSettings, design_metrics, metrics_lines, metrics_target
    from .sweep.plots import metrics_plots

    make = MakeSettings(density_g_cm3=density, layer_height_mm=layer_height, nozzle_mm=nozzle, speed_mm_s=speed,
                        line_width_mm=1.125 * nozzle)
    m = design_metrics(metrics_target(target), _floats(distances, "--distances"), _floats(ranges, "--ranges"),
                       noise_px=noise_px, make=make, printability=printability, plan_boards=plan_boards)
    for line in metrics_lines(m):
        click.echo(line)
    if json_path:
        write_json_atomic(json_path, m.to_dict())
        click.echo(f"wrote {json_path}")
    if plots_dir:
        for f in metrics_plots(m, plots_dir):
            click.echo(f"wrote {f}")
    if not m.check["ok"]:
        sys.exit(3)


@main.command("sweep")
@click.argument("spec_file", type=click.Path(exists=True, dir_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder (rerun: cached variants skipped).")
@click.option("--scheduler", default="local", show_default=True, help="'local' (a Dask LocalCluster) or a scheduler address.")
@click.option("--workers", default=2, show_default=True, type=int, help="Worker processes of the local cluster.")
@click.option("--memory-limit", default="4GiB", show_default=True, help="Memory limit per local worker.")
@click.option("--limit", default=None, type=int, help="Only the first N variants (or trials): a quick try of a spec.")
def sweep_cmd(spec_file, out_dir, scheduler, workers, memory_limit, limit) -> None:
    """Evaluate every variant of SPEC_FILE (a grid or list of design and scene fields, or an [optimise] study) at
    its level (metrics, plan, render) on Dask; one row per variant in OUT/results.csv and .parquet, plots, and
    every variant's run directory.  Exit 0 even when variants failed (they are rows with their reasons)."""
    from .sweep.run import run_sweep

    doc = run_sweep(spec_file, out_dir, scheduler=scheduler, workers=workers, memory_limit=memory_limit, echo=click.echo,
                    limit=limit)
    c = doc["counts"]
    click.echo(f"{doc['name']}: {doc['variants']} variants in {doc['seconds']:.1f} s: {c.get('ok', 0)} ok, "
               f"{c.get('failed', 0)} failed, {c.get('error', 0)} errors; {c.get('cached', 0)} cached, {c.get('ran', 0)} ran; "
               f"{out_dir}/results.csv")


@cad.command("export")
@click.argument("design")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--tolerance", default=0.002, show_default=True, type=float, help="Tessellation linear deflection (mm).")
@click.option("--angular-tolerance", default=0.1, show_default=True, type=float, help="Tessellation angular deflection (rad).")
@click.option("--density", default=None, type=float, help="Material density for the mass (g/cm^3); default 1.18 (VeroWhitePlus).")
@click.option("--deform", "deform_seed", default=None, type=int, help="Also write the as-made surface of this deformation seed.")
@click.option("--deform-spec", default=None, type=click.Path(dir_okay=False), help="Deformation spec TOML or manufacturing class name (default: objet-sanded).")
@click.option("--mesh", "mesh_res", default="256x1024", show_default=True, help="Surface mesh grid NRxNPHI for --deform.")
def cad_export(design: str, out_dir: str, tolerance: float, angular_tolerance: float, density: float | None,
               deform_seed: int | None, deform_spec: str | None, mesh_res: str) -> None:
    """Write OUT/<name>.step, binary OUT/<name>.stl and OUT/<name>.json for DESIGN (preset name or file)."""
    from .cad import DEFAULT_DENSITY_G_CM3, export_design
    from .cad.export import export_summary_lines
    from .design import load_design

    d = load_design(design)
    res = _parse_grid(mesh_res, "--mesh")
    deformation = _deformation(d, deform_seed, deform_spec) if deform_seed is not None else None
    s = export_design(d, out_dir, tolerance, angular_tolerance, density or DEFAULT_DENSITY_G_CM3,
                      progress=lambda m: click.echo(f"  {m}", err=True))
    for line in export_summary_lines(s, tolerance):
        click.echo(line)
    if deformation is not None:
        from .deform.products import write_deformation_products

        click.echo(f"  writing the as-made surface of deformation seed {deform_seed}", err=True)
        ds = write_deformation_products(deformation, out_dir, mesh_resolution=res)
        _echo_deformation(ds)
    click.echo(f"wrote {Path(out_dir) / d.name}.{{step,stl,json}}")


def _echo_deformation(ds: dict[str, Any]) -> None:
    from .deform.products import deformation_summary

    line, warnings = deformation_summary(ds)
    click.echo(line)
    for w in warnings:
        click.echo(f"  warning: {w}", err=True)


# ----------------------------------------------------------------------------- deform
@main.command()
@click.argument("design")
@click.option("--seed", required=True, type=int, help="Deformation seed (same seed, same surface).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--spec", "spec_file", default=None, type=click.Path(dir_okay=False),
              help="Deformation spec TOML or manufacturing class name (cad/deformations/; default: objet-sanded).")
@click.option("--layer-height", default=None, type=float, help="Print layer height (mm).")
@click.option("--amplitude", default=None, type=float, help="Sanding asymmetry amplitude (mm).")
@click.option("--smoothing", default=None, type=float, help="Sanding smoothing width (mm).")
@click.option("--grid", default=None, help="Ground-truth grid NRxNPHI.")
@click.option("--mesh", "mesh_res", default="256x1024", show_default=True, help="Render mesh grid NRxNPHI.")
def deform(design: str, seed: int, out_dir: str, spec_file: str | None, layer_height: float | None,
           amplitude: float | None, smoothing: float | None, grid: str | None, mesh_res: str) -> None:
    """Make the seeded as-manufactured surface of DESIGN: height field (EXR), mesh, deviation plot."""
    from .deform.products import write_deformation_products
    from .design import load_design

    d = load_design(design)
    g = _parse_grid(grid, "--grid")
    ov = {"printing.layer_height": layer_height, "sanding.amplitude": amplitude, "sanding.smoothing": smoothing,
          "grid.n_r": g[0] if g else None, "grid.n_phi": g[1] if g else None}
    ds = write_deformation_products(_deformation(d, seed, spec_file, ov), out_dir, mesh_resolution=_parse_grid(mesh_res, "--mesh"))
    _echo_deformation(ds)


# ----------------------------------------------------------------------------- demo
@main.command()
@click.option("--out", "out_dir", default="runs/demo", show_default=True, type=click.Path(file_okay=False))
@click.option("--design", default="jud2014-bottom", show_default=True, help="Preset name or design file.")
@click.option("--seed", default=1, show_default=True, type=int, help="Deformation seed.")
def demo(out_dir: str, design: str, seed: int) -> None:
    """End to end at small size: design, CAD export, deformation, render, calibrate, score, depth (runs/demo)."""
    from .pipeline import run_demo

    summary = run_demo(out_dir, design, seed, echo=lambda m: click.echo(m, err=True))
    click.echo(json.dumps(summary["headline"], indent=2))
    click.echo(f"run directory: {out_dir} (redo with: {summary['redo']})")


# ----------------------------------------------------------------------------- render
class _RenderGroup(_Group):
    """``render dataset|check|pinhole``; ``render --scene ...`` (every redo command written before the
    subcommands) is ``render dataset --scene ...``, ``render --check DIR`` is ``render check DIR`` and
    ``render --pinhole CAMERA ...`` is ``render pinhole CAMERA ...``."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = [y for x in args for y in (x.split("=", 1) if x.startswith(("--check=", "--pinhole=")) else [x])]
            if "--check" in args:
                i = args.index("--check")
                args = ["check", *args[i + 1:i + 2], *args[:i], *args[i + 2:]]
            elif "--pinhole" in args:
                i = args.index("--pinhole")
                args = ["pinhole", *args[i + 1:i + 2], *args[:i], *args[i + 2:]]
            else:
                args = ["dataset", *args]
        return super().parse_args(ctx, args)


@main.group(cls=_RenderGroup)
def render() -> None:
    """Render datasets: rig datasets (dataset), their fidelity check (check), pinhole intrinsics sets (pinhole)."""


@render.command("dataset")
@click.option("--scene", "scene", required=True, help="Scene file or name in scenes/ (jud2014-compact, ozawa2023-vertical).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Dataset folder.")
@click.option("--pairs", default=None, type=int, help="Frames (board poses) to render; default: the scene's.")
@click.option("--scale", default=1.0, show_default=True, type=float, help="Resolution factor (intrinsics follow).")
@click.option("--spp", default=None, type=int, help="Samples per pixel (stratified: rounded to a power of 4).")
@click.option("--seed", default=None, type=int, help="Board-pose and render seed; default: the scene's.")
@click.option("--deform-seed", default=None, type=int, help="Deformation seed; default: the scene's.")
@click.option("--deform/--no-deform", default=None, help="Mirrors with the seeded deformation (default: the scene's).")
@click.option("--assembly/--no-assembly", default=None, help="Seeded assembly errors (default: the scene's).")
@click.option("--variant", default=None, type=click.Choice(["auto", "llvm", "scalar", "cuda"]))
@click.option("--maps/--no-maps", default=None, help="Depth/region maps in the EXR (default: the scene's).")
@click.option("--placement", default=None, help="A named board placement of the scene's [world.placements] (e.g. jud2014).")
def render_dataset_cmd(scene, out_dir, pairs, scale, spp, seed, deform_seed, deform, assembly, variant, maps, placement) -> None:
    """Render a rig dataset: images, EXR depth/region maps, ground-truth corners and surfaces."""
    from .render.dataset import render_dataset

    m = render_dataset(scene, out_dir, pairs=pairs, scale=scale, spp=spp, seed=seed, deform_seed=deform_seed,
                       deform=deform, assembly=assembly, variant=variant, maps=maps, placement=placement,
                       echo=lambda msg: click.echo(msg, err=True))
    t = m.timing_s
    click.echo(f"{len(m.frames)} frames, {t['rendered_views']} views rendered, {t['skipped_views']} already done; "
               f"{t['total']:.1f} s; manifest: {Path(out_dir) / 'manifest.json'}")


@render.command("check")
@click.argument("check_dir", type=click.Path(file_okay=False, exists=True))
def render_check_cmd(check_dir) -> None:
    """Compare the corners in the images of dataset CHECK_DIR with its ground truth (writes check.json)."""
    from .render.check import check_dataset

    r = check_dataset(check_dir)
    if not r.overall.n:
        click.echo("no corners could be measured", err=True)
        sys.exit(1)
    for line in r.summary_lines():
        click.echo(line)
    click.echo(f"wrote {Path(check_dir) / 'check.json'}")
    sys.exit(0 if r.passed else 1)


@render.command("pinhole")
@click.argument("camera")
@click.option("--scene", "scene", required=True, help="Scene file or name whose camera CAMERA to render alone.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Dataset folder.")
@click.option("--views", default=12, show_default=True, type=int, help="Number of images.")
@click.option("--scale", default=1.0, show_default=True, type=float, help="Resolution factor (intrinsics follow).")
@click.option("--spp", default=None, type=int, help="Samples per pixel (stratified: rounded to a power of 4).")
@click.option("--seed", default=0, show_default=True, type=int, help="Board-pose and render seed.")
def render_pinhole_cmd(camera, scene, out_dir, views, scale, spp, seed) -> None:
    """Render pinhole calibration images of rig camera CAMERA alone (no mirror), for its intrinsics."""
    from .render.pinhole import render_pinhole_dataset

    m = render_pinhole_dataset(scene, camera, out_dir, views=views, scale=scale, spp=spp, seed=seed,
                               echo=lambda msg: click.echo(msg, err=True))
    click.echo(f"{len(m.frames)} pinhole views of camera {camera}; manifest: {Path(out_dir) / 'manifest.json'}")


@main.group(cls=_Group)
def scene() -> None:
    """Scene files: list them, or describe what a rig's cameras see."""


@scene.command("list")
def scene_list() -> None:
    """Scene files in scenes/."""
    from .scene import load_scene, scene_names

    for n in scene_names():
        click.echo(f"{n}: {load_scene(n).description}")


@scene.command("describe")
@click.argument("scene_ref")
@click.option("--distance", default=1000.0, show_default=True, type=float, help="Distance from the rig axis (mm) for the overlap.")
@click.option("--deform/--no-deform", default=False, show_default=True, help="Use the as-built (deformed) surfaces.")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False), help="Also write the figures as JSON.")
def scene_describe(scene_ref: str, distance: float, deform: bool, json_path: str | None) -> None:
    """Mirror size in each image, stereo elevation bands, and the stereo overlap at a distance."""
    from .scene import load_scene
    from .scene.describe import describe_lines, describe_rig
    from .scene.realise import realise
    from .serialize import write_json_atomic

    from .scene.rigcheck import check_rig_geometry

    rr = realise(load_scene(scene_ref), deform=deform)
    d = describe_rig(rr, distance_mm=distance)
    for line in describe_lines(d, distance):
        click.echo(line)
    c = check_rig_geometry(rr)            # what render, design metrics and sweep refuse (occlusion included)
    click.echo(f"rig check: {'passed' if c.ok else 'REFUSED'} ({len(c.problems)} problems, {len(c.warnings)} warnings; "
               f"occlusion, collisions and the baseline: mirrorlab design metrics for the figures with occlusion)")
    for p in c.problems:
        click.echo(f"  problem {p.field}: {p.message}")
    if json_path:
        write_json_atomic(json_path, {"schema": "mirrorlab.scene-describe/1", "scene": scene_ref, "deform": deform, **d,
                                      "rig_check": c.to_dict()})
        click.echo(f"wrote {json_path}")


# ----------------------------------------------------------------------------- report
@scene.command("lens")
@click.argument("scene_ref")
@click.option("--f-number", "f_numbers", default=None, help="Comma-separated f-numbers to compare (default: each camera's).")
def scene_lens(scene_ref: str, f_numbers: str | None) -> None:
    """Each camera's lens: default focus (the minimax of the blur over the stereo band) and the blur it leaves."""
    from .scene.realise import band_distances_mm, focus_choice
    from .scene.scene import load_scene

    sc = load_scene(scene_ref)
    d = band_distances_mm(sc)
    click.echo(f"{sc.name}: stereo band {sc.stereo.panorama_elevation_deg[0]:g} .. {sc.stereo.panorama_elevation_deg[1]:g} deg, "
               f"distances {d[0]:.0f} .. {d[-1]:.0f} mm (full resolution)")
    for cm in sc.rig.cameras:
        ns = [float(v) for v in f_numbers.split(",")] if f_numbers else ([cm.f_number] if cm.f_number else [])
        if not ns:
            click.echo(f"  {cm.name}: pinhole (no f_number)")
        for n in ns:
            fc = focus_choice(sc, cm.name, n)
            given = f", scene focus {cm.focus_distance_mm:g} mm" if cm.focus_distance_mm is not None else ""
            click.echo(f"  {cm.name}: f/{n:g}: default focus {fc.focus_distance_mm:.1f} mm{given}; blur over the band "
                       f"median {fc.median_blur_px:.2f} px, worst {fc.worst_blur_px:.2f} px; virtual images at "
                       f"{fc.in_focus_range_mm[0]:.1f} .. {fc.in_focus_range_mm[1]:.1f} mm")


@main.group(cls=_Group)
def report() -> None:
    """Regenerate the reference tables and plots committed under results/."""


@report.command("foundation")
@click.option("--out", "out_dir", default="results/foundation", show_default=True, type=click.Path(file_okay=False))
def report_foundation(out_dir: str) -> None:
    """CAD export accuracy, default deformations, polynomial capacity (results/foundation)."""
    from .reports.foundation import foundation_report

    foundation_report(out_dir, echo=lambda m: click.echo(f"  {m}", err=True))
    click.echo(f"wrote {out_dir}/cad_export.md, deformation.md, poly_capacity.md, foundation.json and deviation maps")


@report.command("uncertainty")
@click.option("--out", "out_dir", default="results/calibration", show_default=True, type=click.Path(file_okay=False))
@click.option("--seeds", default=20, show_default=True, type=int, help="Synthetic seeds of the validation.")
def report_uncertainty(out_dir: str, seeds: int) -> None:
    """Predicted uncertainty against the truth over seeds, and the planner's protocols (results/calibration/uncertainty.*)."""
    from .reports.uncertainty import uncertainty_report

    p = uncertainty_report(out_dir, seeds=seeds, echo=lambda m: click.echo(m, err=True))
    click.echo(f"wrote {p} and uncertainty.json")


@report.command("uncertainty-rendered")
@click.option("--out", "out_dir", default="results/calibration", show_default=True, type=click.Path(file_okay=False))
@click.option("--scene", default="ozawa2023-vertical", show_default=True)
@click.option("--seeds", default=5, show_default=True, type=int, help="As-built rigs (assembly and manufacturing seeds 1..N).")
@click.option("--pairs", default=12, show_default=True, type=int, help="Training pairs per seed.")
@click.option("--test-pairs", default=6, show_default=True, type=int, help="Test pairs per seed.")
@click.option("--scale", default=0.5, show_default=True, type=float, help="Resolution factor of the renders.")
@click.option("--model", default="hyperbola:1", show_default=True)
@click.option("--work", "work_dir", default="runs/seeds", show_default=True, type=click.Path(file_okay=False),
              help="Where the datasets and calibrations are kept (rendered if missing).")
def report_uncertainty_rendered(out_dir, scene, seeds, pairs, test_pairs, scale, model, work_dir) -> None:
    """The calibration's predicted uncertainty against the truth over rendered seeds (uncertainty-rendered.*)."""
    from .reports.uncertainty_rendered import uncertainty_rendered_report

    p = uncertainty_rendered_report(out_dir, scene, seeds, pairs, test_pairs, scale, model, work_dir,
                                    echo=lambda m: click.echo(m, err=True))
    click.echo(f"wrote {p} and uncertainty-rendered.json")


@report.command("targets")
@click.option("--out", "out_dir", default="results/calibration", show_default=True, type=click.Path(file_okay=False))
@click.option("--work", "work_dir", default="runs/protocol", show_default=True, type=click.Path(file_okay=False),
              help="Where the protocol's datasets and calibrations are kept (rendered if missing).")
@click.option("--models", default="spline:8,16;spline:8,32;spline:8,64;spline:8,64@noise;hyperbola:4", show_default=True,
              help="Models, separated by ';' (MODEL@noise: with calibrate --prior-weighting noise).")
@click.option("--jud-test", default="runs/calib-fit2/jud2014-compact-test", show_default=True,
              help="A Jud-protocol test set to score the full-resolution calibrations on as well (skipped if absent).")
@click.option("--replan", is_flag=True, help="Redo only the planner's columns of the existing targets.json (seconds).")
def report_targets(out_dir: str, work_dir: str, models: str, jud_test: str, replan: bool) -> None:
    """The compact rig's default protocol on renders against the calibration targets, beside the planner (targets.*)."""
    from .reports.targets import replan_targets, targets_report

    if replan:
        p = replan_targets(out_dir, echo=lambda m: click.echo(m, err=True))
        click.echo(f"wrote {p} and targets.json (planned columns redone)")
        return
    p = targets_report(out_dir, work_dir, models=tuple(m for m in models.split(";") if m), jud_test=jud_test,
                       echo=lambda m: click.echo(m, err=True))
    click.echo(f"wrote {p} and targets.json")


@report.command("render")
@click.option("--out", "out_dir", default="results/render", show_default=True, type=click.Path(file_okay=False))
@click.option("--work", "work_dir", default="runs/render-report", show_default=True, type=click.Path(file_okay=False),
              help="Where the datasets are rendered (kept; re-running skips finished views).")
@click.option("--pairs", default=2, show_default=True, type=int)
@click.option("--scale", default=1.0, show_default=True, type=float)
def report_render(out_dir: str, work_dir: str, pairs: int, scale: float) -> None:
    """Render fidelity of both seed rigs at full resolution (results/render)."""
    from .reports.render import render_report

    s = render_report(out_dir, work_dir, pairs=pairs, scale=scale, echo=lambda m: click.echo(f"  {m}", err=True))
    for name, r in s["scenes"].items():
        o = r["check"]["overall"]
        verdict = ("pass" if r["check"]["passed"] else "FAIL") if r["kind"] == "geometric" else "no bound"
        click.echo(f"{name}: mean {o['mean_px']:.3f} px, max {o['max_px']:.3f} px ({verdict})")
    click.echo(f"wrote {out_dir}/fidelity.md, fidelity.json and overlays")


@report.command("lens")
@click.option("--scene", default="jud2014-compact", show_default=True)
@click.option("--out", "out_dir", default="results/realism", show_default=True, type=click.Path(file_okay=False))
@click.option("--work", "work_dir", default="runs/realism-lens", show_default=True, type=click.Path(file_okay=False),
              help="Where the datasets are rendered (kept; re-running skips finished views).")
@click.option("--pairs", default=4, show_default=True, type=int)
@click.option("--scale", default=1.0, show_default=True, type=float)
def report_lens(scene: str, out_dir: str, work_dir: str, pairs: int, scale: float) -> None:
    """Corner shift under defocus against f-number and focus, beside the predicted blur (results/realism/lens.*)."""
    from .reports.lens import lens_report

    doc = lens_report(scene, out_dir, work_dir, pairs=pairs, scale=scale, echo=lambda m: click.echo(f"  {m}", err=True))
    for r in doc["rows"]:
        click.echo(f"{r['tag']}: corner error rms {r['rms_px']:.3f} px, p95 {r['p95_px']:.3f} px; "
                   f"predicted blur median {r['blur_median_px']:.2f} px")
    click.echo(f"wrote {out_dir}/lens.md, lens.json, lens.png")


@report.command("realism")
@click.option("--scene", default="jud2014-compact", show_default=True)
@click.option("--out", "out_dir", default="results/realism", show_default=True, type=click.Path(file_okay=False))
@click.option("--work", "work_dir", default="runs/realism-effects", show_default=True, type=click.Path(file_okay=False),
              help="Where the datasets and calibrations go (kept; re-running skips finished views).")
@click.option("--pairs", default=6, show_default=True, type=int, help="Training and test frames per variant.")
@click.option("--scale", default=1.0, show_default=True, type=float)
@click.option("--variants", default=",".join(("ideal", "lens", "rough", "lit", "mosaic", "all")), show_default=True)
@click.option("--model", default=None, help="Calibration model (default: the scene's [stereo] calibration_model).")
def report_realism(scene, out_dir, work_dir, pairs, scale, variants, model) -> None:
    """The effect of lens, rough chrome, lit world and colour mosaic on corners and calibration (results/realism/effects.*)."""
    from .reports.realism import realism_report

    doc = realism_report(scene, out_dir, work_dir, pairs=pairs, scale=scale,
                         variants=tuple(v.strip() for v in variants.split(",") if v.strip()), model=model,
                         echo=lambda m: click.echo(f"  {m}", err=True))
    for r in doc["rows"]:
        click.echo(f"{r['variant']}: corners rms {r['subpix'].get('rms_px')} px; test {r.get('test_px')} px")
    click.echo(f"wrote {out_dir}/effects.md, effects.json")


@report.command("calibration")
@click.option("--out", "out_dir", default="results/calibration", show_default=True, type=click.Path(file_okay=False))
@click.option("--work", "work_dir", default="runs/calib", show_default=True, type=click.Path(file_okay=False),
              help="Where the train/test datasets and per-model calibrations go (kept; rendering resumes).")
@click.option("--scene", default="jud2014-compact", show_default=True)
@click.option("--pairs", default=50, show_default=True, type=int, help="Image pairs in each of the train and test sets.")
@click.option("--models", default=None, help="Comma-free list separated by ';' (default: Jud's models, polyfourier, spline).")
@click.option("--real/--no-real", default=True, show_default=True, help="Also the real image sets (real.md).")
@click.option("--real-only", is_flag=True, help="Only the real image sets.")
@click.option("--scale", default=1.0, show_default=True, type=float,
              help="Resolution factor of the renders (datasets and calibrations named -sSCALE beside full resolution's).")
def report_calibration(out_dir, work_dir, scene, pairs, models, real, real_only, scale) -> None:
    """Jud Table 1 reproduced on renders with surface errors, plus real images (results/calibration)."""
    from .reports.calibration import DEFAULT_MODELS, calibration_report, real_report

    say = lambda m: click.echo(f"  {m}", err=True)  # noqa: E731
    if not real_only:
        ms = tuple(m.strip() for m in models.split(";")) if models else DEFAULT_MODELS
        s = calibration_report(out_dir, work_dir, scene=scene, pairs=pairs, models=ms, echo=say, scale=scale)
        for r in s["rows"]:
            click.echo(f"{r['model']}: test {r.get('test_px')} px, train {r.get('train_px')} px")
    if real or real_only:
        s = real_report(out_dir, echo=say)
        for r in s["rows"]:
            click.echo(f"{r['set']} ({r['corners']}) {r['model']}: rms all "
                       + (f"{r['rms_all_px']:.4f} px ({r['n_all']} corners)" if r["rms_all_px"] is not None else "n/a")
                       + f"; {r['verdict']}")
        for p in s["peer"]:
            click.echo(f"{p['set']} ({p['corners']}) {p['method']}: " + (f"{p['rms_px']:.4f} px ({p['n_points']} corners)"
                                                                        if p["ok"] else p["reason"]))
    click.echo(f"wrote {out_dir}")


@report.command("jud-fit")
@click.option("--out", "out_dir", default="results/realism", show_default=True, type=click.Path(file_okay=False))
@click.option("--work", "work_dir", default="runs/jud-fit", show_default=True, type=click.Path(file_okay=False),
              help="Where the drawn board poses and every evaluated table are kept (a rerun redoes only what is new).")
@click.option("--noise", "noise_px", default=0.03, show_default=True, type=float,
              help="Corner noise (px per coordinate): the calibration's detector on f/2.5 renders.")
@click.option("--sections", default=",".join(("full", "fit", "verify", "sensitivity")), show_default=True,
              help="Which parts to run (comma-separated).")
@click.option("--fit-seeds", default="1,2,3", show_default=True)
@click.option("--verify-seeds", default="4,5,6", show_default=True)
@click.option("--full-seeds", default="1", show_default=True, help="Deformation seeds of the full Table 1.")
@click.option("--sensitivity-seeds", default="1", show_default=True)
@click.option("--seed-pairs", default=50, show_default=True, type=int, help="Pairs of the fit / verification tables.")
@click.option("--sensitivity-pairs", default=15, show_default=True, type=int)
@click.option("--sensitivity-models", default="hyperbola:1;hyperbola:4;poly:6", show_default=True)
@click.option("--sensitivity-params", default="amplitude,radial_variation,corner_harmonic,spectral_slope,radial_modes,spots,spot_size",
              show_default=True)
@click.option("--full-pairs", default=50, show_default=True, type=int)
@click.option("--search", is_flag=True, help="Run the coordinate search from the file's values first (many hours).")
def report_jud_fit(out_dir, work_dir, noise_px, sections, fit_seeds, verify_seeds, full_seeds, sensitivity_seeds, seed_pairs,
                   sensitivity_pairs, sensitivity_models, sensitivity_params, full_pairs, search) -> None:
    """The printed-sanded class against Jud et al. Table 1 and Fig. 10 on synthetic corners (results/realism/jud-table1.*)."""
    from .reports.jud_fit import jud_fit_report

    seeds = lambda v: tuple(int(x) for x in v.split(","))  # noqa: E731
    doc = jud_fit_report(out_dir, work_dir, noise_px=noise_px, fit_seeds=seeds(fit_seeds), verify_seeds=seeds(verify_seeds),
                         seed_pairs=seed_pairs, full_pairs=full_pairs, full_seeds=seeds(full_seeds),
                         sensitivity_seeds=seeds(sensitivity_seeds), sensitivity_pairs=sensitivity_pairs,
                         sensitivity_models=tuple(m.strip() for m in sensitivity_models.split(";")),
                         sensitivity_params=tuple(x.strip() for x in sensitivity_params.split(",")),
                         sections=tuple(x.strip() for x in sections.split(",") if x.strip()), search=search,
                         echo=lambda m: click.echo(f"  {m}", err=True))
    for t in doc.get("targets", []):
        click.echo(f"{'PASS' if t['pass'] else 'FAIL'}: {t['target']}: {t['value']}")
    click.echo(f"wrote {out_dir}/jud-table1.md, jud-table1.json")


@report.command("design")
@click.option("--out", "out_dir", default="results/design", show_default=True, type=click.Path(file_okay=False))
@click.option("--workers", default=2, show_default=True, type=int)
def report_design(out_dir: str, workers: int) -> None:
    """The design loop's results: the seed rigs' figures of merit and the example sweeps (results/design/design.md)."""
    from .reports.design import design_report

    doc = design_report(out_dir, workers=workers, echo=lambda m: click.echo(f"  {m}", err=True))
    for name, s in doc["sweeps"].items():
        click.echo(f"{name}: {s['variants']} variants, {s['counts']}")
    click.echo(f"wrote {out_dir}/design.md, design.json")


@report.command("localisation")
@click.option("--out", "out_dir", default="results/localisation", show_default=True, type=click.Path(file_okay=False))
@click.option("--work", "work_dir", default="runs", show_default=True, type=click.Path(file_okay=False),
              help="Where the experiments run (WORK/localise, track, laser; renders kept and reused).")
@click.option("--calibs", default=None, help="MODEL=CALIB.json;... (default: the compact rig's hyperbola:4 and "
              "spline:8,64 from `report targets` in runs/protocol).")
@click.option("--scale", default=1.0, show_default=True, type=float)
@click.option("--seed", default=0, show_default=True, type=int)
def report_localisation(out_dir: str, work_dir: str, calibs: str | None, scale: float, seed: int) -> None:
    """Jud et al.'s localisation experiments through the compact rig's calibrations and the truth, beside the paper
    (results/localisation/localisation.md)."""
    from .reports.localisation import localisation_report

    cals = None
    if calibs:
        try:
            cals = dict(item.split("=", 1) for item in calibs.split(";") if item.strip())
        except ValueError:
            raise click.BadParameter("expected MODEL=CALIB.json;...", param_hint="--calibs") from None
    doc = localisation_report(out_dir, work_dir, cals, seed=seed, scale=scale, echo=lambda m: click.echo(f"  {m}", err=True))
    for m, d in doc["led"].items():
        b = d["summary"]["bearing_error_rad"]
        click.echo(f"{m}: LED bearing p50 {b['p50']:.4f}, p90 {b['p90']:.4f} rad; tracking gain "
                   f"{doc['track'][m]['position_gain_in_band']:.2f}x; laser max error to 300 mm "
                   f"{doc['laser'][m]['target']['measured_max_mm']} mm")
    click.echo(f"wrote {out_dir}/localisation.md, localisation.json and figures")


@report.command("depth")
@click.option("--out", "out_dir", default="results/depth", show_default=True, type=click.Path(file_okay=False))
@click.option("--work", "work_dir", default="runs/depth", show_default=True, type=click.Path(file_okay=False),
              help="Where the frames are rendered and measured (kept).")
@click.option("--scale", default=1.0, show_default=True, type=float)
def report_depth(out_dir: str, work_dir: str, scale: float) -> None:
    """Dense depth of both rigs against the renderer's ground truth (results/depth/dense.md)."""
    from .reports.depth import depth_report

    s = depth_report(out_dir, work_dir, scale, echo=lambda m: click.echo(f"  {m}", err=True))
    for r in s["rows"]:
        click.echo(f"{r['rig']} {r['geometry']}: matched {r.get('matched_fraction', 0) * 100:.1f} %, median "
                   f"{r.get('median_rel_error_pct')} %, p90 {r.get('p90_rel_error_pct')} %")
    click.echo(f"wrote {out_dir}/dense.md, dense.json and figures")


def _dataset_option(f):
    return click.option("--dataset", "dataset_dir", default=None, type=click.Path(file_okay=False),
                        help="Where the experiment's frames are rendered (kept; a rerun, or another calibration, "
                             "reuses them); default OUT/dataset.")(f)


@main.command("localise-experiment")
@click.option("--scene", "scene_ref", default="jud2014-compact", show_default=True)
@click.option("--calib", required=True, type=click.Path(exists=True, dir_okay=False), help="CALIB.json (mirrorlab calibrate).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@_dataset_option
@click.option("--positions", default=200, show_default=True, type=int, help="Positions along the 0.2-1.6 m spiral.")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--scale", default=1.0, show_default=True, type=float, help="Resolution factor; must be the calibration's.")
def localise_experiment_cmd(scene_ref, calib, out_dir, dataset_dir, positions, seed, scale) -> None:
    """Jud et al.'s LED localisation (Sect. 4, Fig. 11): an LED along a spiral, rendered into a dataset, detected in
    both cameras, triangulated through CALIB.json and through the truth; OUT/localisation.json and localisation.png."""
    from .experiments import led_experiment

    r = led_experiment(scene_ref, calib, out_dir, dataset=dataset_dir, positions=positions, seed=seed, scale=scale,
                       echo=lambda m: click.echo(f"  {m}", err=True))
    for line in r.summary_lines():
        click.echo(line)
    click.echo(f"wrote {out_dir}/localisation.json, localisation.png")


@main.command("laser-experiment")
@click.option("--scene", "scene_ref", default="jud2014-compact", show_default=True)
@click.option("--calib", required=True, type=click.Path(exists=True, dir_okay=False), help="CALIB.json (mirrorlab calibrate).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@_dataset_option
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--scale", default=1.0, show_default=True, type=float, help="Resolution factor; must be the calibration's.")
@click.option("--body-diameter-mm", default=250.0, show_default=True, type=float,
              help="The camera robot's body on the floor (Jud et al.'s acrylic sphere); distances are from its outline.")
@click.option("--max-distance-mm", default=300.0, show_default=True, type=float)
@click.option("--step-mm", default=15.0, show_default=True, type=float, help="Between the rings of test dots.")
def laser_experiment_cmd(scene_ref, calib, out_dir, dataset_dir, seed, scale, body_diameter_mm, max_distance_mm,
                         step_mm) -> None:
    """Jud et al.'s laser dot (Sect. 5, Fig. 14): green and red dots on the floor seen through the inner rim, the rim
    calibrated from a floor target of dots, the dots placed on the floor through it and through the truth;
    OUT/laser.json, laser.png, rim.calib.json."""
    from .experiments import laser_experiment

    r = laser_experiment(scene_ref, calib, out_dir, dataset=dataset_dir, seed=seed, scale=scale,
                         body_diameter_mm=body_diameter_mm, max_distance_mm=max_distance_mm, step_mm=step_mm,
                         echo=lambda m: click.echo(f"  {m}", err=True))
    for line in r.summary_lines():
        click.echo(line)
    click.echo(f"wrote {out_dir}/laser.json, laser.png, rim.calib.json")


@main.command("track")
@click.option("--dataset", "dataset_dir", required=True, type=click.Path(file_okay=False, exists=True),
              help="A rendered dataset of the rig (e.g. the LED experiment's): the truth the fixes are projected through.")
@click.option("--calib", required=True, type=click.Path(exists=True, dir_okay=False), help="CALIB.json (mirrorlab calibrate).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--runs", default=20, show_default=True, type=int, help="Runs of the trajectory (fresh noise) for the consistency check.")
@click.option("--localisation", default=None, type=click.Path(exists=True, dir_okay=False),
              help="A localisation.json (localise-experiment): its LED centroid errors set the fixes' pixel noise.")
@click.option("--odometry-distance-pct", default=2.0, show_default=True, type=float, help="Odometry: 1-sigma distance error, % of each step.")
@click.option("--odometry-heading-deg-per-m", default=1.0, show_default=True, type=float, help="Odometry: heading random walk, deg after 1 m.")
@click.option("--speed-mm-s", default=100.0, show_default=True, type=float)
def track_cmd(dataset_dir, calib, out_dir, seed, runs, localisation, odometry_distance_pct, odometry_heading_deg_per_m,
              speed_mm_s) -> None:
    """Jud et al.'s tracking (Sect. 5, Figs. 12-13): a satellite driving waypoints around the camera robot, odometry at
    40 Hz, position fixes at 5 Hz through CALIB.json, an EKF; OUT/track.json and track.png."""
    from .localise.tracking import odometry_from_options, track_experiment

    r = track_experiment(dataset_dir, calib, out_dir, seed=seed, runs=runs, localisation=localisation,
                         speed_mm_s=speed_mm_s, odometry=odometry_from_options(odometry_distance_pct,
                                                                               odometry_heading_deg_per_m),
                         echo=lambda m: click.echo(f"  {m}", err=True))
    for line in r.summary_lines():
        click.echo(line)
    click.echo(f"wrote {out_dir}/track.json, track.png")


@main.command("calibrate-single")
@click.argument("images_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--pattern", required=True, help="Inner corners COLSxROWS, e.g. 6x7.")
@click.option("--square-mm", required=True, type=float)
@click.option("--corners", default=None, type=click.Path(dir_okay=False, exists=True),
              help="Corners file (image_names, corners_xy, board_xy_mm); without it corners are detected.")
@click.option("--model", required=True, help="hyperbola:N, poly:K, polyfourier:K,M or spline:NR,NPHI.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False))
@click.option("--distance-mm", default=100.0, show_default=True, type=float,
              help="Pinhole-to-vertex distance held fixed (the scale gauge).")
@click.option("--max-rms-px", default=None, type=float,
              help="RMS over the kept corners above which the result is implausible (default 1 px).")
@click.option("--accept-unconverged", is_flag=True,
              help="Exit 0 even when the calibration did not converge or its verdict says implausible (CALIB.json says so).")
def calibrate_single_cmd(images_dir, pattern, square_mm, corners, model, out_path, distance_mm, max_rms_px,
                         accept_unconverged) -> None:
    """Calibrate a real single-mirror catadioptric camera from checkerboard images.

    Exit status 3 when the calibration did not converge or is implausible (CALIB.json is written either
    way, with converged false and the verdict), unless --accept-unconverged; 1 when it failed outright."""
    from .calibrate.single import calibrate_single, single_summary
    from .calibrate.verdict import EXIT_IMPLAUSIBLE

    try:
        cols, rows = (int(v) for v in pattern.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected COLSxROWS such as 6x7, got {pattern!r}", param_hint="--pattern") from None
    doc = calibrate_single(images_dir, (cols, rows), square_mm, model, out_path, corners=corners,
                           distance_mm=distance_mm, echo=lambda m: None, max_rms_px=max_rms_px)
    ok, line = single_summary(doc)
    click.echo(f"{line}; wrote {out_path}", err=not ok)
    if not doc.ok:          # failed outright: no model at all
        sys.exit(1)
    if not ok and not accept_unconverged:
        sys.exit(EXIT_IMPLAUSIBLE)


@main.command("export")
@click.argument("calib", type=click.Path(dir_okay=False, exists=True))
@click.option("--format", "fmt", required=True, type=click.Choice(["ocamcalib", "omnidir", "kalibr", "rays"]),
              help="ocamcalib: calib_results.txt; omnidir: OpenCV omnidir YAML; kalibr: camchain YAML (omni-radtan); "
                   "rays: the exact per-pixel rays (NPZ).")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="File to write (a rig's cameras: OUT.CAMERA.EXT each, one camchain for kalibr); OUT.fit.json beside it.")
@click.option("--camera", default=None, help="Only this camera of a rig.")
@click.option("--accept-unconverged", is_flag=True, help="Export a calibration that did not converge or is implausible.")
def export_cmd(calib, fmt, out_path, camera, accept_unconverged) -> None:
    """Export a calibration (CALIB.json) to a format other tools read, with its fit residual."""
    from .calibrate.export import export_calibration

    for r in export_calibration(calib, fmt, out_path, camera=camera, accept_unconverged=accept_unconverged):
        click.echo(r.line())


# ----------------------------------------------------------------------------- calibrate / score
@main.command()
@click.argument("train_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--model", required=True, help="hyperbola:N, poly:K, polyfourier:K,M or spline:NR,NPHI; auto: chosen by "
              "cross-validation among --candidates (held-out error, then the uncertainty; CALIB.json says why).")
@click.option("--candidates", default=None, help='With --model auto: space-separated models (default: "hyperbola:1 '
              'hyperbola:4 polyfourier:6,4 spline:8,32 spline:8,64"). Each costs (folds + 1) calibrations.')
@click.option("--folds", default=3, show_default=True, type=int, help="With --model auto: cross-validation folds (by frame).")
@click.option("--prior-weighting", default="tolerance", show_default=True, type=click.Choice(["tolerance", "noise"]),
              help="Rig pose prior against the corners: in tolerance units beside px, or Bayes-consistent for the "
                   "scene's detector noise (weaker; measured worse on renders, see results/calibration/uncertainty.md).")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="CALIB.json to write.")
@click.option("--reg", "reg_weight", default=None, type=float, help="Spline smoothness weight (1/mm); default 2 (results/calibration/spline_smoothness.md).")
@click.option("--max-frames", default=None, type=int, help="Use only the first N frames.")
@click.option("--workers", default=2, show_default=True, type=int, help="Processes for corner detection.")
@click.option("--intrinsics", "intrinsics_dirs", multiple=True, type=click.Path(file_okay=False, exists=True),
              help="Pinhole dataset of one camera (mirrorlab render pinhole CAMERA): pre-calibrate its intrinsics "
                   "with OpenCV instead of taking the rig file's. Repeat per camera.")
@click.option("--max-rms-px", default=None, type=float,
              help="RMS over the kept corners above which the result is implausible (default 1 px).")
@click.option("--accept-unconverged", is_flag=True,
              help="Exit 0 even when the calibration did not converge or its verdict says implausible (CALIB.json says so).")
def calibrate(train_dir, model, candidates, folds, prior_weighting, out_path, reg_weight, max_frames, workers,
              intrinsics_dirs, max_rms_px, accept_unconverged) -> None:
    """Calibrate a rendered rig dataset (mirror shapes, rig poses, board poses) from detected corners.

    Exit status 3 when the calibration did not converge or its verdict says implausible (CALIB.json is
    written either way), unless --accept-unconverged; 1 when it failed outright."""
    from .calibrate.dataset import calibrate_dataset
    from .calibrate.run import DEFAULT_REG
    from .calibrate.verdict import EXIT_IMPLAUSIBLE, verdict_line

    if candidates is not None and model != "auto":
        raise click.BadParameter("only with --model auto", param_hint="--candidates")
    r = calibrate_dataset(train_dir, model, out_path, reg_weight=DEFAULT_REG if reg_weight is None else reg_weight,
                          echo=lambda m: click.echo(m, err=True), workers=workers, max_frames=max_frames,
                          intrinsics_dirs=intrinsics_dirs, candidates=candidates, folds=folds,
                          prior_weighting=prior_weighting, max_rms_px=max_rms_px)
    if not r.ok:
        click.echo(f"calibration failed: {r.reason}; wrote {out_path}", err=True)
        sys.exit(1)
    click.echo(f"{r.model}: train reprojection rms {r.train_reprojection_rms_px:.4f} px over {r.n_points} "
               f"corners, {r.n_rejected} rejected; {'solver converged' if r.document.get('solver_converged') else 'solver NOT converged'} "
               f"({r.reason}); solve {r.solve_s:.1f} s, detection {r.detection_s:.1f} s; wrote {out_path}")
    click.echo("verdict: " + verdict_line(r.document.get("plausibility")), err=not r.converged)
    if not r.converged and not accept_unconverged:
        sys.exit(EXIT_IMPLAUSIBLE)


@main.command()
@click.argument("calib", type=click.Path(dir_okay=False, exists=True))
@click.option("--test", "test_dir", required=True, type=click.Path(file_okay=False, exists=True))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="SCORE.json to write.")
@click.option("--max-frames", default=None, type=int)
def score(calib, test_dir, out_path, max_frames) -> None:
    """Score a calibration on an independent test dataset against the ground truth."""
    from .score import score_calibration

    s = score_calibration(calib, test_dir, out_path, echo=lambda m: click.echo(m, err=True), max_frames=max_frames)
    ms = "; ".join(f"{n}: height rms {e.height_rms_um:.2f} um, max {e.height_max_um:.2f} um, normals "
                   f"{e.normal_rms_mrad:.3f} mrad" for n, e in s.mirrors.items())
    tri = s.triangulation_rms_mm
    click.echo(f"{s.model}: test reprojection rms {s.test_reprojection_rms_px:.4f} px; triangulation rms "
               f"{'n/a' if tri is None else f'{tri:.3f} mm'}; {ms}; wrote {out_path}")


@main.command()
@click.argument("scene")
@click.option("--placement", default=None, help="A named placement of the scene's [world.placements] (default: the scene's).")
@click.option("--boards", default=None, type=int, help="Training board poses (default: the scene's pairs).")
@click.option("--test-boards", default=None, type=int, help="Test board poses (default: as many as --boards).")
@click.option("--model", default=None, help="Calibration model (default: the scene's stereo.calibration_model).")
@click.option("--seed", default=None, type=int, help="Board-pose seed (default: the scene's); test boards use seed + 1.")
@click.option("--test-seed", default=None, type=int, help="Test-board seed (default: --seed + 1; the seed a rendered test set was drawn with, to predict its score).")
@click.option("--scale", default=1.0, show_default=True, type=float, help="Resolution factor of the cameras, as render dataset --scale.")
@click.option("--noise-px", default=None, type=float, help="Corner noise per coordinate for every board (default: each "
              "protocol band's measured detector_noise_px at scale 1, else the scene's [calibration] detector_noise_px).")
@click.option("--distance", default=None, help="MIN,MAX board distance (mm), replacing the placement's.")
@click.option("--elevation", "elev", default=None, help="MIN,MAX board elevation (deg), replacing the placement's.")
@click.option("--tilt", default=None, help="YAW,PITCH,ROLL board turn limits (deg), replacing the placement's.")
@click.option("--prior", default="tolerance", show_default=True, type=click.Choice(["tolerance", "bayes", "none"]),
              help="Weighting of the pose prior: in tolerance units beside px, as mirrorlab calibrate does by default "
                   "(tolerance); Bayes-consistent with the detector noise, as calibrate --prior-weighting noise (bayes); or none.")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False), help="Write the prediction (JSON).")
@click.option("--plot", "plot_path", default=None, type=click.Path(dir_okay=False), help="Write the uncertainty plot (PNG).")
def plan(scene, placement, boards, test_boards, model, seed, test_seed, scale, noise_px, distance, elev, tilt, prior,
         json_path, plot_path) -> None:
    """Predict a calibration protocol's uncertainty without rendering (synthetic corners, exact projection)."""
    from .calibrate.plan import plan_calibration
    from .serialize import write_json_atomic

    over = {}
    if distance is not None:
        over["distance_mm"] = _pair(distance, "--distance")
    if elev is not None:
        over["elevation_deg"] = _pair(elev, "--elevation")
    if tilt is not None:
        try:
            over["yaw_deg"], over["pitch_deg"], over["roll_deg"] = (float(v) for v in tilt.split(","))
        except ValueError:
            raise click.BadParameter(f"expected YAW,PITCH,ROLL in degrees, got {tilt!r}", param_hint="--tilt") from None
    r = plan_calibration(scene, placement, boards, test_boards, model, seed, noise_px, over, scale=scale, prior=prior,
                         test_seed=test_seed, echo=lambda m: click.echo(m, err=True))
    if json_path:
        write_json_atomic(json_path, r.to_dict())
    if plot_path:
        from .calibrate.plots import uncertainty_plot

        uncertainty_plot(r.prediction, plot_path, f"plan: {r.scene}, {r.placement}, {r.boards} boards, {r.model}")
    h = r.headline()
    tri = h["triangulation_rms_predicted_mm"]
    ms = "; ".join(f"{n}: height {h[f'{n}.height_rms_predicted_um']:.1f} um (piston {h[f'{n}.piston_predicted_um']:.1f}, "
                   f"shape {h[f'{n}.shape_rms_predicted_um']:.2f}), normals {h[f'{n}.normal_rms_predicted_mrad']:.3f} mrad"
                   for n in r.prediction["mirrors"])
    click.echo(f"{r.model}, {r.boards} boards ({r.placement}): test reprojection {h['test_reprojection_rms_predicted_px']:.3f} px; "
               f"triangulation {'n/a' if tri is None else f'{tri:.2f} mm'}; {ms} (predicted, {r.seconds:.0f} s)")


def _pair(value: str, hint: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected MIN,MAX, got {value!r}", param_hint=hint) from None
    return lo, hi


# ----------------------------------------------------------------------------- stereo
def _elevation(value: str | None) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lo, hi = (float(x) for x in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected MIN,MAX in degrees such as -50,3, got {value!r}", param_hint="--elevation") from None
    return lo, hi


def _pano_options(f):
    f = click.option("--width", default=2048, show_default=True, type=int, help="Panorama width (px).")(f)
    f = click.option("--height", default=None, type=int, help="Panorama height (px); default: square pixels at the horizon.")(f)
    f = click.option("--elevation", default=None, help="MIN,MAX elevation (deg); default: the rig's stereo band.")(f)
    f = click.option("--geometry", default="nominal", show_default=True,
                     help="With a scene as --rig: nominal (CAD) or truth (as rendered: deformed, as assembled).")(f)
    f = click.option("--method", default="auto", show_default=True, type=click.Choice(["auto", "central", "model"]),
                     help="central: exact single-viewpoint hyperboloid; model: reflection solve on the geometry's surface.")(f)
    return f


@main.command()
@click.argument("image", type=click.Path(dir_okay=False, exists=True))
@click.option("--rig", default=None, help="Scene name/file or CALIB.json (default: the dataset holding IMAGE).")
@click.option("--camera", required=True, help="Rig camera that took IMAGE.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False))
@click.option("--radius-mm", default=3000.0, show_default=True, type=float, help="Virtual cylinder of the model expansion.")
@_pano_options
def panorama(image, rig, camera, out_path, radius_mm, width, height, elevation, geometry, method) -> None:
    """Expand IMAGE of CAMERA into a cylindrical panorama (rows linear in tan(elevation))."""
    from .stereo.run import default_spec, panorama_file, panorama_summary, resolve_geometry

    g = resolve_geometry(rig, geometry, near=image)
    spec = default_spec(g, width, height, _elevation(elevation))
    r = panorama_file(image, out_path, g, camera, spec, method, radius_mm)
    click.echo(f"{panorama_summary(r)}; wrote {out_path}")


@main.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--rig", default=None, help="Scene name/file or CALIB.json (default: the dataset holding the frame).")
@click.option("--disparities", default=None, type=int, help="SGBM disparity range (multiple of 16); default from --min-distance.")
@click.option("--min-distance", default=800.0, show_default=True, type=float, help="Nearest distance to match (mm).")
@click.option("--block", default=5, show_default=True, type=int, help="SGBM block size (odd).")
@click.option("--mode", default="3way", show_default=True, type=click.Choice(["3way", "sgbm", "hh", "hh4"]))
@click.option("--distance", "distance_method", default="auto", show_default=True, type=click.Choice(["auto", "formula", "rays"]),
              help="formula: Y = B f / d; rays: triangulate the two pixels' rays (exact for non-central mirrors).")
@_pano_options
def depth(inputs, out_dir, rig, disparities, min_distance, block, mode, distance_method, width, height, elevation,
          geometry, method) -> None:
    """Vertical-disparity depth of one frame: INPUTS is a dataset frame folder, or the upper and lower images."""
    from .stereo.depth import MatcherSettings
    from .stereo.run import default_disparities, default_spec, depth_frame, resolve_geometry

    g = resolve_geometry(rig, geometry, near=inputs[0])
    spec = default_spec(g, width, height, _elevation(elevation))
    if disparities is None:
        disparities = default_disparities(spec, g, min_distance)
    m = MatcherSettings(num_disparities=disparities, block_size=block, mode=mode)
    d = depth_frame(list(inputs), out_dir, g, spec, m, method, distance_method, echo=lambda x: click.echo(f"  {x}", err=True))
    t = d.timing_s
    click.echo(f"{d.expansion} expansion ({d.geometry}), baseline {d.baseline_mm:.1f} mm, "
               f"{width}x{spec.height} px, {disparities} disparities: matched {d.valid_fraction * 100:.1f} % of the "
               f"panorama; {t['total'] * 1000:.0f} ms per frame (expansion {t['expansion'] * 1000:.0f}, SGM "
               f"{t['matching'] * 1000:.0f}, distance {t['distance'] * 1000:.0f})")
    q = d.quality
    if q:
        click.echo(f"against the ground truth: {q.matched_fraction * 100:.1f} % matched, median relative error "
                   f"{q.median_rel_error_pct:.2f} %, p90 {q.p90_rel_error_pct:.2f} %")
    click.echo(f"wrote {out_dir}/depth.png, depth.exr, depth.json")


@main.command("distance-experiment")
@click.option("--scene", default="ozawa2023-vertical", show_default=True)
@click.option("--distances", default="1,2,3,4,5", show_default=True, help="Target distances (m), comma-separated.")
@click.option("--repeats", default=20, show_default=True, type=int)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@_dataset_option
@click.option("--geometry", "geometries", default="nominal,truth", show_default=True,
              help="Comma-separated: nominal, nominal-centred (nominal with the image centres found from the "
                   "mirror's rim in one frame), truth, and/or CALIB.json files; each measures the same images.")
@click.option("--width", default=2048, show_default=True, type=int)
@click.option("--height", default=None, type=int)
@click.option("--elevation", default=None, help="MIN,MAX elevation (deg).")
@click.option("--scale", default=1.0, show_default=True, type=float, help="Resolution factor of the cameras.")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--target-size", default="450x350", show_default=True, help="Target width x height (mm).")
@click.option("--target-height", default=450.0, show_default=True, type=float, help="Target centre above the floor (mm).")
@click.option("--target-feature-mm", default=6.0, show_default=True, type=float, help="Finest texture of the target (mm).")
@click.option("--target-azimuth", default=60.0, show_default=True, type=float,
              help="Azimuth of the target (deg; the Ozawa rig's holder posts stand at 0, 120 and 240 deg).")
@click.option("--jitter", default="10,1,10,3", show_default=True,
              help="Target-pose jitter half-ranges: distance mm, azimuth deg, height mm, yaw deg.")
@click.option("--noise/--no-noise", default=None, help="Sensor noise (default: the scene's).")
@click.option("--deform/--no-deform", default=None, help="Deformed mirrors (default: the scene's).")
@click.option("--assembly/--no-assembly", default=None, help="Assembly errors (default: the scene's).")
def distance_experiment_cmd(scene, distances, repeats, out_dir, dataset_dir, geometries, width, height, elevation, scale, seed,
                            target_size, target_height, target_feature_mm, target_azimuth, jitter, noise, deform,
                            assembly) -> None:
    """Ozawa et al.'s distance experiment: a textured target at each distance, measured REPEATS times."""
    from .experiments import distance_experiment
    from .stereo.experiment import ExperimentSettings, Jitter

    try:
        ds = tuple(float(x) for x in distances.split(","))
        tw, th = (float(x) for x in target_size.lower().split("x"))
        jd, ja, jh, jy = (float(x) for x in jitter.split(","))
    except ValueError:
        raise click.BadParameter("numbers expected (see --help)") from None
    st = ExperimentSettings(distances_m=ds, repeats=repeats, geometries=tuple(g.strip() for g in geometries.split(",")),
                            width=width, height=height, elevation_deg=_elevation(elevation), target_size_mm=(tw, th), target_height_mm=target_height, target_feature_mm=target_feature_mm,
                            target_azimuth_deg=target_azimuth, jitter=Jitter(jd, ja, jh, jy), scale=scale, seed=seed,
                            deform=deform, assembly=assembly, noise=noise)
    r = distance_experiment(scene, out_dir, st, dataset=dataset_dir, echo=lambda m: click.echo(f"  {m}", err=True))
    for line in r.summary_lines():
        click.echo(line)
    click.echo(f"wrote {out_dir}/distance.json, table.md, distance.png")


# ----------------------------------------------------------------------------- doctor
@main.command()
@click.option("--prefer", default="auto", type=click.Choice(["auto", "llvm", "scalar", "cuda"]))
def doctor(prefer: str) -> None:
    """Say which Mitsuba variant and libLLVM rendering will use, and why."""
    from .render.backend import llvm_candidates, select_variant

    click.echo("libLLVM candidates (newest first): " + (", ".join(llvm_candidates()) or "none"))
    choice = select_variant(prefer)
    for p in choice.probes:
        click.echo(f"  probe {p.get('path') or p.get('variant')}: {'ok' if p['ok'] else 'FAILED'} ({p['reason']})"
                   f"{' [cached]' if p.get('cached') else ''}")
    click.echo(f"variant: {choice.variant}" + (f" with {choice.llvm_path}" if choice.llvm_path else ""))
    click.echo(f"reason: {choice.reason}")


if __name__ == "__main__":  # pragma: no cover
    main()
