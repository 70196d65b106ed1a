"""A manufacturing class's sanding parameters against Jud et al. Table 1, on synthetic corners.

A rendered Table 1 costs about an hour, so the parameters of a printed-sanded class are judged on
*synthetic* corners: the exact non-central projection of the board corners through the as-built rig
(the true deformed surfaces and the seeded assembly errors: :func:`as_built`,
:func:`mirrorlab.calibrate.synthetic.synthetic_observations`) plus Gaussian noise at the level the corner
detector shows on renders, whole boards only, as the detector finds them.  Everything after the corners
is the rendered table's protocol: the calibration starts from the CAD rig with the scene's assembly prior
(:func:`mirrorlab.calibrate.run.calibrate_observations`, as ``mirrorlab calibrate`` calls it) and the test
RMS re-estimates the test boards with the calibrated rig held fixed (:func:`mirrorlab.score.score.fit_test_boards`,
as ``mirrorlab score``).  Board poses are drawn exactly as a render draws them (:func:`board_poses`: the
render session's seeded draw with its visibility and occlusion tests), on the as-built rig without
deformation, so that they do not depend on the deformation being fitted.

:class:`Evaluator` keeps every evaluated table in a work folder (a result depends only on its key: the full
sanding spec, the seed, the model and the :class:`Protocol`); :func:`coordinate_search` fits the parameters
by coordinate descent on :func:`objective`; :func:`targets` judges a table against the paper.

Why here, in ``score``: the fit calibrates (``calibrate``) and scores (this package's test-board fit) the
rigs of a deformation (``deform``, ``scene``) on poses the renderer draws (``render``); ``score`` is the
lowest stage every one of those is below, so its imports point down the pipeline.  ``mirrorlab report
jud-fit`` (:mod:`mirrorlab.reports.jud_fit`) runs it and formats ``results/realism/jud-table1.*``.

Units: mm and rad inside; reprojection errors in px (full resolution).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

if TYPE_CHECKING:
    from ..scene.realise import RealRig

__all__ = ["JUD_TABLE1", "FIT_MODELS", "TABLE_MODELS", "FIT_PARAMS", "SEARCH_SPACE", "FIG10_HALF_SPAN_MM", "Protocol",
           "board_poses", "sanding_spec", "as_built", "synthetic_table", "fig10_span", "misfit", "SeedTable", "MeanTable",
           "SearchStep", "SearchResult", "Evaluator", "objective", "coordinate_search", "perturbed", "targets",
           "evaluated_sets", "json_default"]

#: Jud et al. Table 1, test reprojection RMS on real images (px)
JUD_TABLE1 = {"hyperbola:1": 2.72, "hyperbola:2": 2.66, "hyperbola:4": 2.2, "hyperbola:8": 2.36,
              "poly:2": 3.93, "poly:4": 3.37, "poly:6": 3.25, "poly:8": 3.23, "poly:10": 3.21}
#: the models the search evaluates (cheap and telling: symmetric, the best, the over-fitting one, a polynomial)
FIT_MODELS = ("hyperbola:1", "hyperbola:4", "hyperbola:8", "poly:6")
#: every row of Jud et al. Table 1
TABLE_MODELS = tuple(JUD_TABLE1)
#: Jud et al. Fig. 10: the four-hyperbola shape's deviation from its rotational average spans about +-0.25 mm
FIG10_HALF_SPAN_MM = 0.25
#: the parameters the fit moves (and a sensitivity study perturbs)
FIT_PARAMS = ("amplitude", "radial_variation", "corner_harmonic", "spectral_slope", "radial_modes", "spots", "spot_size")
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
#: where an :class:`Evaluator` keeps its tables, in its work folder
TABLES_FILE = "tables.json"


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


def board_poses(scene: str, seed: int, pairs: int, work: str | Path, *,
                echo: Callable[[str], None] | None = None) -> np.ndarray:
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
        rr = realise(_scene(scene), deform=False)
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


def as_built(scene: str, spec) -> RealRig:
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


def synthetic_table(rr: RealRig, protocol: Protocol, models: Sequence[str], poses_train: np.ndarray,
                    poses_test: np.ndarray, *, noise_seed: int = 0, echo: Callable[[str], None] | None = None,
                    on_row: Callable[[str, dict[str, Any]], None] | None = None) -> dict[str, dict[str, Any]]:
    """Per model: train and test reprojection RMS (px) of a calibration of the as-built rig ``rr`` from
    synthetic corners of ``poses_train``, scored on ``poses_test`` (the rendered table's protocol).
    ``on_row(model, row)`` is called as each model is done."""
    from ..calibrate.dataset import rig_pose_prior_sigma
    from ..calibrate.run import FitSettings, calibrate_observations
    from ..calibrate.setup import start_state, state_from_rig
    from ..calibrate.synthetic import board_grid
    from .score import fit_test_boards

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
    fit = FitSettings(prior_sigma=rig_pose_prior_sigma(rr.scene.assembly.tolerance))
    out: dict[str, dict[str, Any]] = {}
    for model in models:
        t0 = time.perf_counter()
        res = calibrate_observations(st0, obs_train, pattern, model, hyperbolas=hyp, settings=fit)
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


def fig10_span(rr: RealRig) -> dict[str, dict[str, Any]]:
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


# -- the evaluated tables -----------------------------------------------------------------------------

@dataclass(frozen=True)
class SeedTable:
    """One deformation seed's synthetic table: per model its :func:`synthetic_table` row, and the
    :func:`fig10_span` of its rig."""

    rows: Mapping[str, Mapping[str, Any]]
    fig10: Mapping[str, Mapping[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {"rows": dict(self.rows), "fig10": dict(self.fig10)}


@dataclass(frozen=True)
class MeanTable:
    """Synthetic tables averaged over deformation seeds: per model (``rows``) the mean test RMS (px; None
    when no seed gave one), each seed's and the mean train RMS; the :func:`misfit` of the means and the
    Fig. 10 half span (mm, the mean over mirrors and seeds of the four-hyperbola fit's largest deviation)."""

    params: Mapping[str, Any]
    seeds: tuple[int, ...]
    rows: Mapping[str, Mapping[str, Any]]
    misfit: float
    fig10_half_span_mm: float

    @property
    def test_px(self) -> dict[str, float | None]:
        """Per model the mean test RMS (px)."""
        return {m: r["test_px"] for m, r in self.rows.items()}

    def to_dict(self) -> dict[str, Any]:
        return {"params": dict(self.params), "seeds": list(self.seeds), "rows": {m: dict(r) for m, r in self.rows.items()},
                "misfit": self.misfit, "fig10_half_span_mm": self.fig10_half_span_mm}


class Evaluator:
    """Synthetic tables of a protocol, one per (parameters, deformation seed, model), kept in
    ``work/tables.json`` (a result depends only on its key: the full sanding spec, the seed, the model
    and the protocol), so a rerun redoes only what is new."""

    def __init__(self, protocol: Protocol, work: str | Path, echo: Callable[[str], None] | None = None):
        self.protocol = protocol
        self.work = Path(work)
        self.say = echo or (lambda m: None)
        self.poses = (board_poses(protocol.scene, protocol.train_seed, protocol.train_pairs, work, echo=echo),
                      board_poses(protocol.scene, protocol.test_seed, protocol.test_pairs, work, echo=echo))
        self.path = self.work / TABLES_FILE
        self.cache: dict[str, Any] = json.loads(self.path.read_text()) if self.path.exists() else {}

    def _key(self, spec, model: str | None) -> str:
        d = {k: v for k, v in asdict(spec).items() if k != "provenance"}   # provenance does not change a surface
        return json.dumps([d, model, self.protocol.to_dict()], sort_keys=True, default=float)

    def _save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.cache, default=json_default))
        tmp.replace(self.path)

    def _evaluate(self, spec, params: Mapping[str, Any], seed: int, todo: Sequence[str]) -> None:
        """Fig. 10 and the ``todo`` models of deformation ``spec``, each kept as soon as it is done."""
        t0 = time.perf_counter()
        self.say(f"seed {seed}: {dict(params)}")
        rr = as_built(self.protocol.scene, spec)
        self.cache[self._key(spec, None)] = fig10_span(rr)
        self._save()

        def keep(m: str, row: dict[str, Any]) -> None:
            self.cache[self._key(spec, m)] = row
            self._save()

        synthetic_table(rr, self.protocol, todo, *self.poses, noise_seed=seed, echo=self.say, on_row=keep)
        self.say(f"seed {seed}: {len(todo)} model(s) in {time.perf_counter() - t0:.0f} s")

    def table(self, params: Mapping[str, Any], seed: int, models: Sequence[str] = FIT_MODELS) -> SeedTable:
        """The table of sanding ``params`` (over the spec file's) for deformation ``seed``: evaluated where new."""
        spec = sanding_spec(params, seed)
        todo = [m for m in models if self._key(spec, m) not in self.cache]
        if todo or self._key(spec, None) not in self.cache:
            self._evaluate(spec, params, seed, todo)
        return SeedTable({m: self.cache[self._key(spec, m)] for m in models}, self.cache[self._key(spec, None)])

    def mean_table(self, params: Mapping[str, Any], seeds: Sequence[int], models: Sequence[str] = FIT_MODELS) -> MeanTable:
        """Per model the test RMS averaged over the deformation seeds (and each seed's), the misfit, Fig. 10."""
        per = {s: self.table(params, s, models) for s in seeds}
        rows = {}
        for m in models:
            v = [per[s].rows[m].get("test_px") for s in seeds]
            ok = [x for x in v if x is not None and np.isfinite(x)]
            rows[m] = {"test_px": float(np.mean(ok)) if ok else None, "per_seed_test_px": v,
                       "train_px": float(np.mean([per[s].rows[m].get("train_px") or np.nan for s in seeds]))}
        fig = [max(abs(e["four_hyperbolas"]["min_mm"]), abs(e["four_hyperbolas"]["max_mm"]))
               for s in seeds for e in per[s].fig10.values()]
        return MeanTable(dict(params), tuple(seeds), rows, misfit(rows), float(np.mean(fig)))


def evaluated_sets(work: str | Path) -> list[dict[str, Any]]:
    """Every parameter set an :class:`Evaluator` evaluated in ``work``: per (sanding values that differ from
    the built-in defaults, seed, pairs, noise) the test and train RMS per model, ordered by pairs, values, seed."""
    from ..deform.manufacturing import SandingSpec

    path = Path(work) / TABLES_FILE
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
    return sorted(groups.values(), key=lambda e: (e["pairs"], json.dumps(e["sanding_changed"], sort_keys=True), e["seed"]))


def json_default(o):
    """``json.dumps``'s ``default`` for the numpy scalars and arrays in a table."""
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


# -- the fit ------------------------------------------------------------------------------------------

def objective(mt: MeanTable, fig10_weight: float = 0.25) -> float:
    """What the search minimises: the Table 1 misfit (mean squared log ratio) plus ``fig10_weight`` times
    the squared log ratio of the four-hyperbola deviation's half span to Fig. 10's 0.25 mm."""
    return float(mt.misfit + fig10_weight * math.log(mt.fig10_half_span_mm / FIG10_HALF_SPAN_MM) ** 2)


@dataclass(frozen=True)
class SearchStep:
    """One point of the search: the parameters, their :func:`objective`, misfit, Fig. 10 half span (mm) and
    test RMS per model (px)."""

    params: Mapping[str, Any]
    objective: float
    misfit: float
    fig10_half_span_mm: float
    rows: Mapping[str, float | None]

    @classmethod
    def of(cls, params: Mapping[str, Any], mt: MeanTable) -> "SearchStep":
        return cls(dict(params), objective(mt), mt.misfit, mt.fig10_half_span_mm, mt.test_px)

    def to_dict(self) -> dict[str, Any]:
        return {"params": dict(self.params), "objective": self.objective, "misfit": self.misfit,
                "fig10_half_span_mm": self.fig10_half_span_mm, "rows": dict(self.rows)}


@dataclass(frozen=True)
class SearchResult:
    """Where :func:`coordinate_search` ended (``params``, its ``objective`` and table) and every point it tried."""

    params: Mapping[str, Any]
    objective: float
    best: MeanTable
    path: tuple[SearchStep, ...] = field(default=())


def _step(name: str, value: float, direction: int, factor: float) -> float | None:
    kind, lo, hi = SEARCH_SPACE[name]
    if kind == "int":
        v = int(round(value)) + direction * max(1, int(round(factor)) if factor >= 1.5 else 1)
    else:
        v = value * (factor ** direction)
    if not lo <= v <= hi:
        return None
    return v


def coordinate_search(ev: Evaluator, start: Mapping[str, Any], names: Sequence[str], seeds: Sequence[int], *,
                      rounds: int = 2, factors: Sequence[float] = (1.5, 1.2)) -> SearchResult:
    """Coordinate descent on ``names`` from ``start``: per round and step factor, try each parameter up
    and down (multiplicatively; integers by ``round(factor)``, at least one) and keep the first step
    that improves :func:`objective`; deterministic, so the same command gives the same path."""
    x = dict(start)
    best = ev.mean_table(x, seeds)
    best_f = objective(best)
    path = [SearchStep.of(x, best)]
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
                    path.append(SearchStep.of(y, mt))
                    f = path[-1].objective
                    ev.say(f"{n} = {v:.4g}: objective {f:.4f} (best {best_f:.4f})")
                    if f < best_f:
                        x, best, best_f, improved = y, mt, f, True
                        break
            if not improved:
                break
    return SearchResult(x, best_f, best, tuple(path))


def perturbed(name: str, value: float, rel: float) -> float:
    """``value`` of sanding parameter ``name`` moved by the relative step ``rel`` (an integer by at least one,
    not below its lower bound)."""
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
