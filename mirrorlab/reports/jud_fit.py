"""``mirrorlab report jud-fit``: fit the printed-sanded deformation to Jud et al. Table 1 on synthetic corners.

A rendered Table 1 costs about an hour, so the sanding parameters are fitted on *synthetic* corners:
the exact non-central projection of the board corners through the as-built rig (the true deformed
surfaces and the seeded assembly errors: :func:`mirrorlab.scene.realise.realise`,
:func:`mirrorlab.calibrate.synthetic.synthetic_observations`) plus Gaussian noise at the level the
corner detector shows on renders.  Everything after the corners is the rendered table's protocol:
the calibration starts from the CAD rig with the scene's assembly prior
(:func:`mirrorlab.calibrate.run.calibrate_observations`, as ``mirrorlab calibrate`` calls it) and the
test RMS re-estimates the test boards with the calibrated rig held fixed
(:func:`mirrorlab.score.score.fit_test_boards`, as ``mirrorlab score``).

Board poses come from the scene's board placement exactly as a render draws them (the render session's
seeded draw with its visibility and occlusion tests, :meth:`mirrorlab.render.dataset.RenderSession.place_board`),
on the as-built rig without deformation (so the poses do not depend on the deformation being fitted);
they are cached in the work folder.  Like the detector, which finds whole boards only, a synthetic view
is kept only when all corners of the board project through the stereo part of the deformed mirror.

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
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .calibration import JUD_TABLE1

__all__ = ["Protocol", "board_poses", "as_built", "sanding_spec", "synthetic_table", "fig10_span", "misfit",
           "FIT_MODELS", "TABLE_MODELS", "Evaluator", "objective", "coordinate_search"]

#: the models the search evaluates (cheap and telling: symmetric, the best, the over-fitting one, a polynomial)
FIT_MODELS = ("hyperbola:1", "hyperbola:4", "hyperbola:8", "poly:6")
#: every row of Jud et al. Table 1
TABLE_MODELS = tuple(JUD_TABLE1)
#: Jud et al. Fig. 10: the four-hyperbola shape's deviation from its rotational average spans about +-0.25 mm
FIG10_HALF_SPAN_MM = 0.25


@dataclass(frozen=True)
class Protocol:
    """What one synthetic Table 1 is: the scene, how many train and test pairs with which board seeds
    (the rendered table's: 101 and 202), and the corner noise (px, per coordinate)."""

    scene: str = "jud2014-compact"
    train_pairs: int = 15
    test_pairs: int = 15
    train_seed: int = 101
    test_seed: int = 202
    noise_px: float = 0.2

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _scene(name: str):
    from ..scene import load_scene

    return load_scene(name).with_reference_placement()     # Jud et al.'s protocol


def board_poses(scene: str, seed: int, pairs: int, work: str | Path, echo: Callable[[str], None] | None = None) -> np.ndarray:
    """``(pairs, 4, 4)`` ``T_world_board`` of frames ``0 .. pairs-1`` drawn as ``mirrorlab render dataset
    --seed SEED`` draws them (frame ``k``'s draw depends on ``seed`` and ``k`` only), on the scene's
    as-built rig without deformation.  Cached in ``work`` (the renderer is loaded only to draw new ones)."""
    from ..scene.realise import realise

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    cache = work / f"poses.{scene}.seed{seed}.json"
    have: dict[int, Any] = {}
    if cache.exists():
        have = {int(k): v for k, v in json.loads(cache.read_text())["frames"].items()}
    missing = [k for k in range(pairs) if k not in have]
    if missing:
        from ..render.assets import prepare_assets
        from ..render.dataset import RenderSession

        say = echo or (lambda m: None)
        sc = _scene(scene)
        rr = realise(sc, deform=False)
        say(f"board poses of seed {seed}: drawing {len(missing)} with the renderer's visibility tests")
        session = RenderSession(rr, prepare_assets(work / "pose-assets", rr, say), seed)
        for k in missing:
            T, _truths, _tries = session.place_board(k, seed, None)
            have[k] = np.asarray(T, float).tolist()
        cache.write_text(json.dumps({"scene": scene, "seed": seed, "rig": "as built, no deformation",
                                     "frames": {str(k): have[k] for k in sorted(have)}}) + "\n")
    return np.array([have[k] for k in range(pairs)], float)


def sanding_spec(params: Mapping[str, Any] | None, seed: int, spec_file: str | Path | None = None):
    """The deformation spec of the scene's default file (``cad/deformations/objet-sanded.toml`` unless
    ``spec_file``) with ``params`` (``sanding`` field -> value) overriding it, for deformation ``seed``."""
    from ..deform.manufacturing import load_deformation_spec

    if spec_file is None:
        spec_file = _scene("jud2014-compact").deformation_spec_path()
    ints = {"max_harmonic", "radial_modes", "spots"}
    over = {f"sanding.{k}": (int(round(v)) if k in ints else float(v)) for k, v in (params or {}).items()}
    return load_deformation_spec(str(spec_file), seed, **over)


def as_built(scene: str, spec) -> Any:
    """The scene's as-built rig (assembly errors as the scene seeds them) with every mirror made by
    deformation ``spec`` (a :class:`~mirrorlab.deform.manufacturing.DeformationSpec`, its seed included)."""
    from ..deform.manufacturing import Deformation
    from ..scene.realise import RealRig, realise

    rr = realise(_scene(scene), deform=False)
    mirrors = {}
    for n, m in rr.mirrors.items():
        d = Deformation(m.design, spec)
        mirrors[n] = replace(m, surface=d.ground_truth(), deformation=d)
    return RealRig(rr.scene, mirrors, rr.cameras, rr.T_world_rig, rr.assembly, rr.scale)


def _observations(truth, T_world_ref: np.ndarray, T_world_board: np.ndarray, board: np.ndarray, noise_px: float,
                  rng: np.random.Generator):
    """Synthetic corners of every board in every camera, noisy, whole boards only (as the detector)."""
    from ..calibrate.synthetic import synthetic_observations, whole_boards
    from ..frames import invert_T

    T_ref_board = invert_T(T_world_ref)[None] @ T_world_board
    obs = synthetic_observations(truth, T_ref_board, board, noise_px, rng)
    return whole_boards(obs, len(board), len(truth.camera_names))


def synthetic_table(rr, protocol: Protocol, models: Sequence[str], poses_train: np.ndarray, poses_test: np.ndarray,
                    noise_seed: int = 0, echo: Callable[[str], None] | None = None,
                    on_row: Callable[[str, dict[str, Any]], None] | None = None) -> dict[str, dict[str, Any]]:
    """Per model: train and test reprojection RMS (px) of a calibration of the as-built rig ``rr`` from
    synthetic corners of ``poses_train``, scored on ``poses_test`` (the rendered table's protocol).
    ``on_row(model, row)`` is called as each model is done."""
    from ..calibrate.dataset import rig_pose_prior_sigma
    from ..calibrate.run import calibrate_observations
    from ..calibrate.setup import start_state, state_from_rig
    from ..calibrate.synthetic import board_grid
    from ..score.score import fit_test_boards

    say = echo or (lambda m: None)
    spec = rr.scene.world.board
    pattern = (spec.cols, spec.rows)
    board = board_grid(spec.cols, spec.rows, spec.square_mm)
    truth = state_from_rig(rr, nominal=False)
    T_world_ref = rr.mirrors[truth.mirror_names[0]].T_world_mirror
    rng = np.random.default_rng(np.random.SeedSequence([noise_seed, 0x5EC0]))
    obs_train = _observations(truth, T_world_ref, poses_train, board, protocol.noise_px, rng)
    obs_test = _observations(truth, T_world_ref, poses_test, board, protocol.noise_px, rng)
    st0 = start_state(rr.model(nominal=True))
    hyp = {i: h for i, h in enumerate(st0.hyperbolas)}
    # the pose prior as results/realism/jud-table1 was made with (in tolerance units beside px); mirrorlab
    # calibrate now weights it against the detector noise (rig_pose_prior_sigma's second argument)
    prior = rig_pose_prior_sigma(rr.scene.assembly.tolerance)
    out: dict[str, dict[str, Any]] = {}
    for model in models:
        t0 = time.perf_counter()
        res = calibrate_observations(st0, obs_train, pattern, model, hyperbolas=hyp, prior_sigma=prior)
        row: dict[str, Any] = {"converged": res.converged, "reason": res.reason, "n_train": int(obs_train.n),
                               "n_test": int(obs_test.n)}
        if res.state is not None:
            r, _obs, failed, rms_all, _e = fit_test_boards(res.state, obs_test, pattern)
            row.update({"train_px": float(res.result.rms_px), "rejected": len(res.result.rejected),
                        "test_px": float(r.rms_px), "test_all_px": rms_all, "test_rejected": len(r.rejected),
                        "test_failed_frames": len(failed)})
        row["seconds"] = time.perf_counter() - t0
        say(f"  {model}: train {row.get('train_px', float('nan')):.3f} px, test {row.get('test_px', float('nan')):.3f} px "
            f"({row['seconds']:.0f} s)")
        out[model] = row
        if on_row is not None:
            on_row(model, row)
    return out


def _deviation_span(surface, r_range, n_r: int = 48, n_phi: int = 256) -> dict[str, float]:
    """min / max (mm) of ``surface``'s deviation from its rotational average (the mean over phi at each
    radius) over ``r_range``."""
    r = np.linspace(r_range[0], r_range[1], n_r)
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    R, P = np.meshgrid(r, phi, indexing="ij")
    z = surface.sag(R, P)
    d = z - z.mean(axis=1, keepdims=True)
    return {"min_mm": float(d.min()), "max_mm": float(d.max()), "rms_mm": float(np.sqrt(np.mean(d ** 2)))}


def fig10_span(rr) -> dict[str, dict[str, Any]]:
    """Per mirror: the deviation from the rotational average of (a) a least-squares four-hyperbola fit
    (Jud et al. eq. 1, ``r0`` of the design) of the true surface over the stereo band -- Jud et al.
    Fig. 10's quantity -- and (b) the true surface itself."""
    from scipy.optimize import least_squares

    from ..surfaces.hyperbolas import InterpolatedHyperbolas

    out = {}
    for n, m in rr.mirrors.items():
        p = m.design.profile
        lo, hi = m.r_stereo
        R, P = np.meshgrid(np.linspace(lo, hi, 40), 2 * np.pi * np.arange(128) / 128, indexing="ij")
        z = m.surface.sag(R, P)
        s0 = InterpolatedHyperbolas.uniform(4, p.a, p.b, p.r0)
        # in log a, log b: a and b stay positive whatever step the solver tries
        sol = least_squares(lambda q: (s0.with_params(np.exp(q)).sag(R, P) - z).ravel(), np.log(s0.params))
        fit = s0.with_params(np.exp(sol.x))
        out[n] = {"four_hyperbolas": _deviation_span(fit, (lo, hi)), "truth": _deviation_span(m.surface, (lo, hi)),
                  "fit_rms_mm": float(np.sqrt(np.mean(sol.fun ** 2))), "r_band_mm": [float(lo), float(hi)]}
    return out


def misfit(table: Mapping[str, Mapping[str, Any]]) -> float:
    """Mean squared log ratio of the synthetic test RMS to the paper's over the models in ``table``."""
    v = [math.log(r["test_px"] / JUD_TABLE1[m]) ** 2 for m, r in table.items() if r.get("test_px") and m in JUD_TABLE1]
    return float(np.mean(v)) if v else float("inf")


# -- the fit ------------------------------------------------------------------------------------------

#: the searched sanding parameters: (kind, lower bound, upper bound); "log": multiplicative steps,
#: "int": steps of one
SEARCH_SPACE: dict[str, tuple[str, float, float]] = {
    "amplitude": ("log", 0.02, 1.0),
    "radial_variation": ("log", 0.001, 0.2),
    "corner_harmonic": ("log", 0.3, 8.0),
    "spectral_slope": ("log", 0.5, 8.0),
    "max_harmonic": ("int", 1, 16),
    "radial_modes": ("int", 1, 8),
    "spots": ("int", 0, 24),
    "spot_size": ("log", 0.5, 10.0),
}


class Evaluator:
    """Synthetic tables of a protocol, one per (parameters, deformation seed, model), kept in
    ``work/tables.json`` (a result depends only on its key: the full sanding spec, the seed, the model
    and the protocol), so a rerun of the report redoes only what is new."""

    def __init__(self, protocol: Protocol, work: str | Path, echo: Callable[[str], None] | None = None):
        self.protocol = protocol
        self.work = Path(work)
        self.say = echo or (lambda m: None)
        self.poses = (board_poses(protocol.scene, protocol.train_seed, protocol.train_pairs, work, echo),
                      board_poses(protocol.scene, protocol.test_seed, protocol.test_pairs, work, echo))
        self.path = self.work / "tables.json"
        self.cache: dict[str, Any] = json.loads(self.path.read_text()) if self.path.exists() else {}

    def _key(self, spec, model: str | None) -> str:
        from dataclasses import asdict

        d = {k: v for k, v in asdict(spec).items() if k != "provenance"}   # provenance does not change a surface
        return json.dumps([d, model, self.protocol.to_dict()], sort_keys=True, default=float)

    def table(self, params: Mapping[str, Any], seed: int, models: Sequence[str] = FIT_MODELS) -> dict[str, Any]:
        spec = sanding_spec(params, seed)
        todo = [m for m in models if self._key(spec, m) not in self.cache]
        if todo or self._key(spec, None) not in self.cache:
            t0 = time.perf_counter()
            self.say(f"seed {seed}: {dict(params)}")
            rr = as_built(self.protocol.scene, spec)

            def save() -> None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                tmp = self.path.with_suffix(".tmp")
                tmp.write_text(json.dumps(self.cache, default=_json_default))
                tmp.replace(self.path)

            self.cache[self._key(spec, None)] = fig10_span(rr)
            save()

            def keep(m: str, row: dict[str, Any]) -> None:     # each model is kept as soon as it is done
                self.cache[self._key(spec, m)] = row
                save()

            synthetic_table(rr, self.protocol, todo, *self.poses, noise_seed=seed, echo=self.say, on_row=keep)
            self.say(f"seed {seed}: {len(todo)} model(s) in {time.perf_counter() - t0:.0f} s")
        return {"rows": {m: self.cache[self._key(spec, m)] for m in models}, "fig10": self.cache[self._key(spec, None)]}

    def mean_table(self, params: Mapping[str, Any], seeds: Sequence[int], models: Sequence[str] = FIT_MODELS) -> dict[str, Any]:
        """Per model the test RMS averaged over the deformation seeds (and each seed's), the misfit, Fig. 10."""
        per = {s: self.table(params, s, models) for s in seeds}
        rows = {}
        for m in models:
            v = [per[s]["rows"][m].get("test_px") for s in seeds]
            ok = [x for x in v if x is not None and np.isfinite(x)]
            rows[m] = {"test_px": float(np.mean(ok)) if ok else None, "per_seed_test_px": v,
                       "train_px": float(np.mean([per[s]["rows"][m].get("train_px") or np.nan for s in seeds]))}
        fig = [max(abs(e["four_hyperbolas"]["min_mm"]), abs(e["four_hyperbolas"]["max_mm"]))
               for s in seeds for e in per[s]["fig10"].values()]
        out = {"params": dict(params), "seeds": list(seeds), "rows": rows, "misfit": misfit(rows),
               "fig10_half_span_mm": float(np.mean(fig))}
        return out


def objective(mt: Mapping[str, Any], fig10_weight: float = 0.25) -> float:
    """What the search minimises: the Table 1 misfit (mean squared log ratio) plus ``fig10_weight`` times
    the squared log ratio of the four-hyperbola deviation's half span to Fig. 10's 0.25 mm."""
    return float(mt["misfit"] + fig10_weight * math.log(mt["fig10_half_span_mm"] / FIG10_HALF_SPAN_MM) ** 2)


def _step(name: str, value: float, direction: int, factor: float) -> float | None:
    kind, lo, hi = SEARCH_SPACE[name]
    if kind == "int":
        v = int(round(value)) + direction * max(1, int(round(factor)) if factor >= 1.5 else 1)
    else:
        v = value * (factor ** direction)
    if not lo <= v <= hi:
        return None
    return v


def coordinate_search(ev: Evaluator, start: Mapping[str, Any], names: Sequence[str], seeds: Sequence[int],
                      rounds: int = 2, factors: Sequence[float] = (1.5, 1.2)) -> dict[str, Any]:
    """Coordinate descent on ``names`` from ``start``: per round and step factor, try each parameter up
    and down (multiplicatively; integers by ``round(factor)``, at least one) and keep the first step
    that improves :func:`objective`; deterministic, so the same command gives the same path."""
    x = dict(start)
    best = ev.mean_table(x, seeds)
    best_f = objective(best)
    path = [{"params": dict(x), "objective": best_f, "misfit": best["misfit"], "fig10_half_span_mm": best["fig10_half_span_mm"],
             "rows": {m: r["test_px"] for m, r in best["rows"].items()}}]
    ev.say(f"start: objective {best_f:.4f}")
    for factor in factors:
        for _ in range(rounds):
            improved = False
            for n in names:
                for direction in (+1, -1):
                    v = _step(n, x[n], direction, factor)
                    if v is None:
                        continue
                    y = {**x, n: v}
                    mt = ev.mean_table(y, seeds)
                    f = objective(mt)
                    path.append({"params": dict(y), "objective": f, "misfit": mt["misfit"],
                                 "fig10_half_span_mm": mt["fig10_half_span_mm"],
                                 "rows": {m: r["test_px"] for m, r in mt["rows"].items()}})
                    ev.say(f"{n} = {v:.4g}: objective {f:.4f} (best {best_f:.4f})")
                    if f < best_f:
                        x, best, best_f, improved = y, mt, f, True
                        break
            if not improved:
                break
    return {"params": x, "objective": best_f, "best": best, "path": path}


# -- the report ---------------------------------------------------------------------------------------

#: the parameters the fit moves (and the sensitivity study perturbs)
FIT_PARAMS = ("amplitude", "radial_variation", "corner_harmonic", "spectral_slope", "radial_modes", "spots", "spot_size")


def _perturbed(name: str, value: float, rel: float) -> float:
    kind = SEARCH_SPACE[name][0]
    if kind == "int":
        step = max(1, int(round(abs(value * rel))))
        return max(SEARCH_SPACE[name][1], int(round(value)) + (step if rel > 0 else -step))
    return value * (1.0 + rel)


def targets(rows: Mapping[str, Mapping[str, Any]], fig10_half_span_mm: float | None) -> list[dict[str, Any]]:
    """The issue's targets, each with pass/fail: every Table 1 row within +-30 % of the paper; hyperbola:4
    better than hyperbola:1, hyperbola:2 and every polynomial; hyperbola:8 not better than hyperbola:4 by
    more than 10 %; Fig. 10's four-hyperbola deviation about +-0.25 mm (here: within +-30 %)."""
    t = []
    v = {m: r.get("test_px") for m, r in rows.items()}
    for m, p in JUD_TABLE1.items():
        if m in v:      # a model that failed (no test RMS) fails its row
            t.append({"target": f"{m} within +-30 % of {p:.2f} px", "value": round(v[m], 3) if v[m] is not None else "failed",
                      "pass": v[m] is not None and bool(abs(v[m] / p - 1.0) <= 0.30)})
    h4 = v.get("hyperbola:4")
    if h4 is not None:
        others = [m for m in v if m in ("hyperbola:1", "hyperbola:2") or m.startswith("poly:")]
        worse = [m for m in others if v[m] is None or not h4 < v[m]]    # a failed model proves nothing
        t.append({"target": "hyperbola:4 better than hyperbola:1, hyperbola:2 and every poly",
                  "value": "all" if not worse else "not: " + ", ".join(worse), "pass": not worse})
        if v.get("hyperbola:8") is not None:
            t.append({"target": "hyperbola:8 not better than hyperbola:4 by more than 10 %",
                      "value": round(v["hyperbola:8"] / h4, 3), "pass": bool(v["hyperbola:8"] >= 0.9 * h4)})
    if fig10_half_span_mm is not None:
        t.append({"target": "Fig. 10: four-hyperbola deviation from the rotational average about +-0.25 mm (+-30 %)",
                  "value": round(fig10_half_span_mm, 3), "pass": bool(abs(fig10_half_span_mm / FIG10_HALF_SPAN_MM - 1) <= 0.3)})
    return t


def rendered_verification(table: Mapping[str, Any], file: str) -> dict[str, Any]:
    """The rendered Table 1 (``mirrorlab report calibration``'s table JSON) for the report: test RMS per
    model and the sanding values each mirror was rendered with (from the table's ``rendered_with``;
    empty for a table written before it recorded them)."""
    rw = table.get("rendered_with") or {}
    sanding = {n: ((m.get("deformation") or {}).get("sanding") or {}) for n, m in (rw.get("mirrors") or {}).items()}
    return {"file": file, "pairs": table.get("pairs"), "config_hash": rw.get("config_hash"), "lenses": rw.get("lenses"),
            "sanding": sanding, "rows": {r["model"]: r.get("test_px") for r in table["rows"]},
            "train_rows": {r["model"]: r.get("train_px") for r in table["rows"]}}


#: the parts of the report, in the order they run (each is written out as soon as it is done)
SECTIONS = ("full", "fit", "verify", "sensitivity")


def jud_fit_report(out_dir: str | Path = "results/realism", work_dir: str | Path = "runs/jud-fit",
                   noise_px: float = 0.03, fit_seeds: Sequence[int] = (1, 2, 3), verify_seeds: Sequence[int] = (4, 5, 6),
                   seed_pairs: int = 50, full_pairs: int = 50, full_seeds: Sequence[int] = (1,),
                   sensitivity_seeds: Sequence[int] = (1,), sensitivity_pairs: int = 15,
                   sensitivity_models: Sequence[str] = ("hyperbola:1", "hyperbola:4", "poly:6"),
                   sensitivity_params: Sequence[str] = FIT_PARAMS,
                   sensitivity_rel: float = 0.2, sections: Sequence[str] = SECTIONS, search: bool = False,
                   start: Mapping[str, Any] | None = None,
                   rendered_table: str | Path | None = "results/calibration/jud2014-compact.table.json",
                   baseline: str | Path | None = "results/realism/jud-table1.baseline.json",
                   echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Evaluate (and with ``search`` fit) the default printed-sanded class against Jud et al. Table 1 and
    Fig. 10 on synthetic corners; write ``jud-table1.md`` / ``.json`` to ``out_dir`` (after each section).

    Sections: ``full`` (every Table 1 model at ``full_pairs`` + ``full_pairs`` pairs on ``full_seeds``;
    the targets are judged on it), ``fit`` / ``verify`` (:data:`FIT_MODELS` at ``seed_pairs`` pairs on
    the fit and verification seeds), ``sensitivity`` (each of ``sensitivity_params`` moved by
    +-``sensitivity_rel`` alone, ``sensitivity_models`` at ``sensitivity_pairs`` pairs).  Fewer than
    about 50 training pairs leave azimuth gaps between the boards that the richer models do not
    generalise across (measured: ``hyperbola:8`` at 15 pairs, train 1.5 px, test 8.9 px), so the
    table-level numbers use 50.  The evaluated parameters are the default spec file's
    (``cad/deformations/objet-sanded.toml``); with ``search``, :func:`coordinate_search` from ``start``
    (default: the file's values) on ``fit_seeds`` at ``seed_pairs`` pairs finds them first (many hours)."""
    say = echo or (lambda m: None)
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = sanding_spec(None, 0).sanding
    params = {n: getattr(base, n) for n in FIT_PARAMS}
    seeded = Protocol(train_pairs=seed_pairs, test_pairs=seed_pairs, noise_px=noise_px)
    doc: dict[str, Any] = {"schema": "mirrorlab.jud-fit/1", "noise_px": noise_px, "fit_seeds": list(fit_seeds),
                           "verify_seeds": list(verify_seeds), "sections_run": []}
    if rendered_table and Path(rendered_table).exists():
        doc["rendered"] = rendered_verification(json.loads(Path(rendered_table).read_text()), str(rendered_table))
    if baseline and Path(baseline).exists():
        doc["baseline"] = json.loads(Path(baseline).read_text())
    if search:
        ev = Evaluator(seeded, work_dir, say)
        st = {**params, **(start or {})}
        sr = coordinate_search(ev, st, FIT_PARAMS, fit_seeds)
        params = sr["params"]
        doc["search"] = {"start": st, "path": sr["path"], "objective": sr["objective"]}
    doc["params"] = params
    if doc.get("rendered") is not None:
        r = doc["rendered"]
        r["sanding_matches"] = bool(r["sanding"]) and all(
            all(sd.get(n) == v for n, v in params.items()) for sd in r["sanding"].values())
        r["targets"] = targets({m: {"test_px": v} for m, v in r["rows"].items()}, None) if r["sanding_matches"] else None
    # sections not run this time are kept from the previous report of the same parameters and noise
    prev_p = out / "jud-table1.json"
    if prev_p.exists():
        prev = json.loads(prev_p.read_text())
        if prev.get("params") == params and prev.get("noise_px") == noise_px:
            for sec in SECTIONS:
                if sec not in sections and sec in prev:
                    doc[sec] = prev[sec]
                    doc["sections_run"].append(sec)
                    if sec == "full":
                        doc["targets"] = prev["targets"]

    doc["tried"] = _tried(Path(work_dir) / "tables.json", params)

    def write() -> None:
        doc["seconds"] = time.perf_counter() - t_start
        (out / "jud-table1.json").write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
        (out / "jud-table1.md").write_text(_markdown(doc))

    for sec in sections:
        if sec not in SECTIONS:
            raise ValueError(f"unknown section {sec!r} (known: {', '.join(SECTIONS)})")
    for sec in SECTIONS:
        if sec not in sections:
            continue
        say(f"section {sec}")
        if sec == "full":
            full = Protocol(train_pairs=full_pairs, test_pairs=full_pairs, noise_px=noise_px)
            evf = Evaluator(full, work_dir, say)
            fm = evf.mean_table(params, full_seeds, TABLE_MODELS)
            doc["full"] = {"protocol": full.to_dict(), "seeds": list(full_seeds), "mean": fm,
                           "per_seed": {s: evf.table(params, s, TABLE_MODELS) for s in full_seeds}}
            doc["targets"] = targets(fm["rows"], fm["fig10_half_span_mm"])
        elif sec in ("fit", "verify"):
            ev = Evaluator(seeded, work_dir, say)
            doc[sec] = {**ev.mean_table(params, fit_seeds if sec == "fit" else verify_seeds), "protocol": seeded.to_dict()}
        else:
            sp = Protocol(train_pairs=sensitivity_pairs, test_pairs=sensitivity_pairs, noise_px=noise_px)
            ev = Evaluator(sp, work_dir, say)
            centre = ev.mean_table(params, sensitivity_seeds, sensitivity_models)
            rows = []
            for n in sensitivity_params:
                for rel in (-sensitivity_rel, sensitivity_rel):
                    v = _perturbed(n, params[n], rel)
                    mt = ev.mean_table({**params, n: v}, sensitivity_seeds, sensitivity_models)
                    rows.append({"param": n, "value": v, "rel": rel, "rows": {m: r["test_px"] for m, r in mt["rows"].items()},
                                 "fig10_half_span_mm": mt["fig10_half_span_mm"]})
            doc["sensitivity"] = {"protocol": sp.to_dict(), "seeds": list(sensitivity_seeds), "rel": sensitivity_rel,
                                  "models": list(sensitivity_models),
                                  "centre": {m: r["test_px"] for m, r in centre["rows"].items()},
                                  "centre_fig10_half_span_mm": centre["fig10_half_span_mm"], "rows": rows}
        doc["sections_run"].append(sec)
        write()
    write()
    return doc


def _tried(path: Path, params: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every parameter set evaluated in this work folder (the search and probes that led to ``params``):
    per (sanding values that differ from the built-in defaults, seed, pairs) the test RMS per model."""
    from dataclasses import asdict

    from ..deform.manufacturing import SandingSpec

    if not path.exists():
        return []
    dflt = asdict(SandingSpec())
    groups: dict[str, dict[str, Any]] = {}
    for key, row in json.loads(path.read_text()).items():
        spec, model, prot = json.loads(key)
        if model is None or spec.get("sanding") is None:
            continue
        diff = {k: v for k, v in spec["sanding"].items() if dflt.get(k) != v}
        g = json.dumps([diff, spec["seed"], prot["train_pairs"], prot["test_pairs"], prot["noise_px"]], sort_keys=True)
        e = groups.setdefault(g, {"sanding_changed": diff, "seed": spec["seed"], "pairs": [prot["train_pairs"], prot["test_pairs"]],
                                  "noise_px": prot["noise_px"], "rows": {}})
        e["rows"][model] = {"test_px": row.get("test_px"), "train_px": row.get("train_px")}
    out = sorted(groups.values(), key=lambda e: (e["pairs"], json.dumps(e["sanding_changed"], sort_keys=True), e["seed"]))
    return out


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _f(v, nd=2):
    return "n/a" if v is None else f"{v:.{nd}f}"


def _row_cells(rows: Mapping[str, Any], models: Sequence[str]) -> str:
    return " | ".join(_f((rows.get(m) or {}).get("test_px") if isinstance(rows.get(m), Mapping) else rows.get(m)) for m in models)


def _markdown(doc: Mapping[str, Any]) -> str:
    rd = doc.get("rendered") or {}
    rend = rd.get("rows", {}) if rd.get("sanding_matches") else {}     # rendered with the evaluated values
    basel = (doc.get("baseline") or {}).get("rows", {})
    rend_before = {m: r.get("test_px") for m, r in ((doc.get("baseline") or {}).get("rendered_rows") or {}).items()}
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
    for n, v in doc["params"].items():
        L.append(f"| {n} | {v:g} |")
    if "full" in doc:
        fu = doc["full"]
        fm = fu["mean"]["rows"]
        L += ["", f"## Table 1 at {fu['protocol']['train_pairs']} + {fu['protocol']['test_pairs']} pairs, deformation seed(s) "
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
              "## Targets (synthetic)", "", "| target | value | pass |", "|---|---|---|"]
        for t in doc["targets"]:
            L.append(f"| {t['target']} | {t['value']} | {'PASS' if t['pass'] else 'FAIL'} |")
        if rd.get("targets"):
            L += ["", "## Targets (on renders)", "", "| target | value | pass |", "|---|---|---|"]
            for t in rd["targets"]:
                L.append(f"| {t['target']} | {t['value']} | {'PASS' if t['pass'] else 'FAIL'} |")
        L += ["", "Fig. 10 half span: the largest |deviation| from the rotational average of a least-squares four-hyperbola "
              "fit (eq. 1, the design's r0) of the true surface over the stereo band, averaged over both mirrors and seeds.", "",
              "| seed | mirror | four hyperbolas min / max (mm) | true surface min / max (mm) |", "|---|---|---|---|"]
        for sd, t in fu["per_seed"].items():
            for n, e in t["fig10"].items():
                L.append(f"| {sd} | {n} | {e['four_hyperbolas']['min_mm']:+.3f} / {e['four_hyperbolas']['max_mm']:+.3f} | "
                         f"{e['truth']['min_mm']:+.3f} / {e['truth']['max_mm']:+.3f} |")
    else:
        L += ["", "## Table 1", "", "Not run this time."]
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
    L += ["", "## Sensitivity"]
    if "sensitivity" in doc:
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
    else:
        L += ["", "Not run this time."]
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
    if "search" in doc:
        L += ["", "## Search path", "", "| params | objective |", "|---|---|"]
        for q in doc["search"]["path"]:
            L.append(f"| {json.dumps(q['params'])} | {q['objective']:.4f} |")
    L += ["", f"Time of the last run (sections not run were kept): {doc['seconds'] / 60:.0f} min."]
    return "\n".join(L) + "\n"
