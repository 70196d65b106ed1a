"""Running a sweep: every variant of a spec evaluated on Dask, cached by content, failures kept as rows.

``run_sweep(spec, out)`` (``mirrorlab sweep SPEC.toml --out DIR``):

* each variant's scene (designs inline) is resolved first; its content hash (level, the level's options,
  the resolved scene, the package version) names its run directory ``DIR/variants/HASH/``, which holds
  ``variant.json`` (everything needed to redo it) and ``result.json``.  A variant whose ``result.json``
  is there (finished, or failed for a reason of its own) is not run again: a rerun of an unchanged spec
  runs nothing, a changed spec only what it changes;
* the others run on Dask distributed: a ``LocalCluster`` by default (processes, one thread and one
  Mitsuba thread each, an explicit memory limit), or the scheduler at an address.  The cluster is started
  only when something needs running.  A variant whose worker dies is retried once
  (``distributed.scheduler.allowed-failures = 1``), then recorded as an error;
* a variant that fails (the rig check refuses it, a design is invalid, a calibration fails) is a row with
  its status and reason while the sweep goes on; the table is rewritten after every variant, so nothing
  finished is lost if the sweep is stopped;
* results: ``DIR/results.csv`` and ``DIR/results.parquet`` (one row per variant: parameters, status,
  reason, seconds, cached, figures), ``DIR/sweep.json`` (the spec, counts, timing), ``DIR/figures.png``
  (each figure against each parameter) and ``DIR/pareto.png`` (the Pareto front of ``[report] pareto``);
* ``[optimise]``: Optuna (TPE, or NSGA-II for several objectives) asked and told from the same loop,
  ``batch`` trials at a time, its study in ``DIR/optuna.journal`` (journal-file storage: a rerun
  continues the study).

Level ``metrics``: :func:`mirrorlab.sweep.metrics.design_metrics`.  ``plan``: the metrics and the
calibration planner's prediction.  ``render``: the metrics, then a small training and test dataset,
their render check, a calibration and its score (and, with ``distance_m``, a distance experiment); on a Dask
worker the training set's frames render in shards (one per worker) and the test set as tasks of their own on
the cluster's workers, side by side, and the shards are merged into one dataset
(:func:`mirrorlab.dataset.writer.merge_shards`).
"""

from __future__ import annotations

import math
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Mapping

from ..errors import InputError
from ..serialize import read_json, write_json_atomic
from ..scene.scene import load_scene
from .spec import METRICS_DEFAULTS, SweepSpec, load_spec, variant_hash, variant_scene_dict

__all__ = ["run_sweep", "evaluate_variant", "SWEEP_SCHEMA", "WORKER_ENV"]

SWEEP_SCHEMA = "mirrorlab.sweep-result/1"
RESULT_SCHEMA = "mirrorlab.sweep-variant/1"
#: environment of each worker process: one thread per library (the workers are the parallelism)
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
              "MIRRORLAB_RENDER_THREADS": "1"}
#: a test hook: a path; the first variant to run creates it and kills its worker (the retry is then tested)
DIE_ONCE_ENV = "MIRRORLAB_SWEEP_TEST_DIE_ONCE"


# -- one variant (runs in a worker) ------------------------------------------------------------------------

def evaluate_variant(level: str, options: Mapping[str, Any], scene_dict: Mapping[str, Any], run_dir: str,
                     params: Mapping[str, Any], vhash: str, scene_source: str | None = None) -> dict[str, Any]:
    """Evaluate one variant into ``run_dir``; returns (and writes as ``result.json``) its result: ``status``
    ``ok`` | ``failed`` (its own reason: a refused rig, an invalid design, a failed calibration) | ``error``
    (an unexpected exception, with its traceback's last line).  ``scene_source``: the base scene's file, whose
    folder the variant's relative paths resolve against (and which errors name)."""
    marker = os.environ.get(DIE_ONCE_ENV)
    if marker and not Path(marker).exists():
        Path(marker).write_text(f"killed the worker running {vhash}\n")
        os._exit(17)
    t0 = time.perf_counter()
    out = Path(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "variant.json", {"schema": RESULT_SCHEMA, "hash": vhash, "level": level, "options": dict(options),
                                             "params": dict(params), "scene_source": scene_source, "scene": dict(scene_dict)})
    res: dict[str, Any] = {"schema": RESULT_SCHEMA, "hash": vhash, "params": dict(params), "level": level}
    figures: dict[str, Any] = {}          # filled as the stages finish: a failure keeps what came before it
    try:
        reason = _evaluate(level, options, scene_dict, out, figures, scene_source)
        res.update(status="ok" if reason is None else "failed", reason=reason, figures=figures)
    except InputError as e:
        res.update(status="failed", reason=str(e), figures=figures)
    except Exception as e:  # noqa: BLE001  (a row with its reason, never a crash mid-sweep)
        res.update(status="error", reason=f"{type(e).__name__}: {e}", figures=figures,
                   traceback=traceback.format_exc().strip().splitlines()[-3:])
    res["seconds"] = time.perf_counter() - t0
    write_json_atomic(out / "result.json", res)
    return res


def _evaluate(level: str, o: Mapping[str, Any], scene_dict: Mapping[str, Any], out: Path, figures: dict[str, Any],
              scene_source: str | None = None) -> str | None:
    from ..scene.scene import Scene
    from ..serialize import write_json_atomic as wj
    from .metrics import design_metrics

    sc = Scene.from_dict(scene_dict, source=scene_source)
    mo = o.get("metrics", o) if level != "metrics" else o
    mo = {**METRICS_DEFAULTS, **(mo or {})}
    m = design_metrics(sc, mo["distances_mm"], mo["ranges_mm"], noise_px=mo["noise_px"], printability=mo["printability"],
                       n_az=int(mo["fan"][0]), n_r=int(mo["fan"][1]))
    wj(out / "metrics.json", m.to_dict())
    figures.update(m.figures())
    if not m.check["ok"]:
        return "rig check: " + "; ".join(f"{p['field']}: {p['message']}" for p in m.check["problems"])
    if level == "plan":
        from ..calibrate.plan import plan_calibration

        p = plan_calibration(sc, placement=o.get("placement"), boards=int(o["boards"]), model=o.get("model"))
        wj(out / "plan.json", p.to_dict())
        figures.update({f"plan.{k}": v for k, v in p.headline().items()})
    elif level == "render":
        _render_level(sc, o, out, figures)
        if figures.get("calibration.ok") == 0.0:
            return f"calibration failed: {figures.get('calibration.reason')}"
    return None


def _render_level(sc, o: Mapping[str, Any], out: Path, f: dict[str, Any]) -> None:
    from ..calibrate.dataset import calibrate_dataset
    from ..render.check import check_dataset
    from ..score import score_calibration

    seed = int(o.get("seed") or 0)
    kw = dict(scale=float(o["scale"]), spp=o.get("spp"))
    client = _worker_client()
    if client is None:
        render_set(sc.to_dict(), str(out / "train"), int(o["pairs"]), seed, kw, sc.source)
        render_set(sc.to_dict(), str(out / "test"), int(o["test_pairs"]), seed + 1000, kw, sc.source)
    else:
        # on a Dask worker: the training set's frames in shards (one per worker, frame k in shard k mod n) and the
        # test set render as tasks of their own on the cluster's workers, then the shards become one dataset
        from ..dataset.writer import merge_shards

        with client as c:
            n = max(1, min(int(o["pairs"]), len(c.scheduler_info()["workers"])))
            pairs = int(o["pairs"])
            shards = [(str(out / f"train.shard{i}"), [k for k in range(pairs) if k % n == i]) for i in range(n)]
            train = out / "train"
            if (train / "manifest.json").is_file():         # a finished training set of an earlier, stopped run
                shards = [(str(train), None)]
            futs = [c.submit(render_set, sc.to_dict(), folder, pairs, seed, kw, sc.source, frames, pure=False)
                    for folder, frames in shards]
            futs.append(c.submit(render_set, sc.to_dict(), str(out / "test"), int(o["test_pairs"]), seed + 1000, kw,
                                 sc.source, pure=False))
            c.gather(futs)
        if shards[0][1] is not None:
            merge_shards(train, [Path(f) for f, _ in shards])
        f["render.train_shards"] = float(len(shards))
    chk = check_dataset(out / "train").to_dict()
    f["render.check_mean_px"] = (chk.get("overall") or {}).get("mean_px")
    f["render.check_sb_mean_px"] = (chk.get("sb") or {}).get("mean_px")
    c = calibrate_dataset(out / "train", o["model"], out / "calib.json", workers=1, plot=False)
    cd = c.to_dict()
    f["calibration.ok"] = float(bool(c.ok))
    f["calibration.reason"] = None if c.ok else cd.get("reason")
    f["calibration.train_rms_px"] = cd.get("train_reprojection_rms_px")
    if c.ok:
        s = score_calibration(out / "calib.json", out / "test", out / "score.json", workers=1, plot=False).to_dict()
        f["score.test_rms_px"] = s.get("test_reprojection_rms_px")
        f["score.triangulation_rms_mm"] = s.get("triangulation_rms_mm")
        for n, mm in (s.get("mirrors") or {}).items():
            f[f"score.{n}.height_rms_um"] = mm.get("height_rms_um")
        if o.get("distance_m"):
            from ..experiments import distance_experiment

            d = distance_experiment(sc, out / "distance", distances_m=(float(o["distance_m"]),), repeats=1,
                                    geometries=(str(out / "calib.json"),), scale=float(o["scale"]), progress=False)
            dd = d.to_dict() if hasattr(d, "to_dict") else dict(d)
            from ..serialize import write_json_atomic as wj

            wj(out / "distance.summary.json", dd)
            for g in (dd.get("results") or {}).values():       # one geometry: the calibration
                row = next(iter(g.values()), {}) if isinstance(g, Mapping) else {}
                f["distance.measured_m"] = row.get("measured_m")
                f["distance.relative_error_pct"] = row.get("relative_error_pct")


def render_set(scene_dict: Mapping[str, Any], folder: str, pairs: int, seed: int, kw: Mapping[str, Any],
               scene_source: str | None = None, frames=None) -> str:
    """Render one dataset of a render-level variant, or a shard of it (``frames``): a task of its own on a worker."""
    from ..render.dataset import render_dataset
    from ..scene.scene import Scene

    render_dataset(Scene.from_dict(scene_dict, source=scene_source), folder, pairs=pairs, seed=seed, progress=False,
                   maps=False, frames=frames, **kw)
    return folder


def _worker_client():
    """A client for tasks submitted from inside a Dask task (``worker_client``: the task leaves its slot while it
    waits), or None outside a worker."""
    try:
        from distributed import get_worker, worker_client

        get_worker()
    except (ImportError, ValueError):
        return None
    return worker_client()


# -- the sweep ---------------------------------------------------------------------------------------------

def _cached(run_dir: Path, vhash: str) -> dict[str, Any] | None:
    p = run_dir / "result.json"
    if not p.is_file():
        return None
    try:
        r = read_json(p)
    except Exception:  # noqa: BLE001  (an unreadable result is run again)
        return None
    return r if r.get("hash") == vhash and r.get("status") in ("ok", "failed") else None


class _Cluster:
    """Dask client, started on first use."""

    def __init__(self, scheduler: str, workers: int, memory_limit: str, say: Callable[[str], None]):
        self.scheduler, self.workers, self.memory_limit, self.say = scheduler, workers, memory_limit, say
        self.client = None
        self.cluster = None
        self.start_seconds = 0.0

    def get(self):
        if self.client is None:
            import dask
            from distributed import Client, LocalCluster

            t0 = time.perf_counter()
            # for this sweep only (undone in close()); a remote scheduler keeps its own configuration: set
            # distributed.scheduler.allowed-failures = 1 there for the same retry
            self._config = dask.config.set({"distributed.scheduler.allowed-failures": 1, "distributed.worker.daemon": False,
                                            "distributed.nanny.pre-spawn-environ": WORKER_ENV})
            if self.scheduler == "local":
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                            memory_limit=self.memory_limit, dashboard_address=None, env=dict(WORKER_ENV))
                self.client = Client(self.cluster)
            else:
                self.client = Client(self.scheduler)
            self.start_seconds = time.perf_counter() - t0
            self.say(f"dask: {self.scheduler} scheduler, {len(self.client.scheduler_info()['workers'])} workers "
                     f"(started in {self.start_seconds:.1f} s)")
        return self.client

    def close(self):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        if getattr(self, "_config", None) is not None:
            self._config.__exit__(None, None, None)
            self._config = None


def _row(spec: SweepSpec, r: Mapping[str, Any], cached: bool, index: int, trial: int | None = None) -> dict[str, Any]:
    row: dict[str, Any] = {"variant": index, "hash": r.get("hash"), "status": r.get("status"), "reason": r.get("reason"),
                           "seconds": r.get("seconds"), "cached": cached}
    if trial is not None:
        row["trial"] = trial
    for p in spec.params:
        v = (r.get("params") or {}).get(p)
        row[p] = v if not isinstance(v, (list, dict)) else str(v)
    figs = r.get("figures") or {}
    keep = spec.figures or tuple(k for k in figs)
    for k in keep:
        v = figs.get(k)
        row[k] = v if isinstance(v, (int, float, str)) or v is None else str(v)
    return row


def _write_table(rows: list[dict[str, Any]], out: Path) -> None:
    import csv

    from ..atomic import atomic_path

    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with atomic_path(out / "results.csv") as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols)
            w.writeheader()
            for r in rows:
                w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})


def _write_parquet(rows: list[dict[str, Any]], out: Path) -> None:
    import pandas as pd

    from ..atomic import atomic_path

    df = pd.DataFrame(rows)
    for c in df.columns:
        if df[c].dtype == object:
            df[c] = df[c].map(lambda v: None if v is None else str(v) if not isinstance(v, (int, float, bool)) else v)
    with atomic_path(out / "results.parquet") as tmp:
        df.to_parquet(tmp, index=False)


def run_sweep(spec: str | Path | SweepSpec, out: str | Path, scheduler: str = "local", workers: int = 2,
              memory_limit: str = "4GiB", echo: Callable[[str], None] | None = None, progress: bool = True,
              limit: int | None = None) -> dict[str, Any]:
    """Run ``spec`` into ``out`` (see the module's docstring); returns ``sweep.json``'s document.  ``limit``:
    only the first that many variants (or trials): a quick try of a spec."""
    from tqdm import tqdm

    say = echo or (lambda m: None)
    sp = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    if limit is not None and sp.optimise is not None:
        import dataclasses

        sp = dataclasses.replace(sp, optimise=dataclasses.replace(sp.optimise, trials=min(sp.optimise.trials, limit)))
    out = Path(out)
    (out / "variants").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    opts = sp.options[sp.level] if sp.level == "metrics" else {**sp.options[sp.level], "metrics": sp.options["metrics"]}
    cl = _Cluster(scheduler, workers, memory_limit, say)
    rows: list[dict[str, Any]] = []
    counts = {"ok": 0, "failed": 0, "error": 0, "cached": 0, "ran": 0, "rejected": 0}

    def record(r: Mapping[str, Any], cached: bool, index: int, trial: int | None = None) -> dict[str, Any]:
        row = _row(sp, r, cached, index, trial)
        rows.append(row)
        counts[r["status"]] = counts.get(r["status"], 0) + 1
        # rejected: the variant's scene could not be built (nothing ran, nothing to cache)
        counts["rejected" if r.get("hash") is None else "cached" if cached else "ran"] += 1
        _write_table(sorted(rows, key=lambda x: x["variant"]), out)
        return row

    base_scene = load_scene(sp.scene).source

    def prepare(index: int, params: Mapping[str, Any]):
        """(hash, run dir, scene dict) of a variant, or a failed result when it cannot even be built."""
        try:
            d = variant_scene_dict(sp, params)
            h = variant_hash(sp.level, opts, d, str(Path(base_scene).parent) if base_scene else None)
        except Exception as e:  # noqa: BLE001  (a bad variant is a row, never the end of the sweep)
            return None, {"hash": None, "status": "failed", "reason": str(e), "params": dict(params), "seconds": 0.0}
        return (h, out / "variants" / h, d), _cached(out / "variants" / h, h)

    try:
        if sp.optimise is None:
            points = sp.points()[:limit] if limit is not None else sp.points()
            say(f"sweep {sp.name}: {len(points)} variants at level {sp.level}")
            todo = []
            bar = tqdm(total=len(points), desc=f"sweep {sp.name}", unit="variant", file=sys.stderr, disable=not progress)
            for i, params in enumerate(points):
                job, done = prepare(i, params)
                if done is not None:
                    record(done, job is not None, i)
                    bar.update(1)
                else:
                    todo.append((i, params, job))
            if todo:
                from distributed import as_completed

                client = cl.get()
                futs = {}
                for i, params, (h, rd, d) in todo:
                    f = client.submit(evaluate_variant, sp.level, opts, d, str(rd), params, h, base_scene,
                                      key=f"variant-{i}-{h}", pure=False)
                    futs[f] = (i, params, h)
                for f in as_completed(futs):
                    i, params, h = futs[f]
                    r = _result_of(f, params, h)
                    row = record(r, False, i)
                    bar.update(1)
                    say(f"[{len(rows)}/{len(points)}] variant {i} {row['status']}"
                        + (f" ({r['seconds']:.1f} s)" if r.get("seconds") is not None else "")
                        + (f": {r['reason']}" if r.get("reason") else ""))
            bar.close()
        else:
            _optimise(sp, out, opts, cl, prepare, record, say, workers, progress, base_scene)
    finally:
        cl.close()
    rows.sort(key=lambda x: x["variant"])
    _write_table(rows, out)
    # a rerun that ran nothing and found the same rows keeps the table's Parquet copy and plots
    import hashlib
    import json

    digest = hashlib.sha256(json.dumps([{k: v for k, v in r.items() if k not in ("cached", "seconds")} for r in rows],
                                       sort_keys=True, default=str).encode()).hexdigest()[:16]
    prev = read_json(out / "sweep.json") if (out / "sweep.json").is_file() else {}
    if counts["ran"] == 0 and prev.get("rows_digest") == digest and all((out / f).is_file() for f in prev.get("files", [])):
        plots = [f for f in prev["files"] if f.endswith(".png")]
        say("nothing ran and the rows are unchanged: results.parquet and the plots kept")
    else:
        _write_parquet(rows, out)
        from .plots import sweep_plots

        figs = list(sp.figures) or sorted({k for r in rows for k in r if k.startswith("pair.")})[:6]
        plots = [p.name for p in sweep_plots(rows, [p for p in sp.params], figs, out, sp.pareto)]
    doc = {"rows_digest": digest, "schema": SWEEP_SCHEMA, "name": sp.name, "spec": sp.raw, "spec_file": sp.source, "level": sp.level,
           "variants": len(rows), "counts": counts, "seconds": time.perf_counter() - t0,
           "cluster_start_seconds": cl.start_seconds, "scheduler": scheduler, "workers": workers, "limit": limit,
           "files": ["results.csv", "results.parquet", *plots], "redo": f"mirrorlab sweep {sp.source} --out {out}"}
    write_json_atomic(out / "sweep.json", doc)
    return doc


def _result_of(f, params, h) -> dict[str, Any]:
    """A future's result, or an error row (its worker died twice, or it raised outside the guard)."""
    try:
        return f.result()
    except Exception as e:  # noqa: BLE001
        return {"hash": h, "status": "error", "reason": f"{type(e).__name__}: {e}", "params": dict(params), "seconds": None}


def _optimise(sp: SweepSpec, out: Path, opts, cl: _Cluster, prepare, record, say, workers: int, progress: bool,
              base_scene: str | None) -> None:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from optuna.trial import TrialState

    o = sp.optimise
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = (optuna.samplers.NSGAIISampler(seed=o.seed, population_size=max(4, o.batch or workers * 2))
               if o.sampler_name == "nsga2" else optuna.samplers.TPESampler(seed=o.seed))
    storage = JournalStorage(JournalFileBackend(str(out / "optuna.journal")))
    study = optuna.create_study(study_name=sp.name, storage=storage, sampler=sampler, load_if_exists=True,
                                directions=["maximize" if s == "max" else "minimize" for _, s in o.objectives])
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):   # left running by a stopped sweep
        study.tell(t.number, state=TrialState.FAIL)
    done = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL)))
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL)):
        r = (t.user_attrs or {}).get("result")
        if r:
            record(r, True, t.number, t.number)
    say(f"optimise {sp.name}: {o.sampler_name}, {o.trials} trials ({done} done before), objectives "
        + ", ".join(f"{s} {f}" for f, s in o.objectives))
    batch = o.batch or workers

    def values(r):
        if r.get("status") != "ok":
            return None
        v = [(r.get("figures") or {}).get(f) for f, _ in o.objectives]
        return None if any(x is None or not math.isfinite(float(x)) for x in v) else [float(x) for x in v]

    def tell(trial, r):
        trial.set_user_attr("result", {k: v for k, v in r.items() if k != "traceback"})
        v = values(r)
        study.tell(trial, v if v is not None else None, state=TrialState.COMPLETE if v is not None else TrialState.FAIL)

    running: dict[Any, tuple[Any, dict[str, Any], str]] = {}
    from distributed import wait

    while done < o.trials or running:
        while done + len(running) < o.trials and len(running) < batch:
            trial = study.ask()
            params = {}
            for n, pr in o.params.items():
                if isinstance(pr.get("choices"), list):
                    params[n] = trial.suggest_categorical(n, pr["choices"])
                else:
                    params[n] = trial.suggest_float(n, float(pr["low"]), float(pr["high"]), log=bool(pr.get("log", False)),
                                                    step=pr.get("step"))
            job, cached = prepare(trial.number, params)
            if cached is not None:
                tell(trial, cached)
                record(cached, job is not None, trial.number, trial.number)
                done += 1
                continue
            h, rd, d = job
            f = cl.get().submit(evaluate_variant, sp.level, opts, d, str(rd), params, h, base_scene,
                                key=f"trial-{trial.number}-{h}", pure=False)
            running[f] = (trial, params, h)
        if not running:
            continue
        finished, _ = wait(list(running), return_when="FIRST_COMPLETED")
        for f in finished:
            trial, params, h = running.pop(f)
            r = _result_of(f, params, h)
            tell(trial, r)
            row = record(r, False, trial.number, trial.number)
            done += 1
            say(f"[trial {trial.number}] {row['status']}" + (f": {r['reason']}" if r.get("reason") else "")
                + ("" if values(r) is None else " -> " + ", ".join(f"{x:.4g}" for x in values(r))))
    best = study.best_trials
    write_json_atomic(out / "optuna.best.json", {"objectives": [list(x) for x in o.objectives], "sampler": o.sampler_name,
                                                 "best_trials": [{"number": t.number, "values": t.values, "params": t.params}
                                                                 for t in best]})
