"""`mirrorlab cad validate` (only the design's checks) and `scene describe --json`."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from mirrorlab.cli import main

CAD = Path(__file__).resolve().parents[1] / "cad"


def test_cad_validate_passes_a_preset_and_names_the_field_of_a_bad_design(tmp_path):
    """A preset validates (exit 0, its clearances); the same file with a 1 mm body depth is refused with exit 2,
    naming ``body.depth``, its numbers rounded (no run of 5+ decimals, as the derived back face once printed)."""
    r = CliRunner().invoke(main, ["cad", "validate", "jud2014-bottom"])
    assert r.exit_code == 0, r.output
    assert "valid" in r.output and "under_surface" in r.output
    bad = tmp_path / "bad.toml"
    bad.write_text(re.sub(r"(?m)^depth = .*$", "depth = 1.0", (CAD / "jud2014-bottom.toml").read_text(), count=1))
    r = CliRunner().invoke(main, ["cad", "validate", str(bad)])
    assert r.exit_code == 2, r.output
    assert "body.depth" in r.output and "back face z=-1.000" in r.output
    assert not re.search(r"\d+\.\d{5,}", r.output), r.output


def test_scene_describe_writes_its_figures_as_json(tmp_path):
    out = tmp_path / "d.json"
    r = CliRunner().invoke(main, ["scene", "describe", "jud2014-compact", "--json", str(out)])
    assert r.exit_code == 0, r.output
    d = json.loads(out.read_text())
    assert d["schema"] == "mirrorlab.scene-describe/1" and set(d["cameras"]) == {"bottom", "top"}
    assert d["overlap"]["distance_mm"] == 1000.0


def test_design_metrics_writes_json_and_plots_and_exits_3_for_a_refused_rig(tmp_path):
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.metrics import DesignMetrics

    out = tmp_path / "m.json"
    r = CliRunner().invoke(main, ["design", "metrics", "jud2014-compact", "--json", str(out), "--plots", str(tmp_path / "p")])
    assert r.exit_code == 0, r.output
    assert "common band -9..+9 deg" in r.output and "baseline 110.0 mm" in r.output
    m = DesignMetrics.from_dict(json.loads(out.read_text()))
    assert m.pair["baseline_mm"] == 110.0 and m.check["ok"]
    assert {p.name for p in (tmp_path / "p").iterdir()} == {"metrics.coverage.png", "metrics.depth.png", "metrics.resolution.png"}
    # a design alone: a camera at its viewpoint, no pair
    r = CliRunner().invoke(main, ["design", "metrics", "vstone-vs-c450mr"])
    assert r.exit_code == 0 and "vstone-vs-c450mr-alone" in r.output and "pair" not in r.output, r.output
    # the compact rig with the old vertex-to-vertex figure as its baseline: refused, exit 3, the field named
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(load_scene("jud2014-compact").source).read_text().replace("baseline_mm = 110.0", "baseline_mm = 90.0"))
    r = CliRunner().invoke(main, ["design", "metrics", str(bad)])
    assert r.exit_code == 3, r.output
    assert "REFUSED" in r.output and "rig.baseline_mm" in r.output


@pytest.mark.cad
def test_design_metrics_printability_checks_the_exported_stl():
    """Jud's bottom mirror: watertight; its thinnest wall is the 2.3 mm of flange outside a bolt hole (45 - 41 -
    1.7 mm, the design's own clearance), found by the inward rays within their sampling; overhangs: the pocket's
    ceiling (a 36 x 34 mm bridge, less the 8 mm bore) at least; the cusp height reaches the layer height where the
    surface is level."""
    from mirrorlab.scene.metrics import MakeSettings, design_metrics, single_mirror_scene

    m = design_metrics(single_mirror_scene("jud2014-bottom"), printability=True, make=MakeSettings(layer_height_mm=0.1))
    p = m.printability["mirror"]
    assert p["watertight"] and p["winding_consistent"] and abs(p["volume_error_percent"]) < 0.1
    assert p["wall_thickness"]["ok"] and 2.3 - 1e-3 <= p["wall_thickness"]["min_mm"] < 4.0
    assert p["overhang"]["area_mm2"] >= 36 * 34 - 3.15 * 16
    # c = L |n_z|: the layer height itself where the surface is level (the vertex ring r0 = 10 mm, slope 0)
    assert p["cusp"]["max_um"] == pytest.approx(100.0, rel=1e-3) and 0 < p["cusp"]["min_um"] < 100.0
