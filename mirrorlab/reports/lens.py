"""``mirrorlab report lens``: how far defocus moves detected corners (results/realism/lens.*).

For one rig, datasets of the same board poses are rendered with a pinhole and with thin lenses of
several f-numbers and focus distances (the ground truth, the chief-ray projection, is the same in
all of them).  In each view the corners are refined with ``cv2.cornerSubPix`` from the nearest
integer pixel (the render check's ``subpix`` measurement) and compared with the truth; beside the
measured error stands the blur diameter the predictor (:mod:`mirrorlab.geometry.lens`) gives for
each corner, without rendering.  Renders are kept under ``--work`` (resumable datasets).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np

from ..serialize import DocumentResult, write_json_atomic

__all__ = ["LensSetting", "LensMeasurement", "LensRow", "LensReport", "lens_report", "DEFAULT_SETTINGS"]


@dataclasses.dataclass(frozen=True)
class LensSetting:
    """A lens for every camera: ``f_number`` None is the pinhole; ``focus_offset_mm`` moves the focus
    from each camera's default (the band's minimax focus)."""

    f_number: float | None
    focus_offset_mm: float = 0.0

    @property
    def tag(self) -> str:
        if self.f_number is None:
            return "pinhole"
        return f"f{self.f_number:g}" + (f"_focus{self.focus_offset_mm:+g}mm" if self.focus_offset_mm else "")


DEFAULT_SETTINGS = (LensSetting(None), LensSetting(8.0), LensSetting(4.0), LensSetting(2.5), LensSetting(1.8),
                    LensSetting(2.5, -15.0), LensSetting(2.5, 15.0), LensSetting(2.5, 40.0))


def _scene_for(scene, s: LensSetting):
    from ..scene.realise import default_focus_mm

    cams = []
    for c in scene.rig.cameras:
        if s.f_number is None:
            cams.append(dataclasses.replace(c, f_number=None, focus_distance_mm=None))
            continue
        c2 = dataclasses.replace(c, f_number=s.f_number, focus_distance_mm=None)
        sc2 = dataclasses.replace(scene, rig=dataclasses.replace(scene.rig, cameras=tuple(
            c2 if x.name == c.name else x for x in scene.rig.cameras)))
        focus = default_focus_mm(sc2, c.name) + s.focus_offset_mm if s.focus_offset_mm else None
        cams.append(dataclasses.replace(c2, focus_distance_mm=focus))
    return dataclasses.replace(scene, rig=dataclasses.replace(scene.rig, cameras=tuple(cams)))


@dataclass(frozen=True)
class LensMeasurement:
    """One lens setting's dataset measured: over its ``corners``, the refined-minus-truth error's RMS, 95th
    percentile and max (px), the mean over the views of the length of a view's mean error (``mean_bias_px``), the
    predicted blur diameter's median and max (px), each camera's lens (None: pinhole), per view its figures; per
    corner the error magnitude ``err`` and predicted blur ``blur`` (px; not written)."""

    corners: int
    rms_px: float
    p95_px: float
    max_px: float
    mean_bias_px: float
    blur_median_px: float
    blur_max_px: float
    lenses: Mapping[str, Any]
    views: tuple[Mapping[str, Any], ...]
    err: np.ndarray = field(repr=False)
    blur: np.ndarray = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"corners": self.corners, "rms_px": self.rms_px, "p95_px": self.p95_px, "max_px": self.max_px,
                "mean_bias_px": self.mean_bias_px, "blur_median_px": self.blur_median_px, "blur_max_px": self.blur_max_px,
                "lenses": dict(self.lenses), "views": list(self.views)}


def _measure(folder: Path) -> LensMeasurement:
    """Per corner: refined-minus-truth error (px) and the predicted blur diameter (px)."""
    import cv2

    from .. import dataset
    from ..frames import apply_T, invert_T
    from ..geometry.lens import blur, pencil
    from ..render.check import refine_corners
    from ..render.truth import square_px
    from ..scene.realise import realise

    ds = dataset.open(folder)
    sc = ds.scene()
    st = ds.settings
    rr = realise(sc, scale=st.scale, deform=st.deform, assembly=st.assembly, deform_seed=st.deform_seed)
    err, diam, per_view = [], [], []
    for _f, v in ds.views():
        t = ds.truth(v)
        if t.corners_px is None:
            continue
        grey = cv2.imread(str(ds.folder / v.image), cv2.IMREAD_GRAYSCALE).astype(np.float32)
        sq = square_px(t.corners_px, *t.board_pattern)
        ref, used = refine_corners(grey, t.corners_px, sq, 6.0)
        e = ref[used] - t.corners_px[used]
        cam = rr.cameras[v.camera]
        if cam.lens is not None:
            m = rr.mirrors[cam.mirror]
            X = apply_T(invert_T(m.T_world_mirror), t.corners_world[used])
            d = blur(pencil(m.surface, cam.intrinsics, rr.T_mirror_cam(v.camera), X, m.r_stereo, cam.lens),
                     cam.intrinsics, cam.lens.focus_distance_mm).diameter_px
        else:
            d = np.zeros(len(e))
        err.append(e)
        diam.append(d)
        per_view.append({"camera": v.camera, "image": v.image, "n": int(used.sum()),
                         "bias_px": [float(x) for x in e.mean(0)], "rms_px": float(np.sqrt(np.mean(np.sum(e * e, 1))))})
    e = np.concatenate(err)
    d = np.concatenate(diam)
    mag = np.linalg.norm(e, axis=1)
    lenses = {n: (c.lens.to_dict() if c.lens is not None else None) for n, c in rr.cameras.items()}
    return LensMeasurement(int(len(e)), float(np.sqrt(np.mean(mag**2))), float(np.percentile(mag, 95)), float(mag.max()),
                           float(np.mean([np.hypot(*v["bias_px"]) for v in per_view])), float(np.median(d)), float(d.max()),
                           lenses, tuple(per_view), mag, d)


class LensRow(NamedTuple):
    """A lens setting's headline: its tag, the corner error's RMS and 95th percentile (px), the predicted blur's
    median (px)."""

    tag: str
    rms_px: float
    p95_px: float
    blur_median_px: float


@dataclass(frozen=True)
class LensReport(DocumentResult):
    """The lens report (``lens.json`` is :meth:`to_dict`): per lens setting its headline; ``out_dir`` as the
    caller named it."""

    scene: str
    rows: tuple[LensRow, ...]
    out_dir: str = ""
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | Path = "") -> "LensReport":
        return cls(d["scene"], tuple(LensRow(r["tag"], r["rms_px"], r["p95_px"], r["blur_median_px"]) for r in d["rows"]),
                   str(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report lens`` prints."""
        return [f"{r.tag}: corner error rms {r.rms_px:.3f} px, p95 {r.p95_px:.3f} px; "
                f"predicted blur median {r.blur_median_px:.2f} px" for r in self.rows] + [
            f"wrote {self.out_dir}/lens.md, lens.json, lens.png"]


def lens_report(scene: str = "jud2014-compact", out_dir: str | Path = "results/realism", work: str | Path = "runs/realism-lens",
                *, settings: Sequence[LensSetting] = DEFAULT_SETTINGS, pairs: int = 4, scale: float = 1.0,
                echo: Callable[[str], None] | None = None) -> LensReport:
    """Render ``pairs`` board frames of ``scene`` per lens setting, measure, write ``lens.md``,
    ``lens.json`` and ``lens.png`` into ``out_dir``."""
    from ..provenance import redo_command, versions
    from ..render.dataset import render_dataset
    from ..scene.scene import load_scene

    say = echo or (lambda m: None)
    sc = load_scene(scene).with_reference_placement()
    out, work = Path(out_dir), Path(work)
    out.mkdir(parents=True, exist_ok=True)
    measured = []
    for s in settings:
        folder = work / f"{sc.name}.{s.tag}"
        say(f"{s.tag}: rendering {pairs} frames into {folder}")
        render_dataset(_scene_for(sc, s), folder, pairs=pairs, scale=scale, maps=False, progress=False)
        r = _measure(folder)
        say(f"  corner error rms {r.rms_px:.3f} px, predicted blur median {r.blur_median_px:.2f} px")
        measured.append((s, folder, r))
    _plot(measured, out / "lens.png", sc.name)
    cmd = redo_command("report lens", (), {"scene": scene, "out": out_dir, "work": work, "pairs": pairs, "scale": scale})
    doc = {"schema": "mirrorlab.lens-report/1", "scene": sc.name, "pairs": pairs, "scale": scale, "redo": cmd,
           "versions": versions(), "rows": [{"setting": dataclasses.asdict(s), "tag": s.tag, "dataset": str(folder),
                                             **r.to_dict()} for s, folder, r in measured]}
    write_json_atomic(out / "lens.json", doc)
    (out / "lens.md").write_text(_markdown(doc, sc))
    return LensReport.from_dict(doc, out_dir)


def _markdown(doc: Mapping[str, Any], sc) -> str:
    lines = [f"# Defocus and corner detection: {doc['scene']}", "",
             f"{doc['pairs']} board frames x {len(sc.rig.cameras)} cameras per row, the same poses and seeds in every row "
             f"(scale {doc['scale']:g}: {sc.rig.cameras[0].width * doc['scale']:.0f} px wide), deformation and assembly as the "
             "scene says.  Corner error: `cv2.cornerSubPix` from the nearest integer pixel minus the ground truth (the "
             "chief-ray projection, identical in every row).  Bias: the length of the mean error vector of a view, averaged "
             "over the views.  Predicted blur: the diameter of each corner's blur spot from "
             "`mirrorlab.geometry.lens` (no rendering).  Focus: each camera's default (the minimax focus over the stereo "
             "band) plus the offset.", "",
             "| lens | focus (mm) | corners | error rms (px) | error p95 (px) | error max (px) | bias (px) | predicted blur median (px) | predicted blur max (px) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        s = r["setting"]
        foc = sorted({round(v["focus_distance_mm"], 1) for v in r["lenses"].values() if v})
        lines.append(f"| {'pinhole' if s['f_number'] is None else 'f/' + format(s['f_number'], 'g')} | "
                     f"{', '.join(f'{v:g}' for v in foc) if foc else '-'}"
                     f"{' (default ' + format(s['focus_offset_mm'], '+g') + ')' if s['focus_offset_mm'] else ''} | {r['corners']} | "
                     f"{r['rms_px']:.3f} | {r['p95_px']:.3f} | {r['max_px']:.3f} | {r['mean_bias_px']:.3f} | "
                     f"{r['blur_median_px']:.2f} | {r['blur_max_px']:.2f} |")
    lines += ["", "![corner error against predicted blur](lens.png)", "", f"Redo: `{doc['redo']}`", ""]
    return "\n".join(lines)


def _plot(measured: Sequence[tuple[LensSetting, Path, LensMeasurement]], png: Path, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for s, _folder, r in measured:
        ax[0].scatter(r.blur, r.err, s=6, label=s.tag, alpha=0.7)
    ax[0].set_xlabel("predicted blur diameter (px)")
    ax[0].set_ylabel("|refined - truth| (px)")
    ax[0].set_title(f"{name}: corner error against predicted blur")
    ax[0].legend(fontsize=7)
    at_default = [(s, r) for s, _folder, r in measured if s.focus_offset_mm == 0]
    xs = [math.inf if s.f_number is None else s.f_number for s, _r in at_default]
    order = np.argsort(xs)
    labels = [at_default[i][0].tag for i in order]
    ax[1].plot(range(len(order)), [at_default[i][1].rms_px for i in order], "o-", label="error rms")
    ax[1].plot(range(len(order)), [at_default[i][1].p95_px for i in order], "s--", label="error p95")
    ax[1].set_xticks(range(len(order)), labels, rotation=30)
    ax[1].set_ylabel("px")
    ax[1].set_title("default focus, by f-number")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
