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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

from ..serialize import DocumentResult, read_json, write_json_atomic

__all__ = ["design_report", "DesignReport", "SweepLine", "EXAMPLES"]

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


class SweepLine(NamedTuple):
    """One example sweep in ``design.json``: its variants, their counts by status and outcome, its time (s)."""

    variants: int
    counts: Mapping[str, int]
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        return {"variants": self.variants, "counts": dict(self.counts), "seconds": self.seconds}


@dataclass(frozen=True)
class DesignReport(DocumentResult):
    """The design report (``design.json`` is :meth:`to_dict`): each seed rig's figures of merit and each
    example sweep's counts; ``out_dir`` as the caller named it."""

    sweeps: Mapping[str, SweepLine]
    out_dir: str = ""
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | Path = "") -> "DesignReport":
        return cls({n: SweepLine(s["variants"], dict(s["counts"]), s["seconds"]) for n, s in d["sweeps"].items()},
                   str(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report design`` prints."""
        return ([f"{name}: {s.variants} variants, {dict(s.counts)}" for name, s in self.sweeps.items()]
                + [f"wrote {self.out_dir}/design.md, design.json"])


def design_report(out_dir: str | Path = "results/design", *, workers: int = 2,
                  echo: Callable[[str], None] | None = None) -> DesignReport:
    """The seed rigs' figures of merit and the example sweeps (``workers`` processes) into ``out_dir``, with
    ``design.md`` / ``design.json`` beside."""
    say = echo or (lambda m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {"schema": "mirrorlab.design-report/1", "rigs": {}, "sweeps": {}}
    md = ["# The design loop: figures of merit and example sweeps", "",
          "Regenerate with `mirrorlab report design --out results/design` (the example sweeps reuse their caches;",
          "from scratch about a minute on 2 cores).  Figures from the nominal rigs (design surfaces, no assembly",
          "errors), occlusion by the rigs' own solids (`mirrorlab/scene/metrics.py`).", ""]
    md += ["## The seed rigs", ""]
    for name in SEED_RIGS:
        doc["rigs"][name], lines = _seed_rig(name, out)
        md += lines
    for ex in EXAMPLES:
        line, lines = _example_sweep(ex, out, workers, say)
        doc["sweeps"][ex] = line.to_dict()
        md += lines
    write_json_atomic(out / "design.json", doc)
    (out / "design.md").write_text("\n".join(md) + "\n")
    return DesignReport.from_dict(doc, out_dir)


def _seed_rig(name: str, out: Path) -> tuple[dict[str, Any], list[str]]:
    """``name``'s figures of merit (``NAME.metrics.json`` and its plots in ``out``): its ``design.json`` entry
    and its section of ``design.md``."""
    from ..scene.metrics import design_metrics
    from ..scene.metrics_plots import metrics_plots

    t0 = time.perf_counter()
    m = design_metrics(name)
    write_json_atomic(out / f"{name}.metrics.json", m.to_dict())
    metrics_plots(m, out, stem=f"{name}.metrics")
    entry = {"seconds": time.perf_counter() - t0, "figures": m.figures()}
    md = [f"`mirrorlab design metrics {name} --json results/design/{name}.metrics.json --plots results/design`:", "", "```"]
    md += m.summary_lines() + ["```", ""]
    md += [f"![coverage]({name}.metrics.coverage.png) ![depth]({name}.metrics.depth.png)", ""]
    return entry, md


def _example_sweep(ex: str, out: Path, workers: int, say: Callable[[str], None]) -> tuple[SweepLine, list[str]]:
    """The example sweep ``ex`` into ``out/EX`` (its caches reused): its counts and its section of ``design.md``."""
    from ..sweep.run import run_sweep
    from ..sweep.spec import load_spec

    spec = _examples_dir() / f"{ex}.toml"
    sp = load_spec(spec)
    say(f"sweep {ex}")
    s = run_sweep(spec, out / ex, workers=workers, echo=say, progress=False)
    c = s.counts
    with open(out / ex / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    params = list(sp.params)
    figs = list(sp.figures)
    md = [f"## {ex}", "", sp.raw.get("description", ""), "",
          f"`mirrorlab sweep examples/sweeps/{ex}.toml --out results/design/{ex}`: {s.variants} variants, "
          f"{c.ok} ok, {c.failed} failed, {c.error} errors; this run {s.seconds:.1f} s ({c.cached} cached, {c.ran} ran).", ""]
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
    return SweepLine(s.variants, c.to_dict(), s.seconds), md
