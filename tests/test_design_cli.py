"""`mirrorlab cad validate` (only the design's checks) and `scene describe --json`."""

from __future__ import annotations

import json
import re
from pathlib import Path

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
