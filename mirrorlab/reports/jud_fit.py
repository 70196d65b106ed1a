"""``mirrorlab report jud-fit``: the printed-sanded deformation against Jud et al. Table 1 on synthetic corners.

A rendered Table 1 costs about an hour, so the sanding parameters are judged (and with ``--search`` fitted)
on *synthetic* corners through the as-built rig, with the rendered table's calibration and test protocol:
the method is :mod:`mirrorlab.score.jud_fit` (synthetic tables, the :class:`~mirrorlab.score.jud_fit.Evaluator`
that keeps them in the work folder, the coordinate search, the targets).  This module runs its sections
(:data:`SECTIONS`, with :class:`JudFitSettings`) and writes ``jud-table1.md`` / ``.json``; the board poses and
every evaluated table are kept in the work folder, so a rerun redoes only what is new.

What the probes showed (results/realism/jud-table1.md lists them):

* the synthetic pipeline reproduces the rendered table with the old default values (seed 1, 50 + 50
  pairs: hyperbola:1/2/4/8 4.68/4.67/3.09/1.78 px against the renders' 4.60/4.72/3.21/1.70; train RMS
  within 0.02 px), so the renders' corner detection adds nothing that matters at this level;
* fewer than about 50 training boards leave azimuth gaps that the richer models do not generalise
  across (hyperbola:8 at 15 pairs: train 1.5 px, test 8.9 px), so table-level numbers need 50;
* a smooth low-harmonic asymmetry is mostly absorbed by the rig poses (0.2 mm of it: 0.5 px);
* hyperbola:4 holds harmonics 0, 1 and one phase of 2 (the Nyquist term its sample angles fix),
  hyperbola:8 both phases of 2, 3 and one of 4; with the old spectrum (flat to m of about 2.5, slope 2)
  m = 3, 4 carry as much slope as m = 2, which is why 8 hyperbolas beat 4 by a factor of two there;
  a steep spectrum (slope 8) and more radial modes (structure no model with two radial parameters per
  angle can follow) give Jud's pattern: a modest gain from 4 hyperbolas, none from 8.

Units: mm and rad inside; reprojection errors in px (full resolution).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

from ..score.jud_fit import (FIT_MODELS, FIT_PARAMS, JUD_TABLE1, TABLE_MODELS, Evaluator, Protocol, SearchResult,
                             coordinate_search, evaluated_sets, json_default, perturbed, sanding_spec, targets)
from ..serialize import DocumentResult

__all__ = ["SECTIONS", "JudFitSettings", "RenderedTable", "JudTarget", "JudFitReport", "jud_fit_report"]

#: the parts of the report, in the order they run (each is written out as soon as it is done)
SECTIONS = ("full", "fit", "verify", "sensitivity")


@dataclass(frozen=True)
class JudFitSettings:
    """What ``mirrorlab report jud-fit`` runs.

    Sections (:data:`SECTIONS`): ``full`` (every Table 1 model at ``full_pairs`` + ``full_pairs`` pairs on
    ``full_seeds``; the targets are judged on it), ``fit`` / ``verify`` (:data:`~mirrorlab.score.jud_fit.FIT_MODELS`
    at ``seed_pairs`` pairs on the fit and verification seeds), ``sensitivity`` (each of ``sensitivity_params``
    moved by +-``sensitivity_rel`` alone, ``sensitivity_models`` at ``sensitivity_pairs`` pairs).  Fewer than
    about 50 training pairs leave azimuth gaps between the boards that the richer models do not generalise
    across (measured: ``hyperbola:8`` at 15 pairs, train 1.5 px, test 8.9 px), so the table-level numbers use
    50.  ``noise_px``: corner noise (px per coordinate).  With ``search``,
    :func:`~mirrorlab.score.jud_fit.coordinate_search` from ``start`` (default: the spec file's values) on
    ``fit_seeds`` at ``seed_pairs`` pairs finds the parameters first (many hours).  ``rendered_table``: the
    rendered Table 1 (``mirrorlab report calibration``'s table JSON), the verification on renders;
    ``baseline``: the values before the fit (both skipped if absent)."""

    noise_px: float = 0.03
    fit_seeds: tuple[int, ...] = (1, 2, 3)
    verify_seeds: tuple[int, ...] = (4, 5, 6)
    seed_pairs: int = 50
    full_pairs: int = 50
    full_seeds: tuple[int, ...] = (1,)
    sensitivity_seeds: tuple[int, ...] = (1,)
    sensitivity_pairs: int = 15
    sensitivity_models: tuple[str, ...] = ("hyperbola:1", "hyperbola:4", "poly:6")
    sensitivity_params: tuple[str, ...] = FIT_PARAMS
    sensitivity_rel: float = 0.2
    sections: tuple[str, ...] = SECTIONS
    search: bool = False
    start: Mapping[str, Any] | None = None
    rendered_table: str | Path | None = "results/calibration/jud2014-compact.table.json"
    baseline: str | Path | None = "results/realism/jud-table1.baseline.json"

    def __post_init__(self) -> None:
        for sec in self.sections:
            if sec not in SECTIONS:
                raise ValueError(f"unknown section {sec!r} (known: {', '.join(SECTIONS)})")

    def protocol(self, pairs: int) -> Protocol:
        """The synthetic protocol of ``pairs`` + ``pairs`` pairs at this noise."""
        return Protocol(train_pairs=pairs, test_pairs=pairs, noise_px=self.noise_px)


@dataclass(frozen=True)
class RenderedTable:
    """The rendered Table 1 (``mirrorlab report calibration``'s table JSON, ``file``) for the report: test and
    train RMS per model (px) and the sanding values each mirror was rendered with (from the table's
    ``rendered_with``; empty for a table written before it recorded them)."""

    file: str
    pairs: int | None
    config_hash: str | None
    lenses: Mapping[str, Any] | None
    sanding: Mapping[str, Mapping[str, Any]]
    rows: Mapping[str, float | None]
    train_rows: Mapping[str, float | None]

    @classmethod
    def of(cls, table: Mapping[str, Any], file: str) -> "RenderedTable":
        rw = table.get("rendered_with") or {}
        sanding = {n: ((m.get("deformation") or {}).get("sanding") or {}) for n, m in (rw.get("mirrors") or {}).items()}
        return cls(file, table.get("pairs"), rw.get("config_hash"), rw.get("lenses"), sanding,
                   {r["model"]: r.get("test_px") for r in table["rows"]},
                   {r["model"]: r.get("train_px") for r in table["rows"]})

    def matches(self, params: Mapping[str, Any]) -> bool:
        """Whether every mirror was rendered with ``params`` (a table without its sanding values never is)."""
        return bool(self.sanding) and all(all(sd.get(n) == v for n, v in params.items()) for sd in self.sanding.values())

    def to_dict(self) -> dict[str, Any]:
        return {"file": self.file, "pairs": self.pairs, "config_hash": self.config_hash, "lenses": self.lenses,
                "sanding": dict(self.sanding), "rows": dict(self.rows), "train_rows": dict(self.train_rows)}


class JudTarget(NamedTuple):
    """One of the issue's targets (:func:`~mirrorlab.score.jud_fit.targets`): what, the value, whether it passed."""

    target: str
    value: Any
    passed: bool


@dataclass(frozen=True)
class JudFitReport(DocumentResult):
    """The jud-fit report (``jud-table1.json`` is :meth:`to_dict`): the evaluated sanding ``params`` and the
    targets judged on the synthetic full table (none when it was neither run nor kept)."""

    params: Mapping[str, Any]
    targets: tuple[JudTarget, ...]
    out_dir: str = ""
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | Path = "") -> "JudFitReport":
        return cls(dict(d["params"]), tuple(JudTarget(t["target"], t["value"], bool(t["pass"])) for t in d.get("targets", [])),
                   str(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report jud-fit`` prints: each target's verdict, then the files written."""
        return ([f"{'PASS' if t.passed else 'FAIL'}: {t.target}: {t.value}" for t in self.targets]
                + [f"wrote {self.out_dir}/jud-table1.md, jud-table1.json"])


def jud_fit_report(out_dir: str | Path = "results/realism", work_dir: str | Path = "runs/jud-fit",
                   settings: JudFitSettings | None = None, *, echo: Callable[[str], None] | None = None) -> JudFitReport:
    """Evaluate (and with ``settings.search`` fit) the default printed-sanded class against Jud et al. Table 1
    and Fig. 10 on synthetic corners; write ``jud-table1.md`` / ``.json`` to ``out_dir`` (after each section).
    The evaluated parameters are the default spec file's (``cad/deformations/objet-sanded.toml``) unless the
    search finds others; sections not run this time are kept from the previous report of the same parameters
    and noise."""
    st = settings or JudFitSettings()
    say = echo or (lambda m: None)
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = sanding_spec(None, 0).sanding
    params = {n: getattr(base, n) for n in FIT_PARAMS}
    doc: dict[str, Any] = {"schema": "mirrorlab.jud-fit/1", "noise_px": st.noise_px, "fit_seeds": list(st.fit_seeds),
                           "verify_seeds": list(st.verify_seeds), "sections_run": []}
    rendered = RenderedTable.of(json.loads(Path(st.rendered_table).read_text()), str(st.rendered_table)) \
        if st.rendered_table and Path(st.rendered_table).exists() else None
    if rendered is not None:
        doc["rendered"] = rendered.to_dict()
    if st.baseline and Path(st.baseline).exists():
        doc["baseline"] = json.loads(Path(st.baseline).read_text())
    if st.search:
        params = dict(_search(doc, Evaluator(st.protocol(st.seed_pairs), work_dir, say), {**params, **(st.start or {})},
                              st).params)
    doc["params"] = params
    if rendered is not None:
        ok = rendered.matches(params)
        doc["rendered"].update(sanding_matches=ok,
                               targets=targets({m: {"test_px": v} for m, v in rendered.rows.items()}, None) if ok else None)
    _keep_previous(doc, out / "jud-table1.json", st)
    doc["tried"] = evaluated_sets(work_dir)
    for sec in SECTIONS:
        if sec not in st.sections:
            continue
        say(f"section {sec}")
        if sec == "full":
            _run_full(doc, st, work_dir, say)
        elif sec == "sensitivity":
            _run_sensitivity(doc, st, work_dir, say)
        else:
            _run_seeds(doc, sec, st, work_dir, say)
        doc["sections_run"].append(sec)
        _write(out, doc, t_start)
    _write(out, doc, t_start)
    return JudFitReport.from_dict(doc, out_dir)


def _search(doc: dict[str, Any], ev: Evaluator, start: Mapping[str, Any], st: JudFitSettings) -> SearchResult:
    """The coordinate search from ``start`` on the fit seeds (its path into ``doc["search"]``)."""
    sr = coordinate_search(ev, start, FIT_PARAMS, st.fit_seeds)
    doc["search"] = {"start": dict(start), "path": [q.to_dict() for q in sr.path], "objective": sr.objective}
    return sr


def _keep_previous(doc: dict[str, Any], prev_p: Path, st: JudFitSettings) -> None:
    """Into ``doc``: the sections not run this time from the previous report, if it has the same parameters
    and noise (the full table with its targets)."""
    if not prev_p.exists():
        return
    prev = json.loads(prev_p.read_text())
    if prev.get("params") != doc["params"] or prev.get("noise_px") != st.noise_px:
        return
    for sec in SECTIONS:
        if sec not in st.sections and sec in prev:
            doc[sec] = prev[sec]
            doc["sections_run"].append(sec)
            if sec == "full":
                doc["targets"] = prev["targets"]


def _run_full(doc: dict[str, Any], st: JudFitSettings, work_dir: str | Path, say: Callable[[str], None]) -> None:
    """Every Table 1 model at the full protocol on ``full_seeds``, and the targets judged on it."""
    full = st.protocol(st.full_pairs)
    evf = Evaluator(full, work_dir, say)
    fm = evf.mean_table(doc["params"], st.full_seeds, TABLE_MODELS)
    doc["full"] = {"protocol": full.to_dict(), "seeds": list(st.full_seeds), "mean": fm.to_dict(),
                   "per_seed": {s: evf.table(doc["params"], s, TABLE_MODELS).to_dict() for s in st.full_seeds}}
    doc["targets"] = targets(fm.rows, fm.fig10_half_span_mm)


def _run_seeds(doc: dict[str, Any], key: str, st: JudFitSettings, work_dir: str | Path, say: Callable[[str], None]) -> None:
    """The ``fit`` or ``verify`` section (``key``): :data:`~mirrorlab.score.jud_fit.FIT_MODELS` on those seeds."""
    seeded = st.protocol(st.seed_pairs)
    mt = Evaluator(seeded, work_dir, say).mean_table(doc["params"], st.fit_seeds if key == "fit" else st.verify_seeds)
    doc[key] = {**mt.to_dict(), "protocol": seeded.to_dict()}


def _run_sensitivity(doc: dict[str, Any], st: JudFitSettings, work_dir: str | Path, say: Callable[[str], None]) -> None:
    """Each of ``sensitivity_params`` moved alone by -+``sensitivity_rel``, beside the evaluated values."""
    params = doc["params"]
    sp = st.protocol(st.sensitivity_pairs)
    ev = Evaluator(sp, work_dir, say)
    centre = ev.mean_table(params, st.sensitivity_seeds, st.sensitivity_models)
    rows = []
    for n in st.sensitivity_params:
        for rel in (-st.sensitivity_rel, st.sensitivity_rel):
            v = perturbed(n, params[n], rel)
            mt = ev.mean_table({**params, n: v}, st.sensitivity_seeds, st.sensitivity_models)
            rows.append({"param": n, "value": v, "rel": rel, "rows": mt.test_px, "fig10_half_span_mm": mt.fig10_half_span_mm})
    doc["sensitivity"] = {"protocol": sp.to_dict(), "seeds": list(st.sensitivity_seeds), "rel": st.sensitivity_rel,
                          "models": list(st.sensitivity_models), "centre": centre.test_px,
                          "centre_fig10_half_span_mm": centre.fig10_half_span_mm, "rows": rows}


def _write(out: Path, doc: dict[str, Any], t_start: float) -> None:
    doc["seconds"] = time.perf_counter() - t_start
    (out / "jud-table1.json").write_text(json.dumps(doc, indent=1, default=json_default) + "\n")
    (out / "jud-table1.md").write_text(_markdown(doc))


# -- jud-table1.md ------------------------------------------------------------------------------------

def _f(v, nd=2):
    return "n/a" if v is None else f"{v:.{nd}f}"


def _row_cells(rows: Mapping[str, Any], models: Sequence[str]) -> str:
    return " | ".join(_f((rows.get(m) or {}).get("test_px") if isinstance(rows.get(m), Mapping) else rows.get(m)) for m in models)


def _targets_table(ts: Sequence[Mapping[str, Any]]) -> list[str]:
    return ["| target | value | pass |", "|---|---|---|"] + [
        f"| {t['target']} | {t['value']} | {'PASS' if t['pass'] else 'FAIL'} |" for t in ts]


def _md_head(doc: Mapping[str, Any]) -> list[str]:
    L = ["# The printed-sanded class against Jud et al. Table 1 and Fig. 10 (synthetic corners)", "",
         "Regenerate: `mirrorlab report jud-fit --out results/realism` (see mirrorlab/reports/jud_fit.py; sections "
         f"in this report: {', '.join(doc['sections_run']) or 'none'}).  Corners: exact non-central projection through the "
         "as-built rig of `scenes/jud2014-compact.toml` (true deformed surfaces, the scene's assembly errors) of board poses "
         "drawn as the renders draw them (board seeds 101 / 202: the rendered table's poses), whole boards only, plus "
         f"Gaussian noise of {doc['noise_px']} px per coordinate (the calibration's detector on full-resolution f/2.5 "
         "renders).  Calibration from the CAD rig with the assembly prior, test RMS with the test boards re-estimated on "
         "the calibrated rig held fixed: the rendered table's functions (`calibrate_observations`, `fit_test_boards`).", "",
         "## Sanding parameters evaluated (`cad/deformations/objet-sanded.toml`)", "",
         "| parameter | value |", "|---|---|"]
    return L + [f"| {n} | {v:g} |" for n, v in doc["params"].items()]


def _md_table1(doc: Mapping[str, Any]) -> list[str]:
    """The full Table 1 beside the paper, the rendered table and the values before the fit."""
    rd = doc.get("rendered") or {}
    rend = rd.get("rows", {}) if rd.get("sanding_matches") else {}     # rendered with the evaluated values
    basel = (doc.get("baseline") or {}).get("rows", {})
    rend_before = {m: r.get("test_px") for m, r in ((doc.get("baseline") or {}).get("rendered_rows") or {}).items()}
    fu = doc["full"]
    fm = fu["mean"]["rows"]
    L = ["", f"## Table 1 at {fu['protocol']['train_pairs']} + {fu['protocol']['test_pairs']} pairs, deformation seed(s) "
         f"{', '.join(map(str, fu['seeds']))}", "",
         "| model | paper (px) | synthetic test (px) | / paper | synthetic train (px) | rendered test (px) | / paper | "
         "before the fit: synthetic (px) | before the fit: rendered (px) |", "|---|---|---|---|---|---|---|---|---|"]
    for m in TABLE_MODELS:
        r = fm.get(m, {})
        t = r.get("test_px")
        rt = rend.get(m)
        L.append(f"| {m} | {JUD_TABLE1[m]:.2f} | {_f(t)} | {_f(t / JUD_TABLE1[m] if t else None)} | "
                 f"{_f(r.get('train_px'))} | {_f(rt)} | {_f(rt / JUD_TABLE1[m] if rt else None)} | "
                 f"{_f((basel.get(m) or {}).get('test_px'))} | {_f(rend_before.get(m))} |")
    lens = ", ".join(f"{c} " + ("pinhole" if v is None else f"f/{v['f_number']:g} at {v['focus_distance_mm']:g} mm")
                     for c, v in (rd.get("lenses") or {}).items())
    L += ["", "Rendered test: " + (f"`{rd['file']}` ({rd['pairs']} + {rd['pairs']} pairs, full resolution, corners detected; "
          f"rendered with these sanding values, lenses {lens or 'n/a'}, the class's rough chrome; config {rd.get('config_hash')}), "
          "the verification on renders." if rend else
          "no rendered table with these sanding values (`mirrorlab report calibration` renders and writes it)."),
          "Before the fit: the old default values (synthetic: `jud-table1.baseline.json`, the same functions, seed 1, "
          "50 + 50 pairs; rendered: the rendered table then, pinhole renders).", "",
          "## Targets (synthetic)", ""] + _targets_table(doc["targets"])
    if rd.get("targets"):
        L += ["", "## Targets (on renders)", ""] + _targets_table(rd["targets"])
    L += ["", "Fig. 10 half span: the largest |deviation| from the rotational average of a least-squares four-hyperbola "
          "fit (eq. 1, the design's r0) of the true surface over the stereo band, averaged over both mirrors and seeds.", "",
          "| seed | mirror | four hyperbolas min / max (mm) | true surface min / max (mm) |", "|---|---|---|---|"]
    for sd, t in fu["per_seed"].items():
        for n, e in t["fig10"].items():
            L.append(f"| {sd} | {n} | {e['four_hyperbolas']['min_mm']:+.3f} / {e['four_hyperbolas']['max_mm']:+.3f} | "
                     f"{e['truth']['min_mm']:+.3f} / {e['truth']['max_mm']:+.3f} |")
    return L


def _md_seed_tables(doc: Mapping[str, Any]) -> list[str]:
    """The fit and verification seeds' tables."""
    L: list[str] = []
    for key, title in (("fit", "Fit seeds"), ("verify", "Verification seeds")):
        L += ["", f"## {title}"]
        if key not in doc:
            L += ["", "Not run this time."]
            continue
        mt = doc[key]
        pr = mt["protocol"]
        L += ["", f"{pr['train_pairs']} + {pr['test_pairs']} pairs, seeds {', '.join(map(str, mt['seeds']))}; test RMS (px).", "",
              "| seeds | " + " | ".join(FIT_MODELS) + " | Fig. 10 half span (mm) |", "|---|" + "---|" * (len(FIT_MODELS) + 1),
              "| paper | " + " | ".join(f"{JUD_TABLE1[m]:.2f}" for m in FIT_MODELS) + " | 0.25 |",
              "| mean | " + _row_cells(mt["rows"], FIT_MODELS) + f" | {mt['fig10_half_span_mm']:.3f} |"]
        for i, sd in enumerate(mt["seeds"]):
            L.append(f"| seed {sd} | " + " | ".join(_f(mt["rows"][m]["per_seed_test_px"][i]) for m in FIT_MODELS) + " | |")
    return L


def _md_sensitivity(doc: Mapping[str, Any]) -> list[str]:
    L = ["", "## Sensitivity"]
    if "sensitivity" not in doc:
        return L + ["", "Not run this time."]
    se = doc["sensitivity"]
    ms = se["models"]
    L += ["", f"Each parameter moved alone by +-{se['rel'] * 100:.0f} % (integers by at least one); seed(s) "
          f"{', '.join(map(str, se['seeds']))}, {se['protocol']['train_pairs']} + {se['protocol']['test_pairs']} pairs "
          "(cheap: read the directions, not the levels; fewer pairs inflate the test RMS of the flexible models).", "",
          "| parameter | value | " + " | ".join(ms) + " | Fig. 10 half span (mm) |", "|---|---|" + "---|" * (len(ms) + 1),
          "| (evaluated) | | " + " | ".join(_f(se["centre"][m]) for m in ms) + f" | {se['centre_fig10_half_span_mm']:.3f} |"]
    for r in se["rows"]:
        L.append(f"| {r['param']} | {r['value']:g} | " + " | ".join(_f(r["rows"][m]) for m in ms)
                 + f" | {r['fig10_half_span_mm']:.3f} |")
    return L


def _md_tried(doc: Mapping[str, Any]) -> list[str]:
    """Every parameter set evaluated in the work folder, and those of the baseline's logs."""
    L: list[str] = []
    if doc.get("tried"):
        ms = [m for m in TABLE_MODELS if any(m in e["rows"] for e in doc["tried"])]
        L += ["", "## Every parameter set evaluated in the work folder", "",
              "Sanding values that differ from the built-in defaults (amplitude 0.25, radial_variation 0.05, "
              "corner_harmonic 2.5, spectral_slope 2, radial_modes 4, spots 6, spot_size 3); test (train) RMS in px.  "
              "The values above were chosen from these by hand (see the module's notes); 15-pair sets show the "
              "azimuth-gap inflation of the test RMS.", "",
              "| sanding changed | seed | pairs | " + " | ".join(ms) + " |", "|---|---|---|" + "---|" * len(ms)]
        for e in doc["tried"]:
            cells = []
            for m in ms:
                r = e["rows"].get(m)
                cells.append("" if r is None else f"{_f(r['test_px'])} ({_f(r['train_px'])})")
            L.append(f"| {json.dumps(e['sanding_changed'])} | {e['seed']} | {e['pairs'][0]} + {e['pairs'][1]} | " + " | ".join(cells) + " |")
    logged = ((doc.get("baseline") or {}).get("probes_from_logs") or {})
    if logged.get("sets"):
        L += ["", "## Further sets (seed 1, 50 + 50 pairs) stopped before every model was done", "",
              f"From `jud-table1.baseline.json`: {logged.get('how', '')}.", "",
              "| sanding changed | test (train) px | reading |", "|---|---|---|"]
        for e in logged["sets"]:
            cells = "; ".join(f"{m} {_f(r['test_px'])} ({_f(r['train_px'])})" for m, r in e["rows"].items())
            L.append(f"| {json.dumps(e['sanding_changed'])} | {cells} | {e.get('reading', '')} |")
    return L


def _markdown(doc: Mapping[str, Any]) -> str:
    """``jud-table1.md`` from its JSON document."""
    L = _md_head(doc)
    L += _md_table1(doc) if "full" in doc else ["", "## Table 1", "", "Not run this time."]
    L += _md_seed_tables(doc) + _md_sensitivity(doc) + _md_tried(doc)
    if "search" in doc:
        L += ["", "## Search path", "", "| params | objective |", "|---|---|"]
        for q in doc["search"]["path"]:
            L.append(f"| {json.dumps(q['params'])} | {q['objective']:.4f} |")
    L += ["", f"Time of the last run (sections not run were kept): {doc['seconds'] / 60:.0f} min."]
    return "\n".join(L) + "\n"
