"""``results/design/``: the design loop's reference results (``mirrorlab report design``).

* each seed rig's figures of merit (``SCENE.metrics.json`` and its three plots);
* the example sweeps of ``examples/sweeps/`` at the metrics level (``compact-baseline``, ``small-robot-ab``,
  ``compact-optimise``), each in its own folder as ``mirrorlab sweep`` writes it (tables, plots, every
  variant's run directory);
* ``design.md`` / ``design.json``: the tables beside each other, with the timings the sweeps recorded.

A rerun reuses the sweeps' caches (an unchanged example runs nothing).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any, Callable

from ..serialize import read_json, write_json_atomic

__all__ = ["design_report", "EXAMPLES"]

EXAMPLES = ("compact-baseline", "small-robot-ab", "compact-optimise")
SEED_RIGS = ("jud2014-compact", "ozawa2023-vertical")


def _examples_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "examples" / "sweeps"


def _fmt(v: Any, nd: int = 3) -> str:
    if v in (None, ""):
        return "-"
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f"{x:.{nd}g}"


def _table(rows: list[dict[str, str]], cols: list[str], nd: int = 3) -> list[str]:
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(_fmt(r.get(c), nd) if c not in ("status", "reason") else (r.get(c) or "")[:90]
                                     for c in cols) + " |")
    return out


def design_report(out_dir: str | Path = "results/design", workers: int = 2,
                  echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    from ..sweep.metrics import design_metrics, metrics_lines
    from ..sweep.plots import metrics_plots
    from ..sweep.run import run_sweep
    from ..sweep.spec import load_spec

    say = echo or (lambda m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {"schema": "mirrorlab.design-report/1", "rigs": {}, "sweeps": {}}
    md = ["# The design loop: figures of merit and example sweeps", "",
          "Regenerate with `mirrorlab report design --out results/design` (the example sweeps reuse their caches;",
          "from scratch about a minute on 2 cores).  Figures from the nominal rigs (design surfaces, no assembly",
          "errors), occlusion by the rigs' own solids (`mirrorlab/sweep/metrics.py`).", ""]
    md += ["## The seed rigs", ""]
    for name in SEED_RIGS:
        t0 = time.perf_counter()
        m = design_metrics(name)
        write_json_atomic(out / f"{name}.metrics.json", m.to_dict())
        metrics_plots(m, out, stem=f"{name}.metrics")
        doc["rigs"][name] = {"seconds": time.perf_counter() - t0, "figures": m.figures()}
        md += [f"`mirrorlab design metrics {name} --json results/design/{name}.metrics.json --plots results/design`:", "", "```"]
        md += metrics_lines(m) + ["```", ""]
        md += [f"![coverage]({name}.metrics.coverage.png) ![depth]({name}.metrics.depth.png)", ""]
    for ex in EXAMPLES:
        spec = _examples_dir() / f"{ex}.toml"
        sp = load_spec(spec)
        say(f"sweep {ex}")
        s = run_sweep(spec, out / ex, workers=workers, echo=say, progress=False)
        prev = doc["sweeps"].get(ex, {})
        doc["sweeps"][ex] = {"variants": s["variants"], "counts": s["counts"], "seconds": s["seconds"], **prev}
        with open(out / ex / "results.csv") as fh:
            rows = list(csv.DictReader(fh))
        params = list(sp.params)
        figs = list(sp.figures)
        md += [f"## {ex}", "", sp.raw.get("description", ""), "",
               f"`mirrorlab sweep examples/sweeps/{ex}.toml --out results/design/{ex}`: {s['variants']} variants, "
               f"{s['counts'].get('ok', 0)} ok, {s['counts'].get('failed', 0)} failed, "
               f"{s['counts'].get('error', 0)} errors; this run {s['seconds']:.1f} s "
               f"({s['counts'].get('cached', 0)} cached, {s['counts'].get('ran', 0)} ran).", ""]
        md += _table(rows, (["trial"] if sp.optimise else []) + params + ["status"] + figs)
        md += ["", f"![figures]({ex}/figures.png)" + (f" ![pareto]({ex}/pareto.png)" if (out / ex / "pareto.png").is_file() else ""), ""]
        if sp.optimise and (out / ex / "optuna.best.json").is_file():
            best = read_json(out / ex / "optuna.best.json")
            md += ["Pareto-optimal trials (Optuna's best trials): " + "; ".join(
                f"#{t['number']}: " + ", ".join(f"{k} {v:.4g}" for k, v in t["params"].items()) + " -> "
                + ", ".join(f"{v:.4g}" for v in t["values"]) for t in best["best_trials"]), ""]
        fails = [r for r in rows if r["status"] != "ok"]
        if fails:
            md += ["Failed variants (rows with their reasons): " + "; ".join(
                f"variant {r['variant']}: {(r['reason'] or '')[:160]}" for r in fails), ""]
    write_json_atomic(out / "design.json", doc)
    (out / "design.md").write_text("\n".join(md) + "\n")
    return doc
