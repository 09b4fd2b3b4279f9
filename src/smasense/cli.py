"""The ``smasense`` command line.

Every user error (bad option, unknown preset, malformed file) ends in one line on stderr,
``smasense: error: <where>: <field>: <what is wrong>``, and exit code 2, without a
traceback and without leaving a half-written output file.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import click

from . import __version__
from .errors import InputError, SmasenseError, data_row
from .fileio import check_distinct, check_output, dumps_json, same_file

EXIT_USAGE = 2


MAX_ABS_STRAIN = 0.5  # far beyond any NiTi wire (H is a few percent)
MAX_ABS_STRESS_PA = 1e10  # 10 GPa: beyond the strength of any alloy
MIN_TEMPERATURE_K, MAX_TEMPERATURE_K = 1.0, 2000.0  # NiTi melts at about 1580 K
MAX_PATH_POINTS = 100_000
MAX_EPOCHS = 100_000  # train-lstm and reproduce ch6: days of training at most (D22)


class FilePath(click.Path):
    """click's path, refusing an empty one: '' would otherwise be the current folder (an
    empty --out wrote the demo there)."""

    def convert(self, value, param, ctx):
        if isinstance(value, str) and not value.strip():
            self.fail("empty path", param, ctx)
        return super().convert(value, param, ctx)


def _check_physical(frame, spec, source: str) -> None:
    """An estimate the actuator cannot make (not finite, or beyond the coordinate's physical
    limit) is its model's fault: refused before anything is written, the model named."""
    import numpy as np

    coord = spec.coordinate
    x = frame[coord.column].to_numpy(float)
    bad = ~np.isfinite(x) | (np.abs(x) > coord.physical_limit)
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError(source, coord.column, f"the estimate is {x[row]:.4g} {coord.unit} at "
                         f"{data_row(row)}, beyond what a {spec.name} can do (|x| <= "
                         f"{coord.physical_limit:.4g} {coord.unit}); nothing was written")


def _names(option: str, text: str | None, example: str) -> tuple[str, ...] | None:
    """A comma-separated list of names (None: not given). An empty list or an empty item
    is refused: '' or 'ekf,' would otherwise read as every name, or a typo as fewer."""
    if text is None:
        return None
    items = tuple(x.strip() for x in text.split(","))
    if not any(items):
        raise InputError(option, None, f"empty list; give names such as {example}")
    if not all(items):
        raise InputError(option, None, f"empty item in {text[:60]!r}")
    return items


def _parse_list(option: str, text: str | None, bound: float | None = None,
                lowest: float | None = None, unit: str = "") -> list[float] | None:
    """Comma-separated numbers: finite, within ``bound`` in magnitude, >= ``lowest``."""
    if text is None:
        return None
    values = []
    items = text.split(",")
    if len(items) > MAX_PATH_POINTS:
        raise InputError(option, None, f"at most {MAX_PATH_POINTS} points, got {len(items)}")
    for item in items:
        item = item.strip()
        if not item:
            raise InputError(option, None, f"empty value in {text[:60]!r}")
        try:
            value = float(item)
        except ValueError:
            raise InputError(option, None, f"not a number: {item[:40]!r}") from None
        if not math.isfinite(value):
            raise InputError(option, None, f"must be finite, got {item[:40]!r}")
        if lowest is not None and value < lowest:
            raise InputError(option, None, f"must be >= {lowest:g}{unit}, got {value:g}")
        if bound is not None and abs(value) > bound:
            raise InputError(option, None, f"{value:g} is beyond what the model represents "
                             f"(|value| <= {bound:g}{unit})")
        values.append(value)
    return values


def _overrides(items: tuple[str, ...]) -> dict[str, str]:
    from .parameters import parse_override

    return dict(parse_override(t) for t in items)


preset_option = click.option(
    "--preset", default="wire-table4.3", show_default=True,
    help="Shipped preset name (see `smasense params list`) or a path to a TOML file.",
)
set_option = click.option(
    "--set", "sets", multiple=True, metavar="KEY=VALUE",
    help="Override one preset value (repeatable), e.g. --set H=0.04.",
)


def _at_least(*checks: tuple[str, int | None, int]) -> None:
    """One-line errors for count options: each check is (option, value, lowest); None
    (not given) passes."""
    for option, value, lowest in checks:
        if value is not None and value < lowest:
            raise InputError(option, None, f"must be >= {lowest}, got {value}")


def _check_grid(out: Path, workers: int | None, particles: int | None,
                inputs=(), tasks: int | None = None) -> None:
    """The checks every reproduction shares, before any work: the output folder, the
    worker count (each worker is a process; no more start than there are ``tasks``) and
    the particle count."""
    from .limits import check_particles, check_workers

    _at_least(("--workers", workers, 1), ("--particles", particles, 2))
    if workers is not None:
        check_workers(min(workers, tasks) if tasks else workers)
    if particles is not None:
        check_particles(particles)
    check_output(out, "--out", inputs, folder=True)


def _grid_options(quick_help: str):
    """The options every grid reproduction shares: --out, --quick, --workers, --particles."""
    options = [
        click.option("--out", required=True, type=FilePath(file_okay=False, path_type=Path)),
        click.option("--quick", is_flag=True, help=quick_help),
        click.option("--workers", type=int, default=None,
                     help="Processes for the grid (default: the machine's cores)."),
        click.option("--particles", type=int, default=None,
                     help="Particles for pf and pf-h (default 1000)."),
    ]

    def wrap(f):
        for option in reversed(options):
            f = option(f)
        return f

    return wrap


# the commands that run the compiled kernels (the first run compiles them, D31)
COMPILING = {"demo", "simulate", "estimate", "material", "calibrate", "calibrate-material",
             "calibrate-map", "control", "reproduce", "train-lstm"}


def _kernels_cached() -> bool:
    """Whether numba's cache of the actuator kernels exists, in the folder of the kernels'
    present sources (D51)."""
    from importlib import resources

    from smasense import kernel_cache

    if os.environ.get(kernel_cache.OPT_OUT) == "numba":  # numba's own locations
        folder = Path(str(resources.files("smasense.systems"))) / "__pycache__"
        return any(folder.glob("coupled.*.nbi"))
    return any(kernel_cache.cache_folder().rglob("coupled.*.nbi"))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="smasense")
@click.pass_context
def cli(ctx) -> None:
    """Model and self-sense shape-memory-alloy wire actuators."""
    if (ctx.invoked_subcommand in COMPILING and sys.stderr.isatty()
            and not _kernels_cached() and not {"-h", "--help"} & set(sys.argv)):
        # (a pipe or a log gets only the output)
        click.echo("smasense: first run: compiling the numba kernels once (about a minute on "
                   "2 cores); every later run uses the cache", err=True)
        if ctx.invoked_subcommand == "demo":  # nothing to check first: the bar by group
            _compile_with_bar()


def _compile_with_bar() -> None:
    from .progress import epoch_bar
    from .warmup import STAGES, compile_kernels

    with epoch_bar(len(STAGES), "compiling the numba kernels") as bar:
        compile_kernels(lambda done, label: bar.update(done, label))


@cli.command("compile")
def compile_cmd() -> None:
    """Compile the numba kernels now (once per install; later runs load the cache)."""
    import time

    t0 = time.perf_counter()
    _compile_with_bar()
    click.echo(f"kernels ready in {time.perf_counter() - t0:.1f} s (compiled where the cache "
               "lacked them, cached for every later run)")


# -- params -----------------------------------------------------------------------------
@cli.group()
def params() -> None:
    """List and show parameter presets."""


@params.command("list")
def params_list() -> None:
    """One line per shipped preset, with its source."""
    from .parameters import available_presets

    for p in available_presets():
        click.echo(f"{p.name:<20} {p.source:<14} {p.description}")


@params.command("show")
@click.argument("name")
@set_option
@click.option("--json", "as_json", is_flag=True, help="Print as one JSON object.")
@click.option("--derived", is_flag=True, help="Also print the derived model constants.")
@click.option("--model", default="modified", show_default=True,
              help="Model variant for --derived.")
@click.option("--hardening", default=None, help="Hardening for --derived.")
@click.option("--yield", "yield_function", default=None, help="Yield threshold for --derived.")
def params_show(name, sets, as_json, derived, model, hardening, yield_function) -> None:
    """Print every value of preset NAME (a shipped name or a TOML path)."""
    from .material.constants import derive_constants
    from .parameters import SCHEMA, load_preset

    preset = load_preset(name, _overrides(sets))
    info = preset.as_dict()
    if derived:
        info["derived"] = derive_constants(preset, model, hardening, yield_function).describe()
    if as_json:
        click.echo(dumps_json(info, indent=2))
        return
    click.echo(f"{preset.name}  ({preset.source})")
    if preset.citation:
        click.echo(f"  {preset.citation}")
    if preset.description:
        click.echo(f"  {preset.description}")
    errors = dict(preset.calibration.get("std_error", {}))
    for key, value in info["values"].items():
        spec = SCHEMA[key]
        mark = " *" if key in preset.overridden else ""
        shown = f"{value:.6g}" if isinstance(value, float) else str(value)
        if isinstance(errors.get(key), int | float):
            shown += f" ± {errors[key]:.2g}"
        click.echo(f"  {spec.group:<10} {key:<24} {shown:<14} {spec.unit:<12} "
                   f"{spec.description}{mark}")
    for note in preset.notes:
        click.echo(f"  note: {note}")
    cal = preset.calibration
    if cal:
        click.echo(f"  calibrated from {cal.get('base', '?')} on "
                   f"{', '.join(map(str, cal.get('runs', [])))}; fitted: "
                   f"{', '.join(cal.get('fitted', []))}")
        if cal.get("not_identifiable"):
            click.echo("  not identifiable (base values): "
                       + ", ".join(cal["not_identifiable"]))
    if derived:
        click.echo("  derived constants:")
        for key, value in info["derived"].items():
            click.echo(f"    {key:<40} {value}")


# -- material ---------------------------------------------------------------------------
@cli.command()
@preset_option
@set_option
@click.option("--model", default="modified", show_default=True,
              help="modified | boyd-lagoudas | branco")
@click.option("--hardening", default=None,
              help="polynomial | cosine | smooth (default: the preset's, or polynomial for "
                   "boyd-lagoudas)")
@click.option("--yield", "yield_function", default=None,
              help="constant | linear | exponential (modified model; default: the preset's)")
@click.option("--temperature", type=float, default=None,
              help="Temperature [K], held constant unless --temperature-path is given.")
@click.option("--strain-path", default=None, metavar="LIST",
              help="Comma-separated strain turning points [-].")
@click.option("--stress-path", default=None, metavar="LIST",
              help="Comma-separated stress turning points [Pa].")
@click.option("--temperature-path", default=None, metavar="LIST",
              help="Comma-separated temperature turning points [K].")
@click.option("--steps-per-segment", type=int, default=200, show_default=True)
@click.option("--initial-xi", type=float, default=None,
              help="Initial martensite fraction (default 0 for strain paths; for stress paths "
                   "1 below M_f(sigma), else 0).")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="Output CSV file.")
def material(preset, sets, model, hardening, yield_function, temperature, strain_path,
             stress_path, temperature_path, steps_per_segment, initial_xi, out) -> None:
    """Drive one material point along a strain or stress path and write a CSV."""
    from .fileio import atomic_path, check_finite_frame
    from .limits import BYTES_PER_MATERIAL_STEP, require_memory
    from .material import Material, run_strain_path, run_stress_path

    strains = _parse_list("--strain-path", strain_path, MAX_ABS_STRAIN)
    stresses = _parse_list("--stress-path", stress_path, MAX_ABS_STRESS_PA, unit=" Pa")
    temps = _parse_list("--temperature-path", temperature_path, MAX_TEMPERATURE_K,
                        lowest=MIN_TEMPERATURE_K, unit=" K")
    if (strains is None) == (stresses is None):
        raise InputError("material", "--strain-path/--stress-path", "give exactly one of them")
    if temps is None:
        if temperature is None:
            raise InputError("material", "--temperature", "missing (or give --temperature-path)")
        if not MIN_TEMPERATURE_K <= temperature <= MAX_TEMPERATURE_K:
            raise InputError("--temperature", None, f"must lie in [{MIN_TEMPERATURE_K:g}, "
                             f"{MAX_TEMPERATURE_K:g}] K, got {temperature:g}")
        temps = [temperature]
    elif temperature is not None and abs(temps[0] - temperature) > 1e-12:
        raise InputError("--temperature-path", None,
                         f"starts at {temps[0]:g} K but --temperature is {temperature:g} K")
    if initial_xi is not None and not 0.0 <= initial_xi <= 1.0:
        raise InputError("--initial-xi", None, f"must lie in [0, 1], got {initial_xi:g}")
    _at_least(("--steps-per-segment", steps_per_segment, 1))
    segments = max(len(strains or stresses), len(temps)) - 1
    steps = float(max(segments, 1)) * steps_per_segment
    require_memory(steps * BYTES_PER_MATERIAL_STEP, "--steps-per-segment", None,
                   f"{steps:.3g} steps ({segments} segments of {steps_per_segment})")
    from .parameters import preset_files

    check_output(out, "--out", preset_files(preset), suffixes=(".csv",))

    mat = Material.from_preset(preset, model, hardening, yield_function, _overrides(sets))
    if strains is not None:
        path = run_strain_path(mat, strains, temps, steps_per_segment,
                               initial_xi=0.0 if initial_xi is None else initial_xi)
    else:
        path = run_stress_path(mat, stresses, temps, steps_per_segment, initial_xi=initial_xi)
    frame = path.to_frame()
    check_finite_frame(frame, str(out), "material path")
    with atomic_path(out) as tmp:
        frame.to_csv(tmp, index=False)
    starts = path.transformation_starts()
    click.echo(f"{mat.label}, preset {mat.preset.name}: {len(frame)} rows -> {out}")
    for row in starts.itertuples():
        click.echo(f"  {row.branch:<8} starts at step {row.step:>6}: "
                   f"sigma = {row.stress_Pa / 1e6:9.3f} MPa, T = {row.temperature_K:.2f} K, "
                   f"xi = {row.xi_at_start:.4f}")


# -- virtual experiments ----------------------------------------------------------------
def _scenario_from_arg(spec: str, population: str | None = None, population_seed: int = 0):
    from .experiments import case_scenario, load_scenario

    if spec.endswith(".toml") or Path(spec).exists():
        if population is not None:
            raise InputError("--population", population, "for a wire case (W07/<case>), not "
                             "a scenario file: its [truth_overrides] give its wire")
        return load_scenario(spec)
    if population is not None and "/" not in spec:
        raise InputError("--population", population, f"{spec} is not a wire case; name one "
                         f"as W07/{spec}")
    return case_scenario(spec, population, population_seed)


SYSTEM_HELP = ("a system by name or alias: v-wire (L, linear), the spring-biased V-wire of "
               "Ch. 4; manipulator (NL, rotary), the rotary link of Ch. 5")


@cli.command()
@click.option("--system", default="all", show_default=True, help=f"all, or {SYSTEM_HELP}.")
@click.option("--show", default=None, metavar="CASE",
              help="Print one case's scenario as TOML (a starting point for your own).")
@click.option("--population", default=None, metavar="NAME",
              help="List the cases on wires of a population (tolerance, "
                   "tolerance-manipulator): W01/<case>, ... each wire's truth drawn from "
                   "its tolerance bands.")
@click.option("--wires", type=int, default=None,
              help="How many wires of the population (default 20).")
@click.option("--seed", type=int, default=None,
              help="The population's seed (which wires are drawn; default 0).")
def cases(system, show, population, wires, seed) -> None:
    """List the named virtual experiments, one line each."""
    from .experiments.cases import (
        calibration_scenario,
        case_names,
        case_scenario,
        case_tags,
        describe,
    )
    from .experiments.populations import MAX_WIRES, wire_label
    from .experiments.populations import population as population_named
    from .systems import system_spec

    if population is None:
        for option, value in (("--wires", wires), ("--seed", seed)):
            if value is not None:
                raise InputError(option, str(value), "only with --population: the study's "
                                 "cases have no wires to draw")
    wires = 20 if wires is None else wires
    seed = 0 if seed is None else seed
    _at_least(("--seed", seed, 0), ("--wires", wires, 1))
    if wires > MAX_WIRES:
        raise InputError("--wires", str(wires), f"at most {MAX_WIRES}")
    pop = population_named(population) if population is not None else None
    if show is not None:
        click.echo(case_scenario(show, population, seed).to_toml(), nl=False)
        return
    if pop is not None:
        if system != "all" and system_spec(system, "--system").name != pop.system:
            raise InputError("--population", pop.name, f"a population of {pop.system} wires")
        tags = (system_spec(pop.system).case_tag,)
    else:
        tags = case_tags() if system == "all" else (system_spec(system, "--system").case_tag,)
    if None in tags:
        raise InputError("--system", system, "the study has no case matrix for this system")
    for tag in tags:
        names = [*case_names(tag), calibration_scenario(tag).name]
        if pop is None:
            for name in names[:-1]:
                click.echo(f"{name:<18} {describe(name)}")
            cal = calibration_scenario(tag)
            click.echo(f"{cal.name:<18} {cal.description} (to fit a map or a preset on)")
            continue
        click.echo(f"# {pop.name} (seed {seed}): {pop.description}; simulate with "
                   f"--population {pop.name} --population-seed {seed}")
        for wire in range(1, wires + 1):
            label = wire_label(wire)
            click.echo(f"# {label}: {_wire_summary(pop.draw(seed, wire))}")
            for name in names:
                click.echo(f"{label}/{name}")


def _wire_summary(overrides) -> str:
    """The drawn wire in a line: temperatures shifted, the largest factors, the switches."""
    parts = []
    for key, value in overrides:
        if isinstance(value, bool):
            parts.append(f"{key}={'on' if value else 'off'}")
        elif isinstance(value, str) and value.startswith("="):
            parts.append(f"{key}={float(value[1:]):.4g}")
        elif isinstance(value, str):
            parts.append(f"{key}{float(value):+.3g}")
        elif abs(value - 1.0) >= 0.05:
            parts.append(f"{key}x{value:.3f}")
    return ", ".join(parts)


@cli.command()
@click.argument("scenario", metavar="CASE|SCENARIO.toml")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="Run file to write (.csv or .parquet).")
@click.option("--seed", type=int, default=None, help="Noise seed (default: the scenario's).")
@click.option("--population", default=None, metavar="NAME",
              help="For a wire case W07/<case>: the population (default: the system's "
                   "first, tolerance for the V-wire).")
@click.option("--population-seed", type=int, default=0, show_default=True,
              help="For a wire case: the population's seed, as in `smasense cases --seed`.")
def simulate(scenario, out, seed, population, population_seed) -> None:
    """Run a named case or a scenario file on the virtual rig and write a run file.
    A case on a population wire, W07/PH-L-V-medium, draws its truth from tolerance bands
    and records the drawn wire in the run's truth."""
    from .experiments import run_scenario, write_run
    from .experiments.runfile import check_run_output, validate_run_frame
    from .parameters import preset_files
    from .systems import system_spec

    check_run_output(out, [scenario if Path(scenario).is_file() else None])
    _at_least(("--seed", seed, 0), ("--population-seed", population_seed, 0))
    sc = _scenario_from_arg(scenario, population, population_seed)
    check_run_output(out, preset_files(sc.preset))  # and every file its extends names
    run = run_scenario(sc, seed=seed, command=" ".join(sys.argv))
    validate_run_frame(run.frame, f"{sc.name} (simulated)")  # what we write can be read
    write_run(run, out)
    f = run.frame
    coord = system_spec(sc.system).coordinate
    click.echo(f"{sc.name}: {len(f)} samples over {f.time_s.iloc[-1]:g} s -> {out} "
               f"({coord.shown_span(f[coord.truth_column])}, seed {run.meta['truth']['seed']})")


@cli.command()
@click.argument("data", type=FilePath(dir_okay=False, path_type=Path))
@click.option("--mapping", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="TOML file naming the columns and their units (see README).")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path))
def convert(data, mapping, out) -> None:
    """Convert your own CSV, Parquet or TDMS measurements into a run file."""
    from .experiments import import_measurements, load_mapping, write_run
    from .experiments.runfile import check_run_output

    check_run_output(out, [data, mapping])
    spec = load_mapping(mapping)
    check_run_output(out, [spec["rig"].get("preset_source")])
    run = import_measurements(data, spec)
    write_run(run, out)
    click.echo(f"{data}: {len(run.frame)} samples at {run.rig['sample_rate_Hz']:.4g} Hz -> {out}")


@cli.command()
@click.argument("run_file", metavar="RUN", type=FilePath(dir_okay=False, path_type=Path))
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="PNG file to write.")
@click.option("--estimate", "estimates", multiple=True,
              type=FilePath(dir_okay=False, path_type=Path),
              help="An EST file of `smasense estimate` to overlay (repeatable).")
def plot(run_file, out, estimates) -> None:
    """Plot a run: voltage, resistance, displacement and temperature, fan shaded; with
    --estimate, the estimated δ and T over them."""
    from .experiments import read_run
    from .experiments.plots import plot_run
    from .experiments.runfile import read_estimate

    check_output(out, "--out", [run_file, *estimates], suffixes=(".png",))
    run = read_run(run_file)
    overlays = {}
    for path in estimates:
        est = read_estimate(path)
        label = est.meta.get("estimator", {}).get("estimator", path.stem)
        overlays[label if label not in overlays else f"{label} ({path.stem})"] = est.frame
    plot_run(run, out, estimates=overlays)
    click.echo(f"wrote {out}")


# -- estimators -------------------------------------------------------------------------
@cli.command()
@click.argument("run_file", metavar="RUN", type=FilePath(dir_okay=False, path_type=Path))
@click.option("--estimator", "name", required=True,
              help="A registered estimator: ekf | ukf | pf | ekf-h | ukf-h | pf-h | "
                   "pf-h-wire | lstm | brinson-ekf | poly-map | open-loop.")
@click.option("--particles", type=int, default=None,
              help="Particles of pf, pf-h and pf-h-wire; default: 1000 for pf and pf-h, "
                   "4000 for pf-h-wire (D49), each in real time on one core. The study used "
                   "20, too few for forced cooling.")
@click.option("--resampling", default="systematic", show_default=True,
              help="multinomial | systematic | stratified | residual")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--model", "model_file", default=None,
              type=FilePath(dir_okay=False, path_type=Path),
              help="The trained model of --estimator lstm (smasense train-lstm) or "
                   "poly-map (smasense calibrate-map).")
@click.option("--preset", "preset_name", default=None, metavar="PRESET",
              help="Carry this preset (a shipped name, or your wire's file from smasense "
                   "calibrate) instead of the one the run records.")
@click.option("--threads", type=int, default=None,
              help="Cores the particle filters propagate on (default: all); the estimates "
                   "are the same for any number.")
@click.option("--out", default=None, type=FilePath(dir_okay=False, path_type=Path),
              help="Estimate file (.csv or .parquet); not with --follow.")
@click.option("--json", "as_json", is_flag=True,
              help="Print the errors and compute time as one JSON object.")
@click.option("--follow", is_flag=True,
              help="Live: RUN is '-' (standard input) or --listen; CSV lines of time_s, "
                   "v_total_V, v_r0_V in, one estimate line per sample out (flushed, with "
                   "its latency).")
@click.option("--rig", "rig_file", default=None, type=FilePath(dir_okay=False, path_type=Path),
              help="With --follow: the rig file (TOML [rig]: system, preset, "
                   "sample_rate_Hz, series_resistor_ohm, ambient_temperature_K, ...).")
@click.option("--listen", default=None, metavar="HOST:PORT",
              help="With --follow: read the samples from one TCP connection instead.")
def estimate(run_file, name, particles, resampling, seed, model_file, preset_name, threads,
             out, as_json, follow, rig_file, listen) -> None:
    """Estimate displacement or angle, stress, temperature (and h) from V_SMA and R_sma."""
    if follow or listen or str(run_file) == "-":
        return _estimate_live(run_file, name, particles, resampling, seed, model_file,
                              preset_name, threads, out, as_json, follow, rig_file, listen)
    if rig_file is not None:
        raise InputError("--rig", None, "only with --follow (a run file carries its rig)")
    if out is None:
        raise InputError("--out", None, "missing: the estimate file (.csv or .parquet)")
    from .estimators import FilterModel, errors_against_truth, estimator_spec, make_estimator
    from .estimators.resampling import get_resampler
    from .experiments import RunData, read_run, write_run
    from .experiments.runfile import check_run_output
    from .limits import check_particles
    from .parameters import preset_files
    from .systems import system_spec

    check_run_output(out, [run_file, model_file, *preset_files(preset_name)])
    _at_least(("--particles", particles, 2), ("--seed", seed, 0), ("--threads", threads, 1))
    preset = None
    if preset_name is not None:
        from .parameters import load_preset

        preset = load_preset(preset_name)
    get_resampler(resampling)
    spec = estimator_spec(name)
    if particles is not None and not spec.samples:
        raise InputError("--particles", str(particles), f"--estimator {name} has no particles "
                         "(the particle filters do)")
    check_particles(spec.particles if particles is None else particles)
    if spec.model_file and model_file is None:
        raise InputError("--model", None, f"--estimator {name} needs --model MODEL "
                         f"({spec.model_hint})")
    run = read_run(run_file)
    model = FilterModel.from_rig(run.rig, str(run_file), preset=preset)
    est = make_estimator(name, model, particles=particles, resampling=resampling, seed=seed,
                         model_file=model_file, threads=threads)
    result = est.run(run)
    system = model.system
    _check_physical(result.frame, system_spec(system),
                    f"--model {model_file}" if model_file else f"--estimator {name}")
    metrics = errors_against_truth(result, run)
    meta = {"format": "smasense-estimate/1", "run": str(run_file), "estimator": result.meta,
            "metrics": metrics}
    write_run(RunData(result.frame, meta), out)
    coord = system_spec(system).coordinate
    if as_json:
        keys = ("rms_pct", "max_pct", f"rms_{coord.unit}", f"max_{coord.unit}",
                f"rms_{coord.display_unit}", f"max_{coord.display_unit}", "coverage_2sigma")
        obj = {k: (metrics[k] if metrics else None) for k in keys}
        if not metrics:
            obj["metrics"] = "no reference in the run (no truth or sensor of the coordinate)"
        elif metrics.get("pct_note"):
            obj["metrics"] = metrics["pct_note"]
        obj["seconds"] = result.seconds
        click.echo(dumps_json(obj))
        return
    click.echo(f"{name} on {run_file}: {len(result.frame)} samples -> {out} "
               f"({result.seconds:.2f} s)")
    if not metrics:
        click.echo("  no reference in the run (no truth or sensor of the coordinate): no errors")
        return

    def pct(key):
        return "no % figure" if metrics[key] is None else f"{metrics[key]:.2f} %"

    d = coord.display_unit
    span = metrics[f"{coord.span_label}_{coord.unit}"]
    click.echo(f"  {coord.symbol} error ({metrics['reference']}): RMS {metrics[f'rms_{d}']:.3f} "
               f"{d} ({pct('rms_pct')} of {coord.span_label} = {coord.shown(span)}), max "
               f"{metrics[f'max_{d}']:.3f} {d} ({pct('max_pct')})")
    if metrics.get("coverage_2sigma") is not None:
        share = 100 * metrics["coverage_2sigma"]
        click.echo(f"  its ±2σ band holds the reference in {share:.1f} % of the samples")


def _estimate_live(run_file, name, particles, resampling, seed, model_file, preset_name,
                   threads, out, as_json, follow, rig_file, listen) -> None:
    """``estimate - --follow --rig RIG.toml``: the live loop (estimators.live)."""
    from .estimators import FilterModel, estimator_spec, make_estimator
    from .estimators.live import LiveSession, stream
    from .estimators.resampling import get_resampler
    from .experiments.runfile import load_rig
    from .limits import check_particles

    if not follow:
        raise InputError("--follow", None, "reading '-' or --listen is live: add --follow")
    if str(run_file) != "-" and listen is None:
        raise InputError("RUN", str(run_file), "with --follow, RUN is '-' (standard input) "
                         "or give --listen HOST:PORT")
    if out is not None or as_json:
        raise InputError("--out" if out is not None else "--json", None, "not with --follow: "
                         "the estimates go to standard output, one line per sample")
    if rig_file is None:
        raise InputError("--rig", None, "missing: --follow needs the rig file (its [rig] "
                         "table: system, preset, sample_rate_Hz, ...)")
    _at_least(("--particles", particles, 2), ("--seed", seed, 0), ("--threads", threads, 1))
    check_particles(estimator_spec(name).particles if particles is None else particles)
    get_resampler(resampling)
    address = None
    if listen is not None:
        host, sep, port = listen.rpartition(":")
        if not sep or not port.isdigit() or not 0 < int(port) < 65536:
            raise InputError("--listen", listen, "expected HOST:PORT (e.g. 127.0.0.1:9750)")
        address = (host or "127.0.0.1", int(port))
    rig = load_rig(rig_file)
    preset = None
    if preset_name is not None:
        from .parameters import load_preset

        preset = load_preset(preset_name)
    model = FilterModel.from_rig(rig, str(rig_file), preset=preset)
    est = make_estimator(name, model, particles=particles, resampling=resampling, seed=seed,
                         model_file=model_file, threads=threads)
    session = LiveSession(est)

    def write(text):
        sys.stdout.write(text)
        sys.stdout.flush()

    def warn(text):
        click.echo(f"smasense: warning: {text}", err=True)

    if address is None:
        stream(sys.stdin, session, write, warn)
        return
    import socket

    with socket.create_server(address) as server:
        click.echo(f"smasense: listening on {address[0]}:{address[1]}", err=True)
        conn, _ = server.accept()
        with conn, conn.makefile("r", encoding="utf-8", newline="\n") as lines:
            stream(lines, session, write, warn)


@cli.command()
@click.argument("scenario", metavar="[CASE|SCENARIO.toml]", required=False)
@click.option("--reference", "reference_name", default="staircase", show_default=True,
              help="staircase | ramp | sine, or a .csv of time_s and delta_ref_m "
                   "(theta_ref_rad), relative to rest.")
@click.option("--feedback", default="pf-h", show_default=True,
              help="laser | pf-h | ekf | ekf-h | pf-h-wire | lstm | open-loop")
@click.option("--controller", default="pi", show_default=True,
              help="pi (PI with a model feedforward) | mpc (short-horizon predictive, on the "
                   "filter's model)")
@click.option("--lead-rise", "lead_rise_s", type=float, default=None, metavar="S",
              help="The PI's preview of a rising step [s] (default 0.1).")
@click.option("--lead-fall", "lead_fall_s", type=float, default=None, metavar="S",
              help="The PI's preview of a falling step [s] (default 0.2; a wire cools "
                   "slower than it heats).")
@click.option("--cooling-feedforward/--no-cooling-feedforward", default=True,
              show_default=True,
              help="Scale the feedforward by the feedback estimator's h (pf-h, ekf-h, "
                   "ukf-h): a fan is compensated once the filter sees it.")
@click.option("--learn-model-noise/--fixed-model-noise", default=True, show_default=True,
              help="pf-h, pf-h-wire: each particle learns the size of the model error on "
                   "R_sma from the residuals (a gust is seen sooner on a well-fitted wire).")
@click.option("--system", default="v-wire", show_default=True,
              help="The default scenario's system (v-wire | manipulator).")
@click.option("--wire", default=None, metavar="Wnn",
              help="The truth: wire Wnn of the system's population (seed 0).")
@click.option("--preset", "preset_name", default=None, metavar="PRESET",
              help="The filter's and the feedforward's model (your calibrated wire); "
                   "default: the scenario's nominal preset.")
@click.option("--particles", type=int, default=1000, show_default=True)
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--model", "model_file", default=None,
              type=FilePath(dir_okay=False, path_type=Path),
              help="The trained network of --feedback lstm.")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="The closed-loop run (.csv or .parquet): smasense plot draws it.")
@click.option("--json", "as_json", is_flag=True, help="Print the tracking metrics as JSON.")
def control(scenario, reference_name, feedback, controller, lead_rise_s, lead_fall_s,
            cooling_feedforward, learn_model_noise, system, wire, preset_name, particles, seed,
            model_file, out, as_json) -> None:
    """Close the loop on the virtual rig: track a reference with the supply voltage, on the
    laser, on an estimator's output (sensorless), or open loop."""
    from .control import control_scenario, reference, run_control
    from .control.loop import check_choices
    from .estimators import estimator_spec
    from .experiments import write_run
    from .experiments.runfile import check_run_output
    from .limits import check_particles
    from .parameters import preset_files
    from .systems import system_spec

    reference_file = Path(reference_name) if Path(reference_name).is_file() else None
    check_run_output(out, [model_file, reference_file,
                           Path(scenario) if scenario and Path(scenario).is_file() else None,
                           *preset_files(preset_name)])
    _at_least(("--particles", particles, 2), ("--seed", seed, 0))
    check_particles(particles)
    check_choices(feedback, controller)
    from .control.loop import LEAD_FALL_S, LEAD_RISE_S

    lead = (LEAD_RISE_S if lead_rise_s is None else lead_rise_s,
            LEAD_FALL_S if lead_fall_s is None else lead_fall_s)
    for flag, value in zip(("--lead-rise", "--lead-fall"), lead, strict=True):
        if not (math.isfinite(value) and 0.0 <= value <= 5.0):
            raise InputError(flag, f"{value:g}", "must be within 0-5 s")
    if feedback == "lstm" and model_file is None:
        raise InputError("--model", None, "--feedback lstm needs --model MODEL.pt "
                         "(smasense train-lstm)")
    if model_file is not None and (feedback in ("laser", "open-loop")
                                   or not estimator_spec(feedback).model_file):
        raise InputError("--model", str(model_file), f"--feedback {feedback} takes no model "
                         "file (lstm and poly-map do)")
    system = system_spec(system).name
    if wire is not None:
        from .experiments.populations import parse_wire

        parse_wire(wire, "--wire")
    sc = control_scenario(scenario, system, wire)
    check_run_output(out, preset_files(sc.preset))  # the preset the scenario names
    ref = reference(reference_name, sc.system)
    preset = None
    if preset_name is not None:
        from .parameters import load_preset

        preset = load_preset(preset_name)
    result = run_control(sc, ref, feedback, controller, particles=particles, seed=seed,
                         preset=preset, model_file=model_file, preview=lead,
                         cooling_feedforward=cooling_feedforward,
                         learn_model_noise=learn_model_noise,
                         command="smasense " + " ".join(sys.argv[1:]))
    write_run(result.run, out)
    m = result.metrics
    if as_json:
        click.echo(dumps_json({**m, "steps": result.steps}))
        return
    coord = system_spec(sc.system).coordinate
    d = coord.display_unit
    click.echo(f"{feedback} feedback, {controller}, {ref.name} on {sc.name} -> {out}")
    click.echo(f"  tracking error (truth): RMS {m[f'rms_{d}']:.3f} {d}, max {m[f'max_{d}']:.3f} "
               f"{d}; energy {m['energy_J']:.0f} J; {m['real_time_factor']:.0f}x real time")


def _fit_options(command):
    """The options every calibration shares: the identifiability limit, the report, JSON."""
    for option in reversed((
            click.option("--sd-limit", type=float, default=0.3, show_default=True,
                         help="Identifiable: the standard error is below this many "
                              "tolerances."),
            click.option("--report", "report_dir", default=None,
                         type=FilePath(file_okay=False, path_type=Path),
                         help="Also write figures and a Markdown summary of the fit here."),
            click.option("--json", "as_json", is_flag=True,
                         help="Print the fit as one JSON object."))):
        command = option(command)
    return command


@cli.command("calibrate")
@click.argument("run_files", metavar="RUN...", nargs=-1, required=True,
                type=FilePath(dir_okay=False, path_type=Path))
@click.option("--base", "base_name", default=None, metavar="PRESET",
              help="The preset to start from and extend (default: the run's, if shipped).")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="The fitted preset (.toml): use it with estimate --preset.")
@click.option("--free", "free", default=None, metavar="KEY,...",
              help="Fit exactly these keys (default: every candidate the data identify).")
@click.option("--forms", default="delta_cv_in_theta", show_default=True, metavar="KEY,...",
              help="Model-form switches chosen by fitting each value; 'none' to keep the "
                   "base's.")
@click.option("--no-temperature", is_flag=True,
              help="Ignore the runs' thermocouple channel.")
@click.option("--no-sensor", is_flag=True,
              help="Fit the resistance alone (no laser or encoder needed): what R tells of "
                   "the wire; the stroke stays the base's, with its tolerance in the band "
                   "(unless --stroke reads it).")
@click.option("--stroke", type=float, default=None, metavar="VALUE",
              help="With --no-sensor: the full stroke read during the first RUN (calliper, "
                   "protractor), in SI (m, rad): the largest displacement from rest, the "
                   "range of the angle. It sets H, the stroke's scale.")
@click.option("--stroke-sd", type=float, default=None, metavar="VALUE",
              help="The stroke reading's standard deviation (default: 1 % of it).")
@click.option("--step-s", type=float, default=0.01, show_default=True,
              help="The simulator's step during the fit (the supply interpolated between "
                   "samples).")
@click.option("--thermocouple-tau-s", type=float, default=0.1, show_default=True,
              help="Time constant of the thermocouple's lag.")
@_fit_options
def calibrate(run_files, base_name, out, free, forms, no_temperature, no_sensor, stroke,
              stroke_sd, step_s, thermocouple_tau_s, sd_limit, report_dir, as_json) -> None:
    """Fit the model to your wire from runs with the laser (encoder), or with --no-sensor
    from the resistance alone: a preset that extends the base, with standard errors and an
    identifiability report."""
    from .calibration import calibrate_actuator, load_run
    from .calibration.presetfile import write_preset
    from .calibration.report import write_report
    from .parameters import load_preset, preset_files, shipped_preset_names
    from .progress import epoch_bar

    for k, path in enumerate(run_files):
        if any(same_file(path, other) for other in run_files[:k]):
            raise InputError("RUN", str(path), "given twice: each run counts once in a fit")
    inputs = [*run_files, *preset_files(base_name)]
    check_output(out, "--out", inputs, suffixes=(".toml",))
    check_distinct(report_dir, "--report", {"--out": out})
    if report_dir is not None:
        check_output(report_dir, "--report", inputs, folder=True)
    for name, value, lo, hi in (("--step-s", step_s, 1e-5, 1.0),
                                ("--thermocouple-tau-s", thermocouple_tau_s, 0.0, 60.0),
                                ("--sd-limit", sd_limit, 1e-6, 1e3)):
        if not (math.isfinite(value) and lo <= value <= hi):
            raise InputError(name, None, f"must be {lo:g} to {hi:g}, got {value:g}")
    if stroke is None and stroke_sd is not None:
        raise InputError("--stroke-sd", None, "needs --stroke (the reading it belongs to)")
    if stroke is not None:  # checked before any run is read
        from .calibration.actuator import check_stroke_reading

        check_stroke_reading(stroke, stroke_sd, use_sensor=not no_sensor)
    runs = [load_run(path, use_temperature=not no_temperature, use_sensor=not no_sensor,
                     **({"stroke": stroke, "stroke_sd": stroke_sd} if k == 0 else {}))
            for k, path in enumerate(run_files)]
    if base_name is None:
        recorded = runs[0].rig.get("preset")
        if recorded not in shipped_preset_names():
            raise InputError("--base", None, f"the run's preset {recorded!r} is not a shipped "
                             "one: name the preset to start from")
        base_name = recorded
    base = load_preset(base_name)
    free_keys = _free_keys(free)
    switches = () if forms.strip().lower() == "none" else tuple(
        k.strip() for k in forms.split(",") if k.strip())
    from .parameters import SCHEMA

    for key in switches:
        if key not in SCHEMA or SCHEMA[key].kind is not bool:
            raise InputError("--forms", key, "must name a true/false preset key "
                             "(delta_cv_in_theta)")
    if free_keys is not None:
        from .calibration.actuator import parameters_for

        parameters_for(free_keys, runs[0].system, base)
    command = "smasense " + " ".join(sys.argv[1:])
    estimate_total = 250 * (len(free_keys) if free_keys else 24)
    with epoch_bar(estimate_total, "calibrating", enabled=not as_json) as bar:
        result = calibrate_actuator(
            runs, base, free_keys, switches=switches, sd_limit=sd_limit, step_s=step_s,
            thermocouple_tau_s=thermocouple_tau_s,
            progress=lambda n, status: bar.update(min(n, estimate_total - 1),
                                                  f"{status}, {n} simulations"))
    written = [write_preset(result, base_name, out, command)]
    if report_dir is not None:
        written += write_report(result, report_dir, out, command)
    _print_fit(result, out, as_json,
               f"calibrated {base.name} on {len(runs)} run(s) in {result.seconds:.1f} s "
               f"({result.summary.evaluations} simulations) -> {out}",
               [f"{row['run']}: "
                + (f"output RMS {row['rms_pct']:.3f} % of its span, " if "rms_pct" in row
                   else "") + f"R RMS {row['rms_r_ohm']:.3g} Ω"
                for row in result.metrics["runs"]]
               + ([_stroke_line(result)] if no_sensor else [])
               + ([f"report: {report_dir}/summary.md"] if report_dir is not None else []))


def _stroke_line(result) -> str:
    """Where a sensorless fit's stroke comes from, and its term in the band."""
    band = f"±{100 * result.metrics['stroke_tolerance']:.3g} % in the band"
    row = result.metrics["runs"][0]
    if "stroke_read" not in row:
        return f"stroke: the base's, {band} (no sensor)"
    from .systems import system_spec

    coord = system_spec(result.runs[0].system).coordinate
    return (f"stroke: read {coord.shown(row['stroke_read'], 3)}, fitted "
            f"{coord.shown(row['stroke_fitted'], 3)}, {band} (no sensor)")


def _free_keys(free: str | None) -> list[str] | None:
    """``--free KEY,...`` as a list (None: not given)."""
    if free is None:
        return None
    return list(_names("--free", free, "M_s_K,H"))


def _print_fit(result, out: Path, as_json: bool, headline: str, lines: list[str]) -> None:
    """A calibration's result: one JSON object, or the values with their standard errors."""
    s = result.summary
    if as_json:
        click.echo(dumps_json({"preset": str(out), "values": s.values,
                               "std_errors": s.std_errors,
                               "not_identifiable": list(s.not_identifiable),
                               "model_forms": result.forms, "metrics": result.metrics}))
        return
    click.echo(headline)
    for key, value in s.values.items():
        click.echo(f"  {key:<28} {value:<14.6g} ± {s.std_errors[key]:.2g}")
    if s.not_identifiable:
        click.echo("  not identifiable (kept at the base value): "
                   + ", ".join(s.not_identifiable))
    for line in lines:
        click.echo(f"  {line}")


@cli.command("calibrate-material")
@click.argument("data", metavar="DATA...", nargs=-1, required=True,
                type=FilePath(dir_okay=False, path_type=Path))
@click.option("--kind", required=True, type=click.Choice(["isobaric", "pseudoelastic"]),
              help="isobaric: strain-temperature cycles at constant stress; pseudoelastic: "
                   "isothermal stress-strain loops.")
@click.option("--base", "base_name", required=True, metavar="PRESET",
              help="The preset to start from and extend.")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="The fitted preset (.toml).")
@click.option("--free", "free", default=None, metavar="KEY,...",
              help="Fit exactly these keys (default: the candidates the data identify).")
@_fit_options
def calibrate_material_command(data, kind, base_name, out, free, sd_limit, report_dir,
                               as_json) -> None:
    """Fit the material of a preset to material tests (.txt as the SMA databases write
    them: temperature [°C], strain, stress [MPa]; or .csv/.parquet with temperature_K,
    strain, stress_Pa)."""
    from .calibration.material import calibrate_material, load_material_test
    from .calibration.presetfile import write_preset
    from .calibration.report import write_material_report
    from .parameters import load_preset, preset_files
    from .progress import epoch_bar

    inputs = [*data, *preset_files(base_name)]
    check_output(out, "--out", inputs, suffixes=(".toml",))
    check_distinct(report_dir, "--report", {"--out": out})
    if report_dir is not None:
        check_output(report_dir, "--report", inputs, folder=True)
    if not (math.isfinite(sd_limit) and 1e-6 <= sd_limit <= 1e3):
        raise InputError("--sd-limit", None, f"must be 1e-06 to 1000, got {sd_limit:g}")
    tests = [load_material_test(path, kind) for path in data]
    base = load_preset(base_name)
    free_keys = _free_keys(free)
    if free_keys is not None:
        from .calibration.material import material_parameters

        material_parameters(free_keys, base, "--free")
    command = "smasense " + " ".join(sys.argv[1:])
    with epoch_bar(3000, "calibrating", enabled=not as_json) as bar:
        result = calibrate_material(tests, base, free_keys, sd_limit=sd_limit,
                                    progress=lambda n, status: bar.update(
                                        min(n, 2999), f"{status}, {n} simulations"))
    write_preset(result, base_name, out, command)
    if report_dir is not None:
        write_material_report(result, report_dir, out, command)
    _print_fit(result, out, as_json,
               f"calibrated the material of {base.name} on {len(tests)} {kind} test(s) in "
               f"{result.seconds:.1f} s -> {out}",
               [f"{row['test']}: RMS {row['rms']:.3g}, max {row['max']:.3g}"
                for row in result.metrics["tests"]])


@cli.command("calibrate-map")
@click.argument("run_file", metavar="RUN", type=FilePath(dir_okay=False, path_type=Path))
@click.option("--degree", type=int, default=3, show_default=True,
              help="Polynomial degree (total degree in R and P for --variant power).")
@click.option("--variant", type=click.Choice(["static", "power", "hysteretic"]),
              default="static", show_default=True,
              help="static: δ(R); power: δ(R, P) with the wire power; hysteretic: separate "
                   "heating and cooling branches of δ(R).")
@click.option("--smoothing-s", type=float, default=0.1, show_default=True,
              help="Time constant of the first-order low-pass on R (and P), as firmware "
                   "smooths; 0 for none.")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="The map file (.toml) for --estimator poly-map --model.")
@click.option("--residuals", type=FilePath(dir_okay=False, path_type=Path), default=None,
              help="Also write the per-sample fit (smoothed R, sensor, fitted, residual) as "
                   ".csv or .parquet.")
@click.option("--json", "as_json", is_flag=True, help="Print the fit metrics as JSON.")
def calibrate_map(run_file, degree, variant, smoothing_s, out, residuals, as_json) -> None:
    """Fit the empirical map from R_sma to δ (θ) on a run with the laser (encoder): the
    firmware baseline (--estimator poly-map)."""
    import math

    from .estimators.polymap import fit_map
    from .experiments import RunData, read_run, write_run
    from .experiments.runfile import check_run_output

    if not 1 <= degree <= 9:
        raise InputError("--degree", None, f"must be 1 to 9, got {degree}")
    if not (math.isfinite(smoothing_s) and 0 <= smoothing_s <= 3600):
        raise InputError("--smoothing-s", None, f"must be 0 to 3600 s, got {smoothing_s:g}")
    check_output(out, "--out", [run_file], suffixes=(".toml",))
    check_distinct(residuals, "--residuals", {"--out": out})
    if residuals is not None:
        check_run_output(residuals, [run_file, out], option="--residuals")
    run = read_run(run_file)
    pmap, table = fit_map(run, degree, variant, smoothing_s, source=str(run_file))
    if residuals is not None:
        write_run(RunData(table, {"format": "smasense-map-fit/1", "map": str(out),
                                  **pmap.fit}), residuals)
    pmap.save(out)
    fit = pmap.fit
    if as_json:
        click.echo(dumps_json({**fit, "variant": variant, "degree": degree,
                               "residual_rms": pmap.residual_rms}))
        return
    from .systems import system_spec

    coord = system_spec(pmap.system).coordinate
    rms = fit[f"rms_{coord.unit}"] * coord.display_scale
    pct = "" if fit["rms_pct"] is None else f" ({fit['rms_pct']:.2f} % of {coord.span_label})"
    click.echo(f"{variant} map of degree {degree} on {run_file} ({fit['samples']} samples) "
               f"-> {out}")
    click.echo(f"  fit residual: RMS {rms:.3f} {coord.display_unit}{pct}, max "
               f"{fit[f'max_{coord.unit}'] * coord.display_scale:.3f} {coord.display_unit}")


@cli.command("calibrate-lstm")
@click.argument("run_file", metavar="RUN", type=FilePath(dir_okay=False, path_type=Path))
@click.option("--model", "model_file", required=True,
              type=FilePath(dir_okay=False, path_type=Path),
              help="The trained network (smasense train-lstm), best one trained with "
                   "--population-wires.")
@click.option("--stroke", type=float, required=True, metavar="VALUE",
              help="The full stroke read during RUN (calliper, protractor), in SI (m, rad): "
                   "the largest displacement from rest, the range of the angle.")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="The network for this wire (.pt): use it with estimate --estimator lstm "
                   "--model.")
@click.option("--json", "as_json", is_flag=True, help="Print the scaling as one JSON object.")
def calibrate_lstm(run_file, model_file, stroke, out, as_json) -> None:
    """Scale a network's output to your wire from one run and one reading of its stroke
    (D54): RUN heats the wire from rest, no laser or encoder needed."""
    from .estimators.lstm import LSTMModel, require_torch, with_stroke_reading
    from .experiments import read_run
    from .systems import system_spec

    check_output(out, "--out", [run_file, model_file], suffixes=(".pt",))
    require_torch()
    run = read_run(run_file)
    network = LSTMModel.load(model_file, system=run.system)
    wire = with_stroke_reading(network, run, stroke, str(run_file))
    wire.save(out)
    if as_json:
        click.echo(dumps_json({"stroke_scale": wire.stroke_scale, "stroke_reading": stroke,
                               "stroke_of_network": wire.info["stroke_of_network"],
                               "band_floor": wire.band_floor if wire.has_band else None,
                               "band_relative": wire.band_relative if wire.has_band
                               else None, "out": str(out)}))
        return
    shown = system_spec(wire.system).coordinate.shown
    click.echo(f"the network's stroke on {run_file} {shown(wire.info['stroke_of_network'], 3)}, "
               f"the reading {shown(stroke, 3)}: output scaled by {wire.stroke_scale:.4f} "
               f"-> {out}")


@cli.command("train-lstm")
@click.option("--system", required=True, help=f"The network's system: {SYSTEM_HELP}.")
@click.option("--out", required=True, type=FilePath(dir_okay=False, path_type=Path),
              help="The model file (.pt).")
@click.option("--epochs", type=int, default=300, show_default=True,
              help="Largest number of epochs (early stopping may end sooner).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--hidden", type=int, default=None,
              help="Units per layer [default: 30; 64 with --population-wires].")
@click.option("--layers", type=int, default=3, show_default=True, help="LSTM layers.")
@click.option("--population-wires", type=int, default=0, show_default=True,
              help="Also train on this many wires of the system's population (W21, W22, "
                   "...: never the W01-W20 the robustness table judges on), each on one "
                   "training case: domain randomisation.")
@click.option("--study-features", is_flag=True,
              help="The study's five inputs (Sec. 6.6) only, without R relative to the "
                   "run's first sample (D44).")
@click.option("--context", type=click.Choice(["windows", "runs"]), default=None,
              help="What a training window sees of its run: 'windows' of 20 s behind 2 s "
                   "of context (Ch. 6), or 'runs', every run from its start with the "
                   "state carried from window to window, as in use (D53) [default: "
                   "windows; runs with --population-wires].")
@click.option("--validation-runs", type=int, default=None,
              help="Training runs held out for early stopping [default: 4; 12 with "
                   "--population-wires].")
def train_lstm_command(system, out, epochs, seed, hidden, layers, population_wires,
                       study_features, context, validation_runs) -> None:
    """Train the Chapter 6 LSTM on the Table 6.5 runs (fan 1 s and 5 s) of one system."""
    from .estimators.lstm import (
        FEATURES,
        POPULATION_TRAINING,
        TrainingConfig,
        population_training_cases,
        require_torch,
        simulate_cases,
        train_lstm,
        training_cases,
    )
    from .experiments.populations import MAX_WIRES
    from .limits import lstm_bytes, require_memory
    from .systems import system_spec

    # D53: a network of many wires trains as POPULATION_TRAINING does (whole runs, more
    # units, a validation set that samples the population); flags given override
    base = POPULATION_TRAINING if population_wires > 0 else TrainingConfig()
    hidden = base.hidden if hidden is None else hidden
    context = base.context if context is None else context
    validation_runs = base.validation_runs if validation_runs is None else validation_runs
    _at_least(("--epochs", epochs, 1), ("--seed", seed, 0), ("--hidden", hidden, 1),
              ("--layers", layers, 1), ("--population-wires", population_wires, 0),
              ("--validation-runs", validation_runs, 0))
    for option, value, most in (("--hidden", hidden, 4096), ("--layers", layers, 64),
                                ("--epochs", epochs, MAX_EPOCHS),
                                ("--population-wires", population_wires, MAX_WIRES - 20)):
        if value > most:
            raise InputError(option, None, f"at most {most}, got {value}")
    require_memory(lstm_bytes(hidden, layers, len(FEATURES)), "--hidden/--layers", None,
                   f"{layers} layers of {hidden} units")
    check_output(out, "--out", suffixes=(".pt",))
    require_torch()
    spec = system_spec(system, "--system")
    if not spec.case_tag:
        raise InputError("--system", system, "the study's training runs (Table 6.5) exist "
                         "for the systems with a case matrix only")
    sys_name = spec.name
    cases = training_cases(sys_name) + population_training_cases(sys_name, population_wires)
    if validation_runs >= len(cases):
        raise InputError("--validation-runs", None, f"{validation_runs} leave none of the "
                         f"{len(cases)} training runs to train on")
    config = replace(base, hidden=hidden, layers=layers, epochs=epochs, seed=seed,
                     features="study" if study_features else "relative", context=context,
                     validation_runs=validation_runs)
    data = simulate_cases(cases)
    model, history = train_lstm(data, sys_name, config)
    model.save(out)
    info = model.info
    click.echo(f"trained on {len(info['training_cases'])} runs, validated on "
               f"{len(info['validation_cases'])} ({', '.join(info['validation_cases'])}); "
               f"best epoch {info['best_epoch']} of {info['epochs_run']}, validation RMS "
               f"{spec.coordinate.shown(info['best_validation_rms'], 3)}, "
               f"{info['training_seconds']:.0f} s -> {out}")


# -- reproduce --------------------------------------------------------------------------
@cli.group()
def reproduce() -> None:
    """Regenerate the study's tables and figures."""


@reproduce.command("ch2")
@click.option("--out", required=True, type=FilePath(file_okay=False, path_type=Path))
@click.option("--steps-per-segment", type=int, default=600, show_default=True)
def reproduce_ch2(out, steps_per_segment) -> None:
    """Figs 2.4 and 2.5 (a, b), the effect of gamma, and the start-stress table."""
    from .limits import BYTES_PER_MATERIAL_STEP, require_memory
    from .reproduce.ch2 import reproduce_ch2 as run

    _at_least(("--steps-per-segment", steps_per_segment, 1))
    require_memory(4.0 * steps_per_segment * BYTES_PER_MATERIAL_STEP, "--steps-per-segment",
                   None, f"paths of {steps_per_segment} steps per segment")
    _check_grid(out, None, None)

    for line in run(out, steps_per_segment=steps_per_segment).lines():
        click.echo(line)


@reproduce.command("ch3")
@click.option("--out", required=True, type=FilePath(file_okay=False, path_type=Path))
@click.option("--seed", type=int, default=3, show_default=True, help="Sensor-noise seed.")
def reproduce_ch3(out, seed) -> None:
    """Figs 3.5 and 3.6: fine-step truth (0.01 s) against the EKF at a 0.5 s step."""
    from .reproduce.ch3 import reproduce_ch3 as run

    _at_least(("--seed", seed, 0))
    _check_grid(out, None, None)
    for line in run(out, seed=seed).lines():
        click.echo(line)


@reproduce.command("ch4")
@_grid_options("A small subset (4 cases), for CI.")
def reproduce_ch4(out, quick, workers, particles) -> None:
    """Tables 4.4-4.7 and Figs 4.7-4.33: EKF, PF, EKF-h, PF-h, UKF-h on the fan matrix."""
    from .reproduce.ch4 import jobs
    from .reproduce.ch4 import reproduce_ch4 as run

    _check_grid(out, workers, particles, tasks=len(jobs(quick, particles)))
    for line in run(out, quick=quick, workers=workers, particles=particles).lines():
        click.echo(line)


@reproduce.command("ch5")
@_grid_options("A small subset (3 cases), for CI.")
def reproduce_ch5(out, quick, workers, particles) -> None:
    """Figs 5.13-5.32 and Table 5.4: the rotary manipulator, PF against PF-h."""
    from .reproduce.ch5 import jobs
    from .reproduce.ch5 import reproduce_ch5 as run

    _check_grid(out, workers, particles, tasks=len(jobs(quick, particles)))
    for line in run(out, quick=quick, workers=workers, particles=particles).lines():
        click.echo(line)


@reproduce.command("robustness")
@_grid_options("2 wires x 2 cases, 200 particles, for CI.")
@click.option("--lstm", "lstm_models", multiple=True, metavar="MODEL.pt",
              type=FilePath(dir_okay=False, path_type=Path),
              help="A trained network to judge beside the filters (repeatable): "
                   "smasense train-lstm, with or without --population-wires.")
@click.option("--estimators", "only", default=None, metavar="LIST",
              help="Only these estimators of the grid, comma-separated (default: all).")
@click.option("--wires", type=int, default=None,
              help="The first N wires of the population, 1-20 (default 20; 2 with --quick).")
@click.option("--systems", default=None, metavar="LIST",
              help="Only these systems, comma-separated: v-wire, manipulator (default: both).")
@click.option("--no-fits", is_flag=True,
              help="Skip what uses each wire's own calibration run: the filters with its "
                   "fitted presets, the networks scaled by its stroke reading.")
def reproduce_robustness(out, quick, workers, particles, lstm_models, only, wires, systems,
                         no_fits) -> None:
    """Every estimator on 20 wires drawn from tolerance bands (the V-wire's 6 cases, the
    manipulator's 4): mean and worst RMS, and how often each ±2σ band holds the truth."""
    from .estimators import estimator_names
    from .estimators.lstm import LSTMModel
    from .reproduce.robustness import jobs, plan
    from .reproduce.robustness import reproduce_robustness as run

    only = _names("--estimators", only, "ekf,pf-h") or ()
    for name in only:
        if name not in estimator_names():
            raise InputError("--estimators", name, f"unknown estimator; valid: "
                             f"{', '.join(estimator_names())}")

    systems = _names("--systems", systems, "v-wire,manipulator") or ()
    for name in systems:
        if name not in plan(quick):
            raise InputError("--systems", name, f"not in the {'quick ' if quick else ''}grid; "
                             f"valid: {', '.join(plan(quick))}")
    if wires is not None and not 1 <= wires <= 20:
        # W21 on are the population LSTM's training wires (train-lstm --population-wires)
        raise InputError("--wires", None, f"must be 1 to 20, got {wires}")
    for path in lstm_models:
        LSTMModel.load(path)  # checked before any work
    _check_grid(out, workers, particles, inputs=lstm_models,
                tasks=len(jobs(quick, particles, wires=wires, systems=systems)))
    for line in run(out, quick=quick, workers=workers, particles=particles,
                    lstm_models=tuple(lstm_models), only=only, wires=wires, systems=systems,
                    fits=not no_fits).lines():
        click.echo(line)


@reproduce.command("control")
@_grid_options("2 wires, laser / PF-h / open loop, 200 particles, for CI.")
@click.option("--wires", type=int, default=None,
              help="How many wires of the population (default 20; 2 with --quick).")
@click.option("--first-wire", type=int, default=1, show_default=True,
              help="The first of them: 21 for wires the controller was not tuned on.")
@click.option("--seeds", type=int, default=1, show_default=True,
              help="Close each estimator's loop with its seeds 1 to this (a closed loop is "
                   "chaotic in the draws: one seed per wire is one draw of the figure).")
def reproduce_control(out, quick, workers, particles, wires, first_wire, seeds) -> None:
    """Sensorless position control on 20 population wires: the staircase with two fan gusts,
    the PI on the laser, on PF-h (nominal and calibrated preset), on the EKF and open loop."""
    from .experiments.populations import MAX_WIRES
    from .reproduce.control import MAX_SEEDS, loop_tasks
    from .reproduce.control import reproduce_control as run

    if not 1 <= seeds <= MAX_SEEDS:
        raise InputError("--seeds", None, f"must be 1 to {MAX_SEEDS}, got {seeds}")
    if wires is not None and wires < 1:
        raise InputError("--wires", None, f"must be 1 or more, got {wires}")
    if not 1 <= first_wire <= MAX_WIRES:
        raise InputError("--first-wire", None, f"must be 1 to {MAX_WIRES}, got {first_wire}")
    try:
        loops = loop_tasks(quick, wires, first_wire, seeds)
    except ValueError as exc:  # past the population's last wire
        raise InputError("--wires" if wires is not None else "--first-wire", None,
                         str(exc)) from None
    _check_grid(out, workers, particles, tasks=len(loops))
    for line in run(out, quick=quick, workers=workers, particles=particles, wires=wires,
                    first_wire=first_wire, seeds=seeds).lines():
        click.echo(line)


@reproduce.command("ch6")
@click.option("--out", required=True, type=FilePath(file_okay=False, path_type=Path))
@click.option("--quick", is_flag=True, help="A tiny network and a few runs, for CI.")
@click.option("--workers", type=int, default=None,
              help="Processes for the PF-h runs (default: the machine's cores).")
@click.option("--particles", type=int, default=None, help="Particles for PF-h (default 1000).")
@click.option("--epochs", type=int, default=None, help="Largest number of training epochs.")
@click.option("--seed", type=int, default=0, show_default=True, help="Training seed.")
@click.option("--model-dir", type=FilePath(file_okay=False, path_type=Path), default=None,
              help="Reuse lstm_v-wire.pt and lstm_manipulator.pt from this folder.")
def reproduce_ch6(out, quick, workers, particles, epochs, seed, model_dir) -> None:
    """Figs 6.4-6.13: the LSTM networks against PF-h on the Table 6.5 test runs."""
    from .reproduce.ch6 import pf_jobs
    from .reproduce.ch6 import reproduce_ch6 as run

    _at_least(("--epochs", epochs, 1), ("--seed", seed, 0))
    if epochs is not None and epochs > MAX_EPOCHS:
        raise InputError("--epochs", None, f"at most {MAX_EPOCHS}, got {epochs}")
    _check_grid(out, workers, particles, tasks=len(pf_jobs(quick, particles)))
    if model_dir is not None and not model_dir.is_dir():
        raise InputError("--model-dir", str(model_dir), "no such folder")
    for line in run(out, quick=quick, workers=workers, particles=particles, epochs=epochs,
                    seed=seed, model_dir=model_dir).lines():
        click.echo(line)


@reproduce.command("all")
@click.option("--out", required=True, type=FilePath(file_okay=False, path_type=Path))
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="A running dask scheduler (tcp://host:8786); default: a local cluster.")
@click.option("--workers", type=int, default=None,
              help="Worker processes of the local cluster (default: the machine's cores).")
@click.option("--quick", is_flag=True, help="Every chapter's quick subset (minutes, for CI).")
@click.option("--particles", type=int, default=None,
              help="Particles for pf and pf-h (default 1000; quick: fewer).")
@click.option("--data", "data_dir", default=None, type=FilePath(path_type=Path),
              help="A folder of Flexinol-format measurements (default: the shipped data).")
@click.option("--chapters", default=None, metavar="LIST",
              help="Only these, comma-separated (ch2,ch3,ch4,ch5,ch6,flexinol).")
def reproduce_all(out, scheduler, workers, quick, particles, data_dir, chapters) -> None:
    """Every chapter's tables and figures on dask, resumable, with report.md and .html."""
    from .reproduce.all_chapters import reproduce_all as run
    from .reproduce.flexinol import load_isobaric

    _check_grid(out, workers, particles, [data_dir])
    names = _names("--chapters", chapters, "ch2,ch4")
    if data_dir is not None:
        load_isobaric(data_dir)  # the measurements are there and readable, before any work
    command = " ".join(["smasense reproduce all --out", str(out)]
                       + ([f"--scheduler {scheduler}"] if scheduler else [])
                       + ([f"--workers {workers}"] if workers else [])
                       + (["--quick"] if quick else [])
                       + ([f"--particles {particles}"] if particles else [])
                       + ([f"--data {data_dir}"] if data_dir is not None else [])
                       + ([f"--chapters {chapters}"] if chapters else []))
    for line in run(out, scheduler=scheduler, workers=workers, quick=quick,
                    particles=particles, data_dir=data_dir, chapters=names,
                    command=command.strip()).lines():
        click.echo(line)


@reproduce.command("flexinol")
@click.option("--data", "data_dir", default=None, type=FilePath(path_type=Path),
              help="Folder with filtered_data_{50,100,200}MPa.txt (default: the data that "
                   "ships with smasense).")
@click.option("--preset", default="flexinol-isobaric", show_default=True)
@click.option("--out", required=True, type=FilePath(file_okay=False, path_type=Path))
def reproduce_flexinol(data_dir, preset, out) -> None:
    """Model against the real Flexinol isobaric cycles at 50, 100 and 200 MPa."""
    from .reproduce.flexinol import reproduce_flexinol as run

    _check_grid(out, None, None, [data_dir, preset if Path(preset).is_file() else None])
    for line in run(data_dir, out, preset=preset).lines():
        click.echo(line)


# -- demo -------------------------------------------------------------------------------
@cli.command()
@click.option("--out", default="smasense-demo", show_default=True,
              type=FilePath(file_okay=False, path_type=Path))
def demo(out) -> None:
    """Run the main job on built-in defaults and write its figures and tables to OUT."""
    from .demo import run_demo

    _check_grid(out, None, None)
    for line in run_demo(out):
        click.echo(line)


def _quiet_third_parties() -> None:
    """Warnings and log lines of other libraries are not the user's output (D24): a damaged
    TDMS file becomes the one error line (experiments.runfile), the rest is silenced."""
    warnings.simplefilter("ignore")
    for name in ("distributed", "nptdms", "numba", "torch", "matplotlib", "fsspec"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# The library names its parameters in errors (``particles``); the command line says the
# flag that sets each one (``--particles``).
OPTION_OF_PARAMETER = {
    "particles": "--particles", "resampling": "--resampling", "seed": "--seed",
    "estimator": "--estimator", "model_file": "--model", "out": "--out",
    "workers": "--workers", "scheduler": "--scheduler", "model_dir": "--model-dir",
    "epochs": "--epochs", "hidden": "--hidden", "layers": "--layers", "model": "--model",
    "hardening": "--hardening", "yield_function": "--yield", "temperature": "--temperature-path",
    "strain_points": "--strain-path", "stress_points": "--stress-path",
    "steps_per_segment": "--steps-per-segment", "set": "--set", "system": "--system",
    "chapters": "--chapters", "population": "--population", "threads": "--threads",
}


def _as_cli(exc: InputError) -> str:
    source = OPTION_OF_PARAMETER.get(exc.source, exc.source)
    return _one_line(": ".join(str(x) for x in (source, exc.field, exc.problem) if x))


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code: 0, 2 for bad input
    (one line on stderr), 1 for a failure of the model, 130 when interrupted."""
    args = sys.argv[1:] if argv is None else list(argv)
    with warnings.catch_warnings():
        _quiet_third_parties()
        try:
            # not click's main(): it turns Ctrl-C into an Abort with an extra blank line
            with cli.make_context("smasense", args) as ctx:
                cli.invoke(ctx)
        except click.exceptions.Exit as exc:
            return exc.exit_code
        except (KeyboardInterrupt, click.exceptions.Abort):
            click.echo("smasense: interrupted", err=True)
            return 130
        except SystemError as exc:
            # Ctrl-C while a compiled kernel runs surfaces as a SystemError around it
            if isinstance(exc.__context__ or exc.__cause__, KeyboardInterrupt):
                click.echo("smasense: interrupted", err=True)
                return 130
            raise
        except click.UsageError as exc:
            cmd = exc.ctx.command_path if exc.ctx is not None else "smasense"
            click.echo(f"smasense: error: {cmd}: {_one_line(exc.format_message())} "
                       f"(see {cmd} --help)", err=True)
            return EXIT_USAGE
        except click.ClickException as exc:
            click.echo(f"smasense: error: {_one_line(exc.format_message())}", err=True)
            return EXIT_USAGE
        except InputError as exc:
            click.echo(f"smasense: error: {_as_cli(exc)}", err=True)
            return EXIT_USAGE
        except SmasenseError as exc:  # a model failure, not the user's input
            click.echo(f"smasense: failed: {_one_line(exc)}", err=True)
            return 1
        except BrokenPipeError:  # `smasense cases | head`: the reader went away
            with contextlib.suppress(OSError):
                sys.stdout = open(os.devnull, "w")  # noqa: SIM115
            return 0
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
