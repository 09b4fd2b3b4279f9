"""Grids of estimation runs (case × estimator × seed): on local processes, or as tasks on
dask.distributed, with an on-disk store that makes a grid resumable.

Every task is independent: it simulates its case (the same run for every estimator, as
the case fixes the noise seed), runs one estimator and returns the metrics and the
estimate table. A failing task returns its error instead of stopping the grid.

Inside :func:`grid_backend` (what ``smasense reproduce all`` sets up), every ``run_grid``
of the chapters sends its tasks to a dask client and keeps each result in a
:class:`TaskStore`: one Parquet file per task, written atomically by the client as the task
completes, so that a grid killed and started again computes only the missing tasks.
Failed tasks are not stored: a rerun tries them again.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import multiprocessing
import os
import sys
import traceback
import zlib
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pandas as pd

from ..progress import track

PF_PARTICLES = 1000  # the particle count of the reproduction tables (the study used 20)


@dataclass(frozen=True)
class EstimationJob:
    case: str
    estimator: str
    particles: int = PF_PARTICLES
    seed: int = 1
    model_file: str | None = None  # the trained model of an lstm or poly-map job
    preset: str | None = None  # a preset file the estimator carries (a calibrated wire's)

    @property
    def key(self) -> str:
        n = f"-N{self.particles}" if self.estimator.startswith("pf") else ""
        m = ""
        for name in (self.model_file, self.preset):
            if name:  # the file's contents: a refitted model is a new task
                path = Path(name)
                digest = zlib.crc32(path.read_bytes()) if path.is_file() else 0
                m += f"-{path.stem}-{digest:08x}"
        case = self.case.replace("/", "+")  # a population wire W07/<case>: one file name
        return f"{case}__{self.estimator}{n}{m}__seed{self.seed}"


@dataclass
class EstimationResult:
    job: EstimationJob
    metrics: dict | None
    frame: pd.DataFrame | None
    error: str | None = None

    def row(self) -> dict:
        out = asdict(self.job)
        if self.metrics:
            keys = ("rms_m", "max_m", "rms_deg", "max_deg", "rms_pct", "max_pct",
                    "coverage_2sigma", "seconds")
            out.update({k: self.metrics[k] for k in keys if k in self.metrics})
        out["error"] = self.error or ""
        return out


def run_estimation(job: EstimationJob) -> EstimationResult:
    """One task: simulate the case, estimate, score against the truth."""
    try:
        from ..estimators import FilterModel, errors_against_truth, make_estimator
        from ..experiments import case_scenario, run_scenario
        from ..parameters import load_preset

        run = run_scenario(case_scenario(job.case))
        preset = load_preset(job.preset) if job.preset else None
        # one core per task: the grid runs a task per core (D30)
        est = make_estimator(job.estimator, FilterModel.from_rig(run.rig, preset=preset),
                             particles=job.particles, seed=job.seed, model_file=job.model_file,
                             threads=1)
        result = est.run(run)
        keep = [c for c in ("time_s", "delta_m", "delta_m_std", "theta_rad", "theta_rad_std",
                            "temperature_K", "stress_Pa", "stress_Pa_std", "h_W_m2K",
                            "delta_prior_m", "theta_prior_rad") if c in result.frame]
        return EstimationResult(job, errors_against_truth(result, run), result.frame[keep])
    except Exception as exc:  # reported with its case; the other tasks go on
        return EstimationResult(job, None, None,
                                f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=2)}")


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def map_in_processes(fn, tasks: list, workers: int | None, what: str) -> list:
    """``fn`` over ``tasks``, results in order, one process per task at a time (``workers``
    of them, default :func:`default_workers`; in this process where that is one), under a
    progress bar labelled ``what``."""
    n = max(1, min(workers or default_workers(), len(tasks)))
    if n == 1:
        return [fn(t) for t in track(tasks, what)]
    with ProcessPoolExecutor(n) as pool:
        return list(track(pool.map(fn, tasks), what, total=len(tasks)))


class TaskStore:
    """One file per finished task under ``root``: ``<key>.parquet`` holds the estimate
    table, with the job, its metrics and the package version in the file's metadata."""

    META_KEY = b"smasense-task"

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, job: EstimationJob) -> Path:
        return self.root / f"{job.key}.parquet"

    def keys(self) -> set[str]:
        return {p.name.removesuffix(".parquet") for p in self.root.glob("*.parquet")}

    def save(self, result: EstimationResult) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        from .. import __version__
        from ..fileio import atomic_path, dumps_json

        table = pa.Table.from_pandas(result.frame, preserve_index=False)
        meta = {"job": asdict(result.job), "metrics": result.metrics,
                "package_version": __version__}
        table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                               self.META_KEY: dumps_json(meta).encode()})
        target = self.path(result.job)
        with atomic_path(target) as tmp:
            pq.write_table(table, tmp)
        return target

    def load(self, job: EstimationJob) -> EstimationResult | None:
        """The stored result, or None (absent, or unreadable: then it is removed)."""
        import pyarrow.parquet as pq

        path = self.path(job)
        if not path.is_file():
            return None
        try:
            table = pq.read_table(path)
            meta = json.loads(table.schema.metadata[self.META_KEY])
        except Exception:  # a foreign or damaged file: compute the task again
            path.unlink(missing_ok=True)
            return None
        return EstimationResult(job, meta["metrics"], table.to_pandas())


@dataclass
class GridBackend:
    """Where ``run_grid`` sends its tasks and keeps their results."""

    client: object | None = None          # a dask.distributed Client
    store: TaskStore | None = None
    memo: dict = field(default_factory=dict)
    computed: list = field(default_factory=list)   # keys computed under this backend
    reused: list = field(default_factory=list)     # keys found in the store
    failed: list = field(default_factory=list)     # (key, error)


_BACKEND: contextvars.ContextVar[GridBackend | None] = contextvars.ContextVar(
    "smasense_grid_backend", default=None)


@contextlib.contextmanager
def grid_backend(client=None, store: TaskStore | None = None) -> Iterator[GridBackend]:
    """Make every ``run_grid`` inside the block use ``client`` and ``store``."""
    backend = GridBackend(client, store)
    token = _BACKEND.set(backend)
    try:
        yield backend
    finally:
        _BACKEND.reset(token)


def _killed(job: EstimationJob, exc: BaseException) -> EstimationResult:
    return EstimationResult(job, None, None, f"{type(exc).__name__}: {exc}")


def run_grid(jobs: Iterable[EstimationJob], workers: int | None = None,
             description: str = "estimation runs") -> list[EstimationResult]:
    """Run the jobs; results in job order.

    Without a backend: on ``workers`` local processes (1: in this process). Inside
    :func:`grid_backend`: results already in its memory or store are reused, the others
    run on its dask client (or locally without one) and are stored as they complete.
    """
    jobs = list(jobs)
    backend = _BACKEND.get()
    done: dict[EstimationJob, EstimationResult] = {}
    pending = []
    for job in jobs:
        hit = None
        if backend is not None:
            hit = backend.memo.get(job)
            if hit is None and backend.store is not None:
                hit = backend.store.load(job)
                if hit is not None:
                    backend.reused.append(job.key)
                    backend.memo[job] = hit  # counted once, read once
        if hit is not None:
            done[job] = hit
        elif job not in pending:
            pending.append(job)

    def finished(result: EstimationResult) -> None:
        done[result.job] = result
        if backend is None:
            return
        backend.memo[result.job] = result
        backend.computed.append(result.job.key)
        if result.error:
            backend.failed.append((result.job.key, result.error.split(" | ")[0]))
        elif backend.store is not None:
            backend.store.save(result)

    if pending:
        workers = min(default_workers() if workers is None else workers, len(pending))
        if backend is not None and backend.client is not None:
            from dask.distributed import as_completed as dask_completed

            futures = {backend.client.submit(run_estimation, j, key=f"estimate-{j.key}",
                                             pure=False): j for j in pending}
            for fut in track(dask_completed(list(futures)), description, total=len(futures)):
                try:
                    finished(fut.result())
                except Exception as exc:  # the worker died too often, or was lost
                    finished(_killed(futures[fut], exc))
        elif workers <= 1 or len(pending) <= 1:
            for j in track(pending, description):
                finished(run_estimation(j))
        else:
            # torch, once run here (a network scaled for a wire, D54), does not survive a
            # fork: its threads deadlock the workers, which then start afresh instead
            nets = "torch" in sys.modules and any(j.estimator == "lstm" for j in pending)
            context = multiprocessing.get_context("spawn") if nets else None
            with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
                futures = {pool.submit(run_estimation, j): j for j in pending}
                for fut in track(as_completed(futures), description, total=len(futures)):
                    finished(fut.result())
    return [done[j] for j in jobs]
