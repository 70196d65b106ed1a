"""Sweeps: specs and dotted fields, the content-hash cache, failed variants as rows, a killed worker retried,
Optuna asked and told, and the examples in examples/sweeps/ at tiny size."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from mirrorlab.errors import InputError
from mirrorlab.sweep.run import DIE_ONCE_ENV, run_sweep
from mirrorlab.sweep.spec import evaluate, load_spec, set_dotted, spec_from_dict, variant_scene_dict

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "sweeps"
TINY_FAN = {"fan": [24, 48], "distances_mm": [1000.0], "ranges_mm": [1000.0, 2000.0]}


def test_spec_errors_name_the_file_and_field(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\nscene = "jud2014-compact"\nlevel = "renders"\n[grid]\n"rig.baseline_mm" = [1.0]\n')
    with pytest.raises(InputError, match=r"bad\.toml: level: must be one of metrics, plan, render"):
        load_spec(p)
    p.write_text('name = "x"\nscene = "jud2014-compact"\n[grid]\n"rig.baseline_mm" = []\n')
    with pytest.raises(InputError, match=r"bad\.toml: grid\.rig\.baseline_mm: a grid axis is a non-empty list"):
        load_spec(p)
    p.write_text('name = "x"\nscene = "jud2014-compact"\n[metrics]\nfans = 3\n[grid]\n"rig.baseline_mm" = [1.0]\n')
    with pytest.raises(InputError, match=r"metrics\.fans: unknown option"):
        load_spec(p)


def test_dotted_fields_by_index_name_and_wildcard_and_expressions():
    d = {"rig": {"parts": [{"name": "standoff-0", "p0_mm": [1, 2, 3]}, {"name": "standoff-120", "p0_mm": [4, 5, 6]},
                           {"name": "robot-body", "p0_mm": [0, 0, 0]}], "cameras": [{"name": "a", "focal_mm": 6.0}]}}
    set_dotted(d, "rig.parts.standoff-*.p0_mm[2]", -9.0)
    assert [p["p0_mm"][2] for p in d["rig"]["parts"]] == [-9.0, -9.0, 0]
    set_dotted(d, "rig.cameras[0].focal_mm", 8.0)
    assert d["rig"]["cameras"][0]["focal_mm"] == 8.0
    with pytest.raises(InputError, match="no item named 'post'"):
        set_dotted(d, "rig.parts.post.p0_mm[0]", 1.0)
    assert evaluate("= -(rig.baseline_mm / 2 + 17)", {"rig.baseline_mm": 110.0}) == -72.0
    assert evaluate("= sqrt(design.*.profile.a ** 2 + 16)", {"design.*.profile.a": 3.0}) == 5.0
    with pytest.raises(InputError, match="not a parameter"):
        evaluate("= rig.height_mm * 2", {"rig.baseline_mm": 1.0})
    with pytest.raises(InputError, match="not allowed"):
        evaluate("= __import__('os')", {})


def test_the_baseline_example_moves_the_mirrors_with_the_baseline():
    """compact-baseline.toml: at 110 mm its variant is the scene file's own rig (vertices +-45, standoffs +-72)."""
    sp = load_spec(EXAMPLES / "compact-baseline.toml")
    d = variant_scene_dict(sp, {"rig.baseline_mm": 110.0})
    assert [m["vertex_mm"][2] for m in d["rig"]["mirrors"]] == [45.0, -45.0]
    assert d["rig"]["parts"][0]["p0_mm"][2] == -72.0 and d["rig"]["position_mm"][2] == 175.0
    d = variant_scene_dict(sp, {"rig.baseline_mm": 150.0})
    assert [m["vertex_mm"][2] for m in d["rig"]["mirrors"]] == [65.0, -65.0]


def _spec(tmp_path, values, extra: str = "") -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(f'''name = "t"
scene = "ozawa2023-vertical"
level = "metrics"
[grid]
"rig.baseline_mm" = {values}
[set]
"rig.mirrors.*.vertex_mm" = "= none"
[metrics]
fan = {TINY_FAN["fan"]}
distances_mm = {TINY_FAN["distances_mm"]}
ranges_mm = {TINY_FAN["ranges_mm"]}
[report]
figures = ["pair.overlap_deg", "pair.baseline_mm"]
{extra}''')
    return p


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv") as fh:
        return list(csv.DictReader(fh))


def test_sweep_caches_keeps_failures_as_rows_and_retries_a_killed_worker(tmp_path, monkeypatch):
    """Four variants of the Ozawa rig stacked by its baseline: 246 and 300 mm work, 60 mm puts the upper camera
    in the lower mirror (the rig check refuses it in the worker), -10 mm is not a baseline (refused while
    building the scene, before anything is submitted).  The first variant to run kills its worker: it is
    retried once and finishes.  A rerun runs nothing and starts no cluster; a changed spec runs only the change."""
    marker = tmp_path / "died"
    monkeypatch.setenv(DIE_ONCE_ENV, str(marker))
    out = tmp_path / "out"
    doc = run_sweep(_spec(tmp_path, [246.0, 300.0, 60.0, -10.0]), out, workers=2, progress=False)
    assert marker.is_file()                        # a worker was killed ...
    rows = _rows(out)
    by = {float(r["rig.baseline_mm"]): r for r in rows}
    assert by[246.0]["status"] == "ok" and by[300.0]["status"] == "ok"     # ... and its variant retried
    assert float(by[246.0]["pair.baseline_mm"]) == pytest.approx(246.0)
    assert by[60.0]["status"] == "failed" and "rig check" in by[60.0]["reason"]
    assert by[-10.0]["status"] == "failed" and "baseline_mm" in by[-10.0]["reason"]
    assert doc.counts.to_dict() == {"ok": 2, "failed": 2, "error": 0, "cached": 0, "ran": 3, "rejected": 1}
    for r in rows[:3]:
        run_dir = out / "variants" / r["hash"]
        assert (run_dir / "variant.json").is_file() and (run_dir / "result.json").is_file()
    assert (out / "results.parquet").is_file() and (out / "figures.png").is_file()
    # the rerun: everything cached, no cluster
    doc2 = run_sweep(_spec(tmp_path, [246.0, 300.0, 60.0, -10.0]), out, workers=2, progress=False)
    assert doc2.counts.ran == 0 and doc2.cluster_start_seconds == 0.0
    assert [r["status"] for r in _rows(out)] == [r["status"] for r in rows]
    # one value changed: only that variant runs
    doc3 = run_sweep(_spec(tmp_path, [246.0, 280.0, 60.0, -10.0]), out, workers=2, progress=False)
    assert doc3.counts.ran == 1 and doc3.counts.rejected == 1
    assert {float(r["rig.baseline_mm"]) for r in _rows(out) if r["cached"] == "True"} == {246.0, 60.0}


def test_optimise_asks_and_tells_optuna(tmp_path):
    p = _spec(tmp_path, [246.0], extra="""
[optimise]
trials = 4
batch = 2
sampler = "tpe"
seed = 3
objectives = [["pair.overlap_deg", "max"]]
[optimise.params."rig.baseline_mm"]
low = 150.0
high = 300.0
""")
    sp = load_spec(p)
    assert sp.optimise.sampler_name == "tpe"
    out = tmp_path / "opt"
    doc = run_sweep(sp, out, workers=2, progress=False)
    rows = _rows(out)
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    assert all(150.0 <= float(r["rig.baseline_mm"]) <= 300.0 for r in rows)
    assert (out / "optuna.journal").is_file() and (out / "optuna.best.json").is_file()
    assert doc.counts.ok == 4
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    study = optuna.load_study(study_name="t", storage=JournalStorage(JournalFileBackend(str(out / "optuna.journal"))))
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 4       # every trial was told its value: the overlap figure of its row
    by_trial = {int(r["trial"]): r for r in rows}
    for t in done:
        r = by_trial[t.number]
        assert float(r["rig.baseline_mm"]) == pytest.approx(t.params["rig.baseline_mm"], rel=1e-12)
        assert t.values[0] == pytest.approx(float(r["pair.overlap_deg"]), rel=1e-12)
    # the journal continues the study: two more trials
    sp2 = spec_from_dict({**sp.raw, "optimise": {**sp.raw["optimise"], "trials": 6}}, source=str(p))
    run_sweep(sp2, out, workers=2, progress=False)
    assert len(_rows(out)) == 6


@pytest.mark.parametrize("example", ["compact-baseline", "small-robot-ab", "compact-optimise"])
def test_the_examples_run_at_tiny_size(tmp_path, example):
    """Each example spec in examples/sweeps/, its first three variants (or trials), with a coarser fan of rays."""
    sp = load_spec(EXAMPLES / f"{example}.toml")
    raw = {**sp.raw, "metrics": {**(sp.raw.get("metrics") or {}), **TINY_FAN}}
    if "optimise" in raw:
        raw["optimise"] = {**raw["optimise"], "batch": 2}
    doc = run_sweep(spec_from_dict(raw, source=sp.source), tmp_path / example, workers=2, progress=False, limit=3)
    rows = _rows(tmp_path / example)
    assert len(rows) == 3 and doc.counts.error == 0
    assert sum(r["status"] == "ok" for r in rows) >= 2
    if example == "small-robot-ab":
        # each variant's camera at its design's outer focus b + c (a derived viewpoint follows a and b)
        import json

        from mirrorlab.scene.realise import realise
        from mirrorlab.scene.scene import Scene

        for r in rows:
            v = json.loads((tmp_path / example / "variants" / r["hash"] / "variant.json").read_text())
            rr = realise(Scene.from_dict(v["scene"]), deform=False, assembly=False)
            for c in rr.cameras.values():
                p = rr.mirrors[c.mirror].design.profile
                assert rr.T_mirror_cam(c.name)[2, 3] == pytest.approx(p.b + p.c, abs=1e-9)
