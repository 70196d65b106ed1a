"""``mirrorlab`` command line: it parses the options, calls the library and prints the result's own summary
(``summary_lines()``); every rule lives in the library.

Commands in pipeline order: design (``cad``, ``design metrics``, ``sweep``), ``deform``, ``scene``, ``render``
(and ``doctor``), ``calibrate`` (``calibrate-single``, ``plan``, ``export``), ``score``, the consumers
(``panorama``, ``depth``, ``distance-experiment``, ``localise-experiment``, ``track``, ``laser-experiment``), and on
top ``report`` and ``demo``.  Bad input (a design or spec file with a wrong field, an unknown preset) ends with
``error: FILE: FIELD: message`` on stderr and exit status 2; nothing already written is removed.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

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


def _say(prefix: str = "  ") -> Callable[[str], None]:
    """Progress messages on stderr."""
    return lambda m: click.echo(f"{prefix}{m}", err=True)


def _print(lines, err: bool = False) -> None:
    for line in lines:
        click.echo(line, err=err)


# ----------------------------------------------------------------------------- option types
class _Numbers(click.ParamType):
    """``a,b,...`` (``count``: exactly that many), or ``AxB`` with ``sep="x"``; floats or ints."""

    def __init__(self, count: int | None = None, sep: str = ",", kind: type = float, what: str = "numbers"):
        self.count, self.sep, self.kind, self.name = count, sep, kind, what

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        text = str(value).lower() if self.sep == "x" else str(value)
        try:
            out = tuple(self.kind(v.strip()) for v in text.split(self.sep) if v.strip())
        except ValueError:
            out = None
        if out is None or (self.count is not None and len(out) != self.count) or not out:
            # the project's own error line (error: --OPTION: message, exit 2), as for every other bad input
            raise InputError(f"expected {self.name}, got {value!r}", field=param.opts[0] if param and param.opts else None)
        return out


FLOATS = _Numbers(what="comma-separated numbers")
MIN_MAX = _Numbers(2, what="MIN,MAX")
GRID = _Numbers(2, "x", int, "NRxNPHI such as 256x1024")
PATTERN = _Numbers(2, "x", int, "COLSxROWS such as 6x7")
SIZE = _Numbers(2, "x", float, "WIDTHxHEIGHT in mm such as 450x350")


@click.group(cls=_Group)
@click.version_option(package_name="mirrorlab")
def main() -> None:
    """mirrorlab: design, make, render and calibrate catadioptric stereo mirrors (mm, rad)."""


# ----------------------------------------------------------------------------- design: cad, metrics, sweep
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
        _print(load_design(name).summary_lines(provenance=provenance))


@cad.command("validate")
@click.argument("design")
def cad_validate(design: str) -> None:
    """Only validate DESIGN (preset name or file): its shape and body checks, in well under a second, without
    building the CAD solid.  Exit 0 and the body's clearances when valid; an error naming the field otherwise."""
    from .design import load_design

    click.echo(load_design(design).validation_line())   # the design's own checks raise naming the field


@cad.command("export")
@click.argument("design")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--tolerance", default=0.002, show_default=True, type=float, help="Tessellation linear deflection (mm).")
@click.option("--angular-tolerance", default=0.1, show_default=True, type=float, help="Tessellation angular deflection (rad).")
@click.option("--density", default=None, type=float, help="Material density for the mass (g/cm^3); default 1.18 (VeroWhitePlus).")
@click.option("--deform", "deform_seed", default=None, type=int, help="Also write the as-made surface of this deformation seed.")
@click.option("--deform-spec", default=None, type=click.Path(dir_okay=False), help="Deformation spec TOML or manufacturing class name (default: objet-sanded).")
@click.option("--mesh", "mesh_res", default="256x1024", show_default=True, type=GRID, help="Surface mesh grid NRxNPHI for --deform.")
def cad_export(design: str, out_dir: str, tolerance: float, angular_tolerance: float, density: float | None,
               deform_seed: int | None, deform_spec: str | None, mesh_res: tuple[int, int]) -> None:
    """Write OUT/<name>.step, binary OUT/<name>.stl and OUT/<name>.json for DESIGN (preset name or file)."""
    from .cad import export_design
    from .deform.manufacturing import deformation_of_class
    from .design import load_design

    d = load_design(design)
    deformation = deformation_of_class(d, deform_seed, deform_spec) if deform_seed is not None else None
    _print(export_design(d, out_dir, tolerance=tolerance, angular_tolerance=angular_tolerance, density_g_cm3=density,
                         progress=_say()).summary_lines())
    if deformation is not None:
        from .deform.products import write_deformation_products

        click.echo(f"  writing the as-made surface of deformation seed {deform_seed}", err=True)
        _deformation_lines(write_deformation_products(deformation, out_dir, mesh_resolution=mesh_res))
    click.echo(f"wrote {Path(out_dir) / d.name}.{{step,stl,json}}")


def _deformation_lines(products) -> None:
    _print(products.summary_lines())
    _print(products.warning_lines(), err=True)


@main.group(cls=_Group)
def design() -> None:
    """The design loop: a rig's figures of merit."""


@design.command("metrics")
@click.argument("target")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False), help="Write the metrics as JSON.")
@click.option("--plots", "plots_dir", default=None, type=click.Path(file_okay=False),
              help="Write coverage, depth and angular-resolution plots into this folder.")
@click.option("--printability", is_flag=True, help="Also export each mirror's STL and check it for printing (cadquery, ~5 s each).")
@click.option("--distances", default="500,1000,2000", show_default=True, type=FLOATS, help="Distances (mm) for the overlap heights.")
@click.option("--ranges", default="250,500,1000,2000,4000", show_default=True, type=FLOATS, help="Ranges (mm) for depth resolution.")
@click.option("--noise-px", default=None, type=float, help="Pixel noise of the depth sigma (default: the scene's detector noise).")
@click.option("--plan-boards", default=None, type=int,
              help="Add the calibration planner's predicted test reprojection sigma for this many boards (seconds more).")
@click.option("--density", "density_g_cm3", default=1.18, show_default=True, type=float, help="Material density (g/cm^3) for the mass.")
@click.option("--layer-height", "layer_height_mm", default=0.2, show_default=True, type=float, help="Layer height (mm): print time and cusp map.")
@click.option("--nozzle", "nozzle_mm", default=0.4, show_default=True, type=float, help="Nozzle width (mm): walls must be >= 2x.")
@click.option("--speed", "speed_mm_s", default=40.0, show_default=True, type=float, help="Print speed (mm/s) for the print-time estimate.")
def design_metrics_cmd(target, json_path, plots_dir, printability, distances, ranges, noise_px, plan_boards,
                       **make) -> None:
    """Figures of merit of TARGET (a scene, or a design alone with a camera at its viewpoint): stereo bands with
    occlusion, common band, overlap, blind zone, depth and angular resolution, image fill, defocus, the monocular
    rim view, mass and print time; refused rigs (blocked views, colliding solids, a wrong baseline) exit 3."""
    from .scene.metrics import MakeSettings, design_metrics, metrics_target
    from .scene.metrics_plots import metrics_plots
    from .serialize import write_json_atomic
    from .sweep.planned import planned_reprojection_px

    scene = metrics_target(target)
    m = design_metrics(scene, distances, ranges, noise_px=noise_px, printability=printability, make=MakeSettings(**make),
                       planned_px=planned_reprojection_px(scene, plan_boards) if plan_boards else None)
    _print(m.summary_lines())
    if json_path:
        write_json_atomic(json_path, m.to_dict())
        click.echo(f"wrote {json_path}")
    if plots_dir:
        _print(f"wrote {f}" for f in metrics_plots(m, plots_dir))
    if not m.ok:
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

    _print(run_sweep(spec_file, out_dir, scheduler=scheduler, workers=workers, memory_limit=memory_limit,
                     echo=click.echo, limit=limit).summary_lines())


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
@click.option("--grid", default=None, type=GRID, help="Ground-truth grid NRxNPHI.")
@click.option("--mesh", "mesh_res", default="256x1024", show_default=True, type=GRID, help="Render mesh grid NRxNPHI.")
def deform(design: str, seed: int, out_dir: str, spec_file: str | None, layer_height: float | None,
           amplitude: float | None, smoothing: float | None, grid: tuple[int, int] | None, mesh_res: tuple[int, int]) -> None:
    """Make the seeded as-manufactured surface of DESIGN: height field (EXR), mesh, deviation plot."""
    from .deform.manufacturing import deformation_of_class
    from .deform.products import write_deformation_products
    from .design import load_design

    ov = {"printing.layer_height": layer_height, "sanding.amplitude": amplitude, "sanding.smoothing": smoothing,
          "grid.n_r": grid[0] if grid else None, "grid.n_phi": grid[1] if grid else None}
    _deformation_lines(write_deformation_products(deformation_of_class(load_design(design), seed, spec_file, ov), out_dir,
                                                  mesh_resolution=mesh_res))


# ----------------------------------------------------------------------------- scene
@main.group(cls=_Group)
def scene() -> None:
    """Scene files: list them, or describe what a rig's cameras see."""


@scene.command("list")
def scene_list() -> None:
    """Scene files in scenes/."""
    from .scene import load_scene, scene_names

    _print(f"{n}: {load_scene(n).description}" for n in scene_names())


@scene.command("describe")
@click.argument("scene_ref")
@click.option("--distance", default=1000.0, show_default=True, type=float, help="Distance from the rig axis (mm) for the overlap.")
@click.option("--deform/--no-deform", default=False, show_default=True, help="Use the as-built (deformed) surfaces.")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False), help="Also write the figures as JSON.")
def scene_describe(scene_ref: str, distance: float, deform: bool, json_path: str | None) -> None:
    """Mirror size in each image, stereo elevation bands, and the stereo overlap at a distance."""
    from .scene.describe import describe_scene
    from .serialize import write_json_atomic

    r = describe_scene(scene_ref, distance_mm=distance, deform=deform)
    _print(r.summary_lines())
    if json_path:
        write_json_atomic(json_path, r.to_dict())
        click.echo(f"wrote {json_path}")


@scene.command("lens")
@click.argument("scene_ref")
@click.option("--f-number", "f_numbers", default=None, type=FLOATS, help="Comma-separated f-numbers to compare (default: each camera's).")
def scene_lens(scene_ref: str, f_numbers: tuple[float, ...] | None) -> None:
    """Each camera's lens: default focus (the minimax of the blur over the stereo band) and the blur it leaves."""
    from .scene.describe import describe_lenses

    _print(describe_lenses(scene_ref, f_numbers).summary_lines())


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
def render_dataset_cmd(scene, out_dir, **options) -> None:
    """Render a rig dataset: images, EXR depth/region maps, ground-truth corners and surfaces (or, for a scene with
    an experiment's [world.sequence], its frames)."""
    from .render.dataset import render_dataset
    from .render.session import RenderOptions

    m = render_dataset(scene, out_dir, RenderOptions(**options), echo=_say(""))
    click.echo(f"{m.summary_lines()[0]}; manifest: {Path(out_dir) / 'manifest.json'}")


@render.command("check")
@click.argument("check_dir", type=click.Path(file_okay=False, exists=True))
def render_check_cmd(check_dir) -> None:
    """Compare the corners in the images of dataset CHECK_DIR with its ground truth (writes check.json)."""
    from .render.check import check_dataset

    r = check_dataset(check_dir)
    if not r.overall.n:
        click.echo("no corners could be measured", err=True)
        sys.exit(1)
    _print(r.summary_lines())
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
def render_pinhole_cmd(camera, scene, out_dir, **options) -> None:
    """Render pinhole calibration images of rig camera CAMERA alone (no mirror), for its intrinsics."""
    from .render.pinhole import PinholeOptions, render_pinhole_dataset

    m = render_pinhole_dataset(scene, camera, out_dir, PinholeOptions(**options), echo=_say(""))
    click.echo(f"{len(m.frames)} pinhole views of camera {camera}; manifest: {Path(out_dir) / 'manifest.json'}")


@main.command()
@click.option("--prefer", default="auto", type=click.Choice(["auto", "llvm", "scalar", "cuda"]))
def doctor(prefer: str) -> None:
    """Say which Mitsuba variant and libLLVM rendering will use, and why."""
    from .render.backend import llvm_candidates, select_variant

    click.echo("libLLVM candidates (newest first): " + (", ".join(llvm_candidates()) or "none"))
    _print(select_variant(prefer).summary_lines())


# ----------------------------------------------------------------------------- calibrate
def _exit_of(cal, accept_unconverged: bool) -> None:
    """Exit 1 when a calibration failed outright, 3 when it did not converge or is implausible (unless accepted)."""
    from .calibrate.verdict import EXIT_IMPLAUSIBLE

    if not cal.ok:
        sys.exit(1)
    if not cal.converged and not accept_unconverged:
        sys.exit(EXIT_IMPLAUSIBLE)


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
def calibrate(train_dir, model, out_path, reg_weight, max_frames, workers, intrinsics_dirs, accept_unconverged,
              **settings) -> None:
    """Calibrate a rendered rig dataset (mirror shapes, rig poses, board poses) from detected corners.

    Exit status 3 when the calibration did not converge or its verdict says implausible (CALIB.json is
    written either way), unless --accept-unconverged; 1 when it failed outright."""
    from .calibrate.dataset import CalibrateSettings, calibrate_dataset

    st = CalibrateSettings(**settings, **({} if reg_weight is None else {"reg_weight": reg_weight}))
    if st.candidates is not None and model != "auto":
        raise click.BadParameter("only with --model auto", param_hint="--candidates")
    r = calibrate_dataset(train_dir, model, out_path, settings=st, echo=_say(""), workers=workers, max_frames=max_frames,
                          intrinsics_dirs=intrinsics_dirs)
    lines = r.summary_lines()
    click.echo(lines[0], err=not r.ok)
    _print(lines[1:], err=not r.converged)
    _exit_of(r, accept_unconverged)


@main.command("calibrate-single")
@click.argument("images_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--pattern", required=True, type=PATTERN, help="Inner corners COLSxROWS, e.g. 6x7.")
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
    from .calibrate.single import calibrate_single

    r = calibrate_single(images_dir, pattern, square_mm, model, out_path, corners=corners, distance_mm=distance_mm,
                         max_rms_px=max_rms_px)
    _print(r.summary_lines(), err=not r.converged)
    _exit_of(r, accept_unconverged)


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
@click.option("--distance", "distance_mm", default=None, type=MIN_MAX, help="MIN,MAX board distance (mm), replacing the placement's.")
@click.option("--elevation", "elevation_deg", default=None, type=MIN_MAX, help="MIN,MAX board elevation (deg), replacing the placement's.")
@click.option("--tilt", default=None, type=_Numbers(3, what="YAW,PITCH,ROLL in degrees"), help="YAW,PITCH,ROLL board turn limits (deg), replacing the placement's.")
@click.option("--prior", default="tolerance", show_default=True, type=click.Choice(["tolerance", "bayes", "none"]),
              help="Weighting of the pose prior: in tolerance units beside px, as mirrorlab calibrate does by default "
                   "(tolerance); Bayes-consistent with the detector noise, as calibrate --prior-weighting noise (bayes); or none.")
@click.option("--json", "json_path", default=None, type=click.Path(dir_okay=False), help="Write the prediction (JSON).")
@click.option("--plot", "plot_path", default=None, type=click.Path(dir_okay=False), help="Write the uncertainty plot (PNG).")
def plan(scene, distance_mm, elevation_deg, tilt, json_path, plot_path, **settings) -> None:
    """Predict a calibration protocol's uncertainty without rendering (synthetic corners, exact projection)."""
    from .calibrate.plan import PlanSettings, plan_calibration

    turns = {} if tilt is None else dict(zip(("yaw_deg", "pitch_deg", "roll_deg"), tilt))
    over = {k: v for k, v in (("distance_mm", distance_mm), ("elevation_deg", elevation_deg)) if v is not None} | turns
    r = plan_calibration(scene, PlanSettings(placement_overrides=over or None, **settings), echo=_say(""))
    if json_path:
        r.save(json_path)
    if plot_path:
        r.plot(plot_path)
    _print(r.summary_lines())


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

    _print(r.line() for r in export_calibration(calib, fmt, out_path, camera=camera,
                                                accept_unconverged=accept_unconverged))


# ----------------------------------------------------------------------------- score
@main.command()
@click.argument("calib", type=click.Path(dir_okay=False, exists=True))
@click.option("--test", "test_dir", required=True, type=click.Path(file_okay=False, exists=True))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="SCORE.json to write.")
@click.option("--max-frames", default=None, type=int)
def score(calib, test_dir, out_path, max_frames) -> None:
    """Score a calibration on an independent test dataset against the ground truth."""
    from .score import score_calibration

    _print(score_calibration(calib, test_dir, out_path, echo=_say(""), max_frames=max_frames).summary_lines())


# ----------------------------------------------------------------------------- stereo
def _pano_options(f):
    f = click.option("--width", default=2048, show_default=True, type=int, help="Panorama width (px).")(f)
    f = click.option("--height", default=None, type=int, help="Panorama height (px); default: square pixels at the horizon.")(f)
    f = click.option("--elevation", default=None, type=MIN_MAX, help="MIN,MAX elevation (deg); default: the rig's stereo band.")(f)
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
    from .stereo.run import default_spec, panorama_file, resolve_geometry

    g = resolve_geometry(rig, geometry, near=image)
    _print(panorama_file(image, out_path, g, camera, default_spec(g, width, height, elevation), method=method,
                         radius_mm=radius_mm).summary_lines())


@main.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--rig", default=None, help="Scene name/file or CALIB.json (default: the dataset holding the frame).")
@click.option("--disparities", default=None, type=int, help="SGBM disparity range (multiple of 16); default from --min-distance.")
@click.option("--min-distance", default=800.0, show_default=True, type=float, help="Nearest distance to match (mm).")
@click.option("--block", "block_size", default=5, show_default=True, type=int, help="SGBM block size (odd).")
@click.option("--mode", default="3way", show_default=True, type=click.Choice(["3way", "sgbm", "hh", "hh4"]))
@click.option("--distance", "distance_method", default="auto", show_default=True, type=click.Choice(["auto", "formula", "rays"]),
              help="formula: Y = B f / d; rays: triangulate the two pixels' rays (exact for non-central mirrors).")
@_pano_options
def depth(inputs, out_dir, rig, disparities, min_distance, distance_method, width, height, elevation, geometry, method,
          **matcher) -> None:
    """Vertical-disparity depth of one frame: INPUTS is a dataset frame folder, or the upper and lower images."""
    from .stereo.depth import MatcherSettings
    from .stereo.run import default_disparities, default_spec, depth_frame, resolve_geometry

    g = resolve_geometry(rig, geometry, near=inputs[0])
    spec = default_spec(g, width, height, elevation)
    m = MatcherSettings(num_disparities=disparities or default_disparities(spec, g, min_distance), **matcher)
    _print(depth_frame(list(inputs), out_dir, g, spec, matcher=m, method=method, distance=distance_method,
                       echo=_say()).summary_lines())
    click.echo(f"wrote {out_dir}/depth.png, depth.exr, depth.json")


@main.command("distance-experiment")
@click.option("--scene", default="ozawa2023-vertical", show_default=True)
@click.option("--distances", "distances_m", default="1,2,3,4,5", show_default=True, type=FLOATS, help="Target distances (m), comma-separated.")
@click.option("--repeats", default=20, show_default=True, type=int)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--dataset", "dataset_dir", default=None, type=click.Path(file_okay=False),
              help="Where the experiment's frames are rendered (kept; a rerun, or other geometries, reuse them); default OUT/dataset.")
@click.option("--geometry", "geometries", default="nominal,truth", show_default=True, type=_Numbers(kind=str, what="geometries"),
              help="Comma-separated: nominal, nominal-centred (nominal with the image centres found from the "
                   "mirror's rim in one frame), truth, and/or CALIB.json files; each measures the same images.")
@click.option("--width", default=2048, show_default=True, type=int)
@click.option("--height", default=None, type=int)
@click.option("--elevation", "elevation_deg", default=None, type=MIN_MAX, help="MIN,MAX elevation (deg).")
@click.option("--scale", default=1.0, show_default=True, type=float, help="Resolution factor of the cameras.")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--target-size", "target_size_mm", default="450x350", show_default=True, type=SIZE, help="Target width x height (mm).")
@click.option("--target-height", "target_height_mm", default=450.0, show_default=True, type=float, help="Target centre above the floor (mm).")
@click.option("--target-feature-mm", "target_feature_mm", default=6.0, show_default=True, type=float, help="Finest texture of the target (mm).")
@click.option("--target-azimuth", "target_azimuth_deg", default=60.0, show_default=True, type=float,
              help="Azimuth of the target (deg; the Ozawa rig's holder posts stand at 0, 120 and 240 deg).")
@click.option("--jitter", default="10,1,10,3", show_default=True, type=_Numbers(4, what="four numbers"),
              help="Target-pose jitter half-ranges: distance mm, azimuth deg, height mm, yaw deg.")
@click.option("--noise/--no-noise", default=None, help="Sensor noise (default: the scene's).")
@click.option("--deform/--no-deform", default=None, help="Deformed mirrors (default: the scene's).")
@click.option("--assembly/--no-assembly", default=None, help="Assembly errors (default: the scene's).")
def distance_experiment_cmd(scene, out_dir, dataset_dir, jitter, **settings) -> None:
    """Ozawa et al.'s distance experiment: a textured target at each distance, rendered into a dataset and
    measured REPEATS times by each geometry."""
    from .experiments import distance_experiment
    from .stereo.experiment import ExperimentSettings, Jitter

    st = ExperimentSettings(jitter=Jitter(*jitter), **settings)
    _print(distance_experiment(scene, out_dir, st, dataset=dataset_dir, echo=_say()).summary_lines())
    click.echo(f"wrote {out_dir}/distance.json, table.md, distance.png")


# ----------------------------------------------------------------------------- localisation
def _experiment_options(f):
    f = click.option("--scale", default=1.0, show_default=True, type=float, help="Resolution factor; must be the calibration's.")(f)
    f = click.option("--seed", default=0, show_default=True, type=int)(f)
    f = click.option("--dataset", "dataset", default=None, type=click.Path(file_okay=False),
                     help="Where the experiment's frames are rendered (kept; a rerun, or another calibration, reuses "
                          "them); default OUT/dataset.")(f)
    f = click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))(f)
    f = click.option("--calib", required=True, type=click.Path(exists=True, dir_okay=False), help="CALIB.json (mirrorlab calibrate).")(f)
    return click.option("--scene", "scene_ref", default="jud2014-compact", show_default=True)(f)


@main.command("localise-experiment")
@_experiment_options
@click.option("--positions", default=200, show_default=True, type=int, help="Positions along the 0.2-1.6 m spiral.")
def localise_experiment_cmd(scene_ref, calib, out_dir, **options) -> None:
    """Jud et al.'s LED localisation (Sect. 4, Fig. 11): an LED along a spiral, rendered into a dataset, detected in
    both cameras, triangulated through CALIB.json and through the truth; OUT/localisation.json and localisation.png."""
    from .experiments import led_experiment

    _print(led_experiment(scene_ref, calib, out_dir, echo=_say(), **options).summary_lines())
    click.echo(f"wrote {out_dir}/localisation.json, localisation.png")


@main.command("laser-experiment")
@_experiment_options
@click.option("--body-diameter-mm", default=250.0, show_default=True, type=float,
              help="The camera robot's body on the floor (Jud et al.'s acrylic sphere); distances are from its outline.")
@click.option("--max-distance-mm", default=300.0, show_default=True, type=float)
@click.option("--step-mm", default=15.0, show_default=True, type=float, help="Between the rings of test dots.")
def laser_experiment_cmd(scene_ref, calib, out_dir, **options) -> None:
    """Jud et al.'s laser dot (Sect. 5, Fig. 14): green and red dots on the floor seen through the inner rim, the rim
    calibrated from a floor target of dots, the dots placed on the floor through it and through the truth;
    OUT/laser.json, laser.png, rim.calib.json."""
    from .experiments import laser_experiment

    _print(laser_experiment(scene_ref, calib, out_dir, echo=_say(), **options).summary_lines())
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
@click.option("--scene", "old_scene", default=None, hidden=True)
@click.option("--scale", "old_scale", default=None, hidden=True)
def track_cmd(dataset_dir, calib, out_dir, odometry_distance_pct, odometry_heading_deg_per_m, old_scene, old_scale,
              **options) -> None:
    """Jud et al.'s tracking (Sect. 5, Figs. 12-13): a satellite driving waypoints around the camera robot, odometry at
    40 Hz, position fixes at 5 Hz through CALIB.json, an EKF; OUT/track.json and track.png."""
    from .localise.tracking import odometry_from_options, track_experiment

    if old_scene is not None or old_scale is not None:
        raise click.UsageError("track takes the rig, its truth and its scale from a rendered dataset now: pass --dataset "
                               "(e.g. localise-experiment's OUT/dataset) instead of --scene / --scale")
    _print(track_experiment(dataset_dir, calib, out_dir, echo=_say(), **options,
                            odometry=odometry_from_options(odometry_distance_pct, odometry_heading_deg_per_m)
                            ).summary_lines())
    click.echo(f"wrote {out_dir}/track.json, track.png")


# ----------------------------------------------------------------------------- reports, demo
@main.group(cls=_Group)
def report() -> None:
    """Regenerate the reference tables and plots committed under results/."""


def _out_option(default: str):
    return click.option("--out", "out_dir", default=default, show_default=True, type=click.Path(file_okay=False))


def _work_option(default: str, what: str = "Where the datasets are rendered (kept; re-running skips finished views)."):
    return click.option("--work", "work_dir", default=default, show_default=True, type=click.Path(file_okay=False), help=what)


@report.command("foundation")
@_out_option("results/foundation")
def report_foundation(out_dir: str) -> None:
    """CAD export accuracy, default deformations, polynomial capacity (results/foundation)."""
    from .reports.foundation import foundation_report

    _print(foundation_report(out_dir, echo=_say()).summary_lines())


@report.command("uncertainty")
@_out_option("results/calibration")
@click.option("--seeds", default=20, show_default=True, type=int, help="Synthetic seeds of the validation.")
def report_uncertainty(out_dir: str, seeds: int) -> None:
    """Predicted uncertainty against the truth over seeds, and the planner's protocols (results/calibration/uncertainty.*)."""
    from .reports.uncertainty import uncertainty_report

    _print(uncertainty_report(out_dir, seeds=seeds, echo=_say("")).summary_lines())


@report.command("uncertainty-rendered")
@_out_option("results/calibration")
@click.option("--scene", default="ozawa2023-vertical", show_default=True)
@click.option("--seeds", default=5, show_default=True, type=int, help="As-built rigs (assembly and manufacturing seeds 1..N).")
@click.option("--pairs", default=12, show_default=True, type=int, help="Training pairs per seed.")
@click.option("--test-pairs", default=6, show_default=True, type=int, help="Test pairs per seed.")
@click.option("--scale", default=0.5, show_default=True, type=float, help="Resolution factor of the renders.")
@click.option("--model", default="hyperbola:1", show_default=True)
@_work_option("runs/seeds", "Where the datasets and calibrations are kept (rendered if missing).")
def report_uncertainty_rendered(out_dir, scene, **options) -> None:
    """The calibration's predicted uncertainty against the truth over rendered seeds (uncertainty-rendered.*)."""
    from .reports.uncertainty_rendered import uncertainty_rendered_report

    _print(uncertainty_rendered_report(out_dir, scene, echo=_say(""), **options).summary_lines())


@report.command("targets")
@_out_option("results/calibration")
@_work_option("runs/protocol", "Where the protocol's datasets and calibrations are kept (rendered if missing).")
@click.option("--models", default="spline:8,16;spline:8,32;spline:8,64;spline:8,64@noise;hyperbola:4", show_default=True,
              type=_Numbers(sep=";", kind=str, what="models separated by ';'"),
              help="Models, separated by ';' (MODEL@noise: with calibrate --prior-weighting noise).")
@click.option("--jud-test", default="runs/calib-fit2/jud2014-compact-test", show_default=True,
              help="A Jud-protocol test set to score the full-resolution calibrations on as well (skipped if absent).")
@click.option("--replan", is_flag=True, help="Redo only the planner's columns of the existing targets.json (seconds).")
def report_targets(out_dir: str, work_dir: str, models: tuple[str, ...], jud_test: str, replan: bool) -> None:
    """The compact rig's default protocol on renders against the calibration targets, beside the planner (targets.*)."""
    from .reports.targets import replan_targets, targets_report

    r = (replan_targets(out_dir, echo=_say("")) if replan else
         targets_report(out_dir, work_dir, models=models, jud_test=jud_test, echo=_say("")))
    _print(r.summary_lines())


@report.command("render")
@_out_option("results/render")
@_work_option("runs/render-report")
@click.option("--pairs", default=2, show_default=True, type=int)
@click.option("--scale", default=1.0, show_default=True, type=float)
def report_render(out_dir: str, work_dir: str, pairs: int, scale: float) -> None:
    """Render fidelity of both seed rigs at full resolution (results/render)."""
    from .reports.render import render_report

    _print(render_report(out_dir, work_dir, pairs=pairs, scale=scale, echo=_say()).summary_lines())


@report.command("lens")
@click.option("--scene", default="jud2014-compact", show_default=True)
@_out_option("results/realism")
@_work_option("runs/realism-lens")
@click.option("--pairs", default=4, show_default=True, type=int)
@click.option("--scale", default=1.0, show_default=True, type=float)
def report_lens(scene: str, out_dir: str, work_dir: str, pairs: int, scale: float) -> None:
    """Corner shift under defocus against f-number and focus, beside the predicted blur (results/realism/lens.*)."""
    from .reports.lens import lens_report

    _print(lens_report(scene, out_dir, work_dir, pairs=pairs, scale=scale, echo=_say()).summary_lines())


@report.command("realism")
@click.option("--scene", default="jud2014-compact", show_default=True)
@_out_option("results/realism")
@_work_option("runs/realism-effects", "Where the datasets and calibrations go (kept; re-running skips finished views).")
@click.option("--pairs", default=6, show_default=True, type=int, help="Training and test frames per variant.")
@click.option("--scale", default=1.0, show_default=True, type=float)
@click.option("--variants", default=",".join(("ideal", "lens", "rough", "lit", "mosaic", "all")), show_default=True,
              type=_Numbers(kind=str, what="variants"))
@click.option("--model", default=None, help="Calibration model (default: the scene's [stereo] calibration_model).")
def report_realism(scene, out_dir, work_dir, **options) -> None:
    """The effect of lens, rough chrome, lit world and colour mosaic on corners and calibration (results/realism/effects.*)."""
    from .reports.realism import realism_report

    _print(realism_report(scene, out_dir, work_dir, echo=_say(), **options).summary_lines())


@report.command("calibration")
@_out_option("results/calibration")
@_work_option("runs/calib", "Where the train/test datasets and per-model calibrations go (kept; rendering resumes).")
@click.option("--scene", default="jud2014-compact", show_default=True)
@click.option("--pairs", default=50, show_default=True, type=int, help="Image pairs in each of the train and test sets.")
@click.option("--models", default=None, type=_Numbers(sep=";", kind=str, what="models separated by ';'"),
              help="Models separated by ';' (default: Jud's models, polyfourier, spline).")
@click.option("--real/--no-real", default=True, show_default=True, help="Also the real image sets (real.md).")
@click.option("--real-only", is_flag=True, help="Only the real image sets.")
@click.option("--scale", default=1.0, show_default=True, type=float,
              help="Resolution factor of the renders (datasets and calibrations named -sSCALE beside full resolution's).")
def report_calibration(out_dir, work_dir, scene, pairs, models, real, real_only, scale) -> None:
    """Jud Table 1 reproduced on renders with surface errors, plus real images (results/calibration)."""
    from .reports.calibration import DEFAULT_MODELS, calibration_report, real_report

    if not real_only:
        _print(calibration_report(out_dir, work_dir, scene=scene, pairs=pairs, models=models or DEFAULT_MODELS,
                                  echo=_say(), scale=scale).summary_lines())
    if real or real_only:
        _print(real_report(out_dir, echo=_say()).summary_lines())
    click.echo(f"wrote {out_dir}")


@report.command("jud-fit")
@_out_option("results/realism")
@_work_option("runs/jud-fit", "Where the drawn board poses and every evaluated table are kept (a rerun redoes only what is new).")
@click.option("--noise", "noise_px", default=0.03, show_default=True, type=float,
              help="Corner noise (px per coordinate): the calibration's detector on f/2.5 renders.")
@click.option("--sections", default=",".join(("full", "fit", "verify", "sensitivity")), show_default=True,
              type=_Numbers(kind=str, what="sections"), help="Which parts to run (comma-separated).")
@click.option("--fit-seeds", default="1,2,3", show_default=True, type=_Numbers(kind=int, what="seeds"))
@click.option("--verify-seeds", default="4,5,6", show_default=True, type=_Numbers(kind=int, what="seeds"))
@click.option("--full-seeds", default="1", show_default=True, type=_Numbers(kind=int, what="seeds"), help="Deformation seeds of the full Table 1.")
@click.option("--sensitivity-seeds", default="1", show_default=True, type=_Numbers(kind=int, what="seeds"))
@click.option("--seed-pairs", default=50, show_default=True, type=int, help="Pairs of the fit / verification tables.")
@click.option("--sensitivity-pairs", default=15, show_default=True, type=int)
@click.option("--sensitivity-models", default="hyperbola:1;hyperbola:4;poly:6", show_default=True,
              type=_Numbers(sep=";", kind=str, what="models separated by ';'"))
@click.option("--sensitivity-params", default="amplitude,radial_variation,corner_harmonic,spectral_slope,radial_modes,spots,spot_size",
              show_default=True, type=_Numbers(kind=str, what="parameters"))
@click.option("--full-pairs", default=50, show_default=True, type=int)
@click.option("--search", is_flag=True, help="Run the coordinate search from the file's values first (many hours).")
def report_jud_fit(out_dir, work_dir, **settings) -> None:
    """The printed-sanded class against Jud et al. Table 1 and Fig. 10 on synthetic corners (results/realism/jud-table1.*)."""
    from .reports.jud_fit import JudFitSettings, jud_fit_report

    try:
        st = JudFitSettings(**settings)
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="--sections") from None
    _print(jud_fit_report(out_dir, work_dir, st, echo=_say()).summary_lines())


@report.command("design")
@_out_option("results/design")
@click.option("--workers", default=2, show_default=True, type=int)
def report_design(out_dir: str, workers: int) -> None:
    """The design loop's results: the seed rigs' figures of merit and the example sweeps (results/design/design.md)."""
    from .reports.design import design_report

    _print(design_report(out_dir, workers=workers, echo=_say()).summary_lines())


@report.command("localisation")
@_out_option("results/localisation")
@_work_option("runs", "Where the experiments run (WORK/localise, track, laser; their datasets kept and reused).")
@click.option("--calibs", default=None, type=_Numbers(sep=";", kind=str, what="MODEL=CALIB.json;..."),
              help="MODEL=CALIB.json;... (default: the compact rig's hyperbola:4 and spline:8,64 from `report targets` "
                   "in runs/protocol).")
@click.option("--scale", default=1.0, show_default=True, type=float)
@click.option("--seed", default=0, show_default=True, type=int)
def report_localisation(out_dir: str, work_dir: str, calibs: tuple[str, ...] | None, scale: float, seed: int) -> None:
    """Jud et al.'s localisation experiments through the compact rig's calibrations and the truth, beside the paper
    (results/localisation/localisation.md)."""
    from .reports.localisation import localisation_report

    if calibs and not all("=" in c for c in calibs):
        raise click.BadParameter("expected MODEL=CALIB.json;...", param_hint="--calibs")
    cals = dict(c.split("=", 1) for c in calibs) if calibs else None
    _print(localisation_report(out_dir, work_dir, cals, seed=seed, scale=scale, echo=_say()).summary_lines())


@report.command("depth")
@_out_option("results/depth")
@_work_option("runs/depth", "Where the frames are rendered and measured (kept).")
@click.option("--scale", default=1.0, show_default=True, type=float)
def report_depth(out_dir: str, work_dir: str, scale: float) -> None:
    """Dense depth of both rigs against the renderer's ground truth (results/depth/dense.md)."""
    from .reports.depth import depth_report

    _print(depth_report(out_dir, work_dir, scale, echo=_say()).summary_lines())


@main.command()
@click.option("--out", "out_dir", default="runs/demo", show_default=True, type=click.Path(file_okay=False))
@click.option("--design", default="jud2014-bottom", show_default=True, help="Preset name or design file.")
@click.option("--seed", default=1, show_default=True, type=int, help="Deformation seed.")
def demo(out_dir: str, design: str, seed: int) -> None:
    """End to end at small size: design, CAD export, deformation, render, calibrate, score, depth (runs/demo)."""
    from .pipeline import run_demo

    _print(run_demo(out_dir, design, seed, echo=_say("")).summary_lines())


if __name__ == "__main__":  # pragma: no cover
    main()
