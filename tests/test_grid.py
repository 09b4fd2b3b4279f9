"""The grid of runs on dask.distributed: same results as in-process, resumable after a crash,
failures reported, and the report of `reproduce all`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pandas as pd
import pytest

pytest.importorskip("dask.distributed")
from dask.distributed import Client, LocalCluster  # noqa: E402

from smasense.cli import main  # noqa: E402
from smasense.reproduce.all_chapters import reproduce_all  # noqa: E402
from smasense.reproduce.grid import EstimationJob, TaskStore, grid_backend, run_grid  # noqa: E402

JOBS = [EstimationJob("PH-L-natural", "ekf"), EstimationJob("PC-L-natural", "ekf"),
        EstimationJob("PH-L-natural", "ukf"), EstimationJob("PH-L-I-high", "pf", 50)]
SLOW_JOBS = [EstimationJob(c, "pf-h", 200) for c in
             ("PH-L-I-high", "PH-L-II-high", "PH-L-III-high", "PC-L-I-high", "PC-L-II-high",
              "PC-L-III-high", "PH-L-IV-low", "PC-L-IV-low")]


def _metrics(results):
    return {r.job.key: {k: v for k, v in r.metrics.items() if k != "seconds"}
            for r in results}


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as c, Client(c) as client:
        yield c, client


@pytest.fixture(scope="module")
def reference():
    """The slow jobs in this process, without dask or a store."""
    return _metrics(run_grid(SLOW_JOBS, workers=1))


def test_dask_grid_equals_in_process_and_reports_failures(tmp_path, cluster):
    _, client = cluster
    bad = EstimationJob("PH-L-X-high", "ekf")
    local = run_grid(JOBS, workers=1)
    store = TaskStore(tmp_path / "tasks")
    with grid_backend(client, store) as backend:
        remote = run_grid([*JOBS, bad])
    assert _metrics(remote[:-1]) == _metrics(local)
    assert remote[-1].error and "unknown case" in remote[-1].error
    assert [k for k, _ in backend.failed] == [bad.key]
    assert store.keys() == {j.key for j in JOBS}  # a failed task is not stored
    # a second grid on the same store computes nothing
    with grid_backend(client, store) as again:
        second = run_grid(JOBS)
    assert again.computed == [] and sorted(again.reused) == sorted(j.key for j in JOBS)
    assert _metrics(second) == _metrics(local)
    for a, b in zip(second, local, strict=True):
        pd.testing.assert_frame_equal(a.frame, b.frame)


def test_killed_grid_resumes_and_recomputes_only_what_is_missing(tmp_path, cluster,
                                                                 reference):
    """Kill the whole process (cluster and all) mid-run with SIGKILL, then run again."""
    store_dir = tmp_path / "tasks"
    script = textwrap.dedent(f"""
        from dask.distributed import Client, LocalCluster
        from smasense.reproduce.grid import EstimationJob, TaskStore, grid_backend, run_grid
        jobs = {SLOW_JOBS!r}
        if __name__ == "__main__":
            with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as c:
                with Client(c) as client, grid_backend(client, TaskStore({str(store_dir)!r})):
                    run_grid(jobs)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if store_dir.is_dir() and len(list(store_dir.glob("*.parquet"))) >= 2:
                break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    store = TaskStore(store_dir)
    before = {p.name: p.stat().st_mtime_ns for p in store_dir.glob("*.parquet")}
    assert 2 <= len(before) < len(SLOW_JOBS), "the kill should land mid-run"
    _, client = cluster
    with grid_backend(client, store) as backend:
        results = run_grid(SLOW_JOBS)
    assert sorted(backend.reused) == sorted(n.removesuffix(".parquet") for n in before)
    assert sorted(backend.computed) == sorted(j.key for j in SLOW_JOBS
                                              if f"{j.key}.parquet" not in before)
    assert {p.name: p.stat().st_mtime_ns for p in store_dir.glob("*.parquet")
            if p.name in before} == before  # nothing finished was lost or redone
    assert _metrics(results) == reference


def test_a_killed_worker_does_not_lose_tasks(tmp_path, reference):
    """Kill a worker process while it runs a task and other tasks are still to come (the
    kill is made to land mid-grid: after the first result is stored, on a busy worker):
    its tasks are run again elsewhere and every result equals the in-process one."""
    store_dir = tmp_path / "tasks"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as c, Client(c) as client:
        pids = client.run(os.getpid)
        killed = {}

        def kill_mid_grid():
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                done = len(list(store_dir.glob("*.parquet"))) if store_dir.is_dir() else 0
                busy = {w: keys for w, keys in client.processing().items() if keys}
                if done >= 1 and busy:
                    worker, keys = next(iter(busy.items()))
                    killed.update(done=done, keys=list(keys))
                    os.kill(pids[worker], signal.SIGKILL)
                    return
                time.sleep(0.02)

        killer = threading.Thread(target=kill_mid_grid)
        killer.start()
        with grid_backend(client, TaskStore(store_dir)) as backend:
            results = run_grid(SLOW_JOBS)
        killer.join()
    assert killed, "the worker was never killed"
    assert 1 <= killed["done"] < len(SLOW_JOBS) and killed["keys"]  # mid-grid, mid-task
    assert not backend.failed
    assert _metrics(results) == reference


def test_reproduce_all_writes_a_self_contained_report(tmp_path):
    """Ch. 3 (in this process) and, with torch, Ch. 6 quick: the networks trained as tasks
    on the cluster, PF-h on the grid, both read back by the chapter."""
    import importlib.util

    with_ch6 = importlib.util.find_spec("torch") is not None
    chapters = ("ch3", "ch6") if with_ch6 else ("ch3",)
    lines = reproduce_all(tmp_path, workers=2, quick=True, chapters=chapters)
    if with_ch6:
        assert (tmp_path / "ch6" / "lstm_v-wire.pt").is_file()
        assert (tmp_path / "ch6" / "table6_test.md").is_file()
        assert len(list((tmp_path / "tasks").glob("*.parquet"))) == 4  # PF-h, quick
        assert not any("FAILED" in line for line in lines)
    md = (tmp_path / "report.md").read_text()
    page = (tmp_path / "report.html").read_text()
    assert "smasense reproduce all" in md and "numpy" in md and "dask" in md
    assert "ch3/fig3_6.png" in md and "### " in md
    assert "data:image/png;base64," in page and "<table" in page
    assert "src=\"ch3" not in page  # figures embedded, not linked
    assert any("report.html" in line for line in lines)


def test_reproduce_all_rejects_an_unknown_chapter(tmp_path, capsys):
    assert main(["reproduce", "all", "--out", str(tmp_path), "--chapters", "ch9"]) == 2
    err = capsys.readouterr().err
    assert "ch9" in err and "valid" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "report.md").exists()


def test_an_input_error_crosses_a_process_boundary_as_itself():
    """A fit that refuses its input in a worker process (the calibrations of `reproduce
    robustness`) reaches the parent as that one-line error, not as a broken process pool."""
    import pickle

    from smasense.errors import InputError, ParameterError

    for cls in (InputError, ParameterError):
        e = pickle.loads(pickle.dumps(cls("w.toml", "H", "must be > 0")))
        assert type(e) is cls and str(e) == "w.toml: H: must be > 0" and e.field == "H"
