"""The command line: presets, export, deform, demo, and errors that name file and field."""

import json

import numpy as np

import pytest
from click.testing import CliRunner

from mirrorlab.cli import main


@pytest.fixture
def run():
    runner = CliRunner()

    def _run(*args):
        return runner.invoke(main, list(args), catch_exceptions=False)

    return _run


def test_cad_list_prints_presets_with_provenance(run):
    r = run("cad", "list")
    assert r.exit_code == 0
    for name in ("vstone-vs-c450mr", "jud2014-top", "jud2014-bottom"):
        assert name in r.output
    assert "Ozawa et al. 2023, Table 1" in r.output and "assumption:" in r.output
    assert "a = 29 mm, b = 40 mm, c = 49.4 mm" in r.output


@pytest.mark.cad
def test_cad_export_with_deformation(run, tmp_path):
    r = run("cad", "export", "vstone-vs-c450mr", "--out", str(tmp_path), "--tolerance", "0.01",
            "--deform", "3", "--mesh", "32x64")
    assert r.exit_code == 0, r.output
    for f in ("vstone-vs-c450mr.step", "vstone-vs-c450mr.stl", "vstone-vs-c450mr.json",
              "vstone-vs-c450mr.deform3.json", "vstone-vs-c450mr.deform3.heightfield.exr",
              "vstone-vs-c450mr.deform3.surface.ply", "vstone-vs-c450mr.deform3.surface.stl",
              "vstone-vs-c450mr.deform3.deviation.png"):
        assert (tmp_path / f).stat().st_size > 0, f
    s = json.loads((tmp_path / "vstone-vs-c450mr.json").read_text())
    assert s["watertight"] and s["tessellation"]["tolerance_mm"] == 0.01
    ds = json.loads((tmp_path / "vstone-vs-c450mr.deform3.json").read_text())
    assert ds["spec"]["seed"] == 3 and ds["mesh"]["vertices"] == 1 + 31 * 64
    import trimesh

    ply_path = tmp_path / "vstone-vs-c450mr.deform3.surface.ply"
    header = ply_path.read_bytes()[:400].split(b"end_header")[0]
    assert b"property float nx" in header  # the analytic normals travel with the render mesh
    ply = trimesh.load(ply_path, process=False)
    assert ply.vertices.shape == (1 + 31 * 64, 3)
    from mirrorlab.io.exr import read_heightfield_exr

    hf = read_heightfield_exr(tmp_path / "vstone-vs-c450mr.deform3.heightfield.exr")
    v = ply.vertices
    r, phi = (v[:, 0] ** 2 + v[:, 1] ** 2) ** 0.5, np.arctan2(v[:, 1], v[:, 0])
    ring = r > 1.0  # off the axis, where (r, phi) of a float32 vertex is well defined
    n_file = np.asarray(ply.vertex_normals)[ring]
    assert np.abs(n_file - hf.normal(r[ring], phi[ring])).max() < 1e-5  # float32 file vs float32-grid EXR


def test_bad_design_file_error_names_file_and_field(run, tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\n[profile]\na = 30.0\nb = 40.0\nouter_radius = 20.0\naperture_radius = 25.0\n'
                 "[body]\ndepth = 20.0\nflange_radius = 22.0\nflange_thickness = 2.0\n")
    r = CliRunner().invoke(main, ["cad", "export", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert f"{f}: profile.aperture_radius:" in r.output
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
    r = CliRunner().invoke(main, ["cad", "export", "nonexistent-preset", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no design file or preset" in r.output


def test_deform_command_and_spec_errors(run, tmp_path):
    r = run("deform", "jud2014-top", "--seed", "2", "--out", str(tmp_path), "--grid", "96x256", "--mesh", "24x64",
            "--amplitude", "0.1")
    assert r.exit_code == 0, r.output
    ds = json.loads((tmp_path / "jud2014-top.deform2.json").read_text())
    assert abs(ds["stats"]["asym_max_abs_mm"] - 0.1) < 0.002
    spec = tmp_path / "bad.toml"
    spec.write_text("[sanding]\nsmoothing_variation = 1.5\n")
    r = CliRunner().invoke(main, ["deform", "jud2014-top", "--seed", "2", "--out", str(tmp_path), "--spec", str(spec)])
    assert r.exit_code == 2 and f"{spec}: sanding.smoothing_variation:" in r.output


@pytest.mark.cad
@pytest.mark.slow
def test_demo_writes_a_redoable_run_directory(run, tmp_path):
    out = tmp_path / "demo"
    r = run("demo", "--out", str(out))
    assert r.exit_code == 0, r.output
    m = json.loads((out / "run.json").read_text())
    assert m["status"] == "ok" and [s["step"] for s in m["steps"]] == ["design", "cad-export", "deformation", "render",
                                                                       "calibrate", "score", "plan", "depth"]
    # the demo renders twelve image pairs of the compact rig and checks their corners
    rman = json.loads((out / m["headline"]["render_dataset"]).read_text())
    assert rman["schema"] == "mirrorlab.dataset/3" and m["headline"]["render_views"] == 24
    assert rman["board"]["pattern"] == [9, 6] and rman["board"]["square_mm"] == 20.0   # the demo's larger board
    # ... and ends with a spline:8,16 calibration on those 12 pairs, scored on 3 independent pairs (half
    # resolution; measured 0.351 px train, 0.380 px test; bounds 3x those. hyperbola:1 on 4 pairs, the
    # demo before: 1.02 / 2.33 px, the printed surface's model error)
    h = m["headline"]
    assert h["calibration_model"] == "spline:8,16"
    assert 0 < h["train_reprojection_rms_px"] < 1.05 and 0 < h["test_reprojection_rms_px"] < 1.14
    score = json.loads((out / "score.json").read_text())
    assert score["schema"] == "mirrorlab.score/1" and score["n_test_points"] > 100
    assert set(score["mirrors"]) == {"top", "bottom"} and (out / "score.surface.png").exists()
    # the calibration's covariance predicts every figure the score measures, beside it
    calib = json.loads((out / "calib.json").read_text())
    assert calib["uncertainty"]["covariance_file"] == "calib.cov.npz" and (out / "calib.cov.npz").exists()
    assert score["triangulation_rms_predicted_mm"] > 0 and score["test_reprojection_rms_predicted_px"] > 0
    assert all(e["height_rms_predicted_um"] > 0 and e["normal_rms_predicted_mrad"] > 0 for e in score["mirrors"].values())
    assert m["headline"]["render_corner_check_mean_px"] < 0.22   # measured 0.073 px (cornerSubPix, half resolution)
    # the planner for the same draws (no render, design surfaces in the model): the information limit, so
    # never above what the render gave (0.148 px planned against 0.380 px measured)
    pl = h["planner_against_render"]
    plan = json.loads((out / "plan.json").read_text())
    assert plan["schema"] == "mirrorlab.plan/1" and plan["boards"] == 12
    for k in ("test_reprojection_rms_px", "triangulation_rms_mm", "top.height_rms_um"):
        assert 0 < pl[k]["planned"] <= pl[k]["measured"], k
    # ... and the depth of one test frame through the as-built geometry and through the calibration
    # (median relative error against the renderer's depth as built: measured 1.77 %, SGBM's
    # matching at half resolution; bound 3x. Through the 12-board calibration: measured 11.8 %, the rays
    # a few mrad off where no board was (the 50-pair calibration gives 2.35 %, results/depth/dense.md);
    # bound 3x)
    assert h["depth_median_rel_error_pct"]["truth"] < 5.4 and h["depth_matched_fraction"]["truth"] > 0.5
    assert h["depth_median_rel_error_pct"]["calibration"] < 35.4
    assert (out / "depth" / "truth" / "depth.png").exists() and (out / "depth" / "calibration" / "quality.png").exists()
    assert (out / "design.toml").exists() and (out / "deformation.toml").exists()
    assert (out / m["headline"]["deviation_plot"]).stat().st_size > 10000
    assert m["headline"]["stl_watertight"] is True
    # redo from the run directory's own files gives the same surface
    from mirrorlab.deform import Deformation, load_deformation_spec
    from mirrorlab.design import load_design
    from mirrorlab.io.exr import read_heightfield_exr

    d = load_design(out / "design.toml")
    spec = load_deformation_spec(out / "deformation.toml", seed=m["headline"]["deformation_seed"])
    hf = read_heightfield_exr(next((out / "deform").glob("*.heightfield.exr")))
    again = Deformation(d, spec).ground_truth()
    assert abs(again.values - hf.values).max() < 1e-7  # float32 storage only


def test_plan_predicts_a_protocol_and_writes_its_json(run, tmp_path):
    r = run("plan", "jud2014-compact", "--boards", "6", "--test-boards", "4", "--model", "hyperbola:1",
            "--json", str(tmp_path / "plan.json"), "--plot", str(tmp_path / "plan.png"))
    assert r.exit_code == 0, r.output
    d = json.loads((tmp_path / "plan.json").read_text())
    assert d["schema"] == "mirrorlab.plan/1" and d["boards"] == 6 and d["inputs"]["prior_weighting"] == "tolerance"
    assert d["headline"]["triangulation_rms_predicted_mm"] > 0 and (tmp_path / "plan.png").stat().st_size > 10000
    # the default protocol's boards carry their band's measured noise at full resolution
    assert d["prediction"]["detector_noise"]["per_band"] and "per band" in r.output
    # at half resolution the same pixel noise (--noise-px, for both) is twice the angle: the same draws
    # triangulate worse (noise only: the prior's pull does not depend on the resolution)
    ts = d["inputs"]["test_seed"]
    assert ts == d["inputs"]["seed"] + 1
    plans = []
    for k, scale in enumerate(("1", "0.5")):
        rk = run("plan", "jud2014-compact", "--boards", "6", "--test-boards", "4", "--model", "hyperbola:1", "--noise-px",
                 "0.062", "--scale", scale, "--test-seed", str(ts), "--json", str(tmp_path / f"plan{k}.json"))
        assert rk.exit_code == 0, rk.output
        plans.append(json.loads((tmp_path / f"plan{k}.json").read_text()))
    assert plans[1]["inputs"]["scale"] == 0.5 and plans[1]["inputs"]["test_seed"] == ts
    assert not plans[1]["prediction"]["detector_noise"]["per_band"]
    noise = [x["prediction"]["triangulation"]["noise"]["rms_mm"] for x in plans]
    assert noise[1] > 1.5 * noise[0], noise
    bad = run("plan", "jud2014-compact", "--distance", "0.5")
    assert bad.exit_code != 0 and "--distance" in bad.output


def test_doctor_reports_a_variant(run):
    r = run("doctor")
    assert r.exit_code == 0
    assert "variant:" in r.output
