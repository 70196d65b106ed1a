"""Running a sweep: every variant of a spec evaluated on Dask, cached by content, failures kept as rows.

``run_sweep(spec, out)`` (``mirrorlab sweep SPEC.toml --out DIR``; a :class:`SweepResult`):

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
  its status and reason (its :class:`VariantResult`) while the sweep goes on; the table is rewritten after
  every variant, so nothing finished is lost if the sweep is stopped;
* results: ``DIR/results.csv`` and ``DIR/results.parquet`` (one row per variant: parameters, status,
  reason, seconds, cached, figures), ``DIR/sweep.json`` (the spec, counts, timing), ``DIR/figures.png``
  (each figure against each parameter) and ``DIR/pareto.png`` (the Pareto front of ``[report] pareto``);
* ``[optimise]``: Optuna (TPE, or NSGA-II for several objectives) asked and told from the same loop,
  ``batch`` trials at a time, its study in ``DIR/optuna.journal`` (journal-file storage: a rerun
  continues the study).

Level ``metrics``: :func:`mirrorlab.scene.metrics.design_metrics`.  ``plan``: the metrics and the
calibration planner's prediction.  ``render``: the metrics, then a small training and test dataset,
their render check, a calibration and its score (and, with ``distance_m``, a distance experiment); on a Dask
worker the training set's frames render in shards (one per worker) and the test set as tasks of their own on
the cluster's workers, side by side, and the shards are merged into one dataset
(:func:`mirrorlab.dataset.writer.merge_shards`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from ..errors import InputError
from ..serialize import DocumentResult, read_json, write_json_atomic
from ..scene.scene import load_scene
from .spec import METRICS_DEFAULTS, SweepSpec, load_spec, variant_hash, variant_scene_dict

__all__ = ["run_sweep", "evaluate_variant", "render_set", "SweepResult", "SweepCounts", "VariantJob", "VariantResult",
           "SWEEP_SCHEMA", "WORKER_ENV"]

SWEEP_SCHEMA = "mirrorlab.sweep-result/1"
RESULT_SCHEMA = "mirrorlab.sweep-variant/1"
#: environment of each worker process: one thread per library (the workers are the parallelism)
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
              "MIRRORLAB_RENDER_THREADS": "1"}
#: a test hook: a path; the first variant to run creates it and kills its worker (the retry is then tested)
DIE_ONCE_ENV = "MIRRORLAB_SWEEP_TEST_DIE_ONCE"


# -- one variant (runs in a worker) ------------------------------------------------------------------------

@dataclass(frozen=True)
class VariantJob:
    """One variant to evaluate, as a worker receives it: the spec's ``level`` and that level's ``options``, the
    variant's resolved ``scene`` (a scene dict, designs inline), its run directory, its parameters by dotted
    name, its content hash, and the base scene's file (``scene_source``: the variant's relative paths resolve
    against its folder, and errors name it)."""

    level: str
    options: Mapping[str, Any]
    scene: Mapping[str, Any]
    run_dir: str
    params: Mapping[str, Any]
    hash: str
    scene_source: str | None = None

    def variant_dict(self) -> dict[str, Any]:
        """``variant.json``: everything needed to redo the variant."""
        return {"schema": RESULT_SCHEMA, "hash": self.hash, "level": self.level, "options": dict(self.options),
                "params": dict(self.params), "scene_source": self.scene_source, "scene": dict(self.scene)}


@dataclass(frozen=True)
class VariantResult(DocumentResult):
    """A variant's result (``result.json`` is :meth:`to_dict`): ``status`` ``ok`` | ``failed`` (its own reason: a
    refused rig, an invalid design, a failed calibration, a scene that cannot be built) | ``error`` (an unexpected
    exception, or a worker lost twice), its ``reason``, parameters, figures by dotted name and seconds (None where
    its worker was lost).  ``hash`` is None for a variant whose scene could not be built (nothing ran)."""

    hash: str | None
    status: str
    reason: str | None
    params: Mapping[str, Any]
    figures: Mapping[str, Any]
    seconds: float | None
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "VariantResult":
        return cls(d.get("hash"), str(d["status"]), d.get("reason"), dict(d.get("params") or {}),
                   dict(d.get("figures") or {}), d.get("seconds"), dict(d))

    @classmethod
    def rejected(cls, params: Mapping[str, Any], reason: str) -> "VariantResult":
        """A variant whose scene could not be built: failed, nothing ran."""
        return cls.from_dict({"hash": None, "status": "failed", "reason": reason, "params": dict(params), "seconds": 0.0})

    @classmethod
    def lost(cls, vhash: str, params: Mapping[str, Any], e: BaseException) -> "VariantResult":
        """A variant whose worker died twice, or which raised outside the worker's guard."""
        return cls.from_dict({"hash": vhash, "status": "error", "reason": f"{type(e).__name__}: {e}",
                              "params": dict(params), "seconds": None})

    def progress_line(self) -> str:
        """What the sweep says of it when it finishes: status, seconds and reason."""
        return (self.status + (f" ({self.seconds:.1f} s)" if self.seconds is not None else "")
                + (f": {self.reason}" if self.reason else ""))


def evaluate_variant(job: VariantJob) -> VariantResult:
    """Evaluate one variant into ``job.run_dir``; returns (and writes as ``result.json``) its result, with the figures
    of the stages that finished before any failure; writes ``variant.json`` first."""
    marker = os.environ.get(DIE_ONCE_ENV)
    if marker and not Path(marker).exists():
        Path(marker).write_text(f"killed the worker running {job.hash}\n")
        os._exit(17)
    t0 = time.perf_counter()
    out = Path(job.run_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "variant.json", job.variant_dict())
    res: dict[str, Any] = {"schema": RESULT_SCHEMA, "hash": job.hash, "params": dict(job.params), "level": job.level}
    figures: dict[str, Any] = {}          # filled as the stages finish: a failure keeps what came before it
    try:
        reason = _evaluate(job, out, figures)
        res.update(status="ok" if reason is None else "failed", reason=reason, figures=figures)
    except InputError as e:
        res.update(status="failed", reason=str(e), figures=figures)
    except Exception as e:  # noqa: BLE001  (a row with its reason, never a crash mid-sweep)
        res.update(status="error", reason=f"{type(e).__name__}: {e}", figures=figures,
                   traceback=traceback.format_exc().strip().splitlines()[-3:])
    res["seconds"] = time.perf_counter() - t0
    write_json_atomic(out / "result.json", res)
    return VariantResult.from_dict(res)


def _evaluate(job: VariantJob, out: Path, figures: dict[str, Any]) -> str | None:
    """Run ``job``'s level into ``out``, its figures into ``figures``; the reason it failed, or None."""
    from ..scene.metrics import design_metrics
    from ..scene.scene import Scene

    sc = Scene.from_dict(job.scene, source=job.scene_source)
    o = job.options
    mo = o.get("metrics", o) if job.level != "metrics" else o
    mo = {**METRICS_DEFAULTS, **(mo or {})}
    m = design_metrics(sc, mo["distances_mm"], mo["ranges_mm"], noise_px=mo["noise_px"], printability=mo["printability"],
                       n_az=int(mo["fan"][0]), n_r=int(mo["fan"][1]))
    write_json_atomic(out / "metrics.json", m.to_dict())
    figures.update(m.figures())
    if not m.ok:
        return "rig check: " + "; ".join(f"{p['field']}: {p['message']}" for p in m.check["problems"])
    if job.level == "plan":
        from ..calibrate.plan import PlanSettings, plan_calibration

        p = plan_calibration(sc, PlanSettings(placement=o.get("placement"), boards=int(o["boards"]), model=o.get("model")))
        write_json_atomic(out / "plan.json", p.to_dict())
        figures.update({f"plan.{k}": v for k, v in p.headline().to_dict().items()})
    elif job.level == "render":
        _render_level(sc, o, out, figures)
        if figures.get("calibration.ok") == 0.0:
            return f"calibration failed: {figures.get('calibration.reason')}"
    return None


def _render_level(sc, o: Mapping[str, Any], out: Path, f: dict[str, Any]) -> None:
    """The render level: a training and a test set, their render check, a calibration, its score (and a distance
    experiment with ``distance_m``), their figures into ``f``."""
    from ..calibrate.dataset import calibrate_dataset
    from ..render.check import check_dataset
    from ..score import score_calibration

    _render_sets(sc, o, out, f)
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
            write_json_atomic(out / "distance.summary.json", dd)
            for g in (dd.get("results") or {}).values():       # one geometry: the calibration
                row = next(iter(g.values()), {}) if isinstance(g, Mapping) else {}
                f["distance.measured_m"] = row.get("measured_m")
                f["distance.relative_error_pct"] = row.get("relative_error_pct")


def _render_sets(sc, o: Mapping[str, Any], out: Path, f: dict[str, Any]) -> None:
    """Render the render level's ``train`` and ``test`` sets into ``out``: here, or on a Dask worker the training set's
    frames in shards (one per worker, frame k in shard k mod n) and the test set as tasks of their own on the
    cluster's workers, the shards then merged into one dataset."""
    seed = int(o.get("seed") or 0)
    kw = dict(scale=float(o["scale"]), spp=o.get("spp"))
    pairs, test = int(o["pairs"]), int(o["test_pairs"])
    client = _worker_client()
    if client is None:
        render_set(sc.to_dict(), str(out / "train"), pairs=pairs, seed=seed, kw=kw, scene_source=sc.source)
        render_set(sc.to_dict(), str(out / "test"), pairs=test, seed=seed + 1000, kw=kw, scene_source=sc.source)
        return
    from ..dataset.writer import merge_shards

    with client as c:
        n = max(1, min(pairs, len(c.scheduler_info()["workers"])))
        shards = [(str(out / f"train.shard{i}"), [k for k in range(pairs) if k % n == i]) for i in range(n)]
        train = out / "train"
        if (train / "manifest.json").is_file():         # a finished training set of an earlier, stopped run
            shards = [(str(train), None)]
        futs = [c.submit(render_set, sc.to_dict(), folder, pairs=pairs, seed=seed, kw=kw, scene_source=sc.source,
                         frames=frames, pure=False) for folder, frames in shards]
        futs.append(c.submit(render_set, sc.to_dict(), str(out / "test"), pairs=test, seed=seed + 1000, kw=kw,
                             scene_source=sc.source, pure=False))
        c.gather(futs)
    if shards[0][1] is not None:
        merge_shards(train, [Path(f) for f, _ in shards])
    f["render.train_shards"] = float(len(shards))


def render_set(scene_dict: Mapping[str, Any], folder: str, *, pairs: int, seed: int, kw: Mapping[str, Any],
               scene_source: str | None = None, frames=None) -> str:
    """Render one dataset of a render-level variant, or a shard of it (``frames``): a task of its own on a worker.
    ``kw``: :func:`mirrorlab.render.dataset.render_dataset`'s ``scale`` and ``spp``."""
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

@dataclass(frozen=True)
class SweepCounts:
    """The variants of a sweep by status (``ok``, ``failed``, ``error``) and by what happened to them (``cached``:
    taken from an earlier run, ``ran``, ``rejected``: their scene could not be built)."""

    ok: int = 0
    failed: int = 0
    error: int = 0
    cached: int = 0
    ran: int = 0
    rejected: int = 0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SweepCounts":
        return cls(**{f.name: int(d.get(f.name, 0)) for f in dataclasses.fields(cls)})

    def to_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SweepResult(DocumentResult):
    """A sweep (``OUT/sweep.json`` is :meth:`to_dict`): its name and level, the variants in its table, their
    counts, the seconds it took (and its cluster's start), the files it wrote in ``out_dir`` (the folder as the
    caller named it)."""

    name: str
    level: str
    variants: int
    counts: SweepCounts
    seconds: float
    cluster_start_seconds: float
    files: tuple[str, ...]
    out_dir: str
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | os.PathLike | None = None) -> "SweepResult":
        """From ``sweep.json``'s document; ``out_dir``: the folder it is in (None: the one its redo command names)."""
        out = os.fspath(out_dir) if out_dir is not None else str(d["redo"]).rsplit(" --out ", 1)[-1]
        return cls(str(d["name"]), str(d["level"]), int(d["variants"]), SweepCounts.from_dict(d["counts"]),
                   float(d["seconds"]), float(d["cluster_start_seconds"]), tuple(d["files"]), out, dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab sweep`` prints when it is done."""
        c = self.counts
        return [f"{self.name}: {self.variants} variants in {self.seconds:.1f} s: {c.ok} ok, {c.failed} failed, "
                f"{c.error} errors; {c.cached} cached, {c.ran} ran; {self.out_dir}/results.csv"]


def _cached(run_dir: Path, vhash: str) -> VariantResult | None:
    p = run_dir / "result.json"
    if not p.is_file():
        return None
    try:
        r = read_json(p)
    except Exception:  # noqa: BLE001  (an unreadable result is run again)
        return None
    return VariantResult.from_dict(r) if r.get("hash") == vhash and r.get("status") in ("ok", "failed") else None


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

    def submit(self, job: VariantJob, key: str):
        """``job`` evaluated on the cluster (started now if it is not yet): its future."""
        return self.get().submit(evaluate_variant, job, key=key, pure=False)

    def close(self):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        if getattr(self, "_config", None) is not None:
            self._config.__exit__(None, None, None)
            self._config = None


def _row(spec: SweepSpec, r: VariantResult, cached: bool, index: int, trial: int | None = None) -> dict[str, Any]:
    """A variant's row of the table: its index (and trial), hash, status, reason, seconds, whether it was cached,
    its parameters and the figures the spec keeps (all, when it names none)."""
    row: dict[str, Any] = {"variant": index, "hash": r.hash, "status": r.status, "reason": r.reason,
                           "seconds": r.seconds, "cached": cached}
    if trial is not None:
        row["trial"] = trial
    for p in spec.params:
        v = r.params.get(p)
        row[p] = v if not isinstance(v, (list, dict)) else str(v)
    keep = spec.figures or tuple(k for k in r.figures)
    for k in keep:
        v = r.figures.get(k)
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


class _Run:
    """One run of a sweep: its spec, folder, the level's options, the base scene's file, the cluster, and the rows and
    counts so far (the table rewritten after every variant, so that nothing finished is lost if it is stopped)."""

    def __init__(self, sp: SweepSpec, out: Path, cluster: _Cluster, say: Callable[[str], None]):
        self.sp, self.out, self.cluster, self.say = sp, out, cluster, say
        self.opts = (sp.options[sp.level] if sp.level == "metrics"
                     else {**sp.options[sp.level], "metrics": sp.options["metrics"]})
        self.base_scene = load_scene(sp.scene).source
        self.rows: list[dict[str, Any]] = []
        self.counts = dataclasses.asdict(SweepCounts())

    def prepare(self, params: Mapping[str, Any]) -> tuple[VariantJob | None, VariantResult | None]:
        """The job of a variant and its cached result (None: to run); (None, failed result) when its scene cannot
        even be built."""
        try:
            d = variant_scene_dict(self.sp, params)
            h = variant_hash(self.sp.level, self.opts, d, str(Path(self.base_scene).parent) if self.base_scene else None)
        except Exception as e:  # noqa: BLE001  (a bad variant is a row, never the end of the sweep)
            return None, VariantResult.rejected(params, str(e))
        run_dir = self.out / "variants" / h
        job = VariantJob(self.sp.level, self.opts, d, str(run_dir), dict(params), h, self.base_scene)
        return job, _cached(run_dir, h)

    def record(self, r: VariantResult, cached: bool, index: int, trial: int | None = None) -> None:
        """``r`` as the table's row ``index`` (and ``trial``); the table rewritten."""
        self.rows.append(_row(self.sp, r, cached, index, trial))
        self.counts[r.status] = self.counts.get(r.status, 0) + 1
        # rejected: the variant's scene could not be built (nothing ran, nothing to cache)
        self.counts["rejected" if r.hash is None else "cached" if cached else "ran"] += 1
        _write_table(sorted(self.rows, key=lambda x: x["variant"]), self.out)


def run_sweep(spec: str | Path | SweepSpec, out: str | Path, *, scheduler: str = "local", workers: int = 2,
              memory_limit: str = "4GiB", echo: Callable[[str], None] | None = None, progress: bool = True,
              limit: int | None = None) -> SweepResult:
    """Run ``spec`` into ``out`` (see the module's docstring) on ``scheduler`` (``local``: a LocalCluster of
    ``workers`` processes of ``memory_limit`` each; else a scheduler's address); returns ``sweep.json``'s
    :class:`SweepResult`.  ``limit``: only the first that many variants (or trials): a quick try of a spec."""
    say = echo or (lambda m: None)
    sp = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    if limit is not None and sp.optimise is not None:
        sp = dataclasses.replace(sp, optimise=dataclasses.replace(sp.optimise, trials=min(sp.optimise.trials, limit)))
    folder = Path(out)
    (folder / "variants").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cl = _Cluster(scheduler, workers, memory_limit, say)
    run = _Run(sp, folder, cl, say)
    try:
        if sp.optimise is None:
            _run_grid(run, limit, progress)
        else:
            _optimise(run, workers)
    finally:
        cl.close()
    run.rows.sort(key=lambda x: x["variant"])
    _write_table(run.rows, folder)
    digest, plots = _table_files(run)
    doc = {"rows_digest": digest, "schema": SWEEP_SCHEMA, "name": sp.name, "spec": sp.raw, "spec_file": sp.source,
           "level": sp.level, "variants": len(run.rows), "counts": run.counts, "seconds": time.perf_counter() - t0,
           "cluster_start_seconds": cl.start_seconds, "scheduler": scheduler, "workers": workers, "limit": limit,
           "files": ["results.csv", "results.parquet", *plots], "redo": f"mirrorlab sweep {sp.source} --out {folder}"}
    write_json_atomic(folder / "sweep.json", doc)
    return SweepResult.from_dict(doc, out_dir=out)


def _run_grid(run: _Run, limit: int | None, progress: bool) -> None:
    """Every variant of the grid and the list (the first ``limit``): the cached ones recorded, the others run on
    the cluster and recorded as they finish."""
    from tqdm import tqdm

    sp, say = run.sp, run.say
    points = sp.points()[:limit] if limit is not None else sp.points()
    say(f"sweep {sp.name}: {len(points)} variants at level {sp.level}")
    todo = []
    bar = tqdm(total=len(points), desc=f"sweep {sp.name}", unit="variant", file=sys.stderr, disable=not progress)
    for i, params in enumerate(points):
        job, done = run.prepare(params)
        if done is not None:
            run.record(done, job is not None, i)
            bar.update(1)
        else:
            todo.append((i, job))
    if todo:
        from distributed import as_completed

        futs = {run.cluster.submit(job, f"variant-{i}-{job.hash}"): (i, job) for i, job in todo}
        for f in as_completed(futs):
            i, job = futs[f]
            r = _result_of(f, job)
            run.record(r, False, i)
            bar.update(1)
            say(f"[{len(run.rows)}/{len(points)}] variant {i} {r.progress_line()}")
    bar.close()


def _table_files(run: _Run) -> tuple[str, list[str]]:
    """The rows' digest and the plots' names: the Parquet copy of the table and the plots written, unless nothing ran
    and the rows are those of the previous run (whose files are then kept)."""
    from .plots import sweep_plots

    sp, out, rows = run.sp, run.out, run.rows
    digest = hashlib.sha256(json.dumps([{k: v for k, v in r.items() if k not in ("cached", "seconds")} for r in rows],
                                       sort_keys=True, default=str).encode()).hexdigest()[:16]
    prev = read_json(out / "sweep.json") if (out / "sweep.json").is_file() else {}
    if run.counts["ran"] == 0 and prev.get("rows_digest") == digest and all((out / f).is_file() for f in prev.get("files", [])):
        run.say("nothing ran and the rows are unchanged: results.parquet and the plots kept")
        return digest, [f for f in prev["files"] if f.endswith(".png")]
    _write_parquet(rows, out)
    figs = list(sp.figures) or sorted({k for r in rows for k in r if k.startswith("pair.")})[:6]
    return digest, [p.name for p in sweep_plots(rows, list(sp.params), figs, out, pareto=sp.pareto)]


def _result_of(f, job: VariantJob) -> VariantResult:
    """A future's result, or an error row (its worker died twice, or it raised outside the guard)."""
    try:
        return f.result()
    except Exception as e:  # noqa: BLE001
        return VariantResult.lost(job.hash, job.params, e)


def _optimise(run: _Run, workers: int) -> None:
    """The ``[optimise]`` study: Optuna asked for ``batch`` trials at a time (default ``workers``) and told each
    trial's objectives as it finishes (a failed trial: FAIL); a study in ``optuna.journal`` continues."""
    from distributed import wait
    from optuna.trial import TrialState

    o, say = run.sp.optimise, run.say
    study, done = _study(run, workers)
    batch = o.batch or workers

    def values(r: VariantResult) -> list[float] | None:
        if r.status != "ok":
            return None
        v = [r.figures.get(f) for f, _ in o.objectives]
        return None if any(x is None or not math.isfinite(float(x)) for x in v) else [float(x) for x in v]

    def tell(trial, r: VariantResult) -> None:
        trial.set_user_attr("result", {k: v for k, v in r.to_dict().items() if k != "traceback"})
        v = values(r)
        study.tell(trial, v if v is not None else None, state=TrialState.COMPLETE if v is not None else TrialState.FAIL)

    running: dict[Any, tuple[Any, VariantJob]] = {}
    while done < o.trials or running:
        while done + len(running) < o.trials and len(running) < batch:
            trial = study.ask()
            job, cached = run.prepare(_suggest(trial, o.params))
            if cached is not None:
                tell(trial, cached)
                run.record(cached, job is not None, trial.number, trial.number)
                done += 1
                continue
            running[run.cluster.submit(job, f"trial-{trial.number}-{job.hash}")] = (trial, job)
        if not running:
            continue
        finished, _ = wait(list(running), return_when="FIRST_COMPLETED")
        for f in finished:
            trial, job = running.pop(f)
            r = _result_of(f, job)
            tell(trial, r)
            run.record(r, False, trial.number, trial.number)
            done += 1
            say(f"[trial {trial.number}] {r.status}" + (f": {r.reason}" if r.reason else "")
                + ("" if values(r) is None else " -> " + ", ".join(f"{x:.4g}" for x in values(r))))
    write_json_atomic(run.out / "optuna.best.json", {
        "objectives": [list(x) for x in o.objectives], "sampler": o.sampler_name,
        "best_trials": [{"number": t.number, "values": t.values, "params": t.params} for t in study.best_trials]})


def _study(run: _Run, workers: int):
    """The sweep's Optuna study (created, or loaded from ``optuna.journal``; trials left running by a stopped
    sweep failed) with its finished trials recorded as cached rows, and how many trials are done."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from optuna.trial import TrialState

    sp, o = run.sp, run.sp.optimise
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = (optuna.samplers.NSGAIISampler(seed=o.seed, population_size=max(4, o.batch or workers * 2))
               if o.sampler_name == "nsga2" else optuna.samplers.TPESampler(seed=o.seed))
    storage = JournalStorage(JournalFileBackend(str(run.out / "optuna.journal")))
    study = optuna.create_study(study_name=sp.name, storage=storage, sampler=sampler, load_if_exists=True,
                                directions=["maximize" if s == "max" else "minimize" for _, s in o.objectives])
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):   # left running by a stopped sweep
        study.tell(t.number, state=TrialState.FAIL)
    finished = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL))
    for t in finished:
        r = (t.user_attrs or {}).get("result")
        if r:
            run.record(VariantResult.from_dict(r), True, t.number, t.number)
    run.say(f"optimise {sp.name}: {o.sampler_name}, {o.trials} trials ({len(finished)} done before), objectives "
            + ", ".join(f"{s} {f}" for f, s in o.objectives))
    return study, len(finished)


def _suggest(trial, space: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """A trial's parameters from ``[optimise.params]``: a choice of ``choices``, else a float in ``low..high``."""
    params = {}
    for n, pr in space.items():
        if isinstance(pr.get("choices"), list):
            params[n] = trial.suggest_categorical(n, pr["choices"])
        else:
            params[n] = trial.suggest_float(n, float(pr["low"]), float(pr["high"]), log=bool(pr.get("log", False)),
                                            step=pr.get("step"))
    return params
