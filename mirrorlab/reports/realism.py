"""``mirrorlab report realism``: what each piece of realism does to corners and to a calibration.

One rig, one set of board poses and seeds; per variant a training and a test dataset are rendered
and measured the same way:

* ``ideal``: pinhole cameras, smooth chrome, the self-lit world, no colour mosaic;
* ``lens``: the scene's thin lens (its f-number, default focus);
* ``rough``: the chrome's roughness from the manufacturing class's coat (GGX);
* ``lit``: the lit world (area lamps, Mitsuba ``path``, Monte Carlo noise);
* ``mosaic``: a Bayer colour filter array and demosaicing in every camera;
* ``all``: everything at once.

Measured per variant: the corner error of the training images against the ground truth (the render
check's ``cornerSubPix`` measurement and the independent ``findChessboardCornersSB`` one), the
calibration's training and test reprojection RMS (test boards re-estimated with the rig fixed) for
the scene's report model, and the render time per view.  Datasets are kept under ``--work``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

from ..serialize import DocumentResult, write_json_atomic

__all__ = ["VARIANTS", "realism_report", "variant_scene", "RealismReport", "VariantFigures"]

VARIANTS = ("ideal", "lens", "rough", "lit", "mosaic", "all")


def _smooth_spec(scene, work: Path) -> str:
    """A copy of the scene's default manufacturing class with a smooth coat (same surface: the coat's
    roughness does not enter the height field), as a path the scene can name."""
    from ..deform.manufacturing import write_smooth_coat_copy

    src = scene.deformation_spec_path()
    return str(write_smooth_coat_copy(src, work / f"{src.stem}-coat0.toml", "mirrorlab report realism").resolve())


def variant_scene(scene, variant: str, work: Path, *, bayer: str = "RGGB"):
    """The scene of one variant (see the module doc): each switches one piece on over ``ideal``."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r} ({', '.join(VARIANTS)})")
    on = {"lens", "rough", "lit", "mosaic"} if variant == "all" else ({variant} - {"ideal"})
    cams = []
    for c in scene.rig.cameras:
        c2 = c if "lens" in on else dataclasses.replace(c, f_number=None, focus_distance_mm=None)
        cams.append(dataclasses.replace(c2, bayer=bayer if "mosaic" in on else None))
    mirrors = scene.rig.mirrors
    sc = dataclasses.replace(scene, rig=dataclasses.replace(scene.rig, cameras=tuple(cams), mirrors=mirrors))
    if "rough" not in on:
        if any(m.manufacturing for m in mirrors):
            raise ValueError("the realism report switches roughness off through the scene's [deformation] spec; "
                             "this scene's mirrors name their own classes")
        sc = dataclasses.replace(sc, deformation=dataclasses.replace(sc.deformation, spec=_smooth_spec(scene, work)))
    if "lit" in on:
        sc = dataclasses.replace(sc, render=dataclasses.replace(sc.render, lighting="lit"))
    return sc


class VariantFigures(NamedTuple):
    """A variant's headline: the training corners' ``cornerSubPix`` error RMS (px; None: no corner) and the
    calibration's test RMS (px; None: not calibrated or not scored)."""

    variant: str
    corners_rms_px: float | None
    test_px: float | None


@dataclass(frozen=True)
class RealismReport(DocumentResult):
    """The realism report (``effects.json`` is :meth:`to_dict`): per variant its headline; ``out_dir`` as the
    caller named it."""

    scene: str
    model: str
    rows: tuple[VariantFigures, ...]
    out_dir: str = ""
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | Path = "") -> "RealismReport":
        return cls(d["scene"], d["model"], tuple(VariantFigures(r["variant"], r["subpix"].get("rms_px"), r.get("test_px"))
                                                 for r in d["rows"]), str(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report realism`` prints."""
        return [f"{r.variant}: corners rms {r.corners_rms_px} px; test {r.test_px} px" for r in self.rows] + [
            f"wrote {self.out_dir}/effects.md, effects.json"]


def realism_report(scene: str = "jud2014-compact", out_dir: str | Path = "results/realism",
                   work: str | Path = "runs/realism-effects", *, pairs: int = 6, scale: float = 1.0,
                   variants: Sequence[str] = VARIANTS, model: str | None = None, train_seed: int = 101,
                   test_seed: int = 202, echo: Callable[[str], None] | None = None) -> RealismReport:
    """Render, check and calibrate every variant; write ``effects.md`` and ``effects.json``."""
    from ..provenance import redo_command, versions
    from ..scene.scene import load_scene

    say = echo or (lambda m: None)
    sc0 = load_scene(scene).with_reference_placement()
    model = model or sc0.stereo.calibration_model
    out, work = Path(out_dir), Path(work)
    out.mkdir(parents=True, exist_ok=True)
    rows = [_variant_row(sc0, v, work, model, pairs=pairs, scale=scale, seeds=(train_seed, test_seed), say=say)
            for v in variants]
    cmd = redo_command("report realism", (), {"scene": scene, "out": out_dir, "work": work, "pairs": pairs, "scale": scale,
                                              "variants": ",".join(variants), "model": model})
    doc = {"schema": "mirrorlab.realism-report/1", "scene": sc0.name, "pairs": pairs, "scale": scale, "model": model,
           "train_seed": train_seed, "test_seed": test_seed, "redo": cmd, "versions": versions(), "rows": rows}
    write_json_atomic(out / "effects.json", doc)
    (out / "effects.md").write_text(_markdown(doc))
    return RealismReport.from_dict(doc, out_dir)


def _variant_row(sc0, v: str, work: Path, model: str, *, pairs: int, scale: float, seeds: tuple[int, int],
                 say: Callable[[str], None]) -> dict[str, Any]:
    """Variant ``v`` of scene ``sc0``: its training and test sets rendered into ``work``, the training set
    checked, ``model`` calibrated on it and scored on the test set; its row of ``effects.json``."""
    from .. import dataset
    from ..calibrate.dataset import calibrate_dataset
    from ..errors import InputError
    from ..render.check import check_dataset
    from ..render.dataset import render_dataset
    from ..score import score_calibration

    sc = variant_scene(sc0, v, work)
    row: dict[str, Any] = {"variant": v}
    folders = {}
    for part, seed in zip(("train", "test"), seeds):
        folders[part] = work / f"{sc0.name}.{v}.{part}"
        say(f"{v}: rendering {pairs} {part} frames into {folders[part]}")
        t0 = time.perf_counter()
        m = render_dataset(sc, folders[part], pairs=pairs, scale=scale, seed=seed, maps=False, progress=False)
        row[f"render_{part}_s"] = time.perf_counter() - t0
        if part == "train":
            row["render_per_view_s"] = m.timing_s.get("render_per_view_mean")
    chk = check_dataset(folders["train"])
    row.update(subpix=chk.overall.to_dict(), sb=chk.sb.to_dict(), sb_views_found=chk.sb_views_found,
               sb_views_not_found=chk.sb_views_not_found)
    say(f"{v}: corner error rms {chk.overall.rms_px} px; calibrating {model}")
    cal_p = work / f"{sc0.name}.{v}.calib.json"
    try:
        cal = calibrate_dataset(folders["train"], model, cal_p, echo=lambda m: None)
    except InputError as e:   # e.g. no board detected: this variant's row says why, the others go on
        cal = None
        row.update(model=model, converged=False, reason=e.message)
    if cal is not None:
        row.update(model=model, converged=cal.converged, reason=cal.reason, train_px=cal.train_reprojection_rms_px)
    if cal is not None and cal.ok:
        s = score_calibration(cal_p, folders["test"], work / f"{sc0.name}.{v}.score.json", plot=False)
        row["test_px"] = s.test_reprojection_rms_px
        row["test_all_px"] = s.test_reprojection_rms_all_px
    ds = dataset.open(folders["train"])
    row["lenses"] = {n: c.get("lens") for n, c in ds.manifest.rig["cameras"].items()}
    say(f"{v}: train {row.get('train_px')} px, test {row.get('test_px')} px")
    return row


def _f(v, nd=3):
    return "n/a" if v is None else f"{v:.{nd}f}"


def _markdown(doc: Mapping[str, Any]) -> str:
    lines = [f"# Realism, one piece at a time: {doc['scene']}", "",
             f"{doc['pairs']} training and {doc['pairs']} test frames per variant (seeds {doc['train_seed']} and "
             f"{doc['test_seed']}, the same board poses in every variant), scale {doc['scale']:g}, the scene's deformation "
             f"and assembly.  `ideal`: pinhole, smooth chrome, self-lit, no mosaic; each other row switches one piece on "
             f"(`all`: every piece).  Corner error: training images against the ground truth, `cornerSubPix` from the "
             f"nearest pixel (subpix) and `findChessboardCornersSB` without a start (sb).  Calibration: `{doc['model']}` "
             f"on the training set, test RMS with the rig fixed and the test boards re-estimated.", "",
             "| variant | subpix rms (px) | subpix p95 (px) | sb rms (px) | sb views found | train RMS (px) | test RMS (px) | render per view (s) |",
             "|---|---|---|---|---|---|---|---|"]
    notes = []
    for r in doc["rows"]:
        lines.append(f"| {r['variant']} | {_f(r['subpix'].get('rms_px'))} | {_f(r['subpix'].get('p95_px'))} | "
                     f"{_f(r['sb'].get('rms_px'))} | {r['sb_views_found']} of {r['sb_views_found'] + r['sb_views_not_found']} | "
                     f"{_f(r.get('train_px'))} | {_f(r.get('test_px'))} | {_f(r.get('render_per_view_s'), 1)} |")
        if r.get("reason") and r.get("test_px") is None:
            notes.append(f"- {r['variant']}: no calibration result: {r['reason']}")
    lines += [""] + notes + ([""] if notes else []) + [f"Redo: `{doc['redo']}`", ""]
    return "\n".join(lines)
