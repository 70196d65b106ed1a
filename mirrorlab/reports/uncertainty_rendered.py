"""``mirrorlab report uncertainty-rendered``: the calibration's predicted uncertainty against the truth on renders.

Per seed k = 1..N: a copy of the scene whose assembly errors and manufacturing use seed k (so every seed
is another as-built rig), a training and a test set rendered with the scene's defaults (board poses of
seeds ``100 + k`` and ``200 + k``), ``mirrorlab calibrate`` then ``mirrorlab score``.  Each figure the
score reports beside its ``_predicted`` twin (the calibration's own covariance: pixel noise from the
residuals, the pose prior's pull) gives a ratio measured / predicted per seed; the table has their RMS
over the seeds (the issue's band: 0.5-1.5) and the bias ``sqrt(mean measured^2 - mean predicted^2)``,
the part the covariance does not explain (model error and render effects beyond pixel noise).

The synthetic counterpart (exact projection plus noise, 20 seeds) is :mod:`.uncertainty`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..serialize import DocumentResult

__all__ = ["RenderedValidation", "UncertaintyRenderedReport", "rendered_validation", "rendered_ratios", "seed_row",
           "seeded_scene", "uncertainty_rendered_report"]

#: (label, measured key, predicted key) of the per-mirror figures of SCORE.json
MIRROR_FIGURES = (("height rms (um)", "height_rms_um", "height_rms_predicted_um"),
                  ("piston (um)", "piston_um", "piston_predicted_um"),
                  ("shape rms (um)", "shape_rms_um", "shape_rms_predicted_um"),
                  ("normals (mrad)", "normal_rms_mrad", "normal_rms_predicted_mrad"))


def _f(v, fmt: str = ".3f") -> str:
    """``v`` formatted, or n/a for a figure the score could not give (None)."""
    return "n/a" if v is None else format(v, fmt)


def seed_row(score: dict[str, Any], seed: int, calib: dict[str, Any] | None = None) -> dict[str, Any]:
    """One seed's measured and predicted figures from a SCORE.json document (and its CALIB.json)."""
    row: dict[str, Any] = {"seed": seed, "model": score.get("model"),
                           "test_px": score.get("test_reprojection_rms_px"),
                           "test_px_predicted": score.get("test_reprojection_rms_predicted_px"),
                           "triangulation_mm": score.get("triangulation_rms_mm"),
                           "triangulation_predicted_mm": score.get("triangulation_rms_predicted_mm"), "mirrors": {}}
    if calib is not None:
        row["train_px"] = calib.get("train_reprojection_rms_px")
        row["converged"] = calib.get("converged")
        row["sigma_px_estimated"] = (calib.get("uncertainty") or {}).get("sigma_px")
    for n, e in (score.get("mirrors") or {}).items():
        row["mirrors"][n] = {k: e.get(k) for _l, a, b in MIRROR_FIGURES for k in (a, b)}
    return row


def rendered_ratios(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per figure: RMS over seeds of measured / predicted, the RMS of each, and the bias
    ``sqrt(max(mean measured^2 - mean predicted^2, 0))``; a piston is signed, so its ratio uses its size.
    Seeds where a figure is missing (None) are left out of that figure and counted."""
    ok = [r for r in rows if "failed" not in r]
    pairs: dict[str, list[tuple[Any, Any]]] = {
        "test reprojection (px)": [(r["test_px"], r["test_px_predicted"]) for r in ok],
        "triangulation (mm)": [(r["triangulation_mm"], r["triangulation_predicted_mm"]) for r in ok]}
    names = sorted({n for r in ok for n in r["mirrors"]})
    for n in names:
        for label, a, b in MIRROR_FIGURES:
            pairs[f"{n}: {label}"] = [(r["mirrors"].get(n, {}).get(a), r["mirrors"].get(n, {}).get(b)) for r in ok]
    out: dict[str, dict[str, Any]] = {}
    for k, v in pairs.items():
        good = [(abs(float(m)), float(p)) for m, p in v if m is not None and p is not None and p > 0]
        if not good:
            out[k] = {"n": 0, "missing": len(v)}
            continue
        m, p = np.array(good).T
        out[k] = {"n": len(good), "missing": len(v) - len(good),
                  "measured_rms": float(np.sqrt(np.mean(m ** 2))), "predicted_rms": float(np.sqrt(np.mean(p ** 2))),
                  "ratio_rms": float(np.sqrt(np.mean((m / p) ** 2))),
                  "ratios": [float(x) for x in m / p],
                  "bias": float(np.sqrt(max(np.mean(m ** 2) - np.mean(p ** 2), 0.0)))}
    return out


def seeded_scene(scene: str, seed: int):
    """The scene with its assembly errors and manufacturing drawn with ``seed`` (another as-built rig)."""
    from ..scene.scene import load_scene

    sc = load_scene(scene)
    return replace(sc, assembly=replace(sc.assembly, seed=seed), deformation=replace(sc.deformation, seed=seed))


@dataclass(frozen=True)
class RenderedValidation:
    """:func:`rendered_validation`: ``seeds`` as-built rigs of ``scene``, ``pairs`` + ``test_pairs`` pairs at
    ``scale``, calibrated as ``model`` in ``work_dir``; per seed its row (:func:`seed_row`; ``failed``: why),
    per figure the ratios (:func:`rendered_ratios`)."""

    scene: str
    model: str
    seeds: int
    pairs: int
    test_pairs: int
    scale: float
    work_dir: str
    rows: tuple[Mapping[str, Any], ...]
    ratios: Mapping[str, Mapping[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {"scene": self.scene, "model": self.model, "seeds": self.seeds, "pairs": self.pairs,
                "test_pairs": self.test_pairs, "scale": self.scale, "work_dir": self.work_dir, "rows": list(self.rows),
                "ratios": dict(self.ratios)}


def rendered_validation(scene: str = "ozawa2023-vertical", *, seeds: int = 5, pairs: int = 12, test_pairs: int = 6,
                        scale: float = 0.5, model: str = "hyperbola:1", work_dir: str | Path = "runs/seeds",
                        echo: Callable[[str], None] | None = None) -> RenderedValidation:
    """Render, calibrate and score ``seeds`` as-built rigs of ``scene`` (resumable: datasets and corner
    detections already in ``work_dir`` are kept; the calibrations are solved again); returns the rows and
    :func:`rendered_ratios`.
    A seed whose render, calibration or score fails is a row with its reason."""
    say = echo or (lambda m: None)
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    rows = [_seed(scene, k, work, pairs=pairs, test_pairs=test_pairs, scale=scale, model=model, say=say)
            for k in range(1, seeds + 1)]
    return RenderedValidation(scene, model, seeds, pairs, test_pairs, scale, str(work), tuple(rows), rendered_ratios(rows))


def _seed(scene: str, k: int, work: Path, *, pairs: int, test_pairs: int, scale: float, model: str,
          say: Callable[[str], None]) -> Mapping[str, Any]:
    """Seed ``k`` of :func:`rendered_validation`: its row."""
    from ..calibrate.dataset import calibrate_dataset
    from ..render.dataset import render_dataset
    from ..score import score_calibration
    from .calibration import model_slug

    t0 = time.perf_counter()
    sc = seeded_scene(scene, k)
    tag = Path(scene).stem
    train, test = work / f"{tag}-s{k}-train", work / f"{tag}-s{k}-test"
    cal_p = work / f"{tag}-s{k}.{model_slug(model)}.calib.json"
    sc_p = work / f"{tag}-s{k}.{model_slug(model)}.score.json"
    try:
        say(f"seed {k}: render {train} ({pairs} pairs) and {test} ({test_pairs} pairs) at scale {scale}")
        render_dataset(sc, train, pairs=pairs, scale=scale, seed=100 + k, maps=False, echo=say)
        render_dataset(sc, test, pairs=test_pairs, scale=scale, seed=200 + k, maps=False, echo=say)
        cal = calibrate_dataset(train, model, cal_p, echo=say, plot=False)
        if not cal.ok:
            say(f"seed {k}: calibration failed ({cal.reason})")
            return {"seed": k, "failed": f"calibration: {cal.reason}"}
        s = score_calibration(cal_p, test, sc_p, echo=say, plot=False)
    except Exception as e:  # noqa: BLE001 - one seed's failure is a row with its reason, not the end of the sweep
        say(f"seed {k}: failed ({type(e).__name__}: {e})")
        return {"seed": k, "failed": f"{type(e).__name__}: {e}"}
    row = seed_row(s.document, k, json.loads(cal_p.read_text()))
    row["seconds"] = time.perf_counter() - t0
    row["calibration"], row["score"] = str(cal_p), str(sc_p)
    mt = ", ".join(f"{n} piston {_f(e['piston_um'], '+.1f')} um (sigma {_f(e['piston_predicted_um'], '.1f')}), shape "
                   f"{_f(e['shape_rms_um'], '.2f')} (pred {_f(e['shape_rms_predicted_um'], '.2f')})" for n, e in row["mirrors"].items())
    say(f"seed {k}: test {_f(row['test_px'])} px (pred {_f(row['test_px_predicted'])}), triangulation "
        f"{_f(row['triangulation_mm'], '.2f')} mm (pred {_f(row['triangulation_predicted_mm'], '.2f')}); {mt} "
        f"[{row['seconds']:.0f} s]")
    return row


@dataclass(frozen=True)
class UncertaintyRenderedReport(DocumentResult):
    """The rendered validation report (``uncertainty-rendered.json`` is :meth:`to_dict`); ``markdown``: the
    ``uncertainty-rendered.md`` written beside."""

    scene: str
    model: str
    ratios: Mapping[str, Mapping[str, Any]]
    markdown: Path
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], markdown: str | Path = "uncertainty-rendered.md") -> "UncertaintyRenderedReport":
        return cls(d["scene"], d["model"], dict(d["ratios"]), Path(markdown), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report uncertainty-rendered`` prints."""
        return [f"wrote {self.markdown} and uncertainty-rendered.json"]


def uncertainty_rendered_report(out_dir: str | Path = "results/calibration", scene: str = "ozawa2023-vertical", *,
                                seeds: int = 5, pairs: int = 12, test_pairs: int = 6, scale: float = 0.5,
                                model: str = "hyperbola:1", work_dir: str | Path = "runs/seeds",
                                echo: Callable[[str], None] | None = None) -> UncertaintyRenderedReport:
    """Write ``uncertainty-rendered.md`` / ``.json`` into ``out_dir`` (:func:`rendered_validation`)."""
    from ..serialize import write_json_atomic

    t0 = time.perf_counter()
    v = rendered_validation(scene, seeds=seeds, pairs=pairs, test_pairs=test_pairs, scale=scale, model=model,
                            work_dir=work_dir, echo=echo)
    cmd = (f"mirrorlab report uncertainty-rendered --out {out_dir} --scene {scene} --seeds {seeds} --pairs {pairs} "
           f"--test-pairs {test_pairs} --scale {scale} --model {model} --work {work_dir}")
    doc = {**v.to_dict(), "seconds": time.perf_counter() - t0, "command": cmd}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "uncertainty-rendered.json", doc)
    (out / "uncertainty-rendered.md").write_text(_markdown(doc, work_dir))
    return UncertaintyRenderedReport.from_dict(doc, out / "uncertainty-rendered.md")


def _markdown(doc: Mapping[str, Any], work_dir: str | Path | None = None) -> str:
    """``uncertainty-rendered.md`` from its JSON document (``work_dir`` as given, default the document's)."""
    scene, model, seeds, pairs, test_pairs, scale = (doc[k] for k in ("scene", "model", "seeds", "pairs", "test_pairs", "scale"))
    cmd = doc["command"]
    L = [f"# Calibration uncertainty on renders: {scene}, {model}, {seeds} seeds", "",
         f"Regenerate: `{cmd}` ({doc['seconds'] / 60:.0f} min on 2 cores this time; datasets kept in "
         f"{doc['work_dir'] if work_dir is None else work_dir}).", "",
         f"Per seed k: the scene with assembly errors and manufacturing of seed k, {pairs} training and {test_pairs} test pairs "
         f"rendered with the scene's defaults at scale {scale} (board seeds 100 + k, 200 + k), corners detected, `mirrorlab "
         "calibrate` then `mirrorlab score`. Predicted: the calibration's own covariance (pixel noise from its residuals "
         "with the degrees-of-freedom correction, and the pose prior's pull), as SCORE.json's `_predicted` figures. "
         "Ratio: RMS over seeds of measured / predicted (the issue's band for renders: 0.5-1.5; a piston is one sample per "
         "seed and mirror, its size is used). Bias: sqrt(mean measured^2 - mean predicted^2), what the covariance does not "
         "explain.", "",
         "| figure | seeds | measured (RMS) | predicted (RMS) | ratio | per seed | bias |", "|---|---|---|---|---|---|---|"]
    for k, e in doc["ratios"].items():
        if not e.get("n"):
            L.append(f"| {k} | 0 | n/a | n/a | n/a | n/a | n/a |")
            continue
        L.append(f"| {k} | {e['n']} | {e['measured_rms']:.4g} | {e['predicted_rms']:.4g} | {e['ratio_rms']:.2f} | "
                 + " ".join(f"{x:.2f}" for x in e["ratios"]) + f" | {e['bias']:.3g} |")
    return "\n".join(L + _seed_table(doc["rows"])) + "\n"


def _seed_table(rows) -> list[str]:
    """The failed seeds and the table of each seed's figures."""
    L: list[str] = []
    fails = [r for r in rows if "failed" in r]
    if fails:
        L += ["", "Failed seeds: " + "; ".join(f"{r['seed']}: {r['failed']}" for r in fails)]
    ok = [r for r in rows if "failed" not in r]
    names = sorted({n for r in ok for n in r["mirrors"]})
    L += ["", "| seed | train px | test px (pred) | triangulation mm (pred) | " + " | ".join(
        f"{n} piston um (sigma) | {n} shape um (pred)" for n in names) + " |"]
    L.append("|" + "---|" * (4 + 2 * len(names)))
    for r in ok:
        ms = {n: r["mirrors"].get(n, {}) for n in names}
        cells = [f"{_f(ms[n].get('piston_um'), '+.1f')} ({_f(ms[n].get('piston_predicted_um'), '.1f')}) | "
                 f"{_f(ms[n].get('shape_rms_um'), '.2f')} ({_f(ms[n].get('shape_rms_predicted_um'), '.2f')})" for n in names]
        L.append(f"| {r['seed']} | {_f(r.get('train_px'))} | {_f(r['test_px'])} ({_f(r['test_px_predicted'])}) | "
                 f"{_f(r['triangulation_mm'], '.2f')} ({_f(r['triangulation_predicted_mm'], '.2f')}) | " + " | ".join(cells) + " |")
    return L
