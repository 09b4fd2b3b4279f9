"""`smasense reproduce all`: every chapter's tables and figures, and a report.

The estimation grids of Chs 4-6 (case × estimator × seed) and the LSTM trainings (Ch. 6's
two, and the robustness table's population networks) run as tasks on dask.distributed: a
local cluster of ``workers`` processes by default, or the scheduler at ``scheduler``
(``tcp://host:8786``), so that the same command runs on a cluster. Each task's result is
written atomically to ``DIR/tasks/`` (networks to ``DIR/ch6/`` and ``DIR/robustness/``) by
this process as the task completes; a command killed and started again computes only what
is missing. Then each chapter builds its tables and figures from those results (Chs 2 and
3, which are quick, run here), and ``DIR/report.md`` and a self-contained
``DIR/report.html`` collect them with the command and the versions that made them. A
failing task or chapter is reported with its error; the others still finish."""

from __future__ import annotations

import base64
import html
import platform
import re
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from .. import __version__
from ..errors import InputError
from ..fileio import atomic_path, write_text_atomic
from ..progress import track
from . import ch2, ch3, ch4, ch5, ch6, control, flexinol, robustness
from .common import Reproduction
from .grid import TaskStore, default_workers, grid_backend, run_grid

CHAPTER_TITLES = {
    "ch2": "Chapter 2: constitutive models, minor loops (Figs 2.4, 2.5)",
    "ch3": "Chapter 3: the EKF on the spring-biased wire (Figs 3.5, 3.6) and the baselines "
           "(Figs 3.16, 3.17)",
    "ch4": "Chapter 4: EKF, PF and their -h variants under forced cooling (Tables 4.4-4.7)",
    "ch5": "Chapter 5: the rotary manipulator (Fig. 5.13, Table 5.4, Fig. 5.32)",
    "ch6": "Chapter 6: the LSTM network against PF-h (Figs 6.4-6.13)",
    "robustness": "Beyond the study: every estimator on wires drawn from tolerance bands",
    "control": "Beyond the study: sensorless position control on population wires",
    "flexinol": "Real data: Flexinol isobaric cycles",
}


@dataclass
class ChapterOutcome:
    name: str
    lines: list[str] = field(default_factory=list)
    error: str | None = None
    skipped: str | None = None
    seconds: float = 0.0


def _torch_available() -> bool:
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


def _client(scheduler: str | None, workers: int):
    """A dask client: on the given scheduler, or on a new local cluster."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except Exception as exc:
            raise InputError("scheduler", scheduler, f"cannot connect ({exc})") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0")
    return Client(cluster), cluster


def trainings(out: Path, names: tuple[str, ...], quick: bool) -> list[tuple]:
    """The networks to train, those not already written: (task key, function, its
    arguments, the file). Ch. 6's two; and for the robustness table the population
    networks of both systems (D53), which it judges beside Ch. 6's."""
    todo = []
    if "ch6" in names:
        todo += [(f"train-{s}", ch6.train_network, (s, quick, None, 0),
                  out / "ch6" / f"lstm_{s}.pt") for s, _ in ch6.SYSTEMS]
    if "robustness" in names:
        todo += [(f"train-population-{s}", robustness.train_population_network, (s, quick, 0),
                  robustness.population_network_file(out / "robustness", s))
                 for s in robustness.CASES]
    return [t for t in todo if not t[3].is_file()]


def robustness_networks(out: Path) -> tuple[str, ...]:
    """The trained networks the robustness table judges: Ch. 6's (the nominal wire's) and
    the population ones, those that exist."""
    files = [out / "ch6" / f"lstm_{s}.pt" for s, _ in ch6.SYSTEMS]
    files += [robustness.population_network_file(out / "robustness", s)
              for s in robustness.CASES]
    return tuple(str(f) for f in files if f.is_file())


def _train_networks(client, out: Path, names: tuple[str, ...], quick: bool,
                    failures: list) -> None:
    """Train the missing networks on the cluster; write each as it completes."""
    from dask.distributed import as_completed

    todo = trainings(out, names, quick)
    if not todo:
        return
    futures = {client.submit(fn, *args, key=key, pure=False): (key, target)
               for key, fn, args, target in todo}
    for fut in track(as_completed(list(futures)), "training LSTM networks", total=len(futures)):
        key, target = futures[fut]
        try:
            content = fut.result()
        except Exception as exc:
            failures.append((key, f"{type(exc).__name__}: {exc}"))
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(target) as tmp:
            tmp.write_bytes(content)


def reproduce_all(out_dir: str | Path, scheduler: str | None = None,
                  workers: int | None = None, quick: bool = False,
                  particles: int | None = None, data_dir: str | Path | None = None,
                  chapters: tuple[str, ...] | None = None, command: str = "") -> Reproduction:
    """Every chapter (or those named in ``chapters``), then the report."""
    out = Path(out_dir)
    names = tuple(chapters or CHAPTER_TITLES)
    unknown = [c for c in names if c not in CHAPTER_TITLES]
    if unknown:
        raise InputError("chapters", ",".join(unknown),
                         f"unknown; valid: {', '.join(CHAPTER_TITLES)}")
    workers = workers or default_workers()
    data_dir = Path(data_dir) if data_dir else flexinol.shipped_data_dir()
    learn = _torch_available()
    t_start = time.perf_counter()
    client, cluster = _client(scheduler, workers)  # before anything is written
    outcomes: list[ChapterOutcome] = []
    failures: list[tuple[str, str]] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        with grid_backend(client, TaskStore(out / "tasks")) as backend:
            jobs = []
            if "ch4" in names:
                jobs += ch4.jobs(quick, particles, ch4.baseline_map(out / "ch4"))
            if "ch5" in names:
                jobs += ch5.jobs(quick, particles)
            if "robustness" in names:
                jobs += robustness.jobs(quick, particles,
                                        robustness.all_maps(out / "robustness", quick))
            if "ch6" in names and learn:
                jobs += ch6.pf_jobs(quick, particles)
            if learn:
                _train_networks(client, out, names, quick, failures)
            run_grid(jobs, workers, "estimation tasks")
            runners: dict[str, Callable[[], list[str]]] = {
                "ch2": lambda: ch2.reproduce_ch2(out / "ch2",
                                                 steps_per_segment=200 if quick else 600),
                "ch3": lambda: ch3.reproduce_ch3(out / "ch3"),
                "ch4": lambda: ch4.reproduce_ch4(out / "ch4", quick=quick, workers=workers,
                                                 particles=particles),
                "ch5": lambda: ch5.reproduce_ch5(out / "ch5", quick=quick, workers=workers,
                                                 particles=particles),
                "ch6": lambda: ch6.reproduce_ch6(out / "ch6", quick=quick, workers=workers,
                                                 particles=particles, model_dir=out / "ch6",
                                                 progress=False),
                "flexinol": lambda: flexinol.reproduce_flexinol(data_dir, out / "flexinol"),
                "robustness": lambda: robustness.reproduce_robustness(
                    out / "robustness", quick=quick, workers=workers, particles=particles,
                    lstm_models=robustness_networks(out) if learn else ()),
                "control": lambda: control.reproduce_control(
                    out / "control", quick=quick, workers=workers, particles=particles),
            }
            for name in names:
                outcome = ChapterOutcome(name)
                t0 = time.perf_counter()
                if name == "ch6" and not learn:
                    outcome.skipped = "needs PyTorch: pip install 'smasense[learn]'"
                elif name == "flexinol" and not data_dir.is_dir():
                    outcome.skipped = f"no measurements at {data_dir} (--data)"
                else:
                    try:
                        outcome.lines = list(runners[name]().lines())
                    except Exception as exc:  # reported; the other chapters still run
                        outcome.error = f"{type(exc).__name__}: {exc}"
                        outcome.lines = traceback.format_exc(limit=3).splitlines()
                outcome.seconds = time.perf_counter() - t0
                outcomes.append(outcome)
            failures = backend.failed + failures
            summary = {"computed": len(backend.computed), "reused": len(backend.reused),
                       "failed": len(failures)}
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    seconds = time.perf_counter() - t_start
    where = scheduler or f"a local cluster of {workers} worker processes"
    report_md, report_html = write_report(out, outcomes, failures, summary, command, where,
                                          seconds, quick)
    lines = [f"  tasks: {summary['computed']} computed, {summary['reused']} from earlier runs, "
             f"{summary['failed']} failed ({seconds:.0f} s on {where})"]
    for key, err in failures:
        lines.append(f"  FAILED task {key}: {err}")
    for o in outcomes:
        if o.error:
            lines.append(f"  FAILED {o.name}: {o.error}")
        elif o.skipped:
            lines.append(f"  skipped {o.name}: {o.skipped}")
    return Reproduction("all", out, [report_md, report_html], lines, {}, seconds)


# -- the report --------------------------------------------------------------------------
def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version(), "smasense": __version__}
    for pkg in ("numpy", "scipy", "numba", "pandas", "pyarrow", "matplotlib", "dask",
                "distributed", "torch"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _natural_key(path: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def _chapter_files(out: Path, name: str) -> tuple[list[Path], list[Path]]:
    d = out / name
    if not d.is_dir():
        return [], []
    return sorted(d.glob("*.md"), key=_natural_key), sorted(d.glob("*.png"), key=_natural_key)


def write_report(out: Path, outcomes: list[ChapterOutcome], failures, summary: dict,
                 command: str, where: str, seconds: float, quick: bool) -> tuple[Path, Path]:
    """``report.md`` (tables inline, figures linked) and ``report.html`` (self-contained)."""
    versions = _versions()
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    cmd = command or "smasense reproduce all --out " + str(out) + (" --quick" if quick else "")
    head = [
        f"Command: `{cmd}`", f"Run: {stamp}, {seconds:.0f} s on {where}.",
        f"Tasks: {summary['computed']} computed, {summary['reused']} reused from an earlier "
        f"run, {summary['failed']} failed.",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()) + ".",
        "Every table puts the study's printed value beside ours where the study gives one "
        "(columns `study_*`); errors are true root-mean-square values (docs/decisions.md D1).",
    ]
    md = ["# smasense: the study reproduced", ""] + [f"- {h}" for h in head] + [""]
    body = ["<h1>smasense: the study reproduced</h1><ul>"
            + "".join(f"<li>{_inline(h)}</li>" for h in head) + "</ul>"]
    if failures:
        md += ["## Failed tasks", ""] + [f"- `{k}`: {e}" for k, e in failures] + [""]
        body.append("<h2>Failed tasks</h2><ul>" + "".join(
            f"<li><code>{html.escape(k)}</code>: {html.escape(e)}</li>" for k, e in failures)
            + "</ul>")
    for o in outcomes:
        title = CHAPTER_TITLES[o.name]
        took = f"{o.seconds:.0f} s here, after the grid" if not o.skipped else "not run"
        md += [f"## {title}", "", f"Folder `{o.name}/`; {took}.", ""]
        body.append(f"<h2>{html.escape(title)}</h2><p>Folder <code>{o.name}/</code>; "
                    f"{html.escape(took)}.</p>")
        if o.skipped or o.error:
            msg = f"Skipped: {o.skipped}" if o.skipped else f"Failed: {o.error}"
            md += [msg, ""]
            body.append(f"<p><b>{html.escape(msg)}</b></p>")
            if o.error:
                continue
        summary_lines = [ln.strip() for ln in o.lines if not ln.startswith("wrote ")]
        if summary_lines:
            md += ["```", *summary_lines, "```", ""]
            body.append("<pre>" + html.escape("\n".join(summary_lines)) + "</pre>")
        tables, figures = _chapter_files(out, o.name)
        for t in tables:
            text = t.read_text(encoding="utf-8")
            md += [text, ""]
            body.append(_table_html(t, text))
        for f in figures:
            rel = f.relative_to(out).as_posix()
            md += [f"![{f.stem}]({rel})", ""]
            data = base64.b64encode(f.read_bytes()).decode("ascii")
            body.append(f'<figure><img alt="{html.escape(f.stem)}" '
                        f'src="data:image/png;base64,{data}"><figcaption>{html.escape(rel)}'
                        "</figcaption></figure>")
    report_md = out / "report.md"
    write_text_atomic(report_md, "\n".join(md) + "\n")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;font-size:12px;margin:0.5em 0}"
             "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}"
             "img{max-width:100%}figcaption{font-size:11px;color:#555}"
             "pre{background:#f4f4f4;padding:0.5em;font-size:12px}")
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>smasense report</title>"
            f"<style>{style}</style></head><body>" + "\n".join(body) + "</body></html>\n")
    report_html = out / "report.html"
    write_text_atomic(report_html, page)
    return report_md, report_html


def _inline(text: str) -> str:
    """Markdown `code` spans to <code>, the rest escaped."""
    parts = text.split("`")
    return "".join(f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p)
                   for i, p in enumerate(parts))


def _table_html(md_path: Path, text: str) -> str:
    """A table file as HTML: its title, the Markdown table (ours with the study's values
    beside) as an HTML table, its note."""
    lines = text.splitlines()
    title = lines[0].removeprefix("### ") if lines and lines[0].startswith("### ") else ""
    rows = [ln for ln in lines if ln.startswith("|")]
    note = lines[-1] if lines and not lines[-1].startswith("|") else ""
    if len(rows) >= 2:
        cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
        head = "".join(f"<th>{html.escape(c)}</th>" for c in cells[0])
        body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                       for r in cells[2:])
        table = f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
    else:
        table = "<pre>" + html.escape(text) + "</pre>"
    return (f"<h3>{html.escape(title)}</h3>" + table
            + (f"<p><small>{_inline(note)}</small></p>" if note else ""))
