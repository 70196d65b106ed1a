"""The package's shape (scripts/code_metrics.py): no import cycle, no private import across packages, the stages that
read datasets never import the renderer, a command line that only parses, calls and prints, short functions, typed
results; and one reader of CALIB.json.  The counters are checked on a small package with the faults planted."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _metrics():
    spec = importlib.util.spec_from_file_location("code_metrics", ROOT / "scripts" / "code_metrics.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod            # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_the_counters_find_planted_faults(tmp_path):
    cm = _metrics()
    pkg = tmp_path / "mirrorlab"
    for sub in ("stereo", "render", "calibrate"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "stereo" / "a.py").write_text("from ..render.b import x\nfrom ..calibrate.c import _hidden\n")
    (pkg / "render" / "b.py").write_text("from ..stereo.a import y\nx = 1\n")
    (pkg / "calibrate" / "c.py").write_text("from typing import Any\n_hidden = 1\n"
                                            "def f() -> dict[str, Any]:\n    return {}\n"
                                            "def g_dict() -> dict[str, Any]:\n    return {}\n"
                                            "def long():\n" + "    x = 1\n" * 80)
    (pkg / "cli.py").write_text('d = {}\nd["a"]\nd.get("b")\nd.get(k)\n')
    c = cm.measure(tmp_path).counts()
    assert c["import_cycles"] == 1 and c["private_cross_package_imports"] == 1 and c["render_imports_from_readers"] == 1
    assert c["cli_string_key_lookups"] == 2 and c["functions_over_80_lines"] == 1 and c["dict_returning_functions"] == 1


def test_the_package_keeps_its_shape():
    """The limits the issue on the newer stages' seams set (scripts/code_metrics.LIMITS)."""
    cm = _metrics()
    m = cm.measure(ROOT)
    c = m.counts()
    over = {k: (c[k], v) for k, v in cm.LIMITS.items() if c[k] > v}
    assert not over, (over, m.cycles, m.private, m.render_imports, sorted(m.long_functions, reverse=True)[:10])


def test_one_module_reads_and_writes_calib_json():
    """The calibration's schemas are named in mirrorlab/calibrate/calibration.py alone, and nothing else turns a
    CALIB.json's ``state`` into a rig (every consumer goes through Calibration)."""
    pattern = re.compile(r"mirrorlab\.calibration(-single)?/1|Rig(Model|State)\.from_dict\(")
    owners = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "mirrorlab").rglob("*.py")
                    if pattern.search(p.read_text()))
    assert owners == ["mirrorlab/calibrate/calibration.py"], owners
